"""Linearization of a plant by forward-mode autodiff."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxacrobot._types import Array, ArrayLike

__all__ = ["linearize"]


def linearize(plant, x_eq: ArrayLike, u_eq: ArrayLike) -> tuple[Array, Array]:
    """Jacobians of ``plant.vector_field(x, u)`` at ``(x_eq, u_eq)`` by ``jax.jacfwd``.

    Args:
        plant: a :class:`~jaxacrobot.model.plant.Plant` (e.g. ``TorquePlant(model.spong())``).
        x_eq: (n,) state to linearize about.
        u_eq: scalar or (m,) input to linearize about (N m).

    Returns:
        ``(A, B)`` with shapes (n, n) and (n, m) (m = 1 for a scalar input).
    """
    x_eq = jnp.asarray(x_eq)
    u = jnp.atleast_1d(jnp.asarray(u_eq, dtype=x_eq.dtype))
    f = lambda x, uu: plant.vector_field(x, uu if uu.shape[0] > 1 else uu[0])
    A = jax.jacfwd(f, argnums=0)(x_eq, u)
    B = jax.jacfwd(f, argnums=1)(x_eq, u)
    return A, B
