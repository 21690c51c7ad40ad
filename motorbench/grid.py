"""General sweeps: one scenario over the cartesian product of config values (``motorbench sweep``).

``run_grid(scenario=, grid={dotted.key: [values]}, out=, workers=, progress=)`` is what ``motorbench sweep CONFIG
--set KEY=V1,V2 [--set ...]`` calls. Its steps:

1. Expand the grid (:func:`expand_grid`): every combination of the values, in the order the keys and values
   are given (the last key varies fastest). Each grid point is ``scenario.with_overrides({key: value, ...})``,
   so any key of the config can be swept (``sampling_time``, ``plant.mismatch.J_e``,
   ``controllers.MPC_p.params.horizon``, ``load_torque.ar1.sigma``, ``seed``, ...); each point is validated
   like ``motorbench run`` validates a config (schema, then every controller built once). Any error raises
   before anything runs or is written, naming the ``--set`` key.
2. Every (grid point, controller, seed) is one ``closed_loop.Task``, run by the same executors as ``motorbench run``
   (``--executor process|inline|dask``); the seeds are the scenario's (``seeds:`` or ``seed``), or ``seeds``,
   the same for every grid point and controller (common random numbers: differences between points are not
   noise realisations). Results do not depend on the executor or the number of workers.
   A controller that a grid point does not change (same fingerprint at several points) runs once.
3. ``pipeline.execute`` stages, draws the plots in the pool and writes ``OUT/<scenario>-sweep/`` complete in a
   temporary folder, then swaps it into place. A second sweep whose grid drops finished tasks of the first
   (a changed grid) is refused (exit 2) unless ``--force``; a grown grid keeps and resumes them.

Resume: every finished task is staged at once (``OUT/.staging/<scenario>-sweep/tasks/<fingerprint>.json``) and
kept in the folder's ``tasks/``. A task is identified by ``results.task_fingerprint`` of its grid point's resolved
scenario, controller and seed, so running a sweep again (interrupted, or with values added to the grid) runs only
the tasks not found in staging or in the existing folder; ``force=True`` (``--force``) reruns everything.

Folder layout::

    OUT/<scenario>-sweep/
        config.yaml     the base scenario (with the seeds run); the grid is in the manifest
        sweep.csv       one row per successful (grid point, controller, seed), in task order: ``point`` (the
                        grid point's index), one column per swept key (named by the dotted key, ``set.KEY``
                        for a key that is also a metrics column such as ``seed``; lists and mappings as
                        JSON), then the columns of metrics.csv (label, type, seed, metrics).
                        Deterministic: the same config, grid and seeds give a byte-identical file
        summary.csv     per (grid point, controller, metric): point, the swept keys, label, metric, n, mean,
                        std, ci_low, ci_high (``statistics.seed_statistics``: t-interval of the mean over seeds)
        timing.csv      per row of sweep.csv: point, swept keys, label, seed and the task's run statistics
                        (wall_time, step_time_median, step_time_p99, real_time_factor, QP counters)
        manifest.json   provenance (``results.provenance``), command, executor, grid, points, labels, seeds,
                        status, one entry per task (status, error, statistics, fingerprint, resumed), files
        tasks/<fingerprint>.json   one finished task (``results.TaskRecord``: label, type, seed, metrics record,
                        run statistics): what a later run of the sweep resumes from
        plots/<key>.png each metric against that key, for keys with at least two values
                        (``plots.plot_metric_grid``; for ``plant.mismatch.*`` keys
                        ``plots.plot_sensitivity`` with the nominal model marked), one line per controller,
                        averaged over seeds and the other swept keys (min-max shaded)

Failed tasks have no row in sweep.csv; they are listed in the manifest, and ``run_grid`` raises ``TaskFailed``
after writing everything else. ``motorbench sweep-order`` (``order_sweep.py``) stays the paper's special case.
"""

from __future__ import annotations

import itertools
import json
import os
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from .atomic import atomic_write_text
from .closed_loop import Task, estimated_cost
from .errors import ConfigError, ControllerNotFound, ParameterError
from .options import SeedSpec, seed_spec
from .pipeline import FolderPlan, PlannedTask, PlotJob, check_workers, execute
from .results import ResultsTable, TaskRecord, jsonable, task_fingerprint
from .scenario import Scenario
from .statistics import seed_statistics
from .validation import Validator

__all__ = [
    "GridPoint", "SweepResult", "expand_grid", "grid_plots", "plan_grid", "run_grid", "swept_columns",
    "sweep_folder_name",
]

SWEEP_KIND = "sweep"


def sweep_folder_name(scenario: Scenario) -> str:
    return f"{scenario.name}-sweep"


@dataclass(frozen=True)
class GridPoint:
    """One combination of the swept values and the scenario it gives."""

    index: int
    values: dict[str, Any]
    scenario: Scenario


@dataclass
class SweepResult:
    """What ``run_grid`` wrote: the folder, the tidy table and the failed tasks."""

    folder: Path
    table: pd.DataFrame
    failed: list[TaskRecord]
    wall_time: float


def _text(value: Any) -> str:
    return json.dumps(jsonable(value), separators=(",", ":")) if isinstance(value, (list, dict)) else repr(value)


def _check_grid(grid: Mapping[str, Sequence[Any]]) -> dict[str, list[Any]]:
    if not isinstance(grid, Mapping) or not grid:
        raise ParameterError("--set: give at least one KEY=V1,V2,... to sweep")
    checked: dict[str, list[Any]] = {}
    for key, values in grid.items():
        if not isinstance(key, str) or not key.strip():
            raise ParameterError(f"--set: a key must be a dotted config key, got {key!r}")
        if isinstance(values, (str, bytes, Mapping)) or not isinstance(values, Sequence):
            raise ParameterError(f"--set {key}: must be a list of values, got {values!r}")
        if len(values) == 0:
            raise ParameterError(f"--set {key}: needs at least one value, got an empty list")
        seen: list[str] = []
        for value in values:
            text = json.dumps(jsonable(value), sort_keys=True)
            if text in seen:
                raise ParameterError(f"--set {key}: value {_text(value)} is given twice")
            seen.append(text)
        checked[key] = list(values)
    return checked


def _validate_point(validate: Validator, point: Scenario, values: Mapping[str, Any]) -> None:
    try:
        validate(point)
    except (ControllerNotFound, ParameterError) as exc:
        where = ", ".join(f"{k}={_text(v)}" for k, v in values.items())
        raise ParameterError(f"--set {where}: {exc}") from None


def expand_grid(scenario: Scenario, grid: Mapping[str, Sequence[Any]], *, validate: bool = True) -> list[GridPoint]:
    """The grid points (cartesian product, last key fastest), each a validated scenario.

    Each key is checked with each of its values alone first, so that an error names the key (``--set KEY=V:``
    and the scenario's one-line message); then every combination (cross-key rules such as duration being a
    whole number of samples, and, with ``validate``, the controller params).
    """
    checked = _check_grid(grid)
    for key, options in checked.items():
        for value in options:
            try:
                scenario.with_overrides({key: value})
            except ConfigError as exc:
                raise ConfigError(f"--set {key}={_text(value)}: {exc}") from None
    keys = list(checked)
    points: list[GridPoint] = []
    validator = Validator()  # a controller that a point does not change is built once for all points
    for index, combo in enumerate(itertools.product(*(checked[k] for k in keys))):
        values = dict(zip(keys, combo, strict=True))
        try:
            point = scenario.with_overrides(values)
        except ConfigError as exc:
            where = ", ".join(f"{k}={_text(v)}" for k, v in values.items())
            raise ConfigError(f"--set {where}: {exc}") from None
        if validate:
            _validate_point(validator, point, values)
        points.append(GridPoint(index, values, point))
    return points


def _cell(value: Any) -> Any:
    """A swept value as a CSV cell: scalars as they are, lists and mappings as compact JSON."""
    if isinstance(value, (list, tuple, dict)):
        return json.dumps(jsonable(value), separators=(",", ":"))
    return value


def swept_columns(keys: Sequence[str]) -> dict[str, str]:
    """Column of each swept key in sweep.csv: the dotted key itself, or ``set.KEY`` where the key is also a
    column of the metrics table (``seed``)."""
    reserved = {"point", "metric", "n", "mean", "std", "ci_low", "ci_high", *ResultsTable.SCHEMA}
    return {k: f"set.{k}" if k in reserved else k for k in keys}


def _plot_name(key: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", key).strip("_") or "key"


def _summary(table: pd.DataFrame, keys: Sequence[str]) -> pd.DataFrame:
    frames = []
    for point, group in table.groupby("point", sort=True):
        stats = seed_statistics(group.drop(columns=["point", *keys]))
        for i, key in enumerate(keys):
            stats.insert(1 + i, key, group[key].iloc[0])
        stats.insert(0, "point", point)
        frames.append(stats)
    columns = ["point", *keys, "label", "metric", "n", "mean", "std", "ci_low", "ci_high"]
    return pd.concat(frames, ignore_index=True)[columns] if frames else pd.DataFrame(columns=columns)


def grid_plots(out_dir: Path, *, table: pd.DataFrame, columns: Mapping[str, str], title: str) -> list[Path]:
    """The figures of a sweep folder into ``out_dir``: each metric against each key with at least two values."""
    from .plots import DEFAULT_METRICS, plot_metric_grid, plot_sensitivity  # matplotlib only where figures are drawn

    metrics = [m for m in DEFAULT_METRICS if m in table.columns and table[m].notna().any()]
    if table.empty or not metrics:
        return []
    paths = []
    note = (" (mean over seeds and the other swept keys; min-max shaded)" if len(columns) > 1
            else " (mean over seeds; min-max shaded)")
    for key, column in columns.items():
        if table[column].nunique(dropna=False) < 2:  # a key set to one value: nothing to plot against
            continue
        path = out_dir / f"{_plot_name(key)}.png"
        if key.startswith("plant.mismatch.") and pd.api.types.is_numeric_dtype(table[column]):
            paths.append(plot_sensitivity(table, path, x=column, metrics_cols=metrics,
                                          xlabel=f"{key} (relative error)",
                                          title=f"{title}: robustness to {key}{note}"))
        else:
            paths.append(plot_metric_grid(table, path, x=column, metrics_cols=metrics, xlabel=key,
                                          title=f"{title}: {key}{note}"))
    return paths


def _sweep_table(tasks: Sequence[tuple[GridPoint, PlannedTask]], records: Sequence[TaskRecord],
                 columns: Mapping[str, str]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """sweep.csv and timing.csv from the records in task order (failed tasks have no row)."""
    fronts, rows, timing = [], [], []
    for (point, task), rec in zip(tasks, records, strict=True):
        if not rec.ok:
            continue
        front = {"point": point.index, **{columns[k]: _cell(v) for k, v in point.values.items()}}
        fronts.append(front)
        rows.append(rec.record)
        timing.append({**front, "label": task.label, "seed": task.seed,
                       **{k: v for k, v in rec.stats.items() if isinstance(v, (int, float))}})
    table = pd.concat([pd.DataFrame(fronts, columns=["point", *columns.values()]),
                       ResultsTable.from_records(rows).frame], axis=1)
    return table, pd.DataFrame(timing)


def plan_grid(scenario: Scenario, grid: Mapping[str, Sequence[Any]]
              ) -> tuple[FolderPlan, Callable[[Sequence[TaskRecord]], pd.DataFrame]]:
    """The folder ``OUT/<scenario>-sweep/``: one task per (grid point, controller, seed), named by fingerprint;
    and the function that makes sweep.csv's table from the records."""
    points = expand_grid(scenario, grid)
    columns = swept_columns(list(grid))
    tasks: list[tuple[GridPoint, PlannedTask]] = []
    for point in points:
        data = point.scenario.to_dict()
        for label in point.scenario.labels:
            type_name = point.scenario.controller(label).type
            for seed in point.scenario.seed_list:
                task = Task(scenario=data, source=point.scenario.source, label=label, seed=seed)
                fingerprint = task_fingerprint(data, label, seed)
                tasks.append((point, PlannedTask(key=task.key, file=fingerprint, label=label, type=type_name,
                                                 seed=seed, fingerprint=fingerprint, job=task,
                                                 cost=estimated_cost(point.scenario, type_name),
                                                 info={"point": point.index},
                                                 name=f"point {point.index} {task.key}")))

    def write(folder: Path, records: Sequence[TaskRecord]) -> dict[str, str]:
        table, timing = _sweep_table(tasks, records, columns)
        atomic_write_text(folder / "sweep.csv", table.to_csv(index=False, lineterminator="\n"))
        atomic_write_text(folder / "summary.csv",
                          _summary(table, list(columns.values())).to_csv(index=False, lineterminator="\n"))
        atomic_write_text(folder / "timing.csv", timing.to_csv(index=False, lineterminator="\n"))
        return {"sweep": "sweep.csv", "summary": "summary.csv", "timing": "timing.csv"}

    def plots(records: Sequence[TaskRecord], series: Mapping[str, Any]) -> PlotJob:
        table, _ = _sweep_table(tasks, records, columns)
        return PlotJob(grid_plots, {"table": table, "columns": dict(columns), "title": scenario.name},
                       name=f"{sweep_folder_name(scenario)}: plots")

    manifest = {"grid": {k: list(v) for k, v in grid.items()},
                "points": [{"point": p.index, "values": p.values, "seeds": list(p.scenario.seed_list)}
                           for p in points]}
    plan = FolderPlan(name=sweep_folder_name(scenario), kind=SWEEP_KIND, scenario=scenario,
                      tasks=[t for _, t in tasks], write=write, plots=plots, manifest=manifest)
    return plan, lambda records: _sweep_table(tasks, records, columns)[0]


def run_grid(*, scenario: Scenario, grid: Mapping[str, Sequence[Any]], out: str | os.PathLike[str],
             workers: int | None = None, progress: bool = True, seeds: SeedSpec | Sequence[int] | None = None,
             executor: str = "process", scheduler: str | None = None, plots: bool = True, summary: bool = True,
             force: bool = False, formats: Sequence[str] = ("png",)) -> SweepResult:
    """Run every (grid point, controller, seed) and write ``out/<scenario>-sweep/`` (module docstring); tasks
    finished by an earlier run of the same sweep are reused unless ``force``.

    Raises ``ConfigError``/``ParameterError``/``ResultsConflict`` before running anything if the grid, an option
    or the existing folder does not allow the run, and ``TaskFailed`` after writing everything else if some task
    failed."""
    check_workers(workers)
    plan, table_of = plan_grid(seed_spec(seeds).apply(scenario), grid)
    result = execute([plan], out=Path(out), executor=executor, workers=workers, scheduler=scheduler, force=force,
                     plots=plots, formats=formats, progress=progress, summary=summary,
                     title=f"motorbench sweep {scenario.name}")
    folder = result.folders[0]
    return SweepResult(folder=folder.folder, table=table_of(folder.records), failed=folder.failed,
                       wall_time=result.wall_time)
