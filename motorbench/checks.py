"""Value checks with one-line messages, used as pydantic field metadata by the config schema and the controllers'
``Params``.

A check is placed in ``Annotated``: ``sampling_time: Annotated[float, Number(gt=0, unit="seconds")]``. It
validates and converts the raw value before pydantic's own type validation (which then always passes) and adds
its constraints and its ``describe()`` text to the JSON Schema. A failing check raises ``Reject(detail, key)``;
pydantic reports it as a ``PydanticCustomError`` of type ``CHECK_ERROR`` with ``ctx = {"detail": ..., "key": ...}``
(``key``: a relative dotted tail such as ``"[2]"`` or ``"kind"``, or None), which ``format_error`` (in scenario.py
and controllers/base.py) turns into ``FILE: DOTTED.KEY: detail``. ``{here}`` in a detail stands for the dotted key
of the value itself (e.g. "also at {here}[0]").
"""

from __future__ import annotations

import copy
import difflib
import math
import numbers
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from pydantic import BaseModel, GetCoreSchemaHandler, GetJsonSchemaHandler, ValidationError
from pydantic_core import PydanticCustomError, core_schema

CHECK_ERROR = "motorbench_check"


class Reject(Exception):  # noqa: N818 - a control-flow signal, turned into a PydanticCustomError
    """A value failed a check: ``detail`` says what is allowed and what was given; ``key`` is a relative tail."""

    def __init__(self, detail: str, key: str | None = None) -> None:
        super().__init__(detail)
        self.detail = detail
        self.key = key


def custom_error(detail: str, key: str | None = None) -> PydanticCustomError:
    """The pydantic error that carries a check's message (also raised by model validators)."""
    return PydanticCustomError(CHECK_ERROR, "{detail}", {"detail": detail, "key": key})


def join_key(base: str, tail: str | None) -> str:
    """``base`` + a relative tail: ``("a", "b") -> "a.b"``, ``("a", "[1]") -> "a[1]"``."""
    if not tail:
        return base
    if not base:
        return tail
    return base + tail if tail.startswith("[") else f"{base}.{tail}"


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


def unknown_key(name: str, allowed: Sequence[str]) -> str:
    """``unknown key; did you mean 'x'? allowed: a, b`` (the suggestion only for a close match)."""
    close = difflib.get_close_matches(name, allowed, n=1, cutoff=0.6)
    hint = f"did you mean '{close[0]}'? " if close else ""
    return f"unknown key; {hint}allowed: {', '.join(allowed)}"


def freeze(value: Any) -> Any:
    """A read-only deep copy: mappings -> MappingProxyType, lists/tuples -> tuples."""
    if isinstance(value, Mapping):
        return MappingProxyType({k: freeze(v) for k, v in value.items()})
    if isinstance(value, (list, tuple)):
        return tuple(freeze(v) for v in value)
    return copy.deepcopy(value)


def thaw(value: Any) -> Any:
    """A plain, mutable deep copy (dicts and lists) of a frozen value; what YAML and JSON need."""
    if isinstance(value, Mapping):
        return {k: thaw(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [thaw(v) for v in value]
    return copy.deepcopy(value)


class _Missing:
    def __repr__(self) -> str:
        return "MISSING"


#: Put in place of a required key that is absent, so that its check reports it in field order.
MISSING: Any = _Missing()


class Check:
    """Base of the checks: ``__call__(value)`` validates and converts or raises ``Reject``; ``describe()`` says
    what is allowed; ``json(schema)`` adds the constraints to a JSON Schema node. As ``Annotated`` metadata it
    runs before pydantic's validation of the annotated type (``after`` runs after it, e.g. to freeze mappings)."""

    def describe(self) -> str:
        raise NotImplementedError

    def __call__(self, value: Any) -> Any:
        raise NotImplementedError

    def json(self, schema: dict[str, Any]) -> None:
        """Add this check's constraints to ``schema`` (the node pydantic generated for the annotated type)."""

    def after(self, value: Any) -> Any:
        return value

    def expected(self, value: object) -> Reject:
        return Reject(f"must be {self.describe()}, got {show(value)}")

    def _validate(self, value: Any) -> Any:
        if value is MISSING:
            raise custom_error(f"required key is missing; must be {self.describe()}")
        try:
            return self(value)
        except Reject as exc:
            raise custom_error(exc.detail, exc.key) from None

    def __get_pydantic_core_schema__(self, source: Any, handler: GetCoreSchemaHandler) -> core_schema.CoreSchema:
        inner = handler(source)
        if type(self).after is not Check.after:
            inner = core_schema.no_info_after_validator_function(self.after, inner)
        return core_schema.no_info_before_validator_function(self._validate, inner)

    def __get_pydantic_json_schema__(self, schema: core_schema.CoreSchema,
                                     handler: GetJsonSchemaHandler) -> dict[str, Any]:
        node = handler(schema)
        node.setdefault("description", self.describe())
        self.json(node)
        return node


def _bound(x: float) -> str:
    return f"{x:g}"


@dataclass(frozen=True)
class Number(Check):
    """A finite real number (ints accepted, booleans not), optionally bounded; returns a float.

    ``finite_word``: always say "a finite number" (the controllers' messages)."""

    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None
    unit: str = ""
    finite_word: bool = False

    def describe(self, *, finite: bool = False) -> str:
        bounds = [
            f"{op} {_bound(b)}"
            for op, b in ((">", self.gt), (">=", self.ge), ("<", self.lt), ("<=", self.le))
            if b is not None
        ]
        text = ("a finite number" if finite or self.finite_word else "a number") + "".join(
            (" " if i == 0 else " and ") + b for i, b in enumerate(bounds)
        )
        return text + (f" ({self.unit})" if self.unit else "")

    def __call__(self, value: Any) -> float:
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise self.expected(value)
        x = float(value)
        if not math.isfinite(x):
            raise Reject(f"must be {self.describe(finite=True)}, got {show(value)}")
        if (
            (self.gt is not None and not x > self.gt)
            or (self.ge is not None and not x >= self.ge)
            or (self.lt is not None and not x < self.lt)
            or (self.le is not None and not x <= self.le)
        ):
            raise self.expected(value)
        return x

    def json(self, schema: dict[str, Any]) -> None:
        for key, bound in (("exclusiveMinimum", self.gt), ("minimum", self.ge), ("exclusiveMaximum", self.lt),
                           ("maximum", self.le)):
            if bound is not None:
                schema[key] = bound


@dataclass(frozen=True)
class Integer(Check):
    """An integer (not a float such as 3.0, not a boolean), optionally with a lower bound."""

    ge: int | None = None
    unit: str = ""

    def describe(self) -> str:
        text = "an integer" + (f" >= {self.ge}" if self.ge is not None else "")
        return text + (f" ({self.unit})" if self.unit else "")

    def __call__(self, value: Any) -> int:
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise self.expected(value)
        n = int(value)
        if self.ge is not None and n < self.ge:
            raise self.expected(value)
        return n

    def json(self, schema: dict[str, Any]) -> None:
        if self.ge is not None:
            schema["minimum"] = self.ge


@dataclass(frozen=True)
class Boolean(Check):
    """A YAML boolean (true/false; not 0/1, not a string)."""

    def describe(self) -> str:
        return "true or false"

    def __call__(self, value: Any) -> bool:
        if not isinstance(value, bool):
            raise self.expected(value)
        return value


@dataclass(frozen=True)
class Text(Check):
    """A string; optionally non-empty."""

    nonempty: bool = False

    def describe(self) -> str:
        return "a non-empty string" if self.nonempty else "a string"

    def __call__(self, value: Any) -> str:
        if not isinstance(value, str) or (self.nonempty and not value.strip()):
            raise self.expected(value)
        return value

    def json(self, schema: dict[str, Any]) -> None:
        if self.nonempty:
            schema["pattern"] = r"\S"


_NAME_RE = re.compile(r"[A-Za-z0-9_.-]+")


@dataclass(frozen=True)
class Name(Check):
    """A string usable as a folder or file name: letters, digits, '_', '.', '-' (and not only dots)."""

    def describe(self) -> str:
        return "a name made of letters, digits, '_', '.' and '-'"

    def __call__(self, value: Any) -> str:
        if not isinstance(value, str) or not _NAME_RE.fullmatch(value):
            raise self.expected(value)
        if set(value) == {"."}:
            raise Reject(f"must not consist only of dots (it becomes a file or folder name), got {value!r}")
        return value

    def json(self, schema: dict[str, Any]) -> None:
        schema["pattern"] = r"^(?!\.+$)[A-Za-z0-9_.-]+$"


@dataclass(frozen=True)
class Pattern(Check):
    """A string matching ``regex`` (whole string), described as ``what``."""

    regex: str
    what: str

    def describe(self) -> str:
        return self.what

    def __call__(self, value: Any) -> str:
        if not isinstance(value, str) or not re.fullmatch(self.regex, value):
            raise self.expected(value)
        return value

    def json(self, schema: dict[str, Any]) -> None:
        schema["pattern"] = f"^(?:{self.regex})$"


@dataclass(frozen=True)
class Choice(Check):
    """One of a fixed set of strings (``quote``: options in quotes, the config files' style)."""

    options: tuple[str, ...]
    quote: bool = True

    def describe(self) -> str:
        shown = [f"'{o}'" if self.quote else o for o in self.options]
        return shown[0] if len(shown) == 1 else f"one of {', '.join(shown)}"

    def __call__(self, value: Any) -> str:
        if isinstance(value, str) and value in self.options:
            return value
        if isinstance(value, bool) and str(value).lower() in self.options:
            raise Reject(
                f"must be {self.describe()}, got the YAML boolean {value}; write the word in quotes: "
                f"'{str(value).lower()}'"
            )
        if not self.quote:
            raise Reject(f"must be {self.describe()}, got {value!r}")
        raise self.expected(value)

    def json(self, schema: dict[str, Any]) -> None:
        schema.pop("type", None)
        schema["enum"] = list(self.options)


def _non_null(schema: dict[str, Any]) -> dict[str, Any]:
    """The non-null branch of a nullable JSON Schema node (the node itself if it is not nullable)."""
    for branch in schema.get("anyOf", ()):
        if branch.get("type") != "null":
            return branch
    return schema


@dataclass(frozen=True)
class Nullable(Check):
    """``null`` or whatever ``inner`` allows."""

    inner: Check

    def describe(self) -> str:
        return f"null or {self.inner.describe()}"

    def __call__(self, value: Any) -> Any:
        if value is None:
            return None
        try:
            return self.inner(value)
        except Reject as exc:  # the value itself is wrong (not a key inside it): say null is allowed too
            if exc.key is None and exc.detail.startswith("must be "):
                raise Reject("must be null or " + exc.detail[len("must be "):]) from None
            raise

    def json(self, schema: dict[str, Any]) -> None:
        self.inner.json(_non_null(schema))


@dataclass(frozen=True)
class OneOf(Check):
    """The first of ``options`` that accepts the value (e.g. ``'auto'`` or a number)."""

    options: tuple[Check, ...]

    def describe(self) -> str:
        return " or ".join(o.describe() for o in self.options)

    def __call__(self, value: Any) -> Any:
        for option in self.options:
            try:
                return option(value)
            except Reject:
                pass
        raise self.expected(value)

    def json(self, schema: dict[str, Any]) -> None:
        branches = schema.get("anyOf", [])
        for option, branch in zip(self.options, branches, strict=False):
            option.json(branch)


@dataclass(frozen=True)
class Section(Check):
    """A mapping validated further by pydantic (a model); ``what`` describes it (``Model.what``)."""

    what: str

    def describe(self) -> str:
        return self.what

    def __call__(self, value: Any) -> Any:
        if not isinstance(value, (Mapping, BaseModel)):
            raise self.expected(value)
        return value


@dataclass(frozen=True)
class ListOf(Check):
    """A list whose items ``inner`` allows (a ``Section`` leaves the items to pydantic); returns a tuple.
    Errors name the item: ``key[2]``."""

    inner: Check
    nonempty: bool = False
    unique: bool = False

    def describe(self) -> str:
        return ("a non-empty list" if self.nonempty else "a list") + f", each item {self.inner.describe()}"

    def __call__(self, value: Any) -> tuple[Any, ...]:
        if not isinstance(value, (list, tuple)):
            raise self.expected(value)
        if self.nonempty and not value:
            raise Reject(f"must be {self.describe()}, got an empty list")
        if isinstance(self.inner, Section):
            return tuple(value)
        items = []
        for i, v in enumerate(value):
            try:
                items.append(self.inner(v))
            except Reject as exc:
                raise Reject(exc.detail, join_key(f"[{i}]", exc.key)) from None
        if self.unique:
            for j, v in enumerate(items):
                if v in items[:j]:
                    raise Reject(f"duplicate value {show(v)} (also at {{here}}[{items.index(v)}]); must be unique",
                                 f"[{j}]")
        return tuple(items)

    def json(self, schema: dict[str, Any]) -> None:
        if self.nonempty:
            schema["minItems"] = 1
        if self.unique:
            schema["uniqueItems"] = True
        items = schema.get("items")
        if isinstance(items, dict) and not isinstance(self.inner, Section):
            items.setdefault("description", self.inner.describe())
            self.inner.json(items)


@dataclass(frozen=True)
class FreeMapping(Check):
    """Any mapping with string keys, kept as given (read-only deep copy); validated elsewhere."""

    what: str = "a mapping"

    def describe(self) -> str:
        return self.what

    def __call__(self, value: Any) -> Mapping[str, Any]:
        if not isinstance(value, Mapping):
            raise self.expected(value)
        for k in value:
            if not isinstance(k, str):
                raise Reject(f"keys must be strings, got {show(k)}", str(k))
        return value

    def after(self, value: Any) -> Any:
        return freeze(value)


@dataclass(frozen=True)
class NumberTable(Check):
    """A mapping of some of ``names`` to numbers (each key its own ``Number`` check); read-only, only the given
    keys. Unknown keys are rejected with a close-match suggestion."""

    checks: tuple[tuple[str, Number], ...]
    what: str

    def describe(self) -> str:
        return self.what

    def __call__(self, value: Any) -> Mapping[str, float]:
        if not isinstance(value, Mapping):
            raise self.expected(value)
        names = [n for n, _ in self.checks]
        by_name = dict(self.checks)
        out: dict[str, float] = {}
        for k in value:
            if k not in by_name:
                raise Reject(unknown_key(str(k), names), str(k))
        for name in names:  # in the table's order, as the messages and the dumped YAML show them
            if name in value:
                try:
                    out[name] = by_name[name](value[name])
                except Reject as exc:
                    raise Reject(exc.detail, name) from None
        return out

    def after(self, value: Any) -> Any:
        return MappingProxyType(dict(value))

    def json(self, schema: dict[str, Any]) -> None:
        schema.clear()
        schema.update(type="object", description=self.what, additionalProperties=False, properties={})
        for name, check in self.checks:
            node: dict[str, Any] = {"type": "number", "description": check.describe()}
            check.json(node)
            schema["properties"][name] = node


def checks_of(metadata: Sequence[Any]) -> Check | None:
    """The ``Check`` among a pydantic field's metadata, if any."""
    return next((m for m in metadata if isinstance(m, Check)), None)


def first_error(exc: ValidationError) -> tuple[str, str]:
    """(dotted key, detail) of a ValidationError's first error; union tags (``<...>``) are left out of the key."""
    error = exc.errors(include_url=False)[0]
    key = ""
    for part in error["loc"]:
        if isinstance(part, int):
            key += f"[{part}]"
        elif not str(part).startswith("<"):
            key = join_key(key, str(part))
    ctx = error.get("ctx") or {}
    if error["type"] == CHECK_ERROR:
        detail = str(ctx["detail"]).replace("{here}", key)
        return join_key(key, ctx.get("key")), detail
    # pydantic's own message (a type without a check, e.g. a plugin's params): lower-cased, with the value
    message = error["msg"]
    return key, f"{message[:1].lower()}{message[1:]}, got {show(error.get('input'))}"
