"""One closed loop for tasks of different folders that are the same computation (pipeline ``identity``): the
order sweep's closed-loop row at the run folder's configured order is taken from the run folder's task, says so,
and equals a fresh row to the bit (step times aside); a scenario that differs in anything the loop depends on is
not taken from it; a row whose source task fails runs itself."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from motorbench.closed_loop import Task
from motorbench.errors import TaskFailed
from motorbench.order_sweep import plan_order_sweep
from motorbench.pipeline import execute
from motorbench.runner import plan_run
from motorbench.scenario import load_scenario

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
SHORT = {"duration": 6.0}
STEP_TIMES = ["step_time_median", "step_time_p99"]


def _scenarios(run_overrides: dict | None = None):
    case3 = load_scenario(CONFIGS / "case3.yaml").with_overrides({**SHORT, **(run_overrides or {})}).select(["MPC_p"])
    sweep = load_scenario(CONFIGS / "sweep-order.yaml").with_overrides(SHORT)
    return case3, sweep


def _closed(folder: Path) -> pd.DataFrame:
    return pd.read_csv(folder / "sweep-order-order-sweep" / "order_sweep_closed_loop.csv")


def _tasks(folder: Path) -> dict[str, dict]:
    manifest = json.loads((folder / "sweep-order-order-sweep" / "manifest.json").read_text())
    return {t["key"]: t for t in manifest["tasks"]}


def test_the_configured_order_is_taken_from_the_run_folder_and_equals_a_fresh_row(tmp_path):
    case3, sweep = _scenarios()
    assert case3.controller("MPC_p").params_dict()["order"] == 4
    result = execute([plan_run(case3), plan_order_sweep(sweep, orders=[3, 4], closed_loop=True)],
                     out=tmp_path / "both", executor="inline", plots=False, progress=False, summary=False)
    tasks = _tasks(tmp_path / "both")
    assert tasks["closed_loop-p4@seed1"]["reused_from"] == "case3/MPC_p@seed1"
    assert "reused_from" not in tasks["closed_loop-p3@seed1"]  # no other folder runs that loop
    assert all("reused_from" not in t for t in tasks.values() if t["table"] == "estimate")

    execute([plan_order_sweep(sweep, orders=[3, 4], closed_loop=True)], out=tmp_path / "alone",
            executor="inline", plots=False, progress=False, summary=False)
    assert "reused_from" not in _tasks(tmp_path / "alone")["closed_loop-p4@seed1"]
    both, alone = _closed(tmp_path / "both"), _closed(tmp_path / "alone")
    pd.testing.assert_frame_equal(both.drop(columns=STEP_TIMES), alone.drop(columns=STEP_TIMES), check_exact=True)
    # the step times of the reused row are the run folder's task's
    run_record = next(r for f in result.folders if f.name == "case3" for r in f.records)
    row = both[both.order == 4].iloc[0]
    assert row.step_time_median == run_record.stats["step_time_median"]
    assert row.nrmse == run_record.record["nrmse"]
    # the whole record (label and type included: the reused row keeps its source's) equals the fresh row's
    taken, fresh = (json.loads((folder / "sweep-order-order-sweep" / "tasks" / "closed_loop-p4@seed1.json")
                               .read_text()) for folder in (tmp_path / "both", tmp_path / "alone"))
    assert (taken["label"], taken["type"], taken["record"]["label"], taken["record"]["type"]) == ("MPC_p",
                                                                                                 "flat_mpc") * 2
    assert {k: v for k, v in taken["record"].items() if k not in STEP_TIMES} == \
        {k: v for k, v in fresh["record"].items() if k not in STEP_TIMES}


def test_a_scenario_that_differs_is_not_reused(tmp_path):
    # the run folder's noise differs: another closed loop, so the row runs itself
    case3, sweep = _scenarios({"measurement_noise.speed_std": 0.02})
    execute([plan_run(case3), plan_order_sweep(sweep, orders=[4], closed_loop=True)], out=tmp_path,
            executor="inline", plots=False, progress=False, summary=False)
    assert all("reused_from" not in t for t in _tasks(tmp_path).values())


def test_a_row_whose_source_task_fails_runs_itself(tmp_path, monkeypatch):
    def broken(self):
        raise RuntimeError("the run folder's task broke")

    monkeypatch.setattr(Task, "run", broken)  # only the run folder's tasks (the order sweep's rows run their own)
    case3, sweep = _scenarios()
    with pytest.raises(TaskFailed):
        execute([plan_run(case3), plan_order_sweep(sweep, orders=[4], closed_loop=True)], out=tmp_path,
                executor="inline", plots=False, progress=False, summary=False)
    row = _tasks(tmp_path)["closed_loop-p4@seed1"]
    assert row["status"] == "ok" and "reused_from" not in row
    assert len(_closed(tmp_path)) == 1
