"""Controller contract, registry, LQI (33)-(45) and flat feed-forward PID (46)-(54)."""

import dataclasses
import math
import textwrap

import control
import numpy as np
import pytest

from motorbench.controllers import BUILTIN, available_controllers, build_controller, get_controller_class
from motorbench.controllers.base import Controller
from motorbench.controllers.lqi import lqi_augmented_model
from motorbench.errors import ControllerNotFound, ParameterError
from motorbench.plant import DiscretePlant, discretise, physical_model
from motorbench.simulate import SERIES_COLUMNS, simulate

from .conftest import constant_load_signals, make_context

FAST_PARAMS = {"flat_mpc": {"horizon": 20}}  # keep contract tests quick


@pytest.mark.parametrize("Ts", [1e-3, 1e-2])
def test_lqi_gain_equals_python_control_dlqr(Ts):
    ctx = make_context(Ts=Ts)
    params = {"q_speed": 2.0, "q_current": 0.1, "q_integral": 50.0, "r": 0.02}
    c = build_controller("lqi", ctx, label="LQI", params=params)
    A, B, _, _ = lqi_augmented_model(ctx)
    K, _, _ = control.dlqr(A, B, np.diag([2.0, 0.1, 50.0]), np.array([[0.02]]))
    np.testing.assert_allclose(c.gain, K, rtol=1e-8)


def test_lqi_augmented_model_is_eqs_39_41():
    ctx = make_context(Ts=0.01)
    A, B, E, Br = lqi_augmented_model(ctx)
    d = discretise(physical_model(ctx.params), 0.01)
    np.testing.assert_allclose(A[:2, :2], d.A)
    np.testing.assert_allclose(A[2], [-0.01 * d.C[0, 0], -0.01 * d.C[0, 1], 1.0])
    np.testing.assert_allclose(B[:2, 0], d.B[:, 0])
    assert B[2, 0] == 0.0 and E[2, 0] == 0.0 and Br[2, 0] == 0.01


def test_lqi_flat_feedforward_is_45_about_the_reference_trajectory():
    """u = u*(k) - K_xe (x_e - x_e*(k)) - k_I x_I: on the reference trajectory (x_e = x_e*, x_I = 0) the input is
    the flat feed-forward (48); without load or noise the tracking error shrinks by over an order of magnitude."""
    from motorbench.flat import feedforward, physical_from_flat

    ctx = make_context(Ts=0.01, T=4.0, level=2.0)
    params = {"q_speed": 1.0, "q_current": 0.01, "q_integral": 1.0, "r": 1.0}
    lqi = build_controller("lqi", ctx, label="LQI", params={**params, "feedforward": "flat"})
    k = 120
    y, dy, ddy = ctx.reference.evaluate(np.array([k * 0.01]))
    speed, current = physical_from_flat(ctx.params, y[0], dy[0], 0.0)
    lqi.reset()
    lqi._integral = 0.0
    assert lqi.step(k, float(speed), float(current)) == pytest.approx(float(feedforward(ctx.params, y, dy, ddy)[0]),
                                                                      rel=1e-12)
    plant = DiscretePlant(ctx.params, ctx.sampling_time)
    no_load = constant_load_signals(ctx, magnitude=0.0, at=0.0)
    plain = simulate(build_controller("lqi", ctx, label="LQI", params=params), plant, no_load)
    fed = simulate(build_controller("lqi", ctx, label="LQI", params={**params, "feedforward": "flat"}), plant, no_load)
    assert np.max(np.abs(fed.y - fed.y_ref)) < 0.05 * np.max(np.abs(plain.y - plain.y_ref))


def test_pid_feedforward_is_eq_48_with_forward_differences():
    ctx = make_context(Ts=0.01)
    pid = build_controller("pid", ctx, label="PID", params={})
    r = ctx.reference_samples(extra=2)
    from motorbench.flat import FlatCoefficients
    c = FlatCoefficients.from_parameters(ctx.params)
    k = 50
    expected = ((r[k + 2] - 2 * r[k + 1] + r[k]) / 0.01**2 + c.a1 * (r[k + 1] - r[k]) / 0.01 + c.a0 * r[k]) / c.b
    assert pid._u_ff[k] == pytest.approx(expected, rel=1e-12)
    analytic = build_controller("pid", ctx, label="PID", params={"feedforward": "analytic"})
    assert analytic._u_ff[k] == pytest.approx(expected, rel=0.05)


def test_pid_incremental_law_and_anti_windup():
    ctx = make_context(Ts=0.01, u_limits=(-1.0, 1.0))
    pid = build_controller("pid", ctx, label="PID", params={"kp": 2.0, "ki": 10.0, "kd": 0.1, "feedforward": "none"})
    pid.reset()
    ctx_r = ctx.reference_samples()
    # far from the reference the input saturates and the stored feedback part stays at the limit (no wind-up)
    for k in range(100, 200):
        assert pid.step(k, ctx_r[k] - 100.0, 0.0) == 1.0
    assert pid._u_pid == pytest.approx(1.0)
    # once the error reverses sign the input leaves the limit at the next step
    assert pid.step(200, ctx_r[200] + 0.5, 0.0) < 1.0


def _every_controller():
    return sorted(available_controllers())


@pytest.mark.parametrize("type_name", _every_controller())
def test_contract_reset_determinism_finite_bounded(type_name):
    ctx = make_context(Ts=0.01, T=1.0)
    c = build_controller(type_name, ctx, label="X", params=FAST_PARAMS.get(type_name, {}))
    assert isinstance(c, Controller) and c.label == "X"
    assert c.__doc__ and c.type_name == type_name
    plant = DiscretePlant(ctx.params, ctx.sampling_time)
    sig = constant_load_signals(ctx, speed_std=0.01, seed=3)
    a = simulate(c, plant, sig)
    b = simulate(c, plant, sig)  # simulate() resets the controller: same result twice
    assert list(a.columns) == list(SERIES_COLUMNS)
    np.testing.assert_array_equal(a["u"], b["u"])
    assert np.all(np.isfinite(a["u"])) and a["u"].between(ctx.u_min, ctx.u_max).all()
    assert math.isnan(c.xi_hat) != c.has_estimator
    assert isinstance(c.stats(), dict)


def law_inputs(law, meas):
    """The inputs of a ``LinearLaw`` on a measurement record, by its recursion (base.py's definition)."""
    x = law.X0 @ meas[0] + law.x0
    out = np.empty(len(meas))
    for k in range(len(meas)):
        out[k] = law.C @ x + law.D @ meas[k] + law.g[k]
        x = law.A @ x + law.B @ meas[k] + law.f[k]
    return out


def step_inputs(controller, meas):
    controller.reset()
    return np.array([controller.step(k, float(m[0]), float(m[1])) for k, m in enumerate(meas)])


def law_matches_step(controller, meas) -> bool:
    """The contract of ``linear_law``: the same inputs as ``step`` from a fresh reset, while inside the limits."""
    stepped = step_inputs(controller, meas)
    inside = (stepped > controller.context.u_min) & (stepped < controller.context.u_max)
    if not inside.all():
        raise ValueError("the measurements drive the controller to a limit: the law does not hold there")
    return bool(np.allclose(law_inputs(controller.linear_law(), meas), stepped, rtol=0,
                            atol=1e-11 * np.max(np.abs(stepped))))


def _measurements(ctx, seed=5):
    """Speed and current of a PID closed loop (inside the limits) plus noise on both: not any one law's loop."""
    pid = build_controller("pid", ctx, label="pid", params={})
    series = simulate(pid, DiscretePlant(ctx.params, ctx.sampling_time), constant_load_signals(ctx, magnitude=1.0))
    rng = np.random.default_rng(seed)
    return np.column_stack([series["y"] + 0.01 * rng.normal(size=len(series)),
                            series["current"] + 0.01 * rng.normal(size=len(series))])


@pytest.mark.parametrize("type_name", _every_controller())
def test_contract_a_linear_law_gives_the_inputs_of_step(type_name):
    """Every registered controller either has no linear law (None) or one that reproduces ``step``."""
    ctx = make_context(Ts=0.01, T=1.0, level=2.0)
    c = build_controller(type_name, ctx, label="X", params=FAST_PARAMS.get(type_name, {}))
    if c.linear_law() is not None:
        assert law_matches_step(c, _measurements(ctx))


def test_the_linear_law_contract_check_says_no_to_a_wrong_law():
    ctx = make_context(Ts=0.01, T=1.0, level=2.0)
    pid = build_controller("pid", ctx, label="X", params={})
    meas = _measurements(ctx)
    assert law_matches_step(pid, meas)
    law = pid.linear_law()
    wrong = dataclasses.replace(law, D=law.D * (1.0 + 1e-6))
    pid.linear_law = lambda: wrong  # a plugin whose law is off by one part in a million
    assert not law_matches_step(pid, meas)


@pytest.mark.parametrize("type_name", _every_controller())
def test_contract_rejects_unknown_parameter(type_name):
    with pytest.raises(ParameterError, match=r"^X: unknown parameter 'bogus'"):
        build_controller(type_name, make_context(), label="X", params={"bogus": 1})


@pytest.mark.parametrize("type_name", _every_controller())
def test_every_controller_tracks_constant_reference_without_offset_under_constant_load(type_name):
    ctx = make_context(Ts=0.01, T=8.0, level=2.0)
    plant = DiscretePlant(ctx.params, ctx.sampling_time)
    c = build_controller(type_name, ctx, label="X", params=FAST_PARAMS.get(type_name, {}))
    df = simulate(c, plant, constant_load_signals(ctx, magnitude=3.5, at=2.0))
    tail = df[df.t > 7.0]
    assert np.max(np.abs(tail.y - tail.y_ref)) < 1e-4


def test_unknown_type_lists_available():
    with pytest.raises(ControllerNotFound, match=r"unknown controller type 'lqr'; available: .*lqi.*pid"):
        get_controller_class("lqr")
    with pytest.raises(ControllerNotFound, match="cannot import controller 'nowhere.mod:X'"):
        get_controller_class("nowhere.mod:X")
    with pytest.raises(ControllerNotFound, match="is not a motorbench Controller subclass"):
        get_controller_class("math:sqrt")


@pytest.mark.parametrize(
    "type_name, params, message",
    [
        ("lqi", {"r": 0.0}, r"X: r must be a finite number > 0, got 0.0"),
        ("lqi", {"q_speed": -1.0}, r"X: q_speed must be a finite number >= 0"),
        ("pid", {"kp": float("nan")}, r"X: kp must be a finite number >= 0"),
        ("pid", {"feedforward": "magic"}, r"X: feedforward must be one of forward_difference, analytic, none"),
        ("lqi", {"feedforward": "pid"}, r"X: feedforward must be one of none, flat"),
    ],
)
def test_bad_params_name_label_and_parameter(type_name, params, message):
    with pytest.raises(ParameterError, match=message):
        build_controller(type_name, make_context(), label="X", params=params)


PLUGIN = '''
from dataclasses import dataclass
from motorbench.controllers.base import Controller

@dataclass(frozen=True)
class HoldParams:
    volts: float = 1.5

class Hold(Controller):
    """Applies a constant voltage."""
    type_name = "hold"
    Params = HoldParams

    def reset(self):
        pass

    def step(self, k, y_meas, current_meas):
        return self.saturate(self.params.volts)
'''


def test_entry_point_plugin_is_found_and_runs(tmp_path, monkeypatch):
    (tmp_path / "mb_demo_plugin.py").write_text(textwrap.dedent(PLUGIN))
    dist = tmp_path / "mb_demo_plugin-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: mb-demo-plugin\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[motorbench.controllers]\nhold = mb_demo_plugin:Hold\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert "hold" in available_controllers() and "hold" not in BUILTIN
    ctx = make_context(T=0.5)
    c = build_controller("hold", ctx, label="H", params={"volts": 2.0})
    df = simulate(c, DiscretePlant(ctx.params, ctx.sampling_time), constant_load_signals(ctx))
    assert np.all(df["u"] == 2.0)
    # the same class through a module:Class path in a config
    assert get_controller_class("mb_demo_plugin:Hold") is type(c)
