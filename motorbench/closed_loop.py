"""One controller of a scenario in closed loop for one seed: build, simulate, evaluate (a ``Task`` -> ``TaskOutput``).

``run_task`` is what the executors call for ``motorbench run`` and ``motorbench sweep``; it takes a picklable
``Task`` and returns a ``TaskOutput`` and never touches the file system. The controller is built once per task.
A task whose series is kept (``Task.csv``) also formats its CSV text where it runs (``TaskOutput.csv``), so the
workers do that in parallel and the process that writes the results only writes the text.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from .controllers import build_controller
from .factory import (
    build_constraints,
    build_context,
    build_plant,
    build_reference,
    build_signals,
    initial_input,
    initial_state,
)
from .flat import TorqueReconstructor
from .metrics import estimation_metrics, limit_metrics, tracking_metrics
from .scenario import Scenario, parse_scenario
from .simulate import simulate
from .step_response import step_response_metrics
from .timeseries import csv_chunks

__all__ = [
    "Task", "TaskOutput", "estimated_cost", "evaluate", "run_scenario_controller", "run_task", "step_time_stats",
]


@dataclass(frozen=True)
class Task:
    """A picklable unit of work: the resolved scenario (``Scenario.to_dict()``), a controller label, a seed."""

    scenario: dict[str, Any]
    source: str
    label: str
    seed: int
    csv: bool = False  # also format the series' CSV (``TaskOutput.csv``), for a caller that writes it

    @property
    def key(self) -> str:
        return f"{self.label}@seed{self.seed}"

    def run(self) -> TaskOutput:
        out = run_task(self)
        if self.csv and out.series is not None and len(out.series) <= CSV_IN_TASK_MAX_ROWS:
            out.csv = list(csv_chunks(out.series))
        return out


#: A task formats the CSV of a series up to this many samples (~50 MB of text); a longer one is formatted piece
#: by piece where it is written, so that a task's memory stays what ``memory.py`` estimates.
CSV_IN_TASK_MAX_ROWS = 250_000


@dataclass
class TaskOutput:
    """What one task produced: a flat metrics record, the time series (None for a task that keeps none, such as
    a row of an order sweep) and run statistics."""

    label: str
    type: str
    seed: int
    metrics: dict[str, float]
    series: pd.DataFrame | None
    stats: dict[str, float] = field(default_factory=dict)
    csv: list[str] | None = None  # the series as CSV text (``timeseries.csv_chunks``), if formatted already

    def record(self) -> dict[str, Any]:
        """One row of metrics.csv."""
        return {"label": self.label, "type": self.type, "seed": self.seed, **self.metrics}


def step_time_stats(compute_time: np.ndarray, sampling_time: float) -> dict[str, float]:
    """Per-step controller time statistics [s] and the real-time factor p99 / Ts (< 1: real-time capable)."""
    p50, p99 = np.percentile(compute_time, [50, 99])
    return {"step_time_median": float(p50), "step_time_p99": float(p99), "step_time_max": float(compute_time.max()),
            "step_time_mean": float(compute_time.mean()), "real_time_factor": float(p99 / sampling_time)}


def evaluate(scenario: Scenario, series: pd.DataFrame | Mapping[str, np.ndarray]) -> dict[str, float]:
    """Tracking metrics on the configured output, the estimation metrics of tau_hat, the step-response figures of
    the true output (``step_response``), then the limit metrics (appended, so the earlier columns keep their place).
    ``series``: the time series (``simulate``'s DataFrame, or its columns as arrays: the same values)."""
    def col(name: str) -> np.ndarray:
        return np.asarray(series[name], dtype=float)

    output = col("y_meas") if scenario.metrics.output == "measured" else col("y")
    metrics = tracking_metrics(col("y_ref"), output, col("u"), scenario.sampling_time)
    metrics.update(estimation_metrics(col("tau_load"), col("tau_hat")))
    metrics.update(step_response_metrics(col("t"), col("y"), build_reference(scenario)))
    metrics.update(limit_metrics(col("current"), col("u"), scenario.sampling_time,
                                 u_min=scenario.input_limits.min, u_max=scenario.input_limits.max,
                                 current_max=build_constraints(scenario).current_max))
    return {k: float(v) for k, v in metrics.items()}


def run_scenario_controller(scenario: Scenario, label: str, seed: int) -> TaskOutput:
    """Build everything for one controller of a scenario and run its closed loop."""
    spec = next(c for c in scenario.controllers if c.label == label)
    signals = build_signals(scenario, seed)
    plant = build_plant(scenario)
    context = build_context(scenario)
    controller = build_controller(spec.type, context, label=spec.label, params=dict(spec.params))
    reconstruct = TorqueReconstructor(context.params, scenario.sampling_time, scenario.metrics.tau_hat)
    t0 = time.perf_counter()
    series = simulate(controller, plant, signals, initial_state=initial_state(scenario, plant, signals),
                      tau_hat=reconstruct, delay=scenario.plant.delay,
                      initial_input=initial_input(scenario, plant, signals),
                      encoder_counts=scenario.measurement_noise.encoder_counts)
    wall = time.perf_counter() - t0
    stats = {"wall_time": wall, **step_time_stats(series["compute_time"].to_numpy(), scenario.sampling_time),
             **controller.stats()}
    return TaskOutput(label=spec.label, type=spec.type, seed=seed, metrics=evaluate(scenario, series),
                      series=series, stats=stats)


#: Relative cost of a step per controller type, for ordering tasks only (flat MPC: Kalman update and QP).
STEP_COST = {"flat_mpc": 10.0}


def estimated_cost(scenario: Scenario, type_name: str) -> float:
    """A rough relative cost of one task (steps x a per-type weight), used to run the longest tasks first."""
    return scenario.n_steps * STEP_COST.get(type_name, 1.0)


def run_task(task: Task) -> TaskOutput:
    """The executor entry point: re-validate the resolved scenario and run one controller for one seed."""
    return run_scenario_controller(parse_scenario(task.scenario, source=task.source), task.label, task.seed)
