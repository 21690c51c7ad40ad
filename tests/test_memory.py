"""The memory guard: what one task needs, estimated before any work; a scenario that cannot fit is refused."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from motorbench.cli import app
from motorbench.errors import ConfigError
from motorbench.memory import available_memory, check_memory, estimate_task_memory, format_bytes
from motorbench.scenario import load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parent.parent
runner = CliRunner()


def variant(tmp_path: Path, overrides: str) -> Path:
    """configs/case3.yaml with dotted overrides, as a user's variant file."""
    path = tmp_path / "big.yaml"
    path.write_text(f"extends: {ROOT / 'configs' / 'case3.yaml'}\nname: big\noverrides:\n{overrides}")
    return path


def one_line(result) -> str:
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.output, result.output
    return lines[0]


def test_a_horizon_that_cannot_fit_is_refused_by_validate_and_run(tmp_path):
    """horizon 200000: each N x N matrix alone is 298 GiB. One line naming file, key and size; exit 2; nothing
    written; nothing built (the refusal comes at once)."""
    path = variant(tmp_path, "  controllers.MPC_p.params.horizon: 200000\n")
    result = runner.invoke(app, ["validate", str(path)])
    assert result.exit_code == 2
    line = one_line(result)
    assert str(path) in line and "controllers[3].params.horizon" in line and "TiB" in line and "MPC_p" in line
    out = tmp_path / "out"
    result = runner.invoke(app, ["run", str(path), "--out", str(out), "--no-progress"])
    assert result.exit_code == 2 and "controllers[3].params.horizon" in one_line(result)
    assert not out.exists() or not any(out.iterdir())


def test_a_run_too_long_to_hold_is_refused_naming_duration(tmp_path):
    path = variant(tmp_path, "  duration: 3.0e+7\n  reference.transitions[0].start: 1.0\n"
                             "  reference.transitions[0].end: 5.5\n")
    result = runner.invoke(app, ["validate", str(path)])
    assert result.exit_code == 2
    line = one_line(result)
    assert str(path) in line and ": duration: " in line and "3e+10 samples" in line and "TiB" in line


def test_check_memory_says_yes_and_no_at_the_estimate():
    scenario = load_scenario(ROOT / "configs" / "case3.yaml")
    need = max(estimate_task_memory(scenario, label).total for label in scenario.labels)
    check_memory(scenario, available=need)
    with pytest.raises(ConfigError, match=r"case3.yaml: duration: .*Kalman gain schedule \(controller 'MPC_p'\)"):
        check_memory(scenario, available=need - 1)
    check_memory(scenario, ["LQI"], available=need - 1)  # only the selected labels count
    for path in sorted((ROOT / "configs").glob("*.yaml")):  # every shipped config fits on this machine
        check_memory(load_scenario(path))
    assert available_memory() is None or available_memory() > 0
    assert format_bytes(1536) == "1.5 KiB" and format_bytes(3 * 2**40) == "3.0 TiB" and format_bytes(12) == "12 B"


PROBE = """
import json, sys, tracemalloc
from motorbench.closed_loop import run_scenario_controller
from motorbench.memory import estimate_task_memory, BASE_BYTES
from motorbench.scenario import parse_scenario
from motorbench.timeseries import format_csv
scenario = parse_scenario(json.loads(sys.argv[1]))
import motorbench.controllers.flat_mpc  # imports are not the task's
warm = {**json.loads(sys.argv[1]), "duration": 0.2, "controllers": [{"label": "C", "type": "lqi"}]}
warm["reference"] = {"initial": 0.0, "transitions": [{"start": 0.02, "end": 0.1, "to": 2.0}]}
run_scenario_controller(parse_scenario(warm), "C", 1)
tracemalloc.start()
out = run_scenario_controller(scenario, "C", 1)
format_csv(out.series.iloc[:20000])  # one piece of the CSV writer
peak = tracemalloc.get_traced_memory()[1]
print(json.dumps({"measured": peak, "estimate": estimate_task_memory(scenario, "C").total - BASE_BYTES}))
"""


@pytest.mark.parametrize("controller, duration", [
    ({"type": "lqi"}, 100.0),  # 100 000 samples: the time series dominate
    ({"type": "flat_mpc", "params": {"horizon": 400}}, 1.0),  # the N x N matrices dominate
])
def test_the_estimate_bounds_the_measured_peak_within_a_factor_three(controller, duration):
    """Peak of the memory one task allocates (tracemalloc: Python and numpy; closed loop, metrics, a CSV piece) in a
    fresh process, against the estimate without its fixed part."""
    data = {"name": "m", "seed": 1, "sampling_time": 0.001, "duration": duration,
            "reference": {"initial": 0.0, "transitions": [{"start": 0.1 * duration, "end": 0.5 * duration, "to": 2.0}]},
            "load_torque": {"kind": "composite", "ar1": {"alpha": 0.9, "sigma": 0.2}},
            "measurement_noise": {"speed_std": 0.015}, "controllers": [{"label": "C", **controller}]}
    parse_scenario(data)
    done = subprocess.run([sys.executable, "-c", PROBE, json.dumps(data)], capture_output=True, text=True, check=True)
    got = json.loads(done.stdout.strip().splitlines()[-1])
    assert got["measured"] <= got["estimate"] <= 3 * got["measured"], got
