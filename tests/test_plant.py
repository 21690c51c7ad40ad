"""The physical model (2)-(5) and its exact ZOH discretisation (26), (34)."""

import control
import numpy as np
import pytest
from scipy.signal import cont2discrete

from motorbench.errors import ParameterError
from motorbench.plant import DiscretePlant, MotorParameters, discretise, physical_model, zoh


def test_table2_in_si_units():
    p = MotorParameters.table2()
    assert (p.k_e, p.k_m, p.R, p.L, p.J_e, p.b_e, p.eta) == (0.082321, 0.0822, 0.651, 0.612e-3, 2.4, 6.562, 81.0)


def test_physical_matrices_match_eqs_4_5():
    p = MotorParameters()
    m = physical_model(p)
    np.testing.assert_allclose(m.A, [[-p.b_e / p.J_e, p.eta * p.k_m / p.J_e], [-p.eta * p.k_e / p.L, -p.R / p.L]])
    np.testing.assert_allclose(m.B, [[0.0], [1.0 / p.L]])  # the printed three-entry B_ec is a misprint
    np.testing.assert_allclose(m.E, [[-1.0 / p.J_e], [0.0]])


@pytest.mark.parametrize("Ts", [1e-3, 1e-2, 0.1])
def test_zoh_matches_scipy_and_python_control(Ts):
    m = physical_model(MotorParameters())
    d = discretise(m, Ts)
    G = np.hstack([m.B, m.E])
    Ad, Gd, *_ = cont2discrete((m.A, G, m.C, np.zeros((1, 2))), Ts, method="zoh")
    np.testing.assert_allclose(d.A, Ad, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(np.hstack([d.B, d.E]), Gd, rtol=1e-10, atol=1e-14)
    sysd = control.c2d(control.ss(m.A, G, m.C, np.zeros((1, 2))), Ts, method="zoh")
    np.testing.assert_allclose(d.A, sysd.A, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(np.hstack([d.B, d.E]), sysd.B, rtol=1e-10, atol=1e-14)


def test_zoh_of_scalar_system_closed_form():
    a, Ts = -3.0, 0.2
    Ad, Bd = zoh(np.array([[a]]), np.array([[2.0]]), Ts)
    assert Ad[0, 0] == pytest.approx(np.exp(a * Ts), rel=1e-14)
    assert Bd[0, 0] == pytest.approx(2.0 * (np.exp(a * Ts) - 1.0) / a, rel=1e-13)


def test_plant_step_matches_discrete_model_and_equilibrium_is_fixed_point():
    p = MotorParameters()
    plant = DiscretePlant(p, 0.01)
    x = np.array([1.3, 4.0])
    u, tau = 12.0, 2.5
    expected = plant.model.A @ x + plant.model.B[:, 0] * u + plant.model.E[:, 0] * tau
    np.testing.assert_allclose(plant.step(x[0], x[1], u, tau), expected, rtol=1e-12)
    omega, current, u_eq = plant.equilibrium(3.0, tau_load=3.5)
    np.testing.assert_allclose(plant.step(omega, current, u_eq, 3.5), (omega, current), rtol=1e-10)


def test_substeps_do_not_change_the_linear_plant():
    p = MotorParameters()
    one, ten = DiscretePlant(p, 0.01), DiscretePlant(p, 0.01, substeps=10)
    a = b = (0.5, 1.0)
    for k in range(200):
        u, tau = 10 * np.sin(0.1 * k), 1.0 + np.cos(0.05 * k)
        a, b = one.step(*a, u, tau), ten.step(*b, u, tau)
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)


def test_relative_errors_build_mismatched_plant():
    p = MotorParameters().with_relative_errors({"J_e": 0.2, "b_e": -0.3})
    assert p.J_e == pytest.approx(2.88) and p.b_e == pytest.approx(6.562 * 0.7)


@pytest.mark.parametrize("name, value", [("R", 0.0), ("L", -1e-3), ("J_e", float("nan")), ("eta", float("inf"))])
def test_bad_parameters_name_the_parameter(name, value):
    with pytest.raises(ParameterError, match=rf"{name} must be a finite number > 0"):
        MotorParameters(**{name: value})


def test_bad_sampling_time_and_substeps():
    with pytest.raises(ParameterError, match=r"sampling_time must be a finite number > 0 \(s\)"):
        DiscretePlant(MotorParameters(), 0.0)
    with pytest.raises(ParameterError, match="substeps must be an integer >= 1"):
        DiscretePlant(MotorParameters(), 0.01, substeps=0)
    with pytest.raises(ParameterError, match="unknown plant parameter 'Jm'"):
        MotorParameters().with_overrides({"Jm": 1.0})


def test_the_linear_plants_step_is_the_general_step_bit_for_bit():
    plant = DiscretePlant(MotorParameters(), 0.001)
    assert plant.step == plant._step_linear  # no friction, no backlash, one sub-step
    rng = np.random.default_rng(5)
    for omega, current, u, tau in [*rng.normal(0.0, 30.0, (200, 4)), (0.0, 0.0, 0.0, -0.0), (1.0, -2.0, 3.0, -0.0)]:
        fast, general = plant.step(omega, current, u, tau), DiscretePlant.step(plant, omega, current, u, tau)
        assert np.array(fast).tobytes() == np.array(general).tobytes()  # the bits, the sign of zero included
    assert DiscretePlant(MotorParameters(), 0.001, coulomb=0.1).step != DiscretePlant(MotorParameters(), 0.001,
                                                                                      coulomb=0.1)._step_linear
