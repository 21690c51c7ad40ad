"""reproduce.shipped_tables: the held-out validation takes the shipped configs' tables from the pipeline's own
folders only when they are exactly what its shipped jobs would compute (same scenario, every record ok and
computed by this code), and the tables it takes equal those jobs' to the bit."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pandas as pd

from motorbench.heldout import HeldoutJob, HeldoutPlan
from motorbench.order_sweep import plan_order_sweep
from motorbench.paper import SWEEP_ORDERS
from motorbench.pipeline import execute
from motorbench.reproduce import shipped_tables
from motorbench.runner import plan_run
from motorbench.scenario import load_scenario

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def test_tables_from_the_pipeline_equal_the_shipped_jobs_and_are_refused_when_not_the_same(tmp_path):
    case1, sweep = load_scenario(CONFIGS / "case1.yaml"), load_scenario(CONFIGS / "sweep-order.yaml")
    plans = [plan_run(case1), plan_order_sweep(sweep, closed_loop=False)]
    result = execute(plans, out=tmp_path, executor="inline", plots=False, progress=False, summary=False)
    scenarios = HeldoutPlan(configs=CONFIGS, splits=[], max_evaluations=1, shipped_jobs=False).shipped_scenarios

    tables = shipped_tables(plans, result, scenarios)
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
    assert shipped_tables(plans, other, scenarios) == {}
    changed = {**scenarios, "Table 3": case1.with_overrides({"controllers.PID.params.kp": 0.01})}
    assert sorted(shipped_tables(plans, result, changed)) == ["Table 1"]
    # a sweep without Table 1's last order (the same scenario otherwise) is not Table 1
    assert plans[1].tasks[-1].info == {"table": "estimate", "order": SWEEP_ORDERS[-1]}
    short = [plans[0], dataclasses.replace(plans[1], tasks=plans[1].tasks[:-1])]
    cut = dataclasses.replace(result, folders=[result.folders[0], dataclasses.replace(
        result.folders[1], records=result.folders[1].records[:-1])])
    assert sorted(shipped_tables(short, cut, scenarios)) == ["Table 3"]
