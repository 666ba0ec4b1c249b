"""RK4 rollouts against scipy's DOP853 at tight tolerances: fourth-order convergence."""

import math

import jax
import jax.numpy as jnp
import numpy as np
from scipy.integrate import solve_ivp

import jaxacrobot.model as model
from jaxacrobot.sim import rk4_step, rollout


def test_rk4_fourth_order_against_dop853():
    p = model.wheeled(0.625, b1=0.05, b2=0.05)
    x0 = np.array([math.pi / 2 + 0.6, -0.4, 0.3, 0.2])
    T = 2.0
    tau = lambda t: 0.5 * np.sin(3 * t)  # smooth input; RK4 sees it per stage via time state
    # augment with time so the input is smooth inside steps (order is not capped by a hold)
    f = lambda z, u: jnp.concatenate([model.dynamics(p, z[:4], 0.5 * jnp.sin(3 * z[4])), jnp.ones(1)])
    f_ref = jax.jit(lambda x, u: model.dynamics(p, x, u))
    sol = solve_ivp(
        lambda t, x: np.asarray(f_ref(x, tau(t))),
        (0.0, T), x0, method="DOP853", rtol=1e-13, atol=1e-13, dense_output=True,
    )
    t_common = np.linspace(0.0, T, 11)  # compare on times every grid hits
    ref = sol.sol(t_common).T
    errors = []
    for n in (100, 200, 400, 800):
        z0 = jnp.concatenate([jnp.asarray(x0), jnp.zeros(1)])
        zs = rollout(jax.jit(f), z0, jnp.zeros((n, 0)), T / n)
        assert zs.shape == (n + 1, 5)
        errors.append(float(np.max(np.abs(np.asarray(zs[:: n // 10, :4]) - ref))))
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(orders > 3.8) and np.all(orders < 4.3), (errors, orders)


def test_rollout_holds_inputs_and_matches_steps():
    f = lambda x, u: jnp.array([x[1], u[0]])  # double integrator
    us = jnp.array([[1.0], [1.0], [-2.0]])
    xs = rollout(f, jnp.zeros(2), us, 0.1)
    # exact for piecewise-constant acceleration (RK4 is exact on quadratics)
    np.testing.assert_allclose(xs[1], [0.005, 0.1], atol=1e-15)
    np.testing.assert_allclose(xs[3], rk4_step(f, rk4_step(f, xs[1], us[1], 0.1), us[2], 0.1), atol=1e-15)
    np.testing.assert_allclose(xs[3], [0.03, 0.0], atol=1e-15)


def test_rollout_jit_vmap():
    p = model.spong()
    f = lambda x, u: model.dynamics(p, x, u[0])
    x0s = jnp.stack([jnp.array([math.pi / 2 + d, 0.0, 0.0, 0.0]) for d in (0.0, 0.1, 0.2)])
    us = jnp.zeros((50, 1))
    batched = jax.jit(jax.vmap(lambda x0: rollout(f, x0, us, 0.01)))(x0s)
    for i in range(3):
        np.testing.assert_allclose(batched[i], rollout(f, x0s[i], us, 0.01), rtol=1e-13)
