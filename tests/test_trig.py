"""``model.trig.sincos`` against long-double libm, and its derivatives against the identities.

Reference: numpy's ``sin``/``cos`` evaluated in ``np.longdouble`` (x87 extended, 64-bit
mantissa on x86-64: 11 bits beyond float64), so the error of the float64 result is
measured to a fraction of an ulp. Where longdouble is no wider than float64 the
reference is float64 libm (itself within 0.5 ulp) and the bound is loosened by 1 ulp.
"""

import numpy as np
import pytest
import jax
import jax.numpy as jnp
from jax import lax

from jaxacrobot.model import trig
from jaxacrobot.model.trig import ACCURATE_BELOW, sincos

_WIDE = np.finfo(np.longdouble).nmant > np.finfo(np.float64).nmant
_ULP_BOUND = 2.5 if _WIDE else 3.5


def _ulp_error(value, reference):
    return np.max(np.abs(value.astype(np.longdouble) - reference) / np.spacing(np.abs(reference.astype(float))))


@pytest.mark.parametrize("span", [1.0, 50.0, 1e5, ACCURATE_BELOW])
def test_within_ulps_of_libm(span):
    rng = np.random.default_rng(7)
    x = np.concatenate([rng.uniform(-span, span, 200_000), np.linspace(-span, span, 20_001)])
    # near multiples of pi/2, where the reduction cancels most digits
    k = rng.integers(-int(span / 1.58) - 1, int(span / 1.58) + 1, 2000)
    x = np.concatenate([x, k * (np.pi / 2) + rng.uniform(-1e-6, 1e-6, k.size)])
    s, c = (np.asarray(a) for a in jax.jit(sincos)(jnp.asarray(x)))
    xl = x.astype(np.longdouble)
    assert _ulp_error(s, np.sin(xl)) <= _ULP_BOUND
    assert _ulp_error(c, np.cos(xl)) <= _ULP_BOUND


_TINY = np.nextafter(0.0, 1.0)  # 5e-324, the smallest subnormal
_MAX = np.finfo(np.float64).max


def _wide_inputs():
    """Finite float64 of every magnitude: subnormals to the largest finite, both signs."""
    rng = np.random.default_rng(11)
    mags = [np.geomspace(1e-300, 1e300, 6001), np.geomspace(1e300, _MAX / 1.0001, 501),
            np.geomspace(1e14, 1e17, 4001),  # where the reduction stops working
            np.ldexp(rng.uniform(0.5, 1.0, 50_000), rng.integers(-1074, 1025, 50_000)),
            _TINY * np.array([1.0, 2.0, 3.0, 1e10, 2.0**52 - 1]),  # subnormals
            np.array([np.finfo(np.float64).tiny, np.nextafter(np.finfo(np.float64).tiny, 0.0),
                      1e16, 5e16, 1e20, 1e100, 1e300, np.nextafter(_MAX, 0.0), _MAX])]
    x = np.concatenate(mags)
    x = np.concatenate([x, -x, [0.0, -0.0]])
    assert np.all(np.isfinite(x))
    return x


def _bits(a):
    """float64 bit patterns, every NaN mapped to one pattern (NaN payloads are not compared)."""
    a = np.asarray(a, dtype=np.float64)
    return np.where(np.isnan(a), np.int64(-1), a.view(np.int64))


def test_special_values():
    x = jnp.asarray([0.0, -0.0, np.nan, np.inf, -np.inf])
    for s, c in (sincos(x), jax.jit(sincos)(x)):
        s, c = np.asarray(s), np.asarray(c)
        assert s[0] == 0.0 and s[1] == 0.0 and c[0] == 1.0 and c[1] == 1.0
        assert np.all(np.isnan(s[2:])) and np.all(np.isnan(c[2:]))  # NaN, +-inf -> NaN


def test_subnormals_and_extremes():
    sub = np.array([_TINY, 3 * _TINY, 2.0**51 * _TINY])
    normal = np.array([np.finfo(np.float64).tiny, 1e-300, 1e-20])
    x = np.concatenate([sub, -sub, normal, -normal])
    s, c = (np.asarray(a) for a in jax.jit(sincos)(jnp.asarray(x)))
    # XLA's CPU backend flushes subnormals to zero: sin(subnormal) is 0 (or x), else x exactly
    n = sub.size
    assert np.all((s[: 2 * n] == x[: 2 * n]) | (s[: 2 * n] == 0.0))
    np.testing.assert_array_equal(s[2 * n:], x[2 * n:])  # sin x = x exactly below ~1e-8
    np.testing.assert_array_equal(c, np.ones_like(x))
    s, c = (np.asarray(a) for a in sincos(jnp.asarray([_MAX, -_MAX, 1e300, 1e100, 1e20])))
    assert np.all(np.isfinite(s)) and np.all(np.isfinite(c))
    assert np.all(np.abs(s) <= 1.0) and np.all(np.abs(c) <= 1.0)


def test_bounded_for_every_finite_input():
    # sin(1e20) was -3.7e27 and sin(1e100) inf: now finite, within [-1, 1], and on the unit
    # circle, for every finite input up to the largest float64
    x = _wide_inputs()
    for s, c in (jax.jit(sincos)(jnp.asarray(x)), sincos(jnp.asarray(x))):
        s, c = np.asarray(s), np.asarray(c)
        assert np.all(np.isfinite(s)) and np.all(np.isfinite(c))
        assert np.max(np.abs(s)) <= 1.0 and np.max(np.abs(c)) <= 1.0
        assert np.max(np.abs(s * s + c * c - 1.0)) < 1e-12


def test_same_bits_jit_eager_disable_jit_vmap():
    # XLA contracts multiply-adds into FMAs in compiled code; sincos is compiled in every
    # mode, so all of these agree bit for bit, inside the accuracy domain and beyond it
    x = jnp.asarray(np.concatenate([_wide_inputs(), [np.nan, np.inf, -np.inf],
                                    np.random.default_rng(3).uniform(-1e5, 1e5, 50_000)]))
    ref = [_bits(a) for a in jax.jit(sincos)(x)]
    runs = {"eager": lambda: sincos(x), "vmap": lambda: jax.vmap(sincos)(x),
            "jit(vmap)": lambda: jax.jit(jax.vmap(sincos))(x)}
    for name, run in runs.items():
        for got, want in zip(run(), ref):
            np.testing.assert_array_equal(_bits(got), want, err_msg=name)
    with jax.disable_jit():
        for name, run in {"disable_jit": lambda: sincos(x),
                          "disable_jit(jit)": lambda: jax.jit(sincos)(x)}.items():
            for got, want in zip(run(), ref):
                np.testing.assert_array_equal(_bits(got), want, err_msg=name)


def _sincos_before_the_guard(x):
    """trig.sincos's float64 path as it was before the large-argument guard (verbatim)."""
    k = lax.round(x * trig._TWO_OVER_PI, lax.RoundingMethod.TO_NEAREST_EVEN)
    r = ((x - k * trig._PIO2_1) - k * trig._PIO2_2) - k * trig._PIO2_3
    r2 = r * r
    s = r + r * r2 * trig._horner(trig._S, r2)
    c = 1.0 + r2 * trig._horner(trig._C, r2)
    q = k - 4.0 * lax.floor(k * 0.25)
    q0, q1, q2 = lax.eq(q, 0.0 * q), lax.eq(q, 1.0 + 0.0 * q), lax.eq(q, 2.0 + 0.0 * q)
    ns, nc = lax.neg(s), lax.neg(c)
    sin = lax.select(q0, s, lax.select(q1, c, lax.select(q2, ns, nc)))
    cos = lax.select(q0, c, lax.select(q1, ns, lax.select(q2, nc, s)))
    return sin, cos


def test_bits_unchanged_inside_the_domain():
    # the ROA maps depend on the last bits: jitted, alone and inside a caller whose own
    # multiply-adds may fuse with sincos's, the results equal the code before the guard
    rng = np.random.default_rng(5)
    k = rng.integers(-2**20 + 1, 2**20, 20_000)
    x = np.concatenate([rng.uniform(-1e5, 1e5, 200_000), rng.uniform(-ACCURATE_BELOW, ACCURATE_BELOW, 100_000),
                        np.linspace(-50.0, 50.0, 100_001), k * (np.pi / 2) + rng.uniform(-1e-6, 1e-6, k.size),
                        np.geomspace(1e-300, 1.0, 2001), [0.0, -0.0, _TINY, -_TINY]])
    x = jnp.asarray(np.concatenate([x, -x]))
    for got, want in zip(jax.jit(sincos)(x), jax.jit(_sincos_before_the_guard)(x)):
        np.testing.assert_array_equal(_bits(got), _bits(want))

    def caller(f):
        def g(v):
            s, c = f(v)
            return 3.0 * s + c * v, s * c - 0.5 * v * v
        return jax.jit(g)

    for got, want in zip(caller(sincos)(x), caller(_sincos_before_the_guard)(x)):
        np.testing.assert_array_equal(_bits(got), _bits(want))


def test_derivatives_are_cos_and_minus_sin():
    x = jnp.linspace(-20.0, 20.0, 101)
    s, c = sincos(x)
    ds = jax.vmap(jax.grad(lambda v: sincos(v)[0]))(x)
    dc = jax.vmap(jax.grad(lambda v: sincos(v)[1]))(x)
    d2s = jax.vmap(jax.jacfwd(jax.jacfwd(lambda v: sincos(v)[0])))(x)
    assert np.array_equal(np.asarray(ds), np.asarray(c))
    assert np.array_equal(np.asarray(dc), -np.asarray(s))
    assert np.array_equal(np.asarray(d2s), -np.asarray(s))
    # and against central differences of the function itself
    h = 1e-6
    fd = (np.asarray(sincos(x + h)[0]) - np.asarray(sincos(x - h)[0])) / (2 * h)
    np.testing.assert_allclose(fd, np.asarray(c), atol=1e-9)


def test_derivatives_beyond_the_domain_and_in_every_mode():
    x = jnp.asarray([0.3, 1e5, 1e7, 1e16, 1e20, 1e300, -_MAX])
    s, c = sincos(x)
    ds = jax.vmap(jax.grad(lambda v: sincos(v)[0]))
    dc = jax.vmap(jax.grad(lambda v: sincos(v)[1]))
    for d, want in ((ds(x), c), (jax.jit(ds)(x), c), (dc(x), -s), (jax.jit(dc)(x), -s)):
        np.testing.assert_array_equal(_bits(d), _bits(want))
        assert np.all(np.isfinite(np.asarray(d)))


def test_float32_falls_back_to_jnp():
    x = jnp.linspace(-3.0, 3.0, 7, dtype=jnp.float32)
    s, c = sincos(x)
    assert s.dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(s), np.asarray(jnp.sin(x)))
    np.testing.assert_array_equal(np.asarray(c), np.asarray(jnp.cos(x)))


def test_coefficients_match_their_derivation():
    # the constants in trig.py are what experiments/trig_coefficients.py derives
    # (Chebyshev interpolation in exact arithmetic), with the truncation error it states
    import runpy
    from pathlib import Path

    from jaxacrobot.model import trig

    gen = runpy.run_path(str(Path(__file__).resolve().parents[1] / "experiments" / "trig_coefficients.py"))
    assert trig._S == gen["sin_coefficients"]()
    assert trig._C == gen["cos_coefficients"]()
    assert gen["max_relative_error"](trig._S, gen["dsin"], lambda r, p: r + r**3 * p) < 2.5e-17
    assert gen["max_relative_error"](trig._C, gen["dcos"], lambda r, p: 1 + r * r * p) < 1e-18
