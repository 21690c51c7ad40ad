"""The tracking QP of eqs. (27)-(32) with input-increment, armature-current and speed rows (docs/constraints.md).

Rows over the horizon (j = 0..N-1 for the inputs, the predicted samples k+1..k+N for the outputs):

    box      u_min <= u(k+j) <= u_max                                    hard (the actuator's range)
    rate     |u(k+j) - u(k+j-1)| <= du_max,  u(k-1) = the input applied at k-1   hard
    current  |i(k+j)| <= i_max,  i = c_i' x (an affine function of the predicted augmented state)   soft/hard
    speed    y_min <= y(k+j) <= y_max                                    soft/hard

The current row follows from the corrected (12), ``i = (J_e y' + b_e y + tau_L) / (eta k_m)``, with tau_L from the
predicted disturbance chain (17) by its static inversion ``tau_L = -(J_e L / R) xi`` (docs/model.md), so
``c_i = [b_e, J_e, -J_e L / R, 0 .. 0] / (eta k_m)`` on ``x = (y, y', d_0 .. d_p)``
(:func:`current_row`). Every row family is divided by its limit, so a slack is a violation relative to the limit.

Soft rows (exact penalty). A soft kind gets slacks ``s >= 0``: the rows read ``v <= 1 + s`` and the cost adds
``rho (s + s^2 / 2)`` per slack (the quadratic part keeps the QP strictly convex and vanishes with its gradient at
s = 0). ``slack_norm="max"`` (the default: one slack per kind, rho times the largest relative violation) or
``"sum"`` (one slack per sample, rho times the summed violation). Exactness: if the hard QP is feasible with
multipliers lambda* on that kind's rows, the soft QP has the same unique optimum with s = 0 whenever
``rho >= ||lambda*||_1`` ("max") or ``rho >= ||lambda*||_inf`` ("sum", the dual norms); then (U*, s = 0) with the
slack's bound multiplier ``rho - ||lambda*||`` >= 0 satisfies the soft QP's KKT conditions. ``stats()`` reports
the largest such norm met on the steps without slack, the margin actually used.

Solution paths, each counted in ``stats()`` (they sum to the steps):

    fast_path       the unconstrained plan satisfies every row: it is the optimum (all multipliers zero)
    active_set      the exact dual active set (:mod:`dual_active_set`), started from the previous step's working
                    set shifted by one sample, KKT-certified. Taken first by ``solver="active_set"`` with up to
                    ``max_iter`` working-set changes and by the default ``solver="piqp"`` with at most
                    ``qp.DEFAULT_PATH_STEPS`` (a bounded, cheap exact step; PIQP takes the steps where it does not
                    settle), as ``qp.TrackingQP`` does for the box-only QP; skipped by ``solver="piqp_direct"``
    piqp_polished   ``solver="piqp"``, the active set did not settle (``"piqp_direct"``: every step the fast path
                    does not settle): PIQP (dense, with the rows; the default general solver), then the active set
                    its multipliers identify solved exactly (the dual active set from there) and KKT-certified:
                    exact to rounding
    piqp            PIQP's own iterate, KKT-certified with ``KKT_PIQP`` (when polishing did not certify)
    last_resort     ``solver="active_set"`` did not settle in ``max_iter`` changes: PIQP + polishing as above

Exact solve: all rows one-sided, ``G z <= h`` on ``z = [U; s]``, ``H_z = diag(H, rho I)``. For a working set A,
``lambda_A = (G_A H_z^-1 G_A')^-1 (G_A z_unc - h_A)`` and ``z = z_unc - H_z^-1 G_A' lambda_A`` (z_unc the
unconstrained minimiser); ``M = G H_z^-1 G'`` is built once and the dual active set updates a Cholesky factor of
``M_AA`` row by row. A working set with exactly one row per sample (and the slack's bound) is a vertex: sorted by
sample its rows on U are lower triangular (the row of sample j involves u(k..k+j) only), so the plan and the
multipliers are two triangular solves, no factorisation (:meth:`ConstrainedTrackingQP._vertex`); on the recorded
limits-case3 sequence most shifted working sets are such vertices. A multiplier may be wrong-signed by at most
``LAMBDA_PLAN_TOL / max|(H_z^-1 G')_:i|`` (at most 1e-10 V of plan). Whatever the path, a plan the loop may apply is
either the fast-path optimum or KKT-certified (``kkt.check_kkt``); a hard QP that is infeasible, or a plan that
cannot be certified, raises ``SolverError`` (never a non-finite or out-of-bound input).

Compiled step: where motorbench/dual_kernel.c is built, the whole exact step (:meth:`_exact`: h, the row scales
and q from ``[x0; u_prev]``, the vertex try, else the dual active set from the shifted working set and
multipliers, then :meth:`_certify_rows`' wrong-sign test and ``check_kkt_rows``' verdict) is one call of
``dual_kernel.Step`` (``kernel=``; PIQP's polishing calls it with its start set), which also returns the next
step's warm-start state. It works on G's rows (CSR) in sample order: the vertex's substitutions without a gathered
block, b = G z_unc - h, and each lower row's product as its upper row's negation. The Python code here is its
reference and the fallback; tests/test_exact_step.py shows both give the same paths, counts and plans to ~1e-12 V.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import piqp
import scipy.linalg

from . import kernels
from .constraints import SLACK_NORMS
from .dual_active_set import KERNEL, PIVOT_MIN, VIOLATION_TOL, DualActiveSet, dual_kernel
from .errors import ParameterError, SolverError
from .kkt import KKT_EXACT, KKT_PIQP, KKTReport, check_kkt, check_kkt_rows
from .plant import MotorParameters
from .qp import CONSTRAINED_SOLVERS, DEFAULT_PATH_STEPS, TrackingQP, condense

_trtrs = scipy.linalg.lapack.get_lapack_funcs("trtrs", (np.empty(1),))
_max, _min, _sum = np.maximum.reduce, np.minimum.reduce, np.add.reduce

__all__ = ["KKT_EXACT", "KKT_PIQP", "ConstrainedSolution", "ConstrainedTrackingQP", "current_row"]

SOLVERS = CONSTRAINED_SOLVERS
#: Largest plan move [V] a wrong-signed multiplier of an exact (active-set) solve may stand for (see _lam_tol).
LAMBDA_PLAN_TOL = 1e-10
PATHS = ("fast_path", "active_set", "piqp_polished", "piqp", "last_resort")


def current_row(p: MotorParameters, n: int) -> np.ndarray:
    """c_i with ``i = c_i' x`` on the augmented flat state x = (y, y', d_0 .. d_p) of length n: the corrected (12)
    with the static inversion tau_L = -(J_e L / R) xi of (17) (load_gain cancels: xi and i see the same torque)."""
    c = np.zeros(n)
    c[0] = p.b_e
    c[1] = p.J_e
    c[2] = -p.J_e * p.L / p.R
    return c / (p.eta * p.k_m)


@dataclass(frozen=True)
class ConstrainedSolution:
    """One solved QP: the plan ``u`` (N,), slacks ``s``, multipliers ``lam`` of ``G z <= h`` (empty on the fast
    path), the path taken, active sets tried and the KKT report (None on the fast path)."""

    u: np.ndarray
    s: np.ndarray
    lam: np.ndarray
    status: str
    iterations: int
    kkt: KKTReport | None


@dataclass(frozen=True)
class _Family:
    """N rows ``lo <= P U + F x0 + f u_prev <= hi`` (normalised by the limit); ``soft``: the kind's slack index."""

    kind: str
    P: np.ndarray
    F: np.ndarray
    f: np.ndarray
    lo: float
    hi: float
    soft: bool


def _limit(name: str, value: object, label: str, *, positive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) or not math.isfinite(
            float(value)) or (positive and float(value) <= 0):
        what = "a finite number > 0" if positive else "a finite number"
        raise ParameterError(f"{label + ': ' if label else ''}{name} must be {what}, got {value!r}")
    return float(value)


class ConstrainedTrackingQP:
    """The tracking QP with the rows of the module docstring (box always; rate, current, speed when given).

    ``A, B, C``, ``horizon``, ``qy``, ``qu``, ``qdu``, ``u_min``, ``u_max`` as ``qp.TrackingQP`` (which supplies H
    and the unconstrained gains). ``rate_max`` [V per sample], ``current`` = (c_i (n,), i_max [A]),
    ``speed`` = (y_min, y_max) [rad/s] (None for an open side); ``current_soft``, ``speed_soft``; ``slack_weight``
    rho (cost units per unit relative violation), ``slack_norm``; ``solver`` "piqp" (default), "active_set" or
    "piqp_direct" (``qp.CONSTRAINED_SOLVERS``);
    ``max_iter`` of the active-set iteration. ``kernel``: run the exact step (:meth:`_exact`: the vertex, the dual
    active set, the certificate) as one call of the compiled kernel (``dual_kernel.Step``; None: when it is built,
    else the Python path, with a warning if the kernel refuses the data); the Python code is the reference.
    """

    def __init__(self, A, B, C, *, horizon: int, qy: float, qu: float, qdu: float = 0.0, u_min: float,
                 u_max: float, rate_max: float | None = None,
                 current: tuple[np.ndarray, float] | None = None,
                 speed: tuple[float | None, float | None] | None = None, current_soft: bool = True,
                 speed_soft: bool = True, slack_weight: float = 1e8, slack_norm: str = "max", solver: str = "piqp",
                 max_iter: int = 60, label: str = "", kernel: bool | None = None) -> None:
        self.label = label
        pre = self._pre = f"{label}: " if label else ""
        self.base = TrackingQP(A, B, C, horizon=horizon, qy=qy, qu=qu, qdu=qdu, u_min=u_min, u_max=u_max,
                               label=label)
        if solver not in SOLVERS:
            raise ParameterError(f"{pre}qp_solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
        if slack_norm not in SLACK_NORMS:
            raise ParameterError(f"{pre}slack_norm must be one of {', '.join(SLACK_NORMS)}, got {slack_norm!r}")
        self.rho = _limit("slack_weight", slack_weight, label)
        self.solver, self.slack_norm = solver, slack_norm
        self.max_iter = int(max_iter)
        N = self.horizon = self.base.horizon
        n = self.n = self.base.n
        self.u_min, self.u_max = self.base.u_min, self.base.u_max
        A_, B_, C_ = (np.asarray(M, dtype=float) for M in (A, B, C))
        B_, C_ = B_.reshape(n), C_.reshape(n)

        fams: list[_Family] = []
        if rate_max is not None:
            du = _limit("rate_max", rate_max, label)
            D = np.eye(N) - np.eye(N, k=-1)
            f = np.zeros(N)
            f[0] = -1.0
            fams.append(_Family("rate", D / du, np.zeros((N, n)), f / du, -1.0, 1.0, False))
        if current is not None:
            c_i, i_max = current
            i_max = _limit("current_max", i_max, label)
            c_i = np.asarray(c_i, dtype=float).reshape(n)
            phi, psi = condense(A_, B_, c_i, N)
            fams.append(_Family("current", psi / i_max, phi / i_max, np.zeros(N), -1.0, 1.0, bool(current_soft)))
        if speed is not None:
            y_lo, y_hi = speed
            lo = -math.inf if y_lo is None else _limit("speed_min", y_lo, label, positive=False)
            hi = math.inf if y_hi is None else _limit("speed_max", y_hi, label, positive=False)
            if not lo < hi:
                raise ParameterError(f"{pre}speed_min must be < speed_max, got {y_lo!r} and {y_hi!r}")
            scale = max(abs(v) for v in (lo, hi) if math.isfinite(v)) or 1.0
            phi, psi = self.base.phi_y, self.base.psi_y
            fams.append(_Family("speed", psi / scale, phi / scale, np.zeros(N), lo / scale, hi / scale,
                                bool(speed_soft)))
        self.families = fams
        if fams:  # the families' rows stacked, for the fast-path test
            self._P_st = np.ascontiguousarray(np.vstack([f.P for f in fams]))
            # [F, f] on xa = [x0; u_prev]: the rows' offsets F x0 + f u_prev in one mat-vec
            self._Fa_st = np.ascontiguousarray(np.vstack([np.c_[f.F, f.f] for f in fams]))
            self._lo_st = np.concatenate([np.full(N, f.lo) for f in fams])
            self._hi_st = np.concatenate([np.full(N, f.hi) for f in fams])
            # every family's rows |v| <= 1 (rate and current always, speed when symmetric): one test |v| <= 1
            self._unit_st = bool(np.all(self._lo_st == -1.0) and np.all(self._hi_st == 1.0))
        self.kinds = tuple(f.kind for f in fams)

        # slack columns: one per soft kind ("max") or one per sample and soft kind ("sum")
        soft_kinds = [f.kind for f in fams if f.soft]
        per = 1 if slack_norm == "max" else N
        self.ns = per * len(soft_kinds)
        nz = self.nz = N + self.ns
        rows_G: list[np.ndarray] = []
        rows_h0: list[np.ndarray] = []
        rows_F: list[np.ndarray] = []
        rows_f: list[np.ndarray] = []
        self._shift: list[slice] = []  # blocks of N rows indexed by sample (shifted by one on a warm start)
        self._fam_rows: list[tuple[slice | None, slice | None]] = []
        r = 0

        def add(Gu, h0, F, f, slack_col):
            nonlocal r
            G = np.zeros((N, nz))
            G[:, :N] = Gu
            if slack_col is not None:
                G[np.arange(N), slack_col] = -1.0
            rows_G.append(G)
            rows_h0.append(h0)
            rows_F.append(F)
            rows_f.append(f)
            sl = slice(r, r + N)
            self._shift.append(sl)
            r += N
            return sl

        eye = np.eye(N)
        add(eye, np.full(N, self.u_max), np.zeros((N, n)), np.zeros(N), None)
        add(-eye, np.full(N, -self.u_min), np.zeros((N, n)), np.zeros(N), None)
        self._box_rows = 2 * N
        soft_index = 0
        for fam in fams:
            col = None
            if fam.soft:
                col = N + soft_index * per + (np.zeros(N, dtype=int) if per == 1 else np.arange(N))
                soft_index += 1
            up = add(fam.P, np.full(N, fam.hi), -fam.F, -fam.f, col) if math.isfinite(fam.hi) else None
            dn = add(-fam.P, np.full(N, -fam.lo), fam.F, fam.f, col) if math.isfinite(fam.lo) else None
            self._fam_rows.append((up, dn))
        self._soft_rows = np.zeros(r, dtype=bool)
        for fam, (up, dn) in zip(fams, self._fam_rows, strict=True):
            for sl in (up, dn):
                if fam.soft and sl is not None:
                    self._soft_rows[sl] = True
        if self.ns:  # -s <= 0
            G = np.zeros((self.ns, nz))
            G[np.arange(self.ns), N + np.arange(self.ns)] = -1.0
            rows_G.append(G)
            rows_h0.append(np.zeros(self.ns))
            rows_F.append(np.zeros((self.ns, n)))
            rows_f.append(np.zeros(self.ns))
            if per == N:
                self._shift.extend(slice(r + j * N, r + (j + 1) * N) for j in range(len(soft_kinds)))
            r += self.ns
        self._soft_rows = np.r_[self._soft_rows, np.zeros(self.ns, dtype=bool)]
        self._soft_index = np.flatnonzero(self._soft_rows)
        self._soft_f = self._soft_rows.astype(float)
        # the family of each soft row
        kind_of = np.full(r, -1)
        for i, (fam, rows) in enumerate(zip(fams, self._fam_rows, strict=True)):
            for sl in rows:
                if fam.soft and sl is not None:
                    kind_of[sl] = i
        # per soft kind, a 0/1 row over all rows: masks @ lam are the kinds' multiplier sums (the "max" norm's)
        self._soft_masks = np.ascontiguousarray(np.array([kind_of == i for i in np.unique(kind_of[kind_of >= 0])],
                                                         dtype=float).reshape(-1, r))
        self.m = r
        self.G = np.ascontiguousarray(np.vstack(rows_G))
        self._h0 = np.concatenate(rows_h0)
        # h = h0 + Fx x0 + fp u_prev = h0 + [Fx, fp] [x0; u_prev]
        self._Fxa = np.ascontiguousarray(np.c_[np.vstack(rows_F), np.concatenate(rows_f)])
        for M in (self.G, self._h0, self._Fxa):
            M.setflags(write=False)

        H = np.array(self.base.hessian)
        Hz = np.zeros((nz, nz))
        Hz[:N, :N] = H
        Hz[N:, N:] = self.rho * np.eye(self.ns)
        self.Hz = Hz
        Hinv = np.zeros((nz, nz))
        Hinv[:N, :N] = scipy.linalg.cho_solve(scipy.linalg.cho_factor(H, lower=True), np.eye(N))
        Hinv[N:, N:] = np.eye(self.ns) / self.rho
        self._W = np.ascontiguousarray(Hinv @ self.G.T)  # H_z^-1 G'
        self._WT = np.ascontiguousarray(self._W.T)  # row gathers (a working set's rows) are the cheap ones
        # A wrong-signed multiplier lambda_i < 0 of an exact solve moves the plan by about |lambda_i| max|W_:i|
        # (releasing row i); the exact paths accept it only down to LAMBDA_PLAN_TOL volts of such a move.
        self._lam_tol = LAMBDA_PLAN_TOL / np.maximum(np.max(np.abs(self._W), axis=0), 1e-300)
        M = self.G @ self._W
        self._M = np.ascontiguousarray(0.5 * (M + M.T))
        self._lam_min = float(min(np.linalg.eigvalsh(H)[0], self.rho))
        self._H = np.ascontiguousarray(H)
        self._Gu = np.ascontiguousarray(self.G[:, :N])  # the rows on U (the slacks' columns dropped)
        self._das = DualActiveSet(self._M, self._WT, self.G)
        # warm start: row i of a per-sample block takes row i + 1 of the previous step's set (the last keeps its own)
        src = np.arange(self.m)
        for sl in self._shift:
            src[sl.start:sl.stop - 1] += 1
        self._src = src
        self._sample = np.full(self.m, -1)  # the sample of each per-sample row (-1: the slacks' bound rows)
        for sl in self._shift:
            self._sample[sl] = np.arange(N)
        # the vertex solve's slot of each row: its sample, the slack's bound N (only used with one slack)
        self._slot = np.where(self._sample >= 0, self._sample, N)
        last = np.zeros(self.m, dtype=bool)
        for fam, rows in zip(fams, self._fam_rows, strict=True):
            for sl in rows:
                if fam.kind == "rate" and sl is not None:
                    last[sl] = True
        self._order = np.r_[np.flatnonzero(~last), np.flatnonzero(last)]
        self._src_order = self._src[self._order]  # the warm start's source rows, in the factor's order
        # G [u; 0] = sign * w[src] with w = [u; P_st u; 0]: every row on U is +-a box row or +-a family row (the
        # slacks' bound rows are 0 on U); the vertex certificate's primal feasibility on every row from the stacked
        # families' mat-vec (a third of G's entries, and warm from the fast-path test) instead of G z
        nf = len(fams)
        self._w = np.zeros(N + nf * N + 1)
        src = np.full(self.m, N + nf * N, dtype=np.intp)
        sign = np.zeros(self.m)
        src[:N] = src[N:2 * N] = np.arange(N)
        sign[:N], sign[N:2 * N] = 1.0, -1.0
        for i, (up, dn) in enumerate(self._fam_rows):
            for sl, sg in ((up, 1.0), (dn, -1.0)):
                if sl is not None:
                    src[sl] = N + i * N + np.arange(N)
                    sign[sl] = sg
        self._w_src, self._w_sign = src, sign

        # the last accepted exact solve, for the next step's warm start: its working rows, their multipliers and
        # whether the rows are a vertex's (in slot order); None after the fast path or PIQP's own iterate
        self._prev: tuple[np.ndarray, np.ndarray, bool] | None = None
        self._no_slack = np.zeros(0)
        self._no_slack.setflags(write=False)
        self.counts = dict.fromkeys(PATHS, 0)
        self.soft_steps = 0  # steps whose plan uses a slack > 0
        self.soft_multiplier_max = 0.0  # largest dual norm of the soft rows' multipliers on steps without slack

        # PIQP: the non-box rows as G, the box on U and s >= 0 as bounds.
        self._solver = piqp.DenseSolver()
        st = self._solver.settings
        st.verbose = False
        st.eps_abs, st.eps_rel = 1e-10, 1e-14
        st.eps_duality_gap_abs, st.eps_duality_gap_rel = 1e-10, 1e-14
        st.max_iter = 250
        nb = slice(self._box_rows, self.m - self.ns)
        self._nb = nb
        Gnb = np.asfortranarray(self.G[nb])
        x_l = np.r_[np.full(N, self.u_min), np.zeros(self.ns)]
        x_u = np.r_[np.full(N, self.u_max), np.full(self.ns, np.inf)]
        self._solver.setup(P=np.asfortranarray(Hz), c=np.zeros(nz), G=Gnb if Gnb.shape[0] else None,
                           h_u=np.zeros(Gnb.shape[0]) if Gnb.shape[0] else None, x_l=x_l, x_u=x_u)
        self._has_g_rows = Gnb.shape[0] > 0

        self._step: Any = None  # the kernel's dual_kernel.Step, made when the kernel is first switched on
        self._kernel = False
        if kernel is None and KERNEL:
            try:
                self.kernel = True
            except (TypeError, ValueError) as e:  # a module that does not take this data: the Python path
                warnings.warn(f"motorbench.dual_kernel refused the constrained QP's data ({e}); the Python path is "
                              f"used", stacklevel=2)
        elif kernel:
            self.kernel = True

    @property
    def kernel(self) -> bool:
        """Whether the exact step runs in the compiled kernel (True) or in the Python code; may be switched."""
        return self._kernel

    @kernel.setter
    def kernel(self, on: bool) -> None:
        if on and self._step is None:
            if dual_kernel is None:
                raise RuntimeError(kernels.not_built("dual_kernel"))
            intp = np.intp
            # each lower row's entries on U are its upper row's negated (box, and each family with both sides)
            twin = np.full(self.m, -1, dtype=intp)
            N = self.horizon
            twin[N:2 * N] = np.arange(N)
            for up, dn in self._fam_rows:
                if up is not None and dn is not None:
                    twin[dn] = np.arange(up.start, up.stop)
            tol = (KKT_EXACT.primal, KKT_EXACT.dual, KKT_EXACT.stationarity, KKT_EXACT.complementarity)
            self._step = dual_kernel.Step(
                self._das.problem, self._H, np.ascontiguousarray(self._h0), self._Fxa,
                np.ascontiguousarray(self._order, dtype=intp), np.ascontiguousarray(self._src, dtype=intp),
                np.ascontiguousarray(self._slot, dtype=intp), twin, np.ascontiguousarray(self._lam_tol),
                np.ascontiguousarray(self._soft_f), self.ns, self.rho, self._das.room, PIVOT_MIN, VIOLATION_TOL, tol)
        self._kernel = bool(on)

    # ------------------------------------------------------------------------------------------------------
    @property
    def gains(self) -> dict[str, np.ndarray]:
        return self.base.gains

    def reset(self) -> None:
        self._prev = None
        self.counts = dict.fromkeys(PATHS, 0)
        self.soft_steps = 0
        self.soft_multiplier_max = 0.0

    def stats(self) -> dict[str, float]:
        out: dict[str, float] = {f"qp_{k}": v for k, v in self.counts.items()}
        out["qp_soft_steps"] = self.soft_steps
        out["qp_soft_multiplier_max"] = self.soft_multiplier_max
        return out

    def multipliers(self, lam: np.ndarray, kind: str) -> np.ndarray:
        """The multipliers of one row kind ("box", "rate", "current", "speed"), upper rows then lower rows."""
        if kind == "box":
            return lam[: self._box_rows]
        parts = [lam[sl] for fam, rows in zip(self.families, self._fam_rows, strict=True) if fam.kind == kind
                 for sl in rows if sl is not None]
        return np.concatenate(parts) if parts else np.zeros(0)

    def rhs(self, x0: np.ndarray, u_prev: float) -> np.ndarray:
        """h of ``G z <= h`` for the state x0 and the input applied at k-1."""
        return self._h0 + self._Fxa @ np.r_[np.asarray(x0, dtype=float).reshape(self.n), float(u_prev)]

    def rows_satisfied(self, U: np.ndarray, x0: np.ndarray, u_prev: float) -> bool:
        """True when the plan U (with zero slacks) satisfies every row, box included."""
        if not (U.min() >= self.u_min and U.max() <= self.u_max):
            return False
        for fam in self.families:
            v = fam.P @ U + fam.F @ x0 + fam.f * u_prev
            if not (v.min() >= fam.lo and v.max() <= fam.hi):
                return False
        return True

    def _satisfied(self, U: np.ndarray, xa: np.ndarray) -> bool:
        """:meth:`rows_satisfied` with the families' rows stacked (two mat-vecs; the fast-path test of every step),
        for ``xa = [x0; u_prev]``."""
        if not (_min(U) >= self.u_min and _max(U) <= self.u_max):
            return False
        if not self.families:
            return True
        v = self._P_st @ U
        v += self._Fa_st @ xa
        if self._unit_st:
            return bool(_max(np.abs(v, out=v)) <= 1.0)
        return bool(_min(v - self._lo_st) >= 0.0 and _max(v - self._hi_st) <= 0.0)

    def solve(self, x0, r, ustar, u_prev: float = 0.0) -> ConstrainedSolution:
        """The QP for state x0, references r (N,), input target u* and the input applied at k-1."""
        U = self.base.unconstrained(x0, r, ustar, u_prev)
        return self.solve_from_unconstrained(U, np.asarray(x0, dtype=float), float(u_prev))

    def solve_from_unconstrained(self, u_unc: np.ndarray, x0: np.ndarray, u_prev: float) -> ConstrainedSolution:
        """As :meth:`solve`, from the unconstrained plan ``u_unc = -H^-1 g`` (the lean loop's gains)."""
        u_unc = np.ascontiguousarray(u_unc, dtype=float)
        n = self.n
        xa = np.empty(n + 1)
        xa[:n] = np.asarray(x0, dtype=float).reshape(n)
        xa[n] = u_prev
        # a NaN or inf anywhere makes the sums non-finite (finite entries would overflow only beyond ~1e307)
        if not math.isfinite(float(_sum(u_unc)) + float(_sum(xa))):
            raise SolverError(f"{self._pre}the QP data are non-finite (state estimate or plan)")
        if self._satisfied(u_unc, xa):  # with zero slacks every row holds: the optimum
            self.counts["fast_path"] += 1
            self._prev = None
            return ConstrainedSolution(u=u_unc.copy(), s=np.zeros(self.ns), lam=np.zeros(0), status="fast_path",
                                       iterations=0, kkt=None)
        steps = self.max_iter if self.solver == "active_set" else min(self.max_iter, DEFAULT_PATH_STEPS)
        if self._kernel:  # the exact step in one kernel call; h, rs, q only where PIQP must take over
            sol = None if self.solver == "piqp_direct" else self._exact_kernel(u_unc, xa, None, None, "active_set",
                                                                               0, steps)
            if sol is None:
                h, rs, q, z_unc = self._data(u_unc, xa)
                sol = self._piqp(q, h, rs, z_unc, xa, last_resort=self.solver == "active_set")
            self._record(sol)
            return sol
        h, rs, q, z_unc = self._data(u_unc, xa)
        sol = None
        if self.solver != "piqp_direct":
            sol = self._exact(z_unc, h, rs, q, None, "active_set", 0, steps)
        if sol is None:
            sol = self._piqp(q, h, rs, z_unc, xa, last_resort=self.solver == "active_set")
        self._record(sol)
        return sol

    def _data(self, u_unc: np.ndarray, xa: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """h, the row scales 1 + |h| (KKT certificate, dual active set), q and z_unc of ``xa = [x0; u_prev]`` and the
        unconstrained plan."""
        h = self._Fxa @ xa
        h += self._h0
        rs = np.abs(h)
        rs += 1.0
        N = self.horizon
        if self.ns:
            z_unc = np.full(self.nz, -1.0)  # the slacks' unconstrained minimiser: rho (s + s^2/2) at s = -1
            z_unc[:N] = u_unc
            q = np.full(self.nz, self.rho)
            np.negative(self._H @ u_unc, out=q[:N])
        else:  # z = U (read only below)
            z_unc = u_unc
            q = self._H @ u_unc
            np.negative(q, out=q)
        return h, rs, q, z_unc

    def _exact_kernel(self, u_unc: np.ndarray, xa: np.ndarray, start: np.ndarray | None,
                      start_lam: np.ndarray | None, status: str, tries: int,
                      max_steps: int) -> ConstrainedSolution | None:
        """:meth:`_exact` by one call of the compiled kernel (``dual_kernel.Step.solve``: the same vertex try, dual
        active set, certificate and warm-start state; h, rs and q from ``xa`` there)."""
        prev = self._prev
        m, N = self.m, self.horizon
        cap = max(m if start is None else max(start.size, m), self.nz) + 1
        z, lam, lamk, rep = np.empty(self.nz), np.empty(m), np.empty(cap), np.empty(4)
        idx = np.empty(cap, dtype=np.intp)
        if start is not None:
            start = np.ascontiguousarray(start, dtype=np.intp)
        if start_lam is not None:
            start_lam = np.ascontiguousarray(start_lam, dtype=float)
        if prev is None:
            got = self._step.solve(u_unc, xa, start, start_lam, None, None, False, max_steps, tries, z, lam, idx,
                                   lamk, rep)
        else:
            got = self._step.solve(u_unc, xa, start, start_lam, prev[0], prev[1], prev[2], max_steps, tries, z, lam,
                                   idx, lamk, rep)
        if got is None:
            return None
        path, k, iterations = got
        self._prev = (idx[:k], lamk[:k], path == 1)
        primal, dual, stationarity, complementarity = rep.tolist()
        u = np.maximum(z[:N], self.u_min)  # within 1e-9 (1 + |u_max|) of the box by the check
        np.minimum(u, self.u_max, out=u)
        report = KKTReport(primal, dual, stationarity, complementarity, True)
        return ConstrainedSolution(u=u, s=np.maximum(z[N:], 0.0) if self.ns else self._no_slack, lam=lam,
                                   status=status, iterations=iterations, kkt=report)

    # ------------------------------------------------------------------------------------------------------
    def _start(self, u_unc: np.ndarray, h: np.ndarray) -> np.ndarray:
        """The start working set: the previous step's, shifted by one sample (row j now is row j + 1 of the
        previous step; index arithmetic on the per-sample blocks), else the rows the unconstrained plan with zero
        slacks violates and the slacks' bounds."""
        # in the factor's order: the rate rows last, the ones a warm start most often gets wrong (their runs move);
        # a leaving row then refactors only the short block behind it
        if self._prev is not None:
            a = np.zeros(self.m, dtype=bool)
            a[self._prev[0]] = True
            return self._order[a[self._src_order]]
        a = self._Gu @ u_unc > h  # G z > h at z = [u_unc; 0]
        a[self.m - self.ns:] = True
        return self._order[a[self._order]]

    def _vertex(self, A: np.ndarray | None, h: np.ndarray, rs: np.ndarray,
                q: np.ndarray) -> tuple[np.ndarray, ...] | None:
        """The plan, the rows and their multipliers of a working set with one row per sample (and the slack's bound,
        if there is one slack): sorted by sample, the rows on U form a lower-triangular matrix (row j involves
        u(k..k+j)), so ``G_A u = h_A`` and ``G_A' lambda_A = H (u_unc - u)`` are two triangular solves (no
        factorisation); the slack's bound takes ``rho - sum of the soft rows' multipliers`` (stationarity in s at
        s = 0). Also returns the certificate's products by the same blocks (``check_kkt_rows``' terms: rows H_z z, q
        and G' lambda; and the scaled row violations (G z - h) / rs on every row); None for any other working set
        (``A`` None: the previous vertex's rows shifted by one sample)."""
        N = self.horizon
        k = N + self.ns  # N rows on U (and the slack's bound)
        if A is None:  # the previous vertex shifted by one sample: row j is the previous row j + 1 (index - 1 in its
            # block), the last sample keeps its own; again one row per slot
            old = self._prev[0]  # type: ignore[index]
            sel = old.copy()
            np.subtract(old[1:N], 1, out=sel[:N - 1])
        else:
            if A.size != k:
                return None
            # k rows, and every slot (a sample, or the slack's bound: slot N) gets one: then each has exactly one
            sel = np.full(k, -1, dtype=np.intp)
            sel[self._slot[A]] = A
            if _min(sel) < 0:
                return None
        rows = sel[:N]  # in sample order
        GT = self._Gu.take(rows, axis=0).T  # Fortran-ordered view of G_A (upper triangular as G_A')
        u, info = _trtrs(GT, h[rows], lower=0, trans=1)
        if info != 0:
            return None
        # the certificate's stationarity terms in place: rows H_z z, q and G' lambda (check_kkt_rows' terms)
        terms = np.empty((3, self.nz))
        Hu = terms[0, :N]
        np.dot(self._H, u, out=Hu)
        terms[1] = q
        rhs = q[:N] + Hu  # -H (u_unc - u), as q_U = -H u_unc
        np.negative(rhs, out=rhs)
        lamU, info = _trtrs(GT, rhs, lower=0)
        if info != 0:
            return None
        np.dot(GT, lamU, out=terms[2, :N])  # G' lambda from the gathered block: G_A,U' lambda_U
        if self.ns:
            terms[0, N:] = 0.0  # the slack's part of H_z z at s = 0
            z = np.zeros(self.nz)
            z[:N] = u
            lam = np.empty(k)
            lam[:N] = lamU
            soft = float(lamU @ self._soft_f[rows])  # the soft rows' multipliers (their slack entry is -1)
            lam[N] = self.rho - soft
            terms[2, N] = -soft - float(lam[N])  # the slack's column of G' lambda: -1 on the soft rows and its bound
        else:  # z = U
            z, lam = u, lamU
        # (G z - h) / (1 + |h|) on every row, z = [u; 0]
        w = self._w
        w[:N] = u
        if self.families:
            np.dot(self._P_st, u, out=w[N:-1])
        v = w.take(self._w_src)
        v *= self._w_sign
        v -= h
        v /= rs
        return z, sel, lam, terms, v

    def _exact(self, z_unc, h, rs, q, start: np.ndarray | None, status: str, tries: int, max_steps: int,
               start_lam: np.ndarray | None = None) -> ConstrainedSolution | None:
        """The dual active-set solve (dual_active_set) from ``start`` (None: :meth:`_start`, the previous step's set
        shifted by one sample, or the rows the unconstrained plan violates), KKT-certified; None if it did not
        settle in ``max_steps`` working-set changes or its plan fails the certificate. A start with one row per
        sample is first solved as a vertex (:meth:`_vertex`) and accepted if it passes the certificate.
        ``start_lam``: multipliers (one per row) the dual leaves phase 1 from; by default the previous exact
        solve's, shifted by one sample."""
        prev = self._prev
        if start is None and (prev is None or not prev[2]):
            start = self._start(z_unc[:self.horizon], h)
        if prev is not None and self.ns <= 1:
            # a previous vertex shifted is one again: solved from its rows without forming the start set (start None)
            vert = self._vertex(start, h, rs, q)
            if vert is not None:
                sol = self._certify_rows(vert[0], vert[1], vert[2], q, h, rs, status, tries + 1,
                                         violation=vert[4], terms=vert[3])
                if sol is not None:
                    self._prev = (vert[1], vert[2], True)
                    return sol
        if start is None:
            start = self._start(z_unc[:self.horizon], h)
        b = self.G @ z_unc  # the dual's linear term (not needed when the vertex solve is accepted)
        b -= h
        if start_lam is None and prev is not None:  # the previous multipliers, shifted as the working set is
            lam_prev = np.zeros(self.m)
            lam_prev[prev[0]] = prev[1]
            start_lam = lam_prev.take(self._src)
        res = self._das.solve(b, z_unc, start, rs, max_steps=max_steps, start_lam=start_lam)
        if res is None:
            return None
        sol = self._certify_rows(res.z, res.idx, res.lam, q, h, rs, status, tries + res.steps + 1,
                                 violation=res.violation)
        if sol is not None:
            self._prev = (res.idx, res.lam, False)
        return sol

    def _certify_rows(self, z, idx, lam_idx, q, h, rs, status, iterations, **products) -> ConstrainedSolution | None:
        """An exact solve's (z, multipliers on the rows idx) certified by ``kkt.check_kkt_rows`` with ``KKT_EXACT``
        (the same verdict as ``check_kkt`` on the scattered multipliers) and the wrong-sign plan tolerance;
        ``products``: the solve's own G z - h, H_z z, G' lambda or all stationarity terms (``check_kkt_rows``'s
        keywords)."""
        if lam_idx.size and float(_min(lam_idx)) < 0.0 and bool(np.any(lam_idx < -self._lam_tol[idx])):
            return None
        rep = check_kkt_rows(self.Hz, q, self.G, h, z, idx, lam_idx, rs, KKT_EXACT, **products)
        if not rep.ok:
            return None
        lam = np.zeros(self.m)
        lam[idx] = lam_idx
        N = self.horizon
        u = np.maximum(z[:N], self.u_min)  # within 1e-9 (1 + |u_max|) of the box by the check
        np.minimum(u, self.u_max, out=u)
        return ConstrainedSolution(u=u, s=np.maximum(z[N:], 0.0) if self.ns else self._no_slack, lam=lam,
                                   status=status, iterations=iterations, kkt=rep)

    def _certify_piqp(self, z, lam, q, h, status, iterations) -> ConstrainedSolution | None:
        """PIQP's (z, lambda >= 0) certified by ``kkt.check_kkt`` with ``KKT_PIQP``."""
        rep = check_kkt(self.Hz, q, self.G, h, z, lam, KKT_PIQP)
        if not rep.ok:
            return None
        N = self.horizon
        u = z[:N].clip(self.u_min, self.u_max)  # within 1e-9 (1 + |u_max|) of the box by the check
        return ConstrainedSolution(u=u, s=np.maximum(z[N:], 0.0), lam=lam, status=status, iterations=iterations,
                                   kkt=rep)

    def _piqp(self, q, h, rs, z_unc, xa, *, last_resort: bool) -> ConstrainedSolution:
        N, nb = self.horizon, self._nb
        if self._has_g_rows:
            self._solver.update(c=q, h_u=np.ascontiguousarray(h[nb]))
        else:
            self._solver.update(c=q)
        status = self._solver.solve()
        res = self._solver.result
        if status == piqp.PIQP_PRIMAL_INFEASIBLE:
            hard = [f.kind for f in self.families if not f.soft]
            raise SolverError(f"{self._pre}the constrained QP is infeasible: no plan keeps the hard "
                              f"{', '.join(['input box', *hard])} rows; make the state constraints soft "
                              f"(constraints.*_soft: true) or relax the limits")
        if status != piqp.PIQP_SOLVED:
            raise SolverError(f"{self._pre}PIQP did not solve the constrained QP ({status.name})")
        z = np.array(res.x, dtype=float)
        lam = np.zeros(self.m)
        zbu, zbl = np.array(res.z_bu), np.array(res.z_bl)
        lam[:N] = zbu[:N]
        lam[N:2 * N] = zbl[:N]
        if self._has_g_rows:
            lam[nb] = np.array(res.z_u)
        if self.ns:
            lam[self.m - self.ns:] = zbl[N:]
        resid = h - self.G @ z
        scale = max(1.0, float(np.max(np.abs(lam))))
        guess = np.flatnonzero(lam / scale > resid / rs)
        status_exact = "last_resort" if last_resort else "piqp_polished"
        if self._kernel:
            sol = self._exact_kernel(z_unc[:N], xa, guess, lam, status_exact, int(res.info.iter), self.max_iter)
        else:
            sol = self._exact(z_unc, h, rs, q, guess, status_exact, int(res.info.iter), self.max_iter, start_lam=lam)
        if sol is not None:
            return sol
        sol = self._certify_piqp(z, np.maximum(lam, 0.0), q, h, "last_resort" if last_resort else "piqp",
                                 int(res.info.iter))
        if sol is None:
            rep = check_kkt(self.Hz, q, self.G, h, z, lam, KKT_PIQP)
            raise SolverError(f"{self._pre}the constrained QP's solution failed its KKT check ({rep.describe()})")
        self._prev = None
        return sol

    def _record(self, sol: ConstrainedSolution) -> None:
        self.counts[sol.status] += 1
        if self.ns == 0:
            return
        if float(_max(sol.s)) > 1e-9:
            self.soft_steps += 1
            return
        if self._soft_index.size:
            if self.slack_norm == "sum":
                norm = float(_max(sol.lam[self._soft_index]))
            else:  # the largest sum over one soft kind's rows
                norm = float(_max(self._soft_masks @ sol.lam))
            self.soft_multiplier_max = max(self.soft_multiplier_max, norm)
