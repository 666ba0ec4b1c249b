"""``sincos``: sine and cosine of one angle from one shared range reduction.

XLA's CPU ``sin`` and ``cos`` in float64 are not vectorized; they dominated the
region-of-attraction sweeps (16 of them per RK4 step). :func:`sincos` computes both
with a Cody-Waite reduction modulo pi/2 and two near-minimax polynomials on
``[-pi/4, pi/4]``, using only multiplies, adds and selects, which XLA fuses and
vectorizes.

Accuracy domain: ``|x| <= 1.6e6`` rad (:data:`ACCURATE_BELOW`). The reduction's
three-part pi/2 has 33-bit leading parts, so ``k * part`` is exact for quadrant
indices ``|k| < 2**20``, i.e. ``|x| < 2**20 pi/2 = 1.647e6``, whether or not the
compiler fuses the multiply-adds. Inside it both results are within 2.5 ulp of the
exact values (tests/test_trig.py, against long-double libm, up to 1.6e6).

Outside it, every finite input (tested to the largest float64) still gives finite
results with ``|sin|, |cos| <= 1`` and ``sin**2 + cos**2 = 1`` to 1e-12, but the
error grows with ``|x|``. How fast depends on FMA contraction of the reduction
(below): measured on an x86-64 CPU with FMA, within 2e-16 absolute up to 1e14 and
2e-14 at 1e15; evaluated without FMA (the same formulas in numpy), 1e-9 at 1e7 and
6e-5 at 1e12. From about 1e15 on the quadrant index itself rounds off and the
results are not meaningful; where the reduced angle leaves ``[-1, 1]`` (there the
polynomials could overflow: sin(1e20) was -3.7e27, sin(1e100) inf) the result is
``(+-0, 1)``. That guard (a compare, a multiply, an add and two selects at the end,
off the polynomials' dependency chain) changes no result where the reduced angle is
in ``[-1, 1]``, so nothing inside the domain (nor up to ~1e15); nor, where checked
(the model's dynamics, RK4 rollouts and the paper ROA maps), any bit of a jitted
caller's results. NaN and +-inf give NaN.
(A physical angle of 1e6 rad has no meaning here.)

Same bits in every mode: XLA's CPU backend contracts a multiply feeding an add into
one fused multiply-add (FMA) inside a compiled kernel, which an op-by-op evaluation
(eager, or under ``jax.disable_jit()``) cannot do; evaluated op by op the
polynomials would differ from the jitted ones in the last bit for a few percent of
angles. Outside a jit the function is therefore always evaluated as one compiled
computation (eagerly, under an eager ``vmap`` or ``grad``, and also under
``jax.disable_jit()``); inside a jit its equations are inlined into the caller's
program as before. ``jax.jit(sincos)(x)``, ``sincos(x)``, ``jax.vmap(sincos)(x)``
and ``sincos(x)`` under ``jax.disable_jit()`` agree bit for bit for every float64
input (tested from subnormals to the largest float64).

The derivative is exact: a ``custom_jvp`` returns ``(cos, -sin)`` from the same
function, so ``grad``, ``jacfwd`` and higher orders see the same values. Other
dtypes (float32) fall back to ``jnp.sin``/``jnp.cos``.
"""

from __future__ import annotations

import math
from fractions import Fraction

import jax
import jax.numpy as jnp
from jax import lax

__all__ = ["ACCURATE_BELOW", "sincos"]

#: Upper end of the accuracy domain (rad): within 2.5 ulp for ``|x| <= ACCURATE_BELOW``
#: (the reduction is exact below ``2**20 * pi / 2 = 1.647e6``).
ACCURATE_BELOW = 1.6e6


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


def _sincos_f64(x):
    # lax primitives throughout: this is traced at every evaluation of the model
    k = lax.round(x * _TWO_OVER_PI, lax.RoundingMethod.TO_NEAREST_EVEN)
    r = ((x - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3
    r2 = r * r
    s = r + r * r2 * _horner(_S, r2)
    c = 1.0 + r2 * _horner(_C, r2)
    # quadrant k mod 4 in floating point (exact for |k| < 2**53); a non-finite x
    # gives NaN for r, so for s, c and whichever branch is taken
    q = k - 4.0 * lax.floor(k * 0.25)
    q0, q1, q2 = (lax.eq(q, lax.full_like(q, v)) for v in (0.0, 1.0, 2.0))
    ns, nc = lax.neg(s), lax.neg(c)
    sin = lax.select(q0, s, lax.select(q1, c, lax.select(q2, ns, nc)))
    cos = lax.select(q0, c, lax.select(q1, ns, lax.select(q2, nc, s)))
    # |r| <= pi/4 (plus rounding) wherever the reduction works; |r| > 1 only where it has
    # failed (|x| beyond ~1e15), and there the polynomials can overflow: return
    # (+-0, 1) = sincos(0) instead. A NaN r (x NaN or +-inf) compares false and stays NaN.
    # Selecting the results (not r) keeps the test off the polynomials' dependency chain;
    # the replacement is computed (0 * r, r finite there), not a constant, because LLVM
    # would push a caller's multiply into a select with a constant arm and so change
    # which multiply-adds of the caller's program it contracts into FMAs.
    bad = r2 > 1.0
    zero = r * 0.0
    sin = lax.select(bad, zero, sin)
    cos = lax.select(bad, zero + 1.0, cos)
    return sin, cos


# Staged into a caller's jit, inline=True puts the equations themselves into the caller's
# program (as a plain call would); evaluated on concrete values, also under an eager vmap,
# it is one compiled computation, so that XLA contracts the same multiply-adds into FMAs as
# in a jitted caller (op by op it cannot).
_sincos_f64_xla = jax.jit(_sincos_f64, inline=True)


@jax.custom_jvp
def sincos(x):
    """``(sin x, cos x)`` elementwise (x in rad)."""
    x = jnp.asarray(x)
    if x.dtype != jnp.float64:
        return jnp.sin(x), jnp.cos(x)
    with jax.disable_jit(False):  # compiled under jax.disable_jit() too: the same bits
        return _sincos_f64_xla(x)


@sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (t,) = primals, tangents
    s, c = sincos(x)
    return (s, c), (c * t, -s * t)
