"""Wall time of the full reproduction with the command-line interface, into a temporary results folder.

Steps (each a fresh ``python -m motorbench.cli`` process, so the times include start-up and imports):
``run configs/*.yaml`` (every shipped config, default workers and plots), ``sweep-order`` (the default config),
``report`` of the results; separately the one-command ``reproduce``, cold (a new folder: every task runs and the
held-out refit is computed). Commands that do not exist in this version are reported as such.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bench_common import ROOT, load, shipped_configs

CLI = [sys.executable, "-m", "motorbench.cli"]


def _have(command: str) -> bool:
    r = subprocess.run([*CLI, command, "--help"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    return r.returncode == 0


def _timed(args: list[str]) -> dict[str, Any]:
    t0 = time.perf_counter()
    r = subprocess.run(args, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    tail = (r.stderr or r.stdout).strip().splitlines()[-3:]
    return {"wall": wall, "rc": r.returncode, "tail": tail, "load_after": load()[0]}


def bench_reproduction(repeats: int) -> dict[str, Any]:
    configs = [str(p.relative_to(ROOT)) for p in shipped_configs()]
    have = {c: _have(c) for c in ("run", "sweep-order", "report", "reproduce")}
    runs: list[dict[str, Any]] = []
    for _ in range(repeats):
        tmp = Path(tempfile.mkdtemp(prefix="motorbench-bench-"))
        try:
            steps: dict[str, Any] = {}
            if have["run"] and configs:
                steps["run"] = _timed([*CLI, "run", *configs, "--out", str(tmp / "results"), "--no-progress"])
                steps["run --no-plots"] = _timed([*CLI, "run", *configs, "--out", str(tmp / "noplots"),
                                                  "--no-progress", "--no-plots"])
            if have["sweep-order"]:
                steps["sweep-order"] = _timed([*CLI, "sweep-order", "--out", str(tmp / "results")])
            if have["report"]:
                steps["report"] = _timed([*CLI, "report", str(tmp / "results"), "--out", str(tmp / "report.md")])
                steps["checks"] = _checks(tmp / "results", tmp / "report.md")
            if have["reproduce"]:
                steps["reproduce"] = _timed([*CLI, "reproduce", "--out", str(tmp / "repro"), "--report",
                                             str(tmp / "repro-report.md")])
            runs.append(steps)
            print("  " + ", ".join(f"{k} {v['wall']:.1f} s (rc {v['rc']})" for k, v in steps.items() if "wall" in v),
                  flush=True)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    return {"configs": configs, "have": have, "runs": runs}


def _checks(results: Path, report: Path) -> dict[str, Any]:
    """Do the manifests keep the per-controller step-time statistics, and does the report show them?"""
    import json

    keys = {"median", "p99", "max", "real_time_factor"}
    manifests = []
    kept = 0
    for m in sorted(results.glob("*/manifest.json")):
        try:
            data = json.loads(m.read_text())
        except (OSError, ValueError):
            continue
        if "tasks" not in data or data.get("kind", "run") != "run":  # order sweeps and grids: other tables
            continue
        manifests.append(m)
        ctrls = data.get("controllers") or {}
        if ctrls and all(keys <= set((c.get("step_time") or {}).keys()) for c in ctrls.values()):
            kept += 1
    text = report.read_text() if report.exists() else ""
    return {"manifests": len(manifests), "manifests_with_step_time": kept,
            "report_has_timing": ("real-time factor" in text.lower()) or ("real_time_factor" in text),
            "report_exists": report.exists()}
