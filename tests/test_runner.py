"""The runner on short scenarios: deterministic results whatever the executor, failures isolated, resume."""

from __future__ import annotations

import json
import os
import sys
import textwrap
import time
from pathlib import Path

import pandas as pd
import pytest
import yaml

from motorbench.controllers import available_controllers
from motorbench.errors import ConfigError, ControllerNotFound, ParameterError, ResultsConflict, TaskFailed
from motorbench.options import SeedSpec, parse_int_list, parse_seeds
from motorbench.runner import load_configs, run_configs

HAS_FLAT_MPC = "flat_mpc" in available_controllers()

# ----------------------------------------------------------------------------------------------------------
# Helpers shared with test_cli.py and test_results.py
# ----------------------------------------------------------------------------------------------------------


def default_controllers() -> list[dict]:
    ctrls = [{"label": "LQI", "type": "lqi"}, {"label": "PID", "type": "pid"}]
    if HAS_FLAT_MPC:
        ctrls.append({"label": "MPC_p", "type": "flat_mpc", "params": {"horizon": 10}})
    return ctrls


def scenario_dict(name: str = "tiny", *, controllers: list[dict] | None = None, **extra) -> dict:
    """A 2 s scenario at Ts = 10 ms: 200 steps, a speed step, a load step, AR(1) torque and speed noise."""
    data = {
        "name": name,
        "sampling_time": 0.01,
        "duration": 2.0,
        "reference": {"initial": 0.0, "transitions": [{"start": 0.2, "end": 1.0, "to": 10.0}]},
        "load_torque": {"kind": "step", "time": 1.2, "magnitude": 1.0, "ar1": {"alpha": 0.9, "sigma": 0.1}},
        "measurement_noise": {"speed_std": 0.01},
        "controllers": controllers if controllers is not None else default_controllers(),
    }
    data.update(extra)
    return data


def write_config(folder: Path, name: str = "tiny", *, controllers: list[dict] | None = None, **extra) -> Path:
    path = Path(folder) / f"{name}.yaml"
    path.write_text(yaml.safe_dump(scenario_dict(name, controllers=controllers, **extra), sort_keys=False))
    return path


PLUGIN_SOURCE = textwrap.dedent(
    '''
    """Test controllers: like LQI, but failing in various ways at step 5."""
    import os
    import signal

    from motorbench.controllers.lqi import LQI


    class FailingController(LQI):
        """Raises RuntimeError at step 5."""

        def step(self, k, y_meas, current_meas):
            if k == 5:
                raise RuntimeError("controller exploded at step 5")
            return super().step(k, y_meas, current_meas)


    class DyingController(LQI):
        """Kills its own process with SIGSEGV at step 5 (like a crashing native solver)."""

        def step(self, k, y_meas, current_meas):
            if k == 5:
                os.kill(os.getpid(), signal.SIGSEGV)
            return super().step(k, y_meas, current_meas)


    class InterruptingController(LQI):
        """Raises KeyboardInterrupt at step 5 while the file named by $MB_TEST_INTERRUPT exists."""

        def step(self, k, y_meas, current_meas):
            marker = os.environ.get("MB_TEST_INTERRUPT")
            if k == 5 and marker and os.path.exists(marker):
                raise KeyboardInterrupt
            return super().step(k, y_meas, current_meas)
    '''
)


@pytest.fixture
def plugin(tmp_path, monkeypatch) -> str:
    """A controller plugin module importable in this process and in worker processes; returns its name."""
    folder = tmp_path / "plugins"
    folder.mkdir()
    name = f"mb_test_plugins_{os.getpid()}_{time.monotonic_ns()}"
    (folder / f"{name}.py").write_text(PLUGIN_SOURCE)
    monkeypatch.syspath_prepend(str(folder))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(folder), os.environ.get("PYTHONPATH", "")]))
    yield name
    sys.modules.pop(name, None)


def quiet_run(**kwargs):
    kwargs.setdefault("progress", False)
    kwargs.setdefault("summary", False)
    kwargs.setdefault("plots", False)
    return run_configs(**kwargs)


def manifest_of(folder: Path) -> dict:
    return json.loads((folder / "manifest.json").read_text())


def read_series(path: Path) -> pd.DataFrame:
    return pd.read_csv(path).drop(
        columns=["compute_time"]
    )  # measured wall time: the one non-deterministic column


# ----------------------------------------------------------------------------------------------------------
# Option parsing
# ----------------------------------------------------------------------------------------------------------


def test_parse_seeds():
    assert parse_seeds("16") == SeedSpec(count=16)
    assert parse_seeds("0-3").values == (0, 1, 2, 3)
    assert parse_seeds("1,2, 5").values == (1, 2, 5)
    assert parse_seeds("0-2,7").values == (0, 1, 2, 7)
    assert parse_seeds("5-5").values == (5,)
    for bad in ("x", "", "0", "3-1", "1,1", "-1", "1.5", "2,", "1-2-3"):
        with pytest.raises(ParameterError, match="^--seeds: "):
            parse_seeds(bad)


def test_seed_count_starts_at_the_scenario_seed(tmp_path):
    path = write_config(tmp_path, seed=7)
    (scenario,) = load_configs([path], seeds=parse_seeds("3"))
    assert scenario.seed_list == (7, 8, 9)
    (scenario,) = load_configs([path], seeds=[1, 4])
    assert scenario.seed_list == (1, 4)
    (scenario,) = load_configs([path])
    assert scenario.seed_list == (7,)


def test_parse_int_list():
    assert parse_int_list("0-5", option="--orders") == [0, 1, 2, 3, 4, 5]
    assert parse_int_list("3", option="--orders") == [3]
    with pytest.raises(ParameterError, match=r"^--orders: range '3-1' is empty"):
        parse_int_list("3-1", option="--orders")
    with pytest.raises(ParameterError, match="^--orders: must be"):
        parse_int_list("a-b", option="--orders")


# ----------------------------------------------------------------------------------------------------------
# Validation before anything is written
# ----------------------------------------------------------------------------------------------------------


def test_invalid_inputs_raise_before_anything_is_written(tmp_path):
    good = write_config(tmp_path, "good")
    bad = write_config(tmp_path, "bad", controllers=[{"label": "LQI", "type": "lqi", "params": {"nope": 1}}])
    out = tmp_path / "out"
    with pytest.raises(
        ParameterError, match=r"bad\.yaml: controllers\[0\]\.params: LQI: unknown parameter 'nope'"
    ):
        quiet_run(configs=[good, bad], out=out)
    assert not out.exists()

    unknown = write_config(
        tmp_path,
        "unknown",
        controllers=[{"label": "A", "type": "lqi"}, {"label": "B", "type": "no_such_type"}],
    )
    with pytest.raises(
        ControllerNotFound, match=r"unknown\.yaml: controllers\[1\]\.type: unknown controller"
    ):
        quiet_run(configs=[good, unknown], out=out)
    with pytest.raises(ConfigError, match="--only: unknown controller label 'XYZ'"):
        quiet_run(configs=[good], out=out, only=["XYZ"])
    twin = tmp_path / "twin.yaml"
    twin.write_text(good.read_text())
    with pytest.raises(ConfigError, match=r"twin\.yaml: name: duplicate scenario name 'good'"):
        quiet_run(configs=[good, twin], out=out)
    with pytest.raises(ParameterError, match="--workers"):
        quiet_run(configs=[good], out=out, workers=0)
    with pytest.raises(ParameterError, match="--executor"):
        quiet_run(configs=[good], out=out, executor="threads")
    assert not out.exists()


def test_only_selects_labels_and_skips_scenarios_without_them(tmp_path):
    a = write_config(tmp_path, "a")
    b = write_config(tmp_path, "b", controllers=[{"label": "Other", "type": "pid"}])
    scenarios = load_configs([a, b], only=["PID"])
    assert [s.name for s in scenarios] == ["a"]
    assert scenarios[0].labels == ("PID",)


# ----------------------------------------------------------------------------------------------------------
# Determinism
# ----------------------------------------------------------------------------------------------------------


def test_results_are_identical_whatever_the_executor_and_workers(tmp_path):
    config = write_config(tmp_path)
    runs = {
        "w1": dict(executor="process", workers=1),
        "w2": dict(executor="process", workers=2),
        "inline": dict(executor="inline"),
    }
    for name, opts in runs.items():
        quiet_run(configs=[config], out=tmp_path / name, seeds=[0, 1], **opts)
    reference = (tmp_path / "w1" / "tiny" / "metrics.csv").read_bytes()
    metrics = pd.read_csv(tmp_path / "w1" / "tiny" / "metrics.csv")
    labels = [c["label"] for c in default_controllers()]
    assert list(metrics["label"]) == [label for label in labels for _ in (0, 1)]
    assert list(metrics["seed"]) == [0, 1] * len(labels)
    assert metrics.loc[0, "nrmse"] != metrics.loc[1, "nrmse"]  # the seeds differ
    for name in ("w2", "inline"):
        assert (tmp_path / name / "tiny" / "metrics.csv").read_bytes() == reference
        for label in labels:
            for seed in (0, 1):
                file = f"timeseries/{label}@seed{seed}.csv"
                a = read_series(tmp_path / "w1" / "tiny" / file)
                b = read_series(tmp_path / name / "tiny" / file)
                pd.testing.assert_frame_equal(a, b, check_exact=True)


# ----------------------------------------------------------------------------------------------------------
# Failures
# ----------------------------------------------------------------------------------------------------------


def test_a_failing_task_is_recorded_and_the_others_complete(tmp_path, plugin):
    config = write_config(
        tmp_path,
        controllers=[
            {"label": "LQI", "type": "lqi"},
            {"label": "Bad", "type": f"{plugin}:FailingController"},
            {"label": "PID", "type": "pid"},
        ],
    )
    out = tmp_path / "out"
    with pytest.raises(
        TaskFailed,
        match=r"2 of 6 task\(s\) failed \(first: tiny/Bad@seed0: RuntimeError: "
        r"controller exploded at step 5\)",
    ):
        quiet_run(configs=[config], out=out, workers=2, seeds=[0, 1])
    folder = out / "tiny"
    manifest = manifest_of(folder)
    status = {t["key"]: t["status"] for t in manifest["tasks"]}
    assert status == {
        "LQI@seed0": "ok",
        "LQI@seed1": "ok",
        "Bad@seed0": "failed",
        "Bad@seed1": "failed",
        "PID@seed0": "ok",
        "PID@seed1": "ok",
    }
    assert manifest["status"] == "failed"
    bad = next(t for t in manifest["tasks"] if t["key"] == "Bad@seed0")
    assert bad["error"] == "RuntimeError: controller exploded at step 5"
    assert "Traceback" in bad["error_details"]
    metrics = pd.read_csv(folder / "metrics.csv")
    assert "Bad" not in set(metrics["label"])
    assert set(metrics["label"]) == {"LQI", "PID"}
    assert (folder / "timeseries" / "PID@seed1.csv").is_file()
    assert not (folder / "timeseries" / "Bad@seed0.csv").exists()
    assert manifest["controllers"]["Bad"]["seeds_failed"] == [0, 1]


def test_a_dying_worker_fails_only_its_task(tmp_path, plugin):
    config = write_config(
        tmp_path,
        controllers=[
            {"label": "LQI", "type": "lqi"},
            {"label": "Crash", "type": f"{plugin}:DyingController"},
            {"label": "PID", "type": "pid"},
        ],
    )
    out = tmp_path / "out"
    with pytest.raises(TaskFailed, match=r"1 of 3 task\(s\) failed"):
        quiet_run(configs=[config], out=out, workers=2)
    manifest = manifest_of(out / "tiny")
    tasks = {t["key"]: t for t in manifest["tasks"]}
    assert tasks["LQI@seed0"]["status"] == "ok" and tasks["PID@seed0"]["status"] == "ok"
    assert tasks["Crash@seed0"]["status"] == "failed"
    assert tasks["Crash@seed0"]["error"].startswith("worker process died (exit code -11")
    assert tasks["Crash@seed0"]["error"].endswith("while running tiny/Crash@seed0")
    assert list(pd.read_csv(out / "tiny" / "metrics.csv")["label"]) == ["LQI", "PID"]


# ----------------------------------------------------------------------------------------------------------
# Resume
# ----------------------------------------------------------------------------------------------------------


def test_rerun_skips_complete_tasks_and_force_reruns(tmp_path):
    config = write_config(
        tmp_path, controllers=[{"label": "LQI", "type": "lqi"}, {"label": "PID", "type": "pid"}]
    )
    out = tmp_path / "out"
    first = quiet_run(configs=[config], out=out, seeds=[0, 1])
    assert first.counts == {"tasks": 4, "ran": 4, "resumed": 0, "failed": 0}
    metrics = (out / "tiny" / "metrics.csv").read_bytes()
    stats = {t["key"]: t["stats"] for t in manifest_of(out / "tiny")["tasks"]}

    again = quiet_run(configs=[config], out=out, seeds=[0, 1])
    assert again.counts == {"tasks": 4, "ran": 0, "resumed": 4, "failed": 0}
    manifest = manifest_of(out / "tiny")
    assert all(t["resumed"] and t["status"] == "ok" for t in manifest["tasks"])
    assert {t["key"]: t["stats"] for t in manifest["tasks"]} == stats  # the original run's statistics
    assert (out / "tiny" / "metrics.csv").read_bytes() == metrics

    more = quiet_run(configs=[config], out=out, seeds=[0, 1, 2])  # a new seed: only its tasks run
    assert more.counts == {"tasks": 6, "ran": 2, "resumed": 4, "failed": 0}

    forced = quiet_run(configs=[config], out=out, seeds=[0, 1], force=True)
    assert forced.counts == {"tasks": 4, "ran": 4, "resumed": 0, "failed": 0}
    assert not any(t["resumed"] for t in manifest_of(out / "tiny")["tasks"])
    assert (out / "tiny" / "metrics.csv").read_bytes() == metrics
    assert not (out / ".staging").exists()


def test_a_changed_config_never_replaces_the_folder_silently(tmp_path):
    ctrls = [{"label": "LQI", "type": "lqi"}, {"label": "PID", "type": "pid"}]
    out = tmp_path / "out"
    quiet_run(configs=[write_config(tmp_path, controllers=ctrls)], out=out)
    before = {p.relative_to(out): p.read_bytes() for p in (out / "tiny").rglob("*") if p.is_file()}
    retuned = [ctrls[0], {**ctrls[1], "params": {"kp": 6.0}}]
    config = write_config(tmp_path, controllers=retuned, description="renamed")
    with pytest.raises(ResultsConflict, match=r"tiny: holds 1 finished task\(s\) of a different config .*"
                                              r"\(first: PID@seed0\); use --force .*--out DIR"):
        quiet_run(configs=[config], out=out)
    assert {p.relative_to(out): p.read_bytes() for p in (out / "tiny").rglob("*") if p.is_file()} == before
    assert not (out / ".staging").exists()
    # another --out keeps both; --force replaces (and reruns everything)
    elsewhere = quiet_run(configs=[config], out=tmp_path / "other")
    assert elsewhere.counts["ran"] == 2
    forced = quiet_run(configs=[config], out=out, force=True)
    assert forced.counts == {"tasks": 2, "ran": 2, "resumed": 0, "failed": 0}
    old = json.loads(before[Path("tiny/tasks/PID@seed0.json")])["fingerprint"]
    assert manifest_of(out / "tiny")["tasks"][1]["fingerprint"] != old


def test_a_metadata_change_or_more_seeds_keep_every_result_and_resume(tmp_path):
    ctrls = [{"label": "LQI", "type": "lqi"}, {"label": "PID", "type": "pid"}]
    out = tmp_path / "out"
    quiet_run(configs=[write_config(tmp_path, controllers=ctrls)], out=out)
    summary = quiet_run(configs=[write_config(tmp_path, controllers=ctrls, description="renamed")], out=out,
                        seeds=[0, 1])
    assert {r.key: r.resumed for _, r in summary.records} == {
        "LQI@seed0": True, "LQI@seed1": False, "PID@seed0": True, "PID@seed1": False}


def test_fewer_controllers_or_seeds_would_drop_results_and_are_refused(tmp_path):
    out = tmp_path / "out"
    config = write_config(tmp_path, controllers=[{"label": "LQI", "type": "lqi"}, {"label": "PID", "type": "pid"}])
    quiet_run(configs=[config], out=out, seeds=[0, 1])
    with pytest.raises(ResultsConflict, match=r"holds 2 finished task\(s\) .* \(first: PID@seed0\)"):
        quiet_run(configs=[config], out=out, only=["LQI"], seeds=[0, 1])
    with pytest.raises(ResultsConflict, match=r"\(first: LQI@seed1\)"):
        quiet_run(configs=[config], out=out, seeds=[0])


def test_a_folder_that_is_not_results_is_never_replaced(tmp_path):
    out = tmp_path / "out"
    (out / "tiny").mkdir(parents=True)
    (out / "tiny" / "notes.txt").write_text("mine")
    for force in (False, True):
        with pytest.raises(ResultsConflict, match=r"tiny: exists and is not a motorbench results folder"):
            quiet_run(configs=[write_config(tmp_path)], out=out, force=force)
    assert (out / "tiny" / "notes.txt").read_text() == "mine"


def test_interrupted_run_keeps_old_results_and_resumes(tmp_path, plugin, monkeypatch):
    marker = tmp_path / "interrupt-now"
    monkeypatch.setenv("MB_TEST_INTERRUPT", str(marker))
    config = write_config(
        tmp_path,
        controllers=[
            {"label": "LQI", "type": "lqi"},
            {"label": "PID", "type": "pid"},
            {"label": "INT", "type": f"{plugin}:InterruptingController"},
        ],
    )
    out = tmp_path / "out"
    quiet_run(configs=[config], out=out, executor="inline")
    manifest_before = (out / "tiny" / "manifest.json").read_bytes()

    marker.touch()  # the next run is interrupted (Ctrl-C) while INT runs, after LQI and PID finished
    with pytest.raises(KeyboardInterrupt):
        quiet_run(configs=[config], out=out, executor="inline", force=True)
    assert (out / "tiny" / "manifest.json").read_bytes() == manifest_before  # old results intact
    staged = sorted(p.name for p in (out / ".staging" / "tiny" / "tasks").glob("*.json"))
    assert staged == ["LQI@seed0.json", "PID@seed0.json"]
    assert [p.name for p in out.iterdir() if p.name.startswith(".tmp")] == []

    marker.unlink()
    summary = quiet_run(configs=[config], out=out, executor="inline")
    resumed = {r.key: r.resumed for _, r in summary.records}
    # LQI and PID from the interrupted run's staging area, INT from the old folder (same fingerprint)
    assert resumed == {"LQI@seed0": True, "PID@seed0": True, "INT@seed0": True}
    manifest = manifest_of(out / "tiny")
    assert manifest["status"] == "ok" and (out / "tiny" / "manifest.json").read_bytes() != manifest_before
    assert not (out / ".staging").exists()


def test_interrupted_first_run_resumes_from_staging(tmp_path, plugin, monkeypatch):
    marker = tmp_path / "interrupt-now"
    marker.touch()
    monkeypatch.setenv("MB_TEST_INTERRUPT", str(marker))
    config = write_config(
        tmp_path,
        controllers=[
            {"label": "LQI", "type": "lqi"},
            {"label": "INT", "type": f"{plugin}:InterruptingController"},
        ],
    )
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        quiet_run(configs=[config], out=out, executor="inline")
    assert not (out / "tiny").exists()  # never a half-written scenario folder
    marker.unlink()
    summary = quiet_run(configs=[config], out=out, executor="inline")
    assert {r.key: r.resumed for _, r in summary.records} == {"LQI@seed0": True, "INT@seed0": False}


def test_several_scenarios_in_one_run(tmp_path):
    a = write_config(tmp_path, "alpha", controllers=[{"label": "LQI", "type": "lqi"}])
    b = write_config(tmp_path, "beta", controllers=[{"label": "PID", "type": "pid"}], seed=3)
    out = tmp_path / "out"
    summary = quiet_run(configs=[a, b], out=out, workers=2, seeds=parse_seeds("2"))
    assert [s.name for s in summary.scenarios] == ["alpha", "beta"]
    assert manifest_of(out / "alpha")["seeds"] == [0, 1]
    assert manifest_of(out / "beta")["seeds"] == [3, 4]
    assert sorted(p.name for p in (out / "beta" / "timeseries").iterdir()) == [
        "PID@seed3.csv",
        "PID@seed4.csv",
    ]
