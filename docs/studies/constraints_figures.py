"""The figures and the metric table of docs/constraints.md: configs/limits-case3.yaml with and without its limits.

Runs every controller of the shipped current-limit scenario (seed 1) and MPC_p once more with the limits removed,
prints the Markdown metric table and writes docs/figures/constraints-*.png (plots.plot_limits: the whole run, the
reference transition and the load step).

    python docs/studies/constraints_figures.py          # about a minute on 2 cores
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

from motorbench.closed_loop import run_scenario_controller  # noqa: E402
from motorbench.factory import limit_lines  # noqa: E402
from motorbench.metrics import limit_metrics  # noqa: E402
from motorbench.plots import plot_limits  # noqa: E402
from motorbench.scenario import load_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "docs" / "figures"
COLUMNS = ("nrmse", "iae", "i_peak", "i_over_time", "i_over_integral", "du_peak", "u_at_bound")
WINDOWS = {"transition": (0.95, 1.35), "load-step": (3.9, 5.6)}


def main() -> None:
    sc = load_scenario(ROOT / "configs" / "limits-case3.yaml")
    limits = limit_lines(sc)
    if limits is None:
        raise SystemExit("configs/limits-case3.yaml has no limits beyond the input box")
    runs = {label: run_scenario_controller(sc, label, sc.seed) for label in sc.labels}
    free = sc.with_overrides({"constraints.current_max": None, "constraints.input_rate_max": None})
    runs["MPC_p without limits"] = out = run_scenario_controller(free, "MPC_p", sc.seed)
    # its violations measured against the shipped limit (its own run has none to measure against)
    out.metrics.update(limit_metrics(out.series["current"].to_numpy(), out.series["u"].to_numpy(), sc.sampling_time,
                                     u_min=sc.input_limits.min, u_max=sc.input_limits.max,
                                     current_max=limits["current_max"]))
    print("| controller | " + " | ".join(COLUMNS) + " | QP steps: fast / active set / PIQP polished |")
    print("|---" * (len(COLUMNS) + 2) + "|")
    for label, out in runs.items():
        m = out.metrics
        qp = (f"{out.stats.get('qp_fast_path', '')} / {out.stats.get('qp_active_set', '-')} / "
              f"{out.stats.get('qp_piqp_polished', '-')}" if "qp_fast_path" in out.stats else "-")
        cells = [f"{m[c]:.4g}" for c in COLUMNS]
        print(f"| {label} | " + " | ".join(cells) + f" | {qp} |")
    for label, out in runs.items():
        if "qp_soft_multiplier_max" in out.stats:
            st = out.stats
            print(f"{label}: soft steps {st['qp_soft_steps']}, largest soft multiplier norm "
                  f"{st['qp_soft_multiplier_max']:.3g} (slack_weight {sc.constraints.slack_weight:g}), step time "
                  f"median {st['step_time_median'] * 1e6:.0f} us, p99 {st['step_time_p99'] * 1e6:.0f} us")
    series = {label: out.series for label, out in runs.items() if label != "MPC_p without limits"}
    OUT.mkdir(parents=True, exist_ok=True)
    plot_limits(series, OUT / "constraints-run.png", limits=limits, title="limits-case3: the whole run")
    for name, (t0, t1) in WINDOWS.items():
        window = {label: df[(df.t >= t0) & (df.t <= t1)] for label, df in series.items()}
        plot_limits(window, OUT / f"constraints-{name}.png", limits=limits, title=f"limits-case3: the {name}")
    print(f"wrote {OUT}/constraints-*.png")


if __name__ == "__main__":
    main()
