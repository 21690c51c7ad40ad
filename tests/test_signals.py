"""References (76)-(77), load torque (85)-(88), noise (89) and the seeded streams."""

import numpy as np
import pytest

from motorbench.errors import ParameterError
from motorbench.signals import (
    Reference,
    ar1_sequence,
    bezier,
    composite_load,
    make_signals,
    noise_stream,
    step_load,
    transitions_from,
)

CASE2_LOAD = dict(tau0=2.0, alpha1=0.05, alpha2=0.001, amplitude=2.0, omega=0.85, t_switch=25.75, tau_c=5.0)


def test_bezier_boundary_values_and_flat_ends():
    value, first, second = bezier(np.array([0.0, 1.0]))
    np.testing.assert_allclose(value, [0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(first, [0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(second, [0.0, 0.0], atol=1e-12)
    x = np.linspace(0, 1, 2001)
    v = bezier(x)[0]
    assert np.all(np.diff(v) >= -1e-15)  # monotone rise from 0 to 1
    power_form = x**5 * (252 - 1050 * x + 1800 * x**2 - 1575 * x**3 + 700 * x**4 - 126 * x**5)  # docs/model.md, errata
    np.testing.assert_allclose(v, power_form, atol=1e-11)


def test_bezier_outside_the_transition_is_filled_with_the_same_floats():
    """Only samples inside (0, 1) are evaluated term by term; the rest (0, 1, clipped) are the values the terms give,
    to the bit and the sign of zero (B''(1) = -0.0); NaN stays NaN."""
    from motorbench import signals

    x = np.concatenate([np.linspace(-0.5, 1.5, 20001), [0.0, 1.0, np.nan, np.inf, -np.inf, 0.5]])
    for sample in (x, (np.arange(50_000) * 0.001 - 1.0) / 4.5, np.zeros(3), np.ones(3)):
        fast = bezier(sample)
        every = signals._bezier_terms(np.clip(sample, 0.0, 1.0))
        for a, b in zip(fast, every, strict=True):
            assert np.array_equal(a.view(np.int64), b.view(np.int64))


def test_printed_bezier_coefficients_are_a_misprint():
    mu = [252, 1050, 1800, 1575, 700, 126]
    assert sum(mu) == 5503  # the print's B_z(1); the corrected form gives 1 (docs/model.md)


def test_bezier_derivatives_match_finite_differences():
    x = np.linspace(0.05, 0.95, 19)
    h = 1e-6
    v, d1, d2 = bezier(x)
    np.testing.assert_allclose((bezier(x + h)[0] - bezier(x - h)[0]) / (2 * h), d1, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose((bezier(x + h)[1] - bezier(x - h)[1]) / (2 * h), d2, rtol=1e-5, atol=1e-5)


def test_reference_of_several_transitions_with_analytic_derivatives():
    ref = Reference(1.0, transitions_from([(1.0, 3.0, 4.0), (10.0, 12.0, 2.0)]))
    y, dy, ddy = ref.evaluate(np.array([0.0, 1.0, 3.0, 5.0, 12.0, 20.0]))
    np.testing.assert_allclose(y, [1, 1, 4, 4, 2, 2], atol=1e-12)
    t = np.linspace(0.5, 13, 500)
    h = 1e-6
    np.testing.assert_allclose((ref.evaluate(t + h)[0] - ref.evaluate(t - h)[0]) / (2 * h), ref.evaluate(t)[1],
                               atol=1e-5)
    with pytest.raises(ParameterError, match="start >= the previous end"):
        Reference(0.0, transitions_from([(1.0, 3.0, 4.0), (2.0, 5.0, 1.0)]))


def test_step_load():
    np.testing.assert_array_equal(step_load(np.array([7.99, 8.0, 9.0]), time=8.0, magnitude=3.5), [0.0, 3.5, 3.5])


def test_composite_load_is_continuous_at_switch_and_matches_eq_85():
    eps = 1e-9
    tau = composite_load(np.array([25.75 - eps, 25.75, 30.0]), **CASE2_LOAD)
    assert tau[0] == pytest.approx(5.0, abs=1e-6)
    np.testing.assert_allclose(tau[1:], 5.0)
    c_tau = 5.0 - (2.0 + 0.05 * 25.75 + 0.001 * 25.75**2 + 2.0 * np.sin(0.85 * 25.75))
    assert composite_load(np.array([0.0]), **CASE2_LOAD)[0] == pytest.approx(2.0 + c_tau, rel=1e-14)
    assert c_tau == pytest.approx(0.8425, abs=1e-4)


def test_ar1_stationary_std_and_recursion():
    rng = noise_stream(7, "load_ar1")
    x = ar1_sequence(400_000, alpha=0.94, sigma=0.25, rng=rng)
    # effective sample size n (1 - a)/(1 + a) ~ 12 000 -> relative s.e. of the std ~ 0.6 %; allow 3 %.
    assert np.std(x[1000:]) == pytest.approx(0.25, rel=0.03)
    w = noise_stream(7, "load_ar1").standard_normal(5)
    beta = 0.25 * np.sqrt(1 - 0.94**2)
    expected = [beta * w[0]]
    for k in range(1, 5):
        expected.append(0.94 * expected[-1] + beta * w[k])
    np.testing.assert_allclose(ar1_sequence(5, alpha=0.94, sigma=0.25, rng=noise_stream(7, "load_ar1")), expected)


def _signals(seed, ar1=(0.94, 0.25)):
    ref = Reference(0.0, transitions_from([(1.0, 3.0, 2.0)]))
    return make_signals(n_steps=1000, sampling_time=0.01, reference=ref, ar1=ar1, speed_std=0.015, seed=seed,
                        deterministic_load=composite_load(np.arange(1000) * 0.01, **CASE2_LOAD))


def test_same_seed_same_realisation_and_independent_sources():
    a, b, c = _signals(3), _signals(3), _signals(4)
    for name in ("tau_load", "speed_noise", "current_noise", "y_ref"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.speed_noise, c.speed_noise)
    # the speed noise does not depend on whether the AR(1) source is drawn at all
    np.testing.assert_array_equal(_signals(3, ar1=None).speed_noise, a.speed_noise)
    assert abs(np.corrcoef(noise_stream(3, "speed_noise").standard_normal(20000),
                           noise_stream(3, "load_ar1").standard_normal(20000))[0, 1]) < 0.03
    assert np.std(a.speed_noise) == pytest.approx(0.015, rel=0.1)


def test_bad_noise_inputs():
    with pytest.raises(ParameterError, match=r"alpha must be in \[0, 1\)"):
        ar1_sequence(10, alpha=1.0, sigma=0.1, rng=noise_stream(0, "load_ar1"))
    with pytest.raises(ParameterError, match="speed_std must be a finite number >= 0"):
        make_signals(n_steps=10, sampling_time=0.01, reference=Reference(0.0), speed_std=-1.0)
    with pytest.raises(ParameterError, match="seed must be an integer >= 0"):
        noise_stream(-1, "speed_noise")


def test_seeded_ar1_is_the_seeds_ar1_sequence_computed_once():
    from motorbench.signals import ar1_sequence, noise_stream, seeded_ar1

    first = seeded_ar1(500, alpha=0.9, sigma=0.2, seed=3)
    expected = ar1_sequence(500, alpha=0.9, sigma=0.2, rng=noise_stream(3, "load_ar1"))
    assert np.array_equal(first, expected)
    assert seeded_ar1(500, alpha=0.9, sigma=0.2, seed=3) is first and not first.flags.writeable
    assert not np.array_equal(seeded_ar1(500, alpha=0.9, sigma=0.2, seed=4), first)
    with pytest.raises(ParameterError, match="seed"):
        seeded_ar1(500, alpha=0.9, sigma=0.2, seed=True)
