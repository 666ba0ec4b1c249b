"""The proven early-retirement certificate (jaxacrobot.roa.certify, docs/certificate.md).

* The interval arithmetic against exact rational arithmetic (``fractions.Fraction``) and dense
  long-double sampling; libm and XLA against long-double libm (the proof's ulp assumptions).
* The Taylor-model enclosure of the sweep's step against the compiled step itself: at the
  equilibrium to the ulp, and on dense samples of the proven ball.
* The adversarial search of the issue on every certified loop: eigen-directions of ``P`` and
  of the decrease form ``P - A_d^T P A_d``, mixes of the top four, random directions, then
  projected gradient ascent of ``V(S(d)) / V(d)`` on the boundary (its gradient from the
  step's Jacobians, ``jax.jacfwd`` through the sweep's step). It must find no ``V(S(d)) > level`` on an accepted set; on the sampled level
  the package used before it finds the increase the issue reports.
* Too large levels are rejected; neutral modes and float32 sweeps get no certificate.

References: exact rationals and ``np.longdouble`` (x87 extended, 64-bit mantissa on x86-64).
"""

import math
import os
import subprocess
import sys
from fractions import Fraction

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from jaxacrobot import xla
from jaxacrobot.cli import paper_configs_dir
from jaxacrobot.control.controllers import Measured
from jaxacrobot.drivers.roa import RoaSpec, setup
from jaxacrobot.model.plant import Saturated
from jaxacrobot.roa import Criteria, GridSpec, certify, make_grid, sweep
from jaxacrobot.roa import certificate as certificate_module
from jaxacrobot.roa import interval as iv
from jaxacrobot.roa import proof
from jaxacrobot.roa.sweep import step_batch
from jaxacrobot.spec import load, load_toml

from helpers import run_float32

_WIDE = np.finfo(np.longdouble).nmant > np.finfo(np.float64).nmant


# ------------------------------------------------------------------------------ the loops


def _from_config(name=None, doc=None):
    spec = load_toml(RoaSpec, paper_configs_dir() / f"{name}.toml") if doc is None else load(RoaSpec, doc)
    s = setup(spec)
    return s.plant, s.controller, np.asarray(s.x_eq), spec.sim.dt


def _hinf45():
    # the 19-state H-infinity controller (control.designs.Hinf() defaults, design_hinf) at 45 deg
    return _from_config(doc={"name": "hinf45", "model": {"preset": "robot"}, "setpoint": {"q1_deg": 45.0},
                             "plant": {"fidelity": "lag"}, "controller": {"kind": "hinf"}})


def measure_lag(p, x):
    """What a 5-state design measures on the lag plant: the whole state (a module-level measure)."""
    return x[:5]


def _measured_lqr5():
    plant, c, x_eq, dt = _from_config("robot_q45_lqr5_lag")
    return plant, Measured(c, plant.model, measure_lag, 4), x_eq, dt


def _clipped_spong():
    plant, c, x_eq, dt = _from_config("fig2_spong_lqr")
    return Saturated(plant, 1.0), c, x_eq, dt


_BUILDERS = {
    "spong": lambda: _from_config("fig2_spong_lqr"),
    "wheel": lambda: _from_config("fig3_wheel_r0.625"),
    "lag_lqr4": lambda: _from_config("robot_q45_lqr4_lag"),
    "lag_lqr5": lambda: _from_config("robot_q45_lqr5_lag"),
    "lag_hinf": _hinf45,
    "spong_clip": _clipped_spong,
    "lag_lqr5_measured": _measured_lqr5,
}


@pytest.fixture(scope="module")
def loops():
    return _per_name(lambda name: _BUILDERS[name]())


def _per_name(build):
    """``name -> build(name)``, computed once per name (the module-scoped fixtures' cache)."""
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = build(name)
        return cache[name]

    return get


@pytest.fixture(scope="module")
def certs(loops):
    def build(name):
        plant, c, x_eq, dt = loops(name)
        return certify(plant, c, x_eq, dt=dt, tolerance_deg=5.0, directions=0)

    return _per_name(build)


@jax.jit
def _raw(plant, controller, xi, dt):
    """The sweep's step on a batch of states ``(B, n) -> (B, n)``."""
    comps = tuple(xi[:, i] for i in range(xi.shape[1]))
    return jnp.stack(step_batch(plant, controller, comps, dt), axis=1)


@jax.jit
def _jacobians(plant, controller, xi, dt):
    """The step's Jacobians ``(B, n, n)`` at a batch of states (``jax.jacfwd`` through the sweep's step)."""
    return jax.vmap(jax.jacfwd(lambda x: _raw(plant, controller, x[None, :], dt)[0]))(xi)


class _Step:
    """The sweep's step on a batch of states, ``(B, n) -> (B, n)``, and its Jacobians.

    Two compiled programs per kind of loop (plant and controller are traced arguments, so
    loops of one structure share them): the step on chunks of :attr:`CHUNK` states and the
    Jacobians on chunks of :attr:`JCHUNK` (the adversary's ascent starts). The one-step ratio
    ``V(S(d)) / V(d)`` and its gradient (the chain rule through the Jacobian) are numpy on top.
    """

    CHUNK = 2048
    JCHUNK = 48

    def __init__(self, plant, controller, dt):
        self.plant, self.controller = plant, controller
        self.dt = jnp.asarray(dt, dtype=jnp.float64)  # as the sweep passes it

    def _chunked(self, fn, xi, size):
        xi = np.asarray(xi)
        out = []
        for i in range(0, len(xi), size):
            part = xi[i:i + size]
            pad = size - len(part)
            full = np.concatenate([part, np.repeat(part[-1:], pad, axis=0)]) if pad else part
            out.append(np.asarray(fn(self.plant, self.controller, jnp.asarray(full), self.dt))[:len(part)])
        return np.concatenate(out)

    def __call__(self, xi):
        return self._chunked(_raw, xi, self.CHUNK)

    def jacobians(self, xi):
        return self._chunked(_jacobians, xi, self.JCHUNK)

    def jacobian(self, xi):
        return self.jacobians(np.asarray(xi)[None, :])[0]

    def ratio(self, d, P, xi_eq):
        s = self(xi_eq[None, :] + d) - xi_eq[None, :]
        return np.einsum("bi,ij,bj->b", s, P, s) / np.einsum("bi,ij,bj->b", d, P, d)

    def grad(self, d, P, xi_eq):
        """The gradient of ``V(S(d)) / V(d)`` in ``d``: ``(2 J^T P s - 2 r P d) / V(d)``."""
        x = xi_eq[None, :] + d
        s = self(x) - xi_eq[None, :]
        J = self.jacobians(x)
        vd = np.einsum("bi,ij,bj->b", d, P, d)
        r = np.einsum("bi,ij,bj->b", s, P, s) / vd
        return (2.0 * np.einsum("bji,jk,bk->bi", J, P, s) - 2.0 * r[:, None] * (d @ P)) / vd[:, None]


@pytest.fixture(scope="module")
def steps(loops):
    def build(name):
        plant, c, _, dt = loops(name)
        return _Step(plant, c, dt)

    return _per_name(build)


def _xi_eq(c, x_eq):
    return np.concatenate([x_eq, np.zeros(c.state_size)])


# ------------------------------------------------------------------------------ interval arithmetic


def _frac(x):
    return Fraction(float(x))


def test_interval_arithmetic_encloses_exact_rationals():
    rng = np.random.default_rng(0)
    for _ in range(300):
        lo = rng.standard_normal(2) * 10.0 ** rng.integers(-8, 8, 2)
        hi = lo + np.abs(rng.standard_normal(2)) * 10.0 ** rng.integers(-12, 3, 2)
        a, b = iv.Iv(lo[:1], hi[:1]), iv.Iv(lo[1:], hi[1:])
        xs = [_frac(v) for v in np.linspace(lo[0], hi[0], 5)]
        ys = [_frac(v) for v in np.linspace(lo[1], hi[1], 5)]
        for op, f in ((iv.add, lambda x, y: x + y), (iv.sub, lambda x, y: x - y), (iv.mul, lambda x, y: x * y)):
            r = op(a, b)
            for x in xs:
                for y in ys:
                    assert _frac(r.lo[0]) <= f(x, y) <= _frac(r.hi[0])
        if not (lo[1] <= 0 <= hi[1]):
            r = iv.div(a, b)
            for x in xs:
                for y in ys:
                    assert _frac(r.lo[0]) <= x / y <= _frac(r.hi[0])
        r = iv.sqr(a)
        assert all(_frac(r.lo[0]) <= x * x <= _frac(r.hi[0]) for x in xs)
    # sums and norms of non-negative floats, including tiny ones
    for k in (1, 3, 50):
        x = np.abs(rng.standard_normal(k)) * 10.0 ** rng.integers(-160, 5, k)
        assert _frac(iv.sum_up(x)) >= sum(_frac(v) for v in x)
        assert _frac(iv.norm_up(x)) ** 2 >= sum(_frac(v) ** 2 for v in x)


def test_matmul_encloses_the_exact_product():
    rng = np.random.default_rng(1)
    for _ in range(20):
        A = rng.standard_normal((4, 5)) * 10.0 ** rng.integers(-3, 3)
        B = rng.standard_normal((5, 3))
        Ar = np.abs(rng.standard_normal((4, 5))) * 1e-6
        enc = iv.matmul(iv.Iv(A - Ar, A + Ar), iv.point(B))
        for s in (-1.0, 0.0, 1.0):
            Ae = A + s * Ar
            exact = [[sum(_frac(Ae[i, k]) * _frac(B[k, j]) for k in range(5)) for j in range(3)] for i in range(4)]
            for i in range(4):
                for j in range(3):
                    assert _frac(enc.lo[i, j]) <= exact[i][j] <= _frac(enc.hi[i, j])


def test_lambda_min_lower_is_a_tight_lower_bound():
    rng = np.random.default_rng(2)
    for n in (2, 5, 24):
        for _ in range(5):
            X = rng.standard_normal((n, n))
            M = X @ X.T / n - 0.3 * np.eye(n)
            M = 0.5 * (M + M.T)
            lam = np.linalg.eigvalsh(M).min()
            R = 1e-9 * np.abs(rng.standard_normal((n, n)))
            R = R + R.T
            bound = iv.lambda_min_lower(iv.Iv(M - R, M + R))
            # below every matrix in the interval (the endpoints' and the midpoint's eigenvalues),
            # and tight: within 1e-6 of lambda_min (the radius' spectral radius is below
            # n * 2e-9 = 5e-8, the congruence's slack below 1e-12)
            for E in (M, M - R, M + R):
                assert bound <= np.linalg.eigvalsh(E).min()
            assert bound >= lam - 1e-6
    assert iv.lambda_min_lower(iv.point(np.diag([1.0, np.nan]))) == -math.inf


def test_sin_cos_enclosures_contain_dense_long_double_samples():
    rng = np.random.default_rng(3)
    for _ in range(300):
        a = rng.uniform(-20, 20)
        w = 10.0 ** rng.uniform(-8, 0.9)
        X = iv.Iv(np.array([a]), np.array([a + w]))
        xs = np.linspace(np.longdouble(a), np.longdouble(a + w), 2001)
        for enc, f in ((iv.isin(X), np.sin), (iv.icos(X), np.cos)):
            v = f(xs)
            assert np.all(v >= np.longdouble(enc.lo[0])) and np.all(v <= np.longdouble(enc.hi[0]))


@pytest.mark.skipif(not _WIDE, reason="needs a long double wider than float64")
def test_libm_and_xla_within_the_assumed_ulps():
    # the proof's assumptions 1 and 3 (docs/certificate.md) on the arguments the loops see
    rng = np.random.default_rng(4)
    x = np.concatenate([rng.uniform(-10, 10, 200_000), rng.uniform(-1e-3, 1e-3, 20_000)])
    pos = np.abs(x) + 1e-3

    def ulps(v, ref):
        return float(np.max(np.abs(v.astype(np.longdouble) - ref) / np.spacing(np.abs(ref.astype(float)))))

    xl, pl = x.astype(np.longdouble), pos.astype(np.longdouble)
    cases = [(np.sin, jnp.sin, x, xl), (np.cos, jnp.cos, x, xl), (np.exp, jnp.exp, x, xl),
             (np.log, jnp.log, pos, pl), (np.sqrt, jnp.sqrt, pos, pl)]
    for f, g, arg, argl in cases:
        ref = f(argl)
        assert ulps(f(arg), ref) <= iv.LIBM_ULPS
        assert ulps(np.asarray(jax.jit(g)(jnp.asarray(arg))), ref) <= proof.Rounding().libm
    y = rng.uniform(-1, 1, x.size)
    ref = np.arctan2(xl, y.astype(np.longdouble))
    assert ulps(np.arctan2(x, y), ref) <= iv.LIBM_ULPS
    assert ulps(np.asarray(jax.jit(jnp.arctan2)(x, y)), ref) <= proof.Rounding().libm


# ------------------------------------------------------------------------------ the enclosure


def _program(loop):
    plant, c, x_eq, dt = loop
    return proof.step_program(plant, c, dt)


@pytest.mark.parametrize("name", ["spong", "lag_lqr5", "lag_hinf"])
def test_enclosure_at_the_equilibrium_holds_the_compiled_step(loops, steps, name):
    # a point: no nonlinear terms, the interval is the rounding allowance alone (a few ulps),
    # and the compiled step's value at xi_eq must lie inside it
    plant, c, x_eq, dt = loop = loops(name)
    xi = _xi_eq(c, x_eq)
    enc = proof.enclose_step(_program(loop), xi, np.eye(len(xi)), 0.0, order=1)
    s = steps(name)(xi[None])[0]
    assert np.all(enc.c + enc.lo <= s) and np.all(s <= enc.c + enc.hi)
    # and it is no loose box: 64 ulps (the allowances add a few ulps per operation, the step's
    # long sums shrink them again)
    width = enc.hi - enc.lo
    assert np.all(width <= 64 * np.spacing(np.abs(xi) + 1.0))
    # the linear part is the step's Jacobian (jax.jacfwd through the polynomial sincos, whose
    # derivative is the exact cos / -sin): both are float evaluations of the same derivative,
    # equal to rounding (1e-12 of the largest entry is generous)
    J = steps(name).jacobian(xi)
    np.testing.assert_allclose(enc.A, J, rtol=0, atol=1e-12 * max(1.0, np.max(np.abs(J))))


@pytest.mark.parametrize("name", ["spong", "lag_lqr5", "lag_hinf"])
def test_dense_samples_of_the_compiled_step_lie_in_the_enclosure(loops, certs, steps, name):
    plant, c, x_eq, dt = loop = loops(name)
    cert = certs(name)
    xi = cert.xi_eq
    frame = proof.ellipsoid_frame(cert.P)
    rho = cert.proof.rho
    enc = proof.enclose_step(_program(loop), xi, frame.T, rho)
    n = len(xi)
    rng = np.random.default_rng(5)
    y = rng.standard_normal((20_000 if n <= 8 else 4000, n))
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    y *= rho * rng.uniform(0, 1, (len(y), 1)) ** (1.0 / n)
    y[:len(y) // 10] *= rho / np.linalg.norm(y[:len(y) // 10], axis=1, keepdims=True)  # on the sphere
    states = xi + y @ frame.T.T  # float states near xi_eq + T y
    s = steps(name)(states)
    # the exact y of each float state (one step of iterative refinement in long double), and
    # the enclosure's polynomial, in long double
    L = np.longdouble
    d = states.astype(L) - xi.astype(L)
    y0 = np.linalg.solve(frame.T, (states - xi).T).T
    yl = y0.astype(L) + np.linalg.solve(frame.T, (d - y0.astype(L) @ frame.T.T.astype(L)).astype(float).T
                                        ).T.astype(L)
    poly = enc.c.astype(L) + yl @ enc.A.T.astype(L) + 0.5 * np.einsum("bi,kij,bj->bk", yl, enc.H.astype(L), yl)
    if np.any(enc.C):
        poly = poly + np.einsum("bi,kijl,bj,bl->bk", yl, enc.C.astype(L), yl, yl) / 6
    slack = np.sum(np.abs(enc.E), axis=1).astype(L)
    # the long-double evaluation (64-bit mantissa): 1e-17 of the polynomial's magnitude, well
    # below the enclosure's own width (a few float64 ulps, 2e-16 relative)
    tol = 1e-17 * np.max(np.abs(poly), axis=0)
    assert np.all(s >= poly + enc.lo - slack - tol) and np.all(s <= poly + enc.hi + slack + tol)
    # and it is no loose box: the noise part is small against the linear part
    assert np.max(slack) < 0.05 * np.max(np.abs(yl @ enc.A.T.astype(L)))


def test_enclosure_holds_under_the_cli_compiler_options():
    # the CLI compiles with jaxacrobot.xla's CPU options, which can move FMA contractions
    # (assumption 2 of docs/certificate.md): in a fresh process under them, the two enclosure
    # tests hold for Spong's loop
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["XLA_FLAGS"] = xla.merged_flags("", host_devices=2)
    args = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", __file__, "-k",
            "spong and (equilibrium_holds or dense_samples)"]
    done = subprocess.run(args, capture_output=True, text=True, env=env, timeout=900,
                          cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-2000:]
    assert "2 passed" in done.stdout


# ------------------------------------------------------------------------------ the adversary


def adversarial_max(step, P, xi_eq, level, *, seed=0, n_mix=4096, n_random=2048, iters=40, starts=48):
    """Largest ``V(S(d)) / level`` found over ``{V(d) <= level}``, and how many screened states exceed 1.

    Eigen-directions of ``P`` and of the decrease form (generalized eigenvectors of
    ``P - A_d^T P A_d`` against ``P``, least decrease first), random mixes of the top four of
    each, the extremes of q1, random directions, on the boundary and on inner shells; then
    projected gradient ascent of ``V(S(d)) / V(d)`` on the boundary (the P^-1-preconditioned
    gradient projected on the ellipsoid's tangent, adaptive steps) from the worst boundary states.
    """
    P = np.asarray(P)
    xi_eq = np.asarray(xi_eq)
    n = P.shape[0]
    rng = np.random.default_rng(seed)

    def V(d):
        return np.einsum("bi,ij,bj->b", d, P, d)

    def to_level(w, s=1.0):
        return w / np.sqrt(V(w))[:, None] * math.sqrt(level * s)

    _, vec = np.linalg.eigh(P)
    A_d = step.jacobian(xi_eq)
    D = P - A_d.T @ P @ A_d
    _, gvec = scipy.linalg.eigh(0.5 * (D + D.T), P)
    e0 = np.linalg.solve(P, np.eye(n)[0])
    W = np.concatenate([vec.T, -vec.T, rng.standard_normal((n_mix, 4)) @ vec[:, -4:].T,
                        gvec.T, -gvec.T, rng.standard_normal((n_mix, 4)) @ gvec[:, :4].T,
                        np.stack([e0, -e0]), rng.standard_normal((n_random, n))])
    pts = np.concatenate([to_level(W, s) for s in (1.0, 0.9, 0.5, 0.1)])
    S = step(xi_eq + pts) - xi_eq
    ratios = V(S) / level
    best = float(np.max(ratios))
    exceed = int(np.sum(ratios > 1.0))
    d = pts[np.argsort(-ratios[:len(W)])[:starts]]
    cur = step.ratio(d, P, xi_eq)
    alpha = np.full(len(d), 0.05)
    Pinv = np.linalg.inv(P)
    for _ in range(iters):
        g = step.grad(d, P, xi_eq) @ Pinv
        pd = d @ P
        g = g - (np.sum(g * pd, 1) / np.sum(d * pd, 1))[:, None] * d
        gn = np.sqrt(V(g)) + 1e-300
        trial = to_level(d + (alpha * math.sqrt(level) / gn)[:, None] * g)
        new = step.ratio(trial, P, xi_eq)
        better = new > cur
        d = np.where(better[:, None], trial, d)
        cur = np.where(better, new, cur)
        alpha = np.where(better, alpha * 1.5, alpha * 0.3)
    ratios = V(step(xi_eq + d) - xi_eq) / level
    return max(best, float(np.max(ratios))), exceed + int(np.sum(ratios > 1.0))


@pytest.mark.parametrize("name", ["spong", "wheel", "lag_lqr4", "lag_lqr5", "lag_hinf", "spong_clip"])
def test_adversarial_search_finds_no_increase_on_the_accepted_set(loops, certs, steps, name):
    cert = certs(name)
    assert cert is not None and cert.proof.holds
    assert cert.level <= cert.proven_level
    # inside the tolerance band (5 deg), with the sweep's float test's margin
    assert math.sqrt(cert.proven_level * np.linalg.inv(cert.P)[0, 0]) <= math.radians(5.0)
    worst, exceed = adversarial_max(steps(name), cert.P, cert.xi_eq, cert.level)
    assert exceed == 0 and worst <= 1.0, (worst, exceed)


def _sampled_certificate(step, A_d, xi_eq, dt, tolerance_deg, directions=2048,
                         shells=(1.0, 0.7, 0.4, 0.15, 0.02), seed=0):
    """The package's former certificate: identity-Q P, the ratio checked on samples, halved."""
    n = A_d.shape[0]
    P = scipy.linalg.solve_discrete_lyapunov(A_d.T, dt * np.eye(n))
    P = 0.5 * (P + P.T)
    lmax = np.linalg.eigvalsh(P).max()
    level = math.radians(tolerance_deg) ** 2 / np.linalg.inv(P)[0, 0]
    rng = np.random.default_rng(seed)
    w = rng.standard_normal((directions, n))
    w /= np.sqrt(np.einsum("bi,ij,bj->b", w, P, w))[:, None]
    e0 = np.linalg.solve(P, np.eye(n)[0])
    w = np.concatenate([w, (e0 / math.sqrt(e0 @ P @ e0))[None], -(e0 / math.sqrt(e0 @ P @ e0))[None]])
    for _ in range(40):
        d = np.concatenate([w * math.sqrt(level * s) for s in shells])
        s = step(xi_eq + d) - xi_eq
        ratio = np.einsum("bi,ij,bj->b", s, P, s) / np.einsum("bi,ij,bj->b", d, P, d)
        if np.all(ratio <= 1.0 - 0.5 * dt / lmax):
            return P, 0.5 * level
        level *= 0.5
    raise AssertionError("no sampled level")


def test_the_sampled_level_is_unsound_on_the_hinf_loop_and_the_proof_rejects_it(loops, steps):
    # the issue: on the 45-deg lag plant with the H-infinity controller the sampled level's
    # boundary holds states whose step increases V beyond the level
    plant, c, x_eq, dt = loop = loops("lag_hinf")
    xi = _xi_eq(c, x_eq)
    step = steps("lag_hinf")
    program = _program(loop)
    A_d = proof.enclose_step(program, xi, np.eye(len(xi)), 0.0, order=1).A
    P_old, level_old = _sampled_certificate(step, A_d, xi, dt, 5.0)
    worst, exceed = adversarial_max(step, P_old, xi, level_old)
    assert worst > 1.0 and exceed > 0
    frame = proof.ellipsoid_frame(P_old)
    res = proof.prove_level(program, P_old, xi, frame, level_old, q1_star=float(xi[0]), tolerance=math.radians(5))
    assert not res.holds


@pytest.mark.parametrize("name", ["spong", "lag_hinf"])
def test_a_too_large_level_is_rejected(loops, certs, name):
    plant, c, x_eq, dt = loop = loops(name)
    cert = certs(name)
    program = _program(loop)
    frame = proof.ellipsoid_frame(cert.P)
    tol = math.radians(5.0)
    q1 = float(cert.xi_eq[0])
    ok = proof.prove_level(program, cert.P, cert.xi_eq, frame, cert.proven_level, q1_star=q1, tolerance=tol)
    assert ok.holds
    for factor in (2.0, 10.0):
        res = proof.prove_level(program, cert.P, cert.xi_eq, frame, factor * cert.proven_level, q1_star=q1,
                                tolerance=tol)
        assert not res.holds and res.reason
    # beyond the tolerance band whatever the dynamics
    band = 1.01 * tol**2 / np.linalg.inv(cert.P)[0, 0]
    assert proof.prove_level(program, cert.P, cert.xi_eq, frame, band, q1_star=q1,
                             tolerance=tol).reason == "outside the tolerance band"


# ------------------------------------------------------------------------------ certify


def test_measured_wrapper_and_torque_clip(loops, certs):
    measured, plain = certs("lag_lqr5_measured"), certs("lag_lqr5")
    assert measured is not None and measured.level == plain.level
    # the clip (1 N m, far below the gains' torques over the band) only holds where it is
    # inactive: the proven set's largest |u| stays below the limit
    cert = certs("spong_clip")
    plant, c, _, _ = loops("spong_clip")
    K = np.asarray(c.K)
    assert math.sqrt(cert.proven_level * K @ np.linalg.solve(cert.P, K)) <= float(plant.limit)


def test_no_certificate_for_a_neutral_mode_and_for_float32():
    plant, c, x_eq, dt = _from_config("robot_q45_lqr5_pneumatic")  # conserved air mass
    assert certify(plant, c, x_eq, dt=dt, tolerance_deg=5.0, directions=0) is None
    code = (
        "import jax, jax.numpy as jnp\n"
        "from jaxacrobot import model\n"
        "from jaxacrobot.control.controllers import StateFeedback\n"
        "from jaxacrobot.roa import certify\n"
        "assert not jax.config.jax_enable_x64\n"
        "p = model.spong(); x, u = model.upright(p)\n"
        "c = StateFeedback(jnp.asarray([-242.52, -96.33, -104.59, -49.05]), x, u)\n"
        "assert certify(model.TorquePlant(p), c, x, dt=0.0005, tolerance_deg=5.0) is None\n"
    )
    run_float32(code)


def test_the_screen_withdraws_a_wrong_proof(loops, monkeypatch):
    # a proof claiming far too much (here: a forged one) fails the screen of the compiled step
    plant, c, x_eq, dt = loops("spong")
    real = certificate_module._search

    def forged(program, P, xi_eq, frame, c_band, q1_star, tol, max_proofs, bracket=1.3):
        best, failed = real(program, P, xi_eq, frame, c_band, q1_star, tol, max_proofs, bracket)
        return best._replace(level=1e3 * best.level), failed

    monkeypatch.setattr(certificate_module, "_search", forged)
    with pytest.warns(RuntimeWarning, match="screen"):
        assert certify(plant, c, x_eq, dt=dt, tolerance_deg=5.0, directions=64) is None


def test_the_screen_passes_and_counts_its_samples(loops):
    plant, c, x_eq, dt = loops("spong")
    cert = certify(plant, c, x_eq, dt=dt, tolerance_deg=5.0, directions=64, shells=(1.0, 0.5))
    assert cert is not None and cert.samples == 2 * (64 + 2)


def test_certify_names_bad_arguments(loops):
    plant, c, x_eq, dt = loops("spong")
    for kwargs, name in (({"dt": 0.0}, "dt"), ({"tolerance_deg": -1.0}, "tolerance_deg"),
                         ({"directions": -1}, "directions"), ({"decay": 1.0}, "decay"),
                         ({"max_proofs": 0}, "max_proofs"), ({"xi_eq": np.zeros(3)}, "xi_eq"),
                         ({"shells": (0.0,)}, "shells")):
        args = {"dt": dt, "tolerance_deg": 5.0, **kwargs}
        with pytest.raises(ValueError, match=f"^{name}"):
            certify(plant, c, x_eq, **args)


def test_hinf_map_with_the_proven_certificate_equals_the_full_horizon(loops, certs):
    plant, c, x_eq, dt = loops("lag_hinf")
    cert = certs("lag_hinf")
    g = make_grid(x_eq, GridSpec((-20, 20, 5), (-20, 20, 10)))
    crit = Criteria(6.0, 5.0, 720.0)
    full = sweep(plant, c, g.x0, dt=dt, criteria=crit)
    early = sweep(plant, c, g.x0, dt=dt, criteria=crit, certificate=cert)
    np.testing.assert_array_equal(early.converged, full.converged)
    np.testing.assert_array_equal(early.diverged, full.diverged)
    assert early.certified.sum() > 0


def test_a_kept_certificate_is_the_computed_one_and_other_inputs_miss(tmp_path, monkeypatch):
    """drivers.memo: the CLI's result cache returns what the computation returns, field by field,
    and a changed input or source file is another entry."""
    import dataclasses

    from jaxacrobot.drivers import memo
    from jaxacrobot.drivers import roa as roa_driver

    monkeypatch.setenv("JAXACROBOT_CACHE_DIR", str(tmp_path))
    spec = load_toml(RoaSpec, paper_configs_dir() / "fig3_wheel_r0.625.toml")
    s = setup(spec)
    fresh = roa_driver.reference(spec, s)  # memo off: computed
    monkeypatch.setattr(memo, "_ON", [True])
    first = roa_driver.reference(spec, s)  # computed and kept
    calls = []
    monkeypatch.setattr(roa_driver, "certify", lambda *a, **k: calls.append("certify"))
    monkeypatch.setattr(roa_driver, "rest_point", lambda *a, **k: calls.append("rest"))
    kept = roa_driver.reference(spec, s)  # loaded
    assert calls == []
    for got in (first, kept):
        # every leaf of the certificate (its proof too), bit for bit
        want, tree = jax.tree.flatten(fresh.certificate)
        have, tree_got = jax.tree.flatten(got.certificate)
        assert tree_got == tree and len(have) == len(want)
        for a, b in zip(want, have):
            a, b = np.asarray(a), np.asarray(b)
            assert a.dtype == b.dtype and a.shape == b.shape
            assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f")
        assert got.rest == fresh.rest and got.use_rest == fresh.use_rest and got.q1_star == fresh.q1_star
    other = dataclasses.replace(spec, criteria=dataclasses.replace(spec.criteria, tolerance_deg=4.0))
    roa_driver.reference(other, s)  # another tolerance: the rest point kept, the certificate not
    assert calls == ["certify"]
    monkeypatch.setattr(memo, "source_hash", lambda: "edited")
    calls.clear()
    roa_driver.reference(spec, s)  # the same inputs under other source files: computed again
    assert calls == ["rest", "certify"]


def test_the_result_cache_keeps_its_most_recently_used_entries(tmp_path, monkeypatch):
    """drivers.memo is bounded: beyond MAX_ENTRIES a write removes the least recently used entry,
    and a hit counts as a use."""
    import time

    from jaxacrobot.drivers import memo

    monkeypatch.setenv("JAXACROBOT_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(memo, "_ON", [True])
    monkeypatch.setattr(memo, "MAX_ENTRIES", 3)
    calls = []

    def get(i):
        time.sleep(0.02)  # distinct modification times
        return memo.cached("probe", (np.float64(i),), lambda: calls.append(i) or 10 * i)

    assert [get(i) for i in (0, 1, 2)] == [0, 10, 20] and calls == [0, 1, 2]
    assert get(0) == 0 and calls == [0, 1, 2]  # a hit: entry 0 is now the most recently used
    assert get(3) == 30  # a fourth entry: the least recently used one (1) goes
    assert len(list((tmp_path / "results" / "probe").glob("*.pkl"))) == 3
    assert [get(i) for i in (0, 2, 3)] == [0, 20, 30] and calls == [0, 1, 2, 3]
    assert get(1) == 10 and calls == [0, 1, 2, 3, 1]  # computed again
