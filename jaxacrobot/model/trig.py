"""``sincos``: sine and cosine of one angle from one shared range reduction.

XLA's CPU ``sin`` and ``cos`` in float64 are not vectorized; they dominated the
region-of-attraction sweeps (16 of them per RK4 step). :func:`sincos` computes both
with a Cody-Waite reduction modulo pi/2 and two near-minimax polynomials on
``[-pi/4, pi/4]``, using only multiplies, adds and selects, which XLA fuses and
vectorizes. On 10^6 float64 angles, one core of the 2-core development machine:
11.4 ns per element for the pair against 52 ns for ``jnp.sin`` plus ``jnp.cos``.

Accuracy (float64, tests/test_trig.py against long-double libm): within 2.5 ulp for
``|x| <= 1e5`` rad (the reduction's three-part pi/2 is exact for quadrant indices
below 2**20, i.e. ``|x| < 1.6e6``); beyond that the error grows with ``|x|``
(graceful, bounded results; a physical angle of 1e6 rad has no meaning here).
Non-finite inputs give NaN. The derivative is exact: a ``custom_jvp`` returns
``(cos, -sin)`` from the same function, so ``grad``, ``jacfwd`` and higher orders
see the same values. Other dtypes (float32) fall back to ``jnp.sin``/``jnp.cos``.
"""

from __future__ import annotations

import math
from fractions import Fraction

import jax
import jax.numpy as jnp
from jax import lax

__all__ = ["sincos"]


def _split(v: Fraction, bits: int = 33) -> float:
    """``v`` rounded down to ``bits`` significant bits (so k * part is exact)."""
    m, e = math.frexp(float(v))
    return math.ldexp(math.floor(m * 2**bits) / 2**bits, e)


_PI = Fraction("3.14159265358979323846264338327950288419716939937510582097494459")
_PIO2_1 = _split(_PI / 2)
_PIO2_2 = _split(_PI / 2 - Fraction(_PIO2_1))
_PIO2_3 = float(_PI / 2 - Fraction(_PIO2_1) - Fraction(_PIO2_2))
_TWO_OVER_PI = float(2 / _PI)
# sin r = r + r^3 S(r^2), cos r = 1 + r^2 C(r^2) on |r| <= pi/4: near-minimax polynomials
# (Chebyshev interpolation in r^2, exact arithmetic; experiments/trig_coefficients.py
# derives these and tests/test_trig.py checks they match). Largest relative
# truncation error 2.0e-17 (sin) and 5.8e-19 (cos), below the ulp (1.1e-16); Taylor
# series of the same accuracy need 8 and 9 terms instead of 6 and 7.
_S = (-0.16666666666666666, 0.008333333333330948, -0.00019841269836758574, 2.755731610255244e-06,
      -2.5051131845003624e-08, 1.5918129294866608e-10)
_C = (-0.5, 0.04166666666666664, -0.0013888888888880775, 2.480158729369346e-05, -2.7557315566341895e-07,
      2.0875886738047052e-09, -1.1367998654022494e-11)


def _horner(coefs, z):
    acc = coefs[-1]
    for c in coefs[-2::-1]:
        acc = acc * z + c
    return acc


@jax.custom_jvp
def sincos(x):
    """``(sin x, cos x)`` elementwise (x in rad)."""
    x = jnp.asarray(x)
    if x.dtype != jnp.float64:
        return jnp.sin(x), jnp.cos(x)
    # lax primitives throughout: this is traced at every evaluation of the model
    k = lax.round(x * _TWO_OVER_PI, lax.RoundingMethod.TO_NEAREST_EVEN)
    r = ((x - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3
    r2 = r * r
    s = r + r * r2 * _horner(_S, r2)
    c = 1.0 + r2 * _horner(_C, r2)
    # quadrant k mod 4 in floating point (exact for |k| < 2**53); a non-finite x
    # gives NaN for r, so for s, c and whichever branch is taken
    q = k - 4.0 * lax.floor(k * 0.25)
    q0, q1, q2 = lax.eq(q, 0.0 * q), lax.eq(q, 1.0 + 0.0 * q), lax.eq(q, 2.0 + 0.0 * q)
    ns, nc = lax.neg(s), lax.neg(c)
    sin = lax.select(q0, s, lax.select(q1, c, lax.select(q2, ns, nc)))
    cos = lax.select(q0, c, lax.select(q1, ns, lax.select(q2, nc, s)))
    return sin, cos


@sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (t,) = primals, tangents
    s, c = sincos(x)
    return (s, c), (c * t, -s * t)
