"""The proven basin beyond the tolerance band (jaxacrobot.roa.basin, docs/certificate.md).

* The batched enclosure (``proof.enclose_steps``) is the one-lane enclosure, bit for bit.
* The pieces' bound on ``V(S(x)) - V(x)`` against the compiled step itself on dense samples of
  each ball (and of the part with ``V >= inner``): never below a sampled value, and no loose box.
* The ball maximum of a quadratic (the S-lemma bound) against the exact maximum (the
  trust-region secular equation in long double); the interval Cholesky against eigenvalues.
* The pieces cover the shell: random states of the shell all lie in some piece.
* Spong's loop: a proven level above the certificate's; every state sampled on the proven
  set's boundary converges in full-horizon runs (no certificate), and steps fit the horizon.

References: the compiled sweep step (``roa.sweep.step_batch``), numpy eigen-decompositions,
long-double arithmetic.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxacrobot.roa import Criteria, basin, proof, sweep
from jaxacrobot.roa import interval as iv
from jaxacrobot.roa.interval import Iv
from jaxacrobot.roa.sweep import step_batch

from helpers import spong_certified

DT = 5e-4


@pytest.fixture(scope="module")
def spong():
    plant, c, x_eq, cert = spong_certified(DT)
    return plant, c, x_eq, cert, proof.ellipsoid_frame(cert.P)


@jax.jit
def _raw(plant, controller, xi, dt):
    comps = tuple(xi[:, i] for i in range(xi.shape[1]))
    return jnp.stack(step_batch(plant, controller, comps, dt), axis=1)


def _step(plant, c, xi):
    return np.asarray(_raw(plant, c, jnp.asarray(xi), jnp.asarray(DT, dtype=jnp.float64)))


def test_batched_enclosure_is_the_one_lane_enclosure(spong):
    plant, c, _, cert, frame = spong
    lanes = 7
    prog1 = proof.step_program(plant, c, DT)
    progL = proof.step_program(plant, c, DT, lanes=lanes)
    rng = np.random.default_rng(0)
    X0 = cert.xi_eq + (0.3 * rng.standard_normal((lanes, 4))) @ frame.T.T
    enc = proof.enclose_steps(progL, X0, frame.T, 0.02)
    for b in range(lanes):
        one = proof.enclose_step(prog1, X0[b], frame.T, 0.02)
        for name in ("c", "A", "H", "C", "E", "lo", "hi"):
            np.testing.assert_array_equal(getattr(enc, name)[b], getattr(one, name), err_msg=name)
    with pytest.raises(ValueError, match="centers"):
        proof.enclose_steps(progL, X0[:3], frame.T, 0.02)
    with pytest.raises(ValueError, match="lanes"):
        proof.step_program(plant, c, DT, lanes=0)


def _ball_samples(rng, n, r, count):
    y = rng.standard_normal((count, n))
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    y *= r * rng.uniform(0, 1, (count, 1)) ** (1.0 / n)
    y[: count // 4] *= r / np.linalg.norm(y[: count // 4], axis=1, keepdims=True)  # on the sphere
    return y


@pytest.mark.parametrize("radius,inner_share", [(0.6, 0.0), (0.35, 0.9)])
def test_piece_bounds_hold_on_dense_samples_of_the_compiled_step(spong, radius, inner_share):
    plant, c, _, cert, frame = spong
    lanes = 11
    prog = proof.step_program(plant, c, DT, lanes=lanes)
    rng = np.random.default_rng(1)
    u = rng.standard_normal((lanes, 4))
    yc = radius * u / np.linalg.norm(u, axis=1, keepdims=True)
    x0 = cert.xi_eq + yc @ frame.T.T
    r = 0.04 * radius / 0.35
    enc = proof.enclose_steps(prog, x0, frame.T, r)
    P = cert.P
    V = lambda d: np.einsum("bi,ij,bj->b", d, P, d)
    inner = inner_share * float(np.min(V(x0 - cert.xi_eq)))
    bound = basin.piece_decrease(enc, P, cert.xi_eq, frame, x0, r, inner)
    assert np.all(np.isfinite(bound))
    for b in range(lanes):
        states = x0[b] + _ball_samples(rng, 4, r, 4000) @ frame.T.T
        d = states - cert.xi_eq
        keep = V(d) >= inner
        s = _step(plant, c, states[keep]) - cert.xi_eq
        change = V(s) - V(d[keep])
        # the float evaluation of V (4 states, terms up to 1e4): 1e-12 of V is far above it
        assert np.max(change) <= bound[b] + 1e-12 * np.max(V(d)), b
        # and no loose box: within a quarter of the decrease at the ball's centre
        centre = float(V(x0[b:b + 1] - cert.xi_eq)[0])
        assert bound[b] - np.max(change) <= 0.25 * cert.proof.mu * centre + 1e-300, b


def test_ball_maximum_against_the_secular_equation():
    rng = np.random.default_rng(2)
    L, n, r = 64, 4, 0.7
    A = rng.standard_normal((L, n, n))
    M = -(A @ np.swapaxes(A, -1, -2)) * rng.uniform(0.01, 1.0, (L, 1, 1))
    M[: L // 4] += 0.3 * np.eye(n)  # some indefinite
    G = rng.standard_normal((L, n))
    F0 = rng.standard_normal(L)
    top = basin._ball_max(iv.point(F0), iv.point(G), iv.point(M), r)
    # exact: the maximum on the sphere or inside, by the secular equation in long double
    Ld = np.longdouble
    for b in range(L):
        w, V = np.linalg.eigh(M[b])
        g = (V.T @ G[b]).astype(Ld)
        w = w.astype(Ld)
        best = -np.inf
        if w.max() < 0:  # interior stationary point
            y = -g / (2 * w)
            if np.sqrt(np.sum(y * y)) <= r:
                best = float(F0[b] + np.sum(g * y) + np.sum(w * y * y))
        lo, hi = max(float(w.max()), 0.0) + 1e-15, float(w.max()) + 10 * (np.abs(g).sum() / r + 1)
        for _ in range(200):  # |y(lam)| = r with y = g / (2 (lam - w))
            mid = Ld(0.5) * (Ld(lo) + Ld(hi))
            y = g / (2 * (mid - w))
            if np.sqrt(np.sum(y * y)) > r:
                lo = mid
            else:
                hi = mid
        y = g / (2 * (Ld(hi) - w))
        best = max(best, float(F0[b] + np.sum(g * y) + np.sum(w * y * y)))
        assert top[b] >= best - 1e-12 * (1 + abs(best)), b
        assert top[b] <= best + 1e-6 * (1 + abs(best)), b


def test_interval_cholesky_decides_definiteness():
    rng = np.random.default_rng(3)
    A = rng.standard_normal((200, 5, 5))
    S = A @ np.swapaxes(A, -1, -2) - rng.uniform(0, 4, (200, 1, 1)) * np.eye(5)
    lam = np.linalg.eigvalsh(S)[:, 0]
    ok = basin._cholesky_pd(iv.point(S))
    assert not np.any(ok & (lam <= 0))  # never claims a matrix with a non-positive eigenvalue
    assert np.all(ok[lam > 1e-6])  # and decides the clear cases
    wide = Iv(S - 1.0, S + 1.0)
    assert not np.any(basin._cholesky_pd(wide) & (lam <= 5.0))  # the interval holds S - I, whose lambda_min < 4


def test_pieces_cover_the_shell():
    n = 4
    rng = np.random.default_rng(4)
    face, sign, wc, h = basin._face_cells(n, 3)
    yc, rad = basin._pieces(face, sign, wc, h, 0.5, 0.6, n)
    u = rng.standard_normal((20_000, n))
    y = u / np.linalg.norm(u, axis=1, keepdims=True) * rng.uniform(0.5, 0.6, (20_000, 1))
    dist = np.linalg.norm(y[:, None, :] - yc[None], axis=-1) / rad[None]
    assert np.all(dist.min(axis=1) <= 1.0)
    # and split cells cover their parents' part
    f2, s2, w2, h2 = basin._split(face[:5], sign[:5], wc[:5], h, n)
    assert len(f2) == 5 * 2 ** (n - 1) and h2 == h / 2
    yc2, rad2 = basin._pieces(f2, s2, w2, h2, 0.5, 0.6, n)
    mine = np.zeros(len(y), bool)
    for k in range(5):  # states whose direction falls in parent k's cone
        ya = y / np.abs(y[:, face[k]])[:, None]
        others = [j for j in range(n) if j != face[k]]
        mine |= (np.sign(y[:, face[k]]) == sign[k]) & np.all(np.abs(ya[:, others] - wc[k]) <= h, axis=1)
    dist2 = np.linalg.norm(y[mine][:, None, :] - yc2[None], axis=-1) / rad2[None]
    assert mine.sum() > 100 and np.all(dist2.min(axis=1) <= 1.0)


@pytest.fixture(scope="module")
def proven(spong):
    plant, c, _, cert, _ = spong
    return basin.prove_basin(plant, c, cert, dt=DT, horizon_s=20.0, limit_deg=90.0, ratio=1.3, max_ratio=2.0)


def test_spong_basin_is_proven_beyond_the_band_and_its_states_converge(spong, proven):
    plant, c, x_eq, cert, frame = spong
    b = proven
    assert b.inner_level == cert.proven_level
    assert b.level >= 1.69 * cert.proven_level - 1e-12  # two layers of 1.3 (max_ratio 2)
    assert b.steps <= b.horizon_steps and len(b.decrease) == len(b.levels) - 1
    assert all(d > 0 for d in b.decrease)
    assert math.degrees(b.q1_extent) > 5.0  # beyond the tolerance band
    # the proven set's boundary, sampled: every run converges (full horizon, no certificate)
    rng = np.random.default_rng(6)
    w = rng.standard_normal((512, 4))
    w /= np.sqrt(np.einsum("bi,ij,bj->b", w, cert.P, w))[:, None]
    xi = cert.xi_eq + w * math.sqrt(b.level) * (1 - 1e-9)
    res = sweep(plant, c, xi, dt=DT, criteria=Criteria(), certificate=None)
    assert np.all(res.converged)


def test_prove_basin_names_bad_arguments(spong):
    plant, c, _, cert, _ = spong
    for kw, name in (({"ratio": 1.0}, "ratio"), ({"share": 0.0}, "share"), ({"per_side": 0}, "per_side"),
                     ({"max_ratio": 1.0}, "max_ratio"), ({"order": 4}, "order"), ({"dt": -1.0}, "dt")):
        args = dict(dt=DT, horizon_s=20.0, limit_deg=90.0)
        args.update(kw)
        with pytest.raises(ValueError, match=name):
            basin.prove_basin(plant, c, cert, **args)
    assert basin.prove_basin(plant, c, None, dt=DT, horizon_s=20.0, limit_deg=90.0) is None
