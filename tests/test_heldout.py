"""heldout.py: the cheap parts of the refit (closed forms, identifiability) and the report's held-out section.

The full refit (minutes of CPU) runs in ``motorbench reproduce``; here each procedure is checked on its own."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd
import pytest

from motorbench import report
from motorbench.calibration import ideal_input_norms, noise_floor
from motorbench.errors import ConfigError, ResultsConflict
from motorbench.heldout import (
    PREPARE,
    SPLITS,
    HeldoutJob,
    HeldoutPlan,
    HeldoutRun,
    JobResult,
    Split,
    _Refit,
    shipped_scenarios,
)
from motorbench.paper import paper_tables
from motorbench.scenario import load_scenario

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def test_noise_floor_closed_form():
    """A perfect tracker through sigma = 0.015 noise over 50 s: IAE 0.598, ITAE 14.96 (the MPC_p rows' floor)."""
    for name, samples in (("case2.yaml", 5000), ("case3.yaml", 50000)):
        s = load_scenario(CONFIGS / name)
        floor = noise_floor(s)
        mean_abs = 0.015 * math.sqrt(2 / math.pi)
        Ts = s.sampling_time
        assert floor["iae"] == pytest.approx(mean_abs * samples * Ts, rel=1e-12)
        assert floor["itae"] == pytest.approx(mean_abs * Ts**2 * sum(range(samples)), rel=1e-12)
        assert round(floor["iae"], 3) == 0.598 and round(floor["itae"], 2) == 14.96


def test_splits_partition_the_published_cells():
    paper = paper_tables()
    for split in SPLITS.values():
        fit = [split.in_fit(t, r) for t, r in zip(paper.table, paper.row, strict=True)]
        assert 0 < sum(fit) < len(paper)
    assert SPLITS["A"].in_fit("Table 4", "PID") and not SPLITS["A"].in_fit("Table 5", "PID")
    assert SPLITS["B"].in_fit("Table 1", "1") and not SPLITS["B"].in_fit("Table 1", "2")


def test_duration_and_reference_refit_by_their_closed_forms():
    refit = _Refit(SPLITS["A"], shipped_scenarios(CONFIGS), max_evaluations=1)
    refit.duration()
    mean_abs = 0.015 * math.sqrt(2 / math.pi)
    assert refit.overrides["duration"] == round(math.sqrt(2 * 15.663 / mean_abs)) == 51  # Table 4's MPC_p ITAE
    refit.reference()
    level, end = refit.overrides["reference.transitions[0].to"], refit.overrides["reference.transitions[0].end"]
    s = refit.applied(refit.cases["Table 4"])
    u, du = ideal_input_norms(s)
    paper = paper_tables()
    t4 = paper[paper.table == "Table 4"]
    assert u == pytest.approx(t4[t4.metric == "u_l2"].value.mean(), rel=1e-3)
    du_target = math.sqrt(0.164 * 0.157)  # LQI and MPC_o
    assert du == pytest.approx(du_target, rel=1e-2)
    assert 2.2 < level < 2.4 and 4.5 < end < 5.5


def test_values_without_cells_in_the_fit_set_are_not_identifiable():
    refit = _Refit(Split("none", "nothing", (("Table 3", ("LQI",)),)), shipped_scenarios(CONFIGS),
                   max_evaluations=1)
    refit.duration()
    refit.reference()
    refit.baseline("PID", {"kp": (1e-3, 1.0)}, "PID gains")
    refit.kalman()  # no Table 1 cell: the print's values, no sweep is run
    by = {r["value"]: r for r in refit.rows}
    assert "duration" not in refit.overrides and by["simulation length T"]["status"].startswith("not identifiable")
    assert by["reference level and transition"]["status"].startswith("not identifiable")
    assert by["PID gains"]["status"].startswith("not identifiable")
    assert by["Kalman qw_steps[1]"]["refit"] == "1e-2 (the print)"
    assert refit.overrides["controllers.MPC_p.params.qw_scale"] == 1.0
    assert refit.overrides["controllers.MPC_p.params.qw_steps"] == [0.01, 0.01]
    assert refit.evaluations == 0


def test_report_shows_a_heldout_folder(tmp_path):
    folder = tmp_path / "heldout"
    folder.mkdir()
    pd.DataFrame([{"split": "A", "value": "simulation length T", "shipped": "50 s", "refit": "51 s",
                   "fit_cells": "Table 4 MPC_p ITAE", "status": "refit"}]).to_csv(folder / "heldout_values.csv",
                                                                                   index=False)
    pd.DataFrame([
        {"split": "A", "table": "Table 4", "row": "MPC_p", "metric": "itae", "role": "fitted", "paper": 15.663,
         "shipped": 15.5, "heldout": 15.6},
        {"split": "A", "table": "Table 5", "row": "MPC_p", "metric": "itae", "role": "predicted", "paper": 14.911,
         "shipped": 15.05, "heldout": 16.40},
    ]).to_csv(folder / "heldout_cells.csv", index=False)
    (folder / "manifest.json").write_text(json.dumps({"kind": "heldout", "splits": {"A": {
        "description": "fit on Table 4", "seconds": 12.0, "evaluations": 3}}, "fingerprint": "abcd1234abcd1234",
        "date": "2026-01-01T00:00:00+00:00", "reused": "2026-01-02T00:00:00+00:00"}))
    md = report.write_report(results=[folder], out=tmp_path / "r.md").read_text(encoding="utf-8")
    section = md.split("## Held-out validation")[1].split("## Claims")[0]
    assert "Computed 2026-01-01T00:00:00+00:00, fingerprint abcd1234abcd1234" in section
    assert "Reused (not recomputed) by the run of 2026-01-02T00:00:00+00:00" in section
    assert "Split A: fit on Table 4" in section and "Cost: 12.0 s" in section
    assert "| held-out (1 predicted cells) | 1 | 10.0 % |" in section  # 16.40 / 14.911 - 1
    assert "+10.0 %" in section and "Table 4" not in section.split("every cell it left out")[1]


def test_cli_rejects_an_unknown_split_with_one_line(tmp_path):
    from typer.testing import CliRunner

    from motorbench.cli import app

    result = CliRunner().invoke(app, ["heldout", "--split", "Z", "--configs", str(CONFIGS), "--out",
                                      str(tmp_path / "h")])
    assert result.exit_code == 2
    assert "unknown split 'Z'" in result.output and "Traceback" not in result.output
    assert not (tmp_path / "h").exists()


def _fake_heldout_folder(folder: Path, fingerprint: str) -> None:
    folder.mkdir(parents=True)
    (folder / "heldout_values.csv").write_text("split,value,shipped,refit,fit_cells,status\n")
    (folder / "heldout_cells.csv").write_text("split,table,row,metric,role,paper,shipped,heldout\n")
    (folder / "manifest.json").write_text(json.dumps({"kind": "heldout", "fingerprint": fingerprint,
                                                      "date": "2026-01-01T00:00:00+00:00"}))


def test_a_heldout_result_is_kept_only_with_the_same_fingerprint(tmp_path):
    out = tmp_path / "heldout"
    fresh = HeldoutRun(configs=CONFIGS, out=out)
    # each split's first job (T and the reference) and the shipped configs' runs; then 3 fits and 4 reruns a split
    assert not fresh.kept and fresh.plan is not None and len(fresh.jobs) == 2 * 1 + 4
    assert fresh.plan.total == 2 * (1 + 3 + 4) + 4 and "refitting" in fresh.describe()
    _fake_heldout_folder(out, fresh.fingerprint)
    kept = HeldoutRun(configs=CONFIGS, out=out)
    assert kept.kept and kept.plan is None and kept.jobs == [] and fresh.fingerprint in kept.describe()
    assert kept.complete() == out
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["reused"] and manifest["fingerprint"] == fresh.fingerprint  # the report says it was reused
    assert not HeldoutRun(configs=CONFIGS, out=out, force=True).kept
    manifest["fingerprint"] = "0" * 16  # computed from other inputs or code
    (out / "manifest.json").write_text(json.dumps(manifest))
    stale = HeldoutRun(configs=CONFIGS, out=out)
    assert not stale.kept and f"{'0' * 16} -> {fresh.fingerprint}" in stale.describe()


def test_a_folder_that_is_not_a_heldout_result_is_never_replaced(tmp_path):
    out = tmp_path / "heldout"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(ResultsConflict, match="not a held-out folder"):
        HeldoutRun(configs=CONFIGS, out=out)
    assert (out / "notes.txt").read_text() == "mine"


def test_the_plan_reruns_a_split_after_its_three_fits_with_their_values_in_order(monkeypatch):
    """The jobs' dependencies and the merge of their values (T and the reference computed, the fits stubbed)."""
    fitted = {"PID": {"controllers.PID.params.kp": 0.5}, "LQI": {"controllers.LQI.params.r": 2.0},
              "kalman": {"controllers.MPC_p.params.qw_scale": 1e-9}}
    real_run = HeldoutJob.run

    def fake_run(job):
        if job.stage == PREPARE:
            return real_run(job)
        if job.stage in fitted:
            return JobResult(fitted[job.stage], [{"value": job.stage}], 3, 1.0)
        return JobResult({}, [], 0, 0.5, pd.DataFrame({"x": [dict(job.overrides).get("duration", 0.0)]}))

    monkeypatch.setattr(HeldoutJob, "run", fake_run)
    plan = HeldoutPlan(configs=CONFIGS, splits=[SPLITS["A"]], max_evaluations=1)
    first = list(plan.jobs)
    assert [j.stage for j in first if j.split is not None] == [PREPARE]  # T and the reference first
    assert sorted(j.stage for j in first if j.split is None) == ["case", "case", "case", "sweep"]
    prepare = first[0]
    fits = plan.finished(prepare, prepare.run())
    assert sorted(j.stage for j in fits) == ["LQI", "PID", "kalman"]
    assert all(j.overrides.get("duration") == 51.0 for j in fits)  # the prepared values
    ready = []
    for job in [*fits, *first[1:]]:
        ready += plan.finished(job, job.run())
    assert not plan.done and len(ready) == 4 and all(j.split is not None for j in ready)
    merged = ready[0].overrides
    assert list(merged)[-3:] == [*fitted["PID"], *fitted["LQI"], *fitted["kalman"]] and merged["duration"] == 51.0
    for job in ready:
        plan.finished(job, job.run())
    assert plan.done and plan.state["A"].refit.evaluations == 9
    assert [r["value"] for r in plan.state["A"].refit.rows] == [
        "simulation length T", "reference level and transition", "PID", "LQI", "kalman"]


def test_a_failed_fit_fails_the_validation_with_its_name(monkeypatch):
    plan = HeldoutPlan(configs=CONFIGS, splits=[SPLITS["A"]], max_evaluations=1)
    prepare = plan.jobs[0]
    for job in plan.finished(prepare, prepare.run()) + plan.jobs[1:]:
        assert plan.finished(job, None, "ValueError: boom") == []
    assert plan.done and any("split A: PID: ValueError: boom" in f for f in plan.failures)
    with pytest.raises(ConfigError, match="held-out validation failed"):
        plan.results()


def test_shipped_tables_given_by_the_caller_complete_the_plan(monkeypatch):
    """``shipped_jobs=False`` (reproduce: its own runs of the shipped configs): the plan has no shipped jobs, waits
    for the tables, and runs a job for each one the caller could not give."""
    def fake_run(job):
        return JobResult({}, [], 1, 0.5, pd.DataFrame({"x": [1.0]}) if job.stage in ("case", "sweep") else None)

    monkeypatch.setattr(HeldoutJob, "run", fake_run)
    plan = HeldoutPlan(configs=CONFIGS, splits=[SPLITS["B"]], max_evaluations=1, shipped_jobs=False)
    assert all(j.split is not None for j in plan.jobs) and plan.total == 8
    queue = list(plan.jobs)
    while queue:
        job = queue.pop()
        queue += plan.finished(job, job.run())
    assert not plan.done and sorted(plan.shipped_scenarios) == ["Table 1", "Table 3", "Table 4", "Table 5"]
    for table in ("Table 3", "Table 5"):
        plan.provide_shipped(table, pd.DataFrame({"x": [2.0]}))
    first = plan.missing_shipped(["Table 4", "Table 5"])  # a table given already is not run again
    assert [str(j) for j in first] == ["held-out shipped: case Table 4"]
    missing = plan.missing_shipped()  # nor one submitted before
    assert [str(j) for j in missing] == ["held-out shipped: sweep Table 1"]
    assert not plan.done
    for job in first + missing:
        plan.finished(job, job.run())
    assert plan.done and plan.missing_shipped() == []
