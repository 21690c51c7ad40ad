"""The closed loop: any controller against the plant, with ZOH and input saturation, recorded as a tidy series.

Order of events in sample k (t = k Ts):
    1. measure  y_m(k) = omega_1(k) + n_y(k) (89), i_m(k) = i(k) + n_i(k)
    2. compute  u(k) = controller.step(k, y_m(k), i_m(k)), timed
    3. actuate  u(k) clipped to [u_min, u_max] (54), held over [k Ts, (k+1) Ts)
    4. advance  the plant under u(k) and tau_L(k) to sample k + 1

Drive effects (keyword options, both off by default):

* ``delay`` = d >= 1 samples of computation delay: the input computed at sample k is applied over
  [(k+d) Ts, (k+d+1) Ts); before that the plant gets ``initial_input`` (the input that held it in its initial
  state). The ``u`` column records the input the plant receives.
* ``encoder_counts`` = c counts per revolution of the output shaft: the speed is measured as an encoder would, the
  count difference over one sample, y_q(k) = (floor(theta(k) / q) - floor(theta(k-1) / q)) q / Ts with
  q = 2 pi / c, theta the shaft angle integrated by the trapezoidal rule from the sampled speeds
  (theta(0) = 0, theta(-1) = -omega(0) Ts: constant speed before the start). The measurement noise (89) is added
  on top: y_m(k) = y_q(k) + n_y(k).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable

import numpy as np
import pandas as pd

from .controllers.base import Controller
from .errors import ParameterError, SolverError
from .plant import DiscretePlant
from .signals import ScenarioSignals

SERIES_COLUMNS = ("t", "y_ref", "y", "y_meas", "current", "u", "tau_load", "xi_hat", "tau_hat", "compute_time")


def simulate(
    controller: Controller,
    plant: DiscretePlant,
    signals: ScenarioSignals,
    *,
    initial_state: tuple[float, float] = (0.0, 0.0),
    tau_hat: Callable[[np.ndarray], np.ndarray] | None = None,
    clock: Callable[[], float] = time.perf_counter,
    delay: int = 0,
    initial_input: float = 0.0,
    encoder_counts: int | None = None,
) -> pd.DataFrame:
    """Run one closed loop over all samples of ``signals``; columns as in ``SERIES_COLUMNS``.

    ``tau_hat`` maps the recorded xi_hat series to a load-torque estimate (``flat.TorqueReconstructor``);
    without it the ``tau_hat`` column is NaN. ``delay``, ``initial_input`` and ``encoder_counts``: the drive
    effects of the module docstring.
    """
    if isinstance(delay, bool) or not isinstance(delay, int) or delay < 0:
        raise ParameterError(f"delay must be an integer >= 0 (samples), got {delay!r}")
    if encoder_counts is not None and (isinstance(encoder_counts, bool) or not isinstance(encoder_counts, int)
                                       or encoder_counts < 1):
        raise ParameterError(f"encoder_counts must be an integer >= 1 (counts per revolution), got {encoder_counts!r}")
    if delay or encoder_counts is not None:
        return _simulate_drive(controller, plant, signals, initial_state=initial_state, tau_hat=tau_hat, clock=clock,
                               delay=delay, initial_input=initial_input, encoder_counts=encoder_counts)
    n = signals.n_steps
    u_min, u_max = controller.context.u_min, controller.context.u_max
    y = np.empty(n)
    current = np.empty(n)
    y_meas = np.empty(n)
    u_applied = np.empty(n)
    xi_hat = np.full(n, np.nan)
    compute = np.empty(n)
    speed_noise = signals.speed_noise.tolist()
    current_noise = signals.current_noise.tolist()
    load = signals.tau_load.tolist()
    omega, amps = float(initial_state[0]), float(initial_state[1])
    has_estimator = controller.has_estimator
    controller.reset()
    for k in range(n):
        ym = omega + speed_noise[k]
        t0 = clock()
        u = controller.step(k, ym, amps + current_noise[k])
        compute[k] = clock() - t0
        if u < u_min:
            u = u_min
        elif u > u_max:
            u = u_max
        elif u != u:
            raise SolverError(f"{controller.label}: controller returned a non-finite input at sample {k}")
        y[k], current[k], y_meas[k], u_applied[k] = omega, amps, ym, u
        if has_estimator:
            xi_hat[k] = controller.xi_hat
        omega, amps = plant.step(omega, amps, u, load[k])
    estimate = tau_hat(xi_hat) if (tau_hat is not None and has_estimator) else np.full(n, np.nan)
    return pd.DataFrame({
        "t": signals.t, "y_ref": signals.y_ref, "y": y, "y_meas": y_meas, "current": current, "u": u_applied,
        "tau_load": signals.tau_load, "xi_hat": xi_hat, "tau_hat": estimate, "compute_time": compute,
    }, columns=list(SERIES_COLUMNS))


def _simulate_drive(
    controller: Controller,
    plant: DiscretePlant,
    signals: ScenarioSignals,
    *,
    initial_state: tuple[float, float],
    tau_hat: Callable[[np.ndarray], np.ndarray] | None,
    clock: Callable[[], float],
    delay: int,
    initial_input: float,
    encoder_counts: int | None,
) -> pd.DataFrame:
    """``simulate`` with a computation delay and/or encoder quantisation (kept apart from the plain loop)."""
    n = signals.n_steps
    Ts = signals.t[1] - signals.t[0] if n > 1 else 1.0
    u_min, u_max = controller.context.u_min, controller.context.u_max
    y, current, y_meas, u_applied = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    xi_hat = np.full(n, np.nan)
    compute = np.empty(n)
    speed_noise = signals.speed_noise.tolist()
    current_noise = signals.current_noise.tolist()
    load = signals.tau_load.tolist()
    omega, amps = float(initial_state[0]), float(initial_state[1])
    pending: deque[float] = deque([float(initial_input)] * delay)
    q = 2.0 * math.pi / encoder_counts if encoder_counts is not None else 0.0
    theta = 0.0
    count_prev = math.floor(-omega * Ts / q) if q else 0
    omega_prev = omega
    has_estimator = controller.has_estimator
    controller.reset()
    for k in range(n):
        if q:
            if k:
                theta += 0.5 * Ts * (omega_prev + omega)
            count = math.floor(theta / q)
            measured = (count - count_prev) * q / Ts
            count_prev = count
        else:
            measured = omega
        ym = measured + speed_noise[k]
        t0 = clock()
        u = controller.step(k, ym, amps + current_noise[k])
        compute[k] = clock() - t0
        if u != u:
            raise SolverError(f"{controller.label}: controller returned a non-finite input at sample {k}")
        u = min(max(u, u_min), u_max)
        if delay:
            pending.append(u)
            u = pending.popleft()
        y[k], current[k], y_meas[k], u_applied[k] = omega, amps, ym, u
        if has_estimator:
            xi_hat[k] = controller.xi_hat
        omega_prev = omega
        omega, amps = plant.step(omega, amps, u, load[k])
    estimate = tau_hat(xi_hat) if (tau_hat is not None and has_estimator) else np.full(n, np.nan)
    return pd.DataFrame({
        "t": signals.t, "y_ref": signals.y_ref, "y": y, "y_meas": y_meas, "current": current, "u": u_applied,
        "tau_load": signals.tau_load, "xi_hat": xi_hat, "tau_hat": estimate, "compute_time": compute,
    }, columns=list(SERIES_COLUMNS))
