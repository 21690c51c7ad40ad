"""The QP layer against peer solvers on RECORDED closed-loop QP sequences.

Recording: the flat MPC runs its straightforward loop (``lean=False``) on a scenario and every
``TrackingQP.solve(x0, r, u*, u_prev)`` call is captured. From the data, with the same ``TrackingQP``, each
step's gradient ``g`` and unconstrained plan ``U_unc = -H^-1 g`` are precomputed, so every contender gets its
natural input (``U_unc`` for the lean layer, ``g`` for everyone else) and only the solve (including the data
update of a reused workspace) is timed. Reference: quadprog (Goldfarb-Idnani dual active set, exact to rounding)
on every step.

Contenders (each set up once per sequence and repeat; warm-started where the API allows):
    lean layer           TrackingQP.solve_from_unconstrained: fast path, exact active set, PIQP last
    fast path + PIQP     the layer before issue #6: fast path, else PIQP dense with TrackingQP's tolerances
    PIQP dense (tight)   PIQP every step, TrackingQP's tightened tolerances (what fast_path=False does)
    PIQP dense (default) PIQP every step, PIQP's default tolerances
    PIQP sparse (tight)  PIQP's sparse interface, TrackingQP's tolerances
    DAQP                 daqp.Model: workspace reused, working set kept from the previous solve (warm start)
    OSQP                 warm_starting, eps_abs = eps_rel = 1e-8, polishing
    ProxQP dense         box constraints, WARM_START_WITH_PREVIOUS_RESULT, eps_abs = 1e-9
    Clarabel             interior point (no warm start), data update of one solver, tolerances 1e-10
    quadprog             factorized (Cholesky inverse passed once), no warm start; also the reference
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

FAST_SOLVERS = ("lean layer", "fast path + PIQP", "DAQP")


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


def c_lean(seq):
    qp = _qp(seq)
    UU = seq["UU"]
    return lambda k: qp.solve_from_unconstrained(UU[k]).u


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
    "lean layer": c_lean,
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
WARM = {"lean layer": "active set of the previous step", "fast path + PIQP": "no (interior point)",
        "PIQP dense (tight)": "no (interior point)", "PIQP dense (default)": "no (interior point)",
        "PIQP sparse (tight)": "no (interior point)", "DAQP": "yes (working set kept in the Model)",
        "OSQP": "yes (warm_starting)", "ProxQP dense": "yes (previous result)",
        "Clarabel": "no (interior point)", "quadprog": "no (API has none)"}


# ----------------------------------------------------------------------------------------------------------
# runs
# ----------------------------------------------------------------------------------------------------------
def run_contender(name: str, seq: dict[str, Any], idx: np.ndarray, repeats: int) -> dict[str, Any]:
    times = []
    plans = None
    for _ in range(repeats):
        solve = CONTENDERS[name](seq)
        t = np.empty(idx.size)
        P = np.empty((idx.size, seq["N"]))
        clock = time.perf_counter
        with _quiet_stdout():
            for j, k in enumerate(idx):
                t0 = clock()
                x = solve(k)
                t[j] = clock() - t0
                P[j] = x
        times.append(t)
        plans = P
    return {"times": times, "plans": plans}


def summarise(result: dict[str, Any], ref: np.ndarray, mask: np.ndarray) -> dict[str, float]:
    if not mask.any():
        return {"median": float("nan"), "p99": float("nan"), "max": float("nan"), "du0": float("nan"),
                "dU": float("nan"), "n": 0, "failed": 0}
    plans = result["plans"][mask]
    r = ref[mask]
    bad = ~np.all(np.isfinite(plans), axis=1)
    return {
        "median": med(np.median(t[mask]) for t in result["times"]),
        "p99": med(pct(t[mask], 99) for t in result["times"]),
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


def bench_qp(quick: bool, repeats: int, window_size: int) -> list[dict[str, Any]]:
    out = []
    for title, sc, label in sequences(quick):
        t0 = time.perf_counter()
        seq = record(sc, label)
        t_rec = time.perf_counter() - t0
        n = seq["n"]
        cons = seq["constrained"]
        all_idx = np.arange(n)
        win = window(cons, window_size)
        t0 = time.perf_counter()
        ref_all = reference(seq, all_idx)
        t_ref = time.perf_counter() - t0
        print(f"  {title}: {n} QPs, {int(cons.sum())} constrained ({cons.mean():.2%}); window "
              f"{win[0]}..{win[-1]} with {int(cons[win].sum())} constrained (recorded in {t_rec:.1f} s, "
              f"reference in {t_ref:.1f} s)", flush=True)
        res: dict[str, Any] = {"title": title, "n": n, "constrained": int(cons.sum()),
                               "window": [int(win[0]), int(win[-1])], "window_constrained": int(cons[win].sum()),
                               "ts": seq["ts"], "lo": seq["lo"], "hi": seq["hi"], "N": seq["N"],
                               "full": {}, "win": {}}
        for name in CONTENDERS:
            idxs = [("win", win)] + ([("full", all_idx)] if name in FAST_SOLVERS and n > win.size else [])
            for key, idx in idxs:
                try:
                    r = run_contender(name, seq, idx, repeats)
                except Exception as exc:  # a peer that is missing or fails must not stop the benchmark
                    res[key][name] = {"error": f"{type(exc).__name__}: {exc}"}
                    print(f"    {name}: {exc}")
                    continue
                ref = ref_all[idx]
                c = cons[idx]
                res[key][name] = {"all": summarise(r, ref, np.ones(idx.size, dtype=bool)),
                                  "constrained": summarise(r, ref, c),
                                  "unconstrained": summarise(r, ref, ~c)}
                s = res[key][name]
                print(f"    [{key:4s}] {name:22s} all: med {s['all']['median'] * 1e6:8.1f} us p99 "
                      f"{s['all']['p99'] * 1e6:8.1f} | constrained: med {s['constrained']['median'] * 1e6:8.1f} us "
                      f"| du0 {s['all']['du0']:.1e} dU {s['all']['dU']:.1e}", flush=True)
        out.append(res)
        del seq
    return out
