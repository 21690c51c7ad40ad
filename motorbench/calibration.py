"""Fit values the paper leaves out to its published tables (the evidence behind docs/reproduction.md).

A fit varies a few scenario keys (dotted, as in ``Scenario.with_overrides``: controller gains, Kalman scalings, a
plant parameter) over one or more scenarios at once (no retuning between cases: the same values everywhere) and
minimises sum (log(ours / paper))^2 over the chosen published cells. Linear baselines (PID, LQI) are simulated
as one linear recursion over the record while their input stays inside the limits (``linear_loop.fit_metrics``:
the metrics of the Python loop to ~1e-10 relative, ~1-5 ms per case), so the fit is cheap; the flat MPC takes
seconds per evaluation at Ts = 1 ms.

    python -m motorbench.calibration configs/case1.yaml configs/case2.yaml configs/case3.yaml \\
        --label PID --free controllers.PID.params.kp=0.01:10 --free controllers.PID.params.ki=0.1:50 ...

Every value a shipped config takes from a fit is marked CALIBRATED there, with the command that produced it.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cache

import numpy as np
import pandas as pd

from .errors import ConfigError
from .factory import build_reference, design_parameters, deterministic_load
from .flat import input_from_flat
from .linear_loop import fit_metrics
from .metrics import tracking_metrics
from .order_sweep import order_sweep_table
from .paper import paper_tables
from .scenario import Scenario, load_scenario

TRACKING_TARGETS = ("nrmse", "iae", "itae", "du_l2")


@cache
def paper_value(table: str, row: str, metric: str) -> float:
    """The published cell (data/paper_tables.csv); KeyError if the paper has none."""
    t = paper_tables()
    hit = t[(t.table == table) & (t.row == str(row)) & (t.metric == metric)]
    if hit.empty:
        raise KeyError(f"no published value for {table}, row {row}, {metric}")
    return float(hit.value.iloc[0])


def ideal_input_norms(scenario: Scenario) -> tuple[float, float]:
    """||u||2 (82) and ||du||2 (83) of the ideal input: the flat input (14) that keeps the design model exactly on the
    reference under the deterministic load (85)-(86) or step (no AR(1) part, no noise; dtau/dt neglected, as the
    held constant load of each sample has none). The reference-driven part of every controller's input; the level
    and the transition of the reference are inferred from it (docs/reproduction.md)."""
    p = design_parameters(scenario)
    Ts, n = scenario.sampling_time, scenario.n_steps
    y, dy, ddy = build_reference(scenario).evaluate(np.arange(n) * Ts)
    tau = deterministic_load(scenario) * scenario.load_torque.scale
    u = input_from_flat(p, y, dy, ddy, tau, 0.0)
    m = tracking_metrics(y, y, u, Ts)
    return float(m["u_l2"]), float(m["du_l2"])


def noise_floor(scenario: Scenario) -> dict[str, float]:
    """The metrics of a perfect tracker measured through the noise (89): e(k) = -n_y(k), k = 0..N.

    Expected values (E|n| = sigma sqrt(2/pi), the conventions of (79)-(81)): IAE = E|n| (N+1) Ts,
    ITAE = E|n| Ts^2 N (N+1) / 2, NRMSE = sigma sqrt((N+1)/N) / (y*_max - y*_min)."""
    sigma = float(scenario.measurement_noise.speed_std)
    Ts, samples = scenario.sampling_time, scenario.n_steps
    mean_abs = sigma * math.sqrt(2.0 / math.pi)
    y = build_reference(scenario).sample(samples, Ts)
    span = float(np.max(y) - np.min(y))
    n = samples - 1
    return {"iae": mean_abs * samples * Ts, "itae": mean_abs * Ts**2 * n * samples / 2.0,
            "nrmse": sigma * math.sqrt(samples / n) / span if span > 0 else math.nan}


@dataclass(frozen=True)
class FreeParameter:
    """One fitted key with its search box; searched in log space when ``log``."""

    key: str
    low: float
    high: float
    log: bool = True

    @classmethod
    def parse(cls, text: str) -> FreeParameter:
        key, _, box = text.partition("=")
        low, _, high = box.partition(":")
        lo, hi = float(low), float(high)
        return cls(key, lo, hi, log=lo > 0)

    def to_unit(self, value: float) -> float:
        return math.log(value) if self.log else value

    def from_unit(self, u: float) -> float:
        value = math.exp(u) if self.log else u
        return min(max(value, self.low), self.high)


def evaluate(scenarios: Sequence[Scenario], label: str, values: dict[str, float],
             metrics: Sequence[str] = TRACKING_TARGETS, *, sweep: Scenario | None = None,
             sweep_orders: Sequence[int] = (0, 1)) -> pd.DataFrame:
    """ours vs paper for ``label`` in every scenario with ``values`` applied (plus Table 1 cells if ``sweep``)."""
    rows = []
    for s in scenarios:
        if s.paper_table is None:
            raise ConfigError("is not set: the fit needs the published table this scenario reproduces",
                              file=s.source, key="paper_table")
        run = s.select([label]).with_overrides(_applicable(s, values))
        m = fit_metrics(run, label, run.seed)  # a linear baseline's loop as one recursion (linear_loop.py)
        for metric in metrics:
            rows.append({"table": s.paper_table, "row": label, "metric": metric, "ours": m[metric],
                         "paper": paper_value(s.paper_table, label, metric)})
    if sweep is not None:
        table = order_sweep_table(sweep.with_overrides(_applicable(sweep, values)), sweep_orders, fast=True)
        for r in table.itertuples():
            rows.append({"table": "Table 1", "row": str(r.order), "metric": "rmse_tau", "ours": r.rmse_tau,
                         "paper": paper_value("Table 1", str(r.order), "rmse_tau")})
    out = pd.DataFrame(rows)
    out["ratio"] = out.ours / out.paper
    return out


def _applicable(s: Scenario, values: dict[str, float]) -> dict[str, float]:
    """Keys of controllers the scenario has (a sweep scenario holds only its sweep controller)."""
    keep = {}
    for key, v in values.items():
        if key.startswith("controllers."):
            label = key.split(".")[1]
            if label not in s.labels:
                continue
        keep[key] = v
    return keep


@dataclass
class FitResult:
    values: dict[str, float]
    cost: float
    table: pd.DataFrame
    evaluations: int


def minimise(cost: Callable[[dict[str, float]], float], *, free: Sequence[FreeParameter], start: dict[str, float],
             max_evaluations: int = 150) -> tuple[dict[str, float], float, int]:
    """The fitting core: Nelder-Mead on ``cost(values)`` over the free keys, each searched in its
    ``FreeParameter`` space (log for a positive box) and clipped to its box. ``start`` holds the initial value of
    every free key; its other keys are passed to ``cost`` unchanged. Returns (best values, best cost, evaluations).
    """
    fixed = {k: v for k, v in start.items() if k not in {p.key for p in free}}
    count = 0

    def unit_cost(u: np.ndarray) -> float:
        nonlocal count
        count += 1
        return cost({**fixed, **{p.key: p.from_unit(x) for p, x in zip(free, u, strict=True)}})

    from scipy.optimize import minimize  # deferred: a command that only plans fits does not import scipy.optimize

    u0 = np.array([p.to_unit(start[p.key]) for p in free])
    res = minimize(unit_cost, u0, method="Nelder-Mead",
                   options={"maxfev": max_evaluations, "xatol": 1e-3, "fatol": 1e-5, "initial_simplex": None})
    values = {**fixed, **{p.key: p.from_unit(x) for p, x in zip(free, res.x, strict=True)}}
    return values, float(res.fun), count


def fit(scenarios: Sequence[Scenario], *, label: str, free: Sequence[FreeParameter], start: dict[str, float],
        metrics: Sequence[str] = TRACKING_TARGETS, weights: dict[str, float] | None = None,
        sweep: Scenario | None = None, max_evaluations: int = 150) -> FitResult:
    """Nelder-Mead on sum w (log ours/paper)^2; returns the best values and the final ours-vs-paper table.

    ``start`` holds the initial value of every free key; its other keys are applied as fixed values.
    """
    weights = weights or {}

    def cost(values: dict[str, float]) -> float:
        table = evaluate(scenarios, label, values, metrics, sweep=sweep)
        w = np.array([weights.get(m, 1.0) for m in table.metric])
        r = np.log(np.maximum(table.ratio.to_numpy(), 1e-12))
        return float(np.sum(w * r**2))

    values, best, count = minimise(cost, free=free, start=start, max_evaluations=max_evaluations)
    return FitResult(values, best, evaluate(scenarios, label, values, metrics, sweep=sweep), count)


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m motorbench.calibration", description=__doc__.splitlines()[0])
    ap.add_argument("configs", nargs="+")
    ap.add_argument("--label", required=True)
    ap.add_argument("--free", action="append", default=[], help="KEY=LOW:HIGH (log search when LOW > 0)")
    ap.add_argument("--start", action="append", default=[],
                    help="KEY=VALUE: initial value of a free key (default: the config's), or a fixed value otherwise")
    ap.add_argument("--metrics", default=",".join(TRACKING_TARGETS))
    ap.add_argument("--sweep", default=None, help="an order-sweep config whose Table 1 RMSE (p = 0, 1) joins the fit")
    ap.add_argument("--max-evaluations", type=int, default=150)
    args = ap.parse_args(argv)
    scenarios = [load_scenario(c) for c in args.configs]
    free = [FreeParameter.parse(f) for f in args.free]
    start = {k: float(v) for k, _, v in (s.partition("=") for s in args.start)}
    for p in free:
        if p.key not in start:
            start[p.key] = float(str(_lookup(scenarios[0], p.key)))
    result = fit(scenarios, label=args.label, free=free, start=start, metrics=args.metrics.split(","),
                 sweep=load_scenario(args.sweep) if args.sweep else None, max_evaluations=args.max_evaluations)
    print(f"# {result.evaluations} evaluations, cost {result.cost:.4g}")
    for k, v in result.values.items():
        print(f"{k} = {v:.6g}")
    print(result.table.to_string(index=False, float_format=lambda x: f"{x:.4g}"))


def _lookup(s: Scenario, key: str) -> object:
    node: object = s.to_dict()
    for part in key.split("."):
        if isinstance(node, list):
            node = next(c for c in node if c.get("label") == part)
        else:
            node = node[part]  # type: ignore[index]
    return node


if __name__ == "__main__":
    main()
