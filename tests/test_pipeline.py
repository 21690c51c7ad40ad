"""pipeline.py: one code path for run, sweep and sweep-order; results that are never lost or replaced silently;
write failures and partial plot sets reported as such; plots drawn in the worker pool."""

from __future__ import annotations

import errno
import json
import os
from pathlib import Path

import pandas as pd
import pytest

from motorbench import pipeline, results, timeseries
from motorbench.closed_loop import Task
from motorbench.errors import PlotsIncomplete, ResultsConflict, WriteFailed
from motorbench.pipeline import FolderPlan, PlannedTask, PlotJob, execute
from motorbench.results import task_fingerprint
from motorbench.runner import RUN_FIGURE_JOBS, run_configs
from motorbench.scenario import load_scenario

from .test_cli import invoke, one_line_error
from .test_runner import write_config

LQI_PID = [{"label": "LQI", "type": "lqi"}, {"label": "PID", "type": "pid"}]


def _files(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


# ----------------------------------------------------------------------------------------------------------
# Commands never share a folder; a folder of other results is not replaced silently
# ----------------------------------------------------------------------------------------------------------


def test_run_and_sweep_order_on_the_same_config_keep_both(tmp_path):
    config = write_config(tmp_path, controllers=[{"label": "MPC_p", "type": "flat_mpc", "params": {"horizon": 5}}],
                          duration=1.0, order_sweep={"orders": [0, 1]})
    out = tmp_path / "r"
    assert invoke("sweep-order", config, "--out", out, "--no-plots", "--executor", "inline").exit_code == 0
    assert invoke("run", config, "--out", out, "--no-plots", "--executor", "inline").exit_code == 0
    assert (out / "tiny-order-sweep" / "order_sweep.csv").is_file()  # still there after the run
    assert (out / "tiny" / "metrics.csv").is_file()
    manifests = {p.name: json.loads((p / "manifest.json").read_text())["kind"] for p in out.iterdir()}
    assert manifests == {"tiny": "run", "tiny-order-sweep": "order_sweep"}


def test_a_folder_of_another_command_is_refused_with_exit_2(tmp_path):
    config = write_config(tmp_path, controllers=LQI_PID)
    out = tmp_path / "r"
    invoke("sweep", config, "--set", "seed=1,2", "--out", out, "--no-plots", "--executor", "inline")
    # a run whose scenario is called like the sweep's folder
    other = write_config(tmp_path, "tiny-sweep", controllers=LQI_PID)
    before = _files(out / "tiny-sweep")
    result = invoke("run", other, "--out", out, "--no-plots", "--executor", "inline")
    assert result.exit_code == 2
    one_line_error(result, "tiny-sweep: holds the results of `motorbench sweep`, not of `motorbench run`",
                   "--force", "--out DIR", "another name")
    assert _files(out / "tiny-sweep") == before


def test_a_second_sweep_on_a_changed_grid_does_not_replace_the_first(tmp_path):
    config = write_config(tmp_path, controllers=LQI_PID)
    out = tmp_path / "r"
    first = invoke("sweep", config, "--set", "controllers.PID.params.kp=0.001,0.01", "--out", out, "--no-plots",
                   "--executor", "inline")
    assert first.exit_code == 0, first.output
    before = _files(out / "tiny-sweep")
    result = invoke("sweep", config, "--set", "controllers.PID.params.kp=0.05", "--out", out, "--no-plots",
                    "--executor", "inline")
    assert result.exit_code == 2
    one_line_error(result, "tiny-sweep: holds 2 finished task(s) of a different config", "--force")  # both PIDs
    assert _files(out / "tiny-sweep") == before
    # a grown grid keeps every earlier task (they are resumed), so it is allowed
    grown = invoke("sweep", config, "--set", "controllers.PID.params.kp=0.001,0.01,0.05", "--out", out,
                   "--no-plots", "--executor", "inline")
    assert grown.exit_code == 0, grown.output
    assert len(pd.read_csv(out / "tiny-sweep" / "sweep.csv")) == 3 * 2


def test_a_changed_run_config_is_refused_on_the_command_line(tmp_path):
    out = tmp_path / "r"
    assert invoke("run", write_config(tmp_path, controllers=LQI_PID), "--out", out, "--no-plots").exit_code == 0
    changed = write_config(tmp_path, controllers=[LQI_PID[0], {**LQI_PID[1], "params": {"kp": 6.0}}])
    result = invoke("run", changed, "--out", out, "--no-plots")
    assert result.exit_code == 2
    one_line_error(result, "holds 1 finished task(s) of a different config", "(first: PID@seed0)", "--force")
    result = invoke("run", changed, "--out", out, "--no-plots", "--force")
    assert result.exit_code == 0, result.output


# ----------------------------------------------------------------------------------------------------------
# Write failures
# ----------------------------------------------------------------------------------------------------------


def _disk_full_after(monkeypatch, module, calls: int, *, series: bool = False):
    """``module.atomic_write_text`` (with ``series``, also the time-series writer's ``atomic_write_chunks``) raises
    ENOSPC from file number ``calls + 1`` on."""
    real, real_chunks = module.atomic_write_text, timeseries.atomic_write_chunks
    count = {"n": 0}

    def write(path, text, *, chunked=False):
        count["n"] += 1
        if count["n"] > calls:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        (real_chunks if chunked else real)(path, text)

    monkeypatch.setattr(module, "atomic_write_text", write)
    if series:
        monkeypatch.setattr(timeseries, "atomic_write_chunks", lambda path, chunks: write(path, chunks, chunked=True))


def test_a_full_disk_while_staging_is_one_line_and_keeps_the_finished_tasks(tmp_path, monkeypatch):
    config = write_config(tmp_path, controllers=LQI_PID)
    out = tmp_path / "r"
    with monkeypatch.context() as m:
        _disk_full_after(m, results, 2, series=True)  # LQI's series and record are written, PID's series is not
        result = invoke("run", config, "--out", out, "--no-plots", "--executor", "inline")
    assert result.exit_code == 1
    line = one_line_error(result, "cannot write", "PID@seed0.csv: No space left on device", "run the same command "
                          "again to resume")
    assert "Traceback" not in line
    assert not (out / "tiny").exists()
    assert sorted(p.name for p in (out / ".staging" / "tiny" / "tasks").iterdir()) == ["LQI@seed0.csv",
                                                                                       "LQI@seed0.json"]
    again = invoke("run", config, "--out", out, "--no-plots", "--executor", "inline")
    assert again.exit_code == 0, again.output
    tasks = json.loads((out / "tiny" / "manifest.json").read_text())["tasks"]
    assert [(t["key"], t["resumed"]) for t in tasks] == [("LQI@seed0", True), ("PID@seed0", False)]


def test_a_full_disk_while_assembling_keeps_the_old_folder_and_the_staged_tasks(tmp_path, monkeypatch):
    config = write_config(tmp_path, controllers=LQI_PID)
    out = tmp_path / "r"
    assert invoke("run", config, "--out", out, "--no-plots", "--executor", "inline").exit_code == 0
    before = _files(out / "tiny")
    with monkeypatch.context() as m:
        _disk_full_after(m, pipeline, 0)  # the folder's task records and manifest
        result = invoke("run", config, "--out", out, "--no-plots", "--executor", "inline", "--force")
    assert result.exit_code == 1
    one_line_error(result, "cannot write", "No space left on device")
    assert _files(out / "tiny") == before
    assert not [p for p in out.iterdir() if p.name.startswith((".tmp", ".old"))]
    assert len(list((out / ".staging" / "tiny" / "tasks").glob("*.json"))) == 2


def test_a_write_permission_error_is_one_line(tmp_path, monkeypatch):
    config = write_config(tmp_path, controllers=LQI_PID)

    def denied(self, record, series, *, file=None, csv=None):
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(self.staging_tasks / f"{file}.json"))

    monkeypatch.setattr(results.ScenarioStore, "save", denied)
    result = invoke("run", config, "--out", tmp_path / "r", "--no-plots", "--executor", "inline")
    assert result.exit_code == 1
    one_line_error(result, "cannot write", "LQI@seed0.json: Permission denied")


# ----------------------------------------------------------------------------------------------------------
# Plots
# ----------------------------------------------------------------------------------------------------------


def test_a_partial_plot_set_is_reported_and_exits_1(tmp_path, monkeypatch):
    """One of a run folder's plot jobs fails (the disk fills while it writes tracking.png): the others' figures
    are written and listed, the manifest says why the set is incomplete, the command exits 1."""
    import motorbench.plots as plots

    def full_at_tracking(series, metrics, out_dir, *, figures, **kwargs):
        for name in figures:
            if name == "tracking":
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(Path(out_dir) / "tracking.png"))
            (Path(out_dir) / f"{name}.png").write_bytes(b"\x89PNG fake")

    monkeypatch.setattr(plots, "write_scenario_plots", full_at_tracking)
    out = tmp_path / "r"
    result = invoke("run", write_config(tmp_path, controllers=LQI_PID), "--out", out, "--executor", "inline")
    assert result.exit_code == 1
    drawn = sorted(f"{name}.png" for job in RUN_FIGURE_JOBS for name in job if name not in ("limits", "tracking"))
    one_line_error(result, "plots incomplete in", f"{len(drawn)} figure(s) written", "No space left on device",
                   "the results themselves were written")
    assert "wrote " not in result.stdout and "plots incomplete" in result.stdout
    manifest = json.loads((out / "tiny" / "manifest.json").read_text())
    assert manifest["files"]["plots"] == [f"plots/{name}" for name in drawn]
    assert "No space left" in manifest["plots_error"] and "other plot job" not in manifest["plots_error"]
    assert manifest["status"] == "ok" and len(pd.read_csv(out / "tiny" / "metrics.csv")) == 2
    assert sorted(p.name for p in (out / "tiny" / "plots").iterdir()) == drawn


def test_a_run_folders_figures_are_split_over_plot_jobs_that_cover_every_figure_once():
    import motorbench.plots as plots

    names = [name for job in RUN_FIGURE_JOBS for name in job]
    assert sorted(names) == sorted(plots.SCENARIO_FIGURES) and len(RUN_FIGURE_JOBS) > 1


def test_plot_jobs_get_the_series_from_memory_and_the_same_figures_from_the_staged_csv(tmp_path, monkeypatch):
    """The series a task returned reach the plot jobs without a CSV round trip; past ``SERIES_IN_MEMORY`` the jobs
    read the staged CSV, which holds the same floats: the figures are byte-identical."""
    from motorbench import runner

    reads = []
    real_read = runner.read_timeseries
    monkeypatch.setattr(runner, "read_timeseries", lambda path: reads.append(path) or real_read(path))
    config = write_config(tmp_path, controllers=LQI_PID)
    run_configs(configs=[config], out=tmp_path / "memory", executor="inline", progress=False, summary=False)
    assert reads == []
    monkeypatch.setattr(pipeline, "SERIES_IN_MEMORY", 0)
    run_configs(configs=[config], out=tmp_path / "csv", executor="inline", progress=False, summary=False)
    assert len(reads) == 2 * sum(1 for job in RUN_FIGURE_JOBS if set(job) & {"responses", "tracking", "inputs",
                                                                             "disturbance"})
    figures = sorted(p.name for p in (tmp_path / "memory" / "tiny" / "plots").iterdir())
    assert figures and figures == sorted(p.name for p in (tmp_path / "csv" / "tiny" / "plots").iterdir())
    for name in figures:
        assert (tmp_path / "memory" / "tiny" / "plots" / name).read_bytes() == (
            tmp_path / "csv" / "tiny" / "plots" / name).read_bytes(), name


def pid_plot(out_dir: Path, *, label: str, fail: bool = False) -> None:
    """A plot job's render function: names its figure by the process that drew it (and then fails if asked)."""
    (out_dir / f"{label}-{os.getpid()}.png").write_bytes(b"png")
    if fail:
        raise RuntimeError(f"{label} broke")


def _plan(scenario, name: str) -> FolderPlan:
    data = scenario.to_dict()
    tasks = [PlannedTask(key=f"{label}@seed0", file=f"{label}@seed0", label=label, type="x", seed=0,
                         fingerprint=task_fingerprint(data, label, 0),
                         job=Task(scenario=data, source=scenario.source, label=label, seed=0))
             for label in scenario.labels]
    return FolderPlan(name=name, kind="run", scenario=scenario, tasks=tasks, write=lambda folder, records: {},
                      plots=lambda records, series: PlotJob(pid_plot, {"label": name}, name=f"{name}: plots"))


def test_plots_are_drawn_in_the_worker_pool_while_other_tasks_run(tmp_path):
    scenario = load_scenario(write_config(tmp_path, controllers=LQI_PID))
    plans = [_plan(scenario, "a"), _plan(scenario, "b")]
    result = execute(plans, out=tmp_path / "r", executor="process", workers=2, progress=False, summary=False)
    for folder in result.folders:
        (png,) = folder.plot_files
        assert int(Path(png).stem.split("-")[1]) != os.getpid()  # not drawn in this process
    manifest = json.loads((tmp_path / "r" / "a" / "manifest.json").read_text())
    assert manifest["plots_error"] is None and len(manifest["files"]["plots"]) == 1


def test_a_folder_with_several_plot_jobs_is_assembled_once_with_every_job_s_figures(tmp_path):
    """Plot jobs of one folder run in parallel on the pool; the folder waits for the last and lists every file
    (sorted), and the first failing job's error (in job order) with a count of the others."""
    scenario = load_scenario(write_config(tmp_path, controllers=LQI_PID))

    def plan(name: str, failing: tuple[str, ...] = ()) -> FolderPlan:
        base = _plan(scenario, name)
        base.plots = lambda records, series: [PlotJob(pid_plot, {"label": f"{name}-{fig}", "fail": fig in failing},
                                                      name=f"{name}: {fig}") for fig in ("c", "a", "b")]
        return base

    with pytest.raises(PlotsIncomplete, match="3 figure"):
        execute([plan("ok"), plan("bad", failing=("b", "a"))], out=tmp_path / "r", executor="process", workers=2,
                progress=False, summary=False)
    for name in ("ok", "bad"):
        manifest = json.loads((tmp_path / "r" / name / "manifest.json").read_text())
        files = manifest["files"]["plots"]
        assert [f.split("/")[1].rsplit("-", 1)[0] for f in files] == [f"{name}-a", f"{name}-b", f"{name}-c"]
        assert files == sorted(files)
        assert all(int(Path(f).stem.rsplit("-", 1)[1]) != os.getpid() for f in files)
        assert sorted(p.name for p in (tmp_path / "r" / name / "plots").iterdir()) == [Path(f).name for f in files]
    assert json.loads((tmp_path / "r" / "ok" / "manifest.json").read_text())["plots_error"] is None
    error = json.loads((tmp_path / "r" / "bad" / "manifest.json").read_text())["plots_error"]
    assert error == "RuntimeError: bad-a broke (and 1 other plot job(s) failed)"


def test_resumed_folders_still_get_their_plots_from_the_pool(tmp_path):
    scenario = load_scenario(write_config(tmp_path, controllers=LQI_PID))
    execute([_plan(scenario, "a")], out=tmp_path / "r", executor="inline", progress=False, summary=False,
            plots=False)
    result = execute([_plan(scenario, "a")], out=tmp_path / "r", executor="process", workers=1, progress=False,
                     summary=False)
    assert result.counts["resumed"] == 2 and len(result.folders[0].plot_files) == 1


def test_errors_raise_before_anything_is_written(tmp_path):
    scenario = load_scenario(write_config(tmp_path, controllers=LQI_PID))
    (tmp_path / "r" / "a").mkdir(parents=True)
    with pytest.raises(ResultsConflict, match="not a motorbench results folder"):
        execute([_plan(scenario, "b"), _plan(scenario, "a")], out=tmp_path / "r", executor="inline",
                progress=False, summary=False)
    assert sorted(p.name for p in (tmp_path / "r").iterdir()) == ["a"]


def test_write_failed_and_plots_incomplete_are_motorbench_errors():
    from motorbench.errors import ConfigError, MotorbenchError

    assert issubclass(ResultsConflict, ConfigError)  # bad input: exit 2
    assert issubclass(WriteFailed, MotorbenchError) and not issubclass(WriteFailed, ConfigError)
    assert issubclass(PlotsIncomplete, MotorbenchError) and not issubclass(PlotsIncomplete, ConfigError)


def test_a_task_resumed_from_other_code_is_named_in_the_manifest_and_the_summary(tmp_path, capsys):
    from motorbench.codebase import current_code_fingerprint

    scenario = load_scenario(write_config(tmp_path, controllers=LQI_PID))
    out = tmp_path / "r"
    first = execute([_plan(scenario, "a")], out=out, executor="inline", progress=False, summary=False, plots=False)
    manifest = json.loads((out / "a" / "manifest.json").read_text())
    assert manifest["code"] == first.code == current_code_fingerprint()
    assert [t["code"] for t in manifest["tasks"]] == [first.code] * 2 and manifest["resumed_from_other_code"] == []

    # resumed by the same code: nothing to say
    again = execute([_plan(scenario, "a")], out=out, executor="inline", progress=False, plots=False)
    assert again.counts["resumed"] == 2 and again.other_code(again.folders[0]) == []
    assert "other code" not in capsys.readouterr().out

    # one record computed by other code: still resumed (nothing is lost), and said so
    task_file = sorted((out / "a" / "tasks").glob("*.json"))[0]
    record = json.loads(task_file.read_text())
    task_file.write_text(json.dumps({**record, "code": "0123456789abcdef"}))
    stale = execute([_plan(scenario, "a")], out=out, executor="inline", progress=False, plots=False)
    printed = capsys.readouterr().out
    assert stale.counts["resumed"] == 2 and [r.key for r in stale.other_code(stale.folders[0])] == [record["key"]]
    assert "1 task(s) resumed from results that other code computed (code 0123456789abcdef" in printed
    assert "--force computes them again" in printed and "(resumed, other code)" in printed
    manifest = json.loads((out / "a" / "manifest.json").read_text())
    assert manifest["resumed_from_other_code"] == [record["key"]]

    # --force computes it again with this code
    forced = execute([_plan(scenario, "a")], out=out, executor="inline", progress=False, plots=False, force=True)
    assert forced.counts["ran"] == 2 and forced.other_code(forced.folders[0]) == []


def test_a_warm_run_keeps_its_figures_unless_one_is_missing_the_formats_differ_or_force(tmp_path, monkeypatch,
                                                                                        capsys):
    """Every task resumed from the folder by the same code and every figure its manifest lists present in the
    formats asked for: no plot job runs, the figures are kept (the same files) and the summary says so. A deleted
    figure, another --format, a figure that failed or --force: every plot job runs again."""
    from motorbench import runner

    drawn: list[tuple[str, ...]] = []
    real = runner.run_plots
    monkeypatch.setattr(runner, "run_plots", lambda out_dir, **kw: drawn.append(tuple(kw["figures"])) or real(
        out_dir, **kw))
    config = write_config(tmp_path, controllers=LQI_PID)
    out, plots_dir = tmp_path / "r", tmp_path / "r" / "tiny" / "plots"

    def run(formats: tuple[str, ...] = ("png",), force: bool = False) -> tuple[bool, str]:
        drawn.clear()
        result = run_configs(configs=[config], out=out, executor="inline", progress=False, formats=formats,
                             force=force)
        printed = capsys.readouterr().out
        listed = json.loads((out / "tiny" / "manifest.json").read_text())["files"]["plots"]
        assert sorted(listed) == sorted(f"plots/{p.name}" for p in plots_dir.iterdir())
        assert result.folders[0].figures_kept == ("figures kept" in printed) == (not drawn)
        return result.folders[0].figures_kept, printed

    assert not run()[0]  # a new folder: drawn
    before = _files(plots_dir)
    kept, printed = run()
    assert kept and "figures kept: the same results and code; --force draws them again" in printed
    assert _files(plots_dir) == before and all(p.suffix == ".png" for p in plots_dir.iterdir())

    (plots_dir / "radar.png").unlink()  # one figure missing: every figure drawn again
    assert not run()[0] and sorted(drawn) == sorted(tuple(job) for job in RUN_FIGURE_JOBS if job != ("limits",))
    assert _files(plots_dir) == before
    assert run()[0]  # and kept on the next run

    kept, _ = run(formats=("png", "svg"))  # another format: drawn again, in both
    assert not kept and {p.suffix for p in plots_dir.iterdir()} == {".png", ".svg"}
    assert run(formats=("png", "svg"))[0]
    assert not run(formats=("png",))[0] and {p.suffix for p in plots_dir.iterdir()} == {".png"}

    assert not run(force=True)[0]  # --force: every task and every figure again

    manifest_path = out / "tiny" / "manifest.json"  # a figure that failed last time: drawn again
    manifest = json.loads(manifest_path.read_text())
    manifest_path.write_text(json.dumps({**manifest, "plots_error": "RuntimeError: broke"}))
    assert not run()[0]

    task_file = sorted((out / "tiny" / "tasks").glob("*.json"))[0]  # a task that other code computed: drawn again
    task_file.write_text(json.dumps({**json.loads(task_file.read_text()), "code": "0123456789abcdef"}))
    assert not run()[0]
