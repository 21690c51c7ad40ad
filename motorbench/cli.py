"""The command line: thin Typer commands that parse options and hand the work to keyword-only core functions.

This is the only place that turns a ``MotorbenchError`` into a message and an exit code: one line on stderr,
``error: <message>``, no traceback; exit code 2 for bad input (``ConfigError``, ``ParameterError``,
``ControllerNotFound``, ``ResultsConflict``: a folder holding other results, malformed options) and 1 for
``TaskFailed``, ``WriteFailed`` (disk full, permissions), ``PlotsIncomplete`` and other failures. Options whose
form motorbench checks itself (``--seeds``, ``--orders``, ``--workers``, ``--set``, ``--format``) are parsed by
options.py and rejected with one line that names the option and what is allowed.

Every command that writes results takes the same options with the same meaning (``--out``, ``--workers``,
``--executor``, ``--scheduler``, ``--seeds``, ``--set``, ``--force``, ``--plots/--no-plots``,
``--progress/--no-progress``, ``--format`` where figures are drawn; ``--only`` where there is a choice of
controllers) and goes through the one
pipeline (pipeline.py). Commands delegate to: ``runner.run_configs`` (run), ``validation.load_configs`` (validate),
``order_sweep.run_order_sweep`` (sweep-order), ``grid.run_grid`` (sweep; ``grid`` maps a dotted config key to
the list of its values), ``report.write_report(results=, out=)`` (report) and ``reproduce.reproduce``.
"""

from __future__ import annotations

import contextlib
import importlib
import sys
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Annotated, Any, NoReturn

import typer  # registers no exit handler: quick_exit's, below, is the first and so runs last
from typer.core import TyperGroup

# blas_threads: before numpy is imported; quick_exit: before any other module registers an exit handler
from . import __version__, blas_threads, pool_start, quick_exit  # noqa: F401
from .errors import ConfigError, MotorbenchError, ParameterError

BAD_INPUT = 2
FAILED = 1

# Click's exception base: typer >= 0.29 vendors click and exposes it as typer.TyperException.
_UsageErrorBase: type[Exception] = (
    getattr(typer, "TyperException", None) or importlib.import_module("click").ClickException
)


class _OneLineUsageErrors(TyperGroup):
    """Click's usage errors (unknown option, missing argument, bad value) as one line on stderr with their
    exit code (2), like motorbench's own errors, instead of the usage block and a framed message."""

    def main(self, args: Sequence[str] | None = None, prog_name: str | None = None, complete_var: str | None = None,
             standalone_mode: bool = True, windows_expand_args: bool = True, **extra: Any) -> Any:
        if not standalone_mode:
            return super().main(args=args, prog_name=prog_name, complete_var=complete_var, standalone_mode=False,
                                windows_expand_args=windows_expand_args, **extra)
        if args is not None:
            self._main(args, prog_name, complete_var, windows_expand_args, **extra)
        pool_start.warm_up_for(sys.argv[1:])  # this process's own command line (already started by entry.main)
        try:
            self._main(args, prog_name, complete_var, windows_expand_args, **extra)
        except SystemExit as exc:
            if isinstance(exc.code, int) or exc.code is None:
                quick_exit.arm(exc.code or 0)
            raise

    def _main(self, args: Sequence[str] | None, prog_name: str | None, complete_var: str | None,
              windows_expand_args: bool, **extra: Any) -> NoReturn:
        try:
            code = super().main(args=args, prog_name=prog_name, complete_var=complete_var, standalone_mode=False,
                                windows_expand_args=windows_expand_args, **extra)
        except typer.Abort:
            typer.echo("Aborted!", err=True)
            sys.exit(1)
        except _UsageErrorBase as exc:
            if type(exc).__name__ == "NoArgsIsHelpError":  # plain ``motorbench``: the help
                exc.show()  # type: ignore[attr-defined]
                sys.exit(0)
            ctx = getattr(exc, "ctx", None)
            where = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
            message = exc.format_message() if hasattr(exc, "format_message") else str(exc)
            typer.echo(f"error: {' '.join(message.split())}{where}", err=True)
            sys.exit(getattr(exc, "exit_code", BAD_INPUT))
        sys.exit(code if isinstance(code, int) else 0)


app = typer.Typer(
    cls=_OneLineUsageErrors,
    name="motorbench",
    help="Speed control of a DC motor-gearhead drive: run YAML-defined controller comparisons and sweeps.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


DEFAULT_SWEEP_CONFIG = Path("configs") / "sweep-order.yaml"
RESULTS = Path("results")


def _fail(message: str, code: int) -> NoReturn:
    typer.echo(f"error: {' '.join(str(message).split())}", err=True)
    raise typer.Exit(code)


@contextlib.contextmanager
def _errors() -> Iterator[None]:
    """MotorbenchError -> one line on stderr and exit code 2 (bad input) or 1 (everything else)."""
    try:
        yield
    except (ConfigError, ParameterError) as exc:  # ControllerNotFound is a ConfigError
        _fail(str(exc), BAD_INPUT)
    except MotorbenchError as exc:
        _fail(str(exc), FAILED)
    except OSError as exc:  # a write outside the pipeline (the report): one line, like a full disk in a run
        where = f" {exc.filename}" if exc.filename else ""
        _fail(f"cannot write{where}: {exc.strerror or exc}", FAILED)


def _workers(value: str | None) -> int | None:
    if value is None:
        return None
    text = value.strip()
    if not text.isdigit() or int(text) < 1:
        raise ParameterError(f"--workers: must be an integer >= 1, got {value!r}")
    return int(text)


def _lazy(module: str, attr: str, command: str) -> Callable[..., Any]:
    """``module.attr``, or a clear error if that part of motorbench is not available yet."""
    try:
        mod = importlib.import_module(module)
    except ImportError as exc:
        if isinstance(exc, ModuleNotFoundError) and exc.name == module:
            _fail(f"motorbench {command} is not available: the module {module} does not exist yet", FAILED)
        _fail(f"motorbench {command} is not available: importing {module} failed: {exc}", FAILED)
    fn = getattr(mod, attr, None)
    if fn is None:
        _fail(f"motorbench {command} is not available: {module} has no {attr}()", FAILED)
    return fn


def _version(value: bool) -> None:
    if value:
        typer.echo(f"motorbench {__version__}")
        raise typer.Exit(0)


@app.callback()
def main(
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_version, is_eager=True, help="Print motorbench's version and exit."
        ),
    ] = False,
) -> None:
    """Speed control of a DC motor-gearhead drive: run YAML-defined controller comparisons and sweeps."""


OutOpt = Annotated[Path, typer.Option("--out", help="Results root: one folder per scenario (and per sweep).")]
WorkersOpt = Annotated[
    str | None, typer.Option("--workers", metavar="N", help="Worker processes (default: the number of cores).")
]
ExecutorOpt = Annotated[str, typer.Option("--executor", metavar="process|inline|dask", help="Where tasks run.")]
SchedulerOpt = Annotated[
    str | None, typer.Option("--scheduler", metavar="ADDRESS", help="Dask scheduler address (with --executor dask).")
]
SeedsOpt = Annotated[
    str | None,
    typer.Option("--seeds", metavar="SPEC", help="N (N seeds from each scenario's seed), A-B (inclusive) or a list "
                 "1,2,3 (default: the config's)."),
]
OnlyOpt = Annotated[
    list[str] | None, typer.Option("--only", metavar="LABEL", help="Run only this controller label (repeatable).")
]
SetOpt = Annotated[
    list[str] | None,
    typer.Option("--set", metavar="KEY=VALUE", help="Set a dotted config key, value as in YAML (repeatable)."),
]
ForceOpt = Annotated[bool, typer.Option("--force", help="Rerun finished tasks and replace a folder holding other "
                                        "results.")]
PlotsOpt = Annotated[bool, typer.Option("--plots/--no-plots", help="Draw the figures into plots/.")]
FormatOpt = Annotated[
    list[str] | None,
    typer.Option("--format", metavar="png|pdf|svg", help="Figure formats, comma-separated or repeated, e.g. "
                 "--format png,pdf (default: png)."),
]
ProgressOpt = Annotated[bool, typer.Option("--progress/--no-progress", help="Show a progress bar (on a terminal).")]


def _check_executor(executor: str, scheduler: str | None, *, figures: bool = False,
                    modules: Sequence[str] = ()) -> None:
    """--executor and --scheduler, as every command that runs tasks takes them; then the process executor's
    forkserver is started (with the figure modules if the command draws), so that the workers' imports overlap
    the command's own imports and validation."""
    from .executors import available_executors, warm_up

    if executor not in ("process", "inline", "dask"):
        raise ParameterError(f"--executor: must be one of process, inline, dask, got {executor!r}")
    if executor == "dask" and "dask" not in available_executors():
        raise ParameterError("--executor: 'dask' is not available in this version of motorbench; use process or inline")
    if scheduler is not None and executor != "dask":
        raise ParameterError("--scheduler: only allowed with --executor dask")
    warm_up(executor, figures=figures, modules=modules)


def _seeds(text: str | None) -> Any:
    from .options import parse_seeds

    return parse_seeds(text) if text is not None else None


def _formats(values: list[str] | None) -> tuple[str, ...]:
    from .options import parse_formats

    return parse_formats(values)


def _overrides(assignments: list[str] | None) -> dict[str, Any] | None:
    from .options import parse_overrides

    return parse_overrides(assignments) if assignments else None


ConfigsArg = Annotated[
    list[Path],
    typer.Argument(metavar="CONFIG", help="Scenario YAML files, or names of shipped configs (case3).",
                   show_default=False),
]


@app.command()
def run(
    configs: ConfigsArg,
    out: OutOpt = RESULTS,
    workers: WorkersOpt = None,
    seeds: SeedsOpt = None,
    only: OnlyOpt = None,
    assignments: SetOpt = None,
    force: ForceOpt = False,
    executor: ExecutorOpt = "process",
    scheduler: SchedulerOpt = None,
    plots: PlotsOpt = True,
    formats: FormatOpt = None,
    progress: ProgressOpt = True,
) -> None:
    """Run every controller of each scenario for each seed; write OUT/<scenario>/ (resumes finished tasks).

    Example: motorbench run configs/case3.yaml --seeds 8 --set controllers.MPC_p.params.horizon=50 --format png,pdf
    """
    with _errors():
        _check_executor(executor, scheduler, figures=plots)
        from .runner import run_configs  # after the workers' forkserver has started

        figure_formats = _formats(formats)
        run_configs(configs=[_resolve_config(c) for c in configs], out=out, workers=_workers(workers),
                    seeds=_seeds(seeds), only=only or None, overrides=_overrides(assignments), force=force,
                    executor=executor, progress=progress, scheduler=scheduler, plots=plots, formats=figure_formats)


@app.command()
def validate(configs: ConfigsArg, assignments: SetOpt = None) -> None:
    """Load each config and build every controller once (checks the schema and the controller params).

    Example: motorbench validate configs/*.yaml --set sampling_time=0.001
    """
    from .validation import load_configs

    with _errors():
        overrides = _overrides(assignments)
    bad = False
    for path in configs:
        try:
            (scenario,) = load_configs([_resolve_config(path)], overrides=overrides)
        except (ConfigError, ParameterError) as exc:
            typer.echo(f"error: {' '.join(str(exc).split())}", err=True)
            bad = True
            continue
        except MotorbenchError as exc:
            _fail(str(exc), FAILED)
        typer.echo(f"ok: {path} ({len(scenario.controllers)} controllers, {scenario.n_steps} steps)")
    if bad:
        raise typer.Exit(BAD_INPUT)


@app.command()
def controllers() -> None:
    """List the registered controller types, where they come from, and what they are."""
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    from .controllers import available_controllers, get_controller_class

    table = Table(title="motorbench controllers", title_justify="left")
    for name in ("type", "origin", "description"):
        table.add_column(name)
    for name, origin in sorted(available_controllers().items()):
        try:
            doc = (get_controller_class(name).__doc__ or "").strip()
            description = doc.splitlines()[0] if doc else ""
        except MotorbenchError as exc:
            description = f"(cannot load: {exc})"
        table.add_row(escape(name), escape(origin), escape(description))
    Console().print(table)


@app.command()
def schema(
    out: Annotated[Path | None, typer.Option("--out", help="Write the schema here (default: print it).")] = None,
    controller: Annotated[
        list[str] | None,
        typer.Option("--controller", metavar="MODULE:CLASS", help="Also check this plugin type's params (repeatable)."),
    ] = None,
    plugins: Annotated[
        bool, typer.Option("--plugins/--no-plugins", help="Include the installed entry-point controllers' params.")
    ] = True,
) -> None:
    """Write the JSON Schema (draft 2020-12) of a scenario file, for editors that complete and check keys.

    Example: motorbench schema --out my-configs/scenario.schema.json
    """
    import json

    from .atomic import atomic_write_text
    from .scenario import json_schema

    with _errors():
        text = json.dumps(json_schema(controller_types=controller or (), plugins=plugins), indent=2) + "\n"
    if out is None:
        typer.echo(text, nl=False)
        return
    try:
        atomic_write_text(out, text)
    except OSError as exc:
        _fail(f"{out}: cannot write the schema: {exc.strerror or exc}", FAILED)
    typer.echo(f"wrote {out}")


def _resolve_config(path: Path) -> Path:
    """A config path as given if it exists, else the shipped config of that name (``examples.resolve_config``)."""
    from .examples import resolve_config

    return resolve_config(path)


@app.command()
def examples(
    folder: Annotated[Path, typer.Argument(metavar="DIR", help="Where to copy the shipped configs (created).")],
    force: Annotated[bool, typer.Option("--force", help="Replace files in DIR that differ from the shipped ones.")] = (
        False
    ),
) -> None:
    """Copy the shipped configs (and the JSON Schema their first line names) into DIR, to edit and run.

    Example: motorbench examples my-configs && motorbench run my-configs/case3.yaml
    """
    from .examples import copy_examples

    with _errors():
        try:
            done = copy_examples(folder, force=force)
        except OSError as exc:
            _fail(f"{folder}: cannot copy the shipped configs: {exc.strerror or exc}", FAILED)
    written = sum(state == "written" for _, state in done)
    typer.echo(f"{folder}: {written} files written, {len(done) - written} unchanged")


@app.command("sweep-order")
def sweep_order(
    config: Annotated[Path, typer.Argument(help="Scenario YAML (default: configs/sweep-order.yaml).")] = (
        DEFAULT_SWEEP_CONFIG
    ),
    orders: Annotated[
        str | None,
        typer.Option("--orders", metavar="SPEC",
                     help="Polynomial orders: A-B or a list 0,1,3 (default: the config's order_sweep.orders)."),
    ] = None,
    out: OutOpt = RESULTS,
    workers: WorkersOpt = None,
    seeds: SeedsOpt = None,
    assignments: SetOpt = None,
    force: ForceOpt = False,
    executor: ExecutorOpt = "process",
    scheduler: SchedulerOpt = None,
    plots: PlotsOpt = True,
    formats: FormatOpt = None,
    progress: ProgressOpt = True,
) -> None:
    """Sensitivity of the disturbance estimate to the polynomial order p (Sec. 4.6, Table 1, Fig. 3); writes
    OUT/<name>-order-sweep/ (resumes finished rows).

    Example: motorbench sweep-order configs/sweep-order.yaml --orders 0-3 --seeds 4
    """
    from .options import parse_int_list
    from .scenario import load_scenario

    with _errors():
        _check_executor(executor, scheduler, figures=plots)
        n_workers, figure_formats = _workers(workers), _formats(formats)
        chosen = parse_int_list(orders, option="--orders", what="orders") if orders is not None else None
        scenario = load_scenario(_resolve_config(config))
        seed_spec, overrides = _seeds(seeds), _overrides(assignments)
        run_order_sweep = _lazy("motorbench.order_sweep", "run_order_sweep", "sweep-order")
        run_order_sweep(scenario=scenario, orders=chosen if chosen is not None else list(scenario.order_sweep.orders),
                        out=out, seeds=seed_spec, overrides=overrides, force=force, plots=plots, progress=progress,
                        executor=executor, workers=n_workers, scheduler=scheduler, formats=figure_formats)


@app.command()
def report(
    results: Annotated[
        list[Path] | None,
        typer.Argument(help="Scenario result folders, or results roots holding them (default: ./results).",
                       show_default=False),
    ] = None,
    out: Annotated[Path, typer.Option("--out", help="The report file (+ .csv, .tex and <stem>-tables/ beside it).")] = (
        RESULTS / "report.md"),
) -> None:
    """Tables in the paper's layout from result folders, with provenance; prints the files it wrote.

    Example: motorbench report results/case1 results/case2 --out results/report.md
    """
    from .results import find_result_dirs

    with _errors():
        folders: list[Path] = []
        for path in results or [RESULTS]:
            if (path / "manifest.json").is_file():
                folders.append(path)
                continue
            found = find_result_dirs(path)
            if not found:
                raise ConfigError("not a results folder (no manifest.json) and no result folders inside",
                                  file=str(path))
            folders.extend(found)
        write_report = _lazy("motorbench.report", "write_report", "report")
        written = write_report(results=folders, out=out)
    path = Path(written) if isinstance(written, (str, Path)) else out
    typer.echo(f"wrote {path} (+ {path.with_suffix('.csv').name}, {path.with_suffix('.tex').name}, "
               f"{path.stem}-tables/: one .tex per table and main.tex) from {len(folders)} folder(s)")


@app.command()
def sweep(
    config: Annotated[Path, typer.Argument(help="Scenario YAML.")],
    assignments: Annotated[
        list[str], typer.Option("--set", metavar="KEY=V1,V2", help="A config key and its values (repeatable: a grid).")
    ],
    out: OutOpt = RESULTS,
    workers: WorkersOpt = None,
    seeds: SeedsOpt = None,
    only: OnlyOpt = None,
    force: ForceOpt = False,
    executor: ExecutorOpt = "process",
    scheduler: SchedulerOpt = None,
    plots: PlotsOpt = True,
    formats: FormatOpt = None,
    progress: ProgressOpt = True,
) -> None:
    """Run a scenario over a grid of config values (every combination of the --set values); writes
    OUT/<name>-sweep/ (resumes finished tasks).

    Example: motorbench sweep configs/case2.yaml --set controllers.MPC_p.params.horizon=20,50,100 --seeds 4
    """
    from .options import parse_grid
    from .scenario import load_scenario

    with _errors():
        grid = parse_grid(assignments)
        n_workers, figure_formats = _workers(workers), _formats(formats)
        _check_executor(executor, scheduler, figures=plots)
        seed_spec = _seeds(seeds)
        scenario = load_scenario(_resolve_config(config))
        if only:
            missing = [label for label in only if label not in scenario.labels]
            if missing:
                raise ConfigError(f"--only: unknown controller label {missing[0]!r}; labels: "
                                  f"{', '.join(scenario.labels)}")
            scenario = scenario.select([label for label in scenario.labels if label in only])
        run_grid = _lazy("motorbench.grid", "run_grid", "sweep")
        run_grid(scenario=scenario, grid=grid, out=out, workers=n_workers, progress=progress, seeds=seed_spec,
                 executor=executor, scheduler=scheduler, plots=plots, force=force, formats=figure_formats)


@app.command()
def reproduce(
    configs_dir: Annotated[Path, typer.Option("--configs", help="Folder of the shipped configs.")] = Path("configs"),
    out: OutOpt = RESULTS,
    report_path: Annotated[
        Path, typer.Option("--report", help="Where the Markdown report goes (+ .csv and .tex beside it).")
    ] = Path("docs") / "reproduction-report.md",
    workers: WorkersOpt = None,
    force: ForceOpt = False,
    executor: ExecutorOpt = "process",
    scheduler: SchedulerOpt = None,
    plots: PlotsOpt = True,
    formats: FormatOpt = None,
    progress: ProgressOpt = True,
) -> None:
    """Run every shipped case and order-sweep config on one pool, then write the side-by-side report
    (docs/reproduction-report.md).

    Example: motorbench reproduce --out results --report results/reproduction-report.md
    """
    with _errors():
        # the workers' imports overlap this command's own (and the held-out jobs' modules are the server's)
        _check_executor(executor, scheduler, figures=plots, modules=pool_start.WORKER_MODULES["reproduce"])
        from .reproduce import reproduce as run_reproduction

        figure_formats = _formats(formats)
        path = run_reproduction(configs_dir=_resolve_config(configs_dir), out=out, report=report_path,
                                workers=_workers(workers), force=force, executor=executor, scheduler=scheduler,
                                plots=plots, formats=figure_formats, progress=progress)
    typer.echo(f"report: {path}")


@app.command(epilog="Example: motorbench heldout --split A --out results/heldout")
def heldout(
    split: Annotated[list[str] | None, typer.Option(
        "--split", help="A (fit on Tables 4 and 1, predict 3 and 5) or B (fit on Tables 3, 5 and Table 1 p <= 1, "
                        "predict the rest); repeatable, default both.")] = None,
    configs_dir: Annotated[Path, typer.Option("--configs", help="Folder of the shipped configs.")] = Path("configs"),
    out: Annotated[Path, typer.Option("--out", help="The held-out folder.")] = RESULTS / "heldout",
    workers: WorkersOpt = None,
    force: Annotated[bool, typer.Option("--force", help="Refit even if OUT holds this result.")] = False,
) -> None:
    """Held-out validation: refit the calibrated values on part of the published cells, predict the rest
    (docs/reproduction.md; ~10 CPU-seconds per split)."""
    from .heldout import SPLITS, run_heldout

    with _errors():
        folder = run_heldout(configs=_resolve_config(configs_dir), out=out, splits=split or list(SPLITS),
                             workers=_workers(workers) or 2, force=force)
    typer.echo(f"held-out validation: {folder}")


@app.command(epilog="Example: motorbench analyze configs/case2.yaml --set plant.mismatch.J_e=-0.3,0,0.3 "
                     "--format png,pdf")
def analyze(
    config: Annotated[Path, typer.Argument(help="Scenario YAML.")],
    out: Annotated[Path, typer.Option("--out", help="Results root: writes <out>/<scenario>-analysis/.")] = RESULTS,
    only: Annotated[
        list[str] | None, typer.Option("--only", metavar="LABEL", help="Analyse only this controller (repeatable).")
    ] = None,
    assignments: Annotated[
        list[str] | None,
        typer.Option("--set", metavar="KEY=V1,V2", help="Also analyse every point of this grid (e.g. a mismatch)."),
    ] = None,
    delay: Annotated[int | None, typer.Option("--delay", min=0, help="Computation delay in samples between "
                                                                     "controller and plant (default: the config's "
                                                                     "plant.delay).")] = None,
    formats: FormatOpt = None,
    force: Annotated[bool, typer.Option("--force", help="Replace an earlier analysis folder.")] = False,
) -> None:
    """Linear analysis of the LQI, PID and flat MPC loops: closed-loop poles, gain/phase/delay margins, Ms, Mt,
    bandwidth (margins.csv, poles.csv, Bode and sensitivity plots; docs/analysis.md)."""
    from .options import parse_grid
    from .scenario import load_scenario

    with _errors():
        grid = parse_grid(assignments) if assignments else None
        figure_formats = _formats(formats)
        scenario = load_scenario(config)
        run_analysis = _lazy("motorbench.analysis_report", "run_analysis", "analyze")
        folder = run_analysis(scenario=scenario, out=out, labels=only or None, grid=grid, delay=delay,
                              formats=figure_formats, force=force)
    typer.echo(f"analysis: {folder}")


@app.command(epilog="Example: motorbench tune configs/case2.yaml --label PID --free controllers.PID.params.kp=0.001:1 "
                     "--free controllers.PID.params.ki=0.1:10 --objective 'iae + 0.1*du_l2' --seeds 1,2")
def tune(
    configs: ConfigsArg,
    label: Annotated[str, typer.Option("--label", help="The controller to tune (its label in every config).")],
    free: Annotated[
        list[str], typer.Option("--free", metavar="KEY=LOW:HIGH", help="A dotted config key and its bounds "
                                                                       "(repeatable; log search when LOW > 0).")
    ],
    objective: Annotated[
        str, typer.Option("--objective", metavar="TERMS", help="Weighted sum of metrics, e.g. 'iae + 0.1*du_l2', "
                                                                "'nrmse^2*1e4 + u_l2^2'.")
    ] = "iae",
    seeds: Annotated[
        str | None, typer.Option("--seeds", metavar="SPEC", help="Seeds of every config, as for run (a "
                                                                 "count starts at the first config's seed; default: "
                                                                 "each config's).")
    ] = None,
    max_evaluations: Annotated[int, typer.Option("--max-evaluations", min=1, help="Closed-loop evaluations at most "
                                                                                  "(each runs every config and seed).")
                               ] = 60,
    out: Annotated[Path, typer.Option("--out", help="Results root: writes <out>/<first config>-tune/.")] = RESULTS,
    formats: FormatOpt = None,
    force: Annotated[bool, typer.Option("--force", help="Replace an earlier tuning folder.")] = False,
) -> None:
    """Minimise an objective over named parameters with bounds (Nelder-Mead, calibration.py's core); writes the
    best values as a YAML variant, the search history as CSV and a plot (docs/tuning.md)."""
    from .options import parse_seeds
    from .scenario import load_scenario

    with _errors():
        figure_formats = _formats(formats)
        scenarios = [load_scenario(c) for c in configs]
        seed_list = list(parse_seeds(seeds).resolve(scenarios[0])) if seeds is not None else None
        run_tune = _lazy("motorbench.tune", "run_tune", "tune")
        folder, result = run_tune(scenarios=scenarios, label=label, free=free, objective=objective, out=out,
                                  seeds=seed_list, max_evaluations=max_evaluations, force=force, progress=True,
                                  formats=figure_formats)
    for key, value in result.values.items():
        typer.echo(f"{key} = {value:.6g}")
    typer.echo(f"objective {result.objective:.6g} after {result.evaluations} evaluations; wrote {folder}")


def cli_main() -> None:  # pragma: no cover - ``python -m motorbench.cli``
    app(prog_name="motorbench")


if __name__ == "__main__":  # pragma: no cover
    cli_main()
