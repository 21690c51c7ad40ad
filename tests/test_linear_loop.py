"""linear_loop.py: the closed loop of PID and LQI as one recursion equals the Python loop (simulate.py) to round-off,
falls back to the Python loop where the loop is not linear (saturation, estimator, friction, delay), and the
controllers' ``linear_law`` gives the inputs of their ``step``."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from motorbench.closed_loop import run_scenario_controller
from motorbench.controllers import build_controller
from motorbench.factory import build_context
from motorbench.linear_loop import fit_metrics, linear_closed_loop
from motorbench.scenario import load_scenario

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
#: Every metric of the recursion within this relative distance of the Python loop's (or ABSOLUTE, for values that
#: are themselves round-off or differences of nearly equal numbers: a steady-state error of 1e-14 rad/s).
RELATIVE, ABSOLUTE = 1e-9, 1e-12


def assert_metrics_close(fast: dict[str, float], exact: dict[str, float]) -> None:
    assert fast.keys() == exact.keys()
    for key, value in exact.items():
        if math.isnan(value):
            assert math.isnan(fast[key]), key
        else:
            assert fast[key] == pytest.approx(value, rel=RELATIVE, abs=ABSOLUTE), key


@pytest.mark.parametrize("config", ["case1.yaml", "case2.yaml", "case3.yaml", "case1-paper-literal.yaml"])
@pytest.mark.parametrize("label", ["PID", "LQI"])
def test_recursion_equals_the_python_loop(config, label):
    """Cases I-III (10 ms and 1 ms, step and composite loads with AR(1) and noise), and the paper-literal LQI
    (no feed-forward, other weights)."""
    scenario = load_scenario(CONFIGS / config).select([label])
    exact = run_scenario_controller(scenario, label, scenario.seed)
    series = linear_closed_loop(scenario, label, scenario.seed)
    assert series is not None
    assert list(series.columns) == list(exact.series.columns)
    for column in ("t", "y_ref", "tau_load"):
        assert np.array_equal(series[column], exact.series[column])
    for column in ("y", "y_meas", "current", "u"):
        gap = np.max(np.abs(series[column] - exact.series[column])) / np.max(np.abs(exact.series[column]))
        assert gap < 1e-11, column
    assert_metrics_close(fit_metrics(scenario, label, scenario.seed), exact.metrics)


def test_with_current_noise_and_a_mismatched_plant():
    scenario = load_scenario(CONFIGS / "case2.yaml").select(["LQI"]).with_overrides(
        {"measurement_noise.current_std": 0.05, "plant.mismatch.J_e": 0.2, "seed": 4})
    exact = run_scenario_controller(scenario, "LQI", 4)
    assert_metrics_close(fit_metrics(scenario, "LQI", 4), exact.metrics)


@pytest.mark.parametrize("label", ["PID", "LQI"])
def test_a_saturating_loop_falls_back_to_the_python_loop(label):
    """+-17 V is less than the loop asks for at its peak (17.4-17.6 V): the linear solution leaves the box, so the
    result is the exact loop's (identical floats), whose inputs do reach the bound."""
    scenario = load_scenario(CONFIGS / "case2.yaml").select([label]).with_overrides(
        {"input_limits.min": -17.0, "input_limits.max": 17.0})
    exact = run_scenario_controller(scenario, label, scenario.seed)
    assert exact.metrics["u_at_bound"] > 0
    assert linear_closed_loop(scenario, label, scenario.seed) is None
    fast = fit_metrics(scenario, label, scenario.seed)
    assert fast.keys() == exact.metrics.keys()
    assert all(fast[k] == v or (math.isnan(fast[k]) and math.isnan(v)) for k, v in exact.metrics.items())


@pytest.mark.parametrize(("overrides", "label"), [
    ({}, "MPC_p"),  # an estimator, no linear law
    ({"plant.coulomb_friction": 0.5}, "PID"),
    ({"plant.backlash": 0.01}, "LQI"),
    ({"plant.delay": 1}, "PID"),
    ({"plant.substeps": 2}, "LQI"),
    ({"measurement_noise.encoder_counts": 4096}, "PID"),
])
def test_loops_that_are_not_linear_are_not_claimed(overrides, label):
    scenario = load_scenario(CONFIGS / "case1.yaml").with_overrides(overrides)
    assert linear_closed_loop(scenario, label, scenario.seed) is None


@pytest.mark.parametrize("label", ["PID", "LQI"])
def test_linear_law_gives_the_inputs_of_step(label):
    """Any measurement sequence (not a closed loop): the law's recursion and ``step`` give the same inputs."""
    scenario = load_scenario(CONFIGS / "case2.yaml")
    spec = next(c for c in scenario.controllers if c.label == label)
    controller = build_controller(spec.type, build_context(scenario), label=label, params=dict(spec.params))
    law = controller.linear_law()
    rng = np.random.default_rng(11)
    n = scenario.n_steps
    meas = np.column_stack([2.0 + 0.3 * rng.normal(size=n), 1.0 + 0.1 * rng.normal(size=n)])
    controller.reset()
    stepped = np.array([controller.step(k, meas[k, 0], meas[k, 1]) for k in range(n)])
    assert np.all(np.abs(stepped) < 48.0)  # inside the limits, where the law holds
    x = law.X0 @ meas[0] + law.x0
    from_law = np.empty(n)
    for k in range(n):
        from_law[k] = law.C @ x + law.D @ meas[k] + law.g[k]
        x = law.A @ x + law.B @ meas[k] + law.f[k]
    np.testing.assert_allclose(from_law, stepped, rtol=0, atol=1e-11 * np.max(np.abs(stepped)))


def test_controllers_without_a_linear_form_say_so():
    scenario = load_scenario(CONFIGS / "case1.yaml")
    spec = next(c for c in scenario.controllers if c.label == "MPC_p")
    assert build_controller(spec.type, build_context(scenario), label="MPC_p",
                            params=dict(spec.params)).linear_law() is None
