"""The lean control loop computes what the straightforward loop computes (issue #6). No timing assertions here:
the speed is measured by ``python benchmarks/run.py`` into docs/performance.md.

* ``TrackingQP.solve_from_unconstrained`` (fast path, exact active set, PIQP) against quadprog.
* ``KalmanFilter(freeze_tol=...)`` against the time-varying filter.
* ``FlatMPC(lean=True)`` (the default) against ``FlatMPC(lean=False)``, the straightforward loop written from the
  equations (Kalman update/predict, u* = u_ff - Xi d, ``TrackingQP.solve`` with PIQP whenever a bound is violated),
  on short Case-III-like closed loops with noise and active bounds.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from motorbench.closed_loop import run_scenario_controller
from motorbench.controllers import build_controller, flat_mpc
from motorbench.controllers.flat_mpc import GAIN_FREEZE_TOL, FlatMPCParams, flat_kalman_filter, prediction_model
from motorbench.errors import ParameterError
from motorbench.estimation import KalmanFilter
from motorbench.factory import build_context
from motorbench.qp import TrackingQP
from motorbench.scenario import load_scenario, parse_scenario

from .conftest import quadprog_box


def _shipped_tuning() -> dict:
    """MPC_p's Kalman tuning as configs/case2.yaml ships it (read from the file, so it cannot go stale)."""
    spec = next(c for c in load_scenario(CONFIGS / "case2.yaml").to_dict()["controllers"] if c["label"] == "MPC_p")
    keys = ("qw_scale", "qw_steps", "p0_scale", "reference_sampling_time")
    return {k: tuple(v) if isinstance(v, list) else v for k, v in spec["params"].items() if k in keys}


CONFIGS = Path(__file__).resolve().parents[1] / "configs"
#: The calibrated Kalman tuning of configs/case{1,2,3}.yaml (qw_scale, qw_steps, p0_scale, reference_sampling_time).
CALIBRATED = _shipped_tuning()
TOL_U = 1e-6  # lean vs straightforward loop, V (the brief's bound; PIQP's plan accuracy is ~1e-5 V, u[0] ~1e-8 V)
TOL_METRIC = 1e-6  # relative
TOL_FREEZE = 1e-9  # frozen vs time-varying Kalman gain, effect on the inputs, V
#: Frozen vs time-varying Kalman gain, relative, per component. GAIN_FREEZE_TOL (1e-13) bounds the change between two
#: samples, not the distance to the converged gain: with the shipped tuning the frozen gain stays 1.16e-9 (10 ms,
#: frozen at sample 1807) and 1.34e-9 (1 ms, sample 17560) relative from the time-varying one.
TOL_FROZEN_GAIN = 2e-9


def scenario(params, *, limit=20.0, duration=2.0, Ts=0.001, transition=(0.2, 0.6), noise=0.015, seed=5):
    """Case III-like: Ts = 1 ms, 0 -> 2.33 rad/s, composite load (85)-(86) with AR(1) (87), speed noise (89)."""
    return parse_scenario({
        "name": "equivalence", "seed": seed, "controller_defaults": "paper", "sampling_time": Ts, "duration": duration,
        "plant": {"initial_state": "rest"},
        "reference": {"initial": 0.0, "transitions": [{"start": transition[0], "end": transition[1], "to": 2.33}]},
        "load_torque": {"kind": "composite", "ar1": {"alpha": 0.94, "sigma": 0.25}},
        "measurement_noise": {"speed_std": noise},
        "input_limits": {"min": -limit, "max": limit},
        "metrics": {"output": "measured"},
        "controllers": [
            {"label": "lean", "type": "flat_mpc",
             "params": {"qp_solver": "active_set", **params, "lean": True}},
            {"label": "ref", "type": "flat_mpc", "params": {**params, "lean": False}},
        ],
    })


def run_pair(sc):
    lean = run_scenario_controller(sc, "lean", sc.seed)
    ref = run_scenario_controller(sc, "ref", sc.seed)
    return lean, ref


def assert_metrics_equal(lean, ref, rtol=TOL_METRIC):
    assert lean.metrics.keys() == ref.metrics.keys()
    for key, value in ref.metrics.items():
        if np.isnan(value):
            assert np.isnan(lean.metrics[key]), key
        else:
            assert lean.metrics[key] == pytest.approx(value, rel=rtol, abs=1e-12), key


# ----------------------------------------------------------------------------------------------------------
# the QP layer
# ----------------------------------------------------------------------------------------------------------
def motor_qp(Ts=0.001, order=4, N=100, limit=20.0, constrained="active_set", **kw):
    sc = scenario({}, Ts=Ts, duration=1.0)
    A, B, C = prediction_model(build_context(sc), order)
    return TrackingQP(A, B, C, horizon=N, qy=1e5, qu=1.0, u_min=-limit, u_max=limit, constrained=constrained, **kw)


def recorded_plans(qp, n=300, seed=0):
    """Unconstrained plans of a random walk of states/references: tails, heads and both bounds occur."""
    rng = np.random.default_rng(seed)
    N, nx = qp.horizon, qp.n
    x = np.zeros(nx)
    plans = []
    for _ in range(n):
        x[:2] += rng.normal(0.0, [0.3, 20.0])
        x[2] = rng.normal(0.0, 3e3)
        x[3:] = rng.normal(0.0, 1.0, nx - 3) * np.logspace(0, -3, nx - 3) * 10
        r = np.full(N, rng.uniform(-4.0, 4.0))
        ustar = rng.normal(0.0, 20.0) + np.cumsum(rng.normal(0.0, 1.0, N))
        plans.append((x.copy(), r, ustar))
    return plans


@pytest.mark.parametrize("Ts", [0.01, 0.001])
def test_solve_from_unconstrained_is_the_exact_qp_optimum(Ts):
    qp = motor_qp(Ts=Ts)
    H = qp.hessian
    seen = {"fast_path": 0, "active_set": 0, "solved": 0}
    for x0, r, us in recorded_plans(qp):
        u_unc = qp.unconstrained(x0, r, us)
        sol = qp.solve_from_unconstrained(u_unc)
        seen[sol.status] = seen.get(sol.status, 0) + 1
        assert not sol.fallback
        g = qp.gradient(x0, r, us)
        exact = quadprog_box(H, g, qp.u_min, qp.u_max)
        # exact active set: round-off only (quadprog's own error is ~1e-12 V here); PIQP: its documented accuracy
        tol = 1e-8 if sol.status in ("fast_path", "active_set") else 1e-4
        assert np.max(np.abs(sol.u - exact)) <= tol, sol.status
        assert np.all(sol.u >= qp.u_min) and np.all(sol.u <= qp.u_max)
    assert seen["active_set"] > 100 and (Ts == 0.001 or seen["fast_path"] > 10)  # at 1 ms nearly all saturate


def test_active_set_handles_heads_both_bounds_and_warm_starts():
    """Plans saturated at the start, at both bounds, and long runs of consecutive constrained QPs."""
    qp = motor_qp(Ts=0.01)
    H = qp.hessian
    N = qp.horizon
    rng = np.random.default_rng(4)
    shapes = set()
    for i in range(200):
        t = np.arange(N)
        # a plan that starts beyond one bound and ends beyond the other, or bumps in the middle
        base = rng.uniform(-30, 30) + rng.uniform(-60, 60) * np.exp(-t / rng.uniform(2, 30))
        bump = rng.uniform(-40, 40) * np.exp(-((t - rng.uniform(0, N)) / rng.uniform(3, 15)) ** 2)
        u_unc = base + bump + rng.normal(0, 1, N)
        g = -(H @ u_unc)
        sol = qp.solve_from_unconstrained(u_unc)
        exact = quadprog_box(H, g, qp.u_min, qp.u_max)
        tol = 1e-8 if sol.status in ("fast_path", "active_set") else 1e-4
        assert np.max(np.abs(sol.u - exact)) <= tol, (i, sol.status)
        at_hi, at_lo = exact >= qp.u_max - 1e-9, exact <= qp.u_min + 1e-9
        shapes.add((bool(at_hi[0] or at_lo[0]), bool(at_hi.any() and at_lo.any())))
    assert (True, True) in shapes and (True, False) in shapes  # heads and both bounds were exercised


def test_solve_from_unconstrained_agrees_with_solve_and_handles_bad_data():
    qp = motor_qp(Ts=0.01)
    piqp_qp = motor_qp(Ts=0.01, fast_path=False)
    for x0, r, us in recorded_plans(qp, n=60, seed=3):
        a = qp.solve_from_unconstrained(qp.unconstrained(x0, r, us))
        b = qp.solve(x0, r, us)
        assert (a.status == "fast_path") == (b.status == "fast_path")
        assert abs(a.u[0] - b.u[0]) <= 1e-6
        forced = piqp_qp.solve_from_unconstrained(piqp_qp.unconstrained(x0, r, us))
        assert forced.status == "solved"  # fast_path=False: PIQP every time
        assert abs(forced.u[0] - a.u[0]) <= 1e-6
    bad = np.full(qp.horizon, np.nan)
    sol = qp.solve_from_unconstrained(bad)
    assert sol.fallback and sol.status == "fallback:non_finite_data" and np.all(np.isfinite(sol.u))
    with pytest.raises(ParameterError, match="u_unc must have shape"):
        qp.solve_from_unconstrained(np.zeros(3))


# ----------------------------------------------------------------------------------------------------------
# the Kalman filter with a frozen gain
# ----------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("Ts, params, samples", [(0.01, {}, 4000), (0.001, {}, 4000), (0.01, CALIBRATED, 4000),
                                                 (0.001, CALIBRATED, 20000), (0.01, {"order": 0}, 4000)])
def test_frozen_gain_filter_tracks_the_time_varying_filter(Ts, params, samples):
    """Measurements from the filter's own model (flat model + constant disturbance chain, noise sigma_y): the
    frozen gain is within TOL_FROZEN_GAIN (2e-9) relative of the time-varying gain in every component, and the
    frozen-gain filter's estimates stay within 1e-9 relative (plus 1e-6 absolute on the disturbance states, whose
    scale is ~1e3..1e4 rad/s^3) of the time-varying filter's. The shipped tuning freezes late at 1 ms (sample
    17560), hence the longer run there."""
    ctx = build_context(scenario({}, Ts=Ts, duration=1.0))
    p = FlatMPCParams(**params)
    tv = flat_kalman_filter(ctx, p)
    fr = flat_kalman_filter(ctx, p, freeze_tol=GAIN_FREEZE_TOL)
    A, B, C = prediction_model(ctx, p.order)
    B, C = B.ravel(), C.ravel()
    x = np.zeros(A.shape[0])
    x[2] = -4000.0  # xi of a ~2 N m load
    rng = np.random.default_rng(1)
    worst = 0.0
    for _ in range(samples):
        y = float(C @ x) + rng.normal(0.0, 0.015)
        a, b = tv.update(y), fr.update(y)
        worst = max(worst, float(np.max(np.abs(a - b) / (1e-6 + 1e-9 * np.abs(a)))))
        u = 25.0 + rng.normal(0.0, 1.0)
        tv.predict(u)
        fr.predict(u)
        x = A @ x + B * u
    assert fr.frozen and not tv.frozen and fr.frozen_at is not None and fr.frozen_at < samples
    assert fr.constant_gain and not tv.constant_gain
    np.testing.assert_allclose(fr.gain, tv.gain, rtol=TOL_FROZEN_GAIN, atol=0)
    assert worst <= 1.0
    fr.reset()
    assert not fr.frozen and not fr.constant_gain


@pytest.mark.parametrize("params", [CALIBRATED, {"order": 0}, {"kalman": "steady_state"}])
def test_gain_sequence_is_the_filters_own_gain_sequence(params):
    """The lean loop's gain schedule: the very gains the running filter uses (bit for bit, whatever the data), up
    to and including the frozen one."""
    ctx = build_context(scenario({}, Ts=0.001, duration=1.0))
    p = FlatMPCParams(**params)
    kf = flat_kalman_filter(ctx, p, freeze_tol=GAIN_FREEZE_TOL)
    gains, frozen_at = kf.gain_sequence(20000)
    rng = np.random.default_rng(0)
    for k in range(gains.shape[0] + 3):
        kf.update(rng.normal())
        np.testing.assert_array_equal(kf.gain, gains[min(k, gains.shape[0] - 1)])
        kf.predict(rng.normal(0.0, 10.0))
    assert frozen_at == (0 if kf.steady_state else kf.frozen_at)
    assert kf.fingerprint == flat_kalman_filter(ctx, p, freeze_tol=GAIN_FREEZE_TOL).fingerprint
    assert kf.fingerprint != flat_kalman_filter(ctx, p, freeze_tol=1e-12).fingerprint


def test_freeze_tol_validation_and_zero_tolerance():
    ctx = build_context(scenario({}, Ts=0.01, duration=1.0))
    A, B, C = prediction_model(ctx, 1)
    for bad in (-1.0, 1.0, float("nan"), "1e-12", True):
        with pytest.raises(ParameterError, match="freeze_tol"):
            KalmanFilter(A, B, C, np.eye(4), 1e-4, np.eye(4), freeze_tol=bad)
    kf = KalmanFilter(A, B, C, np.eye(4), 1e-4, np.eye(4), freeze_tol=0.0)  # only an exactly repeated gain freezes
    for _ in range(5):
        kf.update(1.0)
        kf.predict(0.0)
    assert not kf.frozen


# ----------------------------------------------------------------------------------------------------------
# the whole lean loop against the straightforward loop
# ----------------------------------------------------------------------------------------------------------
def test_lean_loop_equals_straightforward_loop_calibrated_case3_with_active_bounds():
    """MPC_p (p = 4, N = 100, the shipped Kalman tuning) at 1 ms with +-20 V and a fast transition: the plan's far
    end saturates on many samples and the applied input on some. The gain does not freeze in these 2 s (it does at
    sample 17560): the whole run is the scheduled time-varying phase (the frozen, fused phase is checked at 10 ms
    below)."""
    sc = scenario({"order": 4, "horizon": 100, **CALIBRATED}, transition=(0.2, 0.35))
    lean, ref = run_pair(sc)
    assert lean.stats["qp_solves"] > 100 and lean.stats["qp_active_set"] > 0 and lean.stats["qp_fallbacks"] == 0
    assert ref.stats["qp_solves"] == lean.stats["qp_solves"]  # the same samples hit a bound
    assert (np.abs(ref.series.u) >= 20.0 - 1e-9).sum() > 5  # the applied input saturates
    np.testing.assert_allclose(lean.series.u, ref.series.u, rtol=0, atol=TOL_U)
    np.testing.assert_allclose(lean.series.xi_hat, ref.series.xi_hat, rtol=1e-6, atol=1e-6)
    assert_metrics_equal(lean, ref)


def test_lean_loop_equals_straightforward_loop_print_tuning_saturated():
    """The print's (74)-(75) at 1 ms saturates nearly every sample (bang-bang): heads, both bounds, PIQP fallback of
    the active-set iteration."""
    sc = scenario({"order": 4, "horizon": 100}, duration=0.4, limit=48.0, transition=(0.1, 0.3))
    lean, ref = run_pair(sc)
    assert lean.stats["qp_solves"] > 300
    np.testing.assert_allclose(lean.series.u, ref.series.u, rtol=0, atol=TOL_U)
    assert_metrics_equal(lean, ref)


@pytest.mark.parametrize("params, Ts, duration", [
    ({"order": 4, "horizon": 100, **CALIBRATED}, 0.01, 20.0),  # the shipped tuning freezes at sample 1807 (10 ms)
    ({"order": 0, "horizon": 100}, 0.001, 2.5),
    ({"order": 2, "horizon": 30, "kalman": "steady_state"}, 0.001, 2.5),
    ({"order": 1, "horizon": 40, "ustar": "zero", "qu": 50.0}, 0.001, 2.5),
    ({"order": 4, "horizon": 50, "qdu": 3.0, **CALIBRATED}, 0.01, 20.0),
])
def test_frozen_gain_and_fused_step_change_the_inputs_by_round_off_only(params, Ts, duration, monkeypatch):
    """The lean loop with the gain frozen at GAIN_FREEZE_TOL (and the fused constant-gain step) against the same
    loop with the time-varying gain throughout (freezing disabled): inputs within 1e-9 V. Both use the exact
    active-set QP, so nothing else differs. And against the straightforward loop within 1e-6 V."""
    sc = scenario(params, limit=48.0, duration=duration, Ts=Ts, transition=(0.2, 1.2))
    lean, ref = run_pair(sc)
    with monkeypatch.context() as m:
        m.setattr(flat_mpc, "GAIN_FREEZE_TOL", None)
        tv = run_scenario_controller(sc, "lean", sc.seed)
    np.testing.assert_allclose(lean.series.u, tv.series.u, rtol=0, atol=TOL_FREEZE)
    np.testing.assert_allclose(lean.series.xi_hat, tv.series.xi_hat, rtol=1e-8, atol=1e-6)
    assert_metrics_equal(lean, tv, rtol=1e-8)
    np.testing.assert_allclose(lean.series.u, ref.series.u, rtol=0, atol=TOL_U)
    assert_metrics_equal(lean, ref)
    # the same controller stepped by hand on the recorded measurements (reset() first, as simulate does): the same
    # numbers, the gain schedule or the filter ran until the freeze, then the fused step
    ctx = build_context(sc)
    c = build_controller("flat_mpc", ctx, label="lean", params={"qp_solver": "active_set", **params, "lean": True})
    c.reset()
    y = lean.series.y_meas.to_numpy()
    u = [c.step(k, float(y[k]), 0.0) for k in range(ctx.n_steps)]
    np.testing.assert_array_equal(u, lean.series.u)
    assert c._fused
    assert float(c.state_estimate[2]) == float(lean.series.xi_hat.iloc[-1])


def test_lean_reset_reproduces_the_run_and_bad_lean_flag_is_rejected():
    sc = scenario({"order": 4, "horizon": 60, **CALIBRATED}, duration=1.5, transition=(0.2, 0.35))
    one = run_scenario_controller(sc, "lean", 5)
    two = run_scenario_controller(sc, "lean", 5)
    np.testing.assert_array_equal(one.series.u, two.series.u)
    ctx = build_context(sc)
    # the exact active set is a pure function of its inputs; a reused PIQP solver carries internal state between
    # calls (equal to its tolerance, not bit for bit), so bit-for-bit reset is checked with the active set
    c = build_controller("flat_mpc", ctx, label="M", params={"horizon": 20, "qp_solver": "active_set"})
    c.reset()
    us = [c.step(k, 0.1, 0.0) for k in range(300)]
    c.reset()
    np.testing.assert_array_equal([c.step(k, 0.1, 0.0) for k in range(300)], us)
    # without reset() the time-varying phase runs on the Kalman filter object instead of the gain schedule: the
    # same inputs up to rounding
    fresh = build_controller("flat_mpc", ctx, label="M", params={"horizon": 20, "qp_solver": "active_set"})
    np.testing.assert_allclose([fresh.step(k, 0.1, 0.0) for k in range(300)], us, rtol=0, atol=1e-9)
    with pytest.raises(ParameterError, match="M: lean must be true or false"):
        build_controller("flat_mpc", ctx, label="M", params={"lean": 1})


def test_lean_loop_when_no_preview_window_is_ever_constant():
    """A transition longer than the run: every sample computes w(k) from the preview windows."""
    sc = scenario({"order": 1, "horizon": 100}, Ts=0.01, duration=2.0, transition=(0.0, 2.0), limit=48.0)
    lean, ref = run_pair(sc)
    np.testing.assert_allclose(lean.series.u, ref.series.u, rtol=0, atol=TOL_U)
    assert_metrics_equal(lean, ref)


@pytest.mark.parametrize("solver", ["piqp", "piqp_direct"])
def test_lean_loop_with_the_piqp_solvers_equals_straightforward_loop(solver):
    """qp_solver: piqp (the default: the exact active set first, PIQP where it does not settle) and piqp_direct
    (PIQP polished on every constrained step): the rest of the lean loop is unchanged; every step is on a counted
    path."""
    sc = scenario({"order": 4, "horizon": 100, **CALIBRATED, "qp_solver": solver}, transition=(0.2, 0.35))
    lean, ref = run_pair(sc)
    st = lean.stats
    assert st["qp_solves"] > 100 and st["qp_fallbacks"] == 0
    assert st["qp_active_set"] + st["qp_piqp_polished"] + st["qp_piqp"] == st["qp_solves"]
    if solver == "piqp":
        assert st["qp_active_set"] == st["qp_solves"] and ref.stats["qp_active_set"] == ref.stats["qp_solves"]
    else:
        assert st["qp_active_set"] == 0 and st["qp_piqp_polished"] == st["qp_solves"]
    np.testing.assert_allclose(lean.series.u, ref.series.u, rtol=0, atol=TOL_U)
    assert_metrics_equal(lean, ref)
