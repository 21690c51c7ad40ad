"""Controller defaults that follow from the plant, the sampling time and the noise (the ``auto`` preset).

A scenario's ``controller_defaults: auto`` (the default of a config) fills every controller parameter the config
does not give by the rules below (``auto_params``); ``controller_defaults: paper`` keeps the built-in values of
each ``Params`` (the paper's, or motorbench's where the paper prints none), which the shipped paper configs use.

The paper tunes its controllers for its plant only; these rules give every controller a starting point for any
motor (docs/controllers.md states them with their reasons). Notation: the flat model (18)
``y'' + a1 y' + a0 y = b u + xi`` with the mechanical (slow) and electrical (fast) poles ``-p_m``, ``-p_e``
(roots of ``s^2 + a1 s + a0``; the mechanical time constant is ``1 / p_m``).

* **Target bandwidth** ``w = min(2 p_m, 0.2 / Ts)``: twice as fast as the drive's own mechanical mode, but slow
  enough for the sampling (w Ts <= 0.2 keeps a continuous design valid after ZOH).
* **PID** (51)-(53) by pole placement on the flat model: with ``C(s) = kp + ki / s + kd s`` the closed loop is
  ``s^3 + (a1 + b kd) s^2 + (a0 + b kp) s + b ki``; placed at ``(s + w)^2 (s + c)`` with
  ``c = max(a1 - 2 w, w)`` (the electrical pole kept where it is when it is faster than 2 w, else a triple pole):
  ``kd = (2 w + c - a1) / b``, ``kp = max(0, (w^2 + 2 w c - a0) / b)``, ``ki = w^2 c / b``.
* **LQI** (42): Bryson's rule, ``q_speed = 1 / Y^2``, ``q_current = 0``, ``q_integral = w^2 / Y^2``,
  ``r = 1 / U^2`` with Y the reference span (1 rad/s if it is constant) and U = max(|u_min|, |u_max|), and the
  flat reference feed-forward (``feedforward: flat``), so the LQI does not lag the reference.
* **Kalman** ``rv = sigma_y^2``, the measurement-noise variance (89); ``RV_FLOOR_FRACTION^2 Y^2`` when the
  noise is zero (a filter with rv = 0 is singular).
* **Flat MPC disturbance covariances from physical terms**: a load torque of magnitude ``tau_max`` [N m] and
  bandwidth ``w_L`` [rad/s] gives xi (17) of magnitude ``xi_max = g (R / (J_e L)) tau_max sqrt(1 + (w_L L/R)^2)``
  (g = ``load_gain``). A signal of bandwidth w_L changes per sample by about ``w_L Ts`` of its size, so the j-th
  difference d_j of the chain (56)-(57) has size ``xi_max (w_L Ts)^j``: ``P(0)`` of d_j is its square, and each
  d_j is a random walk whose per-sample increment is the next order's size, ``Qw`` of d_j =
  ``(xi_max (w_L Ts)^(j+1))^2``. This holds for any p and Ts (it is a per-sample discretisation of the same
  continuous model). Defaults: ``tau_max`` 10 % of the stall torque at the output shaft
  (``eta k_m U / R``), ``w_L = w / 40`` (LOAD_BANDWIDTH_DIVISOR). Flat-state entries: ``Qw = (1e-8, 1e-8)``,
  ``P(0) = (Y^2, (p_m Y)^2)``. The auto preset uses them when the config gives none of the covariance keys.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from .errors import ParameterError
from .flat import FlatCoefficients
from .plant import MotorParameters

#: The floor of rv when the scenario has no measurement noise, as a fraction of the reference span.
RV_FLOOR_FRACTION = 1e-4
#: Default expected load, as a fraction of the stall torque at the output shaft.
LOAD_FRACTION_OF_STALL = 0.1
#: The expected load varies this many times slower than the target bandwidth (chosen on configs/small-24v.yaml:
#: 4x faster gives the flat MPC's input 1.5x the ||du||2, 40x slower no lower IAE; docs/controllers.md).
LOAD_BANDWIDTH_DIVISOR = 40.0
#: Largest w Ts of the target bandwidth.
MAX_BANDWIDTH_TS = 0.2


@dataclass(frozen=True)
class PlantScales:
    """The time scales the rules use: mechanical and electrical poles [rad/s] (p_m <= p_e)."""

    mechanical: float
    electrical: float

    @classmethod
    def of(cls, p: MotorParameters) -> PlantScales:
        c = FlatCoefficients.from_parameters(p)
        disc = c.a1 * c.a1 - 4.0 * c.a0
        if disc >= 0.0:
            root = math.sqrt(disc)
            fast = 0.5 * (c.a1 + root)
            return cls(mechanical=c.a0 / fast, electrical=fast)  # a0 / fast: the slow root without cancellation
        wn = math.sqrt(c.a0)  # underdamped: both modes at the natural frequency
        return cls(mechanical=wn, electrical=wn)

    @property
    def mechanical_time_constant(self) -> float:
        return 1.0 / self.mechanical


def target_bandwidth(p: MotorParameters, sampling_time: float) -> float:
    """w = min(2 p_m, MAX_BANDWIDTH_TS / Ts) [rad/s]."""
    return min(2.0 * PlantScales.of(p).mechanical, MAX_BANDWIDTH_TS / sampling_time)


def pid_gains(p: MotorParameters, sampling_time: float, bandwidth: float | None = None) -> dict[str, float]:
    """kp, ki, kd of the pole placement in the module docstring (bandwidth w: ``target_bandwidth`` if None)."""
    c = FlatCoefficients.from_parameters(p)
    w = target_bandwidth(p, sampling_time) if bandwidth is None else float(bandwidth)
    if not (math.isfinite(w) and w > 0):
        raise ParameterError(f"bandwidth must be a finite number > 0 rad/s, got {bandwidth!r}")
    third = max(c.a1 - 2.0 * w, w)
    return {"kp": max(0.0, (w * w + 2.0 * w * third - c.a0) / c.b), "ki": w * w * third / c.b,
            "kd": (2.0 * w + third - c.a1) / c.b}


def span(reference_samples: np.ndarray) -> float:
    """Y: the reference span, 1 rad/s when the reference is constant."""
    y = np.asarray(reference_samples, dtype=float)
    s = float(np.max(y) - np.min(y)) if y.size else 0.0
    return s if s > 0 else 1.0


def lqi_weights(p: MotorParameters, sampling_time: float, *, reference_span: float, u_limit: float
                ) -> dict[str, float | str]:
    """Bryson's rule of the module docstring, with the flat feed-forward."""
    w = target_bandwidth(p, sampling_time)
    Y = float(reference_span)
    return {"q_speed": 1.0 / Y**2, "q_current": 0.0, "q_integral": w * w / Y**2, "r": 1.0 / float(u_limit) ** 2,
            "feedforward": "flat"}


def rv_default(speed_std: float, *, reference_span: float) -> float:
    """sigma_y^2, or (RV_FLOOR_FRACTION Y)^2 when the measurement is noise-free."""
    return float(speed_std) ** 2 if speed_std > 0 else (RV_FLOOR_FRACTION * float(reference_span)) ** 2


def load_bandwidth_default(p: MotorParameters, sampling_time: float) -> float:
    """w_L = w / LOAD_BANDWIDTH_DIVISOR [rad/s], w the target bandwidth."""
    return target_bandwidth(p, sampling_time) / LOAD_BANDWIDTH_DIVISOR


def stall_torque(p: MotorParameters, u_limit: float) -> float:
    """eta k_m U / R [N m]: the output-shaft torque at standstill with the full input."""
    return p.eta * p.k_m * float(u_limit) / p.R


def load_covariances(p: MotorParameters, sampling_time: float, order: int, *, load_torque: float,
                     load_bandwidth: float, reference_span: float) -> tuple[list[float], list[float]]:
    """Diagonals of Qw and P(0) (length p + 3) from an expected load magnitude [N m] and bandwidth [rad/s]."""
    for name, value in (("load_torque", load_torque), ("load_bandwidth", load_bandwidth)):
        if not (math.isfinite(value) and value > 0):
            raise ParameterError(f"{name} must be a finite number > 0, got {value!r}")
    xi_max = p.load_gain * p.R / (p.J_e * p.L) * load_torque * math.hypot(1.0, load_bandwidth * p.L / p.R)
    r = load_bandwidth * sampling_time
    Y = float(reference_span)
    pm = PlantScales.of(p).mechanical
    qw = [1e-8, 1e-8] + [(xi_max * r ** (j + 1)) ** 2 for j in range(order + 1)]
    p0 = [Y**2, (pm * Y) ** 2] + [(xi_max * r**j) ** 2 for j in range(order + 1)]
    return qw, p0


def design_warnings(p: MotorParameters, sampling_time: float, n_steps: int, *, speed_std: float,
                    horizons: dict[str, int] | None = None, rvs: dict[str, float] | None = None) -> list[str]:
    """Choices that are almost certainly wrong, one sentence each (empty when none):

    * a sampling time longer than the mechanical time constant, or 1e5 times shorter;
    * fewer than 100 samples in the run;
    * an MPC horizon N Ts shorter than the mechanical time constant (``horizons``: label -> N);
    * a Kalman rv more than 100x away from sigma_y^2 (``rvs``: label -> rv; only with measurement noise).
    """
    out = []
    tau = PlantScales.of(p).mechanical_time_constant
    ratio = tau / sampling_time
    if ratio < 1.0:
        out.append(f"sampling time {sampling_time:g} s is {1 / ratio:.3g}x the plant's mechanical time constant "
                   f"{tau:.3g} s (less than one sample per time constant)")
    elif ratio > 1e5:
        out.append(f"sampling time {sampling_time:g} s is {ratio:.3g}x shorter than the plant's mechanical "
                   f"time constant {tau:.3g} s")
    if n_steps < 100:
        out.append(f"the run has only {n_steps} samples")
    for label, N in (horizons or {}).items():
        if N * sampling_time < tau:
            out.append(f"{label}: horizon N Ts = {N * sampling_time:.3g} s is shorter than the plant's mechanical "
                       f"time constant {tau:.3g} s")
    if speed_std > 0:
        for label, rv in (rvs or {}).items():
            factor = rv / speed_std**2
            if factor > 100 or factor < 0.01:
                out.append(f"{label}: rv = {rv:.3g} is {factor:.3g}x the measurement-noise variance "
                           f"{speed_std**2:.3g} (speed_std = {speed_std:g} rad/s)")
    return out


#: Flat-MPC keys that set the disturbance covariances; when a config gives none of them, ``auto`` gives the
#: physical terms ``load_torque`` and ``load_bandwidth``.
COVARIANCE_KEYS = ("qw", "p0", "q_lead", "p0_lead", "cov_step", "qw_steps", "qw_flat", "p0_flat", "qw_scale",
                   "p0_scale", "reference_sampling_time", "load_torque", "load_bandwidth")


def auto_params(type_name: str, p: MotorParameters, sampling_time: float, *, reference_span: float,
                u_limit: float, speed_std: float, given: Mapping[str, object]) -> dict[str, object]:
    """The ``auto`` preset: values for the keys of ``given`` that are missing (module docstring); {} for a type
    without rules. The caller puts ``given`` on top."""
    out: dict[str, object] = {}
    if type_name == "pid":
        out.update(pid_gains(p, sampling_time))
    elif type_name == "lqi":
        out.update(lqi_weights(p, sampling_time, reference_span=reference_span, u_limit=u_limit))
    elif type_name == "flat_mpc":
        out["rv"] = rv_default(speed_std, reference_span=reference_span)
        if not any(k in given for k in COVARIANCE_KEYS):
            out["load_torque"] = LOAD_FRACTION_OF_STALL * stall_torque(p, u_limit)
            out["load_bandwidth"] = load_bandwidth_default(p, sampling_time)
    return {k: v for k, v in out.items() if k not in given}
