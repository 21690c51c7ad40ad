"""Every figure kind of the paper (Figs. 3-15), drawn from plain pandas data into PNG files.

The functions take the shared record formats of ``docs/architecture.md`` (time series with columns ``t, y_ref,
y, y_meas, current, u, tau_load, xi_hat, tau_hat, compute_time``; metrics with columns ``label, type, seed,
nrmse, ...``) and write one PNG each, returning its path. They use matplotlib's object API on the Agg canvas
only: no pyplot, no global figure registry, and style settings apply inside a ``rc_context`` per call.

Conventions (Sec. 5 of the paper): dashed lines are references (``y_ref``, the true load torque against its
estimate), solid lines are system variables; each controller label keeps one colour in every figure
(:func:`controller_colors`). Long series are decimated with a min/max-per-bucket scheme
(:func:`minmax_decimate`): the envelope of each pixel column of a panel (its min and max sample), which draws
the same picture as every sample with about two points per pixel column; zoomed insets draw every sample of
their window. Each figure is laid out once and drawn once: the time-series figures and the order sweep by
:func:`_place_axes` (margins computed from the sizes of the texts outside the frames, where constrained layout
puts them, without its measuring pass), the others by constrained layout run once before the draw.
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, ParamSpec, TypeVar, cast

import matplotlib as mpl
import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.font_manager import FontProperties
from matplotlib.lines import Line2D
from matplotlib.projections.polar import PolarAxes
from matplotlib.text import Text
from matplotlib.ticker import MaxNLocator

from motorbench.errors import ParameterError
from motorbench.figure_files import save_figure

__all__ = [
    "DEFAULT_METRICS",
    "ESTIMATION_METRICS",
    "SCENARIO_FIGURES",
    "auto_inset_windows",
    "controller_colors",
    "display_label",
    "minmax_decimate",
    "pixel_columns",
    "normalise_metrics",
    "plot_disturbance_estimates",
    "plot_inputs",
    "plot_limits",
    "plot_metric_grid",
    "plot_normalised_bars",
    "plot_order_sweep",
    "plot_radar",
    "plot_responses",
    "plot_seed_spread",
    "plot_sensitivity",
    "plot_tracking",
    "write_scenario_plots",
]

DPI = 150
#: Tracking and effort metrics of the radar and bar charts (Figs. 4, 7, 9, 11, 13, 14).
DEFAULT_METRICS: tuple[str, ...] = ("nrmse", "iae", "itae", "u_l2", "du_l2")
#: Disturbance-estimation metrics of Sec. 4.6 (Fig. 3, Table 1).
ESTIMATION_METRICS: tuple[str, ...] = ("rmse_tau", "mae_tau", "emax_tau", "std_tau")
#: Default points per decimated line of :func:`minmax_decimate` (two per column); the figures pass twice the
#: pixel width of the panel instead.
MAX_POINTS = 2400

# Fixed colours of the paper's four controllers, keyed by the label reduced to lower-case alphanumerics.
_FIXED_COLORS = {
    "lqi": "#1f77b4",  # blue
    "pid": "#ff7f0e",  # orange
    "mpco": "#2ca02c",  # green
    "mpcp": "#d62728",  # red
}
# Colours for any other label (none of them close to the four above or to the black of references).
_EXTRA_COLORS = (
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#17becf",
    "#bcbd22",
    "#393b79",
    "#637939",
    "#843c39",
    "#7b4173",
    "#3182bd",
)
_REF_COLOR = "black"

_METRIC_NAMES = {
    "nrmse": ("NRMSE", "-"),
    "iae": ("IAE", "rad"),
    "itae": ("ITAE", "rad s"),
    "u_l2": (r"$\Vert u \Vert_2$", "V"),
    "du_l2": (r"$\Vert \Delta u \Vert_2$", r"V/$\sqrt{\mathrm{s}}$"),
    "rmse_tau": (r"RMSE$_\tau$", "N m"),
    "mae_tau": (r"MAE$_\tau$", "N m"),
    "emax_tau": (r"$e_{\max,\tau}$", "N m"),
    "std_tau": (r"STD$_\tau$", "N m"),
}

_STYLE: dict[str, Any] = {
    "font.size": 9,
    "axes.titlesize": 9,
    "axes.labelsize": 9,
    "legend.fontsize": 8,
    "xtick.labelsize": 8,
    "ytick.labelsize": 8,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "grid.linewidth": 0.6,
    "lines.linewidth": 1.3,
    "savefig.dpi": DPI,
    "figure.dpi": DPI,
}

_P = ParamSpec("_P")
_R = TypeVar("_R")


def _styled(func: Callable[_P, _R]) -> Callable[_P, _R]:
    """Run a plotting function inside the module's rc_context (nothing leaks into global rcParams)."""

    @functools.wraps(func)
    def wrapper(*args: _P.args, **kwargs: _P.kwargs) -> _R:
        with mpl.rc_context(cast(Any, _STYLE)):
            return func(*args, **kwargs)

    return wrapper


# ----------------------------------------------------------------------------------------------------
# labels and colours


def _key(label: str) -> str:
    return re.sub(r"[^a-z0-9]", "", str(label).lower())


def display_label(label: str) -> str:
    """The label as shown in a figure: ``MPC_o`` -> MPC with a subscript o, as in the paper's radar plots."""
    text = str(label).replace("$", r"\$")
    match = re.fullmatch(r"([A-Za-z]+)_([A-Za-z0-9]{1,3})", text)
    if match:
        text = rf"{match.group(1)}$_{{{match.group(2)}}}$"
    # legend() silently drops labels that start with an underscore
    return " " + text if text.startswith("_") else text


def controller_colors(labels: Iterable[str]) -> dict[str, str]:
    """A colour per label, stable across figures.

    LQI, PID, MPC_o and MPC_p (any case, with or without the underscore) always get blue, orange, green and
    red.
    Other labels get a colour chosen from a hash of the label, so the same label has the same colour in every
    figure; only when two other labels of one figure hash to the same colour does the second move to the next
    free one.
    """
    out: dict[str, str] = {}
    used: set[str] = set()
    pending: list[str] = []
    for label in dict.fromkeys(str(lab) for lab in labels):
        fixed = _FIXED_COLORS.get(_key(label))
        if fixed is not None:
            out[label] = fixed
            used.add(fixed)
        else:
            pending.append(label)
    for label in pending:
        start = hashlib.md5(label.encode()).digest()[0] % len(_EXTRA_COLORS)
        for step in range(len(_EXTRA_COLORS)):
            color = _EXTRA_COLORS[(start + step) % len(_EXTRA_COLORS)]
            if color not in used:
                break
        else:  # more labels than colours: reuse the hashed one
            color = _EXTRA_COLORS[start]
        out[label] = color
        used.add(color)
    return out


def _metric_label(col: str, *, unit: bool = True) -> str:
    name, u = _METRIC_NAMES.get(col, (col, ""))
    return f"{name} [{u}]" if unit and u else name


# ----------------------------------------------------------------------------------------------------
# data helpers


def minmax_decimate(
    t: Any, y: Any, max_points: int = MAX_POINTS, *, span: tuple[float, float] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Thin a line to at most about ``max_points`` points without changing what a plot of it shows.

    The time span (``span``, default the data's own, i.e. the x-range of a panel showing the series) is cut into
    ``max_points // 2`` equal columns: pass twice the pixel width of the axes and each column is one pixel column
    (:func:`pixel_columns`). Of each column the first sample holding its minimum and the first holding its
    maximum are kept, in time order, plus the first and the last sample. A line through the kept points covers in
    every pixel column the vertical range of all samples in it (the envelope contains every sample and its
    extremes are attained), so spikes and the global min/max are preserved. NaN samples are ignored when
    choosing, and a column that is all NaN keeps a NaN, so gaps stay gaps. Series of at most ``max_points``
    samples are returned unchanged (as float arrays); so are the samples if t is not non-decreasing.
    """
    t_arr = np.asarray(t, dtype=float)
    y_arr = np.asarray(y, dtype=float)
    if t_arr.shape != y_arr.shape or t_arr.ndim != 1:
        raise ParameterError(
            f"t and y must be 1-D of equal length, got shapes {t_arr.shape} and {y_arr.shape}"
        )
    n = y_arr.size
    if max_points < 4:
        raise ParameterError(f"max_points must be >= 4, got {max_points}")
    if n <= max_points:
        return t_arr, y_arr
    columns = max_points // 2
    lo, hi = (float(t_arr[0]), float(t_arr[-1])) if span is None else (float(span[0]), float(span[1]))
    if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo) or not np.all(np.diff(t_arr) >= 0.0):
        return t_arr, y_arr
    col = np.clip(np.floor((t_arr - lo) * (columns / (hi - lo))), -1, columns).astype(np.int64)
    starts = np.flatnonzero(np.r_[True, col[1:] != col[:-1]])  # t sorted: each column is one run of samples
    run = np.cumsum(np.r_[True, col[1:] != col[:-1]]) - 1  # run index of every sample
    with np.errstate(invalid="ignore"):
        low = np.fmin.reduceat(y_arr, starts)
        high = np.fmax.reduceat(y_arr, starts)
    keep = [starts[np.isnan(low)], np.array([0, n - 1])]  # all-NaN runs keep their (NaN) first sample
    for extreme in (low, high):
        hit = np.flatnonzero(y_arr == extreme[run])
        keep.append(hit[np.unique(run[hit], return_index=True)[1]])  # the first hit of each run
    idx = np.unique(np.concatenate(keep))
    return t_arr[idx], y_arr[idx]


def pixel_columns(ax: Axes) -> int:
    """The width of ``ax`` in pixels of the saved figure (from its current position; at least 1)."""
    fig = ax.get_figure(root=True)
    if not isinstance(fig, Figure):
        raise ParameterError("pixel_columns needs axes that belong to a figure")
    width = ax.get_position().width * fig.get_figwidth() * DPI
    return max(1, math.ceil(width))


def _envelope(ax: Axes, t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """y over t as drawn in the main panel ax: the min/max envelope per pixel column."""
    return minmax_decimate(t, y, max(4, 2 * pixel_columns(ax)))


def _col(df: pd.DataFrame, name: str) -> np.ndarray | None:
    """Column as a float array, or None when it is missing or has no finite value."""
    if name not in df.columns:
        return None
    arr = pd.to_numeric(df[name], errors="coerce").to_numpy(dtype=float)
    if not np.isfinite(arr).any():
        return None
    return arr


def _time(df: pd.DataFrame, label: str) -> np.ndarray:
    t = _col(df, "t")
    if t is None:
        raise ParameterError(f"time series {label!r} has no finite column 't' (columns: {list(df.columns)})")
    return t


def _check_series(series: Mapping[str, pd.DataFrame]) -> None:
    if not series:
        raise ParameterError("series is empty: pass a mapping of controller label -> time-series DataFrame")
    for label, df in series.items():
        _time(df, label)
        if "y" not in df.columns:
            raise ParameterError(f"time series {label!r} has no column 'y' (columns: {list(df.columns)})")


def _abs_err(a: np.ndarray | None, b: np.ndarray | None) -> np.ndarray | None:
    if a is None or b is None:
        return None
    err = np.abs(a - b)
    err[~np.isfinite(err)] = np.nan
    return err if np.isfinite(err).any() else None


def _window_slice(t: np.ndarray, window: tuple[float, float] | None) -> slice:
    """Index slice covering the window plus one sample either side (so lines reach the frame)."""
    if window is None:
        return slice(None)
    lo = max(int(np.searchsorted(t, window[0], side="left")) - 1, 0)
    hi = min(int(np.searchsorted(t, window[1], side="right")) + 1, t.size)
    return slice(lo, hi)


def _line(
    ax: Axes,
    t: np.ndarray,
    y: np.ndarray | None,
    window: tuple[float, float] | None = None,
    **kwargs: Any,
) -> np.ndarray | None:
    """Plot y over t, every sample of the window (a zoomed inset shows the samples themselves); returns the plotted
    y values (for limits)."""
    if y is None:
        return None
    sl = _window_slice(t, window)
    ax.plot(t[sl], y[sl], **kwargs)
    return y[sl]


def _finite_range(values: Iterable[np.ndarray | None]) -> tuple[float, float] | None:
    finite = [v[np.isfinite(v)] for v in values if v is not None]
    finite = [v for v in finite if v.size]
    if not finite:
        return None
    both = np.concatenate(finite)
    return float(both.min()), float(both.max())


# ----------------------------------------------------------------------------------------------------
# inset windows


def _span(t: np.ndarray) -> tuple[float, float]:
    finite = t[np.isfinite(t)]
    return float(finite.min()), float(finite.max())


def _clamp_window(lo: float, hi: float, t0: float, t1: float) -> tuple[float, float]:
    width = min(hi - lo, t1 - t0)
    if lo < t0:
        lo, hi = t0, t0 + width
    if hi > t1:
        lo, hi = t1 - width, t1
    return float(lo), float(hi)


def _transient_window(
    t: np.ndarray,
    err: np.ndarray,
    i_peak: int,
    *,
    start: float | None = None,
    frac: float = 0.2,
    min_frac: float = 0.03,
    max_frac: float = 0.15,
) -> tuple[float, float]:
    """A window around the error peak: the stretch where err > frac * peak, padded and clamped in width.

    With ``start`` (e.g. the instant of a load step) the window begins just before ``start`` and extends until
    the error has decayed.
    """
    t0, t1 = _span(t)
    duration = max(t1 - t0, np.finfo(float).tiny)
    min_w, max_w = min_frac * duration, max_frac * duration
    peak = err[i_peak]
    above = np.nan_to_num(err, nan=0.0) > frac * peak
    below_left = np.flatnonzero(~above[:i_peak])
    left = int(below_left[-1]) + 1 if below_left.size else 0
    below_right = np.flatnonzero(~above[i_peak:])
    right = i_peak + int(below_right[0]) - 1 if below_right.size else t.size - 1
    t_peak = float(t[i_peak])
    if start is not None:
        width = float(np.clip(1.3 * (t[right] - start), min_w, max_w))
        lo = start - 0.15 * width
        return _clamp_window(lo, lo + width, t0, t1)
    lo, hi = float(t[left]), float(t[right])
    width = hi - lo
    lo, hi = lo - 0.3 * width, hi + 0.3 * width
    if hi - lo > max_w:
        lo, hi = t_peak - 0.3 * max_w, t_peak + 0.7 * max_w
    elif hi - lo < min_w:
        mid = 0.5 * (lo + hi)
        lo, hi = mid - 0.5 * min_w, mid + 0.5 * min_w
    return _clamp_window(lo, hi, t0, t1)


def _load_jump(series: Mapping[str, pd.DataFrame]) -> tuple[str, int] | None:
    """(label, index after the jump) of the largest step in tau_load, if it is a real step (not noise)."""
    best: tuple[float, str, int] | None = None
    for label, df in series.items():
        tau = _col(df, "tau_load")
        if tau is None or tau.size < 3:
            continue
        diff = np.abs(np.diff(tau))
        diff[~np.isfinite(diff)] = 0.0
        j = int(diff.argmax())
        finite = tau[np.isfinite(tau)]
        spread = float(finite.max() - finite.min())
        typical = float(np.median(diff))
        if spread > 0 and diff[j] > 0.25 * spread and diff[j] > 20 * typical:
            if best is None or diff[j] > best[0]:
                best = (float(diff[j]), label, j + 1)
    return None if best is None else (best[1], best[2])


def _merge_windows(windows: list[tuple[float, float]]) -> list[tuple[float, float]]:
    merged: list[tuple[float, float]] = []
    for lo, hi in sorted(windows):
        if merged and lo <= merged[-1][1]:
            merged[-1] = (merged[-1][0], max(merged[-1][1], hi))
        else:
            merged.append((lo, hi))
    return merged


def auto_inset_windows(series: Mapping[str, pd.DataFrame]) -> list[tuple[float, float]]:
    """Time windows (t0, t1) worth zooming into, sorted, non-overlapping (one or two, none for no error).

    1. the window around the largest tracking error |y - y_ref| over all controllers;
    2. if tau_load has a genuine step (e.g. the load step of Case I), the window from just before the step
       until the tracking error it causes has decayed.
    """
    _check_series(series)
    windows: list[tuple[float, float]] = []
    best: tuple[float, str, int] | None = None
    for label, df in series.items():
        err = _abs_err(_col(df, "y"), _col(df, "y_ref"))
        if err is None:
            continue
        i = int(np.nanargmax(err))
        if best is None or err[i] > best[0]:
            best = (float(err[i]), label, i)
    if best is not None and best[0] > 0:
        df = series[best[1]]
        err = _abs_err(_col(df, "y"), _col(df, "y_ref"))
        assert err is not None
        windows.append(_transient_window(_time(df, best[1]), err, best[2]))
    jump = _load_jump(series)
    if jump is not None:
        label, j = jump
        t = _time(series[label], label)
        t_jump = float(t[j])
        t0, t1 = _span(t)
        horizon = t_jump + 0.15 * (t1 - t0)
        # the controller that suffers most from the step sets the window length
        chosen: tuple[float, np.ndarray, np.ndarray, int] | None = None
        for name, df in series.items():
            err = _abs_err(_col(df, "y"), _col(df, "y_ref"))
            if err is None:
                continue
            tt = _time(df, name)
            sel = np.flatnonzero((tt >= t_jump) & (tt <= horizon) & np.isfinite(err))
            if sel.size == 0:
                continue
            i = int(sel[np.argmax(err[sel])])
            if chosen is None or err[i] > chosen[0]:
                chosen = (float(err[i]), tt, err, i)
        if chosen is not None and chosen[0] > 0:
            windows.append(_transient_window(chosen[1], chosen[2], chosen[3], start=t_jump))
        else:
            width = 0.08 * (t1 - t0)
            windows.append(_clamp_window(t_jump - 0.15 * width, t_jump + 0.85 * width, t0, t1))
    return _merge_windows(windows)


# ----------------------------------------------------------------------------------------------------
# insets


_INSET_W, _INSET_H = 0.34, 0.37
# lower-left corners (axes fraction) of the candidate inset positions, in order of preference; the upper ones
# stop short of the frame so that a curve running along the top (a reached set-point) stays visible
_INSET_SLOTS = (
    (0.63, 0.08),  # lower right
    (0.05, 0.53),  # upper left
    (0.63, 0.53),  # upper right
    (0.05, 0.08),  # lower left
    (0.34, 0.53),  # upper centre
    (0.34, 0.08),  # lower centre
)


def _to_axes(ax: Axes, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    return (x - x0) / (x1 - x0 or 1.0), (y - y0) / (y1 - y0 or 1.0)


def _rects_overlap(a: tuple[float, float, float, float], b: tuple[float, float, float, float]) -> bool:
    return a[0] < b[0] + b[2] and b[0] < a[0] + a[2] and a[1] < b[1] + b[3] and b[1] < a[1] + a[3]


def _place_insets(
    ax: Axes,
    points: Sequence[tuple[np.ndarray, np.ndarray]],
    zooms: Sequence[tuple[tuple[float, float], tuple[float, float]]],
) -> list[tuple[float, float, float, float]]:
    """Choose one slot per zoom rectangle: few data points under the inset, none over any zoomed region."""
    xs = np.concatenate([p[0] for p in points]) if points else np.empty(0)
    ys = np.concatenate([p[1] for p in points]) if points else np.empty(0)
    ax_x, ax_y = _to_axes(ax, xs, ys)
    ok = np.isfinite(ax_x) & np.isfinite(ax_y)
    ax_x, ax_y = ax_x[ok], ax_y[ok]
    zoom_rects = []
    for (tx0, tx1), (zy0, zy1) in zooms:
        (zx0, zx1), (zyy0, zyy1) = _to_axes(ax, np.array([tx0, tx1]), np.array([zy0, zy1]))
        zoom_rects.append((float(zx0), float(zyy0), float(zx1 - zx0), float(zyy1 - zyy0)))
    chosen: list[tuple[float, float, float, float]] = []
    for _ in zooms:
        best: tuple[float, tuple[float, float, float, float]] | None = None
        for rank, (sx, sy) in enumerate(_INSET_SLOTS):
            rect = (sx, sy, _INSET_W, _INSET_H)
            if any(_rects_overlap(rect, c) for c in chosen):
                continue
            pad = 0.02
            inside = (
                (ax_x > sx - pad)
                & (ax_x < sx + _INSET_W + pad)
                & (ax_y > sy - pad)
                & (ax_y < sy + _INSET_H + pad)
            )
            score = inside.sum() / max(ax_x.size, 1) + 0.002 * rank
            score += sum(1.0 for z in zoom_rects if _rects_overlap(rect, z))
            if best is None or score < best[0]:
                best = (score, rect)
        if best is None:  # more zooms than slots: stack the rest in the last one
            best = (0.0, (0.63, 0.08, _INSET_W, _INSET_H))
        chosen.append(best[1])
    return chosen


def _padded(lo: float, hi: float, frac: float = 0.08) -> tuple[float, float]:
    if hi <= lo:
        pad = max(abs(lo) * 0.05, 1e-6)
        return lo - pad, hi + pad
    pad = frac * (hi - lo)
    return lo - pad, hi + pad


class _ValuesOnly:
    """Stands in for an inset's axes while the content's value range is computed: plotting does nothing."""

    def plot(self, *args: Any, **kwargs: Any) -> list:
        return []


_NO_AXES = _ValuesOnly()


def _add_insets(
    ax: Axes,
    windows: Sequence[tuple[float, float]],
    draw: Callable[[Axes, tuple[float, float]], list[np.ndarray | None]],
    points: Sequence[tuple[np.ndarray, np.ndarray]],
    min_span_frac: float = 0.02,
) -> list[Axes]:
    """Draw one inset per window into ax; ``draw(inset, window)`` plots the content and returns its values.

    ``points`` are the (x, y) data drawn in ax; the inset goes where it covers the fewest of them.
    """
    if not windows:
        return []
    # keep the main limits fixed before measuring positions in axes coordinates
    ax.set_xlim(ax.get_xlim())
    ax.set_ylim(ax.get_ylim())
    y0, y1 = ax.get_ylim()
    # an inset never zooms below this fraction of the panel's range: a flat line then reads as "no transient"
    # instead of magnifying rounding noise
    min_span = min_span_frac * abs(y1 - y0)
    prepared = []
    for window in windows:
        values = draw(cast(Axes, _NO_AXES), window)  # the values only: nothing drawn, no axes built
        yr = _finite_range(values)
        if yr is None:
            continue
        lo, hi = _padded(*yr)
        if hi - lo < min_span:
            mid = 0.5 * (lo + hi)
            lo, hi = mid - 0.5 * min_span, mid + 0.5 * min_span
        prepared.append((window, (lo, hi)))
    rects = _place_insets(ax, points, prepared)
    insets = []
    for (window, ylim), rect in zip(prepared, rects, strict=True):
        inset = ax.inset_axes(rect)
        inset.set_in_layout(False)  # inside the panel: the layout engine need not measure its tick labels
        draw(inset, window)
        inset.set_xlim(*window)
        inset.set_ylim(*ylim)
        inset.tick_params(labelsize=6, length=2, pad=1)
        inset.ticklabel_format(axis="both", style="plain", useOffset=False)
        inset.xaxis.set_major_locator(MaxNLocator(5))
        inset.yaxis.set_major_locator(MaxNLocator(4))
        inset.grid(True, alpha=0.3, linewidth=0.5)
        inset.set_facecolor("white")
        for spine in inset.spines.values():
            spine.set_edgecolor("0.35")
            spine.set_linewidth(0.8)
        zoom = ax.indicate_inset_zoom(inset, edgecolor="0.35", alpha=0.8, linewidth=0.7)
        zoom.set_in_layout(False)
        insets.append(inset)
    return insets


# ----------------------------------------------------------------------------------------------------
# saving


def _new_figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: str | os.PathLike[str], *, placed: bool = False) -> Path:
    """Write the figure atomically in the requested formats (``figure_files``: PNG unless ``--format`` says
    otherwise) and return the first file written. ``placed``: a grid of cartesian axes whose margins
    :func:`_place_axes` computes (constrained layout where it cannot)."""
    engine = fig.get_layout_engine()
    if engine is not None:
        # lay the figure out once, then draw it once: savefig with a layout engine set draws the whole figure an
        # extra time (without rendering) only to run the layout
        if not (placed and _place_axes(fig)):
            engine.execute(fig)
        fig.set_layout_engine(None)
    written = save_figure(fig, path, dpi=DPI)
    return written[0] if written else Path(path)


def _renderer(fig: Figure) -> Any:
    """The Agg renderer of the figure's canvas (the one it is drawn with)."""
    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    return canvas.get_renderer()


@functools.lru_cache(maxsize=4096)
def _text_metrics(dpi: float, text: str, size: float, weight: str, family: tuple[str, ...]) -> tuple[float, ...]:
    """(width, height, height above the baseline, height above the anchor of ``va='center_baseline'``, the tick
    labels' of a y axis) in pixels at ``dpi`` of one line of ``text``, as ``Text`` lays it out."""
    fig = Figure(figsize=(1.0, 1.0), dpi=dpi)  # text extents do not depend on the figure's size
    renderer = _renderer(fig)
    font = FontProperties(family=list(family), size=size, weight=weight)
    box = Text(0.0, 0.0, text, figure=fig, fontproperties=font).get_window_extent(renderer)
    above = [Text(0.0, 0.0, text, figure=fig, va=va, fontproperties=font).get_window_extent(renderer).y1
             for va in ("baseline", "center_baseline")]  # a text without axes is placed in pixels
    return box.width, box.height, above[0], above[1]


def _text_size(fig: Figure, text: str, size: Any, weight: str = "normal") -> tuple[float, ...]:
    """``_text_metrics`` of ``text`` at font ``size`` in this figure (zeros for no text)."""
    if not text:
        return 0.0, 0.0, 0.0, 0.0
    points = FontProperties(size=size).get_size_in_points()
    return _text_metrics(fig.dpi, text, points, weight, tuple(mpl.rcParams["font.family"]))


def _tick_labels(axis: Any) -> list[tuple[float, str]] | None:
    """The major tick labels that ``axis`` will draw, as (position in axes fraction, text), computed the way
    matplotlib's axis does before drawing (its locator, then its formatter on every location); None when the
    formatter also shows an offset or a scale (an extra text this does not place)."""
    locs = np.asarray(axis.get_majorticklocs(), dtype=float)
    labels = axis.get_major_formatter().format_ticks(locs)
    if axis.get_major_formatter().get_offset():
        return None
    transform = axis.get_transform()
    lo, hi = sorted(transform.transform(np.asarray(axis.get_view_interval(), dtype=float)))
    where = transform.transform(locs) if locs.size else locs
    tol = 1e-10 * max(hi - lo, np.finfo(float).tiny)
    return [(float((w - lo) / (hi - lo)), text) for w, text in zip(where, labels, strict=True)
            if lo - tol <= w <= hi + tol and text]


def _decorations(fig: Figure, ax: Axes, width: float, height: float) -> dict[str, float] | None:
    """What ``ax`` draws outside its frame, in pixels per side (tick marks and labels, axis labels, titles), for
    an axes ``width`` x ``height`` pixels; None for what this does not measure (labels on the right or top,
    offset texts, texts of the axes)."""
    out = {"left": 0.0, "right": 0.0, "bottom": 0.0, "top": 0.0}
    if not ax.get_visible():
        return out
    ppt = fig.dpi / 72.0
    xk, yk = ax.xaxis.get_tick_params(), ax.yaxis.get_tick_params()
    if yk.get("labelright") or xk.get("labeltop") or ax.texts or ax.name != "rectilinear":
        return None
    ylabels, xlabels = _tick_labels(ax.yaxis), _tick_labels(ax.xaxis)
    if ylabels is None or xlabels is None:
        return None
    rc = mpl.rcParams
    x_ticks = rc["xtick.major.size"] * ppt if rc["xtick.direction"] != "in" and xk.get("bottom", True) else 0.0
    y_ticks = rc["ytick.major.size"] * ppt if rc["ytick.direction"] != "in" and yk.get("left", True) else 0.0
    out["bottom"], out["left"] = x_ticks, y_ticks
    if yk.get("labelleft", True) and ylabels:
        sizes = [(where, _text_size(fig, text, rc["ytick.labelsize"])) for where, text in ylabels]
        out["left"] = max(size[0] for _, size in sizes) + rc["ytick.major.pad"] * ppt + y_ticks
        # the lowest and the highest label stick out of the frame (centred on their tick, baseline-wise)
        out["top"] = max(0.0, *(size[3] - (1.0 - where) * height for where, size in sizes))
        out["bottom"] = max(x_ticks, *(size[1] - size[3] - where * height for where, size in sizes))
    if ax.get_ylabel():
        out["left"] += ax.yaxis.labelpad * ppt + ax.yaxis.label.get_window_extent(_renderer(fig)).width
    if xk.get("labelbottom", True) and xlabels:
        sizes = [(where, _text_size(fig, text, rc["xtick.labelsize"])[:2]) for where, text in xlabels]
        out["bottom"] = max(h for _, (_, h) in sizes) + rc["xtick.major.pad"] * ppt + x_ticks
        # the first and the last label stick out of the frame by up to half their width
        out["right"] = max(0.0, *(w / 2 - (1.0 - where) * width for where, (w, _) in sizes))
        out["left"] = max(out["left"], *(w / 2 - where * width for where, (w, _) in sizes))
    if ax.get_xlabel():
        out["bottom"] += ax.xaxis.labelpad * ppt + ax.xaxis.label.get_window_extent(_renderer(fig)).height
    titles = [ax.get_title(loc=loc) for loc in ("left", "center", "right")]
    if any(titles):  # on their baseline, titlepad above the frame: their descent lies in the pad
        ascent = max(_text_size(fig, t, rc["axes.titlesize"], "bold")[2] for t in titles if t)
        out["top"] = max(out["top"], rc["axes.titlepad"] * ppt + ascent)
    return out


def _place_axes(fig: Figure) -> bool:
    """Place the axes of a figure made of one grid of cartesian axes where constrained layout would put them,
    from the measured sizes of their decorations, the suptitle and a figure legend at the bottom; False (nothing
    changed) for a figure this does not measure.

    Constrained layout finds the same margins by measuring every artist in a draw pass of its own (a fifth of a
    figure's CPU here); this measures only the texts outside the frames: the tick labels from each axis' locator
    and formatter, the axis labels, the titles. Rows and columns are of equal size, as constrained layout makes
    them for a grid without ratios; the padding is its (``figure.constrained_layout.*``).
    """
    axes = list(fig.axes)
    specs = [ax.get_subplotspec() for ax in axes]
    if not axes or any(s is None for s in specs):
        return False
    grid = specs[0].get_gridspec()  # type: ignore[union-attr]
    if any(s.get_gridspec() is not grid or len(s.rowspan) != 1 or len(s.colspan) != 1  # type: ignore[union-attr]
           for s in specs) or grid.get_width_ratios() != [1] * grid.ncols \
            or grid.get_height_ratios() != [1] * grid.nrows:
        return False
    legends = list(fig.legends)
    if len(legends) > 1:  # (the callers' figure legends are below the axes, 'outside lower center')
        return False
    texts = [t for t in fig.texts if t.get_text()]
    suptitle = fig.get_suptitle()
    if len(texts) > (1 if suptitle else 0):
        return False
    rc = mpl.rcParams
    dpi, renderer = fig.dpi, _renderer(fig)
    W, H = fig.get_figwidth() * dpi, fig.get_figheight() * dpi
    w_pad, h_pad = rc["figure.constrained_layout.w_pad"] * dpi, rc["figure.constrained_layout.h_pad"] * dpi
    nrows, ncols = grid.nrows, grid.ncols
    # between neighbours, each side is padded by half the space (a fraction of the figure) when that is larger
    w_in = max(w_pad, rc["figure.constrained_layout.wspace"] / 2 / ncols * W)
    h_in = max(h_pad, rc["figure.constrained_layout.hspace"] / 2 / nrows * H)
    top = bottom = 0.0
    if suptitle:
        top = texts[0].get_window_extent(renderer).height + 2 * h_pad
    if legends:
        bottom = legends[0].get_window_extent(renderer).height + 2 * h_pad
    for _ in range(2):  # the locators' ticks depend on the axes' size: measure again at the new positions
        deco = [_decorations(fig, ax, ax.get_position().width * W, ax.get_position().height * H) for ax in axes]
        if any(d is None for d in deco):
            return False
        left, right = np.zeros(ncols), np.zeros(ncols)
        above, below = np.zeros(nrows), np.zeros(nrows)
        for spec, d in zip(specs, deco, strict=True):
            assert d is not None and spec is not None
            row, col = spec.rowspan.start, spec.colspan.start
            left[col], right[col] = max(left[col], d["left"]), max(right[col], d["right"])
            above[row], below[row] = max(above[row], d["top"]), max(below[row], d["bottom"])
        pad_x = np.full((ncols, 2), w_in)
        pad_x[0, 0] = pad_x[-1, 1] = w_pad
        pad_y = np.full((nrows, 2), h_in)  # (top, bottom) of each row
        pad_y[0, 0] = pad_y[-1, 1] = h_pad
        width = (W - (left + right + pad_x.sum(axis=1)).sum()) / ncols
        height = (H - top - bottom - (above + below + pad_y.sum(axis=1)).sum()) / nrows
        if width <= 0 or height <= 0:
            return False
        x0 = np.cumsum(pad_x[:, 0] + left) + np.r_[0.0, np.cumsum(width + right + pad_x[:, 1])[:-1]]
        y_top = top + np.cumsum(pad_y[:, 0] + above) + np.r_[0.0, np.cumsum(height + below + pad_y[:, 1])[:-1]]
        for ax, spec in zip(axes, specs, strict=True):
            assert spec is not None
            row, col = spec.rowspan.start, spec.colspan.start
            ax.set_position((x0[col] / W, 1.0 - (y_top[row] + height) / H, width / W, height / H))
    if suptitle:
        texts[0].set_y(1.0 - h_pad / H)
    for ax in axes:
        if ax.get_title(loc="center") == "" and (ax.get_title(loc="left") or ax.get_title(loc="right")):
            # nothing above the frames (checked above), so the titles stay where they are; a title's automatic
            # position measures the y axis of the axes and of each inset once per title and draw
            ax.set_title("", y=1.0)
    return True


def _style_handles(*, measured: bool = False, reference: str = "reference", system: str = "system") -> list:
    handles: list = [
        Line2D([], [], color=_REF_COLOR, linestyle="--", linewidth=1.2, label=reference),
        Line2D([], [], color="0.3", linestyle="-", linewidth=1.4, label=system),
    ]
    if measured:
        handles.append(
            Line2D(
                [], [], color="0.3", linestyle="none", marker=".", markersize=3, alpha=0.5, label="measured"
            )
        )
    return handles


def _fig_legend(fig: Figure, *, handles: list | None = None, ax: Axes | None = None, ncols: int = 4) -> None:
    """One legend for the whole figure, below the axes (clear of the data and of the suptitle)."""
    if handles is None:
        source = ax if ax is not None else fig.axes[0]
        handles, _ = source.get_legend_handles_labels()
    if handles:
        fig.legend(
            handles=handles, loc="outside lower center", ncols=max(1, min(ncols, len(handles))), frameon=False
        )


def _measured_differs(df: pd.DataFrame) -> np.ndarray | None:
    y, ym = _col(df, "y"), _col(df, "y_meas")
    if y is None or ym is None:
        return None
    diff = np.abs(ym - y)
    finite = diff[np.isfinite(diff)]
    if finite.size == 0:
        return None
    scale = float(np.nanmax(np.abs(y[np.isfinite(y)]))) if np.isfinite(y).any() else 1.0
    return ym if float(finite.max()) > 1e-9 * (1.0 + scale) else None


def _windows_for(
    series: Mapping[str, pd.DataFrame], insets: Sequence[tuple[float, float]] | None
) -> list[tuple[float, float]]:
    if insets is None:
        return auto_inset_windows(series)
    out = []
    for window in insets:
        lo, hi = float(window[0]), float(window[1])
        if not hi > lo:
            raise ParameterError(f"inset window must have t1 > t0, got ({lo}, {hi})")
        out.append((lo, hi))
    return out


# ----------------------------------------------------------------------------------------------------
# time-series figures


@_styled
def plot_responses(
    series: Mapping[str, pd.DataFrame],
    path: str | os.PathLike[str],
    *,
    title: str = "",
    insets: Sequence[tuple[float, float]] | None = None,
) -> Path:
    """Figs. 5, 8, 12: one row per controller; left the output y against the dashed y_ref, right the input u.

    ``y_meas`` is drawn as faint points where it differs from ``y``. ``insets`` lists zoom windows (t0, t1);
    None chooses them with :func:`auto_inset_windows`. Every window gets an inset in each panel.
    """
    _check_series(series)
    windows = _windows_for(series, insets)
    colors = controller_colors(series)
    n = len(series)
    any_meas = any(_measured_differs(df) is not None for df in series.values())
    fig = _new_figure(12.0, 1.0 + 2.3 * n)
    axes = fig.subplots(n, 2, sharex=True, sharey="col", squeeze=False)
    panel_points: list[list[list[tuple[np.ndarray, np.ndarray]]]] = []
    for row, (label, df) in enumerate(series.items()):
        t = _time(df, label)
        color = colors[label]
        ax_y, ax_u = axes[row]
        pts_y: list[tuple[np.ndarray, np.ndarray]] = []
        pts_u: list[tuple[np.ndarray, np.ndarray]] = []
        ym = _measured_differs(df)
        if ym is not None:
            td, yd = _envelope(ax_y, t, ym)
            ax_y.plot(td, yd, linestyle="none", marker=".", markersize=1.5, color=color, alpha=0.25, zorder=1)
        for name, style in (
            ("y", {"color": color, "zorder": 2}),
            ("y_ref", {"color": _REF_COLOR, "ls": "--"}),
        ):
            arr = _col(df, name)
            if arr is not None:
                pts_y.append(_envelope(ax_y, t, arr))
                ax_y.plot(*pts_y[-1], linewidth=1.2 if name == "y_ref" else 1.4, **style)
        u = _col(df, "u")
        if u is not None:
            pts_u.append(_envelope(ax_u, t, u))
            ax_u.plot(*pts_u[-1], color=color, linewidth=1.1)
        ax_y.set_ylabel(r"$\omega_1$ [rad/s]")
        ax_u.set_ylabel(r"$u$ [V]")
        ax_y.set_title(display_label(label), loc="left", color=color, fontweight="bold")
        panel_points.append([pts_y, pts_u])
    for ax in axes[-1]:
        ax.set_xlabel("time $t$ [s]")
    t_all = np.concatenate([_time(df, lab) for lab, df in series.items()])
    axes[0, 0].set_xlim(*_span(t_all))
    axes[0, 0].set_title("output tracking", loc="right", color="0.3")
    axes[0, 1].set_title("control input", loc="right", color="0.3")
    for row, (label, df) in enumerate(series.items()):
        t = _time(df, label)
        color = colors[label]

        def draw_y(
            ax: Axes, w: tuple[float, float], t: np.ndarray = t, df: pd.DataFrame = df, c: str = color
        ):
            return [
                _line(ax, t, _col(df, "y"), w, color=c, linewidth=1.2),
                _line(ax, t, _col(df, "y_ref"), w, color=_REF_COLOR, ls="--", linewidth=1.0),
            ]

        def draw_u(
            ax: Axes, w: tuple[float, float], t: np.ndarray = t, df: pd.DataFrame = df, c: str = color
        ):
            return [_line(ax, t, _col(df, "u"), w, color=c, linewidth=1.0)]

        _add_insets(axes[row, 0], windows, draw_y, panel_points[row][0])
        _add_insets(axes[row, 1], windows, draw_u, panel_points[row][1])
    _fig_legend(
        fig,
        handles=_style_handles(
            measured=any_meas, reference="reference $y^*$", system="system variable (colour: controller)"
        ),
    )
    if title:
        fig.suptitle(title)
    return _save(fig, path, placed=True)


def _same_reference(series: Mapping[str, pd.DataFrame]) -> bool:
    refs = [_col(df, "y_ref") for df in series.values()]
    refs_ok = [r for r in refs if r is not None]
    if len(refs_ok) <= 1:
        return True
    first = refs_ok[0]
    return all(r.shape == first.shape and np.allclose(r, first, equal_nan=True) for r in refs_ok[1:])


@_styled
def plot_tracking(
    series: Mapping[str, pd.DataFrame],
    path: str | os.PathLike[str],
    *,
    title: str = "",
    insets: Sequence[tuple[float, float]] | None = None,
) -> Path:
    """Output tracking of all controllers overlaid in one axes (dashed reference), with zoomed insets."""
    _check_series(series)
    windows = _windows_for(series, insets)
    colors = controller_colors(series)
    one_ref = _same_reference(series)
    fig = _new_figure(10.0, 5.0)
    ax = fig.add_subplot()
    points: list[tuple[np.ndarray, np.ndarray]] = []
    ref_drawn = False
    for label, df in series.items():
        t = _time(df, label)
        y, ref = _col(df, "y"), _col(df, "y_ref")
        if ref is not None and (not one_ref or not ref_drawn):
            points.append(_envelope(ax, t, ref))
            ax.plot(
                *points[-1],
                ls="--",
                linewidth=1.2,
                color=_REF_COLOR if one_ref else colors[label],
                label="reference $y^*$" if one_ref else None,
                zorder=3,
            )
            ref_drawn = True
        if y is not None:
            points.append(_envelope(ax, t, y))
            ax.plot(*points[-1], color=colors[label], label=display_label(label), linewidth=1.3)

    def draw(inset: Axes, w: tuple[float, float]) -> list[np.ndarray | None]:
        vals: list[np.ndarray | None] = []
        drawn = False
        for label, df in series.items():
            t = _time(df, label)
            if not one_ref or not drawn:
                vals.append(
                    _line(
                        inset,
                        t,
                        _col(df, "y_ref"),
                        w,
                        ls="--",
                        linewidth=1.0,
                        color=_REF_COLOR if one_ref else colors[label],
                        zorder=3,
                    )
                )
                drawn = True
            vals.append(_line(inset, t, _col(df, "y"), w, color=colors[label], linewidth=1.1))
        return vals

    return _finish_overlay(fig, ax, series, windows, draw, points, ylabel=r"speed $\omega_1$ [rad/s]", title=title,
                           path=path)


@_styled
def plot_inputs(
    series: Mapping[str, pd.DataFrame],
    path: str | os.PathLike[str],
    *,
    title: str = "",
    insets: Sequence[tuple[float, float]] | None = None,
) -> Path:
    """Control inputs u of all controllers overlaid in one axes, with zoomed insets."""
    _check_series(series)
    windows = _windows_for(series, insets)
    colors = controller_colors(series)
    fig = _new_figure(10.0, 5.0)
    ax = fig.add_subplot()
    points: list[tuple[np.ndarray, np.ndarray]] = []
    for label, df in series.items():
        u = _col(df, "u")
        if u is not None:
            points.append(_envelope(ax, _time(df, label), u))
            ax.plot(*points[-1], color=colors[label], label=display_label(label), linewidth=1.1, alpha=0.9)

    def draw(inset: Axes, w: tuple[float, float]) -> list[np.ndarray | None]:
        return [
            _line(inset, _time(df, label), _col(df, "u"), w, color=colors[label], linewidth=1.0)
            for label, df in series.items()
        ]

    return _finish_overlay(fig, ax, series, windows, draw, points, ylabel="input voltage $u$ [V]", title=title,
                           path=path)

#: Keys of the ``limits`` mapping of :func:`plot_limits` (None or absent: no such limit).
LIMIT_KEYS = ("u_min", "u_max", "input_rate_max", "current_max", "speed_min", "speed_max")
_LIMIT_COLOR = "#b2182b"


@_styled
def plot_limits(
    series: Mapping[str, pd.DataFrame],
    path: str | os.PathLike[str],
    *,
    limits: Mapping[str, float | None],
    title: str = "",
) -> Path:
    """Operating limits (docs/constraints.md): speed, armature current, input voltage and input rate du/Ts of all
    controllers overlaid, every limit of ``limits`` (keys ``LIMIT_KEYS``) drawn as a dash-dotted line; the current
    limit is drawn at +-current_max (the plant does not enforce it, so a violation shows)."""
    _check_series(series)
    unknown = set(limits) - set(LIMIT_KEYS)
    if unknown:
        raise ParameterError(f"plot_limits: unknown limit keys {sorted(unknown)}; allowed: {', '.join(LIMIT_KEYS)}")
    colors = controller_colors(series)
    fig = _new_figure(10.0, 9.0)
    axes = fig.subplots(4, 1, sharex=True, squeeze=False)[:, 0]
    rows = (("y", r"speed $\omega_1$ [rad/s]", ("speed_min", "speed_max"), 1.0),
            ("current", "current $i$ [A]", ("current_max",), -1.0),
            ("u", "input $u$ [V]", ("u_min", "u_max"), 1.0),
            ("du", r"input rate $\Delta u / T_s$ [V/s]", ("input_rate_max",), -1.0))
    for ax, (name, ylabel, keys, _) in zip(axes, rows, strict=True):
        for label, df in series.items():
            t = _time(df, label)
            if name == "du":
                u = _col(df, "u")
                if u is None or t.size < 2:
                    continue
                arr: np.ndarray | None = np.diff(u) / np.diff(t)
                t = t[1:]
            else:
                arr = _col(df, name)
            if arr is None:
                continue
            ax.plot(*minmax_decimate(t, arr), color=colors[label], linewidth=1.0, label=display_label(label))
            if name == "y":
                ref = _col(df, "y_ref")
                if ref is not None and label == next(iter(series)):
                    ax.plot(*minmax_decimate(t, ref), color=_REF_COLOR, ls="--", linewidth=1.0, label="reference")
        for key in keys:
            value = limits.get(key)
            if value is None:
                continue
            values = (value,) if key in ("u_min", "u_max", "speed_min", "speed_max") else (value, -value)
            for v in values:
                ax.axhline(float(v), color=_LIMIT_COLOR, ls="-.", linewidth=1.0, zorder=4)
        ax.set_ylabel(ylabel)
    t_all = np.concatenate([_time(df, lab) for lab, df in series.items()])
    axes[0].set_xlim(*_span(t_all))
    axes[-1].set_xlabel("time $t$ [s]")
    handles, labels = axes[0].get_legend_handles_labels()
    handles.append(Line2D([], [], color=_LIMIT_COLOR, ls="-.", linewidth=1.0))
    labels.append("limit")
    fig.legend(handles, labels, loc="outside lower center", ncols=min(7, len(labels)), frameon=False)
    if title:
        fig.suptitle(title)
    return _save(fig, path, placed=True)


def _finish_overlay(fig: Figure, ax: Axes, series: Mapping[str, pd.DataFrame], windows: Sequence[tuple[float, float]],
                    draw: Callable[[Axes, tuple[float, float]], list[np.ndarray | None]],
                    points: list[tuple[np.ndarray, np.ndarray]], *, ylabel: str, title: str,
                    path: str | os.PathLike[str]) -> Path:
    """Axis limits and labels, insets, legend and title of an all-controllers overlay (tracking, inputs)."""
    t_all = np.concatenate([_time(df, lab) for lab, df in series.items()])
    ax.set_xlim(*_span(t_all))
    ax.set_xlabel("time $t$ [s]")
    ax.set_ylabel(ylabel)
    _add_insets(ax, windows, draw, points)
    _fig_legend(fig, ax=ax, ncols=6)
    if title:
        fig.suptitle(title)
    return _save(fig, path, placed=True)


@_styled
def plot_disturbance_estimates(
    series: Mapping[str, pd.DataFrame],
    path: str | os.PathLike[str],
    *,
    title: str = "",
    insets: Sequence[tuple[float, float]] | None = None,
) -> Path | None:
    """Figs. 6, 10, 15: per controller with an estimate, the true tau_load (dashed) and tau_hat (solid).

    Each panel gets an inset on the largest estimation error (usually the initial transient or a load step),
    or on the given ``insets`` windows. Controllers whose tau_hat is all NaN are left out; if none has an
    estimate nothing is written and None is returned.
    """
    _check_series(series)
    chosen = {label: df for label, df in series.items() if _col(df, "tau_hat") is not None}
    if not chosen:
        return None
    fixed = _windows_for(chosen, insets) if insets is not None else None
    colors = controller_colors(series)
    n = len(chosen)
    fig = _new_figure(10.0, 0.9 + 2.6 * n)
    axes = fig.subplots(n, 1, sharex=True, sharey=True, squeeze=False)[:, 0]
    for k, (ax, (label, df)) in enumerate(zip(axes, chosen.items(), strict=True)):
        t = _time(df, label)
        tau, tau_hat = _col(df, "tau_load"), _col(df, "tau_hat")
        points = []
        if tau is not None:
            points.append(_envelope(ax, t, tau))
            ax.plot(*points[-1], color=_REF_COLOR, ls="--", linewidth=0.9, alpha=0.85, zorder=2)
        if tau_hat is not None:
            points.append(_envelope(ax, t, tau_hat))
            ax.plot(*points[-1], color=colors[label], linewidth=1.6, zorder=3)
        ax.set_ylabel(r"$\tau_L$ [N m]")
        ax.set_title(
            f"({chr(ord('a') + k)}) {display_label(label)}",
            loc="left",
            color=colors[label],
            fontweight="bold",
        )
        ax.set_xlim(*_span(t))
        if fixed is not None:
            windows = fixed
        else:
            err = _abs_err(tau, tau_hat)
            windows = [] if err is None else [_transient_window(t, err, int(np.nanargmax(err)))]

        def draw(
            inset: Axes,
            w: tuple[float, float],
            t: np.ndarray = t,
            df: pd.DataFrame = df,
            c: str = colors[label],
        ) -> list[np.ndarray | None]:
            return [
                _line(
                    inset, t, _col(df, "tau_load"), w, color=_REF_COLOR, ls="--", linewidth=0.8, zorder=2
                ),
                _line(inset, t, _col(df, "tau_hat"), w, color=c, linewidth=1.3, zorder=3),
            ]

        ax.autoscale_view()
        _add_insets(ax, windows, draw, points)
    axes[-1].set_xlabel("time $t$ [s]")
    _fig_legend(
        fig,
        handles=_style_handles(
            reference=r"true load torque $\tau_L$", system=r"estimate $\hat\tau_L$ (colour: controller)"
        ),
    )
    if title:
        fig.suptitle(title)
    return _save(fig, path, placed=True)


# ----------------------------------------------------------------------------------------------------
# metric figures


def _check_metrics(metrics: pd.DataFrame, cols: Sequence[str]) -> list[str]:
    if "label" not in metrics.columns:
        raise ParameterError(f"metrics has no column 'label' (columns: {list(metrics.columns)})")
    missing = [c for c in cols if c not in metrics.columns]
    if missing:
        raise ParameterError(f"metrics lacks column(s) {missing}; available: {list(metrics.columns)}")
    if metrics.empty:
        raise ParameterError("metrics is empty: need at least one row")
    return list(cols)


def _label_means(metrics: pd.DataFrame, cols: Sequence[str]) -> pd.DataFrame:
    """Per-label mean over seeds (NaN ignored), labels in order of first appearance."""
    values = metrics[list(cols)].apply(pd.to_numeric, errors="coerce").astype(float)
    values.index = metrics["label"].astype(str).to_numpy()
    values.index.name = "label"
    return values.groupby(level=0, sort=False).mean()


def normalise_metrics(metrics: pd.DataFrame, cols: Sequence[str] = DEFAULT_METRICS) -> pd.DataFrame:
    """Eq. (84): m_ij / max_k m_kj per metric j over the controllers k; lower is better, the worst is 1.

    With several seeds per label the per-label mean is normalised. Returns a DataFrame indexed by label (in
    order of first appearance) with one column per metric. A metric that is 0 for every controller maps to 0
    (all equally good); a metric with no finite value stays NaN.
    """
    cols = _check_metrics(metrics, cols)
    means = _label_means(metrics, cols)
    out = means.copy()
    for col in cols:
        values = means[col].to_numpy(dtype=float)
        finite = values[np.isfinite(values)]
        if finite.size == 0:
            continue
        peak = float(np.abs(finite).max())
        out[col] = values / peak if peak > 0 else np.where(np.isfinite(values), 0.0, np.nan)
    return out


def _usable_cols(table: pd.DataFrame, cols: Sequence[str]) -> list[str]:
    return [
        c for c in cols if np.isfinite(pd.to_numeric(table[c], errors="coerce").to_numpy(dtype=float)).any()
    ]


def _fmt(value: float) -> str:
    if not np.isfinite(value):
        return "n/a"
    if value == 0:
        return "0"
    if abs(value) >= 1e5 or abs(value) < 0.01:
        return f"{value:.3g}"
    if abs(value) >= 100:
        return f"{value:.0f}"
    return f"{value:.3f}" if abs(value) < 1 else f"{value:.2f}"


@_styled
def plot_radar(
    metrics: pd.DataFrame,
    path: str | os.PathLike[str],
    *,
    metrics_cols: Sequence[str] = DEFAULT_METRICS,
    title: str = "",
) -> Path:
    """Figs. 4, 9, 13: radar chart of the (84)-normalised metrics, one polygon per controller."""
    norm = normalise_metrics(metrics, metrics_cols)
    cols = _usable_cols(norm, metrics_cols)
    if len(cols) < 3:
        raise ParameterError(f"a radar chart needs at least 3 metrics with finite values, got {cols}")
    colors = controller_colors(norm.index)
    angles = np.linspace(0.0, 2.0 * np.pi, len(cols), endpoint=False)
    closed = np.append(angles, angles[0])
    fig = _new_figure(6.8, 5.6)
    ax = cast(PolarAxes, fig.add_subplot(projection="polar"))
    ax.set_theta_offset(np.pi / 2)
    ax.set_theta_direction(-1)
    for label, row in norm.iterrows():
        vals = row[cols].to_numpy(dtype=float)
        vals = np.append(vals, vals[0])
        color = colors[str(label)]
        ax.plot(
            closed,
            vals,
            color=color,
            linewidth=1.6,
            marker="o",
            markersize=3.5,
            label=display_label(str(label)),
        )
        ax.fill(closed, np.nan_to_num(vals), color=color, alpha=0.08)
    ax.set_xticks(angles)
    ax.set_xticklabels([_metric_label(c, unit=False) for c in cols], fontsize=9)
    ax.tick_params(axis="x", pad=8)
    ax.set_ylim(0.0, 1.05)
    ax.set_yticks([0.25, 0.5, 0.75, 1.0])
    ax.set_yticklabels(["0.25", "0.5", "0.75", "1"], fontsize=7, color="0.4")
    ax.set_rlabel_position(180.0 / len(cols))
    fig.legend(loc="outside right center", frameon=False)
    heading = "normalised metrics (84), lower is better"
    fig.suptitle(f"{title}\n{heading}" if title else heading)
    return _save(fig, path)


@_styled
def plot_normalised_bars(
    metrics: pd.DataFrame,
    path: str | os.PathLike[str],
    *,
    metrics_cols: Sequence[str] = DEFAULT_METRICS,
    title: str = "",
) -> Path:
    """Figs. 7, 11, 14: grouped bars of the (84)-normalised metrics, each bar annotated with its raw value."""
    norm = normalise_metrics(metrics, metrics_cols)
    cols = _usable_cols(norm, metrics_cols)
    if not cols:
        raise ParameterError(f"no metric among {list(metrics_cols)} has a finite value")
    raw = _label_means(metrics, cols)
    labels = [str(lab) for lab in norm.index]
    colors = controller_colors(labels)
    n = len(labels)
    width = 0.8 / n
    x = np.arange(len(cols), dtype=float)
    fig = _new_figure(min(max(6.5, 1.5 + 0.32 * n * len(cols)), 14.0), 4.6)
    ax = fig.add_subplot()
    fontsize = 7 if n <= 4 else 6
    for i, label in enumerate(labels):
        pos = x - 0.4 + width * (i + 0.5)
        vals = norm.loc[label, cols].to_numpy(dtype=float)
        ax.bar(
            pos,
            np.nan_to_num(vals),
            width=width * 0.92,
            color=colors[label],
            label=display_label(label),
            zorder=2,
        )
        for p, v, r in zip(pos, vals, raw.loc[label, cols].to_numpy(dtype=float), strict=True):
            if np.isfinite(v):
                ax.text(
                    p,
                    v + 0.02,
                    _fmt(r),
                    rotation=90,
                    ha="center",
                    va="bottom",
                    fontsize=fontsize,
                    color="0.2",
                )
    ax.set_xticks(x)
    ax.set_xticklabels([_metric_label(c, unit=False) for c in cols])
    ax.set_ylabel(r"normalised value $\bar m_{ij}$ (84)")
    ax.set_ylim(0.0, 1.38)
    ax.set_yticks(np.linspace(0.0, 1.0, 6))
    ax.grid(True, axis="y", alpha=0.3)
    ax.grid(False, axis="x")
    ax.axhline(1.0, color="0.5", linewidth=0.7, zorder=1)
    ax.text(
        1.0,
        1.0,
        "bar labels: raw values ",
        transform=ax.transAxes,
        ha="right",
        va="bottom",
        fontsize=7,
        color="0.4",
    )
    _fig_legend(fig, ax=ax, ncols=6)
    heading = "normalised performance comparison, lower is better"
    fig.suptitle(f"{title}: {heading}" if title else heading)
    return _save(fig, path)


def _grid(n: int, max_cols: int = 3) -> tuple[int, int]:
    ncols = min(n, max_cols)
    return math.ceil(n / ncols), ncols


@_styled
def plot_order_sweep(sweep: pd.DataFrame, path: str | os.PathLike[str], *, title: str = "") -> Path:
    """Fig. 3: RMSE, MAE, e_max and STD of the load-torque estimate against the polynomial order p.

    ``sweep`` has columns ``order`` and the four ``*_tau`` metrics, optionally ``variant`` (one curve each).
    Several rows per (variant, order), e.g. seeds, are averaged.
    """
    if "order" not in sweep.columns:
        raise ParameterError(f"sweep has no column 'order' (columns: {list(sweep.columns)})")
    cols = [c for c in ESTIMATION_METRICS if c in sweep.columns]
    if not cols:
        raise ParameterError(f"sweep has none of the columns {list(ESTIMATION_METRICS)}")
    if sweep.empty:
        raise ParameterError("sweep is empty: need at least one row")
    data = sweep.copy()
    data["variant"] = data["variant"].astype(str) if "variant" in data.columns else ""
    variants = list(dict.fromkeys(data["variant"]))
    colors = controller_colors(variants)
    if variants == [""]:
        colors[""] = "#d62728"
    fig = _new_figure(9.0, 6.0)
    axes = fig.subplots(2, 2, sharex=True, squeeze=False).ravel()
    markers = ("o", "s", "^", "D", "v", "P", "X")
    for ax, col in zip(axes, cols, strict=False):
        for k, variant in enumerate(variants):
            sub = data[data["variant"] == variant]
            grouped = sub.groupby("order", sort=True)[col].mean()
            ax.plot(
                grouped.index.to_numpy(dtype=float),
                grouped.to_numpy(dtype=float),
                marker=markers[k % 7],
                color=colors[variant],
                label=variant or None,
                markersize=5,
            )
        ax.set_ylabel(_metric_label(col))
        ax.set_title(_metric_label(col, unit=False), loc="left")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    for ax in axes[len(cols) :]:
        ax.set_visible(False)
    for ax in axes[-2:]:
        ax.set_xlabel("polynomial order $p$")
        ax.xaxis.set_tick_params(labelbottom=True)
    if variants != [""]:
        _fig_legend(fig, ax=axes[0], ncols=6)
    heading = "polynomial-order sensitivity of the disturbance estimate"
    fig.suptitle(f"{title}: {heading}" if title else heading)
    return _save(fig, path, placed=True)


@_styled
def plot_seed_spread(
    metrics: pd.DataFrame,
    path: str | os.PathLike[str],
    *,
    metrics_cols: Sequence[str] = DEFAULT_METRICS,
    title: str = "",
) -> Path:
    """Spread of each metric over seeds per controller: box plots with the seeds as jittered points."""
    cols = _usable_cols(metrics, _check_metrics(metrics, metrics_cols))
    if not cols:
        raise ParameterError(f"no metric among {list(metrics_cols)} has a finite value")
    labels = list(dict.fromkeys(metrics["label"].astype(str)))
    colors = controller_colors(labels)
    nrows, ncols = _grid(len(cols))
    fig = _new_figure(max(7.0, 0.6 * len(labels) * ncols + 1.5 * ncols), 0.8 + 2.9 * nrows)
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    rng = np.random.default_rng(0)
    lab = metrics["label"].astype(str).to_numpy()
    for ax, col in zip(axes, cols, strict=False):
        values = pd.to_numeric(metrics[col], errors="coerce").to_numpy(dtype=float)
        groups, positions = [], []
        for i, label in enumerate(labels):
            vals = values[(lab == label) & np.isfinite(values)]
            if vals.size:
                groups.append(vals)
                positions.append(i)
        if groups:
            boxes = ax.boxplot(
                groups,
                positions=positions,
                widths=0.55,
                patch_artist=True,
                showfliers=False,
                medianprops={"color": "black", "linewidth": 1.0},
            )
            for patch, i in zip(boxes["boxes"], positions, strict=True):
                patch.set_facecolor(colors[labels[i]])
                patch.set_alpha(0.3)
            for vals, i in zip(groups, positions, strict=True):
                jitter = rng.uniform(-0.16, 0.16, vals.size)
                ax.plot(
                    i + jitter,
                    vals,
                    linestyle="none",
                    marker="o",
                    markersize=3.5,
                    alpha=0.8,
                    color=colors[labels[i]],
                    markeredgecolor="white",
                    markeredgewidth=0.4,
                )
        ax.set_xticks(range(len(labels)))
        ax.set_xticklabels([display_label(x) for x in labels], rotation=30 if len(labels) > 4 else 0)
        ax.set_xlim(-0.6, len(labels) - 0.4)
        ax.set_ylabel(_metric_label(col))
        ax.set_title(_metric_label(col, unit=False), loc="left")
        ax.grid(False, axis="x")
    for ax in axes[len(cols) :]:
        ax.set_visible(False)
    n_seeds = metrics.groupby("label")["seed"].nunique().max() if "seed" in metrics.columns else 1
    heading = f"spread over seeds (up to {n_seeds} per controller)"
    fig.suptitle(f"{title}: {heading}" if title else heading)
    return _save(fig, path)


@_styled
def plot_metric_grid(
    table: pd.DataFrame,
    path: str | os.PathLike[str],
    *,
    x: str,
    metrics_cols: Sequence[str] = DEFAULT_METRICS,
    hue: str | None = "label",
    title: str = "",
    xlabel: str | None = None,
    nominal: float | None = None,
) -> Path:
    """Each metric against a swept parameter ``x``: one subplot per metric, one line per ``hue`` value.

    Rows repeated for one (hue, x) pair (seeds) are averaged; their min-max range is shaded. The x axis is
    logarithmic when x is positive and spans more than two decades; a non-numeric x is treated as categories.
    ``nominal`` draws a dotted vertical line at that x (e.g. the nominal parameter value).
    """
    if x not in table.columns:
        raise ParameterError(f"table has no column {x!r} (columns: {list(table.columns)})")
    missing = [c for c in metrics_cols if c not in table.columns]
    if missing:
        raise ParameterError(f"table lacks metric column(s) {missing}; available: {list(table.columns)}")
    if table.empty:
        raise ParameterError("table is empty: need at least one row")
    cols = _usable_cols(table, metrics_cols)
    if not cols:
        raise ParameterError(f"no metric among {list(metrics_cols)} has a finite value")
    data = table.copy()
    use_hue = hue is not None and hue in data.columns
    data["_hue"] = data[hue].astype(str) if use_hue and hue is not None else ""
    numeric_x = pd.api.types.is_numeric_dtype(data[x])
    categories: list[str] = []
    if numeric_x:
        data["_x"] = data[x].astype(float)
    else:
        categories = list(dict.fromkeys(data[x].astype(str)))
        data["_x"] = data[x].astype(str).map({c: float(i) for i, c in enumerate(categories)})
    xs = data["_x"].to_numpy(dtype=float)
    xs = xs[np.isfinite(xs)]
    log_x = bool(numeric_x and xs.size and xs.min() > 0 and xs.max() / xs.min() > 100.0)
    hues = list(dict.fromkeys(data["_hue"]))
    colors = controller_colors(hues)
    if hues == [""]:
        colors[""] = "#1f77b4"
    nrows, ncols = _grid(len(cols))
    fig = _new_figure(3.7 * ncols + 0.6, 0.9 + 2.9 * nrows)
    axes = fig.subplots(nrows, ncols, sharex=True, squeeze=False).ravel()
    for ax, col in zip(axes, cols, strict=False):
        for h in hues:
            sub = data[data["_hue"] == h]
            grouped = pd.to_numeric(sub[col], errors="coerce").groupby(sub["_x"], sort=True)
            mean, lo, hi, count = grouped.mean(), grouped.min(), grouped.max(), grouped.count()
            xv = mean.index.to_numpy(dtype=float)
            ax.plot(
                xv,
                mean.to_numpy(dtype=float),
                marker="o",
                markersize=4,
                color=colors[h],
                label=display_label(h) if h else None,
            )
            if (count > 1).any():
                ax.fill_between(
                    xv,
                    lo.to_numpy(dtype=float),
                    hi.to_numpy(dtype=float),
                    color=colors[h],
                    alpha=0.15,
                    linewidth=0,
                )
        if nominal is not None:
            ax.axvline(nominal, color="0.4", linestyle=":", linewidth=1.0)
        if log_x:
            ax.set_xscale("log")
        ax.set_ylabel(_metric_label(col))
        ax.set_title(_metric_label(col, unit=False), loc="left")
    if categories:
        for ax in axes:
            ax.set_xticks(range(len(categories)))
            ax.set_xticklabels(categories, rotation=30 if len(categories) > 4 else 0)
    for ax in axes[len(cols) :]:
        ax.set_visible(False)
    last_row = axes[max(len(cols) - ncols, 0) : len(cols)]
    for ax in last_row:
        ax.set_xlabel(xlabel or x)
        ax.xaxis.set_tick_params(labelbottom=True)
    if hues != [""]:
        _fig_legend(fig, ax=axes[0], ncols=6)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def plot_sensitivity(
    table: pd.DataFrame,
    path: str | os.PathLike[str],
    *,
    x: str,
    metrics_cols: Sequence[str] = DEFAULT_METRICS,
    hue: str | None = "label",
    title: str = "",
    xlabel: str | None = None,
    nominal: float | None = 0.0,
) -> Path:
    """Robustness study: each metric against a parameter error ``x`` (a dotted line marks the nominal model).

    The figure of :func:`plot_metric_grid`; ``nominal`` defaults to 0 (no parameter error), None hides it.
    """
    return plot_metric_grid(
        table, path, x=x, metrics_cols=metrics_cols, hue=hue, title=title, xlabel=xlabel, nominal=nominal
    )


# ----------------------------------------------------------------------------------------------------
# one scenario's figure set


#: The figures of one scenario (:func:`write_scenario_plots`), by name (the file's stem).
SCENARIO_FIGURES: tuple[str, ...] = ("responses", "tracking", "inputs", "disturbance", "limits", "radar", "bars",
                                     "seeds")


def write_scenario_plots(
    series: Mapping[str, pd.DataFrame],
    metrics: pd.DataFrame,
    out_dir: str | os.PathLike[str],
    *,
    title: str = "",
    limits: Mapping[str, float | None] | None = None,
    figures: Sequence[str] | None = None,
) -> list[Path]:
    """All figures of one scenario (or only those named in ``figures``, of :data:`SCENARIO_FIGURES`) into
    ``out_dir``; returns the written paths.

    responses.png, tracking.png, inputs.png, disturbance.png (only if some controller estimates the load),
    limits.png (when ``limits`` is given, :func:`plot_limits`), radar.png, bars.png, and seeds.png when some
    label has metrics for more than one seed. ``series`` is not used by radar, bars and seeds.
    """
    wanted = SCENARIO_FIGURES if figures is None else tuple(figures)
    unknown = [name for name in wanted if name not in SCENARIO_FIGURES]
    if unknown:
        raise ParameterError(f"figures: unknown figure {unknown[0]!r}; allowed: {', '.join(SCENARIO_FIGURES)}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    drawn: dict[str, Callable[[], Path | None]] = {
        "responses": lambda: plot_responses(series, out / "responses.png", title=title),
        "tracking": lambda: plot_tracking(series, out / "tracking.png", title=title),
        "inputs": lambda: plot_inputs(series, out / "inputs.png", title=title),
        "disturbance": lambda: plot_disturbance_estimates(series, out / "disturbance.png", title=title),
        "limits": lambda: None if limits is None else plot_limits(series, out / "limits.png", limits=limits,
                                                                  title=title),
    }
    for name in SCENARIO_FIGURES[:5]:
        if name in wanted:
            path = drawn[name]()
            if path is not None:
                paths.append(path)
    if not {"radar", "bars", "seeds"} & set(wanted):
        return paths
    cols = [c for c in DEFAULT_METRICS if c in metrics.columns]
    usable = _usable_cols(metrics, cols)
    if len(usable) >= 3 and "radar" in wanted:
        paths.append(plot_radar(metrics, out / "radar.png", metrics_cols=usable, title=title))
    if usable:
        if "bars" in wanted:
            paths.append(plot_normalised_bars(metrics, out / "bars.png", metrics_cols=usable, title=title))
        several = "seed" in metrics.columns and (metrics.groupby("label")["seed"].nunique() > 1).any()
        if several and "seeds" in wanted:
            paths.append(plot_seed_spread(metrics, out / "seeds.png", metrics_cols=usable, title=title))
    return paths
