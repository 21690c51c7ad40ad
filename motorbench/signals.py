"""Exogenous signals: Bezier speed references (76)-(77), load torque (85)-(88), measurement noise (89).

Randomness: every noise source draws from its own numpy Generator, derived from the scenario seed and the source's
name (``noise_stream``). The realisation therefore depends only on (seed, source), never on which controllers run,
in which order, or in how many processes; every controller of a scenario sees the same noise.
"""

from __future__ import annotations

import math
import os
import zlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .errors import ParameterError
from .filters import first_order_lfilter
from .plant import check_nonnegative, check_positive

# --- Reference (76)-(77) -------------------------------------------------------------------------------------------

_BINOMIAL_10 = [math.comb(10, j) for j in range(11)]


def bezier(x: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bezier transition (77), standard form (docs/model.md, errata), and its first two derivatives with respect to x.

    B(x) = x^5 (252 - 1050 x + 1800 x^2 - 1575 x^3 + 700 x^4 - 126 x^5),   B'(x) = 1260 x^4 (1 - x)^5,
    B''(x) = 1260 x^3 (1 - x)^4 (4 - 9 x); x is clipped to [0, 1], so B = 0 before and 1 after the transition.
    (The print's all-positive coefficients give B(1) = 5503.) B is evaluated in its equal Bernstein form
    sum_{j=5}^{10} C(10, j) x^j (1 - x)^(10-j) (the regularised incomplete beta I_x(5, 6)): a sum of positive
    terms, free of the power form's cancellation near x = 1, hence monotone to round-off.

    Only the samples strictly inside (0, 1) are evaluated term by term: before and after the transition the
    sums are exactly B = 0 / 1, B' = 0, B'' = 0 / -0.0 (1260 * 0 * (4 - 9)), which are filled in, so the result is
    the same floats, to the sign of zero, at a fraction of the powers (a 4.5 s transition in a 50 s record).
    """
    xs: np.ndarray = np.clip(np.asarray(x, dtype=float), 0.0, 1.0)
    outside: np.ndarray = (xs == 0.0) | (xs == 1.0)
    if xs.ndim == 1 and outside.any():
        inside = ~outside  # NaN stays inside: the terms give NaN, as before
        after = xs == 1.0
        value, first = after.astype(float), np.zeros(xs.shape)
        second = np.where(after, -0.0, 0.0)
        value[inside], first[inside], second[inside] = _bezier_terms(xs[inside])
        return value, first, second
    return _bezier_terms(xs)


def _bezier_terms(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``bezier`` of x in [0, 1], every sample term by term."""
    value = np.asarray(sum(_BINOMIAL_10[j] * x**j * (1.0 - x) ** (10 - j) for j in range(5, 11)), dtype=float)
    first = np.asarray(1260.0 * x**4 * (1.0 - x) ** 5, dtype=float)
    second = np.asarray(1260.0 * x**3 * (1.0 - x) ** 4 * (4.0 - 9.0 * x), dtype=float)
    return value, first, second


@dataclass(frozen=True)
class Transition:
    """One Bezier transition of the reference from the previous level to ``to`` over [start, end] (76)."""

    start: float
    end: float
    to: float


@dataclass(frozen=True)
class Reference:
    """A speed reference made of consecutive Bezier transitions (76), plus optional further ``components`` (ramps,
    sines, chirps, steps, tabulated data; end of this module), with analytic derivatives."""

    initial: float
    transitions: tuple[Transition, ...] = ()
    #: Further kinds (``Ramp``, ``Sine``, ``Chirp``, ``Steps``, ``Tabulated``) added onto the transitions.
    components: tuple[SignalComponent, ...] = ()

    def __post_init__(self) -> None:
        previous_end = -np.inf
        for j, tr in enumerate(self.transitions):
            if not tr.end > tr.start or tr.start < previous_end:
                raise ParameterError(
                    f"reference transition {j}: need start < end and start >= the previous end, got {tr}"
                )
            previous_end = tr.end

    def evaluate(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """y*(t), dy*/dt, d2y*/dt2 at the times ``t`` (s)."""
        t = np.asarray(t, dtype=float)
        y = np.full(t.shape, float(self.initial))
        dy = np.zeros(t.shape)
        ddy = np.zeros(t.shape)
        level = float(self.initial)
        for tr in self.transitions:
            span = tr.end - tr.start
            value, first, second = bezier((t - tr.start) / span)
            step = tr.to - level
            y += step * value
            dy += step * first / span
            ddy += step * second / span**2
            level = tr.to
        if self.components:
            a, b, c = evaluate_components(self.components, t)
            y, dy, ddy = y + a, dy + b, ddy + c
        return y, dy, ddy

    def sample(self, n: int, sampling_time: float) -> np.ndarray:
        """y*(k Ts) for k = 0..n-1."""
        return self.evaluate(np.arange(n) * sampling_time)[0]

    @property
    def final(self) -> float:
        """The level after the last transition (components not included)."""
        return self.transitions[-1].to if self.transitions else float(self.initial)


# --- Load torque (85)-(88) -----------------------------------------------------------------------------------------

def step_load(t: np.ndarray, *, time: float, magnitude: float, initial: float = 0.0) -> np.ndarray:
    """Case I: a constant load torque ``magnitude`` [N m] applied abruptly at ``time`` [s] (on top of ``initial``)."""
    t = np.asarray(t, dtype=float)
    return initial + magnitude * (t >= time)


def continuity_offset(*, tau0: float, alpha1: float, alpha2: float, amplitude: float, omega: float,
                      t_switch: float, tau_c: float) -> float:
    """c_tau of (85) chosen so that tau_b(t_sw) = tau_c (no jump at the switch of (86))."""
    return tau_c - (tau0 + alpha1 * t_switch + alpha2 * t_switch**2 + amplitude * np.sin(omega * t_switch))


def composite_load(t: np.ndarray, *, tau0: float, alpha1: float, alpha2: float, amplitude: float, omega: float,
                   t_switch: float, tau_c: float, c_tau: float | None = None) -> np.ndarray:
    """Cases II-III: (85) before ``t_switch``, the constant ``tau_c`` after it (86). ``c_tau=None`` means continuity."""
    check_positive("load_torque.omega", omega, unit="rad/s")
    if c_tau is None:
        c_tau = continuity_offset(tau0=tau0, alpha1=alpha1, alpha2=alpha2, amplitude=amplitude, omega=omega,
                                  t_switch=t_switch, tau_c=tau_c)
    t = np.asarray(t, dtype=float)
    tau_b = tau0 + alpha1 * t + alpha2 * t**2 + amplitude * np.sin(omega * t) + c_tau
    return np.where(t < t_switch, tau_b, tau_c)


def ar1_sequence(n: int, *, alpha: float, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """AR(1) load component (87): tau_n(k) = alpha tau_n(k-1) + beta w(k), beta = sigma sqrt(1 - alpha^2).

    tau_n(-1) = 0.

    The stationary standard deviation is ``sigma``; the recursion starts from zero as printed.
    """
    if not 0.0 <= alpha < 1.0:
        raise ParameterError(f"load_torque.ar1.alpha must be in [0, 1), got {alpha!r}")
    check_nonnegative("load_torque.ar1.sigma", sigma, unit="N m")
    beta = sigma * np.sqrt(1.0 - alpha**2)
    return first_order_lfilter([beta], [1.0, -alpha], rng.standard_normal(n))


# --- Randomness ----------------------------------------------------------------------------------------------------

NOISE_SOURCES = ("load_ar1", "speed_noise", "current_noise")


def noise_stream(seed: int, source: str) -> np.random.Generator:
    """The Generator of one named noise source for a scenario seed (independent across sources)."""
    if source not in NOISE_SOURCES:
        raise ParameterError(f"unknown noise source {source!r}; allowed: {', '.join(NOISE_SOURCES)}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ParameterError(f"seed must be an integer >= 0, got {seed!r}")
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(zlib.crc32(source.encode()),)))


#: The last few AR(1) realisations of this process, by (n, alpha, sigma, seed): a calibration runs the same
#: scenario's signals hundreds of times, and the AR(1) recursion is the costly part of them.
_AR1_KEPT: dict[tuple[int, float, float, int], np.ndarray] = {}
_AR1_KEEP = 8


def seeded_ar1(n: int, *, alpha: float, sigma: float, seed: int) -> np.ndarray:
    """``ar1_sequence`` on the seed's ``load_ar1`` stream (87), computed once per process for each (n, alpha,
    sigma, seed), which is all it depends on; the array returned is read-only (shared by the callers)."""
    rng = noise_stream(seed, "load_ar1")  # checks the seed
    key = (int(n), float(alpha), float(sigma), int(seed))
    hit = _AR1_KEPT.get(key)
    if hit is None:
        hit = ar1_sequence(n, alpha=alpha, sigma=sigma, rng=rng)
        hit.setflags(write=False)
        if len(_AR1_KEPT) >= _AR1_KEEP:
            _AR1_KEPT.pop(next(iter(_AR1_KEPT)))
        _AR1_KEPT[key] = hit
    return hit


# --- All signals of one scenario realisation -----------------------------------------------------------------------

@dataclass(frozen=True)
class ScenarioSignals:
    """Sampled exogenous signals for k = 0..n-1 of one (scenario, seed)."""

    t: np.ndarray
    y_ref: np.ndarray
    tau_load: np.ndarray
    speed_noise: np.ndarray
    current_noise: np.ndarray

    @property
    def n_steps(self) -> int:
        return self.t.size


def make_signals(
    *,
    n_steps: int,
    sampling_time: float,
    reference: Reference,
    deterministic_load: np.ndarray | None = None,
    ar1: tuple[float, float] | None = None,
    load_scale: float = 1.0,
    speed_std: float = 0.0,
    current_std: float = 0.0,
    seed: int = 0,
) -> ScenarioSignals:
    """Build the realisation: tau_L(k) = scale (tau(k) + tau_n(k)) (88), y noise (89), optional current noise.

    ``deterministic_load`` is tau(k T_s) (a step or (85)-(86)), ``ar1`` is (alpha, sigma) of (87) or None.
    """
    Ts = check_positive("sampling_time", sampling_time, unit="s")
    t = np.arange(n_steps) * Ts
    tau = np.zeros(n_steps) if deterministic_load is None else np.asarray(deterministic_load, dtype=float)
    if tau.shape != (n_steps,):
        raise ParameterError(f"deterministic load must have {n_steps} samples, got shape {tau.shape}")
    if ar1 is not None:
        tau = tau + seeded_ar1(n_steps, alpha=ar1[0], sigma=ar1[1], seed=seed)
    check_positive("load_torque.scale", load_scale)
    sy = check_nonnegative("measurement_noise.speed_std", speed_std, unit="rad/s")
    si = check_nonnegative("measurement_noise.current_std", current_std, unit="A")
    speed_noise = sy * noise_stream(seed, "speed_noise").standard_normal(n_steps)
    current_noise = si * noise_stream(seed, "current_noise").standard_normal(n_steps)
    return ScenarioSignals(t=t, y_ref=reference.sample(n_steps, Ts), tau_load=load_scale * tau,
                           speed_noise=speed_noise, current_noise=current_noise)


def transitions_from(items: Sequence[tuple[float, float, float]]) -> tuple[Transition, ...]:
    """Convenience: ((start, end, to), ...) -> Transition tuple."""
    return tuple(Transition(float(a), float(b), float(c)) for a, b, c in items)


# --- Further signal kinds (beyond the paper): ramps, sines, chirps, steps, measured data from CSV ---------------
#
# Each kind is a frozen dataclass with ``evaluate(t) -> (value, first derivative, second derivative)``, so that a
# reference made of them keeps the analytic derivatives the flat feed-forward (48) needs; a kind's derivatives are
# those of its formula where it is smooth and zero across a jump (the controllers see the jump in the value only).
# They add up: ``Reference.components`` are summed onto the Bezier transitions, and a load profile's components
# onto the configured load kind (``evaluate_components``).


@dataclass(frozen=True)
class Ramp:
    """``slope (t - start)`` on [start, end], held at its end value after ``end`` and zero before ``start``."""

    slope: float
    start: float = 0.0
    end: float = math.inf

    def evaluate(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        tau = np.clip(t - self.start, 0.0, self.end - self.start)
        active = (t >= self.start) & (t < self.end)
        return self.slope * tau, np.where(active, self.slope, 0.0), np.zeros(t.shape)


@dataclass(frozen=True)
class Sine:
    """``amplitude sin(2 pi frequency (t - start) + phase)`` on [start, end), zero outside (``frequency`` in Hz)."""

    amplitude: float
    frequency: float
    phase: float = 0.0
    start: float = 0.0
    end: float = math.inf

    def evaluate(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        w = 2.0 * math.pi * self.frequency
        arg = w * (t - self.start) + self.phase
        on = (t >= self.start) & (t < self.end)
        a = self.amplitude
        return (np.where(on, a * np.sin(arg), 0.0), np.where(on, a * w * np.cos(arg), 0.0),
                np.where(on, -a * w * w * np.sin(arg), 0.0))


@dataclass(frozen=True)
class Chirp:
    """Linear chirp ``amplitude sin(phi)`` on [start, end), phi = 2 pi (f0 s + (f1 - f0) s^2 / (2 (end - start))),
    s = t - start: the instantaneous frequency goes from f0 to f1 [Hz]; zero outside."""

    amplitude: float
    f0: float
    f1: float
    start: float
    end: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.start) and math.isfinite(self.end) and self.end > self.start):
            raise ParameterError(f"chirp: need finite start < end, got start={self.start!r}, end={self.end!r}")

    def evaluate(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        span = self.end - self.start
        s = t - self.start
        k = (self.f1 - self.f0) / span
        phi = 2.0 * math.pi * (self.f0 * s + 0.5 * k * s * s)
        dphi = 2.0 * math.pi * (self.f0 + k * s)
        ddphi = 2.0 * math.pi * k
        on = (t >= self.start) & (t < self.end)
        a = self.amplitude
        return (np.where(on, a * np.sin(phi), 0.0), np.where(on, a * np.cos(phi) * dphi, 0.0),
                np.where(on, a * (np.cos(phi) * ddphi - np.sin(phi) * dphi * dphi), 0.0))


@dataclass(frozen=True)
class Steps:
    """Piecewise constant: ``values[j]`` from ``times[j]`` on (zero before the first time); derivatives zero."""

    times: tuple[float, ...]
    values: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.times) != len(self.values) or not self.times:
            raise ParameterError("steps: times and values must be non-empty lists of equal length")
        if any(b <= a for a, b in zip(self.times, self.times[1:], strict=False)):
            raise ParameterError(f"steps: times must be strictly increasing, got {list(self.times)!r}")

    def evaluate(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        index = np.searchsorted(np.asarray(self.times), t, side="right") - 1
        levels = np.r_[0.0, np.asarray(self.values, dtype=float)]
        return levels[index + 1], np.zeros(t.shape), np.zeros(t.shape)


INTERPOLATIONS = ("linear", "previous")


@dataclass(frozen=True)
class Tabulated:
    """A signal given at sample times (measured data, ``read_signal_csv``).

    ``interpolation``: ``linear`` between the given points (first derivative the slope of each segment, second
    zero), or ``previous`` (zero-order hold: the last given value, derivatives zero). Before the first time the
    first value holds, after the last time the last value. At a given time both return the given value exactly,
    so a file sampled on the simulation's grid is replayed exactly.
    """

    times: tuple[float, ...]
    values: tuple[float, ...]
    interpolation: str = "linear"

    def __post_init__(self) -> None:
        if self.interpolation not in INTERPOLATIONS:
            raise ParameterError(f"interpolation must be one of {', '.join(INTERPOLATIONS)}, "
                                 f"got {self.interpolation!r}")

    def evaluate(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        tk = np.asarray(self.times, dtype=float)
        vk = np.asarray(self.values, dtype=float)
        zeros = np.zeros(t.shape)
        if self.interpolation == "previous" or tk.size == 1:
            index = np.clip(np.searchsorted(tk, t, side="right") - 1, 0, tk.size - 1)
            return vk[index], zeros, zeros
        value = np.interp(t, tk, vk)
        seg = np.clip(np.searchsorted(tk, t, side="right") - 1, 0, tk.size - 2)
        slope = np.diff(vk) / np.diff(tk)
        inside = (t >= tk[0]) & (t < tk[-1])
        return value, np.where(inside, slope[seg], 0.0), zeros


SignalComponent = Ramp | Sine | Chirp | Steps | Tabulated


def evaluate_components(components: Sequence[SignalComponent], t: np.ndarray | float
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The sum of the components and of their first two derivatives at ``t``."""
    t = np.asarray(t, dtype=float)
    y, dy, ddy = np.zeros(t.shape), np.zeros(t.shape), np.zeros(t.shape)
    for c in components:
        a, b, d = c.evaluate(t)
        y, dy, ddy = y + a, dy + b, ddy + d
    return y, dy, ddy


def read_signal_csv(path: str | os.PathLike[str], *, time_column: str = "t", value_column: str = "value",
                    interpolation: str = "linear", key: str = "file") -> Tabulated:
    """A ``Tabulated`` signal from a CSV file with a header row naming ``time_column`` [s] and ``value_column``.

    Times must be finite and strictly increasing, values finite; at least one row. Every problem raises one
    ``ConfigError`` naming the file and ``key`` (the config key that names the file).
    """
    import csv

    from .errors import ConfigError

    name = str(path)

    def fail(message: str) -> ConfigError:
        return ConfigError(message, file=name, key=key)

    if interpolation not in INTERPOLATIONS:
        raise fail(f"interpolation must be one of {', '.join(INTERPOLATIONS)}, got {interpolation!r}")
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            rows = list(reader)
    except FileNotFoundError:
        raise fail("signal file not found") from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise fail(f"cannot read the signal file ({exc.__class__.__name__}: {exc})") from None
    if header is None:
        raise fail("the signal file is empty; expected a header row with "
                   f"{time_column!r} and {value_column!r}")
    header = [h.strip() for h in header]
    for column in (time_column, value_column):
        if column not in header:
            raise fail(f"the signal file has no column {column!r}; its columns: {', '.join(header) or '(none)'}")
    it, iv = header.index(time_column), header.index(value_column)
    times: list[float] = []
    values: list[float] = []
    for line, row in enumerate(rows, start=2):
        if not row or all(not cell.strip() for cell in row):
            continue
        try:
            tt, vv = float(row[it]), float(row[iv])
        except (IndexError, ValueError):
            raise fail(f"line {line}: {time_column} and {value_column} must be numbers, got {row!r}") from None
        if not (math.isfinite(tt) and math.isfinite(vv)):
            raise fail(f"line {line}: {time_column} and {value_column} must be finite, got {row!r}")
        if times and tt <= times[-1]:
            raise fail(f"line {line}: {time_column} must be strictly increasing, got {tt!r} after {times[-1]!r}")
        times.append(tt)
        values.append(vv)
    if not times:
        raise fail("the signal file has no data rows")
    return Tabulated(tuple(times), tuple(values), interpolation)
