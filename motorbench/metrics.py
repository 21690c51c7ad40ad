"""Performance metrics of Sec. 5, computed exactly as printed, the estimation metrics of Sec. 4.6 and the
operating-limit metrics of every run (docs/constraints.md)."""

from __future__ import annotations

import numpy as np

TRACKING_METRICS = ("nrmse", "iae", "itae", "u_l2", "du_l2")
ESTIMATION_METRICS = ("rmse_tau", "mae_tau", "emax_tau", "std_tau")
LIMIT_METRICS = ("i_peak", "i_over_time", "i_over_integral", "du_peak", "u_at_bound")
#: An input within this distance of a voltage bound is at it (1 uV: interior-point and exact plans of the same
#: saturated step differ by far less, the plans' accuracy study in qp.py).
AT_BOUND_TOL = 1e-6


def tracking_metrics(y_ref: np.ndarray, y: np.ndarray, u: np.ndarray, sampling_time: float) -> dict[str, float]:
    """NRMSE (78)-(79), IAE (80), ITAE (81), ||u||_2 (82) and ||du||_2 (83) over samples k = 0..N.

    Literal reading of the print: with N + 1 samples, phi = (1/N) sum_{k=0}^N e(k)^2; IAE = sum |e| Ts;
    ITAE = sum k Ts |e(k)| Ts; ||du||_2 = [(1/T) sum_{k=1}^N (u(k) - u(k-1))^2]^(1/2) with T = N Ts.
    e = y* - y; which output y is (true or measured) is the caller's choice (the paper does not say).
    """
    y_ref = np.asarray(y_ref, dtype=float)
    e = y_ref - np.asarray(y, dtype=float)
    u = np.asarray(u, dtype=float)
    n = e.size - 1
    if n < 1:
        raise ValueError("tracking metrics need at least two samples")
    k = np.arange(e.size)
    span = float(y_ref.max() - y_ref.min())
    phi = float(np.sum(e**2)) / n
    T = n * sampling_time
    return {
        "nrmse": np.sqrt(phi) / span if span > 0 else float("nan"),
        "iae": float(np.sum(np.abs(e))) * sampling_time,
        "itae": float(np.sum(k * sampling_time * np.abs(e))) * sampling_time,
        "u_l2": float(np.sqrt(np.sum(u**2))),
        "du_l2": float(np.sqrt(np.sum(np.diff(u) ** 2) / T)),
    }


def estimation_metrics(tau_load: np.ndarray, tau_hat: np.ndarray) -> dict[str, float]:
    """RMSE, MAE, e_max and STD of e_tau = tau_L - tau_hat (Sec. 4.6); NaN when there is no estimate."""
    e = np.asarray(tau_load, dtype=float) - np.asarray(tau_hat, dtype=float)
    if e.size == 0 or not np.all(np.isfinite(e)):
        return dict.fromkeys(ESTIMATION_METRICS, float("nan"))
    return {
        "rmse_tau": float(np.sqrt(np.mean(e**2))),
        "mae_tau": float(np.mean(np.abs(e))),
        "emax_tau": float(np.max(np.abs(e))),
        "std_tau": float(np.std(e)),
    }


def limit_metrics(current: np.ndarray, u: np.ndarray, sampling_time: float, *, u_min: float, u_max: float,
                  current_max: float | None) -> dict[str, float]:
    """Operating limits of one run, on the samples k = 0..N of the true current i(k) [A] and the applied input u(k) [V]:

    ``i_peak`` = max |i| [A]; ``i_over_time`` = Ts * #{k: |i(k)| > i_max} [s] and ``i_over_integral`` =
    Ts * sum (|i| - i_max)_+ [A s] (0 without a current limit); ``du_peak`` = max_{k>=1} |u(k) - u(k-1)| / Ts
    [V/s]; ``u_at_bound`` = #{k: u(k) within AT_BOUND_TOL = 1 uV of u_min or u_max} [samples]. The plant enforces
    only the voltage bounds, so a current above i_max is a real violation.
    """
    i = np.abs(np.asarray(current, dtype=float))
    u = np.asarray(u, dtype=float)
    if current_max is None:  # no limit: nothing is above it
        over_time = over_integral = 0.0
    else:
        excess = i - current_max
        over_time = float(np.count_nonzero(excess > 0.0)) * sampling_time
        over_integral = float(np.sum(np.maximum(excess, 0.0))) * sampling_time
    at_bound = (np.abs(u - u_min) <= AT_BOUND_TOL) | (np.abs(u - u_max) <= AT_BOUND_TOL)
    return {
        "i_peak": float(i.max()) if i.size else float("nan"),
        "i_over_time": over_time,
        "i_over_integral": over_integral,
        "du_peak": float(np.max(np.abs(np.diff(u)))) / sampling_time if u.size > 1 else float("nan"),
        "u_at_bound": float(np.count_nonzero(at_bound)),
    }
