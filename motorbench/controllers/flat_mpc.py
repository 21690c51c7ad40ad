"""Flat MPC with a polynomial disturbance chain of order p estimated by a Kalman filter (Secs. 4.3-4.5).

One class for every order: p = 0 is the offset-free MPC of Sec. 4.3 (MPC_o, integrating disturbance (56)),
p = 4 the paper's proposed controller (MPC_p). Prediction model (58)/(66), condensed QP (27)-(30) solved by
PIQP with the exact unconstrained fast path (``qp.TrackingQP``), Kalman filter (69)-(72).

The input target u* of (28) is ambiguous in the print (docs/model.md, errata). Modes:
  ``zero``         u* = 0, (28) taken literally: with Qy = 1e5, Qu = 1 it leaves a small static offset
                   (y/y* = Qy g^2 / (Qy g^2 + Qu) with the DC gain g = b / a0).
  ``feedforward``  u*(k+i) = (y*'' + a1 y*' + a0 y* - xi_hat(k+i|k)) / b: the flat feed-forward (48) of the
                   reference minus the predicted disturbance, the input that keeps the model on the reference;
                   tracking is offset-free whatever Qu. Default, since the paper calls the controller offset-free.

The lean loop (``lean=True``, the default; ``lean=False`` is the straightforward loop kept as the reference)
computes the same inputs with less work per sample (docs/performance.md; equivalence in
tests/test_performance_equivalence.py):

* The unconstrained plan is affine in the data, ``U = Kx x + Kr r + Ku u* + Kp u_prev`` (``qp.TrackingQP``), and
  so is u*: ``u* = u_ff(k..k+N-1) - Xi d`` (Xi: the rows C_xi Gamma^i / b). Hence ``U = Kxd x + w(k) + Kp u_prev``
  with ``Kxd = Kx - Ku Xi S_d`` precomputed (S_d selects d out of x) and ``w(k) = Kr r(k) + Ku u_ff(k)``, one
  precomputed vector per stretch where both preview windows are constant, and for the samples where they move
  (the reference transitions) a table computed by one matrix product in ``reset()``.
* The Kalman filter runs time-varying until its gain has converged (every component changes by at most
  ``GAIN_FREEZE_TOL`` relative between samples; ``KalmanFilter(freeze_tol=...)``), then with that constant gain,
  fused with the plan into one mat-vec: ``[x(k|k); U - w(k)] = M [x(k-1|k-1); u(k-1); y(k)]`` with
  ``x(k|k) = (I - K C)(A x(k-1|k-1) + B u(k-1)) + K y(k)``. The time-varying gains do not depend on the data:
  ``reset()`` (which ``simulate`` calls before a run) loads them as a schedule of ``G_k`` with
  ``x(k|k) = G_k [x(k-1|k-1); u(k-1); y(k)]`` (``KalmanFilter.gain_schedule``: the filter's gains in closed form,
  equal to its recursion's to rounding, ~1e-13 relative; computed once per process and filter, so further seeds
  reuse it), and the time-varying phase costs two small
  mat-vecs per sample instead of the covariance recursion. After sample 0 ``FlatMPC.kalman`` is then not advanced
  (read the estimate from ``state_estimate``); without ``reset()`` the time-varying phase runs on the filter
  object (the same numbers up to rounding).
* A bound violated by ``U`` is handled by ``TrackingQP.solve_from_unconstrained`` (exact active set, PIQP only if
  that does not settle) instead of PIQP.
``fast_path=False`` (PIQP on every step) always uses the straightforward loop.
"""

from __future__ import annotations

from typing import Annotated

import numpy as np

from ..checks import Boolean, Choice, Integer, ListOf, Nullable, Number
from ..constrained_qp import ConstrainedTrackingQP, current_row
from ..defaults import load_bandwidth_default, load_covariances, span
from ..errors import MotorbenchError, ParameterError, SolverError
from ..estimation import KalmanFilter, augmented_flat_model, polynomial_chain, scaled_covariances
from ..flat import FlatCoefficients, discrete_flat_model
from ..qp import CONSTRAINED_SOLVERS, TrackingQP
from ..recent import Recent
from .base import ControlContext, Controller, ParamsModel, check_number

_max, _min = np.maximum.reduce, np.minimum.reduce

USTAR_MODES = ("zero", "feedforward")
KALMAN_MODES = ("time_varying", "steady_state")
#: The Kalman filter's first step (docs/model.md, open readings): ``prior``: P(0) is P(0|-1) and y(0) corrects it at
#: k = 0; ``posterior``: (70)-(72) from x(0|0) = 0, P(0|0) = P(0), the first correction with y(1).
KALMAN_STARTS = ("prior", "posterior")
#: Lean loop: the time-varying Kalman gain is frozen once no component changes by more than this (relative) between
#: two samples (tests/test_performance_equivalence.py bounds the effect on the inputs).
GAIN_FREEZE_TOL = 1e-13
#: Gain schedules of the lean loop (per filter and run length), the few most recent kept per process.
_SCHEDULES: Recent[tuple[np.ndarray, int | None]] = Recent(4)
#: Largest table of precomputed preview vectors w(k) of the moving windows (floats; 2.5e6 = 20 MB).
_MOVING_MAX = 2_500_000


_POSITIVE = Annotated[float, Number(gt=0, finite_word=True)]
_WEIGHT = Annotated[float, Number(ge=0, finite_word=True)]
_DIAGONAL = Annotated[tuple[float, ...] | None, Nullable(ListOf(Number()))]  # length and signs: _diagonal
_PAIR = Annotated[tuple[float, float], ListOf(Number(ge=0))]


class FlatMPCParams(ParamsModel):
    """Tuning of Sec. 4.5: N = 100, Qy = 1e5, Qu = 1, Rv = sigma_y^2, Qw and P(0) as (74)-(75).

    ``qw``/``p0`` give the diagonals explicitly (length p + 3); when None they follow the rule of
    ``estimation.scaled_covariances`` (for p = 4 exactly (74)-(75)): disturbance entries q_lead * cov_step^j and
    p0_lead * cov_step^j, j = 0..p, flat-state entries ``qw_flat`` and ``p0_flat``. ``qw_scale`` multiplies the
    whole Qw (only Qw / Rv sets the steady-state gain, so it keeps the pattern of (74) and moves the filter's
    bandwidth; 1 is the print); ``p0_scale`` likewise multiplies the whole P(0) (the start-up transient).
    ``qw_steps`` (None: ``cov_step`` throughout) sets Qw's ratios of successive disturbance entries one by one,
    the last repeated (``estimation.scaled_covariances``); P(0) keeps ``cov_step``.
    ``reference_sampling_time`` (s; None = the print: Qw and P(0) are per sample whatever Ts): the covariances
    are given at that sampling time and carried to the run's Ts as a continuous-time white-noise model of the
    chain would be. d_j is a j-th difference per sample, Ts^j times the j-th derivative, so P(0) of d_j is
    multiplied by (Ts / Ts_ref)^(2j); Qw's flat-state entries by Ts / Ts_ref and its d_j entry by
    (Ts / Ts_ref)^(2j + 1). The same tuning then means the same filter in real time at 10 ms and at 1 ms.
    ``kalman_start``: ``prior`` (default) takes P(0) of (75) as P(0|-1), corrected by y(0) at k = 0; ``posterior``
    reads (70)-(72) literally from x(0|0) = 0, P(0|0) = P(0), the first correction with y(1) (docs/model.md).
    ``delay`` = d > 0 makes the controller aware of a computation delay of d samples (the plant's
    ``delay``): the Kalman prediction uses the input the plant receives, u(k - d), and the plan starts from the state
    predicted d samples ahead through the inputs already sent, with the reference and feed-forward shifted by d
    (a Smith-predictor-like compensation); it runs the straightforward loop (``lean`` is ignored).
    ``load_torque`` [N m] (with ``load_bandwidth`` [rad/s], default ``defaults.load_bandwidth_default``) gives Qw and
    P(0) in physical terms instead (``defaults.load_covariances``: an expected load of that magnitude and bandwidth, for
    any p and Ts); explicit ``qw``/``p0`` still win, the pattern keys of (74)-(75) and the scalings are unused.
    ``lean`` selects the lean per-sample computation (module docstring; same inputs to within 1e-6 V, the default)
    or, False, the straightforward loop (Kalman update/predict, u*, ``TrackingQP.solve`` every sample).
    """

    order: Annotated[int, Integer(ge=0)] = 4
    horizon: Annotated[int, Integer(ge=1)] = 100
    qy: _WEIGHT = 1e5
    qu: _WEIGHT = 1.0
    qdu: _WEIGHT = 0.0
    ustar: Annotated[str, Choice(USTAR_MODES, quote=False)] = "feedforward"
    rv: _POSITIVE = 2.25e-4
    qw: _DIAGONAL = None
    p0: _DIAGONAL = None
    q_lead: _POSITIVE = 1e8
    p0_lead: _POSITIVE = 1e10
    cov_step: _POSITIVE = 1e-2
    qw_steps: Annotated[tuple[float, ...] | None, Nullable(ListOf(Number(), nonempty=True))] = None
    qw_flat: _PAIR = (1e-8, 1e-8)
    p0_flat: _PAIR = (1e-4, 1e-4)
    qw_scale: _POSITIVE = 1.0
    p0_scale: _POSITIVE = 1.0
    reference_sampling_time: Annotated[float | None, Nullable(Number(gt=0, finite_word=True))] = None
    kalman: Annotated[str, Choice(KALMAN_MODES, quote=False)] = "time_varying"
    kalman_start: Annotated[str, Choice(KALMAN_STARTS, quote=False)] = "prior"
    fast_path: Annotated[bool, Boolean()] = True
    lean: Annotated[bool, Boolean()] = True
    qp_solver: Annotated[str, Choice(CONSTRAINED_SOLVERS, quote=False)] = "piqp"
    delay: Annotated[int, Integer(ge=0, unit="samples")] = 0
    load_torque: Annotated[float | None, Nullable(Number(gt=0, unit="N m"))] = None
    load_bandwidth: Annotated[float | None, Nullable(Number(gt=0, unit="rad/s"))] = None


class FlatMPC(Controller):
    """Flat MPC of order p: Kalman estimate of (y, y', d_0..d_p), condensed QP over N steps, first input applied."""

    type_name = "flat_mpc"
    Params = FlatMPCParams
    has_estimator = True

    # Per-run state: set by _reset_state() and, in the lean loop, on entering the scheduled phase.
    _scheduled: bool
    _fused: bool
    _u_prev: float
    _xi: float
    _solves: int
    _fallbacks: int
    _fast: int
    _active_set: int
    _cert0: tuple[int, int, int]
    _xbuf: np.ndarray

    def __init__(self, context: ControlContext, *, label: str = "", **params: object) -> None:
        super().__init__(context, label=label, **params)
        p = self.params
        Ts, N, order = context.sampling_time, p.horizon, p.order
        A, B, C = prediction_model(context, order)
        self._delay = p.delay
        self._A, self._B = A, B[:, 0]
        self._lean = p.lean and p.fast_path and p.delay == 0
        self.kalman = flat_kalman_filter(context, p, label=self.label,
                                         freeze_tol=GAIN_FREEZE_TOL if self._lean else None)
        limits = context.constraints
        self.cqp: ConstrainedTrackingQP | None = None
        if limits.has_rows:
            # the rows of constrained_qp: rate, current (corrected (12) with the static tau_L of (17)), speed
            self.cqp = ConstrainedTrackingQP(
                A, B, C, horizon=N, qy=p.qy, qu=p.qu, qdu=p.qdu, u_min=context.u_min, u_max=context.u_max,
                rate_max=limits.rate_per_sample(Ts),
                current=None if limits.current_max is None else (current_row(context.params, A.shape[0]),
                                                                 limits.current_max),
                speed=limits.speed, current_soft=limits.current_soft, speed_soft=limits.speed_soft,
                slack_weight=limits.slack_weight, slack_norm=limits.slack_norm, solver=p.qp_solver)
            self.qp = self.cqp.base
        else:
            self.qp = TrackingQP(A, B, C, horizon=N, qy=p.qy, qu=p.qu, qdu=p.qdu, u_min=context.u_min,
                                 u_max=context.u_max, fast_path=p.fast_path, constrained=p.qp_solver,
                                 label=self.label)
        # Reference preview y*(k+1..k+N) and the flat feed-forward of the reference (analytic derivatives).
        n = context.n_steps
        t = np.arange(n + N + 1 + p.delay) * Ts
        y, dy, ddy = context.reference.evaluate(t)
        self._ref = y
        coeffs = FlatCoefficients.from_parameters(context.params)
        self._b = coeffs.b
        self._u_ff = (ddy + coeffs.a1 * dy + coeffs.a0 * y) / coeffs.b
        # Predicted disturbance xi(k+i|k) = C_xi Gamma^i d(k|k), i = 0..N-1, as a matrix on d.
        gamma = polynomial_chain(order)
        rows = np.empty((N, order + 1))
        row = np.zeros(order + 1)
        row[0] = 1.0
        for i in range(N):
            rows[i] = row
            row = row @ gamma
        self._xi_rows_over_b = rows / coeffs.b
        self._n_flat = 2
        self._feedforward = p.ustar == "feedforward"
        self._zero = np.zeros(N)
        self._tv: np.ndarray | None = None
        if self._lean:
            self._setup_lean()
        self._reset_state()  # the gain schedule is loaded by reset(), before a run, not when the controller is built

    # -- lean loop: everything time-invariant, once per run ----------------------------------------------------
    def _setup_lean(self) -> None:
        N, n_steps = self.params.horizon, self.context.n_steps
        gains = self.qp.gains
        Kx, Kr, Ku, Kp = gains["Kx"], gains["Kr"], gains["Ku"], gains["Kp"]
        Kxd = np.array(Kx, dtype=float)
        if self._feedforward:
            Kxd[:, self._n_flat:] -= Ku @ self._xi_rows_over_b
        self._Kxd = np.ascontiguousarray(Kxd)
        self._Kr = np.ascontiguousarray(Kr)
        self._Ku = np.ascontiguousarray(Ku)
        self._Kp = np.array(Kp) if self.params.qdu > 0.0 else None
        # Preview windows r(k) = ref[k+1 .. k+N], u_ff(k) = u_ff[k .. k+N-1]; where both are constant, w(k) is
        # rc Kr 1 + fc Ku 1, one precomputed vector per distinct (rc, fc): seg[k] indexes it, -1 = compute.
        ref, uff = self._ref, self._u_ff
        r_change = np.r_[0, np.cumsum(ref[1:] != ref[:-1])]  # r_change[j]: number of changes in ref[0..j]
        f_change = np.r_[0, np.cumsum(uff[1:] != uff[:-1])]
        k = np.arange(n_steps)
        r_const = r_change[k + N] == r_change[k + 1]
        f_const = f_change[k + N - 1] == f_change[k] if N > 1 else np.ones(n_steps, dtype=bool)
        if not self._feedforward:
            f_const = np.ones(n_steps, dtype=bool)
        kr1, ku1 = self._Kr.sum(axis=1), self._Ku.sum(axis=1)
        seg = np.full(n_steps, -1, dtype=np.int64)
        const = np.flatnonzero(r_const & f_const)
        rc = ref[const + 1]
        fc = uff[const] if self._feedforward else np.zeros(const.size)
        # runs of consecutive samples with the same (rc, fc); a few runs per reference profile
        change = (rc[1:] != rc[:-1]) | (fc[1:] != fc[:-1]) | (np.diff(const) != 1)
        starts = np.flatnonzero(np.r_[True, change]) if const.size else np.zeros(0, dtype=np.int64)
        ends = np.r_[starts[1:], const.size] if const.size else starts
        vectors: list[np.ndarray] = []
        index: dict[tuple[float, float], int] = {}
        for a, b in zip(starts.tolist(), ends.tolist(), strict=True):
            key = (float(rc[a]), float(fc[a]))
            i = index.get(key)
            if i is None:
                i = index[key] = len(vectors)
                w = key[0] * kr1 + key[1] * ku1 if self._feedforward else key[0] * kr1
                w.setflags(write=False)
                vectors.append(w)
            seg[const[a:b]] = i
        self._seg = seg.tolist()
        self._w_const = vectors
        self._moving_done = False
        self._w = np.empty(N)
        self._w_tmp = np.empty(N)
        self._U = np.empty(N)

    def _load_schedule(self) -> None:
        """The time-varying filter's gains are data-independent: ``G_k = [(I - K_k C) A, (I - K_k C) B, K_k]`` maps
        ``[x(k-1|k-1); u(k-1); y(k)]`` to ``x(k|k)`` for k = 1 .. frozen_at. Computed before the first sample (what a
        real-time implementation would store as a gain schedule; ``estimation.kalman_gain_schedule``, no recursion)
        and kept per process for the next runs with the same filter (other seeds)."""
        kf = self.kalman
        if kf.steady_state:
            self._tv = None
            return
        n_steps = self.context.n_steps

        def make() -> tuple[np.ndarray, int | None]:
            gains, frozen_at = kf.gain_schedule(n_steps)
            A, b, c = kf.model
            n = A.shape[0]
            IKc = np.eye(n)[None, :, :] - gains[:, :, None] * c[None, None, :]
            G = np.empty((gains.shape[0], n, n + 2))
            G[:, :, :n] = IKc @ A
            G[:, :, n] = IKc @ b
            G[:, :, n + 1] = gains
            G.setflags(write=False)
            return G, frozen_at

        self._tv, self._tv_frozen_at = _SCHEDULES.get(kf.fingerprint + str(n_steps).encode(), make)

    def _enter_fused(self, x: np.ndarray, u: float, K: np.ndarray | None = None) -> None:
        """The Kalman gain is constant from now on: one mat-vec per sample gives x(k|k) and U - w(k)."""
        n = x.size
        K = self.kalman.gain if K is None else K
        A, b, c = self.kalman.model
        IKc = np.eye(n) - np.outer(K, c)
        G = np.empty((n, n + 2))
        G[:, :n] = IKc @ A
        G[:, n] = IKc @ b
        G[:, n + 1] = K
        M = np.empty((n + self.params.horizon, n + 2))
        M[:n] = G
        M[n:] = self._Kxd @ G
        if self._Kp is not None:
            M[n:, n] += self._Kp
        self._M = M
        self._out = np.empty(n + self.params.horizon)
        self._z = np.empty(n + 2)
        self._z[:n] = x
        self._z[n] = u
        self._fused = True

    def _precompute_moving_windows(self) -> None:
        """w(k) for the samples whose preview windows move (the reference transitions plus N samples before them):
        one matrix product for all of them instead of two mat-vecs per sample (at most _MOVING_MAX floats)."""
        self._moving_done = True
        seg = np.array(self._seg)
        moving = np.flatnonzero(seg < 0)
        N = self.params.horizon
        if moving.size == 0 or moving.size * N > _MOVING_MAX:
            return
        from numpy.lib.stride_tricks import sliding_window_view

        table = sliding_window_view(self._ref[1:], N)[moving] @ self._Kr.T
        if self._feedforward:
            table += sliding_window_view(self._u_ff, N)[moving] @ self._Ku.T
        base = len(self._w_const)
        self._w_const = self._w_const + list(table)
        seg[moving] = base + np.arange(moving.size)
        self._seg = seg.tolist()

    def _window(self, k: int) -> np.ndarray:
        i = self._seg[k]
        if i >= 0:
            return self._w_const[i]
        N = self.params.horizon
        w = np.dot(self._Kr, self._ref[k + 1 : k + 1 + N], out=self._w)
        if self._feedforward:
            w += np.dot(self._Ku, self._u_ff[k : k + N], out=self._w_tmp)
        return w

    def _step_lean(self, k: int, y_meas: float) -> float:
        w = self._window(k)
        scheduled = False
        if self._fused:
            n = self._z.size - 2
            z = self._z
            z[n + 1] = y_meas
            out = np.dot(self._M, z, out=self._out)
            x = out[:n]
            U = out[n:]
            U += w
        elif self._scheduled:
            scheduled = True
            tv = self._tv
            if tv is None:  # _scheduled is only set while a gain schedule is loaded
                raise MotorbenchError(f"{self.label}: lean loop in its scheduled phase without a gain schedule")
            G_k = tv[k]
            n = self._z.size - 2
            z = self._z
            z[n + 1] = y_meas
            x = np.dot(G_k, z, out=self._xbuf)
            U = np.dot(self._Kxd, x, out=self._U)
            U += w
            if self._Kp is not None:
                U += self._Kp * self._u_prev
        else:
            x = self.kalman.update(y_meas)
            U = np.dot(self._Kxd, x, out=self._U)
            U += w
            if self._Kp is not None:
                U += self._Kp * self._u_prev
        self._xi = float(x[self._n_flat])
        lo, hi = self.context.u_min, self.context.u_max
        if self.cqp is not None:
            u = self._constrained(k, U, x)
        elif _min(U) >= lo and _max(U) <= hi:
            u = float(U[0])
            self._fast += 1
        else:
            sol = self.qp.solve_from_unconstrained(U)
            if sol.status == "fallback:non_finite_data":
                raise self._non_finite(k)
            self._solves += 1
            self._fallbacks += int(sol.fallback)
            self._active_set += sol.status == "active_set"
            u = float(sol.u[0])
            u = hi if u > hi else (lo if u < lo else u)
        if self._fused:
            z[:n] = x
            z[n] = u
        elif scheduled:
            if k == self._tv_frozen_at:  # the gain froze at this sample: constant from now on
                self._enter_fused(x, u, G_k[:, n + 1].copy())
            else:
                z[:n] = x
                z[n] = u
        else:
            self.kalman.predict(u)
            if self.kalman.constant_gain:
                self._enter_fused(x, u)
            elif self._tv is not None and k + 1 < self._tv.shape[0]:
                n = x.size
                self._z = np.empty(n + 2)
                self._z[:n] = x
                self._z[n] = u
                self._xbuf = np.empty(n)
                self._scheduled = True
        self._u_prev = u
        return u

    def _constrained(self, k: int, U: np.ndarray, x: np.ndarray) -> float:
        """u(k) from the constrained QP (constrained_qp; every plan fast-path exact or KKT-certified)."""
        cqp = self.cqp
        if cqp is None:  # only called when constraints are configured
            raise MotorbenchError(f"{self.label}: constrained step without a constrained QP")
        if not (np.all(np.isfinite(U)) and np.all(np.isfinite(x))):
            raise self._non_finite(k)
        try:
            sol = cqp.solve_from_unconstrained(U, x, self._u_prev)
        except SolverError as exc:
            raise SolverError(f"{self.label}: sample {k} (t = {k * self.context.sampling_time:g} s): {exc}") from None
        return self.saturate(float(sol.u[0]))

    def _non_finite(self, k: int) -> SolverError:
        return SolverError(f"{self.label}: the state estimate is non-finite at sample {k} "
                           f"(t = {k * self.context.sampling_time:g} s); the run is stopped rather than applying "
                           f"an arbitrary input")

    def reset(self) -> None:
        self._reset_state()
        if self._lean:
            self._load_schedule()
            if not self._moving_done:
                self._precompute_moving_windows()

    def _reset_state(self) -> None:
        self.kalman.reset()
        self._scheduled = False
        self._u_prev = 0.0
        self._xi = 0.0
        self._solves = 0
        self._fallbacks = 0
        self._fast = 0
        self._active_set = 0
        self._fused = False
        self._pending = [0.0] * self._delay  # inputs sent but not yet applied: u(k-d) .. u(k-1)
        # the QP's counters at the run's start
        self._cert0 = (self.qp.piqp_certified, self.qp.piqp_uncertified, self.qp.piqp_polished)
        if self.cqp is not None:
            self.cqp.reset()

    @property
    def state_estimate(self) -> np.ndarray:
        """x(k|k) of the latest step (a copy), whether the filter runs in ``kalman`` or fused (lean loop)."""
        if self._fused or self._scheduled:
            return self._z[: self._z.size - 2].copy()
        return self.kalman.x_filtered

    def step(self, k: int, y_meas: float, current_meas: float) -> float:
        if self._lean:
            return self._step_lean(k, y_meas)
        x = self.kalman.update(y_meas)
        self._xi = float(x[self._n_flat])
        N, dl = self.params.horizon, self._delay
        for u_sent in self._pending:  # x(k+d|k) through the inputs already sent
            x = self._A @ x + self._B * u_sent
        d = x[self._n_flat :]
        r = self._ref[k + dl + 1 : k + dl + 1 + N]
        if self._feedforward:
            ustar = self._u_ff[k + dl : k + dl + N] - self._xi_rows_over_b @ d
        else:
            ustar = self._zero
        if self.cqp is not None:
            u = self._constrained(k, self.qp.unconstrained(x, r, ustar, self._u_prev), x)
        else:
            sol = self.qp.solve(x, r, ustar, self._u_prev)
            if sol.status == "fallback:non_finite_data":
                raise self._non_finite(k)
            if sol.status == "fast_path":
                self._fast += 1
            else:
                self._solves += 1
                self._fallbacks += int(sol.fallback)
                self._active_set += sol.status == "active_set"
            u = self.saturate(float(sol.u[0]))
        if dl:
            self._pending.append(u)
            self.kalman.predict(self._pending.pop(0))  # the input the plant receives at k
        else:
            self.kalman.predict(u)
        self._u_prev = u
        return u

    @property
    def xi_hat(self) -> float:
        return self._xi

    def stats(self) -> dict[str, float]:
        # qp_fast_path: samples where the unconstrained plan was the optimum; qp_solves: samples where a bound was
        # violated, each on one path: the exact active set (qp_active_set), PIQP polished to its exact active set
        # (qp_piqp_polished), PIQP's own KKT-checked iterate (qp_piqp), or the clipped fallback (qp_fallbacks).
        if self.cqp is not None:  # constrained QP: steps per path (constrained_qp), qp_solves = all but the fast path
            out = self.cqp.stats()
            return {"qp_solves": sum(v for key, v in self.cqp.counts.items() if key != "fast_path"),
                    "qp_fallbacks": 0, **out}
        certified = self.qp.piqp_certified - self._cert0[0]
        uncertified = self.qp.piqp_uncertified - self._cert0[1]
        polished = self.qp.piqp_polished - self._cert0[2]
        return {"qp_fast_path": self._fast, "qp_solves": self._solves, "qp_fallbacks": self._fallbacks,
                "qp_active_set": self._active_set, "qp_piqp_polished": polished,
                "qp_piqp": certified + uncertified - polished, "qp_piqp_certified": certified,
                "qp_piqp_uncertified": uncertified}


def _diagonal(label: str, name: str, values: tuple[float, ...], n: int) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ParameterError(f"{label}: {name} must be a list of {n} finite numbers >= 0 (order + 3 entries), "
                             f"got {list(values)!r}")
    return np.diag(arr)


def flat_kalman_filter(context: ControlContext, p: FlatMPCParams, *, order: int | None = None,
                       label: str = "", freeze_tol: float | None = None) -> KalmanFilter:
    """The Kalman filter (69)-(72) of a flat MPC on the augmented model (66) of order ``order`` (default p.order).

    Qw and P(0) are the explicit ``qw``/``p0`` diagonals when given (and ``order`` is the configured one), else the
    scaling rule of (74)-(75). The order sweep (Sec. 4.6, Algorithm 1) builds one of these per order.
    ``freeze_tol`` is passed to ``KalmanFilter`` (None: the gain is time-varying throughout).
    """
    order = p.order if order is None else order
    A, B, C = prediction_model(context, order)
    qw, p0 = scaled_covariances(order, flat=tuple(p.qw_flat), q_lead=p.q_lead, p_lead=p.p0_lead,
                                step=p.cov_step, p_flat=tuple(p.p0_flat),
                                q_steps=None if p.qw_steps is None else tuple(p.qw_steps))
    if p.load_torque is not None:
        bandwidth = (p.load_bandwidth if p.load_bandwidth is not None
                     else load_bandwidth_default(context.params, context.sampling_time))
        q_diag, p_diag = load_covariances(context.params, context.sampling_time, order, load_torque=p.load_torque,
                                          load_bandwidth=bandwidth, reference_span=span(context.reference_samples()))
        qw, p0 = np.diag(q_diag), np.diag(p_diag)
    if p.qw is not None and order == p.order:
        qw = _diagonal(label, "qw", p.qw, A.shape[0])
    if p.p0 is not None and order == p.order:
        p0 = _diagonal(label, "p0", p.p0, A.shape[0])
    if p.reference_sampling_time is not None and p.load_torque is None:
        ratio = context.sampling_time / check_number(label, "reference_sampling_time", p.reference_sampling_time,
                                                     low=0.0, low_open=True)
        qw, p0 = qw.copy(), p0.copy()
        qw[:2, :2] *= ratio  # white noise on the flat states: variance per sample ~ Ts
        for j in range(order + 1):
            qw[2 + j, 2 + j] *= ratio ** (2 * j + 1)
            p0[2 + j, 2 + j] *= ratio ** (2 * j)
    if p.load_torque is not None:
        return KalmanFilter(A, B, C, qw, p.rv, p0, steady_state=p.kalman == "steady_state", freeze_tol=freeze_tol,
                            label=label)
    return KalmanFilter(A, B, C, p.qw_scale * qw, p.rv, p.p0_scale * p0, steady_state=p.kalman == "steady_state",
                        freeze_tol=freeze_tol, first_update=p.kalman_start == "prior", label=label)


def prediction_model(context: ControlContext, order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A_fA, B_fA, C_fA of (66) ((58) for order 0) on the ZOH flat model (55) of the design parameters."""
    flat = discrete_flat_model(context.params, context.sampling_time)
    return augmented_flat_model(flat.A, flat.B, flat.E, flat.C, order)
