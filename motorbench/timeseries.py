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
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from .atomic import atomic_write_chunks
from .errors import ParameterError

__all__ = ["csv_chunks", "format_csv", "read_timeseries_csv", "write_timeseries_csv"]

#: Lines per piece of the CSV (bounds the writer's memory: ~1 KB of Python strings per line while formatted).
CHUNK_ROWS = 20_000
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


def csv_chunks(frame: pd.DataFrame, rows: int = CHUNK_ROWS) -> Iterator[str]:
    """``frame.to_csv(index=False, lineterminator="\n")`` for a frame of numeric columns (the time series), in
    pieces of at most ``rows`` lines (the header first), so memory stays bounded for long series."""
    columns = [str(c) for c in frame.columns]
    for name in columns:
        if any(ch in name for ch in ',"\n\r'):
            raise ParameterError(f"time-series column names must not need CSV quoting, got {name!r}")
    arrays = [frame[c].to_numpy() for c in frame.columns]
    for a in arrays:  # refuse before the first piece is written
        if a.dtype.kind not in "iubf":
            raise ParameterError(f"time-series columns must be numeric, got dtype {a.dtype}")
    yield ",".join(columns) + "\n"
    for start in range(0, len(frame), rows):
        fields = [_column_text(a[start : start + rows]) for a in arrays]
        lines = fields[0] if len(fields) == 1 else list(map(",".join, zip(*fields, strict=True)))
        yield "\n".join(lines) + "\n"


def format_csv(frame: pd.DataFrame) -> str:
    """``frame.to_csv(index=False, lineterminator="\n")`` for a frame of numeric columns, as one string."""
    return "".join(csv_chunks(frame))


def write_timeseries_csv(frame: pd.DataFrame, path: str | os.PathLike[str], *,
                         chunks: Sequence[str] | None = None) -> Path:
    """Write the time series to ``path`` as CSV, atomically (complete or absent), piece by piece; ``chunks``:
    the frame's ``csv_chunks`` formatted before (in the worker that ran the task), written as they are."""
    out = Path(path)
    atomic_write_chunks(out, csv_chunks(frame) if chunks is None else chunks)
    return out


def read_timeseries_csv(path: str | os.PathLike[str]) -> pd.DataFrame:
    """A time-series CSV as a DataFrame of float64 columns, the values identical to those written."""
    return pd.read_csv(path)
