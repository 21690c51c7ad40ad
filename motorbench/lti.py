"""Linear recursions over a whole record at once, in compiled code: x(k+1) = A x(k) + w(k) (:func:`recursion`)
and x(k+1) = F_k x(k) + g(k) (:func:`varying_recursion`).

A Python loop costs ~1-3 us per sample; the fits (calibration.py, the held-out Kalman fits) run linear recursions of
5 000-50 000 samples hundreds of times. A time-invariant record is computed mode by mode:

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

__all__ = ["recursion", "varying_recursion"]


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


def varying_recursion(F: np.ndarray, x0: np.ndarray, g: np.ndarray) -> np.ndarray:
    """x(0..n) of x(k+1) = F[k] x(k) + g(k), k = 0..n-1: an (n + 1, m) array whose row 0 is ``x0``.

    The stacked equations x(k+1) - F[k] x(k) = g(k) (the first with F[0] x0 on the right) form a unit
    lower-triangular banded system, bandwidth 2m - 1 (in the row of x(k+1)[i], -F[k][i, j] sits m + i - j left of
    the diagonal), solved by forward substitution in BLAS (``dtbsv``): the loop's recursion, each x(k+1)[i]
    summed in another order, so equal to it to round-off (no factorisation, no pivoting). ~50-150 ns per sample for
    m = 3..8 here. ``F`` is (n, m, m), ``x0`` (m,), ``g`` (n, m); real and finite, else ParameterError.
    """
    F = _real(F, "F")
    x0 = _real(x0, "x0")
    g = _real(g, "g")
    if F.ndim != 3 or F.shape[1] != F.shape[2] or F.shape[1] == 0:
        raise ParameterError(f"F must be a stack of square matrices, shape (n, m, m) with m >= 1, got {F.shape}")
    n, m = F.shape[0], F.shape[1]
    if x0.shape != (m,):
        raise ParameterError(f"x0 must have shape ({m},) for F of shape {F.shape}, got {x0.shape}")
    if g.shape != (n, m):
        raise ParameterError(f"g must have shape ({n}, {m}) for F of shape {F.shape}, got {g.shape}")
    out = np.empty((n + 1, m))
    out[0] = x0
    if n == 0:
        return out
    # band[k m + j, m + i - j] = -F[k + 1][i, j]: the coefficient of x(k+1)[j] in the equation of x(k+2)[i]; the
    # C-ordered (n m, 2m) array is, transposed, the Fortran-ordered lower band BLAS reads, without a copy
    band = np.zeros((n, m, 2 * m))
    for j in range(m):
        band[: n - 1, j, m - j : 2 * m - j] = -F[1:, :, j]
    rhs = g.copy()
    rhs[0] += F[0] @ x0
    out[1:] = blas.dtbsv(2 * m - 1, band.reshape(n * m, 2 * m).T, rhs.reshape(-1), lower=1, diag=1).reshape(n, m)
    return out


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
