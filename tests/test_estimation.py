"""Tests of motorbench.estimation: polynomial chain (63)-(64), augmented flat model (66), covariances
(74)-(75) and the Kalman filter (69)-(72) on the flat model of the paper's motor (Table 2).

Error bounds on the disturbance estimate are derived from the steady-state filter (see ``_noise_stats``): the
estimation error is a linear filter of the white measurement noise, so its stationary standard deviation, the
standard deviation of its mean over a window, and the steady-state lag on a ramp are computed exactly from the
filter's impulse response; the tests then allow 5 standard deviations (or 10 % on a spread).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from motorbench.errors import ParameterError, SolverError
from motorbench.estimation import (
    KalmanFilter,
    augmented_flat_model,
    disturbance_selector,
    kalman_gain_schedule,
    polynomial_chain,
    scaled_covariances,
    steady_state_kalman,
)

# ----------------------------------------------------------------------------------------------------
# the test model: flat model (20) of Table 2, exact ZOH (26) of [u, xi]
# ----------------------------------------------------------------------------------------------------
K_E, K_M, R_A, L_A, J_E, B_E, ETA = 0.082321, 0.0822, 0.651, 0.612e-3, 2.4, 6.562, 81.0
A0 = (ETA**2 * K_M * K_E + R_A * B_E) / (J_E * L_A)  # ~ 33135 1/s^2
A1 = B_E / J_E + R_A / L_A  # ~ 1066.5 1/s
B_GAIN = ETA * K_M / (J_E * L_A)  # ~ 4533 rad/(V s^3)
XI_PER_NM = R_A / (J_E * L_A)  # |d xi / d tau_L| for a constant torque (17), ~ 443 rad/s^3 per N m
RV = 0.015**2  # (0.015 rad/s)^2 = 2.25e-4, Section 4.5
SAMPLE_TIMES = (0.01, 0.001)
FULL_RUN = {0.01: 5000, 0.001: 50000}  # 50 s at each sampling time


def flat_model(Ts: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    A = np.array([[0.0, 1.0], [-A0, -A1]])
    BE = np.array([[0.0, 0.0], [B_GAIN, 1.0]])
    M = np.zeros((4, 4))
    M[:2, :2] = A
    M[:2, 2:] = BE
    Phi = scipy.linalg.expm(M * Ts)
    return Phi[:2, :2], Phi[:2, 2], Phi[:2, 3], np.array([1.0, 0.0])


def test_model_coefficients_match_brief():
    assert A0 == pytest.approx(33137.0, rel=1e-4)
    assert A1 == pytest.approx(1066.5, rel=1e-4)
    assert B_GAIN == pytest.approx(4533.0, rel=1e-4)


def _scaled(P: np.ndarray) -> np.ndarray:
    d = np.sqrt(np.diag(P))
    return P / np.outer(d, d)


def _max_rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b) / np.abs(b)))


# ----------------------------------------------------------------------------------------------------
# polynomial chain (63)-(64)
# ----------------------------------------------------------------------------------------------------
def test_polynomial_chain_order_zero_is_the_integrator():
    G = polynomial_chain(0)
    assert G.shape == (1, 1) and G[0, 0] == 1.0


@pytest.mark.parametrize("p", range(7))
def test_polynomial_chain_structure(p):
    G = polynomial_chain(p)
    assert G.shape == (p + 1, p + 1)
    np.testing.assert_array_equal(G, np.eye(p + 1) + np.eye(p + 1, k=1))


@pytest.mark.parametrize("p", range(7))
def test_polynomial_chain_generates_polynomial_of_degree_p(p):
    """d0(k) = sum_j binom(k, j) d_j(0): integers, so the comparison is exact."""
    G = polynomial_chain(p)
    rng = np.random.default_rng(100 + p)
    d_init = rng.integers(-9, 10, size=p + 1).astype(float)
    d_init[-1] = 3.0  # leading coefficient nonzero: degree exactly p
    d = d_init.copy()
    seq = []
    for k in range(40):
        expected = sum(math.comb(k, j) * d_init[j] for j in range(p + 1))
        assert d[0] == expected
        seq.append(d[0])
        d = G @ d
    seq_arr = np.array(seq)
    # degree exactly p: the (p+1)-th forward difference vanishes, the p-th is the constant d_p(0)
    np.testing.assert_array_equal(np.diff(seq_arr, n=p), np.full(40 - p, d_init[-1]))
    np.testing.assert_array_equal(np.diff(seq_arr, n=p + 1), np.zeros(40 - p - 1))


# ----------------------------------------------------------------------------------------------------
# augmented model (58), (66)
# ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("Ts", SAMPLE_TIMES)
@pytest.mark.parametrize("p", range(6))
def test_augmented_model_block_structure(Ts, p):
    Af, Bf, Ef, Cf = flat_model(Ts)
    A, B, C = augmented_flat_model(Af, Bf, Ef, Cf, p)
    n = 2 + p + 1
    assert A.shape == (n, n) and B.shape == (n, 1) and C.shape == (1, n)
    np.testing.assert_array_equal(A[:2, :2], Af)
    np.testing.assert_array_equal(A[:2, 2], Ef)  # E_fd C_xi: only the d_0 column
    np.testing.assert_array_equal(A[:2, 3:], 0.0)
    np.testing.assert_array_equal(A[2:, :2], 0.0)
    np.testing.assert_array_equal(A[2:, 2:], polynomial_chain(p))
    np.testing.assert_array_equal(B[:2, 0], Bf)
    np.testing.assert_array_equal(B[2:], 0.0)
    np.testing.assert_array_equal(C, [[1.0, 0.0] + [0.0] * (p + 1)])
    sel = disturbance_selector(2, p)
    assert sel.shape == (n,) and sel[2] == 1.0 and sel.sum() == 1.0
    if p == 0:  # (58): [[A_fd, E_fd], [0, I]]
        np.testing.assert_array_equal(A, np.block([[Af, Ef[:, None]], [np.zeros((1, 2)), np.eye(1)]]))


def test_augmented_model_accepts_2d_flat_matrices():
    Af, Bf, Ef, Cf = flat_model(0.01)
    A1_, B1_, C1_ = augmented_flat_model(Af, Bf, Ef, Cf, 2)
    A2_, B2_, C2_ = augmented_flat_model(Af, Bf[:, None], Ef[:, None], Cf[None, :], 2)
    np.testing.assert_array_equal(A1_, A2_)
    np.testing.assert_array_equal(B1_, B2_)
    np.testing.assert_array_equal(C1_, C2_)


def test_augmented_model_reproduces_flat_model_driven_by_polynomial_disturbance():
    """Stepping (66) equals stepping (55) with xi(k) = d0(k) of the chain."""
    Ts, p = 0.01, 3
    Af, Bf, Ef, Cf = flat_model(Ts)
    A, B, C = augmented_flat_model(Af, Bf, Ef, Cf, p)
    d = np.array([100.0, 5.0, -0.3, 0.01])
    xa = np.concatenate([[0.2, -1.0], d])
    xf = xa[:2].copy()
    G = polynomial_chain(p)
    for k in range(200):
        u = math.sin(0.1 * k)
        xa = A @ xa + B[:, 0] * u
        xf = Af @ xf + Bf * u + Ef * d[0]
        d = G @ d
        np.testing.assert_allclose(xa[:2], xf, rtol=1e-12, atol=1e-12)
        assert (C @ xa)[0] == pytest.approx(xf[0], rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("Ts", SAMPLE_TIMES)
@pytest.mark.parametrize("p", range(6))
def test_augmented_model_is_observable(Ts, p):
    """Observability of (A, C) for p = 0..5.

    The raw observability matrix mixes columns of very different size (E_fd ~ 4e-7 at 1 ms), so its condition
    number (up to ~3e8 at p = 5, 1 ms) overstates the difficulty. Equilibrating its columns is a diagonal
    change of state coordinates, which leaves observability unchanged; the equilibrated matrix has condition
    number < 1e4 for every case here (measured: 5 at p = 0 up to 4.9e3 at p = 5), so full rank is unambiguous.
    The structural reason (PBH at the chain's eigenvalue 1) is that the DC gain from xi to y, 1/a0, is
    nonzero.
    """
    Af, Bf, Ef, Cf = flat_model(Ts)
    A, _, C = augmented_flat_model(Af, Bf, Ef, Cf, p)
    n = A.shape[0]
    Ob = np.vstack([C @ np.linalg.matrix_power(A, i) for i in range(n)])
    assert np.linalg.matrix_rank(Ob) == n
    Oe = Ob / np.linalg.norm(Ob, axis=0)
    s = np.linalg.svd(Oe, compute_uv=False)
    assert s[0] / s[-1] < 1e4
    # PBH at lambda = 1: C (I - A_fd)^-1 E_fd equals the continuous DC gain 1/a0
    dc = float(Cf @ np.linalg.solve(np.eye(2) - Af, Ef))
    assert dc == pytest.approx(1.0 / A0, rel=1e-8)


# ----------------------------------------------------------------------------------------------------
# covariances (74)-(75)
# ----------------------------------------------------------------------------------------------------
def test_scaled_covariances_reproduce_74_75_exactly():
    Qw, P0 = scaled_covariances(4)
    assert np.array_equal(Qw, np.diag([1e-8, 1e-8, 1e8, 1e6, 1e4, 1e2, 1e0]))
    assert np.array_equal(P0, np.diag([1e-4, 1e-4, 1e10, 1e8, 1e6, 1e4, 1e2]))


@pytest.mark.parametrize("p", range(7))
def test_scaled_covariances_pattern(p):
    Qw, P0 = scaled_covariances(p, flat=(1e-6, 2e-6), p_flat=(1.0, 3.0), q_lead=5.0, p_lead=7.0, step=0.1)
    n = 2 + p + 1
    assert Qw.shape == P0.shape == (n, n)
    np.testing.assert_array_equal(Qw, np.diag(np.diag(Qw)))
    np.testing.assert_allclose(np.diag(Qw), [1e-6, 2e-6] + [5.0 * 0.1**j for j in range(p + 1)], rtol=1e-14)
    np.testing.assert_allclose(np.diag(P0), [1.0, 3.0] + [7.0 * 0.1**j for j in range(p + 1)], rtol=1e-14)
    # q_steps: the ratios one by one, the last repeated; P0 keeps step
    Qw3, P03 = scaled_covariances(p, q_lead=5.0, p_lead=7.0, step=0.1, q_steps=(0.5, 0.01))
    expected = [5.0 * (0.5 if j >= 1 else 1.0) * 0.01 ** max(j - 1, 0) for j in range(p + 1)]
    np.testing.assert_allclose(np.diag(Qw3)[2:], expected, rtol=1e-14)
    np.testing.assert_array_equal(P03, scaled_covariances(p, q_lead=5.0, p_lead=7.0, step=0.1)[1])
    # non-decimal step goes through the plain formula
    Qw2, _ = scaled_covariances(p, step=0.3)
    np.testing.assert_allclose(np.diag(Qw2)[2:], [1e8 * 0.3**j for j in range(p + 1)], rtol=1e-14)


# ----------------------------------------------------------------------------------------------------
# steady-state gain
# ----------------------------------------------------------------------------------------------------
def _iterate_riccati(A, c, Qw, Rv, P0, tol=1e-14, max_iter=20000):
    """Independent reference: the time-varying recursion (70)-(72) iterated to a fixed point."""
    n = A.shape[0]
    P = P0.copy()
    for _ in range(max_iter):
        h = P @ c
        K = h / (c @ h + Rv)
        M = np.eye(n) - np.outer(K, c)
        P_new = A @ (M @ P @ M.T + Rv * np.outer(K, K)) @ A.T + Qw
        P_new = 0.5 * (P_new + P_new.T)
        if (
            np.max(np.abs(_scaled(P_new) - P / np.outer(np.sqrt(np.diag(P_new)), np.sqrt(np.diag(P_new)))))
            < tol
        ):
            return K, P_new
        P = P_new
    raise AssertionError("Riccati iteration did not converge")


@pytest.mark.parametrize("Ts", SAMPLE_TIMES)
@pytest.mark.parametrize("p", [0, 1, 4, 5])
def test_steady_state_gain_matches_riccati_iteration_and_dlqe(Ts, p):
    control = pytest.importorskip("control")
    Af, Bf, Ef, Cf = flat_model(Ts)
    A, _, C = augmented_flat_model(Af, Bf, Ef, Cf, p)
    Qw, P0 = scaled_covariances(p)
    K, P = steady_state_kalman(A, C, Qw, RV)
    c = C[0]
    # (i) independent: fixed point of the recursion, entries compared relative to their own scale
    K_it, P_it = _iterate_riccati(A, c, Qw, RV, P0)
    assert _max_rel(K, K_it) < 1e-9
    d = np.sqrt(np.diag(P))
    assert np.max(np.abs(P - P_it) / np.outer(d, d)) < 1e-9
    # (ii) python-control's dlqe returns the predictor-form gain L = A K and the a-priori covariance.
    # (Without slycot it calls the same SciPy DARE solver, so this checks the filter/predictor relation.)
    L, P_ctrl, E = control.dlqe(A, np.eye(A.shape[0]), C, Qw, RV)
    np.testing.assert_allclose(np.asarray(L).ravel(), A @ K, rtol=1e-9, atol=0.0)
    assert np.max(np.abs(P_ctrl - P) / np.outer(d, d)) < 1e-9
    # closed-loop observer A - L C = A (I - K C) is stable
    F = A @ (np.eye(A.shape[0]) - np.outer(K, c))
    rho = np.max(np.abs(np.linalg.eigvals(F)))
    assert rho < 0.96
    np.testing.assert_allclose(np.sort(np.abs(E)), np.sort(np.abs(np.linalg.eigvals(F))), rtol=1e-6)


def test_steady_state_kalman_raises_solver_error_when_undetectable():
    # unstable mode (eigenvalue 2) invisible in the output: no stabilising solution
    with pytest.raises(SolverError, match="Riccati"):
        steady_state_kalman(np.diag([2.0, 0.5]), [0.0, 1.0], np.eye(2), 1.0)


# ----------------------------------------------------------------------------------------------------
# the closed-form gain schedule
# ----------------------------------------------------------------------------------------------------
def _extended_precision_gains(A, c, Qw, Rv, P0, n):
    """K(0..n-1) of the Riccati difference equation in numpy's extended precision (80-bit on x86-64)."""
    ld = np.longdouble
    A, c, Q, P = (np.asarray(M, dtype=ld) for M in (A, c, Qw, P0))
    r = ld(Rv)
    out = np.empty((n, A.shape[0]), dtype=ld)
    for k in range(n):
        h = P @ c
        s = c @ h + r
        out[k] = h / s
        P = A @ (P - np.outer(h, h) / s) @ A.T + Q
        P = (P + P.T) / 2
    return out


# (Ts, p, Qw scale, P0 scale): the print (74)-(75) and a calibrated-like scaling at both sampling times
SCHEDULE_CASES = [(0.01, 4, 1.0, 1.0), (0.001, 4, 1.0, 1.0), (0.001, 4, 7e-10, 1e-5), (0.001, 0, 7e-10, 1e-5),
                  (0.01, 2, 1e-8, 1e-4)]


@pytest.mark.parametrize("Ts, p, q_scale, p_scale", SCHEDULE_CASES)
def test_gain_schedule_matches_the_recursion_and_an_extended_precision_recursion(Ts, p, q_scale, p_scale):
    """The closed form around the Riccati solution against the filter's own recursion (same freezing sample, gains
    within 1e-11 of each component's scale) and both against the recursion in extended precision: the closed form
    is as accurate as the float64 recursion (a few 1e-13 relative at worst)."""
    Af, Bf, Ef, Cf = flat_model(Ts)
    A, B, C = augmented_flat_model(Af, Bf, Ef, Cf, p)
    Qw, P0 = scaled_covariances(p)
    Qw, P0 = q_scale * Qw, p_scale * P0
    n = 6000
    kf = KalmanFilter(A, B, C, Qw, RV, P0, freeze_tol=1e-13)
    rec, rec_frozen = kf.gain_sequence(n)
    cf, cf_frozen = kf.gain_schedule(n)
    assert cf_frozen == rec_frozen
    assert cf.shape == rec.shape
    scale = np.max(np.abs(rec), axis=0)
    assert np.max(np.abs(cf - rec) / scale) < 1e-11
    if np.finfo(np.longdouble).eps < np.finfo(float).eps:
        m = min(cf.shape[0], 3000)
        exact = _extended_precision_gains(A, C[0], Qw, RV, P0, m)
        err_cf = float(np.max(np.abs(cf[:m] - exact) / scale))
        err_rec = float(np.max(np.abs(rec[:m] - exact) / scale))
        assert err_cf < max(10 * err_rec, 1e-14) and err_cf < 1e-12, (err_cf, err_rec)
    # without freezing: n gains, the same numbers
    full, frozen = kalman_gain_schedule(A, C, Qw, RV, P0, 700)
    assert frozen is None and full.shape == (700, A.shape[0])
    ref = KalmanFilter(A, B, C, Qw, RV, P0).gain_sequence(700)[0]
    assert np.max(np.abs(full - ref) / np.max(np.abs(ref), axis=0)) < 1e-11


def test_gain_schedule_with_the_papers_start_is_the_recursions():
    """first_update=False: gain 0 at k = 0 and the closed form from P(1|0), the same freezing sample."""
    Af, Bf, Ef, Cf = flat_model(0.001)
    A, B, C = augmented_flat_model(Af, Bf, Ef, Cf, 4)
    Qw, P0 = scaled_covariances(4)
    kf = KalmanFilter(A, B, C, 7e-10 * Qw, RV, 1e-5 * P0, freeze_tol=1e-13, first_update=False)
    rec, rec_frozen = kf.gain_sequence(4000)
    cf, cf_frozen = kf.gain_schedule(4000)
    assert cf_frozen == rec_frozen and cf.shape == rec.shape and not cf[0].any()
    assert np.max(np.abs(cf - rec) / np.max(np.abs(rec), axis=0)) < 1e-11
    assert kf.gain_schedule(1)[0].shape == (1, A.shape[0])


@pytest.mark.parametrize("kwargs", [{}, {"freeze_tol": 1e-13}, {"steady_state": True}, {"first_update": False},
                                    {"first_update": False, "freeze_tol": 1e-13}])
def test_filter_record_is_update_then_predict_over_the_record(kwargs):
    """x(k|k) of filter_record against the filter stepped by hand (update y(k), predict u(k)) from a nonzero x0, on
    data from the model with noise: equal to rounding; the filter itself is left at its reset state."""
    Af, Bf, Ef, Cf = flat_model(0.001)
    A, B, C = augmented_flat_model(Af, Bf, Ef, Cf, 2)
    Qw, P0 = scaled_covariances(2)
    x0 = np.array([0.5, -2.0, 100.0, 0.0, 0.0])
    kf = KalmanFilter(A, B, C, 7e-10 * Qw, RV, 1e-5 * P0, x0=x0, **kwargs)
    rng = np.random.default_rng(4)
    n = 3000
    u = 20.0 + rng.normal(0.0, 1.0, n)
    x = np.zeros(A.shape[0])
    x[2] = -4000.0
    y = np.empty(n)
    for k in range(n):
        y[k] = float(C[0] @ x) + rng.normal(0.0, 0.015)
        x = A @ x + B[:, 0] * u[k]
    got = kf.filter_record(u, y)
    assert not kf.frozen and np.array_equal(kf.x_filtered, x0)  # untouched
    ref = np.empty_like(got)
    for k in range(n):
        ref[k] = kf.update(y[k])
        kf.predict(u[k])
    scale = np.max(np.abs(ref), axis=0)
    assert np.max(np.abs(got - ref) / scale) < 1e-10
    fast = kf.filter_record(u, y, fast=True)  # the recursion as one banded solve (lti.varying_recursion)
    assert np.max(np.abs(fast - got) / scale) < 1e-12
    assert kf.filter_record([], []).shape == (0, A.shape[0]) == kf.filter_record([], [], fast=True).shape
    np.testing.assert_array_equal(kf.filter_record(u[:1], y[:1], fast=True), got[:1])
    with pytest.raises(ParameterError, match="same length"):
        kf.filter_record([1.0, 2.0], [1.0])


def test_gain_schedule_falls_back_to_the_recursion(monkeypatch):
    """No stabilising Riccati solution (an unstable mode the output does not see): the recursion's gains, bit for
    bit. And the soundness check can say no: with a zero residual tolerance it rejects the closed form."""
    A, C = np.diag([2.0, 0.5]), np.array([0.0, 1.0])
    kf = KalmanFilter(A, np.zeros(2), C, np.eye(2), 1.0, np.eye(2), freeze_tol=1e-13)
    gains, frozen = kf.gain_schedule(50)
    ref, ref_frozen = kf.gain_sequence(50)
    np.testing.assert_array_equal(gains, ref)
    assert frozen == ref_frozen
    Af, Bf, Ef, Cf = flat_model(0.01)
    A, B, C = augmented_flat_model(Af, Bf, Ef, Cf, 1)
    Qw, P0 = scaled_covariances(1)
    kf = KalmanFilter(A, B, C, Qw, RV, P0)
    import motorbench.estimation as estimation

    monkeypatch.setattr(estimation, "_SCHEDULE_RTOL", 0.0)
    np.testing.assert_array_equal(kf.gain_schedule(300)[0], kf.gain_sequence(300)[0])
    monkeypatch.undo()
    assert not np.array_equal(kf.gain_schedule(300)[0], kf.gain_sequence(300)[0])  # the closed form again


def test_gain_schedule_steady_state_and_bad_length():
    Af, Bf, Ef, Cf = flat_model(0.01)
    A, B, C = augmented_flat_model(Af, Bf, Ef, Cf, 1)
    Qw, P0 = scaled_covariances(1)
    kf = KalmanFilter(A, B, C, Qw, RV, P0, steady_state=True)
    gains, frozen = kf.gain_schedule(100)
    assert frozen == 0 and gains.shape == (1, A.shape[0])
    np.testing.assert_array_equal(gains[0], kf.gain)
    with pytest.raises(ParameterError, match="n >= 1"):
        kalman_gain_schedule(A, C, Qw, RV, P0, 0)


# ----------------------------------------------------------------------------------------------------
# Kalman filter mechanics
# ----------------------------------------------------------------------------------------------------
def _small_filter(**kw):
    rng = np.random.default_rng(7)
    A = np.array([[0.9, 0.1, 0.0], [0.0, 0.8, 0.2], [0.0, 0.0, 1.0]])
    B = np.array([0.0, 1.0, 0.0])
    C = np.array([1.0, 0.0, 0.0])
    G = rng.normal(size=(3, 3))
    Qw = 0.01 * G @ G.T
    P0 = np.diag([1.0, 2.0, 3.0])
    return KalmanFilter(A, B, C, Qw, 0.1, P0, **kw), (A, B, C, Qw, 0.1, P0)


def test_one_step_matches_textbook_equations():
    kf, (A, B, C, Qw, Rv, P0) = _small_filter(x0=np.array([0.5, -0.2, 1.0]))
    x_pred = np.array([0.5, -0.2, 1.0])
    P = P0.copy()
    for k, (y, u) in enumerate([(1.0, 0.3), (0.7, -0.1), (0.2, 0.0), (-0.4, 1.0)]):
        S = C @ P @ C + Rv
        K = P @ C / S
        x_f = x_pred + K * (y - C @ x_pred)
        P_f = P - np.outer(K, C @ P)  # (72), equal to Joseph form in exact arithmetic
        out = kf.update(y)
        np.testing.assert_allclose(out, x_f, rtol=1e-13, atol=1e-15, err_msg=f"step {k}")
        np.testing.assert_allclose(kf.gain, K, rtol=1e-13)
        np.testing.assert_allclose(kf.P_filtered, P_f, rtol=1e-12, atol=1e-15)
        kf.predict(u)
        x_pred = A @ x_f + B * u
        P = A @ P_f @ A.T + Qw
        np.testing.assert_allclose(kf.x_predicted, x_pred, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(kf.P_predicted, P, rtol=1e-12, atol=1e-15)


def test_initial_state_reset_and_copies():
    kf, (_, _, _, _, _, P0) = _small_filter()
    np.testing.assert_array_equal(kf.x_predicted, 0.0)  # xhat(0) = 0
    np.testing.assert_array_equal(kf.P_predicted, P0)
    first = kf.update(1.0)
    first_copy = first.copy()
    first[:] = 99.0  # the returned array is a copy
    np.testing.assert_array_equal(kf.x_filtered, first_copy)
    kf.predict(0.5)
    kf.update(0.3)
    kf.reset()
    np.testing.assert_array_equal(kf.x_predicted, 0.0)
    np.testing.assert_array_equal(kf.P_predicted, P0)
    np.testing.assert_allclose(kf.update(1.0), first_copy, rtol=0, atol=0)


def test_steady_state_mode_uses_riccati_gain_and_fixed_covariance():
    kf_ss, args = _small_filter(steady_state=True)
    A, _, C, Qw, Rv, _ = args
    K, P = steady_state_kalman(A, C, Qw, Rv)
    np.testing.assert_array_equal(kf_ss.gain, K)
    kf_tv, _ = _small_filter()
    rng = np.random.default_rng(3)
    for _ in range(400):
        y, u = rng.normal(), rng.normal()
        x_ss = kf_ss.update(y)
        x_tv = kf_tv.update(y)
        kf_ss.predict(u)
        kf_tv.predict(u)
    np.testing.assert_array_equal(kf_ss.gain, K)
    np.testing.assert_array_equal(kf_ss.P_predicted, P)
    # the time-varying filter has converged to the same gain, so the estimates agree
    np.testing.assert_allclose(kf_tv.gain, K, rtol=1e-10)
    np.testing.assert_allclose(x_tv, x_ss, rtol=1e-8, atol=1e-10)


# ----------------------------------------------------------------------------------------------------
# the paper's tuning (74)-(75): long runs at both sampling times
# ----------------------------------------------------------------------------------------------------
def _simulate_flat(Ts, n_steps, xi, seed):
    """Flat model (55) with xi entering through E_fd, input u(k) = 10 + 5 sin(pi t) V, noisy measurement."""
    Af, Bf, Ef, Cf = flat_model(Ts)
    rng = np.random.default_rng(seed)
    t = np.arange(n_steps) * Ts
    u = 10.0 + 5.0 * np.sin(np.pi * t)
    x = np.zeros(2)
    y = np.empty(n_steps)
    for k in range(n_steps):
        y[k] = Cf @ x
        x = Af @ x + Bf * u[k] + Ef * xi[k]
    return u, y + rng.normal(0.0, math.sqrt(RV), n_steps)


@pytest.mark.parametrize("Ts", SAMPLE_TIMES)
def test_paper_tuning_full_run_covariance_stays_pd_and_gain_converges(Ts):
    """p = 4 with (74)-(75) for 50 s. Tolerances: every P(k|k) and P(k+1|k) exactly symmetric, its diagonally
    scaled (correlation) form Cholesky-factorisable with min eigenvalue > 1e-5 (measured: 6.0e-5 at 10 ms and
    4.8e-3 at 1 ms, both for P(1|0) right after the first correction with the huge P0; 0.014 and 0.041 in
    steady state, i.e. the scaled Riccati solution has condition number ~300 and ~110); the gain's largest
    componentwise relative deviation from the Riccati gain below 1e-6 within 1000 samples and below 1e-9 at
    the end; P(k+1|k) within 1e-9 (scaled) of the Riccati solution at the end. Measured: 1e-6 is reached after
    ~146 samples at both Ts (1.46 s at 10 ms, 0.146 s at 1 ms), 1e-9 after ~200.
    """
    p = 4
    n_steps = FULL_RUN[Ts]
    Af, Bf, Ef, Cf = flat_model(Ts)
    A, B, C = augmented_flat_model(Af, Bf, Ef, Cf, p)
    Qw, P0 = scaled_covariances(p)
    K_ss, P_ss = steady_state_kalman(A, C, Qw, RV)
    kf = KalmanFilter(A, B, C, Qw, RV, P0, label="MPC_p")
    u, y = _simulate_flat(Ts, n_steps, np.full(n_steps, 5.0 * XI_PER_NM), seed=11)
    rel_gain_err = np.empty(n_steps)
    min_eig = np.inf
    for k in range(n_steps):
        x = kf.update(y[k])
        kf.predict(u[k])
        rel_gain_err[k] = _max_rel(kf.gain, K_ss)
        for P in (kf.P_filtered, kf.P_predicted):
            assert np.array_equal(P, P.T), f"asymmetric covariance at k={k}"
            S = _scaled(P)
            np.linalg.cholesky(S)  # raises LinAlgError if not positive definite
            min_eig = min(min_eig, float(np.linalg.eigvalsh(S)[0]))
    assert np.all(np.isfinite(x))
    assert min_eig > 1e-5
    above = np.nonzero(rel_gain_err > 1e-6)[0]
    settle = int(above[-1]) + 1 if above.size else 0
    print(
        f"Ts={Ts}: gain within 1e-6 after {settle} samples ({settle * Ts:.3f} s); "
        f"final {rel_gain_err[-1]:.2e}; min scaled eigenvalue {min_eig:.3g}"
    )
    assert settle < 1000
    assert rel_gain_err[-1] < 1e-9
    d = np.sqrt(np.diag(P_ss))
    assert np.max(np.abs(kf.P_predicted - P_ss) / np.outer(d, d)) < 1e-9


def test_psd_check_is_scale_aware():
    """A rank-one PSD matrix spanning 1e-8..1e8 is accepted; an indefinite one of the same scale is rejected
    although its most negative eigenvalue (-2e-12) is far below eps * ||Q|| (2e-8), where a global eigenvalue
    tolerance would accept it."""
    A, B, C, P0 = np.eye(2), [0.0, 1.0], [1.0, 0.0], np.eye(2)
    KalmanFilter(A, B, C, [[1e-8, 1.0], [1.0, 1e8]], 1.0, P0)
    bad = np.array([[1e-8, 1.0001], [1.0001, 1e8]])
    assert np.linalg.eigvalsh(bad)[0] > -np.finfo(float).eps * 1e8
    with pytest.raises(ParameterError, match=r"Qw must be a 2x2 symmetric positive semidefinite matrix"):
        KalmanFilter(A, B, C, bad, 1.0, P0)


# ----------------------------------------------------------------------------------------------------
# disturbance estimation on the flat model
# ----------------------------------------------------------------------------------------------------
def _noise_stats(Ts, p, window):
    """Exact statistics of the steady-state estimation error e(k) = xi(k) - xi_hat(k|k) due to measurement
    noise.

    e = sum_j h_j v(k - j) with h_0 = -K_d0, h_j = -sel (I - K C) F^(j-1) A K, F = A (I - K C). Returns the
    stationary std of e, the std of the mean of e over `window` consecutive samples, and the ramp lag per unit
    slope, sel (I - K C) (I - F)^-1 e_d0 (the error for xi(k) = xi0 + r k is r times this, zero for p >= 1).
    """
    Af, Bf, Ef, Cf = flat_model(Ts)
    A, _, C = augmented_flat_model(Af, Bf, Ef, Cf, p)
    Qw, _ = scaled_covariances(p)
    K, _ = steady_state_kalman(A, C, Qw, RV)
    n = A.shape[0]
    sel = disturbance_selector(2, p)
    IKC = np.eye(n) - np.outer(K, C[0])
    F = A @ IKC
    h = np.empty(3000)
    h[0] = -sel @ K
    v = A @ K
    for j in range(1, h.size):
        h[j] = -sel @ (IKC @ v)
        v = F @ v
    std_e = math.sqrt(RV * float(h @ h))
    w = np.convolve(h, np.ones(window)) / window
    std_mean = math.sqrt(RV * float(w @ w))
    lag = float(sel @ IKC @ np.linalg.solve(np.eye(n) - F, sel))
    return std_e, std_mean, lag


def _estimate(Ts, p, xi, seed):
    n_steps = xi.size
    Af, Bf, Ef, Cf = flat_model(Ts)
    A, B, C = augmented_flat_model(Af, Bf, Ef, Cf, p)
    Qw, P0 = scaled_covariances(p)
    kf = KalmanFilter(A, B, C, Qw, RV, P0)
    sel = disturbance_selector(2, p)
    u, y = _simulate_flat(Ts, n_steps, xi, seed)
    xi_hat = np.empty(n_steps)
    for k in range(n_steps):
        xi_hat[k] = sel @ kf.update(y[k])
        kf.predict(u[k])
    return xi_hat


N_DIST = {0.01: 5000, 0.001: 20000}
BURN_IN = 500  # samples; the gain has converged to 1e-9 after ~200


@pytest.mark.parametrize("Ts", SAMPLE_TIMES)
@pytest.mark.parametrize("p", [0, 4])
def test_constant_disturbance_is_estimated_without_bias(Ts, p):
    """xi = 5 N m * R/(J_e L) ~ 2216 rad/s^3. After the burn-in: |mean error| < 5 std of the window mean
    (a few rad/s^3, < 2 % of xi) and the error spread within 10 % of the predicted noise-only std."""
    xi0 = 5.0 * XI_PER_NM
    xi = np.full(N_DIST[Ts], xi0)
    xi_hat = _estimate(Ts, p, xi, seed=21 + p)
    err = (xi - xi_hat)[BURN_IN:]
    std_e, std_mean, _ = _noise_stats(Ts, p, err.size)
    assert abs(err.mean()) < 5.0 * std_mean
    assert 5.0 * std_mean < 0.02 * xi0
    assert err.std() == pytest.approx(std_e, rel=0.10)


XI_SLOPE = 2.0e4  # rad/s^3 per second (~45 N m/s of load torque): large enough to make the p = 0 lag visible


@pytest.mark.parametrize("Ts", SAMPLE_TIMES)
@pytest.mark.parametrize("p", [0, 1, 2, 4])
def test_ramp_disturbance_lag_only_for_order_zero(Ts, p):
    """xi(k) = -1000 + r k with r = XI_SLOPE * Ts. For p = 0 the steady-state error is the predicted lag r * L
    (L ~ 1.06 samples at 10 ms, 2.6 at 1 ms: the filtered xi_hat(k|k) of the integrator model trails by
    about one sample because xi(k) first shows in y(k+1)), and the lag exceeds 10 std of the window mean.
    For p >= 1 the predicted lag is zero and |mean error| < 5 std of the window mean."""
    n_steps = N_DIST[Ts]
    r = XI_SLOPE * Ts
    xi = -1000.0 + r * np.arange(n_steps)
    xi_hat = _estimate(Ts, p, xi, seed=31 + p)
    err = (xi - xi_hat)[BURN_IN:]
    std_e, std_mean, lag = _noise_stats(Ts, p, err.size)
    expected = r * lag
    if p == 0:
        assert expected > 10.0 * std_mean
        assert lag > 1.0
    else:
        assert abs(lag) < 1e-9
    assert abs(err.mean() - expected) < 5.0 * std_mean
    assert err.std() == pytest.approx(std_e, rel=0.10)


@pytest.mark.parametrize("Ts", SAMPLE_TIMES)
def test_paper_tuning_noise_level_and_bandwidth_of_disturbance_estimate(Ts):
    """Record of what the printed tuning (74)-(75), p = 4, does to xi_hat (regression values, 5 %):

    - noise: std of xi_hat from the measurement noise alone ~3.0e3 rad/s^3 at 10 ms, ~1.31e4 at 1 ms, i.e.
      ~6.8 N m and ~30 N m of equivalent constant load torque (divide by R/(J_e L) ~ 443);
    - observer poles: Qw is per sample, so the poles in z are nearly the same at both Ts (slowest
      |z| = 0.943, 0.0587 / Ts rad/s) and every rate in rad/s is ten times higher at 1 ms;
    - bandwidth of xi -> xi_hat (plant + filter, noise-free): at 10 ms the gain never falls below -3 dB up to
      Nyquist (peak ~1.34 near 75 rad/s); at 1 ms it peaks at ~1.81 near 370 rad/s and crosses -3 dB near
      1.07e3 rad/s (~170 Hz).
    """
    p = 4
    std_e, _, _ = _noise_stats(Ts, p, 1000)
    assert std_e == pytest.approx({0.01: 3.0e3, 0.001: 1.31e4}[Ts], rel=0.05)
    Af, Bf, Ef, Cf = flat_model(Ts)
    A, _, C = augmented_flat_model(Af, Bf, Ef, Cf, p)
    Qw, _ = scaled_covariances(p)
    K, _ = steady_state_kalman(A, C, Qw, RV)
    n = A.shape[0]
    IKC = np.eye(n) - np.outer(K, C[0])
    z = np.linalg.eigvals(A @ IKC)
    slowest = float(np.min(-np.log(np.abs(z)))) / Ts  # rad/s
    assert slowest == pytest.approx(0.0587 / Ts, rel=0.05)
    # joint (plant, predicted estimate) system driven by xi; output xi_hat(k|k)
    sel = disturbance_selector(2, p)
    KC = np.outer(K, Cf)
    Acl = np.block([[Af, np.zeros((2, n))], [A @ KC, A @ IKC]])
    Bcl = np.concatenate([Ef, np.zeros(n)])
    Ccl = np.concatenate([sel @ KC, sel @ IKC])
    w = np.logspace(-1, np.log10(np.pi / Ts), 2000)
    mag = np.abs([Ccl @ np.linalg.solve(np.exp(1j * wi * Ts) * np.eye(n + 2) - Acl, Bcl) for wi in w])
    assert mag[0] == pytest.approx(1.0, abs=1e-6)  # unbiased at DC
    below = np.nonzero(mag < math.sqrt(0.5))[0]
    bw = float(w[below[0]]) if below.size else math.inf
    print(
        f"Ts={Ts}: std(xi_hat) {std_e:.3g} rad/s^3 = {std_e / XI_PER_NM:.3g} N m; slowest pole {slowest:.3g} "
        f"rad/s; peak gain {mag.max():.3g} at {w[mag.argmax()]:.3g} rad/s; -3 dB at {bw:.3g} rad/s"
    )
    if Ts == 0.01:
        assert bw == math.inf
        assert mag.max() == pytest.approx(1.34, rel=0.05)
    else:
        assert bw == pytest.approx(1.07e3, rel=0.05)
        assert mag.max() == pytest.approx(1.81, rel=0.05)


# ----------------------------------------------------------------------------------------------------
# bad inputs
# ----------------------------------------------------------------------------------------------------
def _args7():
    Af, Bf, Ef, Cf = flat_model(0.01)
    A, B, C = augmented_flat_model(Af, Bf, Ef, Cf, 4)
    Qw, P0 = scaled_covariances(4)
    return dict(A=A, B=B, C=C, Qw=Qw, Rv=RV, P0=P0)


@pytest.mark.parametrize(
    ("change", "pattern"),
    [
        (
            {"Qw": np.eye(3)},
            r"^MPC_p: Qw must be a 7x7 symmetric positive semidefinite matrix.*got shape \(3, 3\)$",
        ),
        ({"Qw": -np.eye(7)}, r"^MPC_p: Qw must be .* negative diagonal entry"),
        ({"Qw": np.eye(7) + np.triu(np.ones((7, 7)), 1) * 0.1}, r"^MPC_p: Qw must be .*asymmetry"),
        ({"Qw": np.eye(7) + 2.0 * (np.ones((7, 7)) - np.eye(7))}, r"^MPC_p: Qw must be .*min eigenvalue"),
        ({"Qw": np.full(7, np.nan)}, r"^MPC_p: Qw must be .*non-finite"),
        ({"P0": np.zeros(7)}, r"^MPC_p: P0 must be a 7x7 symmetric positive definite matrix"),
        (
            {"P0": np.ones((7, 7))},
            r"^MPC_p: P0 must be a 7x7 symmetric positive definite matrix.*min eigenvalue",
        ),
        ({"P0": np.ones(6)}, r"^MPC_p: P0 must be .*got shape \(6,\)"),
        ({"Rv": 0.0}, r"^MPC_p: Rv must be a finite scalar > 0"),
        ({"Rv": -1.0}, r"^MPC_p: Rv must be a finite scalar > 0"),
        ({"Rv": np.inf}, r"^MPC_p: Rv must be a finite scalar > 0"),
        ({"Rv": [1.0, 2.0]}, r"^MPC_p: Rv must be a finite scalar > 0 .*shape \(2,\)"),
        ({"A": np.ones((7, 6))}, r"^MPC_p: A must be a non-empty square matrix, got shape \(7, 6\)"),
        ({"A": np.full((7, 7), np.nan)}, r"^MPC_p: A must have finite entries"),
        ({"B": np.ones(6)}, r"^MPC_p: B must be a single-input column with 7 entries"),
        ({"C": np.ones((2, 7))}, r"^MPC_p: C must be a single-output row with 7 entries"),
    ],
)
def test_kalman_filter_rejects_bad_inputs(change, pattern):
    args = _args7()
    args.update(change)
    with pytest.raises(ParameterError, match=pattern):
        KalmanFilter(args["A"], args["B"], args["C"], args["Qw"], args["Rv"], args["P0"], label="MPC_p")


def test_kalman_filter_rejects_bad_x0_and_label():
    args = _args7()
    with pytest.raises(ParameterError, match=r"^x0 must be an initial state with 7 entries"):
        KalmanFilter(**args, x0=np.zeros(3))
    with pytest.raises(ParameterError, match=r"label must be a string"):
        KalmanFilter(**args, label=3)


def test_messages_without_label_have_no_prefix():
    args = _args7()
    args["Rv"] = 0.0
    with pytest.raises(ParameterError, match=r"^Rv must be a finite scalar > 0"):
        KalmanFilter(**args)


def test_diagonal_vectors_are_accepted():
    args = _args7()
    kf_vec = KalmanFilter(
        args["A"], args["B"], args["C"], np.diag(args["Qw"]), args["Rv"], np.diag(args["P0"])
    )
    kf_mat = KalmanFilter(**args)
    np.testing.assert_array_equal(kf_vec.P_predicted, kf_mat.P_predicted)
    for y in (0.1, 0.2, 0.3):
        np.testing.assert_array_equal(kf_vec.update(y), kf_mat.update(y))
        kf_vec.predict(1.0)
        kf_mat.predict(1.0)


@pytest.mark.parametrize("order", [-1, 1.5, True, "2", None])
def test_order_must_be_nonnegative_integer(order):
    with pytest.raises(ParameterError, match=r"order must be an integer >= 0"):
        polynomial_chain(order)
    with pytest.raises(ParameterError, match=r"order must be an integer >= 0"):
        scaled_covariances(order)
    Af, Bf, Ef, Cf = flat_model(0.01)
    with pytest.raises(ParameterError, match=r"order must be an integer >= 0"):
        augmented_flat_model(Af, Bf, Ef, Cf, order)


def test_numpy_integer_order_is_accepted():
    np.testing.assert_array_equal(polynomial_chain(np.int64(2)), polynomial_chain(2))


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"step": 0.0}, r"step must be a finite number > 0"),
        ({"q_lead": -1.0}, r"q_lead must be a finite number > 0"),
        ({"p_lead": np.nan}, r"p_lead must be a finite number > 0"),
        ({"flat": (-1e-8, 1e-8)}, r"flat must be a non-empty sequence of finite values >= 0"),
        ({"p_flat": (1e-4,)}, r"p_flat must be a sequence of 2 finite values > 0"),
        ({"p_flat": (0.0, 1e-4)}, r"p_flat must be a sequence of 2 finite values > 0"),
        ({"q_steps": ()}, r"q_steps must be a non-empty sequence of finite values > 0"),
        ({"q_steps": (0.3, -1.0)}, r"q_steps must be a non-empty sequence of finite values > 0"),
    ],
)
def test_scaled_covariances_rejects_bad_parameters(kwargs, pattern):
    with pytest.raises(ParameterError, match=pattern):
        scaled_covariances(4, **kwargs)


def test_augmented_model_and_selector_reject_bad_shapes():
    Af, Bf, Ef, Cf = flat_model(0.01)
    with pytest.raises(ParameterError, match=r"E_fd must be a single-disturbance column with 2 entries"):
        augmented_flat_model(Af, Bf, np.ones(3), Cf, 1)
    with pytest.raises(ParameterError, match=r"A_fd must be a non-empty square matrix"):
        augmented_flat_model(np.ones((2, 3)), Bf, Ef, Cf, 1)
    with pytest.raises(ParameterError, match=r"n_flat must be an integer >= 1"):
        disturbance_selector(0, 2)
