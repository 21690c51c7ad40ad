"""The paper's claims as checks that can fail: each names a quantity, a comparison and a threshold.

Every check is a pure function of our tables (or, for (f), the filters the configs define) and returns a verdict
with the numbers behind it; the same checks run on the paper's own tables for comparison. Judged:

(a) lowest error: per case, MPC_p's NRMSE, IAE and ITAE, each strictly below every other controller's.
(b) reductions "up to 60 % in NRMSE and 50 % in ITAE": in every case the reduction against the strongest baseline,
    1 - MPC_p / min over baselines, reaches the claimed figure less one step of the abstract's 10 % rounding
    (>= 50 % NRMSE, >= 40 % ITAE; the paper's own cases give 58.8-87.5 % and 44.7-49.2 %). The "up to" reading,
    the largest reduction over cases and every baseline (the weakest included), is shown, not judged.
(c) p >= 1 far better than p = 0: RMSE_tau(p=1) / RMSE_tau(p=0) < 0.5 in every order sweep.
(d) saturation for p >= 2: max over consecutive swept orders p >= 2 of |RMSE_tau(p+1) / RMSE_tau(p) - 1| < 5 %.
(e) comparable control effort: per case max ||u||2 / min ||u||2 - 1 <= 2 % over the controllers.
(f) no retuning: MPC_p's weights, horizon, order, input target, R_v and input limits identical in every case, and
    its Kalman filter the same in real time: the continuous-time equivalent process-noise intensities
    (Qw of d_j over Ts^(2j+1), of the flat states over Ts) and P(0) in physical units (d_j over Ts^(2j)) agree
    within 1 % between every pair of cases. The steady-state estimator's poles (s = ln z / Ts) are shown, not
    judged: with R_v per sample the 1 ms filter sees a 10x less noisy sensor per second and is faster even with
    the same Qw in real time.

A claim whose inputs are missing is "not evaluated". ``CLAIM_CELLS`` names the published cells each claim reads, so
the report can say which of them a variant fitted (``fitted.cell_roles``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from .formatting import fmt_number, fmt_percent
from .paper import CASE_TABLES, REFERENCE, SWEEP_TABLE, paper_table

__all__ = [
    "CLAIMS", "CLAIM_CELLS", "CRITERIA", "NOT_EVALUATED", "NOT_REPRODUCED", "REPRODUCED", "Check", "Claim",
    "EffectiveFilter", "check_effort", "check_lowest_error", "check_no_retuning", "check_order_jump",
    "check_reductions", "check_saturation", "effective_filter", "evaluate_claims",
]

REPRODUCED, NOT_REPRODUCED, NOT_EVALUATED = "reproduced", "not reproduced", "not evaluated"

# abstract: "reductions of up to 60% in NRMSE and 50% in ITAE compared to the baseline controllers"
CLAIMED_REDUCTION = {"nrmse": 0.60, "itae": 0.50}
REDUCTION_ALLOWANCE = 0.10  # one step of the abstract's 10 % rounding
ORDER_JUMP_RATIO = 0.5
SATURATION_TOL = 0.05
EFFORT_TOL = 0.02
FILTER_TOL = 0.01
#: Flat-MPC parameters that only shape Qw and P(0): judged through the effective filter, not as written.
COVARIANCE_PARAMS = frozenset({"qw", "p0", "q_lead", "p0_lead", "cov_step", "qw_steps", "qw_flat", "p0_flat",
                               "qw_scale", "p0_scale", "reference_sampling_time"})

CRITERIA = {
    "a": "per case: MPC_p's NRMSE, IAE, ITAE < every other controller's (strict)",
    "b": "per case: 1 − MPC_p / strongest baseline ≥ 50 % (NRMSE) and ≥ 40 % (ITAE), the abstract's 60 % and "
         "50 % less one 10 % rounding step",
    "c": "RMSE_τ(p=1) / RMSE_τ(p=0) < 0.5 in every order sweep",
    "d": "max over consecutive swept orders p ≥ 2 of |RMSE_τ(p+1) / RMSE_τ(p) − 1| < 5 %, in every order sweep",
    "e": "per case: max ‖u‖₂ / min ‖u‖₂ − 1 ≤ 2 % over the controllers",
    "f": "MPC_p weights, horizon, order, u*, R_v and input limits identical in every case, and its Kalman filter in "
         "real time (continuous-time Qw, P(0) in physical units) within 1 % between cases (≥ 2 cases)",
}
CLAIMS = {
    "a": "MPC_p achieves the lowest NRMSE, IAE and ITAE in every case (Sec. 5.4, Tables 3–5)",
    "b": "reductions of up to 60 % in NRMSE and 50 % in ITAE compared with the baselines (abstract)",
    "c": "p ≥ 1 estimates the disturbance far better than p = 0 (Sec. 4.6, Table 1)",
    "d": "the estimate saturates for p ≥ 2 (Sec. 4.6, Table 1)",
    "e": "comparable control effort ‖u‖₂ across controllers (abstract, Sec. 5.4)",
    "f": "no retuning between cases: same MPC weights and constraints (Sec. 5.3, conclusions)",
}
#: The published cells each claim reads: (table, rows or None = every row, metrics).
CLAIM_CELLS: dict[str, tuple[tuple[str, tuple[str, ...] | None, tuple[str, ...]], ...]] = {
    "a": tuple((t, None, ("nrmse", "iae", "itae")) for t in CASE_TABLES),
    "b": tuple((t, None, ("nrmse", "itae")) for t in CASE_TABLES),
    "c": ((SWEEP_TABLE, ("0", "1"), ("rmse_tau",)),),
    "d": ((SWEEP_TABLE, ("2", "3", "4", "5"), ("rmse_tau",)),),
    "e": tuple((t, None, ("u_l2",)) for t in CASE_TABLES),
    "f": (),
}
HEADERS = {"nrmse": "NRMSE", "iae": "IAE", "itae": "ITAE", "u_l2": "‖u‖₂"}


@dataclass(frozen=True)
class Check:
    """The outcome of one claim check on one set of tables: a verdict and the numbers behind it."""

    verdict: str
    text: str


@dataclass(frozen=True)
class Claim:
    key: str
    claim: str
    criterion: str
    verdict: str  # REPRODUCED | NOT_REPRODUCED | NOT_EVALUATED
    ours: str
    paper: str


def _value(table: pd.DataFrame, row: Any, metric: str) -> float:
    if row not in table.index or metric not in table.columns:
        return math.nan
    return float(table.at[row, metric])


def _comparable(cases: Mapping[str, pd.DataFrame], reference: str) -> dict[str, pd.DataFrame]:
    return {name: t for name, t in cases.items() if reference in t.index and len(t.index) > 1}


def _f(x: float, decimals: int = 3) -> str:
    return fmt_number(x, decimals)


def comparable_cases(cases: Mapping[str, pd.DataFrame], reference: str = REFERENCE) -> dict[str, pd.DataFrame]:
    """The cases with the reference controller and at least one other."""
    return _comparable(cases, reference)


def check_lowest_error(cases: Mapping[str, pd.DataFrame], reference: str = REFERENCE,
                       metrics: Sequence[str] = ("nrmse", "iae", "itae")) -> Check:
    """(a) In every case the reference has a strictly lower value of each metric than every other one."""
    cases = _comparable(cases, reference)
    if not cases:
        return Check(NOT_EVALUATED, f"no case with {reference} and another controller")
    offending, good = [], []
    for name, table in cases.items():
        others = [lab for lab in table.index if lab != reference]
        parts, bad = [], []
        for m in metrics:
            mine = _value(table, reference, m)
            values = {lab: _value(table, lab, m) for lab in others if math.isfinite(_value(table, lab, m))}
            if not values or not math.isfinite(mine):
                bad.append(f"{HEADERS[m]} missing")
                continue
            best, best_value = min(values.items(), key=lambda kv: kv[1])
            parts.append(f"{HEADERS[m]} {_f(mine)} vs {_f(best_value)} ({best})")
            beaten = [f"{lab} {_f(v)}" for lab, v in values.items() if v <= mine]
            if beaten:
                bad.append(f"{HEADERS[m]} {reference} {_f(mine)} not below {', '.join(beaten)}")
        if bad:
            offending.append(f"{name}: " + "; ".join(bad))
        else:
            good.append(f"{name}: " + ", ".join(parts))
    if offending:
        elsewhere = f" (lowest elsewhere: {'; '.join(good)})" if good else ""
        return Check(NOT_REPRODUCED, "; ".join(offending) + elsewhere)
    return Check(REPRODUCED, "; ".join(good))


def check_reductions(cases: Mapping[str, pd.DataFrame], reference: str = REFERENCE,
                     claimed: Mapping[str, float] = CLAIMED_REDUCTION,
                     allowance: float = REDUCTION_ALLOWANCE) -> Check:
    """(b) in every case 1 - reference / (strongest baseline of the case) >= claimed - allowance, per metric.

    The "up to" reading (max over cases and every baseline, the weakest included) is reported beside it, not
    judged."""
    cases = _comparable(cases, reference)
    if not cases:
        return Check(NOT_EVALUATED, f"no case with {reference} and a baseline")
    parts, reached = [], []
    for m, target in claimed.items():
        strongest: dict[str, tuple[float, str]] = {}
        loosest: tuple[float, str] = (-math.inf, "")
        for name, table in cases.items():
            mine = _value(table, reference, m)
            baselines = {lab: _value(table, lab, m) for lab in table.index if lab != reference}
            reductions = {lab: 1 - mine / v for lab, v in baselines.items()
                          if math.isfinite(v) and v > 0 and math.isfinite(mine)}
            if not reductions:
                continue
            strongest[name] = min((r, lab) for lab, r in reductions.items())
            high, lab_hi = max((r, lab) for lab, r in reductions.items())
            if high > loosest[0]:
                loosest = (high, f"{name} vs {lab_hi}")
        if not strongest:
            parts.append(f"{HEADERS[m]}: no values")
            continue
        threshold = target - allowance
        worst_case, (worst, _) = min(strongest.items(), key=lambda kv: kv[1][0])
        reached.append(worst >= threshold)
        per_case = ", ".join(f"{n} {fmt_percent(r)} ({lab})" for n, (r, lab) in strongest.items())
        parts.append(f"{HEADERS[m]} vs the strongest baseline: {per_case}; lowest {fmt_percent(worst)} "
                     f"({worst_case}) {'≥' if worst >= threshold else '<'} {fmt_percent(threshold)} (claim "
                     f"{fmt_percent(target)}); \"up to\" over every baseline, not judged: {fmt_percent(loosest[0])} "
                     f"({loosest[1]})")
    if len(reached) < len(claimed):
        return Check(NOT_EVALUATED, "; ".join(parts))
    return Check(REPRODUCED if all(reached) else NOT_REPRODUCED, "; ".join(parts))


def _rmse_by_order(sweep: pd.DataFrame) -> dict[int, float]:
    if "rmse_tau" not in sweep.columns:
        return {}
    return {int(p): float(v) for p, v in sweep["rmse_tau"].items() if math.isfinite(float(v))}


def _judged(ok: Sequence[bool], parts: Sequence[str], *, missing: str) -> Check:
    """Reproduced if every evaluated item holds; not evaluated (saying what is ``missing``) if there was none."""
    if not ok:
        return Check(NOT_EVALUATED, missing)
    return Check(REPRODUCED if all(ok) else NOT_REPRODUCED, "; ".join(parts))


def check_order_jump(sweeps: Mapping[str, pd.DataFrame], ratio: float = ORDER_JUMP_RATIO) -> Check:
    """(c) RMSE_tau(p=1) < ratio * RMSE_tau(p=0) in every sweep that has both orders."""
    parts, ok = [], []
    for name, sweep in sweeps.items():
        rmse = _rmse_by_order(sweep)
        if 0 in rmse and 1 in rmse and rmse[0] > 0:
            r = rmse[1] / rmse[0]
            ok.append(r < ratio)
            parts.append(f"{name}: RMSE_τ(1)/RMSE_τ(0) = {fmt_number(rmse[1], 4)}/{fmt_number(rmse[0], 4)} = "
                         f"{r:.3f} {'<' if r < ratio else '≥'} {ratio:g}")
    return _judged(ok, parts, missing="no order sweep with p = 0 and p = 1")


def check_saturation(sweeps: Mapping[str, pd.DataFrame], tol: float = SATURATION_TOL) -> Check:
    """(d) relative change of RMSE_tau between consecutive swept orders, both >= 2, below ``tol``."""
    parts, ok = [], []
    for name, sweep in sweeps.items():
        rmse = _rmse_by_order(sweep)
        orders = sorted(p for p in rmse if p >= 2)
        changes = {(a, b): abs(rmse[b] / rmse[a] - 1) for a, b in zip(orders, orders[1:], strict=False)
                   if rmse[a] > 0}
        if not changes:
            continue
        (a, b), worst = max(changes.items(), key=lambda kv: kv[1])
        ok.append(worst < tol)
        parts.append(f"{name}: max change {100 * worst:.2f} % (p={a}→{b}) {'<' if worst < tol else '≥'} "
                     f"{100 * tol:g} %")
    return _judged(ok, parts, missing="no order sweep with two consecutive orders ≥ 2")


def check_effort(cases: Mapping[str, pd.DataFrame], tol: float = EFFORT_TOL) -> Check:
    """(e) in every case max ||u||2 / min ||u||2 - 1 <= tol over the controllers."""
    parts, ok = [], []
    for name, table in cases.items():
        if "u_l2" not in table.columns:
            continue
        values = {lab: float(v) for lab, v in table["u_l2"].items() if math.isfinite(float(v))}
        if len(values) < 2 or min(values.values()) <= 0:
            continue
        lo, hi = min(values.items(), key=lambda kv: kv[1]), max(values.items(), key=lambda kv: kv[1])
        spread = hi[1] / lo[1] - 1
        ok.append(spread <= tol)
        parts.append(f"{name}: spread {100 * spread:.2f} % ({hi[0]} {_f(hi[1])} / {lo[0]} {_f(lo[1])})")
    return _judged(ok, parts, missing="no case with two controllers' ‖u‖₂")


# ----------------------------------------------------------------------------------------------------------
# (f): the filter in real time
# ----------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class EffectiveFilter:
    """A flat MPC's Kalman filter in real time (docs/reproduction.md, claim (f)).

    ``qc``: continuous-time equivalent white-noise intensities of (y, y', d_0..d_p): Qw / Ts for the flat states,
    Qw[d_j] / Ts^(2j+1) (d_j is a j-th difference per sample, Ts^j times the j-th derivative of xi); ``p0``: P(0)
    in the same physical units (d_j: P0 / Ts^(2j)); ``poles``: the slowest and fastest |s| = |ln z| / Ts of the
    steady-state estimator (I - K C) A [rad/s], None if the Riccati equation was not solved."""

    sampling_time: float
    qc: tuple[float, ...]
    p0: tuple[float, ...]
    poles: tuple[float, float] | None


def real_time_filter(A: np.ndarray, C: np.ndarray, Qw: np.ndarray, Rv: float, P0: np.ndarray,
                     sampling_time: float) -> EffectiveFilter:
    """``EffectiveFilter`` of a filter on the augmented flat model (two flat states, then d_0..d_p)."""
    from .errors import SolverError
    from .estimation import steady_state_kalman

    n = Qw.shape[0]
    Ts = float(sampling_time)
    q_units = np.array([Ts, Ts] + [Ts ** (2 * j + 1) for j in range(n - 2)])
    p_units = np.array([1.0, 1.0] + [Ts ** (2 * j) for j in range(n - 2)])
    try:
        K, _ = steady_state_kalman(A, C, Qw, Rv)
        z = np.linalg.eigvals((np.eye(n) - np.outer(K, np.ravel(C))) @ A)
        s = np.abs(np.log(z.astype(complex))) / Ts
        poles: tuple[float, float] | None = (float(s.min()), float(s.max()))
    except (SolverError, np.linalg.LinAlgError, ValueError):
        poles = None
    return EffectiveFilter(Ts, tuple(float(v) for v in np.diag(Qw) / q_units),
                           tuple(float(v) for v in np.diag(P0) / p_units), poles)


def effective_filter(config: Mapping[str, Any], label: str = REFERENCE) -> EffectiveFilter | None:
    """The ``EffectiveFilter`` of flat-MPC ``label`` in a resolved config (``config.yaml``); None if the config has
    no such flat MPC or its filter cannot be built from it."""
    from .controllers.base import ControlContext, parse_params
    from .controllers.flat_mpc import FlatMPCParams, flat_kalman_filter
    from .errors import MotorbenchError
    from .plant import MotorParameters
    from .signals import Reference

    spec = next((c for c in config.get("controllers") or () if isinstance(c, Mapping) and c.get("label") == label),
                None)
    if spec is None or spec.get("type") != "flat_mpc" or not isinstance(config.get("sampling_time"), (int, float)):
        return None
    try:
        raw = {k: tuple(v) if isinstance(v, list) else v for k, v in (spec.get("params") or {}).items()}
        params = parse_params(FlatMPCParams, raw, label=label)
        plant = (config.get("plant") or {}).get("parameters") or {}
        context = ControlContext(params=MotorParameters().with_overrides(dict(plant)),
                                 sampling_time=float(config["sampling_time"]), u_min=-1.0, u_max=1.0,
                                 reference=Reference(0.0, ()), n_steps=1)
        kf = flat_kalman_filter(context, params, label=label)
    except (MotorbenchError, TypeError, ValueError):
        return None
    A, _, C = kf.model
    return real_time_filter(A, C, kf.process_noise, float(params.rv), kf.initial_covariance,
                            context.sampling_time)


def _max_log_ratio(a: Sequence[float], b: Sequence[float]) -> float:
    if len(a) != len(b):
        return math.inf
    worst = 0.0
    for x, y in zip(a, b, strict=True):
        if x == y:
            continue
        if x <= 0 or y <= 0:
            return math.inf
        worst = max(worst, abs(math.log(x / y)))
    return worst


def _poles_text(name: str, f: EffectiveFilter) -> str:
    if f.poles is None:
        return f"{name} ({1e3 * f.sampling_time:g} ms): not solved"
    return f"{name} ({1e3 * f.sampling_time:g} ms): {f.poles[0]:.3g} … {f.poles[1]:.3g} rad/s"


def check_no_retuning(params: Mapping[str, Mapping[str, Any] | None],
                      filters: Mapping[str, EffectiveFilter | None] | None = None,
                      tol: float = FILTER_TOL) -> Check:
    """(f) the reference controller's settings (``params``: per case, the params with defaults filled in plus the
    input limits; ``None``: the case has none) identical in every case, covariance parameters excepted, and its
    filter in real time (``filters``) within ``tol`` between every pair of cases."""
    present = {name: p for name, p in params.items() if p is not None}
    if len(present) < 2:
        return Check(NOT_EVALUATED, f"{len(present)} case(s) with {REFERENCE}; need at least two")
    keys = [k for k in dict.fromkeys(k for p in present.values() for k in p) if k not in COVARIANCE_PARAMS]
    differing = []
    for key in keys:
        values = {name: p.get(key, "<absent>") for name, p in present.items()}
        if len({json.dumps(v, sort_keys=True, default=str) for v in values.values()}) > 1:
            differing.append(f"{key}: " + ", ".join(f"{n}={_short(v)}" for n, v in values.items()))
    parts = ["settings differ in " + "; ".join(differing) if differing else
             f"settings identical in {', '.join(present)} ({len(keys)} settings besides the covariances)"]
    if differing:
        return Check(NOT_REPRODUCED, "; ".join(parts))
    if filters is None:
        return Check(REPRODUCED, parts[0] + "; the filters were not compared (none given)")
    built = {name: f for name, f in filters.items() if name in present and f is not None}
    missing = [n for n in present if n not in built]
    if missing:
        return Check(NOT_EVALUATED, parts[0] + f"; the filter in real time could not be built for {', '.join(missing)}")
    names = list(built)
    worst_q = max(_max_log_ratio(built[a].qc, built[b].qc) for a in names for b in names)
    worst_p = max(_max_log_ratio(built[a].p0, built[b].p0) for a in names for b in names)
    limit = math.log1p(tol)
    same = worst_q <= limit and worst_p <= limit
    parts.append(f"filter in real time: continuous-time Qw differs by up to ×{_ratio(worst_q)}, P(0) by "
                 f"×{_ratio(worst_p)} between cases ({'≤' if same else '>'} ×{1 + tol:g})")
    parts.append("steady-state estimator poles (shown, not judged): "
                 + "; ".join(_poles_text(n, f) for n, f in built.items()))
    return Check(REPRODUCED if same else NOT_REPRODUCED, "; ".join(parts))


def _ratio(log_ratio: float) -> str:
    return "∞" if not math.isfinite(log_ratio) else f"{math.exp(log_ratio):.4g}"


def _short(value: Any) -> str:
    text = json.dumps(value, default=str)
    return text if len(text) <= 40 else text[:37] + "..."


def printed_tuning_filters() -> dict[str, EffectiveFilter | None]:
    """The print's (74)-(75), R_v = sigma_y^2, taken per sample at Ts = 10 ms (Case II) and 1 ms (Case III)."""
    base = {"controllers": [{"label": REFERENCE, "type": "flat_mpc", "params": {}}]}
    return {name: effective_filter({**base, "sampling_time": ts})
            for name, ts in (("Case II", 0.01), ("Case III", 0.001))}


def evaluate_claims(cases: Mapping[str, pd.DataFrame], sweeps: Mapping[str, pd.DataFrame],
                    params: Mapping[str, Mapping[str, Any] | None],
                    paper: pd.DataFrame | None = None,
                    filters: Mapping[str, EffectiveFilter | None] | None = None) -> list[Claim]:
    """The six claims on our tables (``cases``: case name -> metrics table; ``sweeps``: name -> Table-1 table;
    ``params``: case name -> resolved MPC_p settings; ``filters``: case name -> its MPC_p filter in real time)
    beside the same checks on the paper's Tables 1, 3-5 (for (f): the print's tuning read per sample)."""
    paper_cases = {t: paper_table(t, paper) for t in CASE_TABLES}
    paper_sweep = paper_table(SWEEP_TABLE, paper)
    paper_sweep.index = paper_sweep.index.astype(int)
    paper_sweeps = {SWEEP_TABLE: paper_sweep}
    checks: dict[str, tuple[Callable[..., Check], tuple[Any, ...], tuple[Any, ...] | None]] = {
        "a": (check_lowest_error, (cases,), (paper_cases,)),
        "b": (check_reductions, (cases,), (paper_cases,)),
        "c": (check_order_jump, (sweeps,), (paper_sweeps,)),
        "d": (check_saturation, (sweeps,), (paper_sweeps,)),
        "e": (check_effort, (cases,), (paper_cases,)),
        "f": (check_no_retuning, (params, filters), None),
    }
    claims = []
    for key, (check, ours_input, paper_input) in checks.items():
        mine = check(*ours_input)
        if paper_input is None:
            printed = printed_tuning_filters()
            literal = check_no_retuning(dict.fromkeys(printed, {"type": "flat_mpc"}), printed)
            theirs = ("stated in the text (Sec. 5.3, conclusions); the print's (74)-(75) read per sample at 10 ms "
                      f"and 1 ms, as the paper keeps them: {literal.text}")
        else:
            p = check(*paper_input)
            holds = {REPRODUCED: "holds", NOT_REPRODUCED: "does not hold",
                     NOT_EVALUATED: "not evaluable"}[p.verdict]
            theirs = f"{holds} in the paper's tables: {p.text}"
        claims.append(Claim(key, CLAIMS[key], CRITERIA[key], mine.verdict, mine.text, theirs))
    return claims
