"""The `constraints:` keys through the CLI (bad keys exit 2 with one line naming file and key) and the shipped
current-limit scenario (configs/limits-case3.yaml) holding its limits in closed loop."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from motorbench.closed_loop import run_scenario_controller
from motorbench.factory import build_constraints, steady_current_need
from motorbench.scenario import load_scenario

from .test_cli import invoke, one_line_error

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
BASE = ("name: c\nsampling_time: 0.01\nduration: 2.0\nreference: {initial: 1.0}\n"
        "load_torque: {kind: step, time: 1.0, magnitude: 20.0}\ncontrollers: [{label: M, type: flat_mpc}]\n")
BAD = {
    "negative_current": ("constraints: {current_max: -1.0}\n", "constraints.current_max", "> 0"),
    "negative_rate": ("constraints: {input_rate_max: -5.0}\n", "constraints.input_rate_max", "> 0"),
    "min_above_max": ("constraints: {speed_min: 2.0, speed_max: 1.0}\n", "constraints.speed_max",
                      "must be > speed_min"),
    # 1 rad/s against 20 N m needs (b_e + 20) / (eta k_m) = 4.0 A at steady state
    "below_steady_state": ("constraints: {current_max: 3.0}\n", "constraints.current_max",
                           "steady-state current"),
    "bad_norm": ("constraints: {slack_norm: l2}\n", "constraints.slack_norm", "max"),
    "unknown_key": ("constraints: {current_limit: 3.0}\n", "constraints.current_limit", "current_max"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_constraint_keys_exit_2_with_one_line(tmp_path, case):
    extra, *fragments = BAD[case]
    bad = tmp_path / f"{case}.yaml"
    bad.write_text(BASE + extra)
    out = tmp_path / "results"
    result = invoke("run", bad, "--out", out)
    assert result.exit_code == 2, result.output
    one_line_error(result, f"{bad}: ", *fragments)
    assert not out.exists()
    result = invoke("validate", bad)
    assert result.exit_code == 2
    one_line_error(result, str(bad), *fragments)


def test_steady_state_need_and_a_limit_just_above_it(tmp_path):
    good = tmp_path / "ok.yaml"
    good.write_text(BASE + "constraints: {current_max: 4.1}\n")
    sc = load_scenario(good)
    need, at = steady_current_need(sc)
    assert need == pytest.approx((6.562 * 1.0 + 20.0) / (81 * 0.0822), rel=1e-12) and at == pytest.approx(1.0)
    assert build_constraints(sc).current_max == 4.1
    assert invoke("validate", good).exit_code == 0


def test_shipped_current_limit_scenario_holds_the_limit():
    """MPC_p in configs/limits-case3.yaml (transition and load step, first 5 s): peak |i| <= 1.02 i_max with soft
    rows and the rate limit exactly; PID, which does not know the limits, exceeds the current limit ~3x."""
    sc = load_scenario(CONFIGS / "limits-case3.yaml").with_overrides({"duration": 5.0})
    limits = build_constraints(sc)
    mpc = run_scenario_controller(sc, "MPC_p", sc.seed)
    assert mpc.metrics["i_peak"] <= 1.02 * limits.current_max
    assert mpc.metrics["du_peak"] <= limits.input_rate_max * (1 + 1e-9)
    assert mpc.stats["qp_soft_steps"] == 0 and mpc.stats["qp_soft_multiplier_max"] < limits.slack_weight
    assert mpc.stats["qp_solves"] > 100  # the limits bind
    pid = run_scenario_controller(sc, "PID", sc.seed)
    assert pid.metrics["i_peak"] > 2.5 * limits.current_max and pid.metrics["u_at_bound"] > 0
    assert np.isfinite(pid.metrics["i_over_integral"]) and pid.metrics["i_over_time"] > 0


def test_default_and_active_set_solvers_apply_the_same_inputs_in_the_shipped_scenario():
    """Through the transition of configs/limits-case3.yaml the default path (shifted working set, else PIQP
    polished) and the exact dual active set apply the same inputs to 1e-8 V: a working set accepted with a
    slightly wrong-signed multiplier would drift by up to ~0.1 V here (the plan tolerance of constrained_qp)."""
    sc = load_scenario(CONFIGS / "limits-case3.yaml").with_overrides({"duration": 1.3})
    runs = [run_scenario_controller(sc.with_overrides({"controllers.MPC_p.params.qp_solver": solver}), "MPC_p",
                                    sc.seed) for solver in ("piqp", "active_set")]
    assert runs[0].stats["qp_active_set"] > 50 and runs[1].stats["qp_active_set"] > 50
    np.testing.assert_allclose(runs[0].series.u, runs[1].series.u, rtol=0, atol=1e-8)
