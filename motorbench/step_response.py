"""Step-response figures of a run: overshoot, rise time, settling time and steady-state error of one transition.

The references are Bezier transitions (76), not steps; the figures are those of the response to the largest one
(the first of equal size), over its window ``[start, next transition's start)`` (or the end of the run), on the
*true* output omega_1 (measurement noise would decide the settling band otherwise). With ``level`` the reference
before the transition and ``A = to - level`` its size, the normalised response is ``(y - level) / A`` and, as in
python-control's ``step_info`` on that response with ``yfinal = A``:

* ``step_overshoot`` [%]: ``100 max(0, max((y - level) / A) - 1)``;
* ``step_rise_time`` [s]: first time the normalised response reaches 0.9 minus first time it reaches 0.1;
* ``step_settling_time`` [s]: from the transition's start to the first sample after which the normalised response
  stays within 2 % of 1 for the rest of the window (NaN if it does not settle in the window);
* ``step_ss_error`` [rad/s]: mean of ``to - y`` over the last 10 % of the window.

Times are measured from the transition's start, so the rise and settling times include the transition's own
duration (``end - start``). All four are NaN when the reference has no transition or has further components
(ramps, sines, files: not a step test).
"""

from __future__ import annotations

import math

import numpy as np

from .signals import Reference

STEP_METRICS = ("step_overshoot", "step_rise_time", "step_settling_time", "step_ss_error")
SETTLING_BAND = 0.02
RISE_LIMITS = (0.1, 0.9)
STEADY_FRACTION = 0.1


def largest_transition(reference: Reference) -> tuple[float, float, float, float] | None:
    """(start, window end, level before, level after) of the largest transition; None without transitions.
    The window ends at the next transition's start (inf for the last one)."""
    level = float(reference.initial)
    best = None
    size = -1.0
    transitions = reference.transitions
    for j, tr in enumerate(transitions):
        step = abs(tr.to - level)
        if step > size:
            end = transitions[j + 1].start if j + 1 < len(transitions) else math.inf
            best, size = (tr.start, end, level, tr.to), step
        level = tr.to
    return best if best is not None and size > 0 else None


def step_figures(t: np.ndarray, y: np.ndarray, *, start: float, end: float, level: float,
                 target: float) -> dict[str, float]:
    """The four figures of one transition (module docstring) from the sampled response ``y(t)``."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    inside = (t >= start) & (t < end)
    nan = dict.fromkeys(STEP_METRICS, math.nan)
    if np.count_nonzero(inside) < 2:
        return nan
    tw, yw = t[inside] - start, y[inside]
    size = target - level
    yn = (yw - level) / size
    out = dict(nan)
    out["step_overshoot"] = 100.0 * max(0.0, float(np.max(yn)) - 1.0)
    lo, hi = np.flatnonzero(yn >= RISE_LIMITS[0]), np.flatnonzero(yn >= RISE_LIMITS[1])
    if lo.size and hi.size:
        out["step_rise_time"] = float(tw[hi[0]] - tw[lo[0]])
    outside = np.flatnonzero(np.abs(yn - 1.0) >= SETTLING_BAND)
    settled = 0 if outside.size == 0 else int(outside[-1]) + 1
    if settled < tw.size:
        out["step_settling_time"] = float(tw[settled])
    tail = max(1, int(round(STEADY_FRACTION * tw.size)))
    out["step_ss_error"] = float(np.mean(target - yw[-tail:]))
    return out


def step_response_metrics(t: np.ndarray, y: np.ndarray, reference: Reference) -> dict[str, float]:
    """The figures of the largest transition of ``reference`` (NaN without one)."""
    chosen = largest_transition(reference)
    if chosen is None or reference.components:
        return dict.fromkeys(STEP_METRICS, math.nan)
    start, end, level, target = chosen
    return step_figures(t, y, start=start, end=end, level=level, target=target)
