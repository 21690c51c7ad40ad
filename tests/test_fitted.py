"""data/fitted_values.yaml: every entry names published cells that exist and config keys the variant's configs have."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from motorbench.fitted import FITTED, PREDICTED, cell_roles, fitted_values, markdown_table, values_of
from motorbench.paper import paper_tables
from motorbench.report import resolved_params
from motorbench.scenario import load_scenario

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
VARIANT_CONFIGS = {
    "calibrated": ["case1.yaml", "case2.yaml", "case3.yaml"],
    "forensic": ["case1-forensic.yaml", "case2-forensic.yaml", "case3-forensic.yaml"],
    "paper-literal": ["case1-paper-literal.yaml", "case2-paper-literal.yaml", "case3-paper-literal.yaml"],
}


def _has_key(tree: dict, key: str) -> bool:
    parts = key.split(".")
    if parts[0] == "controllers" and len(parts) == 4 and parts[2] == "params":
        resolved = resolved_params(tree, parts[1])  # params with the controller's defaults filled in
        return resolved is not None and parts[3] in resolved
    node: object = tree
    for part in key.split("."):
        m = re.fullmatch(r"(\w+)\[(\d+)\]", part)
        name, index = (m.group(1), int(m.group(2))) if m else (part, None)
        if isinstance(node, list):
            node = next((c for c in node if isinstance(c, dict) and c.get("label") == name), None)
        elif isinstance(node, dict) and name in node:
            node = node[name]
        else:
            return False
        if node is None:
            return False
        if index is not None:
            if not isinstance(node, list) or index >= len(node):
                return False
            node = node[index]
    return True


def test_every_entry_names_existing_cells_and_variants():
    paper = paper_tables()
    for v in fitted_values():
        assert set(v.variants) <= set(VARIANT_CONFIGS), v.name
        if v.kind == "CHOICE":
            assert v.cells == (), v.name
        else:
            assert v.expand(paper), f"{v.name}: no published cell matches"


@pytest.mark.parametrize("variant", list(VARIANT_CONFIGS))
def test_every_key_exists_in_the_variants_configs(variant):
    trees = [load_scenario(CONFIGS / name).to_dict() for name in VARIANT_CONFIGS[variant]]
    for v in values_of(variant):
        for key in v.keys:
            assert any(_has_key(t, key) for t in trees), f"{variant}: {v.name}: {key}"  # some keys are per case


def test_cell_roles_partition_the_published_cells():
    paper = paper_tables()
    roles = cell_roles("calibrated", paper)
    assert len(roles) == len(paper) and set(roles.role) == {FITTED, PREDICTED}
    by = roles.set_index(["table", "row", "metric"])
    # the noise-floor cells are fitted (T), Table 3's tracking cells of MPC_p are predicted
    assert by.loc[("Table 5", "MPC_p", "itae"), "role"] == FITTED
    assert "simulation length T" in by.loc[("Table 5", "MPC_p", "itae"), "fitted_by"]
    assert by.loc[("Table 3", "MPC_p", "itae"), "role"] == PREDICTED
    # Table 1's saturation rows are the qw_steps[1] fit
    assert "Kalman qw_steps[1]" in by.loc[("Table 1", "4", "rmse_tau"), "fitted_by"]
    # the forensic load gain makes Table 3's ||u||2 fitted there, not in the calibrated variant
    assert by.loc[("Table 3", "LQI", "u_l2"), "role"] == PREDICTED
    forensic = cell_roles("forensic", paper).set_index(["table", "row", "metric"])
    assert forensic.loc[("Table 3", "LQI", "u_l2"), "role"] == FITTED
    # no values: every cell predicted
    assert set(cell_roles("calibrated", paper, values=[]).role) == {PREDICTED}


def test_docs_show_the_table_of_the_data_file():
    """docs/reproduction.md shows data/fitted_values.yaml as `python -m motorbench.fitted` prints it."""
    docs = (Path(__file__).resolve().parents[1] / "docs" / "reproduction.md").read_text(encoding="utf-8")
    assert markdown_table() in docs
