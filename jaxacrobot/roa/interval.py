"""Rigorous float64 interval arithmetic (numpy, outward rounding) for the certificate's proof.

Every function here returns bounds that hold for the exact real-number result, given
that numpy's float64 arithmetic is IEEE 754 binary64 with round-to-nearest (so
``np.nextafter`` of a rounded result steps past the exact one) and that the libm
``sin``, ``cos``, ``arctan2``, ``exp`` and ``log`` numpy calls are within
:data:`LIBM_ULPS` ulp (glibc documents at most 1 ulp for these on x86-64;
tests/test_certificate.py measures them against long-double libm). ``sqrt`` is
correctly rounded by IEEE 754.

An interval is a pair ``(lo, hi)`` of float64 arrays of one shape; a point ``x`` is
``(x, x)``. Non-finite bounds propagate as infinities or NaN; callers treat any
non-finite bound as "no bound" (a proof that meets one fails).

Matrices: :func:`matmul` encloses products of interval matrices (midpoint-radius
form with the rounding of the midpoint product bounded by ``gamma_k``, Higham,
*Accuracy and Stability of Numerical Algorithms*, Sec. 3.1, valid for any summation
order), and :func:`lambda_min_lower` gives a verified lower bound on the smallest
eigenvalue of every symmetric matrix in an interval matrix.
"""

import functools
import math
from typing import NamedTuple

import numpy as np

__all__ = ["U", "ETA", "LIBM_ULPS", "Iv", "down", "up", "point", "add", "sub", "neg", "mul", "sqr", "recip",
           "div", "hull", "mag", "widen", "scale", "isin", "icos", "isqrt", "libm", "gamma", "norm_up",
           "sum_up", "matmul", "lambda_min_lower"]

U = 2.0**-53  #: unit roundoff of float64 round-to-nearest
ETA = 2.0**-1074  #: smallest positive subnormal (the absolute error floor of a product)
LIBM_ULPS = 2.0  #: ulps allowed between numpy's libm transcendentals and the exact value
_INF = np.inf


class Iv(NamedTuple):
    """An interval array: every exact value lies in ``[lo, hi]`` elementwise."""

    lo: np.ndarray
    hi: np.ndarray


def down(x):
    """The next float below ``x`` (a lower bound of any real that rounds to ``x``)."""
    return np.nextafter(x, -_INF)


def up(x):
    """The next float above ``x``."""
    return np.nextafter(x, _INF)


def point(x) -> Iv:
    """The point interval ``[x, x]`` (float64)."""
    x = np.asarray(x, dtype=np.float64)
    return Iv(x, x)


def add(a: Iv, b: Iv) -> Iv:
    """``a + b``, rounded outward."""
    return Iv(down(a.lo + b.lo), up(a.hi + b.hi))


def neg(a: Iv) -> Iv:
    """``-a`` (exact)."""
    return Iv(-a.hi, -a.lo)


def sub(a: Iv, b: Iv) -> Iv:
    """``a - b``, rounded outward."""
    return Iv(down(a.lo - b.hi), up(a.hi - b.lo))


def mul(a: Iv, b: Iv) -> Iv:
    """``a * b``, rounded outward."""
    p = (a.lo * b.lo, a.lo * b.hi, a.hi * b.lo, a.hi * b.hi)
    lo = np.minimum(np.minimum(p[0], p[1]), np.minimum(p[2], p[3]))
    hi = np.maximum(np.maximum(p[0], p[1]), np.maximum(p[2], p[3]))
    # one step outward covers the rounding of the extreme product (subnormals included)
    return Iv(down(lo), up(hi))


def scale(a: Iv, k) -> Iv:
    """``k * a`` for a float array ``k`` (exact factor)."""
    k = np.asarray(k, dtype=np.float64)
    p, q = k * a.lo, k * a.hi
    return Iv(down(np.minimum(p, q)), up(np.maximum(p, q)))


def sqr(a: Iv) -> Iv:
    """``a**2`` (tighter than ``mul(a, a)``: never negative)."""
    lo2, hi2 = a.lo * a.lo, a.hi * a.hi
    straddles = (a.lo <= 0) & (a.hi >= 0)
    lo = np.where(straddles, 0.0, down(np.minimum(lo2, hi2)))
    return Iv(np.maximum(lo, 0.0), up(np.maximum(lo2, hi2)))


def recip(a: Iv) -> Iv:
    """``1 / a``; an interval containing 0 gives ``[-inf, inf]``."""
    bad = (a.lo <= 0) & (a.hi >= 0)
    with np.errstate(divide="ignore"):
        lo, hi = down(1.0 / a.hi), up(1.0 / a.lo)
    return Iv(np.where(bad, -_INF, lo), np.where(bad, _INF, hi))


def div(a: Iv, b: Iv) -> Iv:
    """``a / b``, rounded outward; a divisor containing 0 gives ``[-inf, inf]``."""
    bad = (b.lo <= 0) & (b.hi >= 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        q = (a.lo / b.lo, a.lo / b.hi, a.hi / b.lo, a.hi / b.hi)
    lo = np.minimum(np.minimum(q[0], q[1]), np.minimum(q[2], q[3]))
    hi = np.maximum(np.maximum(q[0], q[1]), np.maximum(q[2], q[3]))
    return Iv(np.where(bad, -_INF, down(lo)), np.where(bad, _INF, up(hi)))


def hull(a: Iv, b: Iv) -> Iv:
    """The smallest interval containing ``a`` and ``b``."""
    return Iv(np.minimum(a.lo, b.lo), np.maximum(a.hi, b.hi))


def mag(a: Iv):
    """``max |x|`` over the interval (exact: ``abs`` and ``max`` do not round)."""
    return np.maximum(np.abs(a.lo), np.abs(a.hi))


def widen(a: Iv, w) -> Iv:
    """``a + [-w, w]`` for ``w >= 0``."""
    return Iv(down(a.lo - w), up(a.hi + w))


def libm(f, x, ulps: float = LIBM_ULPS) -> Iv:
    """Enclosure of ``f(x)`` (a numpy libm function at float points ``x``): ``ulps`` either side."""
    v = f(np.asarray(x, dtype=np.float64))
    w = ulps * np.spacing(np.abs(v))
    return widen(point(v), w)


def _critical_inside(lo, hi, offset):
    """Whether ``offset + 2 pi k`` may lie in ``[lo, hi]`` for some integer k (conservative)."""
    # k range computed in float with a generous margin: a false "inside" only widens the bound
    two_pi = 2.0 * math.pi
    k_lo = np.ceil((lo - offset) / two_pi - 1e-9)
    k_hi = np.floor((hi - offset) / two_pi + 1e-9)
    return k_lo <= k_hi


def _wide(a: Iv):
    """Intervals over which sin and cos are bounded by [-1, 1] alone: a width of a period or
    more, or arguments so large that the critical-point test's margin could fail (NaN-safe)."""
    return ~(a.hi - a.lo < 6.0) | ~(mag(a) < 1e6)


def isin(a: Iv) -> Iv:
    """``sin`` over an interval: endpoint values (libm, widened) and the extrema inside."""
    s_lo, s_hi = libm(np.sin, a.lo), libm(np.sin, a.hi)
    lo = np.minimum(s_lo.lo, s_hi.lo)
    hi = np.maximum(s_lo.hi, s_hi.hi)
    wide = _wide(a)
    hi = np.where(wide | _critical_inside(a.lo, a.hi, 0.5 * math.pi), 1.0, hi)
    lo = np.where(wide | _critical_inside(a.lo, a.hi, -0.5 * math.pi), -1.0, lo)
    return Iv(np.maximum(lo, -1.0), np.minimum(hi, 1.0))


def icos(a: Iv) -> Iv:
    """``cos`` over an interval: endpoint values (libm, widened) and the extrema inside."""
    c_lo, c_hi = libm(np.cos, a.lo), libm(np.cos, a.hi)
    lo = np.minimum(c_lo.lo, c_hi.lo)
    hi = np.maximum(c_lo.hi, c_hi.hi)
    wide = _wide(a)
    hi = np.where(wide | _critical_inside(a.lo, a.hi, 0.0), 1.0, hi)
    lo = np.where(wide | _critical_inside(a.lo, a.hi, math.pi), -1.0, lo)
    return Iv(np.maximum(lo, -1.0), np.minimum(hi, 1.0))


def isqrt(a: Iv) -> Iv:
    """``sqrt`` over an interval in ``[0, inf)`` (a negative lower end gives a NaN bound: no bound)."""
    with np.errstate(invalid="ignore"):
        lo = np.where(a.lo < 0, np.nan, np.maximum(down(np.sqrt(np.maximum(a.lo, 0.0))), 0.0))
        return Iv(lo, up(np.sqrt(a.hi)))


@functools.lru_cache(maxsize=None)
def gamma(k: int) -> float:
    """``gamma_k = k u / (1 - k u)`` rounded up: the relative error bound of a k-term float sum or product."""
    ku = k * U
    if not ku < 0.5:
        return _INF
    return float(up(up(ku) / down(1.0 - ku)))


@functools.lru_cache(maxsize=None)
def _sum_factor(k: int) -> float:
    return float(up(1.0 + 2.0 * gamma(k + 2)))


def sum_up(x, axis=-1):
    """An upper bound on the exact sum of non-negative floats ``x`` along ``axis``."""
    x = np.asarray(x, dtype=np.float64)
    k = x.shape[axis] if x.ndim else 1
    # fl(sum) >= (1 - gamma_k) sum - k ETA; the product with the factor rounds once more
    return np.sum(x, axis=axis) * _sum_factor(k) + (k + 1) * ETA


def norm_up(x, axis=-1):
    """An upper bound on the exact Euclidean norm of ``x`` along ``axis``."""
    x = np.asarray(x, dtype=np.float64)
    if axis != -1 and axis != x.ndim - 1:
        x = np.moveaxis(x, axis, -1)
    k = x.shape[-1] if x.ndim else 1
    # the squares and their sum lose at most gamma_{k+1} (and k ETA to underflow), the
    # square root and the product with the factor one rounding each; 1e-150 covers
    # sqrt(k ETA) for any k below 1e20
    return np.sqrt(np.einsum("...i,...i->...", x, x)) * _sum_factor(k + 2) + 1e-150


def _mid_rad(a: Iv):
    """Midpoint and a radius such that ``[mid - rad, mid + rad]`` contains ``[lo, hi]``."""
    mid = 0.5 * a.lo + 0.5 * a.hi
    rad = up(np.maximum(up(a.hi - mid), up(mid - a.lo)))
    return mid, rad


def matmul(a: Iv, b: Iv) -> Iv:
    """Enclosure of ``A @ B`` for every ``A`` in ``a`` and ``B`` in ``b`` (2-D interval matrices)."""
    am, ar = _mid_rad(a)
    bm, br = _mid_rad(b)
    k = am.shape[-1]
    c = am @ bm
    # |fl(am bm) - am bm| <= gamma_k |am| |bm| (+ underflow); radius terms bounded above
    abs_prod = np.abs(am) @ np.abs(bm)
    rad_prod = np.abs(am) @ br + ar @ (np.abs(bm) + br)
    g = gamma(k + 2)
    r = up((gamma(k) * abs_prod + rad_prod) * (1.0 + 2.0 * g) + 2 * k * ETA)
    return Iv(down(c - r), up(c + r))


def _perron_upper(a: np.ndarray) -> float:
    """An upper bound on the spectral radius of a non-negative symmetric matrix (Collatz-Wielandt).

    Any positive vector ``v`` gives ``rho(a) <= max_i (a v)_i / v_i``; the (float) Perron
    vector makes it tight.
    """
    n = a.shape[0]
    if not np.any(a > 0):
        return 0.0
    _, vecs = np.linalg.eigh(a)
    v = np.abs(vecs[:, -1])
    v = np.maximum(v, 1e-12 * np.max(v))
    av = (a @ v) * _sum_factor(n + 1) + (n + 1) * ETA
    return float(np.max(up(av / v)))


def _gershgorin_lower(m: Iv) -> float:
    """``min_i (m_ii - sum_{j != i} (|m_ij| + |m_ji|) / 2)``: a lower bound on ``x^T M x / |x|^2``."""
    mg = mag(m)
    off = up(0.5 * (mg + mg.T))
    np.fill_diagonal(off, 0.0)
    return float(np.min(down(np.diag(m.lo) - sum_up(off, axis=1))))


def lambda_min_lower(m: Iv) -> float:
    """A verified lower bound on ``min_x x^T M x / |x|^2`` over all symmetric ``M`` in ``m``.

    ``M = M0 + D`` with ``M0`` the symmetric midpoint and ``|D| <= R``:
    ``lambda_min(M) >= lambda_min(M0) - rho(R)`` (``rho(R)`` bounded by Collatz-Wielandt).
    ``lambda_min(M0) > t`` is verified by congruence: with ``X`` the (float) eigenvectors
    of ``M0``, ``X^T (M0 - t I) X`` is enclosed and shown positive definite by
    Gershgorin's theorem; ``X`` is nonsingular because ``|X^T X - I|`` has row sums
    below 1; Sylvester's law of inertia carries definiteness back to ``M0 - t I``.

    Returns:
        The bound, or ``-inf`` when the verification fails (non-finite entries).
    """
    lo, hi = np.asarray(m.lo, dtype=np.float64), np.asarray(m.hi, dtype=np.float64)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        return -_INF
    n = lo.shape[0]
    mid, rad = _mid_rad(Iv(lo, hi))
    m0 = 0.5 * (mid + mid.T)
    # m0 is a rounded symmetrization: its error joins the radius
    rad = up(0.5 * (rad + rad.T) + np.abs(m0 - 0.5 * mid - 0.5 * mid.T) + U * np.abs(m0) + ETA)
    tau = _perron_upper(rad)
    lam, X = np.linalg.eigh(m0)
    # X nonsingular: |X^T X - I| row sums < 1 (rigorous enclosure)
    xtx = matmul(point(X.T), point(X))
    dev = Iv(down(xtx.lo - np.eye(n)), up(xtx.hi - np.eye(n)))
    if not float(np.max(sum_up(mag(dev), axis=1))) < 0.5:
        return -_INF
    scale_ = float(np.max(np.abs(lam))) + 1e-300
    for slack in (64.0, 4096.0, 262144.0):
        t = float(lam.min() - slack * n * U * scale_)
        shifted = Iv(m0 - t * np.eye(n), m0 - t * np.eye(n))
        # the shift's own rounding on the diagonal
        shifted = widen(shifted, np.eye(n) * up(U * np.abs(m0 - t * np.eye(n)) + U * abs(t)))
        y = matmul(matmul(point(X.T), shifted), point(X))
        if _gershgorin_lower(y) > 0:
            return float(down(down(t) - tau))
    return -_INF
