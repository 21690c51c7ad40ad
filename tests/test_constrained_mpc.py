"""The flat MPC with operating limits (constraints.Constraints through ControlContext): the closed loop holds the
current, rate and speed limits the plant does not enforce; lean and straightforward loops agree; non-finite
estimates and infeasible hard QPs stop the run with a message naming the sample."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from motorbench.constraints import Constraints
from motorbench.controllers import build_controller
from motorbench.controllers.base import ControlContext
from motorbench.errors import ParameterError, SolverError
from motorbench.plant import DiscretePlant, MotorParameters
from motorbench.signals import Reference, transitions_from
from motorbench.simulate import simulate

from .conftest import constant_load_signals

TS = 0.001
# the shipped configs' Kalman tuning (configs/case2.yaml); the printed one amplifies the noise at 1 ms
PARAMS = {"order": 4, "horizon": 60, "qw_scale": 7.0e-10, "qw_steps": [0.3, 1.0e-4], "p0_scale": 1.0e-5,
          "reference_sampling_time": 0.01}


def fast_context(limits: Constraints, *, T=1.2, u_limits=(-24.0, 24.0)) -> ControlContext:
    ref = Reference(0.0, transitions_from([(0.1, 0.2, 2.0)]))  # 0 -> 2 rad/s in 0.1 s: ~20 A unconstrained
    return ControlContext(MotorParameters(), TS, u_limits[0], u_limits[1], ref, int(round(T / TS)), limits)


def run(limits: Constraints, params=None, *, load=3.5, at=0.7):
    ctx = fast_context(limits)
    c = build_controller("flat_mpc", ctx, label="MPC_p", params={**PARAMS, **(params or {})})
    sig = constant_load_signals(ctx, magnitude=load, at=at, speed_std=0.002, seed=1)
    return c, simulate(c, DiscretePlant(ctx.params, TS), sig)


def test_current_limit_binds_and_is_held_with_soft_rows():
    _, free = run(Constraints())
    assert np.abs(free.current).max() > 15.0  # the limit below really binds
    c, df = run(Constraints(current_max=8.0))
    assert np.abs(df.current).max() <= 1.02 * 8.0
    stats = c.stats()
    assert stats["qp_solves"] > 10 and stats["qp_fast_path"] > 0 and stats["qp_fallbacks"] == 0
    assert stats["qp_soft_multiplier_max"] < Constraints().slack_weight  # the penalty is above the exactness bound
    # tracking recovers after the (slower) transition
    assert abs(df.y.iloc[-1] - df.y_ref.iloc[-1]) < 0.02


@pytest.mark.parametrize("solver", ["piqp", "active_set"])
def test_lean_and_straightforward_loops_agree_under_limits(solver):
    limits = Constraints(current_max=8.0, input_rate_max=200.0)
    _, lean = run(limits, {"qp_solver": solver})
    _, ref = run(limits, {"qp_solver": solver, "lean": False})
    np.testing.assert_allclose(lean.u, ref.u, atol=1e-6)


def test_rate_limit_is_hard_and_speed_limit_soft():
    c, df = run(Constraints(input_rate_max=150.0, speed_max=1.8))
    du = np.abs(np.diff(np.r_[0.0, df.u]))
    assert du.max() <= 150.0 * TS + 1e-9
    assert df.y.max() <= 1.8 * 1.01  # reference 2 rad/s: held just below the speed limit (soft, to 1 %)
    # with measurement noise the estimate sometimes starts above 1.8 rad/s, where no input reaches the limit at
    # once under the rate limit: those steps use the slack (counted), the others hold it exactly
    assert 0 < c.stats()["qp_soft_steps"] < c.stats()["qp_solves"]


def test_non_finite_estimate_stops_the_run_naming_the_sample():
    for limits in (Constraints(), Constraints(current_max=8.0)):
        for lean in (True, False):
            ctx = fast_context(limits)
            c = build_controller("flat_mpc", ctx, label="MPC_p", params={**PARAMS, "lean": lean})
            c.reset()
            for k in range(5):
                c.step(k, 0.0, 0.0)
            with pytest.raises(SolverError, match="non-finite at sample 5"):
                c.step(5, float("nan"), 0.0)


def test_infeasible_hard_current_limit_stops_the_run_naming_the_sample():
    """Spinning at 5 rad/s with the input held near 0 V by a 1 V/s rate limit, the back-EMF drives ~50 A: no plan
    keeps a hard 1 A limit once the estimate has converged."""
    ctx = fast_context(Constraints(current_max=1.0, current_soft=False, input_rate_max=1.0))
    c = build_controller("flat_mpc", ctx, label="MPC_p", params=PARAMS)
    sig = constant_load_signals(ctx, magnitude=0.0, speed_std=0.0)
    with pytest.raises(SolverError, match=r"MPC_p: sample \d+ \(t = .* s\): the constrained QP is infeasible"):
        simulate(c, DiscretePlant(ctx.params, TS), sig, initial_state=(5.0, 0.0))


def test_bad_constraints_are_parameter_errors():
    for kw in ({"current_max": -1.0}, {"input_rate_max": 0.0}, {"speed_min": 2.0, "speed_max": 1.0},
               {"slack_norm": "l2"}, {"current_soft": "yes"}, {"slack_weight": float("inf")}):
        with pytest.raises(ParameterError, match="constraints"):
            Constraints(**kw)
    assert not Constraints().has_rows and Constraints(speed_min=-1.0).has_rows
    assert dataclasses.replace(Constraints(), current_max=2.0).speed is None
