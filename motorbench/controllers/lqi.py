"""Linear quadratic integral control, eqs. (33)-(45)."""

from __future__ import annotations

from typing import Annotated

import numpy as np
from scipy.linalg import solve_discrete_are

from ..checks import Choice, Number
from ..flat import feedforward, physical_from_flat
from ..plant import discretise, physical_model
from .base import ControlContext, Controller, LinearLaw, ParamsModel

#: ``none``: the law (45) as printed, pure feedback. ``flat``: (45) about the flat reference trajectory,
#: u(k) = u*(k) - K_xe (x_e(k) - x_e*(k)) - k_I x_I(k), with u* the flat feed-forward (48) and x_e* = (y*, i*)
#: from (12), both at zero load and from the reference's analytic derivatives.
FEEDFORWARD_MODES = ("none", "flat")


_WEIGHT = Annotated[float, Number(ge=0, finite_word=True)]


class LQIParams(ParamsModel):
    """Q = diag(q_speed, q_current, q_integral) of (42) on (omega_1, i, x_I) and the input weight R_u.

    The paper prints neither; the defaults are motorbench's (see configs for what each case uses).
    ``feedforward``: ``none`` is (45) as printed; ``flat`` adds the reference feed-forward (FEEDFORWARD_MODES).
    """

    q_speed: _WEIGHT = 1.0
    q_current: _WEIGHT = 0.0
    q_integral: _WEIGHT = 100.0
    r: Annotated[float, Number(gt=0, finite_word=True)] = 0.01
    feedforward: Annotated[str, Choice(FEEDFORWARD_MODES, quote=False)] = "none"


def lqi_augmented_model(context: ControlContext) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A_ea, B_ea, E_ea, B_r of (39)-(41) from the ZOH model (33)-(34)."""
    d = discretise(physical_model(context.params), context.sampling_time)
    Ts = context.sampling_time
    A = np.zeros((3, 3))
    A[:2, :2] = d.A
    A[2, :2] = -Ts * d.C[0]
    A[2, 2] = 1.0
    B = np.vstack([d.B, [[0.0]]])
    E = np.vstack([d.E, [[0.0]]])
    Br = np.array([[0.0], [0.0], [Ts]])
    return A, B, E, Br


def lqi_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: float) -> np.ndarray:
    """K_LQI of (43)-(44) from the discrete algebraic Riccati equation of (39) and (42)."""
    P = solve_discrete_are(A, B, Q, np.array([[R]]))
    return np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


class LQI(Controller):
    """u(k) = -K_xe x_e(k) - k_I x_I(k) (45), x_I(k+1) = x_I(k) + Ts (y*(k) - y(k)) (37); with
    ``feedforward: flat``, u(k) = u*(k) - K_xe (x_e(k) - x_e*(k)) - k_I x_I(k) (FEEDFORWARD_MODES).

    Feeds back the measured speed and the armature current; the current measurement is exact unless the
    scenario sets ``measurement_noise.current_std`` (a noisy current sensor).
    """

    type_name = "lqi"
    Params = LQIParams

    def __init__(self, context: ControlContext, *, label: str = "", **params: object) -> None:
        super().__init__(context, label=label, **params)
        p = self.params
        A, B, _, _ = lqi_augmented_model(context)
        self.gain = lqi_gain(A, B, np.diag([p.q_speed, p.q_current, p.q_integral]), p.r)
        self._k_speed, self._k_current, self._k_integral = (float(v) for v in self.gain[0])
        self._Ts = context.sampling_time
        n = context.n_steps
        if p.feedforward == "flat":
            # y is reference_samples() (the same evaluation), so the reference is evaluated once
            y, dy, ddy = context.reference.evaluate(np.arange(n) * context.sampling_time)
            speed, current = physical_from_flat(context.params, y, dy, 0.0)
            # u*(k) + K_xe x_e*(k), so that the law keeps the form of (45): u = offset(k) - K_xe x_e - k_I x_I
            offset = feedforward(context.params, y, dy, ddy) + self._k_speed * speed + self._k_current * current
            ref = y
        else:
            offset, ref = np.zeros(n), context.reference_samples()
        # arrays for linear_law, lists for the per-step path (the same floats)
        self._ref_array, self._offset_array = np.asarray(ref, dtype=float), np.asarray(offset, dtype=float)
        self._ref, self._offset = self._ref_array.tolist(), self._offset_array.tolist()
        self.reset()

    def reset(self) -> None:
        self._integral = 0.0

    def step(self, k: int, y_meas: float, current_meas: float) -> float:
        u = self._offset[k] - (self._k_speed * y_meas + self._k_current * current_meas
                               + self._k_integral * self._integral)
        self._integral += self._Ts * (self._ref[k] - y_meas)
        return self.saturate(u)

    def linear_law(self) -> LinearLaw:
        """(45) and (37) without saturation as a ``LinearLaw``: the state x_I, u = offset(k) - K_xe m(k) - k_I x_I
        (offset 0 for ``feedforward: none``), x_I(k+1) = x_I(k) + Ts (y*(k) - y_m(k)), x_I(0) = 0."""
        Ts = self._Ts
        return LinearLaw(
            A=np.array([[1.0]]),
            B=np.array([[-Ts, 0.0]]),
            C=np.array([-self._k_integral]),
            D=np.array([-self._k_speed, -self._k_current]),
            f=Ts * self._ref_array.reshape(-1, 1),
            g=self._offset_array.copy(),
            X0=np.zeros((1, 2)),
            x0=np.zeros(1),
        )
