"""A linear controller against the linear plant as one recursion over the whole record, for the fits.

A controller with a ``linear_law`` (FlatPID (46)-(53), LQI (45)) and the plant without friction, backlash,
sub-steps, computation delay or encoder (``DiscretePlant``'s linear case, the exact ZOH model (33)-(34)) form one
linear time-invariant system in z = (omega_1, i, x_c):

    omega_1, i (k+1) = A_d x_p + b_d u + e_d tau_L(k)          m(k) = x_p(k) + (n_y(k), n_i(k))
    x_c(k+1)         = A x_c + B m(k) + f(k)                    u(k) = C x_c + D m(k) + g(k)

driven by the exogenous sequences (reference, feed-forward or offset, speed and current noise, load), computed by
``lti.recursion`` in compiled code (a few ms for 50 000 samples, where the Python loop takes ~75 ms). The series it
gives equal ``simulate.simulate``'s to round-off (~1e-12 relative; ``tests/test_linear_loop.py``), so its metrics
(``closed_loop.evaluate``) equal the Python loop's to ~1e-10 relative, not bit for bit: it serves only callers
that need no per-step timing and round their results (``calibration.evaluate``, the fits of the held-out
validation); ``motorbench run`` keeps the exact, timed Python loop.

Saturation makes the loop nonlinear: if any input of the linear solution comes within ``SATURATION_MARGIN`` of
an input limit (or is not finite), the result is None and :func:`fit_metrics` runs the exact Python loop instead.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pandas as pd

from .closed_loop import evaluate, run_scenario_controller
from .controllers import build_controller
from .factory import build_context, build_plant, build_signals, initial_state, plant_key
from .lti import recursion
from .plant import DiscreteModel
from .recent import Recent
from .scenario import Scenario
from .signals import ScenarioSignals
from .simulate import SERIES_COLUMNS

__all__ = ["SATURATION_MARGIN", "fit_metrics", "linear_closed_loop"]

#: An input closer than this share of the input range (u_max - u_min) to a limit counts as saturating (the
#: linear solution differs from the Python loop's by ~1e-12 relative, far less than this).
SATURATION_MARGIN = 1e-6


def linear_closed_loop(scenario: Scenario, label: str, seed: int) -> pd.DataFrame | None:
    """The series of ``closed_loop.run_scenario_controller(scenario, label, seed)`` (``compute_time`` NaN: no
    per-step timing) computed as one linear recursion, or None when the loop is not linear: a controller without
    a ``linear_law`` or with an estimator, a nonlinear or delayed plant, an encoder, or an input that reaches an
    input limit (within ``SATURATION_MARGIN`` of the range)."""
    columns = _linear_columns(scenario, label, seed)
    return None if columns is None else pd.DataFrame(columns, columns=list(SERIES_COLUMNS))


def _linear_columns(scenario: Scenario, label: str, seed: int) -> dict[str, np.ndarray] | None:
    """The columns of :func:`linear_closed_loop`'s series as arrays (a fit's evaluation needs no DataFrame)."""
    cfg = scenario.plant
    if cfg.delay or scenario.measurement_noise.encoder_counts is not None:
        return None
    if cfg.backlash != 0.0 or cfg.coulomb_friction != 0.0 or cfg.substeps != 1:
        return None
    spec = next(c for c in scenario.controllers if c.label == label)
    context = build_context(scenario)
    controller = build_controller(spec.type, context, label=spec.label, params=dict(spec.params))
    law = controller.linear_law() if not controller.has_estimator else None
    if law is None:
        return None
    world = _world(scenario, seed)
    signals, model, noise = world.signals, world.model, world.noise
    n, nc = signals.n_steps, law.A.shape[0]
    Ap, bp, ep = model.A, model.B[:, 0], model.E[:, 0]
    closed = np.block([[Ap + np.outer(bp, law.D), np.outer(bp, law.C)], [law.B, law.A]])
    u_exogenous = noise @ law.D + law.g  # the part of u(k) that does not depend on the state
    w = np.empty((n, 2 + nc))
    w[:, :2] = np.outer(u_exogenous, bp) + np.outer(signals.tau_load, ep)
    w[:, 2:] = noise @ law.B.T + law.f
    start = np.concatenate([world.plant0, law.X0 @ (world.plant0 + noise[0]) + law.x0])
    z = recursion(closed, start, w)[:n]
    u = z[:, 2:] @ law.C + z[:, :2] @ law.D + u_exogenous
    lo, hi = context.u_min, context.u_max
    margin = SATURATION_MARGIN * (hi - lo)
    if not np.all((u > lo + margin) & (u < hi - margin)):  # NaN fails too
        return None
    y = z[:, 0]
    nan = np.full(n, np.nan)
    return {"t": signals.t, "y_ref": signals.y_ref, "y": y, "y_meas": y + signals.speed_noise, "current": z[:, 1],
            "u": u, "tau_load": signals.tau_load, "xi_hat": nan, "tau_hat": nan, "compute_time": nan}


class _World(NamedTuple):
    """What a closed loop of the scenario has in common for every controller and gain: the seeded signals, the
    plant's ZOH model (``DiscretePlant.model``, the matrices its linear stepping uses) and its initial state."""

    signals: ScenarioSignals
    model: DiscreteModel
    plant0: np.ndarray
    noise: np.ndarray  # (n, 2): speed and current measurement noise


def _world(scenario: Scenario, seed: int) -> _World:
    """``_World`` of the scenario, kept per process for the last few (scenario without its controllers, seed): a fit
    varies only gains, so its evaluations share one."""
    def make() -> _World:
        signals = build_signals(scenario, seed)
        plant = build_plant(scenario)
        plant0 = np.array(initial_state(scenario, plant, signals), dtype=float)
        return _World(signals, plant.model, plant0, np.column_stack([signals.speed_noise, signals.current_noise]))

    return _WORLDS.get(plant_key(scenario, seed), make)


_WORLDS: Recent[_World] = Recent(8)


def fit_metrics(scenario: Scenario, label: str, seed: int) -> dict[str, float]:
    """The metrics of ``closed_loop.run_scenario_controller(scenario, label, seed)``: from
    :func:`linear_closed_loop` where the loop is linear (to ~1e-10 relative), else from the exact Python loop."""
    columns = _linear_columns(scenario, label, seed)
    if columns is None:
        return run_scenario_controller(scenario, label, seed).metrics
    return evaluate(scenario, columns)
