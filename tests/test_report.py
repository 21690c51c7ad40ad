"""report.py: the paper's tables, side-by-side differences, Monte Carlo statistics, claims and the writers.

Results folders are synthetic, written by hand under tmp_path in the documented layout (results.py)."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from motorbench import report
from motorbench.claims import (
    NOT_EVALUATED,
    NOT_REPRODUCED,
    REPRODUCED,
    check_effort,
    check_lowest_error,
    check_no_retuning,
    check_order_jump,
    check_reductions,
    check_saturation,
    effective_filter,
    evaluate_claims,
)
from motorbench.formatting import fmt_number
from motorbench.paper import paper_table, paper_tables
from motorbench.report import side_by_side
from motorbench.results import ResultsTable

TYPES = {"LQI": "lqi", "PID": "pid", "MPC_o": "flat_mpc", "MPC_p": "flat_mpc"}


@pytest.fixture(autouse=True)
def _stay_out_of_cwd(tmp_path, monkeypatch):
    """Run in an empty folder of tmp_path: a stray relative write never reaches the real working directory
    (and the tests check that nothing lands there)."""
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)


# ----------------------------------------------------------------------------------------------------------
# Synthetic results folders
# ----------------------------------------------------------------------------------------------------------


def _manifest(name, labels, seeds, *, failed=()):
    controllers = {}
    for label in labels:
        counters = {"qp_solves": 40 * len(seeds), "qp_fast_path": 3960 * len(seeds), "qp_fallbacks": 0}
        controllers[label] = {
            "type": TYPES.get(label, "pid"), "seeds_ok": list(seeds), "seeds_failed": [],
            "step_time": {"median": 12.5e-6, "p99": 40e-6, "max": 1.5e-4, "mean": 14e-6,
                          "real_time_factor": 0.004},
            "counters": {"wall_time": 1.0, **(counters if TYPES.get(label) == "flat_mpc" else {})},
        }
    tasks = [{"key": f"{lab}@seed{s}", "label": lab, "seed": s, "status": "ok"}
             for lab in labels for s in seeds]
    tasks += [{"key": key, "status": "failed", "error": "SolverError: boom"} for key in failed]
    return {"format": "motorbench-results/1", "scenario": name, "motorbench": "0.1.0",
            "versions": {"python": "3.12.0", "numpy": "2.0"},
            "git": {"revision": "0123456789abcdef0123456789abcdef01234567", "dirty": True},
            "date": "2025-01-02T03:04:05+00:00", "seeds": list(seeds), "labels": list(labels),
            "status": "failed" if failed else "ok", "tasks": tasks, "controllers": controllers}


def _config(name, labels, seeds, paper_table=None, mpc_params=None):
    return {"name": name, "description": f"synthetic {name}", "paper_table": paper_table, "seed": seeds[0],
            "seeds": list(seeds) if len(seeds) > 1 else None, "sampling_time": 0.01, "duration": 1.0,
            "input_limits": {"min": -48.0, "max": 48.0},
            "controllers": [{"label": lab, "type": TYPES.get(lab, "pid"),
                             "params": dict(mpc_params or {}) if lab == "MPC_p" else {}} for lab in labels]}


def write_case(root, name, table, *, paper_table=None, seeds=(1,), noise=None, mpc_params=None, failed=()):
    """A comparison folder whose metrics per (label, seed) are ``table`` (wide, index = labels) + noise."""
    folder = Path(root) / name
    folder.mkdir(parents=True)
    labels = list(table.index)
    rows = []
    for label in labels:
        for i, seed in enumerate(seeds):
            row = {"label": label, "type": TYPES.get(label, "pid"), "seed": seed}
            for metric in table.columns:
                extra = 0.0 if noise is None else noise[label][i]
                row[metric] = float(table.at[label, metric]) * (1 + extra)
            rows.append(row)
    ResultsTable.from_records(rows).write_csv(folder / "metrics.csv")
    (folder / "config.yaml").write_text(yaml.safe_dump(_config(name, labels, seeds, paper_table, mpc_params)))
    (folder / "manifest.json").write_text(json.dumps(_manifest(name, labels, seeds, failed=failed)))
    return folder


def write_sweep(root, name, sweep, *, paper_table="Table 1", closed_loop=None):
    folder = Path(root) / name
    folder.mkdir(parents=True)
    sweep.to_csv(folder / "order_sweep.csv", index=False)
    if closed_loop is not None:
        closed_loop.to_csv(folder / "order_sweep_closed_loop.csv", index=False)
    config = _config(name, ["MPC_p"], (3,), paper_table, {"horizon": 20})
    (folder / "config.yaml").write_text(yaml.safe_dump(config))
    manifest = _manifest(name, [], (3,))
    manifest.pop("controllers")
    (folder / "manifest.json").write_text(json.dumps(manifest))
    return folder


def paper_case(table_name):
    wide = paper_table(table_name).copy()
    wide.index = list(wide.index)
    return wide


def paper_sweep():
    wide = paper_table("Table 1").reset_index().rename(columns={"row": "order"})
    wide["order"] = wide["order"].astype(int)
    return wide


# ----------------------------------------------------------------------------------------------------------
# Side by side
# ----------------------------------------------------------------------------------------------------------


def test_side_by_side_relative_differences_by_hand():
    paper = paper_table("Table 4")
    ours = pd.DataFrame({"nrmse": [0.0231, 0.0070], "iae": [1.952, 0.6597], "u_l2": [1196.132, 1220.0],
                         "du_l2": [0.164, 0.188], "itae": [35.507, 15.663]}, index=["LQI", "MPC_p"])
    sbs = side_by_side(ours, paper).set_index(["row", "metric"])
    assert len(sbs) == 20  # every published cell, even for rows we do not have
    assert sbs.loc[("LQI", "nrmse"), "rel_diff"] == pytest.approx(0.0231 / 0.022 - 1)  # +5 %
    assert sbs.loc[("LQI", "nrmse"), "rel_diff"] == pytest.approx(0.05)
    assert sbs.loc[("MPC_p", "iae"), "rel_diff"] == pytest.approx(-0.1)  # 0.6597 / 0.733 - 1
    assert sbs.loc[("MPC_p", "u_l2"), "rel_diff"] == pytest.approx(1220.0 / 1196.051 - 1)
    assert sbs.loc[("LQI", "itae"), "rel_diff"] == pytest.approx(0.0)
    assert math.isnan(sbs.loc[("PID", "nrmse"), "ours"]) and math.isnan(sbs.loc[("PID", "nrmse"), "rel_diff"])
    assert sbs.loc[("PID", "nrmse"), "paper"] == 0.017


def test_side_by_side_matches_orders_of_table_1():
    ours = paper_sweep().set_index("order") * 1.02
    sbs = side_by_side(ours, paper_table("Table 1"))
    assert len(sbs) == 24
    assert np.allclose(sbs["rel_diff"], 0.02)


def test_number_formatting_follows_the_paper_without_hiding_differences():
    assert fmt_number(1167.55, 3) == "1167.550"
    assert fmt_number(0.021, 3) == "0.021"
    assert fmt_number(0.0231, 3) == "0.0231"  # three significant digits, not "0.023"
    assert fmt_number(0.0010, 3) == "0.001"  # equal to the paper: printed like the paper
    assert fmt_number(0.0014, 3) == "0.0014"  # not "0.001": differs from the paper's 0.001
    assert fmt_number(1.0748, 4) == "1.0748"
    assert fmt_number(float("nan"), 3) == "–"
    assert report._fmt_rel(0.1) == "+10.0 %"
    assert report._fmt_rel(-0.0004) == "-0.04 %"


# ----------------------------------------------------------------------------------------------------------
# Claims
# ----------------------------------------------------------------------------------------------------------


def test_lowest_error_reproduced_when_mpc_p_is_best():
    cases = {t: paper_case(t) for t in ("Table 3", "Table 4", "Table 5")}
    check = check_lowest_error(cases)
    assert check.verdict == REPRODUCED
    assert "Table 3" in check.text and "0.008 (PID)" in check.text


def test_lowest_error_not_reproduced_names_the_offending_numbers():
    good = paper_case("Table 3")
    bad = paper_case("Table 4")
    bad.loc["PID", "itae"] = 12.0  # below MPC_p's 15.663
    check = check_lowest_error({"case1": good, "case2": bad})
    assert check.verdict == NOT_REPRODUCED
    assert "case2" in check.text and "ITAE MPC_p 15.663 not below PID 12.000" in check.text
    assert check_lowest_error({}).verdict == NOT_EVALUATED
    assert check_lowest_error({"only": good.loc[["MPC_p"]]}).verdict == NOT_EVALUATED


def _case(nrmse, itae, u=(100.0, 100.0, 100.0)):
    labels = ["LQI", "PID", "MPC_p"]
    return pd.DataFrame({"nrmse": nrmse, "iae": [1.0, 1.0, 0.5], "u_l2": list(u), "du_l2": [0.1] * 3,
                         "itae": itae}, index=labels)


def test_reductions_are_judged_against_the_strongest_baseline_of_each_case():
    # case A: vs the strongest baseline (PID): NRMSE 1 - 0.2/0.5 = 60 %, ITAE 1 - 2/5 = 60 %; vs LQI 80 %
    # case B: NRMSE 1 - 0.25/0.5 = 50 %, ITAE 1 - 3/5 = 40 % (exactly the thresholds)
    cases = {"A": _case([1.0, 0.5, 0.2], [10.0, 5.0, 2.0]), "B": _case([0.5, 0.5, 0.25], [5.0, 5.0, 3.0])}
    check = check_reductions(cases)
    assert check.verdict == REPRODUCED
    assert "NRMSE vs the strongest baseline: A 60.0 % (PID), B 50.0 % (LQI); lowest 50.0 % (B) ≥ 50.0 %" in check.text
    assert '"up to" over every baseline, not judged: 80.0 % (A vs LQI)' in check.text
    assert check_reductions({}).verdict == NOT_EVALUATED


def test_reductions_not_reproduced_when_only_a_weak_baseline_is_beaten():
    """Constructed to fail: MPC_p is 90 % below the weak LQI in every case but only 10 % below PID in case B; the
    "up to" reading over every baseline would pass it, the judged strongest-baseline reading must not."""
    cases = {"A": _case([1.0, 0.4, 0.1], [10.0, 4.0, 1.0]), "B": _case([1.0, 0.111, 0.1], [10.0, 1.11, 1.0])}
    check = check_reductions(cases)
    assert check.verdict == NOT_REPRODUCED
    assert "lowest 9.9 % (B) < 50.0 %" in check.text and '"up to" over every baseline, not judged: 90.0 %' in check.text
    # worse than the strongest baseline (the paper-literal situation): a negative reduction, not reproduced
    worse = {"A": _case([1.0, 0.01, 0.2], [10.0, 0.1, 2.0])}
    assert check_reductions(worse).verdict == NOT_REPRODUCED
    # the paper's own tables pass: strongest-baseline reductions 58.8-87.5 % (NRMSE) and 44.7-49.2 % (ITAE)
    paper_check = check_reductions({t: paper_case(t) for t in ("Table 3", "Table 4", "Table 5")})
    assert paper_check.verdict == REPRODUCED
    assert "lowest 58.8 % (Table 4)" in paper_check.text and "lowest 44.7 % (Table 4)" in paper_check.text


def test_order_sweep_claims():
    table1 = paper_sweep().set_index("order")
    assert check_order_jump({"s": table1}).verdict == REPRODUCED
    assert "0.249" in check_order_jump({"s": table1}).text  # 0.2675 / 1.0748
    sat = check_saturation({"s": table1})
    assert sat.verdict == REPRODUCED and "0.38 % (p=2→3)" in sat.text
    flat = table1.copy()
    flat.loc[1, "rmse_tau"] = 0.6  # > 0.5 * 1.0748
    flat.loc[4, "rmse_tau"] = 0.2  # 0.2630 -> 0.2 is -24 %
    assert check_order_jump({"s": flat}).verdict == NOT_REPRODUCED
    sat = check_saturation({"s": flat})
    assert sat.verdict == NOT_REPRODUCED and "p=4→5" in sat.text  # 0.2 -> 0.2626: +31 %
    assert check_order_jump({"s": table1.loc[[2, 3]]}).verdict == NOT_EVALUATED
    assert check_saturation({"s": table1.loc[[0, 1, 2]]}).verdict == NOT_EVALUATED


def test_effort_claim():
    assert check_effort({"A": _case([1, 1, 1], [1, 1, 1], u=(100.0, 101.0, 101.9))}).verdict == REPRODUCED
    check = check_effort({"A": _case([1, 1, 1], [1, 1, 1], u=(100.0, 103.0, 101.0))})
    assert check.verdict == NOT_REPRODUCED and "3.00 %" in check.text
    assert check_effort({}).verdict == NOT_EVALUATED


def test_no_retuning_claim_on_the_settings():
    same = {"A": {"type": "flat_mpc", "horizon": 20}, "B": {"type": "flat_mpc", "horizon": 20}}
    assert check_no_retuning(same).verdict == REPRODUCED
    other = {**same, "C": {"type": "flat_mpc", "horizon": 50}}
    check = check_no_retuning(other)
    assert check.verdict == NOT_REPRODUCED and "horizon" in check.text and "C=50" in check.text
    assert check_no_retuning({"A": same["A"], "B": None}).verdict == NOT_EVALUATED
    # covariance parameters are not compared as written (only through the filter in real time)
    scaled = {"A": {"type": "flat_mpc", "qw_scale": 1.0}, "B": {"type": "flat_mpc", "qw_scale": 2.0}}
    assert check_no_retuning(scaled).verdict == REPRODUCED


def _mpc_config(Ts, **params):
    return {"sampling_time": Ts, "controllers": [{"label": "MPC_p", "type": "flat_mpc", "params": params}]}


def test_no_retuning_claim_compares_the_filter_in_real_time():
    """Constructed to fail: identical config text at 10 ms and 1 ms (the print's per-sample (74)-(75)) is a
    different filter in real time (Qw of d_4 differs by 10^9); carried by reference_sampling_time it is the same."""
    literal = {n: effective_filter(_mpc_config(ts)) for n, ts in (("II", 0.01), ("III", 0.001))}
    settings = dict.fromkeys(literal, {"type": "flat_mpc"})
    check = check_no_retuning(settings, literal)
    assert check.verdict == NOT_REPRODUCED and "1e+09" in check.text
    carried = {n: effective_filter(_mpc_config(ts, reference_sampling_time=0.01, qw_scale=7e-10,
                                                      p0_scale=1e-5))
               for n, ts in (("II", 0.01), ("III", 0.001))}
    check = check_no_retuning(settings, carried)
    assert check.verdict == REPRODUCED and "×1 " in check.text and "poles (shown, not judged)" in check.text
    # the continuous-time equivalents by hand: Qw of d_j / Ts^(2j+1), P(0) of d_j / Ts^(2j)
    f = literal["II"]
    assert f.qc[2] == pytest.approx(1e8 / 0.01) and f.qc[6] == pytest.approx(1.0 / 0.01**9)
    assert f.p0[0] == pytest.approx(1e-4) and f.p0[3] == pytest.approx(1e8 / 0.01**2)
    assert check_no_retuning(settings, {"II": literal["II"], "III": None}).verdict == NOT_EVALUATED


def test_resolved_params_fill_in_the_defaults():
    written = {"controllers": [{"label": "MPC_p", "type": "flat_mpc", "params": {}}]}
    explicit = {"controllers": [{"label": "MPC_p", "type": "flat_mpc", "params": {"horizon": 100}}]}
    assert report.resolved_params(written) == report.resolved_params(explicit)
    assert report.resolved_params(written)["horizon"] == 100
    assert report.resolved_params({"controllers": []}) is None


def test_claims_without_inputs_are_not_evaluated_but_show_the_papers_numbers():
    claims = evaluate_claims({}, {}, {})
    assert [c.key for c in claims] == list("abcdef")
    assert all(c.verdict == NOT_EVALUATED for c in claims)
    by_key = {c.key: c for c in claims}
    assert by_key["a"].paper.startswith("holds")
    # the paper's own reductions against the strongest baseline (Table 3 vs PID): 1 - 0.001/0.008, 1 - 1.470/2.894
    assert f"{100 * (1 - 0.001 / 0.008):.1f} %" in by_key["b"].paper
    assert f"{100 * (1 - 1.470 / 2.894):.1f} %" in by_key["b"].paper
    assert by_key["f"].paper.startswith("stated in the text") and "1e+09" in by_key["f"].paper
    assert by_key["c"].paper.startswith("holds") and by_key["d"].paper.startswith("holds")
    assert by_key["e"].paper.startswith("holds")


# ----------------------------------------------------------------------------------------------------------
# The written report
# ----------------------------------------------------------------------------------------------------------


@pytest.fixture
def results_root(tmp_path):
    root = tmp_path / "results"
    ours3 = paper_case("Table 3")
    ours3.loc["LQI", "nrmse"] = 0.0231  # +10 % against the paper's 0.021
    ours3["rmse_tau"] = [math.nan, math.nan, 0.5, 0.25]
    write_case(root, "case1", ours3, paper_table="Table 3", mpc_params={"horizon": 100})
    noise = {lab: [0.0, 0.02, -0.02] for lab in ("LQI", "PID", "MPC_o", "MPC_p")}
    noise["PID"] = [0.0, -0.1, 0.1]
    write_case(root, "case2", paper_case("Table 4"), paper_table="Table 4", seeds=(1, 2, 3), noise=noise,
               mpc_params={}, failed=["MPC_o@seed9"])
    closed = pd.DataFrame({"order": [0, 4], "nrmse": [0.01, 0.005], "iae": [1.0, 0.5],
                           "rmse_tau": [1.0, 0.3]})
    write_sweep(root, "sweep-order", paper_sweep(), closed_loop=closed)
    return root


def claim_lines(md):
    """The claims table's rows of a Markdown report, by claim key."""
    claims = md.split("## Claims of the paper")[1]
    return {line.split(")")[0].lstrip("| ("): line for line in claims.splitlines() if line.startswith("| (")}


def test_write_report_files(results_root, tmp_path):
    folders = sorted(p for p in results_root.iterdir())
    out = report.write_report(results=folders, out=tmp_path / "out" / "report.md")
    assert out == tmp_path / "out" / "report.md"
    md = out.read_text(encoding="utf-8")
    assert (tmp_path / "out" / "report.csv").is_file() and (tmp_path / "out" / "report.tex").is_file()
    assert not any(Path.cwd().iterdir())  # nothing written to the working directory

    # provenance first
    head = md.split("## case1")[0]
    assert head.startswith("# motorbench report\n\n## Provenance")
    assert "motorbench 0.1.0" in head and "report generated:" in head
    assert "code generating this report: git" in head
    assert "numpy" in head and "machine:" in head
    assert "0123456789ab (dirty working tree)" in head and "2025-01-02T03:04:05+00:00" in head
    assert "| case2 | comparison | Table 4 |" in head and "1, 2, 3" in head

    # metrics in the paper's column order, then estimation metrics; config order of controllers
    assert "| Controller | NRMSE | IAE | ‖u‖₂ | ‖Δu‖₂ | ITAE | RMSE_τ | MAE_τ | e_max,τ | STD_τ |" not in md
    assert "| Controller | NRMSE | IAE | ‖u‖₂ | ‖Δu‖₂ | ITAE | RMSE_τ |" in md
    assert "| LQI | 0.0231 | 1.380 | 1167.550 | 0.159 | 22.745 | – |" in md
    assert "| MPC_p | 0.001 | 0.087 | 1168.010 | 0.251 | 1.470 | 0.2500 |" in md
    # side by side with the relative difference
    assert "**case1 beside the paper's Table 3**" in md
    assert "| LQI | NRMSE | 0.0231 | 0.021 | +10.0 % | no |" in md
    assert "| PID | ITAE | 2.894 | 2.894 | +0.00 % | yes |" in md
    # step times
    assert "| MPC_p | 1/0 | 12.5 | 40.0 | 150.0 | 0.004 | 40 | 3960 | 0 |" in md
    assert "| LQI | 1/0 | 12.5 | 40.0 | 150.0 | 0.004 | – | – | – |" in md
    # Monte Carlo only for case2
    assert "Monte Carlo statistics of case2" in md and "Monte Carlo statistics of case1" not in md
    assert "Paired comparison of MPC_p with each controller in case2" in md
    assert "| PID | NRMSE | 3 |" in md and "3/3 (100 %)" in md
    assert "Failed tasks (no metrics): MPC_o@seed9: SolverError: boom" in md
    # the order sweep in Table 1's layout, beside the paper
    assert "| p | RMSE_τ | MAE_τ | e_max,τ | STD_τ |" in md
    assert "| 0 | 1.0748 | 0.7593 | 3.9094 | 1.0523 |" in md
    assert "| p = 4 | RMSE_τ | 0.2626 | 0.2626 | +0.00 % | yes |" in md
    assert "Closed-loop order sweep of sweep-order" in md
    # claims
    claims = md.split("## Claims of the paper")[1]
    for key in "abcdef":
        assert f"({key})" in claims
    lines = claim_lines(md)
    for key in "acde":
        assert "| reproduced |" in lines[key]
    assert "| reproduced |" in lines["b"]  # paper-like numbers: 95 % NRMSE reduction
    assert "| reproduced |" in lines["f"]  # {} and {horizon: 100}: the same params once defaults are filled


def test_write_report_csv_long_format(results_root, tmp_path):
    out = report.write_report(results=sorted(results_root.iterdir()), out=tmp_path / "r.md")
    csv = pd.read_csv(out.with_suffix(".csv"), keep_default_na=False, na_values=[""])
    assert list(csv.columns) == ["folder", "table", "row", "metric", "ours", "paper", "rel_diff"]
    cell = csv[(csv["folder"] == "case1") & (csv["row"] == "LQI") & (csv["metric"] == "nrmse")].iloc[0]
    assert cell["table"] == "Table 3" and cell["paper"] == 0.021
    assert cell["rel_diff"] == pytest.approx(0.1)
    est = csv[(csv["folder"] == "case1") & (csv["row"] == "MPC_p") & (csv["metric"] == "rmse_tau")].iloc[0]
    assert est["ours"] == 0.25 and math.isnan(est["paper"])
    sweep = csv[(csv["folder"] == "sweep-order") & (csv["table"] == "Table 1")]
    assert len(sweep) == 24 and np.allclose(sweep["rel_diff"], 0.0)
    assert (csv["table"] == "order_sweep_closed_loop").sum() == 6
    # case2: means over its three seeds
    pid = csv[(csv["folder"] == "case2") & (csv["row"] == "PID") & (csv["metric"] == "itae")].iloc[0]
    assert pid["ours"] == pytest.approx(28.322)


def test_write_report_latex_uses_booktabs(results_root, tmp_path):
    out = report.write_report(results=sorted(results_root.iterdir()), out=tmp_path / "r.md")
    tex = out.with_suffix(".tex").read_text(encoding="utf-8")
    n = tex.count(r"\begin{tabular}")
    assert n >= 8
    assert tex.count(r"\toprule") == tex.count(r"\midrule") == tex.count(r"\bottomrule") == n
    assert tex.count(r"\end{tabular}") == n
    assert r"$\|u\|_2$" in tex and r"MPC$_p$" in tex and r"+10.00\,\%" in tex
    assert "‖" not in tex and "τ" not in tex and "–" not in tex
    # the one-file version is the table files one after the other, in main.tex's order, each label once
    tables = out.with_name("r-tables")
    stems = re.findall(r"\\input\{([^}]*)\}", (tables / "main.tex").read_text(encoding="ascii"))
    assert len(stems) == n
    assert tex.split("\n", 1)[1] == "\n".join((tables / f"{stem}.tex").read_text(encoding="ascii") for stem in stems)
    labels = re.findall(r"\\label\{([^}]*)\}", tex)
    assert len(labels) == n == len(set(labels))


def test_claims_judged_on_the_written_folders(tmp_path):
    root = tmp_path / "res"
    bad = paper_case("Table 5")
    bad.loc["PID", "nrmse"] = 0.005  # below MPC_p's 0.006
    write_case(root, "c1", paper_case("Table 3"), paper_table="Table 3", mpc_params={"horizon": 20})
    write_case(root, "c3", bad, paper_table="Table 5", mpc_params={"horizon": 30})
    out = report.write_report(results=sorted(root.iterdir()), out=tmp_path / "r.md")
    lines = claim_lines(out.read_text(encoding="utf-8"))
    assert "| not reproduced |" in lines["a"]
    assert "c3 (Table 5): NRMSE MPC_p 0.006 not below PID 0.005" in lines["a"]
    assert "| not reproduced |" in lines["f"] and "horizon" in lines["f"]
    assert "| not evaluated |" in lines["c"] and "| not evaluated |" in lines["d"]


def test_write_report_rejects_non_results_folders(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(report.ConfigError, match="not a results folder"):
        report.write_report(results=[tmp_path / "empty"], out=tmp_path / "r.md")


def test_report_with_no_folders_still_opens_with_provenance(tmp_path):
    out = report.write_report(results=[], out=tmp_path / "sub" / "r.md")
    md = out.read_text(encoding="utf-8")
    assert md.startswith("# motorbench report\n\n## Provenance")
    assert "No results folders were given." in md and md.count("| not evaluated |") == 6
    assert "- compiled kernels loaded: box_kernel " in md


def test_provenance_says_which_kernels_were_loaded():
    def line(kernels):
        blocks = report.provenance_blocks({"kernels": kernels}, "2026-01-01", [])
        text = next(b.text for b in blocks if isinstance(b, report.Text))
        return next(t for t in text.splitlines() if t.startswith("- compiled kernels loaded:"))

    assert line({"box_kernel": True, "dual_kernel": False}) == (
        "- compiled kernels loaded: box_kernel yes, dual_kernel no (the Python path)")
    assert line(None) == "- compiled kernels loaded: not recorded"


def test_claims_are_judged_per_variant():
    def folder(name, variant, mpc_nrmse):
        metrics = pd.DataFrame({"label": ["PID", "MPC_p"], "type": ["pid", "flat_mpc"], "seed": [1, 1],
                                "nrmse": [0.01, mpc_nrmse], "iae": [1.0, 0.5], "itae": [10.0, 5.0],
                                "u_l2": [100.0, 100.5], "du_l2": [0.1, 0.2]})
        config = {"name": name, "variant": variant, "paper_table": "Table 4",
                  "controllers": [{"label": "PID", "type": "pid"}, {"label": "MPC_p", "type": "flat_mpc"}]}
        return report.FolderResults(name=name, config=config, manifest={}, metrics=metrics)

    blocks = report.claims_blocks([folder("a", "good", 0.005), folder("b", "bad", 0.02)], paper_tables())
    titles = [b.text for b in blocks if isinstance(b, report.Heading)]
    assert titles == ["Claims of the paper", "Claims: variant good", "Claims: variant bad"]
    tables = [b for b in blocks if isinstance(b, report.Table)]
    verdict_a = tables[0].frame.set_index("Claim").Verdict.iloc[0]
    verdict_b = tables[1].frame.set_index("Claim").Verdict.iloc[0]
    assert (verdict_a, verdict_b) == ("reproduced", "not reproduced")
