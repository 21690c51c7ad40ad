"""The DC motor-gearhead plant: Table 2 parameters, the physical model (2)-(5) and its exact ZOH discretisation.

State x = (omega_1, i): gearhead output speed [rad/s] and armature current [A]; input u [V]; load torque tau_L [N m]
on the output shaft.

Table 2 -> SI conversions (the code stores SI only):
    k_e = 82.321 mV/(rad/s) = 0.082321 V s/rad      k_m = 82.2 mN m/A = 0.0822 N m/A
    R   = 0.651 ohm                                  L   = 0.612 mH    = 0.612e-3 H
    J_e = 2.4 kg m^2   b_e = 6.562 N m s/rad         eta = 81
``load_gain`` (default 1, not a Table 2 value) multiplies the load torque's effect on the output shaft in (2):
J_e dw/dt = -b_e w + eta k_m i - load_gain tau_L. It exists only for the forensic reproduction variant
(docs/reproduction.md), where the published tables need a larger effect of the stated loads than Table 2 gives.

Table 2 gives the *equivalent* inertia and damping J_e = J_1 + eta^2 J_0, b_e = b_1 + eta^2 b_0 of (2) directly; the
individual J_0, J_1, b_0, b_1 are not printed. Only the backlash option of ``DiscretePlant`` needs a split: it uses
J_m = f J_e (motor side, reflected to the output shaft) and J_l = (1 - f) J_e (load side), and the same split of
b_e, with the documented default f = ``MOTOR_INERTIA_FRACTION`` (docs/nonlinearities.md).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields, replace
from typing import NamedTuple

import numpy as np
from scipy.linalg import expm

from .errors import ParameterError

PARAMETER_UNITS: dict[str, str] = {
    "k_e": "V s/rad",
    "k_m": "N m/A",
    "R": "ohm",
    "L": "H",
    "J_e": "kg m^2",
    "b_e": "N m s/rad",
    "eta": "-",
    "load_gain": "-",
}


#: Default share f = J_m / J_e of the motor side (rotor and gear input, reflected through eta^2) in the equivalent
#: inertia, used only by the backlash model (docs/nonlinearities.md). Not a Table 2 value: an assumption of the order
#: of a 50 mm ironless rotor (~5e-5 kg m^2) reflected through 81^2 (~0.35 kg m^2, ~15 % of J_e = 2.4 kg m^2).
MOTOR_INERTIA_FRACTION = 0.15


def check_positive(name: str, value: float, *, unit: str = "", label: str = "") -> float:
    """Return ``value`` as float if it is finite and > 0, else raise ParameterError naming ``name``."""
    return _check_bound(name, value, strict=True, unit=unit, label=label)


def check_nonnegative(name: str, value: float, *, unit: str = "", label: str = "") -> float:
    """Return ``value`` as float if it is finite and >= 0, else raise ParameterError naming ``name``."""
    return _check_bound(name, value, strict=False, unit=unit, label=label)


def _check_bound(name: str, value: float, *, strict: bool, unit: str, label: str) -> float:
    prefix = f"{label}: " if label else ""
    message = f"{prefix}{name} must be a finite number {'>' if strict else '>='} 0{_unit(unit)}, got {value!r}"
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ParameterError(message) from None
    if isinstance(value, bool) or not math.isfinite(number) or number < 0.0 or (strict and number == 0.0):
        raise ParameterError(message)
    return number


def _unit(unit: str) -> str:
    return f" ({unit})" if unit else ""


@dataclass(frozen=True)
class MotorParameters:
    """Physical parameters of the motor-gearhead drive in SI units (Table 2)."""

    k_e: float = 82.321e-3
    k_m: float = 82.2e-3
    R: float = 0.651
    L: float = 0.612e-3
    J_e: float = 2.4
    b_e: float = 6.562
    eta: float = 81.0
    load_gain: float = 1.0  # not in Table 2: the effect of tau_L on the output shaft, 1 = eq. (2) as printed

    def __post_init__(self) -> None:
        for f in fields(self):
            value = check_positive(f.name, getattr(self, f.name), unit=PARAMETER_UNITS[f.name])
            object.__setattr__(self, f.name, value)

    @classmethod
    def table2(cls) -> MotorParameters:
        """The Maxon DC 218009 + GP 52 (81:1) drive of Table 2."""
        return cls()

    def with_overrides(self, overrides: Mapping[str, float]) -> MotorParameters:
        """A copy with some parameters replaced (absolute SI values)."""
        _check_names(overrides)
        return replace(self, **{k: float(v) for k, v in overrides.items()})

    def with_relative_errors(self, errors: Mapping[str, float]) -> MotorParameters:
        """A copy with each named parameter multiplied by (1 + error): the mismatched 'true' plant."""
        _check_names(errors)
        for name, err in errors.items():
            if not math.isfinite(float(err)) or float(err) <= -1.0:
                raise ParameterError(f"relative error of {name} must be a finite number > -1, got {err!r}")
        return replace(self, **{k: getattr(self, k) * (1.0 + float(v)) for k, v in errors.items()})

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def _check_names(mapping: Mapping[str, float]) -> None:
    unknown = sorted(set(mapping) - set(PARAMETER_UNITS))
    if unknown:
        raise ParameterError(f"unknown plant parameter {unknown[0]!r}; allowed: {', '.join(PARAMETER_UNITS)}")


class ContinuousModel(NamedTuple):
    """dz/dt = A z + B u + E d, y = C z (d is tau_L for the physical model, xi for the flat model)."""

    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    C: np.ndarray


class DiscreteModel(NamedTuple):
    """x(k+1) = A x(k) + B u(k) + E d(k), y(k) = C x(k), inputs held constant over one sample (ZOH)."""

    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    C: np.ndarray
    sampling_time: float


def physical_model(p: MotorParameters) -> ContinuousModel:
    """Eqs. (3)-(5). The printed B_ec = [0; 1; 1/L] is a misprint: the two-state model has B_ec = [0; 1/L]."""
    A = np.array([[-p.b_e / p.J_e, p.eta * p.k_m / p.J_e], [-p.eta * p.k_e / p.L, -p.R / p.L]])
    B = np.array([[0.0], [1.0 / p.L]])
    E = np.array([[-p.load_gain / p.J_e], [0.0]])
    C = np.array([[1.0, 0.0]])
    return ContinuousModel(A, B, E, C)


def zoh(A: np.ndarray, G: np.ndarray, sampling_time: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation (26), (34) of dz/dt = A z + G w.

    One matrix exponential of the augmented matrix [[A, G], [0, 0]] * Ts gives both A_d = e^{A Ts} (top-left block)
    and G_d = int_0^Ts e^{A s} ds G (top-right block), for every input column of G at once.
    """
    Ts = check_positive("sampling_time", sampling_time, unit="s")
    n, m = A.shape[0], G.shape[1]
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = G
    Phi = expm(M * Ts)
    return Phi[:n, :n].copy(), Phi[:n, n:].copy()


def discretise(model: ContinuousModel, sampling_time: float) -> DiscreteModel:
    """ZOH discretisation of a continuous model for both the control input and the disturbance input."""
    Ad, G = zoh(model.A, np.hstack([model.B, model.E]), sampling_time)
    nb = model.B.shape[1]
    return DiscreteModel(Ad, G[:, :nb], G[:, nb:], model.C.copy(), float(sampling_time))


class DiscretePlant:
    """The simulated drive: exact ZOH stepping of (2) over one sample, optionally split into sub-steps.

    The input u and the load torque are held constant over the sample (the paper samples tau(t) uniformly, Sec. 5.2).
    Sub-steps only change the result when a nonlinearity is active: Coulomb friction ``coulomb`` [N m] on the output
    shaft, tau_f = coulomb * sign(omega_1) (or tanh(omega_1 / smoothing) when ``smoothing`` > 0 rad/s), is evaluated
    at the start of each sub-step and held over it (fixed-step integration). With coulomb = 0 and backlash = 0 the
    plant is linear and every sub-step count gives the same samples up to round-off.

    ``backlash`` [rad] > 0 is a dead zone of that total width in the gear mesh, measured at the output shaft
    (docs/nonlinearities.md): the drive becomes a motor side (J_m = f J_e, b_m = f b_e, the current) and a load side
    (J_l = (1 - f) J_e, b_l = (1 - f) b_e, the load torque, the friction, the output speed omega_1) with f =
    ``motor_inertia_fraction``. While the teeth are in contact the two sides move together and the plant is exactly
    the linear plant above; contact is lost when the torque the mesh would have to transmit changes sign, the sides
    then move independently until the relative angle delta = theta_m - theta_l has crossed the gap
    [-backlash/2, backlash/2], and the gap closes with an inelastic impact (the speeds become equal, momentum
    J_m omega_m + J_l omega_l is conserved). Each mode is integrated exactly (ZOH over a sub-step, friction held
    like the inputs); an event inside a sub-step (mesh torque through zero, gap closed) is located by linear
    interpolation of that quantity over the sub-step, and the sub-step is split there (at most one event per
    sub-step; a second one is found at the start of the next). The gear state (motor speed, delta, contact
    side) is held by the plant between calls of :meth:`step`; a state that the plant did not return itself (a new
    run) starts in contact on the side that carries the present mesh torque, or in the middle of the gap if no
    torque is transmitted (see :meth:`reset`).
    """

    def __init__(
        self,
        params: MotorParameters,
        sampling_time: float,
        *,
        substeps: int = 1,
        coulomb: float = 0.0,
        smoothing: float = 0.0,
        backlash: float = 0.0,
        motor_inertia_fraction: float = MOTOR_INERTIA_FRACTION,
    ) -> None:
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise ParameterError(f"substeps must be an integer >= 1, got {substeps!r}")
        self.params = params
        self.sampling_time = check_positive("sampling_time", sampling_time, unit="s")
        self.substeps = substeps
        self.coulomb = check_nonnegative("coulomb_friction", coulomb, unit="N m")
        self.smoothing = check_nonnegative("coulomb_smoothing", smoothing, unit="rad/s")
        self.backlash = check_nonnegative("backlash", backlash, unit="rad")
        fraction = float(motor_inertia_fraction)
        if isinstance(motor_inertia_fraction, bool) or not 0.0 < fraction < 1.0:
            raise ParameterError(f"motor_inertia_fraction must be a number > 0 and < 1, got {motor_inertia_fraction!r}")
        self.motor_inertia_fraction = fraction
        self.continuous = physical_model(params)
        h = self.sampling_time / substeps
        sub = discretise(self.continuous, h)
        # Plain floats: a 2-state step in scalar arithmetic is several times faster than small numpy mat-vecs.
        (self._a11, self._a12), (self._a21, self._a22) = sub.A.tolist()
        self._b1, self._b2 = sub.B[:, 0].tolist()
        self._e1, self._e2 = sub.E[:, 0].tolist()
        self.model = discretise(self.continuous, self.sampling_time)
        if self.backlash > 0.0:
            self._gap_continuous = gap_model(params, fraction)
            gap = discretise(self._gap_continuous, h)
            self._gap_A = gap.A.tolist()
            self._gap_B = gap.B[:, 0].tolist()
            self._gap_E = gap.E[:, 0].tolist()
        if self.backlash == 0.0 and self.coulomb == 0.0 and substeps == 1:
            self.step = self._step_linear  # type: ignore[method-assign]
        self.reset()

    def friction(self, omega: float) -> float:
        """Coulomb friction torque on the output shaft [N m] (zero when disabled)."""
        if self.coulomb == 0.0:
            return 0.0
        if self.smoothing > 0.0:
            return self.coulomb * math.tanh(omega / self.smoothing)
        return self.coulomb * (1.0 if omega > 0.0 else -1.0 if omega < 0.0 else 0.0)

    # -- backlash state --------------------------------------------------------------------------------------

    def reset(self) -> None:
        """Forget the gear state: the next :meth:`step` starts it from the state it is given."""
        self.motor_speed = math.nan  # omega_m [rad/s], motor side reflected to the output shaft
        self.gap = math.nan  # delta = theta_m - theta_l [rad], in [-backlash/2, backlash/2]
        self.contact = 0  # +1 / -1: teeth in contact on that side; 0: the gap is open
        self._last: tuple[float, float] | None = None

    def mesh_torque(self, current: float, tau_load: float, omega: float) -> float:
        """Torque the mesh must transmit to the load side [N m] to keep both sides together (rigid contact).

        From J_m dw/dt = -b_m w + eta k_m i - tau_mesh, J_l dw/dt = -b_l w - load_gain tau_L - tau_f + tau_mesh with
        the same dw/dt and b split like J: tau_mesh = (1 - f) eta k_m i + f (load_gain tau_L + tau_f).
        """
        p, f = self.params, self.motor_inertia_fraction
        return (1.0 - f) * p.eta * p.k_m * current + f * (p.load_gain * tau_load + self.friction(omega))

    def _start_gear(self, omega: float, current: float, u: float, tau_load: float) -> None:
        torque = self.mesh_torque(current, tau_load, omega)
        side = 1 if torque > 0.0 else -1 if torque < 0.0 else 0
        self.motor_speed, self.contact, self.gap = omega, side, 0.5 * self.backlash * side

    # -- stepping --------------------------------------------------------------------------------------------

    def step(self, omega: float, current: float, u: float, tau_load: float) -> tuple[float, float]:
        """Advance the state (omega_1, i) by one sampling period under constant u [V] and tau_load [N m]."""
        if self.backlash > 0.0:
            return self._step_backlash(omega, current, u, tau_load)
        for _ in range(self.substeps):
            tau = tau_load + self.friction(omega) / self.params.load_gain  # E carries load_gain; friction does not
            omega, current = (
                self._a11 * omega + self._a12 * current + self._b1 * u + self._e1 * tau,
                self._a21 * omega + self._a22 * current + self._b2 * u + self._e2 * tau,
            )
        return omega, current

    def _step_linear(self, omega: float, current: float, u: float, tau_load: float) -> tuple[float, float]:
        """:meth:`step` of the linear plant (one sub-step, no friction, no backlash): the same arithmetic without the
        loop and the friction call (the closed loops of the fits run it millions of times); + 0.0 is the friction
        term, 0.0 / load_gain, so even a load of -0.0 gives the same bits."""
        tau = tau_load + 0.0
        return (self._a11 * omega + self._a12 * current + self._b1 * u + self._e1 * tau,
                self._a21 * omega + self._a22 * current + self._b2 * u + self._e2 * tau)

    def _step_backlash(self, omega: float, current: float, u: float, tau_load: float) -> tuple[float, float]:
        if self._last != (omega, current):  # a state this plant did not produce: a new run
            self._start_gear(omega, current, u, tau_load)
        p, f, half = self.params, self.motor_inertia_fraction, 0.5 * self.backlash
        g, drive = p.load_gain, (1.0 - f) * p.eta * p.k_m
        A, B, E = self._gap_A, self._gap_B, self._gap_E
        wm, wl, i, delta, side = self.motor_speed, omega, current, self.gap, self.contact
        for _ in range(self.substeps):
            friction = self.friction(wl)  # held over the sub-step, like the inputs
            load = g * tau_load + friction  # resisting torque on the load side
            if side != 0 and side * (drive * i + f * load) < 0.0:  # the mesh would have to pull: separate
                side = 0
            if side != 0:  # rigid contact: the linear plant
                tau = tau_load + friction / g
                wl1 = self._a11 * wl + self._a12 * i + self._b1 * u + self._e1 * tau
                i1 = self._a21 * wl + self._a22 * i + self._b2 * u + self._e2 * tau
                start, end = side * (drive * i + f * load), side * (drive * i1 + f * load)
                if end >= 0.0:
                    wm = wl = wl1
                    i = i1
                    continue
                # the mesh torque reverses within the sub-step: contact up to its zero, then the gap
                theta = start / (start - end)
                wl, i = self._contact_part(theta, wl, i, u, tau)
                wm, wl, i, delta = self._gap_part(1.0 - theta, (wl, wl, i, half * side), u, load)
                side = 0
                continue
            z = (wm, wl, i, delta)
            wm1, wl1, i1, delta1 = (
                A[r][0] * z[0] + A[r][1] * z[1] + A[r][2] * z[2] + A[r][3] * z[3] + B[r] * u + E[r] * load
                for r in range(4)
            )
            if -half < delta1 < half:
                wm, wl, i, delta = wm1, wl1, i1, delta1
                continue
            # the gap closes within the sub-step: the gap up to the flank (delta interpolated linearly), an
            # inelastic impact (speeds equal, momentum J_m w_m + J_l w_l conserved), then contact
            side = 1 if delta1 > 0.0 else -1
            theta = min(1.0, max(0.0, (side * half - delta) / (delta1 - delta)))
            wm, wl, i, _ = self._gap_part(theta, z, u, load)
            delta = half * side
            wl = f * wm + (1.0 - f) * wl
            wl, i = self._contact_part(1.0 - theta, wl, i, u, tau_load + friction / g)
            wm = wl
        self.motor_speed, self.gap, self.contact = wm, delta, side
        self._last = (wl, i)
        return wl, i

    def _contact_part(self, fraction: float, omega: float, current: float, u: float,
                      tau: float) -> tuple[float, float]:
        """(omega, i) after ``fraction`` of a sub-step in contact (exact ZOH over that time)."""
        if fraction <= 0.0:
            return omega, current
        m = self.continuous
        Ad, G = zoh(m.A, np.hstack([m.B, m.E]), fraction * self.sampling_time / self.substeps)
        x = Ad @ np.array([omega, current]) + G @ np.array([u, tau])
        return float(x[0]), float(x[1])

    def _gap_part(self, fraction: float, z: tuple[float, float, float, float], u: float,
                  load: float) -> tuple[float, float, float, float]:
        """(omega_m, omega_l, i, delta) after ``fraction`` of a sub-step with the gap open (exact ZOH)."""
        if fraction <= 0.0:
            return z
        m = self._gap_continuous
        Ad, G = zoh(m.A, np.hstack([m.B, m.E]), fraction * self.sampling_time / self.substeps)
        x = Ad @ np.array(z) + G @ np.array([u, load])
        return float(x[0]), float(x[1]), float(x[2]), float(x[3])

    def equilibrium(self, omega: float, tau_load: float = 0.0) -> tuple[float, float, float]:
        """Steady state (omega, i, u) of (2) at speed ``omega`` under a constant load (friction included)."""
        p = self.params
        current = (p.b_e * omega + p.load_gain * tau_load + self.friction(omega)) / (p.eta * p.k_m)
        u = p.R * current + p.eta * p.k_e * omega
        return omega, current, u


def gap_model(p: MotorParameters, motor_fraction: float) -> ContinuousModel:
    """The drive with the gear mesh open: z = (omega_m, omega_l, i, delta), input u, disturbance d = the resisting
    torque on the load side (load_gain tau_L + tau_f), output omega_l (docs/nonlinearities.md).

        J_m d omega_m/dt = -b_m omega_m + eta k_m i        J_m = f J_e, b_m = f b_e
        J_l d omega_l/dt = -b_l omega_l - d                J_l = (1 - f) J_e, b_l = (1 - f) b_e
        L di/dt          = -eta k_e omega_m - R i + u
        d delta/dt       = omega_m - omega_l
    """
    f = float(motor_fraction)
    Jm, Jl, bm, bl = f * p.J_e, (1.0 - f) * p.J_e, f * p.b_e, (1.0 - f) * p.b_e
    A = np.array([
        [-bm / Jm, 0.0, p.eta * p.k_m / Jm, 0.0],
        [0.0, -bl / Jl, 0.0, 0.0],
        [-p.eta * p.k_e / p.L, 0.0, -p.R / p.L, 0.0],
        [1.0, -1.0, 0.0, 0.0],
    ])
    B = np.array([[0.0], [0.0], [1.0 / p.L], [0.0]])
    E = np.array([[0.0], [-1.0 / Jl], [0.0], [0.0]])
    C = np.array([[0.0, 1.0, 0.0, 0.0]])
    return ContinuousModel(A, B, E, C)
