"""Tests of motorbench.constrained_qp and motorbench.kkt: random box and polyhedral QPs against quadprog (built
independently from simulated predictions), KKT certificates, a KKT check that rejects a wrong solution, the soft
constraints' exact penalty, infeasible hard QPs."""

from __future__ import annotations

import numpy as np
import pytest

from motorbench.constrained_qp import ConstrainedTrackingQP, current_row
from motorbench.errors import SolverError
from motorbench.kkt import KKT_EXACT, check_kkt, check_kkt_rows
from motorbench.plant import MotorParameters

from .test_qp import motor_model

quadprog = pytest.importorskip("quadprog")
TOL = 1e-8  # V: plans against quadprog


def random_model(rng, n):
    A = rng.normal(size=(n, n))
    A *= 0.95 / max(abs(np.linalg.eigvals(A)))
    return A, rng.normal(size=n), rng.normal(size=n)


def prediction(A, B, c, x0, N):
    """Rows of c' x(k+1..k+N) as (offset, matrix on U) by simulating unit inputs (independent of condense)."""
    off = np.empty(N)
    x = np.array(x0, float)
    for i in range(N):
        x = A @ x
        off[i] = c @ x
    P = np.zeros((N, N))
    for j in range(N):
        x = np.zeros(A.shape[0])
        for i in range(N):
            x = A @ x + (B if i == j else 0.0)
            P[i, j] = c @ x
    return off, P


def reference(qp: ConstrainedTrackingQP, model, x0, u_unc, u_prev, *, du=None, cur=None, spd=None):
    """quadprog on the hard QP in U only, rows built here: returns (U, multipliers by kind)."""
    A, B, C = model
    N = qp.horizon
    H = np.array(qp.base.hessian)
    g = -H @ u_unc
    rows, b = [np.eye(N), -np.eye(N)], [np.full(N, qp.u_min), np.full(N, -qp.u_max)]
    if du is not None:
        D = np.eye(N) - np.eye(N, k=-1)
        e = np.zeros(N)
        e[0] = u_prev
        rows += [-D, D]
        b += [-du - e, -du + e]
    for spec in (cur, spd):
        if spec is None:
            continue
        vec, lo, hi = spec
        off, P = prediction(A, B, vec, x0, N)
        if hi is not None:
            rows.append(-P)
            b.append(off - hi)
        if lo is not None:
            rows.append(P)
            b.append(lo - off)
    Cm = np.vstack(rows)
    sol = quadprog.solve_qp(H, -g, Cm.T, np.concatenate(b), 0)
    return sol[0], sol[4]


def build(rng, n=4, N=25, *, soft=False, solver="piqp", norm="max", rho=1e8):
    A, B, C = random_model(rng, n)
    c_i = rng.normal(size=n)
    qp = ConstrainedTrackingQP(A, B, C, horizon=N, qy=10.0, qu=0.1, qdu=0.05, u_min=-1.0, u_max=1.0,
                               rate_max=0.3, current=(c_i, 2.0), speed=(-1.5, 1.5), current_soft=soft,
                               speed_soft=soft, slack_weight=rho, slack_norm=norm, solver=solver)
    return qp, c_i, (A, B, C)


def test_box_only_matches_quadprog():
    rng = np.random.default_rng(1)
    for _ in range(20):
        A, B, C = random_model(rng, 3)
        qp = ConstrainedTrackingQP(A, B, C, horizon=30, qy=5.0, qu=0.2, u_min=-0.5, u_max=0.7)
        x0 = rng.normal(size=3) * 3
        U = qp.base.unconstrained(x0, rng.normal(size=30), 0.0)
        sol = qp.solve_from_unconstrained(U, x0, 0.0)
        ref, _ = reference(qp, (A, B, C), x0, U, 0.0)
        assert np.max(np.abs(sol.u - ref)) < TOL


@pytest.mark.parametrize("solver", ["piqp", "active_set"])
def test_polyhedral_hard_matches_quadprog_with_kkt_certificate(solver):
    rng = np.random.default_rng(2)
    checked = 0
    for _ in range(40):
        qp, c_i, model = build(rng, solver=solver)
        x0 = rng.normal(size=4) * 0.5
        u_prev = rng.uniform(-0.5, 0.5)
        U = qp.base.unconstrained(x0, rng.normal(size=25) * 2, 0.0, u_prev)
        try:
            ref, _ = reference(qp, model, x0, U, u_prev, du=0.3, cur=(c_i, -2.0, 2.0), spd=(model[2], -1.5, 1.5))
        except ValueError:  # quadprog: infeasible; the layer must say so
            with pytest.raises(SolverError, match="infeasible"):
                qp.solve_from_unconstrained(U, x0, u_prev)
            continue
        sol = qp.solve_from_unconstrained(U, x0, u_prev)
        assert np.max(np.abs(sol.u - ref)) < TOL
        if sol.status != "fast_path":
            assert sol.kkt is not None and sol.kkt.ok
            checked += 1
    assert checked >= 10


@pytest.mark.parametrize("solver", ["active_set", "piqp"])
@pytest.mark.parametrize("soft", [False, True])
def test_warm_started_paths_along_a_closed_loop(solver, soft):
    """Along a receding-horizon sequence of the motor model (current + rate rows, a load-like disturbance ramp in
    the chain), every plan - warm-started active set, or the shifted working set tried before PIQP - agrees with
    quadprog's hard optimum (soft rows: exact penalty, no slack used) on every step."""
    A, B, C = motor_model(Ts=0.001, p=4)
    c_i = current_row(MotorParameters(), A.shape[0])
    qp = ConstrainedTrackingQP(A, B, C, horizon=60, qy=1e5, qu=1.0, u_min=-20.0, u_max=20.0, rate_max=0.5,
                               current=(c_i, 3.0), current_soft=soft, solver=solver)
    x, u_prev = np.zeros(A.shape[0]), 0.0
    for k in range(60):
        if k == 30:  # a disturbance trend appears in the chain's estimate: the current rows move
            x[2:5] = [-2e3, -50.0, -1.0]
        U = qp.base.unconstrained(x, np.full(60, 2.0), 0.0, u_prev)
        sol = qp.solve_from_unconstrained(U, x, u_prev)
        ref, _ = reference(qp, (A, B, C), x, U, u_prev, du=0.5, cur=(c_i, -3.0, 3.0))
        assert np.max(np.abs(sol.u - ref)) < TOL, (k, sol.status)
        assert sol.s.size == 0 or sol.s.max() < 1e-12
        u_prev = float(sol.u[0])
        x = A @ x + B * u_prev
    warm = qp.counts["active_set"]
    assert warm >= 20 and qp.counts["last_resort"] <= 2


def test_kkt_check_rejects_a_wrong_solution():
    rng = np.random.default_rng(3)
    qp, c_i, _ = build(rng, N=15, soft=True)
    x0 = np.array([2.0, -1.0, 0.5, 0.3])
    U = qp.base.unconstrained(x0, np.full(15, 3.0), 0.0, 0.0)
    sol = qp.solve_from_unconstrained(U, x0, 0.0)
    assert sol.status != "fast_path"
    h = qp.rhs(x0, 0.0)
    q = np.r_[-(qp.base.hessian @ U), np.full(qp.ns, qp.rho)]
    z = np.r_[sol.u, sol.s]
    assert check_kkt(qp.Hz, q, qp.G, h, z, sol.lam).ok
    for bad_z, bad_lam in ((z + 1e-3, sol.lam), (z, sol.lam * 1.01), (z, -np.abs(sol.lam) - 1e-3),
                           (np.full_like(z, np.nan), sol.lam)):
        assert not check_kkt(qp.Hz, q, qp.G, h, bad_z, bad_lam).ok
    # the unconstrained plan (infeasible) with zero multipliers: primal infeasible
    rep = check_kkt(qp.Hz, q, qp.G, h, np.r_[U, np.zeros(qp.ns)], np.zeros(qp.m))
    assert not rep.ok and rep.primal > 0


def test_kkt_check_on_the_working_rows_equals_the_full_check_and_says_no():
    """kkt.check_kkt_rows (multipliers on the working rows only, the exact paths' certificate) gives check_kkt's
    residuals and verdict on the scattered multipliers, for the accepted plan and for perturbed plans, perturbed and
    wrong-signed multipliers, a multiplier on an inactive row and non-finite input."""
    rng = np.random.default_rng(3)
    qp, c_i, _ = build(rng, N=15, soft=True)
    x0 = np.array([0.5, -0.3, 0.1, 0.1])
    U = qp.base.unconstrained(x0, np.full(15, 1.0), 0.0, 0.0)
    sol = qp.solve_from_unconstrained(U, x0, 0.0)
    assert sol.status in ("active_set", "piqp_polished")  # an exact solve: multipliers on its working rows only
    h = qp.rhs(x0, 0.0)
    rs = 1.0 + np.abs(h)
    q = np.r_[-(qp.base.hessian @ U), np.full(qp.ns, qp.rho)]
    z = np.r_[sol.u, sol.s]
    idx = np.flatnonzero(sol.lam)
    inactive = np.flatnonzero(sol.lam == 0)[0]
    assert idx.size > 0
    cases = [(z, idx, sol.lam[idx], True), (z + 1e-3, idx, sol.lam[idx], False),
             (z, idx, sol.lam[idx] * 1.01, False), (z, idx, -np.abs(sol.lam[idx]) - 1e-3, False),
             (np.full_like(z, np.nan), idx, sol.lam[idx], False),
             (z, np.r_[idx, inactive], np.r_[sol.lam[idx], 1.0], False),
             (z, idx[:0], sol.lam[:0], False)]
    for zz, ii, ll, ok in cases:
        full = np.zeros(qp.m)
        full[ii] = ll
        a = check_kkt_rows(qp.Hz, q, qp.G, h, zz, ii, ll, rs, KKT_EXACT)
        b = check_kkt(qp.Hz, q, qp.G, h, zz, full, KKT_EXACT)
        # the same with the violation passed in (as the dual active set passes its own)
        c = check_kkt_rows(qp.Hz, q, qp.G, h, zz, ii, ll, rs, KKT_EXACT, violation=(qp.G @ zz - h) / rs)
        # ... or all three stationarity terms in place
        d = check_kkt_rows(qp.Hz, q, qp.G, h, zz, ii, ll, rs, KKT_EXACT, violation=(qp.G @ zz - h) / rs,
                           terms=np.array([qp.Hz @ zz, q, ll @ qp.G[ii] if ii.size else np.zeros_like(q)]))
        assert a.ok == b.ok == c.ok == d.ok == ok
        for e in (c, d):
            assert (a.primal, a.dual, a.stationarity, a.complementarity) == (
                e.primal, e.dual, e.stationarity, e.complementarity) or not np.isfinite(zz).all()
        if np.isfinite(zz).all():
            np.testing.assert_allclose([a.primal, a.dual, a.stationarity, a.complementarity],
                                       [b.primal, b.dual, b.stationarity, b.complementarity], rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("norm", ["max", "sum"])
def test_soft_penalty_is_exact_above_the_dual_norm_bound(norm):
    """Where the hard QP is feasible, the soft QP with rho above the bound (||lambda*||_1 for 'max', _inf for
    'sum') has the hard optimum and zero slack; with rho well below it, it violates the rows."""
    rng = np.random.default_rng(4)
    done = 0
    for _ in range(60):
        qp_h, c_i, model = build(rng, N=20)
        x0 = rng.normal(size=4) * 0.5
        u_prev = rng.uniform(-0.3, 0.3)
        U = qp_h.base.unconstrained(x0, rng.normal(size=20) * 2, 0.0, u_prev)
        try:
            hard = qp_h.solve_from_unconstrained(U, x0, u_prev)
        except SolverError:
            continue
        if hard.status == "fast_path":
            continue
        lam_c, lam_s = qp_h.multipliers(hard.lam, "current"), qp_h.multipliers(hard.lam, "speed")
        bounds = [np.sum(v) if norm == "max" else np.max(v, initial=0.0) for v in (lam_c, lam_s)]
        bound = max(bounds)
        if bound < 1e-6:
            continue
        A, B, Cm = model
        for factor, exact in ((1.5, True), (0.2, False)):
            qp_s = ConstrainedTrackingQP(A, B, Cm, horizon=20, qy=10.0, qu=0.1, qdu=0.05, u_min=-1.0, u_max=1.0,
                                         rate_max=0.3, current=(c_i, 2.0), speed=(-1.5, 1.5), slack_norm=norm,
                                         slack_weight=factor * bound)
            sol = qp_s.solve_from_unconstrained(U, x0, u_prev)
            if exact:
                assert np.max(sol.s) < 1e-9
                assert np.max(np.abs(sol.u - hard.u)) < TOL
            else:
                assert np.max(sol.s) > 1e-6
        done += 1
    assert done >= 5


def test_infeasible_hard_qp_is_a_clear_error():
    A, B, C = motor_model(Ts=0.001, p=0)
    c_i = current_row(MotorParameters(), A.shape[0])
    # at 5 rad/s the back-EMF is ~33 V: any input in [40, 48] V drives ~10 A or more, beyond 0.5 A
    qp = ConstrainedTrackingQP(A, B, C, horizon=30, qy=1e5, qu=1.0, u_min=40.0, u_max=48.0, current=(c_i, 0.5),
                               current_soft=False)
    x0 = np.array([5.0, 0.0, 0.0])
    U = qp.base.unconstrained(x0, np.full(30, 5.0), 0.0)
    with pytest.raises(SolverError, match="infeasible"):
        qp.solve_from_unconstrained(U, x0, 0.0)
    soft = ConstrainedTrackingQP(A, B, C, horizon=30, qy=1e5, qu=1.0, u_min=40.0, u_max=48.0, current=(c_i, 0.5))
    sol = soft.solve_from_unconstrained(U, x0, 0.0)  # soft: always feasible, the violation is the slack
    assert np.all(np.isfinite(sol.u)) and sol.s.max() > 0 and soft.soft_steps == 1


def test_non_finite_data_raise():
    A, B, C = motor_model(Ts=0.001, p=0)
    qp = ConstrainedTrackingQP(A, B, C, horizon=10, qy=1.0, qu=1.0, u_min=-1.0, u_max=1.0, rate_max=0.1)
    with pytest.raises(SolverError, match="non-finite"):
        qp.solve_from_unconstrained(np.full(10, np.nan), np.zeros(3), 0.0)


@pytest.mark.parametrize("speed", [(-1.5, 1.5), (-0.5, 1.5), (None, 1.5)])
def test_fast_path_is_taken_exactly_when_every_row_holds(speed):
    """The fast-path test (the families' rows stacked; |v| <= 1 when every family is symmetric) agrees with
    rows_satisfied (family by family) on plans inside, near and outside the limits, symmetric speed rows or not."""
    rng = np.random.default_rng(12)
    A, B, C = random_model(rng, 4)
    qp = ConstrainedTrackingQP(A, B, C, horizon=12, qy=10.0, qu=0.1, u_min=-1.0, u_max=1.0, rate_max=0.3,
                               current=(rng.normal(size=4), 2.0), speed=speed)
    seen = set()
    for _ in range(300):
        x0 = rng.normal(size=4) * rng.uniform(0.0, 1.0)
        u_prev = rng.uniform(-0.2, 0.2)
        U = np.clip(u_prev + np.cumsum(rng.uniform(-0.3, 0.3, 12)) * rng.uniform(0.0, 1.2), -1.0, 1.0)
        inside = qp.rows_satisfied(U, x0, u_prev)
        seen.add(inside)
        assert (qp.solve_from_unconstrained(U, x0, u_prev).status == "fast_path") == inside
    assert seen == {True, False}
