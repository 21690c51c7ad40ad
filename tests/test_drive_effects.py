"""Computation delay and encoder quantisation in the closed loop (simulate.py)."""

import math
from pathlib import Path

import numpy as np
import pytest

from motorbench.analysis import loop_model
from motorbench.controllers import build_controller
from motorbench.controllers.base import Controller
from motorbench.errors import ParameterError
from motorbench.factory import build_context, build_plant, build_signals
from motorbench.plant import DiscretePlant, MotorParameters
from motorbench.scenario import load_scenario
from motorbench.signals import Reference, make_signals
from motorbench.simulate import simulate

from .conftest import make_context

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


class Replay(Controller):
    """Open loop: plays a fixed input sequence and records what it was given."""

    type_name = "replay"

    def __init__(self, context, inputs):
        super().__init__(context, label="replay")
        self.inputs = list(inputs)
        self.seen = []

    def reset(self):
        self.seen = []

    def step(self, k, y_meas, current_meas):
        self.seen.append(y_meas)
        return self.inputs[k]


def quiet_signals(ctx, speed_std=0.0):
    return make_signals(n_steps=ctx.n_steps, sampling_time=ctx.sampling_time, reference=Reference(0.0),
                        speed_std=speed_std, seed=2)


@pytest.mark.parametrize("d", [1, 3])
def test_delay_applies_each_input_d_samples_later(d):
    ctx = make_context(Ts=0.01, T=2.0)
    inputs = np.sin(np.arange(ctx.n_steps) * 0.05) * 10.0
    sig = quiet_signals(ctx)
    delayed = simulate(Replay(ctx, inputs), DiscretePlant(MotorParameters(), 0.01), sig, delay=d, initial_input=0.5)
    shifted = np.r_[np.full(d, 0.5), inputs[:-d]]
    np.testing.assert_array_equal(delayed["u"].to_numpy(), shifted)
    plain = simulate(Replay(ctx, shifted), DiscretePlant(MotorParameters(), 0.01), sig)
    np.testing.assert_allclose(delayed["y"].to_numpy(), plain["y"].to_numpy(), rtol=0, atol=1e-12)


def test_delayed_lqi_loop_matches_the_analysis_with_delay():
    s = load_scenario(CONFIGS / "case2.yaml").with_overrides({
        "measurement_noise.speed_std": 0.0, "load_torque.kind": "none", "load_torque.ar1": None,
        "reference.transitions": [], "input_limits.min": -1e6, "input_limits.max": 1e6, "duration": 10.0})
    model = loop_model(s, "LQI", delay=2)
    ctrl = build_controller("lqi", build_context(s), label="LQI", params=dict(s.controllers[0].params))
    series = simulate(ctrl, build_plant(s), build_signals(s, 1), initial_state=(1.0, 0.0), delay=2)
    x = np.zeros(model.closed_loop_a.shape[0])
    x[0] = 1.0
    y = []
    for _ in range(len(series)):
        y.append(x[0])
        x = model.closed_loop_a @ x
    np.testing.assert_allclose(series["y"].to_numpy(), y, atol=1e-9, rtol=1e-7)


def test_encoder_counts_quantise_the_measured_speed():
    counts, Ts = 2000, 0.01
    ctx = make_context(Ts=Ts, T=3.0)
    inputs = 20.0 + 5.0 * np.sin(np.arange(ctx.n_steps) * 0.03)
    out = simulate(Replay(ctx, inputs), DiscretePlant(MotorParameters(), Ts), quiet_signals(ctx),
                   encoder_counts=counts)
    q = 2 * math.pi / counts
    ym, y = out["y_meas"].to_numpy(), out["y"].to_numpy()
    steps = ym * Ts / q
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-9)  # whole counts per sample
    # the counts telescope: their sum is the integrated angle to within one count
    theta = np.r_[0.0, np.cumsum(0.5 * Ts * (y[1:] + y[:-1]))]
    assert abs(np.sum(ym[1:]) * Ts - theta[-1]) <= q + 1e-12
    assert np.max(np.abs(ym - y)) <= q / Ts + np.max(np.abs(np.diff(y))) + 1e-9
    plain = simulate(Replay(ctx, inputs), DiscretePlant(MotorParameters(), Ts), quiet_signals(ctx))
    np.testing.assert_array_equal(out["y"].to_numpy(), plain["y"].to_numpy())  # open loop: plant unchanged


def test_bad_drive_options():
    ctx = make_context(Ts=0.01, T=0.1)
    for kwargs, text in (({"delay": -1}, "delay"), ({"delay": 1.5}, "delay"), ({"encoder_counts": 0}, "encoder")):
        with pytest.raises(ParameterError, match=text):
            simulate(Replay(ctx, np.zeros(ctx.n_steps)), DiscretePlant(MotorParameters(), 0.01), quiet_signals(ctx),
                     **kwargs)


def test_delay_aware_mpc_anticipates_a_known_reference_exactly():
    # Perfect model, no noise, no load: the Kalman estimate stays exact, so an MPC that knows the delay and plans
    # from x(k+d|k) with the reference shifted by d sends at k exactly what the undelayed MPC applies at k + d.
    s = load_scenario(CONFIGS / "case2.yaml").with_overrides({
        "measurement_noise.speed_std": 0.0, "load_torque.kind": "none", "load_torque.ar1": None, "duration": 8.0})
    spec = next(c for c in s.controllers if c.label == "MPC_p")
    ctx = build_context(s)
    d = 3

    def run(delay_param, plant_delay):
        ctrl = build_controller("flat_mpc", ctx, label="MPC_p",
                                params={**spec.params, "lean": False, "delay": delay_param})
        return simulate(ctrl, build_plant(s), build_signals(s, 1), delay=plant_delay)

    plain, aware, unaware = run(0, 0), run(d, d), run(0, d)
    np.testing.assert_allclose(aware["y"].to_numpy(), plain["y"].to_numpy(), atol=1e-7)
    np.testing.assert_allclose(aware["u"].to_numpy(), plain["u"].to_numpy(), atol=1e-6)
    e_unaware = np.max(np.abs(unaware["y"].to_numpy() - plain["y"].to_numpy()))
    assert e_unaware > 1e3 * max(np.max(np.abs(aware["y"].to_numpy() - plain["y"].to_numpy())), 1e-12)
    with pytest.raises(ParameterError, match="delay"):
        build_controller("flat_mpc", ctx, label="MPC_p", params={"delay": -1})
