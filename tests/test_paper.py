"""paper.py: the published tables (data/paper_tables.csv) against the paper's printed text."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from motorbench.paper import (
    ALL_METRICS,
    CASE_TABLES,
    REFERENCE,
    SWEEP_ORDERS,
    SWEEP_TABLE,
    TABLE_METRICS,
    paper_table,
    paper_tables,
)

# The paper's text is not part of the repository: developers of motorbench keep it beside the checkout, and this
# one cross-check of data/paper_tables.csv against it is skipped wherever it is absent.
PAPER_TEXT = Path(__file__).resolve().parents[2] / "shared" / "paper" / "000_7862a649e005c25f.txt"


def test_names_of_the_tables_and_the_reference():
    assert REFERENCE == "MPC_p"
    assert CASE_TABLES == ("Table 3", "Table 4", "Table 5") and SWEEP_TABLE == "Table 1"
    assert ALL_METRICS[:len(TABLE_METRICS)] == TABLE_METRICS == ("nrmse", "iae", "u_l2", "du_l2", "itae")
    assert len(set(ALL_METRICS)) == len(ALL_METRICS)


def test_paper_tables_are_a_copy():
    first = paper_tables()
    first.loc[0, "value"] = -1.0
    assert paper_tables().loc[0, "value"] != -1.0


def test_paper_tables_hold_every_published_cell():
    paper = paper_tables()
    assert list(paper.columns) == ["table", "row", "metric", "value", "source"]
    assert len(paper) == 4 * 5 * 3 + 6 * 4 == 84
    assert not paper.duplicated(["table", "row", "metric"]).any()
    for t in ("Table 3", "Table 4", "Table 5"):
        cells = paper[paper["table"] == t]
        assert set(cells["row"]) == {"LQI", "PID", "MPC_o", "MPC_p"}
        assert set(cells["metric"]) == {"nrmse", "iae", "u_l2", "du_l2", "itae"}
        assert len(cells) == 20
    sweep = paper[paper["table"] == "Table 1"]
    assert list(dict.fromkeys(sweep["row"])) == [str(p) for p in SWEEP_ORDERS]  # the rows the code names
    assert set(sweep["metric"]) == {"rmse_tau", "mae_tau", "emax_tau", "std_tau"}
    assert all(r.source.startswith(r.table) and r.row in r.source for r in paper.itertuples())
    assert paper["value"].notna().all()


@pytest.mark.parametrize(("table", "row", "metric", "value"), [
    ("Table 5", "PID", "du_l2", 8.429),
    ("Table 1", "0", "rmse_tau", 1.0748),
    ("Table 1", "5", "std_tau", 0.2621),
    ("Table 1", "3", "emax_tau", 2.8850),
    ("Table 3", "LQI", "u_l2", 1167.550),
    ("Table 3", "MPC_p", "nrmse", 0.001),
    ("Table 3", "MPC_o", "itae", 5.279),
    ("Table 4", "MPC_p", "itae", 15.663),
    ("Table 4", "PID", "du_l2", 0.335),
    ("Table 5", "MPC_o", "u_l2", 3778.084),
    ("Table 5", "LQI", "iae", 1.902),
])
def test_paper_tables_spot_values(table, row, metric, value):
    paper = paper_tables()
    cell = paper[(paper["table"] == table) & (paper["row"] == row) & (paper["metric"] == metric)]
    assert cell["value"].tolist() == [value]


@pytest.mark.skipif(not PAPER_TEXT.is_file(), reason="paper text not available")
def test_paper_tables_match_the_paper_text():
    """Every cell against an independent parse of the printed tables."""
    lines = PAPER_TEXT.read_text(encoding="utf-8").splitlines()
    names = {"LQI": "LQI", "PID": "PID", "MPC _o": "MPC_o", "MPC _p": "MPC_p"}
    paper = paper_tables().set_index(["table", "row", "metric"])["value"]
    seen = 0
    for table, metrics in [("Table 1", ["rmse_tau", "mae_tau", "emax_tau", "std_tau"]),
                           *[(t, ["nrmse", "iae", "u_l2", "du_l2", "itae"]) for t in ("Table 3", "Table 4",
                                                                                          "Table 5")]]:
        start = next(i for i, line in enumerate(lines) if line.startswith(table + "."))
        body = [line.split("\t") for line in lines[start + 1:start + 12] if "\t" in line][1:]
        body = [cells for cells in body if cells[0] in names or re.fullmatch(r"\d", cells[0])][:6]
        for cells in body:
            row = names.get(cells[0], cells[0])
            for metric, text in zip(metrics, cells[1:], strict=True):
                assert paper[(table, row, metric)] == float(text), (table, row, metric)
                seen += 1
    assert seen == 84


def test_paper_table_is_wide_in_printed_order():
    t3 = paper_table("Table 3")
    assert list(t3.index) == ["LQI", "PID", "MPC_o", "MPC_p"]
    assert list(t3.columns) == ["nrmse", "iae", "u_l2", "du_l2", "itae"]
    assert t3.at["PID", "itae"] == 2.894


