"""Equilibria of the Acrobot: the upright pose and the balance points of a leaning link 1."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxacrobot._types import Array, Scalar
from jaxacrobot.model.mechanics import _link1_offset, gravity
from jaxacrobot.model.params import AcrobotParams
from jaxacrobot.spec import FieldError

__all__ = ["SetPoint", "upright", "equilibrium", "balance_ratio"]

_NEWTON_STEPS = 6


def upright(p: AcrobotParams) -> tuple[Array, Array]:
    """The upright balance point ``q1 = pi/2, q2 = 0`` and its holding torque.

    Both links vertical is an equilibrium with zero torque whenever link 1's
    centre of mass lies on the link axis (``alpha1 = 0``), for any wheel radius.

    Returns:
        ``(x_eq, u_eq)``: (4,) state and the scalar joint-2 torque (N m).

    Raises:
        ValueError: if ``p.alpha1`` is concretely non-zero (use :func:`equilibrium`
            for an off-axis centre of mass).
    """
    try:
        off_axis = float(p.alpha1) != 0.0
    except TypeError:  # traced alpha1: caller's responsibility
        off_axis = False
    if off_axis:
        raise ValueError("upright: p.alpha1 != 0, the vertical pose is not an equilibrium")
    return jnp.array([jnp.pi / 2, 0.0, 0.0, 0.0]), jnp.asarray(0.0)


def balance_ratio(p: AcrobotParams, q1: Scalar) -> Array:
    """``cos(q1 + q2)`` that balances joint 1 at link angle ``q1`` (dimensionless).

    At rest the unactuated joint balances when the gravity torque about it vanishes,
    ``m1 (ux cos q1 - uy sin q1) + m2 (l1 - r) cos q1 + m2 lc2 cos(q1 + q2) = 0``
    (the total centre of mass above the wheel's contact point), with ``(ux, uy)`` link 1's
    centre of mass relative to the wheel centre in link axes. An equilibrium exists where
    the returned value lies in ``[-1, 1]``.
    """
    ux, uy = _link1_offset(p)
    c1, s1 = jnp.cos(q1), jnp.sin(q1)
    moment = p.m1 * (ux * c1 - uy * s1) + p.m2 * (p.l1 - p.r) * c1  # kg m, links 1 + joint 2
    return -moment / (p.m2 * p.lc2)


def equilibrium(p: AcrobotParams, q1: Scalar) -> tuple[Array, Array]:
    """Balance point with link 1 at ``q1``: the ``q2`` and the joint-2 holding torque.

    Of the two solutions the one with link 2's centre of mass above joint 2
    (``sin(q1 + q2) >= 0``), the balancing pose of the paper's Fig. 6. The closed form of
    :func:`balance_ratio` seeds a Newton iteration on the joint-1 row of the dynamics at rest,
    ``gravity(p, [q1, q2])[0] = 0`` (a fixed number of steps: jit- and vmap-able, and
    differentiable through the iterations). Pure JAX.

    Args:
        p: parameters.
        q1: link-1 set point (rad).

    Returns:
        ``(x_eq, tau_eq)``: (4,) state ``[q1, q2, 0, 0]`` and the holding torque (N m).
        Under ``jit`` an infeasible ``q1`` gives NaN.

    Raises:
        ValueError: with concrete inputs, when no equilibrium exists at ``q1`` (the
            centre of mass of the links cannot be brought above the contact point).
    """
    q1 = jnp.asarray(q1, dtype=jnp.result_type(float))
    ratio = balance_ratio(p, q1)
    if not isinstance(ratio, jax.core.Tracer) and ratio.ndim == 0 and not bool(jnp.abs(ratio) <= 1.0):
        raise ValueError(
            f"equilibrium: no balance point at q1 = {float(q1):.6g} rad "
            f"({float(np.degrees(q1)):.4g} deg): link 2 would need cos(q1 + q2) = {float(ratio):.4g}"
        )
    q2 = jnp.arccos(jnp.where(jnp.abs(ratio) <= 1.0, ratio, jnp.nan)) - q1

    def residual(q2_):
        return gravity(p, jnp.stack([q1, q2_]))[0]  # N m, joint-1 torque at rest

    def newton(_, q2_):
        return q2_ - residual(q2_) / jax.grad(residual)(q2_)

    q2 = jax.lax.fori_loop(0, _NEWTON_STEPS, newton, q2)
    tau_eq = gravity(p, jnp.stack([q1, q2]))[1]  # the motor holds link 2 against gravity
    x_eq = jnp.stack([q1, q2, jnp.zeros_like(q1), jnp.zeros_like(q1)])
    return x_eq, tau_eq


@dataclasses.dataclass(frozen=True)
class SetPoint:
    """The link-1 set point of an experiment (the config's ``[setpoint]`` table).

    Attributes:
        q1_deg: link-1 angle (deg) of the balance point (:func:`equilibrium`); None for
            upright (:func:`upright`: Spong's and the wheeled Acrobot, q1 = 90 deg, q2 = 0).
    """

    q1_deg: float | None = None

    def __post_init__(self):
        if self.q1_deg is not None and not 0.0 < self.q1_deg < 180.0:
            raise FieldError("SetPoint", "q1_deg", f"expected a link-1 angle in (0, 180) deg, got {self.q1_deg!r}")

    @property
    def q1(self) -> float | None:
        """The set point in radians, or None for upright."""
        return None if self.q1_deg is None else math.radians(self.q1_deg)
