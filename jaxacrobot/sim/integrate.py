"""Fixed-step integration of vector fields ``f(x, u)``."""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from jaxacrobot._types import Array

__all__ = ["rk4_step", "rollout"]

VectorField = Callable[[Array, Array], Array]


def rk4_step(f: VectorField, x: Array, u: Array, dt: float) -> Array:
    """One classical fourth-order Runge-Kutta step with ``u`` held constant.

    Args:
        f: vector field ``f(x, u) -> xdot``.
        x: (n,) state.
        u: input held over the step (zero-order hold).
        dt: step (s).
    """
    k1 = f(x, u)
    k2 = f(x + 0.5 * dt * k1, u)
    k3 = f(x + 0.5 * dt * k2, u)
    k4 = f(x + dt * k3, u)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def rollout(f: VectorField, x0: Array, us: Array, dt: float) -> Array:
    """Integrate ``xdot = f(x, u)`` with RK4 over a sequence of held inputs.

    Args:
        f: vector field ``f(x, u) -> xdot``.
        x0: (n,) initial state.
        us: (N, ...) inputs, ``us[k]`` held over step k; use ``jnp.zeros((N, 0))``
            for an autonomous field.
        dt: step (s).

    Returns:
        (N + 1, n) states at ``t = 0, dt, ..., N dt``.
    """

    def step(x, u):
        x_next = rk4_step(f, x, u, dt)
        return x_next, x_next

    _, xs = jax.lax.scan(step, x0, us)
    return jnp.concatenate([x0[None], xs], axis=0)
