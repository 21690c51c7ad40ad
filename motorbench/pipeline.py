"""The experiment pipeline behind ``run``, ``sweep`` and ``sweep-order`` (and ``reproduce``).

A command only defines its folders (:class:`FolderPlan`: a name under ``OUT``, the scenario written as
``config.yaml``, one :class:`PlannedTask` per unit of work with its fingerprint, a writer for its tables and,
optionally, its plot jobs); :func:`execute` does the rest, the same way for every command:

1. Safety (before anything is written): a folder ``OUT/<name>`` that exists is replaced only if it is a
   results folder of the same kind whose every finished task is part of this run with the same fingerprint
   (it is then resumed, so nothing it holds is lost). Otherwise :class:`ResultsConflict` (exit 2) says how to
   proceed: ``--force`` (replace it), another ``--out``, or another scenario ``name``. A folder that is not a
   motorbench results folder (no ``manifest.json``) is never replaced, not even with ``--force``.
2. Resume: a task whose complete record (same fingerprint) is in the staging area or in the existing folder
   is reused (``results.ScenarioStore.completed``) unless ``force``.
3. Run the remaining tasks on the executor (inline, process pool, Dask), longest first; every finished task is
   staged at once (``OUT/.staging/<name>/tasks/``), so Ctrl-C or a crash loses only the running tasks. Tasks of
   different folders with the same ``identity`` (the same closed loop: ``reproduce``'s order-sweep row at the
   configured order and the run folder's controller) run once: a task whose job can take its values from
   another's output (``job.reuse(output)``) is derived from it in this process, and its record names the task
   it was taken from (``TaskRecord.reused_from``, the manifest, the summary); if that task fails, it runs itself.
4. When a folder's last task has finished, its plot jobs (if plots are on; one per figure or group of figures,
   so that every worker draws) are submitted to the same executor, so the figures of one folder are drawn while
   the tasks of the others still run; a plot job renders into a temporary folder of its worker, in every format
   of ``formats`` (``--format``; PNG by default), and returns the files' bytes (workers never write results).
   The series a task just returned go to the plot jobs from memory (up to ``SERIES_IN_MEMORY`` per run; past
   it, and for resumed tasks, the staged CSV). When its last plot job is back, the folder is assembled complete
   in a temporary sibling and swapped into place (``ScenarioStore.publish``). A folder whose every task was
   resumed from it (same fingerprints, same code) keeps its figures instead (:func:`kept_figures`: each one it
   lists present, in the formats asked for; the summary says "figures kept"); otherwise they are drawn again.
5. One summary table (one row per task), then: ``TaskFailed`` if a task failed (everything else written),
   :class:`PlotsIncomplete` (exit 1) if a plot job failed: the results are written and the manifest lists the
   figures that were drawn and ``plots_error``; a failure to write (disk full, permissions) stops the run with
   :class:`WriteFailed` (exit 1, one line naming the file), keeping every task staged before.

Results do not depend on the executor or the number of workers: tasks are independent and seeded, and every
table is assembled in plan order, not completion order.
"""

from __future__ import annotations

import contextlib
import json
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from .atomic import atomic_write_text, current_umask
from .closed_loop import TaskOutput
from .codebase import current_code_fingerprint
from .errors import ConfigError, ParameterError, PlotsIncomplete, ResultsConflict, TaskFailed, WriteFailed
from .executors import Executor, Outcome, TaskError, make_executor
from .figure_files import DEFAULT_FORMATS, drawing_formats
from .options import check_formats
from .results import (
    MANIFEST_FORMAT,
    STAGING,
    ScenarioStore,
    TaskRecord,
    command_line,
    controller_summary,
    jsonable,
    now_iso,
    provenance,
    read_timeseries,
)
from .scenario import Scenario, dump_scenario

__all__ = [
    "FolderPlan",
    "FolderResult",
    "PipelineResult",
    "PlannedTask",
    "PlotJob",
    "PlotOutput",
    "execute",
    "kept_figures",
    "progress_bar",
    "run_job",
]

#: Bytes of time series a run keeps in memory for its plot jobs (past it, a plot job reads the staged CSV).
SERIES_IN_MEMORY = 256 * 2**20

#: The command that writes each kind of folder (for messages).
COMMANDS = {"run": "motorbench run", "sweep": "motorbench sweep", "order_sweep": "motorbench sweep-order"}


# ----------------------------------------------------------------------------------------------------------
# Units of work
# ----------------------------------------------------------------------------------------------------------


def run_job(job: Any) -> Any:
    """The executor entry point of every unit of work: ``job.run()`` (tasks and plot jobs alike)."""
    return job.run()


@dataclass(frozen=True)
class PlotOutput:
    """What a plot job drew: file name -> bytes, and the error that stopped it (None if every figure was drawn);
    or the figures of the existing folder kept as they are (``kept``: file name -> path)."""

    files: dict[str, bytes]
    error: str | None = None
    kept: dict[str, Path] = field(default_factory=dict)


@dataclass(frozen=True)
class PlotJob:
    """The figures of one folder: ``render(out_dir, **kwargs)`` (a top-level function) draws them into a
    temporary folder of the worker, each in every format of ``formats`` (``figure_files.drawing_formats``);
    their bytes come back to the parent, which writes them with the folder."""

    render: Callable[..., Any]
    kwargs: Mapping[str, Any] = field(default_factory=dict)
    name: str = "plots"
    formats: tuple[str, ...] = DEFAULT_FORMATS

    def __str__(self) -> str:
        return self.name

    def run(self) -> PlotOutput:
        with tempfile.TemporaryDirectory(prefix="motorbench-plots-") as tmp:
            error = None
            try:
                with drawing_formats(self.formats):
                    self.render(Path(tmp), **self.kwargs)
            except Exception as exc:  # noqa: BLE001 - the figures drawn so far are kept and the cause reported
                error = f"{type(exc).__name__}: {' '.join(str(exc).split())}"
            files = {p.name: p.read_bytes() for p in sorted(Path(tmp).iterdir())
                     if p.is_file() and p.suffix[1:] in self.formats}
        return PlotOutput(files, error)


@dataclass(frozen=True)
class PlannedTask:
    """One unit of work of a folder. ``job`` is picklable and ``job.run()`` returns a ``TaskOutput``.

    ``key`` names the task in the manifest (``name``, default ``key``, in the summary); ``file`` is its record's
    name in ``tasks/`` (``<file>.json``, and ``<file>.csv`` for its time series while staged; tasks of a folder
    with the same file are the same work, run once); ``info`` adds
    entries to its manifest entry (the grid point, the order, ...); ``cost`` orders the tasks (longest first).
    ``identity`` (empty: none) names the computation behind the task (``results.task_fingerprint`` of the
    closed loop it runs): of the tasks of one run with the same identity, one whose job has no ``reuse`` runs
    and every one whose job has a ``reuse(output) -> TaskOutput`` is derived from its output instead of running.
    """

    key: str
    file: str
    label: str
    type: str
    seed: int
    fingerprint: str
    job: Any
    cost: float = 1.0
    info: Mapping[str, Any] = field(default_factory=dict)
    name: str = ""  # in the summary and the progress messages (default: the key)
    identity: str = ""

    def __str__(self) -> str:
        return self.name or self.key


@dataclass
class FolderPlan:
    """What a command writes into ``OUT/<name>``.

    ``write(folder, records)`` writes the folder's tables (records in plan order, ok or failed; a failed one has
    an empty ``record``) and returns the manifest's ``files`` entries; ``series_name(record)`` names a successful
    task's kept time series ``timeseries/<name>`` (None: the series are not kept); ``plots(records, series)``
    returns the folder's :class:`PlotJob`, a list of them (drawn in parallel; the folder's figures are all their
    files) or None (``series`` maps a successful task's key to its series: the table itself, or the path of its
    staged CSV where the workers can read the parent's files and the table is not in memory).
    """

    name: str
    kind: str
    scenario: Scenario
    tasks: list[PlannedTask]
    write: Callable[[Path, Sequence[TaskRecord]], Mapping[str, Any]]
    plots: Callable[[Sequence[TaskRecord], Mapping[str, Any]], PlotJob | Sequence[PlotJob] | None] | None = None
    series_name: Callable[[TaskRecord], str] | None = None
    manifest: Mapping[str, Any] = field(default_factory=dict)


@dataclass
class FolderResult:
    """One folder a run wrote: its records in plan order and the figures drawn."""

    name: str
    kind: str
    folder: Path
    records: list[TaskRecord]
    plot_files: list[str] = field(default_factory=list)
    plots_error: str | None = None
    names: list[str] = field(default_factory=list)  # each record's name in the summary (default: its key)
    figures_kept: bool = False  # the figures of the folder this run resumed, not drawn again

    def __post_init__(self) -> None:
        if not self.names:
            self.names = [r.key for r in self.records]

    @property
    def failed(self) -> list[TaskRecord]:
        return [r for r in self.records if not r.ok]


@dataclass
class PipelineResult:
    """What :func:`execute` did."""

    folders: list[FolderResult]
    wall_time: float
    executor: str = ""
    workers: int = 1
    code: str = ""  # codebase.code_fingerprint of this run's code

    def other_code(self, folder: FolderResult) -> list[TaskRecord]:
        """The folder's resumed tasks that other code computed (or whose code was not recorded)."""
        return [r for r in folder.records if r.ok and r.resumed and r.code != self.code]

    @property
    def scenarios(self) -> list[FolderResult]:  # the folders of ``motorbench run``, one per scenario
        return self.folders

    @property
    def records(self) -> list[tuple[str, TaskRecord]]:
        return [(f.name, r) for f in self.folders for r in f.records]

    @property
    def failed(self) -> list[tuple[str, TaskRecord]]:
        return [(name, r) for name, r in self.records if not r.ok]

    @property
    def ok(self) -> bool:
        return not self.failed and not any(f.plots_error for f in self.folders)

    @property
    def counts(self) -> dict[str, int]:
        ran = sum(1 for _, r in self.records if r.ok and not r.resumed)
        resumed = sum(1 for _, r in self.records if r.ok and r.resumed)
        return {"tasks": len(self.records), "ran": ran, "resumed": resumed, "failed": len(self.failed)}


# ----------------------------------------------------------------------------------------------------------
# Safety: never replace results silently
# ----------------------------------------------------------------------------------------------------------


def check_replaceable(store: ScenarioStore, plan: FolderPlan, *, force: bool) -> None:
    """Raise ResultsConflict unless ``OUT/<name>`` is absent or holds only results this run carries over."""
    folder = store.final
    if not folder.exists():
        return
    how = "use --force to replace it, --out DIR to write elsewhere, or give the scenario another name"
    manifest_path = folder / "manifest.json"
    if not folder.is_dir() or not manifest_path.is_file():
        raise ResultsConflict(
            "exists and is not a motorbench results folder (no manifest.json); it is never replaced: "
            "use --out DIR to write elsewhere, or give the scenario another name", file=str(folder))
    if force:
        return
    try:
        manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        raise ResultsConflict(f"unreadable manifest.json; {how}", file=str(folder)) from None
    kind = manifest.get("kind") or "run"  # run folders before format 1's kinds had none
    if kind != plan.kind:
        raise ResultsConflict(
            f"holds the results of `{COMMANDS.get(kind, kind)}`, not of `{COMMANDS[plan.kind]}`; {how}",
            file=str(folder))
    if "tasks" not in manifest:
        raise ResultsConflict(f"holds results in an older layout that cannot be resumed; {how}", file=str(folder))
    carried = {(t.file, t.fingerprint) for t in plan.tasks}
    lost = []
    for path in sorted((folder / "tasks").glob("*.json")):
        try:
            record = TaskRecord.from_json(path.read_text(encoding="utf-8"))
        except (OSError, ValueError, TypeError):
            continue
        if record.ok and (path.stem, record.fingerprint) not in carried:
            lost.append(record.key)
    if lost:
        raise ResultsConflict(
            f"holds {len(lost)} finished task(s) of a different config or selection that this run would drop "
            f"(first: {lost[0]}); {how}", file=str(folder))


# ----------------------------------------------------------------------------------------------------------
# The run
# ----------------------------------------------------------------------------------------------------------


def progress_bar(progress: bool = True) -> Progress:
    """The progress bar of a run (on stderr, and only on a terminal: no bar in logs and captured output)."""
    console = Console(stderr=True)
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
        disable=not (progress and console.is_terminal),
        transient=False,
    )


def check_workers(workers: int | None) -> None:
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ParameterError(f"--workers: must be an integer >= 1, got {workers!r}")


def _write_failed(exc: OSError, root: Path) -> WriteFailed:
    where = f" {exc.filename}" if getattr(exc, "filename", None) else ""
    reason = exc.strerror or type(exc).__name__
    return WriteFailed(
        f"cannot write{where}: {reason}; the tasks finished before are kept in {root / STAGING} and the "
        "folders already written are complete: run the same command again to resume")


@dataclass
class _Folder:
    plan: FolderPlan
    store: ScenarioStore
    records: dict[str, TaskRecord] = field(default_factory=dict)
    result: FolderResult | None = None
    series: dict[str, Any] = field(default_factory=dict)  # task file -> its series, kept for the plot jobs
    drawn: dict[int, PlotOutput] = field(default_factory=dict)  # plot job number -> what it drew
    plot_jobs: int = 0

    @property
    def complete(self) -> bool:
        return all(t.file in self.records for t in self.plan.tasks)

    def ordered(self) -> list[TaskRecord]:
        return [self.records[t.file] for t in self.plan.tasks]


def _record(task: PlannedTask, outcome: Outcome[Any, Any], code: str) -> TaskRecord:
    if outcome.ok and isinstance(outcome.result, TaskOutput):
        out = outcome.result
        return TaskRecord(key=task.key, label=task.label, type=out.type, seed=task.seed, status="ok",
                          record=out.record(), stats=dict(out.stats), fingerprint=task.fingerprint, code=code)
    error = outcome.error if outcome.error is not None else TaskError(f"unexpected result {outcome.result!r}")
    return TaskRecord(key=task.key, label=task.label, type=task.type, seed=task.seed, status="failed",
                      error=str(error), error_details=error.details or None, fingerprint=task.fingerprint,
                      code=code)


def execute(
    plans: Sequence[FolderPlan],
    *,
    out: str | Path,
    executor: str = "process",
    workers: int | None = None,
    scheduler: str | None = None,
    force: bool = False,
    plots: bool = True,
    formats: Sequence[str] = DEFAULT_FORMATS,
    progress: bool = True,
    summary: bool = True,
    title: str = "motorbench",
    engine: Executor | None = None,
    on_resumed: Callable[[Mapping[str, Sequence[TaskRecord]], str], None] | None = None,
) -> PipelineResult:
    """Run every planned task and write every folder (module docstring); ``engine`` (an executor already made)
    replaces ``executor``/``workers``/``scheduler``; ``formats``: the figure formats (``--format``).
    ``on_resumed(resumed, code)`` is called once after the resume step, before any work is submitted to the
    engine: each folder's resumed records (folder name -> records in plan order) and this run's code fingerprint
    (``reproduce`` submits the held-out jobs a resumed folder cannot stand in for beside the tasks)."""
    t_start, date = time.perf_counter(), now_iso()
    check_workers(workers)
    figure_formats = check_formats(formats)
    root = Path(out)
    if root.exists() and not root.is_dir():
        raise ConfigError("--out: must be a folder, but a file of that name exists", file=str(root))
    names = [p.name for p in plans]
    duplicate = next((n for n in names if names.count(n) > 1), None)
    if duplicate is not None:
        raise ConfigError(f"two folders of this run are both named {duplicate!r}; each writes OUT/<name>")
    owned = engine is None
    engine = engine if engine is not None else make_executor(executor, workers=workers, scheduler=scheduler)
    folders = [_Folder(plan, ScenarioStore(root, plan.name)) for plan in plans]
    try:
        for f in folders:
            f.store.recover()
            check_replaceable(f.store, f.plan, force=force)
        for f in folders:
            if force:
                f.store.clear_staging()
                continue
            for task in f.plan.tasks:
                found = f.store.completed(task.file, task.fingerprint)
                if found is not None:
                    found.resumed = True
                    f.records[task.file] = found
    except OSError as exc:
        raise _write_failed(exc, root) from None

    shares_files = getattr(engine, "local", True)  # a remote Dask cluster cannot read the staged series
    run_info: dict[str, Any] = {"date": date, "command": command_line()}
    machine = provenance()  # once per run (git, package versions), not once per folder
    code = current_code_fingerprint()
    run_info["code"] = code
    if on_resumed is not None:
        on_resumed({f.plan.name: [f.records[t.file] for t in f.plan.tasks if t.file in f.records]
                    for f in folders}, code)
    # tasks of a folder with the same file are the same work (e.g. a controller that a grid point does not
    # change): run once, one record for all of them
    todo = list({(id(f), t.file): (f, t) for f in folders for t in f.plan.tasks if t.file not in f.records}.values())
    todo.sort(key=lambda ft: -ft[1].cost)  # longest first: no long task starts last while the others idle
    derived = _derived(todo)  # id(source task) -> the tasks taken from its output (not submitted)
    waiting = {id(t) for group in derived.values() for _, t in group}
    todo = [(f, t) for f, t in todo if id(t) not in waiting]
    units: list[Any] = [t for _, t in todo]
    owner: list[_Folder] = [f for f, _ in todo]
    plot_number: dict[int, int] = {}  # unit index of a plot job -> its number among its folder's plot jobs
    total = sum(len({t.file for t in f.plan.tasks}) for f in folders) + (len(folders) if plots else 0)

    def assemble(f: _Folder, drawn: PlotOutput | None) -> None:
        info = {**run_info, "wall_time": time.perf_counter() - t_start, "finished": now_iso()}
        f.result = _assemble(f, info, drawn, machine)

    held = {"bytes": 0}  # series kept in memory for plot jobs (they stay referenced until the run ends)

    def keep(f: _Folder, file: str, series: Any) -> None:
        """Keep a finished task's series for its folder's plot jobs, up to ``SERIES_IN_MEMORY`` per run."""
        if not (plots and f.plan.plots is not None and f.plan.series_name is not None and series is not None):
            return
        size = int(series.memory_usage(index=False).sum()) if hasattr(series, "memory_usage") else 0
        if held["bytes"] + size <= SERIES_IN_MEMORY:
            held["bytes"] += size
            f.series[file] = series

    def after(f: _Folder) -> list[Any]:
        """A folder whose tasks are all done: its plot jobs to submit, or the folder assembled now."""
        jobs: list[PlotJob] = []
        kept = kept_figures(f.store, f.plan, f.ordered(), code, figure_formats) \
            if plots and f.plan.plots is not None else None
        if kept is not None:
            assemble(f, PlotOutput({}, kept=kept))
            bar.advance(bar_id)
            return []
        if plots and any(r.ok for r in f.records.values()) and f.plan.plots is not None:
            ordered = f.ordered()
            series = {r.key: f.series[t.file] if t.file in f.series else _series_ref(f.store, r, shares_files)
                      for t, r in zip(f.plan.tasks, ordered, strict=True) if r.ok and r.timeseries}
            made = f.plan.plots(ordered, series)
            f.series.clear()
            jobs = [] if made is None else [made] if isinstance(made, PlotJob) else list(made)
            jobs = [replace(job, formats=figure_formats) for job in jobs]
        if not jobs:
            assemble(f, None)
            if plots:
                bar.advance(bar_id)
            return []
        f.plot_jobs = len(jobs)
        for number, job in enumerate(jobs):
            units.append(job)
            owner.append(f)
            plot_number[len(units) - 1] = number
        return jobs

    described: dict[int, str] = {}  # id(job) -> its name in progress messages

    def reused(f: _Folder, unit: PlannedTask, outcome: Outcome[Any, Any]) -> list[Any]:
        """The tasks taken from ``unit``'s output, recorded now; run themselves instead if ``unit`` failed."""
        follow: list[Any] = []
        for g, task in derived.pop(id(unit), []):
            taken = None
            if outcome.ok and isinstance(outcome.result, TaskOutput):
                with contextlib.suppress(ValueError):  # a row reuse refuses (then it runs itself); others are bugs
                    taken = task.job.reuse(outcome.result)
            if taken is None:
                units.append(task)
                owner.append(g)
                described[id(task.job)] = f"{g.plan.name}/{task}"
                follow.append(task.job)
                continue
            record = _record(task, Outcome(outcome.index, task.job, taken), code)
            record.reused_from = f"{f.plan.name}/{unit.key}"
            g.records[task.file] = g.store.save(record, None, file=task.file)
            bar.advance(bar_id)
            if g.complete:
                follow += after(g)
        return follow

    def handle(outcome: Outcome[Any, Any]) -> list[Any]:
        f = owner[outcome.index]
        unit = units[outcome.index]
        if isinstance(unit, PlotJob):
            f.drawn[plot_number[outcome.index]] = outcome.result if isinstance(outcome.result, PlotOutput) else \
                PlotOutput({}, str(outcome.error) if outcome.error is not None else "the plot job returned nothing")
            if len(f.drawn) == f.plot_jobs:  # the folder's last plot job
                assemble(f, _merged(f.drawn))
                bar.advance(bar_id)
            return []
        record = _record(unit, outcome, code)
        if record.ok and isinstance(outcome.result, TaskOutput):
            out = outcome.result
            kept = f.plan.series_name is not None  # a folder that keeps no series does not stage them either
            record = f.store.save(record, out.series if kept else None, file=unit.file, csv=out.csv)
            keep(f, unit.file, out.series)
        f.records[unit.file] = record
        bar.advance(bar_id)
        follow = reused(f, unit, outcome)
        return follow + (after(f) if f.complete else [])

    bar = progress_bar(progress)
    try:
        with bar, (engine if owned else contextlib.nullcontext()):
            # after entering the executor: a Dask cluster's number of workers is known once connected
            run_info["executor"] = {"name": engine.name, "workers": getattr(engine, "workers", workers),
                                    **({"scheduler": scheduler} if scheduler is not None else {})}
            bar_id = bar.add_task(title, total=total, completed=total - len(todo) - len(waiting)
                                  - (len(folders) if plots else 0))
            for f in folders:
                if f.complete:  # everything resumed: only its plot job (if any) is left to run
                    after(f)
            # ``then`` runs in this process as each outcome arrives; the plot jobs it returns join the queue
            jobs = [u.job if isinstance(u, PlannedTask) else u for u in units]
            described.update({id(u.job): f"{f.plan.name}/{u}" for f, u in zip(owner, units, strict=True)
                              if isinstance(u, PlannedTask)})
            for _ in engine.map_unordered(run_job, jobs, describe=lambda job: described.get(id(job), str(job)),
                                          then=handle):
                pass
    except OSError as exc:
        raise _write_failed(exc, root) from None
    except KeyboardInterrupt:
        Console(stderr=True).print(
            f"[yellow]interrupted[/yellow]: finished tasks are kept in {escape(str(root / STAGING))}; "
            "run the same command again to resume")
        raise
    with contextlib.suppress(OSError):
        (root / STAGING).rmdir()  # only if nothing else is staged

    result = PipelineResult(
        folders=[f.result for f in folders if f.result is not None],
        wall_time=time.perf_counter() - t_start,
        executor=engine.name,
        workers=int(getattr(engine, "workers", workers or 1) or 1),
        code=code,
    )
    if summary:
        print_summary(result, title=title)
    _raise_failures(result)
    return result


def _derived(todo: Sequence[tuple[_Folder, PlannedTask]]) -> dict[int, list[tuple[_Folder, PlannedTask]]]:
    """Of the tasks with the same ``identity``: id(the first whose job has no ``reuse``, which runs) -> the ones
    whose job has a ``reuse`` (taken from its output). A group without such a source runs every task."""
    groups: dict[str, list[tuple[_Folder, PlannedTask]]] = {}
    for f, t in todo:
        if t.identity:
            groups.setdefault(t.identity, []).append((f, t))
    out: dict[int, list[tuple[_Folder, PlannedTask]]] = {}
    for group in groups.values():
        source = next((t for _, t in group if not hasattr(t.job, "reuse")), None)
        taken = [(f, t) for f, t in group if t is not source and hasattr(t.job, "reuse")]
        if source is not None and taken:
            out[id(source)] = taken
    return out


def kept_figures(store: ScenarioStore, plan: FolderPlan, records: Sequence[TaskRecord], code: str,
                 formats: Sequence[str]) -> dict[str, Path] | None:
    """The figures of the existing folder ``OUT/<name>`` (file name -> path) when this run would draw the same:
    every task of the plan resumed, its manifest listing each of them finished with the same fingerprint by this
    code (``code``), no figure failed, and every figure it lists present, in exactly the formats asked for; None
    (draw them) otherwise. ``--force`` runs every task again, so it always draws."""
    if not records or not all(r.ok and r.resumed and r.code == code for r in records):
        return None
    try:
        manifest = json.loads((store.final / "manifest.json").read_text(encoding="utf-8"))
        listed = {t["key"]: t for t in manifest["tasks"]}
        figures = [str(p) for p in manifest["files"]["plots"]]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if manifest.get("kind") != plan.kind or manifest.get("plots_error") or len(listed) != len(plan.tasks):
        return None
    for task in plan.tasks:
        entry = listed.get(task.key)
        if not entry or entry.get("status") != "ok" or entry.get("fingerprint") != task.fingerprint \
                or entry.get("code") != code:
            return None
    paths = [store.final / p for p in figures]
    stems = {p.stem for p in paths}
    if not paths or {(p.stem, p.suffix[1:]) for p in paths} != {(s, f) for s in stems for f in formats} \
            or not all(p.parent == store.final / "plots" and p.is_file() for p in paths):
        return None
    return {p.name: p for p in paths}


def _merged(drawn: Mapping[int, PlotOutput]) -> PlotOutput:
    """The plot jobs of one folder as one output: every file drawn (by name), the first error (in job order)."""
    files = {name: data for _, out in sorted(drawn.items()) for name, data in out.files.items()}
    errors = [out.error for _, out in sorted(drawn.items()) if out.error]
    error = None
    if errors:
        error = errors[0] + (f" (and {len(errors) - 1} other plot job(s) failed)" if len(errors) > 1 else "")
    return PlotOutput(dict(sorted(files.items())), error)


def _series_ref(store: ScenarioStore, record: TaskRecord, shares_files: bool) -> Any:
    path = store.staging / str(record.timeseries)
    return str(path) if shares_files else read_timeseries(path)


def _raise_failures(result: PipelineResult) -> None:
    if result.failed:
        n = len(result.failed)
        folder, first, name = next((f, r, name) for f in result.folders
                                   for r, name in zip(f.records, f.names, strict=True) if not r.ok)
        manifests = ", ".join(str(f.folder / "manifest.json") for f in result.folders if f.failed)
        raise TaskFailed(
            f"{n} of {len(result.records)} task(s) failed (first: {folder.name}/{name}: {first.error}); "
            f"the other results were written; see {manifests}")
    partial = [f for f in result.folders if f.plots_error]
    if partial:
        f = partial[0]
        raise PlotsIncomplete(
            f"plots incomplete in {f.folder} ({len(f.plot_files)} figure(s) written; {f.plots_error}); the results "
            "themselves were written; the manifest lists the figures; run the same command again to redraw them"
            + (f" (and {len(partial) - 1} other folder(s))" if len(partial) > 1 else ""))


# ----------------------------------------------------------------------------------------------------------
# Assembly
# ----------------------------------------------------------------------------------------------------------


def _assemble(f: _Folder, run: Mapping[str, Any], drawn: PlotOutput | None,
              machine: Mapping[str, Any]) -> FolderResult:
    plan, store = f.plan, f.store
    records = f.ordered()
    outcome: dict[str, Any] = {}

    def write(folder: Path) -> None:
        dump_scenario(plan.scenario, folder / "config.yaml")
        (folder / "config.yaml").chmod(0o666 & ~current_umask())
        (folder / "tasks").mkdir()
        final: list[TaskRecord] = []
        timeseries: dict[str, str] = {}
        for task, rec in zip(plan.tasks, records, strict=True):
            rec = TaskRecord.from_json(rec.to_json())
            if rec.ok:
                if rec.timeseries and plan.series_name is not None:
                    (folder / "timeseries").mkdir(exist_ok=True)
                    name = f"timeseries/{plan.series_name(rec)}"
                    store.link(store.staging / rec.timeseries, folder / name)
                    rec.timeseries = timeseries[rec.key] = name
                else:
                    rec.timeseries = None
                atomic_write_text(folder / "tasks" / f"{task.file}.json", rec.to_json())
            final.append(rec)
        files = dict(plan.write(folder, final))
        plot_files: list[str] = []
        if drawn is not None and (drawn.files or drawn.kept):
            (folder / "plots").mkdir()
            for name, data in drawn.files.items():
                (folder / "plots" / name).write_bytes(data)
                plot_files.append(f"plots/{name}")
            for name, path in drawn.kept.items():
                store.link(path, folder / "plots" / name)
                plot_files.append(f"plots/{name}")
        manifest = {
            "format": MANIFEST_FORMAT,
            "kind": plan.kind,
            "scenario": plan.scenario.name,
            "source": plan.scenario.source,
            **dict(machine),
            **dict(run),
            **dict(plan.manifest),
            "seeds": list(plan.scenario.seed_list),
            "labels": list(plan.scenario.labels),
            "status": "ok" if all(r.ok for r in final) else "failed",
            "tasks": [_manifest_task(t, r) for t, r in zip(plan.tasks, final, strict=True)],
            "resumed_from_other_code": [r.key for r in final if r.resumed and r.code != run["code"]],
            "controllers": controller_summary(final),
            "files": {"config": "config.yaml", **files,
                      **({"timeseries": timeseries} if plan.series_name is not None else {}), "plots": plot_files},
            "plots_error": drawn.error if drawn is not None else None,
        }
        atomic_write_text(folder / "manifest.json", json.dumps(jsonable(manifest), indent=2) + "\n")
        outcome.update(records=final, plot_files=plot_files)

    folder = store.publish(write)
    store.clear_staging()
    return FolderResult(plan.name, plan.kind, folder, outcome["records"], outcome["plot_files"],
                        drawn.error if drawn is not None else None, [str(t) for t in plan.tasks],
                        figures_kept=drawn is not None and bool(drawn.kept))


def _manifest_task(task: PlannedTask, rec: TaskRecord) -> dict[str, Any]:
    entry: dict[str, Any] = {"key": rec.key, **dict(task.info), "label": rec.label, "type": rec.type,
                             "seed": rec.seed, "status": rec.status, "resumed": rec.resumed,
                             "fingerprint": rec.fingerprint, "code": rec.code or None}
    if rec.reused_from is not None:
        entry["reused_from"] = rec.reused_from
    if not rec.ok:
        entry["error"] = rec.error
        entry["error_details"] = rec.error_details
    entry["wall_time"] = rec.stats.get("wall_time")
    entry["stats"] = rec.stats
    return entry


# ----------------------------------------------------------------------------------------------------------
# Summary table
# ----------------------------------------------------------------------------------------------------------

_SUMMARY_METRICS = (("nrmse", "NRMSE"), ("iae", "IAE"), ("itae", "ITAE"), ("u_l2", "||u||2"),
                    ("du_l2", "||du||2"), ("rmse_tau", "RMSE_tau"))


def _num(value: object) -> str:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or value != value:
        return "-"
    return f"{value:.4g}"


def _micro(value: object) -> str:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or value != value:
        return "-"
    return f"{value * 1e6:.3g}"


def print_summary(result: PipelineResult, *, title: str = "motorbench", console: Console | None = None) -> None:
    """The one table of every command: one row per task (metrics, step times, status), then the failures and
    the folders written."""
    if console is None:
        console = Console()
        if not console.is_terminal:
            console = Console(width=max(console.width, 160))
    rows = [(f, r, name) for f in result.folders for r, name in zip(f.records, f.names, strict=True)]
    shown = [(k, h) for k, h in _SUMMARY_METRICS if any(isinstance(r.record.get(k), (int, float))
                                                        and r.record.get(k) == r.record.get(k) for _, r, _ in rows)]
    table = Table(title=f"{title} ({result.counts['tasks']} tasks, {result.wall_time:.1f} s)", title_justify="left")
    for name in ("folder", "task", "seed", *(h for _, h in shown), "step med (µs)", "step p99 (µs)", "status"):
        if name in ("folder", "task"):  # names are kept whole (wrapped if they must), never cut
            longest = max((len(f.name if name == "folder" else n) for f, _, n in rows), default=0)
            table.add_column(name, justify="left", overflow="fold", min_width=min(longest, 48))
        else:
            table.add_column(name, justify="left" if name == "status" else "right", no_wrap=name == "status")
    stale = {id(r) for f in result.folders for r in result.other_code(f)}
    for f, rec, name in rows:
        resumed = " (resumed, other code)" if id(rec) in stale else " (resumed)" if rec.resumed else ""
        if rec.reused_from is not None:
            resumed += f" (taken from {rec.reused_from})"
        status = f"[green]ok[/green]{resumed}" if rec.ok else "[red]FAILED[/red]"
        table.add_row(escape(f.name), escape(name), str(rec.seed), *(_num(rec.record.get(k)) for k, _ in shown),
                      *(_micro(rec.stats.get(k, rec.record.get(k))) for k in ("step_time_median", "step_time_p99")),
                      status)
    console.print(table)
    for f, rec, name in rows:
        if not rec.ok:
            console.print(f"[red]failed[/red] {escape(f.name)}/{escape(name)}: {escape(str(rec.error))}",
                          highlight=False)
    for f in result.folders:
        if others := result.other_code(f):
            codes = ", ".join(sorted({r.code or "not recorded" for r in others}))
            console.print(f"[yellow]note[/yellow] {escape(str(f.folder))}: {len(others)} task(s) resumed from "
                          f"results that other code computed (code {codes}; this run's code {result.code}); "
                          "--force computes them again", highlight=False)
        if f.plots_error:
            console.print(f"[yellow]plots incomplete[/yellow] {escape(str(f.folder))}: {len(f.plot_files)} "
                          f"figure(s) written; {escape(f.plots_error)}", highlight=False)
        else:
            kept = " (figures kept: the same results and code; --force draws them again)" if f.figures_kept else ""
            console.print(f"wrote {escape(str(f.folder))}{kept}", highlight=False)

