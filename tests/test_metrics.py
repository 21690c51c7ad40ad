"""Metrics (78)-(83) and the estimation metrics of Sec. 4.6 on hand-computed signals."""

import numpy as np
import pytest

from motorbench.metrics import estimation_metrics, tracking_metrics


def test_tracking_metrics_by_hand():
    Ts = 0.5
    y_ref = np.array([0.0, 1.0, 2.0, 2.0])
    y = np.array([0.0, 0.5, 2.5, 2.0])  # e = [0, 0.5, -0.5, 0]
    u = np.array([1.0, 2.0, 4.0, 4.0])
    m = tracking_metrics(y_ref, y, u, Ts)
    n = 3  # samples k = 0..N with N = 3
    assert m["nrmse"] == pytest.approx(np.sqrt((0.25 + 0.25) / n) / 2.0)
    assert m["iae"] == pytest.approx(1.0 * Ts)
    assert m["itae"] == pytest.approx((1 * Ts * 0.5 + 2 * Ts * 0.5) * Ts)
    assert m["u_l2"] == pytest.approx(np.sqrt(1 + 4 + 16 + 16))
    assert m["du_l2"] == pytest.approx(np.sqrt((1 + 4 + 0) / (n * Ts)))


def test_zero_error_and_constant_input():
    r = np.linspace(0, 1, 11)
    m = tracking_metrics(r, r, np.full(11, 3.0), 0.1)
    assert m["nrmse"] == m["iae"] == m["itae"] == m["du_l2"] == 0.0
    assert m["u_l2"] == pytest.approx(3.0 * np.sqrt(11))


def test_estimation_metrics_by_hand_and_nan_without_estimate():
    m = estimation_metrics(np.array([1.0, 2.0, 3.0, 4.0]), np.array([1.0, 1.0, 4.0, 4.0]))  # e = 0, 1, -1, 0
    assert m == pytest.approx({"rmse_tau": np.sqrt(0.5), "mae_tau": 0.5, "emax_tau": 1.0, "std_tau": np.sqrt(0.5)})
    assert all(np.isnan(v) for v in estimation_metrics(np.ones(3), np.full(3, np.nan)).values())


def test_limit_metrics_closed_form():
    from motorbench.metrics import LIMIT_METRICS, limit_metrics

    Ts = 0.01
    i = np.array([0.0, 2.0, -5.0, 4.0, 1.0])
    u = np.array([0.0, 10.0, 12.0, 12.0, -12.0])
    m = limit_metrics(i, u, Ts, u_min=-12.0, u_max=12.0, current_max=3.0)
    assert tuple(m) == LIMIT_METRICS
    assert m["i_peak"] == 5.0
    assert m["i_over_time"] == pytest.approx(2 * Ts)  # -5 and 4 exceed 3 A
    assert m["i_over_integral"] == pytest.approx((2.0 + 1.0) * Ts)
    assert m["du_peak"] == pytest.approx(24.0 / Ts)
    assert m["u_at_bound"] == 3.0
    none = limit_metrics(i, u, Ts, u_min=-12.0, u_max=12.0, current_max=None)
    assert none["i_over_time"] == 0.0 and none["i_over_integral"] == 0.0 and none["i_peak"] == 5.0
    # nothing over the limit and nothing at a bound: zeros, not NaN
    quiet = limit_metrics(i, u / 2, Ts, u_min=-12.0, u_max=12.0, current_max=10.0)
    assert quiet["i_over_time"] == 0.0 and quiet["i_over_integral"] == 0.0 and quiet["u_at_bound"] == 0.0
