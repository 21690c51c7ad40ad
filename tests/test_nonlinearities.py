"""Gearhead nonlinearities of the plant: Coulomb friction and backlash (docs/nonlinearities.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from motorbench.closed_loop import run_scenario_controller
from motorbench.errors import ParameterError
from motorbench.factory import build_plant
from motorbench.plant import DiscretePlant, MotorParameters, gap_model
from motorbench.scenario import parse_scenario

P = MotorParameters()


def drive(plant: DiscretePlant, u, tau=0.0, state=(0.0, 0.0)):
    """Step ``plant`` under the input sequence ``u`` (and a constant or per-sample load); record everything."""
    omega, current = state
    n = len(u)
    taus = np.broadcast_to(np.asarray(tau, dtype=float), (n,))
    out = {"y": np.empty(n), "i": np.empty(n), "wm": np.empty(n), "gap": np.empty(n), "side": np.empty(n)}
    for k in range(n):
        omega, current = plant.step(omega, current, float(u[k]), float(taus[k]))
        out["y"][k], out["i"][k] = omega, current
        out["wm"][k], out["gap"][k], out["side"][k] = plant.motor_speed, plant.gap, plant.contact
    return out


def sine(n, Ts, amplitude=20.0, freq=0.5):
    return amplitude * np.sin(2 * np.pi * freq * np.arange(n) * Ts)


def zoh_samples(Ts, u, tau):
    """The exact ZOH recursion x(k+1) = A x(k) + B u(k) + E tau(k) of the linear model."""
    model = DiscretePlant(P, Ts).model
    x = np.zeros(2)
    ys = np.empty(len(u))
    for k in range(len(u)):
        x = model.A @ x + model.B[:, 0] * u[k] + model.E[:, 0] * tau[k]
        ys[k] = x[0]
    return ys


def scenario(**plant):
    return parse_scenario({
        "name": "nl", "sampling_time": 0.01, "duration": 3.0,
        "plant": {"initial_state": "steady", **plant},
        "reference": {"initial": 2.0, "transitions": [{"start": 0.5, "end": 1.2, "to": -2.0}]},
        "load_torque": {"kind": "step", "time": 0.0, "magnitude": 0.3},
        "controllers": [{"label": "LQI", "type": "lqi"}],
    }, source="nl.yaml")


# ----------------------------------------------------------------------------------------------------------
# The linear plant is the special case
# ----------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("substeps", [1, 7])
def test_no_friction_no_backlash_is_the_linear_zoh_plant(substeps):
    Ts, n = 0.01, 400
    u = sine(n, Ts)
    tau = np.where(np.arange(n) > 150, 2.0, 0.0)
    plant = DiscretePlant(P, Ts, substeps=substeps, coulomb=0.0, backlash=0.0)
    ys = drive(plant, u, tau)["y"]
    ref = zoh_samples(Ts, u, tau)
    np.testing.assert_allclose(ys, ref, rtol=0, atol=1e-12 * max(1.0, np.abs(ref).max()))


def test_backlash_in_permanent_contact_is_the_linear_plant():
    """A load that always pushes back keeps the teeth in contact: backlash never acts (same samples)."""
    Ts, n = 0.001, 2000
    u = 12.0 + 4.0 * np.sin(2 * np.pi * 1.0 * np.arange(n) * Ts)
    linear = drive(DiscretePlant(P, Ts, substeps=4), u, tau=3.0)
    play = drive(DiscretePlant(P, Ts, substeps=4, backlash=0.05), u, tau=3.0)
    assert set(play["side"]) == {1.0}
    np.testing.assert_allclose(play["y"], linear["y"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(play["i"], linear["i"], rtol=0, atol=1e-12)


def test_gap_model_is_the_equivalent_drive_when_rigid():
    """Sum of the two sides' equations = (2): J_m + J_l = J_e, b_m + b_l = b_e."""
    f = 0.3
    model = gap_model(P, f)
    Jm, Jl = f * P.J_e, (1 - f) * P.J_e
    assert model.A[0, 2] * Jm == pytest.approx(P.eta * P.k_m)
    assert -model.A[0, 0] * Jm - model.A[1, 1] * Jl == pytest.approx(P.b_e)
    assert model.E[1, 0] * Jl == pytest.approx(-1.0)


def test_invalid_nonlinearity_parameters():
    with pytest.raises(ParameterError, match="backlash"):
        DiscretePlant(P, 0.01, backlash=-0.1)
    with pytest.raises(ParameterError, match="motor_inertia_fraction"):
        DiscretePlant(P, 0.01, backlash=0.1, motor_inertia_fraction=1.0)


# ----------------------------------------------------------------------------------------------------------
# Coulomb friction
# ----------------------------------------------------------------------------------------------------------


def test_coulomb_friction_raises_the_steady_state_current_by_tau_c_over_eta_km():
    coulomb = 1.0
    base = run_scenario_controller(scenario(), "LQI", 0).series
    rubbed = run_scenario_controller(scenario(coulomb_friction=coulomb, substeps=4), "LQI", 0).series
    # at the end: settled at -2 rad/s (friction opposes the motion, so it adds |tau_c| to the needed torque)
    tail = slice(-30, None)
    assert np.abs(rubbed["y"].to_numpy()[tail] + 2.0).max() < 1e-3
    delta_i = rubbed["current"].to_numpy()[tail].mean() - base["current"].to_numpy()[tail].mean()
    assert delta_i == pytest.approx(-coulomb / (P.eta * P.k_m), rel=1e-3)
    # and at the start (steady state at +2 rad/s, friction included in the equilibrium)
    assert rubbed["current"].iloc[0] - base["current"].iloc[0] == pytest.approx(coulomb / (P.eta * P.k_m))


def test_build_plant_passes_every_nonlinearity():
    plant = build_plant(scenario(coulomb_friction=0.5, coulomb_smoothing=0.01, substeps=3, backlash=0.02,
                                 motor_inertia_fraction=0.3))
    assert (plant.coulomb, plant.smoothing, plant.substeps, plant.backlash) == (0.5, 0.01, 3, 0.02)
    assert plant.motor_inertia_fraction == 0.3


# ----------------------------------------------------------------------------------------------------------
# Backlash
# ----------------------------------------------------------------------------------------------------------


def test_backlash_dead_zone_on_a_reversal():
    """On each torque reversal the teeth separate, the motor side crosses the gap (exactly ``backlash`` of
    relative angle) while the load coasts freely, and the gap closes on the other flank."""
    Ts, n, b = 0.001, 2500, 0.02
    plant = DiscretePlant(P, Ts, substeps=10, backlash=b)
    u = sine(n, Ts)
    run = drive(plant, u, state=(0.0, 0.0))
    linear = drive(DiscretePlant(P, Ts, substeps=10), u, state=(0.0, 0.0))
    side = run["side"]
    # the first reversal: contact +1 -> gap -> contact -1
    start = int(np.argmax(side == 1))
    opened = start + int(np.argmax(side[start:] == 0))
    closed = opened + int(np.argmax(side[opened:] == -1))
    assert start < opened < closed
    duration = (closed - opened) * Ts
    assert duration > 0.05  # a measurable dead time: 130 ms here
    # relative angle theta_m - theta_l integrated from the two speeds: the motor crosses the whole gap
    rel = np.cumsum(run["wm"] - run["y"]) * Ts
    crossed = rel[closed] - rel[opened]
    assert crossed == pytest.approx(-b, rel=0.02)
    assert run["gap"][opened] == pytest.approx(b / 2) and run["gap"][closed] == pytest.approx(-b / 2)
    # while the gap is open the load is decoupled from the input: free decay with J_e / b_e (same split)
    y = run["y"][opened + 1 : closed - 1]
    np.testing.assert_allclose(y[1:] / y[:-1], math.exp(-Ts * P.b_e / P.J_e), rtol=1e-9)
    # and the output visibly differs from the rigid drive
    assert np.abs(run["y"] - linear["y"]).max() > 0.1


@pytest.mark.parametrize("smoothing", [0.01, 0.0])
def test_backlash_substep_convergence(smoothing):
    """Fixed sub-steps, events located inside the sub-step, friction held over it: first order. Halving the
    sub-step from Ts/20 to Ts/40 changes the output by less than 1e-5 rad/s (5e-6 relative to the 2 rad/s
    swing), and each halving about halves the change."""
    Ts, n = 0.001, 3000
    u = sine(n, Ts)
    runs = {s: drive(DiscretePlant(P, Ts, substeps=s, backlash=0.02, coulomb=0.3, smoothing=smoothing), u,
                     tau=0.5)["y"] for s in (10, 20, 40)}
    d1 = np.abs(runs[10] - runs[20]).max()
    d2 = np.abs(runs[20] - runs[40]).max()
    assert d2 < 1e-5
    assert 0.3 < d2 / d1 < 0.7  # first order: halved


def test_backlash_without_friction_converges_faster():
    Ts, n = 0.001, 3000
    u = sine(n, Ts)
    runs = {s: drive(DiscretePlant(P, Ts, substeps=s, backlash=0.02), u, tau=0.5)["y"] for s in (10, 20)}
    assert np.abs(runs[10] - runs[20]).max() < 1e-6


def test_backlash_starts_from_the_state_it_is_given():
    """A state the plant did not produce (a new run) re-initialises the gear state: same samples twice."""
    Ts, n = 0.001, 500
    plant = DiscretePlant(P, Ts, substeps=5, backlash=0.02)
    u = sine(n, Ts, freq=2.0)
    first = drive(plant, u, tau=0.2)
    second = drive(plant, u, tau=0.2)
    np.testing.assert_array_equal(first["y"], second["y"])
    # at rest without load torque nothing is transmitted: the run starts in the middle of the gap
    fresh = DiscretePlant(P, Ts, backlash=0.02)
    fresh.step(0.0, 0.0, 0.0, 0.0)
    assert fresh.contact == 0 and fresh.gap == 0.0


def test_backlash_in_closed_loop_through_the_scenario():
    base = run_scenario_controller(scenario(substeps=4), "LQI", 0)
    play = run_scenario_controller(scenario(substeps=4, backlash=0.05), "LQI", 0)
    assert not np.array_equal(base.series["y"], play.series["y"])
    assert play.metrics["iae"] > base.metrics["iae"]
    # still tracks: the integral action closes the loop around the dead zone
    assert abs(play.series["y"].iloc[-1] + 2.0) < 0.05
