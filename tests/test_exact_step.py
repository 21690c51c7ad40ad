"""Tests of the constrained QP's compiled exact step (``dual_kernel.Step``: ConstrainedTrackingQP(kernel=True)) against
its Python reference (kernel=False): the recorded closed-loop QPs of configs/limits-case3.yaml (soft and hard current
rows) and seeded random polyhedral QPs (against quadprog as well) give the same paths, working-set changes,
counters and plans; the kernel's certificate gives kkt.check_kkt_rows' verdict and residuals, also where it must say
no; bad arguments are refused with one clear error and a NaN plan is never accepted."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from motorbench import constrained_qp as cqp_module
from motorbench.constrained_qp import ConstrainedTrackingQP, current_row
from motorbench.controllers import build_controller
from motorbench.dual_active_set import KERNEL, PIVOT_MIN, VIOLATION_TOL
from motorbench.errors import SolverError
from motorbench.factory import build_context, build_plant, build_signals, initial_state
from motorbench.kkt import KKT_EXACT, check_kkt_rows
from motorbench.plant import MotorParameters
from motorbench.scenario import load_scenario
from motorbench.simulate import simulate

from .test_constrained_qp import build, reference
from .test_qp import motor_model

pytestmark = pytest.mark.skipif(not KERNEL, reason="motorbench.dual_kernel is not built (python setup.py "
                                                   "build_ext --inplace, or pip install -e .)")
CONFIGS = Path(__file__).resolve().parents[1] / "configs"
#: plans of the two paths [V]: the same working sets, solved by other code (triangular solves, dot orders)
PLAN_TOL = 1e-11


def run(qp: ConstrainedTrackingQP, calls):
    """Solve every (u_unc, x0, u_prev) in order: plans, statuses, iterations, whether each step settled on a vertex,
    multipliers."""
    out = []
    for c in calls:
        s = qp.solve_from_unconstrained(*c)
        out.append((s.u, s.status, s.iterations, qp._prev is not None and qp._prev[2], s.lam, s.kkt))
    return out


def assert_same_stats(a: dict, b: dict) -> None:
    """The manifest counters equal; the largest soft multiplier norm (a float of the multipliers) to rounding."""
    key = "qp_soft_multiplier_max"
    assert {k: v for k, v in a.items() if k != key} == {k: v for k, v in b.items() if k != key}
    np.testing.assert_allclose(a[key], b[key], rtol=1e-11, atol=0)


def assert_same(a, b, *, plan_tol=PLAN_TOL):
    assert [x[1] for x in a] == [x[1] for x in b]  # statuses
    assert [x[2] for x in a] == [x[2] for x in b]  # iterations (working-set changes + sets tried)
    assert [x[3] for x in a] == [x[3] for x in b]  # vertex or dual active set
    du = max(float(np.max(np.abs(x[0] - y[0]))) for x, y in zip(a, b, strict=True))
    assert du <= plan_tol, du
    for x, y in zip(a, b, strict=True):
        if x[4].size:
            scale = max(1.0, float(np.max(np.abs(x[4]))))
            np.testing.assert_allclose(x[4], y[4], rtol=0, atol=1e-9 * scale)
        if x[5] is not None:
            assert x[5].ok and y[5].ok


@pytest.fixture(scope="module", params=[True, False], ids=["soft", "hard"])
def limits_sequence(request):
    """The constrained-QP calls of MPC_p's loop on configs/limits-case3.yaml's first 4.3 s (the reference transition
    at 1 s and the load step at 4 s), soft or hard current rows, and a factory of fresh QP layers."""
    sc = load_scenario(CONFIGS / "limits-case3.yaml").with_overrides({"duration": 4.3,
                                                                       "constraints.current_soft": request.param})
    spec = next(c for c in sc.controllers if c.label == "MPC_p")
    ctx = build_context(sc)

    def make(kernel):
        ctrl = build_controller(spec.type, ctx, label="MPC_p", params={**dict(spec.params),
                                                                         "qp_solver": "active_set"})
        ctrl.cqp.kernel = kernel
        return ctrl

    ctrl = make(False)
    calls = []
    original = ctrl.cqp.solve_from_unconstrained

    def hook(u_unc, x0, u_prev):
        calls.append((np.array(u_unc), np.array(x0), float(u_prev)))
        return original(u_unc, x0, u_prev)

    ctrl.cqp.solve_from_unconstrained = hook
    signals = build_signals(sc, sc.seed)
    plant = build_plant(sc)
    simulate(ctrl, plant, signals, initial_state=initial_state(sc, plant, signals))
    return calls, lambda kernel: make(kernel).cqp


def test_the_compiled_step_equals_the_python_step_on_the_recorded_limits_sequences(limits_sequence):
    """Every QP of the recorded sequence: the same status, iteration count and path (vertex or dual active set) on
    both paths, the same manifest counters, plans within PLAN_TOL (measured: 2.6e-12 V on the full 8 s sequences,
    where the vertex's triangular solves and the certificate's products round differently from LAPACK's)."""
    calls, make = limits_sequence
    qk, qp = make(True), make(False)
    assert qk.kernel and not qp.kernel
    a, b = run(qk, calls), run(qp, calls)
    assert_same(a, b)
    assert_same_stats(qk.stats(), qp.stats())
    st = qk.stats()
    assert st["qp_active_set"] > 200 and st["qp_last_resort"] == 0
    vertex = sum(x[3] for x in a if x[1] == "active_set")
    assert 0 < vertex < st["qp_active_set"]  # both the vertex and the dual active set were taken


@pytest.mark.parametrize("solver", ["active_set", "piqp", "piqp_direct"])
@pytest.mark.parametrize("soft,norm", [(False, "max"), (True, "max"), (True, "sum")])
def test_the_compiled_step_equals_the_python_step_on_random_polyhedral_loops(solver, soft, norm):
    """Seeded random models with rate, current and speed rows along receding-horizon loops (random references and
    states, a kick half-way): both paths take the same paths with the same counts, their plans agree to 1e-10 V
    (random models are less well conditioned than the motor's) and match quadprog's hard optimum to 1e-8 V."""
    rng = np.random.default_rng(21)
    compared = exact = 0
    for trial in range(6):
        seed = int(rng.integers(1 << 30))
        qk = build(np.random.default_rng(seed), N=25, soft=soft, solver=solver, norm=norm)[0]
        qp, c_i, model = build(np.random.default_rng(seed), N=25, soft=soft, solver=solver, norm=norm)
        qk.kernel, qp.kernel = True, False
        A, B, _ = model
        x, u_prev = rng.normal(size=4) * 0.5, 0.0
        calls = []
        for k in range(40):
            r = np.full(25, rng.normal() * 2)
            calls.append((qp.base.unconstrained(x, r, 0.0, u_prev), x.copy(), u_prev))
            try:
                sol = qp.solve_from_unconstrained(*calls[-1])
            except SolverError as e:  # a hard QP that is infeasible: both paths must say so
                with pytest.raises(SolverError) as got:
                    qk.solve_from_unconstrained(*calls[-1])
                assert str(got.value) == str(e)
                calls.pop()
                break
            ks = qk.solve_from_unconstrained(*calls[-1])
            assert ks.status == sol.status and ks.iterations == sol.iterations, (trial, k)
            np.testing.assert_allclose(ks.u, sol.u, rtol=0, atol=1e-10)
            if sol.status != "fast_path":
                compared += 1
                if not soft:
                    ref, _ = reference(qp, model, x, calls[-1][0], u_prev, du=0.3, cur=(c_i, -2.0, 2.0),
                                       spd=(model[2], -1.5, 1.5))
                    assert np.max(np.abs(ks.u - ref)) < 1e-8
                    exact += 1
            u_prev = float(sol.u[0])
            x = A @ x + B * u_prev + (rng.normal(size=4) if k == 20 else 0.0)
        assert_same_stats(qk.stats(), qp.stats())
    assert compared >= 20 and (soft or exact >= 20)


def motor_qp(kernel, soft=True, N=50):
    A, B, C = motor_model(Ts=0.001, p=4)
    c_i = current_row(MotorParameters(), A.shape[0])
    return ConstrainedTrackingQP(A, B, C, horizon=N, qy=1e5, qu=1.0, u_min=-20.0, u_max=20.0, rate_max=0.5,
                                 current=(c_i, 3.0), current_soft=soft, solver="active_set", kernel=kernel), (A, B)


def a_constrained_step(qp, AB):
    """The first (u_unc, x0, u_prev) of a loop to 0.2 rad/s whose unconstrained plan violates a row (a step the
    dual active set settles from a cold start)."""
    A, B = AB
    x, u_prev = np.zeros(A.shape[0]), 0.0
    for k in range(80):
        if k == 40:
            x[2:5] = [-2e3, -50.0, -1.0]
        U = qp.base.unconstrained(x, np.full(qp.horizon, 0.2), 0.0, u_prev)
        if not qp.rows_satisfied(U, x, u_prev):
            return U, x.copy(), u_prev
        u_prev = float(U[0])
        x = A @ x + B * u_prev
    raise AssertionError("no constrained step")


@pytest.mark.parametrize("soft", [True, False])
def test_the_kernels_certificate_gives_check_kkt_rows_verdict_and_says_no(soft):
    """dual_kernel.Step.certify on the accepted plan of a constrained step and on perturbed plans, scaled, wrong-signed
    and misplaced multipliers, no multipliers and NaN: the verdict of kkt.check_kkt_rows (KKT_EXACT) with the same
    violation vector and stationarity terms, the same residuals to rounding (NaN where the reference's is NaN); and
    -1 (rejected before the certificate, as _certify_rows does) exactly where a multiplier is below -lam_tol. Each of
    the four residuals is the only one to fail in some case (primal, dual, stationarity, complementarity), so
    neither verdict can drop one of its tests unseen."""
    qp, AB = motor_qp(True, soft)
    U, x, u_prev = a_constrained_step(qp, AB)
    sol = qp.solve_from_unconstrained(U, x, u_prev)
    assert sol.status == "active_set" and sol.kkt.ok
    N = qp.horizon
    h = qp.rhs(x, u_prev)
    rs = 1.0 + np.abs(h)
    q = np.r_[-(qp.base.hessian @ U), np.full(qp.ns, qp.rho)]
    z = np.r_[sol.u, sol.s]
    idx = np.flatnonzero(sol.lam)
    lam = sol.lam[idx]
    inactive = np.flatnonzero(sol.lam == 0)[0]
    tiny = -0.5 * qp._lam_tol[idx[0]]  # wrong-signed within the plan tolerance: the certificate decides
    # complementarity alone: +c on an inactive upper box row and on its lower twin leaves G' lambda as it was (the
    # rows' gradients cancel) and the plan feasible, but both rows are slack (v < 0), so lambda_i v_i != 0
    v0 = (qp.G @ z - h) / rs
    free = [i for i in range(N) if sol.lam[i] == 0 and sol.lam[N + i] == 0]
    box = max(free, key=lambda i: min(-v0[i], -v0[N + i]))
    assert (qp.G[box, :N] == -qp.G[N + box, :N]).all() and max(v0[box], v0[N + box]) < -0.1
    c = 1e-2 * float(np.max(np.abs(lam)))  # lam_scale stays; c v / lam_scale ~ 1e-3
    twins = np.r_[idx, box, N + box], np.r_[lam, c, c]
    v_nan = v0.copy()
    v_nan[idx[0]] = np.nan  # a working row's: the complementarity products meet the NaN too
    v_out = v0.copy()
    v_out[inactive] = 1e-6  # primal alone: a row outside the working set violated (the violations given)
    cases = [("accepted", z, idx, lam, 1, {}), ("plan moved", z + 1e-3, idx, lam, 0, {}),
             ("multipliers scaled", z, idx, lam * 1.01, 0, {}),
             ("one multiplier tiny negative", z, idx, np.r_[tiny, lam[1:]], None, {}),
             ("wrong sign", z, idx, -np.abs(lam) - 1e-3, -1, {}),
             ("a multiplier on an inactive row", z, np.r_[idx, inactive], np.r_[lam, 1.0], 0, {}),
             ("complementarity only: +c on a box row and its twin", z, *twins, 0, {}),
             ("no multipliers", z, idx[:0], lam[:0], 0, {}), ("NaN plan", np.full_like(z, np.nan), idx, lam, 0, {}),
             ("NaN multiplier", z, idx, np.r_[np.nan, lam[1:]], 0, {}),
             ("primal only: a row outside the working set violated", z, idx, lam, 0, {"v": v_out}),
             ("NaN in the violations (finite plan)", z, idx, lam, 0, {"v": v_nan}),
             ("NaN in q (finite plan)", z, idx, lam, 0, {"q": np.r_[np.nan, q[1:]]})]
    if soft:
        # dual feasibility alone: the slack's bound (v = 0 at s = 0, lam_tol 1e-2) at -1e-3, above -lam_tol (no
        # wrong sign) but -1e-3 / lam_scale > 1e-9; q taken as -(H z + G' lambda), the QP this point is
        # stationary for (the certificate judges the numbers it is given)
        bound = qp.m - 1
        assert qp._lam_tol[bound] > 1e-3 and v0[bound] == 0.0
        ld = np.where(idx == bound, -1e-3, lam)
        cases.append(("dual only: the slack's bound slightly negative", z, idx, ld, 0,
                      {"q": -(qp.Hz @ z + ld @ qp.G[idx])}))
    seen, failing = set(), set()
    for name, zz, ii, ll, want, over in cases:
        v = over.get("v", (qp.G @ zz - h) / rs)
        qq = over.get("q", q)
        terms = np.array([qp.Hz @ zz, qq, ll @ qp.G[ii] if ii.size else np.zeros_like(q)])
        rep = np.empty(4)
        got = qp._step.certify(zz, np.ascontiguousarray(ii, dtype=np.intp), np.ascontiguousarray(ll), v,
                               np.ascontiguousarray(terms), rep)
        wrong_sign = bool(ll.size and np.any(ll < -qp._lam_tol[ii]))
        ref = check_kkt_rows(qp.Hz, qq, qp.G, h, zz, ii, ll, rs, KKT_EXACT, violation=v, terms=terms.copy())
        assert got == (-1 if wrong_sign else int(ref.ok)), name
        if want is not None:
            assert got == want, name
        seen.add(got)
        res = np.array([ref.primal, ref.dual, ref.stationarity, ref.complementarity])
        if got >= 0 and np.isfinite(zz).all() and np.isfinite(ll).all():
            np.testing.assert_allclose(rep, res, rtol=1e-12, atol=1e-300, err_msg=name)  # NaN where ref's is NaN
            bad = np.flatnonzero(~(res <= np.array([KKT_EXACT.primal, KKT_EXACT.dual, KKT_EXACT.stationarity,
                                                     KKT_EXACT.complementarity])))
            if bad.size == 1:
                failing.add(int(bad[0]))
        elif got == 0:
            assert not np.isfinite(rep).all() or not ref.ok
    assert seen == {-1, 0, 1}
    # a case where only the primal, only the stationarity, only the complementarity (and, with slacks, only the
    # dual) residual fails
    assert failing == ({0, 1, 2, 3} if soft else {0, 2, 3}), failing


def test_a_wrong_vertex_start_is_rejected_and_the_compiled_step_recovers():
    """From a one-row-per-sample start that is not optimal (every sample at the upper voltage bound), as PIQP's
    polishing passes a start: the vertex fails the certificate, the dual active set settles; the same status,
    iterations and plan (to PLAN_TOL) on both paths, equal to a cold solve's."""
    qk, AB = motor_qp(True)
    qp, _ = motor_qp(False)
    U, x, u_prev = a_constrained_step(qk, AB)
    cold = motor_qp(True)[0].solve_from_unconstrained(U, x, u_prev)
    N = qk.horizon
    wrong = np.r_[np.arange(N), qk.m - 1]
    xa = np.r_[x, u_prev]
    out = []
    for layer in (qk, qp):
        layer._prev = (wrong, np.zeros(wrong.size), False)
        if layer.kernel:
            sol = layer._exact_kernel(U, xa, wrong, None, "active_set", 0, 10_000)
        else:
            h, rs, q, z_unc = layer._data(U, xa)
            sol = layer._exact(z_unc, h, rs, q, wrong, "active_set", 0, 10_000)
        assert sol is not None and sol.kkt.ok and sol.iterations > 1
        out.append(sol)
    assert out[0].iterations == out[1].iterations
    np.testing.assert_allclose(out[0].u, out[1].u, rtol=0, atol=PLAN_TOL)
    np.testing.assert_allclose(out[0].u, cold.u, rtol=0, atol=1e-9)


def step_args(qp, U, x, u_prev, *, start=None, start_lam=None, prev=None, cap=None):
    m = qp.m
    cap = cap or max(m, qp.nz) + 1
    outs = (np.empty(qp.nz), np.empty(m), np.empty(cap, dtype=np.intp), np.empty(cap), np.empty(4))
    p = (None, None, False) if prev is None else prev
    return [U, np.r_[x, u_prev], start, start_lam, p[0], p[1], p[2], 60, 0, *outs]


def step_on(qp, problem, twin=None):
    """A dual_kernel.Step of ``qp`` on another Problem (the same rows, stored otherwise), with ``twin`` (default:
    the layer's own, as the switch builds it)."""
    if twin is None:
        N = qp.horizon
        twin = np.full(qp.m, -1, dtype=np.intp)
        twin[N:2 * N] = np.arange(N)
        for up, dn in qp._fam_rows:
            if up is not None and dn is not None:
                twin[dn] = np.arange(up.start, up.stop)
    tol = (KKT_EXACT.primal, KKT_EXACT.dual, KKT_EXACT.stationarity, KKT_EXACT.complementarity)
    return cqp_module.dual_kernel.Step(
        problem, qp._H, np.ascontiguousarray(qp._h0), qp._Fxa, qp._order.astype(np.intp), qp._src.astype(np.intp),
        qp._slot.astype(np.intp), twin, np.ascontiguousarray(qp._lam_tol), np.ascontiguousarray(qp._soft_f), qp.ns,
        qp.rho, qp._das.room, PIVOT_MIN, VIOLATION_TOL, tol)


def reversed_rows(qp):
    """A Problem of ``qp``'s dual whose CSR rows hold their entries in reverse column order: no row with two entries
    on U (or one on a slack) starts with a run of U's columns, so the Step reads them entry by entry."""
    G = qp.G
    rows, cols = np.nonzero(G)
    indptr = np.searchsorted(rows, np.arange(qp.m + 1)).astype(np.intp)
    Gi, Gx = cols.astype(np.intp), G[rows, cols]
    for i in range(qp.m):
        a, b = indptr[i], indptr[i + 1]
        Gi[a:b], Gx[a:b] = Gi[a:b][::-1].copy(), Gx[a:b][::-1].copy()
    return cqp_module.dual_kernel.Problem(qp._M, qp._WT, indptr, Gi, Gx)


def same_step_on_both(steps, qp, U, x, u_prev, **kw):
    """Step.solve on each of ``steps`` with the same arguments: the same (path, k, count) and working set, plans,
    multipliers and residuals as the first's to rounding; returns the first's (got, idx, lamk)."""
    outs = []
    for st in steps:
        a = step_args(qp, U, x, u_prev, **kw)
        got = st.solve(*a)
        assert got is not None
        outs.append((got, *a[9:]))
    g0, z0, l0, i0, lk0, r0 = outs[0]
    for g1, z1, l1, i1, _lk1, r1 in outs[1:]:
        assert g0 == g1
        assert (i0[:g0[1]] == i1[:g1[1]]).all()
        np.testing.assert_allclose(z1, z0, rtol=0, atol=PLAN_TOL)
        np.testing.assert_allclose(l1, l0, rtol=0, atol=1e-9 * max(1.0, float(np.max(np.abs(l0)))))
        np.testing.assert_allclose(r1, r0, rtol=0, atol=1e-12)
    return g0, i0[:g0[1]].copy(), lk0[:g0[1]].copy()


@pytest.mark.parametrize("soft", [True, False])
def test_rows_stored_in_any_column_order_give_the_same_step(soft):
    """The Step reads a row whose entries on U are not a leading run of columns entry by entry (its vertex
    substitutions, G' lambda, G z; and such a row gets no twin: the layer's twins are dropped): on G's rows stored
    in reverse column order it takes the same path with the same working set and count, and gives the same plan,
    multipliers and residuals (to rounding: other summation orders) as on the layer's own Problem: the dual active
    set from cold starts and previous sets along a loop, and the vertex from a one-row-per-sample start (a rate
    limited ramp) and from that vertex shifted by a sample. A twin named for such rows is dropped, not trusted (its
    entries are not compared there): lower rate rows given the wrong upper rows as twins change nothing."""
    qp, AB = motor_qp(True, soft)
    A, B = AB
    assert max(np.flatnonzero(qp.G[i, :qp.horizon]).size for i in range(qp.m)) > 1  # rate, current rows
    rev = reversed_rows(qp)
    wrong = np.full(qp.m, -1, dtype=np.intp)
    up, dn = qp._fam_rows[0]
    assert up.stop <= dn.start
    wrong[dn] = up.start + (np.arange(dn.stop - dn.start) + 1) % (up.stop - up.start)  # each the next one's negation
    steps = (qp._step, step_on(qp, rev), step_on(qp, rev, wrong))
    with pytest.raises(ValueError, match="negated"):  # on rows stored as runs the twins are checked
        step_on(qp, qp._das.problem, wrong)
    x, u_prev = np.zeros(A.shape[0]), 0.0
    kinds = []
    for k in range(60):
        if k == 40:
            x[2:5] = [-2e3, -50.0, -1.0]
        U = qp.base.unconstrained(x, np.full(qp.horizon, 0.2), 0.0, u_prev)
        if not qp.rows_satisfied(U, x, u_prev):
            kinds.append(same_step_on_both(steps, qp, U, x, u_prev)[0][0])
            if qp._prev is not None:
                kinds.append(same_step_on_both(steps, qp, U, x, u_prev, prev=qp._prev)[0][0])
        u_prev = float(qp.solve_from_unconstrained(U, x, u_prev).u[0])
        x = A @ x + B * u_prev
    assert kinds.count(2) >= 4
    # a ramp the rate rows limit: the upper rate rows (and the slack's bound) are the optimal vertex
    A, B, C = motor_model(Ts=0.001, p=4)
    N = 30
    ramp = ConstrainedTrackingQP(A, B, C, horizon=N, qy=1e5, qu=1.0, u_min=-20.0, u_max=20.0, rate_max=0.5,
                                 current=(current_row(MotorParameters(), A.shape[0]), 300.0), current_soft=soft,
                                 solver="active_set", kernel=True)
    up = ramp._fam_rows[0][0]
    start = np.r_[np.arange(up.start, up.stop), [ramp.m - 1] * ramp.ns].astype(np.intp)
    steps = (ramp._step, step_on(ramp, reversed_rows(ramp)))
    x = np.zeros(A.shape[0])
    got, idx, lamk = same_step_on_both(steps, ramp, 2.0 * np.arange(1, N + 1), x, 0.0, start=start,
                                       prev=(start.copy(), np.zeros(start.size), False))
    assert got[0] == 1 and (idx == start).all()
    got, idx, lamk = same_step_on_both(steps, ramp, 2.0 * np.arange(1, N + 1) + 0.5, x, 0.5,
                                       prev=(idx, lamk, True))
    assert got[0] == 1 and (idx == start).all()


def test_the_compiled_step_refuses_bad_arguments_and_never_accepts_nan():
    """Step.solve: start and previous rows out of range (IndexError), a previous vertex of the wrong length,
    previous rows without multipliers, output buffers too small, wrong dtypes or lengths (one clear error each);
    NaN data give None (no plan claimed), as does a hard QP with no feasible plan. Step(...) refuses a second
    __init__, data of the wrong shapes and a twin that is not the row's negation; an uninitialised Step refuses
    to solve."""
    qp, AB = motor_qp(True)
    U, x, u_prev = a_constrained_step(qp, AB)
    step = qp._step
    assert step.solve(*step_args(qp, U, x, u_prev)) is not None
    m = qp.m
    bad = [
        (IndexError, "out of range", dict(start=np.array([m], dtype=np.intp))),
        (IndexError, "out of range", dict(start=np.array([-1], dtype=np.intp))),
        (IndexError, "out of range", dict(prev=(np.array([m + 3], dtype=np.intp), np.zeros(1), False))),
        (ValueError, "previous vertex", dict(prev=(np.arange(3, dtype=np.intp), np.zeros(3), True))),
        (ValueError, "entries", dict(prev=(np.arange(3, dtype=np.intp), np.zeros(2), False))),
        (TypeError, "together", dict(prev=(np.arange(3, dtype=np.intp), None, False))),
        (ValueError, "room", dict(cap=10)),
        (TypeError, "intp", dict(start=np.array([1.0]))),
        (ValueError, "entries", dict(start_lam=np.zeros(m - 1))),
    ]
    for exc, match, kw in bad:
        with pytest.raises(exc, match=match):
            step.solve(*step_args(qp, U, x, u_prev, **kw))
    with pytest.raises(ValueError, match="entries"):
        step.solve(*step_args(qp, U[:-1], x, u_prev))
    with pytest.raises(TypeError, match="14 arguments"):
        step.solve(*step_args(qp, U, x, u_prev)[:-1])
    Un = U.copy()
    Un[3] = np.nan
    assert step.solve(*step_args(qp, Un, x, u_prev)) is None
    assert step.solve(*step_args(qp, U, np.full_like(x, np.nan), u_prev)) is None
    # the layer itself refuses non-finite data before the kernel (SolverError), on both paths
    with pytest.raises(SolverError, match="non-finite"):
        qp.solve_from_unconstrained(Un, x, u_prev)

    args = (qp._das.problem, qp._H, np.ascontiguousarray(qp._h0), qp._Fxa, qp._order.astype(np.intp),
            qp._src.astype(np.intp), qp._slot.astype(np.intp))
    tail = (np.ascontiguousarray(qp._lam_tol), np.ascontiguousarray(qp._soft_f), qp.ns, qp.rho, 101, PIVOT_MIN,
            VIOLATION_TOL, (1e-9, 1e-9, 1e-9, 1e-9))
    kernel = cqp_module.dual_kernel
    twin = np.full(m, -1, dtype=np.intp)
    fresh = kernel.Step(*args, twin, *tail)  # no twins: each row its own dot
    assert fresh.solve(*step_args(qp, U, x, u_prev))[0] == step.solve(*step_args(qp, U, x, u_prev))[0]
    with pytest.raises(TypeError, match="already initialised"):
        fresh.__init__(*args, twin, *tail)
    wrong_twin = twin.copy()
    wrong_twin[qp.horizon + 1] = 0  # box row u_1 >= u_min is not the negation of u_0 <= u_max
    with pytest.raises(ValueError, match="negation|negated"):
        kernel.Step(*args, wrong_twin, *tail)
    later = twin.copy()
    later[0] = 5  # a twin must be an earlier row
    with pytest.raises(ValueError, match="twin"):
        kernel.Step(*args, later, *tail)
    with pytest.raises(ValueError, match="N, N"):
        kernel.Step(args[0], qp._H[:-1, :-1].copy(), *args[2:], twin, *tail)
    bad_order = args[4].copy()
    bad_order[0] = m
    with pytest.raises(ValueError, match="order"):
        kernel.Step(*args[:4], bad_order, *args[5:], twin, *tail)
    with pytest.raises(ValueError, match="entries"):
        kernel.Step(*args[:2], np.zeros(m - 1), *args[3:], twin, *tail)
    # a start with one row per sample is tried as a vertex only with a slot for each row: a row whose slot is N
    # (a slack's bound's) in a QP without slacks makes it no vertex; the dual active set settles from it (on the
    # hard QP's own constrained step) at the cold solve's plan
    hard, hAB = motor_qp(True, soft=False)
    N = hard.horizon
    hU, hx, hu = a_constrained_step(hard, hAB)
    cold = hard.solve_from_unconstrained(hU, hx, hu)
    slot = hard._slot.astype(np.intp)
    slot[0] = N
    hard_args = (hard._das.problem, hard._H, np.ascontiguousarray(hard._h0), hard._Fxa,
                 hard._order.astype(np.intp), hard._src.astype(np.intp), slot, np.full(hard.m, -1, dtype=np.intp),
                 np.ascontiguousarray(hard._lam_tol), np.ascontiguousarray(hard._soft_f), 0, hard.rho, 101,
                 PIVOT_MIN, VIOLATION_TOL, (1e-9, 1e-9, 1e-9, 1e-9))
    odd = kernel.Step(*hard_args)
    start = np.r_[0, np.arange(N + 1, 2 * N)].astype(np.intp)
    a = step_args(hard, hU, hx, hu, start=start, prev=(start.copy(), np.zeros(N), False))
    a[7] = 10_000
    got = odd.solve(*a)
    assert got is not None and got[0] == 2 and got[2] > 1
    np.testing.assert_allclose(a[9], cold.u, rtol=0, atol=1e-9)
    blank = kernel.Step.__new__(kernel.Step)
    with pytest.raises(ValueError, match="not initialised"):
        blank.solve(*step_args(qp, U, x, u_prev))


def test_the_switch_builds_the_step_only_when_asked(monkeypatch):
    """kernel=False builds no compiled step (the Python path), switching it on builds it; without a built kernel the
    switch is a clear RuntimeError and the default choice is the Python path."""
    qp, AB = motor_qp(False)
    assert not qp.kernel and qp._step is None
    qp.kernel = True
    assert qp.kernel and qp._step is not None
    monkeypatch.setattr(cqp_module, "dual_kernel", None)
    monkeypatch.setattr(cqp_module, "KERNEL", False)
    with pytest.raises(RuntimeError, match="not built"):
        motor_qp(True)
    assert not motor_qp(None)[0].kernel


def test_a_hard_infeasible_qp_is_none_in_the_kernel_and_a_clear_error_in_the_layer():
    """No plan keeps the hard current rows (as tests/test_constrained_qp's infeasible case): the compiled step gives
    up (None) and the layer then reports the infeasible QP from PIQP, as on the Python path."""
    A, B, C = motor_model(Ts=0.001, p=0)
    c_i = current_row(MotorParameters(), A.shape[0])
    for kernel in (True, False):
        qp = ConstrainedTrackingQP(A, B, C, horizon=30, qy=1e5, qu=1.0, u_min=40.0, u_max=48.0,
                                   current=(c_i, 0.5), current_soft=False, solver="active_set", kernel=kernel)
        x0 = np.array([5.0, 0.0, 0.0])
        U = qp.base.unconstrained(x0, np.full(30, 5.0), 0.0)
        if kernel:
            assert qp._step.solve(*step_args(qp, U, x0, 0.0)) is None
        with pytest.raises(SolverError, match="infeasible"):
            qp.solve_from_unconstrained(U, x0, 0.0)


@pytest.mark.parametrize("soft", [True, False])
def test_a_previous_vertex_shifted_off_the_rows_is_no_vertex(soft):
    """A previous vertex whose shift by one sample names row -1 (rows 0, 0, ...: row j + 1's predecessor of row 0)
    is not tried as a vertex (the range guard); the dual active set settles from the shifted working set at the cold
    solve's plan."""
    qp, AB = motor_qp(True, soft)
    U, x, u_prev = a_constrained_step(qp, AB)
    cold = motor_qp(True, soft)[0].solve_from_unconstrained(U, x, u_prev)
    n = qp.horizon + qp.ns
    a = step_args(qp, U, x, u_prev, prev=(np.zeros(n, dtype=np.intp), np.zeros(n), True))
    a[7] = 10_000
    got = qp._step.solve(*a)
    assert got is not None and got[0] == 2
    np.testing.assert_allclose(a[9][:qp.horizon], cold.u, rtol=0, atol=1e-9)


@pytest.mark.parametrize("reverse", [False, True], ids=["runs", "entry by entry"])
def test_a_vertex_with_a_zero_pivot_is_rejected(reverse):
    """Slots that put a row on a sample it does not involve (the first two upper rate rows' slots swapped: the row of
    u_0 - u_prev in slot 1 has no u_1) give G_A a zero diagonal entry: no vertex (as trtrs' failure on the Python
    path), the dual active set solves the ramp at the plan the right slots' vertex gives."""
    A, B, C = motor_model(Ts=0.001, p=4)
    N = 30
    ramp = ConstrainedTrackingQP(A, B, C, horizon=N, qy=1e5, qu=1.0, u_min=-20.0, u_max=20.0, rate_max=0.5,
                                 current=(current_row(MotorParameters(), A.shape[0]), 300.0), current_soft=False,
                                 solver="active_set", kernel=True)
    up = ramp._fam_rows[0][0]
    start = np.arange(up.start, up.stop, dtype=np.intp)
    problem = reversed_rows(ramp) if reverse else ramp._das.problem
    good = step_on(ramp, problem)
    slot = ramp._slot.astype(np.intp)
    slot[[up.start, up.start + 1]] = slot[[up.start + 1, up.start]]
    tol = (KKT_EXACT.primal, KKT_EXACT.dual, KKT_EXACT.stationarity, KKT_EXACT.complementarity)
    swapped = cqp_module.dual_kernel.Step(
        problem, ramp._H, np.ascontiguousarray(ramp._h0), ramp._Fxa, ramp._order.astype(np.intp),
        ramp._src.astype(np.intp), slot, np.full(ramp.m, -1, dtype=np.intp), np.ascontiguousarray(ramp._lam_tol),
        np.ascontiguousarray(ramp._soft_f), 0, ramp.rho, ramp._das.room, PIVOT_MIN, VIOLATION_TOL, tol)
    outs = []
    for st in (good, swapped):
        a = step_args(ramp, 2.0 * np.arange(1, N + 1), np.zeros(A.shape[0]), 0.0, start=start,
                      prev=(start.copy(), np.zeros(N), False))
        a[7] = 10_000
        outs.append((st.solve(*a), a[9]))
    assert outs[0][0][0] == 1 and outs[1][0][0] == 2
    np.testing.assert_allclose(outs[1][1], outs[0][1], rtol=0, atol=1e-9)


def step_init_args(qp):
    """Step(...)'s arguments for ``qp`` (no twins)."""
    return [qp._das.problem, qp._H, np.ascontiguousarray(qp._h0), qp._Fxa, qp._order.astype(np.intp),
            qp._src.astype(np.intp), qp._slot.astype(np.intp), np.full(qp.m, -1, dtype=np.intp),
            np.ascontiguousarray(qp._lam_tol), np.ascontiguousarray(qp._soft_f), qp.ns, qp.rho, 101, PIVOT_MIN,
            VIOLATION_TOL, (1e-9, 1e-9, 1e-9, 1e-9)]


def test_step_init_and_certify_refuse_bad_arguments():
    """Step(...) refuses an unready Problem, Fxa of the wrong shape, kmax < 1, rho <= 0, more slacks than rows and a
    slack's bound row (the last ns rows) whose slot is not N; Step.certify refuses the wrong number of arguments,
    rows out of range, multipliers of another length, and an uninitialised Step."""
    qp, AB = motor_qp(True)
    kernel = cqp_module.dual_kernel
    good = step_init_args(qp)
    assert kernel.Step(*good) is not None

    def with_(i, value):
        args = list(good)
        args[i] = value
        return args

    bad = [(ValueError, "not initialised", with_(0, kernel.Problem.__new__(kernel.Problem))),
           (ValueError, "Fxa", with_(3, np.ascontiguousarray(qp._Fxa[:-1]))),
           (ValueError, "Fxa", with_(3, np.zeros((qp.m, 0)))),
           (ValueError, "kmax", with_(12, 0)), (ValueError, "rho", with_(11, 0.0)),
           (ValueError, "rho", with_(11, float("nan")))]
    slot = good[6].copy()
    slot[qp.m - 1] = 0  # the slack's bound row in slot 0
    bad.append((ValueError, "slot", with_(6, slot)))
    for exc, match, args in bad:
        with pytest.raises(exc, match=match):
            kernel.Step(*args)
    # a Problem of one row and three columns: one input and two slacks, more slacks than rows
    tiny = kernel.Problem(np.ones((1, 1)), np.ones((1, 3)), np.array([0, 1], dtype=np.intp),
                          np.array([0], dtype=np.intp), np.ones(1))
    one = np.zeros(1, dtype=np.intp)
    with pytest.raises(ValueError, match="ns"):
        kernel.Step(tiny, np.ones((1, 1)), np.zeros(1), np.ones((1, 1)), one, one, np.ones(1, dtype=np.intp),
                    np.full(1, -1, dtype=np.intp), np.ones(1), np.zeros(1), 2, 1.0, 2, PIVOT_MIN, VIOLATION_TOL,
                    (1e-9, 1e-9, 1e-9, 1e-9))

    step = qp._step
    z, v, terms, rep = np.zeros(qp.nz), np.zeros(qp.m), np.zeros(3 * qp.nz), np.empty(4)
    idx, lam = np.array([0, 1], dtype=np.intp), np.ones(2)
    assert step.certify(z, idx, lam, v, terms, rep) in (0, 1)
    with pytest.raises(TypeError, match="6 arguments"):
        step.certify(z, idx, lam, v, terms)
    for rows in ([qp.m], [-1]):
        with pytest.raises(IndexError, match="out of range"):
            step.certify(z, np.array(rows, dtype=np.intp), np.ones(1), v, terms, rep)
    with pytest.raises(ValueError, match="entries"):
        step.certify(z, idx, np.ones(3), v, terms, rep)
    with pytest.raises(ValueError, match="entries"):
        step.certify(z, idx, lam, v, terms[:-1], rep)
    with pytest.raises(ValueError, match="not initialised"):
        kernel.Step.__new__(kernel.Step).certify(z, idx, lam, v, terms, rep)


def test_the_compiled_step_refuses_outputs_that_overlap_its_inputs():
    """Step.solve writes z, lam, idx, lamk and report while it reads u_unc, xa, start, start_lam and the previous
    rows and multipliers: any two of those buffers sharing bytes (an output over an input or over another output)
    is refused (ValueError), not solved into wrong numbers."""
    qp, AB = motor_qp(True, soft=False)  # nz = N: z can lie over u_unc
    U, x, u_prev = a_constrained_step(qp, AB)
    step = qp._step
    first = step_args(qp, U, x, u_prev)
    got = step.solve(*first)
    k = got[1]
    prev = (first[11][:k].copy(), first[12][:k].copy(), got[0] == 1)
    assert step.solve(*step_args(qp, U, x, u_prev, prev=prev)) is not None

    def overlap(mutate):
        a = step_args(qp, U.copy(), x, u_prev, prev=(prev[0].copy(), prev[1].copy(), prev[2]))
        mutate(a)
        with pytest.raises(ValueError, match="overlap"):
            step.solve(*a)

    overlap(lambda a: a.__setitem__(9, a[0]))  # z over u_unc

    def lamk_over_prev_lam(a):
        a[12][:k] = a[5]
        a[5] = a[12][:k]

    def idx_over_prev_idx(a):
        a[11][:k] = a[4]
        a[4] = a[11][:k]

    def report_in_lam(a):
        a[13] = a[10][2:6]

    def lamk_over_start_lam(a):
        a[12][:] = 0.0
        a[3] = a[12][:qp.m]

    overlap(lamk_over_prev_lam)
    overlap(idx_over_prev_idx)
    overlap(report_in_lam)
    overlap(lamk_over_start_lam)
