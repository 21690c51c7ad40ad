"""End-to-end wall times of whole commands (issue 14): what a user waits for, start-up and imports included.

Every row is a fresh process of the installed console script ``motorbench`` (``python -m motorbench.cli`` if the
script is not beside the interpreter) with ``PYTHONPATH`` set to this checkout, timed from the parent
(``time.perf_counter`` around ``subprocess.run``), into a new temporary results folder each time:

* ``motorbench --help``
* ``motorbench validate configs/case3.yaml``
* ``motorbench run configs/case3.yaml``: four controllers x 50 000 steps, default workers (all cores), plots on
* marginal cost per simulated step of MPC_p in Case III, plots on: ``motorbench run X --only MPC_p`` of
  configs/case3.yaml with ``duration`` 50 s (the config) and 10 s (a variant file extending it),
  (median long - median short) / (50 000 - 10 000 steps): the whole process's cost of one more step (closed loop,
  time series, CSV, figures) without its fixed cost
* ``motorbench reproduce`` (every shipped case and order-sweep config, the held-out check, the report; not with
  ``--quick``), cold and warm: cold into a new results folder (every task runs, the held-out refit is computed),
  then warm, the same command again into the same folder (every task resumed, the held-out result kept because its
  fingerprint is unchanged, every folder's figures kept (``pipeline.kept_figures``); the report written again)

The checkout's bytecode is compiled first (``compileall``), so that every process loads the package as a
``pip install`` leaves it; a checkout run with ``PYTHONDONTWRITEBYTECODE`` set would otherwise compile every module
again in every process (~0.1 CPU-s in the forkserver, on the critical path of each command).

Standalone: ``python benchmarks/bench_end_to_end.py [--repeats N] [--quick]`` prints the table; ``python
benchmarks/run.py`` puts it into docs/performance.md.
"""

from __future__ import annotations

import argparse
import compileall
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

from bench_common import ROOT, load, table  # noqa: E402

#: (row key, target in seconds) of issue 14.
TARGETS = {
    "help": 0.5,
    "validate": 1.0,
    "run": 4.0,
    "marginal": 15e-6,
    "reproduce": 30.0,
    "reproduce_warm": 30.0,
}
LONG_S, SHORT_S = 50.0, 10.0
STEPS_PER_S = 1000  # Case III: Ts = 1 ms


def command() -> list[str]:
    script = Path(sys.executable).with_name("motorbench")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "motorbench.cli"]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def timed(args: list[str], cwd: Path) -> dict[str, Any]:
    """One fresh process: wall time, exit code, the 1-min load average just before it."""
    before = load()[0]
    t0 = time.perf_counter()
    r = subprocess.run([*command(), *args], cwd=cwd, env=_env(), capture_output=True, text=True)
    wall = time.perf_counter() - t0
    tail = (r.stderr or r.stdout).strip().splitlines()[-2:]
    return {"wall": wall, "rc": r.returncode, "load_before": before, "tail": tail}


def _repeat(args_for: Any, repeats: int, cwd: Path) -> list[dict[str, Any]]:
    return [timed(args_for(i), cwd) for i in range(repeats)]


def compile_bytecode() -> None:
    """The package's bytecode, as ``pip install`` writes it (module docstring)."""
    if not compileall.compile_dir(str(ROOT / "motorbench"), quiet=1):
        raise RuntimeError(f"compileall failed on {ROOT / 'motorbench'}")


def bench_end_to_end(quick: bool, repeats: int) -> dict[str, Any]:
    compile_bytecode()
    tmp = Path(tempfile.mkdtemp(prefix="motorbench-e2e-"))
    case3 = str(ROOT / "configs" / "case3.yaml")
    short = tmp / "case3-short.yaml"
    short.write_text(f"extends: {case3}\nname: case3-short\nduration: {SHORT_S}\n")
    out: dict[str, Any] = {"command": " ".join(command()), "repeats": repeats}
    try:
        many = max(repeats, 3 if quick else 5)  # the short commands get a few more repeats
        out["help"] = _repeat(lambda i: ["--help"], many, tmp)
        out["validate"] = _repeat(lambda i: ["validate", case3], many, tmp)
        out["run"] = _repeat(lambda i: ["run", case3, "--out", str(tmp / f"run{i}"), "--no-progress"], repeats, tmp)
        out["long"] = _repeat(lambda i: ["run", case3, "--only", "MPC_p", "--out", str(tmp / f"long{i}"),
                                         "--no-progress"], repeats, tmp)
        out["short"] = _repeat(lambda i: ["run", str(short), "--only", "MPC_p", "--out", str(tmp / f"short{i}"),
                                          "--no-progress"], repeats, tmp)
        if not quick:
            args = ["reproduce", "--out", str(tmp / "repro"), "--report", str(tmp / "repro" / "report.md")]
            out["reproduce"] = [timed(args, tmp)]  # cold: a new folder
            out["reproduce_warm"] = [timed(args, tmp)]  # warm: the same command again, into the same folder
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


E2E_CHANGES = """What issue 14 changed around the controllers (each in its own module):

* **Start-up and figures on every worker** (`blas_threads.py`, `executors.warm_up`, `pipeline.py`): the
  command-line process uses one BLAS thread like the workers (it only builds and validates controllers: Case III
  validation 0.5-0.65 s with OpenBLAS's default threads on the loaded 2-core machine, 0.1 s with one); the
  process pool's forkserver, which imports numpy/scipy/pandas and the controllers (~0.7 s; and matplotlib, once
  for both workers, when the command draws), starts as soon as the command has checked `--executor`, while the
  configs are validated; `validate` imports neither pandas nor
  matplotlib; a run folder's figures are six plot jobs (responses, disturbance, inputs, tracking, limits, and
  radar/bars/seeds) drawn on both workers from the series in memory, instead of one job on one worker reading the
  staged CSVs back; each task formats its time-series CSV text in its worker (the same bytes), so the parent only
  writes it. Validation still builds each controller once in the parent (Case III's four: ~0.07 s with one BLAS
  thread) and the task builds it again in its worker: a built flat MPC holds a PIQP solver, which cannot be
  pickled to the worker, and checking without building would drop the checks only a controller's construction
  makes; the parent's build runs while the forkserver imports, and the first task waits for the forkserver, not
  for the validation (Case III: the forkserver's imports take ~0.85 CPU-s, the parent's imports and validation
  ~0.6; on the loaded machine the pool was ready 0.5-0.7 s before the forkserver could fork its workers). A folder
  whose every task is resumed by the same code keeps its figures (`pipeline.kept_figures`; a warm `run` of Case
  III 1.4 s).

* **Kalman gain schedule in closed form** (`estimation.kalman_gain_schedule`): every gain of the time-varying
  filter from `P(k|k-1) = P + Ab^k D0 (I + O_k D0)^-1 Ab'^k` around the Riccati solution, in blocks of batched
  products and solves, instead of a Python recursion until the gain freezes (Case III CPU: MPC_o 1.26 -> 0.06 s,
  MPC_p 0.46 -> 0.08 s). As accurate as the float64 recursion against an extended-precision one; the order sweep
  filters its records from the same schedule (`KalmanFilter.filter_record`, 1.1 -> 0.15-0.28 s per order).
* **No scipy.signal** (`filters.py`, bit for bit `lfilter`), scipy.stats imported only for multi-seed statistics:
  `validate` and `--help` import neither (nor matplotlib; `tests/test_imports.py`).
* **Time-series CSV** written by `timeseries.write_timeseries_csv`: the bytes `DataFrame.to_csv` writes, in
  pieces of bounded memory; the signal columns by `float_text.float_fields`, Python's `repr` of a whole array in
  numpy (the correctly rounded p-digit decimals in extended precision, the fewest digits that read back, `repr`
  itself for the ~0.5 % of values the rounding bound cannot decide): a Case III MPC_p series 0.49 CPU-s with
  pandas, 0.23 with `repr` per value, 0.16.
* **Process start and end** (`pool_start.py`, `quick_exit.py`): the console script starts the forkserver
  before importing Typer (its imports begin ~0.1-0.15 s sooner; the pipeline module, which every unit of work
  needs, is preloaded there instead of in each worker); the command's process and the forkserver end without the
  interpreter's teardown once their output is flushed: a caller reading the command's stdout/stderr to their end
  (as this benchmark does) waited 0.45-0.5 s after the last line (the parent's teardown, then the forkserver's,
  which held the pipes open), now 0.02-0.04 s.
* **Figures**: each panel draws the min/max envelope of its pixel columns (every sample in the insets), and each
  figure is laid out once and drawn once (pixel-identical PNGs; the six Case III figures' CPU 2.8 -> 2.2 s). Then
  (`plots._place_axes`) the time-series figures and the order sweep get their margins from the measured sizes of
  the texts outside their frames (tick labels from the locators and formatters, axis labels, titles, suptitle,
  legend), where constrained layout puts the axes (within 2 px, tested) without its measuring pass; their titles
  are not re-measured at draw time; an opaque PNG is written as RGB (its alpha channel is 255 everywhere) at zlib
  level 3 (`figure_files.PNG_COMPRESS_LEVEL`: the same pixels, about as many bytes, 45 % less encoding); each
  plot job is sent only the time-series columns its figures read. Case III's six figures, CPU in one process
  (minimum of 5): 1.77 -> 1.36 s, responses 0.85 -> 0.59 s; the 59 figures of `reproduce` 18.5 -> 13.1 s (minimum
  of 3). Most figures' pixels are unchanged; where the computed margins differ from constrained layout's by a
  fraction of a pixel, up to 0.1 % of the pixels differ (antialiased edges).
* **Memory guard** (`memory.py`): a task whose matrices or series would not fit is refused before any work.
* **`reproduce` without duplicate or serial work** (`pipeline.PlannedTask.identity`, `order_sweep.OrderTask.reuse`,
  `heldout.py`, `linear_loop.py`): the closed-loop order sweeps' p = 4 rows (sweep-order, sweep-order-forensic) are
  the same closed loops as case3's and case3-forensic's MPC_p tasks (the same `task_fingerprint` of the loop:
  resolved scenario, controller, seed), so each runs once and the row is taken from the task's output
  (`reused_from` in its record, the manifest and the summary; the row runs itself if that task fails); each
  split's T and reference are its first held-out job, in a worker, and the command's process no longer imports
  scipy.optimize (~0.45 CPU-s less before the first job); the forkserver preloads the held-out jobs' modules once
  (`pool_start.WORKER_MODULES`); a linear baseline's fit evaluation skips the list round trips and the DataFrame
  (case3 LQI 12.9 -> 9.7 ms); the report expands the fitted cells on tuples (1.1 -> 0.6 CPU-s). Both workers are
  busy 98 % of the pool's time (longest first, held-out jobs interleaved); heldout_values.csv and
  heldout_cells.csv byte-identical, every metric too (step times aside).

Every metric of every shipped config (`run --no-plots` / `sweep-order` of configs/*.yaml before and after,
metrics.csv and order_sweep*.csv compared): LQI and PID rows byte-identical; every paper and limit metric of the
flat MPCs within 4.8e-11 relative (largest: case1-paper-literal MPC_o mae_tau, a PIQP-solved bang-bang run;
otherwise <= 4.4e-12), the step-response metrics whose values are themselves round-off (an overshoot of 4.4e-14
rad/s, steady-state errors of 1e-15) within 6.6e-12 absolute. The golden tests pass unchanged."""


def _median(runs: list[dict[str, Any]]) -> float:
    return statistics.median(r["wall"] for r in runs)


def _walls(runs: list[dict[str, Any]]) -> str:
    return ", ".join(f"{r['wall']:.2f}" for r in runs)


def _ok(runs: list[dict[str, Any]]) -> bool:
    return all(r["rc"] == 0 for r in runs)


def rows(d: dict[str, Any]) -> list[tuple[str, str, float | None, float, bool]]:
    """(label, per-repeat walls, median, target, all exit codes 0) for each measured row."""
    labels = {
        "help": "`motorbench --help`",
        "validate": "`motorbench validate configs/case3.yaml`",
        "run": "`motorbench run configs/case3.yaml` (plots, all cores)",
        "reproduce": "`motorbench reproduce`, cold (new results folder: every task run, held-out refit computed)",
        "reproduce_warm": "`motorbench reproduce`, warm (the same command again: tasks resumed, held-out result "
                          "kept by its fingerprint, figures kept, report redone)",
    }
    out = []
    for key, label in labels.items():
        if key in d:
            out.append((label, _walls(d[key]), _median(d[key]), TARGETS[key], _ok(d[key])))
        if key == "run" and "long" in d and "short" in d:
            steps = (LONG_S - SHORT_S) * STEPS_PER_S
            marginal = (_median(d["long"]) - _median(d["short"])) / steps
            walls = f"{LONG_S:g} s: {_walls(d['long'])}; {SHORT_S:g} s: {_walls(d['short'])}"
            out.append(("marginal cost per simulated step, MPC_p Case III with plots (`run --only MPC_p`, "
                        f"{LONG_S:g} s minus {SHORT_S:g} s)", walls, marginal, TARGETS["marginal"],
                        _ok(d["long"]) and _ok(d["short"])))
    return out


def _fmt(value: float, target: float) -> str:
    return f"{value * 1e6:.1f} us" if target < 1e-3 else f"{value:.2f} s"


def render_end_to_end(d: dict[str, Any], w: Any, targets: list[list[str]]) -> None:
    e = d["end_to_end"]
    w("## End-to-end commands")
    w("")
    script = Path(e["command"]).name
    w(f"Fresh processes of `{script}` with this checkout on PYTHONPATH, wall time from the parent, a new "
      "temporary results folder each time (nothing resumed; except the warm `reproduce`, the same command again "
      "into the cold run's folder); `benchmarks/bench_end_to_end.py` says exactly what "
      "each row runs. The marginal cost per step is the difference of the medians of a 50 s and a 10 s Case III run "
      "of MPC_p alone (both with plots) over the 40 000 steps between them.")
    w("")
    body = []
    for label, walls, median, target, ok in rows(e):
        met = median is not None and median <= target and ok
        verdict = ("**met**" if met else "**missed**") + ("" if ok else " (exit != 0)")
        body.append([label, walls, _fmt(median, target) if median is not None else "n/a",
                     f"<= {_fmt(target, target)}", verdict])
        targets.append([f"{label} <= {_fmt(target, target)}", _fmt(median, target) if median is not None else "n/a",
                        "**met**" if met else "**missed**"])
    w(table(["command", "wall per repeat [s]", "median", "target", "verdict"], body))
    w("")
    w(E2E_CHANGES)
    w("")
    keys = ("help", "validate", "run", "long", "short", "reproduce", "reproduce_warm")
    loads = [r["load_before"] for key in keys for r in e.get(key, [])]
    if loads:
        w(f"1-min load average before the commands: {min(loads):.2f} .. {max(loads):.2f}.")
        w("")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one repeat of the runs, no reproduce")
    ap.add_argument("--repeats", type=int, default=None, help="repeats of each run (default 3, quick 1)")
    args = ap.parse_args(argv)
    repeats = args.repeats or (1 if args.quick else 3)
    data = {"end_to_end": bench_end_to_end(args.quick, repeats)}
    lines: list[str] = []
    render_end_to_end(data, lines.append, [])
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
