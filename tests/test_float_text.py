"""float_text: Python's repr of float64 arrays, byte for byte, on values of every kind and magnitude."""

import numpy as np
import pytest

from motorbench import float_text
from motorbench.float_text import WIDTH, float_fields


def texts(values: np.ndarray) -> list[str]:
    fields = float_fields(values)
    assert fields.shape == (values.size, WIDTH) and fields.dtype == np.uint8
    for row in fields:  # left-aligned: no byte after the first padding byte
        used = np.flatnonzero(row)
        assert not used.size or used[-1] == used.size - 1
    return [bytes(row[row != 0]).decode("ascii") for row in fields]


def reprs(values: np.ndarray) -> list[str]:
    return ["" if v != v else repr(v) for v in values.tolist()]


def samples(seed: int, n: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    bits = rng.integers(0, 2**63, n, dtype=np.int64) | (rng.integers(0, 2, n, dtype=np.int64) << 63)
    return {
        "signal": rng.standard_normal(n).cumsum() * 0.01,
        "normal": rng.standard_normal(n),
        "magnitudes": rng.standard_normal(n) * 10.0 ** rng.integers(-25, 26, n),
        "every double": bits.view(np.float64),
        "k * Ts": np.arange(n) * 0.001,
        "rounded": np.array([round(v, int(d)) for v, d in zip(rng.standard_normal(n).tolist(),
                                                                 rng.integers(0, 14, n).tolist(), strict=True)]),
        "integers": rng.integers(-10**17, 10**17, n).astype(np.float64),
    }


@pytest.mark.parametrize("seed", [0, 1])
def test_every_text_is_repr(seed):
    for name, values in samples(seed, 100_000).items():
        assert texts(values) == reprs(values), name


def test_edges_are_repr():
    tens = np.array([10.0**e for e in range(-25, 26)])
    twos = np.array([2.0**e for e in range(-80, 80)])
    near = np.concatenate([tens, twos, np.nextafter(tens, 0), np.nextafter(tens, np.inf), np.nextafter(twos, 0),
                           np.nextafter(twos, np.inf)])
    special = np.array([0.0, -0.0, np.nan, np.inf, -np.inf, 5e-324, -5e-324, 2.2250738585072014e-308,
                        1.7976931348623157e308, 1e-4, 1e-5, 9.999999999999999e-05, 1e15, 1e16, 9999999999999998.0,
                        0.1, 0.2, 0.3, 1 / 3, 2 / 3, 0.9999999999999999, 99.99999999999999, 9.5, 0.5, 123456789.125])
    for values in (near, -near, special, np.array([]), np.array([np.nan] * 5)):
        assert texts(values) == reprs(values)


def test_without_extended_precision_every_value_is_repr(monkeypatch):
    monkeypatch.setattr(float_text, "EXTENDED", False)
    values = samples(2, 2000)["magnitudes"]
    assert texts(values) == reprs(values)


def test_most_values_of_a_signal_are_done_without_repr(monkeypatch):
    """The point of the module: repr is the exception (near ties and thresholds), not the rule."""
    calls = []
    monkeypatch.setattr(float_text, "repr", lambda v: calls.append(v) or float.__repr__(v), raising=False)
    values = samples(3, 20_000)["signal"]
    assert texts(values) == reprs(values)
    assert len(calls) < 0.03 * values.size
