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

from jaxacrobot.model.trig import sincos

_WIDE = np.finfo(np.longdouble).nmant > np.finfo(np.float64).nmant
_ULP_BOUND = 2.5 if _WIDE else 3.5


def _ulp_error(value, reference):
    return np.max(np.abs(value.astype(np.longdouble) - reference) / np.spacing(np.abs(reference.astype(float))))


@pytest.mark.parametrize("span", [1.0, 50.0, 1e5])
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


def test_special_values():
    s, c = sincos(jnp.asarray([0.0, -0.0, np.nan, np.inf, -np.inf]))
    assert np.asarray(s)[0] == 0.0 and np.asarray(c)[0] == 1.0 and np.asarray(c)[1] == 1.0
    assert np.all(np.isnan(np.asarray(s)[2:])) and np.all(np.isnan(np.asarray(c)[2:]))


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
