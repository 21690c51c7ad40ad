"""One task = one (scenario, controller label, seed) closed loop. Top-level functions, plain arguments, flat records.

``run_task`` is what every executor (process pool, Dask) calls; it takes a picklable ``Task`` and returns a
``TaskOutput`` and never touches the file system.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from .controllers import build_controller
from .controllers.base import ControlContext
from .errors import ConfigError
from .flat import TorqueReconstructor
from .metrics import estimation_metrics, tracking_metrics
from .plant import DiscretePlant, MotorParameters
from .scenario import Scenario, parse_scenario
from .signals import Reference, ScenarioSignals, Transition, composite_load, make_signals, step_load
from .simulate import simulate


@dataclass(frozen=True)
class Task:
    """A picklable unit of work: the resolved scenario (``Scenario.to_dict()``), a controller label, a seed."""

    scenario: dict[str, Any]
    source: str
    label: str
    seed: int

    @property
    def key(self) -> str:
        return f"{self.label}@seed{self.seed}"


@dataclass
class TaskOutput:
    """What one task produced: a flat metrics record, the time series and run statistics."""

    label: str
    type: str
    seed: int
    metrics: dict[str, float]
    series: pd.DataFrame
    stats: dict[str, float] = field(default_factory=dict)

    def record(self) -> dict[str, Any]:
        """One row of metrics.csv."""
        return {"label": self.label, "type": self.type, "seed": self.seed, **self.metrics}


def design_parameters(scenario: Scenario) -> MotorParameters:
    """The parameters the controllers are designed with (Table 2 with the config's overrides)."""
    return MotorParameters().with_overrides(dict(scenario.plant.parameters))


def true_parameters(scenario: Scenario) -> MotorParameters:
    """The simulated plant: design parameters with the config's relative mismatch applied."""
    return design_parameters(scenario).with_relative_errors(dict(scenario.plant.mismatch))


def build_reference(scenario: Scenario) -> Reference:
    ref = scenario.reference
    return Reference(float(ref.initial), tuple(Transition(t.start, t.end, t.to) for t in ref.transitions))


def deterministic_load(scenario: Scenario) -> np.ndarray:
    """tau(k Ts) of the configured profile (a step, or (85)-(86)), before the AR(1) part and the scale."""
    cfg = scenario.load_torque
    t = np.arange(scenario.n_steps) * scenario.sampling_time
    if cfg.kind == "none":
        return np.zeros_like(t)
    if cfg.kind == "step":
        return step_load(t, time=_given(cfg.time), magnitude=_given(cfg.magnitude), initial=_given(cfg.initial))
    c_tau = None if cfg.c_tau == "auto" else _given(cfg.c_tau)
    return composite_load(t, tau0=_given(cfg.tau0), alpha1=_given(cfg.alpha1), alpha2=_given(cfg.alpha2),
                          amplitude=_given(cfg.amplitude), omega=_given(cfg.omega), t_switch=_given(cfg.t_switch),
                          tau_c=_given(cfg.tau_c), c_tau=c_tau)


def _given(value: float | str | None) -> float:
    """A load_torque key that the schema fills for the configured kind (never None or text there)."""
    if value is None or isinstance(value, str):
        raise ConfigError(f"load_torque: a key of this kind is missing or not a number ({value!r})")
    return float(value)


def build_signals(scenario: Scenario, seed: int) -> ScenarioSignals:
    """The realisation of (scenario, seed): identical for every controller."""
    cfg = scenario.load_torque
    ar1 = (cfg.ar1.alpha, cfg.ar1.sigma) if cfg.ar1 is not None else None
    return make_signals(
        n_steps=scenario.n_steps, sampling_time=scenario.sampling_time, reference=build_reference(scenario),
        deterministic_load=deterministic_load(scenario), ar1=ar1, load_scale=cfg.scale,
        speed_std=scenario.measurement_noise.speed_std, current_std=scenario.measurement_noise.current_std, seed=seed,
    )


def build_plant(scenario: Scenario) -> DiscretePlant:
    p = scenario.plant
    return DiscretePlant(true_parameters(scenario), scenario.sampling_time, substeps=p.substeps,
                         coulomb=p.coulomb_friction, smoothing=p.coulomb_smoothing, backlash=p.backlash,
                         motor_inertia_fraction=p.motor_inertia_fraction)


def build_context(scenario: Scenario) -> ControlContext:
    return ControlContext(
        params=design_parameters(scenario), sampling_time=scenario.sampling_time,
        u_min=scenario.input_limits.min, u_max=scenario.input_limits.max,
        reference=build_reference(scenario), n_steps=scenario.n_steps,
    )


def initial_state(scenario: Scenario, plant: DiscretePlant, signals: ScenarioSignals) -> tuple[float, float]:
    """'rest': omega = i = 0; 'steady': the equilibrium at y*(0) under the initial load tau_L(0)."""
    if scenario.plant.initial_state == "rest":
        return 0.0, 0.0
    omega, current, _ = plant.equilibrium(float(signals.y_ref[0]), float(signals.tau_load[0]))
    return omega, current


def step_time_stats(compute_time: np.ndarray, sampling_time: float) -> dict[str, float]:
    """Per-step controller time statistics [s] and the real-time factor p99 / Ts (< 1: real-time capable)."""
    p50, p99 = np.percentile(compute_time, [50, 99])
    return {"step_time_median": float(p50), "step_time_p99": float(p99), "step_time_max": float(compute_time.max()),
            "step_time_mean": float(compute_time.mean()), "real_time_factor": float(p99 / sampling_time)}


def evaluate(scenario: Scenario, series: pd.DataFrame) -> dict[str, float]:
    """Tracking metrics on the configured output and the estimation metrics of tau_hat."""
    output = series["y_meas"] if scenario.metrics.output == "measured" else series["y"]
    metrics = tracking_metrics(series["y_ref"].to_numpy(), output.to_numpy(), series["u"].to_numpy(),
                               scenario.sampling_time)
    metrics.update(estimation_metrics(series["tau_load"].to_numpy(), series["tau_hat"].to_numpy()))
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
                      tau_hat=reconstruct)
    wall = time.perf_counter() - t0
    stats = {"wall_time": wall, **step_time_stats(series["compute_time"].to_numpy(), scenario.sampling_time),
             **controller.stats()}
    return TaskOutput(label=spec.label, type=spec.type, seed=seed, metrics=evaluate(scenario, series),
                      series=series, stats=stats)


def run_task(task: Task) -> TaskOutput:
    """The executor entry point: re-validate the resolved scenario and run one controller for one seed."""
    return run_scenario_controller(parse_scenario(task.scenario, source=task.source), task.label, task.seed)
