"""The scenario config schema: a YAML file -> a frozen, validated ``Scenario``.

Every key of a scenario file is one ``Key`` row in one of the tables below (``SCHEMA`` is the top level).
A row names the key, the check that validates and converts its value, and its default (``REQUIRED`` if it has
none). The defaults are written as they would appear in YAML and go through the same check as a value from a
file. Each table builds one frozen dataclass whose fields are the table's keys, in the same order; a table may
have a ``validate`` function for rules that involve several keys (e.g. ``min < max``).

To add a key: add a field to the dataclass, a ``Key`` row to its table (same position), and a line to
``docs/configs.md`` (a test checks that every key is documented and that tables and dataclasses agree).

Every validation failure is a ``ConfigError`` whose message is one line: ``FILE: DOTTED.KEY: what is
allowed, got what``. Scenarios are built by ``load_scenario`` / ``parse_scenario``; constructing the
dataclasses directly skips validation. Mappings inside a scenario are read-only (``MappingProxyType``) and
lists are tuples, so a scenario is immutable all the way down (and, because of the mappings, not hashable).
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import math
import numbers
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import yaml

from motorbench.atomic import atomic_write_text
from motorbench.errors import ConfigError
from motorbench.plant import MOTOR_INERTIA_FRACTION

__all__ = [
    "AR1Config",
    "ControllerSpec",
    "InputLimits",
    "LoadTorqueConfig",
    "MetricsConfig",
    "NoiseConfig",
    "OrderSweepConfig",
    "PlantConfig",
    "ReferenceConfig",
    "SCHEMA",
    "Scenario",
    "Transition",
    "dump_scenario",
    "load_scenario",
    "parse_scenario",
    "schema_keys",
]

PLANT_PARAMETER_NAMES = ("k_e", "k_m", "R", "L", "J_e", "b_e", "eta", "load_gain")


# ----------------------------------------------------------------------------------------------------------
# Where a value sits (file + dotted key), and how values are shown in messages
# ----------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class At:
    """The file and the dotted key of the value being checked; makes the ``ConfigError``s."""

    source: str
    key: str = ""

    def dot(self, name: object) -> At:
        return At(self.source, f"{self.key}.{name}" if self.key else str(name))

    def item(self, index: int) -> At:
        return At(self.source, f"{self.key}[{index}]")

    def error(self, detail: str) -> ConfigError:
        return ConfigError(detail, file=self.source, key=self.key or None)

    def expected(self, what: str, value: object) -> ConfigError:
        return self.error(f"must be {what}, got {show(value)}")


def show(value: object) -> str:
    """A short, one-line rendering of a config value for error messages."""
    if isinstance(value, bool):
        return f"{value} (a YAML boolean; yes/no/on/off/true/false are booleans)"
    if value is None:
        return "null"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        text = value if len(value) <= 60 else value[:57] + "..."
        return repr(text)
    if isinstance(value, Mapping):
        return "a mapping"
    if isinstance(value, (list, tuple)):
        return "a list"
    return f"a {type(value).__name__}"


def _bound(x: float) -> str:
    return f"{x:g}"


def _quoted(options: Sequence[str]) -> str:
    return ", ".join(f"'{o}'" for o in options)


def _unknown_key(name: str, allowed: Sequence[str]) -> str:
    close = difflib.get_close_matches(name, allowed, n=1, cutoff=0.6)
    hint = f"did you mean '{close[0]}'? " if close else ""
    return f"unknown key; {hint}allowed: {', '.join(allowed)}"


# ----------------------------------------------------------------------------------------------------------
# Checks: each validates one value, returns it converted (ints -> float for numbers, lists -> tuples,
# mappings -> read-only) and describes what it allows. A failing check raises ConfigError via ``at``.
# ----------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Number:
    """A finite real number (ints accepted, booleans not), optionally bounded; returns a float."""

    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None
    unit: str = ""

    def describe(self, *, finite: bool = False) -> str:
        bounds = [
            f"{op} {_bound(b)}"
            for op, b in ((">", self.gt), (">=", self.ge), ("<", self.lt), ("<=", self.le))
            if b is not None
        ]
        text = ("a finite number" if finite else "a number") + "".join(
            (" " if i == 0 else " and ") + b for i, b in enumerate(bounds)
        )
        return text + (f" ({self.unit})" if self.unit else "")

    def __call__(self, value: object, at: At) -> float:
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise at.expected(self.describe(), value)
        x = float(value)
        if not math.isfinite(x):
            raise at.expected(self.describe(finite=True), value)
        if (
            (self.gt is not None and not x > self.gt)
            or (self.ge is not None and not x >= self.ge)
            or (self.lt is not None and not x < self.lt)
            or (self.le is not None and not x <= self.le)
        ):
            raise at.expected(self.describe(), value)
        return x


@dataclass(frozen=True)
class Integer:
    """An integer (not a float such as 3.0, not a boolean), optionally with a lower bound."""

    ge: int | None = None

    def describe(self) -> str:
        return "an integer" + (f" >= {self.ge}" if self.ge is not None else "")

    def __call__(self, value: object, at: At) -> int:
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise at.expected(self.describe(), value)
        n = int(value)
        if self.ge is not None and n < self.ge:
            raise at.expected(self.describe(), value)
        return n


@dataclass(frozen=True)
class Boolean:
    """A YAML boolean (true/false; not 0/1, not a string)."""

    def describe(self) -> str:
        return "true or false"

    def __call__(self, value: object, at: At) -> bool:
        if not isinstance(value, bool):
            raise at.expected(self.describe(), value)
        return value


@dataclass(frozen=True)
class Text:
    """A string; optionally non-empty."""

    nonempty: bool = False

    def describe(self) -> str:
        return "a non-empty string" if self.nonempty else "a string"

    def __call__(self, value: object, at: At) -> str:
        if not isinstance(value, str) or (self.nonempty and not value.strip()):
            raise at.expected(self.describe(), value)
        return value


_NAME_RE = re.compile(r"[A-Za-z0-9_.-]+")


@dataclass(frozen=True)
class Name:
    """A string usable as a folder or file name: letters, digits, '_', '.', '-' (and not only dots)."""

    def describe(self) -> str:
        return "a name made of letters, digits, '_', '.' and '-'"

    def __call__(self, value: object, at: At) -> str:
        if not isinstance(value, str) or not _NAME_RE.fullmatch(value):
            raise at.expected(self.describe(), value)
        if set(value) == {"."}:
            raise at.error(f"must not consist only of dots (it becomes a file or folder name), got {value!r}")
        return value


_TYPE_RE = re.compile(r"[A-Za-z0-9_.-]+|[A-Za-z_][\w.]*:[A-Za-z_][\w.]*")


@dataclass(frozen=True)
class ControllerType:
    """A registered controller type name (``lqi``) or an import path ``package.module:Class``.

    Only the form is checked here; whether the type exists is checked when the controller is built.
    """

    def describe(self) -> str:
        return "a registered controller type such as 'lqi', 'pid', 'flat_mpc' or 'package.module:Class'"

    def __call__(self, value: object, at: At) -> str:
        if not isinstance(value, str) or not _TYPE_RE.fullmatch(value):
            raise at.expected(self.describe(), value)
        return value


@dataclass(frozen=True)
class Choice:
    """One of a fixed set of strings."""

    options: tuple[str, ...]

    def describe(self) -> str:
        if len(self.options) == 1:
            return f"'{self.options[0]}'"
        return f"one of {_quoted(self.options)}"

    def __call__(self, value: object, at: At) -> str:
        if isinstance(value, str) and value in self.options:
            return value
        if isinstance(value, bool) and str(value).lower() in self.options:
            raise at.error(
                f"must be {self.describe()}, got the YAML boolean {value}; write the word in quotes: "
                f"'{str(value).lower()}'"
            )
        raise at.expected(self.describe(), value)


@dataclass(frozen=True)
class Nullable:
    """``null`` or whatever ``inner`` allows."""

    inner: Any

    def describe(self) -> str:
        return f"null or {self.inner.describe()}"

    def __call__(self, value: object, at: At) -> Any:
        if value is None:
            return None
        try:
            return self.inner(value, at)
        except ConfigError as exc:  # the value itself is wrong (not a key inside it): say null is allowed too
            if exc.key == (at.key or None) and exc.detail.startswith("must be "):
                raise at.error("must be null or " + exc.detail[len("must be ") :]) from None
            raise


@dataclass(frozen=True)
class OneOf:
    """The first of ``options`` that accepts the value (e.g. ``'auto'`` or a number)."""

    options: tuple[Any, ...]

    def describe(self) -> str:
        return " or ".join(o.describe() for o in self.options)

    def __call__(self, value: object, at: At) -> Any:
        for option in self.options:
            try:
                return option(value, at)
            except ConfigError:
                pass
        raise at.expected(self.describe(), value)


@dataclass(frozen=True)
class ListOf:
    """A list whose items ``inner`` allows; returns a tuple. Errors name the item: ``key[2]``."""

    inner: Any
    nonempty: bool = False
    unique: bool = False

    def describe(self) -> str:
        return ("a non-empty list" if self.nonempty else "a list") + f", each item {self.inner.describe()}"

    def __call__(self, value: object, at: At) -> tuple[Any, ...]:
        if not isinstance(value, (list, tuple)):
            raise at.expected(self.describe(), value)
        if self.nonempty and not value:
            raise at.error(f"must be {self.describe()}, got an empty list")
        items = tuple(self.inner(v, at.item(i)) for i, v in enumerate(value))
        if self.unique:
            for j, v in enumerate(items):
                if v in items[:j]:
                    first = f"{at.key}[{items.index(v)}]"
                    raise at.item(j).error(f"duplicate value {show(v)} (also at {first}); must be unique")
        return items


def freeze(value: Any) -> Any:
    """A read-only deep copy: mappings -> MappingProxyType, lists/tuples -> tuples."""
    if isinstance(value, Mapping):
        return MappingProxyType({k: freeze(v) for k, v in value.items()})
    if isinstance(value, (list, tuple)):
        return tuple(freeze(v) for v in value)
    return copy.deepcopy(value)


def thaw(value: Any) -> Any:
    """A plain, mutable deep copy (dicts and lists) of a frozen value; what ``to_dict`` and YAML need."""
    if isinstance(value, Mapping):
        return {k: thaw(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [thaw(v) for v in value]
    return copy.deepcopy(value)


@dataclass(frozen=True)
class FreeMapping:
    """Any mapping with string keys, kept as given (read-only deep copy); validated elsewhere."""

    what: str = "a mapping"

    def describe(self) -> str:
        return self.what

    def __call__(self, value: object, at: At) -> Mapping[str, Any]:
        if not isinstance(value, Mapping):
            raise at.expected(self.describe(), value)
        for k in value:
            if not isinstance(k, str):
                raise at.dot(k).error(f"keys must be strings, got {show(k)}")
        return freeze(value)


class _Marker:
    def __init__(self, name: str) -> None:
        self.name = name

    def __repr__(self) -> str:
        return self.name


REQUIRED: Any = _Marker("REQUIRED")  # Key.default: the key must be given
OMIT: Any = _Marker("OMIT")  # Key.default: an absent key is left out of the result (tables of overrides)


@dataclass(frozen=True)
class Key:
    """One key of a table: its name, its check, its default as written in YAML, and (for tables with a kind
    key) the kinds it belongs to (empty: allowed for every kind)."""

    name: str
    check: Any
    default: Any = REQUIRED
    kinds: tuple[str, ...] = ()


@dataclass(frozen=True)
class Table:
    """A mapping with a fixed set of keys, built into ``build(**values)``.

    Unknown keys are rejected with a close-match suggestion. If ``kind_key`` is set, that key is read first
    and keys whose ``kinds`` do not include its value are rejected; they are passed to ``build`` as ``None``.
    ``validate(obj, at)`` then checks rules that involve several keys.
    """

    keys: tuple[Key, ...]
    build: Callable[..., Any]
    validate: Callable[[Any, At], None] | None = None
    kind_key: str | None = None
    what: str = "a mapping"

    def describe(self) -> str:
        return self.what

    def key(self, name: str) -> Key:
        return next(k for k in self.keys if k.name == name)

    def __call__(self, value: object, at: At) -> Any:
        if not isinstance(value, Mapping):
            raise at.expected(self.describe(), value)
        kind = self._read(self.key(self.kind_key), value, at) if self.kind_key else None
        allowed = [k for k in self.keys if not k.kinds or kind in k.kinds]
        allowed_names = [k.name for k in allowed]
        all_names = [k.name for k in self.keys]
        for raw in value:
            if isinstance(raw, str) and raw in allowed_names:
                continue
            if isinstance(raw, str) and raw in all_names:
                kinds = " or ".join(map(repr, self.key(raw).kinds))
                raise at.dot(raw).error(f"only allowed when {self.kind_key} is {kinds}")
            raise at.dot(raw).error(_unknown_key(str(raw), allowed_names))
        values: dict[str, Any] = {}
        for k in self.keys:
            if k.name not in allowed_names:
                values[k.name] = None
            elif k.name == self.kind_key:
                values[k.name] = kind
            elif k.name in value or k.default is not OMIT:
                values[k.name] = self._read(k, value, at)
        obj = self.build(**values)
        if self.validate is not None:
            self.validate(obj, at)
        return obj

    @staticmethod
    def _read(k: Key, value: Mapping[Any, Any], at: At) -> Any:
        if k.name in value:
            raw = value[k.name]
        elif k.default is REQUIRED:
            raise at.dot(k.name).error(f"required key is missing; must be {k.check.describe()}")
        else:
            raw = k.default
        return k.check(raw, at.dot(k.name))


def _read_only_mapping(**values: Any) -> Mapping[str, Any]:
    return MappingProxyType(values)


# ----------------------------------------------------------------------------------------------------------
# The dataclasses (one per table; fields in table order)
# ----------------------------------------------------------------------------------------------------------


class _Config:
    """``to_dict`` for the config dataclasses: the resolved values as plain dicts, lists and scalars."""

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            if f.metadata.get("config_key", True):
                out[f.name] = _plain(getattr(self, f.name))
        return out


def _plain(value: Any) -> Any:
    if isinstance(value, _Config):
        return value.to_dict()
    if isinstance(value, tuple) and any(isinstance(v, _Config) for v in value):
        return [_plain(v) for v in value]
    return thaw(value)


@dataclass(frozen=True)
class PlantConfig(_Config):
    """The true plant: parameter overrides, mismatch to the design model, integration, nonlinearities."""

    parameters: Mapping[str, float]  # overrides of the nominal (Table 2) values, SI units
    mismatch: Mapping[str, float]  # relative errors: true = design * (1 + error)
    substeps: int
    initial_state: str  # "rest" | "steady"
    coulomb_friction: float  # N m
    coulomb_smoothing: float  # rad/s; 0 = sign function
    backlash: float  # rad
    motor_inertia_fraction: float  # J_m / J_e of the backlash model's motor side


@dataclass(frozen=True)
class Transition(_Config):
    """One smooth reference transition (76)-(77) from the current value to ``to`` over [start, end]."""

    start: float  # s
    end: float  # s
    to: float  # rad/s


@dataclass(frozen=True)
class ReferenceConfig(_Config):
    """The speed reference y*: ``initial`` then the transitions in order."""

    initial: float  # rad/s
    transitions: tuple[Transition, ...]

    @property
    def final(self) -> float:
        """The value after the last transition [rad/s]."""
        return self.transitions[-1].to if self.transitions else self.initial


@dataclass(frozen=True)
class AR1Config(_Config):
    """The AR(1) torque noise (87): tau_n(k) = alpha tau_n(k-1) + sigma sqrt(1 - alpha^2) w(k)."""

    alpha: float
    sigma: float  # N m, stationary standard deviation

    @property
    def beta(self) -> float:
        """beta_tau = sigma sqrt(1 - alpha^2) [N m]."""
        return self.sigma * math.sqrt(1.0 - self.alpha**2)


@dataclass(frozen=True)
class LoadTorqueConfig(_Config):
    """The applied load torque tau_L (88) = scale * (profile + AR(1) noise); other kinds' keys: ``None``."""

    kind: str  # "none" | "step" | "composite"
    time: float | None  # step: s
    magnitude: float | None  # step: N m
    initial: float | None  # step: N m (before ``time``)
    tau0: float | None  # composite (85): N m
    alpha1: float | None  # N m/s
    alpha2: float | None  # N m/s^2
    amplitude: float | None  # N m
    omega: float | None  # rad/s
    t_switch: float | None  # s (86)
    tau_c: float | None  # N m (86)
    c_tau: float | str | None  # N m or "auto"
    ar1: AR1Config | None
    scale: float

    def resolved_c_tau(self) -> float | None:
        """c_tau of (85) as a number (``'auto'``: tau_b(t_switch) = tau_c); ``None`` unless composite."""
        if self.kind != "composite":
            return None
        if self.c_tau != "auto":
            return float(self.c_tau)  # type: ignore[arg-type]
        t = self.t_switch
        assert t is not None and self.tau_c is not None and self.omega is not None
        drift = self.tau0 + self.alpha1 * t + self.alpha2 * t * t  # type: ignore[operator]
        return self.tau_c - drift - self.amplitude * math.sin(self.omega * t)  # type: ignore[operator]

    def to_dict(self) -> dict[str, Any]:
        out = super().to_dict()
        for k in _LOAD_TORQUE.keys:
            if k.kinds and self.kind not in k.kinds:
                del out[k.name]
        return out


@dataclass(frozen=True)
class NoiseConfig(_Config):
    """Zero-mean Gaussian measurement noise (89)."""

    speed_std: float  # rad/s
    current_std: float  # A


@dataclass(frozen=True)
class InputLimits(_Config):
    """The actuator saturation [V]."""

    min: float
    max: float


@dataclass(frozen=True)
class MetricsConfig(_Config):
    """How the metrics are computed."""

    output: str  # "true" | "measured"
    tau_hat: str  # "first_order" | "static"


@dataclass(frozen=True)
class ControllerSpec(_Config):
    """One controller to run: a unique label, a type, and its params (validated by the controller class)."""

    label: str
    type: str
    params: Mapping[str, Any]  # read-only; lists inside are tuples

    def params_dict(self) -> dict[str, Any]:
        """A mutable deep copy of ``params`` with plain dicts and lists."""
        return thaw(self.params)


@dataclass(frozen=True)
class OrderSweepConfig(_Config):
    """Settings of ``motorbench sweep-order``."""

    orders: tuple[int, ...]
    controller: str | None  # label; None = the first controller of type flat_mpc
    signals: str  # "open_loop" | "closed_loop"
    closed_loop: bool  # also run the controller in closed loop for every order (order_sweep_closed_loop.csv)


@dataclass(frozen=True)
class Scenario(_Config):
    """One validated scenario file. Build it with ``load_scenario`` or ``parse_scenario``."""

    name: str
    description: str
    paper_table: str | None  # the published table this scenario reproduces (report.py places it beside)
    variant: str | None  # a reproduction variant's name (report.py judges the paper's claims per variant)
    seed: int
    sampling_time: float  # s
    duration: float  # s
    plant: PlantConfig
    reference: ReferenceConfig
    load_torque: LoadTorqueConfig
    measurement_noise: NoiseConfig
    input_limits: InputLimits
    metrics: MetricsConfig
    controllers: tuple[ControllerSpec, ...]
    order_sweep: OrderSweepConfig
    seeds: tuple[int, ...] | None
    source: str = field(default="<config>", compare=False, metadata={"config_key": False})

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
        and ``reference.transitions[1].to`` (list items by index). Values are used as given (a CLI should
        parse them as YAML first). Setting ``load_torque.kind`` drops the old kind's keys that are not
        overridden. Errors name ``<source> (with overrides)`` and the key.
        """
        at = At(f"{self.source} (with overrides)")
        data = self.to_dict()
        for dotted, value in overrides.items():
            _set_dotted(data, dotted, value, at)
        load = data.get("load_torque")
        if "load_torque.kind" in overrides and isinstance(load, dict):
            given = {k.split(".", 1)[1].split(".")[0] for k in overrides if k.startswith("load_torque.")}
            for k in _LOAD_TORQUE.keys:
                if k.kinds and load.get("kind") not in k.kinds and k.name not in given:
                    load.pop(k.name, None)
        return dataclasses.replace(parse_scenario(data, source=at.source), source=self.source)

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
        return dataclasses.replace(self, controllers=tuple(c for c in self.controllers if c.label in wanted))


# ----------------------------------------------------------------------------------------------------------
# Cross-key rules
# ----------------------------------------------------------------------------------------------------------


def _check_transition(tr: Transition, at: At) -> None:
    if not tr.end > tr.start:
        raise at.dot("end").error(f"must be > start ({tr.start!r} seconds), got {tr.end!r}")


def _check_reference(ref: ReferenceConfig, at: At) -> None:
    for i in range(1, len(ref.transitions)):
        prev, tr = ref.transitions[i - 1], ref.transitions[i]
        if tr.start < prev.end:
            raise (
                at.dot("transitions")
                .item(i)
                .dot("start")
                .error(f"must be >= the previous transition's end ({prev.end!r} seconds), got {tr.start!r}")
            )


def _check_input_limits(lim: InputLimits, at: At) -> None:
    if not lim.min < lim.max:
        raise at.dot("max").error(f"must be > min ({lim.min!r} V), got {lim.max!r}")


def _check_scenario(s: Scenario, at: At) -> None:
    ratio = s.duration / s.sampling_time
    n = round(ratio)
    if n < 1 or abs(ratio - n) > 1e-9 * n:
        raise at.dot("duration").error(
            f"must be an integer multiple of sampling_time ({s.sampling_time!r} seconds), got {s.duration!r} "
            f"(duration / sampling_time = {ratio:.12g})"
        )
    for i, tr in enumerate(s.reference.transitions):
        if tr.end > s.duration:
            raise (
                at.dot("reference")
                .dot("transitions")
                .item(i)
                .dot("end")
                .error(f"must be <= duration ({s.duration!r} seconds), got {tr.end!r}")
            )
    labels = [c.label for c in s.controllers]
    for j, label in enumerate(labels):
        if label in labels[:j]:
            first = f"controllers[{labels.index(label)}].label"
            raise (
                at.dot("controllers")
                .item(j)
                .dot("label")
                .error(f"duplicate label {label!r} (also {first}); labels must be unique")
            )


# ----------------------------------------------------------------------------------------------------------
# The schema tables
# ----------------------------------------------------------------------------------------------------------

_S = "seconds"
_COMPOSITE = ("composite",)
_STEP = ("step",)

_PLANT_UNITS = {"k_e": "V s/rad", "k_m": "N m/A", "R": "ohm", "L": "H", "J_e": "kg m^2", "b_e": "N m s/rad"}

_PLANT_PARAMETERS = Table(
    tuple(Key(n, Number(gt=0, unit=_PLANT_UNITS.get(n, "")), OMIT) for n in PLANT_PARAMETER_NAMES),
    _read_only_mapping,
    what="a mapping of parameter overrides",
)
_PLANT_MISMATCH = Table(
    tuple(Key(n, Number(gt=-1, unit="relative error"), OMIT) for n in PLANT_PARAMETER_NAMES),
    _read_only_mapping,
    what="a mapping of relative parameter errors",
)

_PLANT = Table(
    (
        Key("parameters", _PLANT_PARAMETERS, {}),
        Key("mismatch", _PLANT_MISMATCH, {}),
        Key("substeps", Integer(ge=1), 1),
        Key("initial_state", Choice(("rest", "steady")), "steady"),
        Key("coulomb_friction", Number(ge=0, unit="N m"), 0.0),
        Key("coulomb_smoothing", Number(ge=0, unit="rad/s"), 0.0),
        Key("backlash", Number(ge=0, unit="rad"), 0.0),
        Key("motor_inertia_fraction", Number(gt=0, lt=1), MOTOR_INERTIA_FRACTION),
    ),
    PlantConfig,
)

_TRANSITION = Table(
    (
        Key("start", Number(ge=0, unit=_S)),
        Key("end", Number(unit=_S)),
        Key("to", Number(unit="rad/s")),
    ),
    Transition,
    validate=_check_transition,
    what="a mapping {start, end, to}",
)

_REFERENCE = Table(
    (
        Key("initial", Number(unit="rad/s"), 0.0),
        Key("transitions", ListOf(_TRANSITION), []),
    ),
    ReferenceConfig,
    validate=_check_reference,
)

_AR1 = Table(
    (
        Key("alpha", Number(ge=0, lt=1), 0.94),
        Key("sigma", Number(ge=0, unit="N m"), 0.25),
    ),
    AR1Config,
    what="a mapping {alpha, sigma}",
)

_LOAD_TORQUE = Table(
    (
        Key("kind", Choice(("none", "step", "composite")), "none"),
        Key("time", Number(ge=0, unit=_S), REQUIRED, _STEP),
        Key("magnitude", Number(unit="N m"), REQUIRED, _STEP),
        Key("initial", Number(unit="N m"), 0.0, _STEP),
        Key("tau0", Number(unit="N m"), 2.0, _COMPOSITE),
        Key("alpha1", Number(unit="N m/s"), 0.05, _COMPOSITE),
        Key("alpha2", Number(unit="N m/s^2"), 0.001, _COMPOSITE),
        Key("amplitude", Number(unit="N m"), 2.0, _COMPOSITE),
        Key("omega", Number(gt=0, unit="rad/s"), 0.85, _COMPOSITE),
        Key("t_switch", Number(ge=0, unit=_S), 25.75, _COMPOSITE),
        Key("tau_c", Number(unit="N m"), 5.0, _COMPOSITE),
        Key("c_tau", OneOf((Choice(("auto",)), Number(unit="N m"))), "auto", _COMPOSITE),
        Key("ar1", Nullable(_AR1), None),
        Key("scale", Number(gt=0), 1.0),
    ),
    LoadTorqueConfig,
    kind_key="kind",
)

_NOISE = Table(
    (
        Key("speed_std", Number(ge=0, unit="rad/s"), 0.0),
        Key("current_std", Number(ge=0, unit="A"), 0.0),
    ),
    NoiseConfig,
)

_INPUT_LIMITS = Table(
    (
        Key("min", Number(unit="V"), -48.0),
        Key("max", Number(unit="V"), 48.0),
    ),
    InputLimits,
    validate=_check_input_limits,
)

_METRICS = Table(
    (
        Key("output", Choice(("true", "measured")), "true"),
        Key("tau_hat", Choice(("first_order", "static")), "first_order"),
    ),
    MetricsConfig,
)

_CONTROLLER = Table(
    (
        Key("label", Name()),
        Key("type", ControllerType()),
        Key("params", FreeMapping("a mapping of controller parameters"), {}),
    ),
    ControllerSpec,
    what="a mapping {label, type, params}",
)

_ORDER_SWEEP = Table(
    (
        Key("orders", ListOf(Integer(ge=0), nonempty=True, unique=True), [0, 1, 2, 3, 4, 5]),
        Key("controller", Nullable(Name()), None),
        Key("signals", Choice(("open_loop", "closed_loop")), "open_loop"),
        Key("closed_loop", Boolean(), True),
    ),
    OrderSweepConfig,
)

PAPER_TABLES = ("Table 1", "Table 3", "Table 4", "Table 5")

SCHEMA = Table(
    (
        Key("name", Name()),
        Key("description", Text(), ""),
        Key("paper_table", Nullable(Choice(PAPER_TABLES)), None),
        Key("variant", Nullable(Name()), None),
        Key("seed", Integer(ge=0), 0),
        Key("sampling_time", Number(gt=0, unit=_S)),
        Key("duration", Number(gt=0, unit=_S)),
        Key("plant", _PLANT, {}),
        Key("reference", _REFERENCE, {}),
        Key("load_torque", _LOAD_TORQUE, {}),
        Key("measurement_noise", _NOISE, {}),
        Key("input_limits", _INPUT_LIMITS, {}),
        Key("metrics", _METRICS, {}),
        Key("controllers", ListOf(_CONTROLLER, nonempty=True)),
        Key("order_sweep", _ORDER_SWEEP, {}),
        Key("seeds", Nullable(ListOf(Integer(ge=0), nonempty=True, unique=True)), None),
    ),
    Scenario,
    validate=_check_scenario,
    what="a mapping of keys such as name, sampling_time, duration, controllers",
)


def schema_keys() -> list[str]:
    """Every key of the schema as a dotted path; list items are written ``controllers[].label``."""
    out: list[str] = []

    def walk(table: Table, prefix: str) -> None:
        for k in table.keys:
            name = prefix + k.name
            out.append(name)
            check = k.check
            while isinstance(check, (Nullable, ListOf)):
                if isinstance(check, ListOf):
                    name += "[]"
                check = check.inner
            if isinstance(check, Table):
                walk(check, name + ".")

    walk(SCHEMA, "")
    return out


# ----------------------------------------------------------------------------------------------------------
# Loading, parsing, dumping
# ----------------------------------------------------------------------------------------------------------


def parse_scenario(data: Mapping[str, Any], *, source: str = "<config>") -> Scenario:
    """Validate a mapping (e.g. parsed YAML) into a Scenario; errors name ``source`` and the dotted key."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"the top level must be a mapping of keys, got {show(data)}", file=source)
    scenario = SCHEMA(data, At(source))
    return dataclasses.replace(scenario, source=source)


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
    if isinstance(data, dict) and "extends" in data:
        return _load_variant(Path(path), data, _chain=_chain)
    return parse_scenario(data, source=source)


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


def _path_tokens(text: str, dotted: str, at: At) -> list[str | int]:
    tokens: list[str | int] = []
    for part in text.split("."):
        m = _PART_RE.fullmatch(part)
        if m is None:
            raise at.dot(dotted).error("malformed override key; use dotted names and [index] for list items")
        tokens.append(m.group(1))
        tokens.extend(int(i) for i in re.findall(r"\[(\d+)\]", m.group(2)))
    return tokens


def _set_dotted(data: dict[str, Any], dotted: object, value: object, at: At) -> None:
    """Set ``data[dotted path] = value`` (see ``Scenario.with_overrides``)."""
    if not isinstance(dotted, str) or not dotted:
        raise at.error(f"override keys must be non-empty dotted strings, got {show(dotted)}")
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
            raise at.dot(dotted).error(f"no controller with that label; labels: {known}")
        length, index = max(matches)
        tail = rest[length + 1 :]
        tokens: list[str | int] = ["controllers", index]
        tokens += _path_tokens(tail, dotted, at) if tail else []
    else:
        tokens = _path_tokens(dotted, dotted, at)

    node: Any = data
    for depth, token in enumerate(tokens):
        last = depth == len(tokens) - 1
        prefix = dotted if last else _render(tokens[: depth + 1])
        if isinstance(token, int):
            if not isinstance(node, list) or not 0 <= token < len(node):
                what = f"a list of length {len(node)}" if isinstance(node, list) else "not a list"
                raise at.dot(dotted).error(f"cannot set: {_render(tokens[:depth])} is {what}")
        elif not isinstance(node, dict):
            parent = _render(tokens[:depth])
            raise at.dot(dotted).error(f"cannot set: {parent} is {show(node)}, not a mapping")
        if last:
            node[token] = copy.deepcopy(value)
        else:
            child = node[token] if isinstance(token, int) else node.get(token)
            if child is None:  # a null section (e.g. load_torque.ar1) or a new key: create it
                child = node[token] = {}
            if not isinstance(child, (dict, list)):
                raise at.dot(dotted).error(f"cannot set: {prefix} is {show(child)}, not a mapping")
            node = child


def _render(tokens: Sequence[str | int]) -> str:
    out = ""
    for t in tokens:
        out += f"[{t}]" if isinstance(t, int) else (f".{t}" if out else t)
    return out
