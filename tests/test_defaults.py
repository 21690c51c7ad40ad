"""Plant-derived defaults (defaults.py): pole placement checked by python-control, covariance rule, warnings."""

import control
import numpy as np
import pytest

from motorbench.defaults import (
    PlantScales,
    design_warnings,
    load_covariances,
    lqi_weights,
    pid_gains,
    rv_default,
    stall_torque,
    target_bandwidth,
)
from motorbench.flat import FlatCoefficients
from motorbench.plant import MotorParameters

#: An illustrative small 24 V motor with a 14:1 gearhead (docs/analysis.md)
SMALL = MotorParameters(k_e=0.0235, k_m=0.0235, R=2.32, L=0.238e-3, J_e=3.06e-4, b_e=5e-4, eta=14.0)


@pytest.mark.parametrize("params,Ts", [(MotorParameters(), 0.01), (MotorParameters(), 0.001), (SMALL, 0.001)])
def test_pid_places_the_continuous_closed_loop_poles(params, Ts):
    gains = pid_gains(params, Ts)
    c = FlatCoefficients.from_parameters(params)
    w = target_bandwidth(params, Ts)
    plant = control.tf([c.b], [1.0, c.a1, c.a0])
    pid = control.tf([gains["kd"], gains["kp"], gains["ki"]], [1.0, 0.0])
    poles = np.sort_complex(control.poles(control.feedback(pid * plant, 1)))
    third = max(c.a1 - 2 * w, w)
    np.testing.assert_allclose(np.sort(poles.real), np.sort([-third, -w, -w]), rtol=1e-5)
    assert np.max(np.abs(poles.imag)) < 1e-3 * w


def test_plant_scales_are_the_flat_model_roots():
    p = MotorParameters()
    c = FlatCoefficients.from_parameters(p)
    roots = np.sort(-np.roots([1.0, c.a1, c.a0]).real)
    s = PlantScales.of(p)
    assert s.mechanical == pytest.approx(roots[0], rel=1e-12) and s.electrical == pytest.approx(roots[1], rel=1e-12)
    assert target_bandwidth(p, 0.01) == pytest.approx(20.0) and target_bandwidth(p, 1e-3) == pytest.approx(2 * roots[0])


def test_lqi_and_rv_rules():
    w = lqi_weights(SMALL, 1e-3, reference_span=40.0, u_limit=24.0)
    assert w["q_speed"] == pytest.approx(1 / 1600) and w["r"] == pytest.approx(1 / 576)
    assert w["feedforward"] == "flat"
    assert rv_default(0.05, reference_span=40.0) == pytest.approx(0.0025)
    assert rv_default(0.0, reference_span=40.0) == pytest.approx((40.0 * 1e-4) ** 2)
    assert stall_torque(SMALL, 24.0) == pytest.approx(14 * 0.0235 * 24 / 2.32)


@pytest.mark.parametrize("order", [0, 1, 4])
def test_load_covariances_follow_the_random_walk_rule(order):
    p, Ts, tau, wl = SMALL, 1e-3, 0.3, 50.0
    qw, p0 = load_covariances(p, Ts, order, load_torque=tau, load_bandwidth=wl, reference_span=40.0)
    assert len(qw) == len(p0) == order + 3
    r2 = (wl * Ts) ** 2
    np.testing.assert_allclose(np.array(qw[2:]) / np.array(p0[2:]), r2, rtol=1e-12)
    np.testing.assert_allclose(np.array(p0[3:]) / np.array(p0[2:-1]), r2, rtol=1e-12)
    xi = p.R / (p.J_e * p.L) * tau * np.hypot(1.0, wl * p.L / p.R)
    assert p0[2] == pytest.approx(xi**2, rel=1e-12)
    # the level's random walk has the same variance per second at any sampling time (continuous model)
    qw10, _ = load_covariances(p, 10 * Ts, order, load_torque=tau, load_bandwidth=wl, reference_span=40.0)
    assert qw10[2] / (10 * Ts) ** 2 == pytest.approx(qw[2] / Ts**2, rel=1e-12)


def test_design_warnings_say_yes_and_no():
    p = MotorParameters()
    assert design_warnings(p, 0.01, 5000, speed_std=0.015, horizons={"MPC_p": 100}, rvs={"MPC_p": 2.25e-4}) == []
    slow = design_warnings(p, 0.5, 16, speed_std=0.015)
    assert len(slow) == 2 and "mechanical time constant" in slow[0] and "16 samples" in slow[1]
    short = design_warnings(p, 1e-3, 5000, speed_std=0.05, horizons={"MPC_p": 10}, rvs={"MPC_p": 2.25e-6})
    assert len(short) == 2 and short[0].startswith("MPC_p: horizon") and "rv" in short[1]


def test_run_prints_the_warnings_once_and_records_them_in_the_manifest(tmp_path, capsys):
    import json
    from pathlib import Path

    from motorbench.runner import run_configs
    from motorbench.scenario import dump_scenario, load_scenario

    base = load_scenario(Path(__file__).resolve().parents[1] / "configs" / "case2.yaml")
    slow = base.select(["PID"]).with_overrides({"sampling_time": 0.5, "duration": 8.0, "name": "slow"})
    fine = base.select(["PID"]).with_overrides({"duration": 6.0, "name": "fine"})
    paths = []
    for s in (slow, fine):
        paths.append(tmp_path / f"{s.name}.yaml")
        dump_scenario(s, paths[-1])
    run_configs(configs=paths, out=tmp_path / "r", executor="inline", progress=False, plots=False, summary=False)
    err = capsys.readouterr().err
    assert err.count("warning: slow: sampling time 0.5 s") == 1 and err.count("only 16 samples") == 1
    assert "fine" not in err
    manifest = json.loads((tmp_path / "r" / "slow" / "manifest.json").read_text())
    assert len(manifest["warnings"]) == 2 and manifest["warnings"][1] == "the run has only 16 samples"
    assert json.loads((tmp_path / "r" / "fine" / "manifest.json").read_text())["warnings"] == []


def test_the_shipped_configs_raise_no_warning():
    from pathlib import Path

    from motorbench.sanity import scenario_warnings
    from motorbench.scenario import load_scenario

    for path in sorted((Path(__file__).resolve().parents[1] / "configs").glob("*.yaml")):
        assert scenario_warnings(load_scenario(path)) == [], path.name


def test_the_auto_preset_fills_only_what_the_config_does_not_give():
    from dataclasses import replace

    from motorbench.controllers import build_controller
    from motorbench.defaults import COVARIANCE_KEYS, auto_params, span

    from .conftest import make_context

    ctx = replace(make_context(Ts=1e-3, T=1.0, params=SMALL, u_limits=(-24.0, 24.0)), speed_std=0.05,
                  defaults="auto")
    pid = build_controller("pid", ctx, label="PID", params={"ki": 7.0})
    rule = pid_gains(SMALL, 1e-3)
    assert (pid.params.kp, pid.params.ki, pid.params.kd) == (pytest.approx(rule["kp"]), 7.0, pytest.approx(rule["kd"]))
    lqi = build_controller("lqi", ctx, label="LQI", params={})
    assert lqi.params.feedforward == "flat" and lqi.params.r == pytest.approx(1 / 24**2)
    mpc = build_controller("flat_mpc", ctx, label="MPC", params={})
    assert mpc.params.rv == pytest.approx(0.05**2) and mpc.params.load_torque == pytest.approx(
        0.1 * stall_torque(SMALL, 24.0))
    given = build_controller("flat_mpc", ctx, label="MPC", params={"qw_scale": 2.0})
    assert given.params.load_torque is None and given.params.qw_scale == 2.0  # the paper's pattern, as asked
    assert set(auto_params("flat_mpc", SMALL, 1e-3, reference_span=span(ctx.reference_samples()), u_limit=24.0,
                           speed_std=0.05, given={})) == {"rv", "load_torque", "load_bandwidth"}
    assert "rv" not in COVARIANCE_KEYS
    # the paper preset (the Python API's default context) keeps the built-in values
    paper = build_controller("pid", replace(ctx, defaults="paper"), label="PID", params={})
    assert (paper.params.kp, paper.params.ki) == (5.0, 50.0)


def test_effective_params_are_the_params_a_built_controller_has():
    """sanity.py reads the effective params without building the controller (validation built it already)."""
    from dataclasses import replace

    from motorbench.controllers import build_controller, get_controller_class

    from .conftest import make_context

    for defaults in ("paper", "auto"):
        ctx = replace(make_context(Ts=1e-3, T=1.0, params=SMALL, u_limits=(-24.0, 24.0)), speed_std=0.05,
                      defaults=defaults)
        for type_name, given in (("pid", {"ki": 7.0}), ("lqi", {}), ("flat_mpc", {"horizon": 20}),
                                 ("flat_mpc", {"qw_scale": 2.0, "horizon": 10})):
            built = build_controller(type_name, ctx, label="X", params=dict(given))
            assert get_controller_class(type_name).effective_params(ctx, given, label="X") == built.params


def test_physical_covariances_are_the_filter_of_the_explicit_diagonals():
    from dataclasses import replace

    from motorbench.controllers import build_controller
    from motorbench.defaults import span

    from .conftest import make_context

    ctx = replace(make_context(Ts=1e-3, T=1.0, params=SMALL, u_limits=(-24.0, 24.0)), speed_std=0.05)
    physical = build_controller("flat_mpc", ctx, label="M", params={"order": 2, "load_torque": 0.3,
                                                                     "load_bandwidth": 5.0, "rv": 0.0025})
    qw, p0 = load_covariances(SMALL, 1e-3, 2, load_torque=0.3, load_bandwidth=5.0,
                              reference_span=span(ctx.reference_samples()))
    explicit = build_controller("flat_mpc", ctx, label="M", params={"order": 2, "qw": qw, "p0": p0, "rv": 0.0025})
    assert physical.kalman.fingerprint == explicit.kalman.fingerprint


def test_the_shipped_paper_configs_use_the_paper_preset_and_the_new_motor_auto():
    from pathlib import Path

    from motorbench.closed_loop import run_scenario_controller
    from motorbench.scenario import load_scenario

    configs = Path(__file__).resolve().parents[1] / "configs"
    for path in sorted(configs.glob("*.yaml")):
        expected = "auto" if path.name == "small-24v.yaml" else "paper"
        assert load_scenario(path).controller_defaults == expected, path.name
    # the new motor without any hand tuning: a sensible MPC (docs/controllers.md states the full table)
    s = load_scenario(configs / "small-24v.yaml")
    mpc = run_scenario_controller(s, "MPC_p", 1).metrics
    pid = run_scenario_controller(s, "PID", 1).metrics
    assert mpc["iae"] < 0.1 and mpc["du_l2"] < 2.0 * pid["du_l2"]
