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


# --- the config keys (reference.add, load_torque.add, plant.delay, measurement_noise.encoder_counts) ---------

def small_config(tmp_path, **top):
    import yaml

    data = {"name": "sig", "sampling_time": 0.001, "duration": 1.0, "plant": {"initial_state": "rest"},
            "reference": {"initial": 0.0, "transitions": [{"start": 0.1, "end": 0.3, "to": 5.0}]},
            "controllers": [{"label": "PID", "type": "pid", "params": {"kp": 0.5, "ki": 20.0}}]}
    for key, value in top.items():
        data[key] = {**data.get(key, {}), **value} if isinstance(value, dict) else value
    path = tmp_path / "sig.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_reference_add_composes_in_a_config(tmp_path):
    from motorbench.factory import build_reference
    from motorbench.scenario import load_scenario

    path = small_config(tmp_path, reference={"initial": 0.0, "transitions": [{"start": 0.1, "end": 0.3, "to": 5.0}],
                                             "add": [{"kind": "sine", "amplitude": 0.5, "frequency": 2.0},
                                                     {"kind": "ramp", "slope": 1.0, "start": 0.5}]})
    ref = build_reference(load_scenario(path))
    t = np.linspace(0, 1, 11)
    plain = Reference(0.0, transitions_from([(0.1, 0.3, 5.0)]))
    extra = evaluate_components((Sine(0.5, 2.0), Ramp(1.0, start=0.5)), t)[0]
    np.testing.assert_allclose(ref.evaluate(t)[0], plain.evaluate(t)[0] + extra, atol=1e-12)


@pytest.mark.parametrize("entry,message", [
    ({"kind": "ramp"}, "reference.add[0].slope: is required for kind 'ramp'"),
    ({"kind": "sine", "amplitude": 1.0, "frequency": 1.0, "slope": 2.0},
     "reference.add[0].slope: only allowed when kind is 'ramp'"),
    ({"kind": "chirp", "amplitude": 1, "f0": 1, "f1": 2, "start": 1.0, "end": 0.5}, "reference.add[0].end: must be >"),
    ({"kind": "steps", "times": [0.1, 0.2], "values": [1.0]}, "reference.add[0].values: must have as many"),
    ({"kind": "wave"}, "reference.add[0].kind"),
])
def test_bad_signal_entries_name_the_key(tmp_path, entry, message):
    from motorbench.scenario import load_scenario

    path = small_config(tmp_path, reference={"add": [entry]})
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert message in str(info.value) and "\n" not in str(info.value)


def test_a_csv_load_file_is_replayed_exactly_by_a_run(tmp_path):
    from motorbench.closed_loop import run_scenario_controller
    from motorbench.scenario import load_scenario

    values = np.round(np.cumsum(np.random.default_rng(5).standard_normal(1000)) * 0.01, 6)
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "load.csv").write_text(
        "t,tau\n" + "".join(f"{k * 0.001!r},{float(v)!r}\n" for k, v in enumerate(values)))
    path = small_config(tmp_path, load_torque={"kind": "none", "add": [
        {"kind": "file", "path": "data/load.csv", "value_column": "tau", "interpolation": "previous"}]})
    scenario = load_scenario(path)  # the relative path is relative to the config's folder
    assert scenario.load_torque.add[0].path == str((tmp_path / "data" / "load.csv").resolve())
    series = run_scenario_controller(scenario, "PID", 1).series
    assert np.array_equal(series["tau_load"].to_numpy(), values)


def test_a_bad_load_file_fails_before_anything_is_written(tmp_path):
    from typer.testing import CliRunner

    from motorbench.cli import app

    (tmp_path / "load.csv").write_text("t,tau\n0,1\n0.1,x\n")
    path = small_config(tmp_path, load_torque={"kind": "none", "add": [
        {"kind": "file", "path": "load.csv", "value_column": "tau"}]})
    result = CliRunner().invoke(app, ["run", str(path), "--out", str(tmp_path / "out"), "--workers", "1"])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "load.csv: load_torque.add[0].path: line 3" in lines[0]
    assert not (tmp_path / "out").exists()


def test_delay_and_encoder_keys_reach_the_closed_loop(tmp_path):
    from motorbench.closed_loop import run_scenario_controller
    from motorbench.controllers import build_controller
    from motorbench.factory import build_context, build_plant, build_signals
    from motorbench.scenario import load_scenario
    from motorbench.simulate import simulate

    path = small_config(tmp_path, plant={"initial_state": "rest", "delay": 2},
                        measurement_noise={"encoder_counts": 4096})
    s = load_scenario(path)
    out = run_scenario_controller(s, "PID", 1).series
    ctrl = build_controller("pid", build_context(s), label="PID", params={"kp": 0.5, "ki": 20.0})
    ref = simulate(ctrl, build_plant(s), build_signals(s, 1), delay=2, encoder_counts=4096)
    np.testing.assert_array_equal(out["y"].to_numpy(), ref["y"].to_numpy())
    q = 2 * np.pi / 4096 / 0.001
    np.testing.assert_allclose(out["y_meas"] / q, np.round(out["y_meas"] / q), atol=1e-9)
