"""Every job of the held-out refit (both splits) run one after the other in this process, each timed (wall and CPU).

    python benchmarks/bench_heldout_jobs.py                    # the table of jobs, longest chains first
    python benchmarks/bench_heldout_jobs.py --out results/held    # also each split's values and cells as CSV

Standalone (not part of ``run.py``): what ``motorbench heldout`` and ``motorbench reproduce`` spread over their
workers, job by job, so that a change to one fit shows in its own row; with ``--out`` the result of two checkouts
can be compared cell by cell. One BLAS thread, like the workers.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy loads: the workers' setting

import time  # noqa: E402
from pathlib import Path  # noqa: E402

from bench_common import ROOT  # noqa: E402

from motorbench.heldout import SPLITS, HeldoutPlan  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", type=Path, default=ROOT / "configs")
    ap.add_argument("--out", type=Path, default=None, help="write values_<split>.csv and cells_<split>.csv here")
    args = ap.parse_args()
    t0 = time.perf_counter()
    plan = HeldoutPlan(configs=args.configs, splits=list(SPLITS.values()), max_evaluations=100)
    print(f"{'wall [s]':>9} {'CPU [s]':>8}  job  (plan {time.perf_counter() - t0:.2f} s; each split's first job, "
          "prepare, fits T and the reference)")
    queue, wall_sum, cpu_sum = list(plan.jobs), 0.0, 0.0
    while queue:
        job = queue.pop(0)
        wall, cpu = time.perf_counter(), time.process_time()
        result = job.run()
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        wall_sum, cpu_sum = wall_sum + wall, cpu_sum + cpu
        print(f"{wall:9.2f} {cpu:8.2f}  {job}", flush=True)
        queue += plan.finished(job, result)
    print(f"{wall_sum:9.2f} {cpu_sum:8.2f}  all jobs (load average now {os.getloadavg()[0]:.2f})")
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        for r in plan.results():
            r.values.assign(split=r.split.name).to_csv(args.out / f"values_{r.split.name}.csv", index=False)
            r.cells.to_csv(args.out / f"cells_{r.split.name}.csv", index=False)


if __name__ == "__main__":
    main()
