"""The time-series file: the columns of docs/architecture.md as CSV, written fast and read back exactly.

``write_timeseries_csv`` writes what ``DataFrame.to_csv(index=False, lineterminator="\\n")`` writes, byte for
byte (a header line, then one line per sample; every float as Python's shortest round-trip ``repr``, NaN as an
empty field), 2.8 times as fast (Case III MPC_p series: 0.49 CPU-s, 0.17 here): pandas formats each float
through its generic object path; here a column of long texts (a simulated signal's 16-17 digits) is formatted by
``float_text.float_fields`` in numpy, the others by mapping ``float.__repr__`` over the column once (a column
that is all NaN, or takes few distinct values, such as the reference or a load profile, costs next to nothing),
and each piece of lines is one matrix of bytes whose padding is dropped. ``read_timeseries_csv`` reads it with
pandas; every float64 comes back identical (pandas parses with round-trip precision), ``tests/test_timeseries.py``
checks both.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from .atomic import atomic_write_chunks
from .errors import ParameterError
from .float_text import EXTENDED, WIDTH, float_fields

__all__ = ["csv_chunks", "format_csv", "read_timeseries_csv", "write_timeseries_csv"]

#: Lines per piece of the CSV (bounds the writer's memory: ~1 KB of Python strings per line while formatted).
CHUNK_ROWS = 20_000
#: A column with at most this fraction of distinct values is formatted once per distinct value.
_FEW_DISTINCT = 0.25
#: Mean length of the first texts of a column from which ``float_text`` is faster than ``repr``.
_LONG_TEXT = 14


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


def _vectorized(values: np.ndarray) -> bool:
    """Whether ``float_text`` formats this column faster than ``repr``: float values whose texts are long (16-17
    digits, as a simulated signal's; ``repr`` of a short decimal such as ``k * Ts`` is cheap), not a column of few
    distinct values (formatted once per value below)."""
    if not EXTENDED or values.dtype.kind != "f" or values.size < 64:
        return False
    head = values[:64].tolist()
    if sum(len(repr(v)) for v in head) < _LONG_TEXT * len(head):
        return False
    return np.unique(head).size > _FEW_DISTINCT * len(head)


def _fields(values: np.ndarray) -> np.ndarray:
    """The CSV fields of one column as a ``(len(values), WIDTH)`` matrix of ASCII bytes padded with zeros."""
    if _vectorized(values):
        return float_fields(values)
    text = _column_text(values)
    return np.array(text, dtype=f"S{WIDTH}").view(np.uint8).reshape(len(text), WIDTH)


def csv_chunks(frame: pd.DataFrame, rows: int = CHUNK_ROWS) -> Iterator[str]:
    """``frame.to_csv(index=False, lineterminator="\n")`` for a frame of numeric columns (the time series), in
    pieces of at most ``rows`` lines (the header first), so memory stays bounded for long series. Each piece is one
    matrix of bytes (a row per line, ``WIDTH`` bytes per field and its separator) whose padding is dropped."""
    columns = [str(c) for c in frame.columns]
    for name in columns:
        if any(ch in name for ch in ',"\n\r'):
            raise ParameterError(f"time-series column names must not need CSV quoting, got {name!r}")
    arrays = [frame[c].to_numpy() for c in frame.columns]
    for a in arrays:  # refuse before the first piece is written
        if a.dtype.kind not in "iubf":
            raise ParameterError(f"time-series columns must be numeric, got dtype {a.dtype}")
    yield ",".join(columns) + "\n"
    step = WIDTH + 1
    for start in range(0, len(frame), rows):
        stop = min(start + rows, len(frame))
        lines = np.zeros((stop - start, step * len(arrays)), dtype=np.uint8)
        for i, a in enumerate(arrays):
            lines[:, i * step : i * step + WIDTH] = _fields(a[start:stop])
            lines[:, i * step + WIDTH] = ord(",")
        lines[:, -1] = ord("\n")
        yield lines[lines != 0].tobytes().decode("ascii")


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
