"""The flat model (12)-(20), (55) against the physical model, and tau_hat reconstruction."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.signal import lfilter, lfilter_zi, ss2tf

from motorbench.flat import (
    FlatCoefficients,
    TorqueReconstructor,
    discrete_flat_model,
    flat_from_physical,
    flat_model,
    input_from_flat,
    physical_from_flat,
    xi_from_load,
)
from motorbench.plant import DiscretePlant, MotorParameters, discretise, physical_model

P = MotorParameters()


def test_coefficients_closed_form():
    c = FlatCoefficients.from_parameters(P)
    assert c.a0 == pytest.approx((81**2 * 0.0822 * 0.082321 + 0.651 * 6.562) / (2.4 * 0.612e-3), rel=1e-14)
    assert c.a1 == pytest.approx(6.562 / 2.4 + 0.651 / 0.612e-3, rel=1e-14)
    assert c.b == pytest.approx(81 * 0.0822 / (2.4 * 0.612e-3), rel=1e-14)


def _tf(A, B, C):
    num, den = ss2tf(A, B, C, np.zeros((1, B.shape[1])))
    return num[0] / den[0], den / den[0]


def test_same_continuous_input_output_transfer_function():
    phys, flat = physical_model(P), flat_model(P)
    n1, d1 = _tf(phys.A, phys.B, phys.C)
    n2, d2 = _tf(flat.A, flat.B, flat.C)
    np.testing.assert_allclose(d1, d2, rtol=1e-12)
    np.testing.assert_allclose(n1, n2, rtol=1e-10, atol=1e-9)


@pytest.mark.parametrize("Ts", [1e-3, 1e-2])
def test_same_discrete_input_output_transfer_function(Ts):
    phys, flat = discretise(physical_model(P), Ts), discrete_flat_model(P, Ts)
    # Equal Markov parameters C A^k B for k = 0..5 <=> equal pulse transfer function (2 states).
    for k in range(6):
        a = phys.C @ np.linalg.matrix_power(phys.A, k) @ phys.B
        b = flat.C @ np.linalg.matrix_power(flat.A, k) @ flat.B
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-15)


def test_xi_from_smooth_load_reproduces_physical_output():
    """(16)-(17): driving the flat model with xi(t) from a smooth tau_L(t) gives the physical output."""
    def u(t):
        return 20.0 + 5.0 * np.sin(3.0 * t)

    def tau(t):
        return 2.0 + np.sin(0.85 * t) + 0.3 * np.sin(7.0 * t)

    def dtau(t):
        return 0.85 * np.cos(0.85 * t) + 2.1 * np.cos(7.0 * t)

    phys, flat = physical_model(P), flat_model(P)
    x0 = np.array([1.0, 3.0])
    z0 = flat_from_physical(P, x0[0], x0[1], tau(0.0))
    opts = dict(method="Radau", rtol=1e-10, atol=1e-12, t_eval=np.linspace(0, 3, 301))
    sp = solve_ivp(lambda t, x: phys.A @ x + phys.B[:, 0] * u(t) + phys.E[:, 0] * tau(t), (0, 3), x0, **opts)
    sf = solve_ivp(lambda t, z: flat.A @ z + flat.B[:, 0] * u(t) + flat.E[:, 0] * xi_from_load(P, tau(t), dtau(t)),
                   (0, 3), z0, **opts)
    np.testing.assert_allclose(sf.y[0], sp.y[0], rtol=1e-6, atol=1e-7)


def test_state_maps_are_inverse_and_input_parametrisation_satisfies_eq_2():
    y, dy, tau = 2.0, 0.7, 1.5
    omega, current = physical_from_flat(P, y, dy, tau)
    np.testing.assert_allclose(flat_from_physical(P, omega, current, tau), [y, dy], rtol=1e-12)
    # Along a smooth flat trajectory y(t), u from (14) makes both equations of (2) hold.
    t = np.linspace(0.0, 2.0, 11)
    yy, dyy, ddyy = np.sin(t), np.cos(t), -np.sin(t)
    tt, dtt = 1.0 + 0.5 * t**2, t
    u = input_from_flat(P, yy, dyy, ddyy, tt, dtt)
    i = (P.J_e * dyy + P.b_e * yy + tt) / (P.eta * P.k_m)
    di = (P.J_e * ddyy + P.b_e * dyy + dtt) / (P.eta * P.k_m)
    np.testing.assert_allclose(P.J_e * dyy, -P.b_e * yy + P.eta * P.k_m * i - tt, atol=1e-12)
    np.testing.assert_allclose(P.L * di, -P.R * i - P.eta * P.k_e * yy + u, atol=1e-9)


@pytest.mark.parametrize("Ts", [1e-3, 1e-2])
def test_first_order_reconstruction_inverts_the_sampled_disturbance_exactly(Ts):
    """The xi sequence equivalent to a sampled tau makes the flat ZOH model reproduce the plant's samples, and
    the first-order reconstruction maps it back to tau."""
    rng = np.random.default_rng(1)
    n = 400
    tau = 2.0 + np.cumsum(rng.normal(0, 0.05, n))
    u = 15.0 + rng.normal(0, 1.0, n)
    rec = TorqueReconstructor(P, Ts, "first_order")
    # The equivalent xi sequence: the inverse filter G_tau / G_xi, started at rest at tau[0].
    xi_eq = lfilter(rec.a, rec.b, tau, zi=lfilter_zi(rec.a, rec.b) * tau[0])[0]
    plant, flat = DiscretePlant(P, Ts), discrete_flat_model(P, Ts)
    x = np.array(plant.equilibrium(1.0, tau[0])[:2])
    z = flat_from_physical(P, x[0], x[1], tau[0])
    u[0] = plant.equilibrium(1.0, tau[0])[2]
    for k in range(n):
        assert z[0] == pytest.approx(x[0], rel=1e-8, abs=1e-9)
        x = np.array(plant.step(x[0], x[1], u[k], tau[k]))
        z = flat.A @ z + flat.B[:, 0] * u[k] + flat.E[:, 0] * xi_eq[k]
    np.testing.assert_allclose(rec(xi_eq), tau, rtol=1e-9, atol=1e-9)
    exact = rec(xi_eq)  # lfilter's arithmetic; fast: the same filter's state recursion in compiled code
    np.testing.assert_allclose(rec(xi_eq, fast=True), exact, rtol=1e-13, atol=0)


def test_static_reconstruction_and_dc_gain():
    for Ts in (1e-3, 1e-2):
        rec = TorqueReconstructor(P, Ts, "static")
        assert rec(np.array([-443.0]))[0] == pytest.approx(443.0 * P.J_e * P.L / P.R)
        fo = TorqueReconstructor(P, Ts, "first_order")
        assert fo.b.sum() / fo.a.sum() == pytest.approx(-P.J_e * P.L / P.R, rel=1e-10)


def test_load_gain_scales_the_load_path_only_and_keeps_tau_hat_consistent():
    """The forensic load_gain multiplies tau_L's effect; u -> y is unchanged and tau_hat still returns tau_L."""
    g = MotorParameters(load_gain=3.0)
    for Ts in (1e-3, 1e-2):
        base, scaled = discretise(physical_model(P), Ts), discretise(physical_model(g), Ts)
        np.testing.assert_allclose(scaled.A, base.A)
        np.testing.assert_allclose(scaled.B, base.B)
        np.testing.assert_allclose(scaled.E, 3.0 * base.E)
        rec = TorqueReconstructor(g, Ts, "first_order")
        assert rec.b.sum() / rec.a.sum() == pytest.approx(rec.static_gain, rel=1e-10)
        assert rec(xi_from_load(g, np.full(10, 2.0), 0.0))[-1] == pytest.approx(2.0, rel=1e-9)
    plant = DiscretePlant(g, 0.01)
    omega, current, u = plant.equilibrium(1.0, tau_load=2.0)
    np.testing.assert_allclose(plant.step(omega, current, u, 2.0), (omega, current), rtol=1e-10)
