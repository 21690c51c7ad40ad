"""Which published cells each inferred or calibrated value was taken from (``data/fitted_values.yaml``).

A value of a reproduction variant (config key ``variant``) that was INFERRED from, CALIBRATED (fitted) to, or
changed as a DEVIATION to match published cells makes those cells *fitted* in that variant: their agreement is
partly the fit, not evidence. Every other published cell is *predicted*. The report (``report.py``) and the held-out
validation (``heldout.py``) both read this one table.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from typing import Any

import pandas as pd

from .errors import ConfigError

__all__ = ["FITTED", "PREDICTED", "FittedValue", "cell_roles", "fitted_values", "markdown_table", "values_of"]

FITTED, PREDICTED = "fitted", "predicted"
KINDS = ("INFERRED", "CALIBRATED", "DEVIATION", "CHOICE")
_SOURCE = "data/fitted_values.yaml"


@dataclass(frozen=True)
class FittedValue:
    """One entry of data/fitted_values.yaml; ``cells`` are (table, row, metric) patterns, ``"*"`` = every one."""

    name: str
    keys: tuple[str, ...]
    variants: tuple[str, ...]
    shipped: str
    kind: str
    cells: tuple[tuple[str, tuple[str, ...] | str, tuple[str, ...] | str], ...]
    how: str

    def describe_cells(self) -> str:
        """The cell patterns in words: "Table 4 MPC_p iae, itae; Table 5 every row u_l2"."""
        if not self.cells:
            return "none (not taken from a published number)"
        parts = []
        for table, rows, metrics in self.cells:
            row_text = "every row" if rows == "*" else ("p = " + ", ".join(rows) if table == "Table 1"
                                                        else ", ".join(rows))
            metric_text = "every metric" if metrics == "*" else ", ".join(metrics)
            parts.append(f"{table} {row_text}: {metric_text}")
        return "; ".join(parts)

    def expand(self, paper: pd.DataFrame) -> list[tuple[str, str, str]]:
        """The published cells (table, row, metric) this value was taken from, wildcards resolved on ``paper``."""
        out: list[tuple[str, str, str]] = []
        published = list(zip(paper["table"].tolist(), paper["row"].tolist(), paper["metric"].tolist(), strict=True))
        for table, rows, metrics in self.cells:  # (plain tuples: the report expands hundreds of these)
            out.extend((str(t), str(r), str(m)) for t, r, m in published
                       if t == table and (rows == "*" or r in rows) and (metrics == "*" or m in metrics))
        return list(dict.fromkeys(out))


def _names(value: Any, what: str, name: str) -> tuple[str, ...] | str:
    if value == "*":
        return "*"
    if not isinstance(value, list) or not all(isinstance(v, (str, int)) for v in value):
        raise ConfigError(f"{what} of {name!r} must be a list of names or \"*\"", file=_SOURCE)
    return tuple(str(v) for v in value)


@lru_cache(maxsize=1)
def _load() -> tuple[FittedValue, ...]:
    import yaml

    text = resources.files("motorbench").joinpath(_SOURCE).read_text(encoding="utf-8")
    raw = yaml.safe_load(text) or {}
    out = []
    for entry in raw.get("values") or ():
        name = str(entry.get("name"))
        kind = str(entry.get("kind"))
        if kind not in KINDS:
            raise ConfigError(f"kind of {name!r} must be one of {', '.join(KINDS)}, got {kind!r}", file=_SOURCE)
        cells = tuple((str(c["table"]), _names(c["rows"], "rows", name), _names(c["metrics"], "metrics", name))
                      for c in entry.get("cells") or ())
        out.append(FittedValue(name, tuple(str(k) for k in entry.get("keys") or ()),
                               tuple(str(v) for v in entry.get("variants") or ()), str(entry.get("shipped")),
                               kind, cells, str(entry.get("how") or "")))
    return tuple(out)


def fitted_values() -> list[FittedValue]:
    """Every entry of data/fitted_values.yaml, in file order."""
    return list(_load())


def values_of(variant: str) -> list[FittedValue]:
    """The entries a variant ships."""
    return [v for v in _load() if variant in v.variants]


def cell_roles(variant: str, paper: pd.DataFrame, *, values: Sequence[FittedValue] | None = None) -> pd.DataFrame:
    """Every published cell of ``paper`` with its role in ``variant``: ``table, row, metric, role, fitted_by``.

    ``role`` is "fitted" when a value of the variant was taken from the cell (``fitted_by`` names them, "; "
    separated), else "predicted" (``fitted_by`` empty). ``values`` replaces the shipped entries (held-out fits)."""
    chosen = values_of(variant) if values is None else list(values)
    by_cell: dict[tuple[str, str, str], list[str]] = {}
    for v in chosen:
        for cell in v.expand(paper):
            by_cell.setdefault(cell, []).append(v.name)
    rows = []
    for t, r, m in paper[["table", "row", "metric"]].itertuples(index=False):
        names = list(dict.fromkeys(by_cell.get((str(t), str(r), str(m)), [])))
        rows.append({"table": str(t), "row": str(r), "metric": str(m), "role": FITTED if names else PREDICTED,
                     "fitted_by": "; ".join(names)})
    return pd.DataFrame(rows, columns=["table", "row", "metric", "role", "fitted_by"])


def markdown_table() -> str:
    """data/fitted_values.yaml as the Markdown table of docs/reproduction.md (``python -m motorbench.fitted``)."""
    lines = ["| value | variants | shipped | kind | fitted to (published cells) | how |", "|---|---|---|---|---|---|"]
    for v in _load():
        cells = [v.name, ", ".join(v.variants), v.shipped, v.kind, v.describe_cells(), v.how]
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    print(markdown_table())
