"""The scenario config schema: a YAML file -> a frozen, validated ``Scenario`` (pydantic v2 models).

The models below are the one source of the schema: validation, defaults, ``to_dict``, the documentation test
(``schema_keys``) and the JSON Schema for editors (``json_schema``, ``motorbench schema``) all come from them.
Every model is frozen and rejects unknown keys (``extra="forbid"``); the load-torque kinds are a discriminated
union on ``kind``. Each field's value check is a ``motorbench.checks`` object in its ``Annotated`` metadata; it
converts the value (ints -> float for numbers, lists -> tuples, mappings -> read-only) and says what is allowed.

How to add a key:
  1. Add a field to the model: ``my_key: Annotated[float, Number(ge=0, unit="s")] = 1.0`` (the default is written
     as it would be in YAML and goes through the same check; no default = required). Fields keep their order in
     messages and in the dumped ``config.yaml``. A rule involving several keys is a ``model_validator(mode="after")``
     raising ``custom_error(detail, key)``. A new section is a ``Config`` subclass with a ``what`` text.
  2. Document it in ``docs/configs.md`` (a test checks that every key of ``schema_keys()`` is there).
  3. Regenerate the editor schema: ``motorbench schema --no-plugins --out configs/scenario.schema.json`` (a test
     compares). The same holds for a new controller parameter (its ``Params`` model is part of the schema).

Every validation failure is a ``ConfigError`` whose message is one line: ``FILE: DOTTED.KEY: what is allowed,
got what`` (``format_error`` over pydantic's ``ValidationError``). Mappings inside a scenario are read-only
(``MappingProxyType``) and lists are tuples, so a scenario is immutable all the way down (and, because of the
mappings, not hashable).
"""

from __future__ import annotations

import copy
import math
import re
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Discriminator, Field, PrivateAttr, Tag, ValidationError, model_validator

from motorbench.atomic import atomic_write_text
from motorbench.checks import (
    MISSING,
    Boolean,
    Check,
    Choice,
    FreeMapping,
    Integer,
    ListOf,
    Name,
    Nullable,
    Number,
    NumberTable,
    OneOf,
    Pattern,
    Reject,
    Section,
    Text,
    checks_of,
    custom_error,
    first_error,
    show,
    thaw,
    unknown_key,
)
from motorbench.errors import ConfigError
from motorbench.plant import MOTOR_INERTIA_FRACTION

__all__ = [
    "AR1Config",
    "CompositeLoad",
    "Config",
    "ConstraintsConfig",
    "ControllerSpec",
    "InputLimits",
    "LoadTorqueConfig",
    "MetricsConfig",
    "NoLoad",
    "NoiseConfig",
    "OrderSweepConfig",
    "PlantConfig",
    "ReferenceConfig",
    "Scenario",
    "StepLoad",
    "Transition",
    "dump_scenario",
    "json_schema",
    "load_scenario",
    "parse_scenario",
    "parse_value",
    "schema_keys",
]

PLANT_PARAMETER_NAMES = ("k_e", "k_m", "R", "L", "J_e", "b_e", "eta", "load_gain")
PAPER_TABLES = ("Table 1", "Table 3", "Table 4", "Table 5")
JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"

_S = "seconds"
_PLANT_UNITS = {"k_e": "V s/rad", "k_m": "N m/A", "R": "ohm", "L": "H", "J_e": "kg m^2", "b_e": "N m s/rad"}


# ----------------------------------------------------------------------------------------------------------
# The base model: key checks with the one-line messages
# ----------------------------------------------------------------------------------------------------------


class Config(BaseModel):
    """Base of the schema's models: frozen, unknown keys rejected with a suggestion, defaults validated."""

    model_config = ConfigDict(frozen=True, extra="forbid", validate_default=True)

    what: ClassVar[str] = "a mapping"  # what the messages say this section must be

    @model_validator(mode="before")
    @classmethod
    def _check_keys(cls, value: Any) -> Any:
        if isinstance(value, BaseModel):
            return value
        if not isinstance(value, Mapping):
            raise custom_error(f"must be {cls.what}, got {show(value)}")
        names = list(cls.model_fields)
        for raw in value:
            if raw not in names:
                raise custom_error(cls._misplaced(raw) or unknown_key(str(raw), names), str(raw))
        missing = {name: MISSING for name, info in cls.model_fields.items()
                   if info.is_required() and name not in value and checks_of(info.metadata) is not None}
        return {**value, **missing} if missing else value  # the field's check reports it, in field order

    @classmethod
    def _misplaced(cls, key: object) -> str | None:
        """A message for a key that belongs to another variant of this section (None: simply unknown)."""
        return None

    def to_dict(self) -> dict[str, Any]:
        """The resolved values as plain dicts, lists and scalars, in field order."""
        return {name: _plain(getattr(self, name)) for name in type(self).model_fields}


def _plain(value: Any) -> Any:
    if isinstance(value, Config):
        return value.to_dict()
    if isinstance(value, tuple) and any(isinstance(v, Config) for v in value):
        return [_plain(v) for v in value]
    return thaw(value)


def section(model: type[Config]) -> Section:
    """The field check of a nested section: a mapping (the model checks the rest)."""
    return Section(model.what)


def format_error(exc: ValidationError, source: str) -> ConfigError:
    """The one-line ``ConfigError`` of a ValidationError's first error: ``SOURCE: DOTTED.KEY: detail``."""
    key, detail = first_error(exc)
    return ConfigError(detail, file=source, key=key or None)


# ----------------------------------------------------------------------------------------------------------
# The models
# ----------------------------------------------------------------------------------------------------------


class PlantConfig(Config):
    """The true plant: parameter overrides, mismatch to the design model, integration, nonlinearities."""

    parameters: Annotated[Mapping[str, float], NumberTable(
        tuple((n, Number(gt=0, unit=_PLANT_UNITS.get(n, ""))) for n in PLANT_PARAMETER_NAMES),
        "a mapping of parameter overrides")] = Field(default_factory=dict)  # the nominal (Table 2) values, SI
    mismatch: Annotated[Mapping[str, float], NumberTable(
        tuple((n, Number(gt=-1, unit="relative error")) for n in PLANT_PARAMETER_NAMES),
        "a mapping of relative parameter errors")] = Field(default_factory=dict)  # true = design * (1 + error)
    substeps: Annotated[int, Integer(ge=1)] = 1
    initial_state: Annotated[str, Choice(("rest", "steady"))] = "steady"
    coulomb_friction: Annotated[float, Number(ge=0, unit="N m")] = 0.0
    coulomb_smoothing: Annotated[float, Number(ge=0, unit="rad/s")] = 0.0  # 0 = sign function
    backlash: Annotated[float, Number(ge=0, unit="rad")] = 0.0
    # J_m / J_e of the backlash model's motor side
    motor_inertia_fraction: Annotated[float, Number(gt=0, lt=1)] = MOTOR_INERTIA_FRACTION
    # computation delay: the input computed at sample k is applied from sample k + delay (simulate.py)
    delay: Annotated[int, Integer(ge=0, unit="samples")] = 0


class Transition(Config):
    """One smooth reference transition (76)-(77) from the current value to ``to`` over [start, end]."""

    what: ClassVar[str] = "a mapping {start, end, to}"

    start: Annotated[float, Number(ge=0, unit=_S)]
    end: Annotated[float, Number(unit=_S)]
    to: Annotated[float, Number(unit="rad/s")]

    @model_validator(mode="after")
    def _end_after_start(self) -> Transition:
        if not self.end > self.start:
            raise custom_error(f"must be > start ({self.start!r} seconds), got {self.end!r}", "end")
        return self


#: Keys of each further signal kind (``reference.add``, ``load_torque.add``): (required, optional).
SIGNAL_KIND_KEYS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "ramp": (("slope",), ("start", "end")),
    "sine": (("amplitude", "frequency"), ("phase", "start", "end")),
    "chirp": (("amplitude", "f0", "f1", "start", "end"), ()),
    "steps": (("times", "values"), ()),
    "file": (("path",), ("time_column", "value_column", "interpolation")),
}


class SignalComponent(Config):
    """A further signal added onto the reference or the load (signals.py): a ramp, sine, chirp, steps or a CSV
    file; each kind takes its own keys (``SIGNAL_KIND_KEYS``). Values in the signal's unit (rad/s or N m)."""

    what: ClassVar[str] = "a mapping {kind, ...} with kind ramp, sine, chirp, steps or file"

    kind: Annotated[str, Choice(tuple(SIGNAL_KIND_KEYS))]
    slope: Annotated[float | None, Nullable(Number(unit="per s"))] = None
    amplitude: Annotated[float | None, Nullable(Number())] = None
    frequency: Annotated[float | None, Nullable(Number(gt=0, unit="Hz"))] = None
    phase: Annotated[float | None, Nullable(Number(unit="rad"))] = None
    f0: Annotated[float | None, Nullable(Number(ge=0, unit="Hz"))] = None
    f1: Annotated[float | None, Nullable(Number(ge=0, unit="Hz"))] = None
    start: Annotated[float | None, Nullable(Number(ge=0, unit=_S))] = None
    end: Annotated[float | None, Nullable(Number(ge=0, unit=_S))] = None
    times: Annotated[tuple[float, ...] | None, Nullable(ListOf(Number(ge=0, unit=_S), nonempty=True))] = None
    values: Annotated[tuple[float, ...] | None, Nullable(ListOf(Number(), nonempty=True))] = None
    # a CSV file with a header row; a relative path is relative to the config file that names it
    path: Annotated[str | None, Nullable(Text())] = None
    time_column: Annotated[str | None, Nullable(Text())] = None
    value_column: Annotated[str | None, Nullable(Text())] = None
    interpolation: Annotated[str | None, Nullable(Choice(("linear", "previous")))] = None

    @model_validator(mode="after")
    def _kind_keys(self) -> SignalComponent:
        required, optional = SIGNAL_KIND_KEYS[self.kind]
        for name in type(self).model_fields:
            if name == "kind":
                continue
            value = getattr(self, name)
            if name in required and value is None:
                raise custom_error(f"is required for kind {self.kind!r}", name)
            if name not in required and name not in optional and value is not None:
                kinds = [k for k, (r, o) in SIGNAL_KIND_KEYS.items() if name in r or name in o]
                raise custom_error(f"only allowed when kind is {' or '.join(map(repr, kinds))}", name)
        if self.kind == "chirp" and self.end is not None and self.start is not None and not self.end > self.start:
            raise custom_error(f"must be > start ({self.start!r} seconds), got {self.end!r}", "end")
        if self.kind in ("ramp", "sine") and self.end is not None and self.end < (self.start or 0.0):
            raise custom_error(f"must be >= start, got {self.end!r}", "end")
        if self.kind == "steps" and self.times is not None and self.values is not None:
            if len(self.times) != len(self.values):
                raise custom_error(f"must have as many entries as times ({len(self.times)}), got "
                                   f"{len(self.values)}", "values")
            if any(b <= a for a, b in zip(self.times, self.times[1:], strict=False)):
                raise custom_error(f"must be strictly increasing, got {list(self.times)!r}", "times")
        return self

    def to_dict(self) -> dict[str, Any]:
        return {name: _plain(getattr(self, name)) for name in type(self).model_fields
                if name == "kind" or getattr(self, name) is not None}


_ADD = Annotated[tuple[SignalComponent, ...], ListOf(section(SignalComponent))]


class ReferenceConfig(Config):
    """The speed reference y*: ``initial`` then the transitions in order."""

    initial: Annotated[float, Number(unit="rad/s")] = 0.0
    transitions: Annotated[tuple[Transition, ...], ListOf(section(Transition))] = ()
    add: _ADD = ()  # further signals added onto the transitions (SignalComponent)

    @model_validator(mode="after")
    def _in_order(self) -> ReferenceConfig:
        for i in range(1, len(self.transitions)):
            prev, tr = self.transitions[i - 1], self.transitions[i]
            if tr.start < prev.end:
                raise custom_error(f"must be >= the previous transition's end ({prev.end!r} seconds), got "
                                   f"{tr.start!r}", f"transitions[{i}].start")
        return self

    @property
    def final(self) -> float:
        """The value after the last transition [rad/s]."""
        return self.transitions[-1].to if self.transitions else self.initial


class AR1Config(Config):
    """The AR(1) torque noise (87): tau_n(k) = alpha tau_n(k-1) + sigma sqrt(1 - alpha^2) w(k)."""

    what: ClassVar[str] = "a mapping {alpha, sigma}"

    alpha: Annotated[float, Number(ge=0, lt=1)] = 0.94
    sigma: Annotated[float, Number(ge=0, unit="N m")] = 0.25  # stationary standard deviation

    @property
    def beta(self) -> float:
        """beta_tau = sigma sqrt(1 - alpha^2) [N m]."""
        return self.sigma * math.sqrt(1.0 - self.alpha**2)


# Every load kind ends with these keys (further signals added onto the profile, the AR(1) noise (87) and the scale
# of (88)).
_AR1 = Annotated[AR1Config | None, Nullable(section(AR1Config))]
_SCALE = Annotated[float, Number(gt=0)]


class _Load(Config):
    """The applied load torque tau_L (88) = scale * (profile + AR(1) noise); one model per ``kind``."""

    @classmethod
    def _misplaced(cls, key: object) -> str | None:
        kinds = [kind for kind, model in LOAD_KINDS.items() if model is not cls and key in model.model_fields]
        return f"only allowed when kind is {' or '.join(map(repr, kinds))}" if kinds else None

    def resolved_c_tau(self) -> float | None:
        """c_tau of (85) as a number; ``None`` unless the kind is composite."""
        return None


class NoLoad(_Load):
    """No load profile (only the AR(1) noise, if any)."""

    kind: Literal["none"] = "none"
    add: _ADD = ()
    ar1: _AR1 = None
    scale: _SCALE = 1.0


class StepLoad(_Load):
    """A load step: ``initial`` before ``time``, ``magnitude`` from ``time`` on (Case I). ``time_from``: the time
    counts from the start of the run (``run_start``) or of the first reference transition (``motion_start``;
    Sec. 5.1's "eight seconds after start the motion", docs/model.md, open readings)."""

    kind: Literal["step"]
    time: Annotated[float, Number(ge=0, unit=_S)]
    time_from: Annotated[str, Choice(("run_start", "motion_start"))] = "run_start"
    magnitude: Annotated[float, Number(unit="N m")]
    initial: Annotated[float, Number(unit="N m")] = 0.0
    add: _ADD = ()
    ar1: _AR1 = None
    scale: _SCALE = 1.0


class CompositeLoad(_Load):
    """The composite profile (85)-(86): drift + sine until ``t_switch``, then the constant ``tau_c``."""

    kind: Literal["composite"]
    tau0: Annotated[float, Number(unit="N m")] = 2.0
    alpha1: Annotated[float, Number(unit="N m/s")] = 0.05
    alpha2: Annotated[float, Number(unit="N m/s^2")] = 0.001
    amplitude: Annotated[float, Number(unit="N m")] = 2.0
    omega: Annotated[float, Number(gt=0, unit="rad/s")] = 0.85
    t_switch: Annotated[float, Number(ge=0, unit=_S)] = 25.75
    tau_c: Annotated[float, Number(unit="N m")] = 5.0
    c_tau: Annotated[Literal["auto"] | float, OneOf((Choice(("auto",)), Number(unit="N m")))] = "auto"
    add: _ADD = ()
    ar1: _AR1 = None
    scale: _SCALE = 1.0

    def resolved_c_tau(self) -> float:
        """c_tau of (85) as a number (``'auto'``: tau_b(t_switch) = tau_c)."""
        if not isinstance(self.c_tau, str):
            return float(self.c_tau)
        t = self.t_switch
        drift = self.tau0 + self.alpha1 * t + self.alpha2 * t * t
        return self.tau_c - drift - self.amplitude * math.sin(self.omega * t)


LOAD_KINDS: dict[str, type[_Load]] = {"none": NoLoad, "step": StepLoad, "composite": CompositeLoad}


class _LoadKind(Check):
    """The load section's own check: a mapping whose ``kind`` (default 'none') is one of LOAD_KINDS."""

    kind = Choice(tuple(LOAD_KINDS))

    def describe(self) -> str:
        return "a mapping"

    def __call__(self, value: Any) -> Any:
        if isinstance(value, BaseModel):
            return value
        if not isinstance(value, Mapping):
            raise self.expected(value)
        try:
            self.kind(value.get("kind", "none"))
        except Reject as exc:
            raise Reject(exc.detail, "kind") from None
        return value


def _load_tag(value: Any) -> str:
    kind = value.get("kind", "none") if isinstance(value, Mapping) else getattr(value, "kind", None)
    return f"<{kind}>"  # a union tag; left out of the dotted keys in messages


LoadTorqueConfig = Annotated[
    Annotated[NoLoad, Tag("<none>")]
    | Annotated[StepLoad, Tag("<step>")]
    | Annotated[CompositeLoad, Tag("<composite>")],
    Discriminator(_load_tag),
    _LoadKind(),
]


class NoiseConfig(Config):
    """Zero-mean Gaussian measurement noise (89)."""

    speed_std: Annotated[float, Number(ge=0, unit="rad/s")] = 0.0
    current_std: Annotated[float, Number(ge=0, unit="A")] = 0.0
    # the speed measured by an encoder of this many counts per output-shaft revolution (simulate.py); None = exact
    encoder_counts: Annotated[int | None, Nullable(Integer(ge=1))] = None


class InputLimits(Config):
    """The actuator saturation [V]."""

    min: Annotated[float, Number(unit="V")] = -48.0
    max: Annotated[float, Number(unit="V")] = 48.0

    @model_validator(mode="after")
    def _ordered(self) -> InputLimits:
        if not self.min < self.max:
            raise custom_error(f"must be > min ({self.min!r} V), got {self.max!r}", "max")
        return self


class ConstraintsConfig(Config):
    """Operating limits beyond the input box, shared by every MPC of the scenario (docs/constraints.md); null =
    none. The plant enforces only ``input_limits``; LQI and PID ignore these (their violations are measured)."""

    input_rate_max: Annotated[float | None, Nullable(Number(gt=0, unit="V/s"))] = None  # |u(k) - u(k-1)| / Ts
    current_max: Annotated[float | None, Nullable(Number(gt=0, unit="A"))] = None  # |i| of the armature
    speed_min: Annotated[float | None, Nullable(Number(unit="rad/s"))] = None  # gearhead speed omega_1
    speed_max: Annotated[float | None, Nullable(Number(unit="rad/s"))] = None
    current_soft: Annotated[bool, Boolean()] = True  # exact-penalty slack (true) or hard rows
    speed_soft: Annotated[bool, Boolean()] = True
    # rho of the exact penalty, cost units per unit of relative violation (constrained_qp)
    slack_weight: Annotated[float, Number(gt=0, unit="QP cost per relative violation")] = 1e8
    slack_norm: Annotated[str, Choice(("max", "sum"))] = "max"  # rho * the largest / the summed violation

    @model_validator(mode="after")
    def _ordered(self) -> ConstraintsConfig:
        if self.speed_min is not None and self.speed_max is not None and not self.speed_min < self.speed_max:
            raise custom_error(f"must be > speed_min ({self.speed_min!r} rad/s), got {self.speed_max!r}",
                               "speed_max")
        return self


class MetricsConfig(Config):
    """How the metrics are computed."""

    output: Annotated[str, Choice(("true", "measured"))] = "true"
    tau_hat: Annotated[str, Choice(("first_order", "static"))] = "first_order"


CONTROLLER_TYPE = Pattern(r"[A-Za-z0-9_.-]+|[A-Za-z_][\w.]*:[A-Za-z_][\w.]*",
                          "a registered controller type such as 'lqi', 'pid', 'flat_mpc' or 'package.module:Class'")


class ControllerSpec(Config):
    """One controller to run: a unique label, a type, and its params (validated by the controller class;
    only the form of ``type`` is checked here, whether it exists when the controller is built)."""

    what: ClassVar[str] = "a mapping {label, type, params}"

    label: Annotated[str, Name()]
    type: Annotated[str, CONTROLLER_TYPE]
    params: Annotated[Mapping[str, Any], FreeMapping("a mapping of controller parameters")] = Field(
        default_factory=dict)  # read-only; lists inside are tuples

    def params_dict(self) -> dict[str, Any]:
        """A mutable deep copy of ``params`` with plain dicts and lists."""
        return thaw(self.params)


class OrderSweepConfig(Config):
    """Settings of ``motorbench sweep-order``."""

    orders: Annotated[tuple[int, ...], ListOf(Integer(ge=0), nonempty=True, unique=True)] = (0, 1, 2, 3, 4, 5)
    controller: Annotated[str | None, Nullable(Name())] = None  # label; None = the first flat_mpc
    signals: Annotated[str, Choice(("open_loop", "closed_loop"))] = "open_loop"
    # also run the controller in closed loop for every order (order_sweep_closed_loop.csv)
    closed_loop: Annotated[bool, Boolean()] = True


class Scenario(Config):
    """One validated scenario file. Build it with ``load_scenario`` or ``parse_scenario``."""

    what: ClassVar[str] = "a mapping of keys such as name, sampling_time, duration, controllers"

    name: Annotated[str, Name()]
    description: Annotated[str, Text()] = ""
    # the published table this scenario reproduces (report.py places it beside)
    paper_table: Annotated[str | None, Nullable(Choice(PAPER_TABLES))] = None
    # a reproduction variant's name (report.py judges the paper's claims per variant)
    variant: Annotated[str | None, Nullable(Name())] = None
    seed: Annotated[int, Integer(ge=0)] = 0
    sampling_time: Annotated[float, Number(gt=0, unit=_S)]
    duration: Annotated[float, Number(gt=0, unit=_S)]
    plant: PlantConfig = Field(default_factory=PlantConfig)
    reference: ReferenceConfig = Field(default_factory=ReferenceConfig)
    load_torque: LoadTorqueConfig = Field(default_factory=NoLoad)
    measurement_noise: NoiseConfig = Field(default_factory=NoiseConfig)
    input_limits: InputLimits = Field(default_factory=InputLimits)
    constraints: ConstraintsConfig = Field(default_factory=ConstraintsConfig)
    metrics: MetricsConfig = Field(default_factory=MetricsConfig)
    controllers: Annotated[tuple[ControllerSpec, ...], ListOf(section(ControllerSpec), nonempty=True)]
    order_sweep: OrderSweepConfig = Field(default_factory=OrderSweepConfig)
    seeds: Annotated[tuple[int, ...] | None, Nullable(ListOf(Integer(ge=0), nonempty=True, unique=True))] = None
    # controller params a config does not give: 'auto' from the plant, sampling and noise (defaults.py), 'paper'
    # the built-in values of each Params (the shipped paper configs)
    controller_defaults: Annotated[str, Choice(("auto", "paper"))] = "auto"

    _source: str = PrivateAttr("<config>")  # where it was read from; not a config key, not compared

    @model_validator(mode="after")
    def _cross_keys(self) -> Scenario:
        ratio = self.duration / self.sampling_time
        n = round(ratio)
        if n < 1 or abs(ratio - n) > 1e-9 * n:
            raise custom_error(
                f"must be an integer multiple of sampling_time ({self.sampling_time!r} seconds), got "
                f"{self.duration!r} (duration / sampling_time = {ratio:.12g})", "duration")
        for i, tr in enumerate(self.reference.transitions):
            if tr.end > self.duration:
                raise custom_error(f"must be <= duration ({self.duration!r} seconds), got {tr.end!r}",
                                   f"reference.transitions[{i}].end")
        labels = [c.label for c in self.controllers]
        for j, label in enumerate(labels):
            if label in labels[:j]:
                raise custom_error(f"duplicate label {label!r} (also controllers[{labels.index(label)}].label); "
                                   "labels must be unique", f"controllers[{j}].label")
        return self

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Scenario) and self.__dict__ == other.__dict__

    __hash__ = None  # type: ignore[assignment]  # holds read-only mappings

    @property
    def source(self) -> str:
        """The file (or ``<config>``) the scenario was read from; error messages name it."""
        return self._source

    def with_source(self, source: str) -> Scenario:
        """The same scenario, read from ``source``."""
        out = self.model_copy()
        out._source = source
        return out

    @property
    def n_steps(self) -> int:
        """Number of samples: duration / sampling_time (an integer, checked on load)."""
        return round(self.duration / self.sampling_time)

    @property
    def seed_list(self) -> tuple[int, ...]:
        """The Monte Carlo seeds: ``seeds`` if given, else ``(seed,)``."""
        return self.seeds if self.seeds is not None else (self.seed,)

    @property
    def labels(self) -> tuple[str, ...]:
        return tuple(c.label for c in self.controllers)

    def controller(self, label: str) -> ControllerSpec:
        """The controller with this label (ConfigError listing the labels if there is none)."""
        for c in self.controllers:
            if c.label == label:
                return c
        raise ConfigError(
            f"unknown controller label {label!r}; labels: {', '.join(self.labels)}",
            file=self.source,
            key="controllers",
        )

    def sweep_controller(self) -> ControllerSpec:
        """The controller whose Kalman tuning ``sweep-order`` uses (``order_sweep.controller``).

        Resolved here rather than on load, so that ``select`` of other controllers keeps a scenario valid.
        """
        label = self.order_sweep.controller
        if label is None:
            for c in self.controllers:
                if c.type == "flat_mpc":
                    return c
            raise ConfigError(
                "is null and no controller has type 'flat_mpc'; set it to one of the labels: "
                + ", ".join(self.labels),
                file=self.source,
                key="order_sweep.controller",
            )
        if label not in self.labels:
            raise ConfigError(
                f"{label!r} is not a controller label; labels: {', '.join(self.labels)}",
                file=self.source,
                key="order_sweep.controller",
            )
        return self.controller(label)

    def with_overrides(self, overrides: Mapping[str, object]) -> Scenario:
        """A re-validated copy with ``{dotted.key: value}`` applied in order.

        Keys are dotted paths into ``to_dict()``: ``sampling_time``, ``load_torque.ar1.sigma`` (a null section
        is created), ``controllers.MPC_p.params.horizon`` (controllers by label) or ``controllers[0].label``
        and ``reference.transitions[1].to`` (list items by index). Values are used as given (a CLI parses them
        with ``parse_value`` first). Setting ``load_torque.kind`` drops the old kind's keys that are not
        overridden. Errors name ``<source> (with overrides)`` and the key.
        """
        source = f"{self.source} (with overrides)"
        data = self.to_dict()
        for dotted, value in overrides.items():
            _set_dotted(data, dotted, value, source)
        load = data.get("load_torque")
        if "load_torque.kind" in overrides and isinstance(load, dict) and load.get("kind") in LOAD_KINDS:
            given = {k.split(".", 1)[1].split(".")[0] for k in overrides if k.startswith("load_torque.")}
            keep = LOAD_KINDS[load["kind"]].model_fields
            for name in list(load):
                if name not in keep and name not in given:
                    del load[name]
        return parse_scenario(data, source=source).with_source(self.source)

    def select(self, labels: Sequence[str]) -> Scenario:
        """A copy with only the controllers with these labels, in the scenario's order."""
        if isinstance(labels, str):
            labels = [labels]
        wanted = list(labels)
        if not wanted:
            raise ConfigError(
                f"no controller labels selected; labels: {', '.join(self.labels)}",
                file=self.source,
                key="controllers",
            )
        for label in wanted:
            if label not in self.labels:
                raise ConfigError(
                    f"unknown controller label {label!r}; labels: {', '.join(self.labels)}",
                    file=self.source,
                    key="controllers",
                )
        out = self.model_copy(update={"controllers": tuple(c for c in self.controllers if c.label in wanted)})
        out._source = self.source
        return out


# ----------------------------------------------------------------------------------------------------------
# The schema as data: every key (for the documentation test) and the JSON Schema (for editors)
# ----------------------------------------------------------------------------------------------------------


def _models_in(annotation: Any) -> tuple[list[type[Config]], bool]:
    """The Config models inside a field's annotation and whether they sit in a list (``tuple[X, ...]``)."""
    origin = typing.get_origin(annotation)
    if isinstance(annotation, type) and issubclass(annotation, Config):
        return [annotation], False
    if origin is Annotated:
        return _models_in(typing.get_args(annotation)[0])
    if origin in (typing.Union, types.UnionType):
        found: list[type[Config]] = []
        listed = False
        for arg in typing.get_args(annotation):
            models, in_list = _models_in(arg)
            found += models
            listed = listed or in_list
        return found, listed
    if origin is tuple:
        found = [m for arg in typing.get_args(annotation) for m in _models_in(arg)[0]]
        return found, True
    return [], False


def schema_keys() -> list[str]:
    """Every key of the schema as a dotted path; list items are written ``controllers[].label``."""
    out: list[str] = []

    def walk(model: type[Config], prefix: str) -> None:
        for name, info in model.model_fields.items():
            key = prefix + name
            if key not in out:
                out.append(key)
            check = checks_of(info.metadata)
            if isinstance(check, NumberTable):
                out.extend(f"{key}.{n}" for n, _ in check.checks if f"{key}.{n}" not in out)
            models, listed = _models_in(info.annotation)
            for m in models:
                walk(m, key + ("[]." if listed else "."))

    walk(Scenario, "")
    return out


def json_schema(*, controller_types: Sequence[str] = (), plugins: bool = True) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a scenario file, with each controller type's ``params``.

    ``params`` is checked per ``type`` (``if``/``then``) for the built-in controllers, the entry-point plugins (if
    ``plugins``) and the ``package.module:Class`` types in ``controller_types``, when their ``Params`` is a
    pydantic model; other types keep a free mapping. A file with ``extends:`` (a variant) may give any subset of
    the top-level keys, each checked as in a full file, plus ``overrides:`` (dotted keys, checked only on load).
    Cross-key rules (duration a multiple of sampling_time, unique labels, ...) are checked only on load.
    """
    from motorbench.controllers import BUILTIN, available_controllers, get_controller_class
    from motorbench.controllers.base import params_json_schema
    from motorbench.errors import MotorbenchError

    ref = "#/$defs/{model}"
    scenario = Scenario.model_json_schema(ref_template=ref)
    defs = scenario.pop("$defs")
    rules = []
    found = [n for n in available_controllers() if n not in BUILTIN] if plugins else []
    for type_name in dict.fromkeys([*BUILTIN, *found, *controller_types]):
        try:
            params_type = get_controller_class(type_name).Params
        except MotorbenchError:
            if type_name in controller_types:
                raise
            continue  # a broken entry point: its params stay free
        params = params_json_schema(params_type, ref_template=ref)
        if params is None:
            continue
        defs.update(params.pop("$defs", {}))
        title = params.get("title", type_name)
        defs[title] = params
        rules.append({"if": {"properties": {"type": {"const": type_name}}, "required": ["type"]},
                      "then": {"properties": {"params": {"$ref": f"#/$defs/{title}"}}}})
    if rules:
        defs["ControllerSpec"]["allOf"] = rules
    defs["Scenario"] = scenario
    defs["ScenarioVariant"] = {
        "type": "object",
        "description": "A variant: extends a base file, replaces some of its top-level keys, then applies "
                       "the dotted overrides.",
        "properties": {
            "extends": {"type": "string", "minLength": 1,
                        "description": "the base scenario file, relative to this file"},
            "overrides": {"type": "object", "description": "dotted keys (controllers by label) -> values"},
            **scenario["properties"],
        },
        "required": ["extends"],
        "additionalProperties": False,
    }
    return {
        "$schema": JSON_SCHEMA_DIALECT,
        "title": "motorbench scenario",
        "description": "A motorbench scenario file (docs/configs.md); a file with extends: is a variant.",
        "if": {"type": "object", "required": ["extends"]},
        "then": {"$ref": "#/$defs/ScenarioVariant"},
        "else": {"$ref": "#/$defs/Scenario"},
        "$defs": defs,
    }


# ----------------------------------------------------------------------------------------------------------
# Loading, parsing, dumping
# ----------------------------------------------------------------------------------------------------------


def parse_scenario(data: Mapping[str, Any], *, source: str = "<config>") -> Scenario:
    """Validate a mapping (e.g. parsed YAML) into a Scenario; errors name ``source`` and the dotted key."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"the top level must be a mapping of keys, got {show(data)}", file=source)
    try:
        scenario = Scenario.model_validate(data)
    except ValidationError as exc:
        raise format_error(exc, source) from None
    return scenario.with_source(source)


class _UniqueKeyLoader(yaml.SafeLoader):
    """yaml.SafeLoader that rejects duplicate keys in a mapping (PyYAML silently keeps the last one)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: set[Any] = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            try:
                duplicate = key in seen
            except TypeError:  # unhashable key: SafeLoader reports it
                continue
            if duplicate:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {key!r}", key_node.start_mark
                )
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


# YAML 1.1 (PyYAML) reads 1e5 and 1.0e5 as strings; people write them as numbers, so read them as floats.
_UniqueKeyLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


def parse_value(text: str) -> Any:
    """A command-line value (``--set key=value``) read as YAML the way scenario files are: ``1e4``, ``1.0e4`` and
    ``-2.5E-3`` are numbers, ``[1, 2]`` a list, ``true`` a boolean, anything else a string. ``yaml.YAMLError`` if
    it is not valid YAML."""
    return yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 - a SafeLoader subclass


def load_scenario(path: str | Path, *, _chain: tuple[str, ...] = ()) -> Scenario:
    """Read and validate a scenario YAML file (a variant may ``extends:`` another, see ``_load_variant``)."""
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError("file not found", file=source) from None
    except IsADirectoryError:
        raise ConfigError("is a directory, not a scenario file", file=source) from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"not UTF-8 text ({exc.reason} at byte {exc.start})", file=source) from None
    except OSError as exc:
        raise ConfigError(f"cannot read the file: {exc.strerror or exc}", file=source) from None
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        parts = [str(p) for p in (exc.context, exc.problem) if p] or ["invalid YAML"]
        problem = " ".join(", ".join(parts).split())
        where = f"line {mark.line + 1}" if mark is not None else None
        column = f" (column {mark.column + 1})" if mark is not None else ""
        raise ConfigError(f"malformed YAML: {problem}{column}", file=source, key=where) from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"malformed YAML: {' '.join(str(exc).split())}", file=source) from None
    if data is None:
        raise ConfigError(
            "the file is empty; the top level must be a mapping of keys such as name, sampling_time, "
            "duration, controllers",
            file=source,
        )
    if isinstance(data, dict):
        _resolve_signal_paths(data, Path(path).parent)
    if isinstance(data, dict) and "extends" in data:
        return _load_variant(Path(path), data, _chain=_chain)
    return parse_scenario(data, source=source)


def _resolve_signal_paths(data: dict, folder: Path) -> None:
    """Relative ``path`` of the file signals in ``reference.add`` / ``load_torque.add`` -> absolute, relative to
    the config file's folder (so that the resolved config.yaml of a run still finds the file)."""
    for section_name in ("reference", "load_torque"):
        block = data.get(section_name)
        items = block.get("add") if isinstance(block, dict) else None
        if not isinstance(items, list):
            continue
        for item in items:
            if isinstance(item, dict) and isinstance(item.get("path"), str) and item["path"]:
                p = Path(item["path"])
                if not p.is_absolute():
                    item["path"] = str((folder / p).resolve())


def _load_variant(path: Path, data: dict, *, _chain: tuple[str, ...]) -> Scenario:
    """A variant file: ``extends: BASE.yaml`` (relative to this file), top-level keys that replace the base's,
    and ``overrides:`` dotted keys applied last (``Scenario.with_overrides``). Variants may extend variants.
    """
    source = str(path)
    base_ref = data["extends"]
    if not isinstance(base_ref, str) or not base_ref:
        raise ConfigError(f"must be the path of a scenario file, got {base_ref!r}", file=source,
                          key="extends")
    base_path = (path.parent / base_ref).resolve()
    if str(base_path) in _chain:
        raise ConfigError(f"circular extends through {base_ref!r}", file=source, key="extends")
    base = load_scenario(base_path, _chain=(*_chain, str(path.resolve())))
    overrides = data.get("overrides") or {}
    if not isinstance(overrides, dict):
        raise ConfigError("must be a mapping of dotted keys to values", file=source, key="overrides")
    merged = base.to_dict()
    merged.update({k: v for k, v in data.items() if k not in ("extends", "overrides")})
    scenario = parse_scenario(merged, source=source)
    return scenario.with_overrides(overrides) if overrides else scenario


def dump_scenario(s: Scenario, path: str | Path) -> None:
    """Write ``s.to_dict()`` (all defaults filled) as YAML, atomically (temporary file + rename)."""
    path = Path(path)
    text = f"# motorbench scenario, fully resolved from {s.source}\n" + yaml.safe_dump(
        s.to_dict(), sort_keys=False, allow_unicode=True, default_flow_style=False
    )
    atomic_write_text(path, text)


# ----------------------------------------------------------------------------------------------------------
# Overrides
# ----------------------------------------------------------------------------------------------------------

_PART_RE = re.compile(r"([^\[\]]+)((?:\[\d+\])*)")


def _path_tokens(text: str, dotted: str, source: str) -> list[str | int]:
    tokens: list[str | int] = []
    for part in text.split("."):
        m = _PART_RE.fullmatch(part)
        if m is None:
            raise ConfigError("malformed override key; use dotted names and [index] for list items", file=source,
                              key=dotted)
        tokens.append(m.group(1))
        tokens.extend(int(i) for i in re.findall(r"\[(\d+)\]", m.group(2)))
    return tokens


def _set_dotted(data: dict[str, Any], dotted: object, value: object, source: str) -> None:
    """Set ``data[dotted path] = value`` (see ``Scenario.with_overrides``)."""
    if not isinstance(dotted, str) or not dotted:
        raise ConfigError(f"override keys must be non-empty dotted strings, got {show(dotted)}", file=source)
    controllers = data.get("controllers")
    if dotted.startswith("controllers.") and isinstance(controllers, list):
        rest = dotted[len("controllers.") :]
        labels = [c.get("label") if isinstance(c, dict) else None for c in controllers]
        matches = [
            (len(label), i)
            for i, label in enumerate(labels)
            if isinstance(label, str) and (rest == label or rest.startswith(label + "."))
        ]
        if not matches:
            known = ", ".join(str(label) for label in labels)
            raise ConfigError(f"no controller with that label; labels: {known}", file=source, key=dotted)
        length, index = max(matches)
        tail = rest[length + 1 :]
        tokens: list[str | int] = ["controllers", index]
        tokens += _path_tokens(tail, dotted, source) if tail else []
    else:
        tokens = _path_tokens(dotted, dotted, source)

    node: Any = data
    for depth, token in enumerate(tokens):
        last = depth == len(tokens) - 1
        prefix = dotted if last else _render(tokens[: depth + 1])
        if isinstance(token, int):
            if not isinstance(node, list) or not 0 <= token < len(node):
                what = f"a list of length {len(node)}" if isinstance(node, list) else "not a list"
                raise ConfigError(f"cannot set: {_render(tokens[:depth])} is {what}", file=source, key=dotted)
        elif not isinstance(node, dict):
            parent = _render(tokens[:depth])
            raise ConfigError(f"cannot set: {parent} is {show(node)}, not a mapping", file=source, key=dotted)
        if last:
            node[token] = copy.deepcopy(value)
        else:
            child = node[token] if isinstance(token, int) else node.get(token)
            if child is None:  # a null section (e.g. load_torque.ar1) or a new key: create it
                child = node[token] = {}
            if not isinstance(child, (dict, list)):
                raise ConfigError(f"cannot set: {prefix} is {show(child)}, not a mapping", file=source, key=dotted)
            node = child


def _render(tokens: Sequence[str | int]) -> str:
    out = ""
    for t in tokens:
        out += f"[{t}]" if isinstance(t, int) else (f".{t}" if out else t)
    return out
