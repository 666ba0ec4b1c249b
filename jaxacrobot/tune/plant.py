"""Torque-limited plants: the hard clip of the exact sweep and the smooth one of the surrogate.

The tuning problem states its actuator constraint and every design (tuned, starting,
baselines) is measured under it. A torque limit lives in the simulated plant, so the
exact ROA sweep needs a plant ``plant(params, x, u)`` that saturates; it is this
module's :func:`saturated_dynamics`, a module-level function so that
:func:`jaxacrobot.roa.sweep`'s compile cache is reused across designs. With no limit
(``torque_limit = inf``) the clip is the identity, so one plant serves every problem.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxacrobot._types import Array
from jaxacrobot.model.mechanics import dynamics
from jaxacrobot.model.params import AcrobotParams
from jaxacrobot.model.robot import lag_dynamics

__all__ = ["PlantParams", "saturated_dynamics", "soft_saturate", "smooth_saturated_dynamics",
           "lag_saturated_dynamics", "smooth_lag_saturated_dynamics", "plants"]


class PlantParams(NamedTuple):
    """Parameters of a torque-limited Acrobot (a pytree).

    Attributes:
        acrobot: the rigid-body parameters.
        torque_limit: () largest joint-2 torque magnitude (N m); ``inf`` for none.
        sharpness: () even exponent ``p`` of the smooth saturation (dimensionless);
            only :func:`smooth_saturated_dynamics` reads it.
    """

    acrobot: AcrobotParams
    torque_limit: Array
    sharpness: Array


def soft_saturate(u: Array, limit: Array, sharpness: Array) -> Array:
    """Smooth saturation ``u / (1 + (u / limit)^p)^(1/p)`` (N m).

    Odd, smooth (``p`` even), slope 1 at 0, tends to ``+-limit``; ``p -> inf`` is the
    hard clip. At ``|u| = limit`` it gives ``2^(-1/p) limit`` (0.917 limit for p = 8);
    ``limit * tanh(u / limit)`` would give 0.76. With ``limit = inf`` it is the identity.

    Args:
        u: requested torque (N m), any shape.
        limit: () torque limit (N m), > 0 or inf.
        sharpness: () even exponent p >= 2.
    """
    finite = jnp.isfinite(limit)
    s = u / jnp.where(finite, limit, 1.0)  # dimensionless; safe branch when limit = inf
    # (s^2)^(p/2): a non-negative base, so a float exponent is safe for negative u;
    # |s| is bounded by the surrogate's state box, so it cannot overflow in float64
    den = (1.0 + (s * s) ** (0.5 * sharpness)) ** (1.0 / sharpness)
    return jnp.where(finite, u / den, u)


def saturated_dynamics(params: PlantParams, x: Array, u: Array) -> Array:
    """Acrobot dynamics behind a hard torque clip (the exact sweep's plant).

    Args:
        params: :class:`PlantParams`.
        x: (4,) or (4, *batch) state.
        u: requested torque (N m), shape ``batch``.

    Returns:
        The state derivative, the shape of ``x``.
    """
    return dynamics(params.acrobot, x, jnp.clip(u, -params.torque_limit, params.torque_limit))


def smooth_saturated_dynamics(params: PlantParams, x: Array, u: Array) -> Array:
    """Acrobot dynamics behind :func:`soft_saturate` (the differentiable surrogate's plant)."""
    return dynamics(params.acrobot, x, soft_saturate(u, params.torque_limit, params.sharpness))


def lag_saturated_dynamics(params: PlantParams, x: Array, u: Array) -> Array:
    """The robot's 5-state torque-lag plant behind a hard clip of the command (exact sweep).

    Args:
        params: :class:`PlantParams` of a robot model (``acrobot.actuator`` set).
        x: (5,) ``[q1, q2, q1dot, q2dot, tau2]``.
        u: () torque command ``J F_d`` (N m).
    """
    return lag_dynamics(params.acrobot, x, jnp.clip(u, -params.torque_limit, params.torque_limit))


_lag_batched = jax.vmap(lag_dynamics, in_axes=(None, 1, 0), out_axes=1)


def smooth_lag_saturated_dynamics(params: PlantParams, x: Array, u: Array) -> Array:
    """The torque-lag plant behind :func:`soft_saturate`, batched: ``x`` (5, N), ``u`` (N,)."""
    return _lag_batched(params.acrobot, x, soft_saturate(u, params.torque_limit, params.sharpness))


def plants(fidelity: str):
    """``(smooth batched plant of the surrogate, hard single-state plant of the sweep)`` of a fidelity.

    ``"rigid"``: the 4-state Acrobot driven by the joint torque; ``"lag"``: the robot's
    5-state torque-lag plant (:func:`jaxacrobot.model.robot.lag_dynamics`).
    """
    if fidelity == "rigid":
        return smooth_saturated_dynamics, saturated_dynamics
    if fidelity == "lag":
        return smooth_lag_saturated_dynamics, lag_saturated_dynamics
    raise ValueError(f"constraint.fidelity: expected \"rigid\" or \"lag\", got {fidelity!r}")
