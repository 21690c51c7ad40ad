"""motorbench.filters against scipy.signal: the same floats bit for bit (not merely close)."""

import numpy as np
import pytest
from scipy.signal import lfilter, lfilter_zi

from motorbench.errors import ParameterError
from motorbench.filters import first_order_lfilter, first_order_lfilter_zi
from motorbench.flat import TorqueReconstructor
from motorbench.plant import MotorParameters
from motorbench.signals import ar1_sequence


def same_bits(a, b):
    """Equal as IEEE bit patterns (so also the sign of every zero)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and np.array_equal(a.view(np.int64), b.view(np.int64))


@pytest.mark.parametrize("seed", range(20))
def test_first_order_lfilter_is_lfilter_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    x = rng.standard_normal(int(rng.integers(1, 3000))) * 10.0 ** rng.uniform(-6, 6)
    alpha = rng.uniform(0.0, 0.999)
    assert same_bits(first_order_lfilter([0.3], [1.0, -alpha], x), lfilter([0.3], [1.0, -alpha], x))
    b, a = rng.standard_normal(2), np.array([rng.uniform(0.5, 2.0), rng.uniform(-0.99, 0.99)])
    assert same_bits(first_order_lfilter(b, a, x), lfilter(b, a, x))  # normalisation by a[0] included
    an, bn = a / a[0], b / a[0]
    assert same_bits(first_order_lfilter_zi(bn, an), lfilter_zi(bn, an))
    zi = lfilter_zi(bn, an) * x[0]
    assert same_bits(first_order_lfilter(bn, an, x, zi=zi), lfilter(bn, an, x, zi=zi)[0])


def test_signed_zeros_and_empty_input():
    x = np.array([0.0, -0.0, -1.0, 0.0, -0.0])
    for b in ([0.0], [-0.0, 0.0], [1.0, -1.0]):
        assert same_bits(first_order_lfilter(b, [1.0, -0.5], x), lfilter(b, [1.0, -0.5], x))
    assert first_order_lfilter([1.0], [1.0, 0.5], np.empty(0)).shape == (0,)


def test_ar1_sequence_and_torque_reconstruction_are_the_scipy_numbers():
    """The two users: the AR(1) load (87) and the first-order tau_hat of TorqueReconstructor."""
    w = np.random.default_rng(7).standard_normal(5000)
    beta = 0.25 * np.sqrt(1.0 - 0.94**2)
    got = ar1_sequence(5000, alpha=0.94, sigma=0.25, rng=np.random.default_rng(7))
    assert same_bits(got, lfilter([beta], [1.0, -0.94], w))
    rec = TorqueReconstructor(MotorParameters(), 0.001, "first_order")
    xi = np.cumsum(np.random.default_rng(3).standard_normal(5000)) * 100.0
    assert same_bits(rec(xi), lfilter(rec.b, rec.a, xi, zi=lfilter_zi(rec.b, rec.a) * xi[0])[0])


def test_rejects_what_is_not_a_first_order_filter():
    for b, a in (([1.0], [1.0]), ([1.0], [1.0, 0.5, 0.2]), ([1.0, 2.0, 3.0], [1.0, 0.5]), ([1.0], [0.0, 1.0])):
        with pytest.raises(ParameterError, match="first-order filter"):
            first_order_lfilter(b, a, np.ones(3))
    with pytest.raises(ParameterError, match="1-D"):
        first_order_lfilter([1.0], [1.0, 0.5], np.ones((2, 2)))
