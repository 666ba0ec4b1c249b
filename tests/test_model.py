"""The closed-form mechanics against references that do not share its derivation.

References: (1) an independent Lagrangian built here from the positions of the
centres of mass, differentiated by autodiff (mass matrix = Hessian of T in the
velocities; Euler-Lagrange equations by jax.jacfwd); (2) Spong's published
closed form (Spong 1995, eqs. for d11, d12, d22, h1, h2, phi1, phi2);
(3) energy conservation and the energy-rate identity.
"""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxacrobot.model as model
from jaxacrobot.sim import rollout


def _reference_positions(p, q):
    """Centres of mass from the geometry alone (wheel rolls: centre x = -r (q1 - pi/2))."""
    q1, q2 = q[0], q[1]
    centre = jnp.stack([-p.r * (q1 - math.pi / 2), p.r + 0.0 * q1])
    joint2 = centre + (p.l1 - p.r) * jnp.stack([jnp.cos(q1), jnp.sin(q1)])
    # paper Sec. IV: link-1 centre of mass at (l1 - lc1) from joint 2, at angle alpha1
    com1 = joint2 - (p.l1 - p.lc1) * jnp.stack([jnp.cos(q1 + p.alpha1), jnp.sin(q1 + p.alpha1)])
    com2 = joint2 + p.lc2 * jnp.stack([jnp.cos(q1 + q2), jnp.sin(q1 + q2)])
    return com1, com2


def _reference_T(p, q, qdot):
    (_, v1) = jax.jvp(lambda qq: _reference_positions(p, qq)[0], (q,), (qdot,))
    (_, v2) = jax.jvp(lambda qq: _reference_positions(p, qq)[1], (q,), (qdot,))
    return 0.5 * (p.m1 * v1 @ v1 + p.m2 * v2 @ v2 + p.I1 * qdot[0] ** 2 + p.I2 * (qdot[0] + qdot[1]) ** 2)


def _reference_V(p, q):
    com1, com2 = _reference_positions(p, q)
    return p.g * (p.m1 * com1[1] + p.m2 * com2[1])


def _reference_eom_residual_free(p, q, qdot):
    """Euler-Lagrange: M qddot + (d/dq (dL/dqdot)) qdot - dL/dq = Q; returns (M, rest)."""
    L = lambda qq, vv: _reference_T(p, qq, vv) - _reference_V(p, qq)
    dL_dv = jax.grad(L, argnums=1)
    M = jax.jacfwd(dL_dv, argnums=1)(q, qdot)
    mixed = jax.jacfwd(dL_dv, argnums=0)(q, qdot)
    rest = mixed @ qdot - jax.grad(L, argnums=0)(q, qdot)
    return M, rest


_hessian_T = jax.jit(jax.hessian(_reference_T, argnums=2))
_reference_eom = jax.jit(_reference_eom_residual_free)


def _random_params(rng, r=None):
    return model.AcrobotParams(
        m1=rng.uniform(0.3, 3), m2=rng.uniform(0.3, 3), l1=rng.uniform(0.5, 2), l2=2.0,
        lc1=rng.uniform(0.1, 1), lc2=rng.uniform(0.1, 1.5), I1=rng.uniform(0.01, 0.5),
        I2=rng.uniform(0.01, 0.5), g=9.81, r=rng.uniform(0, 1) if r is None else r,
        b1=rng.uniform(0, 0.2), b2=rng.uniform(0, 0.2), alpha1=rng.uniform(-0.5, 0.5),
    )


@pytest.mark.parametrize("seed", range(6))
def test_mass_matrix_is_hessian_of_kinetic_energy(seed):
    rng = np.random.default_rng(seed)
    p = _random_params(rng)
    for _ in range(5):
        q, qdot = jnp.asarray(rng.uniform(-4, 4, 2)), jnp.asarray(rng.uniform(-3, 3, 2))
        H = _hessian_T(p, q, qdot)
        np.testing.assert_allclose(model.mass_matrix(p, q), H, rtol=1e-12, atol=1e-12)
        x = jnp.concatenate([q, qdot])
        np.testing.assert_allclose(model.kinetic_energy(p, x), _reference_T(p, q, qdot), rtol=1e-12)
        np.testing.assert_allclose(model.potential_energy(p, x), _reference_V(p, q), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("seed", range(6))
def test_equations_of_motion_equal_euler_lagrange(seed):
    rng = np.random.default_rng(100 + seed)
    p = _random_params(rng)
    for _ in range(5):
        q, qdot = jnp.asarray(rng.uniform(-4, 4, 2)), jnp.asarray(rng.uniform(-3, 3, 2))
        tau = rng.uniform(-5, 5)
        M, rest = _reference_eom(p, q, qdot)
        # generalized forces: joint-2 torque and viscous damping
        forces = jnp.array([-p.b1 * qdot[0], tau - p.b2 * qdot[1]])
        qddot_ref = jnp.linalg.solve(M, forces - rest)
        xdot = model.dynamics(p, jnp.concatenate([q, qdot]), tau)
        np.testing.assert_allclose(xdot[:2], qdot, rtol=0, atol=0)
        np.testing.assert_allclose(xdot[2:], qddot_ref, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(
            model.coriolis(p, q, qdot) + model.gravity(p, q),
            rest, rtol=1e-10, atol=1e-10,
        )


def _spong_closed_form(p, x, tau):
    """Spong (1995) Acrobot equations, transcribed from the paper (fixed pivot)."""
    q1, q2, w1, w2 = x
    d11 = p.m1 * p.lc1**2 + p.m2 * (p.l1**2 + p.lc2**2 + 2 * p.l1 * p.lc2 * jnp.cos(q2)) + p.I1 + p.I2
    d12 = p.m2 * (p.lc2**2 + p.l1 * p.lc2 * jnp.cos(q2)) + p.I2
    d22 = p.m2 * p.lc2**2 + p.I2
    h1 = -p.m2 * p.l1 * p.lc2 * jnp.sin(q2) * w2**2 - 2 * p.m2 * p.l1 * p.lc2 * jnp.sin(q2) * w2 * w1
    h2 = p.m2 * p.l1 * p.lc2 * jnp.sin(q2) * w1**2
    phi2 = p.m2 * p.lc2 * p.g * jnp.cos(q1 + q2)
    phi1 = (p.m1 * p.lc1 + p.m2 * p.l1) * p.g * jnp.cos(q1) + phi2
    D = jnp.array([[d11, d12], [d12, d22]])
    qdd = jnp.linalg.solve(D, jnp.array([-h1 - phi1, tau - h2 - phi2]))
    return jnp.concatenate([jnp.array([w1, w2]), qdd])


def test_r0_is_spong_closed_form():
    rng = np.random.default_rng(7)
    p = model.spong()
    for _ in range(20):
        x = jnp.asarray(rng.uniform(-4, 4, 4))
        tau = rng.uniform(-5, 5)
        np.testing.assert_allclose(model.dynamics(p, x, tau), _spong_closed_form(p, x, tau), rtol=1e-12, atol=1e-12)
    # a wheel of radius 0 is exactly the fixed pivot
    x = jnp.asarray(rng.uniform(-4, 4, 4))
    np.testing.assert_array_equal(model.dynamics(model.wheeled(0.0), x, 1.0), model.dynamics(p, x, 1.0))


def test_energy_conserved_without_input_or_damping():
    # RK4 at dt = 1e-3 over 10 s from a large swing; the drift bound is RK4's
    # accuracy (error ~ dt^4), checked against the drift at twice the step.
    for p in (model.spong(), model.wheeled(0.625)):
        x0 = jnp.array([math.pi / 2 + 1.0, -0.8, 0.5, -0.3])
        f = lambda x, u: model.dynamics(p, x, 0.0)

        def drift(dt):
            n = int(round(10.0 / dt))
            xs = rollout(f, x0, jnp.zeros((n, 0)), dt)
            E = jax.vmap(lambda x: model.energy(p, x))(xs)
            return float(jnp.max(jnp.abs(E - E[0])))

        d1, d2 = drift(1e-3), drift(2e-3)
        E0 = abs(float(model.energy(p, x0))) + 1.0
        assert d1 < 1e-6 * E0
        assert d1 < d2  # the drift is integration error: it shrinks with the step


def test_energy_rate_identity():
    rng = np.random.default_rng(3)
    for _ in range(10):
        p = _random_params(rng)
        x = jnp.asarray(rng.uniform(-3, 3, 4))
        tau = rng.uniform(-5, 5)
        xdot = model.dynamics(p, x, tau)
        dE = jax.grad(lambda xx: model.energy(p, xx))(x) @ xdot
        expected = tau * x[3] - p.b1 * x[2] ** 2 - p.b2 * x[3] ** 2
        np.testing.assert_allclose(dE, expected, rtol=1e-9, atol=1e-9)


def test_upright_is_equilibrium_for_any_radius():
    for r in (0.0, 0.3, 0.625, 0.75, 1.2):
        p = model.wheeled(r)
        x, u = model.upright(p)
        np.testing.assert_allclose(model.dynamics(p, x, u), 0.0, atol=1e-14)
        pos = model.positions(p, x[:2])
        np.testing.assert_allclose(pos["contact"], [0.0, 0.0], atol=1e-15)
        np.testing.assert_allclose(pos["joint1"], [0.0, 0.0], atol=1e-15)  # docs/conventions.md: contact = Spong's joint 1


def test_rolling_without_slip():
    # the contact point's material velocity on the wheel is zero: d/dt(centre) = -r q1dot i
    p = model.wheeled(0.6)
    q, qdot = jnp.array([1.1, 0.3]), jnp.array([0.7, -0.2])
    _, v = jax.jvp(lambda qq: model.positions(p, qq)["wheel"], (q,), (qdot,))
    np.testing.assert_allclose(v, [-p.r * qdot[0], 0.0], atol=1e-15)


def test_positions_match_reference():
    rng = np.random.default_rng(11)
    p = _random_params(rng)
    q = jnp.asarray(rng.uniform(-3, 3, 2))
    com1, com2 = _reference_positions(p, q)
    pos = model.positions(p, q)
    np.testing.assert_allclose(pos["com1"], com1, atol=1e-14)
    np.testing.assert_allclose(pos["com2"], com2, atol=1e-14)


def test_params_pytree_jit_vmap_grad():
    p = model.wheeled(0.625)
    x = jnp.array([1.7, 0.1, 0.2, -0.1])
    f = jax.jit(model.dynamics)
    np.testing.assert_allclose(f(p, x, 0.5), model.dynamics(p, x, 0.5), rtol=1e-14)
    # gradient with respect to a parameter, against central differences
    g = jax.grad(lambda r: model.dynamics(dataclasses.replace(p, r=r), x, 0.5)[2])(0.625)
    h = 1e-6
    fd = (model.dynamics(dataclasses.replace(p, r=0.625 + h), x, 0.5)[2]
          - model.dynamics(dataclasses.replace(p, r=0.625 - h), x, 0.5)[2]) / (2 * h)
    np.testing.assert_allclose(g, fd, rtol=1e-6)
    # vmap over a batch of radii (parameters as arrays)
    rs = jnp.linspace(0.0, 0.8, 5)
    batched = jax.vmap(lambda r: model.dynamics(dataclasses.replace(p, r=r), x, 0.5))(rs)
    for r, row in zip(rs, batched):
        np.testing.assert_allclose(row, model.dynamics(model.wheeled(float(r)), x, 0.5), rtol=1e-13)
    leaves, tree = jax.tree_util.tree_flatten(p)
    assert jax.tree_util.tree_unflatten(tree, leaves) == p


def test_replace_and_presets():
    p = model.spong()
    assert dataclasses.replace(p, g=9.81).g == 9.81
    assert model.wheeled(0.625).r == 0.625
    assert (p.m1, p.m2, p.l1, p.l2, p.lc1, p.lc2, p.I1, p.I2, p.g) == (1, 1, 1, 2, 0.5, 1, 0.083, 0.33, 9.8)
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.m1 = 2.0


@pytest.mark.parametrize(
    "field,value",
    [("m1", 0.0), ("m2", -1.0), ("l1", 0.0), ("lc2", -0.1), ("I1", 0.0), ("I2", -0.2),
     ("r", -0.1), ("b1", -1.0), ("g", -9.8), ("m1", float("nan")), ("alpha1", float("inf")), ("l2", "long")],
)
def test_nonphysical_values_rejected(field, value):
    with pytest.raises(ValueError, match=field):
        dataclasses.replace(model.spong(), **{field: value})


def test_mass_matrix_positive_definite_random():
    rng = np.random.default_rng(5)
    for _ in range(10):
        p = _random_params(rng)
        for _ in range(10):
            eig = np.linalg.eigvalsh(np.asarray(model.mass_matrix(p, jnp.asarray(rng.uniform(-6, 6, 2)))))
            assert eig.min() > 0
