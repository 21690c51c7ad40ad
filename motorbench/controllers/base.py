"""The controller contract.

A controller is a small class registered under a type name (``motorbench.controllers``). The contract:

* It is built as ``Controller(context, label=..., **params)``: ``context`` (a ``ControlContext``) gives the
  design model parameters (what the controller believes the plant is), the sampling time, the input limits,
  the reference known a priori, the run length and the operating limits (``constraints``, which an MPC
  plans with and other controllers may ignore); ``params`` are its own tuning from the config's ``params``.
  Unknown or invalid params raise ``ParameterError`` naming the label, the parameter and what is allowed.
  Declare the params in ``Params`` as a frozen pydantic model (subclass ``ParamsModel``; put a
  ``motorbench.checks`` check in each field's ``Annotated`` metadata for the one-line messages): ``parse_params``
  rejects unknown keys with a suggestion and validates the values, and ``motorbench schema`` includes the model in
  the JSON Schema of the config's ``params`` for this type. A frozen dataclass is accepted too (unknown keys are
  rejected, the values are not checked and the JSON Schema leaves such ``params`` free).
* ``reset()`` returns it to its initial state, so one instance can run several realisations.
* ``step(k, y_meas, current_meas)`` is called once per sample k = 0, 1, ... with the measured gearhead speed
  [rad/s] and the measured armature current [A] (controllers that need only the speed ignore the current), and
  returns the input u(k) [V] to apply over [k Ts, (k+1) Ts). It must be finite and within the input limits (the
  simulator saturates anyway, as the actuator does; a controller with memory must use the saturated value).
* ``xi_hat`` is the current estimate of the generalised disturbance xi (17) after ``step`` (NaN when the
  controller has no estimator).
* ``stats()`` returns a flat dict of counters for the run's manifest (e.g. QP solves, fallbacks).
* ``linear_law()`` (optional) returns the controller as a ``LinearLaw``, a linear time-invariant law with
  per-sample offsets that gives the same inputs as ``step`` (before saturation) from a fresh ``reset()``, or None
  (the default) when it is not one. Callers that need no per-step timing (the fits, ``linear_loop.py``) then run
  the whole closed loop as one linear recursion while the input stays inside the limits; ``step`` stays the
  reference.

Controllers know nothing of files, processes or plots.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, ValidationError

from ..checks import first_error
from ..constraints import Constraints
from ..defaults import auto_params, span
from ..errors import ParameterError
from ..plant import MotorParameters
from ..signals import Reference


@dataclass(frozen=True)
class ControlContext:
    """What every controller is designed from (identical for all controllers of a scenario)."""

    params: MotorParameters
    sampling_time: float
    u_min: float
    u_max: float
    reference: Reference
    n_steps: int
    constraints: Constraints = Constraints()  # limits beyond the input box, for the MPCs (constraints.py)
    #: measurement-noise standard deviation sigma_y (89) [rad/s], for rules that follow the noise
    speed_std: float = 0.0
    #: ``paper``: the Params' built-in values; ``auto``: missing params from ``defaults.auto_params``
    defaults: str = "paper"

    def reference_samples(self, extra: int = 0) -> np.ndarray:
        """y*(k Ts) for k = 0..n_steps-1+extra (the reference is planned a priori, so previews are allowed)."""
        return self.reference.sample(self.n_steps + extra, self.sampling_time)


@dataclass(frozen=True)
class LinearLaw:
    """A controller as a linear law on the measurements m(k) = (y_m(k), i_m(k)), before saturation:

        x_c(k+1) = A x_c(k) + B m(k) + f(k)        u(k) = C x_c(k) + D m(k) + g(k)
        x_c(0)   = X0 m(0) + x0                    (a start that depends on the first measurement)

    A (nc, nc), B (nc, 2), C (nc,), D (2,), X0 (nc, 2), x0 (nc,); f (n, nc) and g (n,) per sample k = 0..n-1.
    It describes ``step`` only while u(k) is inside the input limits (saturation makes the loop nonlinear)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    f: np.ndarray
    g: np.ndarray
    X0: np.ndarray
    x0: np.ndarray


class ParamsModel(BaseModel):
    """Base of a controller's ``Params``: frozen, unknown keys rejected, defaults validated like given values."""

    model_config = ConfigDict(frozen=True, extra="forbid", validate_default=True)


class NoParams(ParamsModel):
    """A controller without tuning parameters."""


class Controller(ABC):
    """Base class of every controller; see the module docstring for the contract."""

    type_name: ClassVar[str] = ""
    Params: ClassVar[type] = NoParams
    has_estimator: ClassVar[bool] = False

    def __init__(self, context: ControlContext, *, label: str = "", **params: Any) -> None:
        self.context = context
        self.label = label or self.type_name
        self.params = self.effective_params(context, params, label=self.label)

    @classmethod
    def effective_params(cls, context: ControlContext, params: Mapping[str, Any], *, label: str = "") -> Any:
        """The checked ``Params`` a controller built from ``params`` in ``context`` has (with ``defaults: auto``,
        the missing ones from ``defaults.auto_params``), without building the controller."""
        if context.defaults == "auto":
            params = {**auto_params(cls.type_name, context.params, context.sampling_time,
                                    reference_span=span(context.reference_samples()),
                                    u_limit=max(abs(context.u_min), abs(context.u_max)),
                                    speed_std=context.speed_std, given=dict(params)), **params}
        return parse_params(cls.Params, params, label=label or cls.type_name)

    @abstractmethod
    def reset(self) -> None:
        """Return to the initial state."""

    @abstractmethod
    def step(self, k: int, y_meas: float, current_meas: float) -> float:
        """Input u(k) [V] from the measurements at sample k."""

    @property
    def xi_hat(self) -> float:
        """Estimate of the generalised disturbance xi (17); NaN without an estimator."""
        return math.nan

    def stats(self) -> dict[str, float]:
        """Counters for the run's manifest."""
        return {}

    def linear_law(self) -> LinearLaw | None:
        """The controller as a ``LinearLaw`` (the same inputs as ``step`` before saturation), or None if it is not
        linear (the default)."""
        return None

    def saturate(self, u: float) -> float:
        """Clip to the input limits (54) (the value ``min(max(u, u_min), u_max)`` gives, NaN and -0.0 included,
        without the two calls)."""
        lo, hi = self.context.u_min, self.context.u_max
        return lo if u < lo else hi if u > hi else u


def param_names(params_type: type) -> list[str]:
    """The parameter names of a ``Params`` type (a pydantic model or a dataclass), in declaration order."""
    if isinstance(params_type, type) and issubclass(params_type, BaseModel):
        return list(params_type.model_fields)
    return [f.name for f in dataclasses.fields(params_type)]  # type: ignore[arg-type]


def parse_params(params_type: type, values: Mapping[str, Any], *, label: str) -> Any:
    """Build the frozen ``Params`` from a mapping: unknown keys rejected with a suggestion, then the values
    checked (pydantic models) -> ``ParameterError`` ``LABEL: NAME must be ..., got ...``."""
    names = param_names(params_type)
    for key in values:
        if key not in names:
            close = difflib.get_close_matches(key, names, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            allowed = ", ".join(names) if names else "(none)"
            raise ParameterError(f"{label}: unknown parameter {key!r}{hint} allowed: {allowed}")
    if issubclass(params_type, BaseModel):
        try:
            return params_type.model_validate(dict(values))
        except ValidationError as exc:
            key, detail = first_error(exc)
            raise ParameterError(f"{label}: {key} {detail}" if key else f"{label}: {detail}") from None
    try:
        return params_type(**values)
    except TypeError as exc:
        raise ParameterError(f"{label}: {exc}") from None


def params_dict(params: Any) -> dict[str, Any]:
    """The resolved parameters of a ``Params`` instance as a plain dict (lists for tuples)."""
    if isinstance(params, BaseModel):
        return params.model_dump(mode="json")
    return dataclasses.asdict(params)


def params_json_schema(params_type: type, *, ref_template: str = "#/$defs/{model}") -> dict[str, Any] | None:
    """The JSON Schema of a ``Params`` type if it is a pydantic model, else None (a dataclass: free params)."""
    if isinstance(params_type, type) and issubclass(params_type, BaseModel):
        return params_type.model_json_schema(ref_template=ref_template)
    return None


def check_number(label: str, name: str, value: Any, *, low: float | None = None, high: float | None = None,
                 low_open: bool = False, what: str = "") -> float:
    """A finite real number within the given bounds, else ParameterError naming label and parameter."""
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    number = float(value) if ok else math.nan
    if ok and math.isfinite(number):
        ok = (low is None or (number > low if low_open else number >= low)) and (high is None or number <= high)
    else:
        ok = False
    if not ok:
        bound = []
        if low is not None:
            bound.append(f"{'>' if low_open else '>='} {low:g}")
        if high is not None:
            bound.append(f"<= {high:g}")
        allowed = what or ("a finite number " + " and ".join(bound)).strip()
        raise ParameterError(f"{label}: {name} must be {allowed}, got {value!r}")
    return number
