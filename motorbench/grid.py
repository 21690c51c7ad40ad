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
3. Write ``OUT/<scenario>-sweep/`` complete in a temporary folder and swap it into place
   (``results.ScenarioStore.publish``).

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

import contextlib
import itertools
import json
import math
import os
import re
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from .closed_loop import Task, TaskOutput, run_task
from .errors import ConfigError, ControllerNotFound, ParameterError, TaskFailed
from .executors import make_executor
from .results import (
    MANIFEST_FORMAT,
    STAGING,
    ResultsTable,
    ScenarioStore,
    TaskRecord,
    atomic_write_text,
    command_line,
    jsonable,
    now_iso,
    provenance,
    task_fingerprint,
)
from .runner import SeedSpec, estimated_cost, progress_bar, seed_spec, task_record, validate_scenario
from .scenario import Scenario, dump_scenario
from .statistics import seed_statistics

__all__ = ["GridPoint", "SweepResult", "expand_grid", "run_grid", "swept_columns", "sweep_folder_name"]

SWEEP_KIND = "sweep"


def sweep_folder_name(scenario: Scenario) -> str:
    return f"{scenario.name}-sweep"


def _finished_task(folder: Path, fingerprint: str) -> TaskRecord | None:
    """The successful task with this fingerprint from ``folder/tasks/``, or None if it is not there (or unreadable)."""
    try:
        record = TaskRecord.from_json((folder / "tasks" / f"{fingerprint}.json").read_text(encoding="utf-8"))
    except (OSError, ValueError, TypeError):
        return None
    return record if record.ok and record.fingerprint == fingerprint else None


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
    failed: list[dict[str, Any]]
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


def _validate_point(point: Scenario, values: Mapping[str, Any]) -> None:
    try:
        validate_scenario(point)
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
    built: dict[str, Scenario] = {}
    for index, combo in enumerate(itertools.product(*(checked[k] for k in keys))):
        values = dict(zip(keys, combo, strict=True))
        try:
            point = scenario.with_overrides(values)
        except ConfigError as exc:
            where = ", ".join(f"{k}={_text(v)}" for k, v in values.items())
            raise ConfigError(f"--set {where}: {exc}") from None
        if validate:
            fingerprint = json.dumps(jsonable(point.to_dict()), sort_keys=True)
            if fingerprint not in built:  # controllers built once per distinct point
                _validate_point(point, values)
                built[fingerprint] = point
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


def _write_plots(table: pd.DataFrame, columns: Mapping[str, str], folder: Path, title: str) -> list[Path]:
    from .plots import DEFAULT_METRICS, plot_metric_grid, plot_sensitivity

    metrics = [m for m in DEFAULT_METRICS if m in table.columns and table[m].notna().any()]
    if table.empty or not metrics:
        return []
    (folder / "plots").mkdir(exist_ok=True)
    paths = []
    note = (" (mean over seeds and the other swept keys; min-max shaded)" if len(columns) > 1
            else " (mean over seeds; min-max shaded)")
    for key, column in columns.items():
        if table[column].nunique(dropna=False) < 2:  # a key set to one value: nothing to plot against
            continue
        path = folder / "plots" / f"{_plot_name(key)}.png"
        if key.startswith("plant.mismatch.") and pd.api.types.is_numeric_dtype(table[column]):
            paths.append(plot_sensitivity(table, path, x=column, metrics_cols=metrics,
                                          xlabel=f"{key} (relative error)",
                                          title=f"{title}: robustness to {key}{note}"))
        else:
            paths.append(plot_metric_grid(table, path, x=column, metrics_cols=metrics, xlabel=key,
                                          title=f"{title}: {key}{note}"))
    return paths


def print_sweep_summary(table: pd.DataFrame, keys: Sequence[str], *, title: str,
                        console: Console | None = None) -> None:
    """Mean NRMSE, IAE, ITAE and ||u||2 per grid point and controller."""
    if console is None:
        console = Console()
        if not console.is_terminal:
            console = Console(width=max(console.width, 140))
    out = Table(title=title, title_justify="left")
    for key in keys:
        out.add_column(key)
    for name in ("label", "seeds", "NRMSE", "IAE", "ITAE", "||u||2"):
        out.add_column(name, justify="left" if name == "label" else "right")
    if not table.empty:
        grouped = table.groupby(["point", "label"], sort=False)
        for (_, label), group in grouped:
            cells = [escape(str(group[k].iloc[0])) for k in keys]
            means = [group[m].mean() for m in ("nrmse", "iae", "itae", "u_l2")]
            out.add_row(*cells, escape(str(label)), str(len(group)),
                        *("-" if not math.isfinite(v) else f"{v:.4g}" for v in means))
    console.print(out)


def run_grid(
    *,
    scenario: Scenario,
    grid: Mapping[str, Sequence[Any]],
    out: str | os.PathLike[str],
    workers: int | None = None,
    progress: bool = True,
    seeds: SeedSpec | Sequence[int] | None = None,
    executor: str = "process",
    scheduler: str | None = None,
    plots: bool = True,
    summary: bool = True,
    force: bool = False,
) -> SweepResult:
    """Run every (grid point, controller, seed) and write ``out/<scenario>-sweep/`` (module docstring); tasks
    finished by an earlier run of the same sweep are reused unless ``force``.

    Raises ``ConfigError``/``ParameterError`` before running anything if the grid or an option is invalid, and
    ``TaskFailed`` after writing everything else if some task failed.
    """
    t_start, date = time.perf_counter(), now_iso()
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ParameterError(f"--workers: must be an integer >= 1, got {workers!r}")
    chosen = seed_spec(seeds).resolve(scenario)
    if chosen != tuple(scenario.seed_list) or scenario.seeds is not None:
        scenario = scenario.with_overrides({"seeds": list(chosen)})
    points = expand_grid(scenario, grid)
    keys = list(grid)
    root = Path(out)
    if root.exists() and not root.is_dir():
        raise ConfigError("--out: must be a folder, but a file of that name exists", file=str(root))
    engine = make_executor(executor, workers=workers, scheduler=scheduler)

    tasks: list[tuple[GridPoint, Task]] = []
    for point in points:
        data = point.scenario.to_dict()
        for label in point.scenario.labels:
            for seed in point.scenario.seed_list:
                tasks.append((point, Task(scenario=data, source=point.scenario.source, label=label, seed=seed)))
    store = ScenarioStore(root, sweep_folder_name(scenario))
    store.recover()
    if force:
        store.clear_staging()
    fingerprints = [task_fingerprint(task.scenario, task.label, task.seed) for _, task in tasks]
    done: dict[int, TaskRecord] = {}
    for index, fingerprint in enumerate(fingerprints):
        found = None if force else (_finished_task(store.staging, fingerprint)
                                    or _finished_task(store.final, fingerprint))
        if found is not None:
            done[index] = found
    resumed = set(done)
    todo = [index for index in range(len(tasks)) if index not in resumed]

    def cost(index: int) -> float:
        point, task = tasks[index]
        return estimated_cost(point.scenario, point.scenario.controller(task.label).type)

    todo.sort(key=lambda i: -cost(i))  # longest first (runner.run_configs says why)
    errors: dict[int, Any] = {}
    bar = progress_bar(progress)
    with bar, engine:
        bar_id = bar.add_task(f"{scenario.name}: sweep", total=len(tasks), completed=len(resumed))
        names = {id(task): f"point {point.index} {task.key}" for point, task in tasks}
        for outcome in engine.map_unordered(run_task, [tasks[i][1] for i in todo],
                                            describe=lambda t: names.get(id(t), t.key)):
            index = todo[outcome.index]
            if outcome.ok and isinstance(outcome.result, TaskOutput):
                done[index] = task_record(tasks[index][1], fingerprints[index], output=outcome.result)
                store.staging_tasks.mkdir(parents=True, exist_ok=True)
                atomic_write_text(store.staging_tasks / f"{fingerprints[index]}.json", done[index].to_json())
            else:
                errors[index] = outcome.error
            bar.advance(bar_id)

    columns = swept_columns(keys)
    fronts, records, timing, entries = [], [], [], []
    for index, (point, task) in enumerate(tasks):
        front = {"point": point.index, **{columns[k]: _cell(v) for k, v in point.values.items()}}
        entry: dict[str, Any] = {"point": point.index, "key": task.key, "label": task.label, "seed": task.seed,
                                 "fingerprint": fingerprints[index], "resumed": index in resumed}
        if index in done:
            rec = done[index]
            fronts.append(front)
            records.append(rec.record)
            timing.append({**front, "label": task.label, "seed": task.seed,
                           **{k: v for k, v in rec.stats.items() if isinstance(v, (int, float))}})
            entry.update(type=rec.type, status="ok", wall_time=rec.stats.get("wall_time"), stats=rec.stats)
        else:
            error = errors[index]
            entry.update(type=point.scenario.controller(task.label).type, status="failed", error=str(error),
                         error_details=getattr(error, "details", "") or None)
        entries.append(entry)
    table = pd.concat([pd.DataFrame(fronts, columns=["point", *columns.values()]),
                       ResultsTable.from_records(records).frame], axis=1)
    failed = [e for e in entries if e["status"] == "failed"]
    wall = time.perf_counter() - t_start
    manifest: dict[str, Any] = {
        "format": MANIFEST_FORMAT,
        "kind": SWEEP_KIND,
        "scenario": scenario.name,
        "source": scenario.source,
        **provenance(),
        "date": date,
        "command": command_line(),
        "executor": {"name": executor, "workers": getattr(engine, "workers", workers),
                     **({"scheduler": scheduler} if scheduler is not None else {})},
        "grid": {k: list(v) for k, v in grid.items()},
        "points": [{"point": p.index, "values": p.values, "seeds": list(p.scenario.seed_list)} for p in points],
        "seeds": list(scenario.seed_list),
        "labels": list(scenario.labels),
        "status": "failed" if failed else "ok",
        "tasks": entries,
    }
    title = scenario.name

    def write(folder: Path) -> None:
        dump_scenario(scenario, folder / "config.yaml")
        (folder / "tasks").mkdir()
        for index, rec in done.items():
            atomic_write_text(folder / "tasks" / f"{fingerprints[index]}.json", rec.to_json())
        atomic_write_text(folder / "sweep.csv", table.to_csv(index=False, lineterminator="\n"))
        atomic_write_text(folder / "summary.csv",
                          _summary(table, list(columns.values())).to_csv(index=False, lineterminator="\n"))
        atomic_write_text(folder / "timing.csv",
                          pd.DataFrame(timing).to_csv(index=False, lineterminator="\n"))
        plot_files: list[str] = []
        plots_error = None
        if plots:
            try:
                written = _write_plots(table, columns, folder, title)
                plot_files = [p.relative_to(folder).as_posix() for p in written]
            except Exception as exc:  # noqa: BLE001 - the table is worth more than the figures
                plots_error = f"{type(exc).__name__}: {' '.join(str(exc).split())}"
        manifest.update({
            "finished": now_iso(),
            "wall_time": time.perf_counter() - t_start,
            "files": {"config": "config.yaml", "sweep": "sweep.csv", "summary": "summary.csv",
                      "timing": "timing.csv", "plots": plot_files},
            "plots_error": plots_error,
        })
        atomic_write_text(folder / "manifest.json", json.dumps(jsonable(manifest), indent=2) + "\n")

    folder = store.publish(write)
    store.clear_staging()
    with contextlib.suppress(OSError):
        (root / STAGING).rmdir()  # only if nothing else is staged
    result = SweepResult(folder=folder, table=table, failed=failed, wall_time=wall)
    if summary:
        console = Console()
        reused = f", {len(resumed)} resumed" if resumed else ""
        heading = f"motorbench sweep {scenario.name} ({len(points)} points, {len(tasks)} tasks{reused}, {wall:.1f} s)"
        print_sweep_summary(table, list(columns.values()), title=heading)
        for e in failed:
            console.print(f"[red]failed[/red] point {e['point']} {escape(e['key'])}: {escape(e['error'])}",
                          highlight=False)
        console.print(f"wrote {escape(str(folder))}", highlight=False)
    if failed:
        first = failed[0]
        raise TaskFailed(
            f"{len(failed)} of {len(tasks)} task(s) failed (first: point {first['point']} {first['key']}: "
            f"{first['error']}); the other results were written; see {folder / 'manifest.json'}"
        )
    return result
