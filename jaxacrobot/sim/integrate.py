"""Fixed-step integration of vector fields ``f(x, u)``."""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from jaxacrobot._types import Array

__all__ = ["rk4_step", "rollout", "whole_steps"]

VectorField = Callable[[Array, Array], Array]


def rk4_step(f: VectorField, x, u: Array, dt: float):
    """One classical fourth-order Runge-Kutta step with ``u`` held constant.

    Args:
        f: vector field ``f(x, u) -> xdot``.
        x: (n,) state, or any pytree of arrays (e.g. a tuple of components, the
            layout the sweeps use) with ``f`` returning the same structure.
        u: input held over the step (zero-order hold).
        dt: step (s).
    """
    tm = jax.tree_util.tree_map
    k1 = f(x, u)
    k2 = f(tm(lambda a, k: a + 0.5 * dt * k, x, k1), u)
    k3 = f(tm(lambda a, k: a + 0.5 * dt * k, x, k2), u)
    k4 = f(tm(lambda a, k: a + dt * k, x, k3), u)
    return tm(lambda a, b, c, d, e: a + (dt / 6.0) * (b + 2.0 * c + 2.0 * d + e), x, k1, k2, k3, k4)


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


def whole_steps(duration_s: float, dt: float, name: str = "dt") -> int:
    """The number of steps of ``dt`` in ``duration_s``.

    Raises:
        ValueError: naming ``name`` when ``duration_s`` is not a whole number of steps.
    """
    steps = int(round(duration_s / dt))
    if steps < 1 or abs(steps * dt - duration_s) > 1e-9 * duration_s:
        raise ValueError(f"{name}: the horizon {duration_s:g} s is not a whole number of steps of {dt:g} s")
    return steps
