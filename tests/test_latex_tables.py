"""The report's LaTeX tables, one file per table (report.write_latex_tables, latex_tables.py): a caption and a
unique label each, one tabular, one number of decimals per numeric column, mean +- std over seeds, the lowest value
of each metric column in bold (checked against the numbers), and a main.tex that inputs every table and compiles
(where a LaTeX engine is installed)."""

from __future__ import annotations

import math
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from motorbench import report
from motorbench.latex_tables import (
    TABULAR_BOX,
    Numbers,
    column_decimals,
    format_column,
    latex_escape,
    main_document,
    table_label,
    table_tex,
)
from motorbench.report import FolderResults, metrics_latex, write_latex_tables

from .test_report import results_root  # noqa: F401 - the fixture: three result folders (one- and three-seed cases)


def folder(seeds=(1, 2), name="Case II_calibrated"):
    rng = np.random.default_rng(0)
    rows = []
    for label, scale in (("LQI", 3.0), ("PID", 1.0), ("MPC_p", 2.0)):
        for seed in seeds:
            rows.append({"label": label, "type": "x", "seed": seed, "nrmse": scale * 0.01 + rng.normal(0, 1e-4),
                         "iae": scale * 1.5 + rng.normal(0, 0.01), "itae": 20.0 * scale, "u_l2": 1190.0 + scale,
                         "du_l2": 0.5 / scale})
    config = {"controllers": [{"label": "LQI"}, {"label": "PID"}, {"label": "MPC_p"}]}
    return FolderResults(name=name, config=config, manifest={}, metrics=pd.DataFrame(rows))


def body_rows(tex: str) -> list[list[str]]:
    """The cells of the rows between \\midrule and \\bottomrule."""
    body = tex.split(r"\midrule", 1)[1].split(r"\bottomrule", 1)[0]
    return [[c.strip() for c in line.strip()[:-2].split(" & ")] for line in body.strip().splitlines()]


NUMBER = re.compile(r"^(?:\\textbf\{)?([+]?(?:\$-\$)?\d+(?:\.(\d+))?)(?: \$\\pm\$ (\d+(?:\.(\d+))?))?(?:\\,\\%)?\}?$")


def parse_cell(cell: str) -> tuple[float, int, bool] | None:
    """(value, decimals, bold) of a numeric cell, None for text."""
    m = NUMBER.match(cell)
    if m is None:
        return None
    value = float(m.group(1).replace("$-$", "-"))
    decimals = len(m.group(2) or "")
    if m.group(3) is not None:
        assert len(m.group(4) or "") == decimals, cell  # the std has the mean's decimals
    return value, decimals, cell.startswith(r"\textbf{")


def test_several_seeds_give_mean_pm_std_one_decimals_per_column_and_the_best_in_bold():
    f = folder()
    tex = metrics_latex(f)
    assert r"\label{tab:case-ii-calibrated}" in tex and r"mean $\pm$ standard deviation over the seeds" in tex
    assert "lowest value of each column in bold" in tex
    rows = body_rows(tex)
    assert [r[0] for r in rows] == ["LQI", "PID", "MPC$_p$"]
    metrics = f.metrics
    for j, metric in enumerate(["nrmse", "iae", "u_l2", "du_l2", "itae"], start=1):
        column = [r[j] for r in rows]
        parsed = [parse_cell(c) for c in column]
        assert all(p is not None for p in parsed), column
        assert len({p[1] for p in parsed}) == 1  # one number of decimals
        by_label = metrics.groupby("label", sort=False)[metric]
        best = by_label.mean().idxmin()
        bold = [r[0] for r, p in zip(rows, parsed, strict=True) if p[2]]
        assert bold == [best.replace("MPC_p", "MPC$_p$")]
        d = max(column_decimals(list(by_label.mean())), 3)  # at least the paper's 3 decimals
        std = by_label.std(ddof=1)["PID"]
        plain = re.sub(r"\\textbf\{(.*)\}", r"\1", column[1])
        assert plain == f"{by_label.mean()['PID']:.{d}f} $\\pm$ {std:.{d}f}"


def test_one_seed_has_no_std():
    tex = metrics_latex(folder(seeds=(3,)))
    assert "$\\pm$" not in tex and "seed 3" in tex


def test_column_decimals_label_and_escape():
    assert column_decimals([0.0231, 1.5]) == 4 and column_decimals([1190.0, 1200.0]) == 0
    assert column_decimals([0.0, float("nan")]) == 0 and column_decimals([1e-9]) == 6
    assert table_label("MPC p / Case III") == "tab:mpc-p-case-iii"
    assert latex_escape("‖Δu‖₂ × 2 … ∞ ☃") == r"$\|$$\Delta$u$\|$$_2$ $\times$ 2 \ldots{} $\infty$ \symbol{9731}"


def test_format_column_marks_the_lowest_and_says_no_for_the_others():
    cells = format_column(Numbers([3.0, -1.25, math.nan, -1.25], best="min", signed=True, unit="%"))
    assert cells == [r"+3.00\,\%", r"\textbf{$-$1.25\,\%}", "--", r"\textbf{$-$1.25\,\%}"]
    assert format_column(Numbers([2.0, 1.0])) == ["2.00", "1.00"]  # no best: nothing bold
    # bold is the lowest value as shown: 1.0004 and 1.0001 both show as 1.000
    assert format_column(Numbers([1.0004, 1.0001, 1.2], best="min", decimals=3)) == [
        r"\textbf{1.000}", r"\textbf{1.000}", "1.200"]
    # one row per metric: decimals per metric, at least the minimum given
    assert format_column(Numbers([0.0231, 1167.55, 0.008], groups=["nrmse", "u_l2", "nrmse"],
                                 min_decimals={"u_l2": 3})) == ["0.02310", "1167.550", "0.00800"]
    with pytest.raises(ValueError, match="best"):
        Numbers([1.0], best="max")


def check_table_file(path: Path) -> str:
    """One table float: one tabular, caption, label tab:<stem>; in every column the numeric cells have one number
    of decimals, and bold cells (if any) are exactly the lowest values of the column."""
    tex = path.read_text(encoding="ascii")  # plain ASCII: compiles with pdflatex without unicode setup
    assert tex.count(r"\begin{tabular}") == tex.count(r"\end{tabular}") == 1, path
    assert tex.count(r"\begin{table}") == 1 and tex.count(r"\caption{") == 1, path
    labels = re.findall(r"\\label\{([^}]*)\}", tex)
    assert labels == [f"tab:{path.stem}"], path
    spec = tex.split(r"\begin{tabular}{", 1)[1].split("\n", 1)[0][:-1]  # the rest of the line, minus its }
    n_columns = len(re.findall(r"p\{[^}]*\}|[lcr]", spec))
    rows = body_rows(tex)
    assert all(len(r) == n_columns for r in rows), path
    header = [h.strip() for h in tex.split(r"\toprule", 1)[1].split(r"\midrule", 1)[0].strip()[:-2].split(" & ")]
    metric = header.index("Metric") if "Metric" in header else None  # one row per metric: decimals per metric
    for j in range(1, n_columns):
        parsed = [parse_cell(r[j]) for r in rows]
        numeric = [p for p in parsed if p is not None]
        if not numeric:
            continue
        bold = [p[0] for p in numeric if p[2]]
        if bold:
            assert set(bold) == {min(p[0] for p in numeric)}, (path, j)
        if len(numeric) == len([r for r in rows if r[j] != "--"]):  # a column set from numbers
            for group in {r[metric] if metric is not None else "" for r in rows}:
                decimals = {p[1] for p, r in zip(parsed, rows, strict=True)
                            if p is not None and (metric is None or r[metric] == group)}
                assert len(decimals) <= 1, (path, header[j], group, decimals)
    return tex


def test_every_table_of_the_report_has_its_own_file_with_a_unique_label(results_root, tmp_path):  # noqa: F811
    folders = sorted(results_root.iterdir())
    out = report.write_report(results=folders, out=tmp_path / "out" / "report.md")
    tables = out.with_name("report-tables")
    n_tables = out.with_suffix(".tex").read_text(encoding="utf-8").count(r"\begin{tabular}")
    files = sorted(p for p in tables.glob("*.tex") if p.name != "main.tex")
    assert len(files) == n_tables > 10
    texts = {p.stem: check_table_file(p) for p in files}
    assert {"case1", "case2", "case1-vs-paper", "case2-seed-statistics", "case2-paired", "case1-timing",
            "sweep-order-by-order", "sweep-order-closed-loop-by-order", "provenance"} <= set(texts)
    # the lowest mean of each metric column is bold; case2 (three seeds) has mean +- std, case1 (one seed) not
    assert r"$\pm$" in texts["case2"] and r"$\pm$" not in texts["case1"]
    metrics = report.load_folder(results_root / "case2").metrics
    means = metrics.groupby("label")["nrmse"].mean()
    nrmse = [r[1] for r in body_rows(texts["case2"])]
    assert [c.startswith(r"\textbf") for c in nrmse] == [v == means.min() for v in
                                                        means.reindex(["LQI", "PID", "MPC_o", "MPC_p"])]
    main = (tables / "main.tex").read_text(encoding="ascii")
    inputs = re.findall(r"\\input\{([^}]*)\}", main)
    assert sorted(inputs) == sorted(texts) and len(inputs) == len(set(inputs))
    assert main.startswith("%") and r"\documentclass{article}" in main and r"\usepackage{booktabs}" in main
    assert main.rstrip().endswith(r"\end{document}")


def test_keys_taken_twice_get_distinct_files(tmp_path):
    frame = pd.DataFrame({"a": ["x"], "b": ["1"]})
    blocks = [report.Table("One", frame, key="main"), report.Table("Two", frame, key="main"),
              report.Table("Three (no key)", frame)]
    files = write_latex_tables(blocks, tmp_path)
    assert [p.name for p in files] == ["main-2.tex", "main-3.tex", "three-no-key.tex", "main.tex"]


ENGINES = [e for e in ("pdflatex", "lualatex", "tectonic") if shutil.which(e)]


@pytest.mark.skipif(not ENGINES, reason="no LaTeX engine (pdflatex, lualatex, tectonic) on this machine")
def test_main_tex_compiles(results_root, tmp_path):  # noqa: F811
    out = report.write_report(results=sorted(results_root.iterdir()), out=tmp_path / "out" / "report.md")
    tables = out.with_name("report-tables")
    engine = ENGINES[0]
    command = [engine, "main.tex"] if engine == "tectonic" else [engine, "-interaction=nonstopmode", "-halt-on-error",
                                                                  "main.tex"]
    done = subprocess.run(command, cwd=tables, capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert (tables / "main.pdf").read_bytes().startswith(b"%PDF")


def test_tabular_is_boxed_by_a_macro_the_including_document_may_define():
    tex = table_tex(title="T", header=["a"], rows=[["x"]], align=["l"], label="tab:t")
    lines = tex.splitlines()
    start = lines.index(r"  \begin{tabular}{l}")
    assert lines[start - 2:start] == [f"  \\providecommand\\{TABULAR_BOX}[1]{{#1}}%", f"  \\{TABULAR_BOX}{{%"]
    assert lines[-2] == r"  \end{tabular}}" and tex.count("{") == tex.count("}")
    main = main_document(["t"])
    assert main.index(f"\\newcommand\\{TABULAR_BOX}") < main.index(r"\begin{document}") < main.index(r"\input{t}")


@pytest.mark.skipif(not ENGINES, reason="no LaTeX engine (pdflatex, lualatex, tectonic) on this machine")
def test_main_tex_fits_a_table_wider_than_the_page(tmp_path):
    header = [f"column {j}" for j in range(40)]
    (tmp_path / "wide.tex").write_text(table_tex(title="Wide", header=header, rows=[[f"{j}.0000" for j in range(40)]],
                                                 align=["r"] * 40, label="tab:wide"), encoding="ascii")
    main = main_document(["wide"])
    # the same document without main.tex's definition: the file's own identity box, so the table overflows
    plain = main.replace(main[main.index(f"\\newcommand\\{TABULAR_BOX}"):].split("\n")[0], "")

    def overfull(document: str, name: str) -> bool:
        (tmp_path / f"{name}.tex").write_text(document, encoding="ascii")
        engine = ENGINES[0]
        command = [engine, f"{name}.tex"] if engine == "tectonic" else [engine, "-interaction=nonstopmode",
                                                                        "-halt-on-error", f"{name}.tex"]
        done = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=300, check=False)
        assert done.returncode == 0, done.stdout[-3000:]
        return "Overfull \\hbox" in done.stdout + (tmp_path / f"{name}.log").read_text(errors="replace")

    assert overfull(plain, "plain") and not overfull(main, "main")
