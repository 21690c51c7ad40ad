"""Figure files in the formats a command was asked for (``--format png,pdf,svg``), each written atomically.

``save_figure(fig, path)`` writes ``path`` with each requested suffix (``responses.png``, ``responses.pdf``,
...): PNG is a raster at the figure's dpi, PDF and SVG are vector files (text kept as text in SVG). The
formats are given explicitly or, inside ``with drawing_formats(formats):`` (how a pipeline plot job passes
``--format`` to the figure functions without changing their signatures), taken from the context; the default is
PNG alone. Vector files carry no creation date and SVG ids are salted with a constant, so the same figure gives
the same bytes.
"""

from __future__ import annotations

import contextlib
import contextvars
import os
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # matplotlib is imported only where figures are drawn
    from matplotlib.figure import Figure

__all__ = ["DEFAULT_FORMATS", "FIGURE_FORMATS", "drawing_formats", "requested_formats", "save_figure"]

#: Every figure format motorbench writes, in the order files are written.
FIGURE_FORMATS = ("png", "pdf", "svg")
DEFAULT_FORMATS = ("png",)

_formats: contextvars.ContextVar[tuple[str, ...]] = contextvars.ContextVar("figure_formats", default=DEFAULT_FORMATS)

_METADATA = {"pdf": {"CreationDate": None}, "svg": {"Date": None}}


def requested_formats() -> tuple[str, ...]:
    """The formats of the enclosing :func:`drawing_formats` (PNG alone outside one)."""
    return _formats.get()


@contextlib.contextmanager
def drawing_formats(formats: Sequence[str]) -> Iterator[None]:
    """Within the block, :func:`save_figure` without ``formats`` writes these formats."""
    token = _formats.set(tuple(formats))
    try:
        yield
    finally:
        _formats.reset(token)


def save_figure(fig: Figure, path: str | os.PathLike[str], *, formats: Sequence[str] | None = None,
                dpi: float = 150) -> list[Path]:
    """Write ``fig`` as ``path`` with each format's suffix (temporary file + rename); returns the files."""
    from matplotlib import rc_context

    base = Path(path)
    base.parent.mkdir(parents=True, exist_ok=True)
    written = []
    for fmt in formats if formats is not None else requested_formats():
        if fmt not in FIGURE_FORMATS:
            raise ValueError(f"figure format must be one of {', '.join(FIGURE_FORMATS)}, got {fmt!r}")
        target = base.with_suffix(f".{fmt}")
        tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
        try:
            with rc_context({"svg.hashsalt": "motorbench", "svg.fonttype": "none"}):
                fig.savefig(tmp, format=fmt, dpi=dpi, metadata=_METADATA.get(fmt))
            os.replace(tmp, target)
        finally:
            tmp.unlink(missing_ok=True)
        written.append(target)
    return written
