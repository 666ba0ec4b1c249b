"""The refinement's constrained ascent direction: the projection onto the cone of the active
constraints' gradients against its optimality conditions and a brute-force search."""

import numpy as np
import pytest

from jaxacrobot.tune.refine import MarginJacobian, constrained_direction


def _mj(g, dg):
    g, dg = np.asarray(g, dtype=float), np.asarray(dg, dtype=float)
    d = dg.shape[1]
    return MarginJacobian(np.zeros(1), np.zeros((1, d)), np.zeros(1, dtype=bool), True, g, dg)


def test_nothing_active_leaves_the_direction():
    u = np.array([0.6, 0.8, 0.0])
    for g in ([-0.5, -0.2], [-0.11, -3.0]):  # inactive (below -0.1) whatever their gradients
        np.testing.assert_array_equal(constrained_direction(u, _mj(g, [[1, 0, 0], [0, 1, 0]]), np.ones(3)), u)
    # active but not climbed along u
    np.testing.assert_array_equal(constrained_direction(u, _mj([0.0], [[-1.0, 0, 0]]), np.ones(3)), u)
    # no constraints at all
    np.testing.assert_array_equal(constrained_direction(u, _mj(np.zeros(0), np.zeros((0, 3))), np.ones(3)), u)


def test_one_active_constraint_removes_its_component():
    u = np.array([0.6, 0.8, 0.0])
    v = constrained_direction(u, _mj([-0.05], [[0.0, 2.0, 0.0]]), np.ones(3))
    np.testing.assert_allclose(v, [1.0, 0.0, 0.0], atol=1e-12)
    # in box units: the gradient in theta times the box width
    v = constrained_direction(u, _mj([0.0], [[1.0, 1.0, 0.0]]), np.array([1.0, 3.0, 1.0]))
    n = np.array([1.0, 3.0, 0.0]) / np.sqrt(10.0)
    assert abs(v @ n) < 1e-12 and abs(np.linalg.norm(v) - 1.0) < 1e-12


@pytest.mark.parametrize("seed", range(8))
def test_the_projection_is_the_nearest_direction_no_active_gradient_climbs(seed):
    rng = np.random.default_rng(seed)
    d, k = 5, 3
    dg = rng.standard_normal((k, d))
    u = rng.standard_normal(d)
    u /= np.linalg.norm(u)
    g = np.array([0.0, -0.05, 0.2])
    v = constrained_direction(u, _mj(g, dg), np.ones(d))
    n = dg / np.linalg.norm(dg, axis=1)[:, None]
    assert abs(np.linalg.norm(v) - 1.0) < 1e-12
    if np.all(n @ u <= 0):
        np.testing.assert_array_equal(v, u)
        return
    assert np.all(n @ v <= 1e-9)
    # the unnormalized projection p is the cone point nearest u: no random point of the cone
    # (rejection sampling), scaled to its best length, comes closer
    p = v * (v @ u)  # p is along v, and u - p is orthogonal to p (Moreau)
    best = np.linalg.norm(u - p)
    for _ in range(4000):
        w = rng.standard_normal(d)
        if np.all(n @ w <= 0):
            t = max(0.0, w @ u) / max(w @ w, 1e-300)
            assert np.linalg.norm(u - t * w) >= best - 1e-9
