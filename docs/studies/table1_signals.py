"""Which signals could Algorithm 1 (Sec. 4.6) have used? A scan behind docs/reproduction.md, "Table 1".

For each hypothesis (Ts = 10 ms or 1 ms, the AR(1) load term on or off, measurement noise on or off) the sweep's
filter gets the qw_scale that puts Table 1's p = 0 RMSE on the printed 1.0748 (bisection), then the first Qw
ratio ``a`` of ``qw_steps = [a, 1e-4]`` is scanned. Printed per row: RMSE and MAE at p = 1, their ratio (the
paper's is 0.68; a Gaussian error gives 0.80), and RMSE at p = 2 and 4 (the paper's are within 2 % of p = 1).

    python docs/studies/table1_signals.py          # about 8 minutes on 2 cores
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from motorbench.order_sweep import order_sweep_table
from motorbench.scenario import load_scenario

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
BASE = {"10 ms": CONFIGS / "case2.yaml", "1 ms": CONFIGS / "case3.yaml"}
PAPER_P0_RMSE = 1.0748
RATIOS = (0.03, 0.1, 0.3, 1.0, 3.0)


def sweep(ts: str, ar1: bool, noise: bool, qw_scale: float, first_ratio: float, orders: list[int]):
    overrides = {"controllers.MPC_p.params.qw_scale": qw_scale,
                 "controllers.MPC_p.params.qw_steps": [first_ratio, 1e-4]}
    if not ar1:
        overrides["load_torque.ar1"] = None
    if not noise:
        overrides["measurement_noise.speed_std"] = 0.0
    return order_sweep_table(load_scenario(BASE[ts]).with_overrides(overrides), orders)


def hypothesis(args: tuple[str, bool, bool]) -> list[str]:
    ts, ar1, noise = args
    lo, hi = -14.0, -6.0  # log10 qw_scale; the p = 0 RMSE falls as qw_scale grows
    for _ in range(10):
        mid = 0.5 * (lo + hi)
        if sweep(ts, ar1, noise, 10**mid, 0.3, [0]).rmse_tau[0] > PAPER_P0_RMSE:
            lo = mid
        else:
            hi = mid
    qw = 10 ** (0.5 * (lo + hi))
    rows = []
    for a in RATIOS:
        t = sweep(ts, ar1, noise, qw, a, [1, 2, 4]).set_index("order")
        r1, m1 = t.rmse_tau[1], t.mae_tau[1]
        rows.append(f"| {ts} | {'on' if ar1 else 'off'} | {'on' if noise else 'off'} | {qw:.2g} | {a:g} | "
                    f"{r1:.3f} | {m1:.3f} | {m1 / r1:.2f} | {t.rmse_tau[2]:.3f} | {t.rmse_tau[4]:.3f} |")
    return rows


def main() -> None:
    hypotheses = [(ts, ar1, noise) for ts in BASE for ar1 in (True, False) for noise in (True, False)]
    print("| Ts | AR(1) | noise | qw_scale | a | RMSE p=1 | MAE p=1 | MAE/RMSE | RMSE p=2 | RMSE p=4 |")
    print("|---|---|---|---:|---:|---:|---:|---:|---:|---:|")
    with ProcessPoolExecutor(2) as pool:
        for rows in pool.map(hypothesis, hypotheses):
            print("\n".join(rows), flush=True)
    print("| paper | | | | | 0.2675 | 0.1816 | 0.68 | 0.2640 | 0.2626 |")


if __name__ == "__main__":
    main()
