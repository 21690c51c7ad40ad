"""Memory a scenario's tasks need, estimated before any work, and the guard that refuses what cannot fit.

One task (one controller of a scenario for one seed, in one process) holds at its peak:

* the time series and the closed loop's per-sample arrays: ``SERIES_BYTES_PER_STEP`` bytes per sample (the
  signals, the loop's arrays and the Python lists it steps through, the DataFrame, the metrics' temporaries, the
  CSV chunk being formatted; measured 380 B per sample for the LQI); after the loop, a run task formats the CSV
  text of a series of up to ``closed_loop.CSV_IN_TASK_MAX_ROWS`` samples whole and pickles it for the parent
  (about 190 B per sample twice, beside the DataFrame's 80 B: within the same bound);
* for a flat MPC of horizon N and order p (n = p + 3 states): the condensed QP's N x N matrices
  (``QP_MATRICES`` of them at the peak of the construction: prediction, Hessian and its Cholesky factor and
  inverses, the plan gains, PIQP's copy and factorisation, the temporaries), the exact active set's run factors
  (about N^3 / 3 floats when N <= 200, cached) and the Kalman gain schedule,
  n (n + 2) + 2 n^2 floats per sample while it is built (an upper bound: a schedule stops where the gain freezes).

The estimate is an upper bound of the peak RSS growth to within a factor of about two
(``tests/test_memory.py`` measures it); :func:`check_memory` compares it with the memory the machine has
available (``MemAvailable`` of /proc/meminfo, else the free physical pages) and raises a one-line
``ConfigError`` naming the file, the key that drives the estimate and the estimated size.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

from .errors import ConfigError
from .scenario import Scenario

__all__ = ["MemoryEstimate", "available_memory", "check_memory", "estimate_task_memory", "format_bytes"]

FLOAT = 8
#: Peak bytes per sample of one closed-loop task besides the controller (measured 380 B for the LQI, rounded up).
SERIES_BYTES_PER_STEP = 600
#: N x N float64 matrices alive at the peak of a flat MPC's construction (measured 27 at N = 400; 16.5 since the
#: box active set keeps two triangular factors instead of its tail matrices; kept as a bound with margin).
QP_MATRICES = 32
#: The active-set run factors are cached only up to this horizon (``qp._TAIL_CACHE_MAX_N``).
TAIL_CACHE_MAX_N = 200
#: Fixed overhead of a task besides the imports (work buffers, PIQP, small matrices).
BASE_BYTES = 16 * 2**20


@dataclass(frozen=True)
class MemoryEstimate:
    """Peak bytes of one task, split by cause; ``key`` is the config key that drives the largest part and
    ``what`` says so, with ``{size}`` for the estimate."""

    label: str
    series: int
    controller: int
    key: str
    what: str

    @property
    def total(self) -> int:
        return BASE_BYTES + self.series + self.controller


def format_bytes(n: float) -> str:
    """1536 -> '1.5 KiB'; binary prefixes up to EiB."""
    units = ("B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB")
    value = float(n)
    for unit in units:
        if abs(value) < 1024.0 or unit == units[-1]:
            return f"{value:.0f} {unit}" if unit == "B" else f"{value:.1f} {unit}"
        value /= 1024.0
    raise AssertionError("unreachable")


def _int_param(params: dict, name: str, default: int) -> int:
    value = params.get(name, default)
    return value if isinstance(value, int) and not isinstance(value, bool) and value >= 0 else default


def estimate_task_memory(scenario: Scenario, label: str) -> MemoryEstimate:
    """The peak memory of one task of ``scenario`` running controller ``label`` (see the module docstring)."""
    index = scenario.labels.index(label)
    spec = scenario.controllers[index]
    n_steps = scenario.n_steps
    series = SERIES_BYTES_PER_STEP * n_steps
    controller, key = 0, "duration"
    what = (f"{scenario.duration:g} s at sampling_time {scenario.sampling_time:g} s ({n_steps:g} samples) "
            "needs about {size} of memory for the time series")
    if spec.type == "flat_mpc":
        params = spec.params_dict()
        N = _int_param(params, "horizon", 100)
        nx = _int_param(params, "order", 4) + 3
        matrices = QP_MATRICES * N * N * FLOAT + (N**3 // 3 * FLOAT if N <= TAIL_CACHE_MAX_N else 0)
        schedule = 0 if params.get("kalman") == "steady_state" else (nx * (nx + 2) + 2 * nx * nx) * FLOAT * n_steps
        controller = matrices + schedule
        if matrices >= series + schedule:
            key = f"controllers[{index}].params.horizon"
            what = f"{N} needs about {{size}} of memory for the MPC's N x N matrices"
        elif schedule > 0:
            what += " and the Kalman gain schedule"
    return MemoryEstimate(label=label, series=series, controller=controller, key=key, what=what)


def available_memory() -> int | None:
    """Bytes of memory available to a new process now, or None where the platform does not say."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def check_memory(scenario: Scenario, labels: Sequence[str] | None = None, *, available: int | None = None) -> None:
    """Raise ``ConfigError`` (file, key, estimated size) if one task of the scenario would not fit in memory.

    ``available`` defaults to :func:`available_memory`; when that is unknown nothing is checked.
    """
    limit = available_memory() if available is None else int(available)
    if limit is None:
        return
    for label in labels if labels is not None else scenario.labels:
        est = estimate_task_memory(scenario, label)
        if est.total > limit:
            raise ConfigError(
                f"{est.what.format(size=format_bytes(est.total))} (controller {label!r}), more than the "
                f"{format_bytes(limit)} available; use a smaller value",
                file=scenario.source,
                key=est.key,
            )
