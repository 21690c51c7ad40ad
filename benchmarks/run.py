"""The motorbench benchmark suite (issue #6): ``python benchmarks/run.py [--quick]`` -> docs/performance.md.

Sections: per-step controller time of every controller of every shipped config; the flat MPC's step with the
straightforward loop (``lean=False``) for comparison and where the time of a step goes; the QP layer against
peer solvers on recorded closed-loop QP sequences; whole-scenario wall times; 1 vs 2 worker processes on 16
seeds; the full reproduction with the CLI. ``--quick`` shortens every scenario to its first 10 s, runs each
measurement once and skips the CLI reproduction (about 2-3 minutes); the full run takes about 15-25 minutes.

Not part of the test suite (pytest collects only tests/); no file here is named test_*.py.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from bench_common import ROOT, load, machine, sci, sec, table, us  # noqa: E402

TARGET_MPC_MEDIAN = 20e-6
TARGET_MPC_P99 = 250e-6
TARGET_QP_VS_PIQP = 10.0
TARGET_REPRODUCTION = 60.0
TARGET_SPEEDUP = 1.7
#: Passes per QP sequence and contender in a full run (interleaved across contenders; bench_qp.run_contenders).
QP_PASSES = 5


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="10 s scenarios, one repeat, no CLI reproduction")
    ap.add_argument("--repeats", type=int, default=None, help="repeats of each measurement (default 3, quick 1)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "performance.md")
    ap.add_argument("--json", type=Path, default=None, help="also write the raw numbers as JSON")
    ap.add_argument("--render", type=Path, default=None, metavar="JSON",
                    help="only write the report from the raw numbers of an earlier --json run")
    ap.add_argument("--skip", action="append", default=[],
                    choices=["steps", "qp", "parallel", "reproduction", "end_to_end"],
                    help="leave a section out (repeatable)")
    args = ap.parse_args(argv)
    if args.render:
        args.out.write_text(render(json.loads(args.render.read_text())))
        print(f"wrote {args.out} from {args.render}")
        return 0
    repeats = args.repeats or (1 if args.quick else 3)
    # the QP sequences: more passes (each is cheap; their median is the figure of record of issue 13's targets)
    qp_passes = repeats if args.quick or args.repeats else QP_PASSES
    skip = set(args.skip) | ({"reproduction"} if args.quick else set())

    import bench_end_to_end
    import bench_parallel
    import bench_qp
    import bench_reproduction
    import bench_steps

    t_start = time.perf_counter()
    data: dict[str, Any] = {"machine": machine(), "quick": args.quick, "repeats": repeats, "qp_passes": qp_passes}
    if "end_to_end" not in skip:  # first: the whole commands on the quietest machine of the run
        print("end-to-end commands ...", flush=True)
        data["end_to_end"] = bench_end_to_end.bench_end_to_end(args.quick, repeats)
    if "steps" not in skip:
        print("per-step controller times ...", flush=True)
        data["steps"] = bench_steps.bench_steps(args.quick, repeats)
        print("straightforward loop (lean=False) ...", flush=True)
        data["straightforward"] = bench_steps.bench_straightforward(args.quick, repeats)
        print("step breakdown ...", flush=True)
        data["breakdown"] = bench_steps.breakdown(args.quick)
    if "qp" not in skip:
        print("QP layer vs peers ...", flush=True)
        data["qp"] = bench_qp.bench_qp(args.quick, qp_passes, 600 if args.quick else 3000)
        print("QP layer with rate and current rows vs peers ...", flush=True)
        try:
            data["qp_rows"] = bench_qp.bench_qp_rows(args.quick, qp_passes, 600)  # peers take ms per QP here
        except Exception as exc:  # e.g. the shipped limits config missing: report it, keep the other sections
            data["qp_rows"] = {"error": f"{type(exc).__name__}: {exc}"}
    if "parallel" not in skip:
        print("1 vs 2 workers ...", flush=True)
        data["parallel"] = bench_parallel.bench_parallel_variants(args.quick, max(1, min(repeats, 2)))
    if "reproduction" not in skip:
        print("full reproduction with the CLI ...", flush=True)
        data["reproduction"] = bench_reproduction.bench_reproduction(max(1, min(repeats, 2)))
    data["machine"]["load_end"] = load()
    data["wall"] = time.perf_counter() - t_start
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(render(data))
    print(f"wrote {args.out} ({data['wall']:.0f} s)")
    if args.json:
        args.json.write_text(json.dumps(data, indent=1, default=_jsonable))
    return 0


def _jsonable(o: Any) -> Any:
    try:
        import numpy as np

        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, np.generic):
            return o.item()
    except ImportError:
        pass
    return str(o)


# ----------------------------------------------------------------------------------------------------------
# the report
# ----------------------------------------------------------------------------------------------------------
def verdict(ok: bool | None) -> str:
    return "n/a" if ok is None else ("**met**" if ok else "**missed**")


def render(d: dict[str, Any]) -> str:
    m = d["machine"]
    out: list[str] = []
    w = out.append
    w("# Performance")
    w("")
    w("Generated by `python benchmarks/run.py" + (" --quick" if d["quick"] else "") + "` "
      "(issue #6); do not edit by hand. Regenerate with `python benchmarks/run.py` (full, ~10-15 min) or "
      "`python benchmarks/run.py --quick` (10 s scenarios, one repeat, no CLI reproduction, ~3 min).")
    w("")
    w("## Machine")
    w("")
    loads = f"{m['load_start'][0]:.2f} / {m['load_start'][1]:.2f} / {m['load_start'][2]:.2f}"
    loade = f"{m['load_end'][0]:.2f} / {m['load_end'][1]:.2f} / {m['load_end'][2]:.2f}"
    w(table(["item", "value"], [
        ["date", m["date"]], ["CPU", f"{m['cpu']} ({m['cores']} logical cores)"], ["platform", m["platform"]],
        ["Python", m["python"]], ["motorbench git", m["git"]],
        ["exact step of the QP with rows beyond the box", m.get("dual_kernel", "not recorded")],
        ["box active set (box-only QP)", m.get("box_kernel", "not recorded")],
        ["versions", ", ".join(f"{k} {v}" for k, v in m["versions"].items())],
        ["load average (1/5/15 min) at start", loads], ["load average at end", loade],
        ["repeats per measurement", d["repeats"]],
        ["passes per QP sequence and contender (interleaved)", d.get("qp_passes", d["repeats"])],
        ["benchmark wall time", f"{d['wall']:.0f} s"],
    ]))
    w("")
    w("The machine is shared: other processes ran during the measurement (see the load average; 2.0 means both "
      "cores busy on average). Every number is a median over the repeats; per-step numbers are medians and "
      "percentiles over the steps of one run. Timings on a loaded machine scatter by ~1.5-2x between runs.")
    w("")
    targets: list[list[str]] = []
    w("## Targets")
    w("")
    w("TARGETS_PLACEHOLDER")
    w("")
    w(LEAN_SUMMARY)
    w("")
    if "end_to_end" in d:
        from bench_end_to_end import render_end_to_end

        render_end_to_end(d, w, targets)
    if "steps" in d:
        render_steps(d, w, targets)
    if "qp" in d:
        render_qp(d, w, targets)
    if "parallel" in d:
        render_parallel(d, w, targets)
    if "reproduction" in d:
        render_reproduction(d, w, targets)
    else:
        targets.append(["full reproduction <= 60 s", "not measured in this run (--quick)", "n/a"])
    w(NOTES)
    text = "\n".join(out) + "\n"
    return text.replace("TARGETS_PLACEHOLDER", table(["target", "measured", "verdict"], targets))


LEAN_SUMMARY = """## The lean control loop (what changed)

Before issue #6 a flat-MPC step ran the time-varying Kalman filter (Joseph form, about twenty small numpy calls,
~20-30 us here), formed u* (~1.5 us), and called `TrackingQP.solve`, which checked its inputs and did three
mat-vecs before the fast-path test (~5-10 us), and PIQP (~0.3-1 ms) whenever a bound was violated. The lean
loop (`FlatMPC(lean=True)`, the default; `lean=False` keeps the straightforward loop as the reference):

* **Plan gains folded once per run.** u* is affine in d and the feed-forward window, so the unconstrained plan
  is `U = Kxd x + w(k) (+ Kp u_prev)`; `w(k) = Kr r(k) + Ku u_ff(k)` is one precomputed vector per stretch of
  constant preview windows (two mat-vecs only while the reference moves).
* **Kalman filter.** Its time-varying gains do not depend on the data: `reset()` loads them as a schedule
  (`KalmanFilter.gain_schedule`: every gain at once from the closed form of the Riccati difference equation around
  its limit, `estimation.kalman_gain_schedule`, equal to the recursion's gains to ~1e-13 relative; computed once per
  process and filter) and
  each sample is `x(k|k) = G_k [x(k-1|k-1); u(k-1); y(k)]`. Once no gain component changes by more than 1e-13
  relative between samples (`GAIN_FREEZE_TOL`), the gain is frozen and fused with the plan: one (7+N) x 9
  mat-vec gives `x(k|k)` and `U - w(k)`.
* **Exact QP when a bound is violated.** `TrackingQP.solve_from_unconstrained(U)`: the box QP depends on the data
  only through U; the fast path returns U if it is in the box (then it is the optimum, exactly); otherwise an
  active-set solve that is exact to rounding: the previous step's set shifted by one sample first; a set that is
  one run of bounds is solved without any factorisation (tails {a..N-1} and heads {0..b-1} by two mat-vecs on
  blocks of triangular factors of H^-1 built once, middle runs from a cached inverse Cholesky factor of
  (H^-1)[a:, a:]), staying on such solves while the sets are one run; then the tail bisection on the same factors;
  other shapes by the primal-dual active-set iteration with a gathered factorisation; PIQP only if that does not
  settle. The start sets, run steps and tail bisection run in the compiled kernel `motorbench/box_kernel.c` (one
  call per constrained step; the Python code is the reference and the fallback) where the install built it. With
  rows beyond the box (`ConstrainedTrackingQP`) the exact step (vertex, dual active set, certificate) runs in the
  compiled kernel `motorbench/dual_kernel.c` likewise. Every accepted active set passes the
  KKT check (primal feasibility 1e-9 V, multiplier signs to 1e-10 lambda_min(H)).

Equivalence (tests/test_performance_equivalence.py, no timing asserted): lean vs straightforward inputs within
1e-6 V and metrics within 1e-6 relative on Case-III-like closed loops with noise and active bounds; the frozen
gain changes the inputs by < 1e-9 V; the active-set plans equal quadprog's to 1e-8 V."""

NOTES = """## Notes and limits

* The fast path is exact only when no bound is active; the QP section states the fraction of steps it takes.
  On the shipped calibrated Case III it is nearly all of them, so the QP layer's median there is the fast
  path's; the constrained-steps columns compare the active-set solve with the peers on its own.
* Peers get the gradient g precomputed and the lean layer U_unc precomputed; in the controller, U_unc comes out
  of the fused mat-vec at no extra cost, while g would cost one more N x n mat-vec.
* PIQP's accuracy: with its default tolerances its plans are off by up to ~1e-2 V (see the accuracy columns);
  TrackingQP's tightened tolerances bring u[0] to ~1e-9 V in the regime of the qp.py study, but in the
  bang-bang paper-literal Case III it still stops up to ~1e-4 V short of a bound the exact optimum sits on.
* Step times include Python's call overhead and the `perf_counter` pair around `step` (~0.1 us); on this shared
  2-core machine, the p99 and max of short scenarios are dominated by preemption by other processes.
* The time-varying gain schedule is computed in `reset()` before the loop, in closed form (no recursion): in
  Case III 0.06 s (MPC_o, 50 000 gains) and 0.08 s (MPC_p, 17 561 gains) of CPU, where the recursion took 1.3 s
  and 0.5 s; a batch of seeds in one process pays it once."""


def render_steps(d: dict[str, Any], w, targets: list[list[str]]) -> None:
    rows = d["steps"]["rows"]
    w("## Per-step controller time")
    w("")
    w("Every controller of every `configs/*.yaml` at the time of the run, through "
      "`closed_loop.run_scenario_controller` (what `motorbench run` executes). Step time = the wall time of "
      "`controller.step` as `simulate` measures it; "
      "real-time factor = p99 / Ts (< 1: real-time capable). Task wall = build + closed loop + metrics of one "
      "(controller, seed). QP columns: samples on the fast path / with a bound violated (of these, solved by the "
      "exact active set).")
    w("")
    body = []
    for r in rows:
        qp = ""
        if "qp_fast_path" in r:
            qp = f"{r['qp_fast_path']} / {r['qp_solves']} ({r.get('qp_active_set', 0)})"
        body.append([r["config"], r["label"], f"{r['ts'] * 1e3:g}", us(r["step_time_median"]), us(r["step_time_p99"]),
                     us(r["step_time_max"]), f"{r['real_time_factor']:.3g}", sec(r["task_wall"]), qp])
    w(table(["config", "controller", "Ts [ms]", "median [us]", "p99 [us]", "max [us]", "RT factor", "task wall [s]",
             "QP fast / bound (active set)"], body))
    w("")
    worst = max(rows, key=lambda r: r["real_time_factor"])
    ok_rt = all(r["step_time_p99"] < r["ts"] for r in rows)
    targets.append([
        "every controller, every shipped config: p99 step time < Ts",
        f"worst real-time factor {worst['real_time_factor']:.3g} ({worst['config']} {worst['label']}, p99 "
        f"{us(worst['step_time_p99'])} us at Ts = {worst['ts'] * 1e3:g} ms)", verdict(ok_rt)])
    cal = [r for r in rows if r["config"] == "case3.yaml" and r["label"] == "MPC_p"]
    if not cal:
        cal = [r for r in rows if r["config"].startswith("representative Ts=0.001") and r["label"] == "MPC_p"]
    if cal:
        r = cal[0]
        ok1 = r["step_time_median"] <= TARGET_MPC_MEDIAN
        ok2 = r["step_time_p99"] <= TARGET_MPC_P99
        targets.append(["MPC_p (p = 4, N = 100), calibrated Case III: median step <= 20 us",
                        f"{us(r['step_time_median'])} us", verdict(ok1)
                        + ("" if ok1 else f" by {us(r['step_time_median'] - TARGET_MPC_MEDIAN)} us")])
        targets.append(["... p99 step <= 250 us", f"{us(r['step_time_p99'])} us", verdict(ok2)
                        + ("" if ok2 else f" by {us(r['step_time_p99'] - TARGET_MPC_P99)} us")])
    w("### Whole-scenario wall time per config")
    w("")
    w(table(["config", "Ts [ms]", "samples", "sum of task walls [s] (one seed, all controllers, in-process)"],
            [[c["config"], f"{c['ts'] * 1e3:g}", c["n_steps"], sec(c["wall"])] for c in d["steps"]["configs"]]))
    w("")
    if d.get("straightforward"):
        w("### The straightforward loop (`lean=False`) for comparison")
        w("")
        w("The loop as it was before issue #6: time-varying Kalman update/predict, u* from its equation, "
          "`TrackingQP.solve` (input checks, three mat-vecs, fast path, PIQP when a bound is violated) every step. "
          "One run each; max |du| and the metrics compare the applied inputs and the metrics of the two loops "
          "(tests/test_performance_equivalence.py asserts <= 1e-6 V and 1e-6 relative on short scenarios).")
        w("")
        lean = {(r["config"], r["label"]): r for r in rows}
        body = []
        for r in d["straightforward"]:
            l_ = lean.get((r["config"], r["label"]))
            body.append([r["config"], r["label"], us(r["step_time_median"]), us(r["step_time_p99"]),
                         us(l_["step_time_median"]) if l_ else "-", us(l_["step_time_p99"]) if l_ else "-",
                         f"{r['step_time_median'] / l_['step_time_median']:.1f}x" if l_ else "-",
                         sec(r["task_wall"]), sec(l_["task_wall"]) if l_ else "-",
                         f"{sci(r['max_du'])} ({r['n_du_1e6']})", sci(r["max_metric_rel"])])
        w(table(["config", "controller", "straightforward median [us]", "p99 [us]", "lean median [us]",
                 "lean p99 [us]", "speed-up (median)", "task wall straightforward [s]", "lean [s]",
                 "max abs du [V] (samples > 1e-6 V)", "max rel. metric difference"], body))
        w("")
        for r in d["straightforward"]:
            c = r.get("exact_check")
            if c:
                w(f"{r['config']} {r['label']}: at the {c['samples']} samples where the loops differ by more than "
                  f"1e-6 V, quadprog's exact optimum of the straightforward loop's QP is {sci(c['max_err_lean'])} V "
                  f"from the lean loop's input and {sci(c['max_err_straightforward'])} V from the straightforward "
                  "loop's (PIQP's): " + ("the difference is PIQP's inaccuracy, the lean loop's active-set solve is "
                                         "exact." if c["max_err_lean"] < c["max_err_straightforward"] else
                                         "see the numbers.") )
                w("")
    if d.get("breakdown"):
        w("### Where the time of a flat-MPC step goes")
        w("")
        w("Medians of `timeit` repeats of the pieces of one step, after a run of the scenario (so the lean "
          "controller's gain has frozen, when it does within the run), and the median step of the whole run. "
          "The lean step's pieces do not add up to the whole: the rest is Python (the call, attribute look-ups, "
          "the branch, two float conversions, the counters; ~1.5 us). Time-varying phase of the lean loop (before "
          "the freeze): two mat-vecs (7 x 9 gain-schedule entry, 100 x 7 plan gain) instead of the fused one.")
        w("")
        straight = {(r["config"], r["label"]): r for r in d.get("straightforward", [])}
        for b in d["breakdown"]:
            frozen = b["lean"].get("frozen")
            w(f"**{b['config']} {b['label']}** (lean: Kalman gain "
              f"{'frozen at sample ' + str(b['lean'].get('frozen_at')) if frozen else 'still time-varying'})")
            w("")
            skip = ("frozen", "frozen_at", "whole step")
            body = [["lean", k, us(v)] for k, v in b["lean"].items() if k not in skip]
            whole = lean.get((f"{b['config']}.yaml", b["label"])) if d.get("straightforward") else None
            if whole is None:
                whole = next((r for r in rows if r["config"] == f"{b['config']}.yaml" and r["label"] == b["label"]),
                             None)
            if whole is not None:
                body.append(["lean", "whole step: median over the run (table above)", us(whole["step_time_median"])])
            body += [["straightforward", k, us(v)] for k, v in b["straightforward"].items() if k not in skip]
            ref = straight.get((f"{b['config']}.yaml", b["label"]))
            if ref is not None:
                body.append(["straightforward", "whole step: median over the run (table above)",
                             us(ref["step_time_median"])])
            w(table(["loop", "piece", "time [us]"], body))
            w("")


def _best_peer(win: dict[str, Any]) -> tuple[str, float] | None:
    peers = [(k, v["all"]["median"]) for k, v in win.items()
             if k in ("DAQP", "OSQP", "ProxQP dense") and "all" in v]
    return min(peers, key=lambda kv: kv[1]) if peers else None


def render_qp(d: dict[str, Any], w, targets: list[list[str]]) -> None:
    import bench_qp

    w("## The QP layer against peer solvers")
    w("")
    w("Recorded closed-loop QP sequences (the flat MPC's straightforward loop, every `TrackingQP.solve(x0, r, u*, "
      "u_prev)` captured; N = 100). Every contender solves the same QPs in sequence order; only the solve is timed "
      "(with the data update of a workspace set up once); the lean layer gets the unconstrained plan U_unc, the "
      "others the gradient g = -H U_unc, both precomputed. Accuracy against quadprog (exact dual active set): "
      "max |u0 - u0_ref| and max |U - U_ref| in V. The **window** is the contiguous stretch with the most "
      "constrained QPs (every contender runs it); the **whole sequence** only for the fast contenders.")
    w("")
    w(table(["contender", "how it is called / warm start"],
            [[k, bench_qp.WARM[k]] for k in bench_qp.CONTENDERS]))
    w("")
    _render_sequences(d["qp"], w)
    w(FASTEST_PASS)
    w("")
    _qp_targets(d, w, targets)
    rows = d.get("qp_rows")
    if rows is not None:
        render_qp_rows(rows, w, targets)


def _render_sequences(seqs: list[dict[str, Any]], w) -> None:
    for s in seqs:
        frac = 1 - s["constrained"] / s["n"]
        w(f"### {s['title']}")
        w("")
        w(f"{s['n']} QPs (Ts = {s['ts'] * 1e3:g} ms, bounds +-{s['hi']:g} V), {s['constrained']} with a bound "
          f"violated by U_unc ({s['constrained'] / s['n']:.2%}): **the fast path takes {frac:.2%} of the steps**. "
          f"Window: steps {s['window'][0]}..{s['window'][1]} with {s['window_constrained']} constrained QPs "
          f"({s['window_constrained'] / (s['window'][1] - s['window'][0] + 1):.1%}).")
        w("")
        for key, title in (("win", "window"), ("full", "whole sequence")):
            if not s[key]:
                continue
            body = []
            for name, v in s[key].items():
                if "error" in v:
                    body.append([name, v["error"], "", "", "", "", "", ""])
                    continue
                a, c = v["all"], v["constrained"]
                body.append([name, us(a["median"]), us(a["p99"]), us(c["median"]), us(c["p99"]),
                             sci(c["du0"]) if c["n"] else "-", sci(c["dU"]) if c["n"] else "-",
                             f"{sci(a['du0'])} / {sci(a['dU'])}"])
            w(f"{title.capitalize()}:")
            w("")
            w(table(["contender", "all: median [us]", "all: p99 [us]", "constrained: median [us]",
                     "constrained: p99 [us]", "constrained: max du0 [V]", "constrained: max dU [V]",
                     "all: max du0 / dU [V]"], body))
            w("")


def _qp_targets(d: dict[str, Any], w, targets: list[list[str]]) -> None:
    import numpy as np

    # targets on the shipped (calibrated) sequence's window (every contender ran it)
    s = d["qp"][0]
    win = s["win"]
    lean = win.get("lean layer (active set)", {}).get("all", {}).get("median")
    best = _best_peer(win)
    piqp = win.get("PIQP dense (tight)", {}).get("all", {}).get("median")
    frac = 1 - s["constrained"] / s["n"]
    if lean is not None and best is not None:
        ok = lean <= best[1]
        targets.append(["QP layer on the calibrated sequence: median <= fastest warm-started peer's median",
                        f"{us(lean)} us vs {best[0]} {us(best[1])} us (window; fast path on {frac:.1%} of all "
                        "steps)", verdict(ok)])
    if lean is not None and piqp is not None:
        ok = piqp / lean >= TARGET_QP_VS_PIQP
        targets.append(["... >= 10x faster than PIQP every step", f"{piqp / lean:.0f}x ({us(piqp)} vs {us(lean)} us)",
                        verdict(ok)])
    full = s["full"]
    if "lean layer (active set)" in full and "DAQP" in full and "all" in full["lean layer (active set)"]:
        a, b = full["lean layer (active set)"]["all"]["median"], full["DAQP"]["all"]["median"]
        targets.append(["... the same on the whole calibrated sequence (lean layer vs DAQP)",
                        f"{us(a)} us vs {us(b)} us", verdict(a <= b)])
    for t in d["qp"][1:]:  # issue 13's targets on the box-only sequences with constrained steps
        part, what = (t["full"], "whole sequence") if t["full"] else (t["win"], "window")
        a = part.get("lean layer (active set)", {}).get("constrained")
        b = part.get("DAQP", {}).get("constrained")
        if a and b and a["n"]:
            active_set_targets(f"{t['title']} (box only, {what})", "constrained", a, b, targets)
    for t in d["qp"][1:]:
        for subset in ("all", "constrained"):
            lc = t["win"].get("lean layer (active set)", {}).get(subset, {}).get("median")
            bc = [(k, v[subset]["median"]) for k, v in t["win"].items()
                  if k in ("DAQP", "OSQP", "ProxQP dense") and subset in v and np.isfinite(v[subset]["median"])]
            if lc is not None and bc:
                k, v = min(bc, key=lambda kv: kv[1])
                targets.append([f"(information) {t['title']}: {subset} QPs of the window, lean layer vs fastest "
                                "warm-started peer", f"{us(lc)} us vs {k} {us(v)} us",
                                "faster" if lc <= v else f"slower by {lc / v:.1f}x"])


FASTEST_PASS = (
    "Issue 13's targets (summary table) are judged on the figure of record: every pass runs the whole sequence (or "
    "the window, from its first step) in order from a fresh solver, each step timed on its own, and the median over "
    "the passes of each pass's median and p99. The passes are interleaved: pass r of every contender runs before "
    "pass r + 1 of any, so a burst of load falls on every contender alike. On this shared 2-core machine a pass's "
    "p99 also holds the steps that other processes pre-empted (a pre-emption costs a scheduler tick, ~4 ms), so "
    "beside it stands the p99 (and median) over the steps of each step's fastest pass: the cost of the code on that "
    "step without the pre-emptions, which every pass sees the same history for.")


def active_set_targets(title: str, subset: str, a: dict[str, Any], b: dict[str, Any],
                       targets: list[list[str]]) -> None:
    """Issue 13's two targets for ``qp_solver: active_set`` against DAQP warm-started on one sequence. The verdict is
    on the figure of record (the median over the passes of each pass's median / p99, steps timed in sequence); each
    step's fastest pass (the code's cost without the machine's pre-emptions) is shown beside it."""
    fastest = (f" (each step's fastest of {a['passes']} passes: {us(a['median_min'])} vs {us(b['median_min'])} us)"
               if "median_min" in a and "median_min" in b else "")
    targets.append([f"{title}: active set median <= DAQP warm-started median ({subset} QPs)",
                    f"{us(a['median'])} us vs {us(b['median'])} us{fastest}", verdict(a["median"] <= b["median"])])
    fastest = (f" (fastest passes: {us(a['p99_min'])} vs 1.5 x {us(b['p99_min'])} us)"
               if "p99_min" in a and "p99_min" in b else "")
    targets.append(["... p99 <= 1.5x DAQP's p99", f"{us(a['p99'])} us vs 1.5 x {us(b['p99'])} us{fastest}",
                    verdict(a["p99"] <= 1.5 * b["p99"])])


def render_qp_rows(rows: Any, w, targets: list[list[str]]) -> None:
    """The sequences with input-increment and current rows (bench_qp.bench_qp_rows) and issue 13's targets."""
    import bench_qp

    w("### With input-increment and armature-current rows")
    w("")
    if isinstance(rows, dict):
        w(f"Not measured: {rows.get('error')}")
        w("")
        return
    w("The flat MPC's lean loop with the limits of the scenario, every `ConstrainedTrackingQP.solve_from_unconstrained"
      "(U_unc, x0, u_prev)` captured; each contender solves the same QPs in z = [U; s] (plan and slack) in sequence "
      "order, the layer from U_unc, the peers from (H_z, q, G, h). Accuracy of u against DAQP solved cold with "
      "primal_tol 1e-10 (quadprog is off by up to ~1e-3 V on these QPs; DAQP and the layer agree to ~1e-12 V and "
      "the layer's KKT certificate holds).")
    w("")
    w(FASTEST_PASS)
    w("")
    w(table(["contender", "how it is called / warm start"],
            [[k, bench_qp.WARM.get(k, "")] for k in bench_qp.ROW_CONTENDERS]))
    w("")
    _render_sequences(rows, w)
    for s in rows:
        full, what = (s["full"], "whole sequence") if s["full"] else (s["win"], "window")
        for subset in ("constrained",):
            a = full.get("QP layer (active set)", {}).get(subset)
            b = full.get("DAQP", {}).get(subset)
            if a and b:
                active_set_targets(f"{s['title']} ({what})", subset, a, b, targets)
            for name in ("QP layer (active set)", "QP layer (default)"):
                v = full.get(name, {}).get("all")
                if v:
                    targets.append([f"{s['title']}: {name} plans within 1e-8 V of DAQP (cold, tight)", sci(v["dU"]),
                                    verdict(v["dU"] <= 1e-8)])


def render_parallel(d: dict[str, Any], w, targets: list[list[str]]) -> None:
    variants = d["parallel"]
    first = next((v for v in variants.values() if "title" in v), None)
    w("## 1 vs 2 worker processes")
    w("")
    if first is None:
        w("Not measured: " + "; ".join(str(v.get("error")) for v in variants.values()))
        w("")
        targets.append(["2 workers >= 1.7x faster than 1 (16 seeds)", "not measured", "n/a"])
        return
    w(f"{first['tasks']} tasks ({first['title']}, seeds 0..15 of each controller) on "
      "`executors.make_executor('process', workers=w)` with `closed_loop.run_task`, as `runner.run_configs` submits "
      "them (results not written); wall time of the batch including the start of the pool's workers (the "
      "forkserver is started once before). Each variant runs in a fresh process; \"BLAS 1 thread\" sets "
      "OPENBLAS_NUM_THREADS=OMP_NUM_THREADS=MKL_NUM_THREADS=1 for it (and so for its workers).")
    w("")
    body = []
    for name, p in variants.items():
        if "title" not in p:
            body.append([name, "error: " + " ".join(p.get("error", [])), "", "", "", ""])
            continue
        body.append([name, ", ".join(f"{x:.2f}" for x in p["walls"]["1"]),
                     ", ".join(f"{x:.2f}" for x in p["walls"]["2"]), f"**{p['speedup']:.2f}x**",
                     ", ".join(f"{k} worker(s): {v:.1f} s" for k, v in p["task_sums"].items()),
                     ", ".join(f"{x:.2f}" for x in p["loads"])])
    w(table(["variant", "1 worker: wall per repeat [s]", "2 workers [s]", "speed-up (medians)",
             "sum of the tasks' own closed-loop times", "1-min load before each batch"], body))
    w("")
    w("The tasks' own times (measured inside the workers) show the contention: on 2 free cores their sum would "
      "stay the same from 1 to 2 workers. numpy's OpenBLAS starts one thread per core in every process and uses "
      "them for the larger matrix operations (the flat MPC's set-up: factorisations and products of 100 x 100 "
      "matrices; 100 x 100 mat-vecs on constrained steps); its threads keep spinning for a while after each "
      "such operation. With one worker they find the second core idle; with two workers four busy threads "
      "share two cores (with BLAS limited to one thread, one worker is not slower either). Limiting BLAS to one "
      "thread per worker process removes it: the environment above set before the forkserver starts (in "
      "`executors.default_context`), or `threadpoolctl` in the worker initializer (not installed here). "
      "`executors.py` does the former (its forkserver preloads `motorbench.blas_threads`), so the two variants "
      "differ only in the parent process's environment; a gap between them is the scatter of this shared machine.")
    w("")
    default = variants.get("default", {})
    best = max((v for v in variants.values() if "speedup" in v), key=lambda v: v["speedup"])
    ok = default.get("speedup", 0.0) >= TARGET_SPEEDUP
    text = f"{default.get('speedup', float('nan')):.2f}x as shipped"
    if best is not default:
        text += f"; {best['speedup']:.2f}x with BLAS limited to 1 thread per worker"
    targets.append(["2 workers >= 1.7x faster than 1 (16 seeds)", text,
                    verdict(ok) + ("" if ok else f" by {TARGET_SPEEDUP - default.get('speedup', 0.0):.2f}x "
                                   "(see the 1 vs 2 workers section)")])


def render_reproduction(d: dict[str, Any], w, targets: list[list[str]]) -> None:
    r = d["reproduction"]
    w("## Full reproduction with the CLI")
    w("")
    w("Fresh processes of `python -m motorbench.cli`, default workers (all cores) and plots, into a temporary "
      f"folder: `run` of all {len(r['configs'])} shipped configs ({', '.join(Path(c).name for c in r['configs'])}), "
      "`sweep-order` (default config), `report`; separately the one-command `reproduce`.")
    w("")
    names = [k for k in ("run", "run --no-plots", "sweep-order", "report", "reproduce")
             if any(k in x for x in r["runs"])]
    body = []
    for k in names:
        walls = [x[k]["wall"] for x in r["runs"] if k in x]
        rcs = {x[k]["rc"] for x in r["runs"] if k in x}
        name = "reproduce (cold: a new folder, held-out refit computed)" if k == "reproduce" else k
        body.append([name, ", ".join(f"{v:.1f}" for v in walls), sec(statistics.median(walls)),
                     ",".join(str(c) for c in sorted(rcs))])
    missing = [k for k, v in r["have"].items() if not v]
    w(table(["command", "wall per repeat [s]", "median [s]", "exit code"], body))
    w("")
    if missing:
        w(f"Not available in this version: {', '.join(missing)}.")
        w("")
    checks = [x.get("checks") for x in r["runs"] if x.get("checks")]
    if checks:
        c = checks[-1]
        w(f"Scenario manifests (`results/<scenario>/manifest.json` of `run`) with per-controller step-time "
          f"statistics (median, p99, max, real-time factor): {c['manifests_with_step_time']} of {c['manifests']}; "
          f"`motorbench report` shows them in a timing table: {'yes' if c['report_has_timing'] else 'no'}.")
        w("")
    per = [sum(x[k]["wall"] for k in ("run", "sweep-order", "report") if k in x) for x in r["runs"]]
    total = statistics.median(per) if per else float("nan")
    plots = [x["run"]["wall"] - x["run --no-plots"]["wall"] for x in r["runs"]
             if "run" in x and "run --no-plots" in x]
    if plots:
        v = statistics.median(plots)
        w(f"The PNGs cost {v:.1f} s of `run` (the difference of the two `run` lines): `pipeline.py` submits one "
          "plot job per folder to the worker pool as soon as that folder's tasks are done, so the figures of one "
          "scenario are drawn while the tasks of the others run; a single scenario's plot job still runs on one "
          "worker after its last task.")
        w("")
    ok = total <= TARGET_REPRODUCTION
    targets.append(["full reproduction (run all configs + sweep-order + report) <= 60 s", f"{total:.1f} s",
                    verdict(ok) + ("" if ok else f" by {total - TARGET_REPRODUCTION:.1f} s")])
    rep = [x["reproduce"]["wall"] for x in r["runs"] if "reproduce" in x]
    if rep:
        v = statistics.median(rep)
        targets.append(["... `motorbench reproduce` (one command, cold: a new folder) <= 60 s", f"{v:.1f} s",
                        verdict(v <= TARGET_REPRODUCTION)])


if __name__ == "__main__":
    sys.exit(main())
