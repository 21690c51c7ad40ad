"""The drive's operating limits beyond the input voltage box, shared by every MPC of a scenario (docs/constraints.md).

Units: ``input_rate_max`` V/s (the QP takes ``input_rate_max * Ts`` volts per sample, so a scenario means the same
slew rate at every sampling time), ``current_max`` A (armature current, both signs), ``speed_min``/``speed_max``
rad/s (gearhead speed). None = no such limit. ``current_soft``/``speed_soft``: exact-penalty slack (default) or
hard rows; the input box and the rate limit are always hard (they constrain only the inputs and ``u = u(k-1)``
held constant always satisfies both). ``slack_weight`` rho and ``slack_norm`` are described in
``constrained_qp``. The plant enforces none of these: it saturates the voltage (``input_limits``) only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import ParameterError
from .plant import MotorParameters

__all__ = ["Constraints", "SLACK_NORMS", "steady_state_current"]

SLACK_NORMS = ("max", "sum")


@dataclass(frozen=True)
class Constraints:
    """Limits of the MPCs' QPs (module docstring for units); the default has none."""

    input_rate_max: float | None = None
    current_max: float | None = None
    speed_min: float | None = None
    speed_max: float | None = None
    current_soft: bool = True
    speed_soft: bool = True
    slack_weight: float = 1e8
    slack_norm: str = "max"

    def __post_init__(self) -> None:
        for name in ("input_rate_max", "current_max"):
            v = getattr(self, name)
            if v is not None and not (_real(v) and v > 0):
                raise ParameterError(f"constraints.{name} must be a finite number > 0 or null, got {v!r}")
        for name in ("speed_min", "speed_max"):
            v = getattr(self, name)
            if v is not None and not _real(v):
                raise ParameterError(f"constraints.{name} must be a finite number or null, got {v!r}")
        if self.speed_min is not None and self.speed_max is not None and not self.speed_min < self.speed_max:
            raise ParameterError(f"constraints.speed_max must be > speed_min ({self.speed_min!r} rad/s), "
                                 f"got {self.speed_max!r}")
        for name in ("current_soft", "speed_soft"):
            if not isinstance(getattr(self, name), bool):
                raise ParameterError(f"constraints.{name} must be true or false, got {getattr(self, name)!r}")
        if not (_real(self.slack_weight) and self.slack_weight > 0):
            raise ParameterError(f"constraints.slack_weight must be a finite number > 0, got {self.slack_weight!r}")
        if self.slack_norm not in SLACK_NORMS:
            raise ParameterError(f"constraints.slack_norm must be one of {', '.join(SLACK_NORMS)}, "
                                 f"got {self.slack_norm!r}")

    @property
    def has_rows(self) -> bool:
        """True when any limit beyond the input box is set (the MPCs then solve the constrained QP)."""
        return any(v is not None for v in (self.input_rate_max, self.current_max, self.speed_min, self.speed_max))

    def rate_per_sample(self, sampling_time: float) -> float | None:
        """The input-increment bound du_max [V per sample] at this sampling time."""
        return None if self.input_rate_max is None else self.input_rate_max * sampling_time

    @property
    def speed(self) -> tuple[float | None, float | None] | None:
        return None if self.speed_min is None and self.speed_max is None else (self.speed_min, self.speed_max)


def steady_state_current(p: MotorParameters, speed: np.ndarray | float, tau_load: np.ndarray | float) -> np.ndarray:
    """The current that holds ``speed`` [rad/s] against ``tau_load`` [N m]: (12) with y' = 0,
    ``i = (b_e y + load_gain tau_L) / (eta k_m)``."""
    return (p.b_e * np.asarray(speed, dtype=float) + p.load_gain * np.asarray(tau_load, dtype=float)) / (
        p.eta * p.k_m)


def _real(v: object) -> bool:
    return (isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
            and math.isfinite(float(v)))  # type: ignore[arg-type,unused-ignore]
