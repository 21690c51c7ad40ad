"""One LaTeX file per metrics table (report.write_metric_tables): label, decimals per column, mean +- std, best."""

import re
from pathlib import Path

import numpy as np
import pandas as pd

from motorbench.report import FolderResults, column_decimals, metrics_latex, table_label, write_metric_tables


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


def cells(tex):
    body = [line for line in tex.splitlines() if line.strip().endswith(r"\\") and "Controller" not in line]
    return [[c.strip() for c in line.strip()[:-2].split("&")] for line in body]


def test_several_seeds_give_mean_pm_std_one_decimals_per_column_and_the_best_in_bold():
    f = folder()
    tex = metrics_latex(f)
    assert r"\label{tab:case-ii-calibrated}" in tex and "mean $\\pm$ std over 2 seeds" in tex
    rows = cells(tex)
    assert [r[0] for r in rows] == ["LQI", "PID", "MPC$_p$"]
    metrics = f.metrics
    for j, metric in enumerate(["nrmse", "iae", "u_l2", "du_l2", "itae"], start=1):
        column = [r[j] for r in rows]
        plain = [re.sub(r"\\textbf\{(.*)\}", r"\1", c) for c in column]
        means = [p.split(" $\\pm$ ")[0] for p in plain]
        assert len({len(m.split(".")[1]) if "." in m else 0 for m in means}) == 1  # one number of decimals
        by_label = metrics.groupby("label", sort=False)[metric]
        best = by_label.mean().idxmin()
        bold = [r[0] for r, c in zip(rows, column, strict=True) if c.startswith(r"\textbf")]
        assert bold == [best.replace("MPC_p", "MPC$_p$")]
        d = column_decimals(list(by_label.mean()))
        std = by_label.std(ddof=1)["PID"]
        assert plain[1] == f"{by_label.mean()['PID']:.{d}f} $\\pm$ {std:.{d}f}"


def test_one_seed_has_no_std_and_the_files_are_written(tmp_path):
    tex = metrics_latex(folder(seeds=(3,)))
    assert "$\\pm$" not in tex and "seed 3" in tex
    files = write_metric_tables([folder(), folder(seeds=(3,), name="one seed")], tmp_path / "tables")
    assert [p.name for p in files] == ["case-ii-calibrated.tex", "one-seed.tex"]
    assert all(Path(p).read_text().startswith("% motorbench") for p in files)


def test_column_decimals_and_label():
    assert column_decimals([0.0231, 1.5]) == 4 and column_decimals([1190.0, 1200.0]) == 0
    assert column_decimals([0.0, float("nan")]) == 0 and column_decimals([1e-9]) == 6
    assert table_label("MPC p / Case III") == "tab:mpc-p-case-iii"
