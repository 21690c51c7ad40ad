"""Tests of motorbench.qp: condensed prediction (27), the tracking QP's H and g, the exact fast path, PIQP's
accuracy against exact active-set solvers, the fallback and input checking."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from motorbench.errors import ParameterError
from motorbench.kkt import KKT_EXACT, check_box_kkt, check_kkt
from motorbench.qp import QPSolution, TrackingQP, condense

from .conftest import quadprog_box

U_MAX = 48.0

# Tolerances the tests state (PIQP with TrackingQP's default tolerances; see the module docstring's study).
TOL_U0 = 1e-6  # applied input u[0] vs an exact solver, V
TOL_PLAN = 1e-4  # whole plan vs an exact solver, V (the far end of the plan is the least determined part)


# ----------------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------------
def motor_model(Ts: float = 0.01, p: int = 4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """2-state flat DC-motor model with a polynomial disturbance chain of order p, exact ZOH via expm."""
    Ac = np.array([[0.0, 1.0], [-33137.0, -1066.5]])
    Bc = np.array([0.0, 4533.0])
    Ec = np.array([0.0, 1.0])
    M = np.zeros((4, 4))
    M[:2, :2] = Ac
    M[:2, 2] = Bc
    M[:2, 3] = Ec
    F = scipy.linalg.expm(M * Ts)
    Ad, Bd, Ed = F[:2, :2], F[:2, 2], F[:2, 3]
    m = p + 1
    gamma = np.eye(m) + np.eye(m, k=1)  # d_j(k+1) = d_j + d_{j+1}, d_p(k+1) = d_p
    n = 2 + m
    A = np.zeros((n, n))
    A[:2, :2] = Ad
    A[:2, 2] = Ed  # Ed * C_xi with C_xi = [1, 0, ..., 0]: xi = d0
    A[2:, 2:] = gamma
    B = np.zeros(n)
    B[:2] = Bd
    C = np.zeros(n)
    C[0] = 1.0
    return A, B, C


def simulate_outputs(A, B, C, x0, U):
    """y(k+1) .. y(k+N) by explicit simulation."""
    x = np.array(x0, dtype=float)
    ys = []
    for u in U:
        x = A @ x + B * u
        ys.append(C @ x)
    return np.array(ys)


def cost(A, B, C, x0, U, r, ustar, u_prev, qy, qu, qdu):
    """J(U) of the brief, evaluated term by term from a simulation (independent of condense/H/g)."""
    y = simulate_outputs(A, B, C, x0, U)
    du = np.diff(np.r_[u_prev, U])
    return qy * np.sum((y - r) ** 2) + qu * np.sum((U - ustar) ** 2) + qdu * np.sum(du**2)


def daqp_box(H, g, lo, hi):
    daqp = pytest.importorskip("daqp")
    N = g.size
    x, _, exitflag, _ = daqp.solve(
        np.ascontiguousarray(H), g, np.zeros((0, N)), np.full(N, hi), np.full(N, lo)
    )
    assert exitflag >= 1
    return x


def kkt_residuals(H, g, u, lo, hi):
    """Box-QP KKT check with the multiplier estimate w = H u + g = z_l - z_u (z_l, z_u >= 0).

    Returns (primal infeasibility, max |w| on the entries farther than TOL_PLAN from both bounds, where the
    multipliers must vanish, and the max complementarity product z_l (u - lo), z_u (hi - u)). Non-circular:
    a non-optimal u has an entry with w != 0 away from its bound, which shows in the complementarity product.
    """
    w = H @ u + g
    z_l = np.maximum(w, 0.0)
    z_u = np.maximum(-w, 0.0)
    infeas = max(0.0, float(np.max(lo - u)), float(np.max(u - hi)))
    free = (u > lo + TOL_PLAN) & (u < hi - TOL_PLAN)
    stat = float(np.max(np.abs(w[free]))) if free.any() else 0.0
    comp = float(max(np.max(z_l * (u - lo)), np.max(z_u * (hi - u))))
    return infeas, stat, comp


def bezier(x: float) -> float:
    x = min(max(x, 0.0), 1.0)
    return x**5 * (252 - 1050 * x + 1800 * x**2 - 1575 * x**3 + 700 * x**4 - 126 * x**5)


def closed_loop_sequence(qp: TrackingQP, A, B, steps: int = 500, seed: int = 3):
    """Record (x0, r) of a closed loop driven by ``qp``: Bezier speed transitions, some fast ones up to
    6.9 rad/s (beyond the ~6.58 rad/s reachable at 48 V) and some slow small ones, under a sinusoidal
    generalised disturbance xi (about 1 V equivalent, period 6 s) whose derivatives fill the disturbance
    states."""
    rng = np.random.default_rng(seed)
    N = qp.horizon
    # (start step, level, transition length in steps)
    segs = [(0, 0.0, 1), (20, 3.0, 40), (200, 6.9, 5), (260, 2.0, 30), (380, -6.9, 4), (420, -1.0, 40)]

    def ref(k: int) -> float:
        v = 0.0
        for k0, level, length in segs:
            if k >= k0:
                v_prev = v
                v = v_prev + (level - v_prev) * bezier((k - k0) / length)
        return v

    w = 2 * np.pi / 6.0 * 0.01  # rad per step
    amp = 4533.0 * 1.0
    x = np.zeros(A.shape[0])
    recs = []
    for k in range(steps):
        r = np.array([ref(k + i + 1) for i in range(N)])
        x0 = x.copy()
        x0[2:5] = [amp * np.sin(w * k), amp * w * np.cos(w * k), -amp * w**2 * np.sin(w * k)]
        x0[:2] += rng.normal(0.0, [1e-3, 0.1])
        recs.append((x0, r))
        x = A @ x0 + B * qp.solve(x0, r, 0.0).u[0]
    return recs


@pytest.fixture(scope="module")
def motor():
    return motor_model()


@pytest.fixture(scope="module")
def motor_qp(motor):
    A, B, C = motor
    return TrackingQP(A, B, C, horizon=100, qy=1e5, qu=1.0, u_min=-U_MAX, u_max=U_MAX)


@pytest.fixture(scope="module")
def motor_qp_piqp(motor):
    A, B, C = motor
    return TrackingQP(A, B, C, horizon=100, qy=1e5, qu=1.0, u_min=-U_MAX, u_max=U_MAX, fast_path=False)


@pytest.fixture(scope="module")
def motor_qp_direct(motor):
    """qp_solver: piqp_direct, PIQP (polished) on every step the fast path does not settle."""
    A, B, C = motor
    return TrackingQP(A, B, C, horizon=100, qy=1e5, qu=1.0, u_min=-U_MAX, u_max=U_MAX, constrained="piqp_direct")


@pytest.fixture(scope="module")
def sequence(motor, motor_qp):
    A, B, _ = motor
    return closed_loop_sequence(motor_qp, A, B)


# ----------------------------------------------------------------------------------------------------
# condense (27)
# ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("n, N, seed", [(3, 1, 0), (3, 17, 1), (5, 40, 2), (9, 60, 3)])
def test_condense_matches_simulation(n, N, seed):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    A *= 0.95 / max(abs(np.linalg.eigvals(A)))
    B = rng.normal(size=(n, 1))
    C = rng.normal(size=(1, n))
    phi, psi = condense(A, B, C, N)
    assert phi.shape == (N, n) and psi.shape == (N, N)
    assert np.array_equal(psi, np.tril(psi))
    for _ in range(3):
        x0 = rng.normal(size=n)
        U = rng.normal(size=N)
        y = simulate_outputs(A, B.ravel(), C.ravel(), x0, U)
        np.testing.assert_allclose(phi @ x0 + psi @ U, y, rtol=1e-10, atol=1e-12)
    # Toeplitz: each diagonal is constant (the Markov parameter C A^m B)
    for m in range(N):
        diag = np.diagonal(psi, -m)
        np.testing.assert_allclose(diag, diag[0], rtol=1e-12, atol=1e-15)


# ----------------------------------------------------------------------------------------------------
# H and g
# ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("qy, qu, qdu", [(1.0, 0.5, 0.0), (3.0, 0.1, 2.0), (0.0, 1.0, 1.0), (1e5, 1.0, 0.0)])
def test_hessian_gradient_reproduce_cost_differences(qy, qu, qdu):
    rng = np.random.default_rng(11)
    n, N = 4, 25
    A = rng.normal(size=(n, n))
    A *= 0.9 / max(abs(np.linalg.eigvals(A)))
    B, C = rng.normal(size=n), rng.normal(size=n)
    qp = TrackingQP(A, B, C, horizon=N, qy=qy, qu=qu, qdu=qdu, u_min=-5.0, u_max=5.0)
    H = qp.hessian
    np.testing.assert_allclose(H, H.T, rtol=0, atol=0)
    x0, r, ustar, u_prev = rng.normal(size=n), rng.normal(size=N), rng.normal(size=N), 0.7
    g = qp.gradient(x0, r, ustar, u_prev)

    def quad(U):
        return 0.5 * U @ H @ U + g @ U

    for _ in range(5):
        U1, U2 = rng.normal(size=N), rng.normal(size=N)
        dJ = cost(A, B, C, x0, U1, r, ustar, u_prev, qy, qu, qdu) - cost(
            A, B, C, x0, U2, r, ustar, u_prev, qy, qu, qdu
        )
        assert quad(U1) - quad(U2) == pytest.approx(dJ, rel=1e-9, abs=1e-9 * max(1.0, qy))


def test_unconstrained_is_stationary_and_affine_gains(motor, motor_qp):
    rng = np.random.default_rng(5)
    N = motor_qp.horizon
    for _ in range(5):
        x0 = rng.normal(size=7) * [1, 10, 1e3, 10, 0.1, 0.01, 0.001]
        r = rng.uniform(-3, 3, size=N)
        U = motor_qp.unconstrained(x0, r, 0.3)
        g = motor_qp.gradient(x0, r, 0.3)
        np.testing.assert_allclose(motor_qp.hessian @ U, -g, rtol=0, atol=1e-9 * max(1.0, np.abs(g).max()))
        np.testing.assert_allclose(U, np.linalg.solve(motor_qp.hessian, -g), rtol=0, atol=1e-9)


def test_scalar_and_vector_ustar_agree(motor_qp):
    N = motor_qp.horizon
    x0 = np.r_[1.0, 0.0, 100.0, 0, 0, 0, 0]
    r = np.full(N, 1.5)
    np.testing.assert_allclose(
        motor_qp.unconstrained(x0, r, 2.0), motor_qp.unconstrained(x0, r, np.full(N, 2.0))
    )
    np.testing.assert_allclose(motor_qp.gradient(x0, r, 2.0), motor_qp.gradient(x0, r, np.full(N, 2.0)))


def test_qdu_uses_u_prev():
    rng = np.random.default_rng(2)
    n, N = 3, 10
    A = np.diag([0.9, 0.5, 0.2])
    B, C = rng.normal(size=n), rng.normal(size=n)
    qp = TrackingQP(A, B, C, horizon=N, qy=1.0, qu=0.1, qdu=5.0, u_min=-100.0, u_max=100.0)
    x0, r = rng.normal(size=n), rng.normal(size=N)
    g0, g1 = qp.gradient(x0, r, 0.0, 0.0), qp.gradient(x0, r, 0.0, 1.0)
    expected = np.zeros(N)
    expected[0] = -2 * 5.0
    np.testing.assert_allclose(g1 - g0, expected, rtol=1e-12)


# ----------------------------------------------------------------------------------------------------
# fast path
# ----------------------------------------------------------------------------------------------------
def test_fast_path_equals_piqp_when_no_bound_active(motor_qp, motor_qp_piqp, sequence):
    """When U_unc is interior: it satisfies KKT with zero multipliers (hence is THE optimum of the strictly
    convex QP), and PIQP, forced by fast_path=False, finds the same plan."""
    H = motor_qp.hessian
    n_checked = 0
    for x0, r in sequence:
        fast = motor_qp.solve(x0, r, 0.0)
        if fast.status != "fast_path":
            continue
        n_checked += 1
        assert not fast.fallback and fast.iterations == 0
        u = fast.u
        g = motor_qp.gradient(x0, r, 0.0)
        # structural proof: stationarity with zero multipliers, strict primal feasibility
        assert np.max(np.abs(H @ u + g)) <= 1e-9 * max(1.0, np.abs(g).max())
        assert np.all(u > -U_MAX) and np.all(u < U_MAX)
        piqp_sol = motor_qp_piqp.solve(x0, r, 0.0)
        assert piqp_sol.status == "solved"
        assert abs(piqp_sol.u[0] - u[0]) <= TOL_U0
        assert np.max(np.abs(piqp_sol.u - u)) <= TOL_PLAN
    assert n_checked >= 30, f"sequence has only {n_checked} unconstrained QPs"


def test_interior_minimiser_is_optimal_against_feasible_perturbations():
    rng = np.random.default_rng(8)
    n, N = 3, 12
    A = np.diag([0.95, 0.6, -0.3])
    B, C = np.ones(n), np.array([1.0, 0.5, 0.2])
    qp = TrackingQP(A, B, C, horizon=N, qy=2.0, qu=0.5, qdu=0.3, u_min=-50.0, u_max=50.0)
    x0, r = rng.normal(size=n), rng.normal(size=N)
    sol = qp.solve(x0, r, 0.0, 0.2)
    assert sol.status == "fast_path"
    J0 = cost(A, B, C, x0, sol.u, r, 0.0, 0.2, 2.0, 0.5, 0.3)
    for _ in range(50):
        d = rng.normal(size=N) * 10 ** rng.uniform(-4, 0)
        Ud = np.clip(sol.u + d, -50.0, 50.0)
        assert cost(A, B, C, x0, Ud, r, 0.0, 0.2, 2.0, 0.5, 0.3) >= J0 - 1e-12 * max(1.0, J0)


# ----------------------------------------------------------------------------------------------------
# PIQP accuracy with active bounds
# ----------------------------------------------------------------------------------------------------
def test_piqp_solutions_satisfy_kkt_with_active_bounds(motor_qp_direct, sequence):
    H = motor_qp_direct.hessian
    n_checked = 0
    for x0, r in sequence:
        sol = motor_qp_direct.solve(x0, r, 0.0)
        if sol.status == "fast_path":
            continue
        assert sol.status == "solved", sol.status
        n_checked += 1
        g = motor_qp_direct.gradient(x0, r, 0.0)
        gscale = max(1.0, float(np.abs(g).max()))
        infeas, stat, comp = kkt_residuals(H, g, sol.u, -U_MAX, U_MAX)
        assert infeas == 0.0  # the returned plan is projected onto the box
        # stationarity on the free entries (w = z_l - z_u with z = 0 there): |w| <= ||H|| * plan error
        assert stat <= 1e-7 * gscale
        assert comp <= 1e-9 * gscale  # complementarity z_l (u - lo), z_u (hi - u)
        # an active bound exists and its multiplier has the right sign (dual feasibility)
        w = H @ sol.u + g
        at_lo, at_hi = sol.u <= -U_MAX + 1e-9, sol.u >= U_MAX - 1e-9
        assert at_lo.any() or at_hi.any()
        assert np.all(w[at_lo] >= -1e-9 * gscale) and np.all(w[at_hi] <= 1e-9 * gscale)
    assert n_checked >= 30, f"sequence has only {n_checked} QPs with active bounds"


def test_piqp_agrees_with_exact_active_set_solvers(motor_qp_direct, sequence):
    """PIQP (TrackingQP's tolerances) against quadprog and DAQP on a recorded closed-loop sequence."""
    H = motor_qp_direct.hessian
    n_active = 0
    for x0, r in sequence:
        sol = motor_qp_direct.solve(x0, r, 0.0)
        g = motor_qp_direct.gradient(x0, r, 0.0)
        u_qp = quadprog_box(H, g, -U_MAX, U_MAX)
        u_da = daqp_box(H, g, -U_MAX, U_MAX)
        assert np.max(np.abs(u_qp - u_da)) <= 1e-8  # the two exact solvers agree to rounding
        assert abs(sol.u[0] - u_qp[0]) <= TOL_U0
        assert np.max(np.abs(sol.u - u_qp)) <= TOL_PLAN
        n_active += sol.status == "solved"
    assert 30 <= n_active <= len(sequence) - 30  # both kinds of QP are in the sequence


def test_default_solver_takes_the_exact_active_set_first(motor_qp, sequence):
    """The default (constrained="piqp"): fast path, else the exact active set (KKT-certified), PIQP only where it
    does not settle; on the recorded sequence every constrained step takes the active set, within 1e-9 V of
    quadprog on every entry, through both entry points (solve and solve_from_unconstrained)."""
    A, B, C = motor_model()
    fresh = TrackingQP(A, B, C, horizon=100, qy=1e5, qu=1.0, u_min=-U_MAX, u_max=U_MAX)
    H = motor_qp.hessian
    n_active = 0
    for x0, r in sequence:
        a = motor_qp.solve(x0, r, 0.0)
        b = fresh.solve_from_unconstrained(fresh.unconstrained(x0, r, 0.0))
        assert a.status == b.status and not a.fallback
        if a.status == "fast_path":
            continue
        assert a.status == "active_set", a.status
        n_active += 1
        u_qp = quadprog_box(H, motor_qp.gradient(x0, r, 0.0), -U_MAX, U_MAX)
        assert np.max(np.abs(a.u - u_qp)) <= 1e-9 and np.max(np.abs(b.u - u_qp)) <= 1e-9
    assert n_active >= 30 and fresh.piqp_certified + fresh.piqp_uncertified == 0  # PIQP never needed


def test_active_set_stationarity_certificate_says_no_on_a_perturbed_plan(motor_qp, sequence):
    """The measured stationarity of TrackingQP's active-set plans (H (u_unc - U) = lambda, lambda zero off the
    bounds) holds for the accepted plans and fails for a plan moved by 1e-6 V on one free entry or by the same on
    one bound entry, and for multipliers off by 1 %."""
    H = motor_qp.hessian
    checked = 0
    for x0, r in sequence:
        u_unc = motor_qp.unconstrained(x0, r, 0.0)
        sol = motor_qp.solve_from_unconstrained(u_unc)
        if sol.status != "active_set":
            continue
        U = sol.u
        at = (U >= U_MAX - 1e-12) | (U <= -U_MAX + 1e-12)
        if at.all() or not at.any():
            continue
        lam = np.where(at, H @ (u_unc - U), 0.0)
        assert motor_qp._certified(U, lam, u_unc)
        free, bound = np.flatnonzero(~at)[0], np.flatnonzero(at)[0]
        for i in (free, bound):
            moved = U.copy()
            moved[i] += 1e-6
            assert not motor_qp._certified(moved, lam, u_unc)
        assert not motor_qp._certified(U, lam * 1.01, u_unc)
        checked += 1
    assert checked >= 10


def test_run_steps_solve_equal_quadprog_from_right_and_wrong_starts(motor):
    """A start set that is one run of bounds {a..b-1} (head, middle, tail) is solved from the cached factors of
    (H^-1)[a:, a:] (TrackingQP._run_steps): from the optimum's own set it is accepted with one step; from a wrong
    run with a budget of one set the masks get the primal-dual update and _pdas finishes; with the full budget the
    run steps (and _pdas where a set is not one run) finish; every plan equals quadprog's to 1e-9 V."""
    A, B, C = motor
    qp = TrackingQP(A, B, C, horizon=100, qy=1e5, qu=1.0, u_min=-U_MAX, u_max=U_MAX, constrained="active_set")
    H = qp.hessian
    t = np.arange(100)
    shapes = set()
    for centre, width, height in ((0, 12, 90.0), (40, 8, 80.0), (60, 5, -95.0), (20, 15, 120.0), (100, 9, 70.0)):
        u_unc = height * np.exp(-(((t - centre) / width) ** 2))  # a bump (head when centred at 0) beyond the box
        ref = quadprog_box(H, -(H @ u_unc), -U_MAX, U_MAX)
        at_hi, at_lo = ref >= U_MAX - 1e-9, ref <= -U_MAX + 1e-9
        act = at_hi | at_lo
        first, last = int(np.argmax(act)), 100 - int(np.argmax(act[::-1]))
        assert act[first:last].all() and (at_hi.any() != at_lo.any())  # one run at one bound
        shapes.add("head" if first == 0 else ("tail" if last == 100 else "middle"))
        upper = bool(at_hi.any())
        sol, tried = qp._run_steps(u_unc, first, last, upper, 0, 20)
        assert tried == 1 and sol is not None and sol.iterations == 1
        assert np.max(np.abs(sol.u - ref)) <= 1e-9
        for a, b in ((first + 3, last), (max(first - 2, 0), last - 3), (first + 1, first + 2)):  # wrong runs
            sol, tried = qp._run_steps(u_unc, a, b, upper, 0, 1)
            assert sol is None and tried == 1
            res = qp._pdas(u_unc, 1, "given", 20)
            assert res is not None and np.max(np.abs(res.u - ref)) <= 1e-9
            sol, tried = qp._run_steps(u_unc, a, b, upper, 0, 20)
            if sol is None:
                sol = qp._pdas(u_unc, tried, "given", 20 - tried)
            assert sol is not None and np.max(np.abs(sol.u - ref)) <= 1e-9
    assert {"head", "middle", "tail"} <= shapes


def test_head_and_tail_factors_solve_every_head_and_tail_run(motor):
    """The factors built once for head runs {0..b-1} (C, C^-1 with H^-1 = C C', C lower) and tail runs {a..N-1}
    (R, V = R^-1 with H^-1 = R R', R upper): for every cut, V[a:, a:]' V[a:, a:] inverts (H^-1)[a:, a:] and
    R[:, a:] V[a:, a:] gives (H^-1)[:, a:] ((H^-1)[a:, a:])^-1 (the plan's step per unit of delta_A), and the same
    for the leading blocks of C^-1 and C (checked against numpy's inverse); the blocks are triangular."""
    A, B, C = motor
    qp = TrackingQP(A, B, C, horizon=60, qy=1e5, qu=1.0, u_min=-U_MAX, u_max=U_MAX, constrained="active_set")
    R, V, C0, Ci0 = qp._tail_plan, qp._tail_factor, qp._head_plan, qp._head_factor
    Hinv = np.linalg.inv(qp.hessian)
    for a in (0, 1, 17, 45, 59):
        blk = V[a:, a:]
        assert np.array_equal(blk, np.triu(blk))
        inv = np.linalg.inv(Hinv[a:, a:])
        assert np.max(np.abs(blk.T @ blk - inv)) <= 1e-9 * np.max(np.abs(inv))
        step = Hinv[:, a:] @ inv
        assert np.max(np.abs(R[:, a:] @ blk - step)) <= 1e-9 * np.max(np.abs(step))
    for b in (1, 2, 30, 59, 60):
        blk = Ci0[:b, :b]
        assert np.array_equal(blk, np.tril(blk))
        inv = np.linalg.inv(Hinv[:b, :b])
        assert np.max(np.abs(blk.T @ blk - inv)) <= 1e-9 * np.max(np.abs(inv))
        step = Hinv[:, :b] @ inv
        assert np.max(np.abs(C0[:, :b] @ blk - step)) <= 1e-9 * np.max(np.abs(step))


@pytest.mark.parametrize("N, seed", [(30, 0), (100, 1), (210, 2)])
def test_random_box_qps_from_right_perturbed_and_wrong_warm_starts_equal_quadprog(N, seed):
    """Property test: random box QPs (H of a random stable model and random weights; unconstrained plans that
    cross one or both bounds in one or more runs; N = 210 beyond the factor caches) solved by
    solve_from_unconstrained after every kind of warm start (the optimum's masks one sample late, as the receding
    horizon leaves them; its outer run right, moved by one, widened, narrowed, at the opposite bound; every entry
    at a bound; none) are all settled by the exact active set (status active_set, never PIQP) and equal quadprog's
    plan to 1e-9 V and DAQP's to 1e-8 V."""
    rng = np.random.default_rng(seed)
    n = 3
    A = rng.normal(size=(n, n))
    A *= rng.uniform(0.8, 0.99) / max(abs(np.linalg.eigvals(A)))  # a random stable model
    B, C = rng.normal(size=n), rng.normal(size=n)
    qp = TrackingQP(A, B, C, horizon=N, qy=rng.uniform(1.0, 10.0), qu=rng.uniform(0.05, 0.5),
                    qdu=rng.uniform(0.0, 1.0), u_min=-1.0, u_max=1.0, constrained="active_set")
    H = qp.hessian
    t = np.arange(N)
    checked = 0
    for trial in range(12):
        u_unc = rng.normal(scale=0.3, size=N)
        for _ in range(1 + trial % 3):  # bumps beyond the box, up or down, somewhere along the horizon
            c, w = rng.uniform(-0.1, 1.1) * N, rng.uniform(0.03, 0.3) * N
            u_unc += rng.choice([-1, 1]) * rng.uniform(1.5, 4.0) * np.exp(-(((t - c) / w) ** 2))
        if u_unc.min() >= -1.0 and u_unc.max() <= 1.0:
            continue
        ref = quadprog_box(H, -(H @ u_unc), -1.0, 1.0)
        ref_daqp = daqp_box(H, -(H @ u_unc), -1.0, 1.0)
        up, low = ref >= 1.0 - 1e-9, ref <= -1.0 + 1e-9
        ix = np.flatnonzero(up | low)
        a, b = int(ix[0]), int(ix[-1]) + 1
        side = bool(up[ix[0]])
        starts = [None, "masks", (a, b, side), (a + 1, b + 1, side), (max(a - 2, 0), min(b + 3, N), side),
                  (a + 3, max(b - 1, a + 4), side), (a, b, not side), (0, N, side)]
        for start in starts:
            if start == "masks":  # the optimum's set (maybe several runs, both bounds) one sample late
                qp._as_up[1:], qp._as_lo[1:] = up[:-1], low[:-1]
                qp._as_up[0] = qp._as_lo[0] = False
                qp._as_prev = "masks"
            elif start is None:
                qp._as_prev = None
            else:
                s_a, s_b, s_up = start
                qp._as_prev = (min(s_a + 1, N - 1), s_b + 1 if s_b < N else N, s_up)  # shifted back by one
            sol = qp.solve_from_unconstrained(u_unc)
            assert sol.status == "active_set", (trial, start, sol.status)
            assert np.max(np.abs(sol.u - ref)) <= 1e-9, (trial, start)
            assert np.max(np.abs(sol.u - ref_daqp)) <= 1e-8
            assert sol.u.min() >= -1.0 and sol.u.max() <= 1.0
            checked += 1
    assert checked >= 40
    assert qp.piqp_certified + qp.piqp_uncertified == 0


def test_box_kkt_certificate_equals_the_dense_one_and_says_no():
    """kkt.check_box_kkt (slices) gives check_kkt's residuals on G = [I; -I] (a dense mat-vec) for any pair, and
    rejects a perturbed plan, a perturbed or wrong-signed multiplier and an infeasible point."""
    rng = np.random.default_rng(0)
    N, lo, hi = 12, -2.0, 3.0
    M = rng.normal(size=(N, N))
    H = M @ M.T + N * np.eye(N)
    G = np.vstack([np.eye(N), -np.eye(N)])
    h = np.r_[np.full(N, hi), np.full(N, -lo)]
    for _ in range(20):
        z = rng.uniform(lo - 0.1, hi + 0.1, size=N)
        lu, ll = rng.normal(size=N), rng.normal(size=N)
        q = rng.normal(size=N) * 10
        a = check_box_kkt(H, q, lo, hi, z, lu, ll)
        b = check_kkt(H, q, G, h, z, np.r_[lu, ll])
        np.testing.assert_allclose([a.primal, a.dual, a.stationarity, a.complementarity],
                                   [b.primal, b.dual, b.stationarity, b.complementarity], rtol=1e-12, atol=1e-15)
        assert a.ok == b.ok
    # a true optimum (from quadprog), then perturbations of it
    q = np.random.default_rng(3).normal(size=N) * 100  # three entries at each bound, six free
    z = quadprog_box(H, q, lo, hi)
    w = -(H @ z + q)  # = lam_u - lam_l
    at_hi, at_lo = z >= hi - 1e-12, z <= lo + 1e-12
    assert at_hi.any() and at_lo.any()
    z = np.where(at_hi, hi, np.where(at_lo, lo, z))
    lu, ll = np.where(at_hi, w, 0.0), np.where(at_lo, -w, 0.0)
    assert check_box_kkt(H, q, lo, hi, z, lu, ll, KKT_EXACT).ok
    free = np.flatnonzero(~at_hi & ~at_lo)
    bad_z = z.copy()
    bad_z[free[0]] += 1e-6
    assert not check_box_kkt(H, q, lo, hi, bad_z, lu, ll, KKT_EXACT).ok  # stationarity
    assert not check_box_kkt(H, q, lo, hi, z, lu * (1 + 1e-6), ll, KKT_EXACT).ok  # stationarity
    wrong = np.flatnonzero(at_hi)[0]
    flipped = lu.copy()
    flipped[wrong] = -lu[wrong]
    assert not check_box_kkt(H, q, lo, hi, z, flipped, ll, KKT_EXACT).ok  # dual sign (and stationarity)
    assert not check_box_kkt(H, q, lo, hi, np.full(N, hi + 1e-3), lu, ll, KKT_EXACT).ok  # infeasible
    # a multiplier on a free entry: complementarity
    lu2 = lu.copy()
    lu2[free[0]] = 1.0
    rep = check_box_kkt(H, q, lo, hi, z, lu2, ll, KKT_EXACT)
    assert not rep.ok and rep.complementarity > 1e-9


def test_piqp_plans_are_polished_to_the_exact_optimum(motor, sequence):
    """PIQP's plans (here on every constrained step: piqp_direct) are polished to the exact solve of the bounds they
    identify: every plan of the recorded sequence within 1e-9 V of quadprog's on every entry (PIQP alone: ~1e-5 V
    at the far end)."""
    A, B, C = motor
    qp = TrackingQP(A, B, C, horizon=100, qy=1e5, qu=1.0, u_min=-U_MAX, u_max=U_MAX, constrained="piqp_direct")
    solved = 0
    for x0, r in sequence:
        U = qp.unconstrained(x0, r, 0.0)
        sol = qp.solve_from_unconstrained(U)
        if sol.status == "fast_path":
            continue
        solved += 1
        u_qp = quadprog_box(qp.hessian, qp.gradient(x0, r, 0.0), -U_MAX, U_MAX)
        assert sol.status == "solved" and np.max(np.abs(sol.u - u_qp)) <= 1e-9
    assert solved >= 30 and qp.piqp_polished == solved


def test_piqp_with_input_increment_weight_agrees_with_quadprog():
    A, B, C = motor_model(0.001)
    N = 60
    qp = TrackingQP(A, B, C, horizon=N, qy=1e5, qu=0.1, qdu=10.0, u_min=-U_MAX, u_max=U_MAX, fast_path=False)
    rng = np.random.default_rng(4)
    for _ in range(10):
        x0 = np.r_[rng.normal(0, 2), rng.normal(0, 50), rng.normal(0, 1e4), 0, 0, 0, 0]
        r = np.full(N, rng.uniform(-8, 8))
        u_prev = rng.uniform(-U_MAX, U_MAX)
        sol = qp.solve(x0, r, 0.0, u_prev)
        assert sol.status == "solved"
        u_ex = quadprog_box(qp.hessian, qp.gradient(x0, r, 0.0, u_prev), -U_MAX, U_MAX)
        assert abs(sol.u[0] - u_ex[0]) <= TOL_U0
        assert np.max(np.abs(sol.u - u_ex)) <= TOL_PLAN


# ----------------------------------------------------------------------------------------------------
# fallback, never NaN
# ----------------------------------------------------------------------------------------------------
def test_max_iter_fallback_is_finite_clipped_unconstrained(motor):
    A, B, C = motor
    qp = TrackingQP(A, B, C, horizon=100, qy=1e5, qu=1.0, u_min=-U_MAX, u_max=U_MAX, max_iter=1,
                    constrained="piqp_direct")
    x0 = np.zeros(7)
    r = np.full(100, 10.0)  # unreachable: saturates
    sol = qp.solve(x0, r, 0.0)
    assert isinstance(sol, QPSolution)
    assert sol.fallback and sol.status.startswith("fallback:") and "MAX_ITER" in sol.status
    assert np.all(np.isfinite(sol.u))
    np.testing.assert_array_equal(sol.u, np.clip(qp.unconstrained(x0, r, 0.0), -U_MAX, U_MAX))


def test_non_finite_data_give_finite_fallback(motor_qp):
    N = motor_qp.horizon
    x0 = np.r_[np.nan, 0, 0, 0, 0, 0, 0]
    sol = motor_qp.solve(x0, np.ones(N), 0.0)
    assert sol.fallback and sol.status == "fallback:non_finite_data"
    assert np.all(np.isfinite(sol.u)) and np.all(np.abs(sol.u) <= U_MAX)
    r = np.ones(N)
    r[3] = np.inf
    sol = motor_qp.solve(np.zeros(7), r, 0.0)
    assert sol.fallback and np.all(np.isfinite(sol.u)) and np.all(np.abs(sol.u) <= U_MAX)
    # the solver is still usable afterwards
    sol = motor_qp.solve(np.zeros(7), np.full(N, 8.0), 0.0)
    assert sol.status == "active_set" and not sol.fallback


def test_returned_plans_are_independent_copies(motor_qp):
    N = motor_qp.horizon
    x0 = np.r_[1.0, 0, 0, 0, 0, 0, 0]  # at 1 rad/s, at rest otherwise
    a = motor_qp.solve(x0, np.full(N, 1.0), 0.0)
    b = motor_qp.solve(x0, np.full(N, 1.05), 0.0)
    assert a.status == b.status == "fast_path"
    assert not np.shares_memory(a.u, b.u)
    assert a.u[-1] != pytest.approx(b.u[-1])


# ----------------------------------------------------------------------------------------------------
# small cases and positive definiteness
# ----------------------------------------------------------------------------------------------------
def test_horizon_one_scalar_system():
    qp = TrackingQP([[0.5]], [1.0], [1.0], horizon=1, qy=1.0, qu=1.0, u_min=-1.0, u_max=1.0)
    # J = (0.5 x0 + u - r)^2 + u^2 -> u = (r - 0.5 x0) / 2
    sol = qp.solve([0.0], [1.0], 0.0)
    assert sol.status == "fast_path" and sol.u[0] == pytest.approx(0.5, abs=1e-14)
    sol = qp.solve([0.0], [10.0], 0.0)
    assert sol.status == "active_set" and sol.u[0] == pytest.approx(1.0, abs=1e-9)


def test_only_output_weight_accepted_when_hessian_is_definite_and_rejected_otherwise():
    A = np.diag([0.9, 0.5])
    qp = TrackingQP(A, [1.0, 1.0], [1.0, 0.0], horizon=5, qy=1.0, qu=0.0, u_min=-10.0, u_max=10.0)
    assert np.linalg.eigvalsh(qp.hessian)[0] > 0
    with pytest.raises(ParameterError, match="positive definite"):  # C B = 0: Psi_y singular
        TrackingQP(A, [0.0, 1.0], [1.0, 0.0], horizon=5, qy=1.0, qu=0.0, u_min=-10.0, u_max=10.0)
    with pytest.raises(ParameterError, match="positive definite"):
        TrackingQP(A, [1.0, 1.0], [1.0, 0.0], horizon=5, qy=0.0, qu=0.0, u_min=-10.0, u_max=10.0)


# ----------------------------------------------------------------------------------------------------
# input checking
# ----------------------------------------------------------------------------------------------------
_A, _B, _C = np.diag([0.9, 0.5, 0.1]), np.ones(3), np.array([1.0, 0.0, 0.0])
_OK = dict(horizon=5, qy=1.0, qu=1.0, u_min=-1.0, u_max=1.0)


@pytest.mark.parametrize(
    "changes, match",
    [
        ({"horizon": 0}, r"^MPC_p: horizon must be an integer >= 1, got 0$"),
        ({"horizon": 2.5}, "horizon must be an integer >= 1"),
        ({"horizon": True}, "horizon must be an integer >= 1"),
        ({"qy": -1.0}, "qy must be a finite number >= 0"),
        ({"qu": np.nan}, "qu must be a finite number >= 0"),
        ({"qdu": np.inf}, "qdu must be a finite number >= 0"),
        ({"u_min": 1.0}, "u_min must be < u_max"),
        ({"u_max": np.inf}, "u_max must be a finite real number"),
        ({"u_min": "a"}, "u_min must be a finite real number"),
        ({"eps_abs": 0.0}, "eps_abs must be a finite number > 0"),
        ({"eps_rel": -1e-9}, "eps_rel must be a finite number >= 0"),
        ({"max_iter": 0}, "max_iter must be an integer >= 1"),
        ({"fast_path": 1}, "fast_path must be True or False"),
    ],
)
def test_bad_parameters_raise(changes, match):
    kwargs = {**_OK, **changes}
    with pytest.raises(ParameterError, match=match):
        TrackingQP(_A, _B, _C, label="MPC_p", **kwargs)


@pytest.mark.parametrize(
    "A, B, C, match",
    [
        (np.ones((3, 2)), _B, _C, r"A must be a square \(n, n\) matrix"),
        (_A, np.ones(2), _C, r"B must have shape \(3,\) or \(3, 1\)"),
        (_A, _B, np.ones((3, 1)), r"C must have shape \(3,\) or \(1, 3\)"),
        (_A * np.nan, _B, _C, "A must contain only finite numbers"),
    ],
)
def test_bad_model_raises(A, B, C, match):
    with pytest.raises(ParameterError, match=match):
        TrackingQP(A, B, C, **_OK)
    with pytest.raises(ParameterError, match=match):
        condense(A, B, C, 5)


def test_condense_bad_horizon():
    with pytest.raises(ParameterError, match="horizon must be an integer >= 1"):
        condense(_A, _B, _C, -3)


def test_bad_solve_arguments_raise_before_piqp():
    qp = TrackingQP(_A, _B, _C, label="MPC_p", **_OK)
    with pytest.raises(ParameterError, match=r"MPC_p: r must have shape \(5,\)"):
        qp.solve(np.zeros(3), np.ones(4), 0.0)
    with pytest.raises(ParameterError, match=r"x0 must have shape \(3,\)"):
        qp.solve(np.zeros(4), np.ones(5), 0.0)
    with pytest.raises(ParameterError, match="ustar must be a scalar or have shape"):
        qp.solve(np.zeros(3), np.ones(5), np.ones(6))
    with pytest.raises(ParameterError, match="u_prev must be a scalar"):
        qp.solve(np.zeros(3), np.ones(5), 0.0, np.ones(2))
    with pytest.raises(ParameterError, match=r"r must have shape"):
        qp.gradient(np.zeros(3), np.ones(6), 0.0)
    # still fine after the rejected calls (nothing reached PIQP)
    sol = qp.solve(np.zeros(3), np.full(5, 50.0), 0.0)
    assert sol.status == "active_set" and np.all(sol.u <= 1.0)
