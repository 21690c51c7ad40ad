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

``motorbench sweep-order`` (:func:`run_order_sweep`) writes ``OUT/<name>-order-sweep/`` through the shared pipeline
(pipeline.py: resume, executors, plots in the pool, atomic assembly): one task per (table, order, seed), Table 1 in
``order_sweep.csv`` (columns ``order, rmse_tau, mae_tau, emax_tau, std_tau``; with several seeds a leading
``seed`` column, one base realisation per seed), the closed-loop variant in ``order_sweep_closed_loop.csv``, Fig. 3
in ``plots/order_sweep.png`` (mean over seeds) and ``tasks/<table>-p<order>@seed<S>.json`` to resume from.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .atomic import atomic_write_text
from .closed_loop import TaskOutput, estimated_cost, run_scenario_controller
from .controllers.base import parse_params
from .controllers.flat_mpc import FlatMPCParams, flat_kalman_filter
from .executors import Executor
from .factory import build_context, build_plant, build_signals, initial_state, plant_key
from .flat import TorqueReconstructor, feedforward
from .metrics import ESTIMATION_METRICS, estimation_metrics
from .options import SeedSpec, apply_overrides, seed_spec
from .paper import SWEEP_TABLE, paper_tables
from .pipeline import FolderPlan, PlannedTask, PlotJob, check_workers, execute
from .recent import Recent
from .results import TaskRecord, jsonable, task_fingerprint
from .scenario import Scenario, parse_scenario
from .validation import validate_scenario

SWEEP_COLUMNS = ("order", *ESTIMATION_METRICS)


def base_signals(scenario: Scenario, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fixed (u, y_m, tau_L) of Algorithm 1, line 1.

    The open-loop signals do not depend on the controllers (the input is the feed-forward of the constant
    reference on the design model), so they are computed once per process for the last few (scenario without
    its controllers, seed) and shared, read-only, by every call: a Kalman fit evaluates dozens of filter tunings
    on the same signals."""
    spec = scenario.sweep_controller()
    if scenario.order_sweep.signals == "closed_loop":
        series = run_scenario_controller(scenario, spec.label, seed).series
        if series is None:
            raise ValueError("the closed loop of the sweep controller returned no time series")
        return series["u"].to_numpy(), series["y_meas"].to_numpy(), series["tau_load"].to_numpy()
    return _OPEN_LOOP.get(plant_key(scenario, seed), lambda: _open_loop_signals(scenario, seed))


_OPEN_LOOP: Recent[tuple[np.ndarray, np.ndarray, np.ndarray]] = Recent(4)


def _open_loop_signals(scenario: Scenario, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The open-loop (u, y_m, tau_L), read-only (shared by every caller)."""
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
    found = (np.full(n, u), y + signals.speed_noise, signals.tau_load)
    for array in found:
        array.setflags(write=False)
    return found


def estimate_disturbance(scenario: Scenario, order: int, u: np.ndarray, y_meas: np.ndarray, *,
                         fast: bool = False) -> np.ndarray:
    """xi_hat(k|k) of a Kalman filter of order ``order`` run over fixed (u, y_m) (Algorithm 1, lines 3-7); ``fast``:
    the filter's recursion as one banded solve (``KalmanFilter.filter_record``; ~1e-15 relative, for fits)."""
    spec = scenario.sweep_controller()
    params = parse_params(FlatMPCParams, spec.params_dict(), label=spec.label)
    kf = flat_kalman_filter(build_context(scenario), params, order=order, label=spec.label)
    # update(y(k)), predict(u(k)) for every k, from the schedule
    return kf.filter_record(u, y_meas, fast=fast)[:, 2].copy()


def estimation_row(scenario: Scenario, order: int, u: np.ndarray, y_meas: np.ndarray,
                   tau_load: np.ndarray, *, fast: bool = False) -> dict[str, float]:
    """One row of Table 1: the metrics of Sec. 4.6 on tau_L - tau_hat for the filter of order ``order``
    (``fast``: see :func:`estimate_disturbance`)."""
    reconstruct = TorqueReconstructor(build_context(scenario).params, scenario.sampling_time, scenario.metrics.tau_hat)
    tau_hat = reconstruct(estimate_disturbance(scenario, order, u, y_meas, fast=fast), fast=fast)
    return {"order": order, **estimation_metrics(tau_load, tau_hat)}


def closed_loop_scenario(scenario: Scenario, order: int) -> Scenario:
    """The closed loop of a row of the closed-loop variant: the sweep controller alone, with order ``order`` (its
    tuning otherwise unchanged)."""
    label = scenario.sweep_controller().label
    return scenario.select([label]).with_overrides({f"controllers.{label}.params.order": order})


def closed_loop_row(scenario: Scenario, order: int, seed: int) -> dict[str, float]:
    """One row of the closed-loop variant: :func:`closed_loop_scenario` run on the scenario; tracking and
    estimation metrics and the step-time statistics."""
    run = closed_loop_scenario(scenario, order)
    return closed_loop_metrics(order, run_scenario_controller(run, scenario.sweep_controller().label, seed))


def closed_loop_metrics(order: int, out: TaskOutput) -> dict[str, float]:
    """The row of order ``order`` from the output of its closed loop (``closed_loop.run_scenario_controller``)."""
    return {"order": order, **out.metrics, "step_time_median": out.stats["step_time_median"],
            "step_time_p99": out.stats["step_time_p99"], "qp_fallbacks": out.stats["qp_fallbacks"]}


def order_sweep_table(
    scenario: Scenario,
    orders: Sequence[int] | None = None,
    *,
    seed: int | None = None,
    on_order: Callable[[int], None] | None = None,
    fast: bool = False,
) -> pd.DataFrame:
    """Table 1: RMSE, MAE, e_max and STD of tau_L - tau_hat for every order (Algorithm 1, lines 2-9). ``fast``:
    each filter's recursion as one banded solve, equal to ~1e-15 relative but not to the bit; only for fits,
    whose results are rounded (the shipped Table 1 and ``motorbench sweep-order`` keep the loop)."""
    orders = list(scenario.order_sweep.orders if orders is None else orders)
    seed = scenario.seed if seed is None else seed
    signals = base_signals(scenario, seed)
    rows = []
    for order in orders:
        rows.append(estimation_row(scenario, order, *signals, fast=fast))
        if on_order is not None:
            on_order(order)
    return pd.DataFrame(rows, columns=list(SWEEP_COLUMNS))


#: What each table of an order sweep is called in task names and files.
ESTIMATE, CLOSED_LOOP = "estimate", "closed_loop"


def order_sweep_folder_name(scenario: Scenario) -> str:
    """``<name>-order-sweep``: never the folder of ``motorbench run`` on the same config."""
    return f"{scenario.name}-order-sweep"


@lru_cache(maxsize=4)
def _base_signals_of(resolved: str, source: str, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The base signals of a resolved scenario (JSON), computed once per process for all its orders."""
    return base_signals(parse_scenario(json.loads(resolved), source=source), seed)


@dataclass(frozen=True)
class OrderTask:
    """A picklable row of an order sweep: the resolved scenario (``Scenario.to_dict()``), one order, one seed and
    which table (``ESTIMATE``: Table 1, one filter over the fixed base signals; ``CLOSED_LOOP``: the sweep
    controller in closed loop with this order)."""

    kind: str
    scenario: dict[str, Any]
    source: str
    order: int
    seed: int

    @property
    def key(self) -> str:
        return f"{self.kind}-p{self.order}@seed{self.seed}"

    def run(self) -> TaskOutput:
        """Re-validate the resolved scenario and compute the row."""
        scenario = parse_scenario(self.scenario, source=self.source)
        spec = scenario.sweep_controller()
        t0 = time.perf_counter()
        if self.kind == ESTIMATE:
            signals = _base_signals_of(json.dumps(jsonable(self.scenario), sort_keys=True), self.source, self.seed)
            row = estimation_row(scenario, self.order, *signals)
        else:
            row = closed_loop_row(scenario, self.order, self.seed)
        return TaskOutput(label=spec.label, type=spec.type, seed=self.seed, metrics=row, series=None,
                          stats={"wall_time": time.perf_counter() - t0})

    def reuse(self, out: TaskOutput) -> TaskOutput:
        """A closed-loop row from the output of the same closed loop run by another task of the same run (the
        pipeline checks they are the same: the same ``results.task_fingerprint``, which covers the sweep
        controller's label and type, so the row keeps ``out``'s); its step times are that run's, its wall time 0.
        Only for ``CLOSED_LOOP`` rows (an ``ESTIMATE`` row has no identity, so it never gets here)."""
        if self.kind != CLOSED_LOOP:
            raise ValueError(f"only a closed-loop row is taken from a closed loop's output, not {self.key}")
        return TaskOutput(label=out.label, type=out.type, seed=self.seed,
                          metrics=closed_loop_metrics(self.order, out), series=None, stats={"wall_time": 0.0})


def _rows(records: Sequence[TaskRecord], tasks: Sequence[PlannedTask], kind: str, several: bool) -> pd.DataFrame:
    rows = [{**({"seed": rec.seed} if several else {}),
             **{k: v for k, v in rec.record.items() if k not in ("label", "type", "seed")}}
            for task, rec in zip(tasks, records, strict=True) if rec.ok and task.info["table"] == kind]
    return pd.DataFrame(rows)


def order_sweep_plots(out_dir: Path, *, table: pd.DataFrame, closed: pd.DataFrame | None, label: str,
                      title: str) -> list[Path]:
    """Fig. 3 (``table``: Table 1 with the paper's rows when the scenario reproduces it) and the closed-loop
    metrics against p."""
    from .plots import plot_metric_grid, plot_order_sweep  # matplotlib only where figures are drawn

    paths = [plot_order_sweep(table, out_dir / "order_sweep.png", title=title)]
    if closed is not None and not closed.empty:
        paths.append(plot_metric_grid(closed.assign(label=label), out_dir / "order_sweep_closed_loop.png",
                                      x="order", title=f"{title}: closed-loop metrics of the flat MPC against p"))
    return paths


def plan_order_sweep(scenario: Scenario, orders: Sequence[int] | None = None, *,
                     closed_loop: bool | None = None) -> FolderPlan:
    """The folder ``OUT/<name>-order-sweep/``: one task per (table, order, seed); Table 1 in order_sweep.csv
    (with a leading ``seed`` column when several seeds ran), the closed-loop variant in
    order_sweep_closed_loop.csv."""
    orders = list(scenario.order_sweep.orders if orders is None else orders)
    closed_loop = scenario.order_sweep.closed_loop if closed_loop is None else closed_loop
    spec, data, several = scenario.sweep_controller(), scenario.to_dict(), len(scenario.seed_list) > 1
    kinds = [CLOSED_LOOP, ESTIMATE] if closed_loop else [ESTIMATE]
    loops = {order: closed_loop_scenario(scenario, order) for order in orders} if closed_loop else {}
    tasks = []
    for kind in kinds:
        for order in orders:
            for seed in scenario.seed_list:
                job = OrderTask(kind, data, scenario.source, order, seed)
                extra = {"table": kind, "order": order, "signals": scenario.order_sweep.signals}
                cost = estimated_cost(scenario, spec.type) if kind == CLOSED_LOOP else 2.0 * scenario.n_steps
                # a closed-loop row is the closed loop of closed_loop_scenario: the same as another folder's task
                # with the same fingerprint of that loop (reproduce: the run folder's controller at this order)
                identity = task_fingerprint(loops[order].to_dict(), spec.label, seed) if kind == CLOSED_LOOP else ""
                tasks.append(PlannedTask(key=job.key, file=job.key, label=spec.label, type=spec.type, seed=seed,
                                         fingerprint=task_fingerprint(data, spec.label, seed, extra), job=job,
                                         cost=cost, info={"table": kind, "order": order}, identity=identity))

    def write(folder: Path, records: Sequence[TaskRecord]) -> dict[str, str]:
        table = _rows(records, tasks, ESTIMATE, several).reindex(
            columns=["seed", *SWEEP_COLUMNS] if several else list(SWEEP_COLUMNS))
        atomic_write_text(folder / "order_sweep.csv", table.to_csv(index=False, lineterminator="\n"))
        files = {"order_sweep": "order_sweep.csv"}
        closed = _rows(records, tasks, CLOSED_LOOP, several) if closed_loop else pd.DataFrame()
        if not closed.empty:  # (a closed-loop table whose every row failed is not written)
            atomic_write_text(folder / "order_sweep_closed_loop.csv", closed.to_csv(index=False, lineterminator="\n"))
            files["order_sweep_closed_loop"] = "order_sweep_closed_loop.csv"
        return files

    def plots(records: Sequence[TaskRecord], series: Mapping[str, Any]) -> PlotJob | None:
        table = _rows(records, tasks, ESTIMATE, several)
        if table.empty:
            return None
        mean = table.groupby("order", sort=True)[list(SWEEP_COLUMNS[1:])].mean().reset_index()
        closed = _rows(records, tasks, CLOSED_LOOP, several) if closed_loop else None
        if closed is not None and several and not closed.empty:
            closed = closed.drop(columns="seed").groupby("order", sort=True).mean().reset_index()
        return PlotJob(order_sweep_plots, {"table": _with_paper(mean, scenario), "closed": closed,
                                           "label": spec.label, "title": scenario.name},
                       name=f"{order_sweep_folder_name(scenario)}: plots")

    manifest = {"orders": orders, "signals": scenario.order_sweep.signals, "controller": spec.label,
                "closed_loop": closed_loop}
    return FolderPlan(name=order_sweep_folder_name(scenario), kind="order_sweep", scenario=scenario, tasks=tasks,
                      write=write, plots=plots, manifest=manifest)


def run_order_sweep(*, scenario: Scenario, orders: Sequence[int] | None = None, out: str | os.PathLike[str],
                    seeds: SeedSpec | Sequence[int] | None = None, overrides: Mapping[str, Any] | None = None,
                    closed_loop: bool | None = None, force: bool = False, plots: bool = True, progress: bool = True,
                    summary: bool = True, executor: str = "process", workers: int | None = None,
                    scheduler: str | None = None, engine: Executor | None = None,
                    formats: Sequence[str] = ("png",)) -> Path:
    """``motorbench sweep-order``: Table 1 (and its closed-loop variant) in ``out/<name>-order-sweep/``.

    ``orders`` default to the config's ``order_sweep.orders``, ``closed_loop`` to ``order_sweep.closed_loop``;
    ``seeds`` as for ``run`` (one base realisation per seed). Resumes finished rows unless ``force``; raises
    before running anything on bad input, ``TaskFailed`` after writing everything else if a row failed."""
    check_workers(workers)
    scenario = seed_spec(seeds).apply(apply_overrides(scenario, overrides))
    validate_scenario(scenario, [scenario.sweep_controller().label])
    result = execute([plan_order_sweep(scenario, orders, closed_loop=closed_loop)], out=Path(out),
                     executor=executor, workers=workers, scheduler=scheduler, force=force, plots=plots,
                     formats=formats, progress=progress, summary=summary,
                     title=f"motorbench sweep-order {scenario.name}",
                     engine=engine)
    return result.folders[0].folder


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
