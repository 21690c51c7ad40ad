"""KKT certificate of a convex QP ``min 1/2 z'Hz + q'z  s.t.  G z <= h`` (H positive definite).

A pair (z, lambda) is optimal iff (Karush-Kuhn-Tucker, necessary and sufficient for a convex QP):
    primal feasibility  G z - h <= 0
    dual feasibility    lambda >= 0
    stationarity        H z + q + G' lambda = 0
    complementarity     lambda_i (h_i - G_i z) = 0.
:func:`check_kkt` measures each residual on a stated scale and accepts the pair when every one is within its
tolerance. Scales: rows are compared with ``1 + |h_i|`` (each row's own unit), stationarity with
``max(|Hz|, |q|, |G' lambda|)`` (the size of the terms that cancel) and complementarity with the product of the
multiplier and the row scale. With ``lambda_min(H)``, a stationarity residual ``r`` moves z by at most
``r / lambda_min(H)`` (the bound the constrained QP quotes for its accepted plans).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["KKT_EXACT", "KKT_PIQP", "KKTReport", "KKTTolerances", "check_box_kkt", "check_kkt", "check_kkt_rows"]

_max, _min, _sum = np.maximum.reduce, np.minimum.reduce, np.add.reduce


@dataclass(frozen=True)
class KKTTolerances:
    """Relative tolerances of :func:`check_kkt` (dimensionless; see the module docstring for the scales)."""

    primal: float = 1e-9
    dual: float = 1e-9
    stationarity: float = 1e-9
    complementarity: float = 1e-9


#: Tolerances an exact (active-set) plan must meet; rounding gives ~1e-14.
KKT_EXACT = KKTTolerances(primal=1e-9, dual=1e-9, stationarity=1e-9, complementarity=1e-9)
#: Tolerances PIQP's own iterate must meet (with qp.TrackingQP's eps_rel = 1e-14 it reaches ~1e-12; a plan error
#: of up to ~1e-5 V at the far end of the horizon remains, the accuracy study in qp.py).
KKT_PIQP = KKTTolerances(primal=1e-7, dual=1e-7, stationarity=1e-8, complementarity=1e-7)


@dataclass(frozen=True)
class KKTReport:
    """Scaled residuals of one (z, lambda) pair and the verdict."""

    primal: float  # max_i (G_i z - h_i)_+ / (1 + |h_i|)
    dual: float  # max_i (-lambda_i)_+ / lambda_scale
    stationarity: float  # |H z + q + G' lambda|_inf / max(|Hz|, |q|, |G' lambda|, 1)
    complementarity: float  # max_i |lambda_i| |h_i - G_i z| / (lambda_scale (1 + |h_i|))
    ok: bool

    def describe(self) -> str:
        return (f"primal {self.primal:.1e}, dual {self.dual:.1e}, stationarity {self.stationarity:.1e}, "
                f"complementarity {self.complementarity:.1e}")


def check_kkt(H: np.ndarray, q: np.ndarray, G: np.ndarray, h: np.ndarray, z: np.ndarray, lam: np.ndarray,
              tol: KKTTolerances | None = None) -> KKTReport:
    """Certify (z, lambda) for ``min 1/2 z'Hz + q'z s.t. G z <= h``; non-finite input is never ``ok``."""
    tol = tol or KKTTolerances()
    z = np.asarray(z, dtype=float)
    lam = np.asarray(lam, dtype=float)
    if not (np.isfinite(z).all() and np.isfinite(lam).all()):
        inf = float("inf")
        return KKTReport(inf, inf, inf, inf, False)
    # np.maximum.reduce: the same maxima as np.max without its Python-level dispatch (this runs every MPC step)
    row_scale = 1.0 + np.abs(h)
    resid = h - G @ z  # >= 0 when feasible
    primal = max(float(_max(-resid / row_scale)), 0.0) if h.size else 0.0
    lam_scale = max(float(_max(np.abs(lam))), 1.0) if lam.size else 1.0
    dual = max(-float(_min(lam)), 0.0) / lam_scale if lam.size else 0.0
    Hz = H @ z
    act = np.flatnonzero(lam)
    # G' lambda over the rows with a multiplier (an active-set plan has few of them)
    Gl = lam[act] @ G[act] if 3 * act.size < lam.size else (lam @ G if lam.size else np.zeros_like(Hz))
    scale = max(float(_max(np.abs(Hz))), float(_max(np.abs(q))), float(_max(np.abs(Gl))) if lam.size else 0.0,
                1.0)
    stationarity = float(_max(np.abs(Hz + q + Gl))) / scale
    comp = float(_max(np.abs(lam * resid) / row_scale)) / lam_scale if lam.size else 0.0
    ok = (primal <= tol.primal and dual <= tol.dual and stationarity <= tol.stationarity
          and comp <= tol.complementarity)
    return KKTReport(primal, dual, stationarity, comp, ok)


def check_box_kkt(H: np.ndarray, q: np.ndarray, lo: float, hi: float, z: np.ndarray, lam_upper: np.ndarray,
                  lam_lower: np.ndarray, tol: KKTTolerances | None = None) -> KKTReport:
    """:func:`check_kkt` for the box ``lo <= z <= hi`` (scalar bounds), i.e. ``G = [I; -I]``, ``h = [hi; -lo]`` with
    ``lambda = [lam_upper; lam_lower]``, without forming G: the same residuals on the same scales (so the same
    verdict), from slices instead of a (2n, n) mat-vec. ``G' lambda = lam_upper - lam_lower``."""
    tol = tol or KKTTolerances()
    z = np.asarray(z, dtype=float)
    lu = np.asarray(lam_upper, dtype=float)
    ll = np.asarray(lam_lower, dtype=float)
    if not (np.isfinite(z).all() and np.isfinite(lu).all() and np.isfinite(ll).all()):
        inf = float("inf")
        return KKTReport(inf, inf, inf, inf, False)
    su, sl = 1.0 + abs(hi), 1.0 + abs(lo)  # the row scales 1 + |h_i| of the upper and the lower rows
    zmax, zmin = float(_max(z)), float(_min(z))
    primal = max((zmax - hi) / su, (lo - zmin) / sl, 0.0)
    lam_scale = max(float(_max(np.abs(lu))), float(_max(np.abs(ll))), 1.0)
    dual = max(-float(_min(lu)), -float(_min(ll)), 0.0) / lam_scale
    Gl = lu - ll
    Hz = H @ z
    scale = max(float(_max(np.abs(Hz))), float(_max(np.abs(q))), float(_max(np.abs(Gl))), 1.0)
    Gl += Hz
    Gl += q
    stationarity = float(_max(np.abs(Gl))) / scale
    comp = max(float(_max(np.abs(lu * (hi - z)))) / su, float(_max(np.abs(ll * (z - lo)))) / sl) / lam_scale
    ok = (primal <= tol.primal and dual <= tol.dual and stationarity <= tol.stationarity
          and comp <= tol.complementarity)
    return KKTReport(primal, dual, stationarity, comp, ok)


def check_kkt_rows(H: np.ndarray, q: np.ndarray, G: np.ndarray, h: np.ndarray, z: np.ndarray, idx: np.ndarray,
                   lam_idx: np.ndarray, row_scale: np.ndarray, tol: KKTTolerances | None = None, *,
                   violation: np.ndarray | None = None, terms: np.ndarray | None = None) -> KKTReport:
    """:func:`check_kkt` for multipliers ``lam_idx`` on the rows ``idx`` and zero on every other row (an active-set
    solution): the same residuals on the same scales, hence the same verdict, with fewer full-length operations.
    Primal feasibility is measured on every row (one mat-vec ``G z``, or the caller's ``violation``); dual
    feasibility, ``G' lambda`` and complementarity only where lambda is nonzero (elsewhere their terms are exactly
    0). ``row_scale`` must be ``1 + |h|`` (the caller has it from its own use). Non-finite input, or sums of z or
    lambda that overflow, are never ``ok``.

    Products the caller already has by another route may be passed instead of being recomputed here:
    ``violation`` = ``(G z - h) / row_scale`` on every row (a dual active set's last violation vector), and
    ``terms``, a (3, n) array whose rows already are ``H z``, ``q`` and ``G' lambda`` (e.g. from the working rows'
    block the caller gathered for its solve). The residuals are then the same up to rounding (tests compare them)."""
    tol = tol or KKTTolerances()
    if not math.isfinite(float(_sum(z)) + (float(_sum(lam_idx)) if lam_idx.size else 0.0)):
        inf = float("inf")
        return KKTReport(inf, inf, inf, inf, False)
    if violation is None:
        violation = G @ z
        violation -= h  # G z - h, <= 0 when feasible
        violation /= row_scale
    primal = max(float(_max(violation)), 0.0) if h.size else 0.0
    # the three terms of stationarity as rows of one array: their largest entry is the scale, their sum the residual
    given = terms is not None
    if terms is None:
        terms = np.empty((3, z.size))
        np.dot(H, z, out=terms[0])
        terms[1] = q
    if lam_idx.size:
        if not given:
            np.dot(lam_idx, G.take(idx, axis=0), out=terms[2])
        lmin, lmax = float(_min(lam_idx)), float(_max(lam_idx))
        lam_scale = max(lmax, -lmin, 1.0)
        dual = max(-lmin, 0.0) / lam_scale
        c = lam_idx * violation.take(idx)
        comp = max(float(_max(c)), -float(_min(c))) / lam_scale
    else:
        terms[2] = 0.0
        dual = comp = 0.0
    scale = max(float(_max(np.abs(terms), axis=None)), 1.0)
    r = _sum(terms, axis=0)
    stationarity = max(float(_max(r)), -float(_min(r))) / scale
    ok = (primal <= tol.primal and dual <= tol.dual and stationarity <= tol.stationarity
          and comp <= tol.complementarity)
    return KKTReport(primal, dual, stationarity, comp, ok)
