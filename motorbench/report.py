"""Tables in the paper's layout from results folders, beside the published numbers; claims; provenance.

``write_report(results=[folders], out=FILE.md)`` writes three files:

``FILE.md``   the report: provenance, one section per results folder (metrics in the paper's column
              order, step-time statistics, the side-by-side comparison with the paper, Monte Carlo
              statistics), and the paper's claims, each marked reproduced / not reproduced / not evaluated
              with the numbers.
``FILE.csv``  long format, one row per cell: ``folder, table, row, metric, ours, paper, rel_diff``
              (``rel_diff`` is the fraction ours/paper - 1; ``paper`` is empty where the paper has no value;
              ``table`` is the folder's ``paper_table`` or empty, ``order_sweep_closed_loop`` for the
              closed-loop order sweep).
``FILE.tex``  every table of the report in one file: the files of ``FILE-tables/`` one after the other.
``FILE-tables/``  every table of the report once more, one file each to ``\\input`` one at a time, with a
              ``\\caption`` and a ``\\label``, one number of decimals per numeric column, mean +- std over seeds,
              the best value of each column in bold (``latex_tables.py``; ``<scenario>.tex`` is a folder's metrics
              table, ``tab:<scenario>``), and ``main.tex``, a document that inputs them all
              (``write_latex_tables``).

A results folder is either a comparison folder (``metrics.csv``, ``results.py`` layout) or an order-sweep
folder (``order_sweep.csv`` with columns ``order, rmse_tau, mae_tau, emax_tau, std_tau``, optionally
``order_sweep_closed_loop.csv``; both with ``config.yaml`` and ``manifest.json``). The published numbers are
``motorbench/data/paper_tables.csv`` (one row per printed cell: ``table, row, metric, value, source``).

Everything the report shows is built by small pure functions on DataFrames (``metrics_table``,
``timing_table``, ``sweep_table``, ``side_by_side``, ``seed_statistics``, ``paired_comparison``, the
``check_*`` claim functions, ``build_report``); ``write_report`` only reads folders and writes files.

The claims are judged by ``claims.py`` (its docstring states each quantity, comparison and threshold), per
reproduction variant (config key ``variant``). Per variant the report also marks each published cell *fitted*
(a value of the variant was taken from it, ``fitted.py``) or *predicted*, with the agreement on each group, and
shows a held-out folder (``heldout.py``: ``heldout_values.csv``, ``heldout_cells.csv``) as its own section.
A "case" is every comparison folder given that has an MPC_p row and at least one other controller; cases with
several seeds enter with their per-controller means.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .atomic import atomic_write_text
from .claims import (
    CLAIM_CELLS,
    Claim,
    comparable_cases,
    effective_filter,
    evaluate_claims,
)
from .errors import ConfigError
from .fitted import FITTED, PREDICTED, cell_roles, values_of
from .formatting import DASH, fmt_number, to_float
from .grid import swept_columns
from .latex_tables import (
    Numbers,
    main_document,
    slug,
    table_label,
    table_tex,
)
from .metrics import ESTIMATION_METRICS
from .paper import ALL_METRICS, CASE_TABLES, REFERENCE, SWEEP_TABLE, TABLE_METRICS, paper_table, paper_tables
from .results import load_results, provenance
from .statistics import defined_metrics, ordered_labels, paired_comparison, seed_statistics, several_seeds

__all__ = [
    "FolderResults",
    "Table",
    "build_report",
    "heldout_blocks",
    "heldout_provenance",
    "independence_blocks",
    "latex_table_files",
    "load_folder",
    "long_results",
    "metrics_latex",
    "metrics_table",
    "render_latex",
    "render_markdown",
    "side_by_side",
    "sweep_table",
    "table_latex",
    "timing_table",
    "write_latex_tables",
    "write_report",
]

HEADERS = {
    "nrmse": "NRMSE", "iae": "IAE", "u_l2": "‖u‖₂", "du_l2": "‖Δu‖₂", "itae": "ITAE",
    "rmse_tau": "RMSE_τ", "mae_tau": "MAE_τ", "emax_tau": "e_max,τ", "std_tau": "STD_τ",
}

# ----------------------------------------------------------------------------------------------------------
# Tables of one folder (pure)
# ----------------------------------------------------------------------------------------------------------


def metrics_table(metrics: pd.DataFrame, labels: Sequence[str] = ()) -> pd.DataFrame:
    """Tables 3-5 layout: index = controller (``labels`` order first), columns NRMSE, IAE, ||u||2, ||du||2,
    ITAE and the estimation metrics where any controller defines them; the mean over seeds."""
    order = ordered_labels(metrics, labels)
    columns = [m for m in TABLE_METRICS if m in metrics.columns] + defined_metrics(metrics, ESTIMATION_METRICS)
    table = metrics.groupby("label", sort=False)[columns].mean().reindex(order)
    table.index.name = "controller"
    return table


def sweep_table(sweep: pd.DataFrame) -> pd.DataFrame:
    """Table 1 layout: index = order p (int), columns the estimation metrics (mean over seeds if several)."""
    columns = [m for m in ESTIMATION_METRICS if m in sweep.columns]
    table = sweep.groupby("order", sort=True)[columns].mean()
    table.index = table.index.astype(int)
    table.index.name = "order"
    return table


def closed_loop_sweep_table(frame: pd.DataFrame) -> pd.DataFrame:
    """Closed-loop order sweep: index = order; tracking metrics (paper order), estimation metrics, others."""
    known = [m for m in TABLE_METRICS if m in frame.columns] + defined_metrics(frame, ESTIMATION_METRICS)
    extras = [c for c in frame.columns if c not in (*ALL_METRICS, "order", "seed", "label", "type")
              and pd.api.types.is_numeric_dtype(frame[c])]
    table = frame.groupby("order", sort=True)[known + extras].mean()
    table.index = table.index.astype(int)
    return table


_TIMING_COLUMNS = ("seeds_ok", "seeds_failed", "median_us", "p99_us", "max_us", "real_time_factor",
                   "qp_solves", "qp_fast_path", "qp_fallbacks")


def timing_table(manifest: Mapping[str, Any], labels: Sequence[str] = ()) -> pd.DataFrame:
    """Per controller from the manifest: seeds ok/failed, step time median/p99/max [µs], real-time factor
    (p99 / Ts) and the QP counters summed over seeds (NaN where the controller has none)."""
    controllers = manifest.get("controllers") or {}
    order = [lab for lab in labels if lab in controllers] + [lab for lab in controllers if lab not in labels]
    rows = []
    for label in order:
        entry = controllers[label] or {}
        step = entry.get("step_time") or {}
        counters = entry.get("counters") or {}

        def micro(name: str, step: Mapping[str, Any] = step) -> float:
            value = step.get(name)
            return 1e6 * float(value) if isinstance(value, (int, float)) else math.nan

        rows.append({
            "controller": label,
            "seeds_ok": len(entry.get("seeds_ok") or ()),
            "seeds_failed": len(entry.get("seeds_failed") or ()),
            "median_us": micro("median"), "p99_us": micro("p99"), "max_us": micro("max"),
            "real_time_factor": to_float(step.get("real_time_factor")),
            **{k: to_float(counters.get(k)) for k in ("qp_solves", "qp_fast_path", "qp_fallbacks")},
        })
    return pd.DataFrame(rows, columns=["controller", *_TIMING_COLUMNS]).set_index("controller")


def side_by_side(ours: pd.DataFrame, paper: pd.DataFrame) -> pd.DataFrame:
    """Every published cell: ``row, metric, ours, paper, rel_diff``, rel_diff = ours/paper - 1 (a fraction).

    Rows are matched by name (``str`` of our index: controller labels, or the orders of Table 1); ours is NaN
    where our table lacks the row or the metric."""
    ours = ours.copy()
    ours.index = [str(i) for i in ours.index]
    out = []
    for row in paper.index:
        for metric in paper.columns:
            published = float(paper.at[row, metric])
            if math.isnan(published):
                continue
            mine = float(ours.at[row, metric]) if row in ours.index and metric in ours.columns else math.nan
            out.append({"row": row, "metric": metric, "ours": mine, "paper": published,
                        "rel_diff": _rel_diff(mine, published)})
    return pd.DataFrame(out, columns=["row", "metric", "ours", "paper", "rel_diff"])


def _rel_diff(ours: float, paper: float) -> float:
    if not (math.isfinite(ours) and math.isfinite(paper)) or paper == 0:
        return math.nan
    return ours / paper - 1.0


# ----------------------------------------------------------------------------------------------------------
# Results folders
# ----------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FolderResults:
    """One results folder as read from disk (``metrics``: comparison folder, ``sweep``: order sweep)."""

    name: str
    config: Mapping[str, Any]
    manifest: Mapping[str, Any]
    metrics: pd.DataFrame | None = None
    sweep: pd.DataFrame | None = None
    sweep_closed_loop: pd.DataFrame | None = None
    grid: pd.DataFrame | None = None  # sweep.csv of a ``motorbench sweep`` folder (grid.py)
    heldout_values: pd.DataFrame | None = None  # heldout_values.csv of a held-out folder (heldout.py)
    heldout_cells: pd.DataFrame | None = None  # heldout_cells.csv

    @property
    def paper_table(self) -> str | None:
        value = self.config.get("paper_table")
        return str(value) if value else None

    @property
    def labels(self) -> list[str]:
        return [str(c.get("label")) for c in self.config.get("controllers") or () if isinstance(c, Mapping)]

    @property
    def kind(self) -> str:
        if self.heldout_cells is not None:
            return "held-out validation"
        if self.grid is not None:
            return "grid sweep"
        return "comparison" if self.metrics is not None else "order sweep"

    @property
    def case_name(self) -> str:
        return f"{self.name} ({self.paper_table})" if self.paper_table else self.name


def load_folder(path: str | os.PathLike[str]) -> FolderResults:
    """Read a comparison folder (``results.load_results``, no time series) or an order-sweep folder."""
    import yaml

    path = Path(path)
    if (path / "heldout_cells.csv").is_file():
        try:
            manifest = json.loads((path / "manifest.json").read_text(encoding="utf-8"))
            values = pd.read_csv(path / "heldout_values.csv", dtype=str, keep_default_na=False)
            cells = pd.read_csv(path / "heldout_cells.csv", dtype={"row": str})
        except (OSError, ValueError) as exc:
            detail = " ".join(str(exc).split())
            raise ConfigError(f"unreadable held-out folder: {detail}", file=str(path)) from None
        return FolderResults(path.name, {}, manifest, heldout_values=values, heldout_cells=cells)
    if (path / "metrics.csv").is_file():
        loaded = load_results(path, series=False)
        return FolderResults(path.name, loaded.config or {}, loaded.manifest, metrics=loaded.metrics)
    if (path / "sweep.csv").is_file():
        try:
            manifest = json.loads((path / "manifest.json").read_text(encoding="utf-8"))
            config = yaml.safe_load((path / "config.yaml").read_text(encoding="utf-8")) or {}
            grid = pd.read_csv(path / "sweep.csv")
        except (OSError, ValueError, yaml.YAMLError) as exc:
            detail = " ".join(str(exc).split())
            raise ConfigError(f"unreadable sweep folder: {detail}", file=str(path)) from None
        return FolderResults(path.name, config, manifest, grid=grid)
    if not (path / "order_sweep.csv").is_file():
        raise ConfigError("not a results folder (neither metrics.csv, sweep.csv nor order_sweep.csv)",
                          file=str(path))
    try:
        manifest = json.loads((path / "manifest.json").read_text(encoding="utf-8"))
        config = yaml.safe_load((path / "config.yaml").read_text(encoding="utf-8")) or {}
        sweep = pd.read_csv(path / "order_sweep.csv")
        closed = path / "order_sweep_closed_loop.csv"
        closed_loop = pd.read_csv(closed) if closed.is_file() else None
    except (OSError, ValueError, yaml.YAMLError) as exc:
        detail = " ".join(str(exc).split())
        raise ConfigError(f"unreadable order-sweep folder: {detail}", file=str(path)) from None
    if "order" not in sweep.columns:
        raise ConfigError("order_sweep.csv has no 'order' column", file=str(path))
    return FolderResults(path.name, config, manifest, sweep=sweep, sweep_closed_loop=closed_loop)


def resolved_params(config: Mapping[str, Any], label: str = REFERENCE) -> dict[str, Any] | None:
    """The params of controller ``label`` with the defaults of its params class filled in (as written if the
    class cannot be resolved), plus its type; ``None`` if the config has no such controller."""
    specs = [c for c in config.get("controllers") or () if isinstance(c, Mapping)]
    spec = next((c for c in specs if c.get("label") == label), None)
    if spec is None:
        return None
    raw = dict(spec.get("params") or {})
    try:
        from .controllers import get_controller_class
        from .controllers.base import params_dict, parse_params

        params_type = get_controller_class(str(spec.get("type"))).Params
        resolved = params_dict(parse_params(params_type, raw, label=label))
    except Exception:  # noqa: BLE001 - an unknown type or invalid params: compare what is written
        resolved = raw
    return json.loads(json.dumps({"type": spec.get("type"), **resolved}, default=str))


# ----------------------------------------------------------------------------------------------------------
# Formatting
# ----------------------------------------------------------------------------------------------------------

def decimals_of(metric: str) -> int:
    """Printed decimals: 4 for the estimation metrics (Table 1), 3 for the tracking metrics (Tables 3-5)."""
    return 4 if metric in ESTIMATION_METRICS else 3


def _fmt_paper(x: float, decimals: int) -> str:
    return DASH if not math.isfinite(x) else f"{x:.{decimals}f}"


def _fmt_rel(r: float) -> str:
    if not math.isfinite(r):
        return DASH
    p = 100 * r
    return f"{p:+.{1 if abs(p) >= 1 else 2}f} %"


def _fmt_int(x: Any) -> str:
    x = to_float(x)
    return DASH if not math.isfinite(x) else f"{x:.0f}"


def _fmt_sig(x: Any, digits: int = 3) -> str:
    x = to_float(x)
    return DASH if not math.isfinite(x) else f"{x:.{digits}g}"


# ----------------------------------------------------------------------------------------------------------
# Report blocks
# ----------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Heading:
    text: str
    level: int = 2


@dataclass(frozen=True)
class Text:
    text: str


@dataclass(frozen=True)
class Table:
    """A titled table of formatted strings; the first column names the rows."""

    title: str
    frame: pd.DataFrame
    align: str = ""  # one letter per column (l, r, or a LaTeX p{...} spec); default: first l, the others r
    note: str = ""
    key: str = ""  # its file and label in FILE-tables/ (default: from the title)
    numbers: Mapping[str, Numbers] = field(default_factory=dict)  # column -> the numbers its LaTeX is set from

    def alignment(self) -> list[str]:
        if self.align:
            return self.align.split()
        return ["l"] + ["r"] * (len(self.frame.columns) - 1)


Block = Heading | Text | Table


def _table_block(title: str, table: pd.DataFrame, index_name: str, *, note: str = "", key: str = "",
                 std: pd.DataFrame | None = None) -> Table:
    """Format a numeric table (index = rows, columns = metrics) with the paper's decimals; in LaTeX from the
    numbers (with ``std`` beside the means, the lowest value of each metric column marked)."""
    frame = pd.DataFrame({index_name: [str(i) for i in table.index]})
    numbers = {}
    for metric in table.columns:
        header = HEADERS.get(metric, metric)
        frame[header] = [fmt_number(v, decimals_of(metric)) for v in table[metric]]
        numbers[header] = Numbers(_floats(table[metric]), _floats(std[metric]) if std is not None else None,
                                  best="min" if metric in ALL_METRICS else None, min_decimals=decimals_of(metric))
    return Table(title, frame, note=note, key=key, numbers=numbers)


def _floats(values: Any) -> tuple[float, ...]:
    return tuple(to_float(v) for v in values)


def _percent_diff(ours: Any, paper: Any) -> Numbers:
    """100 (ours/paper - 1) per cell (NaN where the paper's value is 0 or missing), a signed % column."""
    pairs = zip(_floats(ours), _floats(paper), strict=True)
    return Numbers(tuple(100 * (o / p - 1) if p != 0 and math.isfinite(p) else math.nan for o, p in pairs),
                   signed=True, unit="%", decimals=2)


def _by_metric(metrics: Any) -> dict[str, Any]:
    """``Numbers`` arguments of a column in a table with one row per metric: decimals per metric, at least the
    paper's (``decimals_of``)."""
    names = [str(m) for m in metrics]
    return {"groups": names, "min_decimals": {m: decimals_of(m) for m in names}}


def _seed_std(frame: pd.DataFrame, by: str, table: pd.DataFrame) -> pd.DataFrame | None:
    """The sample standard deviation over seeds (ddof = 1) of ``table``'s columns per ``by``, None with one seed."""
    if "seed" not in frame.columns or len(frame) == 0 or int(frame.groupby(by)["seed"].nunique().max()) < 2:
        return None
    return frame.groupby(by, sort=False)[list(table.columns)].std(ddof=1).reindex(table.index)


def metrics_block(folder: FolderResults) -> Table:
    metrics = folder.metrics if folder.metrics is not None else pd.DataFrame(columns=["label", "seed"])
    table = metrics_table(metrics, folder.labels)
    seeds = int(metrics["seed"].nunique()) if len(metrics) else 0
    how = f"mean over {seeds} seeds" if several_seeds(metrics) else f"seed {_seed_text(metrics)}"
    return _table_block(f"Metrics of {folder.name} ({how})", table, "Controller", key=slug(folder.name),
                        std=_seed_std(metrics, "label", table))


def _seed_text(metrics: pd.DataFrame) -> str:
    seeds = list(dict.fromkeys(int(s) for s in metrics["seed"])) if len(metrics) else []
    return ", ".join(map(str, seeds)) or DASH


def timing_block(folder: FolderResults) -> Table | None:
    table = timing_table(folder.manifest, folder.labels)
    if table.empty:
        return None
    frame = pd.DataFrame({
        "Controller": list(table.index),
        "seeds ok/failed": [f"{int(a)}/{int(b)}" for a, b in zip(table["seeds_ok"], table["seeds_failed"],
                                                                strict=True)],
        "median [µs]": [fmt_number(v, 1) for v in table["median_us"]],
        "p99 [µs]": [fmt_number(v, 1) for v in table["p99_us"]],
        "max [µs]": [fmt_number(v, 1) for v in table["max_us"]],
        "real-time factor": [_fmt_sig(v) for v in table["real_time_factor"]],
        "QP solves": [_fmt_int(v) for v in table["qp_solves"]],
        "fast path": [_fmt_int(v) for v in table["qp_fast_path"]],
        "fallbacks": [_fmt_int(v) for v in table["qp_fallbacks"]],
    })
    numbers = {header: Numbers(_floats(table[column]), best="min") for header, column in (
        ("median [µs]", "median_us"), ("p99 [µs]", "p99_us"), ("max [µs]", "max_us"),
        ("real-time factor", "real_time_factor"))}
    return Table(f"Controller step time of {folder.name} (median of seed medians, max of p99 and max; "
                 "real-time factor = p99 / Ts; counters summed over seeds)", frame, key=f"{slug(folder.name)}-timing",
                 numbers=numbers)


def side_by_side_block(name: str, table_name: str, comparison: pd.DataFrame,
                       roles: pd.DataFrame | None = None) -> Table:
    """Ours beside the paper per published cell; with ``roles`` (``fitted.cell_roles``) each cell says whether a
    value of the variant was fitted to it ("fitted: <values>") or it is a prediction."""
    decimals = [decimals_of(m) for m in comparison["metric"]]
    frame = pd.DataFrame({
        "Row": [f"p = {r}" if table_name == SWEEP_TABLE else r for r in comparison["row"]],
        "Metric": [HEADERS.get(m, m) for m in comparison["metric"]],
        "ours": [fmt_number(v, d) for v, d in zip(comparison["ours"], decimals, strict=True)],
        "paper": [_fmt_paper(v, d) for v, d in zip(comparison["paper"], decimals, strict=True)],
        "ours/paper − 1": [_fmt_rel(v) for v in comparison["rel_diff"]],
        "rounds to paper": [_rounds_to(o, p, d) for o, p, d in zip(comparison["ours"], comparison["paper"],
                                                                    decimals, strict=True)],
    })
    note = (f"The paper prints {decimals[0] if decimals else 3} decimals; \"rounds to paper\" says whether ours, "
            "rounded like the paper, equals the printed value.")
    align = "l l r r r l"
    if roles is not None:
        by_cell = {(r.row, r.metric): (r.role, r.fitted_by) for r in roles[roles.table == table_name].itertuples()}
        frame["cell"] = [_role_text(*by_cell.get((str(r), m), (PREDICTED, "")))
                         for r, m in zip(comparison["row"], comparison["metric"], strict=True)]
        align += " p{4cm}"
        note += (" \"cell\": fitted = a value of this variant was inferred from or fitted to this published cell "
                 "(data/fitted_values.yaml), so its agreement is not independent evidence; predicted = no value "
                 "was taken from it.")
    by_metric = _by_metric(comparison["metric"])
    numbers = {"ours": Numbers(_floats(comparison["ours"]), **by_metric),
               "paper": Numbers(_floats(comparison["paper"]), **by_metric),
               "ours/paper − 1": Numbers(tuple(100 * to_float(v) for v in comparison["rel_diff"]), signed=True,
                                         unit="%", decimals=2)}
    return Table(f"{name} beside the paper's {table_name}", frame, align=align, note=note,
                 key=f"{slug(name)}-vs-paper", numbers=numbers)


def _role_text(role: str, fitted_by: str) -> str:
    return f"fitted ({fitted_by})" if role == FITTED else PREDICTED


def _ci_cells(frame: pd.DataFrame, decimals: Sequence[int]) -> list[str]:
    return [f"[{fmt_number(lo, k)}, {fmt_number(hi, k)}]"
            for lo, hi, k in zip(frame["ci_low"], frame["ci_high"], decimals, strict=True)]


def _rounds_to(ours: float, paper: float, decimals: int) -> str:
    if not (math.isfinite(ours) and math.isfinite(paper)):
        return DASH
    return "yes" if abs(round(ours, decimals) - paper) < 0.5 * 10.0 ** -decimals else "no"


def seed_statistics_block(name: str, metrics: pd.DataFrame) -> Table:
    stats = seed_statistics(metrics)
    d = [decimals_of(m) for m in stats["metric"]]
    frame = pd.DataFrame({
        "Controller": stats["label"],
        "Metric": [HEADERS.get(m, m) for m in stats["metric"]],
        "n": [str(int(n)) for n in stats["n"]],
        "mean": [fmt_number(v, k) for v, k in zip(stats["mean"], d, strict=True)],
        "std": [fmt_number(v, k) for v, k in zip(stats["std"], d, strict=True)],
        "95 % CI": _ci_cells(stats, d),
    })
    return Table(f"Monte Carlo statistics of {name} (over seeds; 95 % CI of the mean, t-distribution)", frame,
                 key=f"{slug(name)}-seed-statistics",
                 numbers={"mean": Numbers(_floats(stats["mean"]), **_by_metric(stats["metric"])),
                          "std": Numbers(_floats(stats["std"]), **_by_metric(stats["metric"]))})


def paired_block(name: str, metrics: pd.DataFrame, reference: str = REFERENCE) -> Table | None:
    paired = paired_comparison(metrics, reference)
    if paired.empty:
        return None
    d = [decimals_of(m) for m in paired["metric"]]
    frame = pd.DataFrame({
        "Other": paired["other"],
        "Metric": [HEADERS.get(m, m) for m in paired["metric"]],
        "n": [str(int(n)) for n in paired["n"]],
        f"{reference} − other": [fmt_number(v, k) for v, k in zip(paired["mean_diff"], d, strict=True)],
        "95 % CI": _ci_cells(paired, d),
        f"{reference} lower": [f"{round(f * n)}/{int(n)} ({100 * f:.0f} %)"
                               for f, n in zip(paired["frac_better"], paired["n"], strict=True)],
    })
    return Table(f"Paired comparison of {reference} with each controller in {name} (common seeds; "
                 f"negative difference = {reference} lower)", frame, key=f"{slug(name)}-paired",
                 numbers={f"{reference} − other": Numbers(_floats(paired["mean_diff"]), signed=True,
                                                          **_by_metric(paired["metric"]))})


def grid_table(grid: pd.DataFrame, keys: Sequence[str]) -> pd.DataFrame:
    """A ``motorbench sweep`` table (sweep.csv) as one row per grid point and controller: the swept keys'
    columns, ``label``, ``n`` (seeds) and the mean over seeds of each tracking and estimation metric."""
    keys = [k for k in keys if k in grid.columns]
    metrics = [m for m in TABLE_METRICS if m in grid.columns] + defined_metrics(grid, ESTIMATION_METRICS)
    if grid.empty:
        return pd.DataFrame(columns=["point", *keys, "label", "n", *metrics])
    grouped = grid.groupby(["point", "label"], sort=False)
    table = grouped[metrics].mean()
    table.insert(0, "n", grouped.size())
    for key in reversed(keys):
        table.insert(0, key, grouped[key].first())
    return table.reset_index().sort_values("point", kind="stable")[["point", *keys, "label", "n", *metrics]]


def grid_block(folder: FolderResults) -> Table:
    grid = folder.grid if folder.grid is not None else pd.DataFrame(columns=["point", "label"])
    columns = list(swept_columns(list(folder.manifest.get("grid") or {})).values())
    table = grid_table(grid, columns)
    frame = pd.DataFrame({key: [str(v) for v in table[key]] for key in columns if key in table.columns})
    frame["Controller"] = list(table["label"])
    frame["n"] = [str(int(n)) for n in table["n"]]
    several = bool(len(grid)) and "seed" in grid.columns and int(grid.groupby(["point", "label"])["seed"]
                                                                 .nunique().max()) > 1
    std = grid.groupby(["point", "label"], sort=False).std(numeric_only=True, ddof=1) if several else None
    numbers = {}
    for metric in (c for c in table.columns if c not in ("point", "label", "n", *columns)):
        header = HEADERS.get(metric, metric)
        frame[header] = [fmt_number(v, decimals_of(metric)) for v in table[metric]]
        spread = (None if std is None else
                  _floats(std[metric].reindex(list(zip(table["point"], table["label"], strict=True)))))
        numbers[header] = Numbers(_floats(table[metric]), spread, best="min", min_decimals=decimals_of(metric))
    return Table(f"Sweep of {folder.name}: mean over seeds per grid point and controller (sweep.csv; "
                 "statistics in summary.csv)", frame, align=" ".join(["l"] * (len(columns) + 1)
                                                                   + ["r"] * (len(frame.columns) - len(columns) - 1)),
                 key=f"{slug(folder.name)}-grid", numbers=numbers)


def _folder_title(folder: FolderResults) -> str:
    parts = [f"{folder.name}: {folder.config.get('description') or folder.config.get('name') or folder.kind}"]
    parts.append(f"({folder.kind}")
    if folder.paper_table:
        parts[-1] += f", reproduces {folder.paper_table}"
    seeds = folder.manifest.get("seeds") or folder.config.get("seeds") or [folder.config.get("seed")]
    parts[-1] += f", seeds {', '.join(str(s) for s in seeds if s is not None) or DASH})"
    return " ".join(parts)


def _failed_tasks(manifest: Mapping[str, Any]) -> list[str]:
    return [f"{t.get('key')}: {t.get('error')}" for t in manifest.get("tasks") or ()
            if isinstance(t, Mapping) and t.get("status") == "failed"]


def _roles(folder: FolderResults, paper: pd.DataFrame) -> pd.DataFrame | None:
    """``fitted.cell_roles`` of the folder's variant, None for a variant without entries in fitted_values.yaml."""
    variant = str(folder.config.get("variant") or "")
    return cell_roles(variant, paper) if values_of(variant) else None


def folder_blocks(folder: FolderResults, paper: pd.DataFrame) -> list[Block]:
    if folder.heldout_cells is not None:
        return []  # heldout_blocks
    blocks: list[Block] = [Heading(_folder_title(folder))]
    failed = _failed_tasks(folder.manifest)
    if failed:
        blocks.append(Text("Failed tasks (no metrics): " + "; ".join(failed)))
    published = set(paper["table"])
    if folder.metrics is not None:
        metrics = folder.metrics
        blocks.append(metrics_block(folder))
        if folder.paper_table in CASE_TABLES and folder.paper_table in published:
            ours = metrics_table(metrics, folder.labels)
            comparison = side_by_side(ours, paper_table(folder.paper_table, paper))
            blocks.append(side_by_side_block(folder.name, folder.paper_table, comparison, _roles(folder, paper)))
        elif folder.paper_table:
            blocks.append(Text(f"paper_table is {folder.paper_table!r}, which is not a controller-comparison "
                               f"table ({', '.join(CASE_TABLES)}); no side-by-side."))
        if several_seeds(metrics):
            blocks.append(seed_statistics_block(folder.name, metrics))
            paired = paired_block(folder.name, metrics)
            if paired is not None:
                blocks.append(paired)
    if folder.sweep is not None:
        table = sweep_table(folder.sweep)
        blocks.append(_table_block(f"Disturbance-estimation error of {folder.name} by polynomial order "
                                   "(Table 1 layout)", table, "p", key=f"{slug(folder.name)}-by-order",
                                   std=_seed_std(folder.sweep, "order", table)))
        if folder.paper_table == SWEEP_TABLE:
            comparison = side_by_side(table, paper_table(SWEEP_TABLE, paper))
            blocks.append(side_by_side_block(folder.name, SWEEP_TABLE, comparison, _roles(folder, paper)))
        elif folder.paper_table and folder.metrics is None:
            blocks.append(Text(f"paper_table is {folder.paper_table!r}, not {SWEEP_TABLE!r}; "
                               "no side-by-side."))
    if folder.sweep_closed_loop is not None:
        blocks.append(_table_block(f"Closed-loop order sweep of {folder.name} (the sweep controller with "
                                   "each order p)", closed_loop_sweep_table(folder.sweep_closed_loop), "p",
                                   key=f"{slug(folder.name)}-closed-loop-by-order"))
    if folder.grid is not None:
        blocks.append(grid_block(folder))
    timing = timing_block(folder)
    if timing is not None:
        blocks.append(timing)
    return blocks


def _kernels(kernels: Mapping[str, Any] | None) -> str:
    if not kernels:
        return "not recorded"
    return ", ".join(f"{name} {'yes' if on else 'no (the Python path)'}" for name, on in kernels.items())


def provenance_blocks(prov: Mapping[str, Any], date: str, folders: Sequence[FolderResults]) -> list[Block]:
    git = prov.get("git") or {}
    machine = prov.get("machine") or {}
    versions = ", ".join(f"{k} {v or 'not installed'}" for k, v in (prov.get("versions") or {}).items())
    lines = [
        f"- report generated: {date}",
        f"- motorbench {prov.get('motorbench')}; {versions}",
        f"- code generating this report: git {_revision(git)}",
        f"- compiled kernels loaded: {_kernels(prov.get('kernels'))}",
        f"- machine: {machine.get('platform')}, {machine.get('machine')}, {machine.get('cpu_count')} CPUs",
    ]
    blocks: list[Block] = [Heading("motorbench report", 1), Heading("Provenance"), Text("\n".join(lines))]
    if folders:
        frame = pd.DataFrame({
            "Folder": [f.name for f in folders],
            "Kind": [f.kind for f in folders],
            "Paper table": [f.paper_table or DASH for f in folders],
            "git revision": [_revision(f.manifest.get("git") or {}) for f in folders],
            "motorbench": [str(f.manifest.get("motorbench") or DASH) for f in folders],
            "run date": [str(f.manifest.get("date") or DASH) for f in folders],
            "seeds": [", ".join(map(str, f.manifest.get("seeds") or ())) or DASH for f in folders],
            "status": [str(f.manifest.get("status") or DASH) for f in folders],
        })
        blocks.append(Table("Results folders and the runs that produced them (from manifest.json)", frame,
                            align="l l l l l l l l", key="provenance"))
    else:
        blocks.append(Text("No results folders were given."))
    return blocks


def _revision(git: Mapping[str, Any]) -> str:
    rev = git.get("revision")
    if not rev:
        return "unknown (not a git checkout)"
    return f"{rev[:12]}{' (dirty working tree)' if git.get('dirty') else ''}"


def claims_blocks(folders: Sequence[FolderResults], paper: pd.DataFrame) -> list[Block]:
    """The claims, judged separately for each reproduction variant (config key ``variant``)."""
    groups: dict[str, list[FolderResults]] = {} if folders else {"": []}
    for f in folders:
        groups.setdefault(str(f.config.get("variant") or ""), []).append(f)
    blocks: list[Block] = [Heading("Claims of the paper")]
    for variant, members in groups.items():
        blocks.extend(_claims_of(members, paper, variant))
    return blocks


def _claims_of(folders: Sequence[FolderResults], paper: pd.DataFrame, variant: str) -> list[Block]:
    cases = {f.case_name: metrics_table(f.metrics, f.labels) for f in folders if f.metrics is not None}
    cases = comparable_cases(cases, REFERENCE)
    sweeps = {f.case_name: sweep_table(f.sweep) for f in folders if f.sweep is not None}
    chosen = [f for f in folders if f.metrics is not None and f.case_name in cases]
    params = {f.case_name: _settings(f.config) for f in chosen}
    filters = {f.case_name: effective_filter(f.config) for f in chosen}
    claims = evaluate_claims(cases, sweeps, params, paper, filters)
    roles = cell_roles(variant, paper) if values_of(variant) else None
    frame = pd.DataFrame({
        "Claim": [f"({c.key}) {c.claim}" for c in claims],
        "Criterion (quantity, comparison, threshold)": [c.criterion for c in claims],
        "Verdict": [c.verdict for c in claims],
        "Ours": [c.ours for c in claims],
        "Paper": [c.paper for c in claims],
        "Inputs fitted in this variant": [_fitted_inputs(c, roles) for c in claims],
    })
    which = f"variant {variant}" if variant else "folders without a variant"
    intro = (f"{which.capitalize()}. Cases: {', '.join(cases) or 'none'} (comparison folders with {REFERENCE} "
             f"and another controller; means over seeds). Order sweeps: {', '.join(sweeps) or 'none'}. The Paper "
             "column applies the same criterion to the paper's Tables 1, 3–5 (data/paper_tables.csv). The last "
             "column names the values of this variant that were fitted to the published cells the claim reads: "
             "there the claim's agreement is (partly) the fit's target, not a prediction.")
    return [Heading(f"Claims: {which}", level=3), Text(intro),
            Table(f"Claims of the paper, judged on {which}", frame,
                  align="p{3.5cm} p{3.5cm} l p{5cm} p{5cm} p{3cm}", key=f"claims-{slug(variant or 'no-variant')}")]


def _settings(config: Mapping[str, Any]) -> dict[str, Any] | None:
    """MPC_p's params (defaults filled in) plus the case's input limits: what claim (f) compares as written."""
    params = resolved_params(config)
    if params is None:
        return None
    return {**params, "input_limits": config.get("input_limits")}


def _fitted_inputs(claim: Claim, roles: pd.DataFrame | None) -> str:
    if roles is None:
        return DASH
    names: list[str] = []
    for table, rows, metrics in CLAIM_CELLS[claim.key]:
        hit = roles[(roles.table == table) & roles.metric.isin(metrics) & (roles.role == FITTED)]
        if rows is not None:
            hit = hit[hit.row.isin(rows)]
        for text in hit.fitted_by:
            names.extend(n for n in text.split("; ") if n)
    return "; ".join(dict.fromkeys(names)) or "none"


# ----------------------------------------------------------------------------------------------------------
# Fitted vs predicted cells, held-out validation
# ----------------------------------------------------------------------------------------------------------


def _agreement_row(label: str, ratios: pd.Series) -> dict[str, str]:
    r = pd.to_numeric(ratios, errors="coerce").dropna()
    r = r[r > 0]
    if r.empty:
        return {"cells": label, "n": "0", "median |ours/paper − 1|": DASH, "within 10 %": DASH,
                "within 25 %": DASH, "worst": DASH}
    dev = (r - 1).abs()
    worst = float(r.iloc[int(np.argmax(np.abs(np.log(r.to_numpy()))))])
    return {"cells": label, "n": str(len(r)), "median |ours/paper − 1|": f"{100 * float(dev.median()):.1f} %",
            "within 10 %": f"{int((dev <= 0.10).sum())}/{len(r)}",
            "within 25 %": f"{int((dev <= 0.25).sum())}/{len(r)}",
            "worst": f"{worst:.3g}×"}


def independence_blocks(folders: Sequence[FolderResults], paper: pd.DataFrame) -> list[Block]:
    """Per variant: every inferred or calibrated value with the cells it was taken from, the agreement on the
    fitted and on the predicted cells, and the predicted cells one by one."""
    groups: dict[str, list[FolderResults]] = {}
    for f in folders:
        variant = str(f.config.get("variant") or "")
        if values_of(variant) and f.paper_table and f.heldout_cells is None:
            groups.setdefault(variant, []).append(f)
    if not groups:
        return []
    blocks: list[Block] = [Heading("Fitted and predicted cells"), Text(
        "Every value a variant infers from the published numbers or fits to them, and the published cells it was "
        "taken from (motorbench/data/fitted_values.yaml, also read by the held-out validation). A cell that a "
        "value was taken from is *fitted*: its agreement is partly the fit, not evidence. Every other cell is "
        "*predicted*; the agreement on those alone is the reproduction's evidence.")]
    for variant, members in groups.items():
        long = long_results(members, paper)
        long = long[long.paper.notna()]
        roles = cell_roles(variant, paper)
        merged = long.merge(roles, on=["table", "row", "metric"], how="left")
        merged["ratio"] = merged["ours"] / merged["paper"]
        values = values_of(variant)
        vframe = pd.DataFrame({
            "value": [v.name for v in values], "shipped": [v.shipped for v in values], "kind": [v.kind for v in values],
            "fitted to (published cells)": [v.describe_cells() for v in values],
            "n cells": [str(len(v.expand(paper))) for v in values],
        })
        fitted, predicted = merged[merged.role == FITTED], merged[merged.role == PREDICTED]
        agree = pd.DataFrame([_agreement_row(f"fitted ({len(fitted)})", fitted["ratio"]),
                              _agreement_row(f"predicted ({len(predicted)})", predicted["ratio"]),
                              _agreement_row(f"all ({len(merged)})", merged["ratio"])])
        decimals = [decimals_of(m) for m in predicted["metric"]]
        pframe = pd.DataFrame({
            "Table": list(predicted["table"]),
            "Row": [f"p = {r}" if t == SWEEP_TABLE else r for t, r in zip(predicted["table"], predicted["row"],
                                                                           strict=True)],
            "Metric": [HEADERS.get(m, m) for m in predicted["metric"]],
            "ours": [fmt_number(v, d) for v, d in zip(predicted["ours"], decimals, strict=True)],
            "paper": [_fmt_paper(v, d) for v, d in zip(predicted["paper"], decimals, strict=True)],
            "ours/paper − 1": [_fmt_rel(v) for v in predicted["rel_diff"]],
        })
        blocks += [
            Heading(f"Variant {variant}", level=3),
            Table(f"Values of variant {variant} taken from published cells", vframe, align="p{3cm} p{3cm} l p{6cm} r",
                  key=f"fitted-values-{slug(variant)}"),
            Table(f"Agreement of variant {variant} on fitted and on predicted cells", agree,
                  key=f"agreement-{slug(variant)}"),
            Table(f"The predicted cells of variant {variant} (no value was taken from them)", pframe,
                  align="l l l r r r", key=f"predicted-cells-{slug(variant)}", numbers={
                      "ours": Numbers(_floats(predicted["ours"]), **_by_metric(predicted["metric"])),
                      "paper": Numbers(_floats(predicted["paper"]), **_by_metric(predicted["metric"])),
                      "ours/paper − 1": Numbers(tuple(100 * to_float(v) for v in predicted["rel_diff"]),
                                                signed=True, unit="%", decimals=2)}),
        ]
    return blocks


def heldout_provenance(manifest: Mapping[str, Any]) -> str:
    """When the held-out result was computed, from which fingerprint, and whether a later run reused it."""
    fingerprint = manifest.get("fingerprint")
    text = (f"Computed {manifest.get('date', DASH)}"
            + (f" in {manifest['wall_seconds']} s wall" if manifest.get("wall_seconds") is not None else "")
            + (f", fingerprint {fingerprint} (the split definitions, the configs, the published cells, the package's "
               "code and the numerical libraries' versions)" if fingerprint else "") + ".")
    if manifest.get("reused"):
        text += (f" Reused (not recomputed) by the run of {manifest['reused']}: its fingerprint was the same, so "
                 "nothing the result depends on had changed.")
    return text


def heldout_blocks(folders: Sequence[FolderResults]) -> list[Block]:
    """The held-out validation (heldout.py): per split the refit values and the cells it predicts."""
    found = [(f, f.heldout_cells, f.heldout_values) for f in folders
             if f.heldout_cells is not None and f.heldout_values is not None]
    if not found:
        return []
    blocks: list[Block] = [Heading("Held-out validation"), Text(
        "The calibrated variant's values refit on a declared subset of the published cells only (motorbench "
        "heldout; docs/reproduction.md gives the procedure of each value), then every case and the "
        "order sweep rerun with the refit values. \"shipped\" is the shipped configs (fitted on every cell), "
        "\"held-out\" the refit; only the cells the split left out are a test.")]
    for folder, all_cells, all_values in found:
        splits = folder.manifest.get("splits") or {}
        blocks.append(Text(heldout_provenance(folder.manifest)))
        for name, cells in all_cells.groupby("split", sort=False):
            info = splits.get(str(name)) or {}
            values = all_values[all_values["split"] == str(name)]
            blocks.append(Heading(f"Split {name}: {info.get('description', '')}", level=3))
            blocks.append(Text(f"Cost: {info.get('seconds', DASH)} s on one core, {info.get('evaluations', DASH)} "
                               "simulations and sweeps in the fits."))
            blocks.append(Table(f"Split {name}: the values, refit on the fit cells", pd.DataFrame({
                "value": list(values["value"]), "shipped": list(values["shipped"]), "refit": list(values["refit"]),
                "fit on": [v or DASH for v in values["fit_cells"]], "status": list(values["status"])}),
                align="p{3cm} p{3cm} p{4cm} p{3cm} p{4cm}", key=f"heldout-{slug(str(name))}-values"))
            predicted = cells[cells["role"] == PREDICTED]
            agree = pd.DataFrame([
                _agreement_row(f"held-out ({len(predicted)} predicted cells)",
                               predicted["heldout"] / predicted["paper"]),
                _agreement_row(f"shipped, same cells ({len(predicted)})", predicted["shipped"] / predicted["paper"]),
            ])
            blocks.append(Table(f"Split {name}: agreement on the cells it left out", agree,
                                key=f"heldout-{slug(str(name))}-agreement"))
            decimals = [decimals_of(m) for m in predicted["metric"]]
            blocks.append(Table(f"Split {name}: every cell it left out", pd.DataFrame({
                "Table": list(predicted["table"]),
                "Row": [f"p = {r}" if t == SWEEP_TABLE else str(r)
                        for t, r in zip(predicted["table"], predicted["row"], strict=True)],
                "Metric": [HEADERS.get(m, m) for m in predicted["metric"]],
                "paper": [_fmt_paper(v, d) for v, d in zip(predicted["paper"], decimals, strict=True)],
                "held-out": [fmt_number(v, d) for v, d in zip(predicted["heldout"], decimals, strict=True)],
                "held-out/paper − 1": [_fmt_rel(h / p - 1) for h, p in zip(predicted["heldout"], predicted["paper"],
                                                                             strict=True)],
                "shipped": [fmt_number(v, d) for v, d in zip(predicted["shipped"], decimals, strict=True)],
                "shipped/paper − 1": [_fmt_rel(h / p - 1) for h, p in zip(predicted["shipped"], predicted["paper"],
                                                                            strict=True)],
            }), align="l l l r r r r r", key=f"heldout-{slug(str(name))}-cells", numbers={
                "paper": Numbers(_floats(predicted["paper"]), **_by_metric(predicted["metric"])),
                "held-out": Numbers(_floats(predicted["heldout"]), **_by_metric(predicted["metric"])),
                "shipped": Numbers(_floats(predicted["shipped"]), **_by_metric(predicted["metric"])),
                "held-out/paper − 1": _percent_diff(predicted["heldout"], predicted["paper"]),
                "shipped/paper − 1": _percent_diff(predicted["shipped"], predicted["paper"])}))
    return blocks


def build_report(folders: Sequence[FolderResults], *, prov: Mapping[str, Any], date: str,
                 paper: pd.DataFrame | None = None) -> list[Block]:
    """All blocks of the report, in order: provenance, one section per folder, fitted vs predicted cells, the
    held-out validation, the claims."""
    paper = paper_tables() if paper is None else paper
    blocks = provenance_blocks(prov, date, folders)
    for folder in folders:
        blocks.extend(folder_blocks(folder, paper))
    blocks.extend(independence_blocks(folders, paper))
    blocks.extend(heldout_blocks(folders))
    blocks.extend(claims_blocks([f for f in folders if f.heldout_cells is None], paper))
    return blocks


def long_results(folders: Sequence[FolderResults], paper: pd.DataFrame | None = None) -> pd.DataFrame:
    """Every cell of every folder's main table (and of the closed-loop sweep), with the paper's value where
    published and every published cell of a folder's ``paper_table``: ``folder, table, row, metric, ours,
    paper, rel_diff`` (a fraction)."""
    paper = paper_tables() if paper is None else paper
    rows: list[dict[str, Any]] = []

    def add(folder: str, table_name: str, ours: pd.DataFrame, published: pd.DataFrame | None) -> None:
        seen = set()
        if published is not None:
            for r in side_by_side(ours, published).to_dict("records"):
                rows.append({"folder": folder, "table": table_name, **r})
                seen.add((r["row"], r["metric"]))
        for row in ours.index:
            for metric in ours.columns:
                if (str(row), metric) not in seen:
                    rows.append({"folder": folder, "table": table_name, "row": str(row), "metric": metric,
                                 "ours": float(ours.at[row, metric]), "paper": math.nan,
                                 "rel_diff": math.nan})

    published_tables = set(paper["table"])
    for f in folders:
        tagged = f.paper_table if f.paper_table in published_tables else None
        if f.metrics is not None:
            published = paper_table(tagged, paper) if tagged in CASE_TABLES else None
            add(f.name, f.paper_table or "", metrics_table(f.metrics, f.labels), published)
        if f.sweep is not None:
            published = paper_table(SWEEP_TABLE, paper) if tagged == SWEEP_TABLE else None
            add(f.name, f.paper_table or "", sweep_table(f.sweep), published)
        if f.sweep_closed_loop is not None:
            add(f.name, "order_sweep_closed_loop", closed_loop_sweep_table(f.sweep_closed_loop), None)
    return pd.DataFrame(rows, columns=["folder", "table", "row", "metric", "ours", "paper", "rel_diff"])


# ----------------------------------------------------------------------------------------------------------
# Rendering
# ----------------------------------------------------------------------------------------------------------


def _md_cell(text: Any) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def render_markdown(blocks: Sequence[Block]) -> str:
    out: list[str] = []
    for block in blocks:
        if isinstance(block, Heading):
            out.append(f"{'#' * block.level} {block.text}")
        elif isinstance(block, Text):
            out.append(block.text)
        else:
            align = ["---:" if a == "r" else "---" for a in block.alignment()]
            lines = [f"**{block.title}**", "",
                     "| " + " | ".join(_md_cell(c) for c in block.frame.columns) + " |",
                     "|" + "|".join(align) + "|"]
            lines += ["| " + " | ".join(_md_cell(v) for v in row) + " |"
                      for row in block.frame.itertuples(index=False)]
            if block.note:
                lines += ["", f"*{block.note}*"]
            out.append("\n".join(lines))
        out.append("")
    return "\n".join(out)


# ----------------------------------------------------------------------------------------------------------
# Publication tables: one LaTeX file per table (latex_tables.py), to ``\\input`` one at a time
# ----------------------------------------------------------------------------------------------------------


def table_latex(block: Table, label: str) -> str:
    """One report table as its own LaTeX file (``latex_tables.table_tex``)."""
    return table_tex(title=block.title, header=[str(c) for c in block.frame.columns],
                     rows=list(block.frame.itertuples(index=False)), align=block.alignment(), label=label,
                     numbers=block.numbers, note=block.note)


def metrics_latex(folder: FolderResults) -> str:
    """The metrics table of one comparison folder, labelled ``tab:<scenario>``."""
    return table_latex(metrics_block(folder), table_label(folder.name))


def latex_table_files(blocks: Sequence[Block]) -> list[tuple[str, str]]:
    """Every table of ``blocks`` as (stem, LaTeX) in order: the stem is the slug of the table's key (or title),
    the label ``tab:<stem>``; a key taken twice gets -2, -3, ... (``main`` is the main document's)."""
    used, files = {"main"}, []
    for block in blocks:
        if not isinstance(block, Table):
            continue
        base = slug(block.key or block.title)[:60].strip("-")
        stem, n = base, 2
        while stem in used:
            stem, n = f"{base}-{n}", n + 1
        used.add(stem)
        files.append((stem, table_latex(block, f"tab:{stem}")))
    return files


def render_latex(blocks: Sequence[Block]) -> str:
    """Every table in one file: the table files of :func:`latex_table_files`, one after the other (each with its
    caption and label; ``\\usepackage{booktabs}`` to compile)."""
    head = "% motorbench report: every table in one file (the same as <stem>-tables/*.tex); needs booktabs\n"
    return head + "\n".join(tex for _, tex in latex_table_files(blocks))


def write_latex_tables(blocks: Sequence[Block], out_dir: str | os.PathLike[str]) -> list[Path]:
    """Every table of ``blocks`` as ``<out_dir>/<stem>.tex`` (:func:`latex_table_files`) and ``main.tex``, which
    inputs them in order under the report's headings; returns the files (main last)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tables = iter(latex_table_files(blocks))
    written: list[Path] = []
    items: list[str | tuple[int, str]] = []
    for block in blocks:
        if isinstance(block, Heading) and block.level > 1:
            items.append((block.level, block.text))
        if not isinstance(block, Table):
            continue
        stem, tex = next(tables)
        path = out / f"{stem}.tex"
        atomic_write_text(path, tex)
        written.append(path)
        items.append(stem)
    atomic_write_text(out / "main.tex", main_document(items))
    return [*written, out / "main.tex"]


# ----------------------------------------------------------------------------------------------------------
# Writer
# ----------------------------------------------------------------------------------------------------------


def write_report(*, results: Sequence[Path], out: Path) -> Path:
    """Read the results folders; write ``out`` (Markdown) and beside it ``<stem>.csv``, ``<stem>.tex`` and
    ``<stem>-tables/``: one LaTeX file per table and ``main.tex`` (``write_latex_tables``)."""
    out = Path(out)
    if out.suffix.lower() in (".csv", ".tex"):
        raise ConfigError("the report is Markdown; its .csv and .tex are written beside it", file=str(out))
    folders = [load_folder(p) for p in results]
    paper = paper_tables()
    date = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    blocks = build_report(folders, prov=provenance(), date=date, paper=paper)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, render_markdown(blocks))
    atomic_write_text(out.with_suffix(".csv"), long_results(folders, paper).to_csv(index=False, lineterminator="\n"))
    atomic_write_text(out.with_suffix(".tex"), render_latex(blocks))
    write_latex_tables(blocks, out.with_name(f"{out.stem}-tables"))
    return out
