"""Tests of the Riccati/Lyapunov solvers and LQR against independent references.

References: scipy.linalg.solve_continuous_are / solve_continuous_lyapunov (LAPACK Schur
methods), Spong (1995) published Acrobot gains, central finite differences, residuals.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sla
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from jaxacrobot.control.lqr import LQRResult, lqr
from jaxacrobot.control.riccati import AREResult, care, solve_are, solve_lyapunov


@pytest.fixture(autouse=True, scope="module")
def _x64():
    prev = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", prev)


def _rel(x, ref):
    """Frobenius error relative to the norm of the reference."""
    x, ref = np.asarray(x), np.asarray(ref)
    return np.linalg.norm(x - ref) / np.linalg.norm(ref)


def _random_problem(rng, n, m, shift=0.0):
    """Random LQR data: A = N(0,1)/sqrt(n) + shift*I, Q >= 0.1 I, R >= 0.5 I."""
    A = rng.normal(size=(n, n)) / np.sqrt(n) + shift * np.eye(n)
    B = rng.normal(size=(n, m))
    M = rng.normal(size=(n, n))
    Q = M @ M.T / n + 0.1 * np.eye(n)
    P = rng.normal(size=(m, m))
    R = P @ P.T / m + 0.5 * np.eye(m)
    return A, B, Q, R


def _scipy_lqr(A, B, Q, R):
    S = sla.solve_continuous_are(A, B, Q, R)
    return np.linalg.solve(R, B.T @ S), S


# The 1e-8 comparisons assume a moderately conditioned Riccati equation: both solvers are
# backward stable, so on nearly uncontrollable draws (||S|| up to 1e10 for random 8-state
# single-input systems) they legitimately differ by cond * eps. Draws with ||S||_F > 1e5
# are rejected; below that the observed differences are under 1e-10.
_MAX_NORM_S = 1e5
_RTOL = 1e-8


def _well_conditioned_problem(rng, n, m, shift=0.0, unstable=False, max_norm_s=_MAX_NORM_S):
    for _ in range(200):
        A, B, Q, R = _random_problem(rng, n, m, shift)
        if unstable and np.max(np.linalg.eigvals(A).real) <= 0:
            continue
        K, S = _scipy_lqr(A, B, Q, R)
        if np.linalg.norm(S) <= max_norm_s:
            return (A, B, Q, R), (K, S)
    raise RuntimeError("no well-conditioned draw")


def _spong_upright():
    """Spong (1995) Acrobot linearized at q1 = pi/2, q2 = 0; x = [q1, q2, q1dot, q2dot].

    Closed-form dynamics D(q) qdd + h(q, qd) + phi(q) = [0, tau] with
    phi1 = (m1 lc1 + m2 l1) g cos q1 + m2 lc2 g cos(q1 + q2), phi2 = m2 lc2 g cos(q1 + q2);
    at upright h and its derivatives vanish, so qdd = -D^{-1} dphi/dq dq + D^{-1} [0, 1] tau.
    """
    m1 = m2 = 1.0
    l1, lc1, lc2 = 1.0, 0.5, 1.0
    I1, I2, g = 0.083, 0.33, 9.8
    d11 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2) + I1 + I2
    d12 = m2 * (lc2**2 + l1 * lc2) + I2
    d22 = m2 * lc2**2 + I2
    D = np.array([[d11, d12], [d12, d22]])
    # d phi / d q at q1 = pi/2, q2 = 0 (sin = 1).
    dphi = -g * np.array([[m1 * lc1 + m2 * l1 + m2 * lc2, m2 * lc2], [m2 * lc2, m2 * lc2]])
    A = np.zeros((4, 4))
    A[:2, 2:] = np.eye(2)
    A[2:, :2] = -np.linalg.solve(D, dphi)
    B = np.zeros((4, 1))
    B[2:, 0] = np.linalg.solve(D, [0.0, 1.0])
    return A, B


SPONG_K = np.array([-242.52, -96.33, -104.59, -49.05])  # Spong 1995, Q = I, R = 1


# --- Lyapunov -------------------------------------------------------------------------


@pytest.mark.parametrize("n", [1, 3, 8])
def test_solve_lyapunov_residual_and_scipy(n):
    rng = np.random.default_rng(n)
    A = rng.normal(size=(n, n)) / np.sqrt(n) - 1.5 * np.eye(n)
    C = rng.normal(size=(n, n))  # not symmetric: the solver is general
    X = np.asarray(jax.jit(solve_lyapunov)(A, C))
    res = A.T @ X + X @ A + C
    scale = 2 * np.linalg.norm(A) * np.linalg.norm(X) + np.linalg.norm(C)
    assert np.linalg.norm(res) <= 1e-12 * scale
    # scipy solves a X + X a^H = q; ours is A^T X + X A = -C.
    ref = sla.solve_continuous_lyapunov(A.T, -C)
    assert _rel(X, ref) <= 1e-12


# --- CARE / LQR against scipy ---------------------------------------------------------


# Every n in 1..8 and every m in 1..3, each m at least twice. Each shape costs one compile
# (1-2 s on CPU), so not all 24 combinations; the hypothesis test draws new data for the
# same shapes, and the other tests reuse them.
SHAPES = [(1, 1), (2, 2), (3, 2), (4, 1), (5, 3), (6, 1), (7, 2), (8, 3)]


@pytest.mark.parametrize(("n", "m"), SHAPES)
def test_lqr_matches_scipy(n, m):
    rng = np.random.default_rng(100 * n + m)
    # A stable-ish, a mixed and an open-loop unstable draw per shape.
    for shift, unstable in ((-1.0, False), (0.0, False), (0.5, True)):
        (A, B, Q, R), (K_ref, S_ref) = _well_conditioned_problem(rng, n, m, shift, unstable)
        res = lqr(A, B, Q, R)
        assert isinstance(res, LQRResult)
        assert res.K.shape == (m, n) and res.S.shape == (n, n) and res.poles.shape == (n,)
        assert bool(res.ok)
        assert _rel(res.K, K_ref) <= _RTOL
        assert _rel(res.S, S_ref) <= _RTOL
        np.testing.assert_allclose(
            np.sort_complex(np.asarray(res.poles)),
            np.sort_complex(np.linalg.eigvals(A - B @ K_ref)),
            rtol=1e-6,
            atol=1e-8,
        )
        assert np.max(np.asarray(res.poles).real) < 0


@settings(
    max_examples=25,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
@given(
    seed=st.integers(0, 2**32 - 1),
    shape=st.sampled_from(SHAPES),
    shift=st.floats(-1.0, 0.5),
)
def test_lqr_matches_scipy_hypothesis(seed, shape, shift):
    n, m = shape
    rng = np.random.default_rng(seed)
    A, B, Q, R = _random_problem(rng, n, m, shift)
    K_ref, S_ref = _scipy_lqr(A, B, Q, R)
    assume(np.linalg.norm(S_ref) <= _MAX_NORM_S)
    res = lqr(A, B, Q, R)
    assert bool(res.ok)
    assert _rel(res.K, K_ref) <= _RTOL
    assert _rel(res.S, S_ref) <= _RTOL


def test_care_matches_scipy_and_residual():
    rng = np.random.default_rng(7)
    (A, B, Q, R), (_, S_ref) = _well_conditioned_problem(rng, 4, 2, shift=0.5)
    res = care(A, B, Q, R)
    assert isinstance(res, AREResult)
    assert bool(res.ok)
    assert float(res.residual) <= 1e-14
    assert _rel(res.X, S_ref) <= _RTOL
    np.testing.assert_allclose(res.X, np.asarray(res.X).T, rtol=0, atol=0)


def test_spong_upright_gains():
    A, B = _spong_upright()
    res = lqr(A, B, np.eye(4), 1.0)
    K = np.asarray(res.K)[0]
    # Published gains are ~1.6% off an exact solve (docs/conventions.md); 2% of the largest entry.
    assert np.max(np.abs(K - SPONG_K)) <= 0.02 * np.max(np.abs(SPONG_K))
    K_ref, S_ref = _scipy_lqr(A, B, np.eye(4), np.eye(1))
    assert _rel(res.K, K_ref) <= _RTOL
    assert _rel(res.S, S_ref) <= _RTOL
    np.testing.assert_allclose(K, [-246.5, -98.7, -106.5, -50.1], atol=0.1)


@pytest.mark.parametrize(
    "scales", [(1e-3, 1e-3, 1e2, 1e2), (1e3, 1.0, 1e-3, 1.0), (1e-4, 1e4, 1e-2, 1e3)]
)
def test_change_of_units_is_exact(scales):
    """x = T z (e.g. rad -> mrad): S_z = T^T S T, K_z = K T. Exercises the balancing."""
    A, B = _spong_upright()
    K_ref, S_ref = _scipy_lqr(A, B, np.eye(4), np.eye(1))
    T = np.diag(scales)
    Ti = np.linalg.inv(T)
    res = care(Ti @ A @ T, Ti @ B, T.T @ T, np.eye(1))
    assert bool(res.ok)
    S = Ti.T @ np.asarray(res.X) @ Ti
    assert _rel(S, S_ref) <= 1e-10
    assert _rel(B.T @ S, K_ref) <= 1e-10


# --- indefinite G (H-infinity type) --------------------------------------------------


@functools.lru_cache(maxsize=None)
def _hinf_problem():
    """x' = A x + B1 w + B2 u, Q = C^T C; G = B2 B2^T - B1 B1^T / gamma^2 (indefinite)."""
    rng = np.random.default_rng(11)
    n = 4
    A = rng.normal(size=(n, n)) / np.sqrt(n) + 0.3 * np.eye(n)
    B1 = rng.normal(size=(n, 2))
    B2 = rng.normal(size=(n, 1))
    Q = np.eye(n)

    def solvable(gamma):
        R = np.diag([-(gamma**2), -(gamma**2), 1.0])
        try:
            X = sla.solve_continuous_are(A, np.hstack([B1, B2]), Q, R)
        except (np.linalg.LinAlgError, ValueError):
            return False
        G = B2 @ B2.T - B1 @ B1.T / gamma**2
        return (
            np.all(np.isfinite(X))
            and np.min(np.linalg.eigvalsh(X)) > 0
            and np.max(np.linalg.eigvals(A - G @ X).real) < 0
        )

    lo, hi = 1e-2, 1e3  # bisection for the optimal gamma of full-information control
    assert solvable(hi) and not solvable(lo)
    for _ in range(40):
        mid = np.sqrt(lo * hi)
        lo, hi = (lo, mid) if solvable(mid) else (mid, hi)
    gamma = 2.0 * hi  # comfortably above optimal
    return A, B1, B2, Q, gamma


def test_indefinite_G_matches_scipy():
    A, B1, B2, Q, gamma = _hinf_problem()
    G = B2 @ B2.T - B1 @ B1.T / gamma**2
    eig_G = np.linalg.eigvalsh(G)
    assert eig_G.min() < -1e-6 and eig_G.max() > 1e-6  # truly indefinite
    R = np.diag([-(gamma**2), -(gamma**2), 1.0])
    X_ref = sla.solve_continuous_are(A, np.hstack([B1, B2]), Q, R)
    res = solve_are(A, G, Q)
    assert bool(res.ok)
    assert _rel(res.X, X_ref) <= _RTOL
    assert np.max(np.linalg.eigvals(A - G @ np.asarray(res.X)).real) < 0
    # Same through care() with the indefinite R.
    assert _rel(care(A, np.hstack([B1, B2]), Q, R).X, X_ref) <= _RTOL


def test_indefinite_G_below_optimal_gamma():
    A, B1, B2, Q, gamma = _hinf_problem()
    gamma_opt = gamma / 2.0

    def G_of(g):
        return B2 @ B2.T - B1 @ B1.T / g**2

    # Just below optimal, X >= 0 is lost but a stabilizing (indefinite) solution exists:
    # it must be found and match scipy.
    g = 0.5 * gamma_opt
    R = np.diag([-(g**2), -(g**2), 1.0])
    X_ref = sla.solve_continuous_are(A, np.hstack([B1, B2]), Q, R)
    assert np.linalg.eigvalsh(X_ref).min() < 0
    res = solve_are(A, G_of(g), Q)
    assert bool(res.ok)
    assert _rel(res.X, X_ref) <= _RTOL
    # Far below, the Hamiltonian has imaginary-axis eigenvalues: no stabilizing solution.
    g = 0.1 * gamma_opt
    H = np.block([[A, -G_of(g)], [-Q, -A.T]])
    assert np.min(np.abs(np.linalg.eigvals(H).real)) < 1e-8
    res = solve_are(A, G_of(g), Q)
    assert not bool(res.ok)
    assert np.all(np.isnan(np.asarray(res.X)))


# --- gradients ----------------------------------------------------------------------


def _fd_problem():
    rng = np.random.default_rng(3)
    (A, B, Q, R), _ = _well_conditioned_problem(rng, 3, 2, shift=0.5, unstable=True)
    return A, B, Q, R


_WK = np.random.default_rng(4).normal(size=(2, 3))
_WS = np.random.default_rng(5).normal(size=(3, 3))


def _objective(A, B, Q, R):
    """A scalar function of both K and S."""
    r = lqr(A, B, Q, R)
    return jnp.sum(_WK * r.K) + jnp.sum(_WS * r.S)


_grad_objective = jax.jit(jax.grad(_objective, argnums=(0, 1, 2, 3)))


def _sym_dir(rng, k):
    V = rng.normal(size=(k, k))
    return V + V.T


def test_gradients_match_finite_differences():
    args = _fd_problem()
    rng = np.random.default_rng(0)
    grads = _grad_objective(*args)
    jf = jax.jit(jax.jacfwd(lambda *a: lqr(*a).K, argnums=(0, 1, 2, 3)))(*args)
    h = 1e-6
    for i, arg in enumerate(args):
        # Q and R must stay symmetric (lqr validates concrete inputs): symmetric directions.
        V = _sym_dir(rng, arg.shape[0]) if i >= 2 else rng.normal(size=arg.shape)
        V = V / np.linalg.norm(V)

        def at(s):
            return [a + s * h * V if j == i else a for j, a in enumerate(args)]

        # Reverse mode (jax.grad) on a scalar function of K and S.
        fd = (float(_objective(*at(1))) - float(_objective(*at(-1)))) / (2 * h)
        ad = float(np.sum(np.asarray(grads[i]) * V))
        assert abs(ad - fd) <= 1e-5 * abs(fd), (i, ad, fd)
        # Forward mode (jax.jacfwd) on the full Jacobian of K.
        assert jf[i].shape == (2, 3) + arg.shape
        fd_K = (np.asarray(lqr(*at(1)).K) - np.asarray(lqr(*at(-1)).K)) / (2 * h)
        assert _rel(np.tensordot(np.asarray(jf[i]), V, axes=V.ndim), fd_K) <= 1e-5, i


def test_solve_are_gradient_indefinite_G():
    A, B1, B2, Q, gamma = _hinf_problem()
    G = B2 @ B2.T - B1 @ B1.T / gamma**2
    rng = np.random.default_rng(5)
    W = rng.normal(size=A.shape)
    dA = rng.normal(size=A.shape)

    def f(A):
        return jnp.sum(W * solve_are(A, G, Q).X)

    h = 1e-6
    fd = (float(f(A + h * dA)) - float(f(A - h * dA))) / (2 * h)
    ad = float(np.sum(np.asarray(jax.jit(jax.grad(f))(A)) * dA))
    assert abs(ad - fd) <= 1e-5 * abs(fd)


# --- batching -----------------------------------------------------------------------


def test_vmap_matches_loop_and_flags_per_sample():
    rng = np.random.default_rng(2024)
    # Tighter conditioning than elsewhere: batched and single kernels round differently.
    problems = [_well_conditioned_problem(rng, 4, 1, 0.5, max_norm_s=1e3)[0] for _ in range(63)]
    bad = 17
    problems.insert(bad, _unstabilizable())
    A, B, Q, R = (np.stack(x) for x in zip(*problems))
    batched = jax.jit(jax.vmap(lqr))(A, B, Q, R)
    assert batched.K.shape == (len(problems), 1, 4)
    assert np.asarray(batched.ok).sum() == len(problems) - 1 and not bool(batched.ok[bad])
    assert np.all(np.isnan(np.asarray(batched.K[bad])))
    for i, p in enumerate(problems):
        if i == bad:
            continue
        single = lqr(*p)
        assert _rel(batched.K[i], single.K) <= 1e-12
        assert _rel(batched.S[i], single.S) <= 1e-12


def test_vmap_grad_batch():
    rng = np.random.default_rng(9)
    problems = [_fd_problem()]
    problems += [_well_conditioned_problem(rng, 3, 2, shift=0.5)[0] for _ in range(3)]
    batch = [np.stack(x) for x in zip(*problems)]
    g = jax.jit(jax.vmap(_grad_objective))(*batch)
    for i, p in enumerate(problems):
        for gb, gi in zip(g, _grad_objective(*p)):
            assert _rel(gb[i], gi) <= 1e-10


# --- failures -----------------------------------------------------------------------


def _unstabilizable():
    # The unstable mode x1 (eigenvalue +1) is not reachable from B.
    A = np.diag([1.0, -1.0, -2.0, -3.0])
    B = np.array([[0.0], [1.0], [1.0], [1.0]])
    return A, B, np.eye(4), np.eye(1)


def test_unstabilizable_raises_outside_jit():
    with pytest.raises(ValueError, match=r"\(A, B\) is not stabilizable"):
        lqr(*_unstabilizable())


def test_unstabilizable_under_jit_is_flagged():
    res = jax.jit(lqr)(*_unstabilizable())
    assert not bool(res.ok)
    assert np.all(np.isnan(np.asarray(res.K)))
    assert np.all(np.isnan(np.asarray(res.S)))
    assert np.all(np.isnan(np.asarray(res.poles)))


def test_solve_are_never_raises_on_values():
    A, B, Q, _ = _unstabilizable()
    res = solve_are(A, B @ B.T, Q)  # concrete, but the low-level solver only flags
    assert not bool(res.ok)
    assert np.all(np.isnan(np.asarray(res.X)))


def test_scalar_R_for_single_input():
    A, B = _spong_upright()
    np.testing.assert_array_equal(lqr(A, B, np.eye(4), 1.0).K, lqr(A, B, np.eye(4), np.eye(1)).K)


_A = np.array([[0.0, 1.0], [2.0, 0.0]])
_B = np.array([[0.0], [1.0]])
_Q = np.eye(2)
_R = np.eye(1)


@pytest.mark.parametrize(
    ("args", "name"),
    [
        ((np.ones((2, 3)), _B, _Q, _R), "A"),
        ((np.ones(2), _B, _Q, _R), "A"),
        ((_A, np.ones((3, 1)), _Q, _R), "B"),
        ((_A, np.ones(2), _Q, _R), "B"),
        ((_A, _B, np.eye(3), _R), "Q"),
        ((_A, _B, np.ones(2), _R), "Q"),
        ((_A, _B, _Q, np.eye(2)), "R"),
        ((_A, np.ones((2, 2)), _Q, 1.0), "R"),
        ((_A, _B, _Q, np.ones(1)), "R"),
        ((np.array([[0.0, np.nan], [2.0, 0.0]]), _B, _Q, _R), "A"),
        ((_A, np.array([[0.0], [np.inf]]), _Q, _R), "B"),
        ((_A, _B, np.array([[1.0, 0.5], [0.0, 1.0]]), _R), "Q"),
        ((_A, _B, np.diag([1.0, -1.0]), _R), "Q"),
        ((_A, _B, _Q, -1.0), "R"),
        ((_A, _B, _Q, 0.0), "R"),
        ((_A, np.ones((2, 2)), _Q, np.array([[1.0, 0.3], [0.0, 1.0]])), "R"),
        ((_A, _B, _Q, np.array([[np.nan]])), "R"),
    ],
)
def test_bad_inputs_raise_naming_argument(args, name):
    with pytest.raises(ValueError, match=rf"^{name} "):
        lqr(*args)
