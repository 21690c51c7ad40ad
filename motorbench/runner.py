"""The runner: configs -> validated scenarios -> tasks (scenario x controller x seed) -> executor -> results.

``run_configs`` is what ``motorbench run`` calls. Its steps:

1. Load and validate every config (schema, scenario names, ``--only`` labels, and each selected controller
   built once, which checks its params). Any error raises before anything is written.
2. Expand each scenario into tasks in config order: controllers as listed, then seeds as listed.
3. Resume: a task whose complete result already exists (``results.ScenarioStore.completed``) is skipped
   unless ``force``.
4. Run the remaining tasks on the executor; each finished task is written to the staging area at once. A
   scenario's folder is assembled (atomically) as soon as its last task has finished.
5. Print a summary table; if any task failed, raise ``TaskFailed`` (after everything else was written).

Results do not depend on the executor or the number of workers: tasks are independent and seeded, and rows are
assembled in task order, not completion order.

Seeds (``--seeds``, :func:`parse_seeds`): ``N`` (one integer) means N seeds counted from the scenario's
``seed``: seed, seed+1, ..., seed+N-1; ``A-B`` means A..B inclusive; ``1,2,3`` (or ``0-3,8``) lists seeds.
To run the single seed 5, write ``5-5``. Without ``--seeds`` a scenario runs its ``seed_list`` (``seeds`` of
the config, else ``seed``).
"""

from __future__ import annotations

import os
import re
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from .closed_loop import Task, TaskOutput, run_task
from .controllers import build_controller
from .defaults import scenario_warnings
from .errors import ConfigError, ControllerNotFound, ParameterError, TaskFailed
from .executors import TaskError, make_executor
from .factory import build_context
from .results import ScenarioStore, TaskRecord, command_line, now_iso, task_fingerprint
from .scenario import Scenario, load_scenario

__all__ = [
    "RunSummary",
    "ScenarioRun",
    "SeedSpec",
    "load_configs",
    "parse_int_list",
    "parse_seeds",
    "progress_bar",
    "run_configs",
    "validate_scenario",
]


# ----------------------------------------------------------------------------------------------------------
# Option values
# ----------------------------------------------------------------------------------------------------------

_ITEM_RE = re.compile(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?")


def parse_int_list(text: str, *, option: str, what: str = "integers") -> list[int]:
    """``"0-5"`` (inclusive), ``"1,3,4"``, ``"0-2,7"`` or ``"3"`` -> unique non-negative ints, as given."""
    allowed = f"{what} >= 0 as A-B (A <= B), a comma-separated list such as 1,2,3, or both (0-3,8)"
    if not isinstance(text, str) or not text.strip():
        raise ParameterError(f"{option}: must be {allowed}, got {text!r}")
    values: list[int] = []
    for part in text.split(","):
        m = _ITEM_RE.fullmatch(part)
        if m is None:
            raise ParameterError(f"{option}: must be {allowed}, got {text!r}")
        low = int(m.group(1))
        high = int(m.group(2)) if m.group(2) is not None else low
        if high < low:
            raise ParameterError(
                f"{option}: range {part.strip()!r} is empty (A-B needs A <= B); must be {allowed}"
            )
        for v in range(low, high + 1):
            if v in values:
                raise ParameterError(f"{option}: {v} is given twice in {text!r}; values must be unique")
            values.append(v)
    return values


@dataclass(frozen=True)
class SeedSpec:
    """A parsed ``--seeds``: explicit ``values``, or ``count`` seeds from each scenario's ``seed``."""

    values: tuple[int, ...] | None = None
    count: int | None = None

    def resolve(self, scenario: Scenario) -> tuple[int, ...]:
        if self.values is not None:
            return self.values
        if self.count is not None:
            return tuple(range(scenario.seed, scenario.seed + self.count))
        return tuple(scenario.seed_list)


def parse_seeds(text: str) -> SeedSpec:
    """``"16"`` -> 16 seeds from the scenario's seed; ``"0-15"``, ``"1,2,3"``, ``"0-3,8"`` -> these seeds."""
    allowed = (
        "a count N >= 1 (seeds seed..seed+N-1 of each scenario), a range A-B, or a list such as 1,2,3 "
        "(single seed S: S-S)"
    )
    stripped = text.strip() if isinstance(text, str) else ""
    if stripped.isdigit():
        count = int(stripped)
        if count < 1:
            raise ParameterError(f"--seeds: must be {allowed}, got {text!r}")
        return SeedSpec(count=count)
    try:
        return SeedSpec(values=tuple(parse_int_list(text, option="--seeds", what="seeds")))
    except ParameterError as exc:
        if "twice" in str(exc) or "empty" in str(exc):
            raise
        raise ParameterError(f"--seeds: must be {allowed}, got {text!r}") from None


def seed_spec(seeds: SeedSpec | Sequence[int] | None) -> SeedSpec:
    if seeds is None or isinstance(seeds, SeedSpec):
        return seeds or SeedSpec()
    values = tuple(int(s) for s in seeds)
    if not values or any(s < 0 for s in values) or len(set(values)) != len(values):
        raise ParameterError(
            f"--seeds: must be a non-empty list of unique integers >= 0, got {list(seeds)!r}"
        )
    return SeedSpec(values=values)


# ----------------------------------------------------------------------------------------------------------
# Loading and validation
# ----------------------------------------------------------------------------------------------------------


def validate_scenario(scenario: Scenario, labels: Sequence[str] | None = None) -> None:
    """Build each controller (or only ``labels``) once with the scenario's context: checks type and params.

    Errors name the file and ``controllers[i]`` (the index in the file).
    """
    context = build_context(scenario)
    for index, spec in enumerate(scenario.controllers):
        if labels is not None and spec.label not in labels:
            continue
        try:
            build_controller(spec.type, context, label=spec.label, params=spec.params_dict())
        except ControllerNotFound as exc:
            raise ControllerNotFound(
                exc.detail, file=scenario.source, key=f"controllers[{index}].type"
            ) from None
        except ParameterError as exc:
            raise ParameterError(f"{scenario.source}: controllers[{index}].params: {exc}") from None


def load_configs(
    configs: Sequence[str | os.PathLike[str]],
    *,
    seeds: SeedSpec | Sequence[int] | None = None,
    only: Sequence[str] | None = None,
) -> list[Scenario]:
    """Load, validate and prepare every config (seeds applied, ``only`` selected); raise on the first error.

    A scenario that has none of the ``only`` labels is left out; a label that no scenario has is an error.
    """
    if not configs:
        raise ConfigError("no config files given")
    spec = seed_spec(seeds)
    loaded: list[Scenario] = []
    names: dict[str, str] = {}
    for path in configs:
        scenario = load_scenario(os.fspath(path))
        if scenario.name.startswith("."):
            raise ConfigError(
                "must not start with '.' (reserved for internal folders of the results directory)",
                file=scenario.source,
                key="name",
            )
        if scenario.name in names:
            raise ConfigError(
                f"duplicate scenario name {scenario.name!r} (also in {names[scenario.name]}); each "
                "scenario writes the folder OUT/<name>",
                file=scenario.source,
                key="name",
            )
        names[scenario.name] = scenario.source
        loaded.append(scenario)
    if only:
        wanted = list(dict.fromkeys(only))
        known = {label for s in loaded for label in s.labels}
        missing = [label for label in wanted if label not in known]
        if missing:
            listed = ", ".join(sorted(known))
            raise ConfigError(f"--only: unknown controller label {missing[0]!r}; labels: {listed}")
    out: list[Scenario] = []
    for scenario in loaded:
        labels = [label for label in scenario.labels if not only or label in only]
        if not labels:
            continue
        validate_scenario(scenario, labels)
        chosen = spec.resolve(scenario)
        if chosen != tuple(scenario.seed_list) or scenario.seeds is not None:
            scenario = scenario.with_overrides({"seeds": list(chosen)})
        if len(labels) != len(scenario.labels):
            scenario = scenario.select(labels)
        out.append(scenario)
    return out


# ----------------------------------------------------------------------------------------------------------
# The run
# ----------------------------------------------------------------------------------------------------------


#: Relative cost of a step per controller type, for ordering tasks only (flat MPC: Kalman update and QP).
_STEP_COST = {"flat_mpc": 10.0}


def estimated_cost(scenario: Scenario, type_name: str) -> float:
    """A rough relative cost of one task (steps x a per-type weight), used to run the longest tasks first."""
    return scenario.n_steps * _STEP_COST.get(type_name, 1.0)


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


@dataclass
class ScenarioRun:
    """One scenario of a run: its folder and one record per task, in task order."""

    name: str
    folder: Path
    records: list[TaskRecord]

    @property
    def failed(self) -> list[TaskRecord]:
        return [r for r in self.records if not r.ok]


@dataclass
class RunSummary:
    """What ``run_configs`` did."""

    scenarios: list[ScenarioRun]
    wall_time: float
    executor: str = ""
    workers: int = 1

    @property
    def records(self) -> list[tuple[str, TaskRecord]]:
        return [(s.name, r) for s in self.scenarios for r in s.records]

    @property
    def failed(self) -> list[tuple[str, TaskRecord]]:
        return [(name, r) for name, r in self.records if not r.ok]

    @property
    def ok(self) -> bool:
        return not self.failed

    @property
    def counts(self) -> dict[str, int]:
        ran = sum(1 for _, r in self.records if r.ok and not r.resumed)
        resumed = sum(1 for _, r in self.records if r.ok and r.resumed)
        return {"tasks": len(self.records), "ran": ran, "resumed": resumed, "failed": len(self.failed)}


@dataclass
class _Plan:
    scenario: Scenario
    store: ScenarioStore
    tasks: list[Task]
    fingerprints: dict[str, str]
    records: dict[str, TaskRecord] = field(default_factory=dict)

    @property
    def complete(self) -> bool:
        return len(self.records) == len(self.tasks)

    def ordered(self) -> list[TaskRecord]:
        return [self.records[t.key] for t in self.tasks]


def task_record(
    task: Task,
    fingerprint: str,
    *,
    output: TaskOutput | None = None,
    error: TaskError | None = None,
    type_name: str = "",
) -> TaskRecord:
    if output is not None:
        return TaskRecord(
            key=task.key,
            label=task.label,
            type=output.type,
            seed=task.seed,
            status="ok",
            record=output.record(),
            stats=dict(output.stats),
            fingerprint=fingerprint,
        )
    assert error is not None
    return TaskRecord(
        key=task.key,
        label=task.label,
        type=type_name,
        seed=task.seed,
        status="failed",
        error=str(error),
        error_details=error.details or None,
        fingerprint=fingerprint,
    )


def run_configs(
    *,
    configs: Sequence[str | os.PathLike[str]],
    out: str | os.PathLike[str],
    workers: int | None = None,
    seeds: SeedSpec | Sequence[int] | None = None,
    only: Sequence[str] | None = None,
    force: bool = False,
    executor: str = "process",
    progress: bool = True,
    scheduler: str | None = None,
    plots: bool = True,
    summary: bool = True,
) -> RunSummary:
    """Run every (scenario, controller, seed) of ``configs`` and write ``out/<scenario>/`` (see results.py).

    Raises ``ConfigError``/``ParameterError``/``ControllerNotFound`` before writing anything if an input is
    invalid, and ``TaskFailed`` after writing everything else if some task failed.
    """
    t_start = time.perf_counter()
    date = now_iso()
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ParameterError(f"--workers: must be an integer >= 1, got {workers!r}")
    scenarios = load_configs(configs, seeds=seeds, only=only)
    engine = make_executor(executor, workers=workers, scheduler=scheduler)
    root = Path(out)
    if root.exists() and not root.is_dir():
        raise ConfigError("--out: must be a folder, but a file of that name exists", file=str(root))

    plans: list[_Plan] = []
    for scenario in scenarios:
        data = scenario.to_dict()
        tasks = [
            Task(scenario=data, source=scenario.source, label=label, seed=seed)
            for label in scenario.labels
            for seed in scenario.seed_list
        ]
        plans.append(
            _Plan(
                scenario,
                ScenarioStore(root, scenario.name),
                tasks,
                {t.key: task_fingerprint(data, t.label, t.seed) for t in tasks},
            )
        )

    types = {(p.scenario.name, c.label): c.type for p in plans for c in p.scenario.controllers}
    for plan in plans:
        plan.store.recover()
        if force:
            plan.store.clear_staging()
            continue
        for task in plan.tasks:
            found = plan.store.completed(task.key, plan.fingerprints[task.key])
            if found is not None:
                found.resumed = True
                plan.records[task.key] = found

    warnings = {p.scenario.name: scenario_warnings(p.scenario) for p in plans}
    for name, lines in warnings.items():
        for line in lines:
            Console(stderr=True).print(f"[yellow]warning[/yellow]: {escape(name)}: {escape(line)}", highlight=False)
    run_info = {
        "date": date,
        "command": command_line(),
        "executor": {"name": executor, "workers": getattr(engine, "workers", workers)},
    }
    folders: dict[str, Path] = {}

    def assemble(plan: _Plan) -> None:
        info = {**run_info, "wall_time": time.perf_counter() - t_start, "finished": now_iso(),
                "warnings": warnings[plan.scenario.name]}
        folders[plan.scenario.name] = plan.store.assemble(
            scenario=plan.scenario, records=plan.ordered(), run=info, plots=plots
        )

    todo = [(i, task) for i, plan in enumerate(plans) for task in plan.tasks if task.key not in plan.records]
    # Longest first, so that no long task starts last while the other workers idle (the results do not depend
    # on the order: tasks are independent and every scenario's rows are assembled in its own order).
    todo.sort(key=lambda it: -estimated_cost(plans[it[0]].scenario, types[(plans[it[0]].scenario.name, it[1].label)]))
    bar = progress_bar(progress)
    total = sum(len(p.tasks) for p in plans)
    try:
        with bar, engine:
            progress_id = bar.add_task("resuming", total=total, completed=total - len(todo))
            for plan in plans:
                if plan.complete:
                    assemble(plan)
            pending = set(range(len(todo)))

            def describe_current() -> str:
                if not pending:
                    return "writing results"
                i, task = todo[min(pending)]
                return f"{plans[i].scenario.name} ({task.key})"

            bar.update(progress_id, description=describe_current())
            for outcome in engine.map_unordered(
                run_task, [task for _, task in todo], describe=lambda t: t.key
            ):
                plan_index, task = todo[outcome.index]
                plan = plans[plan_index]
                fingerprint = plan.fingerprints[task.key]
                if outcome.ok:
                    assert isinstance(outcome.result, TaskOutput)
                    rec = plan.store.save(
                        task_record(task, fingerprint, output=outcome.result), outcome.result.series
                    )
                else:
                    rec = task_record(
                        task,
                        fingerprint,
                        error=outcome.error,
                        type_name=types[(plan.scenario.name, task.label)],
                    )
                plan.records[task.key] = rec
                pending.discard(outcome.index)
                bar.update(progress_id, advance=1, description=describe_current())
                if plan.complete:
                    assemble(plan)
    except KeyboardInterrupt:
        Console(stderr=True).print(
            f"[yellow]interrupted[/yellow]: finished tasks are kept in {escape(str(root / '.staging'))}; "
            "run the same command again to resume"
        )
        raise

    result = RunSummary(
        scenarios=[ScenarioRun(p.scenario.name, folders[p.scenario.name], p.ordered()) for p in plans],
        wall_time=time.perf_counter() - t_start,
        executor=executor,
        workers=int(getattr(engine, "workers", workers or 1) or 1),
    )
    if summary:
        print_summary(result)
    if result.failed:
        n = len(result.failed)
        first_name, first = result.failed[0]
        manifests = ", ".join(str(s.folder / "manifest.json") for s in result.scenarios if s.failed)
        raise TaskFailed(
            f"{n} of {len(result.records)} task(s) failed (first: {first_name}/{first.key}: {first.error}); "
            f"the other results were written; see {manifests}"
        )
    return result


# ----------------------------------------------------------------------------------------------------------
# Summary table
# ----------------------------------------------------------------------------------------------------------


def _num(value: object) -> str:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or value != value:
        return "-"
    return f"{value:.4g}"


def _micro(value: object) -> str:
    if not isinstance(value, (int, float)) or value != value:
        return "-"
    return f"{value * 1e6:.3g}"


def print_summary(summary: RunSummary, console: Console | None = None) -> None:
    """The rich table of a run: one row per task, then the failures' messages."""
    if console is None:
        console = Console()
        if not console.is_terminal:
            console = Console(width=max(console.width, 140))
    table = Table(
        title=f"motorbench run ({summary.counts['tasks']} tasks, {summary.wall_time:.1f} s)",
        title_justify="left",
    )
    for name, justify in (
        ("scenario", "left"),
        ("label", "left"),
        ("seed", "right"),
        ("NRMSE", "right"),
        ("IAE", "right"),
        ("ITAE", "right"),
        ("||u||2", "right"),
        ("||du||2", "right"),
        ("step med (µs)", "right"),
        ("step p99 (µs)", "right"),
        ("status", "left"),
    ):
        table.add_column(name, justify=justify)  # type: ignore[arg-type]
    for name, rec in summary.records:
        m, s = rec.record, rec.stats
        if rec.ok:
            status = "[green]ok[/green]" + (" (resumed)" if rec.resumed else "")
        else:
            status = "[red]FAILED[/red]"
        table.add_row(
            name,
            rec.label,
            str(rec.seed),
            _num(m.get("nrmse")),
            _num(m.get("iae")),
            _num(m.get("itae")),
            _num(m.get("u_l2")),
            _num(m.get("du_l2")),
            _micro(s.get("step_time_median")),
            _micro(s.get("step_time_p99")),
            status,
        )
    console.print(table)
    for name, rec in summary.failed:
        console.print(
            f"[red]failed[/red] {escape(name)}/{escape(rec.key)}: {escape(str(rec.error))}", highlight=False
        )
    for run in summary.scenarios:
        console.print(f"wrote {escape(str(run.folder))}", highlight=False)
