"""The QP layer against peer solvers on RECORDED closed-loop QP sequences.

Recording: the flat MPC runs its straightforward loop (``lean=False``) on a scenario and every
``TrackingQP.solve(x0, r, u*, u_prev)`` call is captured. From the data, with the same ``TrackingQP``, each
step's gradient ``g`` and unconstrained plan ``U_unc = -H^-1 g`` are precomputed, so every contender gets its
natural input (``U_unc`` for the lean layer, ``g`` for everyone else) and only the solve (including the data
update of a reused workspace) is timed. Reference: quadprog (Goldfarb-Idnani dual active set, exact to rounding)
on every step.

Box-only sequences (the shipped configs' QP). Contenders (each set up once per sequence and repeat; warm-started
where the API allows):
    lean layer (active set)  TrackingQP(constrained="active_set").solve_from_unconstrained: fast path, exact
                         active set from the previous step's set shifted by one sample, PIQP last
    lean layer (default) TrackingQP(constrained="piqp").solve_from_unconstrained, the default: fast path, the same
                         exact active set (at most min(max(20, N/5), 30) active sets), else PIQP polished to
                         the exact solve of the bounds it identifies
    fast path + PIQP     fast path, else PIQP dense with TrackingQP's tolerances (called directly)
    PIQP dense (tight)   PIQP every step, TrackingQP's tightened tolerances (what fast_path=False does)
    PIQP dense (default) PIQP every step, PIQP's default tolerances
    PIQP sparse (tight)  PIQP's sparse interface, TrackingQP's tolerances
    DAQP                 daqp.Model: workspace reused, working set kept from the previous solve (warm start)
    OSQP                 warm_starting, eps_abs = eps_rel = 1e-8, polishing
    ProxQP dense         box constraints, WARM_START_WITH_PREVIOUS_RESULT, eps_abs = 1e-9
    Clarabel             interior point (no warm start), data update of one solver, tolerances 1e-10
    quadprog             factorized (Cholesky inverse passed once), no warm start; also the reference

Sequences with rows (input increment and armature current, constrained_qp.ConstrainedTrackingQP): the flat MPC's
lean loop is run with the limits and every ``solve_from_unconstrained(U_unc, x0, u_prev)`` is captured; each step's
QP in z = [U; s] is ``min 1/2 z'H_z z + q'z s.t. G z <= h``. Contenders (ROW_CONTENDERS):
    QP layer (active set)  ConstrainedTrackingQP(solver="active_set"): fast path, exact dual active set from the
                         previous step's working set and multipliers shifted by one sample (vertex sets by
                         substitution on G's rows; the exact step in the compiled dual_kernel where built),
                         up to 60 working-set changes, KKT-certified; PIQP + polish last (counted)
    QP layer (default)   ConstrainedTrackingQP(solver="piqp"), the default: fast path, the same exact active set
                         bounded to 30 changes, else PIQP polished to its active set; KKT-certified
    PIQP dense (tight) / (default)  PIQP every step on (H_z, q, G, h), TrackingQP's / PIQP's default tolerances
    DAQP                 daqp.Model, rows and bounds updated, working set kept from the previous solve
    OSQP, ProxQP dense   as above, with the rows
    quadprog             every row, factorized (slacks scaled)
Reference on these sequences: DAQP cold with primal_tol 1e-10 (quadprog is off by up to ~1e-3 V on them).
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from bench_common import case_like, med, pct

from motorbench.controllers import build_controller
from motorbench.factory import build_context, build_plant, build_signals, initial_state
from motorbench.qp import TrackingQP
from motorbench.scenario import Scenario, load_scenario, parse_scenario
from motorbench.simulate import simulate

#: A contender whose median solve takes longer than this [s] in the first pass is not repeated.
SLOW_SOLVE = 5e-3
FAST_SOLVERS = ("lean layer (active set)", "lean layer (default)", "fast path + PIQP", "DAQP",
                "QP layer (active set)", "QP layer (default)")


# ----------------------------------------------------------------------------------------------------------
# recording
# ----------------------------------------------------------------------------------------------------------
def record(sc: Scenario, label: str) -> dict[str, Any]:
    spec = next(c for c in sc.controllers if c.label == label)
    ctx = build_context(sc)
    ctrl = build_controller(spec.type, ctx, label=label, params={**dict(spec.params), "lean": False})
    n, N = sc.n_steps, ctrl.params.horizon
    X = np.empty((n, ctrl.qp.n))
    R = np.empty((n, N))
    US = np.empty((n, N))
    UP = np.empty(n)
    calls = [0]
    original = ctrl.qp.solve

    def hook(x0, r, ustar, u_prev=0.0):
        i = calls[0]
        X[i], R[i], US[i], UP[i] = x0, r, ustar, u_prev
        calls[0] += 1
        return original(x0, r, ustar, u_prev)

    ctrl.qp.solve = hook  # instance attribute: only this controller's QP is recorded
    signals = build_signals(sc, sc.seed)
    plant = build_plant(sc)
    simulate(ctrl, plant, signals, initial_state=initial_state(sc, plant, signals))
    p = ctrl.params
    qp = TrackingQP(*_model(ctrl), horizon=N, qy=p.qy, qu=p.qu, qdu=p.qdu, u_min=ctx.u_min, u_max=ctx.u_max)
    G = np.empty((n, N))
    UU = np.empty((n, N))
    for k in range(n):
        G[k] = qp.gradient(X[k], R[k], US[k], UP[k])
        UU[k] = qp.unconstrained(X[k], R[k], US[k], UP[k])
    constrained = (UU.min(axis=1) < ctx.u_min) | (UU.max(axis=1) > ctx.u_max)
    return {"scenario": sc.name, "label": label, "ts": sc.sampling_time, "n": n, "N": N, "G": G, "UU": UU,
            "constrained": constrained, "lo": ctx.u_min, "hi": ctx.u_max,
            "qp_args": (_model(ctrl), dict(horizon=N, qy=p.qy, qu=p.qu, qdu=p.qdu, u_min=ctx.u_min,
                                           u_max=ctx.u_max))}


def _model(ctrl) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    from motorbench.controllers.flat_mpc import prediction_model

    return prediction_model(ctrl.context, ctrl.params.order)


def reference(seq: dict[str, Any], idx: np.ndarray) -> np.ndarray:
    import quadprog

    qp = TrackingQP(*seq["qp_args"][0], **seq["qp_args"][1])
    H = np.array(qp.hessian)
    N = H.shape[0]
    Rinv = np.linalg.inv(np.linalg.cholesky(H).T)
    C = np.hstack([np.eye(N), -np.eye(N)])
    b = np.r_[np.full(N, seq["lo"]), np.full(N, -seq["hi"])]
    out = np.empty((idx.size, N))
    for j, k in enumerate(idx):
        out[j] = quadprog.solve_qp(Rinv, -seq["G"][k], C, b, 0, factorized=True)[0]
    return out


# ----------------------------------------------------------------------------------------------------------
# contenders: setup(seq) -> solve(k) -> plan
# ----------------------------------------------------------------------------------------------------------
@contextlib.contextmanager
def _quiet_stdout():
    """Silence C-level prints of some solvers (OSQP's polishing notes) during a run."""
    fd = os.dup(1)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 1)
            yield
    finally:
        os.dup2(fd, 1)
        os.close(fd)


def _qp(seq, **kw) -> TrackingQP:
    return TrackingQP(*seq["qp_args"][0], **{**seq["qp_args"][1], **kw})


def c_lean(solver: str):
    def make(seq):
        qp = _qp(seq, constrained=solver)  # the solver the label names (PIQP is TrackingQP's default)
        UU = seq["UU"]
        return lambda k: qp.solve_from_unconstrained(UU[k]).u
    return make


def _piqp_dense(seq, tight: bool):
    import piqp

    qp = _qp(seq)
    N = seq["N"]
    s = piqp.DenseSolver()
    s.settings.verbose = False
    if tight:
        s.settings.eps_abs, s.settings.eps_rel = 1e-10, 1e-14
        s.settings.eps_duality_gap_abs, s.settings.eps_duality_gap_rel = 1e-10, 1e-14
    s.setup(P=np.asfortranarray(qp.hessian), c=np.zeros(N), x_l=np.full(N, seq["lo"]), x_u=np.full(N, seq["hi"]))
    return s


def c_fast_piqp(seq):
    s = _piqp_dense(seq, True)
    G, UU, lo, hi = seq["G"], seq["UU"], seq["lo"], seq["hi"]

    def solve(k):
        u = UU[k]
        if u.min() >= lo and u.max() <= hi:
            return u
        s.update(c=G[k])
        s.solve()
        return np.clip(np.array(s.result.x), lo, hi)
    return solve


def c_piqp_dense(tight: bool):
    def make(seq):
        s = _piqp_dense(seq, tight)
        G = seq["G"]

        def solve(k):
            s.update(c=G[k])
            s.solve()
            return np.array(s.result.x)
        return solve
    return make


def c_piqp_sparse(seq):
    import piqp
    import scipy.sparse as sp

    qp = _qp(seq)
    N = seq["N"]
    s = piqp.SparseSolver()
    s.settings.verbose = False
    s.settings.eps_abs, s.settings.eps_rel = 1e-10, 1e-14
    s.settings.eps_duality_gap_abs, s.settings.eps_duality_gap_rel = 1e-10, 1e-14
    s.setup(P=sp.triu(sp.csc_matrix(np.array(qp.hessian))).tocsc(), c=np.zeros(N), x_l=np.full(N, seq["lo"]),
            x_u=np.full(N, seq["hi"]))
    G = seq["G"]

    def solve(k):
        s.update(c=G[k])
        s.solve()
        return np.array(s.result.x)
    return solve


def c_daqp(seq):
    import daqp

    qp = _qp(seq)
    N = seq["N"]
    m = daqp.Model()
    m.setup(np.ascontiguousarray(qp.hessian), seq["G"][0], np.zeros((0, N)), np.full(N, seq["hi"]),
            np.full(N, seq["lo"]))
    G = seq["G"]

    def solve(k):
        m.update(f=G[k])
        return m.solve()[0]
    return solve


def c_osqp(seq):
    import osqp
    import scipy.sparse as sp

    qp = _qp(seq)
    N = seq["N"]
    m = osqp.OSQP()
    m.setup(P=sp.triu(sp.csc_matrix(np.array(qp.hessian))).tocsc(), q=seq["G"][0],
            A=sp.identity(N, format="csc"), l=np.full(N, seq["lo"]), u=np.full(N, seq["hi"]), eps_abs=1e-8,
            eps_rel=1e-8, polishing=True, verbose=False, warm_starting=True, max_iter=20000)
    G = seq["G"]

    def solve(k):
        m.update(q=G[k])
        return m.solve().x
    return solve


def c_proxqp(seq):
    import proxsuite

    qp = _qp(seq)
    N = seq["N"]
    m = proxsuite.proxqp.dense.QP(N, 0, 0, True)
    m.settings.eps_abs = 1e-9
    m.settings.eps_rel = 0.0
    m.settings.verbose = False
    m.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
    m.init(np.array(qp.hessian), seq["G"][0], None, None, None, None, None, np.full(N, seq["lo"]),
           np.full(N, seq["hi"]))
    m.solve()
    G = seq["G"]

    def solve(k):
        m.update(g=G[k])
        m.solve()
        return np.array(m.results.x)
    return solve


def c_clarabel(seq):
    import clarabel
    import scipy.sparse as sp

    qp = _qp(seq)
    N = seq["N"]
    P = sp.triu(sp.csc_matrix(np.array(qp.hessian))).tocsc()
    A = sp.vstack([sp.identity(N), -sp.identity(N)]).tocsc()
    b = np.r_[np.full(N, seq["hi"]), -np.full(N, seq["lo"])]
    st = clarabel.DefaultSettings()
    st.verbose = False
    st.tol_gap_abs = st.tol_gap_rel = st.tol_feas = 1e-10
    G = seq["G"]
    solver = clarabel.DefaultSolver(P, G[0], A, b, [clarabel.NonnegativeConeT(2 * N)], st)
    updatable = solver.is_data_update_allowed()

    def solve(k):
        nonlocal solver
        if updatable:
            solver.update(q=G[k])
        else:
            solver = clarabel.DefaultSolver(P, G[k], A, b, [clarabel.NonnegativeConeT(2 * N)], st)
        return np.array(solver.solve().x)
    return solve


def c_quadprog(seq):
    import quadprog

    qp = _qp(seq)
    N = seq["N"]
    Rinv = np.linalg.inv(np.linalg.cholesky(np.array(qp.hessian)).T)
    C = np.hstack([np.eye(N), -np.eye(N)])
    b = np.r_[np.full(N, seq["lo"]), np.full(N, -seq["hi"])]
    G = seq["G"]
    return lambda k: quadprog.solve_qp(Rinv, -G[k], C, b, 0, factorized=True)[0]


CONTENDERS: dict[str, Callable] = {
    "lean layer (active set)": c_lean("active_set"),
    "lean layer (default)": c_lean("piqp"),
    "fast path + PIQP": c_fast_piqp,
    "PIQP dense (tight)": c_piqp_dense(True),
    "PIQP dense (default)": c_piqp_dense(False),
    "PIQP sparse (tight)": c_piqp_sparse,
    "DAQP": c_daqp,
    "OSQP": c_osqp,
    "ProxQP dense": c_proxqp,
    "Clarabel": c_clarabel,
    "quadprog": c_quadprog,
}
WARM = {"lean layer (active set)": "active set of the previous step, shifted by one sample (start sets, run steps and "
                                   "tail bisection in the compiled kernel motorbench/box_kernel.c where it is built)",
        "lean layer (default)": "the same active set first, in the same compiled kernel (at most min(max(20, N/5), 30) "
                                "sets); else PIQP (interior point, no warm start) polished to its exact active set",
        "fast path + PIQP": "no (interior point)",
        "PIQP dense (tight)": "no (interior point)", "PIQP dense (default)": "no (interior point)",
        "PIQP sparse (tight)": "no (interior point)", "DAQP": "yes (working set kept in the Model)",
        "OSQP": "yes (warm_starting)", "ProxQP dense": "yes (previous result)",
        "Clarabel": "no (interior point)", "quadprog": "no (API has none)"}


# ----------------------------------------------------------------------------------------------------------
# sequences with input-increment and current rows (constrained_qp)
# ----------------------------------------------------------------------------------------------------------
def record_rows(sc: Scenario, label: str) -> dict[str, Any]:
    """Run the flat MPC's lean loop with the scenario's limits and capture every constrained-QP call."""
    from motorbench.factory import build_constraints

    spec = next(c for c in sc.controllers if c.label == label)
    ctx = build_context(sc)
    if not build_constraints(sc).has_rows:
        raise ValueError(f"{sc.name}: no constraints beyond the input box")
    ctrl = build_controller(spec.type, ctx, label=label, params=dict(spec.params))
    cqp = ctrl.cqp
    calls: list[tuple[np.ndarray, np.ndarray, float]] = []
    original = cqp.solve_from_unconstrained

    def hook(u_unc, x0, u_prev):
        calls.append((np.array(u_unc), np.array(x0), float(u_prev)))
        return original(u_unc, x0, u_prev)

    cqp.solve_from_unconstrained = hook
    signals = build_signals(sc, sc.seed)
    plant = build_plant(sc)
    simulate(ctrl, plant, signals, initial_state=initial_state(sc, plant, signals))
    UU = np.array([c[0] for c in calls])
    X = np.array([c[1] for c in calls])
    UP = np.array([c[2] for c in calls])
    H = np.array(cqp.base.hessian)
    Q = np.hstack([-(UU @ H), np.full((UU.shape[0], cqp.ns), cqp.rho)])
    Hs = np.array([cqp.rhs(X[k], UP[k]) for k in range(UU.shape[0])])
    constrained = np.array([not cqp.rows_satisfied(UU[k], X[k], UP[k]) for k in range(UU.shape[0])])
    lim = build_constraints(sc)
    return {"scenario": sc.name, "label": label, "ts": sc.sampling_time, "n": UU.shape[0], "N": cqp.horizon,
            "UU": UU, "X": X, "UP": UP, "Q": Q, "Hs": Hs, "constrained": constrained, "lo": ctx.u_min,
            "hi": ctx.u_max, "cqp": cqp, "G": np.array(cqp.G), "Hz": np.array(cqp.Hz), "nz": cqp.nz,
            "box": 2 * cqp.horizon, "ns": cqp.ns, "rows": cqp.kinds, "limits": lim,
            "make": lambda solver: build_controller(spec.type, ctx, label=label,
                                                    params={**dict(spec.params), "qp_solver": solver}).cqp}


def reference_rows(seq: dict[str, Any], idx: np.ndarray) -> np.ndarray:
    """DAQP, cold and with primal_tol 1e-10, on every step: the reference for the sequences with rows. quadprog is
    not one here: on these QPs its plans are off by up to ~1e-3 V (higher objective than DAQP's and the layer's,
    which agree to ~1e-12 V and whose KKT certificate holds); it stays a contender."""
    import daqp

    H = np.ascontiguousarray(seq["Hz"])
    G = np.ascontiguousarray(seq["G"])
    low = np.full(G.shape[0], -1e30)
    out = np.empty((idx.size, seq["N"]))
    for j, k in enumerate(idx):
        x, _, flag, _ = daqp.solve(H, seq["Q"][k], G, seq["Hs"][k], low, primal_tol=1e-10)
        out[j] = x[: seq["N"]] if flag >= 1 else np.nan
    return out


def _split(seq):
    """PIQP/OSQP/ProxQP form: the rows beyond the box and the slacks' bounds, and the variable bounds."""
    N, ns, box = seq["N"], seq["ns"], seq["box"]
    m = seq["G"].shape[0]
    rows = slice(box, m - ns)
    x_l = np.r_[np.full(N, seq["lo"]), np.zeros(ns)]
    x_u = np.r_[np.full(N, seq["hi"]), np.full(ns, 1e20)]
    return rows, seq["G"][rows], x_l, x_u


def r_layer(solver: str):
    def make(seq):
        cqp = seq["make"](solver)
        UU, X, UP = seq["UU"], seq["X"], seq["UP"]
        return lambda k: cqp.solve_from_unconstrained(UU[k], X[k], UP[k]).u
    return make


def r_piqp(tight: bool):
    def make(seq):
        import piqp

        rows, Gr, x_l, x_u = _split(seq)
        s = piqp.DenseSolver()
        s.settings.verbose = False
        if tight:
            s.settings.eps_abs, s.settings.eps_rel = 1e-10, 1e-14
            s.settings.eps_duality_gap_abs, s.settings.eps_duality_gap_rel = 1e-10, 1e-14
        x_u = np.where(x_u > 1e19, np.inf, x_u)
        s.setup(P=np.asfortranarray(seq["Hz"]), c=seq["Q"][0], G=np.asfortranarray(Gr), h_u=seq["Hs"][0][rows],
                x_l=x_l, x_u=x_u)
        Q, Hs, N = seq["Q"], seq["Hs"], seq["N"]

        def solve(k):
            s.update(c=Q[k], h_u=np.ascontiguousarray(Hs[k][rows]))
            s.solve()
            return np.array(s.result.x)[:N]
        return solve
    return make


def r_daqp(seq):
    import daqp

    rows, Gr, x_l, x_u = _split(seq)
    m = daqp.Model()
    Q, Hs, N = seq["Q"], seq["Hs"], seq["N"]
    lower_rows = np.full(Gr.shape[0], -1e30)
    m.setup(np.ascontiguousarray(seq["Hz"]), Q[0], np.ascontiguousarray(Gr), np.r_[x_u, Hs[0][rows]],
            np.r_[x_l, lower_rows])

    def solve(k):
        m.update(f=Q[k], bupper=np.r_[x_u, Hs[k][rows]])
        return m.solve()[0][:N]
    return solve


def r_osqp(seq):
    import osqp
    import scipy.sparse as sp

    rows, Gr, x_l, x_u = _split(seq)
    nz = seq["nz"]
    A = sp.vstack([sp.csc_matrix(Gr), sp.identity(nz)]).tocsc()
    Q, Hs, N = seq["Q"], seq["Hs"], seq["N"]
    low = np.r_[np.full(Gr.shape[0], -np.inf), x_l]
    m = osqp.OSQP()
    m.setup(P=sp.triu(sp.csc_matrix(seq["Hz"])).tocsc(), q=Q[0], A=A, l=low, u=np.r_[Hs[0][rows], x_u],
            eps_abs=1e-8, eps_rel=1e-8, polishing=True, verbose=False, warm_starting=True, max_iter=20000)

    def solve(k):
        m.update(q=Q[k], u=np.r_[Hs[k][rows], x_u])
        return m.solve().x[:N]
    return solve


def r_proxqp(seq):
    import proxsuite

    rows, Gr, x_l, x_u = _split(seq)
    nz = seq["nz"]
    Q, Hs, N = seq["Q"], seq["Hs"], seq["N"]
    m = proxsuite.proxqp.dense.QP(nz, 0, Gr.shape[0], True)
    m.settings.eps_abs = 1e-9
    m.settings.eps_rel = 0.0
    m.settings.verbose = False
    m.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
    low = np.full(Gr.shape[0], -1e20)
    m.init(seq["Hz"], Q[0], None, None, Gr, low, Hs[0][rows], x_l, x_u)
    m.solve()

    def solve(k):
        m.update(g=Q[k], u=Hs[k][rows])
        m.solve()
        return np.array(m.results.x)[:N]
    return solve


def r_quadprog(seq):
    """quadprog with every row, factorized; the slacks scaled by sqrt(rho) (unscaled, it reports most of these QPs
    as inconsistent)."""
    import quadprog

    N, ns = seq["N"], seq["ns"]
    d = np.r_[np.ones(N), np.full(ns, np.sqrt(seq["cqp"].rho))]
    Rinv = np.linalg.inv(np.linalg.cholesky(seq["Hz"] / np.outer(d, d)).T)
    C = -(seq["G"] / d).T
    Q, Hs = seq["Q"], seq["Hs"]
    return lambda k: quadprog.solve_qp(Rinv, -Q[k] / d, C, -Hs[k], 0, factorized=True)[0][:N]


ROW_CONTENDERS: dict[str, Callable] = {
    "QP layer (active set)": r_layer("active_set"),
    "QP layer (default)": r_layer("piqp"),
    "PIQP dense (tight)": r_piqp(True),
    "PIQP dense (default)": r_piqp(False),
    "DAQP": r_daqp,
    "OSQP": r_osqp,
    "ProxQP dense": r_proxqp,
    "quadprog": r_quadprog,
}
WARM.update({"QP layer (active set)": "working set and multipliers of the previous step, shifted by one sample "
                                      "(vertex: forward/back substitution on G's rows; else the dual active set, "
                                      "factor grown per row; the whole step, certificate included, in the compiled "
                                      "kernel motorbench/dual_kernel.c where it is built); up to 60 changes",
             "QP layer (default)": "the same exact active set first, bounded to 30 changes; else PIQP (interior point, "
                                "no warm start) polished to its exact active set"})


# ----------------------------------------------------------------------------------------------------------
# runs
# ----------------------------------------------------------------------------------------------------------
def run_pass(name: str, seq: dict[str, Any], idx: np.ndarray,
             contenders: dict[str, Callable] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One pass: a fresh solver of contender ``name`` runs the steps ``idx`` in order; returns (times, plans)."""
    solve = (contenders or CONTENDERS)[name](seq)
    t = np.empty(idx.size)
    P = np.empty((idx.size, seq["N"]))
    clock = time.perf_counter
    with _quiet_stdout():
        for j, k in enumerate(idx):
            t0 = clock()
            x = solve(k)
            t[j] = clock() - t0
            P[j] = x
    return t, P


def run_contenders(jobs: list[tuple[str, np.ndarray]], seq: dict[str, Any], repeats: int,
                   contenders: dict[str, Callable] | None = None) -> dict[int, dict[str, Any]]:
    """``repeats`` passes of every job (contender, steps), interleaved: pass r of every job runs before pass r + 1
    of any, so a burst of load on the shared machine falls on every contender alike instead of on the passes of
    one. A contender whose first pass has a median above SLOW_SOLVE runs once (its figures are per solve). Returns,
    per job index, {"times": [per pass], "plans": the last pass's plans} or {"error": message}."""
    out: dict[int, dict[str, Any]] = {j: {"times": [], "plans": None} for j in range(len(jobs))}
    for rep in range(repeats):
        for j, (name, idx) in enumerate(jobs):
            res = out[j]
            if "error" in res or (rep and np.median(res["times"][0]) > SLOW_SOLVE):
                continue
            try:
                t, P = run_pass(name, seq, idx, contenders)
            except Exception as exc:  # a peer that is missing or fails must not stop the benchmark
                out[j] = {"error": f"{type(exc).__name__}: {exc}"}
                print(f"    {name}: {exc}")
                continue
            res["times"].append(t)
            res["plans"] = P
    return out


def summarise(result: dict[str, Any], ref: np.ndarray, mask: np.ndarray) -> dict[str, float]:
    if not mask.any():
        return {"median": float("nan"), "p99": float("nan"), "max": float("nan"), "du0": float("nan"),
                "dU": float("nan"), "n": 0, "failed": 0, "median_min": float("nan"), "p99_min": float("nan"),
                "passes": len(result["times"])}
    plans = result["plans"][mask]
    r = ref[mask]
    bad = ~np.all(np.isfinite(plans), axis=1)
    # each step's fastest pass: the sequence's cost without the machine's pre-emptions (every pass runs the
    # whole sequence in order from a fresh solver, so a warm start sees the same history in each)
    fastest = np.min(np.array(result["times"])[:, mask], axis=0)
    return {
        "median": med(np.median(t[mask]) for t in result["times"]),
        "p99": med(pct(t[mask], 99) for t in result["times"]),
        "median_min": float(np.median(fastest)),
        "p99_min": float(pct(fastest, 99)),
        "passes": len(result["times"]),
        "max": med(float(np.max(t[mask])) for t in result["times"]),
        "du0": float(np.max(np.abs(plans[:, 0] - r[:, 0]))) if not bad.all() else float("nan"),
        "dU": float(np.max(np.abs(plans - r))) if not bad.all() else float("nan"),
        "n": int(mask.sum()),
        "failed": int(bad.sum()),
    }


def window(constrained: np.ndarray, size: int) -> np.ndarray:
    """The contiguous window of ``size`` steps with the most constrained QPs (earliest on ties)."""
    n = constrained.size
    if n <= size:
        return np.arange(n)
    c = np.r_[0, np.cumsum(constrained)]
    counts = c[size:] - c[:-size]
    start = int(np.argmax(counts))
    return np.arange(start, start + size)


def sequences(quick: bool) -> list[tuple[str, Scenario, str]]:
    try:
        base = load_scenario(os_path("configs/case3.yaml"))
        label = next(c.label for c in base.controllers if c.label == "MPC_p")
        name = "configs/case3.yaml (calibrated Case III)"
    except Exception:
        base = parse_scenario(case_like(0.001), source="<benchmark>")
        label = "MPC_p"
        name = "representative Case III (Ts = 1 ms)"
    if quick:
        base = base.with_overrides({"duration": min(base.duration, 10.0)})
    lim = base.input_limits.max
    first = base.reference.transitions[0] if base.reference.transitions else None
    fast = {"input_limits.min": -20.0, "input_limits.max": 20.0}
    what = "+-20 V"
    if first is not None:
        fast["reference.transitions"] = [{"start": first.start, "end": first.start + 0.1, "to": first.to}]
        what += f", the reference transition in 0.1 s instead of {first.end - first.start:g} s"
    weak = base.with_overrides({"input_limits.min": -17.0, "input_limits.max": 17.0,
                                "duration": min(base.duration, 30.0)})
    return [(f"{name}, +-{lim:g} V as shipped", base, label),
            (f"{name} with {what}", base.with_overrides(fast), label),
            (f"{name} with +-17 V (less than the load needs: saturated most of the time), first "
             f"{weak.duration:g} s", weak, label)]


def os_path(rel: str) -> str:
    from bench_common import ROOT

    return str(ROOT / rel)


def _bench(title: str, seq: dict[str, Any], ref_all: np.ndarray, contenders: dict[str, Callable],
           window_size: int, repeats: int, extra: dict[str, Any]) -> dict[str, Any]:
    n = seq["n"]
    cons = seq["constrained"]
    all_idx = np.arange(n)
    win = window(cons, window_size)
    print(f"  {title}: {n} QPs, {int(cons.sum())} constrained ({cons.mean():.2%}); window "
          f"{win[0]}..{win[-1]} with {int(cons[win].sum())} constrained", flush=True)
    res: dict[str, Any] = {"title": title, "n": n, "constrained": int(cons.sum()),
                           "window": [int(win[0]), int(win[-1])], "window_constrained": int(cons[win].sum()),
                           "ts": seq["ts"], "lo": seq["lo"], "hi": seq["hi"], "N": seq["N"],
                           "full": {}, "win": {}, **extra}
    jobs = [(key, name, idx) for name in contenders
            for key, idx in [("win", win)] + ([("full", all_idx)] if name in FAST_SOLVERS and n > win.size else [])]
    runs = run_contenders([(name, idx) for _, name, idx in jobs], seq, repeats, contenders)
    for j, (key, name, idx) in enumerate(jobs):
        r = runs[j]
        if "error" in r:
            res[key][name] = {"error": r["error"]}
            continue
        ref = ref_all[idx]
        c = cons[idx]
        res[key][name] = {"all": summarise(r, ref, np.ones(idx.size, dtype=bool)),
                          "constrained": summarise(r, ref, c),
                          "unconstrained": summarise(r, ref, ~c)}
        s = res[key][name]
        print(f"    [{key:4s}] {name:22s} all: med {s['all']['median'] * 1e6:8.1f} us p99 "
              f"{s['all']['p99'] * 1e6:8.1f} | constrained: med {s['constrained']['median'] * 1e6:8.1f} us "
              f"p99 {s['constrained']['p99'] * 1e6:8.1f} | du0 {s['all']['du0']:.1e} dU {s['all']['dU']:.1e}",
              flush=True)
    return res


def bench_qp(quick: bool, repeats: int, window_size: int) -> list[dict[str, Any]]:
    """Box-only sequences (the shipped configs' QP)."""
    out = []
    for title, sc, label in sequences(quick):
        seq = record(sc, label)
        ref_all = reference(seq, np.arange(seq["n"]))
        out.append(_bench(title, seq, ref_all, CONTENDERS, window_size, repeats, {"rows": ["box"]}))
        del seq
    return out


def row_sequences(quick: bool) -> list[tuple[str, Scenario, str]]:
    """The shipped current-limit scenario (configs/limits-case3.yaml) and its variant with hard current rows."""
    base = load_scenario(os_path("configs/limits-case3.yaml"))
    if quick:
        base = base.with_overrides({"duration": min(base.duration, 5.0)})
    hard = base.with_overrides({"constraints.current_soft": False})
    return [(f"configs/limits-case3.yaml (current, rate and voltage limits), first {base.duration:g} s", base,
             "MPC_p"),
            (f"the same with hard current rows, first {hard.duration:g} s", hard, "MPC_p")]


def bench_qp_rows(quick: bool, repeats: int, window_size: int) -> list[dict[str, Any]]:
    """Sequences with input-increment and current rows (constrained_qp)."""
    out = []
    for title, sc, label in row_sequences(quick):
        seq = record_rows(sc, label)
        ref_all = reference_rows(seq, np.arange(seq["n"]))
        lim = seq["limits"]
        out.append(_bench(title, seq, ref_all, ROW_CONTENDERS, window_size, repeats,
                          {"rows": ["box", *seq["rows"]], "current_max": lim.current_max,
                           "input_rate_max": lim.input_rate_max}))
        del seq
    return out
