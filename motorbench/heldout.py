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

    motorbench heldout --out results/heldout            # splits A and B, 3-4 CPU-minutes each, 2 workers
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from scipy.optimize import least_squares, minimize_scalar

from .atomic import atomic_write_text
from .calibration import TRACKING_TARGETS, FreeParameter, fit, ideal_input_norms, noise_floor
from .closed_loop import run_scenario_controller
from .errors import ConfigError
from .fitted import FITTED, PREDICTED
from .order_sweep import order_sweep_table
from .paper import paper_tables
from .report import metrics_table
from .results import provenance
from .scenario import Scenario, load_scenario

__all__ = ["SPLITS", "HeldoutResult", "Split", "heldout_fit", "run_heldout"]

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


class _Refit:
    """One split's refit, value by value (the order matters: T and the reference first, the baselines on them)."""

    def __init__(self, split: Split, configs: Path, max_evaluations: int) -> None:
        self.split, self.max_evaluations = split, max_evaluations
        self.paper = paper_tables()
        self.cases = {t: load_scenario(configs / name) for t, name in CASE_CONFIGS.items()}
        self.sweep = load_scenario(configs / SWEEP_CONFIG)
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
        table = order_sweep_table(self.applied(self.sweep, self._kalman(**params)), list(orders))
        return {int(r.order): float(r.rmse_tau) for r in table.itertuples()}

    def _fit_log(self, order: int, target: float, bounds: tuple[float, float], make: Any) -> float:
        def cost(log10: float) -> float:
            return math.log(self._rmse([order], **make(10.0**log10))[order] / target) ** 2

        res = minimize_scalar(cost, bounds=bounds, method="bounded", options={"xatol": 0.01})
        return float(10.0 ** res.x)

    def kalman(self) -> None:
        shipped = self._param("MPC_p", "qw_steps")
        ship_scale, ship_p0 = self._param("MPC_p", "qw_scale"), self._param("MPC_p", "p0_scale")
        p0 = P0_DECADES[0]
        r0, r1 = self.fit_cell("Table 1", "0", "rmse_tau"), self.fit_cell("Table 1", "1", "rmse_tau")
        later = [self.fit_cell("Table 1", str(p), "rmse_tau") for p in range(2, 6)]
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
                rmse = self._rmse(range(2, 6), qw_scale=scale, p0_scale=p0, qw_steps=[step0, decade])
                costs[decade] = sum(math.log(rmse[p] / t) ** 2 for p, t in zip(range(2, 6), targets, strict=True))
            step1 = min(costs, key=lambda d: costs[d])
            self.note("Kalman qw_steps[1]", _fmt(shipped[1]), _fmt(step1), ["Table 1 p = 2..5 RMSE"], "refit")
        self.overrides.update(self._kalman(qw_scale=scale, p0_scale=p0, qw_steps=[step0, step1]))

    def kept(self) -> None:
        for name in KEPT:
            self.note(name, "shipped", "kept", [], "a reading of the model's structure; not refit (its evidence "
                      "includes cells this split predicts)")


def heldout_fit(split: Split, *, configs: Path, max_evaluations: int = 100) -> HeldoutResult:
    """Refit on ``split``'s fit cells; run every case and the order sweep with the refit values and with the shipped
    ones; every published cell with its role in the split (fit / predicted)."""
    t0 = time.perf_counter()
    refit = _Refit(split, Path(configs), max_evaluations)
    refit.duration()
    refit.reference()
    refit.baseline("PID", PID_BOX, "PID gains")
    refit.baseline("LQI", LQI_BOX, "LQI weights")
    refit.kalman()
    refit.kept()
    rows = []
    for table, scenario in refit.cases.items():
        shipped = metrics_table(_metrics(scenario), scenario.labels)
        held = metrics_table(_metrics(refit.applied(scenario)), scenario.labels)
        rows += _cells(refit, table, shipped, held)
    orders = list(range(6))
    shipped_sweep = order_sweep_table(refit.sweep, orders).set_index("order")
    held_sweep = order_sweep_table(refit.applied(refit.sweep), orders).set_index("order")
    shipped_sweep.index = shipped_sweep.index.astype(str)
    held_sweep.index = held_sweep.index.astype(str)
    rows += _cells(refit, "Table 1", shipped_sweep, held_sweep)
    cells = pd.DataFrame(rows, columns=["split", "table", "row", "metric", "role", "paper", "shipped", "heldout"])
    return HeldoutResult(split, pd.DataFrame(refit.rows), cells, refit.evaluations, time.perf_counter() - t0,
                         dict(refit.overrides))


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


def _fingerprint(configs: Path, splits: Sequence[str], max_evaluations: int) -> str:
    """What the held-out result depends on besides the code: the split definitions, the configs, the data."""
    h = hashlib.sha256(repr((sorted(splits), max_evaluations, [SPLITS[s] for s in sorted(splits)])).encode())
    for name in [*CASE_CONFIGS.values(), SWEEP_CONFIG]:
        h.update((configs / name).read_bytes())
    h.update(paper_tables().to_csv(index=False).encode())
    return h.hexdigest()[:16]


def _split_task(item: tuple[str, str, int]) -> HeldoutResult:
    name, configs, max_evaluations = item
    return heldout_fit(SPLITS[name], configs=Path(configs), max_evaluations=max_evaluations)


def run_heldout(*, configs: Path, out: Path, splits: Sequence[str] = tuple(SPLITS), workers: int | None = 2,
                max_evaluations: int = 100, force: bool = False, progress: bool = True) -> Path:
    """Run the splits (one worker each) and write ``out``: heldout_values.csv, heldout_cells.csv, manifest.json.

    A folder whose manifest has the same fingerprint (splits, configs, published data) is kept unless ``force``."""
    from .executors import make_executor

    configs, out = Path(configs), Path(out)
    unknown = [s for s in splits if s not in SPLITS]
    if unknown:
        raise ConfigError(f"unknown split {unknown[0]!r}; allowed: {', '.join(SPLITS)}", key="split")
    fingerprint = _fingerprint(configs, splits, max_evaluations)
    manifest_path = out / "manifest.json"
    if not force and manifest_path.is_file() and (out / CELLS_FILE).is_file():
        try:
            if json.loads(manifest_path.read_text(encoding="utf-8")).get("fingerprint") == fingerprint:
                return out
        except ValueError:
            pass
    t0 = time.perf_counter()
    results: dict[str, HeldoutResult] = {}
    with make_executor("process", workers=min(workers or 1, len(splits))) as engine, \
            Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                     disable=not progress, transient=False) as bar:
        task = bar.add_task(f"held-out validation ({', '.join(splits)}; minutes)", total=len(splits))
        for outcome in engine.map_unordered(_split_task, [(s, str(configs), max_evaluations) for s in splits],
                                            describe=lambda item: f"held-out split {item[0]}"):
            if not outcome.ok:
                raise ConfigError(f"held-out split {outcome.item[0]} failed: {outcome.error}")
            if outcome.result is not None:
                results[outcome.item[0]] = outcome.result
            bar.advance(task)
    ordered = [results[s] for s in splits]
    values = pd.concat([r.values.assign(split=r.split.name) for r in ordered], ignore_index=True)
    cells = pd.concat([r.cells for r in ordered], ignore_index=True)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / VALUES_FILE, values[["split", *[c for c in values.columns if c != "split"]]].to_csv(
        index=False, lineterminator="\n"))
    atomic_write_text(out / CELLS_FILE, cells.to_csv(index=False, lineterminator="\n"))
    manifest = {
        "kind": "heldout", "fingerprint": fingerprint, "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "splits": {r.split.name: {"description": r.split.description, "seconds": round(r.seconds, 1),
                                  "evaluations": r.evaluations, "overrides": r.overrides} for r in ordered},
        "wall_seconds": round(time.perf_counter() - t0, 1), "max_evaluations": max_evaluations, **provenance(),
    }
    atomic_write_text(manifest_path, json.dumps(manifest, indent=2, default=str) + "\n")
    return out
