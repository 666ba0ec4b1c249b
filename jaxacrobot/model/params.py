"""Physical parameters of the (wheeled) Acrobot as an immutable JAX pytree.

Geometry (docs/conventions.md). ``q1`` is the angle of link 1 from the ground line,
counter-clockwise positive, upright at ``q1 = pi/2``; ``q2`` is link 2 relative to link 1. A
massless wheel of radius ``r`` is fixed to link 1 with its centre on the link, a distance ``r``
from joint 1 (the base end of link 1); it rolls on the ground without slipping. At upright the
contact point is where joint 1 of Spong's Acrobot would be; ``r = 0`` is Spong's fixed pivot.

Link 1's centre of mass follows the paper (Sec. IV): it lies a distance ``l1 - lc1`` from
joint 2, along the link axis pointing back towards joint 1, rotated by ``alpha1``. With
``alpha1 = 0`` it is at ``lc1`` from joint 1 on the axis, which is Spong's definition of ``lc1``.

The presets (Spong's Acrobot, the wheeled Acrobot, the paper's robot) are in
:mod:`jaxacrobot.model.presets`.
"""

from __future__ import annotations

import dataclasses

from jaxacrobot._pytree import check_quantities, pytree, quantities, quantity
from jaxacrobot.model.pneumatic import PneumaticActuator
from jaxacrobot.spec import FieldError

__all__ = ["AcrobotParams"]


@pytree
@dataclasses.dataclass(frozen=True)
class AcrobotParams:
    """Parameters of the wheeled Acrobot, SI units.

    Defaults are Spong's (1995, Table 1), with no wheel and no damping.

    Attributes:
        m1: mass of link 1 (kg).
        m2: mass of link 2 (kg).
        l1: length of link 1, joint 1 to joint 2 (m).
        l2: length of link 2 (m); used only for drawing.
        lc1: centre of mass of link 1 (m); with ``alpha1 = 0`` its distance from joint 1 along
            the link, in general it lies ``l1 - lc1`` from joint 2.
        lc2: distance of link 2's centre of mass from joint 2 (m).
        I1: moment of inertia of link 1 about its centre of mass (kg m^2).
        I2: moment of inertia of link 2 about its centre of mass (kg m^2).
        g: gravitational acceleration (m/s^2).
        r: wheel radius (m); 0 is a fixed pivot (Spong's Acrobot).
        b1: viscous damping at the wheel/pivot, torque ``-b1 q1dot`` (N m s/rad).
        b2: viscous damping at joint 2, torque ``-b2 q2dot`` (N m s/rad).
        alpha1: angle of link 1's centre of mass off the link axis, seen from joint 2 (rad,
            paper Sec. IV); 0 for Spong's model.
        actuator: the joint-2 actuator: a :class:`~jaxacrobot.model.pneumatic.PneumaticActuator`
            (a child subtree), or None for an ideal torque actuator. The rigid-body functions
            ignore it; the torque-lag and pneumatic plants of :mod:`jaxacrobot.model.plant` use it.

    Construction rejects non-physical values with a :class:`~jaxacrobot.spec.FieldError` (a
    ``ValueError``) naming the field; values that are JAX tracers are not checked.
    ``dataclasses.replace(p, g=9.81)`` works and re-validates. The mass matrix is positive
    definite for every accepted value: it is a sum of Gram matrices of the centre-of-mass
    Jacobians plus ``[[I1 + I2, I2], [I2, I2]]``, whose determinant is ``I1 I2 > 0``.
    """

    m1: float = quantity(1.0, unit="kg", bound="pos", doc="mass of link 1")
    m2: float = quantity(1.0, unit="kg", bound="pos", doc="mass of link 2")
    l1: float = quantity(1.0, unit="m", bound="pos", doc="length of link 1, joint 1 to joint 2")
    l2: float = quantity(2.0, unit="m", bound="pos", doc="length of link 2 (drawing only)")
    lc1: float = quantity(0.5, unit="m", bound="pos", doc="centre of mass of link 1")
    lc2: float = quantity(1.0, unit="m", bound="pos", doc="centre of mass of link 2 from joint 2")
    I1: float = quantity(0.083, unit="kg m^2", bound="pos", doc="inertia of link 1 about its centre of mass")
    I2: float = quantity(0.33, unit="kg m^2", bound="pos", doc="inertia of link 2 about its centre of mass")
    g: float = quantity(9.8, unit="m/s^2", bound="nonneg", doc="gravitational acceleration")
    r: float = quantity(0.0, unit="m", bound="nonneg", doc="wheel radius; 0 is a fixed pivot")
    b1: float = quantity(0.0, unit="N m s/rad", bound="nonneg", doc="viscous damping at the wheel/pivot")
    b2: float = quantity(0.0, unit="N m s/rad", bound="nonneg", doc="viscous damping at joint 2")
    alpha1: float = quantity(0.0, unit="rad", doc="angle of link 1's centre of mass off the link axis")
    actuator: PneumaticActuator | None = None

    def __post_init__(self):
        if self.actuator is not None and not isinstance(self.actuator, PneumaticActuator):
            raise FieldError("AcrobotParams", "actuator",
                             f"expected a PneumaticActuator or None, got {type(self.actuator).__name__}")
        check_quantities(self)

    def to_dict(self) -> dict:
        """Mechanical field name -> float (concrete parameters only; the actuator is not included)."""
        return {name: float(getattr(self, name)) for name in quantities(AcrobotParams)}

    @staticmethod
    def units() -> dict:
        """Mechanical field name -> SI unit string."""
        return {name: unit for name, (unit, _) in quantities(AcrobotParams).items()}
