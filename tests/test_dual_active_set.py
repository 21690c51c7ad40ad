"""Tests of motorbench.dual_active_set and the exact paths of constrained_qp that use it: random strictly convex QPs
against quadprog and DAQP (seeded) on both paths (the compiled kernel and the Python reference), the kernel's
results equal to the Python path's, warm starts and the one-row-per-sample (vertex) solve equal to a cold solve, a
wrong working set rejected by the KKT certificate, path counts summing to the steps."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from motorbench import dual_active_set as das_module
from motorbench.constrained_qp import PATHS, ConstrainedTrackingQP, current_row
from motorbench.controllers import build_controller
from motorbench.dual_active_set import KERNEL, PIVOT_MIN, DualActiveSet
from motorbench.factory import build_context, build_plant, build_signals, initial_state
from motorbench.kkt import KKT_EXACT, check_kkt, check_kkt_rows
from motorbench.plant import MotorParameters
from motorbench.scenario import load_scenario
from motorbench.simulate import simulate

from .test_qp import motor_model

quadprog = pytest.importorskip("quadprog")
daqp = pytest.importorskip("daqp")
TOL = 1e-8
CONFIGS = Path(__file__).resolve().parents[1] / "configs"
BUILD = "python setup.py build_ext --inplace, or pip install -e ."
NO_KERNEL = f"motorbench.dual_kernel is not built ({BUILD})"
needs_kernel = pytest.mark.skipif(not KERNEL, reason=NO_KERNEL)
#: both solve paths: the compiled kernel (skipped when it is not built) and the Python reference
PATH_PARAMS = [pytest.param(True, id="kernel", marks=needs_kernel), pytest.param(False, id="python")]


def random_qp(rng, n, m, *, dependent=False):
    X = rng.normal(size=(n, n))
    H = X @ X.T + 0.1 * np.eye(n)
    q = rng.normal(size=n) * 5
    G = rng.normal(size=(m, n))
    if dependent:  # repeated and combined rows: the start set and joining rows can be linearly dependent
        G[1] = G[0]
        G[2] = G[0] + G[3]
    h = rng.uniform(0.1, 1.0, size=m)  # z = 0 is feasible
    return H, q, G, h


def dual_data(H, q, G, kernel=False):
    Hinv = np.linalg.inv(H)
    W = Hinv @ G.T
    M = G @ W
    return DualActiveSet(0.5 * (M + M.T), W.T, G, kernel=kernel), -Hinv @ q


@pytest.mark.parametrize("kernel", PATH_PARAMS)
@pytest.mark.parametrize("dependent", [False, True])
def test_random_qps_match_quadprog_and_daqp_from_any_start(dependent, kernel):
    rng = np.random.default_rng(11)
    for trial in range(60):
        n, m = int(rng.integers(3, 12)), int(rng.integers(4, 30))
        H, q, G, h = random_qp(rng, n, m, dependent=dependent and m >= 4)
        das, z_unc = dual_data(H, q, G, kernel)
        ref = quadprog.solve_qp(H, -q, -G.T, -h, 0)[0]
        ref2 = daqp.solve(H, q, G, h, np.full(m, -1e30))[0]
        np.testing.assert_allclose(ref, ref2, atol=1e-8)
        b = G @ z_unc - h
        for start in (np.zeros(0, dtype=int), np.flatnonzero(b > 0), rng.choice(m, size=min(m, n), replace=False)):
            res = das.solve(b, z_unc, np.sort(start), 1.0 + np.abs(h), max_steps=200)
            assert res is not None, (trial, start)
            lam = np.zeros(m)
            lam[res.idx] = res.lam
            assert check_kkt(H, q, G, h, res.z, lam, KKT_EXACT).ok
            assert np.max(np.abs(res.z - ref)) < TOL * max(1.0, np.max(np.abs(ref)))
            # its last violation vector is G z - h on every row (working rows included), scaled
            np.testing.assert_allclose(res.violation, (G @ res.z - h) / (1.0 + np.abs(h)), rtol=0, atol=1e-12)


@pytest.mark.parametrize("kernel", PATH_PARAMS)
def test_larger_random_qps_match_daqp_from_warm_and_wrong_starts(kernel):
    """Sizes like the MPC's (up to 40 variables, 120 rows): many joins and leaves, drops anywhere in the packed
    factor; from the right set, a perturbed one (rows swapped), a wrong one and none, with and without start
    multipliers for phase 1, the result equals DAQP's."""
    rng = np.random.default_rng(21)
    for trial in range(12):
        n, m = int(rng.integers(15, 41)), int(rng.integers(40, 121))
        H, q, G, h = random_qp(rng, n, m)
        q *= 4.0  # far from feasible: many active rows
        das, z_unc = dual_data(H, q, G, kernel)
        ref, _, flag, _ = daqp.solve(H, q, G, h, np.full(m, -1e30))
        assert flag >= 1
        b = G @ z_unc - h
        act = np.flatnonzero(G @ ref - h > -1e-9 * (1 + np.abs(h)))
        swapped = np.union1d(act[1:], rng.choice(m, size=3, replace=False))
        starts = (act, swapped, rng.choice(m, size=min(m, n), replace=False), np.zeros(0, dtype=int))
        # phase 1 from multipliers given per row (negative ones read as 0) or by dropping the most negative
        for start, start_lam in [(s, None) for s in starts] + [(s, rng.normal(size=m)) for s in starts]:
            res = das.solve(b, z_unc, rng.permutation(start), 1.0 + np.abs(h), max_steps=400, start_lam=start_lam)
            assert res is not None, (trial, start)
            assert np.max(np.abs(res.z - ref)) < TOL * max(1.0, np.max(np.abs(ref)))
            lam = np.zeros(m)
            lam[res.idx] = res.lam
            assert check_kkt(H, q, G, h, res.z, lam, KKT_EXACT).ok


@pytest.mark.parametrize("kernel", PATH_PARAMS)
def test_infeasible_rows_are_reported_as_none(kernel):
    H = np.eye(2)
    G = np.array([[1.0, 0.0], [-1.0, 0.0]])
    h = np.array([-1.0, -1.0])  # z0 <= -1 and z0 >= 1
    das, z_unc = dual_data(H, np.zeros(2), G, kernel)
    assert das.solve(G @ z_unc - h, z_unc, np.zeros(0, dtype=int), 1.0 + np.abs(h), max_steps=50) is None
    # from a start holding both rows (they depend on each other: one is dropped, the other's pure dual step
    # finds no multiplier to block it), and a zero row that is violated
    assert das.solve(G @ z_unc - h, z_unc, np.array([0, 1]), 1.0 + np.abs(h), max_steps=50) is None
    G0 = np.array([[1.0, 0.0], [0.0, 0.0]])
    h0 = np.array([1.0, -1.0])  # 0 <= -1
    das0, z0 = dual_data(H, np.ones(2), G0, kernel)
    assert das0.solve(G0 @ z0 - h0, z0, np.zeros(0, dtype=int), 1.0 + np.abs(h0), max_steps=50) is None


# ----------------------------------------------------------------------------------------------------------
# the compiled kernel against the Python reference
# ----------------------------------------------------------------------------------------------------------
def assert_same(ref, got, scale, rel=1e-12, vrel=1e-12):
    """The two paths' results: the same working set (as a set; its order is the factor's) after the same number of
    working-set changes, multipliers, plan and dz within ``rel`` relative and violations within ``vrel`` scale."""
    assert (ref is None) == (got is None)
    if ref is None:
        return
    np.testing.assert_array_equal(np.sort(got.idx), np.sort(ref.idx))
    order = np.argsort(ref.idx)
    back = np.argsort(got.idx)
    lam_scale = max(1.0, float(np.max(np.abs(ref.lam), initial=0.0)))
    np.testing.assert_allclose(got.lam[back], ref.lam[order], rtol=0, atol=rel * lam_scale)
    z_scale = max(1.0, float(np.max(np.abs(ref.z))))
    np.testing.assert_allclose(got.z, ref.z, rtol=0, atol=rel * z_scale)
    np.testing.assert_allclose(got.dz, ref.dz, rtol=0, atol=rel * z_scale)
    np.testing.assert_allclose(got.violation, ref.violation, rtol=0, atol=vrel * scale)
    assert got.steps == ref.steps


@needs_kernel
@pytest.mark.parametrize("dependent", [False, True])
def test_the_kernel_equals_the_python_path_on_random_qps(dependent):
    """From the right set, a perturbed one (rows swapped), a wrong one and none, with and without start multipliers
    (phase 1 from them or dropping the most negative), with repeated and combined rows (the start factor and joining
    rows meet dependent rows), and with max_steps too small (both give up, None): the same working set, multipliers
    and plan to ~1e-12 relative, after the same number of working-set changes. Starts have at most as many rows as
    variables: a start with more must drop rows whose pivots are rounding (~1e-13 M_jj against PIVOT_MIN), and there
    the paths may drop different ones (both valid, the same plan)."""
    rng = np.random.default_rng(31)
    compared = gave_up = 0
    for _ in range(60):
        n, m = int(rng.integers(4, 41)), int(rng.integers(8, 121))
        H, q, G, h = random_qp(rng, n, m, dependent=dependent)
        q *= float(rng.choice([1.0, 4.0]))
        py, z_unc = dual_data(H, q, G, kernel=False)
        ker, _ = dual_data(H, q, G, kernel=True)
        b = G @ z_unc - h
        rs = 1.0 + np.abs(h)
        ref = py.solve(b, z_unc, np.zeros(0, dtype=int), rs, max_steps=1000)
        act = ref.idx
        swapped = np.union1d(act[1:], rng.choice(m, size=2, replace=False))[:n]
        wrong = rng.choice(m, size=min(m, n), replace=False)
        starts = [act, swapped, wrong, np.zeros(0, dtype=int)]
        if dependent:
            starts.append(np.array([0, 1, 2, 3]))  # G[1] = G[0], G[2] = G[0] + G[3]: the factor drops two
        for start in starts:
            for start_lam in (None, rng.normal(size=m)):
                for max_steps in (1000, 2):
                    a = py.solve(b, z_unc, start, rs, max_steps=max_steps, start_lam=start_lam)
                    c = ker.solve(b, z_unc, start, rs, max_steps=max_steps, start_lam=start_lam)
                    assert_same(a, c, float(np.max(np.abs(b / rs))))
                    compared += 1
                    gave_up += a is None
    assert compared == 60 * 16 + (60 * 4 if dependent else 0) and 50 < gave_up < compared // 2


def tiny_rows_qp(rng):
    """A QP whose first third of rows is scaled by 1e-6 and sits 0.5 tol inside its bound at z_unc: their huge
    row_scale / M_jj can make a row within tol (or a working row's own residual) score highest, so the join falls
    back to the most violated row outside the working set."""
    n, m = int(rng.integers(3, 8)), int(rng.integers(4, 15))
    G = rng.normal(size=(m, n))
    G[:m // 3] *= 1e-6
    H = np.eye(n) + 0.1 * np.diag(rng.random(n))
    q = rng.normal(size=n) * 3
    h = rng.normal(size=m)
    z_unc = -np.linalg.solve(H, q)
    h[:m // 3] = G[:m // 3] @ z_unc - 0.5e-10 * (1.0 + np.abs(h[:m // 3]))
    return H, q, G, h


@needs_kernel
def test_the_kernel_equals_the_python_path_where_the_join_falls_back():
    """On the tiny-rows QPs, solved from no working rows, both paths take the same decisions: the same working sets
    after the same number of changes, or both give up (the join's fallback is taken 215 times in 212 of these 300
    solves, counted on the Python path). These QPs are ill-conditioned on purpose (multipliers up to 2e8), so the
    values agree to 4.2e-12 relative (plans, multipliers) and the violations to 2.6e-10 of max |b / row_scale|."""
    rng = np.random.default_rng(3)
    for _ in range(300):
        H, q, G, h = tiny_rows_qp(rng)
        py, z_unc = dual_data(H, q, G, kernel=False)
        ker, _ = dual_data(H, q, G, kernel=True)
        rs = 1.0 + np.abs(h)
        b = G @ z_unc - h
        a = py.solve(b, z_unc, np.zeros(0, dtype=int), rs, max_steps=200)
        c = ker.solve(b, z_unc, np.zeros(0, dtype=int), rs, max_steps=200)
        assert_same(a, c, float(np.max(np.abs(b / rs))), rel=1e-11, vrel=1e-9)


@needs_kernel
@pytest.mark.parametrize("soft", [True, False])
def test_the_kernel_and_the_python_path_plan_the_same_on_the_shipped_limits_scenario(soft):
    """The constrained QPs of configs/limits-case3.yaml's transition (the first 1.3 s of MPC_p's loop, soft and hard
    current rows), each solved by ConstrainedTrackingQP(solver="active_set") with the kernel and with the Python
    path: the same path on every step and the same plans to 2e-11 V (on the worst step, with hard rows, each path's
    plan is within ~7e-12 V of a long-double solve of the same working set: the conditioning of M_WW; their
    difference reaches 1.2e-11 V)."""
    sc = load_scenario(CONFIGS / "limits-case3.yaml").with_overrides({"duration": 1.3,
                                                                       "constraints.current_soft": soft})
    spec = next(c for c in sc.controllers if c.label == "MPC_p")
    ctx = build_context(sc)

    def make():
        return build_controller(spec.type, ctx, label="MPC_p", params={**dict(spec.params),
                                                                         "qp_solver": "active_set"})

    ctrl = make()
    calls = []
    original = ctrl.cqp.solve_from_unconstrained

    def hook(u_unc, x0, u_prev):
        calls.append((np.array(u_unc), np.array(x0), float(u_prev)))
        return original(u_unc, x0, u_prev)

    ctrl.cqp.solve_from_unconstrained = hook
    signals = build_signals(sc, sc.seed)
    plant = build_plant(sc)
    simulate(ctrl, plant, signals, initial_state=initial_state(sc, plant, signals))
    plans = {}
    for kernel in (True, False):
        cqp = make().cqp
        cqp.kernel = False  # the exact step's Python path, its dual active set on either path
        cqp._das.kernel = kernel
        sols = [cqp.solve_from_unconstrained(*c) for c in calls]
        plans[kernel] = (np.array([s.u for s in sols]), [s.status for s in sols], cqp.stats())
    assert plans[True][2]["qp_active_set"] > 50 and plans[True][2]["qp_last_resort"] == 0
    assert plans[True][1] == plans[False][1]
    np.testing.assert_allclose(plans[True][0], plans[False][0], rtol=0, atol=2e-11)


def small_qp():
    """Two rows of z <= 1 active at the optimum of 1/2 |z - (2, 2, 0)|^2 (and one inactive)."""
    H, q = np.eye(3), -np.array([2.0, 2.0, 0.0])
    G = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    h = np.ones(3)
    return H, q, G, h


def test_the_kernel_is_chosen_when_first_needed_and_a_refusal_falls_back(monkeypatch):
    """kernel=False builds nothing for the kernel; switching it on later builds it (the kernel's solve then equals
    the Python path's), and without a kernel that switch is a clear error. A kernel module that refuses the data
    (e.g. one left from an older source) makes the default choice the Python path, with a warning; kernel=True
    passes the refusal on."""
    H, q, G, h = small_qp()
    das, z_unc = dual_data(H, q, G, kernel=False)
    b, rs = G @ z_unc - h, 1.0 + np.abs(h)
    ref = das.solve(b, z_unc, np.zeros(0, dtype=int), rs, max_steps=10)
    assert sorted(ref.idx.tolist()) == [0, 1]
    if KERNEL:
        das.kernel = True
        assert das.kernel
        assert_same(ref, das.solve(b, z_unc, np.zeros(0, dtype=int), rs, max_steps=10), 1.0)
    built = []

    class Refuses:
        def __init__(self, *args):
            built.append(args)
            raise TypeError("an older interface")

    monkeypatch.setattr(das_module, "dual_kernel", SimpleNamespace(Problem=Refuses))
    off, _ = dual_data(H, q, G, kernel=False)
    assert not built and not off.kernel
    with pytest.warns(UserWarning, match="refused the data"):
        auto, _ = dual_data(H, q, G, kernel=None)
    assert len(built) == 1 and not auto.kernel
    assert_same(ref, auto.solve(b, z_unc, np.zeros(0, dtype=int), rs, max_steps=10), 1.0)
    with pytest.raises(TypeError, match="older interface"):
        dual_data(H, q, G, kernel=True)
    with pytest.raises(TypeError, match="older interface"):
        off.kernel = True
    assert not off.kernel
    monkeypatch.setattr(das_module, "dual_kernel", None)
    with pytest.raises(RuntimeError, match="not built"):
        off.kernel = True
    with pytest.raises(RuntimeError, match="not built"):
        dual_data(H, q, G, kernel=True)
    assert not dual_data(H, q, G, kernel=None)[0].kernel


@pytest.mark.parametrize("kernel", PATH_PARAMS)
def test_start_rows_out_of_range_are_refused_on_both_paths(kernel):
    """A negative start row is not counted from the end (numpy's take would wrap it): both paths refuse it, and a
    row past the last; no rows at all is refused when the solver is made."""
    H, q, G, h = small_qp()
    das, z_unc = dual_data(H, q, G, kernel)
    b, rs = G @ z_unc - h, 1.0 + np.abs(h)
    for bad in ([-1], [0, -3], [3], [1, 7]):
        with pytest.raises(IndexError, match="out of range for 3 rows"):
            das.solve(b, z_unc, np.array(bad), rs, max_steps=10)
    assert das.solve(b, z_unc, np.array([2, 0]), rs, max_steps=10) is not None
    with pytest.raises(ValueError, match="at least one row"):
        DualActiveSet(np.zeros((0, 0)), np.zeros((0, 3)), np.zeros((0, 3)), kernel=kernel)
    # data of mismatched shapes are refused by both paths alike (not handed to the Python path by a kernel refusal)
    for M, WT, Gm in ((np.eye(3)[:2], np.eye(3), np.eye(3)), (np.eye(3), np.eye(3)[:2], np.eye(3)[:2]),
                      (np.eye(3), np.eye(3), np.eye(3)[:, :2])):
        with pytest.raises(ValueError, match=r"M \(m, m\) and WT, G \(m, nz\) of one shape"):
            DualActiveSet(M, WT, Gm, kernel=kernel)


def test_nan_data_give_the_same_answer_on_both_paths():
    """A NaN in the dual's linear term (rounding broken down upstream) never raises inside the solve and never gives
    an all-finite result (its plan or its violations carry the NaN, so the caller's certificate says no); the kernel
    and the Python path agree on None versus a result."""
    outcomes = {}
    for path in ((False, True) if KERNEL else (False,)):
        rng = np.random.default_rng(5)
        got = []
        for trial in range(40):
            n, m = int(rng.integers(3, 10)), int(rng.integers(4, 20))
            H, q, G, h = random_qp(rng, n, m)
            das, z_unc = dual_data(H, q, G, path)
            b = G @ z_unc - h
            b[int(rng.integers(m))] = np.nan
            start = np.sort(rng.choice(m, size=min(m, n) // 2, replace=False))
            lam = rng.normal(size=m) if trial % 2 else None
            res = das.solve(b, z_unc, start, 1.0 + np.abs(h), max_steps=50, start_lam=lam)
            got.append(None if res is None else bool(np.isfinite(res.z).all() and np.isfinite(res.violation).all()))
        assert not any(got), path
        outcomes[path] = got
    if KERNEL:
        assert outcomes[True] == outcomes[False]


# ----------------------------------------------------------------------------------------------------------
# the compiled kernel's entry point, called directly
# ----------------------------------------------------------------------------------------------------------
def csr(G):
    rows, cols = np.nonzero(G)
    return np.searchsorted(rows, np.arange(G.shape[0] + 1)).astype(np.intp), cols.astype(np.intp), G[rows, cols]


def kernel_problem(G, H=None):
    """A dual_kernel.Problem of the rows G (H = I by default), with its M, WT and unconstrained data."""
    H = np.eye(G.shape[1]) if H is None else H
    WT = np.ascontiguousarray(np.linalg.solve(H, G.T).T)
    M = np.ascontiguousarray(G @ WT.T)
    return das_module.dual_kernel.Problem(M, WT, *csr(G)), M, WT


def kernel_solve(problem, b, z_unc, start, rs, *, kmax, max_steps=50, start_lam=None, tol=1e-10):
    m, nz = b.size, z_unc.size
    out = (np.empty(kmax, dtype=np.intp), np.empty(kmax), np.empty(nz), np.empty(nz), np.empty(m))
    got = problem.solve(b, z_unc, np.asarray(start, dtype=np.intp), rs, start_lam, max_steps, tol, PIVOT_MIN, kmax,
                        *out)
    return got, out


@needs_kernel
def test_a_kernel_problem_is_initialised_once():
    """A second __init__ is refused (valid or not: the first one's data stays, the solve is unchanged; a half-made
    object used to crash the solve), an object whose only __init__ failed is not initialised and can still be
    initialised, and one never initialised refuses to solve."""
    H, q, G, h = small_qp()
    problem, M, WT = kernel_problem(G)
    z_unc = -q
    b, rs = G @ z_unc - h, 1.0 + np.abs(h)
    first, out = kernel_solve(problem, b, z_unc, [], rs, kmax=4)
    assert first == (2, 2)
    with pytest.raises(TypeError, match="already initialised"):
        problem.__init__(M, WT, *csr(G))
    with pytest.raises(TypeError, match="already initialised"):
        problem.__init__(np.eye(1), np.zeros((1, 3)), None, None, None)
    again, out2 = kernel_solve(problem, b, z_unc, [], rs, kmax=4)
    assert again == first
    np.testing.assert_array_equal(out2[2], out[2])
    fresh = das_module.dual_kernel.Problem.__new__(das_module.dual_kernel.Problem)
    with pytest.raises(ValueError, match="not initialised"):
        kernel_solve(fresh, b, z_unc, [], rs, kmax=4)
    with pytest.raises(TypeError):
        fresh.__init__(M, WT, csr(G)[0], None, None)  # M and WT taken, then Gi refused
    with pytest.raises(ValueError, match="not initialised"):
        kernel_solve(fresh, b, z_unc, [], rs, kmax=4)
    fresh.__init__(M, WT, *csr(G))
    assert kernel_solve(fresh, b, z_unc, [], rs, kmax=4)[0] == first


@needs_kernel
def test_a_kernel_problem_keeps_its_own_copy_of_the_rows():
    """G's CSR arrays are copied: changing the caller's arrays afterwards (here to other valid columns and values)
    changes nothing; M and WT, held, are only read at checked rows. No rows (m = 0) are refused."""
    H, q, G, h = small_qp()
    z_unc = -q
    b, rs = G @ z_unc - h, 1.0 + np.abs(h)
    Gp, Gi, Gx = csr(G)
    WT = np.ascontiguousarray(G)
    M = G @ G.T
    problem = das_module.dual_kernel.Problem(M, WT, Gp, Gi, Gx)
    before, out = kernel_solve(problem, b, z_unc, [], rs, kmax=4)
    violation = out[4].copy()
    Gi[:] = Gi[::-1]
    Gx *= 3.0
    Gp[1:] = Gp[-1]
    after, out2 = kernel_solve(problem, b, z_unc, [], rs, kmax=4)
    assert after == before == (2, 2)
    np.testing.assert_array_equal(out2[4], violation)
    with pytest.raises(ValueError, match="m >= 1"):
        das_module.dual_kernel.Problem(np.zeros((0, 0)), np.zeros((0, 3)), np.zeros(1, dtype=np.intp),
                                       np.zeros(0, dtype=np.intp), np.zeros(0))


@needs_kernel
def test_the_kernel_room_and_its_arguments_are_checked():
    """kmax: more than the start set's size and at most max(that size, m) + 1 (the workspace grows with its square);
    with no room for a second row (kmax = 1, an empty start, no start multipliers) the solve gives up (None) where
    kmax = 2 settles both rows. Each scalar argument is checked as it is converted (the first bad one is reported),
    and start rows must be in range."""
    H, q, G, h = small_qp()
    problem, M, WT = kernel_problem(G)
    z_unc = -q
    b, rs = G @ z_unc - h, 1.0 + np.abs(h)
    assert kernel_solve(problem, b, z_unc, [], rs, kmax=1)[0] is None
    got, out = kernel_solve(problem, b, z_unc, [], rs, kmax=2)
    assert got == (2, 2) and sorted(out[0][:2].tolist()) == [0, 1]
    assert kernel_solve(problem, b, z_unc, [0, 0, 1, 1, 1], rs, kmax=6)[0] == (2, 3)  # max(5, m) + 1
    for start, kmax in (([], 5), ([0, 1], 2), ([0, 0, 1, 1, 1], 7), ([], 2**40)):
        with pytest.raises(ValueError, match="kmax"):
            problem.solve(b, z_unc, np.asarray(start, dtype=np.intp), rs, None, 50, 1e-10, PIVOT_MIN, kmax,
                          *[None] * 5)
    out = (np.empty(4, dtype=np.intp), np.empty(4), np.empty(3), np.empty(3), np.empty(3))
    start = np.zeros(0, dtype=np.intp)
    with pytest.raises(TypeError, match="integer"):
        problem.solve(b, z_unc, start, rs, None, "50", "tol", PIVOT_MIN, 4, *out)
    with pytest.raises(TypeError, match="real number"):
        problem.solve(b, z_unc, start, rs, None, 50, "tol", "pivot", 4, *out)
    with pytest.raises(TypeError, match="integer"):
        problem.solve(b, z_unc, start, rs, None, 50, 1e-10, PIVOT_MIN, 4.0, *out)
    with pytest.raises(IndexError, match="out of range"):
        problem.solve(b, z_unc, np.array([-1]), rs, None, 50, 1e-10, PIVOT_MIN, 4, *out)


MODEL = motor_model(Ts=0.001, p=4)


def closed_loop(qp: ConstrainedTrackingQP, steps=80, seed=5):
    """A closed loop through a reference step and a disturbance: the (u_unc, x0, u_prev) of every step."""
    A, B, _ = MODEL
    rng = np.random.default_rng(seed)
    N = qp.horizon
    x, u_prev = np.zeros(A.shape[0]), 0.0
    out = []
    for k in range(steps):
        if k == 40:
            x[2:5] = [-2e3, -50.0, -1.0]
        U = qp.base.unconstrained(x, np.full(N, 2.0), 0.0, u_prev)
        out.append((U, x.copy(), u_prev))
        sol = qp.solve_from_unconstrained(U, x, u_prev)
        u_prev = float(sol.u[0])
        x = A @ x + B * u_prev + rng.normal(size=A.shape[0]) * 1e-4
    return out


def make(solver="active_set", soft=True, kernel=None):
    A, B, C = MODEL
    c_i = current_row(MotorParameters(), A.shape[0])
    return ConstrainedTrackingQP(A, B, C, horizon=50, qy=1e5, qu=1.0, u_min=-20.0, u_max=20.0, rate_max=0.5,
                                 current=(c_i, 3.0), current_soft=soft, solver=solver, kernel=kernel)


@pytest.mark.parametrize("solver", ["active_set", "piqp"])
@pytest.mark.parametrize("soft", [False, True])
def test_warm_started_and_vertex_solves_equal_a_cold_solve(solver, soft):
    """Every step of a closed loop, solved warm (the previous working set shifted by one sample; one-row-per-sample
    sets as a triangular vertex solve), equals the same QP solved by a fresh instance (cold start). The exact step's
    Python path (its vertex solves are observed here); the compiled step equals it (tests/test_exact_step.py)."""
    qp = make(solver, soft, kernel=False)
    vertex, shifted = [], []
    original = qp._vertex

    def checked(A, h, rs, q):  # count the vertex solves the loop takes; their products are the dense ones
        got = original(A, h, rs, q)
        if A is None:  # the previous vertex's rows shifted directly: the same set as the shifted start's
            assert got is not None
            np.testing.assert_array_equal(np.sort(got[1]), np.sort(qp._start(None, h)))
            shifted.append(got)
        vertex.append(got)
        if got is not None:
            z, idx, lam_idx, (Hz, q_, Gl), v = got
            # stationarity holds in the vertex's own terms (Hz and Gl are checked against dense products below)
            np.testing.assert_allclose(Hz + q_ + Gl, 0.0, rtol=0, atol=1e-9 * max(1.0, np.max(np.abs([Hz, q_, Gl]))))
            np.testing.assert_allclose(Hz, qp.Hz @ z, rtol=0, atol=1e-12 * np.max(np.abs(qp.Hz @ z)))
            Gl_ref = lam_idx @ qp.G[idx]
            np.testing.assert_allclose(Gl, Gl_ref, rtol=0, atol=1e-12 * max(1.0, np.max(np.abs(Gl_ref))))
            np.testing.assert_allclose(v, (qp.G @ z - h) / rs, rtol=0, atol=1e-13)
        return got

    qp._vertex = checked
    for U, x, u_prev in closed_loop(make(solver, soft)):
        warm = qp.solve_from_unconstrained(U, x, u_prev)
        cold = make(solver, soft).solve_from_unconstrained(U, x, u_prev)
        assert warm.status == "fast_path" or (warm.kkt is not None and warm.kkt.ok)
        np.testing.assert_allclose(warm.u, cold.u, rtol=0, atol=1e-9)
    assert qp.counts["active_set"] >= 20
    assert sum(v is not None for v in vertex) >= 5  # the vertex solve was taken
    assert len(shifted) >= 3  # ... also from the previous vertex's rows


def test_a_wrong_vertex_working_set_is_rejected_and_the_solve_recovers():
    """A one-row-per-sample working set that is not optimal (every sample at the upper voltage bound) is solved as a
    vertex, fails the KKT certificate, and the dual active set then finds the cold solve's optimum (the Python path
    of the exact step, whose start set is replaced here; the compiled step from the same start: below)."""
    steps = closed_loop(make(), steps=45)
    probe = make()
    U, x, u_prev = next(s for s in steps if not probe.rows_satisfied(*s))
    ref = make().solve_from_unconstrained(U, x, u_prev)
    qp = make(kernel=False)
    N = qp.horizon
    h = qp.rhs(x, u_prev)
    wrong = np.r_[np.arange(N), qp.m - 1]  # u <= u_max held everywhere, slack at zero
    q = np.r_[-(qp.base.hessian @ U), np.full(qp.ns, qp.rho)]
    rs = 1.0 + np.abs(h)
    z, idx, lam_idx, terms, v = qp._vertex(wrong, h, rs, q)
    Hz, Gl = terms[0], terms[2]
    lam = np.zeros(qp.m)
    lam[idx] = lam_idx
    np.testing.assert_allclose(z[:N], qp.u_max, rtol=0, atol=1e-9)
    assert not check_kkt(qp.Hz, q, qp.G, h, z, lam, KKT_EXACT).ok
    assert not check_kkt_rows(qp.Hz, q, qp.G, h, z, idx, lam_idx, rs, KKT_EXACT).ok
    # the vertex's own products (from its gathered block and the stacked families) are the dense ones, and the
    # certificate on them says no as well
    np.testing.assert_allclose(Hz, qp.Hz @ z, rtol=0, atol=1e-12 * np.max(np.abs(qp.Hz @ z)))
    np.testing.assert_allclose(Gl, lam_idx @ qp.G[idx], rtol=0, atol=1e-12 * np.max(np.abs(lam_idx @ qp.G[idx])))
    np.testing.assert_allclose(v, (qp.G @ z - h) / rs, rtol=0, atol=1e-13)
    assert not check_kkt_rows(qp.Hz, q, qp.G, h, z, idx, lam_idx, rs, KKT_EXACT, violation=v, terms=terms).ok
    qp._prev = (wrong, np.zeros(wrong.size), False)  # the wrong set as this step's warm start (no multipliers)
    qp._start = lambda u_unc, h: wrong
    sol = qp.solve_from_unconstrained(U, x, u_prev)
    # from a start this far off the dual active set may need more than max_iter changes: then PIQP + polishing
    assert sol.status in ("active_set", "last_resort") and sol.kkt is not None and sol.kkt.ok
    np.testing.assert_allclose(sol.u, ref.u, rtol=0, atol=1e-9)
    assert qp._das.solve(qp.G @ np.r_[U, -1.0] - h, np.r_[U, -1.0], wrong, 1.0 + np.abs(h), max_steps=10_000) \
        is not None  # and it does settle given the steps


@pytest.mark.parametrize("solver", ["active_set", "piqp", "piqp_direct"])
def test_path_counts_sum_to_the_steps_and_name_every_path(solver):
    qp = make(solver, soft=True)
    steps = closed_loop(qp, steps=60)
    st = qp.stats()
    assert sum(st[f"qp_{p}"] for p in PATHS) == len(steps)
    if solver == "piqp_direct":  # PIQP (polished) on every step off the fast path, the active set skipped
        assert st["qp_active_set"] == 0 and st["qp_piqp_polished"] > 0
        assert st["qp_piqp_polished"] + st["qp_piqp"] + st["qp_fast_path"] == len(steps)
    else:
        assert st["qp_active_set"] > 0


def test_dropping_a_row_updates_the_factor_to_the_reduced_matrix():
    """Both ways of removing a working row (trailing-block update behind it, or a fresh factor when that is cheaper)
    give the Cholesky factor of the reduced matrix, also after rows joined the packed factor one by one."""
    rng = np.random.default_rng(4)
    X = rng.normal(size=(12, 20))
    M = X @ X.T
    das = DualActiveSet(M, np.eye(12), np.eye(12))
    idx = np.arange(12)
    for p in range(12):
        assert das.factor(idx) < 0
        rest = np.delete(idx, p)
        assert das.drop(rest, p)
        np.testing.assert_allclose(das.factor_dense(11), np.linalg.cholesky(M[np.ix_(rest, rest)]), rtol=0,
                                   atol=1e-10)
    # repeated drops from a factor of permuted rows
    order = rng.permutation(12)
    assert das.factor(order) < 0
    for p in (3, 9, 0, 7, 5):
        order = np.delete(order, p)
        assert das.drop(order, p)
        np.testing.assert_allclose(das.factor_dense(order.size), np.linalg.cholesky(M[np.ix_(order, order)]),
                                   rtol=0, atol=1e-10)
    # a long tail behind the leaving row (the unpacked trailing update, t > 4) on a larger factor, whose buffer
    # holds stale entries beyond the current factor
    X = rng.normal(size=(70, 90))
    M = X @ X.T / 90.0
    das = DualActiveSet(M, np.eye(70), np.eye(70))
    order = rng.permutation(70)
    assert das.factor(order) < 0
    for p in (60, 45, 50, 40, 62, 30):
        order = np.delete(order, p)
        assert das.drop(order, p)
        np.testing.assert_allclose(das.factor_dense(order.size), np.linalg.cholesky(M[np.ix_(order, order)]),
                                   rtol=0, atol=1e-10)


def test_a_start_row_that_depends_on_earlier_ones_is_found():
    """The start factor names the first working row in the span of the rows before it (the solve drops it)."""
    rng = np.random.default_rng(8)
    G = rng.normal(size=(6, 4))
    G[4] = G[0] - 2.0 * G[2]
    M = G @ G.T
    das = DualActiveSet(M, G, G)
    assert das.factor(np.array([0, 1, 2, 3])) < 0
    assert das.factor(np.array([0, 2, 4, 1])) == 2
    assert das.factor(np.array([4, 5, 0, 2])) == 3
