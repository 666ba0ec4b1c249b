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
    F = closed_loop(plant, controller)
    x_eq = np.asarray(x_eq, dtype=float)
    xi0 = np.concatenate([x_eq, np.zeros(controller.state_size)])
    xi, r, J = _newton(F, iters)(xi0)  # one program: tracing and loading it is the cost
    xi, r, J = np.asarray(xi), np.asarray(r), np.asarray(J)
    found = bool(np.all(np.isfinite(r))) and float(np.max(np.abs(r))) < 1e-9
    if not found:
        return {"q1_offset_deg": math.nan, "q2_offset_deg": math.nan, "max_real_eig": math.nan, "found": False,
                "xi": None}
    eig = np.linalg.eigvals(J)
    return {"q1_offset_deg": math.degrees(float(xi[0] - x_eq[0])), "q2_offset_deg": math.degrees(float(xi[1] - x_eq[1])),
            "max_real_eig": float(np.max(eig.real)), "found": True, "xi": xi.tolist()}


def _newton(F, iters: int):
    """``xi0 -> (xi, F(xi), dF/dxi(xi))``: Newton steps until ``max |F| < 1e-11``, a non-finite
    residual or ``iters`` steps."""
    # nested programs: the field is traced once however often the loop's trace calls it or its
    # Jacobian (the value stays F's own arithmetic, not that of the Jacobian's primal pass)
    field = jax.jit(F)
    jac = jax.jit(jax.jacfwd(field))

    def run(xi0):
        def cond(carry):
            k, _, r = carry
            return (k < iters) & jnp.all(jnp.isfinite(r)) & (jnp.max(jnp.abs(r)) >= 1e-11)

        def body(carry):
            k, xi, r = carry
            xi = xi - jnp.linalg.solve(jac(xi), r)
            return k + 1, xi, field(xi)

        _, xi, r = jax.lax.while_loop(cond, body, (0, xi0, field(xi0)))
        return xi, r, jac(xi)

    return jax.jit(run)
