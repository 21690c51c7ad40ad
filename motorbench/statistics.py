"""Monte Carlo statistics over seeds: confidence intervals of the mean and paired comparisons (scipy.stats).

``seed_statistics`` gives, per controller and metric, the mean over seeds and its 95 % Student-t interval
(``scipy.stats.ttest_1samp(...).confidence_interval``); ``paired_comparison`` compares the reference controller
with every other one over their common seeds: the mean paired difference, its 95 % interval and the two-sided
p-value of the paired t-test (``scipy.stats.ttest_rel``). Seeds are common random numbers (the same realisation
for every controller), which is what makes the paired test the right one.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence

import numpy as np
import pandas as pd

from .paper import ALL_METRICS, REFERENCE

__all__ = [
    "LEVEL",
    "defined_metrics",
    "metric_columns",
    "ordered_labels",
    "paired_comparison",
    "seed_statistics",
    "several_seeds",
]

#: Confidence level of every interval.
LEVEL = 0.95

SEED_STATISTICS_COLUMNS = ["label", "metric", "n", "mean", "std", "ci_low", "ci_high"]
PAIRED_COLUMNS = ["other", "metric", "n", "mean_reference", "mean_other", "mean_diff", "ci_low", "ci_high",
                  "p_value", "frac_better"]


def ordered_labels(frame: pd.DataFrame, labels: Sequence[str] = ()) -> list[str]:
    """The labels of ``frame``: those of ``labels`` first (in that order), then the others in first-seen order."""
    present = list(dict.fromkeys(frame["label"]))
    return [lab for lab in labels if lab in present] + [lab for lab in present if lab not in labels]


def defined_metrics(frame: pd.DataFrame, names: Sequence[str]) -> list[str]:
    """The metrics of ``names`` that are columns of ``frame`` with at least one finite value."""
    return [n for n in names if n in frame.columns and pd.to_numeric(frame[n], errors="coerce").notna().any()]


def metric_columns(metrics: pd.DataFrame) -> list[str]:
    """The metric columns of a metrics table: the known ones in display order, then further numeric columns."""
    extras = [c for c in metrics.columns if c not in (*ALL_METRICS, "label", "type", "seed")
              and pd.api.types.is_numeric_dtype(metrics[c])]
    return defined_metrics(metrics, ALL_METRICS) + defined_metrics(metrics, extras)  # all-NaN extras: none to show


def several_seeds(metrics: pd.DataFrame) -> bool:
    """True if some controller of the table ran more than one seed."""
    return bool(len(metrics)) and int(metrics.groupby("label")["seed"].nunique().max()) > 1


def _t_test(values: np.ndarray, other: np.ndarray | None = None) -> tuple[float, float, float]:
    """(ci_low, ci_high, p_value): the t-interval of the mean of ``values`` (one-sample test against 0) or, with
    ``other``, of the mean of ``values - other`` (paired test); NaN with fewer than two values.

    Identical values (std 0) give the degenerate interval [mean, mean]; scipy warns about the precision of
    such data, which is exact here, so that warning is silenced.
    """
    if values.size < 2:
        return math.nan, math.nan, math.nan
    from scipy import stats  # deferred: scipy.stats costs ~1 s to import, and only multi-seed runs need it

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Precision loss occurred", category=RuntimeWarning)
        result = stats.ttest_1samp(values, 0.0) if other is None else stats.ttest_rel(values, other)
        ci = result.confidence_interval(LEVEL)
    return float(ci.low), float(ci.high), float(result.pvalue)


def seed_statistics(metrics_df: pd.DataFrame) -> pd.DataFrame:
    """Per controller and metric over seeds: ``label, metric, n, mean, std`` (ddof=1) and the 95 % confidence
    interval of the mean from the t-distribution, ``ci_low, ci_high`` (NaN with fewer than two seeds).

    Labels in first-seen order, metrics in the paper's order (then further metric columns); NaN values (e.g.
    the estimation metrics of a controller without an estimator) are left out, and a (label, metric) with no
    finite value has no row."""
    rows = []
    for label in ordered_labels(metrics_df):
        group = metrics_df[metrics_df["label"] == label]
        for metric in metric_columns(metrics_df):
            values = pd.to_numeric(group[metric], errors="coerce").dropna().astype(float)
            n = len(values)
            if n == 0:
                continue
            low, high, _ = _t_test(values.to_numpy())
            rows.append({"label": label, "metric": metric, "n": n, "mean": float(values.mean()),
                         "std": float(values.std(ddof=1)) if n > 1 else math.nan, "ci_low": low, "ci_high": high})
    return pd.DataFrame(rows, columns=SEED_STATISTICS_COLUMNS)


def paired_comparison(metrics_df: pd.DataFrame, reference: str = REFERENCE) -> pd.DataFrame:
    """``reference`` against every other controller over their common seeds, per metric.

    Columns ``other, metric, n`` (common seeds with finite values), ``mean_reference, mean_other``,
    ``mean_diff`` (mean of reference - other: negative = reference lower = better), ``ci_low, ci_high``
    (paired 95 % t interval of that mean; NaN with n < 2), ``p_value`` (two-sided paired t-test of a zero
    mean difference, ``scipy.stats.ttest_rel``; NaN with n < 2 or when every difference is zero) and
    ``frac_better`` (fraction of the seeds where the reference is strictly lower). Empty if the reference is
    absent."""
    labels = ordered_labels(metrics_df)
    if reference not in labels:
        return pd.DataFrame([], columns=PAIRED_COLUMNS)
    frame = metrics_df.drop_duplicates(["label", "seed"])
    ref = frame[frame["label"] == reference].set_index("seed")
    rows = []
    for other in (lab for lab in labels if lab != reference):
        oth = frame[frame["label"] == other].set_index("seed")
        for metric in metric_columns(metrics_df):
            pair = pd.concat([pd.to_numeric(ref[metric], errors="coerce").rename("r"),
                              pd.to_numeric(oth[metric], errors="coerce").rename("o")], axis=1, join="inner")
            pair = pair.dropna().astype(float)
            n = len(pair)
            if n == 0:
                continue
            diff = pair["r"] - pair["o"]
            low, high, p_value = _t_test(pair["r"].to_numpy(), pair["o"].to_numpy())
            rows.append({"other": other, "metric": metric, "n": n, "mean_reference": float(pair["r"].mean()),
                         "mean_other": float(pair["o"].mean()), "mean_diff": float(diff.mean()), "ci_low": low,
                         "ci_high": high, "p_value": p_value,
                         "frac_better": float((pair["r"] < pair["o"]).mean())})
    return pd.DataFrame(rows, columns=PAIRED_COLUMNS)
