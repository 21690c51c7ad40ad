"""General sweeps (motorbench sweep): grid expansion, the tidy table, the folder, errors before anything runs."""

from __future__ import annotations

import json
import math

import pandas as pd
import pytest

from motorbench.errors import ConfigError, ParameterError, TaskFailed
from motorbench.grid import expand_grid, run_grid
from motorbench.report import load_folder, write_report
from motorbench.results import METRIC_COLUMNS
from motorbench.runner import run_configs
from motorbench.scenario import load_scenario

from .test_cli import invoke, one_line_error
from .test_runner import HAS_FLAT_MPC, plugin, write_config  # noqa: F401 - plugin fixture

GRID = {"controllers.PID.params.kp": [0.001, 0.01], "sampling_time": [0.01, 0.02]}


def quiet(**kwargs):
    kwargs.setdefault("progress", False)
    kwargs.setdefault("summary", False)
    kwargs.setdefault("executor", "inline")
    return run_grid(**kwargs)


@pytest.fixture
def tiny(tmp_path):
    return load_scenario(write_config(tmp_path))


def test_expand_grid_is_the_cartesian_product_last_key_fastest(tiny):
    points = expand_grid(tiny, GRID)
    assert [p.values for p in points] == [
        {"controllers.PID.params.kp": 0.001, "sampling_time": 0.01},
        {"controllers.PID.params.kp": 0.001, "sampling_time": 0.02},
        {"controllers.PID.params.kp": 0.01, "sampling_time": 0.01},
        {"controllers.PID.params.kp": 0.01, "sampling_time": 0.02},
    ]
    assert points[3].scenario.sampling_time == 0.02 and points[3].scenario.n_steps == 100
    assert points[3].scenario.controller("PID").params_dict()["kp"] == 0.01


def test_a_2x2_grid_writes_the_tidy_table(tmp_path, tiny):
    result = quiet(scenario=tiny, grid=GRID, out=tmp_path / "out", seeds=[0, 1])
    folder = tmp_path / "out" / "tiny-sweep"
    assert result.folder == folder
    assert sorted(p.name for p in folder.iterdir()) == [
        "config.yaml", "manifest.json", "plots", "summary.csv", "sweep.csv", "tasks", "timing.csv"]
    table = pd.read_csv(folder / "sweep.csv")
    labels = list(tiny.labels)
    assert table.shape[0] == 4 * len(labels) * 2  # points x controllers x seeds
    assert list(table.columns[:3]) == ["point", *GRID]
    assert list(table.columns[3:3 + len(METRIC_COLUMNS)]) == list(METRIC_COLUMNS)
    # task order: points, then controllers as listed, then seeds
    assert list(table["point"]) == [p for p in range(4) for _ in labels for _ in (0, 1)]
    assert list(table["label"][:2 * len(labels)]) == [lab for lab in labels for _ in (0, 1)]
    assert list(table["seed"][:2]) == [0, 1]
    assert sorted(set(table["sampling_time"])) == [0.01, 0.02]
    assert table[["nrmse", "iae", "itae", "u_l2", "du_l2"]].notna().all().all()
    # the PID row of a grid point is what `motorbench run` gives for the overridden config
    point = tiny.with_overrides({"controllers.PID.params.kp": 0.01, "sampling_time": 0.02, "seeds": [0, 1]})
    run = run_configs(configs=[_dump(point, tmp_path)], out=tmp_path / "run", only=["PID"], executor="inline",
                      progress=False, summary=False, plots=False)
    metrics = pd.read_csv(run.scenarios[0].folder / "metrics.csv")
    row = table[(table["point"] == 3) & (table["label"] == "PID")].reset_index(drop=True)
    pd.testing.assert_frame_equal(row[list(METRIC_COLUMNS)], metrics[list(METRIC_COLUMNS)])

    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["kind"] == "sweep" and manifest["status"] == "ok"
    assert manifest["grid"] == GRID and len(manifest["points"]) == 4 and manifest["seeds"] == [0, 1]
    assert len(manifest["tasks"]) == len(table) and manifest["git"]["revision"] is not None
    assert sorted(manifest["files"]["plots"]) == sorted(
        ["plots/controllers.PID.params.kp.png", "plots/sampling_time.png"])
    summary = pd.read_csv(folder / "summary.csv")
    assert list(summary.columns) == ["point", *GRID, "label", "metric", "n", "mean", "std", "ci_low", "ci_high"]
    first = summary[(summary["point"] == 0) & (summary["label"] == "LQI") & (summary["metric"] == "nrmse")]
    values = table[(table["point"] == 0) & (table["label"] == "LQI")]["nrmse"]
    assert first["mean"].item() == pytest.approx(values.mean()) and first["n"].item() == 2
    timing = pd.read_csv(folder / "timing.csv")
    assert len(timing) == len(table) and (timing["step_time_median"] > 0).all()


def _dump(scenario, folder):
    from motorbench.scenario import dump_scenario

    path = folder / f"{scenario.name}-point.yaml"
    dump_scenario(scenario, path)
    return path


def test_sweep_table_does_not_depend_on_the_executor(tmp_path, tiny):
    grid = {"measurement_noise.speed_std": [0.0, 0.02]}
    quiet(scenario=tiny, grid=grid, out=tmp_path / "a", plots=False)
    quiet(scenario=tiny, grid=grid, out=tmp_path / "b", plots=False, executor="process", workers=2)
    a = (tmp_path / "a" / "tiny-sweep" / "sweep.csv").read_bytes()
    assert a == (tmp_path / "b" / "tiny-sweep" / "sweep.csv").read_bytes()


@pytest.mark.skipif(not HAS_FLAT_MPC, reason="flat_mpc controller not available")
def test_mismatch_sweep_plots_the_sensitivity(tmp_path, tiny):
    scenario = tiny.select(["MPC_p"])
    quiet(scenario=scenario, grid={"plant.mismatch.J_e": [-0.3, 0.0, 0.3]}, out=tmp_path)
    folder = tmp_path / "tiny-sweep"
    assert (folder / "plots" / "plant.mismatch.J_e.png").stat().st_size > 10_000
    table = pd.read_csv(folder / "sweep.csv")
    assert list(table["plant.mismatch.J_e"]) == [-0.3, 0.0, 0.3]
    assert len(set(table["iae"])) == 3  # the mismatch changes the closed loop


def test_seed_as_a_swept_key_gets_its_own_column(tmp_path, tiny):
    scenario = tiny.select(["LQI"])
    result = quiet(scenario=scenario, grid={"seed": [3, 4]}, out=tmp_path, plots=False)
    assert list(result.table["set.seed"]) == [3, 4] and list(result.table["seed"]) == [3, 4]


def test_bad_grid_raises_before_anything_is_written(tmp_path, tiny):
    out = tmp_path / "out"
    with pytest.raises(ConfigError, match=r"^--set foo\.bar=1: .*tiny\.yaml \(with overrides\): foo: unknown key"):
        quiet(scenario=tiny, grid={"foo.bar": [1]}, out=out)
    with pytest.raises(ParameterError, match=r"^--set sampling_time: needs at least one value"):
        quiet(scenario=tiny, grid={"sampling_time": []}, out=out)
    with pytest.raises(ParameterError, match=r"^--set sampling_time: value 0.01 is given twice"):
        quiet(scenario=tiny, grid={"sampling_time": [0.01, 0.01]}, out=out)
    with pytest.raises(ConfigError, match=r"^--set sampling_time=-0.01: .*must be a number > 0"):
        quiet(scenario=tiny, grid={"sampling_time": [0.01, -0.01]}, out=out)
    with pytest.raises(ParameterError, match=r"^--set controllers\.PID\.params\.kp=-1: .*controllers\[1\]\.params"):
        quiet(scenario=tiny, grid={"controllers.PID.params.kp": [-1]}, out=out)
    with pytest.raises(ConfigError, match=r"^--set duration=1.005: .*duration: must be an integer multiple"):
        quiet(scenario=tiny, grid={"duration": [1.005]}, out=out)
    # each value valid alone (with the base scenario), the combination not: 1.5 s is no multiple of 0.4 s
    with pytest.raises(ConfigError, match=r"^--set duration=1.5, sampling_time=0.4: .*integer multiple"):
        quiet(scenario=tiny, grid={"duration": [2.0, 1.5], "sampling_time": [0.4]}, out=out)
    with pytest.raises(ParameterError, match="--workers"):
        quiet(scenario=tiny, grid=GRID, out=out, workers=0)
    assert not out.exists()


def test_cli_sweep_end_to_end_and_bad_set(tmp_path):
    config = write_config(tmp_path, controllers=[{"label": "LQI", "type": "lqi"}, {"label": "PID", "type": "pid"}])
    out = tmp_path / "out"
    result = invoke("sweep", config, "--set", "controllers.PID.params.kp=0.001,0.01", "--set",
                    "measurement_noise.speed_std=0,0.02", "--out", out, "--executor", "inline", "--seeds", "0-1",
                    "--no-plots")
    assert result.exit_code == 0, result.output
    table = pd.read_csv(out / "tiny-sweep" / "sweep.csv")
    assert table.shape[0] == 2 * 2 * 2 * 2 and not (out / "tiny-sweep" / "plots").exists()
    for args, fragment in [
        (["--set", "plant.mismatch.J_x=0.1,0.2"], "plant.mismatch.J_x"),
        (["--set", "controllers.MPC_x.params.horizon=5"], "controllers.MPC_x.params.horizon"),
        (["--set", "sampling_time="], "sampling_time"),
        (["--set", "sampling_time=0.01,,0.02"], "sampling_time"),
        (["--set", "controllers.PID.params.kp=-1"], "controllers.PID.params.kp"),
        (["--set", "seed=1", "--scheduler", "tcp://127.0.0.1:1"], "--scheduler: only allowed with --executor dask"),
        (["--set", "seed=1", "--executor", "threads"], "--executor"),
    ]:
        result = invoke("sweep", config, *args, "--out", tmp_path / "bad")
        assert result.exit_code == 2, (args, result.output)
        one_line_error(result, fragment)
    assert not (tmp_path / "bad").exists()


def test_failed_tasks_are_listed_and_the_rest_is_written(tmp_path, plugin):  # noqa: F811
    config = write_config(tmp_path, controllers=[{"label": "LQI", "type": "lqi"},
                                                 {"label": "Bad", "type": f"{plugin}:FailingController"}])
    with pytest.raises(TaskFailed, match=r"2 of 4 task\(s\) failed .*point 0 Bad@seed0: RuntimeError"):
        quiet(scenario=load_scenario(config), grid={"sampling_time": [0.01, 0.02]}, out=tmp_path / "out",
              plots=False)
    folder = tmp_path / "out" / "tiny-sweep"
    table = pd.read_csv(folder / "sweep.csv")
    assert list(table["label"]) == ["LQI", "LQI"]
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["status"] == "failed"
    assert [t["status"] for t in manifest["tasks"]] == ["ok", "failed", "ok", "failed"]
    assert "controller exploded" in manifest["tasks"][1]["error"]


def test_report_shows_a_sweep_folder(tmp_path, tiny):
    quiet(scenario=tiny.select(["LQI", "PID"]), grid={"sampling_time": [0.01, 0.02]}, out=tmp_path / "res",
          plots=False)
    folder = load_folder(tmp_path / "res" / "tiny-sweep")
    assert folder.kind == "grid sweep"
    report = write_report(results=[tmp_path / "res" / "tiny-sweep"], out=tmp_path / "report.md").read_text()
    assert "Sweep of tiny-sweep" in report and "| sampling_time | Controller | n |" in report
    rows = [line for line in report.splitlines() if line.startswith("| 0.02 | PID |")]
    assert len(rows) == 1 and not any(math.isnan(float(c)) for c in rows[0].split("|")[4:-1] if c.strip())


def test_a_grown_grid_runs_only_the_new_points(tmp_path, tiny):
    first = quiet(scenario=tiny, grid={"sampling_time": [0.01]}, out=tmp_path / "out", plots=False)
    folder = first.folder
    second = quiet(scenario=tiny, grid={"sampling_time": [0.01, 0.02]}, out=tmp_path / "out", plots=False)
    manifest = json.loads((folder / "manifest.json").read_text())
    assert [t["resumed"] for t in manifest["tasks"]] == [t["point"] == 0 for t in manifest["tasks"]]
    again = second.table[second.table["point"] == 0].reset_index(drop=True)
    pd.testing.assert_frame_equal(again, first.table)  # reused rows are the earlier rows, exactly
    assert not (tmp_path / "out" / ".staging").exists()


def test_an_interrupted_sweep_resumes_from_staging_and_force_reruns(tmp_path, tiny, monkeypatch):
    from motorbench.results import ScenarioStore

    def crash(self, write):
        raise KeyboardInterrupt

    with monkeypatch.context() as m:
        m.setattr(ScenarioStore, "publish", crash)
        with pytest.raises(KeyboardInterrupt):
            quiet(scenario=tiny, grid={"sampling_time": [0.01, 0.02]}, out=tmp_path / "out", plots=False)
    assert not (tmp_path / "out" / "tiny-sweep").exists()
    staged = list((tmp_path / "out" / ".staging" / "tiny-sweep" / "tasks").glob("*.json"))
    assert len(staged) == 2 * len(tiny.labels)
    resumed = quiet(scenario=tiny, grid={"sampling_time": [0.01, 0.02]}, out=tmp_path / "out", plots=False)
    manifest = json.loads((resumed.folder / "manifest.json").read_text())
    assert all(t["resumed"] for t in manifest["tasks"])
    forced = quiet(scenario=tiny, grid={"sampling_time": [0.01, 0.02]}, out=tmp_path / "out", plots=False,
                   force=True)
    manifest = json.loads((forced.folder / "manifest.json").read_text())
    assert not any(t["resumed"] for t in manifest["tasks"])
    pd.testing.assert_frame_equal(forced.table, resumed.table)
