"""The results layout: one folder per scenario, written atomically, with per-task resume.

Every command writes its own folders (pipeline.py does the writing): ``motorbench run`` ``OUT/<scenario>/`` (below),
``motorbench sweep`` ``OUT/<scenario>-sweep/`` (grid.py), ``motorbench sweep-order`` ``OUT/<scenario>-order-sweep/``
(order_sweep.py); all three have ``config.yaml``, ``manifest.json`` (the format below, with ``kind`` "run",
"sweep" or "order_sweep") and ``tasks/``. A folder is replaced only by the same command and only when every
finished task it holds is part of the new run with the same fingerprint (pipeline.py).

Layout of a run folder (``OUT`` is ``--out``, ``results`` by default)::

    OUT/<scenario>/
        config.yaml            the resolved scenario of this run (selected controllers, the seeds run);
                               ``motorbench run OUT/<scenario>/config.yaml`` reproduces it
        manifest.json          provenance and status, see below
        metrics.csv            one row per successful (controller, seed), in config order (controllers as
                               listed, then seeds as listed): columns ``METRIC_COLUMNS`` first, in that order,
                               then any further metrics; failed tasks have no row (they are in the manifest)
        summary.csv            only when the run has several seeds: Monte Carlo statistics per controller and
                               metric (``label, metric, n, mean, std, ci_low, ci_high``; 95 % t-interval of
                               the mean, ``statistics.seed_statistics``)
        paired.csv             ... and MPC_p against each other controller over the common seeds
                               (``statistics.paired_comparison``: mean difference, its paired 95 % interval,
                               the paired t-test's p-value and the fraction of seeds where MPC_p is lower)
        timeseries/<label>.csv            the time series of docs/architecture.md, one seed run
        timeseries/<label>@seed<S>.csv    ... when the run has several seeds
        tasks/<label>@seed<S>.json        per-task record (metrics, statistics, fingerprint); used to resume
        plots/*.png            plots.write_scenario_plots (time series of the first seed, all seeds' metrics)
    OUT/.staging/<scenario>/tasks/<label>@seed<S>.{csv,json}
                               finished tasks of a run in progress (or interrupted); removed once the
                               scenario folder is assembled
    OUT/.tmp-<scenario>-*/, OUT/.old-<scenario>-*/
                               transient folders of the atomic swap (never read; cleaned up on the next run)

Folders whose name starts with a dot are internal; scenario names cannot start with a dot.

Numbers are written at full precision (pandas' shortest round-trip representation), so reading a CSV back
gives the identical float64 values; a 50 000-row time series is about 8-10 MB. The time series are written by
``timeseries.write_timeseries_csv`` (the bytes ``DataFrame.to_csv`` would write, 2.8x faster) and read by
``timeseries.read_timeseries_csv``. ``metrics.csv`` and the time
series are deterministic: the same config and seeds give byte-identical files whatever the executor or the
number of workers, except the ``compute_time`` column (measured wall time). Timing statistics live in the
manifest and in ``tasks/*.json``, never in ``metrics.csv``.

Atomicity and resume:

* Each finished task is written to the staging area at once (time series, then the JSON record, each via a
  temporary file and ``os.replace``); a JSON record exists only for a complete task. Ctrl-C or a crash loses
  only the tasks that were running.
* The scenario folder is built complete in ``OUT/.tmp-<scenario>-*`` (time series hard-linked from staging),
  then renamed into place; an existing folder is moved aside just before and deleted just after. A reader
  sees the old folder or the new one, never a half-written one (a crash between the two renames leaves the old
  folder as ``.old-<scenario>-*``, which the next run puts back).
* A task is complete (and skipped on the next run, unless ``--force``) when a record with the same
  fingerprint exists in staging or in the scenario folder. The fingerprint hashes what determines the task's
  result: the resolved scenario without name, description, paper_table, seeds and the other controllers, the
  controller's spec, the seed and the motorbench version. Code changes within a version are not detected:
  use ``--force``.
* Two runs writing the same scenario into the same ``OUT`` at the same time are not supported.

``manifest.json`` (``MANIFEST_FORMAT``): ``kind``, ``scenario``, ``source`` (the config file), ``motorbench`` (version),
``versions`` (python, numpy, scipy, piqp, pandas, matplotlib; null when not installed), ``git``
(``revision``, ``dirty``; revision null outside a git checkout), ``machine`` (platform, machine, processor,
cpu_count), ``date`` (run start, ISO 8601 UTC), ``finished``, ``command`` (argv), ``wall_time`` (s from the
start of the run to the assembly of this folder), ``executor`` (name, workers), ``warnings`` (the design
warnings of ``defaults.scenario_warnings``, also printed once by ``run``; absent from older manifests), ``seeds``,
``labels``,
``status`` ("ok" if every task succeeded, else "failed"), ``tasks`` (one entry per (label, seed) in config
order: key, label, type, seed, status "ok"/"failed", resumed (true if reused from an earlier run), fingerprint, error
(one line) and error_details (traceback) when failed, wall_time, stats), ``controllers`` (per label: type,
seeds_ok, seeds_failed, step-time statistics over its seeds: median of the per-seed medians, max of the
per-seed p99 and max, mean of the means, and every other counter of ``TaskOutput.stats`` summed over seeds),
``files`` (metrics, summary and paired when written, timeseries per task key, plots: the figures drawn) and
``plots_error`` (null unless plotting failed; then ``plots`` lists the figures drawn before the failure).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
import os
import platform
import secrets
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any, ClassVar, NamedTuple

import pandas as pd

from . import __version__, build_info
from .atomic import atomic_write_text, current_umask
from .errors import ConfigError
from .paper import REFERENCE
from .statistics import paired_comparison, seed_statistics
from .step_response import STEP_METRICS
from .timeseries import read_timeseries_csv, write_timeseries_csv

__all__ = [
    "MANIFEST_FORMAT",
    "METRIC_COLUMNS",
    "LoadedResults",
    "ResultsTable",
    "ScenarioStore",
    "TaskRecord",
    "find_result_dirs",
    "git_revision",
    "load_results",
    "provenance",
    "task_fingerprint",
    "timeseries_name",
]

MANIFEST_FORMAT = "motorbench-results/1"
STAGING = ".staging"

#: The leading columns of metrics.csv, in this order.
METRIC_COLUMNS: tuple[str, ...] = (
    "label",
    "type",
    "seed",
    "nrmse",
    "iae",
    "itae",
    "u_l2",
    "du_l2",
    "rmse_tau",
    "mae_tau",
    "emax_tau",
    "std_tau",
    *STEP_METRICS,
)


class ResultsTable:
    """The declared schema of metrics.csv: ``SCHEMA`` maps each leading column to its dtype.

    Further columns (new metrics) follow the declared ones in first-seen order, with inferred dtypes.
    """

    SCHEMA: ClassVar[dict[str, str]] = {
        "label": "str",
        "type": "str",
        "seed": "int64",
        **{name: "float64" for name in METRIC_COLUMNS[3:]},
    }

    def __init__(self, frame: pd.DataFrame) -> None:
        self.frame = self.conform(frame)

    @classmethod
    def conform(cls, frame: pd.DataFrame) -> pd.DataFrame:
        """Declared columns first (missing float columns filled with NaN), declared dtypes, extras after."""
        frame = frame.copy()
        for name in ("label", "type", "seed"):
            if name not in frame.columns:
                raise ValueError(f"metrics table: column {name!r} is missing")
        for name, dtype in cls.SCHEMA.items():
            if name not in frame.columns:
                frame[name] = math.nan
            frame[name] = frame[name].astype(dtype)
        extras = [c for c in frame.columns if c not in cls.SCHEMA]
        return frame[list(cls.SCHEMA) + extras].reset_index(drop=True)

    @classmethod
    def from_records(cls, records: Iterable[Mapping[str, Any]]) -> ResultsTable:
        rows = [dict(r) for r in records]
        columns = list(cls.SCHEMA)
        for row in rows:
            columns.extend(k for k in row if k not in columns)
        return cls(pd.DataFrame(rows, columns=columns))

    @classmethod
    def read_csv(cls, path: str | os.PathLike[str]) -> ResultsTable:
        dtypes = {k: v for k, v in cls.SCHEMA.items()}
        return cls(pd.read_csv(path, dtype=dtypes, keep_default_na=False, na_values=["", "NaN", "nan"]))

    def write_csv(self, path: str | os.PathLike[str]) -> None:
        atomic_write_text(Path(path), self.frame.to_csv(index=False, lineterminator="\n"))

    def __len__(self) -> int:
        return len(self.frame)


@dataclass
class TaskRecord:
    """One (label, seed) of a scenario: status, metrics record, run statistics; tasks/<key>.json."""

    key: str
    label: str
    type: str
    seed: int
    status: str  # "ok" | "failed"
    resumed: bool = False
    error: str | None = None
    error_details: str | None = None
    record: dict[str, Any] = field(default_factory=dict)  # the metrics.csv row (TaskOutput.record())
    stats: dict[str, Any] = field(default_factory=dict)
    fingerprint: str = ""
    timeseries: str | None = None  # relative to the folder that holds tasks/ (scenario folder or staging)
    code: str = ""  # codebase.code_fingerprint of the code that computed it ("" : recorded before it was kept)
    reused_from: str | None = None  # "<folder>/<key>": the task of the same run whose closed loop gave its values

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def to_json(self) -> str:
        return json.dumps(jsonable(asdict(self)), indent=2, allow_nan=True) + "\n"

    @classmethod
    def from_json(cls, text: str) -> TaskRecord:
        data = json.loads(text)
        names = {f for f in cls.__dataclass_fields__}
        return cls(**{k: v for k, v in data.items() if k in names})


def timeseries_name(label: str, seed: int, *, several_seeds: bool) -> str:
    """File name of a time series in ``timeseries/``: ``<label>.csv`` or ``<label>@seed<S>.csv``."""
    return f"{label}@seed{seed}.csv" if several_seeds else f"{label}.csv"


def task_key(label: str, seed: int) -> str:
    return f"{label}@seed{seed}"


#: Scenario keys that do not change a task's result (metadata, the other controllers, the list of seeds).
_NOT_IN_FINGERPRINT = ("name", "description", "paper_table", "seed", "seeds", "order_sweep", "controllers")


def task_fingerprint(scenario: Mapping[str, Any], label: str, seed: int,
                     extra: Mapping[str, Any] | None = None) -> str:
    """A hash of what determines one task's result (see the module docstring); ``extra`` adds what else does
    (an order sweep's order and table, its ``order_sweep`` settings)."""
    data = {
        k: v
        for k, v in scenario.items()
        if k not in _NOT_IN_FINGERPRINT
    }
    spec = next((c for c in scenario.get("controllers", ()) if c.get("label") == label), None)
    payload: dict[str, Any] = {"motorbench": __version__, "scenario": data, "controller": spec, "seed": int(seed)}
    if extra:
        payload["extra"] = dict(extra)
    text = json.dumps(jsonable(payload), sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()[:32]


class ScenarioStore:
    """The results of one scenario under ``root``: staging, resume and the atomic final assembly."""

    def __init__(self, root: str | os.PathLike[str], name: str) -> None:
        if not name or name.startswith("."):
            raise ValueError(f"scenario name {name!r}: must not be empty or start with '.'")
        self.root = Path(root)
        self.name = name
        self.final = self.root / name
        self.staging = self.root / STAGING / name

    # -- staging ---------------------------------------------------------------------------------------------

    @property
    def staging_tasks(self) -> Path:
        return self.staging / "tasks"

    def recover(self) -> None:
        """Put back a folder left aside by a crash during the swap, and drop stale temporary folders."""
        if not self.root.is_dir():
            return
        aside = sorted(self.root.glob(f".old-{self.name}-*"), key=lambda p: p.stat().st_mtime)
        if aside and not self.final.exists():
            os.replace(aside.pop(), self.final)
        for stale in aside + list(self.root.glob(f".tmp-{self.name}-*")):
            shutil.rmtree(stale, ignore_errors=True)

    def clear_staging(self) -> None:
        shutil.rmtree(self.staging, ignore_errors=True)

    def save(self, record: TaskRecord, series: pd.DataFrame | None, *, file: str | None = None,
             csv: Sequence[str] | None = None) -> TaskRecord:
        """Write a finished task to staging as ``tasks/<file>`` (default: its key): the time series first (if
        any; ``csv``: its CSV already formatted, ``timeseries.csv_chunks``), then the record (each atomically)."""
        file = file or record.key
        self.staging_tasks.mkdir(parents=True, exist_ok=True)
        if series is not None:
            csv_path = self.staging_tasks / f"{file}.csv"
            write_timeseries_csv(series, csv_path, chunks=csv)
            record.timeseries = f"tasks/{csv_path.name}"
        atomic_write_text(self.staging_tasks / f"{file}.json", record.to_json())
        return record

    def completed(self, file: str, fingerprint: str) -> TaskRecord | None:
        """The record ``tasks/<file>.json`` of a complete task with this fingerprint (staging first, then the
        scenario folder), copied into staging so that the assembly finds it there; ``None`` if the task has to
        run."""
        found = self._read_record(self.staging, file, fingerprint)
        if found is not None:
            return found
        found = self._read_record(self.final, file, fingerprint)
        if found is None:
            return None
        self.staging_tasks.mkdir(parents=True, exist_ok=True)
        if found.timeseries:
            csv = self.staging_tasks / f"{file}.csv"
            self.link(self.final / found.timeseries, csv)
            found.timeseries = f"tasks/{csv.name}"
        atomic_write_text(self.staging_tasks / f"{file}.json", found.to_json())
        return found

    @staticmethod
    def _read_record(folder: Path, file: str, fingerprint: str) -> TaskRecord | None:
        path = folder / "tasks" / f"{file}.json"
        try:
            record = TaskRecord.from_json(path.read_text(encoding="utf-8"))
        except (OSError, ValueError, TypeError):
            return None
        if not (record.ok and record.fingerprint == fingerprint):
            return None
        if record.timeseries and not (folder / record.timeseries).is_file():
            return None
        return record

    @staticmethod
    def link(src: Path, dst: Path) -> None:
        """``dst`` as a hard link to ``src`` (a copy where links are not possible)."""
        _link_or_copy(src, dst)

    # -- assembly --------------------------------------------------------------------------------------------

    def publish(self, write: Callable[[Path], None]) -> Path:
        """Let ``write`` fill a temporary sibling folder, then swap it into place as the scenario folder.

        Readers see the old folder or the new one, never a half-written one; if ``write`` fails, nothing
        changes.
        """
        self.root.mkdir(parents=True, exist_ok=True)
        self.recover()
        tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{self.name}-", dir=self.root))
        try:
            os.chmod(tmp, 0o777 & ~current_umask())  # mkdtemp makes it private (0700)
            write(tmp)
            self._swap(tmp)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return self.final

    def _swap(self, tmp: Path) -> None:
        if self.final.exists():
            aside = self.root / f".old-{self.name}-{secrets.token_hex(4)}"
            os.replace(self.final, aside)
            os.replace(tmp, self.final)
            shutil.rmtree(aside, ignore_errors=True)
        else:
            os.replace(tmp, self.final)


def write_run_tables(folder: Path, records: Sequence[TaskRecord], *, several_seeds: bool) -> dict[str, str]:
    """The tables of a ``motorbench run`` folder: metrics.csv (one row per successful task, in task order) and,
    with several seeds, the Monte Carlo statistics; returns the manifest's ``files`` entries."""
    table = ResultsTable.from_records(r.record for r in records if r.ok)
    table.write_csv(folder / "metrics.csv")
    return {"metrics": "metrics.csv", **(write_seed_statistics(folder, table.frame) if several_seeds else {})}


def write_seed_statistics(folder: Path, metrics: pd.DataFrame) -> dict[str, str]:
    """Monte Carlo statistics of a several-seed run: ``summary.csv`` (``statistics.seed_statistics``: per label and
    metric n, mean, std, 95 % t-interval of the mean) and, when MPC_p and another controller ran,
    ``paired.csv`` (``statistics.paired_comparison`` of MPC_p with each other controller over the common seeds)."""
    written = {}
    if len(metrics):
        atomic_write_text(folder / "summary.csv", seed_statistics(metrics).to_csv(index=False, lineterminator="\n"))
        written["summary"] = "summary.csv"
        paired = paired_comparison(metrics, REFERENCE)
        if not paired.empty:
            atomic_write_text(folder / "paired.csv", paired.to_csv(index=False, lineterminator="\n"))
            written["paired"] = "paired.csv"
    return written


def controller_summary(records: Sequence[TaskRecord]) -> dict[str, dict[str, Any]]:
    """Per label: step-time statistics over its successful seeds and the other counters summed."""
    out: dict[str, dict[str, Any]] = {}
    for rec in records:
        entry = out.setdefault(
            rec.label, {"type": rec.type, "seeds_ok": [], "seeds_failed": [], "_stats": []}
        )
        entry["seeds_ok" if rec.ok else "seeds_failed"].append(rec.seed)
        if rec.ok:
            entry["_stats"].append(rec.stats)
    for entry in out.values():
        stats = entry.pop("_stats")
        entry["step_time"] = _step_time_summary(stats)
        counters: dict[str, float] = {}
        for s in stats:
            for k, v in s.items():
                if k.startswith("step_time_") or k in ("real_time_factor",):
                    continue
                if isinstance(v, (int, float)) and not isinstance(v, bool):
                    counters[k] = counters.get(k, 0) + v
        entry["counters"] = counters
    return out


def _step_time_summary(stats: Sequence[Mapping[str, Any]]) -> dict[str, float | None]:
    def values(name: str) -> list[float]:
        return [float(s[name]) for s in stats if isinstance(s.get(name), (int, float))]

    def agg(name: str, how: str) -> float | None:
        v = values(name)
        if not v:
            return None
        if how == "median":
            return float(pd.Series(v).median())
        if how == "max":
            return max(v)
        return sum(v) / len(v)

    return {
        "median": agg("step_time_median", "median"),
        "p99": agg("step_time_p99", "max"),
        "max": agg("step_time_max", "max"),
        "mean": agg("step_time_mean", "mean"),
        "real_time_factor": agg("real_time_factor", "max"),
    }


# ----------------------------------------------------------------------------------------------------------
# Provenance
# ----------------------------------------------------------------------------------------------------------

_DEPENDENCIES = ("numpy", "scipy", "piqp", "pandas", "matplotlib")


def _package_version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def git_revision(path: str | os.PathLike[str] | None = None) -> dict[str, Any]:
    """``{"revision": sha | None, "dirty": bool | None}`` of the git checkout holding motorbench.

    Only a repository whose top level is the folder above the package counts (an installed copy inside some
    other repository reports None).
    """
    root = Path(path) if path is not None else Path(__file__).resolve().parent.parent
    unknown: dict[str, Any] = {"revision": None, "dirty": None}

    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(
                ["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10, check=False
            )
        except (OSError, subprocess.SubprocessError):
            return None
        return done.stdout.strip() if done.returncode == 0 else None

    top = git("rev-parse", "--show-toplevel")
    if top is None or Path(top).resolve() != root.resolve():
        return unknown
    revision = git("rev-parse", "HEAD")
    if revision is None:
        return unknown
    status = git("status", "--porcelain")
    return {"revision": revision, "dirty": None if status is None else bool(status)}


def recorded_git_revision() -> dict[str, Any]:
    """``git_revision()`` of the checkout, or for an installed copy (``pip install .``) the revision recorded
    when it was built (``build_info.GIT``, written by setup.py)."""
    found = git_revision()
    if found["revision"] is None and build_info.GIT is not None:
        return {"revision": build_info.GIT.get("revision"), "dirty": build_info.GIT.get("dirty")}
    return found


def provenance() -> dict[str, Any]:
    """Versions, git revision, the compiled kernels loaded and machine: the manifest entries that do not depend on
    the run."""
    from . import dual_active_set, qp  # the QP modules load their kernels on import

    return {
        "motorbench": __version__,
        "versions": {"python": platform.python_version(), **{n: _package_version(n) for n in _DEPENDENCIES}},
        "git": recorded_git_revision(),
        # which path solved the constrained QPs: the compiled kernels or their Python reference (the same decisions;
        # plans equal to rounding, so metrics may differ in the last digits between an install with and without them)
        "kernels": {"box_kernel": qp.KERNEL, "dual_kernel": dual_active_set.KERNEL},
        "machine": {
            "platform": platform.platform(),
            "machine": platform.machine(),
            "processor": platform.processor() or None,
            "cpu_count": os.cpu_count(),
            "python_implementation": platform.python_implementation(),
        },
    }


def now_iso() -> str:
    return _now()


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def command_line() -> list[str]:
    return [Path(sys.argv[0]).name, *sys.argv[1:]] if sys.argv else []


# ----------------------------------------------------------------------------------------------------------
# Reading
# ----------------------------------------------------------------------------------------------------------


class LoadedResults(NamedTuple):
    """What ``load_results`` returns; unpacks as ``config, manifest, metrics, series``."""

    config: dict[str, Any]
    manifest: dict[str, Any]
    metrics: pd.DataFrame
    series: dict[str, pd.DataFrame]


def read_timeseries(path: str | os.PathLike[str]) -> pd.DataFrame:
    return read_timeseries_csv(path)


def load_results(folder: str | os.PathLike[str], *, series: bool = True) -> LoadedResults:
    """Read a scenario folder: the resolved config (dict), the manifest, metrics.csv (``ResultsTable`` dtypes)
    and the time series keyed by file stem (``<label>`` or ``<label>@seed<S>``; empty if ``series=False``)."""
    import yaml

    folder = Path(folder)
    manifest_path = folder / "manifest.json"
    if not manifest_path.is_file():
        raise ConfigError("not a motorbench results folder (no manifest.json)", file=str(folder))
    try:
        manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
        config = yaml.safe_load((folder / "config.yaml").read_text(encoding="utf-8"))
        metrics = ResultsTable.read_csv(folder / "metrics.csv").frame
    except (OSError, ValueError, yaml.YAMLError) as exc:
        raise ConfigError(
            f"unreadable results folder: {' '.join(str(exc).split())}", file=str(folder)
        ) from None
    loaded: dict[str, pd.DataFrame] = {}
    if series:
        for rel in manifest.get("files", {}).get("timeseries", {}).values():
            path = folder / rel
            loaded[path.stem] = read_timeseries(path)
    return LoadedResults(config, manifest, metrics, loaded)


def find_result_dirs(root: str | os.PathLike[str]) -> list[Path]:
    """The scenario folders directly under ``root`` (with a manifest.json; internal dot-folders skipped)."""
    root = Path(root)
    if not root.is_dir():
        return []
    return sorted(
        p
        for p in root.iterdir()
        if p.is_dir() and not p.name.startswith(".") and (p / "manifest.json").is_file()
    )


# ----------------------------------------------------------------------------------------------------------
# Helpers
# ----------------------------------------------------------------------------------------------------------


def _link_or_copy(src: Path, dst: Path) -> None:
    dst.unlink(missing_ok=True)
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def jsonable(value: Any) -> Any:
    """Plain JSON types; non-finite floats become None (JSON has no NaN), numpy scalars become Python ones."""
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if hasattr(value, "item") and callable(value.item):  # numpy scalar
        value = value.item()
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, int):
        return value
    return str(value)
