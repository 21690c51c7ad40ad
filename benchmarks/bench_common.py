"""Shared helpers of the benchmark suite: machine description, statistics, Markdown tables, scenarios.

Not a test module (pytest collects only ``tests/``); run the suite with ``python benchmarks/run.py``.
"""

from __future__ import annotations

import datetime as _dt
import glob
import importlib.metadata
import os
import platform
import subprocess
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"

PACKAGES = ("motorbench", "numpy", "scipy", "pandas", "piqp", "daqp", "osqp", "proxsuite", "clarabel", "quadprog")


def load() -> tuple[float, float, float]:
    return os.getloadavg()


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def git_revision() -> str:
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                             timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return f"{rev}{' (uncommitted changes in the checkout)' if dirty else ''}" if rev else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def machine() -> dict[str, object]:
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return {
        "date": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
        "host": platform.node(),
        "platform": platform.platform(),
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "python": sys.version.split()[0],
        "versions": versions,
        "git": git_revision(),
        "load_start": load(),
        "dual_kernel": dual_kernel(),
        "box_kernel": box_kernel(),
    }


def dual_kernel() -> str:
    """Whether the compiled exact step of the QP with rows (motorbench/dual_kernel.c: vertex, dual active set, KKT
    certificate) was loaded for the run: then every solver uses
    it unless the kernel refuses its data (a warning in the log); else the Python path."""
    from motorbench import dual_active_set

    if dual_active_set.KERNEL:
        return "the compiled kernel (motorbench/dual_kernel.c), loaded"
    return "the Python path: the kernel is not built or was ignored as stale (see the import warning)"


def box_kernel() -> str:
    """Whether the compiled box active set (motorbench/box_kernel.c) was loaded for the run: then every box-only
    TrackingQP with N <= 200 uses it unless the kernel refuses its data (a warning in the log); else the Python path."""
    from motorbench import qp

    if qp.KERNEL:
        return "the compiled kernel (motorbench/box_kernel.c), loaded"
    return "the Python path: the kernel is not built or was ignored as stale (see the import warning)"


def shipped_configs() -> list[Path]:
    """Every configs/*.yaml at the time of the run (sorted)."""
    return [Path(p) for p in sorted(glob.glob(str(CONFIGS / "*.yaml")))]


def pct(values: Sequence[float] | np.ndarray, q: float) -> float:
    a = np.asarray(values, dtype=float)
    return float(np.percentile(a, q)) if a.size else float("nan")


def med(values: Iterable[float]) -> float:
    a = np.asarray(list(values), dtype=float)
    a = a[np.isfinite(a)]
    return float(np.median(a)) if a.size else float("nan")


def us(seconds: float) -> str:
    """Seconds -> a short microsecond string."""
    if seconds is None or not np.isfinite(seconds):
        return "-"
    v = seconds * 1e6
    if v >= 1000:
        return f"{v:,.0f}"
    if v >= 100:
        return f"{v:.0f}"
    if v >= 10:
        return f"{v:.1f}"
    return f"{v:.2f}"


def sec(seconds: float) -> str:
    if seconds is None or not np.isfinite(seconds):
        return "-"
    return f"{seconds:.2f}" if seconds < 100 else f"{seconds:.0f}"


def sci(x: float) -> str:
    if x is None or not np.isfinite(x):
        return "-"
    return "0" if x == 0 else f"{x:.1e}"


def table(headers: Sequence[str], rows: Iterable[Sequence[object]]) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    for row in rows:
        lines.append("| " + " | ".join(str(c) for c in row) + " |")
    return "\n".join(lines)


def case_like(sampling_time: float, duration: float = 50.0) -> dict[str, object]:
    """A representative scenario (used when no configs exist): 0 -> 2.3 rad/s over [1, 5] s, composite load with
    AR(1), speed noise 0.015, LQI, PID, flat MPC of order 0 and 4 with N = 100."""
    return {
        "name": f"representative_ts{sampling_time:g}", "seed": 1, "sampling_time": sampling_time,
        "duration": duration,
        "reference": {"initial": 0.0, "transitions": [{"start": 1.0, "end": 5.0, "to": 2.3}]},
        "load_torque": {"kind": "composite", "ar1": {}},
        "measurement_noise": {"speed_std": 0.015},
        "controllers": [
            {"label": "LQI", "type": "lqi"}, {"label": "PID", "type": "pid"},
            {"label": "MPC_o", "type": "flat_mpc", "params": {"order": 0, "horizon": 100}},
            {"label": "MPC_p", "type": "flat_mpc", "params": {"order": 4, "horizon": 100}},
        ],
    }
