"""A jitted one-period stepper of the emulated robot.

The plant is :class:`~jaxacrobot.model.plant.RobotPlant`: the 6-state pneumatic plant driven by
the valve command the runtime sends (or, in torque mode, by an ideal torque with the pressures
held); this module only integrates it over a control period.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from jaxacrobot._types import Array, Scalar
from jaxacrobot.model.plant import RobotPlant

__all__ = ["make_stepper"]


def make_stepper(plant: RobotPlant, dt: float, substeps: int = 4) -> Callable[[Array, Scalar], Array]:
    """Jitted ``step(x, u) -> x(t + dt)``: ``substeps`` RK4 steps with ``u`` held (ZOH).

    Args:
        plant: the robot plant (its ``command`` says what ``u`` is).
        dt: control period (s).
        substeps: RK4 steps per period (4 keeps the stiff port-fade band of the valve flows,
            ~2000 1/s, well inside RK4's stability region at dt = 1 ms).
    """
    h = dt / substeps
    f = plant.vector_field

    def rk4(x, u):
        k1 = f(x, u)
        k2 = f(x + (0.5 * h) * k1, u)
        k3 = f(x + (0.5 * h) * k2, u)
        k4 = f(x + h * k3, u)
        return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    @jax.jit
    def step(x, u):
        u = jnp.asarray(u, dtype=x.dtype)
        return jax.lax.fori_loop(0, substeps, lambda _, xx: rk4(xx, u), x)

    return step
