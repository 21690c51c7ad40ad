"""``motorbench run``: configs -> validated scenarios -> one task per (controller, seed) -> ``OUT/<scenario>/``.

``load_configs`` (``validation.load_configs``) loads and validates every config (schema, ``--set`` values,
scenario names, ``--only`` labels, ``validation.Validator``) and raises before anything is written; ``plan_run``
defines a scenario's folder (the layout of results.py) for the shared pipeline (pipeline.py: safety, resume,
executors, staging, plots in the pool, atomic assembly, summary). Tasks run in config order (controllers as
listed, then seeds as listed) and the rows of metrics.csv are in that order whatever the executor.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.markup import escape

from .closed_loop import Task, estimated_cost
from .executors import Executor, warm_up
from .factory import limit_lines
from .options import SeedSpec
from .pipeline import FolderPlan, PipelineResult, PlannedTask, PlotJob, check_workers, execute
from .results import ResultsTable, TaskRecord, read_timeseries, task_fingerprint, timeseries_name, write_run_tables
from .sanity import scenario_warnings
from .scenario import Scenario
from .validation import load_configs

__all__ = ["load_configs", "plan_run", "run_configs", "run_plots"]


#: The plot jobs of a run folder, each a group of ``plots.SCENARIO_FIGURES`` (the costliest first; radar, bars
#: and seeds need only the metrics): the pipeline draws them in parallel.
RUN_FIGURE_JOBS: tuple[tuple[str, ...], ...] = (("responses",), ("disturbance",), ("inputs",), ("tracking",),
                                                ("limits",), ("radar", "bars", "seeds"))
#: The time-series columns each figure reads (the inset windows of responses, tracking and inputs look at the
#: tracking error and at the load's steps); a plot job is sent only those of its figures.
FIGURE_COLUMNS: dict[str, tuple[str, ...]] = {
    "responses": ("t", "y", "y_ref", "y_meas", "u", "tau_load"),
    "tracking": ("t", "y", "y_ref", "tau_load"),
    "inputs": ("t", "y", "y_ref", "u", "tau_load"),
    "disturbance": ("t", "y", "tau_load", "tau_hat"),
    "limits": ("t", "y", "y_ref", "current", "u"),
}


def figure_series(series: Mapping[str, Any], figures: Sequence[str]) -> dict[str, Any]:
    """``series`` (label -> table, or the path of its staged CSV) as the figures named need it: no table for
    figures that draw only metrics, and of each table only the columns of ``FIGURE_COLUMNS`` (less to send to the
    worker that draws them)."""
    wanted = list(dict.fromkeys(c for name in figures for c in FIGURE_COLUMNS.get(name, ())))
    if not wanted:
        return {}
    return {label: s if isinstance(s, str) else s[[c for c in s.columns if c in wanted]]
            for label, s in series.items()}


def run_plots(out_dir: Path, *, series: Mapping[str, Any], metrics: list[dict[str, Any]], title: str,
              limits: dict[str, float | None] | None = None, figures: Sequence[str] | None = None) -> list[Path]:
    """The figures of a run folder (``plots.write_scenario_plots``; ``figures``: only those); ``series`` maps a
    label to its time series (the first successful seed), as a table or the path of its staged CSV; ``limits`` as
    ``factory.limit_lines``."""
    from .plots import write_scenario_plots  # matplotlib only where figures are drawn

    frames = {label: read_timeseries(s) if isinstance(s, str) else s for label, s in series.items()}
    return write_scenario_plots(frames, ResultsTable.from_records(metrics).frame, out_dir, title=title,
                                limits=limits, figures=figures)


def plan_run(scenario: Scenario) -> FolderPlan:
    """The folder ``OUT/<scenario>/`` of ``motorbench run``: one task per (controller, seed)."""
    data, several = scenario.to_dict(), len(scenario.seed_list) > 1
    tasks = []
    for label in scenario.labels:
        type_name = scenario.controller(label).type
        for seed in scenario.seed_list:
            task = Task(scenario=data, source=scenario.source, label=label, seed=seed, csv=True)
            fingerprint = task_fingerprint(data, label, seed)  # also its identity: the closed loop it runs
            tasks.append(PlannedTask(key=task.key, file=task.key, label=label, type=type_name, seed=seed,
                                     fingerprint=fingerprint, job=task, cost=estimated_cost(scenario, type_name),
                                     identity=fingerprint))

    def plots(records: Sequence[TaskRecord], series: Mapping[str, Any]) -> list[PlotJob]:
        first: dict[str, Any] = {}
        for rec in records:  # the first seed that succeeded, per label
            if rec.ok and rec.key in series:
                first.setdefault(rec.label, series[rec.key])
        metrics, limits = [r.record for r in records if r.ok], limit_lines(scenario)
        return [PlotJob(run_plots, {"series": figure_series(first, figures),
                                    "metrics": metrics, "title": scenario.name, "limits": limits,
                                    "figures": figures},
                        name=f"{scenario.name}: plots ({', '.join(figures)})")
                for figures in RUN_FIGURE_JOBS if figures != ("limits",) or limits is not None]

    return FolderPlan(
        name=scenario.name, kind="run", scenario=scenario, tasks=tasks,
        write=lambda folder, records: write_run_tables(folder, records, several_seeds=several),
        plots=plots, series_name=lambda rec: timeseries_name(rec.label, rec.seed, several_seeds=several),
        manifest={"warnings": scenario_warnings(scenario)})


def run_configs(*, configs: Sequence[str | os.PathLike[str]], out: str | os.PathLike[str], workers: int | None = None,
                seeds: SeedSpec | Sequence[int] | None = None, only: Sequence[str] | None = None,
                overrides: Mapping[str, Any] | None = None, force: bool = False, executor: str = "process",
                progress: bool = True, scheduler: str | None = None, plots: bool = True, summary: bool = True,
                engine: Executor | None = None, formats: Sequence[str] = ("png",)) -> PipelineResult:
    """Run every (scenario, controller, seed) of ``configs`` and write ``out/<scenario>/`` (results.py layout).

    Raises ``ConfigError``/``ParameterError``/``ControllerNotFound``/``ResultsConflict`` before writing anything
    if an input is invalid, ``TaskFailed`` after writing everything else if some task failed, ``PlotsIncomplete``
    and ``WriteFailed`` as pipeline.py says."""
    check_workers(workers)
    if engine is None:
        warm_up(executor)  # the workers' imports overlap the validation below
    scenarios = load_configs(configs, seeds=seeds, only=only, overrides=overrides)
    plans = [plan_run(s) for s in scenarios]
    console = Console(stderr=True)
    for plan in plans:  # the design warnings, once per scenario (also in its manifest)
        for line in plan.manifest["warnings"]:
            console.print(f"[yellow]warning[/yellow]: {escape(plan.name)}: {escape(line)}", highlight=False)
    return execute(plans, out=Path(out), executor=executor, workers=workers,
                   scheduler=scheduler, force=force, plots=plots, formats=formats, progress=progress, summary=summary,
                   title="motorbench run", engine=engine)
