"""The values of the options every command that writes results shares: ``--seeds``, integer lists
(``--orders``), ``--set``.

Seeds (``--seeds``, :func:`parse_seeds`): ``N`` (one integer) means N seeds counted from the scenario's
``seed``: seed, seed+1, ..., seed+N-1; ``A-B`` means A..B inclusive; ``1,2,3`` (or ``0-3,8``) lists seeds.
To run the single seed 5, write ``5-5``. Without ``--seeds`` a scenario runs its ``seed_list`` (``seeds`` of
the config, else ``seed``).

Figure formats (``--format``, :func:`parse_formats`): ``png``, ``pdf``, ``svg`` or several, comma-separated
(``png,pdf``) or repeated (``--format png --format svg``); every figure is written once per format. Default:
PNG alone.

``--set KEY=VALUE`` (``run``, ``validate``, ``sweep-order``: :func:`parse_overrides`) sets one dotted config
key; ``--set KEY=V1,V2,...`` (``sweep``: :func:`parse_grid`) gives the values of a grid. Values are read as
YAML, as in a config file (``1e4``, ``[1, 2]``, ``{a: 1}``, ``true``).
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import yaml

from .errors import ConfigError, ParameterError
from .figure_files import DEFAULT_FORMATS, FIGURE_FORMATS
from .scenario import Scenario
from .scenario import parse_value as scenario_value

__all__ = [
    "SeedSpec", "apply_overrides", "check_formats", "parse_formats", "parse_grid",
    "parse_int_list", "parse_overrides", "parse_seeds", "parse_value",
    "seed_spec",
]

_ITEM_RE = re.compile(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?")


def parse_int_list(text: str, *, option: str, what: str = "integers") -> list[int]:
    """``"0-5"`` (inclusive), ``"1,3,4"``, ``"0-2,7"`` or ``"3"`` -> unique non-negative ints, as given."""
    allowed = f"{what} >= 0 as A-B (A <= B), a comma-separated list such as 1,2,3, or both (0-3,8)"
    if not isinstance(text, str) or not text.strip():
        raise ParameterError(f"{option}: must be {allowed}, got {text!r}")
    values: list[int] = []
    for part in text.split(","):
        m = _ITEM_RE.fullmatch(part)
        if m is None:
            raise ParameterError(f"{option}: must be {allowed}, got {text!r}")
        low = int(m.group(1))
        high = int(m.group(2)) if m.group(2) is not None else low
        if high < low:
            raise ParameterError(
                f"{option}: range {part.strip()!r} is empty (A-B needs A <= B); must be {allowed}"
            )
        for v in range(low, high + 1):
            if v in values:
                raise ParameterError(f"{option}: {v} is given twice in {text!r}; values must be unique")
            values.append(v)
    return values


@dataclass(frozen=True)
class SeedSpec:
    """A parsed ``--seeds``: explicit ``values``, or ``count`` seeds from each scenario's ``seed``."""

    values: tuple[int, ...] | None = None
    count: int | None = None

    def resolve(self, scenario: Scenario) -> tuple[int, ...]:
        if self.values is not None:
            return self.values
        if self.count is not None:
            return tuple(range(scenario.seed, scenario.seed + self.count))
        return tuple(scenario.seed_list)

    def apply(self, scenario: Scenario) -> Scenario:
        """``scenario`` with these seeds written into its ``seeds`` (unchanged if they are its own)."""
        chosen = self.resolve(scenario)
        if chosen != tuple(scenario.seed_list) or scenario.seeds is not None:
            return scenario.with_overrides({"seeds": list(chosen)})
        return scenario


def parse_seeds(text: str) -> SeedSpec:
    """``"16"`` -> 16 seeds from the scenario's seed; ``"0-15"``, ``"1,2,3"``, ``"0-3,8"`` -> these seeds."""
    allowed = (
        "a count N >= 1 (seeds seed..seed+N-1 of each scenario), a range A-B, or a list such as 1,2,3 "
        "(single seed S: S-S)"
    )
    stripped = text.strip() if isinstance(text, str) else ""
    if stripped.isdigit():
        count = int(stripped)
        if count < 1:
            raise ParameterError(f"--seeds: must be {allowed}, got {text!r}")
        return SeedSpec(count=count)
    try:
        return SeedSpec(values=tuple(parse_int_list(text, option="--seeds", what="seeds")))
    except ParameterError as exc:
        if "twice" in str(exc) or "empty" in str(exc):
            raise
        raise ParameterError(f"--seeds: must be {allowed}, got {text!r}") from None


def seed_spec(seeds: SeedSpec | Sequence[int] | None) -> SeedSpec:
    if seeds is None or isinstance(seeds, SeedSpec):
        return seeds or SeedSpec()
    values = tuple(int(s) for s in seeds)
    if not values or any(s < 0 for s in values) or len(set(values)) != len(values):
        raise ParameterError(
            f"--seeds: must be a non-empty list of unique integers >= 0, got {list(seeds)!r}"
        )
    return SeedSpec(values=values)


_FORMATS_ALLOWED = (f"one or more of {', '.join(FIGURE_FORMATS)}, comma-separated or repeated "
                    "(e.g. --format png,pdf)")


def parse_formats(values: str | Sequence[str] | None) -> tuple[str, ...]:
    """``--format`` (one text or the repeated option's texts) -> the figure formats, in the order given;
    None or empty -> PNG alone."""
    if values is None:
        return DEFAULT_FORMATS
    texts = [values] if isinstance(values, str) else list(values)
    if not texts:
        return DEFAULT_FORMATS
    chosen: list[str] = []
    for text in texts:
        if not isinstance(text, str):
            raise ParameterError(f"--format: must be {_FORMATS_ALLOWED}, got {text!r}")
        for part in text.split(","):
            fmt = part.strip().lower().lstrip(".")
            if fmt not in FIGURE_FORMATS:
                raise ParameterError(f"--format: must be {_FORMATS_ALLOWED}, got {part.strip()!r}")
            if fmt in chosen:
                raise ParameterError(f"--format: {fmt} is given twice")
            chosen.append(fmt)
    return tuple(chosen)


def check_formats(formats: Sequence[str]) -> tuple[str, ...]:
    """The ``formats`` argument of a core function (already a sequence of names), checked as ``--format``."""
    if isinstance(formats, str):
        return parse_formats(formats)
    if not formats:
        raise ParameterError(f"--format: must be {_FORMATS_ALLOWED}, got no format")
    return parse_formats(list(formats))


def parse_value(text: str, *, key: str) -> Any:
    """One ``--set`` value, read as the same key in a config file is (``scenario.parse_value``: ``1e4`` is a
    number)."""
    try:
        return scenario_value(text)
    except yaml.YAMLError:
        raise ParameterError(f"--set: value {text.strip()!r} of {key} is not valid YAML") from None


def _split_values(text: str) -> list[str]:
    """Split at commas that are not inside [...] or {...}."""
    parts, depth, current = [], 0, ""
    for ch in text:
        if ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        if ch == "," and depth == 0:
            parts.append(current)
            current = ""
        else:
            current += ch
    parts.append(current)
    return parts


def _assignment(item: str, allowed: str, seen: Mapping[str, Any]) -> tuple[str, str]:
    """``"KEY=TEXT"`` -> (KEY, TEXT) for ``--set``; a malformed item or a key already in ``seen`` is an error."""
    key, sep, text = item.partition("=")
    key = key.strip()
    if not sep or not key or not text.strip():
        raise ParameterError(f"--set: must be {allowed}, got {item!r}")
    if key in seen:
        raise ParameterError(f"--set: key {key!r} is given twice")
    return key, text


def parse_grid(assignments: list[str]) -> dict[str, list[Any]]:
    """``["a.b=1,2", "c=[1,2],[3,4]"]`` -> ``{"a.b": [1, 2], "c": [[1, 2], [3, 4]]}`` (values as YAML)."""
    allowed = "KEY=V1,V2,... with a dotted config key, e.g. controllers.MPC_p.params.horizon=5,10,20"
    grid: dict[str, list[Any]] = {}
    for item in assignments:
        key, values = _assignment(item, allowed, grid)
        parsed = []
        for raw in _split_values(values):
            if not raw.strip():
                raise ParameterError(f"--set: empty value in {item!r}; must be {allowed}")
            parsed.append(parse_value(raw, key=key))
        grid[key] = parsed
    return grid


def apply_overrides(scenario: Scenario, overrides: Mapping[str, Any] | None) -> Scenario:
    """``scenario`` with the ``--set`` values applied; an error names the key and the file."""
    for key, value in (overrides or {}).items():
        try:
            scenario = scenario.with_overrides({key: value})
        except ConfigError as exc:
            raise ConfigError(f"--set {key}={value!r}: {exc}") from None
    return scenario


def parse_overrides(assignments: Sequence[str]) -> dict[str, Any]:
    """``["a.b=1", "c=[1, 2]"]`` -> ``{"a.b": 1, "c": [1, 2]}``: one value per key (a list is one value)."""
    allowed = "KEY=VALUE with a dotted config key, e.g. controllers.MPC_p.params.horizon=50"
    overrides: dict[str, Any] = {}
    for item in assignments:
        key, value = _assignment(item, allowed, overrides)
        if len(_split_values(value)) > 1:
            raise ParameterError(f"--set {key}: one value per key here (KEY=VALUE), got {value.strip()!r}; "
                                 "motorbench sweep runs several values (a list is one value: KEY=[1,2])")
        overrides[key] = parse_value(value, key=key)
    return overrides
