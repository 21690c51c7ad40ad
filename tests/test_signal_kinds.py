"""Further signal kinds (signals.py): analytic derivatives, composition, CSV files replayed exactly, bad files."""


import numpy as np
import pytest

from motorbench.errors import ConfigError, ParameterError
from motorbench.signals import (
    Chirp,
    Ramp,
    Reference,
    Sine,
    Steps,
    Tabulated,
    evaluate_components,
    make_signals,
    read_signal_csv,
    transitions_from,
)

SMOOTH = [Ramp(slope=2.0, start=0.5, end=3.0), Sine(amplitude=0.7, frequency=1.3, phase=0.4, start=0.2),
          Chirp(amplitude=1.5, f0=0.2, f1=3.0, start=0.5, end=4.0)]


@pytest.mark.parametrize("signal", SMOOTH, ids=lambda s: type(s).__name__)
def test_derivatives_are_those_of_the_value(signal):
    t = np.linspace(1.0, 2.9, 200)  # inside every kind's smooth stretch
    h = 1e-5
    y, dy, ddy = signal.evaluate(t)
    yp, yn = signal.evaluate(t + h)[0], signal.evaluate(t - h)[0]
    np.testing.assert_allclose(dy, (yp - yn) / (2 * h), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(ddy, (yp - 2 * y + yn) / h**2, rtol=1e-3, atol=1e-3)


def test_kinds_in_closed_form():
    t = np.array([0.0, 0.5, 1.0, 3.0, 5.0])
    np.testing.assert_allclose(Ramp(2.0, start=0.5, end=3.0).evaluate(t)[0], [0, 0, 1.0, 5.0, 5.0])
    np.testing.assert_allclose(Steps((1.0, 3.0), (2.0, -1.0)).evaluate(t)[0], [0, 0, 2.0, -1.0, -1.0])
    np.testing.assert_allclose(Sine(2.0, 0.25).evaluate(t)[0], 2.0 * np.sin(0.5 * np.pi * t), atol=1e-12)
    c = Chirp(1.0, 1.0, 3.0, start=0.0, end=2.0)  # phase 2 pi (s + s^2 / 2): frequency 1 -> 3 Hz
    s = np.array([0.25, 1.0, 1.5])
    np.testing.assert_allclose(c.evaluate(s)[0], np.sin(2 * np.pi * (s + s**2 / 2)), atol=1e-12)
    assert c.evaluate(np.array([2.0, 2.5]))[0].tolist() == [0.0, 0.0]


def test_components_compose_with_bezier_transitions():
    base = Reference(1.0, transitions_from([(0.5, 1.5, 3.0)]))
    extra = (Sine(0.1, 2.0), Ramp(0.5, start=2.0))
    composed = Reference(1.0, base.transitions, extra)
    t = np.linspace(0, 4, 101)
    for a, b, c in zip(composed.evaluate(t), base.evaluate(t), evaluate_components(extra, t), strict=True):
        np.testing.assert_allclose(a, b + c, atol=1e-12)
    assert composed.final == 3.0


def test_tabulated_interpolation():
    tab = Tabulated((0.0, 1.0, 3.0), (1.0, 3.0, -1.0), "linear")
    t = np.array([-1.0, 0.0, 0.5, 1.0, 2.0, 3.0, 4.0])
    y, dy, _ = tab.evaluate(t)
    np.testing.assert_allclose(y, [1.0, 1.0, 2.0, 3.0, 1.0, -1.0, -1.0])
    np.testing.assert_allclose(dy, [0.0, 2.0, 2.0, -2.0, -2.0, 0.0, 0.0])
    zoh = Tabulated((0.0, 1.0, 3.0), (1.0, 3.0, -1.0), "previous")
    np.testing.assert_allclose(zoh.evaluate(t)[0], [1.0, 1.0, 1.0, 3.0, 3.0, -1.0, -1.0])
    with pytest.raises(ParameterError, match="interpolation"):
        Tabulated((0.0,), (1.0,), "cubic")


@pytest.mark.parametrize("interpolation", ["linear", "previous"])
def test_a_csv_load_on_the_sampling_grid_is_replayed_exactly(tmp_path, interpolation):
    Ts, n = 1e-3, 2000
    rng = np.random.default_rng(3)
    values = np.cumsum(rng.standard_normal(n)) * 0.37
    path = tmp_path / "load.csv"
    path.write_text("t,tau\n" + "".join(f"{k * Ts!r},{float(v)!r}\n" for k, v in enumerate(values)))
    tab = read_signal_csv(path, value_column="tau", interpolation=interpolation, key="load_torque.file")
    signals = make_signals(n_steps=n, sampling_time=Ts, reference=Reference(0.0),
                           deterministic_load=tab.evaluate(np.arange(n) * Ts)[0])
    assert np.array_equal(signals.tau_load, values)


@pytest.mark.parametrize("text,message", [
    (None, "signal file not found"),
    ("", "empty"),
    ("time,value\n0,1\n", "no column 't'"),
    ("t,value\n", "no data rows"),
    ("t,value\n0,1\n0.1,abc\n", "line 3: t and value must be numbers"),
    ("t,value\n0,1\n0.1,nan\n", "line 3: t and value must be finite"),
    ("t,value\n0,1\n0,2\n", "line 3: t must be strictly increasing"),
    ("t,value\n0,1\n0.2\n", "line 3: t and value must be numbers"),
])
def test_bad_files_give_one_line_naming_file_and_key(tmp_path, text, message):
    path = tmp_path / "ref.csv"
    if text is not None:
        path.write_text(text)
    with pytest.raises(ConfigError) as info:
        read_signal_csv(path, key="reference.file")
    line = str(info.value)
    assert "\n" not in line and message in line
    assert line.startswith(f"{path}: reference.file: ")


def test_bad_parameters():
    with pytest.raises(ParameterError, match="chirp"):
        Chirp(1.0, 1.0, 2.0, start=1.0, end=1.0)
    with pytest.raises(ParameterError, match="strictly increasing"):
        Steps((1.0, 1.0), (1.0, 2.0))
