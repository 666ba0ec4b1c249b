"""Physical parameters of the (wheeled) Acrobot as an immutable JAX pytree.

Geometry (DESIGN.md conventions). ``q1`` is the angle of link 1 from the ground
line, counter-clockwise positive, upright at ``q1 = pi/2``; ``q2`` is link 2
relative to link 1. A massless wheel of radius ``r`` is fixed to link 1 with its
centre on the link, a distance ``r`` from joint 1 (the base end of link 1); it
rolls on the ground without slipping. At upright the contact point is where
joint 1 of Spong's Acrobot would be; ``r = 0`` is Spong's fixed pivot.

Link 1's centre of mass follows the paper (Sec. IV): it lies a distance
``l1 - lc1`` from joint 2, along the link axis pointing back towards joint 1,
rotated by ``alpha1``. With ``alpha1 = 0`` it is at ``lc1`` from joint 1 on the
axis, which is Spong's definition of ``lc1``.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxacrobot.model.pneumatic import PneumaticActuator

__all__ = ["AcrobotParams", "spong", "wheeled"]

# (unit, lower bound kind) for every field; "pos" = > 0, "nonneg" = >= 0, "any" = finite.
_FIELDS = {
    "m1": ("kg", "pos"),
    "m2": ("kg", "pos"),
    "l1": ("m", "pos"),
    "l2": ("m", "pos"),
    "lc1": ("m", "pos"),
    "lc2": ("m", "pos"),
    "I1": ("kg m^2", "pos"),
    "I2": ("kg m^2", "pos"),
    "g": ("m/s^2", "nonneg"),
    "r": ("m", "nonneg"),
    "b1": ("N m s/rad", "nonneg"),
    "b2": ("N m s/rad", "nonneg"),
    "alpha1": ("rad", "any"),
}


@dataclasses.dataclass(frozen=True)
class AcrobotParams:
    """Parameters of the wheeled Acrobot, SI units.

    Defaults are Spong's (1995, Table 1), with no wheel and no damping.

    Attributes:
        m1: mass of link 1 (kg).
        m2: mass of link 2 (kg).
        l1: length of link 1, joint 1 to joint 2 (m).
        l2: length of link 2 (m); used only for drawing.
        lc1: centre of mass of link 1 (m); with ``alpha1 = 0`` its distance from
            joint 1 along the link, in general it lies ``l1 - lc1`` from joint 2.
        lc2: distance of link 2's centre of mass from joint 2 (m).
        I1: moment of inertia of link 1 about its centre of mass (kg m^2).
        I2: moment of inertia of link 2 about its centre of mass (kg m^2).
        g: gravitational acceleration (m/s^2).
        r: wheel radius (m); 0 is a fixed pivot (Spong's Acrobot).
        b1: viscous damping at the wheel/pivot, torque ``-b1 q1dot`` (N m s/rad).
        b2: viscous damping at joint 2, torque ``-b2 q2dot`` (N m s/rad).
        alpha1: angle of link 1's centre of mass off the link axis, seen from
            joint 2 (rad, paper Sec. IV); 0 for Spong's model.
        actuator: the joint-2 actuator: a
            :class:`~jaxacrobot.model.pneumatic.PneumaticActuator` (flattened as a child
            subtree), or None for an ideal torque actuator. The rigid-body functions ignore
            it; the torque-lag and pneumatic plants of :mod:`jaxacrobot.model.robot` use it.

    Construction rejects non-physical values with a ``ValueError`` naming the
    field. Values that are JAX tracers (inside ``jit``/``grad``/``vmap``) are
    not checked. ``dataclasses.replace(p, g=9.81)`` works and re-validates.
    """

    m1: float = 1.0
    m2: float = 1.0
    l1: float = 1.0
    l2: float = 2.0
    lc1: float = 0.5
    lc2: float = 1.0
    I1: float = 0.083
    I2: float = 0.33
    g: float = 9.8
    r: float = 0.0
    b1: float = 0.0
    b2: float = 0.0
    alpha1: float = 0.0
    actuator: PneumaticActuator | None = None

    def __post_init__(self):
        if self.actuator is not None and not isinstance(self.actuator, PneumaticActuator):
            raise ValueError(
                f"AcrobotParams.actuator: expected a PneumaticActuator or None, got {type(self.actuator).__name__}"
            )
        for name, (unit, kind) in _FIELDS.items():
            value = getattr(self, name)
            if isinstance(value, jax.core.Tracer):
                return  # traced: validated where the concrete value was made
            arr = np.asarray(value)
            if arr.dtype.kind not in "fiu":
                raise ValueError(f"AcrobotParams.{name}: expected a real number ({unit}), got {value!r}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"AcrobotParams.{name}: must be finite, got {value!r}")
            if kind == "pos" and not np.all(arr > 0):
                raise ValueError(f"AcrobotParams.{name}: must be > 0 ({unit}), got {value!r}")
            if kind == "nonneg" and not np.all(arr >= 0):
                raise ValueError(f"AcrobotParams.{name}: must be >= 0 ({unit}), got {value!r}")
        _check_mass_matrix(self)

    def to_dict(self) -> dict:
        """Field name -> float (concrete parameters only)."""
        return {name: float(getattr(self, name)) for name in _FIELDS}

    @staticmethod
    def units() -> dict:
        """Field name -> SI unit string."""
        return {name: unit for name, (unit, _) in _FIELDS.items()}


def _flatten(p):
    # the actuator is one more child: a subtree (its own fields) or None (no leaves)
    return (*(getattr(p, n) for n in _FIELDS), p.actuator), None


def _unflatten(_, children):
    # Bypass __init__: leaves may be tracers, None or sentinels during transformations.
    obj = object.__new__(AcrobotParams)
    for name, leaf in zip(_FIELDS, children):
        object.__setattr__(obj, name, leaf)
    object.__setattr__(obj, "actuator", children[len(_FIELDS)])
    return obj


jax.tree_util.register_pytree_node(AcrobotParams, _flatten, _unflatten)


def _check_mass_matrix(p: AcrobotParams) -> None:
    """Raise ``ValueError`` unless M(q) is positive definite on a grid of poses.

    With positive masses and inertias M is positive definite by construction
    (it is a sum of Gram matrices plus [[I1+I2, I2], [I2, I2]]); the grid check
    guards batched/array-valued parameters and future extensions.
    """
    from jaxacrobot.model.mechanics import mass_matrix  # local: mechanics imports params

    with jax.ensure_compile_time_eval():
        angles = jnp.linspace(0.0, 2 * math.pi, 13)
        q1, q2 = jnp.meshgrid(angles, angles)
        q = jnp.stack([q1.ravel(), q2.ravel()], axis=-1)
        batched = jax.tree_util.tree_map(jnp.asarray, p)
        if any(jnp.ndim(leaf) for leaf in jax.tree_util.tree_leaves(batched)):
            return  # batched parameters: each member was checked when built
        M = jax.vmap(lambda qq: mass_matrix(batched, qq))(q)
        det = M[:, 0, 0] * M[:, 1, 1] - M[:, 0, 1] * M[:, 1, 0]
        ok = bool(jnp.all(M[:, 0, 0] > 0) & jnp.all(det > 0))
    if not ok:
        raise ValueError("AcrobotParams: the mass matrix M(q) is not positive definite")


def spong(**overrides) -> AcrobotParams:
    """Spong's Acrobot (Spong 1995, Table 1): fixed pivot, no damping.

    m1 = m2 = 1 kg, l1 = 1 m, l2 = 2 m, lc1 = 0.5 m, lc2 = 1 m,
    I1 = 0.083 kg m^2, I2 = 0.33 kg m^2, g = 9.8 m/s^2.

    Args:
        **overrides: any AcrobotParams field (e.g. ``b2=0.1``).
    """
    return AcrobotParams(**{"r": 0.0, **overrides})


def wheeled(r: float, **overrides) -> AcrobotParams:
    """Spong's links with a massless rolling wheel of radius ``r`` on link 1.

    Args:
        r: wheel radius (m), ``r >= 0``; the paper's Fig. 3 uses 5/8 and 11/16 m.
        **overrides: any other AcrobotParams field.
    """
    if "r" in overrides:
        raise ValueError("wheeled: give the radius once, as the argument r")
    return AcrobotParams(**{**overrides, "r": r})
