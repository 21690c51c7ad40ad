"""factory.py and closed_loop.py: scenario -> plant, signals, controller -> closed loop -> flat record."""

import numpy as np
import pytest

from motorbench.closed_loop import Task, run_task
from motorbench.factory import build_signals
from motorbench.scenario import parse_scenario


def scenario_dict(**overrides):
    d = {
        "name": "tiny", "seed": 3, "sampling_time": 0.01, "duration": 3.0,
        "reference": {"initial": 0.0, "transitions": [{"start": 0.2, "end": 1.0, "to": 2.0}]},
        "load_torque": {"kind": "step", "time": 1.5, "magnitude": 3.5},
        "measurement_noise": {"speed_std": 0.015},
        "metrics": {"output": "measured"},
        "controllers": [
            {"label": "PID", "type": "pid"},
            {"label": "MPC_p", "type": "flat_mpc", "params": {"horizon": 20}},
        ],
    }
    d.update(overrides)
    return d


def test_every_controller_sees_the_same_realisation():
    s = parse_scenario(scenario_dict())
    a = run_task(Task(s.to_dict(), "x", "PID", 3))
    b = run_task(Task(s.to_dict(), "x", "MPC_p", 3))
    np.testing.assert_array_equal(a.series.tau_load, b.series.tau_load)
    np.testing.assert_allclose(a.series.y_meas - a.series.y, b.series.y_meas - b.series.y, rtol=0, atol=1e-15)


def test_record_is_flat_and_reproducible():
    s = parse_scenario(scenario_dict())
    one = run_task(Task(s.to_dict(), "x", "MPC_p", 3))
    two = run_task(Task(s.to_dict(), "x", "MPC_p", 3))
    assert one.record() == two.record()
    rec = one.record()
    assert rec["label"] == "MPC_p" and rec["type"] == "flat_mpc" and rec["seed"] == 3
    assert all(isinstance(rec[k], float) for k in ("nrmse", "iae", "itae", "u_l2", "du_l2", "rmse_tau"))
    assert one.stats["qp_fallbacks"] == 0 and one.stats["step_time_p99"] > 0


def test_measured_vs_true_output_metrics():
    s_true = parse_scenario(scenario_dict(metrics={"output": "true"}))
    s_meas = parse_scenario(scenario_dict(metrics={"output": "measured"}))
    a = run_task(Task(s_true.to_dict(), "x", "PID", 3)).metrics
    b = run_task(Task(s_meas.to_dict(), "x", "PID", 3)).metrics
    assert b["iae"] > a["iae"]  # measurement noise adds to the measured error
    assert a["u_l2"] == b["u_l2"]  # the closed loop itself is the same


def test_load_scale_and_seeds():
    s = parse_scenario(scenario_dict(load_torque={"kind": "step", "time": 1.5, "magnitude": 3.5, "scale": 2.0}))
    sig = build_signals(s, 3)
    assert sig.tau_load.max() == pytest.approx(7.0)
    assert not np.array_equal(build_signals(s, 3).speed_noise, build_signals(s, 4).speed_noise)
