"""Per-step controller time and whole-scenario wall time, every controller of every shipped config.

Each (config, controller) runs ``repeats`` times in this process through ``closed_loop.run_scenario_controller``
(the code path of ``motorbench run``; ``simulate`` times every ``controller.step`` with ``perf_counter``). Per
run: median, p99 and max of the per-step times and the wall time of the whole task (build, simulate, metrics).
Reported: the median over the repeats of each statistic.
"""

from __future__ import annotations

import time
import timeit
from typing import Any

import numpy as np
from bench_common import case_like, med, shipped_configs

from motorbench.closed_loop import run_scenario_controller
from motorbench.controllers import build_controller
from motorbench.factory import build_context
from motorbench.scenario import Scenario, load_scenario, parse_scenario


def scenarios(quick: bool) -> list[tuple[str, Scenario]]:
    found = []
    for path in shipped_configs():
        try:
            found.append((path.name, load_scenario(path)))
        except Exception as exc:  # a config being edited right now must not stop the benchmark
            print(f"  skipped {path.name}: {exc}")
    if not found:
        found = [(f"representative Ts={ts:g}", parse_scenario(case_like(ts), source="<benchmark>"))
                 for ts in (0.01, 0.001)]
    return found


def run_one(sc: Scenario, label: str, repeats: int, keep: list | None = None) -> dict[str, Any]:
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = run_scenario_controller(sc, label, sc.seed)
        wall = time.perf_counter() - t0
        runs.append({**out.stats, "task_wall": wall})
    if keep is not None:
        keep.append(out)
    spec = next(c for c in sc.controllers if c.label == label)
    keys = ("step_time_median", "step_time_p99", "step_time_max", "step_time_mean", "real_time_factor", "task_wall",
            "wall_time")
    row: dict[str, Any] = {k: med(r[k] for r in runs) for k in keys}
    row.update(label=label, type=spec.type, ts=sc.sampling_time, n_steps=sc.n_steps, repeats=repeats,
               lean=dict(spec.params).get("lean", True) if spec.type == "flat_mpc" else None)
    for k in ("qp_fast_path", "qp_solves", "qp_active_set", "qp_fallbacks"):
        if k in runs[0]:
            row[k] = runs[0][k]
    return row


def bench_steps(quick: bool, repeats: int) -> dict[str, Any]:
    rows = []
    config_walls = []
    for name, sc in scenarios(quick):
        if quick:  # the first 10 s (the transition and the start of the load) of every config
            sc = sc.with_overrides({"duration": min(sc.duration, 10.0)})
        t_cfg = 0.0
        for spec in sc.controllers:
            row = run_one(sc, spec.label, repeats)
            row["config"] = name
            rows.append(row)
            t_cfg += row["task_wall"]
            print(f"  {name:28s} {spec.label:8s} median {row['step_time_median'] * 1e6:8.2f} us  "
                  f"p99 {row['step_time_p99'] * 1e6:8.1f} us  wall {row['task_wall']:.2f} s", flush=True)
        config_walls.append({"config": name, "wall": t_cfg, "ts": sc.sampling_time, "n_steps": sc.n_steps})
    return {"rows": rows, "configs": config_walls}


def bench_straightforward(quick: bool, repeats: int) -> list[dict[str, Any]]:
    """The flat MPCs of some configs with lean=False (the loop before issue #6): time, and the largest difference
    of the inputs and of the metrics from the lean loop's."""
    rows = []
    wanted = ("case2.yaml", "case3.yaml", "representative") + (() if quick else ("case3-paper-literal.yaml",))
    for name, sc in scenarios(quick):
        if not name.startswith(wanted):
            continue
        if quick:
            sc = sc.with_overrides({"duration": min(sc.duration, 10.0)})
        for spec in sc.controllers:
            if spec.type != "flat_mpc":
                continue
            lean_out: list = []
            ref_out: list = []
            run_one(sc, spec.label, 1, lean_out)
            ref = sc.with_overrides({f"controllers.{spec.label}.params.lean": False})
            row = run_one(ref, spec.label, 1, ref_out)
            a, b = lean_out[0], ref_out[0]
            du = np.abs(a.series.u.to_numpy() - b.series.u.to_numpy())
            rel = [abs(a.metrics[k] - v) / abs(v) for k, v in b.metrics.items() if np.isfinite(v) and v != 0]
            row.update(max_du=float(du.max()), n_du_1e6=int((du > 1e-6).sum()), max_metric_rel=max(rel),
                       config=name)
            if row["n_du_1e6"]:
                row["exact_check"] = exact_check(sc, spec.label, a.series.u.to_numpy())
            rows.append(row)
            print(f"  {name:28s} {spec.label:8s} lean=False median {row['step_time_median'] * 1e6:8.2f} us  "
                  f"p99 {row['step_time_p99'] * 1e6:8.1f} us", flush=True)
    return rows


def exact_check(sc: Scenario, label: str, u_lean: np.ndarray) -> dict[str, Any]:
    """Where the two loops' inputs differ by > 1e-6 V: which one is the exact QP optimum? Reruns the
    straightforward loop, records the QP data of those samples and solves them with quadprog."""
    import quadprog

    from motorbench.factory import build_plant, build_signals, initial_state
    from motorbench.simulate import simulate

    spec = next(c for c in sc.controllers if c.label == label)
    ctx = build_context(sc)
    ctrl = build_controller("flat_mpc", ctx, label=label, params={**dict(spec.params), "lean": False})
    qp = ctrl.qp
    original = qp.solve
    lo, hi = ctx.u_min, ctx.u_max
    samples: list[tuple[int, np.ndarray, float]] = []
    k = [0]

    def hook(x0, r, ustar, u_prev=0.0):
        sol = original(x0, r, ustar, u_prev)
        u0 = min(max(float(sol.u[0]), lo), hi)
        if abs(u0 - u_lean[k[0]]) > 1e-6:
            samples.append((k[0], qp.gradient(x0, r, ustar, u_prev), u0))
        k[0] += 1
        return sol

    qp.solve = hook
    signals, plant = build_signals(sc, sc.seed), build_plant(sc)
    simulate(ctrl, plant, signals, initial_state=initial_state(sc, plant, signals))
    H = np.array(qp.hessian)
    N = H.shape[0]
    Rinv = np.linalg.inv(np.linalg.cholesky(H).T)
    C = np.hstack([np.eye(N), -np.eye(N)])
    b = np.r_[np.full(N, lo), np.full(N, -hi)]
    e_ref, e_lean = [], []
    for kk, g, u0 in samples:
        exact = quadprog.solve_qp(Rinv, -g, C, b, 0, factorized=True)[0][0]
        e_ref.append(abs(u0 - exact))
        e_lean.append(abs(u_lean[kk] - exact))
    return {"samples": len(samples), "max_err_straightforward": max(e_ref, default=float("nan")),
            "max_err_lean": max(e_lean, default=float("nan"))}


def _t(fn, number: int = 2000, repeat: int = 7) -> float:
    return float(np.median(timeit.repeat(fn, number=number, repeat=repeat)) / number)


def step_breakdown(sc: Scenario, label: str) -> dict[str, Any]:
    """Where the time of one FlatMPC step goes, lean vs straightforward (medians of timeit repeats)."""
    ctx = build_context(sc)
    spec = next(c for c in sc.controllers if c.label == label)
    params = dict(spec.params)
    out: dict[str, Any] = {"config": sc.name, "label": label}
    # the lean controller after its gain froze: run it on a realisation first
    res = run_scenario_controller(sc, label, sc.seed)
    y = res.series.y_meas.to_numpy()
    lean = build_controller("flat_mpc", ctx, label=label, params={**params, "lean": True})
    n = min(len(y), sc.n_steps)
    for k in range(n):
        lean.step(k, float(y[k]), 0.0)
    k0 = n - 1 - lean.params.horizon if n > lean.params.horizon + 1 else 0
    out["lean"] = {"frozen": bool(lean.kalman.constant_gain), "frozen_at": lean.kalman.frozen_at}
    if lean._fused:
        z, M, out_buf = lean._z, lean._M, lean._out
        w = lean._window(k0)
        U = out_buf[z.size - 2:]
        _max, _min = np.maximum.reduce, np.minimum.reduce
        out["lean"].update({
            "preview vector w(k) (lookup)": _t(lambda: lean._window(k0)),
            "fused mat-vec [x; U] = M z": _t(lambda: np.dot(M, z, out=out_buf)),
            "U += w(k)": _t(lambda: U.__iadd__(w)),
            "bound check (min, max)": _t(lambda: _min(U) >= -1e9 and _max(U) <= 1e9),
        })

    ref = build_controller("flat_mpc", ctx, label=label, params={**params, "lean": False})
    for k in range(n):
        ref.step(k, float(y[k]), 0.0)
    kf, qp = ref.kalman, ref.qp
    N = ref.params.horizon
    x = kf.x_filtered
    d = x[2:]
    r = ref._ref[k0 + 1: k0 + 1 + N]
    ustar = ref._u_ff[k0: k0 + N] - ref._xi_rows_over_b @ d

    out["straightforward"] = {
        "Kalman update (time-varying, Joseph)": _t(lambda: kf.update(float(y[k0])), number=500),
        "Kalman predict (time-varying)": _t(lambda: kf.predict(0.0), number=500),
        "reference slice": _t(lambda: ref._ref[k0 + 1: k0 + 1 + N]),
        "u* = u_ff - Xi d": _t(lambda: ref._u_ff[k0: k0 + N] - ref._xi_rows_over_b @ d),
        "TrackingQP.solve (checks + 3 mat-vecs + fast path)": _t(lambda: qp.solve(x, r, ustar, 0.0), number=500),
    }
    return out


def breakdown(quick: bool) -> list[dict[str, Any]]:
    found = dict(scenarios(quick))
    targets = [("case3.yaml", "MPC_p"), ("case3.yaml", "MPC_o")]
    if "case3.yaml" not in found:
        key = next((k for k in found if k.startswith("representative Ts=0.001")), None)
        targets = [(key, "MPC_p"), (key, "MPC_o")] if key else []
    out = []
    for name, label in targets:
        sc = found[name]
        if quick:
            sc = sc.with_overrides({"duration": min(sc.duration, 10.0)})
        out.append(step_breakdown(sc, label))
    return out


