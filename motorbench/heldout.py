"""Held-out validation: refit the calibrated variant's values on a declared subset of the published cells and
compare the cells left out (docs/reproduction.md, "Held-out validation").

Each value of ``data/fitted_values.yaml`` that was taken from published cells is refit by the procedure that
produced it, on the split's fit cells only:

* T (``duration``): MPC_p's ITAE on the measured-noise floor, T = sqrt(2 ITAE / E|n|), rounded to the second.
* reference level and transition end: the ideal input's ||u||2 and ||du||2 (``calibration.ideal_input_norms``)
  equal the mean published ||u||2 and the geometric mean of LQI's and MPC_o's ||du||2 of the fit tables.
* PID gains, LQI weights: ``calibration.fit`` (Nelder-Mead from the centre of the search box in log space).
* Kalman qw_scale (Table 1 p = 0), qw_steps[0] (p = 1): bounded 1-D fits in log space; p0_scale: the smallest
  decade 1e-4 ... 1e-8 that keeps p = 1's RMSE within 10 %; qw_steps[1]: the best decade on p = 2..5.

A value none of whose cells is in the fit set cannot be identified: it takes the print's value where the paper
prints one (qw_steps[1]: 1e-2), else keeps the shipped value, and the result says so. Readings of the model's
structure (metrics on the measured output, the LQI feed-forward, the plant at rest, the sweep's signals, the
covariances' reference sampling time) are kept as shipped and listed.

    motorbench heldout --out results/heldout            # splits A and B, ~22 CPU-seconds in all, 2 workers
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from .atomic import atomic_write_text, replace_folder
from .calibration import TRACKING_TARGETS, FreeParameter, fit, ideal_input_norms, noise_floor
from .closed_loop import run_scenario_controller
from .codebase import current_code_fingerprint
from .errors import ConfigError, ResultsConflict
from .fitted import FITTED, PREDICTED
from .order_sweep import SWEEP_COLUMNS, order_sweep_table
from .paper import SWEEP_ORDERS, SWEEP_TABLE, paper_tables
from .report import metrics_table
from .results import now_iso, provenance
from .scenario import Scenario, load_scenario

__all__ = ["PREPARE", "SPLITS", "HeldoutJob", "HeldoutPlan", "HeldoutResult", "HeldoutRun", "JobResult", "Split",
           "heldout_fit", "run_heldout", "run_heldout_job", "shipped_scenarios", "sweep_layout"]

CASE_CONFIGS = {"Table 3": "case1.yaml", "Table 4": "case2.yaml", "Table 5": "case3.yaml"}
SWEEP_CONFIG = "sweep-order.yaml"
KALMAN_LABELS = ("MPC_p", "MPC_o")
PID_BOX = {"kp": (1e-3, 10.0), "ki": (1e-2, 100.0), "kd": (1e-5, 1.0)}
LQI_BOX = {"q_speed": (1e-3, 1e3), "q_current": (1e-4, 1e2), "q_integral": (1e-4, 1e4)}
PRINT_COV_STEP = 1e-2  # (74): the ratio of successive disturbance entries
P0_DECADES = (1e-4, 1e-5, 1e-6, 1e-7, 1e-8)
STEP_DECADES = (1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6)
P0_TOLERANCE = 0.10


@dataclass(frozen=True)
class Split:
    """Fit on ``fit`` ((table, rows or None = every row)); every other published cell is predicted."""

    name: str
    description: str
    fit: tuple[tuple[str, tuple[str, ...] | None], ...]

    def in_fit(self, table: str, row: str) -> bool:
        return any(t == table and (rows is None or row in rows) for t, rows in self.fit)


SPLITS = {
    "A": Split("A", "fit on Tables 4 and 1, predict Tables 3 and 5",
               (("Table 4", None), ("Table 1", None))),
    "B": Split("B", "fit on Tables 3 and 5 and Table 1 p = 0, 1; predict Table 4 and Table 1 p = 2..5",
               (("Table 3", None), ("Table 5", None), ("Table 1", ("0", "1")))),
}

KEPT = ("metrics on the measured output", "LQI reference feed-forward", "plant starts at rest",
        "order-sweep signals", "Kalman reference_sampling_time")


@dataclass
class HeldoutResult:
    split: Split
    values: pd.DataFrame  # value, shipped, refit, fit_cells, status
    cells: pd.DataFrame  # split, table, row, metric, role, paper, shipped, heldout
    evaluations: int
    seconds: float
    overrides: dict[str, Any] = field(default_factory=dict)


def _published(paper: pd.DataFrame, table: str, row: str, metric: str) -> float | None:
    hit = paper[(paper.table == table) & (paper.row == row) & (paper.metric == metric)]
    return None if hit.empty else float(hit.value.iloc[0])


def _fmt(x: float) -> str:
    return f"{x:.4g}"


def shipped_scenarios(configs: Path) -> dict[str, Scenario]:
    """The shipped configs every split is compared with and refits from: Tables 3-5 (``CASE_CONFIGS``), Table 1
    (``SWEEP_CONFIG``)."""
    cases = {t: load_scenario(configs / name) for t, name in CASE_CONFIGS.items()}
    return {**cases, SWEEP_TABLE: load_scenario(configs / SWEEP_CONFIG)}


class _Refit:
    """One split's refit, value by value (the order matters: T and the reference first, the baselines on them)."""

    def __init__(self, split: Split, shipped: Mapping[str, Scenario], max_evaluations: int) -> None:
        self.split, self.max_evaluations = split, max_evaluations
        self.paper = paper_tables()
        self.cases = {t: shipped[t] for t in CASE_CONFIGS}  # (frozen: shared, never changed)
        self.sweep = shipped[SWEEP_TABLE]
        self.overrides: dict[str, Any] = {}
        self.rows: list[dict[str, str]] = []
        self.evaluations = 0

    def fit_cell(self, table: str, row: str, metric: str) -> float | None:
        return _published(self.paper, table, row, metric) if self.split.in_fit(table, row) else None

    def note(self, value: str, shipped: str, refit: str, cells: Sequence[str], status: str) -> None:
        self.rows.append({"value": value, "shipped": shipped, "refit": refit, "fit_cells": ", ".join(cells),
                          "status": status})

    def applied(self, s: Scenario, extra: dict[str, Any] | None = None) -> Scenario:
        values = {**self.overrides, **(extra or {})}
        keep = {k: v for k, v in values.items()
                if not k.startswith("controllers.") or k.split(".")[1] in s.labels}
        return s.with_overrides(keep)

    # -- T ------------------------------------------------------------------------------------------------
    def duration(self) -> None:
        estimates, cells = [], []
        for table in ("Table 4", "Table 5"):
            itae = self.fit_cell(table, "MPC_p", "itae")
            if itae is not None:
                mean_abs = noise_floor(self.cases[table])["iae"] / self.cases[table].duration
                estimates.append(math.sqrt(2.0 * itae / mean_abs))
                cells.append(f"{table} MPC_p ITAE")
        shipped = self.cases["Table 4"].duration
        if not estimates:
            self.note("simulation length T", f"{shipped:g} s", f"{shipped:g} s (kept)", [],
                      "not identifiable without MPC_p's ITAE of Table 4 or 5")
            return
        T = float(round(float(np.mean(estimates))))
        self.overrides["duration"] = T
        self.note("simulation length T", f"{shipped:g} s", f"{T:g} s (from {', '.join(_fmt(e) for e in estimates)})",
                  cells, "refit")

    # -- reference level and transition ----------------------------------------------------------------------
    def reference(self) -> None:
        targets = []
        for table in ("Table 4", "Table 5"):
            u = [self.fit_cell(table, r, "u_l2") for r in ("LQI", "PID", "MPC_o", "MPC_p")]
            du = [self.fit_cell(table, r, "du_l2") for r in ("LQI", "MPC_o")]
            if all(v is not None for v in u + du):
                targets.append((table, float(np.mean(u)), float(np.exp(np.mean(np.log(du))))))  # type: ignore[arg-type]
        base = self.cases["Table 4"].reference.transitions[0]
        shipped = f"{base.to:g} rad/s over [{base.start:g}, {base.end:g}] s"
        if not targets:
            self.note("reference level and transition", shipped, "kept", [],
                      "not identifiable without the ||u||2 and ||du||2 cells of Table 4 or 5")
            return

        from scipy.optimize import least_squares  # deferred: the jobs need it, the command's own process does not

        def residuals(x: np.ndarray) -> np.ndarray:
            level, end = float(x[0]), float(x[1])
            out = []
            for table, u_target, du_target in targets:
                s = self.applied(self.cases[table], {"reference.transitions[0].to": level,
                                                     "reference.transitions[0].end": end})
                u, du = ideal_input_norms(s)
                out += [math.log(u / u_target), math.log(du / du_target)]
            return np.array(out)

        start = float(base.start)
        sol = least_squares(residuals, x0=np.array([2.0, start + 3.0]),
                            bounds=([0.5, start + 0.5], [10.0, start + 20.0]), x_scale=[1.0, 1.0])
        level, end = float(sol.x[0]), float(sol.x[1])
        self.overrides["reference.transitions[0].to"] = round(level, 3)
        self.overrides["reference.transitions[0].end"] = round(end, 2)
        self.note("reference level and transition", shipped,
                  f"{level:.3f} rad/s over [{start:g}, {end:.2f}] s",
                  [f"{t} ||u||2 (all), LQI/MPC_o ||du||2" for t, _, _ in targets], "refit")

    # -- baselines ---------------------------------------------------------------------------------------------
    def baseline(self, label: str, box: dict[str, tuple[float, float]], name: str) -> None:
        tables = [t for t in CASE_CONFIGS if self.split.in_fit(t, label)]
        keys = [f"controllers.{label}.params.{k}" for k in box]
        shipped = ", ".join(f"{k} {_fmt(float(self._param(label, k)))}" for k in box)
        if not tables:
            self.note(name, shipped, "kept", [], f"not identifiable without a {label} row of Tables 3-5")
            return
        free = [FreeParameter(key, lo, hi) for key, (lo, hi) in zip(keys, box.values(), strict=True)]
        start = {p.key: math.sqrt(p.low * p.high) for p in free}
        result = fit([self.applied(self.cases[t]) for t in tables], label=label, free=free, start=start,
                     metrics=TRACKING_TARGETS, max_evaluations=self.max_evaluations)
        self.evaluations += result.evaluations
        for key in keys:
            self.overrides[key] = float(f"{result.values[key]:.4g}")
        refit = ", ".join(f"{k} {_fmt(result.values[key])}" for k, key in zip(box, keys, strict=True))
        self.note(name, shipped, f"{refit} (cost {result.cost:.3g}, {result.evaluations} evaluations)",
                  [f"{t} {label}" for t in tables], "refit")

    def _param(self, label: str, key: str) -> Any:
        spec = next(c for c in self.cases["Table 4"].to_dict()["controllers"] if c["label"] == label)
        return spec["params"][key]

    # -- Kalman tuning (Table 1) ---------------------------------------------------------------------------------
    def _kalman(self, **params: Any) -> dict[str, Any]:
        return {f"controllers.{lab}.params.{k}": v for lab in KALMAN_LABELS for k, v in params.items()}

    def _rmse(self, orders: Sequence[int], **params: Any) -> dict[int, float]:
        self.evaluations += 1
        table = order_sweep_table(self.applied(self.sweep, self._kalman(**params)), list(orders), fast=True)
        return {int(r.order): float(r.rmse_tau) for r in table.itertuples()}

    def _fit_log(self, order: int, target: float, bounds: tuple[float, float], make: Any) -> float:
        from scipy.optimize import minimize_scalar

        def cost(log10: float) -> float:
            return math.log(self._rmse([order], **make(10.0**log10))[order] / target) ** 2

        res = minimize_scalar(cost, bounds=bounds, method="bounded", options={"xatol": 0.01})
        return float(10.0 ** res.x)

    def kalman(self) -> None:
        shipped = self._param("MPC_p", "qw_steps")
        ship_scale, ship_p0 = self._param("MPC_p", "qw_scale"), self._param("MPC_p", "p0_scale")
        p0 = P0_DECADES[0]
        r0, r1 = self.fit_cell("Table 1", "0", "rmse_tau"), self.fit_cell("Table 1", "1", "rmse_tau")
        later = [self.fit_cell("Table 1", str(p), "rmse_tau") for p in SWEEP_ORDERS[2:]]
        if r0 is None:
            self.note("Kalman qw_scale", _fmt(ship_scale), "1 (the print)", [],
                      "not identifiable without Table 1 p = 0")
            scale = 1.0
        else:
            scale = self._fit_log(0, r0, (-12.0, -7.0), lambda v: {"qw_scale": v, "p0_scale": p0})
            scale = float(f"{scale:.2g}")
            self.note("Kalman qw_scale", _fmt(ship_scale), _fmt(scale), ["Table 1 p = 0 RMSE"], "refit")
        if r1 is None:
            step0 = PRINT_COV_STEP
            self.note("Kalman qw_steps[0]", _fmt(shipped[0]), "1e-2 (the print)", [],
                      "not identifiable without Table 1 p = 1")
        else:
            step0 = self._fit_log(1, r1, (-2.0, 1.0),
                                  lambda v: {"qw_scale": scale, "p0_scale": p0, "qw_steps": [v, PRINT_COV_STEP]})
            step0 = float(f"{step0:.2g}")
            self.note("Kalman qw_steps[0]", _fmt(shipped[0]), _fmt(step0), ["Table 1 p = 1 RMSE"], "refit")
        if r1 is None:
            self.note("Kalman p0_scale", _fmt(ship_p0), _fmt(p0), [], "not identifiable without Table 1 p = 1")
        else:
            for decade in P0_DECADES:
                rmse1 = self._rmse([1], qw_scale=scale, p0_scale=decade, qw_steps=[step0, PRINT_COV_STEP])[1]
                if abs(rmse1 / r1 - 1.0) > P0_TOLERANCE:
                    break
                p0 = decade
            self.note("Kalman p0_scale", _fmt(ship_p0), _fmt(p0),
                      ["Table 1 p = 1 RMSE (within 10 %)"], "refit")
        if any(v is None for v in later):
            step1 = PRINT_COV_STEP
            self.note("Kalman qw_steps[1]", _fmt(shipped[1]), "1e-2 (the print)", [],
                      "not identifiable without Table 1 p = 2..5: its only evidence is the saturation it is "
                      "compared with")
        else:
            costs = {}
            targets = [float(t) for t in later if t is not None]
            for decade in STEP_DECADES:
                rmse = self._rmse(SWEEP_ORDERS[2:], qw_scale=scale, p0_scale=p0, qw_steps=[step0, decade])
                costs[decade] = sum(math.log(rmse[p] / t) ** 2
                                    for p, t in zip(SWEEP_ORDERS[2:], targets, strict=True))
            step1 = min(costs, key=lambda d: costs[d])
            self.note("Kalman qw_steps[1]", _fmt(shipped[1]), _fmt(step1), ["Table 1 p = 2..5 RMSE"], "refit")
        self.overrides.update(self._kalman(qw_scale=scale, p0_scale=p0, qw_steps=[step0, step1]))

    def kept(self) -> None:
        for name in KEPT:
            self.note(name, "shipped", "kept", [], "a reading of the model's structure; not refit (its evidence "
                      "includes cells this split predicts)")


# ----------------------------------------------------------------------------------------------------------
# The refit as independent jobs
# ----------------------------------------------------------------------------------------------------------
#
# T and the reference (closed forms and a small least-squares fit) are a first job per split ("prepare", in a
# worker: the command's own process needs neither the fit nor scipy.optimize); after it the PID
# gains, the LQI weights and the Kalman tuning are independent: a baseline's fit runs its own controller alone
# (``calibration.evaluate`` selects it), and the order sweep holds only its sweep controller, so none of them sees
# the others' values. They are three jobs per split; the reruns with every refit value (one job per case and one
# for the sweep) follow when all three are done, and the shipped configs' runs (the same for every split) are four
# jobs shared by the splits. The values are the same as one refit after the other: each job applies exactly the
# values its runs depend on.

FIT_STAGES = ("PID", "LQI", "kalman")
PREPARE = "prepare"


def sweep_layout(rows: pd.DataFrame) -> pd.DataFrame:
    """Table 1 as the validation compares it (a sweep job's table): the rows of an order sweep (columns
    ``order_sweep.SWEEP_COLUMNS``) sorted by order and indexed by it as text, the published rows' names."""
    table = rows[list(SWEEP_COLUMNS)].sort_values("order").set_index("order")
    table.index = table.index.astype(int).astype(str)
    return table


@dataclass
class HeldoutJob:
    """One picklable unit of the held-out refit; ``run()`` returns a :class:`JobResult`.

    ``stage``: ``"prepare"`` (T and the reference of ``split``), ``"PID"``, ``"LQI"`` or ``"kalman"`` (a fit on
    ``split``'s cells, starting from ``overrides``: the prepared values),
    ``"case"`` (the metrics of ``CASE_CONFIGS[table]``) or ``"sweep"`` (Table 1), with ``overrides`` applied
    (``split`` None: the shipped configs)."""

    stage: str
    split: Split | None
    configs: str
    max_evaluations: int
    overrides: dict[str, Any] = field(default_factory=dict)
    table: str | None = None

    def __str__(self) -> str:
        what = self.stage if self.table is None else f"{self.stage} {self.table}"
        return f"held-out {'shipped' if self.split is None else 'split ' + self.split.name}: {what}"

    def run(self) -> JobResult:
        t0 = time.perf_counter()
        refit = _Refit(self.split if self.split is not None else _SHIPPED, shipped_scenarios(Path(self.configs)),
                       self.max_evaluations)
        refit.overrides = dict(self.overrides)
        table: pd.DataFrame | None = None
        if self.stage == PREPARE:
            refit.duration()
            refit.reference()
        elif self.stage == "PID":
            refit.baseline("PID", PID_BOX, "PID gains")
        elif self.stage == "LQI":
            refit.baseline("LQI", LQI_BOX, "LQI weights")
        elif self.stage == "kalman":
            refit.kalman()
        elif self.stage == "case" and self.table is not None:
            scenario = refit.cases[self.table]
            table = metrics_table(_metrics(refit.applied(scenario) if self.split is not None else scenario),
                                  scenario.labels)
        elif self.stage == "sweep":
            sweep = refit.applied(refit.sweep) if self.split is not None else refit.sweep
            table = sweep_layout(order_sweep_table(sweep, list(SWEEP_ORDERS)))
        else:
            raise ValueError(f"unknown held-out job {self.stage!r}")
        added = {k: v for k, v in refit.overrides.items() if k not in self.overrides or self.overrides[k] != v}
        return JobResult(added, refit.rows, refit.evaluations, time.perf_counter() - t0, table)


@dataclass
class JobResult:
    """What a job found: the override values it fitted, its rows of the values table, the simulations and sweeps
    it ran, its CPU seconds and (case and sweep jobs) the metrics table."""

    overrides: dict[str, Any]
    rows: list[dict[str, str]]
    evaluations: int
    seconds: float
    table: pd.DataFrame | None = None


_SHIPPED = Split("shipped", "the shipped configs", ())


@dataclass
class _SplitState:
    refit: _Refit
    seconds: float = 0.0
    fits: dict[str, JobResult] = field(default_factory=dict)
    held: dict[str, pd.DataFrame] = field(default_factory=dict)


class HeldoutPlan:
    """The held-out refit of ``splits`` as jobs with dependencies, for any executor: run :attr:`jobs`, pass each
    finished job and its outcome to :meth:`finished`, which returns the jobs that became ready; when
    :attr:`done`, :meth:`results` assembles every split's :class:`HeldoutResult`."""

    def __init__(self, *, configs: Path, splits: Sequence[Split], max_evaluations: int,
                 shipped_jobs: bool = True) -> None:
        self.configs, self.max_evaluations = str(configs), max_evaluations
        #: the shipped configs whose tables (Tables 3-5 and 1) every split is compared with (loaded once here)
        self.shipped_scenarios = shipped_scenarios(Path(configs))
        self.state: dict[str, _SplitState] = {}
        self.jobs: list[HeldoutJob] = []
        for split in splits:  # each split's chain starts with T and the reference (PREPARE), then its fits
            self.state[split.name] = _SplitState(_Refit(split, self.shipped_scenarios, max_evaluations))
            self.jobs.append(self._job(PREPARE, split, {}))
        self.shipped: dict[str, pd.DataFrame] = {}
        self.shipped_seconds = 0.0
        self.shipped_jobs = shipped_jobs
        #: the shipped tables whose jobs were submitted
        self.shipped_submitted: set[str] = set(self.shipped_scenarios) if shipped_jobs else set()
        if shipped_jobs:
            self.jobs += self._reruns(None, {})
        self.running = len(self.jobs)  # submitted and not yet finished
        self.failures: list[str] = []

    @property
    def total(self) -> int:
        """Every job of the plan (those not yet submitted included)."""
        shipped = len(CASE_CONFIGS) + 1 if self.shipped_jobs else 0
        return len(self.state) * (1 + len(FIT_STAGES) + len(CASE_CONFIGS) + 1) + shipped

    @property
    def done(self) -> bool:
        """Nothing is left to wait for: every job has finished and every shipped table is there (or a job failed)."""
        return self.running == 0 and (bool(self.failures) or len(self.shipped) == len(self.shipped_scenarios))

    def provide_shipped(self, table: str, metrics: pd.DataFrame) -> None:
        """The shipped config's table computed elsewhere (``shipped_jobs=False``: by the caller's runs of the same
        configs with the same code): ``metrics_table`` layout for Tables 3-5, :func:`sweep_layout` for Table 1, as
        the shipped jobs return them."""
        self.shipped[table] = metrics

    def missing_shipped(self, tables: Iterable[str] | None = None) -> list[HeldoutJob]:
        """The shipped jobs of ``tables`` (default: every table) that were neither provided nor submitted before,
        counted as submitted: the caller runs them and passes each to :meth:`finished`. None after a failure (the
        validation has failed already)."""
        if self.failures:
            return []
        wanted = set(self.shipped_scenarios if tables is None else tables)
        jobs = [job for job in self._reruns(None, {}) if _table_key(job) in wanted
                and _table_key(job) not in self.shipped and _table_key(job) not in self.shipped_submitted]
        self.shipped_submitted.update(_table_key(job) for job in jobs)
        self.running += len(jobs)
        return jobs

    def _fit_cost(self, job: HeldoutJob) -> float:
        """A rough cost of a fit (simulated samples), for ordering only: a baseline's fit runs its controller on
        every fit table per evaluation; the Kalman fit is a few dozen order-sweep rows when Table 1 is fitted."""
        if job.split is None or job.stage not in FIT_STAGES:
            return 0.0
        refit = self.state[job.split.name].refit
        if job.stage == "kalman":
            rows = sum(job.split.in_fit(SWEEP_TABLE, str(p)) for p in SWEEP_ORDERS)
            return 8.0 * rows * refit.sweep.n_steps
        steps = sum(s.n_steps for t, s in refit.cases.items() if job.split.in_fit(t, job.stage))
        return float(self.max_evaluations * steps)

    def _job(self, stage: str, split: Split | None, overrides: dict[str, Any],
             table: str | None = None) -> HeldoutJob:
        return HeldoutJob(stage, split, self.configs, self.max_evaluations, dict(overrides), table)

    def _reruns(self, split: Split | None, overrides: dict[str, Any]) -> list[HeldoutJob]:
        return [*(self._job("case", split, overrides, table) for table in CASE_CONFIGS),
                self._job("sweep", split, overrides, SWEEP_TABLE)]

    def finished(self, job: HeldoutJob, result: JobResult | None, error: str | None = None) -> list[HeldoutJob]:
        """Record a finished job (``result``, or ``error`` if it failed); the jobs it made ready."""
        self.running -= 1
        if result is None:
            self.failures.append(f"{job}: {error}")
            return []  # a failed fit: its split's reruns are never submitted
        key = _table_key(job)
        if job.split is None:
            self.shipped_seconds += result.seconds
            if result.table is not None:
                self.shipped[str(key)] = result.table
            return []
        state = self.state[job.split.name]
        state.seconds += result.seconds
        state.refit.evaluations += result.evaluations
        if job.stage == PREPARE:  # T and the reference first in the values table, then the fits (longest first)
            state.refit.overrides.update(result.overrides)
            state.refit.rows += result.rows
            ready = sorted((self._job(stage, job.split, state.refit.overrides) for stage in FIT_STAGES),
                           key=lambda fit: -self._fit_cost(fit))
            self.running += len(ready)
            return ready
        if job.stage in FIT_STAGES:
            state.fits[job.stage] = result
            if len(state.fits) < len(FIT_STAGES):
                return []
            for stage in FIT_STAGES:  # the order of one refit after the other
                state.refit.overrides.update(state.fits[stage].overrides)
                state.refit.rows += state.fits[stage].rows
            ready = self._reruns(job.split, state.refit.overrides)
            self.running += len(ready)
            return ready
        if result.table is not None:
            state.held[str(key)] = result.table
        return []

    def results(self) -> list[HeldoutResult]:
        """Every split's result, in the order of ``splits``."""
        if self.failures:
            raise ConfigError(f"held-out validation failed: {self.failures[0]}")
        out = []
        for state in self.state.values():
            refit = state.refit
            refit.kept()
            rows = []
            for table in [*CASE_CONFIGS, SWEEP_TABLE]:
                rows += _cells(refit, table, self.shipped[table], state.held[table])
            cells = pd.DataFrame(rows, columns=["split", "table", "row", "metric", "role", "paper", "shipped",
                                                "heldout"])
            out.append(HeldoutResult(refit.split, pd.DataFrame(refit.rows), cells, refit.evaluations,
                                     state.seconds + self.shipped_seconds, dict(refit.overrides)))
        return out


def _table_key(job: HeldoutJob) -> str:
    """The table a case or sweep job computes."""
    return str(job.table) if job.stage == "case" else SWEEP_TABLE


def heldout_fit(split: Split, *, configs: Path, max_evaluations: int = 100) -> HeldoutResult:
    """Refit on ``split``'s fit cells; run every case and the order sweep with the refit values and with the shipped
    ones; every published cell with its role in the split (fit / predicted). In this process, job after job."""
    plan = HeldoutPlan(configs=configs, splits=[split], max_evaluations=max_evaluations)
    queue = list(plan.jobs)
    while queue:
        job = queue.pop(0)
        queue += plan.finished(job, job.run())
    return plan.results()[0]


def _metrics(scenario: Scenario) -> pd.DataFrame:
    return pd.DataFrame([run_scenario_controller(scenario, label, scenario.seed).record()
                         for label in scenario.labels])


def _cells(refit: _Refit, table: str, shipped: pd.DataFrame, held: pd.DataFrame) -> list[dict[str, Any]]:
    out = []
    published = refit.paper[refit.paper.table == table]
    for r in published.itertuples():
        row, metric = str(r.row), str(r.metric)
        role = FITTED if refit.split.in_fit(table, row) else PREDICTED
        out.append({"split": refit.split.name, "table": table, "row": row, "metric": metric, "role": role,
                    "paper": float(r.value), "shipped": float(shipped.at[row, metric]),
                    "heldout": float(held.at[row, metric])})
    return out


# ----------------------------------------------------------------------------------------------------------
# Results folder
# ----------------------------------------------------------------------------------------------------------

VALUES_FILE, CELLS_FILE = "heldout_values.csv", "heldout_cells.csv"


def heldout_fingerprint(configs: Path, splits: Sequence[str], max_evaluations: int) -> str:
    """What the held-out result depends on: the split definitions, the configs, the published data and
    :func:`codebase.current_code_fingerprint`."""
    h = hashlib.sha256(repr((sorted(splits), max_evaluations, [SPLITS[s] for s in sorted(splits)])).encode())
    for name in [*CASE_CONFIGS.values(), SWEEP_CONFIG]:
        h.update((configs / name).read_bytes())
    h.update(paper_tables().to_csv(index=False).encode())
    h.update(current_code_fingerprint().encode())
    return h.hexdigest()[:16]


class HeldoutRun:
    """The held-out validation into ``out``: kept when ``out`` holds a result with the same fingerprint (unless
    ``force``), else a :class:`HeldoutPlan` whose jobs any executor can run (``motorbench heldout`` runs them on
    its own pool, ``motorbench reproduce`` beside the pipeline's tasks on the same one); :meth:`finished` writes
    the folder once the last job is done."""

    def __init__(self, *, configs: Path, out: Path, splits: Sequence[str] = tuple(SPLITS),
                 max_evaluations: int = 100, force: bool = False, shipped_jobs: bool = True) -> None:
        self.configs, self.out = Path(configs), Path(out)
        unknown = [s for s in splits if s not in SPLITS]
        if unknown:
            raise ConfigError(f"unknown split {unknown[0]!r}; allowed: {', '.join(SPLITS)}", key="split")
        self.splits, self.max_evaluations = list(splits), max_evaluations
        self.fingerprint = heldout_fingerprint(self.configs, self.splits, max_evaluations)
        manifest = self._manifest()
        if self.out.exists() and manifest is None:
            raise ResultsConflict("exists and is not a held-out folder (no readable manifest.json of kind heldout); "
                                  "it is never replaced: use another --out", file=str(self.out))
        self.kept = (not force and manifest is not None and manifest.get("fingerprint") == self.fingerprint
                     and (self.out / CELLS_FILE).is_file() and (self.out / VALUES_FILE).is_file())
        self.previous = manifest.get("fingerprint") if manifest is not None else None
        self.plan = None if self.kept else HeldoutPlan(configs=self.configs, splits=[SPLITS[s] for s in self.splits],
                                                       max_evaluations=max_evaluations, shipped_jobs=shipped_jobs)
        self.t0 = time.perf_counter()
        self.written = False

    def _manifest(self) -> dict[str, Any] | None:
        try:
            manifest = json.loads((self.out / "manifest.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        return manifest if isinstance(manifest, dict) and manifest.get("kind") == "heldout" else None

    @property
    def jobs(self) -> list[HeldoutJob]:
        return [] if self.plan is None else list(self.plan.jobs)

    def describe(self) -> str:
        """One line: what this run does with the held-out result."""
        if self.kept:
            return (f"held-out validation: kept {self.out} (fingerprint {self.fingerprint}: same configs, published "
                    "cells, code and library versions; --force refits)")
        why = "" if self.previous is None else f" (fingerprint {self.previous} -> {self.fingerprint})"
        return f"held-out validation: refitting into {self.out}{why}"

    def finished(self, job: HeldoutJob, result: JobResult | None, error: str | None = None) -> list[HeldoutJob]:
        """Record a finished job; the jobs it made ready. Writes the folder after the last one."""
        if self.plan is None:
            return []
        ready = self.plan.finished(job, result, error)
        self._write_if_done()
        return ready

    def provide_shipped(self, table: str, metrics: pd.DataFrame) -> None:
        """:meth:`HeldoutPlan.provide_shipped`; writes the folder if that was the last piece."""
        if self.plan is not None:
            self.plan.provide_shipped(table, metrics)
            self._write_if_done()

    def missing_shipped(self, tables: Iterable[str] | None = None) -> list[HeldoutJob]:
        """:meth:`HeldoutPlan.missing_shipped` (none when the result is kept)."""
        return [] if self.plan is None else self.plan.missing_shipped(tables)

    def _write_if_done(self) -> None:
        if self.plan is not None and self.plan.done and not self.plan.failures and not self.written:
            self._write(self.plan.results())
            self.written = True

    def complete(self) -> Path:
        """The folder, after every job has finished (a failed job: ConfigError naming it). A kept result is marked
        as reused by this run (``reused`` in its manifest, shown by the report)."""
        if self.plan is not None:
            if self.plan.failures:
                raise ConfigError(f"held-out validation failed: {self.plan.failures[0]}")
            if not self.plan.done:
                raise ConfigError("held-out validation did not finish (jobs were not run)")
            return self.out
        manifest = self._manifest() or {}
        manifest["reused"] = now_iso()
        atomic_write_text(self.out / "manifest.json", json.dumps(manifest, indent=2, default=str) + "\n")
        return self.out

    def _write(self, ordered: Sequence[HeldoutResult]) -> None:
        values = pd.concat([r.values.assign(split=r.split.name) for r in ordered], ignore_index=True)
        cells = pd.concat([r.cells for r in ordered], ignore_index=True)
        manifest = {
            "kind": "heldout", "fingerprint": self.fingerprint, "code_fingerprint": current_code_fingerprint(),
            "date": now_iso(),
            "splits": {r.split.name: {"description": r.split.description, "seconds": round(r.seconds, 1),
                                      "evaluations": r.evaluations, "overrides": r.overrides} for r in ordered},
            "wall_seconds": round(time.perf_counter() - self.t0, 1), "max_evaluations": self.max_evaluations,
            **provenance(),
        }

        def write(folder: Path) -> None:
            atomic_write_text(folder / VALUES_FILE, values[["split", *[c for c in values.columns if c != "split"]]]
                              .to_csv(index=False, lineterminator="\n"))
            atomic_write_text(folder / CELLS_FILE, cells.to_csv(index=False, lineterminator="\n"))
            atomic_write_text(folder / "manifest.json", json.dumps(manifest, indent=2, default=str) + "\n")

        replace_folder(self.out, write)


def run_heldout(*, configs: Path, out: Path, splits: Sequence[str] = tuple(SPLITS), workers: int | None = 2,
                max_evaluations: int = 100, force: bool = False, progress: bool = True) -> Path:
    """Run the splits' jobs on ``workers`` processes and write ``out``: heldout_values.csv, heldout_cells.csv,
    manifest.json. A folder whose manifest has the same fingerprint (splits, configs, published data, code) is
    kept unless ``force``."""
    from .executors import make_executor

    run = HeldoutRun(configs=configs, out=out, splits=splits, max_evaluations=max_evaluations, force=force)
    if run.plan is None:
        return run.complete()
    plan = run.plan

    def then(outcome: Any) -> list[HeldoutJob]:
        bar.advance(task)
        return run.finished(outcome.item, outcome.result if outcome.ok else None, str(outcome.error))

    with make_executor("process", workers=workers or 1) as engine, \
            Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                     disable=not progress, transient=False) as bar:
        task = bar.add_task(f"held-out validation ({', '.join(run.splits)})", total=plan.total)
        for _ in engine.map_unordered(run_heldout_job, run.jobs, describe=str, then=then):
            pass
    return run.complete()


def run_heldout_job(job: HeldoutJob) -> JobResult:
    """The executor entry point of a held-out job."""
    return job.run()
