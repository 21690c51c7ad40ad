"""Condensed tracking QP of the linear MPC, eqs. (27)-(32): exact fast path, exact active set, PIQP (dense) where
that does not settle.

Model and prediction, eq. (27)
------------------------------
``x(k+1) = A x(k) + B u(k)``, ``y(k) = C x(k)`` (one input, one output). Stacking the predicted outputs
``Y = [y(k+1) .. y(k+N)]`` and the planned inputs ``U = [u(k) .. u(k+N-1)]`` gives

    Y = Phi_y x0 + Psi_y U,   Phi_y[i] = C A^(i+1),   Psi_y[i, j] = C A^(i-j) B  (j <= i, else 0),

so ``Psi_y`` is lower-triangular Toeplitz with the Markov parameters ``C A^m B`` on its diagonals
(:func:`condense`).

Cost, eq. (28) generalised
--------------------------
    J(U) = qy ||Y - r||^2 + qu ||U - u*||^2 + qdu ||D U - e1 u_prev||^2,

where ``D`` is the N x N first-difference matrix (``D[i, i] = 1``, ``D[i, i-1] = -1``, so ``(D U)[0] = u(k)``
and ``(D U - e1 u_prev)[i] = u(k+i) - u(k+i-1)`` with ``u(k-1) = u_prev``). Substituting Y and expanding,

    J(U) = 1/2 U' H U + g' U + gamma,
    H = 2 (qy Psi_y' Psi_y + qu I + qdu D' D),
    g = 2 qy Psi_y' (Phi_y x0 - r) - 2 qu u* - 2 qdu e1 u_prev,

and gamma collects the terms free of U. This replaces the print's (29)-(30), whose linear term has a sign and
notation inconsistency (see docs/model.md): the unconstrained minimiser, the analogue of
(30)/(32), is ``U = -H^-1 g``, and it is affine in the data:

    U_unc = Kx x0 + Kr r + Ku u* + Kp u_prev,
    Kx = -2 qy H^-1 Psi_y' Phi_y,  Kr = 2 qy H^-1 Psi_y',  Ku = 2 qu H^-1,  Kp = 2 qdu H^-1 e1.

Constraints and the exact fast path
-----------------------------------
The QP is ``min 1/2 U'HU + g'U`` s.t. ``u_min <= U <= u_max``. It is strictly convex (H positive definite),
so its KKT conditions are necessary and sufficient. If ``U_unc`` lies in the box, it satisfies them with all
bound multipliers zero (stationarity ``H U + g = 0``, primal feasibility, complementarity trivially), hence it
*is* the optimum: :meth:`TrackingQP.solve` returns it without calling PIQP (status ``"fast_path"``).
Otherwise the exact active set below runs first and, where it does not settle, the linear term of the PIQP
``DenseSolver`` set up once in ``__init__`` is updated and PIQP is called. The first entry of the plan is the
applied input.

Exact active set from the unconstrained plan
--------------------------------------------
The QP depends on the data only through ``U_unc`` (``g = -H U_unc``), so a caller that has ``U_unc`` from its
own precomputed gains (the lean loop of ``controllers/flat_mpc.py``) calls
:meth:`TrackingQP.solve_from_unconstrained` (:meth:`TrackingQP.solve` forms ``U_unc`` and takes the same
path): the fast path as above, else an exact active-set solve (status ``"active_set"``): for a guessed set ``A``
of bounds held with equality, the plan and the multipliers follow from one linear solve, and the plan is accepted
only with a KKT certificate: primal feasibility of the free entries (1e-9 V; the others are the bounds), no
multiplier wrong-signed by more than 1e-10 lambda_min(H), stationarity ``H U + g + lambda = 0`` measured by one
mat-vec to ``KKT_EXACT``'s 1e-9 relative (``TrackingQP._certified``), complementarity by construction (lambda is
zero off the bounds, U is the bound on them); a certified set is *the* optimum (to rounding, not to an
interior-point tolerance). PIQP's plans are certified by ``kkt.check_box_kkt``. The first candidate is the previous
step's active set shifted by one sample (the receding horizon; on the +-20 V, 0.1 s Case III transition of
docs/performance.md it is the optimal set on 133 of the 148 constrained steps); an active set that is one run of
bounds {a..b-1} is solved from cached inverse Cholesky factors of (H^-1)[a:, a:] (three mat-vecs, no factorisation:
the iteration's step on that set; a tail {a..N-1} or a head {0..b-1} from blocks of triangular factors of H^-1 built
once, two mat-vecs), and the iteration stays on such solves while its sets are one run; where that does not settle
and the plan saturates at its far end, tails ``{m..N-1}`` at one bound are tried by bisection (each candidate from
the same tail factors: no factorisation either); other shapes go through the primal-dual active-set iteration with a
gathered factorisation. Every solver option (``CONSTRAINED_SOLVERS``) runs it first except ``piqp_direct``: the
default ``"piqp"`` with at most ``min(max(20, N // 5), DEFAULT_PATH_STEPS)`` active sets of that iteration,
``"active_set"`` with ``max(20, N // 5)`` (the same for N <= 150); PIQP solves the steps where it does not settle
(status ``"solved"``). Measured in docs/performance.md.

Compiled kernel. When ``motorbench.box_kernel`` (motorbench/box_kernel.c, built by setup.py; optional) imports and
N <= 200 (the run factors' cache), everything above up to the general iteration runs there in one call per
constrained step (``TrackingQP(kernel=...)``): the shifted start set, the run steps (tails, heads, middle runs,
every entry at a bound), the tail bisection and the run certificate, with the same tolerances and warm-start state
(the previous set, the tail guess's ratio, the masks handed to the general iteration) and the same decisions except
where a tested quantity is within rounding of its threshold (the paths round differently; near 1e306 products
overflow where the kernel skips structural zeros that BLAS multiplies); plans equal the Python path's to rounding
(tests/test_qp_kernel.py runs both; on the recorded Case III sequences every decision is alike). A middle run's
factor that is not cached yet is built by Python when the kernel first needs it (the process cache, shared with the
Python path). The general
iteration (1 of the 25 711 constrained steps of the +-17 V Case III sequence, none of the 148 of the +-20 V
transition) and PIQP with its polishing stay Python. The Python code is the reference and the fallback
(``kernel=False``, no kernel built, N > 200); a module built for another interface version than
:data:`KERNEL_ABI`, or from another version of its source, is ignored with a warning (motorbench.kernels).

Polishing. Whenever PIQP solves a QP (where the active set did not settle, or on every constrained step with
``constrained="piqp_direct"``), the bounds its multipliers identify as active are solved exactly by the same
active-set iteration and certified (status ``"solved"``, counted in ``piqp_polished``): the applied plan is exact
to rounding, not to PIQP's tolerance (~1e-7 V on u[0], ~1e-5 V at the far end of the plan, the study below). If
that set does not settle, PIQP's own (KKT-checked) iterate is the plan.

Fallback
--------
If PIQP does not report ``solved`` (or returns anything non-finite), the plan is ``clip(U_unc, u_min, u_max)``
with status ``"fallback:<PIQP status name>"`` (e.g. ``"fallback:PIQP_MAX_ITER_REACHED"``) and
``fallback=True``. If the data themselves are non-finite (NaN/inf in x0, r, u*, u_prev) PIQP is not called,
non-finite entries of ``U_unc`` are replaced (NaN -> 0, +-inf -> the bound) before clipping, and the status is
``"fallback:non_finite_data"``. The plan is never NaN.

Accuracy of PIQP and the default tolerances
-------------------------------------------
The objective is large (qy ~ 1e5, |g|_inf ~ 1e5..1e6) and PIQP's stopping tests are relative to it: the
dual residual ``|H U + g - z|`` may reach ``eps_rel * |g|``, and an error ``delta_r`` in it moves the plan by
up to ``delta_r / lambda_min(H)``. With PIQP's defaults (1e-8 / 1e-9 / 1e-8 / 1e-9) plans are off by ~1e-2 V.
Measured on the 7-state augmented DC-motor model of ``tests/test_qp.py`` (Ts = 0.01 s, N = 100, qy = 1e5,
qu = 1, |u| <= 48 V): (a) the 310 QPs with active bounds of its 500-step closed-loop sequence, (b) 200
random QPs (random states incl. |xi| ~ 2e4, reference steps of +-8 rad/s; Ts = 0.01 and 0.001 s). Reference:
quadprog's active set re-solved exactly (Cholesky of the reduced KKT system, sign-checked multipliers; agrees
with DAQP to 2e-12 V). Time: best-of-15 mean per PIQP solve on (a), one core of this machine's CPU,
PIQP 0.7.0 (AVX512 build).

====================================  ==========  ==========  =========  =========  ========  =====
eps_abs / eps_rel (gap_abs / gap_rel  (a) du[0]   (a) dU      (b) du[0]  (b) dU     time      iters
equal to them)                        max, V      max, V      max, V     max, V     ms/QP     max
====================================  ==========  ==========  =========  =========  ========  =====
1e-8 / 1e-9  (PIQP defaults)          7.9e-4      1.4e-2      2.7e-4     1.5e-1     0.40      12
1e-9 / 1e-10                          7.9e-6      5.0e-3      3.2e-5     4.9e-2     0.42      13
1e-10 / 1e-12                         7.9e-8      2.7e-4      3.2e-7     1.1e-3     0.46      14
1e-10 / 1e-13                         7.9e-8      1.4e-5      2.7e-8     1.9e-5     0.49      14
1e-10 / 1e-14  (**default**)          7.9e-10     1.0e-5      3.2e-9     1.4e-5     0.51      15
1e-12 / 1e-15                         7.9e-10     1.4e-7      2.7e-10    1.9e-7     0.53      15
====================================  ==========  ==========  =========  =========  ========  =====

No setting produced a fallback. For comparison: the fast path takes ~12-14 us per QP, quadprog ~1-2 ms and
DAQP ~0.3-0.7 ms on (a) (timings vary by ~1.5x with the load of the shared machine). ``eps_rel = 1e-14``
keeps a ~20-100x margin above the round-off floor of PIQP's relative residuals (observed ~1e-16..5e-16), so
it should not stall; 1e-15 is more accurate but sits within ~2-10x of that floor.
The far end of the plan (entries that hardly affect J) is the least accurate part; ``u[0]`` is what matters.
Outside the studied regime accuracy degrades: e.g. N = 300 with qu = 0.01 gave |du[0]| up to ~1e-5 V with the
defaults (1e-7 V with 1e-12 / 1e-15). ``eps_abs`` and ``eps_duality_gap_abs`` must be > 0 (PIQP rejects 0).
"""

from __future__ import annotations

import functools
import hashlib
import math
import warnings
from dataclasses import dataclass
from numbers import Integral, Real
from typing import Any

import numpy as np
import piqp
import scipy.linalg

from motorbench import kernels
from motorbench.errors import ParameterError
from motorbench.kkt import KKT_EXACT, KKT_PIQP, check_box_kkt
from motorbench.recent import Recent

__all__ = ["KERNEL", "KERNEL_ABI", "QPSolution", "TrackingQP", "condense"]

#: The interface version of motorbench/box_kernel.c this module calls (BOX_KERNEL_ABI there).
KERNEL_ABI = 1

box_kernel = kernels.load("box_kernel", KERNEL_ABI)

#: Whether the compiled run steps are available (then :class:`TrackingQP` uses them by default, for N <= 200).
KERNEL = box_kernel is not None

#: Smallest accepted ratio lambda_min(H) / lambda_max(H); below it the QP is numerically singular.
_RCOND_MIN = 1e-12
#: Active-set KKT tolerances: a free entry may leave the box by _TOL_X volts (it is then clipped); a bound
#: multiplier may have the wrong sign by _TOL_LAMBDA * lambda_min(H) (moves the plan by <= _TOL_LAMBDA sqrt(N) V).
_TOL_X = 1e-9
_TOL_LAMBDA = 1e-10
#: Cache the run factors of the active-set solve (about N^3 / 3 floats if every start occurs) only up to this horizon.
_TAIL_CACHE_MAX_N = 200


_potrf, _potrs = scipy.linalg.lapack.get_lapack_funcs(("potrf", "potrs"), (np.empty(1),))


_max = np.maximum.reduce

#: Run factors (per start a) per Cholesky factor of H, shared by the TrackingQPs of a process with the same H (e.g.
#: the seeds of a scenario run one after the other in a worker); the few most recent factors are kept.
_RUN_CACHES: Recent[dict[int, np.ndarray]] = Recent(4)


def _run_cache(L: np.ndarray) -> dict[int, np.ndarray]:
    key = hashlib.blake2b(L.tobytes(), digest_size=16).digest() + str(L.shape).encode()
    return _RUN_CACHES.get(key, dict)


def _make_run_factor(Hinv: np.ndarray, runs: dict[int, np.ndarray], a: int) -> np.ndarray:
    """``inv(chol((H^-1)[a:, a:]))`` (lower triangular, C order, read-only), made and cached in ``runs`` (a
    function of the data, not a method: the compiled kernel holds it, and a bound method would tie the kernel and
    its TrackingQP in a reference cycle that the kernel cannot break)."""
    C = np.linalg.cholesky(Hinv[a:, a:])
    Ci = np.ascontiguousarray(scipy.linalg.solve_triangular(C, np.eye(C.shape[0]), lower=True))
    Ci.setflags(write=False)
    runs[a] = Ci
    return Ci


def _frozen(M: np.ndarray) -> np.ndarray:
    """M read-only and C-ordered: M itself if it owns its C-ordered data, else a copy."""
    M = np.ascontiguousarray(M)
    if not M.flags.owndata:
        M = M.copy()
    M.setflags(write=False)
    return M


def _posv(M: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """x = M^-1 b for a symmetric positive definite M (Cholesky); None if M is not numerically definite."""
    c, info = _potrf(M.T, lower=True, overwrite_a=True)  # M symmetric and C-ordered: M.T is its Fortran view
    if info != 0:
        return None
    x, info = _potrs(c, b, lower=True)
    return x if info == 0 else None


def _stationary(r2: float, lam2: float, n_lam: int, stat2: float) -> bool:
    """``max|r| <= KKT_EXACT.stationarity * max(max|lam|, 1)`` for the residual r with ``r2 = ||r||_2^2`` and
    ``lam2 = ||lam||_2^2`` (``stat2``: the tolerance squared), tested in 2-norms (dot products instead of
    reductions): ``||r||_2 >= max|r|`` and ``||lam||_2 / sqrt(n_lam) <= max|lam|`` (``n_lam``: the nonzero
    multipliers), so the test is at least as strict (by up to sqrt(N n_lam); rounding leaves ~1e-13 relative, far
    inside)."""
    return r2 <= stat2 * max(lam2 / n_lam if n_lam else 0.0, 1.0)


def _run_certificate(r: np.ndarray, a: int, b: int, upper: bool, tol_l: float, stat2: float) -> bool | None:
    """The certificate of a plan whose active set is the one run ``a..b-1`` at the upper (or lower) bound, from
    ``r = H (u_unc - U) = -(H U + g)``: None if the measured multipliers ``r[a:b]`` have the wrong sign by more than
    ``tol_l`` (r untouched), else whether r vanishes off the run (:func:`_stationary`; ``r[a:b]`` is zeroed, so r is
    then the residual off the run). The free entries' feasibility is the caller's."""
    lam = r[a:b]
    if (lam[lam.argmin()] < -tol_l) if upper else (lam[lam.argmax()] > tol_l):
        return None
    lam2 = float(lam @ lam)
    r[a:b] = 0.0
    return _stationary(float(r @ r), lam2, b - a, stat2)


def _prefix(label: str) -> str:
    return f"{label}: " if label else ""


def _check_int(name: str, value: object, minimum: int, label: str) -> int:
    if isinstance(value, bool) or not isinstance(value, Integral) or int(value) < minimum:
        raise ParameterError(f"{_prefix(label)}{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _check_nonneg(name: str, value: object, label: str) -> float:
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(value) or value < 0:
        raise ParameterError(f"{_prefix(label)}{name} must be a finite number >= 0, got {value!r}")
    return float(value)


def _check_finite_scalar(name: str, value: object, label: str) -> float:
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(value):
        raise ParameterError(f"{_prefix(label)}{name} must be a finite real number, got {value!r}")
    return float(value)


def _model_arrays(A, B, C, label: str = "") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validate A (n, n), B (n,) or (n, 1), C (n,) or (1, n); return float64 A, B (n,), C (n,)."""
    p = _prefix(label)
    try:
        A = np.array(A, dtype=np.float64)
        B = np.array(B, dtype=np.float64)
        C = np.array(C, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"{p}A, B, C must be real numeric arrays ({exc})") from exc
    if A.ndim != 2 or A.shape[0] != A.shape[1] or A.shape[0] < 1:
        raise ParameterError(f"{p}A must be a square (n, n) matrix with n >= 1, got shape {A.shape}")
    n = A.shape[0]
    if B.shape not in ((n,), (n, 1)):
        raise ParameterError(f"{p}B must have shape ({n},) or ({n}, 1) to match A, got {B.shape}")
    if C.shape not in ((n,), (1, n)):
        raise ParameterError(f"{p}C must have shape ({n},) or (1, {n}) to match A, got {C.shape}")
    for name, M in (("A", A), ("B", B), ("C", C)):
        if not np.all(np.isfinite(M)):
            raise ParameterError(f"{p}{name} must contain only finite numbers")
    return A, B.reshape(n), C.reshape(n)


def condense(A, B, C, horizon, *, label: str = "") -> tuple[np.ndarray, np.ndarray]:
    """Stacked output prediction of eq. (27): ``Y = Phi_y x0 + Psi_y U`` over ``horizon`` = N steps.

    ``Y = [y(k+1) .. y(k+N)]``, ``U = [u(k) .. u(k+N-1)]``. Returns ``Phi_y`` (N, n) with rows
    ``C A^(i+1)`` and ``Psi_y`` (N, N), lower-triangular Toeplitz, ``Psi_y[i, j] = C A^(i-j) B``, ``j <= i``.
    """
    A, B, C = _model_arrays(A, B, C, label)
    N = _check_int("horizon", horizon, 1, label)
    n = A.shape[0]
    phi = np.empty((N, n))
    markov = np.empty(N)  # markov[m] = C A^m B
    row = C.copy()  # C A^i
    for i in range(N):
        markov[i] = row @ B
        row = row @ A
        phi[i] = row
    psi = scipy.linalg.toeplitz(markov, np.zeros(N))
    return phi, psi


@dataclass(frozen=True)
class QPSolution:
    """One solved QP: ``u`` (N,) is the optimal plan, ``u[0]`` the input to apply."""

    u: np.ndarray
    status: str  # "fast_path" | "active_set" | "solved" (PIQP, polished when it certifies) | "fallback:<reason>"
    fallback: bool  # True when PIQP failed (or the data were non-finite) and the clipped fallback was used
    iterations: int  # PIQP iterations (0 on the fast path and when PIQP was not called)


#: Solvers of the steps where the unconstrained plan leaves the box (or breaks a row of constrained_qp). ``piqp``
#: (the default; PIQP is the general solver, as the design asks): the exact active set first, bounded to
#: DEFAULT_PATH_STEPS active sets, PIQP (polished) where it does not settle. ``active_set``: the exact active set
#: with its own, larger budget, PIQP the last resort. ``piqp_direct``: PIQP (polished) on every such step, the
#: exact active set skipped (the path before it was the default; kept to cross-check it, ~0.5 ms per step).
CONSTRAINED_SOLVERS = ("piqp", "active_set", "piqp_direct")
#: Active sets (working-set changes) the default solver lets the exact active set try before PIQP takes the step.
DEFAULT_PATH_STEPS = 30


class TrackingQP:
    """The condensed box-constrained tracking QP of eqs. (27)-(32) with an exact unconstrained fast path.

    Everything time-invariant (``Phi_y``, ``Psi_y``, ``H``, its Cholesky factor, the affine gains of the
    unconstrained minimiser and the PIQP dense solver with ``P = H`` and the bounds) is built once here;
    :meth:`solve` only forms the gradient/unconstrained plan with a few mat-vecs and, when a bound would be
    violated, updates PIQP's linear term and solves. An instance reuses internal work buffers and one PIQP
    solver: use it from one thread at a time, and build it in the process that uses it (the PIQP solver
    object cannot be pickled).

    Parameters: ``A`` (n, n), ``B`` (n,)/(n, 1), ``C`` (n,)/(1, n); ``horizon`` N >= 1; weights ``qy``,
    ``qu``, ``qdu`` >= 0 (H must be positive definite: ``qu > 0`` or ``qdu > 0`` guarantees it, otherwise it
    is checked numerically); bounds ``u_min < u_max``; ``fast_path=False`` forces PIQP on every solve;
    ``constrained``, one of ``CONSTRAINED_SOLVERS``, the solver of the steps the fast path does not settle; PIQP's
    tolerances and ``max_iter`` (defaults from the accuracy study in the module docstring); ``label``
    prefixes error messages; ``kernel`` the active set's compiled run steps (None: where built and N <= 200, else
    the Python path; True: they must be used; False: the Python path; see :attr:`kernel`).
    """

    def __init__(
        self,
        A,
        B,
        C,
        *,
        horizon: int,
        qy: float,
        qu: float,
        qdu: float = 0.0,
        u_min: float,
        u_max: float,
        fast_path: bool = True,
        constrained: str = "piqp",
        eps_abs: float = 1e-10,
        eps_rel: float = 1e-14,
        eps_duality_gap_abs: float = 1e-10,
        eps_duality_gap_rel: float = 1e-14,
        max_iter: int = 250,
        label: str = "",
        kernel: bool | None = None,
    ) -> None:
        if not isinstance(label, str):
            raise ParameterError(f"label must be a str, got {label!r}")
        self.label = label
        p = _prefix(label)
        A, B, C = _model_arrays(A, B, C, label)
        N = _check_int("horizon", horizon, 1, label)
        qy = _check_nonneg("qy", qy, label)
        qu = _check_nonneg("qu", qu, label)
        qdu = _check_nonneg("qdu", qdu, label)
        u_min = _check_finite_scalar("u_min", u_min, label)
        u_max = _check_finite_scalar("u_max", u_max, label)
        if not u_min < u_max:
            raise ParameterError(f"{p}u_min must be < u_max, got u_min={u_min!r}, u_max={u_max!r}")
        if not isinstance(fast_path, bool):
            raise ParameterError(f"{p}fast_path must be True or False, got {fast_path!r}")
        if constrained not in CONSTRAINED_SOLVERS:
            raise ParameterError(f"{p}qp_solver must be one of {', '.join(CONSTRAINED_SOLVERS)}, got {constrained!r}")
        tolerances = {
            name: _check_nonneg(name, value, label)
            for name, value in (
                ("eps_abs", eps_abs),
                ("eps_rel", eps_rel),
                ("eps_duality_gap_abs", eps_duality_gap_abs),
                ("eps_duality_gap_rel", eps_duality_gap_rel),
            )
        }
        for name in ("eps_abs", "eps_duality_gap_abs"):  # PIQP rejects 0 (PIQP_INVALID_SETTINGS)
            if tolerances[name] <= 0.0:
                raise ParameterError(f"{p}{name} must be a finite number > 0, got {tolerances[name]!r}")
        max_iter = _check_int("max_iter", max_iter, 1, label)
        if kernel not in (None, True, False):
            raise ParameterError(f"{p}kernel must be None, True or False, got {kernel!r}")

        self.n = A.shape[0]
        self.horizon = N
        self.qy, self.qu, self.qdu = qy, qu, qdu
        self.u_min, self.u_max = u_min, u_max
        self.fast_path = fast_path
        self.constrained = constrained

        # --- prediction (27) and Hessian -------------------------------------------------------------------
        phi, psi = condense(A, B, C, N)
        self.phi_y, self.psi_y = phi, psi
        H = 2.0 * qy * (psi.T @ psi)
        H[np.diag_indices(N)] += 2.0 * qu
        if qdu > 0.0:
            # D'D for the first-difference matrix D (D[0,0] = 1): tridiagonal, diagonal [2, .., 2, 1], off -1.
            dtd = 2.0 * np.eye(N) - np.eye(N, k=1) - np.eye(N, k=-1)
            dtd[N - 1, N - 1] = 1.0
            H += 2.0 * qdu * dtd
        H = 0.5 * (H + H.T)
        eig = np.linalg.eigvalsh(H)
        if not (eig[-1] > 0.0 and eig[0] >= _RCOND_MIN * eig[-1]):
            raise ParameterError(
                f"{p}the Hessian H must be positive definite, lambda_min/lambda_max >= {_RCOND_MIN:g} "
                f"(use qu > 0 or qdu > 0); got eigenvalues in [{eig[0]:.3g}, {eig[-1]:.3g}] with qy={qy}, "
                f"qu={qu}, qdu={qdu}"
            )
        self._H = np.asfortranarray(H)
        self._H.setflags(write=False)
        self._chol = scipy.linalg.cho_factor(H, lower=True)
        self._lam_min = float(eig[0])

        # --- gradient pieces: g = Gx x0 + Gr r - 2 qu u* - 2 qdu e1 u_prev --------------------------------
        self._Gr = -2.0 * qy * psi.T  # (N, N)
        self._Gx = -self._Gr @ phi  # (N, n) = 2 qy Psi' Phi
        # --- unconstrained minimiser U = -H^-1 g = Kx x0 + Kr r + Ku u* + Kp u_prev -----------------------
        self._Kx = -scipy.linalg.cho_solve(self._chol, self._Gx)
        self._Kr = -scipy.linalg.cho_solve(self._chol, self._Gr)
        self._Ku = 2.0 * qu * scipy.linalg.cho_solve(self._chol, np.eye(N))
        self._ku_sum = self._Ku.sum(axis=1)  # Ku @ ones, for a scalar u*
        e1 = np.zeros(N)
        e1[0] = 1.0
        self._Kp = 2.0 * qdu * scipy.linalg.cho_solve(self._chol, e1)

        # work buffers (no big allocations per step)
        self._buf_u = np.empty(N)
        self._buf_g = np.empty(N)
        self._buf_t = np.empty(N)
        self._buf_r = np.empty(N)

        # --- exact active-set solver (solve_from_unconstrained) ---------------------------------------------
        Hc = np.ascontiguousarray(H)  # symmetric: row and column gathers of a C array are cheap
        Hc.setflags(write=False)
        self._Hc = Hc
        Hinv = scipy.linalg.cho_solve(self._chol, np.eye(N))
        Hinv = np.ascontiguousarray(0.5 * (Hinv + Hinv.T))
        Hinv.setflags(write=False)
        self._Hinv = Hinv
        self._runs = _run_cache(np.tril(self._chol[0]))  # _run_factor's cache
        # Every tail run {a..N-1} from two matrices: Hinv = R R' with R upper triangular (the Cholesky factor of the
        # reversed Hinv, reversed), so (Hinv)[a:, a:] = R[a:, a:] R[a:, a:]' and, with V = R^-1 (upper),
        # ((Hinv)[a:, a:])^-1 = V[a:, a:]' V[a:, a:] (trailing blocks of a triangular factor and of its inverse);
        # the plan's step (Hinv)[:, a:] lambda_A is R[:, a:] (V[a:, a:] delta_A) (Hinv V' = R). Every head run
        # {0..b-1} likewise from the lower factor Hinv = C C' and C^-1 (leading blocks).
        Lr = np.linalg.cholesky(Hinv[::-1, ::-1])
        self._tail_plan = _frozen(Lr[::-1, ::-1])  # R
        self._tail_factor = _frozen(scipy.linalg.solve_triangular(Lr, np.eye(N), lower=True)[::-1, ::-1])  # V
        self._head_plan: np.ndarray | None = None
        self._head_factor: np.ndarray | None = None
        if N <= _TAIL_CACHE_MAX_N:
            C0 = np.linalg.cholesky(Hinv)
            self._head_plan = _frozen(C0)
            self._head_factor = _frozen(scipy.linalg.solve_triangular(C0, np.eye(N), lower=True))
        self._tail_ratio = 1.0
        self._as_up = np.zeros(N, dtype=bool)  # active set of the previous constrained solve (warm start)
        self._as_lo = np.zeros(N, dtype=bool)
        # the previous call's active set (the warm start): (a, b, upper) if it was one run {a..b-1} at the upper
        # (or lower) bound, "masks" if the masks hold it, None if the previous call did not end on an active set
        self._as_prev: tuple[int, int, bool] | str | None = None
        self._as_max_iter = max(20, N // 5)  # the active set's budget (qp_solver: active_set; also polishing)
        # the default solver's: the same iteration, at most DEFAULT_PATH_STEPS active sets (as constrained_qp)
        self._as_steps = self._as_max_iter if constrained == "active_set" else min(self._as_max_iter,
                                                                                   DEFAULT_PATH_STEPS)
        # what _run_steps reads on every step, in one attribute (each attribute load costs on the hot path); the
        # bounds and matrices are fixed after __init__ (as everywhere in this class)
        self._run_env = (N, u_min, u_max, Hinv, Hc, self._runs, self._tail_plan, self._tail_factor, self._head_plan,
                         self._head_factor, self._buf_t, self._buf_r, _TOL_X, _TOL_LAMBDA * self._lam_min,
                         KKT_EXACT.stationarity ** 2)
        self._kernel_on = False
        self._box: Any = None  # the kernel's box_kernel.Box, made when the kernel is first switched on
        if kernel is None and box_kernel is not None and N <= _TAIL_CACHE_MAX_N:
            try:
                self.kernel = True
            except (TypeError, ValueError) as e:  # a module that does not take this data: the Python path
                warnings.warn(f"motorbench.box_kernel refused the data ({e}); the Python path is used", stacklevel=2)
        elif kernel:
            self.kernel = True

        # --- KKT certificate of PIQP's plans (kkt.check_box_kkt: rows [I; -I] U <= [u_max; -u_min]) --------
        self.piqp_certified = 0  # PIQP plans whose KKT conditions passed kkt.KKT_PIQP
        self.piqp_uncertified = 0  # ... and those that did not (applied all the same, counted in the manifest)
        self.piqp_polished = 0  # PIQP plans replaced by the exact solve of the active set PIQP identified

        # --- PIQP dense solver, set up once ----------------------------------------------------------------
        self._x_l = np.full(N, u_min)
        self._x_u = np.full(N, u_max)
        self._solver = piqp.DenseSolver()
        s = self._solver.settings
        s.verbose = False
        s.eps_abs = tolerances["eps_abs"]
        s.eps_rel = tolerances["eps_rel"]
        s.eps_duality_gap_abs = tolerances["eps_duality_gap_abs"]
        s.eps_duality_gap_rel = tolerances["eps_duality_gap_rel"]
        s.max_iter = max_iter
        c0 = np.zeros(N)
        self._check_piqp_arrays(c0)
        self._solver.setup(P=self._H, c=c0, x_l=self._x_l, x_u=self._x_u)

    # ------------------------------------------------------------------------------------------------------
    @property
    def kernel(self) -> bool:
        """Whether the active set's start sets, run steps and tail bisection run in the compiled kernel
        (motorbench/box_kernel.c; the same decisions but within rounding of a threshold, plans equal to rounding)
        or in the Python code below; may be switched. The general iteration (:meth:`_pdas`) and PIQP's polishing
        stay Python either way."""
        return self._box is not None and self._kernel_on

    @kernel.setter
    def kernel(self, on: bool) -> None:
        if on and self._box is None:
            if box_kernel is None:
                raise RuntimeError(kernels.not_built("box_kernel"))
            if self._head_plan is None or self._head_factor is None:
                raise ParameterError(f"{_prefix(self.label)}the compiled box kernel needs horizon <= "
                                     f"{_TAIL_CACHE_MAX_N} (the run factors' cache), got {self.horizon}")
            # the kernel holds the factors, the masks and the run factors' cache; the builder of a missing run
            # factor is a function of the data (a bound method would make a reference cycle through the kernel)
            self._box = box_kernel.Box(self._Hc, self._Hinv, self._tail_plan, self._tail_factor, self._head_plan,
                                       self._head_factor, self._runs,
                                       functools.partial(_make_run_factor, self._Hinv, self._runs), self._as_up,
                                       self._as_lo, self.u_min, self.u_max, _TOL_X, _TOL_LAMBDA * self._lam_min,
                                       KKT_EXACT.stationarity ** 2)
        self._kernel_on = bool(on)

    @property
    def hessian(self) -> np.ndarray:
        """H of ``1/2 U'HU + g'U`` (read-only, (N, N), f-contiguous)."""
        return self._H

    @property
    def gains(self) -> dict[str, np.ndarray]:
        """The affine gains of the unconstrained minimiser: ``U = Kx x0 + Kr r + Ku u* + Kp u_prev``."""
        return {"Kx": self._Kx, "Kr": self._Kr, "Ku": self._Ku, "Kp": self._Kp}

    def _check_piqp_arrays(self, c: np.ndarray) -> None:
        # PIQP 0.7 can segfault on wrongly sized vectors: check everything we pass before calling into it.
        N = self.horizon
        H = self._H
        ok = (
            H.dtype == np.float64
            and H.shape == (N, N)
            and H.flags.f_contiguous
            and all(
                v.dtype == np.float64 and v.shape == (N,) and v.flags.c_contiguous
                for v in (c, self._x_l, self._x_u)
            )
        )
        if not ok:  # an internal error, not bad user input
            raise RuntimeError("TrackingQP: internal PIQP argument has the wrong dtype, shape or layout")

    def _data(self, x0, r, ustar, u_prev) -> tuple[np.ndarray, np.ndarray, np.ndarray | float, float]:
        p = _prefix(self.label)
        N, n = self.horizon, self.n
        x0 = np.asarray(x0, dtype=np.float64)
        if x0.shape not in ((n,), (n, 1)):
            raise ParameterError(f"{p}x0 must have shape ({n},), got {x0.shape}")
        r = np.asarray(r, dtype=np.float64)
        if r.shape not in ((N,), (N, 1)):
            raise ParameterError(
                f"{p}r must have shape ({N},), one reference per horizon step, got {r.shape}"
            )
        us = np.asarray(ustar, dtype=np.float64)
        if us.ndim == 0:
            us_out: np.ndarray | float = float(us)
        elif us.shape in ((N,), (N, 1)):
            us_out = us.reshape(N)
        else:
            raise ParameterError(f"{p}ustar must be a scalar or have shape ({N},), got {us.shape}")
        up = np.asarray(u_prev, dtype=np.float64)
        if up.size != 1:
            raise ParameterError(f"{p}u_prev must be a scalar, got shape {up.shape}")
        return x0.reshape(n), r.reshape(N), us_out, float(up.reshape(()))

    def _unc_into(self, out: np.ndarray, x0, r, ustar, u_prev) -> np.ndarray:
        np.dot(self._Kx, x0, out=out)
        out += np.dot(self._Kr, r, out=self._buf_t)
        if self.qu > 0.0:
            if isinstance(ustar, float):
                if ustar != 0.0:
                    out += np.multiply(self._ku_sum, ustar, out=self._buf_t)
            else:
                out += np.dot(self._Ku, ustar, out=self._buf_t)
        if self.qdu > 0.0 and u_prev != 0.0:
            out += np.multiply(self._Kp, u_prev, out=self._buf_t)
        return out

    def _grad_into(self, out: np.ndarray, x0, r, ustar, u_prev) -> np.ndarray:
        np.dot(self._Gx, x0, out=out)
        out += np.dot(self._Gr, r, out=self._buf_t)
        if self.qu > 0.0:
            if isinstance(ustar, float):
                out -= 2.0 * self.qu * ustar
            else:
                out -= np.multiply(ustar, 2.0 * self.qu, out=self._buf_t)
        if self.qdu > 0.0:
            out[0] -= 2.0 * self.qdu * u_prev
        return out

    def gradient(self, x0, r, ustar, u_prev=0.0) -> np.ndarray:
        """g of ``1/2 U'HU + g'U``: ``2 qy Psi_y'(Phi_y x0 - r) - 2 qu u* - 2 qdu e1 u_prev`` (new array)."""
        x0, r, ustar, u_prev = self._data(x0, r, ustar, u_prev)
        return self._grad_into(np.empty(self.horizon), x0, r, ustar, u_prev)

    def unconstrained(self, x0, r, ustar, u_prev=0.0) -> np.ndarray:
        """The exact unconstrained minimiser ``-H^-1 g`` (cf. (30)/(32)) from the precomputed gains."""
        x0, r, ustar, u_prev = self._data(x0, r, ustar, u_prev)
        return self._unc_into(np.empty(self.horizon), x0, r, ustar, u_prev)

    def solve(self, x0, r, ustar, u_prev=0.0) -> QPSolution:
        """Solve the box-constrained QP for state ``x0``, references ``r`` (N,), ``ustar`` (N,) or scalar and
        the previous input ``u_prev`` (used only when qdu > 0). The module docstring describes the fast path
        and the fallback."""
        x0, r, ustar, u_prev = self._data(x0, r, ustar, u_prev)
        lo, hi = self.u_min, self.u_max
        with np.errstate(invalid="ignore", over="ignore"):  # non-finite data are handled below
            u_unc = self._unc_into(self._buf_u, x0, r, ustar, u_prev)
            finite = bool(np.all(np.isfinite(u_unc)))
            if finite and self.fast_path and u_unc.min() >= lo and u_unc.max() <= hi:
                return QPSolution(u=u_unc.copy(), status="fast_path", fallback=False, iterations=0)
            if finite:
                g = self._grad_into(self._buf_g, x0, r, ustar, u_prev)
        if not finite:
            return self._fallback(u_unc, "non_finite_data", 0)
        if not np.all(np.isfinite(g)):
            return self._fallback(u_unc, "non_finite_data", 0)
        if self.fast_path and self.constrained != "piqp_direct":
            sol = self._active_set(u_unc.copy())
            if sol is not None:
                return sol
        self._as_prev = None
        return self._piqp(g, u_unc)

    def _piqp(self, g: np.ndarray, u_unc: np.ndarray) -> QPSolution:
        """PIQP on the QP with linear term ``g`` (set up once in __init__); the clipped ``u_unc`` if it fails."""
        self._check_piqp_arrays(g)
        self._solver.update(c=g)
        status = self._solver.solve()
        result = self._solver.result
        iterations = int(result.info.iter)
        if status != piqp.PIQP_SOLVED:
            return self._fallback(u_unc, status.name, iterations)
        u = np.array(result.x, dtype=np.float64)
        if u.shape != (self.horizon,) or not np.all(np.isfinite(u)):
            return self._fallback(u_unc, "non_finite_solution", iterations)
        # The interior-point iterate may sit a hair outside the box; projecting onto the box can only move it
        # closer to the (feasible) optimum.
        np.clip(u, self.u_min, self.u_max, out=u)
        # KKT certificate with PIQP's bound multipliers (kkt.KKT_PIQP); counted, the plan is PIQP's either way
        z_bu, z_bl = np.asarray(result.z_bu, dtype=np.float64), np.asarray(result.z_bl, dtype=np.float64)
        lam = np.r_[z_bu, z_bl]
        if check_box_kkt(self._H, g, self.u_min, self.u_max, u, z_bu, z_bl, KKT_PIQP).ok:
            self.piqp_certified += 1
        else:
            self.piqp_uncertified += 1
        # Polishing: the bounds PIQP's multipliers identify as active, solved exactly (the active-set iteration of
        # solve_from_unconstrained from there): the plan exact to rounding instead of to PIQP's tolerance.
        N = self.horizon
        scale = max(1.0, float(_max(np.abs(lam))))
        up = lam[:N] / scale > (self.u_max - u) / (1.0 + abs(self.u_max))
        low = (lam[N:] / scale > (u - self.u_min) / (1.0 + abs(self.u_min))) & ~up
        self._as_up[:] = up
        self._as_lo[:] = low
        pol = self._pdas(u_unc, iterations, "given", self._as_max_iter)
        if pol is not None:
            self.piqp_polished += 1
            return QPSolution(u=pol.u, status="solved", fallback=False, iterations=pol.iterations)
        return QPSolution(u=u, status="solved", fallback=False, iterations=iterations)

    # ------------------------------------------------------------------------------------------------------
    # exact active-set solve from the unconstrained minimiser
    # ------------------------------------------------------------------------------------------------------
    def solve_from_unconstrained(self, u_unc: np.ndarray) -> QPSolution:
        """Solve the QP whose unconstrained minimiser is ``u_unc`` (= ``-H^-1 g``, e.g. from precomputed gains).

        The box QP depends on the data only through ``u_unc`` (``g = -H u_unc``). If ``u_unc`` is in the box it
        is the optimum (status ``"fast_path"``, unless ``fast_path=False``). Otherwise (every solver but
        ``constrained="piqp_direct"``, and not with ``fast_path=False``) an exact primal-dual active-set iteration
        (below) runs, warm-started from the active set of the previous call shifted by one sample (the receding
        horizon) when the previous call was constrained; status ``"active_set"``, ``iterations`` = the number of
        active sets tried. If it does not settle within its budget (``max(20, N // 5)`` active sets, capped at
        ``DEFAULT_PATH_STEPS`` for the default ``"piqp"``) or its plan fails the KKT certificate, PIQP solves the
        QP (status ``"solved"``, polished as the module docstring says, or ``"fallback:..."``).

        Active-set step: for a guess ``A`` of the bounds that hold with equality (``b_A`` their values) and the
        free entries ``F``, the minimiser of the QP with ``U_A = b_A`` is, with ``delta = u_unc - U``,
        ``delta_A = u_unc_A - b_A``, ``delta_F = -H_FF^-1 H_FA delta_A``, and the bound multipliers are
        ``lambda_A = (H delta)_A`` (``lambda = -(H U + g)``; ``lambda_F = 0``). This is computed from a Cholesky
        factorisation of ``H_FF``, or of ``(H^-1)_AA`` (``lambda_A = (H^-1)_AA^-1 delta_A``,
        ``delta = (H^-1)_{:,A} lambda_A``) when fewer bounds are active than free. ``A`` is the optimal active
        set, and ``U`` the optimum, when no free entry leaves the box by more than 1e-9 V (it is then clipped)
        and no multiplier has the wrong sign by more than ``1e-10 lambda_min(H)`` (an error of at most
        ``1e-10 sqrt(N)`` V in the plan); the plan is then accepted only if its stationarity, measured
        (:meth:`_certified`; for one run of bounds :meth:`_run_certified`, which also measures the multipliers'
        signs), holds to ``KKT_EXACT``. Else the violating free entries join ``A`` at the bound they
        cross and the wrong-signed bounds leave it (the primal-dual active-set method of Hintermueller, Ito and
        Kunisch, 2003).
        """
        N = self.horizon
        u_unc = np.asarray(u_unc, dtype=np.float64)
        if u_unc.shape != (N,):
            raise ParameterError(f"{_prefix(self.label)}u_unc must have shape ({N},), got {u_unc.shape}")
        lo, hi = self.u_min, self.u_max
        # the extremes by argmin/argmax (cheaper than reductions); both pick a NaN, so NaN never takes the fast path
        umin, umax = u_unc[u_unc.argmin()], u_unc[u_unc.argmax()]
        if self.fast_path and umin >= lo and umax <= hi:
            self._as_prev = None
            return QPSolution(u=u_unc.copy(), status="fast_path", fallback=False, iterations=0)
        if not (math.isfinite(umin) and math.isfinite(umax)):
            self._as_prev = None
            return self._fallback(u_unc, "non_finite_data", 0)
        sol = self._active_set(u_unc) if self.fast_path and self.constrained != "piqp_direct" else None
        if sol is not None:
            return sol
        self._as_prev = None
        return self._piqp(-(self._Hc @ u_unc), u_unc)

    def _active_set(self, u_unc: np.ndarray) -> QPSolution | None:
        """The exact active-set solve of :meth:`solve_from_unconstrained`; None if it did not settle.

        Start sets, in this order: the previous call's set shifted by one sample (the receding horizon); if that
        does not settle and the plan's last entry leaves the box, the tail sets of :meth:`_tail`, then the tail
        set the bisection found; else the bounds the unconstrained plan violates. From a set that is one run of
        bounds {a..b-1} the iteration runs on cached factors (:meth:`_run_steps`) while its sets stay one run,
        from any other set in :meth:`_pdas`. At most ``budget`` active sets of the iteration in all (the tail
        bisection's candidates not counted). With the compiled kernel (:attr:`kernel`) everything up to
        :meth:`_pdas` runs there."""
        if self._kernel_on:
            return self._active_set_kernel(u_unc)
        N = self.horizon
        prev, self._as_prev = self._as_prev, None
        cached = N <= _TAIL_CACHE_MAX_N
        budget = self._as_steps
        tries = 0
        run: tuple[int, int, bool] | None = None  # a start set that is one run {a..b-1} at one bound
        masks = False  # the masks hold the start set
        if isinstance(prev, tuple):  # (a, b, upper), the common case
            a, b, upper = prev  # shifted by one sample: entry i now is entry i + 1 before; a tail stays a tail
            a, b = (a - 1 if a else 0), (b if b == N else b - 1)
            if b > a:
                run = (a, b, upper)
        elif prev is not None:  # "masks"
            self._start_masks(u_unc, "shifted")
            run = self._mask_run() if cached else None
            masks = run is None
        if run is not None:
            if not cached:
                self._set_masks(*run)
            else:
                sol, tries = self._run_steps(u_unc, *run, 0, budget)
                if sol is not None:
                    return sol
                budget -= tries
            run, masks = None, True
        lo, hi = self.u_min, self.u_max
        last = u_unc[-1]
        if last > hi or last < lo:
            upper = bool(last > hi)
            sol, tried, m = self._tail(u_unc, hi if upper else lo)
            if sol is not None:
                return sol
            tries += tried
            run, masks = (m, N, upper), False
        if not masks and run is None:
            self._start_masks(u_unc, "unconstrained")
            run = self._mask_run() if cached else None
        if run is not None:
            if not cached:
                self._set_masks(*run)
            elif budget > 0:
                sol, tried = self._run_steps(u_unc, *run, tries, budget)
                if sol is not None:
                    return sol
                tries += tried
                budget -= tried
        return self._pdas(u_unc, tries, "given", budget) if budget > 0 else None

    def _active_set_kernel(self, u_unc: np.ndarray) -> QPSolution | None:
        """:meth:`_active_set` with its start sets, run steps and tail bisection in box_kernel (the same decisions
        but within rounding of a threshold, and the same warm-start state: the previous set, the tail ratio, the
        masks it leaves to :meth:`_pdas`)."""
        prev, self._as_prev = self._as_prev, None
        U = np.empty(self.horizon)
        code, its, run, self._tail_ratio, budget = self._box.solve(u_unc, U, prev, self._as_steps, self._tail_ratio)
        if code == 0:
            self._as_prev = run
            return QPSolution(U, "active_set", False, its)
        return self._pdas(u_unc, its, "given", budget) if code == 1 else None

    def _start_masks(self, u_unc: np.ndarray, start: str) -> None:
        """Set the active-set masks for ``start``: "given" (as the caller set them, e.g. PIQP's active bounds),
        "shifted" (receding horizon: entry i now is entry i + 1 of the previous plan), else the bounds the
        unconstrained plan violates."""
        up, low = self._as_up, self._as_lo
        if start == "given":
            pass
        elif start == "shifted":
            up[:-1] = up[1:].copy()
            low[:-1] = low[1:].copy()
        else:
            np.greater(u_unc, self.u_max, out=up)
            np.less(u_unc, self.u_min, out=low)

    def _mask_run(self) -> tuple[int, int, bool] | None:
        """The masks' set as (a, b, upper) if it is one run {a..b-1} at one bound, else None."""
        up, low = self._as_up, self._as_lo
        n_up, n_lo = int(np.count_nonzero(up)), int(np.count_nonzero(low))
        if (n_up == 0) == (n_lo == 0):
            return None
        mask = up if n_up else low
        a = int(mask.argmax())
        b = a + (n_up or n_lo)
        return (a, b, n_up > 0) if mask[a:b].all() else None

    def _set_masks(self, a: int, b: int, upper: bool) -> None:
        up, low = self._as_up, self._as_lo
        up[:] = False
        low[:] = False
        (up if upper else low)[a:b] = True

    def _run_factor(self, a: int) -> np.ndarray:
        """``inv(chol((H^-1)[a:, a:]))`` (lower triangular, C order), cached per start a (about N^3 / 3 floats if
        every a occurs; only for N <= _TAIL_CACHE_MAX_N). Its leading (b - a) block is the inverse of the Cholesky
        factor of ``(H^-1)[a:b, a:b]`` (leading blocks of a Cholesky factor and of a triangular inverse), so any run
        {a..b-1} is solved by two mat-vecs on views, no factorisation per step."""
        Ci = self._runs.get(a)
        return _make_run_factor(self._Hinv, self._runs, a) if Ci is None else Ci

    def _run_steps(self, u_unc: np.ndarray, a: int, b: int, upper: bool, tries: int,
                   budget: int) -> tuple[QPSolution | None, int]:
        """The primal-dual iteration of :meth:`_pdas` while its active set is one run {a..b-1} at one bound (the
        upper one if ``upper``), each step without a gathered factorisation: ``lambda_A = ((H^-1)_AA)^-1 delta_A``
        from :meth:`_run_factor`, ``U = u_unc - (H^-1)_{:,A} lambda_A``; a tail (b = N) or a head (a = 0) as
        ``U = u_unc - R[:, a:] (V[a:, a:] delta_A)`` or ``u_unc - C[:, :b] (C^-1[:b, :b] delta_A)`` from the
        factors built in ``__init__`` (two mat-vecs; the multipliers are then only the measured ones); every entry
        at the bound: ``U`` is the bound. A set whose free entries stay within 1e-9 V of the box and whose
        multipliers have the bound's sign (within 1e-10 lambda_min(H)) is accepted with the certificate of
        :meth:`_run_certified` (the multipliers measured as ``H (u_unc - U)``, their sign on the run, stationarity
        off it); else the iteration's update (violating free entries join at the bound they cross, wrong-signed
        bounds leave) gives the next set. When that set is not one run at one bound (or the certificate fails, or
        ``budget`` sets were tried) the masks get it, so :meth:`_pdas` continues from there. Returns (solution or
        None, active sets tried)."""
        N, lo, hi, Hinv, Hc, runs, R, V, C0, Ci0, buf_t, buf_r, tol_x, tol_l, stat2 = self._run_env
        for k in range(1, budget + 1):
            n = b - a
            bound = hi if upper else lo
            measured = True  # lam: the measured multipliers (tails, heads, every entry bound), else the solve's
            if n == N:  # every entry at the bound
                U = np.full(N, bound)
                u_hi = u_lo = bound
            else:
                d = u_unc[a:b] - bound
                if b == N:  # a tail: U = u_unc - R[:, a:] (V[a:, a:] delta_A), the multipliers measured below
                    U = R[:, a:] @ (V[a:, a:] @ d)
                elif a == 0 and C0 is not None and Ci0 is not None:  # a head: the same from C and C^-1
                    U = C0[:, :n] @ (Ci0[:n, :n] @ d)
                else:
                    f = runs.get(a)
                    Ci = (self._run_factor(a) if f is None else f)[:n, :n]
                    lam = Ci.T @ (Ci @ d)
                    U = Hinv[:, a:b] @ lam
                    measured = False
                np.subtract(u_unc, U, out=U)
                U[a:b] = bound
                u_hi, u_lo = U[U.argmax()], U[U.argmin()]
            feasible = u_hi <= hi + tol_x and u_lo >= lo - tol_x
            if measured:
                r = np.dot(Hc, np.subtract(u_unc, U, out=buf_t), out=buf_r)  # H (u_unc - U)
                lam = r[a:b]
            if feasible and (measured or (lam[lam.argmin()] >= -tol_l if upper else lam[lam.argmax()] <= tol_l)):
                if not measured:
                    r = np.dot(Hc, np.subtract(u_unc, U, out=buf_t), out=buf_r)  # measured multipliers on the run
                certified = _run_certificate(r, a, b, upper, tol_l, stat2)
                if certified is not None:  # the measured multipliers' signs are right
                    if not certified:
                        self._set_masks(a, b, upper)
                        return None, k
                    if u_hi > hi:  # a free entry within tol_x above the box: clipped (as np.clip would)
                        np.minimum(U, hi, out=U)
                    if u_lo < lo:
                        np.maximum(U, lo, out=U)
                    self._as_prev = (a, b, upper)
                    return QPSolution(U, "active_set", False, tries + k), k
                if not measured:  # the measured signs disagree with the solve's: _pdas tries the set gathered
                    self._set_masks(a, b, upper)
                    return None, k
            # the iteration's update from this iterate (the run's entries are exactly at the bound: not "free")
            keep = (lam >= -tol_l) if upper else (lam <= tol_l)
            if (u_lo < lo - tol_x) if upper else (u_hi > hi + tol_x):  # the other bound joins: not one run
                up, low = self._as_up, self._as_lo
                np.greater(U, hi + tol_x, out=up)
                np.less(U, lo - tol_x, out=low)
                (up if upper else low)[a:b] = keep
                return None, k
            same = (U > hi + tol_x) if upper else (U < lo - tol_x)
            same[a:b] = keep
            idx = same.nonzero()[0]
            if idx.size == 0 or idx[-1] - idx[0] + 1 != idx.size:
                self._as_up[:] = same if upper else False
                self._as_lo[:] = False if upper else same
                return None, k
            a, b = int(idx[0]), int(idx[-1]) + 1
        self._set_masks(a, b, upper)
        return None, budget

    def _run_certified(self, U: np.ndarray, u_unc: np.ndarray, a: int, b: int, upper: bool) -> bool:
        """The certificate of a plan whose active set is the one run ``a..b-1`` at the upper (or lower) bound: the
        multipliers measured, ``r = H (u_unc - U) = -(H U + g)``, have the bound's sign on the run (within
        1e-10 lambda_min(H)) and vanish off it (:func:`_stationary`); the free entries' feasibility is the caller's."""
        r = np.subtract(u_unc, U, out=self._buf_t)
        r = np.dot(self._Hc, r, out=self._buf_r)
        return bool(_run_certificate(r, a, b, upper, _TOL_LAMBDA * self._lam_min, KKT_EXACT.stationarity ** 2))

    def _certified(self, U: np.ndarray, lam: np.ndarray, u_unc: np.ndarray) -> bool:
        """Stationarity of an active-set plan, measured: ``H U + g + lambda = 0`` with ``g = -H u_unc`` and the
        iteration's signed multipliers ``lam`` (zero on the free entries), i.e. ``H (u_unc - U) = lam`` to
        ``KKT_EXACT.stationarity`` relative to ``max|lam|`` (at most check_kkt's scale, so at least as strict;
        :func:`_stationary`). The
        rest of the KKT certificate is checked where the iteration has it: primal feasibility of the free entries
        (1e-9 V; the bound entries are the bounds), multiplier signs (1e-10 lambda_min(H)), complementarity by
        construction (lambda is zero off the bounds, U is the bound on them). One mat-vec (the tail sets of
        :meth:`_tail` take their multipliers from that same product, so there it costs nothing extra), where
        kkt.check_box_kkt's complete pass (the same conditions measured from scratch) cost ~28 us per step on the
        saturated Case III sequence, more than the solve."""
        r = np.subtract(u_unc, U, out=self._buf_t)
        r = self._Hc @ r
        r -= lam
        return _stationary(float(r @ r), float(lam @ lam), int(np.count_nonzero(lam)), KKT_EXACT.stationarity ** 2)

    def _tail(self, u_unc: np.ndarray, b: float) -> tuple[QPSolution | None, int, int]:
        """Try the active set ``{m..N-1}`` at the bound b (the far end of the plan saturated, the common case of
        the receding horizon): bisection for the largest m whose free head stays on the feasible side of b (each
        candidate's plan from the trailing block of the tail factor, as in :meth:`_run_steps`: no factorisation),
        then the certificate of that one run (:meth:`_run_certified`). Returns (solution or None, number of
        candidate sets evaluated, m)."""
        N = self.horizon
        lo, hi = self.u_min, self.u_max
        tol_x = _TOL_X
        upper = b == hi
        R, V = self._tail_plan, self._tail_factor
        # The head of length a (a = 0: everything clamped) is feasible, the unconstrained plan (m = N) is not.
        # First guess: the clamped tail is ~ratio times as long as the unconstrained plan's violation (ratio learnt
        # from the previous solves); gallop from there to a bracket a < m* < z, then bisect. The guess only
        # affects the number of candidates tried, never the result (the KKT check below decides).
        n_viol = int(np.count_nonzero(u_unc > hi)) if upper else int(np.count_nonzero(u_unc < lo))
        guess = min(N - 1, max(1, N - round(self._tail_ratio * n_viol)))
        a, z = 0, N
        tries = 0
        best = None  # the plan of the tail a = 0 (every entry at b), made when needed
        m, step, direction = guess, 1, 0
        while z - a > 1:
            tries += 1
            U = R[:, m:] @ (V[m:, m:] @ (u_unc[m:] - b))  # (H^-1)[:, m:] lambda_A, as in _run_steps
            np.subtract(u_unc, U, out=U)
            U[m:] = b
            head = U[:m]
            if head[head.argmax()] <= hi + tol_x if upper else head[head.argmin()] >= lo - tol_x:
                a, best = m, U
                if direction >= 0:  # galloping up
                    direction = 1
                    m = min(z - 1, m + step)
                    step *= 2
                    if m > a:
                        continue
            else:
                z = m
                if direction <= 0:  # galloping down
                    direction = -1
                    m = max(a + 1, m - step)
                    step *= 2
                    if m < z:
                        continue
            direction = 2  # bracketed: bisect
            m = (a + z) // 2
        m = a
        if n_viol > 0 and m < N:
            self._tail_ratio = (N - m) / n_viol
        U = np.full(N, b) if best is None else best
        head = U[:m]
        if m > 0 and (head[head.argmin()] < lo - tol_x if upper else head[head.argmax()] > hi + tol_x):
            return None, tries, m
        if not self._run_certified(U, u_unc, m, N, upper):
            return None, tries + 1, m
        if m > 0:
            np.clip(head, lo, hi, out=head)
        self._as_prev = (m, N, upper)
        return QPSolution(u=U, status="active_set", fallback=False, iterations=tries + 1), tries + 1, m

    def _pdas(self, u_unc: np.ndarray, tries: int, start: str, max_iter: int) -> QPSolution | None:
        """Primal-dual active-set iteration on a general active set (Hintermueller, Ito, Kunisch 2003), started
        from the previous QP's set shifted by one sample, the tail set of the bisection, or the bounds the
        unconstrained plan violates."""
        N = self.horizon
        lo, hi = self.u_min, self.u_max
        H, Hinv = self._Hc, self._Hinv
        up, low = self._as_up, self._as_lo
        self._start_masks(u_unc, start)
        tol_x = _TOL_X
        tol_l = _TOL_LAMBDA * self._lam_min
        # Full-length mat-vecs instead of gathers of rows and columns: H (delta with zeros on F) gives H_FA delta_A
        # on F, and H delta gives the multipliers on A; only the factorised block is gathered.
        for it in range(1, max_iter + 1):
            act = up | low
            nA = int(np.count_nonzero(act))
            bvec = np.where(up, hi, lo)
            if nA == 0:
                U = u_unc.copy()
                lam = np.zeros(N)
            else:
                delta = np.where(act, u_unc - bvec, 0.0)
                if nA == N:
                    lam = H @ delta
                elif 2 * nA <= N:
                    A = np.flatnonzero(act)
                    lamA = _posv(Hinv[np.ix_(A, A)], delta[A])
                    if lamA is None:
                        return None
                    lam = np.zeros(N)
                    lam[A] = lamA
                    delta = Hinv @ lam  # delta = H^-1 lambda (its A entries equal delta_A up to rounding)
                else:
                    F = np.flatnonzero(~act)
                    dF = _posv(H[np.ix_(F, F)], (H @ delta)[F])  # -delta_F = H_FF^-1 H_FA delta_A
                    if dF is None:
                        return None
                    delta[F] = -dF
                    lam = H @ delta
                    lam[F] = 0.0
                U = u_unc - delta
                U[act] = bvec[act]
            free = ~act
            above = (U > hi + tol_x) & free
            below = (U < lo - tol_x) & free
            keep_up = up & (lam >= -tol_l)
            keep_lo = low & (lam <= tol_l)
            if not (above.any() or below.any()) and np.array_equal(keep_up, up) and np.array_equal(keep_lo, low):
                if not self._certified(U, lam, u_unc):
                    return None
                np.clip(U, lo, hi, out=U)
                self._as_prev = "masks"
                return QPSolution(u=U, status="active_set", fallback=False, iterations=tries + it)
            np.logical_or(keep_up, above, out=up)
            np.logical_or(keep_lo, below, out=low)
        return None

    def _fallback(self, u_unc: np.ndarray, reason: str, iterations: int) -> QPSolution:
        u = np.nan_to_num(u_unc, nan=0.0, posinf=self.u_max, neginf=self.u_min)
        np.clip(u, self.u_min, self.u_max, out=u)
        return QPSolution(u=u, status=f"fallback:{reason}", fallback=True, iterations=iterations)
