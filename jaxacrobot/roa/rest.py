"""Where a closed loop comes to rest: Newton's method on the closed-loop vector field."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxacrobot.control.controllers import closed_loop

__all__ = ["rest_point"]


def rest_point(plant, controller, x_eq, *, iters: int = 30) -> dict:
    """Where the closed loop actually rests: Newton on ``F(xi) = 0`` from the set point.

    With a model error the set point is no equilibrium (the holding torque is the design
    model's), so the loop settles at an offset; the paper's criterion (link 1 within the
    tolerance of the *set point*) then fails for every initial condition once the offset
    exceeds the tolerance. Reported with every map so counts can be read against it.

    Args:
        plant: the simulated :class:`~jaxacrobot.model.plant.Plant`.
        controller: the controller.
        x_eq: (n_plant,) the set point (plant states) Newton starts from.
        iters: Newton steps at most.

    Returns:
        ``{"q1_offset_deg", "q2_offset_deg", "max_real_eig", "found", "xi"}`` (offsets from
        ``x_eq``; ``xi`` the rest state ``[x, z]``; NaN / None when Newton does not converge
        to a residual below 1e-9).
    """
    F = jax.jit(closed_loop(plant, controller))
    J = jax.jit(jax.jacfwd(F))
    x_eq = np.asarray(x_eq)
    xi = jnp.concatenate([jnp.asarray(x_eq), jnp.zeros(controller.state_size, dtype=jnp.asarray(x_eq).dtype)])
    for _ in range(iters):
        r = F(xi)
        if not bool(jnp.all(jnp.isfinite(r))):
            break
        if float(jnp.max(jnp.abs(r))) < 1e-11:
            break
        xi = xi - jnp.linalg.solve(J(xi), r)
    found = bool(jnp.all(jnp.isfinite(F(xi)))) and float(jnp.max(jnp.abs(F(xi)))) < 1e-9
    if not found:
        return {"q1_offset_deg": math.nan, "q2_offset_deg": math.nan, "max_real_eig": math.nan, "found": False,
                "xi": None}
    eig = np.linalg.eigvals(np.asarray(J(xi)))
    return {"q1_offset_deg": math.degrees(float(xi[0] - x_eq[0])), "q2_offset_deg": math.degrees(float(xi[1] - x_eq[1])),
            "max_real_eig": float(np.max(eig.real)), "found": True, "xi": np.asarray(xi).tolist()}
