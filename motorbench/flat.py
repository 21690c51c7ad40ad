"""The flat model of the drive (Sec. 2.1): flat output y_f = omega_1, eqs. (6)-(20) and (55).

    y'' + a1 y' + a0 y = b u + xi,   xi = -R/(J_e L) tau_L - (1/J_e) dtau_L/dt          (16)-(18)

Misprints resolved here (see docs/model.md): the printed (12) shifts derivative orders and drops eta; from (6) the
current is i = (J_e y' + b_e y + tau_L) / (eta k_m).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from .errors import ParameterError
from .filters import first_order_lfilter, first_order_lfilter_zi
from .lti import recursion
from .plant import ContinuousModel, DiscreteModel, MotorParameters, discretise, physical_model


@dataclass(frozen=True)
class FlatCoefficients:
    """a0, a1, b of (18)."""

    a0: float
    a1: float
    b: float

    @classmethod
    def from_parameters(cls, p: MotorParameters) -> FlatCoefficients:
        return cls(
            a0=(p.eta**2 * p.k_m * p.k_e + p.R * p.b_e) / (p.J_e * p.L),
            a1=p.b_e / p.J_e + p.R / p.L,
            b=p.eta * p.k_m / (p.J_e * p.L),
        )


def flat_model(p: MotorParameters) -> ContinuousModel:
    """Continuous flat state space (19)-(20), state z_f = (y_f, dy_f/dt), disturbance input xi."""
    c = FlatCoefficients.from_parameters(p)
    A = np.array([[0.0, 1.0], [-c.a0, -c.a1]])
    B = np.array([[0.0], [c.b]])
    E = np.array([[0.0], [1.0]])
    C = np.array([[1.0, 0.0]])
    return ContinuousModel(A, B, E, C)


def discrete_flat_model(p: MotorParameters, sampling_time: float) -> DiscreteModel:
    """Exact ZOH discretisation (55) of the flat model (26): A_fd, B_fd, E_fd, C_fd."""
    return discretise(flat_model(p), sampling_time)


def xi_from_load(p: MotorParameters, tau_load: np.ndarray | float, dtau_load: np.ndarray | float) -> np.ndarray:
    """Generalised disturbance (17): xi = -R/(J_e L) tau_L - (1/J_e) dtau_L/dt (times ``load_gain``, 1 as printed)."""
    return -p.load_gain * (p.R / (p.J_e * p.L) * np.asarray(tau_load) + np.asarray(dtau_load) / p.J_e)


def flat_from_physical(p: MotorParameters, omega: float, current: float, tau_load: float) -> np.ndarray:
    """Flat state (y, y') from the physical state (omega_1, i) through (6)."""
    dy = (-p.b_e * omega + p.eta * p.k_m * current - p.load_gain * tau_load) / p.J_e
    return np.array([omega, dy])


def physical_from_flat(p: MotorParameters, y: np.ndarray | float, dy: np.ndarray | float,
                       tau_load: np.ndarray | float) -> np.ndarray:
    """Physical state (omega_1, i) from the flat state: omega_1 = y and (12), corrected to
    i = (J_e y' + b_e y + tau_L) / (eta k_m). Arrays give a (2, n) result."""
    return np.array([y, (p.J_e * dy + p.b_e * y + p.load_gain * tau_load) / (p.eta * p.k_m)])


def input_from_flat(
    p: MotorParameters, y: np.ndarray | float, dy: np.ndarray | float, ddy: np.ndarray | float,
    tau_load: np.ndarray | float = 0.0, dtau_load: np.ndarray | float = 0.0,
) -> np.ndarray:
    """Flat input parametrisation (14): u = (y'' + a1 y' + a0 y - xi) / b."""
    c = FlatCoefficients.from_parameters(p)
    xi = xi_from_load(p, tau_load, dtau_load)
    return (np.asarray(ddy) + c.a1 * np.asarray(dy) + c.a0 * np.asarray(y) - xi) / c.b


def feedforward(p: MotorParameters, y: np.ndarray | float, dy: np.ndarray | float,
                ddy: np.ndarray | float) -> np.ndarray:
    """Flat feed-forward (48): u_f* = (y*'' + a1 y*' + a0 y*) / b (disturbance neglected)."""
    return input_from_flat(p, y, dy, ddy)


TorqueMode = Literal["static", "first_order"]


class TorqueReconstructor:
    """tau_hat from an estimate of xi (the paper plots tau_hat but does not say how it is obtained; docs/model.md).

    ``static``: neglect dtau/dt in (17): tau_hat = -(J_e L / R) xi_hat.

    ``first_order``: invert (17) exactly in discrete time. In the simulation the load torque is held over each sample,
    so the sequence xi(k) that makes the ZOH flat model (55) reproduce the plant's output samples is tau(k) filtered
    by G_tau(z) / G_xi(z), where G_tau and G_xi are the ZOH pulse transfer functions from tau_L (physical model (33))
    and from xi (flat model (55)) to y. Both share their poles, so the inverse G_xi / G_tau is the first-order
    recursion n_tau1 tau(k) + n_tau0 tau(k-1) = n_xi1 xi(k) + n_xi0 xi(k-1). It returns tau exactly when xi_hat
    is exact, and equals the static map at DC (gain -J_e L / R).
    """

    def __init__(self, p: MotorParameters, sampling_time: float, mode: TorqueMode | str = "first_order") -> None:
        if mode not in ("static", "first_order"):
            raise ParameterError(f"tau_hat reconstruction must be 'static' or 'first_order', got {mode!r}")
        self.mode = mode
        self.static_gain = -p.J_e * p.L / (p.R * p.load_gain)
        n_tau = _pulse_numerator(discretise(physical_model(p), sampling_time))
        n_xi = _pulse_numerator(discrete_flat_model(p, sampling_time))
        # tau = (n_xi / n_tau) xi, both numerators first order in z^-1 after removing the common delay.
        self.b = n_xi / n_tau[0]
        self.a = n_tau / n_tau[0]
        if abs(self.a[1]) >= 1.0:
            raise ParameterError("first_order tau_hat reconstruction is unstable at this sampling time; use 'static'")

    def __call__(self, xi_hat: np.ndarray, *, fast: bool = False) -> np.ndarray:
        """Reconstruct tau_hat for a whole series of xi_hat (NaN in, NaN out). ``fast`` (for fits): the filter's
        state recursion z(k+1) = -a1 z(k) + (b1 - a1 b0) xi(k), tau_hat = z + b0 xi, in compiled code
        (``lti.recursion``), equal to the default (``lfilter``'s arithmetic, bit for bit) to round-off."""
        xi = np.asarray(xi_hat, dtype=float)
        if self.mode == "static" or xi.size == 0 or not np.all(np.isfinite(xi)):
            return self.static_gain * xi
        # Start at rest at the first value (no transient from an implied zero history).
        zi = first_order_lfilter_zi(self.b, self.a) * xi[0]
        if fast:
            (b0, b1), a1 = self.b, self.a[1]
            state = recursion(np.array([[-a1]]), zi.reshape(1), ((b1 - a1 * b0) * xi).reshape(-1, 1))
            return state[:-1, 0] + b0 * xi
        return first_order_lfilter(self.b, self.a, xi, zi=zi)


def _pulse_numerator(model: DiscreteModel) -> np.ndarray:
    """Numerator [n1, n0] of C (zI - A)^-1 E = (n1 z + n0) / det(zI - A) for a 2-state model."""
    A, E, C = model.A, model.E[:, 0], model.C[0]
    n1 = C @ E
    n0 = C @ (A - np.trace(A) * np.eye(2)) @ E  # adj(zI - A) = z I + (A - tr(A) I)
    return np.array([n1, n0])
