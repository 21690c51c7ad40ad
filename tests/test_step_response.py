"""Step-response figures (step_response.py) against python-control's step_info on the same sampled response."""

import math

import control
import numpy as np
import pytest

from motorbench.signals import Reference, transitions_from
from motorbench.step_response import STEP_METRICS, largest_transition, step_figures, step_response_metrics


def second_order_response(Ts=1e-3, T=6.0, zeta=0.3, wn=4.0):
    sys = control.c2d(control.tf([wn**2], [1.0, 2 * zeta * wn, wn**2]), Ts, "zoh")
    t = np.arange(int(round(T / Ts))) * Ts
    return t, np.asarray(control.step_response(sys, T=t).outputs).reshape(-1)


@pytest.mark.parametrize("zeta", [0.2, 0.5, 0.9, 1.5])
@pytest.mark.parametrize("level,size", [(0.0, 1.0), (1.0, 2.5), (3.0, -1.5)])
def test_figures_match_step_info(zeta, level, size):
    t, y = second_order_response(zeta=zeta)
    start = 0.5
    tt = np.r_[np.arange(0.0, start, 1e-3), start + t]  # a flat stretch before the transition
    yy = np.r_[np.full(500, level), level + size * y]
    ours = step_figures(tt, yy, start=start, end=math.inf, level=level, target=level + size)
    ref = control.step_info(size * y, timepts=t, final_output=size)
    assert ours["step_overshoot"] == pytest.approx(ref["Overshoot"], abs=1e-9)
    assert ours["step_rise_time"] == pytest.approx(ref["RiseTime"], abs=1e-12)
    if math.isnan(ref["SettlingTime"]):
        assert math.isnan(ours["step_settling_time"])
    else:
        assert ours["step_settling_time"] == pytest.approx(ref["SettlingTime"], abs=1e-12)
    assert ours["step_ss_error"] == pytest.approx(level + size - np.mean(yy[-600:]), rel=1e-9, abs=1e-12)


def test_unsettled_and_no_transition():
    t = np.arange(1000) * 1e-3
    y = np.sin(20 * t) + 1.0  # never settles within 2 %
    assert math.isnan(step_figures(t, y, start=0.0, end=math.inf, level=0.0, target=1.0)["step_settling_time"])
    out = step_response_metrics(t, y, Reference(2.0))
    assert set(out) == set(STEP_METRICS) and all(math.isnan(v) for v in out.values())


def test_largest_transition_and_its_window():
    ref = Reference(0.0, transitions_from([(1.0, 2.0, 1.0), (5.0, 6.0, 4.0), (9.0, 9.5, 3.0)]))
    assert largest_transition(ref) == (5.0, 9.0, 1.0, 4.0)
    t = np.arange(12000) * 1e-3
    y = ref.sample(t.size, 1e-3)  # perfect tracking: no overshoot, settles at the transition's end
    out = step_response_metrics(t, y, ref)
    assert out["step_overshoot"] == 0.0 and out["step_ss_error"] == 0.0
    assert 0.0 < out["step_rise_time"] < 1.0 and out["step_settling_time"] <= 1.0


def test_run_metrics_have_the_step_columns_after_the_existing_ones():
    from pathlib import Path

    from motorbench.closed_loop import run_scenario_controller
    from motorbench.scenario import load_scenario

    s = load_scenario(Path(__file__).resolve().parents[1] / "configs" / "case2.yaml").with_overrides(
        {"duration": 12.0})
    out = run_scenario_controller(s, "PID", 1)
    from motorbench.metrics import LIMIT_METRICS

    keys = list(out.metrics)
    assert keys[9:13] == list(STEP_METRICS) and keys[13:] == list(LIMIT_METRICS)  # the limit metrics come last
    assert keys[:9] == ["nrmse", "iae", "itae", "u_l2", "du_l2", "rmse_tau", "mae_tau", "emax_tau", "std_tau"]
    ref = control.step_info(out.series["y"].to_numpy()[100:1200], timepts=np.arange(1100) * 0.01, final_output=2.335)
    assert out.metrics["step_overshoot"] == pytest.approx(ref["Overshoot"], abs=1e-9)
    assert out.metrics["step_rise_time"] == pytest.approx(ref["RiseTime"], abs=1e-12)
