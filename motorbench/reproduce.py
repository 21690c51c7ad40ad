"""``motorbench reproduce``: every shipped case and order-sweep config on one pool, then the side-by-side report.

One command regenerates docs/reproduction-report.md (the rendered part of docs/reproduction.md): the case
configs (``case*.yaml``: the calibrated, paper-literal and forensic variants of Cases I-III, ``runner.plan_run``)
and the order-sweep configs (``sweep-order*.yaml``, ``order_sweep.plan_order_sweep``) are one pipeline run
(every task and every plot job on the same executor) with the held-out validation (``heldout.HeldoutRun`` into
``<out>/heldout``: its jobs run on the same workers beside the pipeline's, ``shared_pool.SharedExecutor``; kept
when its fingerprint (configs, published cells, code, library versions) is unchanged, refit with ``force``), then
``report.write_report`` reads all of their folders.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from rich.console import Console

from .executors import Outcome, make_executor
from .heldout import HeldoutJob, HeldoutRun, JobResult, run_heldout_job
from .order_sweep import plan_order_sweep
from .pipeline import check_workers, execute
from .report import write_report
from .runner import load_configs, plan_run
from .scenario import load_scenario
from .shared_pool import SharedExecutor
from .validation import Validator


def shipped_configs(configs_dir: Path) -> tuple[list[Path], list[Path]]:
    """(case configs, order-sweep configs) in ``configs_dir``, sorted by name."""
    return sorted(configs_dir.glob("case*.yaml")), sorted(configs_dir.glob("sweep-order*.yaml"))


def reproduce(*, configs_dir: Path, out: Path, report: Path, workers: int | None = None, force: bool = False,
              progress: bool = True, executor: str = "process", scheduler: str | None = None,
              plots: bool = True, formats: Sequence[str] = ("png",)) -> Path:
    """Run the reproduction and write the report; returns the report's path."""
    check_workers(workers)
    cases, sweeps = shipped_configs(configs_dir)
    scenarios = load_configs(cases)  # everything validated before anything runs
    validate, sweep_scenarios = Validator(), [load_scenario(p) for p in sweeps]
    for scenario in sweep_scenarios:
        validate(scenario, [scenario.sweep_controller().label])
    plans = [plan_run(s) for s in scenarios] + [plan_order_sweep(s) for s in sweep_scenarios]
    held = HeldoutRun(configs=configs_dir, out=out / "heldout", force=force)
    console = Console(stderr=True)
    console.print(held.describe(), highlight=False)

    def held_then(outcome: Outcome[HeldoutJob, JobResult]) -> list[HeldoutJob]:
        return held.finished(outcome.item, outcome.result if outcome.ok else None, str(outcome.error))

    with make_executor(executor, workers=workers, scheduler=scheduler) as pool:
        engine = SharedExecutor(pool, side_jobs=held.jobs, side_fn=run_heldout_job, side_then=held_then)
        result = execute(plans, out=out, engine=engine, force=force, plots=plots, formats=formats,
                         progress=progress, title="motorbench reproduce")
    folders = [f.folder for f in result.folders]
    folders.append(held.complete())
    return write_report(results=folders, out=report)
