"""The Dask executor: the same tasks and seeds give bit-identical results to the local process pool.

Every cluster here listens on the loopback interface only (127.0.0.1) and has no dashboard.
"""

from __future__ import annotations

import json
import os

import pandas as pd
import pytest

distributed = pytest.importorskip("distributed", reason="dask.distributed is not installed (pip install "
                                                        "'motorbench[dask]')")

from motorbench import executors  # noqa: E402
from motorbench.errors import ParameterError  # noqa: E402
from motorbench.executors import DaskExecutor, make_executor  # noqa: E402
from motorbench.grid import run_grid  # noqa: E402
from motorbench.runner import run_configs  # noqa: E402
from motorbench.scenario import load_scenario  # noqa: E402

from .test_cli import invoke, one_line_error  # noqa: E402
from .test_runner import plugin, read_series, write_config  # noqa: E402, F401 - plugin fixture


@pytest.fixture(scope="module")
def scheduler():
    """A running two-worker cluster on loopback, as a user's `dask-scheduler` + `dask-worker`s would be."""
    import dask

    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                           dashboard_address=None, silence_logs=50,
                                           scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"})
    try:
        yield cluster.scheduler_address
    finally:
        cluster.close()


def _quiet(**kwargs):
    kwargs.setdefault("progress", False)
    kwargs.setdefault("summary", False)
    kwargs.setdefault("plots", False)
    return run_configs(**kwargs)


def test_dask_gives_bit_identical_results_to_the_process_pool(tmp_path, scheduler):
    config = write_config(tmp_path, seeds=[0, 1])
    _quiet(configs=[config], out=tmp_path / "process", executor="process", workers=2)
    with_dask = _quiet(configs=[config], out=tmp_path / "dask", executor="dask", scheduler=scheduler)
    a, b = tmp_path / "process" / "tiny", tmp_path / "dask" / "tiny"
    assert (a / "metrics.csv").read_bytes() == (b / "metrics.csv").read_bytes()
    for name in sorted(os.listdir(a / "timeseries")):
        pd.testing.assert_frame_equal(read_series(a / "timeseries" / name), read_series(b / "timeseries" / name))
    manifest = json.loads((b / "manifest.json").read_text())
    # an existing cluster: its own workers
    assert manifest["executor"] == {"name": "dask", "workers": 2, "scheduler": scheduler}
    assert with_dask.executor == "dask" and with_dask.ok and with_dask.workers == 2


def test_executor_dask_starts_a_local_cluster_on_loopback_without_dashboard(tmp_path):
    with DaskExecutor(workers=1) as ex:
        info = ex.start().scheduler_info()
        assert ex._cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        assert all(address.startswith("tcp://127.0.0.1:") for address in info["workers"])
        assert [w["nthreads"] for w in info["workers"].values()] == [1]
        # no dashboard: the scheduler's HTTP endpoint (loopback, a free port) serves no /status page
        import urllib.error
        import urllib.request

        port = info["services"]["dashboard"]
        assert port != 8787
        with pytest.raises(urllib.error.HTTPError, match="404"):
            urllib.request.urlopen(f"http://127.0.0.1:{port}/status", timeout=5)
    assert ex._client is None and ex._cluster is None  # closed on leaving the block
    # through the runner: `motorbench run --executor dask --workers 1`
    config = write_config(tmp_path, controllers=[{"label": "LQI", "type": "lqi"}])
    _quiet(configs=[config], out=tmp_path / "process", executor="inline")
    _quiet(configs=[config], out=tmp_path / "dask", executor="dask", workers=1)
    a, b = tmp_path / "process" / "tiny", tmp_path / "dask" / "tiny"
    assert (a / "metrics.csv").read_bytes() == (b / "metrics.csv").read_bytes()
    assert json.loads((b / "manifest.json").read_text())["executor"] == {"name": "dask", "workers": 1}


def test_sweep_on_an_existing_scheduler_matches_the_process_pool(tmp_path, scheduler):
    scenario = load_scenario(write_config(tmp_path))
    grid = {"measurement_noise.speed_std": [0.0, 0.02]}
    common = {"scenario": scenario, "grid": grid, "progress": False, "summary": False, "plots": False}
    run_grid(out=tmp_path / "process", executor="process", workers=2, **common)
    result = run_grid(out=tmp_path / "dask", executor="dask", scheduler=scheduler, **common)
    a = (tmp_path / "process" / "tiny-sweep" / "sweep.csv").read_bytes()
    assert a == (tmp_path / "dask" / "tiny-sweep" / "sweep.csv").read_bytes()
    manifest = json.loads((result.folder / "manifest.json").read_text())
    assert manifest["executor"] == {"name": "dask", "workers": 2, "scheduler": scheduler}


def test_cli_run_on_a_scheduler_and_failures_as_outcomes(tmp_path, scheduler, plugin):  # noqa: F811
    config = write_config(tmp_path, controllers=[{"label": "LQI", "type": "lqi"},
                                                 {"label": "Bad", "type": f"{plugin}:FailingController"}])
    # workers of an existing cluster import plugins from their own installation (docs/cluster.md): put the
    # plugin folder on the workers' import path, as installing the plugin there would
    client = distributed.Client(scheduler)
    try:
        folder = str(tmp_path / "plugins")
        client.run(lambda: __import__("sys").path.insert(0, folder))
    finally:
        client.close()
    result = invoke("run", config, "--out", tmp_path / "out", "--executor", "dask", "--scheduler", scheduler,
                    "--no-plots", "--no-progress")
    assert result.exit_code == 1, result.output  # TaskFailed
    one_line_error(result, "1 of 2 task(s) failed", "Bad@seed0", "controller exploded at step 5")
    metrics = pd.read_csv(tmp_path / "out" / "tiny" / "metrics.csv")
    assert list(metrics["label"]) == ["LQI"]


def test_a_dying_worker_is_reported_and_the_other_tasks_finish(scheduler):
    with DaskExecutor(address=scheduler) as ex:
        assert ex.workers == 2
        (died,) = list(ex.map_unordered(os._exit, [3], describe=str))
    assert not died.ok and died.error.kind == "died" and "while running 3" in str(died.error)
    with DaskExecutor(address=scheduler) as ex:  # the cluster recovered: the nanny restarted the worker
        outcomes = sorted(ex.map_unordered(abs, [-1, -2, -3]), key=lambda o: o.index)
    assert [o.result for o in outcomes] == [1, 2, 3]


def test_then_adds_items_on_the_cluster(scheduler):
    with DaskExecutor(address=scheduler) as ex:
        outcomes = list(ex.map_unordered(abs, [-1, -2], then=lambda o: [o.result * -10] if o.result < 10 else []))
    assert sorted(o.result for o in outcomes) == [1, 2, 10, 20]
    assert sorted(o.index for o in outcomes) == [0, 1, 2, 3]


def test_closing_the_iterator_early_cancels_the_rest(scheduler):
    import time

    with DaskExecutor(address=scheduler) as ex:
        it = ex.map_unordered(time.sleep, [0.0] + [2.0] * 6)
        first = next(it)
        t0 = time.perf_counter()
        it.close()
        assert first.ok and time.perf_counter() - t0 < 1.5


def test_bad_options_are_one_line_errors(tmp_path, monkeypatch):
    with pytest.raises(ParameterError, match="--workers: not allowed with --scheduler"):
        make_executor("dask", workers=2, scheduler="tcp://127.0.0.1:8786")
    with pytest.raises(ParameterError, match="--workers: must be an integer >= 1"):
        DaskExecutor(workers=0)
    monkeypatch.setattr(DaskExecutor, "connect_timeout", 1.0)
    with pytest.raises(ParameterError, match=r"--scheduler: cannot connect to 'tcp://127.0.0.1:9'"):
        DaskExecutor(address="tcp://127.0.0.1:9").start()
    result = invoke("run", write_config(tmp_path), "--out", tmp_path / "r", "--executor", "dask",
                    "--scheduler", "tcp://127.0.0.1:9")
    assert result.exit_code == 2
    one_line_error(result, "--scheduler: cannot connect")
    assert not (tmp_path / "r" / "tiny").exists()
    monkeypatch.setattr(executors.importlib.util, "find_spec", lambda name: None)
    with pytest.raises(ParameterError, match=r"pip install 'motorbench\[dask\]'"):
        make_executor("dask")
