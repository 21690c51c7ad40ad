"""Polynomial-order sensitivity of the disturbance estimate: Sec. 4.6, Algorithm 1, Table 1 and Figure 3.

Algorithm 1 fixes one set of base signals (one load-torque realisation and one measurement-noise realisation,
constant reference) and runs one Kalman filter per order p on the same (u(k), y_m(k)). The paper does not say how
u and y are generated; ``order_sweep.signals`` chooses:

``open_loop``    u(k) is the constant equilibrium input of the constant reference y* = ``reference.initial``
                 (flat feed-forward (48); the scenario's transitions are not used here); the
                 plant, driven by u and the scenario's load torque, gives y(k); y_m = y + n_y (89).
``closed_loop``  u(k), y_m(k) are recorded from the sweep controller (``order_sweep.controller``, a flat MPC) in
                 closed loop on the scenario.

Each filter uses the controller's Kalman tuning with the covariances built for its order by the rule of (74)-(75)
(Sec. 4.6: "the disturbance covariance matrix was scaled accordingly to p"); tau_hat is reconstructed from xi_hat as
the scenario's ``metrics.tau_hat`` says, and the metrics are those of Sec. 4.6 on e_tau = tau_L - tau_hat.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from .closed_loop import run_scenario_controller
from .controllers.base import parse_params
from .controllers.flat_mpc import FlatMPCParams, flat_kalman_filter
from .errors import ParameterError, TaskFailed
from .executors import Executor, InlineExecutor
from .factory import build_context, build_plant, build_signals, initial_state
from .flat import TorqueReconstructor, feedforward
from .metrics import ESTIMATION_METRICS, estimation_metrics
from .paper import SWEEP_TABLE, paper_tables
from .plots import plot_metric_grid, plot_order_sweep
from .results import MANIFEST_FORMAT, ScenarioStore, atomic_write_text, command_line, jsonable, now_iso, provenance
from .scenario import Scenario, dump_scenario, parse_scenario

SWEEP_COLUMNS = ("order", *ESTIMATION_METRICS)


def base_signals(scenario: Scenario, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fixed (u, y_m, tau_L) of Algorithm 1, line 1."""
    spec = scenario.sweep_controller()
    if scenario.order_sweep.signals == "closed_loop":
        series = run_scenario_controller(scenario, spec.label, seed).series
        return series["u"].to_numpy(), series["y_meas"].to_numpy(), series["tau_load"].to_numpy()
    signals = build_signals(scenario, seed)
    plant = build_plant(scenario)
    context = build_context(scenario)
    y_ref = float(signals.y_ref[0])
    u = float(feedforward(context.params, y_ref, 0.0, 0.0))
    omega, current = initial_state(scenario, plant, signals)
    n = signals.n_steps
    y = np.empty(n)
    for k, tau in enumerate(signals.tau_load.tolist()):
        y[k] = omega
        omega, current = plant.step(omega, current, u, tau)
    return np.full(n, u), y + signals.speed_noise, signals.tau_load


def estimate_disturbance(scenario: Scenario, order: int, u: np.ndarray, y_meas: np.ndarray) -> np.ndarray:
    """xi_hat(k|k) of a Kalman filter of order ``order`` run over fixed (u, y_m) (Algorithm 1, lines 3-7)."""
    spec = scenario.sweep_controller()
    params = parse_params(FlatMPCParams, spec.params_dict(), label=spec.label)
    kf = flat_kalman_filter(build_context(scenario), params, order=order, label=spec.label)
    xi = np.empty(u.size)
    for k, (uk, yk) in enumerate(zip(u.tolist(), y_meas.tolist(), strict=True)):
        xi[k] = kf.update(yk)[2]
        kf.predict(uk)
    return xi


def estimation_row(scenario: Scenario, order: int, u: np.ndarray, y_meas: np.ndarray,
                   tau_load: np.ndarray) -> dict[str, float]:
    """One row of Table 1: the metrics of Sec. 4.6 on tau_L - tau_hat for the filter of order ``order``."""
    reconstruct = TorqueReconstructor(build_context(scenario).params, scenario.sampling_time, scenario.metrics.tau_hat)
    tau_hat = reconstruct(estimate_disturbance(scenario, order, u, y_meas))
    return {"order": order, **estimation_metrics(tau_load, tau_hat)}


def closed_loop_row(scenario: Scenario, order: int, seed: int) -> dict[str, float]:
    """One row of the closed-loop variant: the sweep controller with order ``order`` (its tuning otherwise
    unchanged) run on the scenario; tracking and estimation metrics and the step-time statistics."""
    spec = scenario.sweep_controller()
    run = scenario.select([spec.label]).with_overrides({f"controllers.{spec.label}.params.order": order})
    out = run_scenario_controller(run, spec.label, seed)
    return {"order": order, **out.metrics, "step_time_median": out.stats["step_time_median"],
            "step_time_p99": out.stats["step_time_p99"], "qp_fallbacks": out.stats["qp_fallbacks"]}


def order_sweep_table(
    scenario: Scenario,
    orders: Sequence[int] | None = None,
    *,
    seed: int | None = None,
    on_order: Callable[[int], None] | None = None,
) -> pd.DataFrame:
    """Table 1: RMSE, MAE, e_max and STD of tau_L - tau_hat for every order (Algorithm 1, lines 2-9)."""
    orders = list(scenario.order_sweep.orders if orders is None else orders)
    seed = scenario.seed if seed is None else seed
    signals = base_signals(scenario, seed)
    rows = []
    for order in orders:
        rows.append(estimation_row(scenario, order, *signals))
        if on_order is not None:
            on_order(order)
    return pd.DataFrame(rows, columns=list(SWEEP_COLUMNS))


@dataclass(frozen=True)
class SweepTask:
    """A picklable row of a sweep: the resolved scenario (``Scenario.to_dict()``), one order, and which table.

    ``kind`` is ``"estimate"`` (Table 1: one filter over the fixed base signals ``signals`` = (u, y_m, tau_L)) or
    ``"closed_loop"`` (the sweep controller in closed loop with this order, for ``seed``).
    """

    kind: str
    scenario: dict[str, Any]
    source: str
    order: int
    seed: int
    signals: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def __str__(self) -> str:
        return f"p = {self.order} ({self.kind})"


def run_sweep_task(task: SweepTask) -> dict[str, float]:
    """The executor entry point: re-validate the resolved scenario and compute one row."""
    scenario = parse_scenario(task.scenario, source=task.source)
    if task.kind == "estimate":
        if task.signals is None:
            raise ParameterError(f"{task}: an estimate task needs its base signals")
        return estimation_row(scenario, task.order, *task.signals)
    return closed_loop_row(scenario, task.order, task.seed)


def run_order_sweep(*, scenario: Scenario, orders: Sequence[int], out: Path, progress: bool = True,
                    closed_loop: bool | None = None, executor: Executor | None = None) -> Path:
    """``motorbench sweep-order``: Table 1 (and its closed-loop variant) written to ``out/<scenario>/``.

    ``closed_loop`` (default: the config's ``order_sweep.closed_loop``) adds the closed-loop variant.
    Every order's row of each table is one task on ``executor`` (default: in this process). If any fails, nothing
    is written and TaskFailed names the order. Folder: config.yaml, manifest.json, order_sweep.csv,
    order_sweep_closed_loop.csv, plots/order_sweep.png, plots/order_sweep_closed_loop.png; written complete in a
    temporary folder and swapped into place.
    """
    started, t0 = now_iso(), time.perf_counter()
    orders = list(orders)
    closed_loop = scenario.order_sweep.closed_loop if closed_loop is None else closed_loop
    seed = scenario.seed
    resolved, source = scenario.to_dict(), scenario.source
    signals = base_signals(scenario, seed)
    tasks = [SweepTask("closed_loop", resolved, source, order, seed) for order in orders] if closed_loop else []
    tasks += [SweepTask("estimate", resolved, source, order, seed, signals) for order in orders]  # the short ones last
    engine = executor if executor is not None else InlineExecutor()
    rows: dict[tuple[str, int], dict[str, float]] = {}
    failures: list[str] = []
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  disable=not progress, transient=False) as bar:
        task_id = bar.add_task(f"{scenario.name}: order sweep", total=len(tasks))
        for outcome in engine.map_unordered(run_sweep_task, tasks, describe=str):
            if outcome.ok:
                rows[(outcome.item.kind, outcome.item.order)] = outcome.result  # type: ignore[assignment]
            else:
                failures.append(f"{outcome.item}: {outcome.error}")
            bar.advance(task_id)
    if failures:
        raise TaskFailed(f"{scenario.name}: order sweep failed, nothing written: " + "; ".join(failures))
    table = pd.DataFrame([rows[("estimate", p)] for p in orders], columns=list(SWEEP_COLUMNS))
    closed = pd.DataFrame([rows[("closed_loop", p)] for p in orders]) if closed_loop else None
    manifest = {
        "format": MANIFEST_FORMAT, "kind": "order_sweep", "scenario": scenario.name, "source": scenario.source,
        **provenance(), "date": started, "finished": now_iso(), "command": command_line(),
        "wall_time": time.perf_counter() - t0, "seeds": [seed], "orders": orders,
        "signals": scenario.order_sweep.signals, "controller": scenario.sweep_controller().label, "status": "ok",
        "executor": {"name": engine.name, "workers": getattr(engine, "workers", 1)},
    }

    def write(folder: Path) -> None:
        dump_scenario(scenario, folder / "config.yaml")
        table.to_csv(folder / "order_sweep.csv", index=False)
        (folder / "plots").mkdir()
        plot_order_sweep(_with_paper(table, scenario), folder / "plots" / "order_sweep.png", title=scenario.name)
        if closed is not None:
            closed.to_csv(folder / "order_sweep_closed_loop.csv", index=False)
            plot_metric_grid(closed.assign(label=scenario.sweep_controller().label),
                             folder / "plots" / "order_sweep_closed_loop.png", x="order",
                             title=f"{scenario.name}: closed-loop metrics of the flat MPC against p")
        atomic_write_text(folder / "manifest.json", json.dumps(jsonable(manifest), indent=2) + "\n")

    return ScenarioStore(out, scenario.name).publish(write)


def _with_paper(table: pd.DataFrame, scenario: Scenario) -> pd.DataFrame:
    """The sweep table plus, when the scenario reproduces Table 1, the paper's rows as a second curve."""
    if scenario.paper_table != SWEEP_TABLE:
        return table
    paper = paper_tables()
    paper = paper[paper.table == "Table 1"].pivot_table(index="row", columns="metric", values="value")
    paper = paper.reset_index().rename(columns={"row": "order"}).astype({"order": int})
    paper = paper[paper.order.isin(table.order)]
    return pd.concat([table.assign(variant="motorbench"), paper.assign(variant="paper (Table 1)")],
                     ignore_index=True)
