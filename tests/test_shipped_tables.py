"""reproduce.shipped_sources / shipped_tables: the held-out validation takes the shipped configs' tables from the
pipeline's own folders only when they are exactly what its shipped jobs would compute (same scenario, every
record ok and computed by this code), and the tables it takes equal those jobs' to the bit; a table it cannot take
is computed by its shipped job beside the refit's jobs, also on a rerun whose folders resume other code's
records."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pandas as pd

from motorbench import heldout, pipeline
from motorbench import reproduce as reproduce_module
from motorbench.heldout import HeldoutJob, HeldoutPlan, JobResult
from motorbench.order_sweep import plan_order_sweep
from motorbench.paper import SWEEP_ORDERS, paper_table
from motorbench.pipeline import execute
from motorbench.reproduce import reproduce, shipped_sources, shipped_tables
from motorbench.runner import plan_run
from motorbench.scenario import load_scenario

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def test_tables_from_the_pipeline_equal_the_shipped_jobs_and_are_refused_when_not_the_same(tmp_path):
    case1, sweep = load_scenario(CONFIGS / "case1.yaml"), load_scenario(CONFIGS / "sweep-order.yaml")
    plans = [plan_run(case1), plan_order_sweep(sweep, closed_loop=False)]
    result = execute(plans, out=tmp_path, executor="inline", plots=False, progress=False, summary=False)
    scenarios = HeldoutPlan(configs=CONFIGS, splits=[], max_evaluations=1, shipped_jobs=False).shipped_scenarios

    tables = shipped_tables(shipped_sources(plans, scenarios), result)
    assert sorted(tables) == ["Table 1", "Table 3"]  # case2/case3 were not run
    for table in tables:
        stage = "sweep" if table == "Table 1" else "case"
        job = HeldoutJob(stage, None, str(CONFIGS), 1, {}, None if table == "Table 1" else table).run()
        pd.testing.assert_frame_equal(tables[table], job.table, check_exact=True)

    # records computed by other code, a failed record, another scenario: nothing is taken from that folder
    other = dataclasses.replace(result, folders=[
        dataclasses.replace(result.folders[0], records=[dataclasses.replace(r, code="other")
                                                        for r in result.folders[0].records]),
        dataclasses.replace(result.folders[1], records=[dataclasses.replace(result.folders[1].records[0],
                                                                            status="failed"),
                                                        *result.folders[1].records[1:]]),
    ])
    assert shipped_tables(shipped_sources(plans, scenarios), other) == {}
    changed = {**scenarios, "Table 3": case1.with_overrides({"controllers.PID.params.kp": 0.01})}
    assert sorted(shipped_sources(plans, changed)) == ["Table 1"]
    # a sweep without Table 1's last order (the same scenario otherwise) is not Table 1
    assert plans[1].tasks[-1].info == {"table": "estimate", "order": SWEEP_ORDERS[-1]}
    short = [plans[0], dataclasses.replace(plans[1], tasks=plans[1].tasks[:-1])]
    assert sorted(shipped_sources(short, scenarios)) == ["Table 3"]


def test_a_rerun_after_the_code_changed_runs_the_shipped_jobs_beside_the_refit(tmp_path, monkeypatch):
    """A cold reproduce takes every shipped table from its folders (no shipped job runs). A rerun after the code
    changed resumes those folders' records (other code's) and refits: the four shipped jobs are submitted with
    the refit's jobs, so they run before the pipeline is done, not after it."""
    configs = tmp_path / "configs"
    configs.mkdir()
    for name in ("case1", "case2", "case3", "sweep-order"):  # the shipped configs, short
        (configs / f"{name}.yaml").write_text(f"extends: {CONFIGS / name}.yaml\noverrides: {{duration: 6.0}}\n")
    events: list[str] = []

    def held_out_job(job):  # the refit's chain without its fits; a shipped or rerun table: the published one
        events.append(str(job))
        table = paper_table(job.table or "Table 1") if job.stage in ("case", "sweep") else None
        return JobResult({}, [], 0, 0.0, table)

    def pipeline_unit(job, run=pipeline.run_job):
        events.append(f"pipeline: {job}")
        return run(job)

    def pipeline_run(*args, run=reproduce_module.execute, **kwargs):
        result = run(*args, **kwargs)
        events.append("pipeline done")
        return result

    monkeypatch.setattr(reproduce_module, "run_heldout_job", held_out_job)
    monkeypatch.setattr(pipeline, "run_job", pipeline_unit)
    monkeypatch.setattr(reproduce_module, "execute", pipeline_run)

    def run() -> list[str]:
        events.clear()
        reproduce(configs_dir=configs, out=tmp_path / "out", report=tmp_path / "report.md", executor="inline",
                  plots=False, progress=False)
        return list(events)

    def shipped(run_events: list[str]) -> list[str]:
        return [e for e in run_events if e.startswith("held-out shipped")]

    with monkeypatch.context() as before:  # the first run by other code
        before.setattr(pipeline, "current_code_fingerprint", lambda: "other code")
        before.setattr(heldout, "current_code_fingerprint", lambda: "other code")
        cold = run()
    assert shipped(cold) == [] and any(e.startswith("pipeline: ") for e in cold)
    assert any(e.startswith("held-out split B: kalman") for e in cold)

    rerun = run()
    assert not any(e.startswith("pipeline: ") for e in rerun)  # every task resumed (from other code)
    assert sorted(shipped(rerun)) == ["held-out shipped: case Table 3", "held-out shipped: case Table 4",
                                      "held-out shipped: case Table 5", "held-out shipped: sweep Table 1"]
    assert max(rerun.index(e) for e in shipped(rerun)) < rerun.index("pipeline done")
    assert (tmp_path / "out" / "heldout" / "heldout_cells.csv").is_file() and (tmp_path / "report.md").is_file()
