"""Figure files in the formats a command was asked for (``--format png,pdf,svg``), each written atomically.

``save_figure(fig, path)`` writes ``path`` with each requested suffix (``responses.png``, ``responses.pdf``,
...): PNG is a raster at the figure's dpi, PDF and SVG are vector files (text kept as text in SVG). The
formats are given explicitly or, inside ``with drawing_formats(formats):`` (how a pipeline plot job passes
``--format`` to the figure functions without changing their signatures), taken from the context; the default is
PNG alone. Vector files carry no creation date and SVG ids are salted with a constant, so the same figure gives
the same bytes. A PNG of an opaque figure (all of motorbench's: white background) is written as RGB, without the
alpha channel that is 255 everywhere, at zlib level ``PNG_COMPRESS_LEVEL``: the pixels ``savefig`` writes (RGBA at
Pillow's default level 6) in ~45 % less encoding time, about as many bytes.
"""

from __future__ import annotations

import contextlib
import contextvars
import os
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # matplotlib is imported only where figures are drawn
    from matplotlib.figure import Figure

__all__ = ["DEFAULT_FORMATS", "FIGURE_FORMATS", "PNG_COMPRESS_LEVEL", "drawing_formats", "requested_formats",
           "save_figure"]

#: Every figure format motorbench writes, in the order files are written.
FIGURE_FORMATS = ("png", "pdf", "svg")
DEFAULT_FORMATS = ("png",)
#: zlib level of the PNGs (Pillow's default is 6). Measured on the six Case III figures: level 3 (RGB) encodes them
#: in 163 ms instead of 287 ms (RGBA at level 6, what savefig wrote), 1.11 MB instead of 1.17 MB; over the seven
#: figures of case1, case3 and case3-paper-literal with limits, 3.43 MB instead of 3.48 (some a few % larger).
PNG_COMPRESS_LEVEL = 3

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
            if fmt == "png" and fig.dpi == dpi:
                _write_png(fig, tmp)
            else:
                extra: dict[str, Any] = {"pil_kwargs": {"compress_level": PNG_COMPRESS_LEVEL}} if fmt == "png" else {}
                with rc_context({"svg.hashsalt": "motorbench", "svg.fonttype": "none"}):
                    fig.savefig(tmp, format=fmt, dpi=dpi, metadata=_METADATA.get(fmt), **extra)
            os.replace(tmp, target)
        finally:
            tmp.unlink(missing_ok=True)
        written.append(target)
    return written


def _write_png(fig: Figure, path: Path) -> None:
    """``fig`` drawn on its Agg canvas at its own dpi (what ``savefig(format='png')`` draws) and written as PNG:
    RGB when every pixel is opaque, else RGBA; with matplotlib's Software text and the dpi, as savefig writes."""
    import matplotlib
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from PIL import Image, PngImagePlugin

    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    canvas.draw()
    rgba = np.asarray(canvas.buffer_rgba())
    image = Image.fromarray(np.ascontiguousarray(rgba[..., :3]) if (rgba[..., 3] == 255).all() else rgba)
    info = PngImagePlugin.PngInfo()
    info.add_text("Software", f"Matplotlib version{matplotlib.__version__}, https://matplotlib.org/")
    image.save(path, format="png", dpi=(fig.dpi, fig.dpi), pnginfo=info, compress_level=PNG_COMPRESS_LEVEL)
