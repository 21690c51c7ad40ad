"""Exact dual active-set solve of a strictly convex QP from its unconstrained minimiser (docs/constraints.md).

QP: ``min 1/2 z'Hz + q'z  s.t.  G z <= h`` with H positive definite and ``z_unc = -H^-1 q``. With
``W = H^-1 G'`` and ``M = G W`` (built once by the caller), multipliers ``lambda >= 0`` give the plan
``z = z_unc - W lambda``, and the QP's dual is the bound-constrained problem

    min_{lambda >= 0}  1/2 lambda' M lambda - b' lambda,   b = G z_unc - h,

whose optimality conditions (``lambda >= 0``, ``v = b - M lambda = G z - h <= 0``, ``lambda' v = 0``) are the QP's
KKT conditions (stationarity holds by construction). :class:`DualActiveSet` solves it with Lawson and Hanson's
active-set scheme (the NNLS structure of Goldfarb and Idnani's dual method): from a start working set (rows held
with equality; the receding-horizon caller passes the previous step's set and multipliers shifted by one sample),
phase 1 reaches non-negative multipliers: from the caller's multipliers (a feasible dual point) it steps towards the
working set's solution until a multiplier reaches zero, and that row leaves (without them, the most negative
leaves). Then a violated row joins, and a multiplier that would turn negative stops the step at zero and leaves
(each step lowers the dual objective, so no cycling). The joining row is the one whose violation would take the
largest multiplier on its own, ``v_j / M_jj`` (any violated row is a valid choice). On the recorded limits-case3
sequence (379 dual solves) the two choices together need 408 working-set changes instead of 588 (most negative
leaves, most violated row per unit limit joins), and no solve more than 5 instead of up to 36. A joining row
that depends on the working rows (``M_WW`` would be singular) takes a pure dual step instead, which drives one
working multiplier to zero; if none can reach zero the QP is infeasible.

Cost per step, which is mostly the number of numpy and LAPACK calls at these sizes (k <= ~100 working rows): the
Cholesky factor ``M_WW = U'U`` is kept upper triangular in LAPACK's packed column storage in one preallocated
buffer, so the factor of the first k working rows is the buffer's first k(k+1)/2 entries: a joining row appends its
column (one packed triangular solve ``tpsv``, no copy of the factor), a solve is one ``pptrs``, and the start set
is factored by one gather of M_WW, the blocked ``potrf`` and LAPACK's ``trttp`` into packed storage. A leaving row
keeps the columns before it and refactors only the block behind it (or the whole factor when that is cheaper; a
long block on the factor unpacked by ``tpttr`` and packed again, a short one by slices of the packed columns). The
violation of every row is one mat-vec ``G (W_W lambda_W)``; ``M`` itself is only gathered on the working rows.

Compiled kernel: when ``motorbench.dual_kernel`` (motorbench/dual_kernel.c, built by setup.py; optional) imports,
:meth:`DualActiveSet.solve` runs the same algorithm there, with the same decisions and tolerances, on the same
buffers; its results equal this module's to rounding (tests/test_dual_active_set.py runs both). The Python code
below is the reference and the fallback (``DualActiveSet(..., kernel=False)``, or no kernel built). The same
extension holds the constrained QP's whole exact step (``dual_kernel.Step``, on this solver's :attr:`problem`;
motorbench/constrained_qp.py), which runs this algorithm inside it. A module built
for another interface version than :data:`KERNEL_ABI`, or from another version of its source, is ignored with a
warning (motorbench.kernels).
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
import scipy.linalg

from . import kernels

#: The interface version of motorbench/dual_kernel.c this module calls (DUAL_KERNEL_ABI there).
KERNEL_ABI = 2

dual_kernel = kernels.load("dual_kernel", KERNEL_ABI)

__all__ = ["KERNEL", "KERNEL_ABI", "VIOLATION_TOL", "DualActiveSet", "DualResult"]

#: Whether the compiled kernel is available (then :class:`DualActiveSet` uses it by default).
KERNEL = dual_kernel is not None

#: A row joins as independent of the working rows when its Cholesky pivot keeps this share of its diagonal
#: (d^2 > PIVOT_MIN M_jj: the row's angle to the working rows' span, in the M metric, above ~1e-6 rad).
PIVOT_MIN = 1e-12
#: A row counts as violated when ``(G z - h)_i > VIOLATION_TOL row_scale_i`` (:meth:`DualActiveSet.solve`'s tol).
VIOLATION_TOL = 1e-10

_ONE = (np.empty(1),)
_pptrs, _potrf, _trttp, _tpttr = scipy.linalg.lapack.get_lapack_funcs(("pptrs", "potrf", "trttp", "tpttr"), _ONE)
_tpsv = scipy.linalg.blas.get_blas_funcs("tpsv", _ONE)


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
    """The dual active-set solver for fixed ``M = G H^-1 G'`` (m, m), ``WT = (H^-1 G')'`` (m, nz) and ``G``, with
    m >= 1 rows. ``kernel``: solve with the compiled kernel (None: when it is built, else the Python path, with a
    warning only if the kernel refuses the data; True: it must; False: the Python path)."""

    def __init__(self, M: np.ndarray, WT: np.ndarray, G: np.ndarray, *, kernel: bool | None = None) -> None:
        if kernel and dual_kernel is None:
            raise RuntimeError(kernels.not_built("dual_kernel"))
        self.M = np.ascontiguousarray(M, dtype=float)
        self.WT = np.ascontiguousarray(WT, dtype=float)
        self.G = np.ascontiguousarray(G, dtype=float)
        m = self.M.shape[0] if self.M.ndim == 2 else 0
        if m < 1 or self.M.shape != (m, m) or self.WT.ndim != 2 or self.WT.shape[0] != m \
                or self.G.shape != self.WT.shape:
            raise ValueError(f"DualActiveSet needs at least one row, M (m, m) and WT, G (m, nz) of one shape; got M "
                             f"{self.M.shape}, WT {self.WT.shape}, G {self.G.shape}")
        self._diag = np.ascontiguousarray(np.diag(self.M))
        pos = self._diag > 0.0
        self._pivot_min = PIVOT_MIN * self._diag  # the smallest squared pivot a row joins with
        self._inv_diag = np.divide(1.0, self._diag, out=np.zeros_like(self._diag), where=pos)
        self._m = self.M.shape[0]
        self._flat = self.M.reshape(-1)
        # at most nz rows are independent; one more slot so a full set can still test a joining row (a start set
        # with more rows, which must depend on each other, grows the buffers)
        self._room(min(self._m, self.WT.shape[1]) + 1)
        self._problem: Any = None  # the kernel's dual_kernel.Problem, made when the kernel is first switched on
        self._kernel = False
        if kernel is None and dual_kernel is not None:
            try:
                self.kernel = True
            except (TypeError, ValueError) as e:  # a module that does not take this data: the Python path
                warnings.warn(f"motorbench.dual_kernel refused the data ({e}); the Python path is used",
                              stacklevel=2)
        elif kernel:
            self.kernel = True

    @property
    def kernel(self) -> bool:
        """Which path :meth:`solve` takes: the compiled kernel (True) or the Python code; may be switched."""
        return self._kernel

    @kernel.setter
    def kernel(self, on: bool) -> None:
        if on and self._problem is None:
            self._build_problem()
        self._kernel = bool(on)

    def _build_problem(self) -> None:
        if dual_kernel is None:
            raise RuntimeError(kernels.not_built("dual_kernel"))
        # G by rows without its zeros (CSR: the box and rate rows have one or two entries, so the violations G dz
        # cost a fifth of the dense product); the kernel holds M and WT and copies the CSR arrays
        rows, cols = np.nonzero(self.G)
        indptr = np.searchsorted(rows, np.arange(self._m + 1)).astype(np.intp)
        self._problem = dual_kernel.Problem(self.M, self.WT, indptr, cols.astype(np.intp), self.G[rows, cols])

    @property
    def problem(self) -> Any:
        """The compiled kernel's ``dual_kernel.Problem`` on this solver's data (built on first use; RuntimeError when
        the kernel is not built), for the constrained QP's compiled exact step."""
        if self._problem is None:
            self._build_problem()
        return self._problem

    @property
    def room(self) -> int:
        """The working rows the solver has room for (grown to a larger start set + 1, never shrunk)."""
        return self._kmax

    def _room(self, kmax: int) -> None:
        self._kmax = kmax
        self._ap = np.zeros(kmax * (kmax + 1) // 2)  # the factor U of M_WW (packed upper), U'U = M_WW
        self._ib = np.empty(kmax, dtype=np.intp)  # a solve's working rows, in the factor's order
        self._lb = np.empty(kmax)  # a solve's multipliers a Lawson-Hanson step starts from

    # ------------------------------------------------------------------------------------------------------
    def factor(self, idx: np.ndarray) -> int:
        """Factor M[idx, idx] into the packed buffer; -1, or the position of the first row that depends on the rows
        before it (then the factor is meaningless)."""
        k = idx.size
        if not k:
            return -1
        if k >= self._kmax:
            self._room(k + 1)
        nk = k * (k + 1) // 2
        # M[idx, idx] by one gather (symmetric, so its transpose is the Fortran-ordered copy potrf wants), factored
        # by the blocked potrf (the packed pptrf is 3-5x slower at k >= 60) and packed by one gather
        rows = idx * self._m
        MA = self._flat.take(rows[:, None] + idx)
        U, info = _potrf(MA.T, lower=0, clean=0, overwrite_a=1)
        if info > 0:
            return info - 1
        packed, _ = _trttp(U)  # reads the upper triangle only (potrf leaves M's entries below it)
        self._ap[:nk] = packed
        piv = U.diagonal()
        piv = piv * piv
        bad = np.flatnonzero(piv <= self._pivot_min.take(idx))
        return int(bad[0]) if bad.size else -1

    def factor_dense(self, k: int) -> np.ndarray:
        """The current factor of k working rows as a dense lower-triangular L = U' (L L' = M_WW; for tests)."""
        U, _ = _tpttr(k, self._ap[:k * (k + 1) // 2])
        return np.triu(U).T

    def drop(self, idx: np.ndarray, p: int) -> bool:
        """Remove working row p from the factor of ``len(idx) + 1`` rows (``idx``: the working set without it).
        Columns before p stay; the rows above p of the later columns move with them; the trailing block is
        refactored from ``U33'U33 + u u'`` (u = U[p, p+1:]), which costs little when p is in the back half; else
        M[idx, idx] is factored afresh (fewer flops). False if rounding made it indefinite."""
        k1 = idx.size
        t = k1 - p  # rows behind p
        if 2 * t > k1 + 1:
            return self.factor(idx) < 0
        if t == 0:  # the last row: the leading block is the factor
            return True
        ap = self._ap
        # the trailing block: old columns p+1..k1 below row p (their rows above p are kept) and u = U[p, p+1:]
        if t <= 4:  # slices per column (fewer numpy calls for a short tail)
            U33 = np.zeros((t, t), order="F")
            u = np.empty(t)
            for c in range(t):
                src = (p + 1 + c) * (p + 2 + c) // 2
                u[c] = ap[src + p]
                U33[:c + 1, c] = ap[src + p + 1:src + p + 2 + c]
        else:  # the factor unpacked (tpttr zero-fills below the diagonal), its trailing block and row p
            Uf, _ = _tpttr(k1 + 1, ap[:(k1 + 1) * (k1 + 2) // 2])
            u = Uf[p, p + 1:]
            U33 = Uf[p + 1:, p + 1:]
        S = U33.T @ U33
        S += np.multiply.outer(u, u)
        T, info = _potrf(S, lower=0, clean=0, overwrite_a=1)
        if info != 0:
            return False
        # new column p+c: the old column p+1+c's rows above p, then T's column c; it ends where the old column
        # p+1+c starts, so nothing is overwritten before it is read
        if t <= 4:
            for c in range(t):
                dst = (p + c) * (p + c + 1) // 2
                src = dst + p + c + 1
                ap[dst:dst + p] = ap[src:src + p]
                ap[dst + p:src] = T[:c + 1, c]
        else:  # column p+1.. move one to the left (rows above p kept), the trailing block becomes T; packed again
            Uf[:p, p:k1] = Uf[:p, p + 1:]
            Uf[p:k1, p:k1] = T
            packed, _ = _trttp(Uf[:k1, :k1])
            ap[:k1 * (k1 + 1) // 2] = packed
        return True

    def _solve(self, k: int, rhs: np.ndarray) -> np.ndarray:
        """M_WW x = rhs (rhs: a fresh array, overwritten)."""
        x, _ = _pptrs(k, self._ap, rhs.reshape(k, 1), overwrite_b=1)
        return x.reshape(k)

    def _blocked_step(self, k: int, trial: np.ndarray, inw: np.ndarray) -> bool:
        """Lawson-Hanson's blocked step: move the working multipliers ``lb[:k]`` (all >= 0) towards ``trial`` until
        the first of them reaches zero; that row leaves (``lb``, ``ib``, ``inw`` and the factor, now of k - 1
        rows). False if the factor cannot lose the row."""
        lb, ib = self._lb, self._ib
        lam_old = lb[:k]
        bad_rows = np.flatnonzero(trial < 0.0)
        if not bad_rows.size:  # a trial with NaN and no negative entry (rounding broke down): give up, as the kernel
            return False
        lo = lam_old[bad_rows]
        ratios = lo / (lo - trial[bad_rows])
        q = int(ratios.argmin())
        t = float(ratios[q])
        p = int(bad_rows[q])
        lam_old += t * (trial - lam_old)
        lb[p:k - 1] = lb[p + 1:k]
        inw[ib[p]] = False
        ib[p:k - 1] = ib[p + 1:k]
        return self.drop(ib[:k - 1], p)

    def _solve_kernel(self, b: np.ndarray, z_unc: np.ndarray, start: np.ndarray, row_scale: np.ndarray,
                      max_steps: int, tol: float, start_lam: np.ndarray | None) -> DualResult | None:
        """:meth:`solve` by the compiled kernel (the same algorithm; its buffers sized as the Python path's)."""
        idx = np.ascontiguousarray(start, dtype=np.intp)
        if idx.size >= self._kmax:
            self._room(idx.size + 1)
        m, nz = self.WT.shape
        # the kernel takes room for at most every row once (or the start set) and one more; after an earlier larger
        # start the Python path's buffers are larger, which matters only to a set holding a row twice
        kmax = min(self._kmax, max(idx.size, m) + 1)
        f64 = np.float64
        out_idx, lam, z, dz, v = np.empty(kmax, dtype=np.intp), np.empty(kmax), np.empty(nz), np.empty(nz), np.empty(m)
        got = self._problem.solve(np.ascontiguousarray(b, dtype=f64), np.ascontiguousarray(z_unc, dtype=f64), idx,
                                  np.ascontiguousarray(row_scale, dtype=f64),
                                  None if start_lam is None else np.ascontiguousarray(start_lam, dtype=f64),
                                  max_steps, tol, PIVOT_MIN, kmax, out_idx, lam, z, dz, v)
        if got is None:
            return None
        k, steps = got
        return DualResult(out_idx[:k], lam[:k], z, dz, steps, v)

    # ------------------------------------------------------------------------------------------------------
    def solve(self, b: np.ndarray, z_unc: np.ndarray, start: np.ndarray, row_scale: np.ndarray, *,
              max_steps: int, tol: float = VIOLATION_TOL, start_lam: np.ndarray | None = None) -> DualResult | None:
        """Solve the dual for ``b = G z_unc - h`` from the working set ``start``. Settled: every row's violation
        ``(G z - h)_i <= tol row_scale_i`` and every multiplier >= 0 (the caller's KKT check decides whether the
        plan is accepted). None if more than ``max_steps`` working-set changes would be needed, or the QP is
        infeasible (a pure dual step that no multiplier blocks). ``start_lam`` (one entry per row, negative ones
        read as 0): multipliers to leave phase 1 from, e.g. the previous step's shifted by one sample. Start rows
        must be in 0..m-1 (IndexError otherwise: no negative indices counted from the end)."""
        if self._kernel:
            return self._solve_kernel(b, z_unc, start, row_scale, max_steps, tol, start_lam)
        M, WT, G, diag = self.M, self.WT, self.G, self._diag
        idx = np.array(start, dtype=np.intp)
        if idx.size and not 0 <= int(idx.min()) <= int(idx.max()) < self._m:
            bad = int(idx.min()) if idx.min() < 0 else int(idx.max())
            raise IndexError(f"DualActiveSet.solve: start row {bad} out of range for {self._m} rows")
        steps = 0
        while True:  # factor the start set, dropping rows that depend on earlier ones
            bad = self.factor(idx)
            if bad < 0:
                break
            steps += 1
            if steps > max_steps:
                return None
            idx = np.delete(idx, bad)
        ap, kmax, ib, lb = self._ap, self._kmax, self._ib, self._lb  # working rows ib[:k]; lb[:k] (Lawson-Hanson)
        k = idx.size  # < kmax: factor() made room for one more row
        inw = np.zeros(self._m, dtype=bool)  # membership of the working set
        inw[idx] = True
        sel = row_scale * self._inv_diag  # (G z - h)_j / row_scale_j * sel_j = b_j - (M lambda)_j over M_jj
        ib[:k] = idx
        lam = self._solve(k, b.take(idx)) if k else np.zeros(0)
        # phase 1: a working set with non-negative multipliers
        if start_lam is not None and k:
            # Lawson-Hanson from the caller's feasible multipliers: step towards the start set's solution until a
            # multiplier reaches zero, that row leaves; the dual objective falls all the way (dropping the most
            # negative solution entry instead can cascade through a run of rows when one row is missing)
            np.maximum(start_lam.take(idx), 0.0, out=lb[:k])
            while k and float(lam.min()) < 0.0:
                steps += 1
                if steps > max_steps:
                    return None
                if not self._blocked_step(k, lam, inw):
                    return None
                k -= 1
                lam = self._solve(k, b.take(ib[:k])) if k else np.zeros(0)
        # without them the most negative leaves, one at a time (dropping them all at once can cascade through a
        # nearly right warm start)
        while k and float(lam.min()) < 0.0:
            steps += 1
            if steps > max_steps:
                return None
            p = int(lam.argmin())
            inw[ib[p]] = False
            ib[p:k - 1] = ib[p + 1:k]
            k -= 1
            if not self.drop(ib[:k], p):
                return None
            lam = self._solve(k, b.take(ib[:k])) if k else np.zeros(0)
        # phase 2: the row whose violation alone would take the largest multiplier (v_j / M_jj) joins;
        # multipliers stay non-negative
        while True:
            idx = ib[:k]
            dz = lam @ WT.take(idx, axis=0) if k else np.zeros(WT.shape[1])
            v = G @ dz
            np.subtract(b, v, out=v)  # G z - h
            v /= row_scale
            if not float(v.max()) > tol:
                return DualResult(idx.copy(), lam, z_unc - dz, dz, steps, v)
            j = int((v * sel).argmax())
            if inw[j] or not v[j] > tol:  # a working row's own residual (~0), or a row within tol, scored highest
                v_w = v.take(idx)  # kept for the result
                v[idx] = -np.inf
                j = int(v.argmax())
                v[idx] = v_w
            lam_j = 0.0
            while True:  # join j (after pure dual steps if it depends on the working rows)
                steps += 1
                if steps > max_steps:
                    return None
                if k:
                    r = _tpsv(k, ap, M[j].take(idx), lower=0, trans=1, overwrite_x=1)  # U' r = M_Wj
                    d2 = float(diag[j] - r @ r)
                else:
                    r, d2 = np.zeros(0), float(diag[j])
                if d2 > PIVOT_MIN * float(diag[j]):
                    break
                if k == 0:
                    return None  # a zero row violated: infeasible
                # dependent: lambda_W(t) = lambda_W - t d, lambda_j = lam_j + t lowers the dual objective at the
                # rate v_j with no curvature until a working multiplier reaches zero; that row leaves
                d = _tpsv(k, ap, r, lower=0, trans=0)  # M_WW^-1 M_Wj
                pos = np.flatnonzero(d > 0.0)
                if pos.size == 0:
                    return None  # the dual is unbounded: no z satisfies the rows (infeasible QP)
                ratios = lam[pos] / d[pos]
                q = int(ratios.argmin())
                p = int(pos[q])
                t = float(ratios[q])
                lam = lam - t * d
                lam_j += t
                lam = np.delete(lam, p)
                inw[ib[p]] = False
                ib[p:k - 1] = ib[p + 1:k]
                k -= 1
                idx = ib[:k]
                if not self.drop(idx, p):
                    return None
            if k >= kmax:  # no room for one more row (cannot happen while the rows are independent: k < nz)
                return None
            nk = k * (k + 1) // 2
            ap[nk:nk + k] = r
            ap[nk + k] = math.sqrt(d2)
            ib[k] = j
            inw[j] = True
            k += 1
            idx = ib[:k]
            lb[:k - 1] = lam
            lb[k - 1] = lam_j
            trial = self._solve(k, b.take(idx))
            while True:  # Lawson-Hanson: step towards the trial until a multiplier reaches zero
                if not k or float(trial.min()) >= 0.0:
                    lam = trial
                    break
                if ib[k - 1] == j and trial[k - 1] < 0.0 and lb[k - 1] <= 0.0:
                    return None  # the joining row's own multiplier negative: rounding; let the caller fall back
                steps += 1
                if steps > max_steps:
                    return None
                if not self._blocked_step(k, trial, inw):
                    return None
                k -= 1
                idx = ib[:k]
                trial = self._solve(k, b.take(idx)) if k else np.zeros(0)
