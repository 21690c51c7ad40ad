"""Files of ``motorbench analyze``: margins.csv, poles.csv, Bode and sensitivity plots (analysis.py's numbers).

Layout of ``<out>/<scenario>-analysis/`` (``run_analysis``)::

    margins.csv      one row per controller (and per grid point, swept keys first): analysis.ANALYSIS_COLUMNS
    poles.csv        one row per closed-loop pole (z-plane, and s = ln z / Ts as natural frequency and damping)
    bode.png         |L| and arg L at the speed output, one line per controller, crossovers marked
    sensitivity.png  |S| and |T| at the speed output, Ms and Mt marked
                     (each figure once per ``--format``: .png, .pdf, .svg)
    grid.csv         with a mismatch grid: the margins on every grid point

Every file is written atomically; figures use the Agg canvas only (no pyplot state).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .analysis import (
    ANALYSED_TYPES,
    ANALYSIS_COLUMNS,
    LoopAnalysis,
    LoopModel,
    analyse_grid,
    analyse_scenario,
    frequency_grid,
    loop_response,
    pole_table,
)
from .atomic import atomic_write_text, replace_folder
from .errors import ConfigError
from .figure_files import save_figure
from .options import check_formats
from .plots import controller_colors, display_label
from .scenario import Scenario


def _save(fig: Figure, path: Path, formats: Sequence[str]) -> list[Path]:
    return save_figure(fig, path, formats=formats, dpi=150)


def _figure(height: float) -> Figure:
    fig = Figure(figsize=(6.4, height), dpi=150, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _plot_grid(models: Sequence[LoopModel], results: Sequence[LoopAnalysis]) -> np.ndarray:
    """From 1/30 of the lowest crossover (at least 1e-6 of the Nyquist frequency) up to Nyquist: below that,
    loops with several poles at z = 1 (the flat MPC's chain) cannot be evaluated in double precision."""
    full = frequency_grid(models[0].sampling_time, 2000)
    crossovers = [r.values["wgc_out"] for r in results if math.isfinite(r.values["wgc_out"])]
    low = max(full[0], min(crossovers) / 30.0) if crossovers else full[0]
    return np.logspace(math.log10(low), math.log10(full[-1]), 2000)


def plot_bode(models: Sequence[LoopModel], results: Sequence[LoopAnalysis], path: Path, *,
              formats: Sequence[str] = ("png",)) -> list[Path]:
    """Bode plot of L_o for every loop: magnitude (dB) and phase (deg) against frequency (rad/s)."""
    fig = _figure(4.8)
    ax_m, ax_p = fig.subplots(2, 1, sharex=True)
    colors = controller_colors(m.label for m in models)
    omega = _plot_grid(models, results)
    for model, res in zip(models, results, strict=True):
        L = loop_response(model.loop_output, omega)
        color = colors[model.label]
        ax_m.semilogx(omega, 20.0 * np.log10(np.abs(L)), color=color, label=display_label(model.label))
        phase = np.degrees(np.unwrap(np.angle(L)))
        # anchor: the phase at the gain crossover (else at the highest frequency) in (-360, 0]
        wgc = res.values["wgc_out"]
        j = int(np.argmin(np.abs(omega - wgc))) if math.isfinite(wgc) else omega.size - 1
        phase -= 360.0 * math.ceil(phase[j] / 360.0)
        ax_p.semilogx(omega, phase, color=color)
        if math.isfinite(wgc):
            ax_m.axvline(wgc, color=color, linestyle=":", linewidth=0.8)
    ax_m.axhline(0.0, color="black", linewidth=0.6)
    ax_p.axhline(-180.0, color="black", linewidth=0.6)
    ax_m.set_ylabel("|L| (dB)")
    ax_p.set_ylabel("arg L (deg)")
    ax_p.set_xlabel("frequency (rad/s)")
    ax_m.set_title("Loop transfer at the speed measurement (dotted: gain crossover)")
    ax_m.legend(loc="best")
    for ax in (ax_m, ax_p):
        ax.grid(True, alpha=0.3)
    return _save(fig, path, formats)


def plot_sensitivities(models: Sequence[LoopModel], results: Sequence[LoopAnalysis], path: Path, *,
                       formats: Sequence[str] = ("png",)) -> list[Path]:
    """|S| and |T| at the speed output for every loop (dB), with Ms and Mt as markers."""
    fig = _figure(4.8)
    ax_s, ax_t = fig.subplots(2, 1, sharex=True)
    colors = controller_colors(m.label for m in models)
    omega = _plot_grid(models, results)
    for model, res in zip(models, results, strict=True):
        L = loop_response(model.loop_output, omega)
        color = colors[model.label]
        S, T = np.abs(1.0 / (1.0 + L)), np.abs(L / (1.0 + L))
        ax_s.semilogx(omega, 20.0 * np.log10(S), color=color,
                      label=f"{display_label(model.label)} (Ms = {res.values['ms']:.2f})")
        ax_t.semilogx(omega, 20.0 * np.log10(T), color=color,
                      label=f"{display_label(model.label)} (Mt = {res.values['mt']:.2f})")
    ax_s.set_ylabel("|S| (dB)")
    ax_t.set_ylabel("|T| (dB)")
    ax_t.set_xlabel("frequency (rad/s)")
    ax_s.set_title("Sensitivity S = 1/(1+L) and complementary sensitivity T = L/(1+L)")
    for ax in (ax_s, ax_t):
        ax.axhline(0.0, color="black", linewidth=0.6)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=7)
    return _save(fig, path, formats)


def margins_table(results: Sequence[LoopAnalysis]) -> pd.DataFrame:
    return pd.DataFrame([r.record() for r in results], columns=["label", "type", *ANALYSIS_COLUMNS])


def write_analysis(folder: str | os.PathLike[str], models: Sequence[LoopModel], results: Sequence[LoopAnalysis],
                   *, grid: pd.DataFrame | None = None, formats: Sequence[str] = ("png",)) -> list[Path]:
    """Write the layout of the module docstring into ``folder`` (created); returns the files written."""
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    atomic_write_text(out / "margins.csv", margins_table(results).to_csv(index=False, lineterminator="\n"))
    written.append(out / "margins.csv")
    if models:
        poles = pole_table(results, models[0].sampling_time)
        atomic_write_text(out / "poles.csv", poles.to_csv(index=False, lineterminator="\n"))
        written.append(out / "poles.csv")
        written += plot_bode(models, results, out / "bode", formats=formats)
        written += plot_sensitivities(models, results, out / "sensitivity", formats=formats)
    if grid is not None:
        atomic_write_text(out / "grid.csv", grid.to_csv(index=False, lineterminator="\n"))
        written.append(out / "grid.csv")
    return written


def run_analysis(*, scenario: Scenario, out: str | os.PathLike[str], labels: Sequence[str] | None = None,
                 grid: Mapping[str, Sequence[Any]] | None = None, delay: int | None = None,
                 formats: Sequence[str] = ("png",), force: bool = False) -> Path:
    """``motorbench analyze``: the analysis of every analysable controller of ``scenario`` (or ``labels``), and
    with ``grid`` the same numbers on every grid point, into ``<out>/<scenario name>-analysis/``.

    An existing folder is kept unless ``force``; the files are assembled in a staging folder and moved in place
    only when all of them are written.
    """
    formats = check_formats(formats)
    folder = Path(out) / f"{scenario.name}-analysis"
    if folder.exists() and not force:
        raise ConfigError(f"{folder} exists (an earlier analysis); use --force to replace it")
    pairs = analyse_scenario(scenario, labels=labels, delay=delay)
    if not pairs:
        raise ConfigError(f"no controller of types {', '.join(ANALYSED_TYPES)} to analyse", file=scenario.name)
    table = analyse_grid(scenario, grid, labels=[m.label for m, _ in pairs], delay=delay) if grid else None
    return replace_folder(folder, lambda staging: write_analysis(
        staging, [m for m, _ in pairs], [r for _, r in pairs], grid=table, formats=formats))
