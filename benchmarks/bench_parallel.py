"""Speed-up from 1 to 2 worker processes on a batch of 16 seeds (every controller of the scenario: 16 tasks each).

The tasks are what ``motorbench run`` submits (``closed_loop.Task``, one per seed) and the executor is
``motorbench.executors.make_executor("process", workers=w)`` with the worker function ``closed_loop.run_task``, as in
``runner.run_configs``; the results are not written. Wall time of the whole batch, including the start of the
pool (forkserver), medians over the repeats.
"""

from __future__ import annotations

import time
from typing import Any

from bench_common import ROOT, case_like, load, med

from motorbench.closed_loop import Task, run_task
from motorbench.executors import make_executor
from motorbench.scenario import load_scenario, parse_scenario


def batch(quick: bool) -> tuple[str, list[Task]]:
    try:
        sc = load_scenario(ROOT / "configs" / "case3.yaml")
        title = "configs/case3.yaml"
    except Exception:
        sc = parse_scenario(case_like(0.001), source="<benchmark>")
        title = "representative Case III"
    if quick:
        sc = sc.with_overrides({"duration": min(sc.duration, 10.0)})
        title += f" (first {sc.duration:g} s)"
    data = sc.to_dict()
    labels = [c.label for c in sc.controllers]
    title += f", controllers {', '.join(labels)}"
    return title, [Task(scenario=data, source=sc.source, label=label, seed=s) for label in labels for s in range(16)]


def run_batch(tasks: list[Task], workers: int, task_walls: list[float] | None = None) -> float:
    t0 = time.perf_counter()
    with make_executor("process", workers=workers) as ex:
        for outcome in ex.map_unordered(run_task, tasks, describe=lambda t: t.key):
            if not outcome.ok:
                raise RuntimeError(f"{outcome.item.key}: {outcome.error}")
            if task_walls is not None:
                task_walls.append(float(outcome.result.stats.get("wall_time", float("nan"))))
    return time.perf_counter() - t0


def bench_parallel(quick: bool, repeats: int) -> dict[str, Any]:
    title, tasks = batch(quick)
    walls: dict[int, list[float]] = {1: [], 2: []}
    sums: dict[int, list[float]] = {1: [], 2: []}
    loads = []
    run_batch(tasks[:2], 2)  # start the forkserver once, outside the measurement
    for _ in range(repeats):
        for w in (1, 2):
            loads.append(load()[0])
            inner: list[float] = []
            walls[w].append(run_batch(tasks, w, inner))
            sums[w].append(sum(inner))
            print(f"  {w} worker(s): {walls[w][-1]:.2f} s (tasks' own time {sums[w][-1]:.2f} s, load "
                  f"{loads[-1]:.2f})", flush=True)
    one, two = med(walls[1]), med(walls[2])
    return {"title": title, "tasks": len(tasks), "walls": {str(k): v for k, v in walls.items()}, "one": one,
            "two": two, "speedup": one / two, "loads": loads, "task_sums": {str(k): med(v) for k, v in sums.items()}}


BLAS_SINGLE = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def bench_parallel_variants(quick: bool, repeats: int) -> dict[str, Any]:
    """The measurement in fresh processes (each starts its own forkserver): with the environment as it is, and
    with the BLAS library limited to one thread per process (OpenBLAS otherwise starts a thread per core in
    every worker, and with 2 workers on 2 cores they compete)."""
    import json
    import os
    import subprocess
    import sys

    out = {}
    for name, extra in (("default", {}), ("BLAS 1 thread", BLAS_SINGLE)):
        env = {**os.environ, **extra}
        args = [sys.executable, str(ROOT / "benchmarks" / "bench_parallel.py"), str(repeats)] + (
            ["--quick"] if quick else [])
        r = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True)
        lines = [ln for ln in r.stdout.splitlines() if ln.strip()]
        for ln in lines[:-1]:
            print(f"  [{name}] {ln.strip()}", flush=True)
        try:
            out[name] = json.loads(lines[-1])
        except (IndexError, ValueError):
            out[name] = {"error": (r.stderr or r.stdout).strip().splitlines()[-3:]}
        out[name]["env"] = extra
    return out


if __name__ == "__main__":
    import json
    import sys

    reps = int(sys.argv[1]) if len(sys.argv) > 1 and sys.argv[1].isdigit() else 2
    print(json.dumps(bench_parallel("--quick" in sys.argv, reps)))
