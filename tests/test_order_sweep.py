"""Algorithm 1: polynomial-order sensitivity of the disturbance estimate."""

import json

import numpy as np
import pandas as pd
import pytest

from motorbench.errors import TaskFailed
from motorbench.order_sweep import base_signals, order_sweep_table
from motorbench.scenario import parse_scenario


def sweep_scenario(**load):
    return parse_scenario({
        "name": "sweep", "seed": 1, "sampling_time": 0.01, "duration": 10.0,
        "reference": {"initial": 0.0},
        "plant": {"initial_state": "rest"},
        "load_torque": load or {"kind": "composite", "ar1": {"alpha": 0.94, "sigma": 0.25}},
        "measurement_noise": {"speed_std": 0.015},
        "controllers": [{"label": "MPC_p", "type": "flat_mpc", "params": {"q_lead": 1.0}}],
        "order_sweep": {"orders": [0, 1, 2]},
    })


def test_table_layout_and_fixed_base_signals():
    s = sweep_scenario()
    u1, y1, t1 = base_signals(s, 1)
    u2, y2, t2 = base_signals(s, 1)
    np.testing.assert_array_equal(y1, y2)
    assert np.all(u1 == u1[0])  # constant reference -> constant open-loop input
    table = order_sweep_table(s)
    assert list(table.columns) == ["order", "rmse_tau", "mae_tau", "emax_tau", "std_tau"]
    assert list(table.order) == [0, 1, 2]
    assert np.all(np.isfinite(table.drop(columns="order").to_numpy()))


def test_open_loop_base_signals_are_computed_once_per_scenario_without_controllers():
    """A Kalman fit changes only the filter's tuning: the open-loop signals are shared (read-only) and equal a
    fresh computation; another seed or another load is another realisation."""
    from motorbench import order_sweep

    s = sweep_scenario()
    first = base_signals(s, 1)
    retuned = s.with_overrides({"controllers.MPC_p.params.qw_scale": 1e-3, "controllers.MPC_p.params.order": 2})
    assert all(a is b for a, b in zip(base_signals(retuned, 1), first, strict=True))
    fresh = order_sweep._open_loop_signals(s, 1)
    for cached, computed in zip(first, fresh, strict=True):
        np.testing.assert_array_equal(cached, computed)
        assert not cached.flags.writeable
    assert not np.array_equal(base_signals(s, 2)[1], first[1])
    assert not np.array_equal(base_signals(s.with_overrides({"load_torque.ar1.sigma": 0.5}), 1)[1], first[1])


def test_the_fits_table_one_equals_the_loops_to_round_off():
    """``fast`` (the fits): each filter's recursion as one banded solve; Table 1 within 1e-12 relative."""
    s = sweep_scenario().with_overrides({"sampling_time": 0.001, "order_sweep.orders": [0, 1, 3, 5]})
    exact, fast = order_sweep_table(s), order_sweep_table(s, fast=True)
    assert list(fast.order) == list(exact.order)
    np.testing.assert_allclose(fast.to_numpy(), exact.to_numpy(), rtol=1e-12, atol=0)


def test_ramp_load_is_followed_by_p_ge_1_and_lagged_by_p_0():
    """A ramp disturbance: the integrating model (p = 0) lags, the ramp model (p = 1) does not (noise-free)."""
    s = sweep_scenario(kind="composite", tau0=0.0, alpha1=0.5, alpha2=0.0, amplitude=0.0, t_switch=100.0,
                       tau_c=0.0, c_tau=0.0)
    s = s.with_overrides({"measurement_noise.speed_std": 0.0})
    table = order_sweep_table(s).set_index("order")
    assert table.loc[1, "mae_tau"] < 0.2 * table.loc[0, "mae_tau"]


def test_estimation_error_does_not_depend_on_the_input():
    """Linear plant equal to the filter's model: x - x_hat obeys a recursion without u, so Algorithm 1's
    open-loop and closed-loop base signals give the same Table 1 (up to round-off)."""
    s = sweep_scenario().with_overrides({"reference": {"initial": 0.0, "transitions": [
        {"start": 1.0, "end": 4.0, "to": 2.0}]}})
    open_loop = order_sweep_table(s)
    closed = order_sweep_table(s.with_overrides({"order_sweep.signals": "closed_loop"}))
    u_open, _, _ = base_signals(s, 1)
    u_closed, _, _ = base_signals(s.with_overrides({"order_sweep.signals": "closed_loop"}), 1)
    assert np.ptp(u_closed) > 1.0 and np.ptp(u_open) == 0.0  # really different inputs
    np.testing.assert_allclose(closed.to_numpy(), open_loop.to_numpy(), rtol=1e-7, atol=1e-9)


def test_run_order_sweep_gives_the_same_tables_on_worker_processes(tmp_path):
    from motorbench.executors import ProcessExecutor
    from motorbench.order_sweep import run_order_sweep

    s = sweep_scenario().with_overrides({"duration": 3.0})
    inline = run_order_sweep(scenario=s, orders=[0, 1], out=tmp_path / "inline", progress=False, executor="inline")
    with ProcessExecutor(2) as engine:
        pooled = run_order_sweep(scenario=s, orders=[0, 1], out=tmp_path / "pool", progress=False, engine=engine)
    for name in ("order_sweep.csv", "order_sweep_closed_loop.csv"):
        a, b = pd.read_csv(inline / name), pd.read_csv(pooled / name)
        timing = [c for c in a.columns if c.startswith("step_time")]
        pd.testing.assert_frame_equal(a.drop(columns=timing), b.drop(columns=timing))


def test_a_failed_order_names_the_row_and_keeps_the_others(tmp_path, monkeypatch):
    import motorbench.order_sweep as sweep

    def broken(scenario, order, seed):
        raise RuntimeError("solver exploded")

    monkeypatch.setattr(sweep, "closed_loop_row", broken)
    s = sweep_scenario().with_overrides({"duration": 1.0})
    with pytest.raises(TaskFailed, match=r"1 of 2 task\(s\) failed \(first: sweep-order-sweep/closed_loop-p0@seed1: "
                                         r"RuntimeError: solver exploded\)"):
        sweep.run_order_sweep(scenario=s, orders=[0], out=tmp_path, progress=False, executor="inline", summary=False)
    folder = tmp_path / "sweep-order-sweep"
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["status"] == "failed" and [t["status"] for t in manifest["tasks"]] == ["failed", "ok"]
    assert list(pd.read_csv(folder / "order_sweep.csv")["order"]) == [0]  # the row that ran is kept
    assert not (folder / "order_sweep_closed_loop.csv").exists()  # its only row failed
