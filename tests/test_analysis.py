"""Linear analysis (analysis.py) against independent references: python-control's margins on loops built by hand,
the LQI design's own closed loop, the real controllers stepped in the time domain, and an unstable loop."""

from pathlib import Path

import control
import numpy as np
import pytest

from motorbench.analysis import (
    analyse_grid,
    analyse_loop,
    analyse_scenario,
    controller_model,
    frequency_grid,
    loop_model,
    margins,
    sensitivity_peaks,
)
from motorbench.controllers import build_controller
from motorbench.controllers.lqi import lqi_augmented_model
from motorbench.factory import build_context, build_plant, build_signals
from motorbench.flat import FlatCoefficients
from motorbench.scenario import load_scenario
from motorbench.simulate import simulate

CONFIGS = Path(__file__).resolve().parents[1] / "configs"

QUIET = {"measurement_noise.speed_std": 0.0, "load_torque.kind": "none", "reference.transitions": [],
         "reference.initial": 0.0, "load_torque.ar1": None, "input_limits.min": -1e6, "input_limits.max": 1e6}


def scenario(name="case2", **overrides):
    s = load_scenario(CONFIGS / f"{name}.yaml")
    return s.with_overrides(overrides) if overrides else s


def quiet(name="case2", **overrides):
    return scenario(name, **{**QUIET, "duration": 20.0, **overrides})


@pytest.mark.filterwarnings("ignore:stability_margins")
def test_pid_margins_match_python_control_on_the_closed_form_flat_loop():
    s = scenario("case3")
    model = loop_model(s, "PID")
    spec = next(c for c in s.controllers if c.label == "PID")
    kp, ki, kd = (spec.params[k] for k in ("kp", "ki", "kd"))
    Ts = s.sampling_time
    c = FlatCoefficients.from_parameters(build_context(s).params)
    plant = control.c2d(control.tf([c.b], [1.0, c.a1, c.a0]), Ts, "zoh")  # u -> y of (19)-(20)
    z = control.tf([1.0, 0.0], [1.0], Ts)
    pid = kp * (1 - z**-1) + ki * Ts + kd / Ts * (1 - z**-1) ** 2
    loop = control.minreal(pid / (1 - z**-1) * plant, verbose=False)
    gm, pm, sm, wpc, wgc, _ = control.stability_margins(loop)
    ours = analyse_loop(model).values
    assert ours["pm_out_deg"] == pytest.approx(pm, rel=1e-6)
    assert ours["wgc_out"] == pytest.approx(wgc, rel=1e-6)
    assert ours["gm_out_db"] == pytest.approx(20 * np.log10(gm), rel=1e-6)
    assert ours["wpc_out"] == pytest.approx(wpc, rel=1e-6)
    assert ours["ms"] == pytest.approx(1.0 / sm, rel=1e-6)
    assert ours["delay_margin_out"] == pytest.approx(np.radians(pm) / wgc, rel=1e-6)
    assert ours["pm_in_deg"] == pytest.approx(ours["pm_out_deg"], rel=1e-9)  # one measurement: L_i = L_o


def test_mpc_margins_match_python_control_on_a_hand_built_series_loop():
    s = scenario("case2")
    model = loop_model(s, "MPC_p")
    # L = -K_y(z) P_y(z) by python-control's own series interconnection, then its frequency-data margins
    loop = -control.series(model.plant[0, 0], model.controller[0, 0])
    omega = frequency_grid(s.sampling_time, 20_000)
    gm, pm, sm, wpc, wgc, _ = control.stability_margins(control.frd(loop, omega))
    ours = analyse_loop(model).values
    assert ours["pm_out_deg"] == pytest.approx(pm, abs=1e-3)
    assert ours["wgc_out"] == pytest.approx(wgc, rel=1e-4)
    assert ours["ms"] == pytest.approx(1.0 / sm, rel=1e-4)


def test_lqi_closed_loop_poles_are_the_designs():
    s = scenario("case2")
    model = loop_model(s, "LQI")
    context = build_context(s)
    ctrl = build_controller("lqi", context, label="LQI", params=dict(s.controllers[0].params))
    A, B, _, _ = lqi_augmented_model(context)
    design = np.linalg.eigvals(A - B @ ctrl.gain)
    np.testing.assert_allclose(np.sort_complex(analyse_loop(model).poles), np.sort_complex(design), atol=1e-12)


@pytest.mark.parametrize("label", ["LQI", "MPC_p"])
def test_closed_loop_matrix_reproduces_the_time_domain_simulation(label):
    s = quiet("case2")
    model = loop_model(s, label)
    context = build_context(s)
    spec = next(c for c in s.controllers if c.label == label)
    params = dict(spec.params)
    if spec.type == "flat_mpc":
        params["kalman"] = "steady_state"
    controller = build_controller(spec.type, context, label=label, params=params)
    series = simulate(controller, build_plant(s), build_signals(s, 1), initial_state=(1.0, 0.0))
    n = len(series)
    x = np.zeros(model.closed_loop_a.shape[0])
    x[0] = 1.0
    y = np.empty(n)
    for k in range(n):
        y[k] = x[0]
        x = model.closed_loop_a @ x
    np.testing.assert_allclose(series["y"].to_numpy(), y, atol=1e-9, rtol=1e-7)
    # the decay of the response follows the slowest closed-loop pole
    rho = analyse_loop(model).values["spectral_radius"]
    k1, k2, w = n // 2, n - 200, 100
    decay = np.log(np.max(np.abs(y[k2:k2 + w])) / np.max(np.abs(y[k1:k1 + w]))) / (k2 - k1)
    assert decay == pytest.approx(np.log(rho), rel=0.05)


def test_mpc_controller_model_matches_the_controller_stepped_on_data():
    s = quiet("case2")
    context = build_context(s)
    spec = next(c for c in s.controllers if c.label == "MPC_p")
    controller = build_controller("flat_mpc", context, label="MPC_p", params={**spec.params, "kalman": "steady_state"})
    rng = np.random.default_rng(0)
    y = rng.standard_normal(300) * 0.1
    controller.reset()
    u = np.array([controller.step(k, float(y[k]), 0.0) for k in range(y.size)])
    model = controller_model(controller, context)
    ref = control.forced_response(model, U=np.vstack([y, np.zeros_like(y)])).outputs
    np.testing.assert_allclose(u, np.asarray(ref).reshape(-1), rtol=1e-7, atol=1e-7 * np.max(np.abs(u)))


def test_pid_controller_model_is_the_velocity_form():
    s = quiet("case2")
    context = build_context(s)
    ctrl = build_controller("pid", context, label="PID", params={"kp": 2.0, "ki": 30.0, "kd": 0.1,
                                                                "feedforward": "none"})
    y = np.r_[0.0, np.random.default_rng(1).standard_normal(200)]  # y(0) = 0: the start without a kick is the ss's
    ctrl.reset()
    u = np.array([ctrl.step(k, float(y[k]), 0.0) for k in range(y.size)])
    ref = control.forced_response(controller_model(ctrl, context), U=np.vstack([y, np.zeros_like(y)])).outputs
    np.testing.assert_allclose(u, np.asarray(ref).reshape(-1), atol=1e-9)


def test_an_unstable_loop_is_reported_unstable():
    s = quiet("case2", **{"controllers": [{"label": "PID", "type": "pid",
                                           "params": {"kp": 300.0, "ki": 50.0, "kd": 0.0}}]})
    model = loop_model(s, "PID")
    res = analyse_loop(model).values
    assert res["stable"] == 0.0 and res["spectral_radius"] > 1.0
    assert res["gm_out_db"] < 0.0 or res["pm_out_deg"] < 0.0 or not np.isfinite(res["gm_out_db"])
    context = build_context(s)
    ctrl = build_controller("pid", context, label="PID", params={"kp": 300.0, "ki": 50.0, "kd": 0.0})
    series = simulate(ctrl, build_plant(s), build_signals(s, 1), initial_state=(1e-3, 0.0))
    assert np.max(np.abs(series["y"].to_numpy()[-100:])) > 1e3
    # and a stable loop says yes
    assert analyse_loop(loop_model(scenario("case2"), "PID")).values["stable"] == 1.0


def test_margins_of_a_known_loop():
    # L(z) = k / (z - 1): |L| = 1 at 2 sin(w Ts / 2) = k, phase -90 deg - w Ts / 2; no phase crossover below Nyquist
    Ts, k = 0.01, 0.2
    loop = control.ss([[1.0]], [[1.0]], [[k]], [[0.0]], Ts)
    m = margins(loop, frequency_grid(Ts))
    w = 2.0 / Ts * np.arcsin(k / 2.0)
    assert m["wgc"] == pytest.approx(w, rel=1e-9)
    assert m["pm_deg"] == pytest.approx(90.0 - np.degrees(w * Ts / 2.0), rel=1e-9)
    assert m["gm_db"] == np.inf
    peaks = sensitivity_peaks(loop, frequency_grid(Ts))
    # |S| = |z - 1| / |z - 1 + k| is largest at Nyquist: 2 / (2 - k)
    assert peaks["ms"] == pytest.approx(2.0 / (2.0 - k), rel=1e-6)


def test_delay_keys_shift_the_phase_margin():
    s = scenario("case2")
    plain = analyse_loop(loop_model(s, "PID")).values
    delayed = analyse_loop(loop_model(s, "PID", delay=1)).values
    # one sample more delay: same crossover, phase margin lower by w_gc Ts (in degrees)
    assert delayed["wgc_out"] == pytest.approx(plain["wgc_out"], rel=1e-9)
    assert plain["pm_out_deg"] - delayed["pm_out_deg"] == pytest.approx(np.degrees(plain["wgc_out"] * s.sampling_time),
                                                                        rel=1e-6)


def test_mismatch_grid_rows_and_nominal_point():
    s = scenario("case2")
    table = analyse_grid(s, {"plant.mismatch.J_e": [-0.3, 0.0, 0.3]}, labels=["PID", "MPC_p"])
    assert len(table) == 6 and list(table.columns[:3]) == ["plant.mismatch.J_e", "label", "type"]
    nominal = {r.label: r.values for _, r in analyse_scenario(s, labels=["PID", "MPC_p"])}
    row = table[(table["plant.mismatch.J_e"] == 0.0) & (table["label"] == "MPC_p")].iloc[0]
    assert row["pm_out_deg"] == pytest.approx(nominal["MPC_p"]["pm_out_deg"], rel=1e-12)
    # a heavier true plant (design unchanged) lowers the PID's crossover frequency
    pid = table[table["label"] == "PID"].set_index("plant.mismatch.J_e")
    assert pid.loc[0.3, "wgc_out"] < pid.loc[0.0, "wgc_out"] < pid.loc[-0.3, "wgc_out"]


def test_reference_is_unused_by_the_loop():
    # the analysed loop does not depend on the reference (exogenous)
    a = analyse_loop(loop_model(scenario("case2"), "MPC_p")).values
    b = analyse_loop(loop_model(quiet("case2"), "MPC_p")).values
    assert a["pm_out_deg"] == pytest.approx(b["pm_out_deg"], rel=1e-9)


def test_write_analysis_files(tmp_path):
    import pandas as pd

    from motorbench.analysis_report import write_analysis

    s = scenario("case2")
    pairs = analyse_scenario(s, labels=["PID", "MPC_p"])
    grid = analyse_grid(s, {"plant.mismatch.J_e": [0.0, 0.2]}, labels=["PID"])
    files = write_analysis(tmp_path / "a", [m for m, _ in pairs], [r for _, r in pairs], grid=grid,
                           formats=("png", "svg"))
    names = sorted(p.name for p in files)
    assert names == ["bode.png", "bode.svg", "grid.csv", "margins.csv", "poles.csv", "sensitivity.png",
                     "sensitivity.svg"]
    table = pd.read_csv(tmp_path / "a" / "margins.csv")
    assert list(table["label"]) == ["PID", "MPC_p"]
    assert table.loc[1, "pm_out_deg"] == pytest.approx(pairs[1][1].values["pm_out_deg"], rel=1e-12)
    poles = pd.read_csv(tmp_path / "a" / "poles.csv")
    assert len(poles) == sum(len(r.poles) for _, r in pairs)


def test_delay_aware_mpc_model_matches_the_controller_and_keeps_the_undelayed_loop():
    s = quiet("case2")
    context = build_context(s)
    spec = next(c for c in s.controllers if c.label == "MPC_p")
    params = {**spec.params, "kalman": "steady_state", "delay": 2}
    controller = build_controller("flat_mpc", context, label="MPC_p", params=params)
    y = np.random.default_rng(4).standard_normal(300) * 0.1
    controller.reset()
    u = np.array([controller.step(k, float(y[k]), 0.0) for k in range(y.size)])
    model = controller_model(controller, context)
    ref = control.forced_response(model, U=np.vstack([y, np.zeros_like(y)])).outputs
    np.testing.assert_allclose(u, np.asarray(ref).reshape(-1), rtol=1e-7, atol=1e-7 * np.max(np.abs(u)))
    # with a perfect model the compensated loop keeps the undelayed loop's poles (plus poles at the origin)
    aware = s.with_overrides({"controllers": [{"label": "MPC_p", "type": "flat_mpc", "params": params}]})
    plain = s.with_overrides({"controllers": [{"label": "MPC_p", "type": "flat_mpc",
                                               "params": {**params, "delay": 0}}]})
    pa = analyse_loop(loop_model(aware, "MPC_p", delay=2)).poles
    pp = analyse_loop(loop_model(plain, "MPC_p")).poles
    assert np.max(np.abs(pa)) == pytest.approx(np.max(np.abs(pp)), rel=1e-6)


def test_analyze_command_writes_the_folder_and_refuses_to_replace_it(tmp_path):
    from typer.testing import CliRunner

    from motorbench.cli import app

    runner = CliRunner()
    args = ["analyze", str(CONFIGS / "case2.yaml"), "--out", str(tmp_path), "--only", "PID",
            "--set", "plant.mismatch.J_e=0,0.2"]
    first = runner.invoke(app, args)
    assert first.exit_code == 0, first.output
    folder = tmp_path / "case2-analysis"
    assert (folder / "grid.csv").exists() and (folder / "bode.png").exists()
    before = (folder / "margins.csv").read_bytes()
    again = runner.invoke(app, args)
    assert again.exit_code == 2 and "--force" in again.output
    assert (folder / "margins.csv").read_bytes() == before
    bad = runner.invoke(app, ["analyze", str(CONFIGS / "case2.yaml"), "--out", str(tmp_path / "x"), "--only", "nope"])
    assert bad.exit_code == 2 and "no controller labelled 'nope'" in bad.output
    assert not (tmp_path / "x").exists()
