"""Python's ``repr`` of many float64 values at once, byte for byte, as fixed-width ASCII fields in a numpy matrix.

``repr(x)`` is the shortest decimal string that reads back as ``x`` (of those, the one nearest ``x``), written
positionally for decimal exponents -4 .. 15 and as ``d.ddde±XX`` otherwise. Dtoa finds it one value at a time
(~0.4 us for the 16-17 digits of a simulated signal); here every value of an array is done in a few passes of
numpy arithmetic in extended precision (``np.longdouble``, 64 mantissa bits on x86):

* the correctly rounded ``p``-digit decimal of ``|x|`` is ``N = rint(|x| * 10**(p-1-k))`` (``k`` the decimal
  exponent); it reads back as ``x`` iff ``|x*10**n - N| < h*10**n`` (``h`` half the spacing of ``x``; equality
  reads back to the even neighbour), so the smallest such ``p`` (found by bisection: the test is monotone in
  ``p`` because the rounding interval of ``x`` is symmetric) gives repr's digits;
* every product carries a rounding error of at most a few units of the extended precision; a value whose test is
  closer to its threshold than that bound, whose ``N`` is near a tie, whose rounding interval is not symmetric (a
  power of two), or that is zero, not finite or beyond 1e±20, is given to ``repr`` itself (``float_fields`` says
  which: about 1 % of a simulated signal).

Without an extended precision of at least 63 mantissa bits (``np.longdouble`` is plain double on some platforms)
every value goes to ``repr``. ``tests/test_float_text.py`` compares with ``repr`` on millions of values.
"""

from __future__ import annotations

import numpy as np

__all__ = ["EXTENDED", "WIDTH", "float_fields"]

#: The longest repr of a float64 ('-2.2250738585072014e-308'): the width of every field.
WIDTH = 24
#: Whether ``np.longdouble`` is precise enough here for the vectorized path.
EXTENDED = np.finfo(np.longdouble).nmant >= 63

_LIMIT = 20  # decimal exponents handled here: |k| <= _LIMIT
_SCALES = range(-2 * _LIMIT, 2 * _LIMIT + 1)
_POW10 = np.array([np.longdouble(f"1e{n}") for n in _SCALES], dtype=np.longdouble)
_POW10_DOUBLE = np.array([float(f"1e{n}") for n in _SCALES])
_OFFSET = 2 * _LIMIT
# Bound on the relative error of a scaled value: the product and the power of ten (exact up to 1e27) each
# rounded once in the extended precision, with a margin.
_EPS = 1.5 * float(np.finfo(np.longdouble).eps)
# digit pairs "00" .. "99" as uint16 whose bytes in memory order are the two ASCII digits
_PAIRS = np.frombuffer("".join(f"{i:02d}" for i in range(100)).encode("ascii"), dtype=np.uint16)


def _scaled(a: np.ndarray, h: np.ndarray, k: np.ndarray, p: np.ndarray | int
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For each value ``a`` (half spacing ``h``, decimal exponent ``k``) and number of digits ``p``: ``N`` (the
    correctly rounded ``p``-digit decimal, as an integer), ``|a*10**n - N|``, half the spacing in the same
    scale, and the bound on the error of the first two."""
    n = p - 1 - k + _OFFSET
    s = a * _POW10[n]
    digits = np.rint(s)
    return digits, np.abs(s - digits).astype(np.float64), h * _POW10_DOUBLE[n], s.astype(np.float64) * _EPS


def _digits17(n: np.ndarray) -> np.ndarray:
    """The 17 decimal digits (ASCII, leading zeros) of each integer below 1e17, as a (len(n), 17) matrix."""
    pairs = np.empty((n.size, 9), dtype=np.uint16)
    rest = n.astype(np.uint64)
    for i in range(8, -1, -1):
        rest, pair = np.divmod(rest, np.uint64(100))
        pairs[:, i] = _PAIRS[pair]
    return pairs.view(np.uint8)[:, 1:]


def float_fields(values: np.ndarray) -> np.ndarray:
    """``repr`` of every value (NaN: the empty field, as ``DataFrame.to_csv`` writes it) as a ``(len(values),
    WIDTH)`` uint8 matrix: each row the ASCII text, left-aligned, padded with zero bytes."""
    x = np.ascontiguousarray(values, dtype=np.float64).reshape(-1)
    out = np.zeros((x.size, WIDTH), dtype=np.uint8)
    if not x.size:
        return out
    a = np.abs(x)
    finite = np.isfinite(x)
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.floor(np.log10(np.where(finite & (a > 0), a, 1.0))).astype(np.int64)
    good = finite & (a > 0) & (np.abs(k) <= _LIMIT) & (np.frexp(a)[0] != 0.5) & EXTENDED
    idx = np.flatnonzero(good)
    ga = a[idx].astype(np.longdouble)
    gh = np.spacing(a[idx]) / 2
    gk = k[idx]
    # 16 digits first (most values of a signal need 16 or 17), then 15, then a bisection below
    n16, f, hs, err = _scaled(ga, gh, gk, 16)
    # 10**15 < N < 10**16 strictly: else log10 gave an exponent one off, or a rounding to the next decade
    sure = (np.abs(f - hs) > err) & (n16 > 1e15) & (n16 < 1e16)
    back = f < hs
    digits = n16
    p = np.where(back, 16, 17)
    fsel, esel = f, err
    j = np.flatnonzero(sure & ~back)
    n17, f17, _, e17 = _scaled(ga[j], gh[j], gk[j], 17)
    digits[j], fsel[j], esel[j] = n17, f17, e17
    lo = np.where(back, 1, 17)
    hi = p.copy()
    open_ = sure & (lo < hi)
    mid = np.full(idx.size, 15)
    while open_.any():
        j = np.flatnonzero(open_)
        n, f, hs, err = _scaled(ga[j], gh[j], gk[j], mid[j])
        certain = np.abs(f - hs) > err
        sure[j] &= certain
        yes = (f < hs) & certain
        hi[j] = np.where(yes, mid[j], hi[j])
        lo[j] = np.where(yes, lo[j], mid[j] + 1)
        taken = j[yes]
        digits[taken], fsel[taken], esel[taken] = n[yes], f[yes], err[yes]
        open_ = sure & (lo < hi)
        mid = (lo + hi) // 2
    p = hi
    sure &= np.abs(fsel - 0.5) > esel  # the nearest p-digit decimal is not a near tie
    # a rounding up to 10**p (9.99.. -> 10.0) is one digit of the next decade
    top = digits >= _POW10[p + _OFFSET]
    digits[top] /= 10
    gk = gk + top
    _fill(out, idx[sure], x[idx[sure]] < 0, digits[sure], p[sure], gk[sure])
    zero = np.flatnonzero(x == 0)
    out[zero, 0:3] = np.frombuffer(b"0.0", dtype=np.uint8)
    negative_zero = zero[np.signbit(x[zero])]
    out[negative_zero, 0:4] = np.frombuffer(b"-0.0", dtype=np.uint8)
    done = np.isnan(x)
    done[idx[sure]] = True
    done[zero] = True
    for i in np.flatnonzero(~done).tolist():
        text = repr(float(x[i])).encode("ascii")
        out[i, : len(text)] = np.frombuffer(text, dtype=np.uint8)
    return out


def _fill(out: np.ndarray, rows: np.ndarray, negative: np.ndarray, digits: np.ndarray, p: np.ndarray,
          k: np.ndarray) -> None:
    """Write each value's text into ``out[rows]``: its ``p`` significant ``digits`` and decimal exponent ``k``, as
    ``repr`` lays them out."""
    if not rows.size:
        return
    d17 = _digits17(digits)
    key = (negative.astype(np.int64) * 64 + (k + 32)) * 32 + p
    order = np.argsort(key, kind="stable")
    key_sorted = key[order]
    starts = np.flatnonzero(np.r_[True, key_sorted[1:] != key_sorted[:-1]])
    ends = np.r_[starts[1:], key_sorted.size]
    for start, end in zip(starts.tolist(), ends.tolist(), strict=True):
        members = order[start:end]
        first = members[0]
        neg, kk, pp = bool(negative[first]), int(k[first]), int(p[first])
        sig = d17[members, 17 - pp :]  # the significant digits
        target = rows[members]
        pos = 0
        if neg:
            out[target, 0] = ord("-")
            pos = 1
        if -4 <= kk <= 15:
            decpt = kk + 1
            if decpt <= 0:
                lead = b"0." + b"0" * (-decpt)
                out[target, pos : pos + len(lead)] = np.frombuffer(lead, dtype=np.uint8)
                pos += len(lead)
                out[target, pos : pos + pp] = sig
            elif decpt < pp:
                out[target, pos : pos + decpt] = sig[:, :decpt]
                out[target, pos + decpt] = ord(".")
                out[target, pos + decpt + 1 : pos + pp + 1] = sig[:, decpt:]
            else:
                out[target, pos : pos + pp] = sig
                tail = b"0" * (decpt - pp) + b".0"
                out[target, pos + pp : pos + pp + len(tail)] = np.frombuffer(tail, dtype=np.uint8)
        else:
            out[target, pos] = sig[:, 0]
            pos += 1
            if pp > 1:
                out[target, pos] = ord(".")
                out[target, pos + 1 : pos + pp] = sig[:, 1:]
                pos += pp
            exponent = f"e{'-' if kk < 0 else '+'}{abs(kk):02d}".encode("ascii")
            out[target, pos : pos + len(exponent)] = np.frombuffer(exponent, dtype=np.uint8)
