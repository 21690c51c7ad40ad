"""Flat feed-forward incremental PID, eqs. (46)-(54)."""

from __future__ import annotations

from typing import Annotated

import numpy as np

from ..checks import Choice, Number
from ..flat import FlatCoefficients, feedforward
from .base import ControlContext, Controller, LinearLaw, ParamsModel

FEEDFORWARD_MODES = ("forward_difference", "analytic", "none")


_GAIN = Annotated[float, Number(ge=0, finite_word=True)]


class PIDParams(ParamsModel):
    """Gains of (52) and the feed-forward of (48): forward differences (49)-(50), analytic derivatives, or none.

    The paper prints no gains; the defaults are motorbench's.
    """

    kp: _GAIN = 5.0
    ki: _GAIN = 50.0
    kd: _GAIN = 0.0
    feedforward: Annotated[str, Choice(FEEDFORWARD_MODES, quote=False)] = "forward_difference"


class FlatPID(Controller):
    """u(k) = u_f*(k) + u_PID(k) (53), saturated (54), with the incremental PID (52) on e = y* - y_m (51).

    Anti-windup: the velocity form stores the applied (saturated) feedback part, u_PID(k) = sat(u) - u_f*(k), so
    the next increment starts from what the actuator really delivered (conditioned integration); the integral
    can never wind up beyond the limits.
    """

    type_name = "pid"
    Params = PIDParams

    def __init__(self, context: ControlContext, *, label: str = "", **params: object) -> None:
        super().__init__(context, label=label, **params)
        p = self.params
        Ts = context.sampling_time
        self._ref = context.reference_samples(extra=2)
        self._u_ff_array = np.asarray(self._feedforward(context, p.feedforward), dtype=float)  # for linear_law
        self._u_ff = self._u_ff_array.tolist()
        self._r = self._ref.tolist()
        self._kp, self._ki_ts, self._kd_ts = p.kp, p.ki * Ts, p.kd / Ts
        self.reset()

    def _feedforward(self, context: ControlContext, mode: str) -> np.ndarray:
        n, Ts, r = context.n_steps, context.sampling_time, self._ref
        if mode == "none":
            return np.zeros(n)
        if mode == "analytic":
            y, dy, ddy = context.reference.evaluate(np.arange(n) * Ts)
            return feedforward(context.params, y, dy, ddy)
        c = FlatCoefficients.from_parameters(context.params)
        dr = (r[1 : n + 1] - r[:n]) / Ts  # (49)
        ddr = (r[2 : n + 2] - 2.0 * r[1 : n + 1] + r[:n]) / Ts**2  # (50)
        return (ddr + c.a1 * dr + c.a0 * r[:n]) / c.b

    def reset(self) -> None:
        self._e1: float | None = None
        self._e2 = 0.0
        self._u_pid = 0.0

    def step(self, k: int, y_meas: float, current_meas: float) -> float:
        e = self._r[k] - y_meas
        if self._e1 is None:  # no derivative or proportional kick at start: e(-1) = e(-2) = e(0)
            self._e1 = self._e2 = e
        du = self._kp * (e - self._e1) + self._ki_ts * e + self._kd_ts * (e - 2.0 * self._e1 + self._e2)
        u = self.saturate(self._u_ff[k] + self._u_pid + du)
        self._u_pid = u - self._u_ff[k]
        self._e2, self._e1 = self._e1, e
        return u

    def linear_law(self) -> LinearLaw:
        """(52)-(53) without saturation as a ``LinearLaw`` in two states, from (52)'s increment
        du(k) = g0 e(k) + g1 e(k-1) + g2 e(k-2), g0 = kp + ki Ts + kd/Ts, g1 = -(kp + 2 kd/Ts), g2 = kd/Ts:
        a(k) = u_PID(k-1) + g1 e(k-1) + g2 e(k-2), b(k) = g2 e(k-1), so u_PID(k) = a(k) + g0 e(k),
        a(k+1) = a(k) + (g0 + g1) e(k) + b(k), b(k+1) = g2 e(k); the start e(-1) = e(-2) = e(0), u_PID(-1) = 0
        gives a(0) = (g1 + g2) e(0), b(0) = g2 e(0). With e = y* - y_m and u = u_f* + u_PID."""
        g0 = self._kp + self._ki_ts + self._kd_ts
        g1 = -(self._kp + 2.0 * self._kd_ts)
        g2 = self._kd_ts
        n = self.context.n_steps
        r = self._ref[:n]
        return LinearLaw(
            A=np.array([[1.0, 1.0], [0.0, 0.0]]),
            B=np.array([[-(g0 + g1), 0.0], [-g2, 0.0]]),
            C=np.array([1.0, 0.0]),
            D=np.array([-g0, 0.0]),
            f=np.column_stack([(g0 + g1) * r, g2 * r]),
            g=self._u_ff_array + g0 * r,
            X0=np.array([[-(g1 + g2), 0.0], [-g2, 0.0]]),
            x0=np.array([(g1 + g2) * r[0], g2 * r[0]]),
        )
