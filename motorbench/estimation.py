"""Polynomial disturbance model, augmented flat model and Kalman filter (paper Sections 4.3-4.5).

Everything here is pure numerics on matrices: the flat-model matrices (A_fd, B_fd, E_fd, C_fd) of (55) are
built elsewhere (``flat.py``) and passed in.

Equations
---------
- (56)-(58): integrator disturbance model, the p = 0 case of the chain below.
- (62)-(64): polynomial disturbance chain ``d(k+1) = Gamma_xi d(k)``, :func:`polynomial_chain`.
- (65)-(68): augmented flat model ``x_fA = [x_f; d]``, :func:`augmented_flat_model`.
- (69)-(72): Kalman filter, :class:`KalmanFilter`; its data-independent gains K(0), K(1), ... in closed form,
  :func:`kalman_gain_schedule`.
- (73): disturbance read-out ``xi_hat = C_xi d_hat(k|k)``, :func:`disturbance_selector`.
- (74)-(75): the paper's covariances, generalised to any order p, :func:`scaled_covariances`.

Conventions
-----------
Matrices are float64 ``numpy`` arrays. :func:`augmented_flat_model` returns ``B`` as an (n, 1) column and
``C`` as a (1, n) row; the Kalman functions accept either 2-D or 1-D forms of ``B`` and ``C``
(single input, single output) and ``Qw`` / ``P0`` as full matrices or as 1-D vectors of their diagonals.

Numerical scale
---------------
The paper's tuning spans eighteen orders of magnitude (Qw from 1e-8 to 1e8, P0 up to 1e10, Rv = 2.25e-4).
A global eigenvalue test cannot tell a 1e-8 diagonal entry from rounding noise of a matrix whose norm is 1e8,
so the symmetric/definite checks are done on the diagonally scaled matrix ``D^-1/2 M D^-1/2``
(``D = diag(M)``), whose eigenvalues do not depend on the units of each state. The covariance update uses the
Joseph form with explicit symmetrisation, which keeps ``P`` symmetric positive definite over long runs at both
sampling times of the paper (see ``tests/test_estimation.py``). The update as printed in (72),
``P = (I - K C) P``, without symmetrisation, does not: its rounding asymmetry grows until ``P`` is indefinite
(scaled min eigenvalue -3.7 within 5000 steps at 10 ms, -1e6 within 50000 steps at 1 ms, p = 4).
"""

from __future__ import annotations

import hashlib
import numbers
from collections.abc import Sequence

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike

from motorbench.errors import ParameterError, SolverError
from motorbench.lti import varying_recursion

__all__ = [
    "KalmanFilter",
    "augmented_flat_model",
    "disturbance_selector",
    "kalman_gain_schedule",
    "polynomial_chain",
    "scaled_covariances",
    "steady_state_kalman",
]

# Tolerances of the (diagonally scaled, hence dimensionless) symmetry and definiteness checks.
_SYM_RTOL = 1e-9
_PSD_TOL = 1e-10


# ----------------------------------------------------------------------------------------------------
# validation helpers
# ----------------------------------------------------------------------------------------------------
def _prefix(label: str) -> str:
    return f"{label}: " if label else ""


def _check_order(order: object, name: str = "order", label: str = "") -> int:
    if isinstance(order, bool) or not isinstance(order, numbers.Integral) or int(order) < 0:
        raise ParameterError(f"{_prefix(label)}{name} must be an integer >= 0, got {order!r}")
    return int(order)


def _as_square(M: ArrayLike, name: str, label: str, n: int | None = None) -> np.ndarray:
    arr = np.asarray(M, dtype=float)
    if (
        arr.ndim != 2
        or arr.shape[0] != arr.shape[1]
        or arr.shape[0] == 0
        or (n is not None and arr.shape[0] != n)
    ):
        want = f"a {n}x{n}" if n is not None else "a non-empty square"
        raise ParameterError(f"{_prefix(label)}{name} must be {want} matrix, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"{_prefix(label)}{name} must have finite entries, got a non-finite entry")
    return np.array(arr, dtype=float, order="C")  # private copy


def _as_vector(v: ArrayLike, name: str, label: str, n: int, *, what: str) -> np.ndarray:
    """Accept (n,), (n, 1) or (1, n); return a private (n,) copy."""
    arr = np.asarray(v, dtype=float)
    if arr.ndim == 2 and 1 in arr.shape:
        arr = arr.reshape(-1)
    if arr.ndim != 1 or arr.shape[0] != n:
        raise ParameterError(
            f"{_prefix(label)}{name} must be {what} with {n} entries (shape ({n},), ({n}, 1) or (1, {n})), "
            f"got shape {np.shape(v)}"
        )
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"{_prefix(label)}{name} must have finite entries, got a non-finite entry")
    return arr.copy()


def _as_covariance(M: ArrayLike, name: str, label: str, n: int, *, definite: bool) -> np.ndarray:
    """Validate a covariance given as an (n, n) matrix or a length-n diagonal; return a private (n, n) copy.

    Symmetry and definiteness are judged on the diagonally scaled matrix D^-1/2 M D^-1/2 (unit diagonal), so
    the test is independent of the units of each state. For a semidefinite matrix a zero diagonal entry
    requires the whole row and column to vanish.
    """
    kind = "positive definite" if definite else "positive semidefinite"
    spec = f"a {n}x{n} symmetric {kind} matrix (or a length-{n} vector of its diagonal)"
    arr = np.asarray(M, dtype=float)
    if arr.ndim == 1 and arr.shape[0] == n:
        arr = np.diag(arr)
    if arr.shape != (n, n):
        raise ParameterError(f"{_prefix(label)}{name} must be {spec}, got shape {np.shape(M)}")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"{_prefix(label)}{name} must be {spec}, got a non-finite entry")
    d = np.diag(arr).copy()
    if definite and np.any(d <= 0.0):
        raise ParameterError(f"{_prefix(label)}{name} must be {spec}, got diagonal entry {d.min():g} <= 0")
    if np.any(d < 0.0):
        raise ParameterError(
            f"{_prefix(label)}{name} must be {spec}, got negative diagonal entry {d.min():g}"
        )
    scale = np.where(d > 0.0, np.sqrt(np.where(d > 0.0, d, 1.0)), 1.0)
    S = arr / np.outer(scale, scale)
    asym = float(np.max(np.abs(S - S.T)))
    if asym > _SYM_RTOL:
        raise ParameterError(
            f"{_prefix(label)}{name} must be {spec}, "
            f"got relative asymmetry {asym:.3g} (allowed {_SYM_RTOL:g})"
        )
    zero = d == 0.0
    if np.any(zero) and np.any(np.abs(S[zero, :]) > _PSD_TOL):
        raise ParameterError(
            f"{_prefix(label)}{name} must be {spec}, got a zero diagonal entry with a nonzero row"
        )
    S = 0.5 * (S + S.T)
    keep = ~zero
    lam_min = float(np.linalg.eigvalsh(S[np.ix_(keep, keep)]).min()) if np.any(keep) else 0.0
    if (definite and lam_min <= _PSD_TOL) or (not definite and lam_min < -_PSD_TOL):
        raise ParameterError(
            f"{_prefix(label)}{name} must be {spec}, "
            f"got min eigenvalue {lam_min:.3g} of the diagonally scaled matrix"
        )
    out = np.array(arr, dtype=float, order="C")
    return 0.5 * (out + out.T)


def _as_rv(Rv: object, label: str) -> float:
    arr = np.asarray(Rv, dtype=float)
    if arr.size != 1:
        raise ParameterError(
            f"{_prefix(label)}Rv must be a finite scalar > 0 (single output), got shape {arr.shape}"
        )
    r = float(arr.reshape(()))
    if not np.isfinite(r) or r <= 0.0:
        raise ParameterError(f"{_prefix(label)}Rv must be a finite scalar > 0, got {r!r}")
    return r


# ----------------------------------------------------------------------------------------------------
# models
# ----------------------------------------------------------------------------------------------------
def polynomial_chain(order: int) -> np.ndarray:
    """Gamma_xi of (63)-(64) for polynomial order p: the (p+1)x(p+1) chain of discrete integrators.

    Identity plus ones on the superdiagonal, so ``d_j(k+1) = d_j(k) + d_{j+1}(k)`` and ``d_p(k+1) = d_p(k)``.
    Order 0 gives ``[[1.]]``, the integrator (56). Driven from d(0), ``d_0(k) = sum_j binom(k, j) d_j(0)``, a
    polynomial of degree p in k.
    """
    p = _check_order(order)
    n = p + 1
    return np.eye(n) + np.eye(n, k=1)


def augmented_flat_model(
    A_fd: np.ndarray, B_fd: np.ndarray, E_fd: np.ndarray, C_fd: np.ndarray, order: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Augmented flat model (66) (and (58) for order 0) with state ``[x_f; d_0 .. d_p]``.

    ``A = [[A_fd, E_fd C_xi], [0, Gamma_xi]]``, ``B = [B_fd; 0]`` (returned as an (n, 1) column),
    ``C = [C_fd, 0]`` (returned as a (1, n) row), with ``C_xi = [1, 0, .., 0]`` (68), so the disturbance
    entering the flat model is d_0. ``B_fd``, ``E_fd`` may be (n_f,) or (n_f, 1); ``C_fd`` may be (n_f,) or
    (1, n_f).
    """
    p = _check_order(order)
    A_f = _as_square(A_fd, "A_fd", "")
    nf = A_f.shape[0]
    b = _as_vector(B_fd, "B_fd", "", nf, what="a single-input column")
    e = _as_vector(E_fd, "E_fd", "", nf, what="a single-disturbance column")
    c = _as_vector(C_fd, "C_fd", "", nf, what="a single-output row")
    n_p = p + 1
    n = nf + n_p
    A = np.zeros((n, n))
    A[:nf, :nf] = A_f
    A[:nf, nf] = e  # E_fd @ C_xi: only the d_0 column is nonzero
    A[nf:, nf:] = polynomial_chain(p)
    B = np.zeros((n, 1))
    B[:nf, 0] = b
    C = np.zeros((1, n))
    C[0, :nf] = c
    return A, B, C


def disturbance_selector(n_flat: int, order: int) -> np.ndarray:
    """The row of (73) that reads ``xi_hat = d_0`` out of the augmented state ``[x_f; d_0 .. d_p]``.

    Returned 1-D (length ``n_flat + order + 1``) with a one at index ``n_flat``; ``sel @ x`` is a float.
    """
    nf = _check_order(n_flat, "n_flat")
    if nf < 1:
        raise ParameterError(f"n_flat must be an integer >= 1, got {n_flat!r}")
    p = _check_order(order)
    sel = np.zeros(nf + p + 1)
    sel[nf] = 1.0
    return sel


def _geometric(lead: float, step: float, count: int) -> np.ndarray:
    # lead * step**j, computed as lead / (1/step)**j when 1/step is an integer so that decimal tunings such as
    # 1e8, 1e6, ..., 1e0 come out exactly (1e8 * 0.01**3 is 100.00000000000001 in floating point).
    ratio = 1.0 / step
    if ratio == round(ratio) and ratio ** max(count - 1, 0) < 2.0**53:
        return np.array([lead / ratio**j for j in range(count)])
    return np.array([lead * step**j for j in range(count)])


def _chained(lead: float, steps: Sequence[float], count: int) -> np.ndarray:
    # lead, lead * steps[0], lead * steps[0] * steps[1], ..., the last step repeated.
    ratios = np.asarray(steps, dtype=float).reshape(-1)
    if ratios.size < 1 or not np.all(np.isfinite(ratios)) or np.any(ratios <= 0.0):
        raise ParameterError(f"q_steps must be a non-empty sequence of finite values > 0, got {steps!r}")
    used = ratios[np.minimum(np.arange(count - 1), ratios.size - 1)]  # steps[j - 1] for d_j, the last repeated
    return lead * np.concatenate([[1.0], np.cumprod(used)])


def scaled_covariances(
    order: int,
    *,
    flat: Sequence[float] = (1e-8, 1e-8),
    q_lead: float = 1e8,
    p_lead: float = 1e10,
    step: float = 1e-2,
    p_flat: Sequence[float] = (1e-4, 1e-4),
    q_steps: Sequence[float] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Process noise Qw and initial covariance P0 following the pattern of (74)-(75), for any order p.

    ``Qw = diag(flat..., q_lead * step**j for j = 0..p)``,
    ``P0 = diag(p_flat..., p_lead * step**j for j = 0..p)``: progressively smaller noise on the higher-order
    disturbance components (Section 4.6 scales the disturbance covariance "accordingly to p"). With the
    defaults and p = 4 this is exactly (74)-(75): ``Qw = diag(1e-8, 1e-8, 1e8, 1e6, 1e4, 1e2, 1e0)``,
    ``P0 = diag(1e-4, 1e-4, 1e10, 1e8, 1e6, 1e4, 1e2)``. Returned as full (n, n) matrices.

    ``q_steps`` (None: ``step`` throughout) gives Qw's ratios of successive disturbance entries instead,
    ``Qw[d_j] / Qw[d_{j-1}] = q_steps[j - 1]`` with the last ratio repeated, e.g. ``(0.3, 1e-4)`` for
    ``q_lead * (1, 0.3, 3e-5, 3e-9, ...)``; P0 keeps ``step``.
    """
    p = _check_order(order)
    q_flat = np.asarray(flat, dtype=float).reshape(-1)
    p0_flat = np.asarray(p_flat, dtype=float).reshape(-1)
    if q_flat.size < 1 or not np.all(np.isfinite(q_flat)) or np.any(q_flat < 0.0):
        raise ParameterError(f"flat must be a non-empty sequence of finite values >= 0, got {flat!r}")
    if p0_flat.size != q_flat.size or not np.all(np.isfinite(p0_flat)) or np.any(p0_flat <= 0.0):
        raise ParameterError(
            f"p_flat must be a sequence of {q_flat.size} finite values > 0 (one per flat state), "
            f"got {p_flat!r}"
        )
    for name, value in (("q_lead", q_lead), ("p_lead", p_lead)):
        if not (isinstance(value, numbers.Real) and np.isfinite(value) and value > 0.0):
            raise ParameterError(f"{name} must be a finite number > 0, got {value!r}")
    if not (isinstance(step, numbers.Real) and np.isfinite(step) and 0.0 < step):
        raise ParameterError(f"step must be a finite number > 0, got {step!r}")
    n_p = p + 1
    q_disturbance = _geometric(float(q_lead), float(step), n_p) if q_steps is None else \
        _chained(float(q_lead), q_steps, n_p)
    Qw = np.diag(np.concatenate([q_flat, q_disturbance]))
    P0 = np.diag(np.concatenate([p0_flat, _geometric(float(p_lead), float(step), n_p)]))
    return Qw, P0


# ----------------------------------------------------------------------------------------------------
# Kalman filter
# ----------------------------------------------------------------------------------------------------
def _joseph(
    P: np.ndarray, K: np.ndarray, c: np.ndarray, Rv: float, M: np.ndarray, tmp: np.ndarray, out: np.ndarray
) -> None:
    """out = (I - K c) P (I - K c)' + Rv K K', symmetrised. M, tmp: (n, n) work buffers; out must not be P."""
    np.multiply(K[:, None], c[None, :], out=M)
    np.negative(M, out=M)
    M.flat[:: M.shape[0] + 1] += 1.0
    np.matmul(M, P, out=tmp)
    np.matmul(tmp, M.T, out=out)
    out += Rv * np.multiply.outer(K, K)
    _symmetrise(out, tmp)


def _symmetrise(P: np.ndarray, tmp: np.ndarray) -> None:
    np.add(P, P.T, out=tmp)
    np.multiply(tmp, 0.5, out=P)


def steady_state_kalman(
    A: np.ndarray, C: np.ndarray, Qw: np.ndarray, Rv: float
) -> tuple[np.ndarray, np.ndarray]:
    """Steady-state filter-form gain K and a-priori covariance P_pred from the discrete Riccati equation.

    ``P_pred = A P_pred A' - A P_pred C' (C P_pred C' + Rv)^-1 C P_pred A' + Qw`` is solved with
    ``scipy.linalg.solve_discrete_are`` on the dual (filtering) problem;
    ``K = P_pred C' / (C P_pred C' + Rv)`` is the gain of the correction (72), returned 1-D.
    (python-control's ``dlqe`` returns the predictor-form gain ``A K``.) The a-posteriori covariance is
    ``(I - K C) P_pred (I - K C)' + Rv K K'``.

    Raises SolverError if the Riccati solver fails or its solution does not satisfy the equation.
    """
    A_ = _as_square(A, "A", "")
    n = A_.shape[0]
    c = _as_vector(C, "C", "", n, what="a single-output row")
    Q = _as_covariance(Qw, "Qw", "", n, definite=False)
    r = _as_rv(Rv, "")
    try:
        P = scipy.linalg.solve_discrete_are(A_.T, c[:, None], Q, np.array([[r]]))
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise SolverError(
            f"steady_state_kalman: discrete Riccati equation has no stabilising solution ({exc})"
        ) from exc
    P = 0.5 * (P + P.T)
    h = P @ c
    S = float(c @ h) + r
    K = h / S
    # Residual of the Riccati equation, judged on the diagonally scaled matrices (units-independent).
    resid = A_ @ P @ A_.T - np.outer(A_ @ h, A_ @ h) / S + Q - P
    d = np.sqrt(np.maximum(np.abs(np.diag(P)), np.finfo(float).tiny))
    rel = float(np.max(np.abs(resid / np.outer(d, d))))
    if not np.all(np.isfinite(P)) or rel > 1e-6:
        raise SolverError(f"steady_state_kalman: Riccati solution inaccurate (scaled residual {rel:.3g})")
    return K, P


#: Samples in the first block of the closed-form gain schedule; each further block is twice as long, up to the
#: largest (which bounds the working memory: a few (block, n, n) arrays).
_SCHEDULE_FIRST_BLOCK = 256
_SCHEDULE_MAX_BLOCK = 4096
#: Largest scaled residual of the Riccati difference equation accepted from the closed form (else the recursion).
_SCHEDULE_RTOL = 1e-8


def kalman_gain_schedule(
    A: np.ndarray,
    C: np.ndarray,
    Qw: np.ndarray,
    Rv: float,
    P0: np.ndarray,
    n: int,
    *,
    freeze_tol: float | None = None,
) -> tuple[np.ndarray, int | None]:
    """The gains K(0), K(1), ... of the time-varying filter (69)-(72) from ``P(0|-1) = P0``, without the recursion.

    The gains do not depend on the data. With ``P`` the stabilising solution of the Riccati equation, ``S = C P C' +
    Rv`` and the closed-loop matrix ``Ab = A (I - K C)``, the a-priori covariance of the Riccati difference equation
    is, exactly (the difference ``P(k|k-1) - P`` obeys a Riccati equation without forcing term, whose inverse
    is a Stein recursion),

        P(k|k-1) = P + Ab^k D0 (I + O_k D0)^-1 Ab'^k,   D0 = P0 - P,   O_k = sum_{j<k} Ab'^j C' C Ab^j / S,

    so ``K(k) = P(k|k-1) C' / (C P(k|k-1) C' + Rv)`` for every k at once: batched products, a cumulative sum and
    batched solves in blocks of samples (``Ab^k`` by doubling). The states are scaled by ``sqrt(diag P0)`` first
    (the tuning spans 18 orders of magnitude) and ``P`` is refined by Newton steps on the Riccati equation, so the
    gains agree with an extended-precision recursion to a few 1e-13 relative, as the float64 recursion does to
    ~1e-13 (``tests/test_estimation.py``).

    Stops after the gain that freezes (``freeze_tol``, the rule of :class:`KalmanFilter`: the first k >= 1 with
    ``|K_i(k) - K_i(k-1)| <= freeze_tol |K_i(k)|`` for every i) or after n gains; returns (gains (m, n_x),
    frozen_at or None), as :meth:`KalmanFilter.gain_sequence` does. Soundness: the closed form's covariances are
    checked against the difference equation itself on every 16th sample of each block and its last (scaled
    residual <= 1e-8); when that fails, or the Riccati equation has no stabilising solution, the gains come from
    the recursion (:meth:`KalmanFilter.gain_sequence`).
    """
    m_max = int(n)
    if m_max < 1:
        raise ParameterError(f"kalman_gain_schedule needs n >= 1, got {n!r}")
    A_ = _as_square(A, "A", "")
    nx = A_.shape[0]
    c = _as_vector(C, "C", "", nx, what="a single-output row")
    Q = _as_covariance(Qw, "Qw", "", nx, definite=False)
    r = _as_rv(Rv, "")
    P0_ = _as_covariance(P0, "P0", "", nx, definite=True)
    d = np.sqrt(np.diag(P0_))  # x = diag(d) x_s: the filter of x_s has K = diag(d) K_s
    try:
        scaled = _closed_form_gains(A_ * d[None, :] / d[:, None], c * d, Q / np.outer(d, d), r,
                                    P0_ / np.outer(d, d), m_max, freeze_tol)
    except (SolverError, np.linalg.LinAlgError):
        scaled = None
    if scaled is None:
        twin = KalmanFilter(A_, np.zeros(nx), c, Q, r, P0_, freeze_tol=freeze_tol)
        return twin.gain_sequence(m_max)
    gains, frozen_at = scaled
    return gains * d[None, :], frozen_at


def _matrix_powers(M: np.ndarray, count: int) -> np.ndarray:
    """M^0, M^1, ..., M^(count-1) as a (count, n, n) array, by doubling (log2(count) batched products)."""
    n = M.shape[0]
    out = np.empty((count, n, n))
    out[0] = np.eye(n)
    have = 1
    while have < count:
        take = min(have, count - have)
        np.matmul(out[have - 1] @ M, out[:take], out=out[have : have + take])  # M^have M^i
        have += take
    return out


def _riccati_map(A: np.ndarray, c: np.ndarray, Q: np.ndarray, r: float, P: np.ndarray) -> np.ndarray:
    """One step of the Riccati difference equation, P(k|k-1) -> P(k+1|k), for a batch (..., n, n) of P."""
    AP = A @ P
    Ah = AP @ c
    s = P @ c @ c + r
    return AP @ A.T - Ah[..., :, None] * Ah[..., None, :] / s[..., None, None] + Q


def _refined_riccati(A: np.ndarray, c: np.ndarray, Q: np.ndarray, r: float) -> np.ndarray:
    """The stabilising Riccati solution: scipy's, then Newton steps ``P += X``, ``X - Ab X Ab' = Ric(P) - P`` (the
    Stein equation by Smith's doubling), kept while they reduce the residual."""
    _, P = steady_state_kalman(A, c, Q, r)
    best = float(np.max(np.abs(_riccati_map(A, c, Q, r, P) - P)))
    for _ in range(3):
        R = _riccati_map(A, c, Q, r, P) - P
        K = P @ c / (float(c @ P @ c) + r)
        Ak = A - np.outer(A @ K, c)
        X = R.copy()
        for _ in range(64):  # X = sum_j Ab^j R Ab'^j: after i doublings 2^i terms
            step = Ak @ X @ Ak.T
            X += step
            if not np.max(np.abs(step)) > 1e-17 * np.max(np.abs(X)):
                break
            Ak = Ak @ Ak
        candidate = P + 0.5 * (X + X.T)
        resid = float(np.max(np.abs(_riccati_map(A, c, Q, r, candidate) - candidate)))
        if not resid < best:
            break
        P, best = candidate, resid
    return P


def _closed_form_gains(
    A: np.ndarray, c: np.ndarray, Q: np.ndarray, r: float, P0: np.ndarray, m_max: int, freeze_tol: float | None
) -> tuple[np.ndarray, int | None] | None:
    """The closed form of :func:`kalman_gain_schedule` on (already scaled) matrices; None if it fails its check."""
    nx = A.shape[0]
    P = _refined_riccati(A, c, Q, r)
    Pc = P @ c
    cPc = float(c @ Pc)
    S = cPc + r
    Ab = A - np.outer(A @ (Pc / S), c)
    D0 = P0 - P
    eye = np.eye(nx)
    powers = _matrix_powers(Ab, min(_SCHEDULE_FIRST_BLOCK, m_max))  # Ab^i within a block
    lead = eye  # Ab^start
    gram_start = np.zeros((nx, nx))  # gram at the first sample of the block
    out = np.empty((m_max, nx))
    K_prev: np.ndarray | None = None
    start, block = 0, _SCHEDULE_FIRST_BLOCK
    while start < m_max:
        m = min(block, m_max - start)
        if powers.shape[0] < m:
            powers = _matrix_powers(Ab, m)
        Abk = lead @ powers[:m]  # Ab^k, k = start .. start + m - 1
        v = c @ Abk  # rows C Ab^k
        terms = v[:, :, None] * v[:, None, :] / S
        gram = np.cumsum(terms, axis=0)
        gram -= terms  # O_k = sum_{j<k}, so subtract the k-th term again
        gram += gram_start
        M = eye + gram @ D0
        y = np.linalg.solve(M, v[:, :, None])[:, :, 0]  # (I + O_k D0)^-1 Ab'^k C'
        dh = np.einsum("kij,kj->ki", Abk, y @ D0)  # Ab^k D0 (I + O_k D0)^-1 Ab'^k C' = (P(k|k-1) - P) C'
        K = (Pc + dh) / (cPc + dh @ c + r)[:, None]
        if not np.all(np.isfinite(K)):
            return None
        if m >= 2:  # soundness: the covariances satisfy the Riccati difference equation
            idx = np.unique(np.r_[np.arange(0, m - 1, 16), m - 2])
            P_k = P + _closed_form_delta(Abk[idx], D0, M[idx])
            P_next = P + _closed_form_delta(Abk[idx + 1], D0, M[idx + 1])
            d = np.sqrt(np.abs(np.diagonal(P_next, axis1=1, axis2=2)))
            scaled = np.abs(_riccati_map(A, c, Q, r, P_k) - P_next) / (d[:, :, None] * d[:, None, :])
            if not np.max(scaled) <= _SCHEDULE_RTOL:
                return None
        out[start : start + m] = K
        if freeze_tol is not None:
            # KalmanFilter's rule: the first k >= 1 with |K(k) - K(k-1)| <= tol |K(k)| in every component
            first = 1 if K_prev is None else 0
            prev = K[:-1] if K_prev is None else np.concatenate([K_prev[None, :], K[:-1]])
            ok = np.all(np.abs(K[first:] - prev) <= freeze_tol * np.abs(K[first:]), axis=1)
            hit = np.flatnonzero(ok)
            if hit.size:
                k = start + first + int(hit[0])
                return out[: k + 1].copy(), k
        K_prev = K[-1]
        gram_start = gram[-1] + terms[-1]
        lead = Abk[-1] @ Ab
        start += m
        block = min(2 * block, _SCHEDULE_MAX_BLOCK)
    return out, None


def _closed_form_delta(Abk: np.ndarray, D0: np.ndarray, M: np.ndarray) -> np.ndarray:
    """P(k|k-1) - P = Ab^k D0 (I + O_k D0)^-1 Ab'^k for a batch of k (symmetrised)."""
    X = np.linalg.solve(np.swapaxes(M, 1, 2), np.swapaxes(Abk @ D0, 1, 2))  # (Ab^k D0 M^-1)'
    D = np.swapaxes(X, 1, 2) @ np.swapaxes(Abk, 1, 2)
    return 0.5 * (D + np.swapaxes(D, 1, 2))


class KalmanFilter:
    """Discrete Kalman filter (69)-(72) for ``x(k+1) = A x + B u + w``, ``y = C x + v`` (one input/output).

    Per sample k::

        x_kk = kf.update(y_k)   # correction (71)-(72) of the prediction x(k|k-1) with measurement y_k
        ...                     # use x_kk (e.g. as the MPC's initial state), compute u_k
        kf.predict(u_k)         # prediction (70): x(k+1|k), P(k+1|k)

    The initial prediction is ``x(0|-1) = x0`` (default zeros, the paper's xhat(0) = 0) with covariance
    ``P(0|-1) = P0``, corrected by the first measurement y(0). ``first_update=False`` is the paper's reading of
    (70)-(72) instead: ``x(0|0) = x0``, ``P(0|0) = P0``, the first update leaves them unchanged (gain 0) and the
    first correction uses y(1) (docs/model.md, "open readings"). Calls must alternate update/predict; nothing is
    checked per step.

    The covariance is propagated with the Joseph form ``P = (I - K C) P (I - K C)' + Rv K K'`` and symmetrised
    after each update and prediction. The innovation covariance S is a scalar, so no matrix is inverted. With
    ``steady_state=True`` the gain is the Riccati gain of :func:`steady_state_kalman` at every step and the
    covariances stay at the Riccati solution (a-priori) and its correction (a-posteriori).

    ``update`` returns a new array (a copy; safe to keep). The properties also return copies.

    ``freeze_tol`` (default None: never) stops the time-varying recursion once the gain has converged: when an
    update's gain differs from the previous update's by at most ``freeze_tol`` relative in every component
    (``|K_i(k) - K_i(k-1)| <= freeze_tol |K_i(k)|``), that gain is kept for all later samples and the
    covariances stay at their values of that sample (``frozen`` becomes True, ``frozen_at`` is the sample).
    The estimates then differ from the time-varying filter's by the remaining convergence of the gain only
    (the Riccati recursion converges geometrically; see ``tests/test_performance_equivalence.py``).
    """

    def __init__(
        self,
        A: np.ndarray,
        B: np.ndarray,
        C: np.ndarray,
        Qw: np.ndarray,
        Rv: float,
        P0: np.ndarray,
        *,
        x0: np.ndarray | None = None,
        steady_state: bool = False,
        freeze_tol: float | None = None,
        first_update: bool = True,
        label: str = "",
    ) -> None:
        if not isinstance(label, str):
            raise ParameterError(f"label must be a string, got {label!r}")
        self.label = label
        if freeze_tol is not None and not (
            isinstance(freeze_tol, numbers.Real) and not isinstance(freeze_tol, bool)
            and np.isfinite(freeze_tol) and 0.0 <= freeze_tol < 1.0
        ):
            raise ParameterError(f"{_prefix(label)}freeze_tol must be None or a number in [0, 1), got {freeze_tol!r}")
        self._freeze_tol = None if freeze_tol is None else float(freeze_tol)
        self._A = _as_square(A, "A", label)
        n = self._A.shape[0]
        self._n = n
        self._b = _as_vector(B, "B", label, n, what="a single-input column")
        self._c = _as_vector(C, "C", label, n, what="a single-output row")
        self._Q = _as_covariance(Qw, "Qw", label, n, definite=False)
        self._r = _as_rv(Rv, label)
        self._P0 = _as_covariance(P0, "P0", label, n, definite=True)
        self._x0 = np.zeros(n) if x0 is None else _as_vector(x0, "x0", label, n, what="an initial state")
        self._steady = bool(steady_state)
        self._first_update = bool(first_update)
        self._AT = np.ascontiguousarray(self._A.T)
        for arr in (self._A, self._AT, self._b, self._c, self._Q, self._P0, self._x0):
            arr.flags.writeable = False

        # State and work buffers (allocated once, updated in place).
        self._x_pred = np.empty(n)
        self._x_filt = np.empty(n)
        self._P_pred = np.empty((n, n))
        self._P_filt = np.empty((n, n))
        self._K = np.empty(n)
        self._K_prev = np.empty(n)
        self._h = np.empty(n)
        self._M = np.empty((n, n))
        self._tmp = np.empty((n, n))

        if self._steady:
            try:
                K_ss, P_ss = steady_state_kalman(self._A, self._c, self._Q, self._r)
            except SolverError as exc:
                raise SolverError(f"{_prefix(label)}{exc}") from exc
            self._K_ss = K_ss
            self._P_pred_ss = P_ss
            self._P_filt_ss = np.empty((n, n))
            _joseph(P_ss, K_ss, self._c, self._r, self._M, self._tmp, self._P_filt_ss)
            for arr in (self._K_ss, self._P_pred_ss, self._P_filt_ss):
                arr.flags.writeable = False
        self.reset()

    # -- lifecycle -------------------------------------------------------------------------------------------
    def reset(self) -> None:
        """Back to ``x(0|-1) = x0``, ``P(0|-1) = P0`` (the Riccati solution if steady_state).

        Until the first update, x_filtered is x0 and P_filtered is P0 (its correction if steady_state)."""
        self._x_pred[:] = self._x0
        self._x_filt[:] = self._x0
        self._updates = 0
        self._frozen_at: int | None = None
        if self._steady:
            self._P_pred[:] = self._P_pred_ss
            self._P_filt[:] = self._P_filt_ss
            self._K[:] = self._K_ss
        else:
            self._P_pred[:] = self._P0
            self._P_filt[:] = self._P0
            np.matmul(self._P0, self._c, out=self._h)
            self._K[:] = self._h / (float(self._c @ self._h) + self._r)

    # -- recursion -------------------------------------------------------------------------------------------
    def update(self, y: float) -> np.ndarray:
        """Correction (71)-(72) with measurement y(k); returns x(k|k) as a new array."""
        c = self._c
        if self._updates == 0 and not self._first_update:
            # the paper's start: x(0|0) = x0, P(0|0) = P0; the first correction is with y(1)
            self._K[:] = 0.0
            self._P_filt[:] = self._P_pred
            self._updates = 1
            self._x_filt[:] = self._x_pred
            return self._x_filt.copy()
        if not self._steady and self._frozen_at is None:
            h = self._h
            if self._freeze_tol is not None:
                self._K_prev[:] = self._K
            np.matmul(self._P_pred, c, out=h)
            np.multiply(h, 1.0 / (float(c @ h) + self._r), out=self._K)
            _joseph(self._P_pred, self._K, c, self._r, self._M, self._tmp, self._P_filt)
            if self._freeze_tol is not None and self._updates > 0:
                np.subtract(self._K, self._K_prev, out=h)
                if np.all(np.abs(h) <= self._freeze_tol * np.abs(self._K)):
                    self._frozen_at = self._updates
        self._updates += 1
        # y and u may be Python floats or 1-element arrays (no conversion, no checks on the per-step path)
        np.multiply(self._K, y - c @ self._x_pred, out=self._x_filt)
        self._x_filt += self._x_pred
        return self._x_filt.copy()

    def predict(self, u: float) -> None:
        """Prediction (70) with the input u(k) applied over [k, k+1): x(k+1|k), P(k+1|k)."""
        np.matmul(self._A, self._x_filt, out=self._x_pred)
        self._x_pred += self._b * u
        if not self._steady and self._frozen_at is None:
            np.matmul(self._A, self._P_filt, out=self._tmp)
            np.matmul(self._tmp, self._AT, out=self._P_pred)
            self._P_pred += self._Q
            _symmetrise(self._P_pred, self._tmp)

    @property
    def fingerprint(self) -> bytes:
        """A digest of everything the gain recursion depends on (A, B, C, Qw, Rv, P0, x0, the mode, freeze_tol)."""
        h = hashlib.blake2b(digest_size=20)
        for arr in (self._A, self._b, self._c, self._Q, self._P0, self._x0):
            h.update(np.ascontiguousarray(arr).tobytes())
        h.update(repr((self._n, self._r, self._steady, self._freeze_tol, self._first_update)).encode())
        return h.digest()

    def gain_sequence(self, n: int) -> tuple[np.ndarray, int | None]:
        """The gains K(0), K(1), ... that updates 0, 1, ... use after a ``reset`` (they do not depend on the data).

        Computed by a fresh filter with the same matrices (this one is not touched), so they are the very numbers the
        recursion produces. Stops at the sample where the gain freezes (``freeze_tol``) or after n samples; returns
        (gains (m, n_x), frozen_at or None). With ``steady_state`` the sequence is the Riccati gain once.
        """
        m_max = int(n)
        if m_max < 1:
            raise ParameterError(f"{_prefix(self.label)}gain_sequence needs n >= 1, got {n!r}")
        twin = KalmanFilter(self._A, self._b, self._c, self._Q, self._r, self._P0, x0=self._x0,
                            steady_state=self._steady, freeze_tol=self._freeze_tol,
                            first_update=self._first_update, label=self.label)
        if self._steady:
            return twin.gain[None, :], 0
        gains = np.empty((m_max, self._n))
        for k in range(m_max):
            twin.update(0.0)
            gains[k] = twin._K
            twin.predict(0.0)
            if twin._frozen_at is not None:
                return gains[: k + 1].copy(), twin._frozen_at
        return gains, None

    def gain_schedule(self, n: int) -> tuple[np.ndarray, int | None]:
        """The gains of :meth:`gain_sequence` from the closed form of :func:`kalman_gain_schedule` (no recursion;
        equal to the recursion's gains to rounding, about 1e-13 relative), with the same freezing rule and return
        value (``first_update=False``: gain 0 at k = 0, then the schedule from P(1|0)). With ``steady_state`` the
        Riccati gain once."""
        if self._steady:
            return self.gain_sequence(n)
        if self._first_update:
            return kalman_gain_schedule(self._A, self._c, self._Q, self._r, self._P0, n, freeze_tol=self._freeze_tol)
        # the paper's start: gain 0 at k = 0, then the schedule from P(1|0) = A P0 A' + Q, one sample later
        m_max = int(n)
        if m_max < 1:
            raise ParameterError(f"{_prefix(self.label)}gain_schedule needs n >= 1, got {n!r}")
        first = np.zeros((1, self._n))
        if m_max == 1:
            return first, None
        P1 = self._A @ self._P0 @ self._AT + self._Q
        later, frozen_at = kalman_gain_schedule(self._A, self._c, self._Q, self._r, 0.5 * (P1 + P1.T), m_max - 1,
                                                freeze_tol=self._freeze_tol)
        return np.concatenate([first, later]), None if frozen_at is None else frozen_at + 1

    def filter_record(self, u: ArrayLike, y: ArrayLike, *, fast: bool = False) -> np.ndarray:
        """x(k|k) for k = 0 .. n-1 of the filter run from its reset state over a whole record: what ``update(y[k])``
        then ``predict(u[k])`` return and do for each k, without touching this filter's state.

        The gains come from :meth:`gain_schedule` (the same rule for freezing; after the last scheduled gain it is
        kept), so a sample costs one small mat-vec instead of the covariance recursion; the estimates equal the
        recursion's to rounding (``tests/test_estimation.py``). Returns an (n, n_x) array. ``fast``: the
        recursion x(k|k) = F_k x(k-1|k-1) + g_k over the whole record as one banded triangular solve
        (``lti.varying_recursion``, ~5-10x faster), equal to the loop to ~1e-15 relative but not to the bit: for
        the fits (Table 1 and every shipped value keep the loop)."""
        u_arr = np.asarray(u, dtype=float).reshape(-1)
        y_arr = np.asarray(y, dtype=float).reshape(-1)
        if u_arr.shape != y_arr.shape:
            raise ParameterError(f"{_prefix(self.label)}u and y must have the same length, got {u_arr.size} and "
                                 f"{y_arr.size}")
        n = y_arr.size
        out = np.empty((n, self._n))
        if n == 0:
            return out
        gains, _ = self.gain_schedule(n)
        m = gains.shape[0]
        IKc = np.eye(self._n)[None, :, :] - gains[:, :, None] * self._c[None, None, :]
        F = IKc @ self._A  # x(k|k) = F_k x(k-1|k-1) + g_k, k >= 1
        fb = IKc @ self._b
        last = m - 1
        # g_k = (I - K_k C) B u(k-1) + K_k y(k), every k at once (the last gain repeated beyond the schedule)
        k_idx = np.minimum(np.arange(n), last)
        g = fb[k_idx] * np.r_[0.0, u_arr[:-1]][:, None] + gains[k_idx] * y_arr[:, None]
        x = IKc[0] @ self._x0 + gains[0] * y_arr[0]
        out[0] = x
        if fast and n > 1:
            return varying_recursion(F[1:n] if m >= n else F[np.minimum(np.arange(1, n), last)], x, g[1:])
        F_last = F[last]
        for k in range(1, n):
            x = (F[k] if k < m else F_last) @ x + g[k]
            out[k] = x
        return out

    # -- accessors (copies) ----------------------------------------------------------------------------------
    @property
    def n(self) -> int:
        """Dimension of the (augmented) state."""
        return self._n

    @property
    def steady_state(self) -> bool:
        return self._steady

    @property
    def freeze_tol(self) -> float | None:
        return self._freeze_tol

    @property
    def frozen(self) -> bool:
        """True once the time-varying gain has been frozen (see ``freeze_tol``)."""
        return self._frozen_at is not None

    @property
    def frozen_at(self) -> int | None:
        """The sample (0-based count of updates) whose gain was frozen, None while time-varying."""
        return self._frozen_at

    @property
    def constant_gain(self) -> bool:
        """True when every further update uses the current gain (steady_state, or frozen)."""
        return self._steady or self._frozen_at is not None

    @property
    def model(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A (n, n), B (n,), C (n,) of the filter's model (read-only arrays)."""
        return self._A, self._b, self._c

    @property
    def process_noise(self) -> np.ndarray:
        """Qw of (69) (a copy)."""
        return self._Q.copy()

    @property
    def initial_covariance(self) -> np.ndarray:
        """P(0|-1) = P0 (a copy)."""
        return self._P0.copy()

    @property
    def x_filtered(self) -> np.ndarray:
        """x(k|k) of the latest update (x0 before the first update)."""
        return self._x_filt.copy()

    @property
    def x_predicted(self) -> np.ndarray:
        """x(k+1|k) of the latest prediction (x0 = x(0|-1) before the first prediction)."""
        return self._x_pred.copy()

    @property
    def P_filtered(self) -> np.ndarray:
        """P(k|k) of the latest update (P0 before the first update; corrected Riccati solution if steady)."""
        return self._P_filt.copy()

    @property
    def P_predicted(self) -> np.ndarray:
        """P(k+1|k) of the latest prediction (P0 = P(0|-1) initially; the Riccati solution if steady)."""
        return self._P_pred.copy()

    @property
    def gain(self) -> np.ndarray:
        """Filter-form gain K (1-D) of the latest update (before the first update: the one it will use)."""
        return self._K.copy()
