"""The command line through Typer's CliRunner: layout, exit codes, one-line errors, delegation."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import types
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from motorbench import __version__, cli, quick_exit
from motorbench.cli import app
from motorbench.options import parse_grid, parse_overrides

from .test_runner import default_controllers, manifest_of, plugin, write_config  # noqa: F401 - plugin fixture

runner = CliRunner()


def invoke(*args: str):
    return runner.invoke(app, [str(a) for a in args])


def one_line_error(result, *fragments: str) -> str:
    """The result's stderr is exactly one line 'error: ...' containing the fragments, and no traceback."""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: "), lines[0]
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    assert "Traceback" not in result.output
    return lines[0]


def test_version():
    result = invoke("--version")
    assert result.exit_code == 0
    assert result.stdout.strip() == f"motorbench {__version__}"


def test_run_writes_the_documented_layout(tmp_path):
    config = write_config(tmp_path)
    out = tmp_path / "results"
    result = invoke("run", config, "--out", out, "--workers", "2")
    assert result.exit_code == 0, result.output
    folder = out / "tiny"
    labels = [c["label"] for c in default_controllers()]
    assert sorted(p.name for p in folder.iterdir()) == [
        "config.yaml",
        "manifest.json",
        "metrics.csv",
        "plots",
        "tasks",
        "timeseries",
    ]
    assert sorted(p.name for p in (folder / "timeseries").iterdir()) == sorted(f"{lb}.csv" for lb in labels)
    assert sorted(p.name for p in (folder / "tasks").iterdir()) == sorted(f"{lb}@seed0.json" for lb in labels)
    pngs = sorted(p.name for p in (folder / "plots").iterdir())
    assert {"responses.png", "tracking.png", "inputs.png"} <= set(pngs)
    manifest = manifest_of(folder)
    assert sorted(manifest["files"]["plots"]) == sorted(f"plots/{p}" for p in pngs)
    assert manifest["plots_error"] is None and manifest["status"] == "ok"
    assert isinstance(manifest["command"], list)
    metrics = pd.read_csv(folder / "metrics.csv")
    assert list(metrics.columns[:12]) == [
        "label",
        "type",
        "seed",
        "nrmse",
        "iae",
        "itae",
        "u_l2",
        "du_l2",
        "rmse_tau",
        "mae_tau",
        "emax_tau",
        "std_tau",
    ]
    assert list(metrics["label"]) == labels
    # the summary table on stdout
    for word in ("folder", "task", "NRMSE", "ITAE", "status", *labels):
        assert word in result.stdout
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no staging or temporary folders left


def test_several_seeds_name_the_time_series_by_seed(tmp_path):
    config = write_config(tmp_path, controllers=[{"label": "LQI", "type": "lqi"}])
    out = tmp_path / "results"
    result = invoke("run", config, "--out", out, "--seeds", "3-4", "--no-plots", "--executor", "inline")
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in (out / "tiny" / "timeseries").iterdir()) == [
        "LQI@seed3.csv",
        "LQI@seed4.csv",
    ]
    result = invoke("run", config, "--out", out, "--seeds", "3-4", "--no-plots", "--only", "LQI")
    assert result.exit_code == 0 and "resumed" in result.stdout


def test_failing_task_exits_1_and_keeps_the_others(tmp_path, plugin):  # noqa: F811
    config = write_config(
        tmp_path,
        controllers=[
            {"label": "LQI", "type": "lqi"},
            {"label": "Bad", "type": f"{plugin}:FailingController"},
        ],
    )
    out = tmp_path / "results"
    result = invoke("run", config, "--out", out, "--no-plots", "--workers", "2")
    assert result.exit_code == 1
    one_line_error(
        result, "1 of 2 task(s) failed", "Bad@seed0", "controller exploded at step 5", "manifest.json"
    )
    assert "FAILED" in result.stdout
    assert list(pd.read_csv(out / "tiny" / "metrics.csv")["label"]) == ["LQI"]


def test_dying_worker_via_the_cli(tmp_path, plugin):  # noqa: F811
    config = write_config(
        tmp_path,
        controllers=[
            {"label": "Crash", "type": f"{plugin}:DyingController"},
            {"label": "PID", "type": "pid"},
        ],
    )
    out = tmp_path / "results"
    result = invoke("run", config, "--out", out, "--no-plots", "--workers", "2")
    assert result.exit_code == 1
    one_line_error(result, "worker process died (exit code -11", "while running tiny/Crash@seed0")
    tasks = {t["key"]: t["status"] for t in manifest_of(out / "tiny")["tasks"]}
    assert tasks == {"Crash@seed0": "failed", "PID@seed0": "ok"}


BAD_CONFIGS = {
    "unknown_key": (
        "name: x\nsampling_time: 0.01\nduration: 1.0\nsamplingtime: 2\n"
        "controllers: [{label: A, type: lqi}]\n",
        "samplingtime",
        "unknown key",
    ),
    "malformed": ("name: x\ncontrollers: [\n", "malformed YAML", "line"),
    "duplicate_labels": (
        "name: x\nsampling_time: 0.01\nduration: 1.0\ncontrollers:\n"
        "  - {label: A, type: lqi}\n  - {label: A, type: pid}\n",
        "controllers[1].label",
        "duplicate label",
    ),
    "bad_param": (
        "name: x\nsampling_time: 0.01\nduration: 1.0\ncontrollers:\n"
        "  - {label: A, type: lqi, params: {q_sped: 1}}\n",
        "controllers[0].params",
        "q_sped",
    ),
    "unknown_type": (
        "name: x\nsampling_time: 0.01\nduration: 1.0\ncontrollers:\n  - {label: A, type: nosuch}\n",
        "controllers[0].type",
        "unknown controller type",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_CONFIGS))
def test_bad_configs_exit_2_with_one_line_and_write_nothing(tmp_path, case):
    text, *fragments = BAD_CONFIGS[case]
    good = write_config(tmp_path, "good")
    bad = tmp_path / f"{case}.yaml"
    bad.write_text(text)
    out = tmp_path / "results"
    result = invoke("run", good, bad, "--out", out)
    assert result.exit_code == 2, result.output
    one_line_error(result, f"{bad}: ", *fragments)
    assert not out.exists()
    result = invoke("validate", good, bad)
    assert result.exit_code == 2
    one_line_error(result, str(bad), *fragments)
    assert result.stdout.strip() == f"ok: {good} ({len(default_controllers())} controllers, 200 steps)"


def test_missing_config_file(tmp_path):
    out = tmp_path / "results"
    result = invoke("run", tmp_path / "nope.yaml", "--out", out)
    assert result.exit_code == 2
    one_line_error(result, f"{tmp_path / 'nope.yaml'}: file not found")
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (["run", "{cfg}", "--workers", "0"], ["--workers: must be an integer >= 1", "'0'"]),
        (["run", "{cfg}", "--workers", "x"], ["--workers: must be an integer >= 1", "'x'"]),
        (["run", "{cfg}", "--seeds", "x"], ["--seeds: must be", "'x'"]),
        (["run", "{cfg}", "--seeds", "3-1"], ["--seeds: range '3-1' is empty"]),
        (["run", "{cfg}", "--executor", "threads"], ["--executor: must be one of"]),
        (["run", "{cfg}", "--scheduler", "tcp://x:1"], ["--scheduler: only allowed with --executor dask"]),
        (["run", "{cfg}", "--only", "Nobody"], ["--only: unknown controller label 'Nobody'"]),
        (["sweep-order", "{cfg}", "--orders", "3-1"], ["--orders: range '3-1' is empty"]),
        (["sweep-order", "{cfg}", "--orders", "a"], ["--orders: must be"]),
        (["sweep", "{cfg}", "--set", "novalue"], ["--set: must be KEY=V1,V2"]),
        (["sweep", "{cfg}", "--set", "a=1", "--workers", "-1"], ["--workers"]),
    ],
)
def test_bad_options_exit_2_with_one_line(tmp_path, args, fragments):
    config = write_config(tmp_path)
    out = tmp_path / "results"
    result = invoke(*[a.replace("{cfg}", str(config)) for a in args], "--out", out)
    assert result.exit_code == 2, result.output
    one_line_error(result, *fragments)
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["run", "--bogus"], "No such option: --bogus"),
        (["run"], "Missing argument"),
        (["nosuch"], "No such command 'nosuch'"),
        (["run", "x.yaml", "--out"], "'--out' requires an argument"),
    ],
)
def test_usage_errors_are_one_line_too(args, fragment):
    result = invoke(*args)
    assert result.exit_code == 2
    one_line_error(result, fragment)


def test_no_arguments_shows_the_help():
    result = invoke()
    assert result.exit_code == 0
    assert "Usage" in result.output and "sweep-order" in result.output


def test_dask_executor_gives_a_clear_error_until_it_exists(tmp_path):
    from motorbench.executors import available_executors

    if "dask" in available_executors():
        pytest.skip("the Dask executor exists")
    result = invoke("run", write_config(tmp_path), "--out", tmp_path / "r", "--executor", "dask")
    assert result.exit_code == 2
    one_line_error(result, "--executor: 'dask' is not available")


def test_validate_ok(tmp_path):
    a = write_config(tmp_path, "a")
    b = write_config(tmp_path, "b", controllers=[{"label": "LQI", "type": "lqi"}], duration=1.0)
    result = invoke("validate", a, b)
    assert result.exit_code == 0, result.output
    assert result.stdout.splitlines() == [
        f"ok: {a} ({len(default_controllers())} controllers, 200 steps)",
        f"ok: {b} (1 controllers, 100 steps)",
    ]


def test_controllers_lists_the_registry():
    result = invoke("controllers")
    assert result.exit_code == 0
    for name in ("lqi", "pid", "builtin"):
        assert name in result.stdout
    assert "u(k)" in result.stdout  # descriptions: the first docstring lines


def _fake_module(monkeypatch, name: str, attr: str):
    calls = []
    module = types.ModuleType(name)
    setattr(module, attr, lambda **kwargs: calls.append(kwargs))
    monkeypatch.setitem(sys.modules, name, module)
    return calls


def test_sweep_order_delegates(tmp_path, monkeypatch):
    calls = _fake_module(monkeypatch, "motorbench.order_sweep", "run_order_sweep")
    config = write_config(tmp_path)
    result = invoke("sweep-order", config, "--orders", "0-3", "--out", tmp_path / "r")
    assert result.exit_code == 0, result.output
    (call,) = calls
    assert call["orders"] == [0, 1, 2, 3] and call["out"] == tmp_path / "r" and call["progress"] is True
    assert call["scenario"].name == "tiny"
    result = invoke("sweep-order", config)
    assert calls[-1]["orders"] == [0, 1, 2, 3, 4, 5]  # the config's order_sweep.orders
    assert calls[-1]["out"] == Path("results")


def test_sweep_order_default_config_is_found_from_any_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    shipped = Path(cli.__file__).resolve().parent.parent / "configs" / "sweep-order.yaml"
    assert cli._resolve_config(cli.DEFAULT_SWEEP_CONFIG) == shipped  # the shipped config (tests/test_examples.py)
    (tmp_path / "configs").mkdir()
    (tmp_path / "configs" / "sweep-order.yaml").write_text("")
    assert cli._resolve_config(cli.DEFAULT_SWEEP_CONFIG) == cli.DEFAULT_SWEEP_CONFIG  # the current directory first


def test_missing_delegates_fail_clearly(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "motorbench.grid", None)  # import fails
    result = invoke("sweep", write_config(tmp_path), "--set", "seed=1,2", "--out", tmp_path / "r")
    assert result.exit_code == 1
    one_line_error(result, "motorbench sweep is not available")
    monkeypatch.setitem(sys.modules, "motorbench.report", types.ModuleType("motorbench.report"))
    out = tmp_path / "r"
    invoke("run", write_config(tmp_path), "--out", out, "--no-plots", "--only", "LQI")
    result = invoke("report", out)
    assert result.exit_code == 1
    one_line_error(result, "motorbench report is not available", "write_report")


def test_sweep_and_report_delegate(tmp_path, monkeypatch):
    grid_calls = _fake_module(monkeypatch, "motorbench.grid", "run_grid")
    config = write_config(tmp_path)
    result = invoke(
        "sweep",
        config,
        "--set",
        "controllers.PID.params.kp=1,2.5",
        "--set",
        "x=[1,2],{a: b}",
        "--workers",
        "2",
        "--out",
        tmp_path / "r",
    )
    assert result.exit_code == 0, result.output
    (call,) = grid_calls
    assert call["grid"] == {"controllers.PID.params.kp": [1, 2.5], "x": [[1, 2], {"a": "b"}]}
    assert call["workers"] == 2 and call["scenario"].name == "tiny"

    report_calls = _fake_module(monkeypatch, "motorbench.report", "write_report")
    out = tmp_path / "res"
    assert (
        invoke(
            "run",
            write_config(tmp_path, "a"),
            write_config(tmp_path, "b"),
            "--out",
            out,
            "--no-plots",
            "--only",
            "LQI",
        ).exit_code
        == 0
    )
    result = invoke("report", out, "--out", tmp_path / "report.md")
    assert result.exit_code == 0, result.output
    assert report_calls[-1] == {"results": [out / "a", out / "b"], "out": tmp_path / "report.md"}
    result = invoke("report", out / "b")
    assert report_calls[-1]["results"] == [out / "b"]
    assert report_calls[-1]["out"] == Path("results") / "report.md"
    result = invoke("report", tmp_path / "nothing")
    assert result.exit_code == 2
    one_line_error(result, "not a results folder")


def test_console_script_exit_codes(tmp_path):
    """The real entry point in a fresh process: exit code 2 and a one-line stderr for a bad config."""
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nsampling_time: -1\nduration: 1\ncontrollers: [{label: A, type: lqi}]\n")
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join(
            filter(None, [str(Path(cli.__file__).parent.parent), os.environ.get("PYTHONPATH")])
        ),
    }
    done = subprocess.run(
        [
            sys.executable,
            "-c",
            "from motorbench.cli import app; app()",
            "run",
            str(bad),
            "--out",
            str(tmp_path / "r"),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        f"error: {bad}: sampling_time: must be a number > 0 (seconds), got -1"
    ]
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("command", ["run", "validate", "sweep", "sweep-order", "report", "reproduce"])
def test_every_help_shows_an_example(command):
    result = invoke(command, "--help")
    assert result.exit_code == 0
    assert f"Example: motorbench {command}" in " ".join(result.output.split())


@pytest.mark.parametrize("command", ["run", "sweep", "sweep-order"])
def test_commands_that_write_results_share_their_options(command):
    text = " ".join(invoke(command, "--help").output.split())
    for option in ("--out", "--workers", "--executor", "--scheduler", "--seeds", "--set", "--force", "--plots",
                   "--no-plots", "--progress", "--no-progress"):
        assert option in text, (command, option)


def test_run_and_validate_take_set(tmp_path):
    config = write_config(tmp_path, controllers=[{"label": "LQI", "type": "lqi"}])
    result = invoke("validate", config, "--set", "duration=1.0")
    assert result.exit_code == 0 and "100 steps" in result.stdout
    result = invoke("validate", config, "--set", "duration=-1")
    assert result.exit_code == 2
    one_line_error(result, "--set duration=-1:", "duration")
    result = invoke("run", config, "--set", "duration=1,2", "--out", tmp_path / "r")
    assert result.exit_code == 2
    one_line_error(result, "--set duration: one value per key here", "motorbench sweep")
    out = tmp_path / "r"
    result = invoke("run", config, "--set", "duration=1.5", "--set", "name=short", "--out", out, "--no-plots")
    assert result.exit_code == 0, result.output
    assert len(pd.read_csv(out / "short" / "timeseries" / "LQI.csv")) == 150


def test_report_prints_what_it_wrote(tmp_path):
    out = tmp_path / "r"
    invoke("run", write_config(tmp_path, controllers=[{"label": "LQI", "type": "lqi"}]), "--out", out, "--no-plots")
    result = invoke("report", out, "--out", tmp_path / "rep.md")
    assert result.exit_code == 0, result.output
    assert result.stdout.strip() == (f"wrote {tmp_path / 'rep.md'} (+ rep.csv, rep.tex, rep-tables/: one .tex per "
                                     "table and main.tex) from 1 folder(s)")


def test_sweep_order_resumes_takes_seeds_and_prints_its_table(tmp_path):
    config = write_config(tmp_path, controllers=[{"label": "MPC_p", "type": "flat_mpc", "params": {"horizon": 5}}],
                          duration=1.0, order_sweep={"orders": [0, 1]})
    out = tmp_path / "r"
    first = invoke("sweep-order", config, "--out", out, "--seeds", "2", "--no-plots", "--executor", "inline")
    assert first.exit_code == 0, first.output
    assert "estimate-p1@seed1" in first.stdout and "RMSE_tau" in first.stdout
    table = pd.read_csv(out / "tiny-order-sweep" / "order_sweep.csv")
    assert list(table.columns[:2]) == ["seed", "order"] and len(table) == 4
    again = invoke("sweep-order", config, "--out", out, "--seeds", "2", "--executor", "inline")
    assert again.exit_code == 0, again.output
    assert again.stdout.count("(resumed)") == 8  # 2 orders x 2 seeds x (Table 1, closed loop)
    assert (out / "tiny-order-sweep" / "plots" / "order_sweep.png").is_file()
    assert (out / "tiny-order-sweep" / "order_sweep.csv").read_bytes() == table.to_csv(
        index=False, lineterminator="\n").encode()


def test_set_values_in_exponent_notation_are_numbers():
    grid = parse_grid(["controllers.MPC_p.params.qy=1e4,1.0e4,-2.5E-3", "seed=1,2"])
    assert grid == {"controllers.MPC_p.params.qy": [1e4, 1e4, -2.5e-3], "seed": [1, 2]}
    assert all(type(v) is float for v in grid["controllers.MPC_p.params.qy"])


def test_schema_command_writes_a_json_schema(tmp_path):
    out = tmp_path / "s.json"
    result = invoke("schema", "--out", out, "--no-plugins")
    assert result.exit_code == 0, result.output
    schema = json.loads(out.read_text(encoding="utf-8"))
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    assert "FlatMPCParams" in schema["$defs"]
    printed = invoke("schema", "--no-plugins")
    assert json.loads(printed.stdout) == schema
    result = invoke("schema", "--out", tmp_path / "missing" / "s.json")
    assert result.exit_code == 1
    one_line_error(result, "cannot write the schema")


def test_set_of_run_reads_exponent_notation_too():
    assert parse_overrides(["controllers.MPC_p.params.qy=1e4"]) == {"controllers.MPC_p.params.qy": 1e4}


def test_sweep_order_set_and_sweep_only(tmp_path):
    config = write_config(tmp_path, controllers=[{"label": "MPC_p", "type": "flat_mpc", "params": {"horizon": 5}},
                                                 {"label": "LQI", "type": "lqi"}],
                          duration=1.0, order_sweep={"orders": [0, 1]})
    out = tmp_path / "r"
    result = invoke("sweep-order", config, "--out", out, "--set", "order_sweep.closed_loop=false", "--no-plots",
                    "--executor", "inline")
    assert result.exit_code == 0, result.output
    manifest = json.loads((out / "tiny-order-sweep" / "manifest.json").read_text())
    assert [t["table"] for t in manifest["tasks"]] == ["estimate", "estimate"]
    assert not (out / "tiny-order-sweep" / "order_sweep_closed_loop.csv").exists()
    result = invoke("sweep", config, "--set", "seed=1,2", "--only", "LQI", "--out", out, "--no-plots",
                    "--no-progress", "--executor", "inline")
    assert result.exit_code == 0, result.output
    assert set(pd.read_csv(out / "tiny-sweep" / "sweep.csv")["label"]) == {"LQI"}
    result = invoke("sweep", config, "--set", "seed=1,2", "--only", "nope", "--out", out)
    assert result.exit_code == 2
    one_line_error(result, "--only: unknown controller label 'nope'")


def test_console_script_output_is_complete_and_only_its_own_command_line_skips_the_teardown(tmp_path):
    """A fresh process of the entry point ends without the interpreter's teardown, yet with its exit code and
    every line of its output (stdout a pipe); the commands run in this process (CliRunner passes arguments) leave
    the exit handler unarmed, so pytest's own exit is untouched."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        filter(None, [str(Path(cli.__file__).parent.parent), os.environ.get("PYTHONPATH")]))}
    # an exit handler registered before motorbench's runs after it: it prints only if the teardown is not skipped
    script = "import atexit; atexit.register(print, 'teardown ran'); from motorbench.cli import app; app()"
    done = subprocess.run([sys.executable, "-c", script, "controllers"],
                          capture_output=True, text=True, env=env, timeout=60)
    assert done.returncode == 0, done.stderr
    assert "teardown ran" not in done.stdout
    assert done.stdout == invoke("controllers").stdout
    assert quick_exit.armed() is None


@pytest.mark.parametrize(("argv", "expected"), [
    (["run", "c.yaml"], [("process", True)]),
    (["run", "c.yaml", "--no-plots"], [("process", False)]),
    (["reproduce", "--no-plots", "--plots", "--executor=process"], [("process", True)]),
    (["sweep-order", "c.yaml", "--executor", "process", "--no-plots"], [("process", False)]),
    (["run", "c.yaml", "--executor", "inline"], []),
    (["run", "c.yaml", "--executor=dask"], []),
    (["run", "--help"], []),
    (["validate", "c.yaml"], []),
    (["--version"], []),
    ([], []),
])
def test_the_forkserver_starts_before_parsing_only_for_commands_that_use_it(monkeypatch, argv, expected):
    from motorbench import pool_start

    calls: list[tuple[str, bool]] = []
    preloaded: list[tuple[str, ...]] = []

    def warm_up(name, *, figures=False, modules=()):
        calls.append((name, figures))
        preloaded.append(tuple(modules))

    monkeypatch.setattr(pool_start, "warm_up", warm_up)
    pool_start.warm_up_for(argv)
    assert calls == expected
    # reproduce's workers also get the held-out jobs' modules from the forkserver (imported there once)
    assert preloaded == [("motorbench.shared_pool", "motorbench.heldout") if argv[0] == "reproduce" else ()
                         for _ in expected]


def test_console_script_runs_on_the_process_pool(tmp_path):
    """The installed entry point's own script (``motorbench``, run as ``__main__``: ``entry.main``) starts the
    forkserver before importing Typer; its workers import that script again as ``__mp_main__`` with the parent's
    ``sys.argv`` and must not start a server of their own (they would die bootstrapping): every task runs, figures
    included."""
    script = tmp_path / "bin" / "motorbench"
    script.parent.mkdir()
    script.write_text("import sys\nfrom motorbench.entry import main\n"
                      "if __name__ == '__main__':\n    sys.exit(main())\n")
    config = write_config(tmp_path)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        filter(None, [str(Path(cli.__file__).parent.parent), os.environ.get("PYTHONPATH")]))}
    done = subprocess.run([sys.executable, str(script), "run", str(config), "--out", str(tmp_path / "r"),
                           "--workers", "2", "--no-progress"], capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    manifest = json.loads((tmp_path / "r" / "tiny" / "manifest.json").read_text())
    assert manifest["status"] == "ok" and manifest["plots_error"] is None and manifest["files"]["plots"]
    assert all(t["status"] == "ok" for t in manifest["tasks"])
