"""The paper's published numbers: ``data/paper_tables.csv`` and the names of its tables and columns.

``paper_tables()`` is the CSV as a long DataFrame, one row per printed cell (``table, row, metric, value,
source``); ``paper_table(name)`` one table in its printed layout. ``REFERENCE`` is the label of the paper's
proposed controller (the flat MPC with the polynomial disturbance chain), the one every comparison is made
against.
"""

from __future__ import annotations

from functools import lru_cache
from importlib import resources

import pandas as pd

from .metrics import ESTIMATION_METRICS, TRACKING_METRICS

__all__ = [
    "ALL_METRICS",
    "CASE_TABLES",
    "REFERENCE",
    "SWEEP_ORDERS",
    "SWEEP_TABLE",
    "TABLE_METRICS",
    "paper_table",
    "paper_tables",
]

#: The label of the paper's proposed controller (MPC_p), the reference of every comparison.
REFERENCE = "MPC_p"
#: The controller-comparison tables of Cases I-III (Sec. 5.4).
CASE_TABLES = ("Table 3", "Table 4", "Table 5")
#: The polynomial-order sweep (Sec. 4.6).
SWEEP_TABLE = "Table 1"
#: The polynomial orders p of its rows (printed as "0" ... "5").
SWEEP_ORDERS: tuple[int, ...] = (0, 1, 2, 3, 4, 5)
#: The columns of Tables 3-5, in the paper's order.
TABLE_METRICS: tuple[str, ...] = ("nrmse", "iae", "u_l2", "du_l2", "itae")
#: Every metric in display order: the paper's columns, further tracking metrics, then the estimation metrics.
ALL_METRICS: tuple[str, ...] = (*TABLE_METRICS, *[m for m in TRACKING_METRICS if m not in TABLE_METRICS],
                                 *ESTIMATION_METRICS)


@lru_cache(maxsize=1)
def _paper_tables_cached() -> pd.DataFrame:
    with resources.files("motorbench").joinpath("data/paper_tables.csv").open("r", encoding="utf-8") as fh:
        dtypes = {"table": str, "row": str, "metric": str, "value": float, "source": str}
        return pd.read_csv(fh, dtype=dtypes)


def paper_tables() -> pd.DataFrame:
    """``data/paper_tables.csv``: one row per published cell (``table, row, metric, value, source``)."""
    return _paper_tables_cached().copy()


def paper_table(table: str, paper: pd.DataFrame | None = None) -> pd.DataFrame:
    """One published table, wide: index = the printed rows (strings), columns = metrics in printed order."""
    paper = paper_tables() if paper is None else paper
    cells = paper[paper["table"] == table]
    rows = list(dict.fromkeys(cells["row"]))
    metrics = list(dict.fromkeys(cells["metric"]))
    wide = cells.pivot(index="row", columns="metric", values="value").reindex(index=rows, columns=metrics)
    wide.index.name, wide.columns.name = "row", None
    return wide
