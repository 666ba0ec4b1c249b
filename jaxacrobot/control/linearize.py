"""Linearization of the Acrobot by forward-mode autodiff."""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from jaxacrobot._types import Array, ArrayLike
from jaxacrobot.model.mechanics import dynamics
from jaxacrobot.model.params import AcrobotParams

__all__ = ["linearize"]


def linearize(
    p: AcrobotParams,
    x_eq: ArrayLike,
    u_eq: ArrayLike,
    vector_field: Callable[[AcrobotParams, Array, Array], Array] = dynamics,
) -> tuple[Array, Array]:
    """Jacobians of ``vector_field(p, x, u)`` at ``(x_eq, u_eq)`` by ``jax.jacfwd``.

    Args:
        p: parameters.
        x_eq: (n,) state to linearize about.
        u_eq: scalar or (m,) input to linearize about (N m).
        vector_field: ``f(p, x, u) -> xdot``; defaults to the 4-state
            :func:`jaxacrobot.model.dynamics`.

    Returns:
        ``(A, B)`` with shapes (n, n) and (n, m) (m = 1 for a scalar input).
    """
    x_eq = jnp.asarray(x_eq)
    u = jnp.atleast_1d(jnp.asarray(u_eq, dtype=x_eq.dtype))
    f = lambda x, uu: vector_field(p, x, uu if uu.shape[0] > 1 else uu[0])
    A = jax.jacfwd(f, argnums=0)(x_eq, u)
    B = jax.jacfwd(f, argnums=1)(x_eq, u)
    return A, B
