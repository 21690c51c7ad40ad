"""The time-series file: the columns of docs/architecture.md as CSV, written fast and read back exactly.

``write_timeseries_csv`` writes what ``DataFrame.to_csv(index=False, lineterminator="\\n")`` writes, byte for
byte (a header line, then one line per sample; every float as Python's shortest round-trip ``repr``, NaN as an
empty field), about twice as fast: pandas formats each float through its generic object path, this module maps
``float.__repr__`` over each column once (a column that is all NaN, or takes few distinct values, such as the
reference or a load profile, costs next to nothing). ``read_timeseries_csv`` reads it with pandas; every float64
comes back identical (pandas parses with round-trip precision), ``tests/test_timeseries.py`` checks both.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd

from .atomic import atomic_write_text
from .errors import ParameterError

__all__ = ["format_csv", "read_timeseries_csv", "write_timeseries_csv"]

#: A column with at most this fraction of distinct values is formatted once per distinct value.
_FEW_DISTINCT = 0.25


def _column_text(values: np.ndarray) -> list[str]:
    """The CSV fields of one numeric column, as pandas writes them."""
    if values.dtype.kind in "iub":
        return [str(v) for v in values.tolist()]
    if values.dtype.kind != "f":
        raise ParameterError(f"time-series columns must be numeric, got dtype {values.dtype}")
    arr = values.astype(float, copy=False)
    nan = np.isnan(arr)
    n = arr.size
    if n and nan.all():
        return [""] * n
    if n >= 64:
        # distinct bit patterns, not values: -0.0 and 0.0 are written differently
        bits, inverse = np.unique(np.ascontiguousarray(arr).view(np.int64), return_inverse=True)
        if bits.size <= _FEW_DISTINCT * n:
            text = np.array([("" if v != v else repr(v)) for v in bits.view(float).tolist()], dtype=object)
            return text[inverse.reshape(-1)].tolist()
    if nan.any():
        return [("" if v != v else repr(v)) for v in arr.tolist()]
    return list(map(repr, arr.tolist()))


def format_csv(frame: pd.DataFrame) -> str:
    """``frame.to_csv(index=False, lineterminator="\\n")`` for a frame of numeric columns (the time series)."""
    columns = [str(c) for c in frame.columns]
    for name in columns:
        if any(ch in name for ch in ',"\n\r'):
            raise ParameterError(f"time-series column names must not need CSV quoting, got {name!r}")
    fields = [_column_text(frame[c].to_numpy()) for c in frame.columns]
    lines = [",".join(columns)]
    if len(columns) == 1:
        lines.extend(fields[0])
    else:
        lines.extend(map(",".join, zip(*fields, strict=True)))
    return "\n".join(lines) + "\n"


def write_timeseries_csv(frame: pd.DataFrame, path: str | os.PathLike[str]) -> Path:
    """Write the time series to ``path`` as CSV, atomically (complete or absent)."""
    out = Path(path)
    atomic_write_text(out, format_csv(frame))
    return out


def read_timeseries_csv(path: str | os.PathLike[str]) -> pd.DataFrame:
    """A time-series CSV as a DataFrame of float64 columns, the values identical to those written."""
    return pd.read_csv(path)
