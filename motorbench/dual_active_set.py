"""Exact dual active-set solve of a strictly convex QP from its unconstrained minimiser (docs/constraints.md).

QP: ``min 1/2 z'Hz + q'z  s.t.  G z <= h`` with H positive definite and ``z_unc = -H^-1 q``. With
``W = H^-1 G'`` and ``M = G W`` (built once by the caller), multipliers ``lambda >= 0`` give the plan
``z = z_unc - W lambda``, and the QP's dual is the bound-constrained problem

    min_{lambda >= 0}  1/2 lambda' M lambda - b' lambda,   b = G z_unc - h,

whose optimality conditions (``lambda >= 0``, ``v = b - M lambda = G z - h <= 0``, ``lambda' v = 0``) are the QP's
KKT conditions (stationarity holds by construction). :class:`DualActiveSet` solves it with Lawson and Hanson's
active-set scheme (the NNLS structure of Goldfarb and Idnani's dual method): from a start working set (rows held
with equality; the receding-horizon caller passes the previous step's set shifted by one sample), negative
multipliers leave; then the most violated row joins, and a multiplier that would turn negative stops the step at
zero and leaves (each step lowers the dual objective, so no cycling). A joining row that depends on the working
rows (``M_WW`` would be singular) takes a pure dual step instead, which drives one working multiplier to zero; if
none can reach zero the QP is infeasible.

Cost per step: the Cholesky factor ``L`` of ``M_WW`` is built once (LAPACK ``potrf``); a joining row grows it by
one row (one triangular solve, no factorisation); a leaving row refactors only the block behind it (or the whole
factor when that is cheaper). Each solve is two triangular solves through LAPACK's ``trtrs`` (scipy.linalg.lapack,
no argument checking), and the violation of every row is one mat-vec ``G (W_W lambda_W)``; ``M`` itself is only
gathered on the working rows. A warm start that is nearly right leaves phase 1 one row at a time (the most
negative multiplier first).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg

__all__ = ["DualActiveSet", "DualResult"]

#: A row joins as independent of the working rows when its Cholesky pivot keeps this share of its diagonal
#: (d^2 > PIVOT_MIN M_jj: the row's angle to the working rows' span, in the M metric, above ~1e-6 rad).
PIVOT_MIN = 1e-12

_potrf, _trtrs = scipy.linalg.lapack.get_lapack_funcs(("potrf", "trtrs"), (np.empty(1),))


class DualResult:
    """The settled working set ``idx`` (row indices), its multipliers ``lam`` (aligned with idx), the plan ``z``
    and ``dz = W_W lam`` (so ``z = z_unc - dz``), the number of working-set changes ``steps`` and the last
    violation vector ``violation = (G z - h) / row_scale`` on every row (computed as ``(b - G dz) / row_scale``)."""

    __slots__ = ("dz", "idx", "lam", "steps", "violation", "z")

    def __init__(self, idx: np.ndarray, lam: np.ndarray, z: np.ndarray, dz: np.ndarray, steps: int,
                 violation: np.ndarray) -> None:
        self.idx, self.lam, self.z, self.dz, self.steps = idx, lam, z, dz, steps
        self.violation = violation


class DualActiveSet:
    """The dual active-set solver for fixed ``M = G H^-1 G'`` (m, m), ``WT = (H^-1 G')'`` (m, nz) and ``G``."""

    def __init__(self, M: np.ndarray, WT: np.ndarray, G: np.ndarray) -> None:
        self.M = np.ascontiguousarray(M)
        self.WT = np.ascontiguousarray(WT)
        self.G = np.ascontiguousarray(G)
        self._diag = np.ascontiguousarray(np.diag(self.M))

    # ------------------------------------------------------------------------------------------------------
    def _factor(self, idx: np.ndarray) -> tuple[np.ndarray, int]:
        """Cholesky factor (lower, Fortran order) of M[idx, idx], or the position of the first row that depends on
        the rows before it (then the factor is meaningless); -1 when all are independent."""
        if not idx.size:
            return np.zeros((0, 0), order="F"), -1
        # M[idx, idx] by two takes (half the time of np.ix_'s gather here); symmetric, so its transpose is the
        # Fortran-ordered copy potrf wants
        MA = self.M.take(idx, axis=0).take(idx, axis=1)
        L, info = _potrf(MA.T, lower=1, clean=1, overwrite_a=1)
        if info > 0:
            return L, info - 1
        piv = np.diagonal(L) ** 2
        bad = np.flatnonzero(piv <= PIVOT_MIN * self._diag[idx])
        return L, (int(bad[0]) if bad.size else -1)

    def _start(self, idx: np.ndarray, max_steps: int) -> tuple[np.ndarray, np.ndarray, int] | None:
        """Factor the start set, dropping rows that depend on earlier ones."""
        steps = 0
        while True:
            L, bad = self._factor(idx)
            if bad < 0:
                return L, idx, steps
            steps += 1
            if steps > max_steps:
                return None
            idx = np.delete(idx, bad)

    def _drop(self, L: np.ndarray, idx: np.ndarray, p: int) -> np.ndarray | None:
        """The factor without row/column p (``idx``: the working set without it): the leading block and the rows
        below it stay, the trailing block is refactored from ``L33 L33' + l l'`` (l = L[p+1:, p]), which costs
        little when p is in the back half; else M[idx, idx] is factored afresh (fewer flops). None if rounding made
        it indefinite."""
        k = L.shape[0]
        if 2 * (k - 1 - p) > k:
            Lf, bad = self._factor(idx)
            return None if bad >= 0 else Lf
        Ln = np.zeros((k - 1, k - 1), order="F")
        Ln[:p, :p] = L[:p, :p]
        Ln[p:, :p] = L[p + 1:, :p]
        if p < k - 1:
            L33 = L[p + 1:, p + 1:]
            lp = L[p + 1:, p]
            S = L33 @ L33.T
            S += np.outer(lp, lp)
            T, info = _potrf(S, lower=1, clean=1, overwrite_a=1)
            if info != 0:
                return None
            Ln[p:, p:] = T
        return Ln

    @staticmethod
    def _solve(L: np.ndarray, rhs: np.ndarray) -> np.ndarray:
        y = _trtrs(L, rhs, lower=1)[0]
        return _trtrs(L, y, lower=1, trans=1)[0]

    # ------------------------------------------------------------------------------------------------------
    def solve(self, b: np.ndarray, z_unc: np.ndarray, start: np.ndarray, row_scale: np.ndarray, *,
              max_steps: int, tol: float = 1e-10) -> DualResult | None:
        """Solve the dual for ``b = G z_unc - h`` from the working set ``start``. Settled: every row's violation
        ``(G z - h)_i <= tol row_scale_i`` and every multiplier >= 0 (the caller's KKT check decides whether the
        plan is accepted). None if more than ``max_steps`` working-set changes would be needed, or the QP is
        infeasible (a pure dual step that no multiplier blocks)."""
        M, WT, G = self.M, self.WT, self.G
        got = self._start(np.asarray(start, dtype=np.intp), max_steps)
        if got is None:
            return None
        L, idx, steps = got
        lam = self._solve(L, b[idx]) if idx.size else np.zeros(0)
        # phase 1: a working set with non-negative multipliers (the most negative leaves, one at a time: dropping
        # them all at once can cascade through a nearly right warm start)
        while lam.size and float(lam.min()) < 0.0:
            steps += 1
            if steps > max_steps:
                return None
            p = int(np.argmin(lam))
            idx = np.delete(idx, p)
            Ld = self._drop(L, idx, p)
            if Ld is None:
                return None
            L = Ld
            lam = self._solve(L, b[idx]) if idx.size else np.zeros(0)
        # phase 2: the most violated row joins; multipliers stay non-negative
        while True:
            dz = lam @ WT.take(idx, axis=0) if idx.size else np.zeros(WT.shape[1])
            v = b - G @ dz  # G z - h
            v /= row_scale
            v_w = v[idx]  # the working rows' own (~0), kept for the result
            v[idx] = -np.inf
            j = int(np.argmax(v))
            if not v[j] > tol:
                v[idx] = v_w
                return DualResult(idx, lam, z_unc - dz, dz, steps, v)
            lam_j = 0.0
            while True:  # join j (after pure dual steps if it depends on the working rows)
                steps += 1
                if steps > max_steps:
                    return None
                k = idx.size
                r = _trtrs(L, M[j, idx], lower=1)[0] if k else np.zeros(0)
                d2 = float(self._diag[j] - r @ r)
                if d2 > PIVOT_MIN * float(self._diag[j]):
                    break
                if k == 0:
                    return None  # a zero row violated: infeasible
                # dependent: lambda_W(t) = lambda_W - t d, lambda_j = lam_j + t lowers the dual objective at the
                # rate v_j with no curvature until a working multiplier reaches zero; that row leaves
                d = _trtrs(L, r, lower=1, trans=1)[0]
                pos = np.flatnonzero(d > 0.0)
                if pos.size == 0:
                    return None  # the dual is unbounded: no z satisfies the rows (infeasible QP)
                ratios = lam[pos] / d[pos]
                p = int(pos[int(np.argmin(ratios))])
                t = float(ratios.min())
                lam = lam - t * d
                lam_j += t
                lam = np.delete(lam, p)
                idx = np.delete(idx, p)
                Ld = self._drop(L, idx, p)
                if Ld is None:
                    return None
                L = Ld
            Ln = np.zeros((k + 1, k + 1), order="F")
            Ln[:k, :k] = L
            Ln[k, :k] = r
            Ln[k, k] = math.sqrt(d2)
            L = Ln
            idx = np.append(idx, j)
            lam_old = np.append(lam, lam_j)
            trial = self._solve(L, b[idx])
            while True:  # Lawson-Hanson: step towards the trial until a multiplier reaches zero
                bad_rows = np.flatnonzero(trial < 0.0)
                if bad_rows.size == 0:
                    lam = trial
                    break
                if idx[-1] == j and bad_rows[-1] == idx.size - 1 and lam_old[-1] <= 0.0:
                    return None  # the joining row's own multiplier negative: rounding; let the caller fall back
                steps += 1
                if steps > max_steps:
                    return None
                lo = lam_old[bad_rows]
                ratios = lo / (lo - trial[bad_rows])
                q = int(np.argmin(ratios))
                t = float(ratios[q])
                p = int(bad_rows[q])
                lam_old = lam_old + t * (trial - lam_old)
                lam_old = np.delete(lam_old, p)
                idx = np.delete(idx, p)
                Ld = self._drop(L, idx, p)
                if Ld is None:
                    return None
                L = Ld
                trial = self._solve(L, b[idx]) if idx.size else np.zeros(0)
