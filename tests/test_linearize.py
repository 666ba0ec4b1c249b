"""Autodiff linearization against central differences; the paper's LQR facts."""

import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import jaxacrobot.model as model
from jaxacrobot.control import linearize, lqr

SPONG_K = np.array([-242.52, -96.33, -104.59, -49.05])  # Spong 1995, as printed


def _fd_jacobians(p, x, u, h=1e-6):
    f = lambda xx, uu: np.asarray(model.dynamics(p, jnp.asarray(xx), uu))
    A = np.column_stack([(f(x + h * e, u) - f(x - h * e, u)) / (2 * h) for e in np.eye(4)])
    B = ((f(x, u + h) - f(x, u - h)) / (2 * h))[:, None]
    return A, B


@pytest.mark.parametrize("r", [0.0, 0.625, 0.75])
def test_linearize_matches_central_differences(r):
    p = model.wheeled(r, b1=0.02, b2=0.03)
    rng = np.random.default_rng(0)
    for x in (np.array(model.upright(p)[0]), rng.uniform(-2, 2, 4)):
        A, B = linearize(model.TorquePlant(p), x, 0.3)
        A_fd, B_fd = _fd_jacobians(p, x, 0.3)
        assert A.shape == (4, 4) and B.shape == (4, 1)
        np.testing.assert_allclose(A, A_fd, rtol=1e-7, atol=1e-7)
        np.testing.assert_allclose(B, B_fd, rtol=1e-7, atol=1e-7)


def test_spong_upright_lqr_within_2_percent_of_published():
    p = model.spong()
    A, B = linearize(model.TorquePlant(p), *model.upright(p))
    K = np.asarray(lqr(A, B, jnp.eye(4), jnp.eye(1)).K)[0]
    S_ref = scipy.linalg.solve_continuous_are(np.asarray(A), np.asarray(B), np.eye(4), np.eye(1))
    np.testing.assert_allclose(K, (np.asarray(B).T @ S_ref)[0], rtol=1e-8)
    # docs/conventions.md: ~1.6 % from the printed gains against the largest entry
    assert np.max(np.abs(K - SPONG_K)) / np.max(np.abs(SPONG_K)) < 0.02


def test_wheeled_gain_falls_with_radius():
    # Paper Sec. II: at constant Q, R the gain decreases as r grows (here 0.5 -> 0.75 m)
    radii = np.linspace(0.5, 0.75, 6)
    norms = []
    for r in radii:
        p = model.wheeled(float(r))
        A, B = linearize(model.TorquePlant(p), *model.upright(p))
        K = np.asarray(lqr(A, B, jnp.eye(4), jnp.eye(1)).K)[0]
        assert np.all(K > 0)  # same sign pattern as the paper's wheeled gains
        norms.append(np.abs(K))
    norms = np.array(norms)
    assert np.all(np.diff(norms, axis=0) < 0), norms  # every entry falls
