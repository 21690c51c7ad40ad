"""The linear recursion x(k+1) = A x(k) + w(k) over a whole record at once, in compiled code.

A Python loop costs ~1 us per sample; the fits (calibration.py) run linear closed loops of 5 000-50 000 samples
hundreds of times. Here the record is computed mode by mode in LAPACK:

1. the complex Schur form A = Q T Q^H (``scipy.linalg.schur``, Q unitary: no eigenvector basis, so repeated,
   defective or non-normal A need no care), z = Q^H x, v(k) = Q^H w(k), z(k+1) = T z(k) + v(k) with T upper
   triangular;
2. the last mode first, each mode a first-order recursion z_j(k+1) = T_jj z_j(k) + v_j(k) + sum_{l>j} T_jl z_l(k)
   whose input holds the modes already computed. A first-order recursion over a record is the forward
   substitution of a unit lower-bidiagonal system, which BLAS's banded triangular solve (``ztbsv`` with one
   sub-diagonal) does in one pass, ~7 ns per sample here (a Python loop: ~1 us per sample);
3. x(k) = Re Q z(k).

The round-off is that of a unitary similarity and of the loop itself: relative to max |x| a few 1e-16 for
normal A, growing with the non-normality of A (the transient growth of A^k) as the loop's own does.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import blas, schur

from .errors import ParameterError

__all__ = ["recursion"]


def recursion(A: np.ndarray, x0: np.ndarray, w: np.ndarray) -> np.ndarray:
    """x(0..n) of x(k+1) = A x(k) + w(k), k = 0..n-1: an (n + 1, m) array whose row 0 is ``x0``.

    ``A`` is (m, m), ``x0`` (m,), ``w`` (n, m) (n = 0 gives just x0); real and finite, else ParameterError.
    """
    A = _real(A, "A")
    x0 = _real(x0, "x0")
    w = _real(w, "w")
    if A.ndim != 2 or A.shape[0] != A.shape[1] or A.shape[0] == 0:
        raise ParameterError(f"A must be a square (m, m) matrix with m >= 1, got shape {A.shape}")
    m = A.shape[0]
    if x0.shape != (m,):
        raise ParameterError(f"x0 must have shape ({m},) for a ({m}, {m}) A, got {x0.shape}")
    if w.ndim != 2 or w.shape[1] != m:
        raise ParameterError(f"w must have shape (n, {m}) for a ({m}, {m}) A, got {w.shape}")
    n = w.shape[0]
    T, Q = schur(A.astype(complex), output="complex")
    Qr, Qi = np.ascontiguousarray(Q.real), np.ascontiguousarray(Q.imag)
    z = np.empty((m, n + 1), dtype=complex)  # one contiguous row per mode
    z[:, 0] = Q.conj().T @ x0
    # v(k) = Q^H w(k) in real products (a complex-by-real product would not use BLAS)
    z.real[:, 1:] = Qr.T @ w.T
    z.imag[:, 1:] = -(Qi.T @ w.T)
    solve = _FirstOrder(n + 1)
    for j in range(m - 1, -1, -1):
        for col in range(j + 1, m):
            if T[j, col] != 0.0:
                z[j, 1:] += T[j, col] * z[col, :n]
        solve(T[j, j], z[j])
    return (Qr @ np.ascontiguousarray(z.real) - Qi @ np.ascontiguousarray(z.imag)).T  # Re Q z


class _FirstOrder:
    """s(k+1) = a s(k) + d(k) over s(0..size-1), in place on (s(0), d(0), ..., d(size-2)): the unit
    lower-bidiagonal system s(0) = s0, s(k+1) - a s(k) = d(k), solved by forward substitution in BLAS's banded
    triangular solve (``ztbsv``, one sub-diagonal -a, unit diagonal): one pass, ~7 ns per sample here."""

    def __init__(self, size: int) -> None:
        self.size = size
        self.band = np.zeros((2, size), dtype=complex, order="F")  # row 0, the unit diagonal, is not read

    def __call__(self, a: complex, s: np.ndarray) -> None:
        self.band[1] = -a
        s[:] = blas.ztbsv(1, self.band, s, lower=1, diag=1)


def _real(value: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype == np.bool_ or not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise ParameterError(f"{name} must be an array of real numbers, got dtype {arr.dtype}")
    arr = np.asarray(arr, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"{name} must be finite (no NaN or inf)")
    return arr
