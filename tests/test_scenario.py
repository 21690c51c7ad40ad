"""Tests of the scenario config schema (motorbench/scenario.py). YAML files are written only into tmp_path."""

from __future__ import annotations

import copy
import json
import math
import re
from pathlib import Path
from typing import Any

import pytest
import yaml
from pydantic import ValidationError

from motorbench.errors import ConfigError, ParameterError
from motorbench.scenario import (
    AR1Config,
    ControllerSpec,
    InputLimits,
    MetricsConfig,
    NoiseConfig,
    OrderSweepConfig,
    PlantConfig,
    ReferenceConfig,
    Scenario,
    StepLoad,
    Transition,
    dump_scenario,
    json_schema,
    load_scenario,
    parse_scenario,
    parse_value,
    schema_keys,
)

DOCS = Path(__file__).resolve().parents[1] / "docs" / "configs.md"
SCHEMA_FILE = Path(__file__).resolve().parents[1] / "configs" / "scenario.schema.json"

MINIMAL: dict[str, Any] = {
    "name": "case1",
    "sampling_time": 0.01,
    "duration": 20.0,
    "controllers": [{"label": "LQI", "type": "lqi"}],
}

FULL: dict[str, Any] = {
    "name": "case2_full",
    "description": "everything set",
    "seed": 3,
    "sampling_time": 0.005,
    "duration": 40,
    "plant": {
        "parameters": {"J_e": 2.5, "R": 0.7},
        "mismatch": {"b_e": -0.1},
        "substeps": 4,
        "initial_state": "rest",
        "coulomb_friction": 0.2,
        "coulomb_smoothing": 0.01,
        "backlash": 0.001,
    },
    "reference": {
        "initial": 1.0,
        "transitions": [{"start": 1, "end": 4, "to": 6.0}, {"start": 4, "end": 10, "to": 3.0}],
    },
    "load_torque": {"kind": "composite", "t_switch": 20.0, "c_tau": 0.5, "ar1": {"sigma": 0.1}, "scale": 2},
    "measurement_noise": {"speed_std": 0.015, "current_std": 0.01},
    "input_limits": {"min": -24, "max": 24},
    "metrics": {"output": "measured", "tau_hat": "static"},
    "controllers": [
        {"label": "LQI", "type": "lqi", "params": {"q": [1, 2, 3]}},
        {"label": "MPC_p", "type": "flat_mpc", "params": {"horizon": 10, "kalman": {"r": 1e-4}}},
        {"label": "custom.v2", "type": "mypkg.ctrl:MyController"},
    ],
    "order_sweep": {"orders": [0, 2], "controller": "MPC_p", "signals": "closed_loop"},
    "seeds": [1, 2, 5],
}


def with_(base: dict[str, Any], dotted: str, value: Any) -> dict[str, Any]:
    """A deep copy of ``base`` with one key (dotted, [i] for list items) set; value DELETE removes the key."""
    data = copy.deepcopy(base)
    parts = [int(p) if p.isdigit() else p for p in re.split(r"\.|\[(\d+)\]", dotted) if p]
    node: Any = data
    for p in parts[:-1]:
        node = node[p] if isinstance(p, int) else node.setdefault(p, {})
    if value is DELETE:
        del node[parts[-1]]
    else:
        node[parts[-1]] = value
    return data


DELETE = object()


def write(tmp_path: Path, data: Any, name: str = "case.yaml") -> Path:
    path = tmp_path / name
    path.write_text(
        data if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False), encoding="utf-8"
    )
    return path


# ----------------------------------------------------------------------------------------------------------
# Bad input: every message names the file and the key
# ----------------------------------------------------------------------------------------------------------

BAD = [
    # unknown keys with suggestions
    ("sampling_tme", 0.01, r"sampling_tme: unknown key; did you mean 'sampling_time'\? allowed: name, "),
    ("plant.substep", 2, r"plant\.substep: unknown key; did you mean 'substeps'\?"),
    ("plant.parameters.Je", 2.0, r"plant\.parameters\.Je: unknown key; did you mean 'J_e'\?.*k_e, k_m"),
    ("plant.mismatch.eta2", 0.1, r"plant\.mismatch\.eta2: unknown key"),
    ("load_torque.ar1", {"alhpa": 0.9}, r"load_torque\.ar1\.alhpa: unknown key; did you mean 'alpha'\?"),
    ("controllers[0].lable", "X", r"controllers\[0\]\.lable: unknown key; did you mean 'label'\?"),
    ("zzz", 1, r"zzz: unknown key; allowed: name, description"),
    ("metrics.outptu", "true", r"metrics\.outptu: unknown key; did you mean 'output'\?"),
    # required keys
    ("name", DELETE, r"name: required key is missing"),
    ("sampling_time", DELETE, r"sampling_time: required key is missing; must be a number > 0 \(seconds\)"),
    ("duration", DELETE, r"duration: required key is missing"),
    ("controllers", DELETE, r"controllers: required key is missing"),
    ("controllers[0].type", DELETE, r"controllers\[0\]\.type: required key is missing"),
    # wrong types
    ("sampling_time", "0.01", r"sampling_time: must be a number > 0 \(seconds\), got '0\.01'"),
    ("seed", 1.5, r"seed: must be an integer >= 0, got 1\.5"),
    ("seed", 2.0, r"seed: must be an integer >= 0, got 2\.0"),
    ("description", 5, r"description: must be a string, got 5"),
    ("plant", [1], r"plant: must be a mapping, got a list"),
    ("plant", None, r"plant: must be a mapping, got null"),
    ("plant.parameters", [1], r"plant\.parameters: must be a mapping of parameter overrides, got a list"),
    ("plant.substeps", 2.5, r"plant\.substeps: must be an integer >= 1, got 2\.5"),
    (
        "reference.transitions",
        {"start": 1},
        r"reference\.transitions: must be a list, each item a mapping \{start, end, to\}, got a mapping",
    ),
    (
        "reference.transitions",
        [5],
        r"reference\.transitions\[0\]: must be a mapping \{start, end, to\}, got 5",
    ),
    (
        "controllers",
        {"label": "x"},
        r"controllers: must be a non-empty list, each item a mapping \{label, type, params\}, got a mapping",
    ),
    ("controllers[0].params", [1], r"controllers\[0\]\.params: must be a mapping of controller parameters"),
    ("controllers[0].params", {1: 2}, r"controllers\[0\]\.params\.1: keys must be strings"),
    ("controllers[0].type", "", r"controllers\[0\]\.type: must be a registered controller type"),
    ("controllers[0].type", "not a type", r"controllers\[0\]\.type: must be a registered controller type"),
    ("seeds", 3, r"seeds: must be null or a non-empty list, each item an integer >= 0, got 3"),
    ("order_sweep.orders", [0, "1"], r"order_sweep\.orders\[1\]: must be an integer >= 0, got '1'"),
    ("order_sweep.closed_loop", "yes", r"order_sweep\.closed_loop: must be true or false, got 'yes'"),
    ("order_sweep.closed_loop", 1, r"order_sweep\.closed_loop: must be true or false, got 1"),
    ("plant.motor_inertia_fraction", 1.0, r"plant\.motor_inertia_fraction: must be a number > 0 and < 1, got 1\.0"),
    # booleans where numbers are expected
    ("sampling_time", True, r"sampling_time: must be a number > 0 \(seconds\), got True \(a YAML boolean"),
    ("seed", False, r"seed: must be an integer >= 0, got False \(a YAML boolean"),
    ("input_limits.max", True, r"input_limits\.max: must be a number \(V\), got True"),
    ("measurement_noise.speed_std", True, r"measurement_noise\.speed_std: must be a number >= 0"),
    # out of range
    ("sampling_time", -0.01, r"sampling_time: must be a number > 0 \(seconds\), got -0\.01"),
    ("sampling_time", 0, r"sampling_time: must be a number > 0 \(seconds\), got 0"),
    ("duration", float("inf"), r"duration: must be a finite number > 0 \(seconds\), got inf"),
    ("seed", -1, r"seed: must be an integer >= 0, got -1"),
    ("plant.parameters.R", 0, r"plant\.parameters\.R: must be a number > 0 \(ohm\), got 0"),
    ("plant.parameters.L", float("nan"), r"plant\.parameters\.L: must be a finite number > 0 \(H\), got nan"),
    (
        "plant.mismatch.J_e",
        -1.0,
        r"plant\.mismatch\.J_e: must be a number > -1 \(relative error\), got -1\.0",
    ),
    ("plant.substeps", 0, r"plant\.substeps: must be an integer >= 1, got 0"),
    ("plant.initial_state", "moving", r"plant\.initial_state: must be one of 'rest', 'steady', got 'moving'"),
    ("plant.coulomb_friction", -0.1, r"plant\.coulomb_friction: must be a number >= 0 \(N m\)"),
    ("plant.coulomb_smoothing", -1, r"plant\.coulomb_smoothing: must be a number >= 0 \(rad/s\)"),
    ("plant.backlash", -1e-3, r"plant\.backlash: must be a number >= 0 \(rad\)"),
    (
        "load_torque.kind",
        "ramp",
        r"load_torque\.kind: must be one of 'none', 'step', 'composite', got 'ramp'",
    ),
    ("load_torque.ar1", {"alpha": 1.0}, r"load_torque\.ar1\.alpha: must be a number >= 0 and < 1, got 1\.0"),
    (
        "load_torque.ar1",
        {"sigma": -0.1},
        r"load_torque\.ar1\.sigma: must be a number >= 0 \(N m\), got -0\.1",
    ),
    ("load_torque.ar1", 0.5, r"load_torque\.ar1: must be null or a mapping \{alpha, sigma\}, got 0\.5"),
    ("load_torque.scale", 0, r"load_torque\.scale: must be a number > 0, got 0"),
    ("metrics.output", "estimated", r"metrics\.output: must be one of 'true', 'measured', got 'estimated'"),
    (
        "metrics.output",
        True,
        r"metrics\.output: must be one of 'true', 'measured', got the YAML boolean True",
    ),
    ("metrics.tau_hat", "dynamic", r"metrics\.tau_hat: must be one of 'first_order', 'static'"),
    (
        "order_sweep.orders",
        [],
        r"order_sweep\.orders: must be a non-empty list, each item an integer >= 0, got an empty",
    ),
    ("order_sweep.orders", [-1], r"order_sweep\.orders\[0\]: must be an integer >= 0, got -1"),
    ("order_sweep.orders", [1, 2, 1], r"order_sweep\.orders\[2\]: duplicate value 1 \(also at order_sweep\."),
    ("order_sweep.signals", "both", r"order_sweep\.signals: must be one of 'open_loop', 'closed_loop'"),
    ("order_sweep.controller", "bad label", r"order_sweep\.controller: must be null or a name"),
    ("seeds", [], r"seeds: must be null or a non-empty list"),
    ("seeds", [1, 1], r"seeds\[1\]: duplicate value 1"),
    ("seeds", [1, -2], r"seeds\[1\]: must be an integer >= 0, got -2"),
    ("input_limits.min", 50, r"input_limits\.max: must be > min \(50\.0 V\), got 48\.0"),
    ("input_limits.max", float("inf"), r"input_limits\.max: must be a finite number \(V\), got inf"),
    # names
    ("name", "case 1", r"name: must be a name made of letters, digits, '_', '\.' and '-', got 'case 1'"),
    ("name", "a/b", r"name: must be a name made of letters"),
    ("name", "..", r"name: must not consist only of dots"),
    ("name", "", r"name: must be a name made of letters"),
    ("controllers[0].label", "L Q I", r"controllers\[0\]\.label: must be a name made of letters"),
    # empty controller list, duplicate labels
    (
        "controllers",
        [],
        r"controllers: must be a non-empty list, each item a mapping \{label, type, params\}, got an empty",
    ),
    (
        "controllers",
        [{"label": "A", "type": "lqi"}, {"label": "B", "type": "pid"}, {"label": "A", "type": "pid"}],
        r"controllers\[2\]\.label: duplicate label 'A' \(also controllers\[0\]\.label\)",
    ),
    # non-integer duration / sampling_time
    (
        "duration",
        20.005,
        r"duration: must be an integer multiple of sampling_time \(0\.01 seconds\), got 20\.005",
    ),
    ("duration", 0.005, r"duration: must be an integer multiple of sampling_time"),
    # transitions
    (
        "reference.transitions",
        [{"start": 1, "end": 4, "to": 6}, {"start": 3, "end": 5, "to": 2}],
        r"reference\.transitions\[1\]\.start: must be >= the previous transition's end \(4\.0 seconds\), "
        r"got 3\.0",
    ),
    (
        "reference.transitions",
        [{"start": 4, "end": 4, "to": 6}],
        r"reference\.transitions\[0\]\.end: must be > start \(4\.0",
    ),
    (
        "reference.transitions",
        [{"start": -1, "end": 4, "to": 6}],
        r"reference\.transitions\[0\]\.start: must be a number >= 0",
    ),
    (
        "reference.transitions",
        [{"start": 1, "end": 30, "to": 6}],
        r"reference\.transitions\[0\]\.end: must be <= duration \(20\.0 seconds\), got 30\.0",
    ),
    (
        "reference.transitions",
        [{"start": 1, "end": 3}],
        r"reference\.transitions\[0\]\.to: required key is missing",
    ),
    ("reference.initial", "fast", r"reference\.initial: must be a number \(rad/s\), got 'fast'"),
]


@pytest.mark.parametrize(("key", "value", "pattern"), BAD,
                         ids=[f"{k}=<deleted>" if v is DELETE else f"{k}={v!r}"[:60] for k, v, _ in BAD])
def test_bad_values_name_file_and_key(tmp_path: Path, key: str, value: Any, pattern: str) -> None:
    path = write(tmp_path, with_(MINIMAL, key, value))
    with pytest.raises(ConfigError, match=rf"^{re.escape(str(path))}: {pattern}") as info:
        load_scenario(path)
    assert "\n" not in str(info.value)
    assert info.value.file == str(path)


LOAD_BAD = [
    ({"kind": "step", "magnitude": 3.5}, r"load_torque\.time: required key is missing"),
    ({"kind": "step", "time": 8}, r"load_torque\.magnitude: required key is missing"),
    ({"kind": "step", "time": -1, "magnitude": 1}, r"load_torque\.time: must be a number >= 0 \(seconds\)"),
    (
        {"kind": "step", "time": 8, "magnitude": 1, "tau0": 2},
        r"load_torque\.tau0: only allowed when kind is 'composite'",
    ),
    ({"kind": "composite", "time": 8}, r"load_torque\.time: only allowed when kind is 'step'"),
    ({"time": 8, "magnitude": 3.5}, r"load_torque\.time: only allowed when kind is 'step'"),
    ({"kind": "none", "omega": 1.0}, r"load_torque\.omega: only allowed when kind is 'composite'"),
    ({"kind": "composite", "omega": 0}, r"load_torque\.omega: must be a number > 0 \(rad/s\), got 0"),
    ({"kind": "composite", "t_switch": -1}, r"load_torque\.t_switch: must be a number >= 0"),
    ({"kind": "composite", "tau_c": "five"}, r"load_torque\.tau_c: must be a number \(N m\)"),
    (
        {"kind": "composite", "c_tau": "automatic"},
        r"load_torque\.c_tau: must be 'auto' or a number \(N m\), got 'automatic'",
    ),
    (
        {"kind": "composite", "c_tau": True},
        r"load_torque\.c_tau: must be 'auto' or a number \(N m\), got True",
    ),
    ({"kind": "composite", "tua0": 1}, r"load_torque\.tua0: unknown key; did you mean 'tau0'\?"),
    (
        {"kind": "step", "time": 1, "magnitude": 1, "magnitud": 1},
        r"load_torque\.magnitud: unknown key; did you",
    ),
]


@pytest.mark.parametrize(("load", "pattern"), LOAD_BAD, ids=[str(x[0])[:60] for x in LOAD_BAD])
def test_load_torque_kind_specific_keys(tmp_path: Path, load: dict[str, Any], pattern: str) -> None:
    path = write(tmp_path, {**MINIMAL, "load_torque": load})
    with pytest.raises(ConfigError, match=rf"^{re.escape(str(path))}: {pattern}"):
        load_scenario(path)


def test_unknown_key_lists_allowed_keys_of_the_kind(tmp_path: Path) -> None:
    path = write(tmp_path, {**MINIMAL, "load_torque": {"kind": "step", "time": 1, "magnitude": 1, "x": 1}})
    with pytest.raises(ConfigError, match=r"allowed: kind, time, time_from, magnitude, initial, add, ar1, scale$"):
        load_scenario(path)


YAML_BAD = [
    (
        "name: a\nsampling_time: 0.01\n  duration: 1\n",
        r"line 3: malformed YAML: mapping values are not allowed",
    ),
    ("name: [a\n", r"line 2: malformed YAML: .*expected ',' or ']'"),
    ("name: a\nname: b\n", r"line 2: malformed YAML: duplicate key 'name'"),
    ("name: a\n\tsampling_time: 1\n", r"line 2: malformed YAML"),
    ("a: 1\n---\nb: 2\n", r"line 2: malformed YAML: expected a single document"),
    ("- name: a\n", r"the top level must be a mapping of keys, got a list"),
    ("just a string\n", r"the top level must be a mapping of keys, got 'just a string'"),
    ("", r"the file is empty; the top level must be a mapping"),
    ("# only a comment\n", r"the file is empty"),
    (
        "name: a\nsampling_time: yes\n",
        r"sampling_time: must be a number > 0 \(seconds\), got True \(a YAML boolean",
    ),
    ("name: a\nsampling_time: 1\nduration: on\n", r"duration: must be a number > 0 \(seconds\), got True"),
    ("metrics: {output: 'true'}\n", r"name: required key is missing; must be a name made of letters"),
]


@pytest.mark.parametrize(("text", "pattern"), YAML_BAD, ids=[t[:30] for t, _ in YAML_BAD])
def test_malformed_yaml_and_top_level(tmp_path: Path, text: str, pattern: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(ConfigError, match=rf"^{re.escape(str(path))}: {pattern}") as info:
        load_scenario(path)
    assert "\n" not in str(info.value)


def test_unquoted_true_for_metrics_output_gets_a_hint(tmp_path: Path) -> None:
    path = write(tmp_path, yaml.safe_dump(MINIMAL) + "metrics:\n  output: true\n")
    with pytest.raises(
        ConfigError, match=r"metrics\.output: .*YAML boolean True; write the word in quotes: 'true'"
    ):
        load_scenario(path)


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.yaml"
    with pytest.raises(ConfigError, match=rf"^{re.escape(str(path))}: file not found$"):
        load_scenario(path)


def test_directory_and_non_utf8(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"is a directory"):
        load_scenario(tmp_path)
    path = tmp_path / "latin1.yaml"
    path.write_bytes(b"name: caf\xe9\n")
    with pytest.raises(ConfigError, match=r"latin1\.yaml: not UTF-8 text"):
        load_scenario(path)


def test_parse_scenario_source_and_non_mapping() -> None:
    with pytest.raises(ConfigError, match=r"^<config>: the top level must be a mapping of keys, got a list$"):
        parse_scenario([1, 2])  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"^mine\.yaml: sampling_time: must be a number > 0"):
        parse_scenario(with_(MINIMAL, "sampling_time", -1), source="mine.yaml")


def test_error_attributes() -> None:
    with pytest.raises(ConfigError) as info:
        parse_scenario(with_(MINIMAL, "load_torque.ar1", {"alpha": 2}), source="f.yaml")
    assert info.value.file == "f.yaml"
    assert info.value.key == "load_torque.ar1.alpha"


# ----------------------------------------------------------------------------------------------------------
# Good input
# ----------------------------------------------------------------------------------------------------------


def test_defaults_filled(tmp_path: Path) -> None:
    s = load_scenario(write(tmp_path, MINIMAL))
    assert s.source == str(tmp_path / "case.yaml")
    assert (s.name, s.description, s.seed, s.seeds) == ("case1", "", 0, None)
    assert s.sampling_time == 0.01 and s.duration == 20.0 and isinstance(s.duration, float)
    assert s.n_steps == 2000
    assert s.seed_list == (0,)
    assert s.plant == PlantConfig(
        parameters={}, mismatch={}, substeps=1, initial_state="steady", coulomb_friction=0.0,
        coulomb_smoothing=0.0, backlash=0.0, motor_inertia_fraction=0.15,
    )  # fmt: skip
    assert s.reference == ReferenceConfig(initial=0.0, transitions=())
    assert s.load_torque.kind == "none"
    assert s.load_torque.ar1 is None and s.load_torque.scale == 1.0
    assert not hasattr(s.load_torque, "time") and not hasattr(s.load_torque, "tau0")  # keys of other kinds
    assert s.measurement_noise == NoiseConfig(speed_std=0.0, current_std=0.0)
    assert s.input_limits == InputLimits(min=-48.0, max=48.0)
    assert s.metrics == MetricsConfig(output="true", tau_hat="first_order")
    assert s.controllers == (ControllerSpec(label="LQI", type="lqi", params={}),)
    assert s.order_sweep == OrderSweepConfig(orders=(0, 1, 2, 3, 4, 5), controller=None, signals="open_loop",
                                            closed_loop=True)


def test_composite_defaults_are_the_papers() -> None:
    s = parse_scenario({**MINIMAL, "duration": 40, "load_torque": {"kind": "composite", "ar1": {}}})
    lt = s.load_torque
    assert (lt.tau0, lt.alpha1, lt.alpha2, lt.amplitude, lt.omega) == (2.0, 0.05, 0.001, 2.0, 0.85)
    assert (lt.t_switch, lt.tau_c, lt.c_tau) == (25.75, 5.0, "auto")
    assert not hasattr(lt, "time") and not hasattr(lt, "magnitude") and not hasattr(lt, "initial")
    assert lt.ar1 == AR1Config(alpha=0.94, sigma=0.25)
    assert lt.ar1.beta == pytest.approx(0.25 * (1 - 0.94**2) ** 0.5)
    # c_tau "auto": tau_b(t_switch) = tau_c
    t = 25.75
    tau_b = 2.0 + 0.05 * t + 0.001 * t * t + 2.0 * math.sin(0.85 * t) + lt.resolved_c_tau()
    assert tau_b == pytest.approx(5.0)
    explicit = s.with_overrides({"load_torque.c_tau": 0.3})
    assert explicit.load_torque.resolved_c_tau() == 0.3


def test_step_defaults() -> None:
    s = parse_scenario({**MINIMAL, "load_torque": {"kind": "step", "time": 8, "magnitude": 3.5}})
    assert s.load_torque == StepLoad(kind="step", time=8.0, magnitude=3.5, initial=0.0, ar1=None, scale=1.0)
    assert s.load_torque.resolved_c_tau() is None
    assert s.to_dict()["load_torque"] == {
        "kind": "step", "time": 8.0, "time_from": "run_start", "magnitude": 3.5, "initial": 0.0, "add": [],
        "ar1": None, "scale": 1.0,
    }  # fmt: skip


def test_full_file(tmp_path: Path) -> None:
    s = load_scenario(write(tmp_path, FULL))
    assert s.n_steps == 8000
    assert s.seed_list == (1, 2, 5)
    assert dict(s.plant.parameters) == {"R": 0.7, "J_e": 2.5}
    assert dict(s.plant.mismatch) == {"b_e": -0.1}
    assert s.reference.transitions == (Transition(start=1.0, end=4.0, to=6.0), Transition(start=4.0, end=10.0, to=3.0))
    assert s.reference.final == 3.0
    assert s.load_torque.ar1 == AR1Config(alpha=0.94, sigma=0.1)
    assert s.load_torque.resolved_c_tau() == 0.5
    assert s.labels == ("LQI", "MPC_p", "custom.v2")
    assert s.controller("MPC_p").params["kalman"]["r"] == 1e-4
    assert s.sweep_controller().label == "MPC_p"


def test_ints_accepted_where_floats_expected() -> None:
    s = parse_scenario(
        {**MINIMAL, "sampling_time": 1, "duration": 20, "input_limits": {"min": -12, "max": 12}}
    )
    assert isinstance(s.sampling_time, float) and isinstance(s.input_limits.max, float)
    assert s.n_steps == 20


def test_ratio_tolerance() -> None:
    # 0.1 * 3 is 0.30000000000000004 in binary; the ratio check is relative, not exact.
    s = parse_scenario({**MINIMAL, "sampling_time": 0.1, "duration": 0.1 * 3})
    assert s.n_steps == 3
    s = parse_scenario({**MINIMAL, "sampling_time": 0.001, "duration": 47.3})
    assert s.n_steps == 47300


def test_read_only() -> None:
    s = parse_scenario(FULL)
    with pytest.raises(ValidationError, match="frozen"):
        s.name = "x"  # type: ignore[misc]
    with pytest.raises(ValidationError, match="frozen"):
        s.load_torque.scale = 2.0  # type: ignore[misc]
    with pytest.raises(TypeError):
        s.controllers[0].params["q"] = 1  # type: ignore[index]
    with pytest.raises(TypeError):
        s.plant.parameters["R"] = 1.0  # type: ignore[index]
    assert s.controllers[0].params["q"] == (1, 2, 3)
    params = s.controllers[1].params_dict()
    assert params == {"horizon": 10, "kalman": {"r": 1e-4}} and type(params["kalman"]) is dict
    params["horizon"] = 99
    assert s.controllers[1].params["horizon"] == 10


def test_input_is_not_aliased() -> None:
    data = copy.deepcopy(FULL)
    s = parse_scenario(data)
    data["controllers"][0]["params"]["q"].append(4)
    assert s.controllers[0].params["q"] == (1, 2, 3)


@pytest.mark.parametrize("data", [MINIMAL, FULL], ids=["minimal", "full"])
def test_round_trip(tmp_path: Path, data: dict[str, Any]) -> None:
    s = parse_scenario(data, source="x.yaml")
    d = s.to_dict()
    assert "source" not in d
    assert list(d) == list(Scenario.model_fields)
    assert parse_scenario(d) == s
    assert parse_scenario(d).to_dict() == d
    path = tmp_path / "resolved.yaml"
    dump_scenario(s, path)
    loaded = load_scenario(path)
    assert loaded == s and loaded.source == str(path)
    assert yaml.safe_load(path.read_text(encoding="utf-8")) == d
    assert [p.name for p in tmp_path.iterdir()] == ["resolved.yaml"]  # no temporary files left


def test_to_dict_is_plain_and_mutable() -> None:
    d = parse_scenario(FULL).to_dict()
    assert type(d["controllers"]) is list and type(d["controllers"][0]["params"]) is dict
    assert d["controllers"][0]["params"]["q"] == [1, 2, 3]
    assert type(d["plant"]["parameters"]) is dict
    assert d["reference"]["transitions"][0] == {"start": 1.0, "end": 4.0, "to": 6.0}
    yaml.safe_dump(d)  # representable without custom tags


def test_equality_ignores_source() -> None:
    assert parse_scenario(MINIMAL, source="a.yaml") == parse_scenario(MINIMAL, source="b.yaml")


# ----------------------------------------------------------------------------------------------------------
# Overrides
# ----------------------------------------------------------------------------------------------------------


def test_overrides_apply_and_revalidate() -> None:
    s = parse_scenario(FULL, source="f.yaml")
    o = s.with_overrides(
        {
            "sampling_time": 0.01,
            "controllers.MPC_p.params.horizon": 20,
            "controllers.MPC_p.params.new_param": [1, 2],
            "load_torque.ar1.sigma": 0.2,
            "plant.parameters.L": 0.001,
            "reference.transitions[1].to": 4.5,
            "controllers[0].label": "LQI2",
            "seeds": [7],
        }
    )
    assert o.source == "f.yaml"
    assert o.sampling_time == 0.01 and o.n_steps == 4000
    assert o.controller("MPC_p").params["horizon"] == 20
    assert o.controller("MPC_p").params["new_param"] == (1, 2)
    assert o.controller("MPC_p").params["kalman"]["r"] == 1e-4
    assert o.load_torque.ar1 == AR1Config(alpha=0.94, sigma=0.2)
    assert o.plant.parameters["L"] == 0.001 and o.plant.parameters["R"] == 0.7
    assert o.reference.transitions[1].to == 4.5
    assert o.labels == ("LQI2", "MPC_p", "custom.v2")
    assert o.seed_list == (7,)
    assert s.sampling_time == 0.005  # the original is untouched


def test_override_creates_null_section() -> None:
    s = parse_scenario(MINIMAL)
    assert s.load_torque.ar1 is None
    o = s.with_overrides({"load_torque.ar1.sigma": 0.1})
    assert o.load_torque.ar1 == AR1Config(alpha=0.94, sigma=0.1)
    assert s.with_overrides({"load_torque.ar1": None}).load_torque.ar1 is None


def test_override_of_kind_drops_old_kind_keys() -> None:
    s = parse_scenario({**MINIMAL, "duration": 40, "load_torque": {"kind": "composite"}})
    o = s.with_overrides({"load_torque.kind": "step", "load_torque.time": 8, "load_torque.magnitude": 3.5})
    assert isinstance(o.load_torque, StepLoad) and o.load_torque.time == 8.0
    assert "tau0" not in o.to_dict()["load_torque"]
    back = o.with_overrides({"load_torque.kind": "composite"})
    assert back.load_torque == s.load_torque


def test_label_with_dots() -> None:
    s = parse_scenario(
        {**MINIMAL, "controllers": [{"label": "a", "type": "pid"}, {"label": "a.b", "type": "pid"}]}
    )
    o = s.with_overrides({"controllers.a.b.params.kp": 1.0, "controllers.a.params.kp": 2.0})
    assert o.controller("a.b").params == {"kp": 1.0}
    assert o.controller("a").params == {"kp": 2.0}


OVERRIDE_BAD = [
    ({"sampling_tme": 0.01}, r"sampling_tme: unknown key; did you mean 'sampling_time'\?"),
    ({"load_torque.ar1.sigm": 0.1}, r"load_torque\.ar1\.sigm: unknown key; did you mean 'sigma'\?"),
    ({"plant.parameters.Rr": 1.0}, r"plant\.parameters\.Rr: unknown key; did you mean 'R'\?"),
    ({"plant.substeps.x": 1}, r"plant\.substeps\.x: cannot set: plant\.substeps is 4, not a mapping"),
    (
        {"controllers.NOPE.params.horizon": 1},
        r"controllers\.NOPE\.params\.horizon: no controller with that label; labels: LQI, MPC_p",
    ),
    (
        {"controllers[5].label": "x"},
        r"controllers\[5\]\.label: cannot set: controllers is a list of length 3",
    ),
    ({"reference.transitions[0].x": 1}, r"reference\.transitions\[0\]\.x: unknown key"),
    ({"a..b": 1}, r"a\.\.b: malformed override key"),
    ({"": 1}, r"override keys must be non-empty dotted strings"),
    ({"sampling_time": -1}, r"sampling_time: must be a number > 0 \(seconds\), got -1"),
    ({"sampling_time": True}, r"sampling_time: must be a number > 0 \(seconds\), got True"),
    ({"sampling_time": 0.003}, r"duration: must be an integer multiple of sampling_time"),
    ({"controllers.MPC_p.label": "LQI"}, r"controllers\[1\]\.label: duplicate label 'LQI'"),
    ({"load_torque.kind": "step"}, r"load_torque\.time: required key is missing"),
    ({"load_torque.time": 3}, r"load_torque\.time: only allowed when kind is 'step'"),
]


@pytest.mark.parametrize(("overrides", "pattern"), OVERRIDE_BAD, ids=[str(o)[:50] for o, _ in OVERRIDE_BAD])
def test_bad_overrides(overrides: dict[str, Any], pattern: str) -> None:
    s = parse_scenario(FULL, source="configs/full.yaml")
    with pytest.raises(ConfigError, match=rf"^configs/full\.yaml \(with overrides\): {pattern}"):
        s.with_overrides(overrides)


# ----------------------------------------------------------------------------------------------------------
# select and the order-sweep controller
# ----------------------------------------------------------------------------------------------------------


def test_select_keeps_file_order() -> None:
    s = parse_scenario(FULL)
    sub = s.select(["custom.v2", "LQI"])
    assert sub.labels == ("LQI", "custom.v2")
    assert sub.name == s.name and sub.source == s.source
    assert parse_scenario(sub.to_dict()) == sub
    assert s.select("MPC_p").labels == ("MPC_p",)


def test_select_errors() -> None:
    s = parse_scenario(FULL, source="f.yaml")
    with pytest.raises(
        ConfigError,
        match=r"^f\.yaml: controllers: unknown controller label 'PID'; labels: LQI, MPC_p, custom\.v2$",
    ):
        s.select(["LQI", "PID"])
    with pytest.raises(ConfigError, match=r"^f\.yaml: controllers: no controller labels selected"):
        s.select([])


def test_sweep_controller() -> None:
    s = parse_scenario(with_(FULL, "order_sweep.controller", None))
    assert s.sweep_controller().label == "MPC_p"  # the first flat_mpc
    with pytest.raises(
        ConfigError, match=r"order_sweep\.controller: is null and no controller has type 'flat_mpc'"
    ):
        s.select(["LQI"]).sweep_controller()
    typo = parse_scenario(with_(FULL, "order_sweep.controller", "MPC_q"), source="f.yaml")
    with pytest.raises(
        ConfigError, match=r"^f\.yaml: order_sweep\.controller: 'MPC_q' is not a controller label"
    ):
        typo.sweep_controller()
    assert typo.select(["LQI"]).labels == ("LQI",)  # selecting other controllers keeps the scenario valid


def test_controller_lookup() -> None:
    s = parse_scenario(FULL, source="f.yaml")
    assert s.controller("LQI").type == "lqi"
    with pytest.raises(ConfigError, match=r"^f\.yaml: controllers: unknown controller label 'X'"):
        s.controller("X")


# ----------------------------------------------------------------------------------------------------------
# The schema itself: every key is documented, the docs' example is valid
# ----------------------------------------------------------------------------------------------------------


def test_every_key_is_documented() -> None:
    text = DOCS.read_text(encoding="utf-8")
    missing = [k for k in schema_keys() if f"`{k}`" not in text]
    assert not missing, f"keys missing from docs/configs.md: {missing}"


def test_docs_example_is_valid() -> None:
    text = DOCS.read_text(encoding="utf-8")
    example = re.search(r"```yaml\n(.*?)```", text, re.S)
    assert example is not None
    s = parse_scenario(yaml.safe_load(example.group(1)), source="docs/configs.md")
    assert s.n_steps == 4000 and s.labels == ("LQI", "PID", "MPC_p")


# --- variant files: extends + overrides ---------------------------------------------------------------------------

def _write(path, text):
    path.write_text(text, encoding="utf-8")
    return path


def test_variant_extends_base_and_applies_overrides(tmp_path):
    _write(tmp_path / "base.yaml", "name: base\nsampling_time: 0.01\nduration: 1.0\n"
           "controllers: [{label: PID, type: pid, params: {kp: 1.0}}]\n")
    _write(tmp_path / "var.yaml", "extends: base.yaml\nname: var\noverrides:\n  controllers.PID.params.kp: 2.0\n")
    s = load_scenario(tmp_path / "var.yaml")
    assert s.name == "var" and s.sampling_time == 0.01 and s.controllers[0].params["kp"] == 2.0


def test_variant_errors_name_the_variant_file(tmp_path):
    _write(tmp_path / "base.yaml",
           "name: base\nsampling_time: 0.01\nduration: 1.0\ncontrollers: [{label: P, type: pid}]\n")
    bad = _write(tmp_path / "var.yaml", "extends: base.yaml\noverrides:\n  sampling_tme: 3\n")
    with pytest.raises(ConfigError, match=r"var.yaml \(with overrides\): sampling_tme: unknown key; did you mean"):
        load_scenario(bad)
    missing = _write(tmp_path / "m.yaml", "extends: nowhere.yaml\n")
    with pytest.raises(ConfigError, match=r"nowhere.yaml: file not found"):
        load_scenario(missing)
    loop = _write(tmp_path / "loop.yaml", "extends: loop.yaml\n")
    with pytest.raises(ConfigError, match=r"loop.yaml: extends: circular extends"):
        load_scenario(loop)


@pytest.mark.parametrize("text, value", [("1e5", 1e5), ("1.0e5", 1e5), ("-2.5E-3", -2.5e-3), ("1.0e+5", 1e5)])
def test_exponent_notation_is_a_number(tmp_path, text, value):
    path = _write(tmp_path / "e.yaml", f"name: e\nsampling_time: 0.01\nduration: 1.0\n"
                  f"controllers: [{{label: M, type: flat_mpc, params: {{qy: {text}}}}}]\n")
    assert load_scenario(path).controllers[0].params["qy"] == value


@pytest.mark.parametrize("text, value", [("1e4", 1e4), ("1.0e4", 1e4), ("-2.5E-3", -2.5e-3), ("1.0e+5", 1e5),
                                         ("20", 20), ("[1, 2]", [1, 2]), ("true", True), ("flat", "flat")])
def test_parse_value_reads_like_a_scenario_file(text, value):
    parsed = parse_value(text)
    assert parsed == value and type(parsed) is type(value)


# --- the JSON Schema for editors -------------------------------------------------------------------------------

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
SHIPPED = sorted(CONFIGS.glob("*.yaml"))


@pytest.fixture(scope="module")
def validator():
    jsonschema = pytest.importorskip("jsonschema")
    schema = json_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def test_shipped_configs_exist():
    assert len(SHIPPED) >= 14 and (CONFIGS / "case3.yaml") in SHIPPED


@pytest.mark.parametrize("path", SHIPPED, ids=[p.name for p in SHIPPED])
def test_shipped_config_validates_against_the_json_schema(validator, path):
    """Full files against the scenario schema; ``extends:`` variants against the variant schema (any subset of
    the top-level keys, each checked as in a full file). The resolved variant is checked as a full file too."""
    data = parse_value(path.read_text(encoding="utf-8"))
    errors = [f"{list(e.absolute_path)}: {e.message}" for e in validator.iter_errors(data)]
    assert not errors
    resolved = load_scenario(path).to_dict()
    assert not [e.message for e in validator.iter_errors(resolved)]


@pytest.mark.parametrize("path", SHIPPED, ids=[p.name for p in SHIPPED])
def test_shipped_config_names_the_schema_for_yaml_language_servers(path):
    first = path.read_text(encoding="utf-8").splitlines()[0]
    assert first == f"# yaml-language-server: $schema={SCHEMA_FILE.name}", (
        f"{path.name} must start with the line '# yaml-language-server: $schema={SCHEMA_FILE.name}' "
        "(docs/configs.md, editor support)")


def test_shipped_schema_file_is_current():
    """configs/scenario.schema.json is what ``motorbench schema`` emits (regenerate it after adding a key)."""
    shipped = json.loads(SCHEMA_FILE.read_text(encoding="utf-8"))
    assert shipped == json.loads(json.dumps(json_schema(plugins=False))), (
        "run: motorbench schema --no-plugins --out configs/scenario.schema.json")


JSON_BAD = [
    (("sampling_tme",), 0.01, "Additional properties"),
    (("sampling_time",), 0, "less than or equal to the minimum"),
    (("sampling_time",), "0.01", "is not of type 'number'"),
    (("seed",), 1.5, "is not of type 'integer'"),
    (("load_torque",), {"kind": "step", "time": 1}, "is not valid under any of the given schemas"),
    (("load_torque",), {"kind": "none", "omega": 1}, "is not valid under any of the given schemas"),
    (("load_torque",), {"kind": "ramp"}, "is not valid under any of the given schemas"),
    (("metrics", "output"), True, "is not one of"),
    (("controllers", 0, "label"), "L Q I", "does not match"),
    (("controllers", 0, "params"), {"q_sped": 1.0}, "Additional properties"),
    (("controllers", 0, "params"), {"r": 0}, "less than or equal to the minimum"),
    (("controllers", 1, "params"), {"horizon": 0}, "less than the minimum of 1"),
    (("controllers", 1, "params"), {"ustar": "nominal"}, "is not one of"),
    (("order_sweep", "orders"), [1, 1], "has non-unique elements"),
    (("seeds",), [], "is not valid under any of the given schemas"),
]


@pytest.mark.parametrize(("path", "value", "message"), JSON_BAD, ids=[".".join(map(str, p)) for p, _, _ in JSON_BAD])
def test_json_schema_says_no(validator, path, value, message):
    data = copy.deepcopy(FULL)
    data["controllers"][0]["params"] = {"r": 0.1}
    data["controllers"][1]["params"] = {"horizon": 10, "rv": 1e-4}
    assert not list(validator.iter_errors(data))
    node: Any = data
    for part in path[:-1]:
        node = node[part]
    node[path[-1]] = value
    messages = [e.message for e in validator.iter_errors(data)]
    assert any(message in m for m in messages), messages
    if "params" in path:  # and the loader agrees (controller params are checked when the controller is built)
        from motorbench.controllers import get_controller_class
        from motorbench.controllers.base import parse_params

        spec = parse_scenario(data).controllers[path[1]]
        with pytest.raises(ParameterError):
            parse_params(get_controller_class(spec.type).Params, spec.params, label=spec.label)
    else:
        with pytest.raises(ConfigError):
            parse_scenario(data)


def test_json_schema_says_no_to_a_bad_variant(validator):
    assert not list(validator.iter_errors({"extends": "case2.yaml", "overrides": {"seed": 3}}))
    assert list(validator.iter_errors({"extends": "case2.yaml", "sampling_tme": 0.01}))
    assert list(validator.iter_errors({"extends": "", "name": "x"}))
    assert list(validator.iter_errors({"extends": "case2.yaml", "plant": {"substeps": 0}}))
    assert list(validator.iter_errors({"name": "x", "sampling_time": 0.01, "duration": 1}))  # no controllers


def test_json_schema_covers_pydantic_plugin_params(tmp_path, monkeypatch):
    (tmp_path / "myplugin.py").write_text(
        "from typing import Annotated\n"
        "from motorbench.checks import Number\n"
        "from motorbench.controllers.base import Controller, ParamsModel\n"
        "class HoldParams(ParamsModel):\n"
        "    volts: Annotated[float, Number(ge=0)] = 1.5\n"
        "class Hold(Controller):\n"
        "    '''Holds a voltage.'''\n"
        "    Params = HoldParams\n"
        "    def reset(self): pass\n"
        "    def step(self, k, y, i): return self.params.volts\n", encoding="utf-8")
    monkeypatch.syspath_prepend(str(tmp_path))
    jsonschema = pytest.importorskip("jsonschema")
    v = jsonschema.Draft202012Validator(json_schema(controller_types=["myplugin:Hold"]))
    data = {**MINIMAL, "controllers": [{"label": "H", "type": "myplugin:Hold", "params": {"volts": -1}}]}
    assert any("minimum" in e.message for e in v.iter_errors(data))
    data["controllers"][0]["params"] = {"volts": 2.0}
    assert not list(v.iter_errors(data))


def test_json_schema_covers_entry_point_plugins(tmp_path, monkeypatch):
    (tmp_path / "epplugin.py").write_text(
        "from typing import Annotated\n"
        "from motorbench.checks import Integer\n"
        "from motorbench.controllers.base import Controller, ParamsModel\n"
        "class CountParams(ParamsModel):\n"
        "    n: Annotated[int, Integer(ge=1)] = 2\n"
        "class Count(Controller):\n"
        "    '''Counts.'''\n"
        "    Params = CountParams\n"
        "    def reset(self): pass\n"
        "    def step(self, k, y, i): return 0.0\n", encoding="utf-8")
    monkeypatch.syspath_prepend(str(tmp_path))
    import importlib

    import motorbench.controllers as registry

    class EntryPoint:
        name, value = "count", "epplugin:Count"

        def load(self):
            return importlib.import_module("epplugin").Count

    monkeypatch.setattr(registry, "entry_points", lambda group: [EntryPoint()])
    jsonschema = pytest.importorskip("jsonschema")
    schema = json_schema()
    assert "CountParams" in schema["$defs"]
    assert "CountParams" not in json_schema(plugins=False)["$defs"]
    v = jsonschema.Draft202012Validator(schema)
    data = {**MINIMAL, "controllers": [{"label": "C", "type": "count", "params": {"n": 0}}]}
    assert any("minimum" in e.message for e in v.iter_errors(data))
