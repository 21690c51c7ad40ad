"""Linear analysis of the closed loops: poles, gain/phase/delay margins, sensitivity peaks, bandwidth.

Every controller analysed here is, without saturation, a discrete linear time-invariant system from the measured
outputs (speed y_m, current i_m) to the input u, plus exogenous terms (reference, feed-forward) that do not change
the loop. ``controller_model`` writes it as a state space ``u = K(z) [y_m; i_m]`` (sign included):

* LQI (37), (45): ``x_I(k+1) = x_I(k) - Ts y_m(k)``, ``u = -k_y y_m - k_i i_m - k_I x_I``.
* flat PID (51)-(53), velocity form: ``u = -C(z) y_m`` with
  ``C(z) = [kp (1 - z^-1) + ki Ts + (kd / Ts) (1 - z^-1)^2] / (1 - z^-1)``.
* flat MPC of order p (55)-(73), unconstrained, with the steady-state Kalman gain K (the limit of the
  time-varying filter, whatever ``kalman`` is configured): the plan is ``U = Kxd x(k|k) + w(k) + Kp u(k-1)``
  (``qp.TrackingQP.gains``; with ``ustar: feedforward`` ``Kxd = Kx - Ku Xi S_d`` as in ``controllers/flat_mpc.py``),
  ``x(k|k) = (I - K C) x(k|k-1) + K y_m(k)``, ``x(k+1|k) = A x(k|k) + B u(k)``; the controller's state is
  ``(x(k|k-1), u(k-1))`` and u = U[0]. With ``delay: d`` (delay-aware MPC) the state is
  ``(x(k|k-1), u(k-d) .. u(k-1))`` and the plan starts from the state predicted d samples ahead.

The plant is the ZOH physical model (33)-(34) of the *true* parameters (design parameters with the scenario's
``plant.mismatch``), u -> (omega_1, i); Coulomb friction and backlash are not part of the linear analysis. A
computation delay of d samples (``delay``) puts d unit delays between the controller and the plant.

Loop transfers (negative-feedback convention, ``S = 1 / (1 + L)``, ``T = L / (1 + L)``):

* at the plant input, ``L_i(z) = -K(z) P(z)``: the loop broken at u;
* at the speed measurement, ``L_o(z)``: the loop broken at y_m with every other channel closed (for LQI the
  current feedback stays closed). For the single-measurement PID and MPC, ``L_o = L_i``.

Margins are python-control's ``stability_margins`` of each loop: gain margin (dB), phase margin (deg), the
crossover frequencies (rad/s) and the delay margin ``pm / w_gc`` (s, and in samples). ``Ms = max |S|`` and
``Mt = max |T|`` are maxima over a dense frequency grid up to the Nyquist frequency; ``1/Ms`` is the vector margin
(python-control's stability margin ``sm``). The bandwidth is the frequency at which ``|T|`` at the speed output
first falls 3 dB below its DC value. The closed-loop poles are the eigenvalues of the interconnection of plant
and controller (z-plane); the loop is stable when all lie strictly inside the unit circle.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import control
import numpy as np
import pandas as pd

from .controllers import build_controller
from .controllers.base import ControlContext
from .controllers.flat_mpc import FlatMPC, flat_kalman_filter
from .controllers.lqi import LQI
from .controllers.pid import FlatPID
from .errors import ParameterError
from .estimation import polynomial_chain
from .factory import build_context, true_parameters
from .flat import FlatCoefficients
from .grid import expand_grid
from .plant import MotorParameters, discretise, physical_model
from .scenario import Scenario

__all__ = [
    "ANALYSIS_COLUMNS",
    "ANALYSED_TYPES",
    "LoopAnalysis",
    "LoopModel",
    "analyse_loop",
    "analyse_scenario",
    "analyse_grid",
    "bandwidth",
    "closed_loop_matrix",
    "controller_model",
    "frequency_grid",
    "loop_model",
    "loop_response",
    "margins",
    "plant_model",
    "pole_table",
    "sensitivity_peaks",
]

#: Controller types with a linear model here.
ANALYSED_TYPES = ("lqi", "pid", "flat_mpc")

#: Columns of margins.csv, after label and type (and any swept keys).
ANALYSIS_COLUMNS = (
    "stable", "spectral_radius", "slowest_time_constant",
    "gm_in_db", "pm_in_deg", "wgc_in", "wpc_in", "delay_margin_in", "delay_margin_in_samples",
    "gm_out_db", "pm_out_deg", "wgc_out", "wpc_out", "delay_margin_out", "delay_margin_out_samples",
    "ms", "mt", "bandwidth",
)

_GRID_POINTS = 6000


@dataclass(frozen=True)
class LoopModel:
    """The discrete LTI pieces of one loop (python-control state spaces with dt = Ts).

    ``plant``: u -> (omega_1, i) (with ``delay`` unit delays at its input); ``controller``: (y_m, i_m) -> u;
    ``loop_input`` / ``loop_output``: L_i and L_o of the module docstring.
    """

    label: str
    type: str
    sampling_time: float
    plant: control.StateSpace
    controller: control.StateSpace
    loop_input: control.StateSpace
    loop_output: control.StateSpace
    closed_loop_a: np.ndarray


@dataclass(frozen=True)
class LoopAnalysis:
    """Poles and margins of one loop (see the module docstring for definitions)."""

    label: str
    type: str
    poles: np.ndarray
    values: dict[str, float]

    def record(self) -> dict[str, Any]:
        return {"label": self.label, "type": self.type, **self.values}


# --- models ----------------------------------------------------------------------------------------------------

def plant_model(params: MotorParameters, sampling_time: float, *, delay: int = 0) -> control.StateSpace:
    """ZOH physical model (33)-(34), u -> (omega_1, i), with ``delay`` unit delays in front of the input."""
    d = discretise(physical_model(params), sampling_time)
    A, B = d.A, d.B
    C = np.eye(2)
    if delay:
        n = 2 + delay
        Ad = np.zeros((n, n))
        Ad[:2, :2] = A
        Ad[:2, 2 + delay - 1 : 2 + delay] = B  # the oldest held input drives the plant
        for j in range(1, delay):
            Ad[2 + j, 2 + j - 1] = 1.0
        Bd = np.zeros((n, 1))
        Bd[2, 0] = 1.0
        A, B = Ad, Bd
        C = np.hstack([np.eye(2), np.zeros((2, delay))])
    return control.ss(A, B, C, np.zeros((2, 1)), sampling_time)


def controller_model(controller: object, context: ControlContext) -> control.StateSpace:
    """``u = K(z) [y_m; i_m]`` of an LQI, flat PID or flat MPC (module docstring), exogenous terms dropped."""
    Ts = context.sampling_time
    if isinstance(controller, LQI):
        k_y, k_i, k_int = (float(v) for v in controller.gain[0])
        return control.ss([[1.0]], [[-Ts, 0.0]], [[-k_int]], [[-k_y, -k_i]], Ts)
    if isinstance(controller, FlatPID):
        p = controller.params
        kp, ki, kd = float(p.kp), float(p.ki), float(p.kd)
        # C(z) z^2 / z^2: numerator kp (z^2 - z) + ki Ts z^2 + kd / Ts (z - 1)^2, denominator z^2 - z
        num = [kp + ki * Ts + kd / Ts, -kp - 2.0 * kd / Ts, kd / Ts]
        pid = control.tf2ss(control.tf(num, [1.0, -1.0, 0.0], Ts))
        return control.ss(pid.A, np.hstack([-pid.B, np.zeros_like(pid.B)]), pid.C,
                          np.hstack([-pid.D, np.zeros_like(pid.D)]), Ts)
    if isinstance(controller, FlatMPC):
        return _mpc_model(controller, context)
    raise ParameterError(f"analysis supports controller types {', '.join(ANALYSED_TYPES)}; "
                         f"got {type(controller).__name__}")


def _mpc_model(controller: FlatMPC, context: ControlContext) -> control.StateSpace:
    p = controller.params
    Ts = context.sampling_time
    kf = flat_kalman_filter(context, p.model_copy(update={"kalman": "steady_state"}), label=controller.label)
    A, b, c = (np.array(m, dtype=float) for m in kf.model)
    K = kf.gain
    gains = controller.qp.gains
    Kxd = np.array(gains["Kx"], dtype=float)
    if p.ustar == "feedforward":
        coeffs = FlatCoefficients.from_parameters(context.params)
        gamma = polynomial_chain(p.order)
        rows = np.empty((p.horizon, p.order + 1))
        row = np.zeros(p.order + 1)
        row[0] = 1.0
        for i in range(p.horizon):
            rows[i] = row
            row = row @ gamma
        Kxd[:, 2:] -= gains["Ku"] @ (rows / coeffs.b)
    kx = Kxd[0]  # only the first planned input is applied
    kp = float(gains["Kp"][0]) if p.qdu > 0.0 else 0.0
    n = A.shape[0]
    IKc = np.eye(n) - np.outer(K, c)
    if p.delay:
        return _delay_aware_mpc(A, b, K, IKc, kx, kp, p.delay, Ts)
    cu = kx @ IKc  # u = cu x_pred + kp u_prev + du y
    du = float(kx @ K)
    Ac = np.zeros((n + 1, n + 1))
    Ac[:n, :n] = A @ IKc + np.outer(b, cu)
    Ac[:n, n] = b * kp
    Ac[n, :n] = cu
    Ac[n, n] = kp
    Bc = np.zeros((n + 1, 2))
    Bc[:n, 0] = A @ K + b * du
    Bc[n, 0] = du
    Cc = np.r_[cu, kp][None, :]
    Dc = np.array([[du, 0.0]])
    return control.ss(Ac, Bc, Cc, Dc, Ts)


def _delay_aware_mpc(A: np.ndarray, b: np.ndarray, K: np.ndarray, IKc: np.ndarray, kx: np.ndarray, kp: float,
                     d: int, Ts: float) -> control.StateSpace:
    """The flat MPC with ``delay: d``: state (x(k|k-1), u(k-d) .. u(k-1)); the plan starts from
    x(k+d|k) = A^d x(k|k) + sum_j A^(d-j) B u(k-d+j-1), the filter predicts with u(k-d)."""
    n = A.shape[0]
    Ad = np.linalg.matrix_power(A, d)
    pending = np.array([kx @ np.linalg.matrix_power(A, d - j) @ b for j in range(1, d + 1)])
    pending[-1] += kp  # u_prev = u(k-1), the newest input sent
    cu = np.r_[kx @ Ad @ IKc, pending]  # u = cu s + du y
    du = float(kx @ Ad @ K)
    m = n + d
    Ac = np.zeros((m, m))
    Ac[:n, :n] = A @ IKc
    Ac[:n, n] = b  # the filter predicts with the input the plant receives, u(k-d)
    for j in range(d - 1):
        Ac[n + j, n + j + 1] = 1.0
    Ac[m - 1] = cu
    Bc = np.zeros((m, 2))
    Bc[:n, 0] = A @ K
    Bc[m - 1, 0] = du
    return control.ss(Ac, Bc, cu[None, :], np.array([[du, 0.0]]), Ts)


def closed_loop_matrix(plant: control.StateSpace, controller: control.StateSpace) -> np.ndarray:
    """State matrix of the loop ``u = K(z) y``, ``y = P(z) u`` (plant without feedthrough), states (x_p, x_c)."""
    Ap, Bp, Cp = np.asarray(plant.A), np.asarray(plant.B), np.asarray(plant.C)
    Ac, Bc, Cc, Dc = (np.asarray(m) for m in (controller.A, controller.B, controller.C, controller.D))
    top = np.hstack([Ap + Bp @ Dc @ Cp, Bp @ Cc])
    bottom = np.hstack([Bc @ Cp, Ac])
    return np.vstack([top, bottom])


def _broken_at_input(plant: control.StateSpace, controller: control.StateSpace) -> control.StateSpace:
    """L_i = -K P: inject at the plant input, read the controller's output."""
    Ap, Bp, Cp = np.asarray(plant.A), np.asarray(plant.B), np.asarray(plant.C)
    Ac, Bc, Cc, Dc = (np.asarray(m) for m in (controller.A, controller.B, controller.C, controller.D))
    np_, nc = Ap.shape[0], Ac.shape[0]
    A = np.block([[Ap, np.zeros((np_, nc))], [Bc @ Cp, Ac]])
    B = np.vstack([Bp, np.zeros((nc, 1))])
    C = -np.hstack([Dc @ Cp, Cc])
    return control.ss(A, B, C, np.zeros((1, 1)), plant.dt)


def _broken_at_speed(plant: control.StateSpace, controller: control.StateSpace) -> control.StateSpace:
    """L_o: inject v in place of y_m at the controller, the current channel closed, read the plant's speed."""
    Ap, Bp, Cp = np.asarray(plant.A), np.asarray(plant.B), np.asarray(plant.C)
    Ac, Bc, Cc, Dc = (np.asarray(m) for m in (controller.A, controller.B, controller.C, controller.D))
    cy, ci = Cp[0:1], Cp[1:2]
    A = np.block([[Ap + Bp @ Dc[:, 1:2] @ ci, Bp @ Cc], [Bc[:, 1:2] @ ci, Ac]])
    B = np.vstack([Bp @ Dc[:, 0:1], Bc[:, 0:1]])
    C = -np.hstack([cy, np.zeros((1, Ac.shape[0]))])
    return control.ss(A, B, C, np.zeros((1, 1)), plant.dt)


def loop_model(scenario: Scenario, label: str, *, delay: int | None = None) -> LoopModel:
    """The LTI loop of one controller of a scenario: designed on the design parameters, closed around the true
    plant (``plant.mismatch`` applied), with ``delay`` samples of computation delay (None: ``plant.delay``)."""
    if delay is None:
        delay = scenario.plant.delay
    spec = next((c for c in scenario.controllers if c.label == label), None)
    if spec is None:
        raise ParameterError(f"no controller labelled {label!r}; the scenario has "
                             f"{', '.join(c.label for c in scenario.controllers)}")
    if spec.type not in ANALYSED_TYPES:
        raise ParameterError(f"{label}: analysis supports controller types {', '.join(ANALYSED_TYPES)}; "
                             f"got {spec.type!r}")
    context = build_context(scenario)
    controller = build_controller(spec.type, context, label=spec.label, params=dict(spec.params))
    plant = plant_model(true_parameters(scenario), scenario.sampling_time, delay=delay)
    ctrl = controller_model(controller, context)
    return LoopModel(label=spec.label, type=spec.type, sampling_time=scenario.sampling_time, plant=plant,
                     controller=ctrl, loop_input=_broken_at_input(plant, ctrl),
                     loop_output=_broken_at_speed(plant, ctrl), closed_loop_a=closed_loop_matrix(plant, ctrl))


# --- numbers ---------------------------------------------------------------------------------------------------

def frequency_grid(sampling_time: float, points: int = _GRID_POINTS) -> np.ndarray:
    """Log-spaced frequencies [rad/s] from 1e-6 of the Nyquist frequency up to (just below) it."""
    nyquist = math.pi / sampling_time
    return np.logspace(math.log10(nyquist) - 6.0, math.log10(nyquist * (1.0 - 1e-9)), points)


def loop_response(loop: control.StateSpace, omega: np.ndarray | float) -> np.ndarray:
    """L(e^{j w Ts}) at the frequencies ``omega`` [rad/s] (complex, 1-D)."""
    w = np.atleast_1d(np.asarray(omega, dtype=float))
    return np.asarray(loop(np.exp(1j * w * loop.dt)), dtype=complex).reshape(-1)


def _at(loop: control.StateSpace, w: float) -> complex:
    return complex(loop_response(loop, w)[0])


def _crossings(omega: np.ndarray, f: np.ndarray) -> list[tuple[float, float]]:
    """Brackets (w_j, w_j+1) where the sampled real function f changes sign."""
    sign = np.sign(f)
    idx = np.flatnonzero(sign[:-1] * sign[1:] < 0)
    return [(float(omega[j]), float(omega[j + 1])) for j in idx]


def margins(loop: control.StateSpace, omega: np.ndarray) -> dict[str, float]:
    """Gain margin (dB), phase margin (deg), crossover frequencies and delay margin (s) of a loop transfer.

    Crossovers are bracketed on the grid and refined by Brent's method on the exact ``L(e^{j w Ts})``. The gain
    margin is the smallest factor 1/|L| > 1 at a phase crossover (Im L = 0, Re L < 0): how much the loop gain may
    grow; inf if there is none. The phase margin is the smallest 180 deg + arg L at a gain crossover (|L| = 1),
    the delay margin the smallest pm_i / w_i over the gain crossovers (inf without crossover, NaN when a phase
    margin is negative).
    """
    from scipy.optimize import brentq

    L = loop_response(loop, omega)
    Ts = float(loop.dt)
    gm, wpc = math.inf, math.nan
    for a, b in _crossings(omega, L.imag):
        w = brentq(lambda x: _at(loop, x).imag, a, b, xtol=1e-12 * b, rtol=1e-12)
        value = _at(loop, w)
        if value.real < 0 and abs(value) < 1.0 and 1.0 / abs(value) < gm:
            gm, wpc = 1.0 / abs(value), w
    pm, wgc, delay = math.inf, math.nan, math.inf
    for a, b in _crossings(omega, np.abs(L) - 1.0):
        w = brentq(lambda x: abs(_at(loop, x)) - 1.0, a, b, xtol=1e-12 * b, rtol=1e-12)
        phase = math.degrees(math.atan2(_at(loop, w).imag, _at(loop, w).real))
        margin = (phase + 180.0 + 180.0) % 360.0 - 180.0  # 180 + arg L wrapped into [-180, 180)
        if margin < pm:
            pm, wgc = margin, w
        d = math.radians(margin) / w if margin >= 0 else math.nan
        delay = d if (math.isnan(d) or math.isnan(delay)) else min(delay, d)
    return {"gm_db": 20.0 * math.log10(gm) if math.isfinite(gm) else math.inf, "pm_deg": pm, "wgc": wgc,
            "wpc": wpc, "delay_margin": delay, "delay_margin_samples": delay / Ts}


def analyse_loop(model: LoopModel) -> LoopAnalysis:
    """Closed-loop poles, margins at input and output, Ms, Mt and bandwidth of one loop."""
    Ts = model.sampling_time
    poles = np.linalg.eigvals(model.closed_loop_a)
    rho = float(np.max(np.abs(poles)))
    values: dict[str, float] = {
        "stable": float(rho < 1.0),
        "spectral_radius": rho,
        "slowest_time_constant": (-Ts / math.log(rho)) if 0.0 < rho < 1.0 else math.inf,
    }
    omega = frequency_grid(Ts)
    for side, loop in (("in", model.loop_input), ("out", model.loop_output)):
        m = margins(loop, omega)
        values.update({f"gm_{side}_db": m["gm_db"], f"pm_{side}_deg": m["pm_deg"], f"wgc_{side}": m["wgc"],
                       f"wpc_{side}": m["wpc"], f"delay_margin_{side}": m["delay_margin"],
                       f"delay_margin_{side}_samples": m["delay_margin_samples"]})
    values.update(sensitivity_peaks(model.loop_output, omega))
    return LoopAnalysis(model.label, model.type, poles, values)


def sensitivity_peaks(loop: control.StateSpace, omega: np.ndarray) -> dict[str, float]:
    """Ms = max |S|, Mt = max |T| (refined around the largest grid sample) and the bandwidth of T."""
    from scipy.optimize import minimize_scalar

    L = loop_response(loop, omega)
    out: dict[str, float] = {}
    for name, fn in (("ms", lambda v: 1.0 / (1.0 + v)), ("mt", lambda v: v / (1.0 + v))):
        mag = np.abs(fn(L))
        j = int(np.argmax(mag))
        best = float(mag[j])
        lo, hi = float(omega[max(j - 1, 0)]), float(omega[min(j + 1, omega.size - 1)])
        res = minimize_scalar(lambda w, fn=fn: -abs(fn(_at(loop, w))), bounds=(lo, hi), method="bounded",
                              options={"xatol": 1e-9 * hi})
        out[name] = max(best, -float(res.fun))
    out["bandwidth"] = bandwidth(omega, np.abs(L / (1.0 + L)))
    return out


def bandwidth(omega: np.ndarray, magnitude: np.ndarray) -> float:
    """First frequency where ``magnitude`` falls below 1/sqrt(2) of its low-frequency value (log interpolation);
    NaN if it never does on the grid."""
    target = magnitude[0] / math.sqrt(2.0)
    below = np.flatnonzero(magnitude < target)
    if below.size == 0:
        return math.nan
    j = int(below[0])
    if j == 0:
        return float(omega[0])
    x0, x1 = math.log(omega[j - 1]), math.log(omega[j])
    y0, y1 = magnitude[j - 1], magnitude[j]
    return float(math.exp(x0 + (target - y0) * (x1 - x0) / (y1 - y0)))


def analyse_scenario(scenario: Scenario, *, labels: Sequence[str] | None = None,
                     delay: int | None = None) -> list[tuple[LoopModel, LoopAnalysis]]:
    """Every analysable controller of a scenario (or the named ones); other types are skipped when not named."""
    if labels is None:
        chosen = [c.label for c in scenario.controllers if c.type in ANALYSED_TYPES]
    else:
        chosen = list(labels)
    out = []
    for label in chosen:
        model = loop_model(scenario, label, delay=delay)
        out.append((model, analyse_loop(model)))
    return out


def analyse_grid(scenario: Scenario, grid: Mapping[str, Sequence[Any]], *, labels: Sequence[str] | None = None,
                 delay: int | None = None) -> pd.DataFrame:
    """The same numbers on every point of a grid of scenario overrides (e.g. ``plant.mismatch.J_e``): one row per
    (point, controller), the swept keys as leading columns."""
    rows = []
    for point in expand_grid(scenario, grid, validate=False):
        for _model, result in analyse_scenario(point.scenario, labels=labels, delay=delay):
            rows.append({**{k: v for k, v in point.values.items()}, **result.record()})
    return pd.DataFrame(rows)


def pole_table(results: Sequence[LoopAnalysis], sampling_time: float) -> pd.DataFrame:
    """One row per closed-loop pole: z-plane real/imaginary part and modulus, and the equivalent continuous pole
    s = ln(z) / Ts as natural frequency [rad/s] and damping ratio."""
    rows = []
    for res in results:
        for j, z in enumerate(sorted(res.poles, key=lambda v: (-abs(v), v.imag))):
            s = np.log(complex(z)) / sampling_time if z != 0 else complex(-math.inf, 0.0)
            wn = abs(s)
            rows.append({"label": res.label, "type": res.type, "index": j, "real": float(z.real),
                         "imag": float(z.imag), "abs": float(abs(z)), "natural_frequency": float(wn),
                         "damping": float(-s.real / wn) if wn > 0 and math.isfinite(wn) else math.nan})
    return pd.DataFrame(rows)
