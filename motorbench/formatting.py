"""Numbers as the paper prints them (the report's tables and the claims' texts)."""

from __future__ import annotations

import math
from typing import Any

__all__ = ["DASH", "fmt_number", "fmt_percent", "to_float"]

DASH = "–"


def to_float(value: Any) -> float:
    """A number as float; NaN for anything else (bools, text, None)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return math.nan
    return float(value)


def fmt_number(x: Any, decimals: int = 3, sig: int = 3) -> str:
    """``decimals`` like the paper, but numbers below 10**(sig-decimals) get the extra decimals that ``sig``
    significant digits need (0.0231 -> "0.0231", 0.0014 -> "0.0014", not "0.023" or "0.001"), without trailing
    zeros beyond ``decimals`` (0.0010 -> "0.001"): a value equal to the paper's prints like the paper's."""
    x = to_float(x)
    if not math.isfinite(x):
        return DASH
    text = f"{x:.{decimals}f}"
    if x != 0:
        extended = max(decimals, sig - 1 - math.floor(math.log10(abs(x))))
        if extended > decimals:
            text = f"{x:.{extended}f}"
            keep = len(text) - (extended - decimals)
            text = text[:keep] + text[keep:].rstrip("0")
    return text


def fmt_percent(x: float) -> str:
    """A fraction as "12.3 %" (DASH if not finite)."""
    return DASH if not math.isfinite(x) else f"{100 * x:.1f} %"
