"""The results layout: metrics schema, staging, atomic assembly, recovery, fingerprints, provenance."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from motorbench import results as results_module
from motorbench.errors import ConfigError
from motorbench.results import (
    METRIC_COLUMNS,
    ResultsTable,
    ScenarioStore,
    TaskRecord,
    find_result_dirs,
    git_revision,
    load_results,
    provenance,
    task_fingerprint,
)
from motorbench.scenario import load_scenario, parse_scenario

from .test_runner import manifest_of, quiet_run, scenario_dict, write_config


def test_metrics_schema_orders_columns_and_types():
    records = [
        {"label": "B", "type": "pid", "seed": 1, "extra": 3.5, "nrmse": 0.1, "iae": 1.0},
        {"label": "NA", "type": "lqi", "seed": 0, "nrmse": 0.2},
    ]
    table = ResultsTable.from_records(records)
    assert list(table.frame.columns) == [*METRIC_COLUMNS, "extra"]
    assert tuple(ResultsTable.SCHEMA) == METRIC_COLUMNS
    assert str(table.frame["seed"].dtype) == "int64"
    assert all(str(table.frame[c].dtype) == "float64" for c in METRIC_COLUMNS[3:])
    assert math.isnan(table.frame.loc[1, "iae"]) and math.isnan(table.frame.loc[1, "extra"])
    assert list(table.frame["label"]) == ["B", "NA"]  # row order kept, 'NA' is a label, not a missing value


def test_metrics_csv_round_trips_exactly(tmp_path):
    rng = np.random.default_rng(1)
    records = [
        {
            "label": f"C{i}",
            "type": "lqi",
            "seed": i,
            **{c: float(rng.normal()) * 10.0 ** rng.integers(-12, 12) for c in METRIC_COLUMNS[3:8]},
        }
        for i in range(20)
    ]
    table = ResultsTable.from_records(records)
    table.write_csv(tmp_path / "m.csv")
    again = ResultsTable.read_csv(tmp_path / "m.csv")
    pd.testing.assert_frame_equal(table.frame, again.frame, check_exact=True)
    with pytest.raises(ValueError, match="'label' is missing"):
        ResultsTable(pd.DataFrame({"seed": [0]}))


def test_fingerprint_depends_only_on_what_determines_the_task():
    base = parse_scenario(scenario_dict(), source="x.yaml").to_dict()
    fp = task_fingerprint(base, "LQI", 0)
    renamed = {**base, "name": "other", "description": "words", "seeds": [0, 1, 2]}
    fewer = {**base, "controllers": [c for c in base["controllers"] if c["label"] == "LQI"]}
    assert task_fingerprint(renamed, "LQI", 0) == fp
    assert task_fingerprint(fewer, "LQI", 0) == fp
    assert task_fingerprint(base, "LQI", 1) != fp
    assert task_fingerprint({**base, "sampling_time": 0.02}, "LQI", 0) != fp
    retuned = {
        **base,
        "controllers": [
            {**c, "params": {"q_y": 1.0}} if c["label"] == "LQI" else c for c in base["controllers"]
        ],
    }
    assert task_fingerprint(retuned, "LQI", 0) != fp
    assert task_fingerprint(retuned, "PID", 0) == task_fingerprint(base, "PID", 0)


def _record(key="LQI@seed0", fingerprint="f", **kw) -> TaskRecord:
    label, _, seed = key.partition("@seed")
    return TaskRecord(
        key=key,
        label=label,
        type="lqi",
        seed=int(seed),
        status="ok",
        fingerprint=fingerprint,
        record={"label": label, "type": "lqi", "seed": int(seed), "nrmse": 0.5},
        **kw,
    )


def _series(n=5) -> pd.DataFrame:
    return pd.DataFrame({"t": np.arange(n) * 0.01, "y": np.linspace(0, 1, n) / 3.0})


def test_staging_records_are_complete_and_fingerprinted(tmp_path):
    store = ScenarioStore(tmp_path, "demo")
    assert store.completed("LQI@seed0", "f") is None
    store.save(_record(), _series())
    assert sorted(p.name for p in store.staging_tasks.iterdir()) == ["LQI@seed0.csv", "LQI@seed0.json"]
    found = store.completed("LQI@seed0", "f")
    assert found is not None and found.timeseries == "tasks/LQI@seed0.csv"
    assert store.completed("LQI@seed0", "other") is None  # changed config: rerun
    (store.staging_tasks / "LQI@seed0.csv").unlink()  # a record without its time series is not complete
    assert store.completed("LQI@seed0", "f") is None
    leftovers = [p for p in store.staging_tasks.iterdir() if p.name.endswith(".tmp")]
    assert leftovers == []
    with pytest.raises(ValueError):
        ScenarioStore(tmp_path, ".staging")


def test_publish_replaces_the_old_folder_only_when_complete(tmp_path):
    store = ScenarioStore(tmp_path, "demo")
    store.save(_record(), _series())

    def write(text):
        def fill(folder):
            (folder / "metrics.csv").write_text(text)
        return fill

    folder = store.publish(write("old"))
    assert folder == tmp_path / "demo" and (folder / "metrics.csv").read_text() == "old"

    # a failure while the new folder is written leaves the old one untouched and no temporary folder behind
    def boom(folder):
        (folder / "half.csv").write_text("half")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        store.publish(boom)
    assert sorted(p.name for p in folder.iterdir()) == ["metrics.csv"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [".staging", "demo"]
    assert store.completed("LQI@seed0", "f") is not None  # the staged task survives for the next attempt
    assert store.publish(write("new")) == folder and (folder / "metrics.csv").read_text() == "new"


def test_recover_puts_back_a_folder_left_aside_by_a_crash(tmp_path):
    aside = tmp_path / ".old-demo-1234"
    aside.mkdir()
    (aside / "manifest.json").write_text("{}")
    (tmp_path / ".tmp-demo-abcd").mkdir()
    ScenarioStore(tmp_path, "demo").recover()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo"]
    assert (tmp_path / "demo" / "manifest.json").read_text() == "{}"


def test_run_writes_the_documented_manifest_and_load_results_reads_it(tmp_path):
    config = write_config(
        tmp_path, controllers=[{"label": "LQI", "type": "lqi"}, {"label": "PID", "type": "pid"}]
    )
    out = tmp_path / "out"
    quiet_run(configs=[config], out=out, workers=2, seeds=[0, 1])
    folder = out / "tiny"
    manifest = manifest_of(folder)
    for key in (
        "format",
        "scenario",
        "source",
        "motorbench",
        "versions",
        "git",
        "machine",
        "date",
        "finished",
        "command",
        "wall_time",
        "executor",
        "seeds",
        "labels",
        "status",
        "tasks",
        "controllers",
        "files",
    ):
        assert key in manifest, key
    assert set(manifest["versions"]) == {"python", "numpy", "scipy", "piqp", "pandas", "matplotlib"}
    assert set(manifest["git"]) == {"revision", "dirty"}
    assert manifest["machine"]["cpu_count"] >= 1
    assert manifest["seeds"] == [0, 1] and manifest["labels"] == ["LQI", "PID"]
    assert manifest["executor"] == {"name": "process", "workers": 2}
    assert [t["key"] for t in manifest["tasks"]] == ["LQI@seed0", "LQI@seed1", "PID@seed0", "PID@seed1"]
    assert all(t["status"] == "ok" and t["stats"]["step_time_p99"] > 0 for t in manifest["tasks"])
    lqi = manifest["controllers"]["LQI"]
    assert lqi["seeds_ok"] == [0, 1] and lqi["step_time"]["median"] > 0 and "wall_time" in lqi["counters"]
    assert manifest["files"]["timeseries"]["PID@seed1"] == "timeseries/PID@seed1.csv"

    config_dict, manifest2, metrics, series = load_results(folder)
    assert manifest2 == manifest
    assert config_dict["seeds"] == [0, 1] and [c["label"] for c in config_dict["controllers"]] == [
        "LQI",
        "PID",
    ]
    assert load_scenario(folder / "config.yaml").seed_list == (0, 1)  # config.yaml reproduces the run
    assert list(metrics.columns[: len(METRIC_COLUMNS)]) == list(METRIC_COLUMNS)
    assert sorted(series) == ["LQI@seed0", "LQI@seed1", "PID@seed0", "PID@seed1"]
    assert list(series["LQI@seed0"].columns) == [
        "t",
        "y_ref",
        "y",
        "y_meas",
        "current",
        "u",
        "tau_load",
        "xi_hat",
        "tau_hat",
        "compute_time",
    ]
    assert len(series["LQI@seed0"]) == 200
    assert load_results(folder, series=False).series == {}
    assert find_result_dirs(out) == [folder]
    with pytest.raises(ConfigError, match="no manifest.json"):
        load_results(tmp_path)
    task = json.loads((folder / "tasks" / "LQI@seed1.json").read_text())
    assert task["timeseries"] == "timeseries/LQI@seed1.csv" and task["fingerprint"]


def test_provenance_and_git_revision(tmp_path):
    from motorbench import dual_active_set, qp

    info = provenance()
    assert info["versions"]["numpy"] == np.__version__
    # which path solved the constrained QPs (metrics may differ in the last digits without the kernels)
    assert info["kernels"] == {"box_kernel": qp.KERNEL, "dual_kernel": dual_active_set.KERNEL}
    assert git_revision(tmp_path) == {"revision": None, "dirty": None}
    rev = git_revision()
    repo = Path(results_module.__file__).resolve().parent.parent
    if (repo / ".git").exists():
        assert re.fullmatch(r"[0-9a-f]{40}", rev["revision"]) and isinstance(rev["dirty"], bool)
