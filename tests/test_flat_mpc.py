"""The flat MPC of order p (Secs. 4.3-4.5): offset, u* modes, estimator, fast path vs PIQP, bad params."""

import numpy as np
import pytest

from motorbench.controllers import build_controller
from motorbench.errors import ParameterError
from motorbench.flat import FlatCoefficients, TorqueReconstructor
from motorbench.plant import DiscretePlant
from motorbench.simulate import simulate

from .conftest import constant_load_signals, make_context


def _run(params, *, T=4.0, load=3.5, speed_std=0.0, Ts=0.01, level=2.0):
    ctx = make_context(Ts=Ts, T=T, level=level)
    c = build_controller("flat_mpc", ctx, label="MPC", params=params)
    sig = constant_load_signals(ctx, magnitude=load, at=1.5, speed_std=speed_std)
    df = simulate(c, DiscretePlant(ctx.params, Ts), sig, tau_hat=TorqueReconstructor(ctx.params, Ts))
    return c, df, ctx


def test_zero_ustar_leaves_the_closed_form_static_offset():
    """u* = 0 in (28): stationary y/y* = Qy g^2 / (Qy g^2 + Qu) with the DC gain g = b / a0 (no load)."""
    qy, qu = 1e5, 50.0
    c, df, ctx = _run({"order": 0, "horizon": 60, "ustar": "zero", "qy": qy, "qu": qu}, load=0.0)
    coeffs = FlatCoefficients.from_parameters(ctx.params)
    g = coeffs.b / coeffs.a0
    expected = qy * g**2 / (qy * g**2 + qu)
    assert df.y.iloc[-1] / df.y_ref.iloc[-1] == pytest.approx(expected, rel=2e-4)
    assert expected < 0.99  # the offset is real, not round-off


@pytest.mark.parametrize("order", [0, 1, 4])
def test_feedforward_ustar_is_offset_free_and_estimates_the_load(order):
    c, df, ctx = _run({"order": order, "horizon": 50}, T=6.0)
    tail = df[df.t > 5.0]
    assert np.max(np.abs(tail.y - tail.y_ref)) < 1e-6
    # the generalised disturbance (17) of a constant 3.5 N m load and its reconstructed torque
    xi = -ctx.params.R / (ctx.params.J_e * ctx.params.L) * 3.5
    assert tail.xi_hat.iloc[-1] == pytest.approx(xi, rel=1e-6)
    assert tail.tau_hat.iloc[-1] == pytest.approx(3.5, rel=1e-6)


def test_fast_path_gives_the_same_closed_loop_as_calling_piqp_every_step():
    """The exact unconstrained minimiser is the QP optimum when no bound is active: same trajectory to tolerance,
    including steps where bounds are active (tight limits force PIQP)."""
    params = {"order": 4, "horizon": 40}
    ctx = make_context(Ts=0.01, T=2.0, level=2.0, u_limits=(-20.0, 20.0))
    runs = []
    for fast in (True, False):
        c = build_controller("flat_mpc", ctx, label="MPC", params={**params, "fast_path": fast})
        sig = constant_load_signals(ctx, magnitude=3.5, at=1.0, speed_std=0.01, seed=2)
        runs.append((simulate(c, DiscretePlant(ctx.params, 0.01), sig), c.stats()))
    (fast_df, fast_stats), (piqp_df, piqp_stats) = runs
    assert fast_stats["qp_fast_path"] > 0 and fast_stats["qp_solves"] > 0  # both paths exercised
    assert piqp_stats["qp_fast_path"] == 0
    np.testing.assert_allclose(fast_df.u, piqp_df.u, atol=1e-6)
    np.testing.assert_allclose(fast_df.y, piqp_df.y, atol=1e-7)


def test_input_stays_within_limits_and_finite_under_saturation():
    ctx = make_context(Ts=0.01, T=2.0, level=6.0, u_limits=(-10.0, 10.0))
    c = build_controller("flat_mpc", ctx, label="MPC", params={"horizon": 30})
    df = simulate(c, DiscretePlant(ctx.params, 0.01), constant_load_signals(ctx, speed_std=0.015))
    assert df.u.between(-10.0, 10.0).all() and np.isfinite(df.u).all()
    assert (df.u == 10.0).any()
    assert c.stats()["qp_fallbacks"] == 0


@pytest.mark.parametrize(
    "params, message",
    [
        ({"order": -1}, r"MPC: order must be an integer >= 0, got -1"),
        ({"order": 1.5}, r"MPC: order must be an integer >= 0"),
        ({"horizon": 0}, r"MPC: horizon must be an integer >= 1, got 0"),
        ({"ustar": "nominal"}, r"MPC: ustar must be one of zero, feedforward"),
        ({"kalman": "ekf"}, r"MPC: kalman must be one of time_varying, steady_state"),
        ({"rv": 0.0}, r"MPC: rv must be a finite number > 0"),
        ({"qu": -1.0}, r"MPC: qu must be"),
        ({"order": 1, "qw": [1.0, 1.0, 1.0]}, r"MPC: qw must be a list of 4 finite numbers >= 0"),
        ({"order": 0, "p0": [1.0, 1.0, -1.0]}, r"MPC: p0 must be a list of 3 finite numbers >= 0"),
    ],
)
def test_bad_params_are_rejected_before_any_solver_call(params, message):
    with pytest.raises(ParameterError, match=message):
        build_controller("flat_mpc", make_context(), label="MPC", params=params)


def test_lower_limit_above_upper_is_rejected():
    with pytest.raises(ParameterError, match="u_min"):
        build_controller("flat_mpc", make_context(u_limits=(5.0, -5.0)), label="MPC", params={})


def test_steady_state_kalman_option_runs_and_matches_late_time_varying():
    _, tv, _ = _run({"order": 1, "horizon": 30}, T=4.0)
    _, ss, _ = _run({"order": 1, "horizon": 30, "kalman": "steady_state"}, T=4.0)
    tail = tv.t > 3.0
    np.testing.assert_allclose(tv.u[tail], ss.u[tail], atol=1e-6)


def test_reference_sampling_time_carries_the_tuning_as_continuous_white_noise():
    """Qw given at Ts_ref: flat entries scale with Ts/Ts_ref, disturbance entry j with (Ts/Ts_ref)^(2j+1);
    P(0) of d_j (a j-th difference per sample) with (Ts/Ts_ref)^(2j), the flat entries unchanged."""
    from motorbench.controllers.base import parse_params
    from motorbench.controllers.flat_mpc import FlatMPCParams, flat_kalman_filter

    ctx_ref, ctx_fast = make_context(Ts=0.01), make_context(Ts=0.001)
    base = {"order": 2, "qw_scale": 1e-6}
    same = parse_params(FlatMPCParams, {**base, "reference_sampling_time": 0.01}, label="M")
    plain = parse_params(FlatMPCParams, base, label="M")
    np.testing.assert_array_equal(flat_kalman_filter(ctx_ref, same)._Q, flat_kalman_filter(ctx_ref, plain)._Q)
    q_fast = np.diag(flat_kalman_filter(ctx_fast, same)._Q)
    q_plain = np.diag(flat_kalman_filter(ctx_fast, plain)._Q)
    np.testing.assert_allclose(q_fast / q_plain, [0.1, 0.1, 0.1, 1e-3, 1e-5], rtol=1e-12)
    np.testing.assert_array_equal(flat_kalman_filter(ctx_ref, same)._P0, flat_kalman_filter(ctx_ref, plain)._P0)
    p_fast = np.diag(flat_kalman_filter(ctx_fast, same)._P0)
    p_plain = np.diag(flat_kalman_filter(ctx_fast, plain)._P0)
    np.testing.assert_allclose(p_fast / p_plain, [1.0, 1.0, 1.0, 1e-2, 1e-4], rtol=1e-12)


def test_qw_steps_set_the_ratios_of_successive_disturbance_entries():
    from motorbench.controllers.base import parse_params
    from motorbench.controllers.flat_mpc import FlatMPCParams, flat_kalman_filter

    ctx = make_context(Ts=0.01)
    params = parse_params(FlatMPCParams, {"order": 4, "qw_steps": [0.3, 1e-4]}, label="M")
    kf = flat_kalman_filter(ctx, params)
    np.testing.assert_allclose(np.diag(kf._Q)[2:], [1e8, 3e7, 3e3, 3e-1, 3e-5], rtol=1e-12)
    np.testing.assert_array_equal(np.diag(kf._P0)[2:], [1e10, 1e8, 1e6, 1e4, 1e2])  # P(0) keeps cov_step
    printed = parse_params(FlatMPCParams, {"order": 4, "qw_steps": [1e-2]}, label="M")
    np.testing.assert_allclose(flat_kalman_filter(ctx, printed)._Q, flat_kalman_filter(
        ctx, parse_params(FlatMPCParams, {"order": 4}, label="M"))._Q, rtol=1e-12)
