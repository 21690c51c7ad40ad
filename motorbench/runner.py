"""``motorbench run``: configs -> validated scenarios -> one task per (controller, seed) -> ``OUT/<scenario>/``.

``load_configs`` loads and validates every config (schema, ``--set`` values, scenario names, ``--only`` labels,
``validation.Validator``) and raises before anything is written; ``plan_run`` defines a scenario's folder (the
layout of results.py) for the shared pipeline (pipeline.py: safety, resume, executors, staging, plots in the
pool, atomic assembly, summary). Tasks run in config order (controllers as listed, then seeds as listed) and the
rows of metrics.csv are in that order whatever the executor.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.markup import escape

from .closed_loop import Task, estimated_cost
from .errors import ConfigError
from .executors import Executor
from .factory import limit_lines
from .options import SeedSpec, apply_overrides, seed_spec
from .pipeline import FolderPlan, PipelineResult, PlannedTask, PlotJob, check_workers, execute
from .results import ResultsTable, TaskRecord, read_timeseries, task_fingerprint, timeseries_name, write_run_tables
from .sanity import scenario_warnings
from .scenario import Scenario, load_scenario
from .validation import Validator

__all__ = ["load_configs", "plan_run", "run_configs", "run_plots"]


def load_configs(configs: Sequence[str | os.PathLike[str]], *, seeds: SeedSpec | Sequence[int] | None = None,
                 only: Sequence[str] | None = None, overrides: Mapping[str, Any] | None = None) -> list[Scenario]:
    """Load, validate and prepare every config (``--set`` values and seeds applied, ``only`` selected); raise on
    the first error. A scenario with none of the ``only`` labels is left out; a label no scenario has is an error."""
    if not configs:
        raise ConfigError("no config files given")
    spec, validate = seed_spec(seeds), Validator()
    loaded: list[Scenario] = []
    names: dict[str, str] = {}
    for path in configs:
        scenario = apply_overrides(load_scenario(os.fspath(path)), overrides)
        if scenario.name.startswith("."):
            raise ConfigError("must not start with '.' (reserved for internal folders of the results directory)",
                              file=scenario.source, key="name")
        if scenario.name in names:
            raise ConfigError(f"duplicate scenario name {scenario.name!r} (also in {names[scenario.name]}); each "
                              "scenario writes the folder OUT/<name>", file=scenario.source, key="name")
        names[scenario.name] = scenario.source
        loaded.append(scenario)
    known = {label for s in loaded for label in s.labels}
    missing = [label for label in dict.fromkeys(only or ()) if label not in known]
    if missing:
        raise ConfigError(f"--only: unknown controller label {missing[0]!r}; labels: {', '.join(sorted(known))}")
    out: list[Scenario] = []
    for scenario in loaded:
        labels = [label for label in scenario.labels if not only or label in only]
        if labels:
            validate(scenario, labels)
            scenario = spec.apply(scenario)
            out.append(scenario.select(labels) if len(labels) != len(scenario.labels) else scenario)
    return out


def run_plots(out_dir: Path, *, series: Mapping[str, Any], metrics: list[dict[str, Any]], title: str,
              limits: dict[str, float | None] | None = None) -> list[Path]:
    """The figures of a run folder (``plots.write_scenario_plots``); ``series`` maps a label to its time series
    (the first successful seed), as a table or the path of its staged CSV; ``limits`` as ``factory.limit_lines``."""
    from .plots import write_scenario_plots  # matplotlib only where figures are drawn

    frames = {label: read_timeseries(s) if isinstance(s, str) else s for label, s in series.items()}
    return write_scenario_plots(frames, ResultsTable.from_records(metrics).frame, out_dir, title=title,
                                limits=limits)


def plan_run(scenario: Scenario) -> FolderPlan:
    """The folder ``OUT/<scenario>/`` of ``motorbench run``: one task per (controller, seed)."""
    data, several = scenario.to_dict(), len(scenario.seed_list) > 1
    tasks = []
    for label in scenario.labels:
        type_name = scenario.controller(label).type
        for seed in scenario.seed_list:
            task = Task(scenario=data, source=scenario.source, label=label, seed=seed)
            tasks.append(PlannedTask(key=task.key, file=task.key, label=label, type=type_name, seed=seed,
                                     fingerprint=task_fingerprint(data, label, seed), job=task,
                                     cost=estimated_cost(scenario, type_name)))

    def plots(records: Sequence[TaskRecord], series: Mapping[str, Any]) -> PlotJob:
        first: dict[str, Any] = {}
        for rec in records:  # the first seed that succeeded, per label
            if rec.ok and rec.key in series:
                first.setdefault(rec.label, series[rec.key])
        return PlotJob(run_plots, {"series": first, "metrics": [r.record for r in records if r.ok],
                                   "title": scenario.name, "limits": limit_lines(scenario)},
                       name=f"{scenario.name}: plots")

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
    scenarios = load_configs(configs, seeds=seeds, only=only, overrides=overrides)
    plans = [plan_run(s) for s in scenarios]
    console = Console(stderr=True)
    for plan in plans:  # the design warnings, once per scenario (also in its manifest)
        for line in plan.manifest["warnings"]:
            console.print(f"[yellow]warning[/yellow]: {escape(plan.name)}: {escape(line)}", highlight=False)
    return execute(plans, out=Path(out), executor=executor, workers=workers,
                   scheduler=scheduler, force=force, plots=plots, formats=formats, progress=progress, summary=summary,
                   title="motorbench run", engine=engine)
