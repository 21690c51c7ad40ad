"""First-order IIR filters, bit for bit what ``scipy.signal.lfilter`` computes, without importing ``scipy.signal``.

``scipy.signal`` costs about a second to import (it pulls in scipy.stats, scipy.interpolate, ...), more than every
other import of a ``motorbench validate`` together, while motorbench needs only two first-order recursions: the
AR(1) load component (87) and the tau_hat reconstruction of ``flat.TorqueReconstruction``. Both are written here
in lfilter's own arithmetic (direct form II transposed, coefficients normalised by ``a[0]``):

    y(k) = z + b0 x(k),    z <- b1 x(k) - a1 y(k)        (z = zi, default 0, before the first sample)

so the results are identical floats, not merely close (``tests/test_filters.py`` compares them with
``scipy.signal.lfilter`` and ``lfilter_zi``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .errors import ParameterError

__all__ = ["first_order_lfilter", "first_order_lfilter_zi"]


def _coefficients(b: Sequence[float] | np.ndarray, a: Sequence[float] | np.ndarray) -> tuple[float, float, float]:
    """(b0, b1, a1) after lfilter's normalisation by a[0]; b is padded with a zero to the length of a."""
    b_arr = np.asarray(b, dtype=float).reshape(-1)
    a_arr = np.asarray(a, dtype=float).reshape(-1)
    if a_arr.size != 2 or b_arr.size not in (1, 2) or a_arr[0] == 0.0:
        raise ParameterError(
            f"a first-order filter needs a = [a0, a1] with a0 != 0 and b of length 1 or 2, got b={b!r}, a={a!r}"
        )
    a0 = float(a_arr[0])
    b0 = float(b_arr[0]) / a0
    b1 = (float(b_arr[1]) if b_arr.size == 2 else 0.0) / a0
    a1 = float(a_arr[1]) / a0
    return b0, b1, a1


def first_order_lfilter(
    b: Sequence[float] | np.ndarray,
    a: Sequence[float] | np.ndarray,
    x: np.ndarray,
    zi: float | np.ndarray | None = None,
) -> np.ndarray:
    """``scipy.signal.lfilter(b, a, x, zi=zi)`` for ``len(a) == 2`` and a 1-D x (only the output, not zf)."""
    b0, b1, a1 = _coefficients(b, a)
    xs = np.asarray(x, dtype=float)
    if xs.ndim != 1:
        raise ParameterError(f"x must be 1-D, got shape {xs.shape}")
    z = 0.0 if zi is None else float(np.asarray(zi, dtype=float).reshape(-1)[0])
    out: list[float] = []
    append = out.append
    for xk in xs.tolist():
        y = z + b0 * xk
        append(y)
        z = xk * b1 - y * a1
    return np.array(out, dtype=float)


def first_order_lfilter_zi(b: Sequence[float] | np.ndarray, a: Sequence[float] | np.ndarray) -> np.ndarray:
    """``scipy.signal.lfilter_zi(b, a)`` for ``len(a) == 2``: the state of the filter at rest under a unit step."""
    b0, b1, a1 = _coefficients(b, a)
    # lfilter_zi solves (I - companion(a)^T) zi = b[1:] - a[1:] b[0]; the same 1x1 system through the same solver
    i_minus_a = np.array([[1.0 - (-a1)]])
    return np.linalg.solve(i_minus_a, np.array([b1 - a1 * b0]))
