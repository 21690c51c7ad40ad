"""The Kalman filter's first step, both readings (docs/model.md, open readings).

``first_update=True`` (motorbench's default): P(0) is P(0|-1) and y(0) corrects it at k = 0. ``False``: the paper's
recursion (70)-(72) started from x(0|0) = x0, P(0|0) = P0, so the first correction uses y(1). Cross-check: the
second reading equals the first one started one sample later from the prediction of (x0, P0)."""

from __future__ import annotations

import numpy as np

from motorbench.controllers.flat_mpc import prediction_model
from motorbench.estimation import KalmanFilter, scaled_covariances
from motorbench.factory import build_context
from motorbench.scenario import parse_scenario


def _model(Ts=0.01, order=2):
    sc = parse_scenario({"name": "kf", "sampling_time": Ts, "duration": 1.0,
                         "controllers": [{"label": "M", "type": "flat_mpc"}]})
    A, B, C = prediction_model(build_context(sc), order)
    Qw, P0 = scaled_covariances(order)
    return A, B.ravel(), C.ravel(), 1e-9 * Qw, 2.25e-4, 1e-5 * P0


def test_paper_start_equals_a_filter_started_from_the_predicted_prior():
    A, B, C, Qw, Rv, P0 = _model()
    rng = np.random.default_rng(3)
    x0 = rng.normal(size=A.shape[0])
    u = rng.normal(0.0, 5.0, 60)
    y = rng.normal(0.0, 0.1, 60)
    paper = KalmanFilter(A, B, C, Qw, Rv, P0, x0=x0, first_update=False)
    first = paper.update(y[0])
    np.testing.assert_array_equal(first, x0)  # x(0|0) = x0: y(0) is not used
    np.testing.assert_array_equal(paper.P_filtered, P0)
    paper.predict(u[0])
    later = KalmanFilter(A, B, C, Qw, Rv, A @ P0 @ A.T + Qw, x0=A @ x0 + B * u[0])
    for k in range(1, 60):
        np.testing.assert_allclose(paper.update(y[k]), later.update(y[k]), rtol=1e-12, atol=1e-12)
        paper.predict(u[k])
        later.predict(u[k])


def test_default_start_uses_the_first_measurement_and_the_gain_schedule_follows_the_reading():
    A, B, C, Qw, Rv, P0 = _model()
    kf = KalmanFilter(A, B, C, Qw, Rv, P0)
    assert np.any(kf.update(0.5) != 0.0)  # y(0) corrects x(0|-1) = 0
    paper = KalmanFilter(A, B, C, Qw, Rv, P0, first_update=False)
    gains, _ = paper.gain_sequence(5)
    assert np.all(gains[0] == 0.0) and np.any(gains[1] != 0.0)
    assert paper.fingerprint != kf.fingerprint


def test_lean_loop_equals_straightforward_loop_with_the_papers_start():
    """kalman_start: posterior through the controller: the lean loop's gain schedule (gain 0 at k = 0) computes the
    straightforward loop's inputs."""
    import pytest

    from motorbench.closed_loop import run_scenario_controller

    params = {"order": 4, "horizon": 50, "qw_scale": 7e-10, "qw_steps": [0.3, 1e-4], "p0_scale": 1e-5,
              "reference_sampling_time": 0.01, "kalman_start": "posterior"}
    sc = parse_scenario({
        "name": "start", "seed": 2, "sampling_time": 0.01, "duration": 3.0, "plant": {"initial_state": "rest"},
        "reference": {"initial": 0.0, "transitions": [{"start": 0.5, "end": 2.0, "to": 2.3}]},
        "load_torque": {"kind": "step", "time": 1.0, "magnitude": 3.5}, "measurement_noise": {"speed_std": 0.015},
        "input_limits": {"min": -48.0, "max": 48.0}, "metrics": {"output": "measured"},
        "controllers": [{"label": "lean", "type": "flat_mpc", "params": {**params, "lean": True}},
                        {"label": "ref", "type": "flat_mpc", "params": {**params, "lean": False}},
                        {"label": "prior", "type": "flat_mpc", "params": {**params, "kalman_start": "prior"}}],
    })
    lean, ref, prior = (run_scenario_controller(sc, label, sc.seed) for label in ("lean", "ref", "prior"))
    np.testing.assert_allclose(lean.series.u, ref.series.u, rtol=0, atol=1e-6)
    assert not np.array_equal(lean.series.u, prior.series.u)  # the readings differ (P0 is diagonal: xi is first
    # corrected at k = 1 in both, through the speed estimate of k = 0)
    assert lean.metrics["iae"] == pytest.approx(prior.metrics["iae"], rel=1e-3)  # a small P(0): nearly the same


def test_load_step_time_counts_from_the_motion_start():
    from motorbench.factory import load_step_time

    base = {"name": "t", "sampling_time": 0.01, "duration": 12.0,
            "reference": {"initial": 0.0, "transitions": [{"start": 1.0, "end": 5.5, "to": 2.3}]},
            "load_torque": {"kind": "step", "time": 8.0, "magnitude": 3.5},
            "controllers": [{"label": "P", "type": "pid"}]}
    assert load_step_time(parse_scenario(base)) == 8.0
    moved = parse_scenario({**base, "load_torque": {**base["load_torque"], "time_from": "motion_start"}})
    assert load_step_time(moved) == 9.0
    from motorbench.factory import deterministic_load

    tau = deterministic_load(moved)
    assert tau[899] == 0.0 and tau[900] == 3.5
