"""Scenario -> the objects it describes: design and true plant parameters, reference, load torque, seeded
signals, the discrete plant, the controllers' context and the initial state.

Every command that simulates (run, sweep, sweep-order, calibration) builds its objects here, so that a scenario
means the same plant and the same realisation everywhere (one realisation per (scenario, seed), identical for
every controller).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence

import numpy as np

from .constraints import Constraints, steady_state_current
from .controllers.base import ControlContext
from .errors import ConfigError, ParameterError
from .plant import DiscretePlant, MotorParameters
from .scenario import Scenario, SignalComponent
from .signals import (
    Chirp,
    Ramp,
    Reference,
    ScenarioSignals,
    Sine,
    Steps,
    Transition,
    composite_load,
    evaluate_components,
    make_signals,
    read_signal_csv,
    step_load,
)
from .signals import SignalComponent as SignalComponent_

__all__ = [
    "build_context",
    "build_plant",
    "build_reference",
    "build_signals",
    "design_parameters",
    "deterministic_load",
    "initial_input",
    "initial_state",
    "signal_components",
    "true_parameters",
]


def design_parameters(scenario: Scenario) -> MotorParameters:
    """The parameters the controllers are designed with (Table 2 with the config's overrides)."""
    return MotorParameters().with_overrides(dict(scenario.plant.parameters))


def true_parameters(scenario: Scenario) -> MotorParameters:
    """The simulated plant: design parameters with the config's relative mismatch applied."""
    return design_parameters(scenario).with_relative_errors(dict(scenario.plant.mismatch))


def build_reference(scenario: Scenario) -> Reference:
    """The Bezier transitions (76) with the further signals of ``reference.add`` added onto them."""
    ref = scenario.reference
    return Reference(float(ref.initial), tuple(Transition(t.start, t.end, t.to) for t in ref.transitions),
                     components=signal_components(ref.add, key="reference.add", source=scenario.source))


def signal_components(items: Sequence[SignalComponent], *, key: str, source: str = "") -> tuple[SignalComponent_, ...]:
    """The signals.py objects of ``reference.add`` / ``load_torque.add`` (a file is read here; a bad file is one
    ConfigError naming the file and the key)."""
    out: list[SignalComponent_] = []
    for i, c in enumerate(items):
        where = f"{key}[{i}]"
        start = 0.0 if c.start is None else float(c.start)
        end = math.inf if c.end is None else float(c.end)
        if c.kind == "ramp":
            out.append(Ramp(float(c.slope or 0.0), start=start, end=end))
        elif c.kind == "sine":
            out.append(Sine(float(c.amplitude or 0.0), float(c.frequency or 0.0), phase=float(c.phase or 0.0),
                            start=start, end=end))
        elif c.kind == "chirp":
            out.append(Chirp(float(c.amplitude or 0.0), float(c.f0 or 0.0), float(c.f1 or 0.0), start=start, end=end))
        elif c.kind == "steps":
            out.append(Steps(tuple(c.times or ()), tuple(c.values or ())))
        else:
            out.append(read_signal_csv(str(c.path), time_column=c.time_column or "t",
                                       value_column=c.value_column or "value",
                                       interpolation=c.interpolation or "linear", key=f"{where}.path"))
    return tuple(out)


def deterministic_load(scenario: Scenario) -> np.ndarray:
    """tau(k Ts) of the configured profile (a step, or (85)-(86)) plus ``load_torque.add``, before the AR(1) part
    and the scale."""
    cfg = scenario.load_torque
    t = np.arange(scenario.n_steps) * scenario.sampling_time
    if cfg.kind == "none":
        tau = np.zeros_like(t)
    elif cfg.kind == "step":
        tau = step_load(t, time=load_step_time(scenario), magnitude=_given(cfg.magnitude),
                        initial=_given(cfg.initial))
    else:
        c_tau = None if cfg.c_tau == "auto" else _given(cfg.c_tau)
        tau = composite_load(t, tau0=_given(cfg.tau0), alpha1=_given(cfg.alpha1), alpha2=_given(cfg.alpha2),
                             amplitude=_given(cfg.amplitude), omega=_given(cfg.omega),
                             t_switch=_given(cfg.t_switch), tau_c=_given(cfg.tau_c), c_tau=c_tau)
    if cfg.add:
        tau = tau + evaluate_components(signal_components(cfg.add, key="load_torque.add"), t)[0]
    return tau


def load_step_time(scenario: Scenario) -> float:
    """The absolute time [s] of a step load: ``time``, counted from the first reference transition's start when
    ``time_from`` is ``motion_start`` (from 0 without transitions)."""
    cfg = scenario.load_torque
    offset = 0.0
    if getattr(cfg, "time_from", "run_start") == "motion_start" and scenario.reference.transitions:
        offset = float(scenario.reference.transitions[0].start)
    return _given(getattr(cfg, "time", None)) + offset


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


def build_constraints(scenario: Scenario) -> Constraints:
    """The scenario's operating limits beyond the input box (``constraints:``; none when the key is absent)."""
    cfg = scenario.constraints
    try:
        limits = Constraints(input_rate_max=cfg.input_rate_max, current_max=cfg.current_max,
                             speed_min=cfg.speed_min, speed_max=cfg.speed_max, current_soft=cfg.current_soft,
                             speed_soft=cfg.speed_soft, slack_weight=cfg.slack_weight, slack_norm=cfg.slack_norm)
    except ParameterError as exc:
        key, _, detail = str(exc).partition(" ")
        raise ConfigError(detail, file=scenario.source, key=key) from None
    if limits.current_max is not None:
        need, at = steady_current_need(scenario)
        if limits.current_max < need:
            raise ConfigError(
                f"must be >= {need:.4g} A, the steady-state current (12) that holds the reference against the "
                f"configured load at t = {at:g} s (a lower limit can never be met), got {limits.current_max!r}",
                file=scenario.source, key="constraints.current_max")
    return limits


def steady_current_need(scenario: Scenario) -> tuple[float, float]:
    """max_k |i_ss(k)| [A] and its time [s]: the current that holds y*(k) against the deterministic load (scaled),
    (12) with y' = 0 on the design parameters (the AR(1) part and transients come on top)."""
    t = np.arange(scenario.n_steps) * scenario.sampling_time
    ref = build_reference(scenario).evaluate(t)[0]
    tau = scenario.load_torque.scale * deterministic_load(scenario)
    need = np.abs(steady_state_current(design_parameters(scenario), ref, tau))
    k = int(np.argmax(need))
    return float(need[k]), float(t[k])


def limit_lines(scenario: Scenario) -> dict[str, float | None] | None:
    """The limits a constrained scenario's plots draw (plots.plot_limits); None when only the input box is set."""
    c = build_constraints(scenario)
    if not c.has_rows:
        return None
    return {"u_min": scenario.input_limits.min, "u_max": scenario.input_limits.max,
            "input_rate_max": c.input_rate_max, "current_max": c.current_max, "speed_min": c.speed_min,
            "speed_max": c.speed_max}


def build_context(scenario: Scenario) -> ControlContext:
    return ControlContext(
        params=design_parameters(scenario), sampling_time=scenario.sampling_time,
        u_min=scenario.input_limits.min, u_max=scenario.input_limits.max,
        reference=build_reference(scenario), n_steps=scenario.n_steps, constraints=build_constraints(scenario),
        speed_std=scenario.measurement_noise.speed_std, defaults=scenario.controller_defaults,
    )


def initial_state(scenario: Scenario, plant: DiscretePlant, signals: ScenarioSignals) -> tuple[float, float]:
    """'rest': omega = i = 0; 'steady': the equilibrium at y*(0) under the initial load tau_L(0)."""
    if scenario.plant.initial_state == "rest":
        return 0.0, 0.0
    omega, current, _ = plant.equilibrium(float(signals.y_ref[0]), float(signals.tau_load[0]))
    return omega, current


def initial_input(scenario: Scenario, plant: DiscretePlant, signals: ScenarioSignals) -> float:
    """The input that held the plant in its initial state (what a computation delay applies first): 0 at rest,
    the equilibrium input when 'steady'."""
    if scenario.plant.initial_state == "rest":
        return 0.0
    return float(plant.equilibrium(float(signals.y_ref[0]), float(signals.tau_load[0]))[2])


def plant_key(scenario: Scenario, seed: int) -> tuple[str, int]:
    """What a closed loop's signals (:func:`build_signals`), plant and initial state depend on: the resolved
    scenario without its controllers (``Scenario.to_dict``: plain values), and the seed; a key for caching them."""
    data = {k: v for k, v in scenario.to_dict().items() if k != "controllers"}
    return json.dumps(data, sort_keys=True, default=repr), seed
