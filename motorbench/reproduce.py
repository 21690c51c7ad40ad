"""``motorbench reproduce``: every shipped case and order-sweep config on one pool, then the side-by-side report.

One command regenerates docs/reproduction-report.md (the rendered part of docs/reproduction.md): the case
configs (``case*.yaml``: the calibrated, paper-literal and forensic variants of Cases I-III, ``runner.plan_run``)
and the order-sweep configs (``sweep-order*.yaml``, ``order_sweep.plan_order_sweep``) are one pipeline run
(every task and every plot job on the same executor) with the held-out validation (``heldout.HeldoutRun`` into
``<out>/heldout``: its jobs run on the same workers beside the pipeline's, ``shared_pool.SharedExecutor``; kept
when its fingerprint (configs, published cells, code, library versions) is unchanged, refit with ``force``), then
``report.write_report`` reads all of their folders.

The held-out validation compares every split with the shipped configs' own Tables 1 and 3-5, which are exactly
what the pipeline's case1/2/3 and sweep-order folders compute (the same functions on the same scenario): they are
taken from those folders' records (:func:`shipped_tables`) when every record is ok, was computed by this code
(``PipelineResult.code``; a task resumed from other code is not) and belongs to the same resolved scenario. A
table that cannot be taken so (no such folder, or one that resumes records of other code: a rerun after the code
changed; both known once the pipeline has resumed, before any work starts) is computed by its held-out job,
submitted with the refit's first jobs beside the pipeline's tasks. If the pipeline itself fails (a task
failed), the held-out result is not written; the next run refits it.

The closed-loop order sweeps' row at the configured order (``sweep-order.yaml`` extends ``case3.yaml``, p = 4) is
the same closed loop as the case folder's flat MPC task (same resolved scenario, controller and seed: the same
``results.task_fingerprint``): the pipeline runs it once and takes the row from that task's output
(``pipeline.PlannedTask.identity``); the row's record and the folder's manifest name the task (``reused_from``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import pandas as pd
from rich.console import Console

from .executors import Outcome, make_executor
from .heldout import CASE_CONFIGS, HeldoutJob, HeldoutRun, JobResult, run_heldout_job, sweep_layout
from .order_sweep import ESTIMATE, plan_order_sweep
from .paper import SWEEP_ORDERS, SWEEP_TABLE
from .pipeline import FolderPlan, PipelineResult, check_workers, execute
from .report import metrics_table, write_report
from .results import TaskRecord
from .runner import load_configs, plan_run
from .scenario import Scenario, load_scenario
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
    held = HeldoutRun(configs=configs_dir, out=out / "heldout", force=force, shipped_jobs=False)
    console = Console(stderr=True)
    console.print(held.describe(), highlight=False)
    shipped = {} if held.plan is None else held.plan.shipped_scenarios
    sources = shipped_sources(plans, shipped)

    def held_then(outcome: Outcome[HeldoutJob, JobResult]) -> list[HeldoutJob]:
        return held.finished(outcome.item, outcome.result if outcome.ok else None, str(outcome.error))

    with make_executor(executor, workers=workers, scheduler=scheduler) as pool:
        engine = SharedExecutor(pool, side_jobs=held.jobs, side_fn=run_heldout_job, side_then=held_then)

        def resumed(records: Mapping[str, Sequence[TaskRecord]], code: str) -> None:
            # a table whose folder resumes records of other code is not taken from it: its job runs beside the
            # fits (as the folder's tasks do on a cold run), not after the pipeline
            stale = [t for t in shipped
                     if t not in sources or any(r.code != code for r in records[sources[t].name])]
            engine.add_side_jobs(held.missing_shipped(stale))

        result = execute(plans, out=out, engine=engine, force=force, plots=plots, formats=formats,
                         progress=progress, title="motorbench reproduce", on_resumed=resumed)
        if held.plan is not None:
            for table, metrics in shipped_tables(sources, result).items():
                if table not in held.plan.shipped_submitted:
                    held.provide_shipped(table, metrics)
            # none left in practice (a failed task fails the run before): a table no folder could give after all
            for _ in pool.map_unordered(run_heldout_job, held.missing_shipped(), describe=str, then=held_then):
                pass
    folders = [f.folder for f in result.folders]
    folders.append(held.complete())
    return write_report(results=folders, out=report)


def shipped_sources(plans: Sequence[FolderPlan], scenarios: Mapping[str, Scenario]) -> dict[str, FolderPlan]:
    """Which folder of ``plans`` can hold each table of ``scenarios`` (held-out table name -> shipped scenario:
    Tables 3-5 and Table 1): one of the same resolved scenario whose tasks at the scenario's seed are every
    controller (Tables 3-5) or every order of Table 1 (``paper.SWEEP_ORDERS``, the order sweep's Table 1 rows)."""
    out: dict[str, FolderPlan] = {}
    for plan in plans:
        resolved = plan.scenario.to_dict()
        for table, scenario in scenarios.items():
            if table in out or scenario.to_dict() != resolved:
                continue
            tasks = [t for t in plan.tasks if t.seed == scenario.seed]
            if plan.kind == "run" and table in CASE_CONFIGS:
                if sorted(t.label for t in tasks) == sorted(scenario.labels):
                    out[table] = plan
            elif plan.kind == "order_sweep" and table == SWEEP_TABLE:
                if sorted(int(t.info["order"]) for t in tasks if t.info.get("table") == ESTIMATE) \
                        == list(SWEEP_ORDERS):
                    out[table] = plan
    return out


def shipped_tables(sources: Mapping[str, FolderPlan], result: PipelineResult) -> dict[str, pd.DataFrame]:
    """The tables of ``sources`` (:func:`shipped_sources`) that the pipeline's folders hold, in the layout of the
    held-out jobs (``metrics_table``; Table 1: ``heldout.sweep_layout``): only from a folder whose every record is
    ok and was computed by this run's code."""
    folders = {f.name: f for f in result.folders}
    out: dict[str, pd.DataFrame] = {}
    for table, plan in sources.items():
        folder = folders.get(plan.name)
        if folder is None or len(folder.records) != len(plan.tasks):
            continue
        if not all(r.ok and r.code == result.code for r in folder.records):
            continue
        seed = plan.scenario.seed
        if table == SWEEP_TABLE:
            rows = [r.record for t, r in zip(plan.tasks, folder.records, strict=True)
                    if t.info.get("table") == ESTIMATE and r.seed == seed]
            out[table] = sweep_layout(pd.DataFrame(rows))
        else:
            records = [r.record for r in folder.records if r.seed == seed]
            out[table] = metrics_table(pd.DataFrame(records), plan.scenario.labels)
    return out
