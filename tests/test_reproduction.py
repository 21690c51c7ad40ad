"""Golden regression tests: the reproduction's metrics for every shipped calibrated and forensic config.

A change that moves any of them is noticed. Tolerances: tracking and estimation metrics relative 1e-6 (the runs are
deterministic; the margin absorbs BLAS and PIQP round-off, the PIQP plans are accurate to ~1e-9 V).
Regenerate after an intended change with ``MOTORBENCH_UPDATE_GOLDEN=1 pytest tests/test_reproduction.py`` and
say why in the commit.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import pytest

from motorbench.closed_loop import run_scenario_controller
from motorbench.order_sweep import order_sweep_table
from motorbench.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
GOLDEN = Path(__file__).resolve().parent / "golden" / "reproduction.json"
CASES = ["case1", "case2", "case3", "case1-forensic", "case2-forensic", "case3-forensic"]
SWEEPS = ["sweep-order", "sweep-order-forensic"]
METRICS = ("nrmse", "iae", "itae", "u_l2", "du_l2", "rmse_tau", "mae_tau", "emax_tau", "std_tau")
RTOL = 1e-6
UPDATE = os.environ.get("MOTORBENCH_UPDATE_GOLDEN") == "1"


def _golden() -> dict:
    return json.loads(GOLDEN.read_text()) if GOLDEN.exists() else {}


def _check(key: str, values: dict[str, float]) -> None:
    if UPDATE:
        data = _golden()
        data[key] = values
        GOLDEN.write_text(json.dumps(dict(sorted(data.items())), indent=1) + "\n")
        return
    expected = _golden().get(key)
    assert expected is not None, f"no golden values for {key}; run with MOTORBENCH_UPDATE_GOLDEN=1"
    for metric, value in expected.items():
        got = values[metric]
        if value is None or (isinstance(value, float) and math.isnan(value)):
            assert got is None or math.isnan(got), f"{key} {metric}: expected NaN, got {got}"
        else:
            assert got == pytest.approx(value, rel=RTOL, abs=1e-12), f"{key} {metric}"


@pytest.mark.parametrize("config", CASES)
def test_case_metrics_are_pinned(config):
    scenario = load_scenario(ROOT / "configs" / f"{config}.yaml")
    for label in scenario.labels:
        metrics = run_scenario_controller(scenario, label, scenario.seed).metrics
        values = {m: (None if math.isnan(metrics[m]) else metrics[m]) for m in METRICS}
        _check(f"{config}/{label}", values)


@pytest.mark.parametrize("config", SWEEPS)
def test_order_sweep_is_pinned(config):
    scenario = load_scenario(ROOT / "configs" / f"{config}.yaml")
    table = order_sweep_table(scenario)
    for row in table.itertuples():
        _check(f"{config}/p{row.order}", {m: float(getattr(row, m)) for m in ("rmse_tau", "mae_tau", "emax_tau",
                                                                               "std_tau")})


def test_paper_literal_saturated_runs_equal_on_the_exact_active_set_and_on_piqp():
    """The paper-literal files keep the default solver, which takes the exact active set first (PIQP where it does
    not settle): almost every saturated step is solved exactly. The same run with qp_solver: piqp_direct (PIQP on
    every saturated step, polished to the active set its multipliers identify) applies the same inputs to 1e-9 V,
    and the explicit qp_solver: active_set (what these files set before) the identical ones."""
    scenario = load_scenario(ROOT / "configs" / "case2-paper-literal.yaml").with_overrides({"duration": 10.0})
    spec = next(c for c in scenario.controllers if c.label == "MPC_p")
    assert "qp_solver" not in spec.params  # the default
    exact = run_scenario_controller(scenario, "MPC_p", scenario.seed)
    piqp = run_scenario_controller(scenario.with_overrides({"controllers.MPC_p.params.qp_solver": "piqp_direct"}),
                                   "MPC_p", scenario.seed)
    old = run_scenario_controller(scenario.with_overrides({"controllers.MPC_p.params.qp_solver": "active_set"}),
                                  "MPC_p", scenario.seed)
    st = exact.stats
    assert st["qp_solves"] > 500 and st["qp_active_set"] > 0.9 * st["qp_solves"]
    assert st["qp_active_set"] + st["qp_piqp_polished"] + st["qp_piqp"] == st["qp_solves"]
    assert st["qp_fallbacks"] == 0 and piqp.stats["qp_fallbacks"] == 0 and piqp.stats["qp_active_set"] == 0
    assert piqp.stats["qp_solves"] == st["qp_solves"]  # the same samples saturate
    assert piqp.stats["qp_piqp_certified"] == piqp.stats["qp_solves"]
    for metric in METRICS:
        assert exact.metrics[metric] == pytest.approx(piqp.metrics[metric], rel=1e-9), metric
    assert abs(exact.series["u"] - piqp.series["u"]).max() < 1e-9  # V
    assert (exact.series["u"] == old.series["u"]).all() and old.stats["qp_active_set"] == st["qp_active_set"]
