"""The robot's plant driven by the valve command, and a jitted one-period stepper.

:func:`valve_dynamics` is the 6-state pneumatic plant of
:func:`jaxacrobot.model.robot.pneumatic_dynamics` with the force law taken out of the loop:
its input is the valve command the runtime sends, not a torque. It is assembled from the
pneumatic module's named terms (:func:`~jaxacrobot.model.pneumatic.moment_arm`,
:func:`~jaxacrobot.model.pneumatic.piston_force`,
:func:`~jaxacrobot.model.pneumatic.valve_mass_flows`,
:func:`~jaxacrobot.model.pneumatic.chamber_pressure_rates`), so no formula is repeated here.

In torque mode (an ideal torque actuator) the input is the joint torque and the pressures are
held constant.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from jaxacrobot._types import Array, Scalar
from jaxacrobot.model import pneumatic as pn
from jaxacrobot.model.mechanics import dynamics
from jaxacrobot.model.params import AcrobotParams

__all__ = ["valve_dynamics", "torque_dynamics", "make_stepper"]


def valve_dynamics(p: AcrobotParams, x: Array, u_v: Scalar) -> Array:
    """State derivative of the 6-state pneumatic plant driven by the valve command.

    Args:
        p: parameters with ``p.actuator`` set.
        x: (6,) ``[q1, q2, q1dot, q2dot, P1, P2]`` (rad, rad/s, Pa absolute).
        u_v: valve command (dimensionless), saturated here to ``[-valve_max, valve_max]``.

    Returns:
        (6,) ``[q1dot, q2dot, q1ddot, q2ddot, P1dot, P2dot]``.
    """
    act = p.actuator
    u_v = jnp.clip(jnp.reshape(jnp.asarray(u_v), ()), -act.valve_max, act.valve_max)
    q2, q2dot, P1, P2 = x[1], x[3], x[4], x[5]
    tau2 = pn.moment_arm(act, q2) * pn.piston_force(act, P1, P2)  # air on the piston
    mech = dynamics(p, x[:4], tau2)
    xp = pn.piston_position(act, q2)
    xd = pn.piston_velocity(act, q2, q2dot)
    mdot1, mdot2 = pn.valve_mass_flows(act, u_v, P1, P2)
    P1_dot, P2_dot = pn.chamber_pressure_rates(act, xp, xd, P1, P2, mdot1, mdot2)
    return jnp.concatenate([mech, jnp.stack([P1_dot, P2_dot])])


def torque_dynamics(p: AcrobotParams, x: Array, tau: Scalar) -> Array:
    """6-state derivative with an ideal torque actuator: pressures constant."""
    tau = jnp.reshape(jnp.asarray(tau), ())
    return jnp.concatenate([dynamics(p, x[:4], tau), jnp.zeros((2,), dtype=x.dtype)])


def make_stepper(
    p: AcrobotParams, dt: float, substeps: int = 4, mode: str = "pneumatic"
) -> Callable[[Array, Scalar], Array]:
    """Jitted ``step(x, u) -> x(t + dt)``: ``substeps`` RK4 steps with ``u`` held (ZOH).

    Args:
        p: parameters.
        dt: control period (s).
        substeps: RK4 steps per period (4 keeps the stiff port-fade band of the valve flows,
            ~2000 1/s, well inside RK4's stability region at dt = 1 ms).
        mode: ``"pneumatic"`` (``u`` is the valve command) or ``"torque"`` (``u`` in N m).
    """
    if mode not in ("pneumatic", "torque"):
        raise ValueError(f"mode: expected 'pneumatic' or 'torque', got {mode!r}")
    f = valve_dynamics if mode == "pneumatic" else torque_dynamics
    h = dt / substeps

    def rk4(x, u):
        k1 = f(p, x, u)
        k2 = f(p, x + (0.5 * h) * k1, u)
        k3 = f(p, x + (0.5 * h) * k2, u)
        k4 = f(p, x + h * k3, u)
        return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    @jax.jit
    def step(x, u):
        u = jnp.asarray(u, dtype=x.dtype)
        return jax.lax.fori_loop(0, substeps, lambda _, xx: rk4(xx, u), x)

    return step
