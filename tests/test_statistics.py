"""statistics.py: confidence intervals and paired tests against closed forms and scipy.stats."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from motorbench.statistics import paired_comparison, seed_statistics, several_seeds


def _mc_frame():
    rows = []
    mpc = {1: 0.010, 2: 0.012, 3: 0.008, 4: 0.011}
    pid = {1: 0.015, 2: 0.011, 3: 0.014, 4: 0.016, 5: 0.020}  # seed 5 only for PID
    for label, values in (("PID", pid), ("MPC_p", mpc)):
        for seed, v in values.items():
            rows.append({"label": label, "type": "x", "seed": seed, "nrmse": v, "itae": 10 * v,
                         "rmse_tau": 0.3 if label == "MPC_p" else math.nan})
    return pd.DataFrame(rows)


def test_seed_statistics_against_scipy():
    frame = _mc_frame()
    st = seed_statistics(frame).set_index(["label", "metric"])
    values = np.array([0.010, 0.012, 0.008, 0.011])
    row = st.loc[("MPC_p", "nrmse")]
    assert row["n"] == 4
    assert row["mean"] == pytest.approx(values.mean())
    assert row["std"] == pytest.approx(values.std(ddof=1))
    lo, hi = stats.t.interval(0.95, 3, loc=values.mean(), scale=stats.sem(values))
    assert (row["ci_low"], row["ci_high"]) == pytest.approx((lo, hi))
    pid = np.array([0.015, 0.011, 0.014, 0.016, 0.020])
    lo, hi = stats.t.interval(0.95, 4, loc=pid.mean(), scale=stats.sem(pid))
    pid_row = st.loc[("PID", "nrmse")]
    assert (pid_row["ci_low"], pid_row["ci_high"]) == pytest.approx((lo, hi))
    assert ("PID", "rmse_tau") not in st.index  # no estimate: no row
    assert st.loc[("MPC_p", "rmse_tau"), "std"] == pytest.approx(0.0)
    assert list(dict.fromkeys(st.index.get_level_values(0))) == ["PID", "MPC_p"]


def test_seed_statistics_with_one_seed_has_no_interval():
    frame = _mc_frame()
    st = seed_statistics(frame[frame["seed"] == 1]).set_index(["label", "metric"])
    assert st.loc[("PID", "nrmse"), "n"] == 1
    assert math.isnan(st.loc[("PID", "nrmse"), "std"]) and math.isnan(st.loc[("PID", "nrmse"), "ci_low"])


def test_paired_comparison_on_common_seeds():
    pc = paired_comparison(_mc_frame()).set_index(["other", "metric"])
    row = pc.loc[("PID", "nrmse")]
    diff = np.array([0.010 - 0.015, 0.012 - 0.011, 0.008 - 0.014, 0.011 - 0.016])  # seeds 1-4 only
    assert row["n"] == 4
    assert row["mean_diff"] == pytest.approx(diff.mean())
    lo, hi = stats.t.interval(0.95, 3, loc=diff.mean(), scale=stats.sem(diff))
    assert (row["ci_low"], row["ci_high"]) == pytest.approx((lo, hi))
    assert row["frac_better"] == pytest.approx(0.75)  # seed 2: MPC_p 0.012 > PID 0.011
    assert row["mean_other"] == pytest.approx(np.mean([0.015, 0.011, 0.014, 0.016]))
    assert ("PID", "rmse_tau") not in pc.index
    assert paired_comparison(_mc_frame(), reference="nobody").empty




def _closed_form_half_width(values):
    """The interval's half width by hand: t_{0.975, n-1} s / sqrt(n) (the formula the statistics had before
    they went through scipy.stats' tests; the numbers must not move)."""
    values = np.asarray(values, dtype=float)
    n = values.size
    return stats.t.ppf(0.975, n - 1) * values.std(ddof=1) / math.sqrt(n)


def test_seed_interval_is_the_closed_form_t_interval():
    values = np.array([0.010, 0.012, 0.008, 0.011])
    row = seed_statistics(_mc_frame()).set_index(["label", "metric"]).loc[("MPC_p", "nrmse")]
    half = _closed_form_half_width(values)
    assert row["mean"] == float(pd.Series(values).mean())  # exactly: the mean is not recomputed by scipy
    assert row["std"] == float(pd.Series(values).std(ddof=1))
    assert row["ci_low"] == pytest.approx(row["mean"] - half, rel=1e-13)
    assert row["ci_high"] == pytest.approx(row["mean"] + half, rel=1e-13)
    # pinned: width 2 t s / sqrt(4) = t s with t_{0.975,3} = 3.18244630528371 and s = 0.001707825127659933
    assert row["ci_high"] - row["ci_low"] == pytest.approx(3.18244630528371 * 0.001707825127659933, rel=1e-12)


def test_paired_p_value_is_the_paired_t_test():
    pc = paired_comparison(_mc_frame()).set_index(["other", "metric"])
    mpc = np.array([0.010, 0.012, 0.008, 0.011])
    pid = np.array([0.015, 0.011, 0.014, 0.016])
    diff = mpc - pid
    t_stat = diff.mean() / (diff.std(ddof=1) / math.sqrt(4))  # by hand, then the two-sided tail
    assert pc.loc[("PID", "nrmse"), "p_value"] == pytest.approx(2 * stats.t.sf(abs(t_stat), 3), rel=1e-12)
    half = _closed_form_half_width(diff)
    assert pc.loc[("PID", "nrmse"), "ci_low"] == pytest.approx(diff.mean() - half, rel=1e-12)


def test_paired_test_says_no_difference_when_there_is_none():
    rows = [{"label": lab, "type": "x", "seed": s, "nrmse": v}
            for s, v in enumerate([0.01, 0.02, 0.03]) for lab in ("MPC_p", "PID")]
    row = paired_comparison(pd.DataFrame(rows)).iloc[0]
    assert row["mean_diff"] == 0.0 and row["ci_low"] == 0.0 and row["ci_high"] == 0.0
    assert math.isnan(row["p_value"]) and row["frac_better"] == 0.0
    # a large, consistent difference is significant
    rows = [{"label": lab, "type": "x", "seed": s, "nrmse": v * (1.0 if lab == "MPC_p" else 2.0) + 0.001 * (s % 2)}
            for s, v in enumerate([0.01, 0.02, 0.03, 0.04]) for lab in ("MPC_p", "PID")]
    row = paired_comparison(pd.DataFrame(rows)).iloc[0]
    assert row["p_value"] < 0.05 and row["ci_high"] < 0 and row["frac_better"] == 1.0


def test_identical_values_give_a_degenerate_interval_without_warnings():
    frame = pd.DataFrame([{"label": "A", "type": "x", "seed": s, "nrmse": 0.3} for s in range(3)])
    row = seed_statistics(frame).iloc[0]
    assert row["std"] == 0.0 and row["ci_low"] == row["ci_high"] == 0.3


def test_several_seeds():
    frame = _mc_frame()
    assert several_seeds(frame)
    assert not several_seeds(frame[frame["seed"] == 1])
    assert not several_seeds(frame.iloc[:0])
