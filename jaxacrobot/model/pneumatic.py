"""Pneumatic joint-2 actuator: cylinder linkage, torque lag, chamber pressures, force law.

Paper Sec. III (cylinder kinematics), Sec. IV eq. (5) (torque lag) and Sec. VI (chamber
pressures and the feedback-linearizing force law), with the errata of docs/conventions.md applied:

* ``F`` of the cylinder triangle is a length (m), not a force.
* Torque lag: ``tau2dot = tau2 (Jdot / J - kp) + kp u`` with ``u = J F_d`` and
  ``Jdot = (dJ/dq2) q2dot``; it follows from ``tau2 = J F`` and ``Fdot = -kp (F - F_d)``.
* Force law (eq. 11): the velocity terms are ``P1 V1dot A1 / V1 - P2 V2dot A2 / V2``.

Sign conventions: the piston position ``x = S(q2) - S0`` grows with the cylinder length
``S``; side 1 (full bore, area ``A1``) grows with ``x``; the piston force
``F = P1 A1 - P2 A2 - P0 A0`` (absolute pressures, Pa) pushes ``x`` up, so the joint torque
``tau2 = J F`` with ``J = dS/dq2`` (virtual work). The valve command ``u_v`` in
``[-1, 1]`` feeds side 1 from the supply and vents side 2 when positive.

The actuator is described by its physical parts: the mounting :class:`Linkage`, the
:class:`Chambers` with the air and the valve, and the :class:`ForceLoop`; a
:class:`PneumaticActuator` holds one of each. The numpy runtime (:mod:`jaxacrobot.runtime.balance`)
implements the same formulas with the same names; :meth:`PneumaticActuator.runtime_groups`
gives its artifact fields.

Every function is pure and works under ``jit``, ``vmap`` and ``grad``.
"""

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxacrobot._pytree import check_quantities, is_batched, pytree, quantity
from jaxacrobot._types import Array, Scalar
from jaxacrobot.spec import FieldError

__all__ = [
    "Linkage",
    "Chambers",
    "ForceLoop",
    "PneumaticActuator",
    "ForceBandwidth",
    "cylinder_angle",
    "cylinder_length",
    "moment_arm",
    "moment_arm_slope",
    "piston_position",
    "piston_velocity",
    "q2_at_piston",
    "mid_stroke_q2",
    "torque_lag_rate",
    "chamber_volumes",
    "chamber_volume_rates",
    "piston_force",
    "force_limits",
    "torque_limits",
    "valve_mass_flows",
    "chamber_pressure_rates",
    "loop_gain",
    "force_law",
    "valve_command",
    "pressure_rates",
    "pressures_for_force",
    "force_bandwidth",
]

# Fraction of the largest possible moment arm min(C, F) below which |J| counts as "zero"
# when a q2 range is validated: a smaller arm needs a piston force F_d = tau / J beyond reason.
_J_MIN_FRACTION = 0.05
# Piston positions may exceed [0, stroke] by this much (m) at the q2 limits (float rounding);
# the same tolerance as the runtime's artifact check.
_STROKE_TOL = 1e-9


def _check_q2_range(v: dict) -> None:
    """Raise ``FieldError`` unless, over [q2_min, q2_max], J keeps one sign and the piston
    stays inside its stroke (S is monotonic there, so the two ends bound it)."""
    off = math.atan2(v["A"], v["B"]) - math.atan2(v["D"], v["E"])
    s_lo, s_hi = v["q2_min"] + off, v["q2_max"] + off
    k_lo = math.floor(s_lo / math.pi)
    C, F = v["C"], v["F"]
    if s_lo == k_lo * math.pi or math.floor(s_hi / math.pi) != k_lo or math.sin(s_hi) == 0.0:
        raise FieldError(
            "Linkage", "q2_max",
            f"the moment arm J(q2) vanishes in [q2_min, q2_max] = [{v['q2_min']}, {v['q2_max']}] rad: "
            f"s = q2 + a - d spans [{s_lo:.6g}, {s_hi:.6g}] rad, which reaches a multiple of pi")
    j_floor = _J_MIN_FRACTION * min(C, F)
    for name in ("q2_min", "q2_max"):
        s = v[name] + off
        S = math.sqrt(C**2 + F**2 - 2 * C * F * math.cos(s))
        J = C * F * math.sin(s) / S
        if abs(J) < j_floor:
            raise FieldError(
                "Linkage", name,
                f"moment arm |J({name} = {v[name]})| = {abs(J):.4g} m is below {_J_MIN_FRACTION:.0%} of "
                f"min(C, F) = {min(C, F)} m; narrow the q2 range")
        x = S - v["S0"]
        if not -_STROKE_TOL <= x <= v["stroke"] + _STROKE_TOL:
            raise FieldError(
                "Linkage", name,
                f"piston position x({name} = {v[name]}) = {x:.6g} m is outside [0, stroke = {v['stroke']}] m "
                "(check S0, stroke and the q2 range)")


@pytree
@dataclasses.dataclass(frozen=True)
class Linkage:
    """The cylinder's mounting linkage at joint 2 (paper Sec. III), SI units.

    The cylinder spans a mount on link 2 (the triangle with legs ``A``, ``B`` and hypotenuse
    ``C``) and a mount on link 1 (legs ``D``, ``E``, hypotenuse ``F``). Defaults: the example
    actuator of the runtime (``jaxacrobot.runtime._examples``), a 0.1 m stroke.

    Construction checks that over ``[q2_min, q2_max]`` the piston stays inside its stroke and
    the moment arm ``J`` keeps one sign with ``|J| >= 5 %`` of ``min(C, F)`` (the largest arm
    the linkage can have).
    """

    A: float = quantity(0.1, unit="m", bound="nonneg", doc="leg of the link-2 triangle, a = atan(A / B)")
    B: float = quantity(0.02, unit="m", bound="pos", doc="leg of the link-2 triangle")
    C: float = quantity(0.05, unit="m", bound="pos", doc="distance of the link-2 mount from joint 2")
    D: float = quantity(0.02, unit="m", bound="nonneg", doc="leg of the link-1 triangle, d = atan(D / E)")
    E: float = quantity(0.1, unit="m", bound="pos", doc="leg of the link-1 triangle")
    F: float = quantity(0.25, unit="m", bound="pos", doc="distance of the link-1 mount from joint 2 (a length)")
    S0: float = quantity(0.19, unit="m", bound="pos", doc="cylinder length mount to mount at piston x = 0")
    stroke: float = quantity(0.1, unit="m", bound="pos", doc="piston stroke; x stays in [0, stroke]")
    q2_min: float = quantity(-1.0, unit="rad", doc="lower end of the working range of q2")
    q2_max: float = quantity(1.0, unit="rad", doc="upper end of the working range of q2")

    def __post_init__(self):
        if not check_quantities(self) or is_batched(self):
            return  # traced or batched: each member was checked where it was made
        if not self.q2_min < self.q2_max:
            raise FieldError("Linkage", "q2_max", f"must exceed q2_min = {self.q2_min} rad, got {self.q2_max}")
        _check_q2_range({f.name: float(getattr(self, f.name)) for f in dataclasses.fields(self)})

    @property
    def q2_range(self) -> tuple[Scalar, Scalar]:
        """Working range ``(q2_min, q2_max)`` of joint 2 (rad)."""
        return self.q2_min, self.q2_max


@pytree
@dataclasses.dataclass(frozen=True)
class Chambers:
    """The cylinder's two chambers, the air and the servo-valve (paper Sec. VI), SI units.

    Defaults: a 27 mm bore / 10 mm rod cylinder, 6 bar absolute supply, 4 g/s valve.
    """

    A1: float = quantity(math.pi * 0.027**2 / 4, unit="m^2", bound="pos",
                         doc="piston area on side 1, the cap side that grows with x")
    A2: float = quantity(math.pi * (0.027**2 - 0.010**2) / 4, unit="m^2", bound="pos",
                         doc="piston area on side 2, the rod side (A1 - A0 for a single rod)")
    A0: float = quantity(math.pi * 0.010**2 / 4, unit="m^2", bound="nonneg", doc="rod area, exposed to atmosphere")
    V10: float = quantity(2e-5, unit="m^3", bound="pos", doc="dead volume of side 1 (ports, plumbing)")
    V20: float = quantity(2e-5, unit="m^3", bound="pos", doc="dead volume of side 2")
    P0: float = quantity(1.013e5, unit="Pa", bound="pos", doc="atmospheric (exhaust) pressure, absolute")
    Ps: float = quantity(6e5, unit="Pa", bound="pos", doc="supply pressure, absolute; Ps > P0")
    k: float = quantity(1.4, unit="1", bound="pos", doc="ratio of specific heats c_p / c_v (air 1.4)")
    R_gas: float = quantity(287.0, unit="J/(kg K)", bound="pos", doc="specific gas constant (air 287)")
    T: float = quantity(293.0, unit="K", bound="pos", doc="gas temperature")
    c1: float = quantity(0.004, unit="kg/s", bound="pos", doc="valve mass flow at full command, mdot1 = c1 u_v")
    p_band: float = quantity(5e3, unit="Pa", bound="pos",
                             doc="pressure drop over which a port's flow fades to zero (see valve_mass_flows)")

    def __post_init__(self):
        if not check_quantities(self) or is_batched(self):
            return
        if not self.Ps > self.P0:
            raise FieldError("Chambers", "Ps", f"supply must exceed P0 = {self.P0} Pa, got {self.Ps}")
        if not self.k > 1:
            raise FieldError("Chambers", "k", f"ratio of specific heats must be > 1, got {self.k}")

    @property
    def k1(self) -> Scalar:
        """``k R_gas T c1``: force rate per unit valve command and unit ``(A1/V1 + A2/V2)`` (N m/s)."""
        return self.k * self.R_gas * self.T * self.c1


@pytree
@dataclasses.dataclass(frozen=True)
class ForceLoop:
    """The feedback-linearizing force loop of eq. (11) and the valve saturation."""

    kp: float = quantity(2 * math.pi * 10.0, unit="1/s", bound="pos",
                         doc="force-loop rate: with the model matched the force error decays as exp(-kp t)")
    kv: float = quantity(1.0, unit="1", bound="nonneg", doc="fraction of the piston-motion feed-forward applied")
    valve_max: float = quantity(1.0, unit="1", bound="unit", doc="valve command saturation")

    def __post_init__(self):
        check_quantities(self)


@pytree
@dataclasses.dataclass(frozen=True)
class PneumaticActuator:
    """Pneumatic cylinder, servo-valve and force loop driving joint 2, in its physical parts.

    The defaults are the example actuator of the runtime (``jaxacrobot.runtime._examples``):
    the paper's 10 Hz force loop (Sec. VI) on a 27 mm bore cylinder; :func:`jaxacrobot.model.robot`
    builds the one fitted to the paper's robot. ``dataclasses.replace`` re-validates, e.g.
    ``dataclasses.replace(act, loop=dataclasses.replace(act.loop, kp=3.7))``.

    Attributes:
        linkage: the mounting geometry and the q2 working range (:class:`Linkage`).
        chambers: areas, volumes, the air and the valve (:class:`Chambers`).
        loop: the force loop's rate, feed-forward and valve limit (:class:`ForceLoop`).
    """

    linkage: Linkage = Linkage()
    chambers: Chambers = Chambers()
    loop: ForceLoop = ForceLoop()

    def __post_init__(self):
        for name, cls in (("linkage", Linkage), ("chambers", Chambers), ("loop", ForceLoop)):
            if not isinstance(getattr(self, name), cls):
                raise FieldError("PneumaticActuator", name,
                                 f"expected a {cls.__name__}, got {type(getattr(self, name)).__name__}")

    @property
    def q2_range(self) -> tuple[Scalar, Scalar]:
        """Working range ``(q2_min, q2_max)`` of joint 2 (rad)."""
        return self.linkage.q2_range

    def runtime_groups(self) -> dict:
        """The artifact groups of the numpy runtime (:mod:`jaxacrobot.runtime.artifact`).

        Returns:
            ``{"cylinder": {A..F, S0, stroke}, "pneumatic": {A1, A2, A0, V10, V20, P0, Ps, k,
            R_gas, T, c1}, "force_loop": {kp, kv}, "limits": {valve_max, q2_min, q2_max}}``.
        """
        lk, ch, lp = self.linkage, self.chambers, self.loop
        pick = lambda obj, names: {n: float(getattr(obj, n)) for n in names}
        return {
            "cylinder": pick(lk, ("A", "B", "C", "D", "E", "F", "S0", "stroke")),
            "pneumatic": pick(ch, ("A1", "A2", "A0", "V10", "V20", "P0", "Ps", "k", "R_gas", "T", "c1")),
            "force_loop": pick(lp, ("kp", "kv")),
            "limits": {**pick(lp, ("valve_max",)), **pick(lk, ("q2_min", "q2_max"))},
        }


# ---------------------------------------------------------------------------------------
# Cylinder kinematics (Sec. III)
# ---------------------------------------------------------------------------------------


def cylinder_angle(act: PneumaticActuator, q2: Scalar) -> Array:
    """Angle ``s = q2 + a - d`` at joint 2 between the two cylinder mounts (rad)."""
    lk = act.linkage
    a = jnp.arctan2(lk.A, lk.B)
    d = jnp.arctan2(lk.D, lk.E)
    return q2 + a - d


def cylinder_length(act: PneumaticActuator, q2: Scalar) -> Array:
    """Cylinder length ``S(q2) = sqrt(C^2 + F^2 - 2 C F cos s)`` mount to mount (m)."""
    lk = act.linkage
    s = cylinder_angle(act, q2)
    return jnp.sqrt(lk.C**2 + lk.F**2 - 2 * lk.C * lk.F * jnp.cos(s))


def moment_arm(act: PneumaticActuator, q2: Scalar) -> Array:
    """Moment arm ``J(q2) = dS/dq2 = C F sin(s) / S`` (m): ``tau2 = J F``, ``xdot = J q2dot``."""
    lk = act.linkage
    s = cylinder_angle(act, q2)
    return lk.C * lk.F * jnp.sin(s) / cylinder_length(act, q2)


def moment_arm_slope(act: PneumaticActuator, q2: Scalar) -> Array:
    """``dJ/dq2 = (C F cos s - J^2) / S`` (m/rad), from differentiating ``J = C F sin(s) / S``
    with ``dS/dq2 = J``."""
    lk = act.linkage
    s = cylinder_angle(act, q2)
    S = cylinder_length(act, q2)
    J = lk.C * lk.F * jnp.sin(s) / S
    return (lk.C * lk.F * jnp.cos(s) - J**2) / S


def piston_position(act: PneumaticActuator, q2: Scalar) -> Array:
    """Piston position ``x = S(q2) - S0`` (m); in ``[0, stroke]`` over the q2 range."""
    lk = act.linkage
    return cylinder_length(act, q2) - lk.S0


def piston_velocity(act: PneumaticActuator, q2: Scalar, q2dot: Scalar) -> Array:
    """Piston velocity ``xdot = J(q2) q2dot`` (m/s)."""
    return moment_arm(act, q2) * q2dot


def q2_at_piston(act: PneumaticActuator, x: Scalar) -> Array:
    """Inverse kinematics: the ``q2`` in the working range's branch with piston position ``x``.

    ``cos s = (C^2 + F^2 - S^2) / (2 C F)`` with ``S = S0 + x``; of the solutions, the one
    with ``s`` in the same half-turn ``[k pi, (k + 1) pi]`` as the q2 range.

    Args:
        act: actuator.
        x: piston position (m).

    Returns:
        q2 (rad); NaN when no linkage pose has that cylinder length.
    """
    lk = act.linkage
    S = lk.S0 + x
    cos_s = (lk.C**2 + lk.F**2 - S**2) / (2 * lk.C * lk.F)
    base = jnp.arccos(cos_s)  # in [0, pi]
    s_mid = cylinder_angle(act, 0.5 * (lk.q2_min + lk.q2_max))
    k = jnp.floor(s_mid / jnp.pi)
    # even half-turn: s = 2 pi m + base; odd: s = 2 pi m + 2 pi - base  (k = 2m or 2m+1)
    m = jnp.floor(k / 2)
    odd = k - 2 * m
    s = 2 * jnp.pi * m + jnp.where(odd > 0.5, 2 * jnp.pi - base, base)
    return s - cylinder_angle(act, 0.0)


def mid_stroke_q2(act: PneumaticActuator) -> Array:
    """``q2`` at which the piston is at mid-stroke, ``x = stroke / 2`` (rad)."""
    lk = act.linkage
    return q2_at_piston(act, 0.5 * lk.stroke)


# ---------------------------------------------------------------------------------------
# Torque lag (Sec. IV eq. 5, corrected)
# ---------------------------------------------------------------------------------------


def torque_lag_rate(
    act: PneumaticActuator, q2: Scalar, q2dot: Scalar, tau2: Scalar, u: Scalar
) -> Array:
    """Joint-torque rate of the force-controlled cylinder, ``tau2dot`` (N m/s).

    ``tau2 = J F`` and ``Fdot = -kp (F - F_d)`` give
    ``tau2dot = tau2 (Jdot / J - kp) + kp u`` with ``u = J F_d`` and ``Jdot = (dJ/dq2) q2dot``.

    Args:
        act: actuator (``kp`` and the linkage are used).
        q2, q2dot: joint-2 angle (rad) and rate (rad/s).
        tau2: joint-2 torque (N m).
        u: torque command ``J F_d`` (N m).
    """
    lp = act.loop
    J = moment_arm(act, q2)
    J_dot = moment_arm_slope(act, q2) * q2dot  # arm change as the linkage moves
    return tau2 * (J_dot / J - lp.kp) + lp.kp * u


# ---------------------------------------------------------------------------------------
# Chamber pressures (Sec. VI)
# ---------------------------------------------------------------------------------------


def chamber_volumes(act: PneumaticActuator, x: Scalar) -> tuple[Array, Array]:
    """``V1 = A1 x + V10`` and ``V2 = A2 (stroke - x) + V20`` (m^3)."""
    lk, ch = act.linkage, act.chambers
    return ch.A1 * x + ch.V10, ch.A2 * (lk.stroke - x) + ch.V20


def chamber_volume_rates(act: PneumaticActuator, xdot: Scalar) -> tuple[Array, Array]:
    """``V1dot = A1 xdot`` and ``V2dot = -A2 xdot`` (m^3/s)."""
    ch = act.chambers
    return ch.A1 * xdot, -ch.A2 * xdot


def piston_force(act: PneumaticActuator, P1: Scalar, P2: Scalar) -> Array:
    """Net force of the air on the piston ``F = P1 A1 - P2 A2 - P0 A0`` (N, absolute Pa in)."""
    ch = act.chambers
    return P1 * ch.A1 - P2 * ch.A2 - ch.P0 * ch.A0


def force_limits(act: PneumaticActuator) -> tuple[Array, Array]:
    """The piston force the supply can produce, ``(F_min, F_max)`` (N): ``F_min < 0 < F_max``.

    The valve connects each chamber to the supply ``Ps`` or to the exhaust ``P0`` (absolute
    pressures; :func:`valve_mass_flows` never drives a chamber past either), so ``P1, P2`` lie
    in ``[P0, Ps]`` and :func:`piston_force` ``F = P1 A1 - P2 A2 - P0 A0`` is largest with side 1
    at the supply and side 2 exhausted, and smallest the other way round:

    * ``F_max = Ps A1 - P0 (A2 + A0)``: pushing, ``(Ps - P0) A1`` for a single-rod cylinder
      (``A1 = A2 + A0``): the *gauge* supply pressure on the full bore;
    * ``F_min = P0 (A1 - A0) - Ps A2``: pulling, ``-(Ps - P0) A2``: the gauge supply pressure
      on the rod-side annulus.

    For ``robot()`` (27 mm bore, 10 mm rod, 6 bar absolute supply) that is +285.5 N and
    -246.4 N. Piston motion with a shut valve can compress a chamber past ``Ps`` (the
    pneumatic plant models it); a force-controlled cylinder cannot *command* more.
    """
    ch = act.chambers
    f_max = ch.Ps * ch.A1 - ch.P0 * (ch.A2 + ch.A0)
    f_min = ch.P0 * (ch.A1 - ch.A0) - ch.Ps * ch.A2
    return f_min, f_max


def torque_limits(act: PneumaticActuator, q2: Scalar, force: Scalar | None = None) -> tuple[Array, Array]:
    """The joint torques the cylinder can produce at ``q2``, ``(tau_min, tau_max)`` (N m).

    ``tau2 = J(q2) F`` with ``F`` in :func:`force_limits` (or in ``[-force, force]`` when
    ``force`` (N) is given): the interval ``J [F_min, F_max]``, ordered whatever the sign of
    the moment arm. It contains 0 and shrinks to it where ``J`` vanishes.
    """
    f_min, f_max = force_limits(act) if force is None else (-force, force)
    J = moment_arm(act, q2)
    a, b = J * f_min, J * f_max
    return jnp.minimum(a, b), jnp.maximum(a, b)


def _port(act: PneumaticActuator, dp: Scalar) -> Array:
    """Flow fraction through an open port with pressure drop ``dp`` (Pa): 1 beyond ``p_band``,
    fading linearly to 0 (and reversing) as the drop vanishes (changes sign)."""
    ch = act.chambers
    return jnp.clip(dp / ch.p_band, -1.0, 1.0)


def valve_mass_flows(
    act: PneumaticActuator, u_v: Scalar, P1: Scalar, P2: Scalar
) -> tuple[Array, Array]:
    """Mass flows into the chambers, ``(mdot1, mdot2)`` (kg/s), for valve command ``u_v``.

    Paper eq. (8), ``mdot1 = c1 u_v = -mdot2``, where both ports have a pressure drop of at
    least ``p_band``. A positive command connects side 1 to the supply and side 2 to the
    exhaust (a negative one the reverse); the flow through each open port scales with
    ``clip(dp / p_band, -1, 1)`` of its pressure drop ``dp`` (supply minus chamber, or
    chamber minus exhaust). So the valve never pushes a chamber past the pressure of the
    port it is connected to: flow into a chamber stops as its pressure reaches ``Ps`` and
    out of it as it reaches ``P0`` (and reverses beyond). Piston motion with a closed valve
    can still compress a chamber above ``Ps``, as on the real cylinder. The clip keeps the
    law exact in the operating range; it is continuous and piecewise linear in the pressures.

    Args:
        act: actuator.
        u_v: valve command, already saturated (dimensionless).
        P1, P2: chamber pressures, absolute (Pa).
    """
    ch = act.chambers
    u_pos = jnp.maximum(u_v, 0.0)
    u_neg = jnp.minimum(u_v, 0.0)
    # u_v > 0: side 1 from the supply, side 2 to the exhaust; u_v < 0: the reverse
    mdot1 = ch.c1 * (u_pos * _port(act, ch.Ps - P1) + u_neg * _port(act, P1 - ch.P0))
    mdot2 = -ch.c1 * (u_pos * _port(act, P2 - ch.P0) + u_neg * _port(act, ch.Ps - P2))
    return mdot1, mdot2


def chamber_pressure_rates(
    act: PneumaticActuator,
    x: Scalar,
    xdot: Scalar,
    P1: Scalar,
    P2: Scalar,
    mdot1: Scalar,
    mdot2: Scalar,
) -> tuple[Array, Array]:
    """Adiabatic chamber pressure rates, paper eqs. (6)-(7) (Pa/s).

    ``Pdot_i = k (mdot_i R_gas T / V_i - P_i Vdot_i / V_i)``: the first term is the gas the
    valve adds, the second the compression by the piston. With no flow it conserves
    ``P_i V_i^k``.

    Args:
        act: actuator.
        x, xdot: piston position (m) and velocity (m/s).
        P1, P2: chamber pressures, absolute (Pa).
        mdot1, mdot2: mass flows into the chambers (kg/s).
    """
    ch = act.chambers
    V1, V2 = chamber_volumes(act, x)
    V1_dot, V2_dot = chamber_volume_rates(act, xdot)
    P1_dot = ch.k * (mdot1 * ch.R_gas * ch.T / V1 - P1 * V1_dot / V1)
    P2_dot = ch.k * (mdot2 * ch.R_gas * ch.T / V2 - P2 * V2_dot / V2)
    return P1_dot, P2_dot


# ---------------------------------------------------------------------------------------
# Force law (Sec. VI eq. 11, corrected)
# ---------------------------------------------------------------------------------------


def loop_gain(act: PneumaticActuator, x: Scalar) -> Array:
    """Nonlinear loop gain ``kg(x) = V1 V2 / (A1 V2 + A2 V1)`` (m); largest near mid-stroke."""
    ch = act.chambers
    V1, V2 = chamber_volumes(act, x)
    return V1 * V2 / (ch.A1 * V2 + ch.A2 * V1)


def force_law(
    act: PneumaticActuator, x: Scalar, xdot: Scalar, P1: Scalar, P2: Scalar, F_d: Scalar
) -> Array:
    """Feedback-linearizing valve command, before saturation (eq. 11, corrected).

    ``u_v = kg(x) [ -(kp/k1) (F - F_d) + kv (k/k1) (P1 V1dot A1 / V1 - P2 V2dot A2 / V2) ]``
    with ``k1 = k R_gas T c1``. With ``kv = 1``, no saturation and the flows of eq. (8) it
    makes ``Fdot = -kp (F - F_d)`` exactly, whatever the piston does.

    Args:
        act: actuator.
        x, xdot: piston position (m) and velocity (m/s).
        P1, P2: chamber pressures, absolute (Pa).
        F_d: desired piston force (N).

    Returns:
        Valve command (dimensionless), unsaturated; see :func:`valve_command`.
    """
    ch, lp = act.chambers, act.loop
    V1, V2 = chamber_volumes(act, x)
    V1_dot, V2_dot = chamber_volume_rates(act, xdot)
    error = piston_force(act, P1, P2) - F_d  # force error (N)
    motion = P1 * V1_dot * ch.A1 / V1 - P2 * V2_dot * ch.A2 / V2  # compression by the piston
    return loop_gain(act, x) * (-(lp.kp / ch.k1) * error + lp.kv * (ch.k / ch.k1) * motion)


def valve_command(
    act: PneumaticActuator, x: Scalar, xdot: Scalar, P1: Scalar, P2: Scalar, F_d: Scalar
) -> Array:
    """:func:`force_law` saturated to ``[-valve_max, valve_max]``: what reaches the valve."""
    lp = act.loop
    u = force_law(act, x, xdot, P1, P2, F_d)
    return jnp.clip(u, -lp.valve_max, lp.valve_max)


def pressure_rates(
    act: PneumaticActuator, q2: Scalar, q2dot: Scalar, P1: Scalar, P2: Scalar, F_d: Scalar
) -> tuple[Array, Array]:
    """Chamber pressure rates with the force loop closed, at joint angle/rate ``q2, q2dot``.

    Linkage -> piston state, force law -> saturated valve command -> port flows -> eqs. (6)-(7).

    Args:
        act: actuator.
        q2, q2dot: joint-2 angle (rad) and rate (rad/s).
        P1, P2: chamber pressures, absolute (Pa).
        F_d: desired piston force (N).

    Returns:
        ``(P1dot, P2dot)`` (Pa/s).
    """
    x = piston_position(act, q2)
    xdot = piston_velocity(act, q2, q2dot)
    u_v = valve_command(act, x, xdot, P1, P2, F_d)
    mdot1, mdot2 = valve_mass_flows(act, u_v, P1, P2)
    return chamber_pressure_rates(act, x, xdot, P1, P2, mdot1, mdot2)


def pressures_for_force(
    act: PneumaticActuator, F: Scalar, p_mean: Scalar | None = None
) -> tuple[Array, Array]:
    """Chamber pressures giving piston force ``F`` about a mean pressure (Pa).

    The force fixes only ``P1 A1 - P2 A2``; the split is chosen as ``P1 = p_mean + dF / (2 A1)``,
    ``P2 = p_mean - dF / (2 A2)`` with ``dF = F + P0 A0 - p_mean (A1 - A2)``.

    Args:
        act: actuator.
        F: piston force (N).
        p_mean: mean pressure (Pa, absolute); default the middle of ``[P0, Ps]``.
    """
    ch = act.chambers
    if p_mean is None:
        p_mean = 0.5 * (ch.P0 + ch.Ps)
    dF = F + ch.P0 * ch.A0 - p_mean * (ch.A1 - ch.A2)
    return p_mean + dF / (2 * ch.A1), p_mean - dF / (2 * ch.A2)


# ---------------------------------------------------------------------------------------
# Force-loop bandwidth
# ---------------------------------------------------------------------------------------


class ForceBandwidth(NamedTuple):
    """Result of :func:`force_bandwidth`.

    Attributes:
        hz: -3 dB frequency of the small-signal ``F / F_d`` response (Hz).
        dc_gain: ``|F / F_d|`` at zero frequency (1 when the loop is matched).
        poles: (2,) complex eigenvalues of the linearized pressure dynamics (1/s): ``-kp``
            when matched, and 0 for the total air mass, which the force loop neither moves
            nor sees (it cancels from ``F / F_d``).
        slew_rate: largest force rate the valve can deliver there, ``valve_max k1 (A1/V1 +
            A2/V2)`` (N/s).
        full_power_amplitude: largest force amplitude a sinusoid at ``hz`` can have without
            saturating the valve, ``slew_rate / (2 pi hz)`` (N).
    """

    hz: Array
    dc_gain: Array
    poles: Array
    slew_rate: Array
    full_power_amplitude: Array


def force_bandwidth(
    act: PneumaticActuator, q2: Scalar | None = None, F0: Scalar = 0.0
) -> ForceBandwidth:
    """Force-loop bandwidth from a small-signal linearization with the link held still.

    Linearizes ``(P1, P2)`` dynamics (:func:`pressure_rates` with ``q2dot = 0``) about the
    pressures that hold ``F0`` (:func:`pressures_for_force`), input ``F_d``, output ``F``, and
    finds the -3 dB point of ``|F / F_d|(j w)`` relative to its zero-frequency value by
    bisection. With the model matched the response is ``kp / (s + kp)``, so ``hz = kp / 2 pi``.

    Args:
        act: actuator.
        q2: joint angle (rad); default mid-stroke (:func:`mid_stroke_q2`).
        F0: piston force about which to linearize (N).

    Returns:
        :class:`ForceBandwidth`.
    """
    ch, lp = act.chambers, act.loop
    if q2 is None:
        q2 = mid_stroke_q2(act)
    P10, P20 = pressures_for_force(act, F0)
    z0 = jnp.stack([P10, P20])

    def f(z, F_d):
        return jnp.stack(pressure_rates(act, q2, 0.0, z[0], z[1], F_d))

    F_d0 = piston_force(act, P10, P20)
    A = jax.jacfwd(f, argnums=0)(z0, F_d0)  # (2, 2) 1/s
    B = jax.jacfwd(f, argnums=1)(z0, F_d0)  # (2,) Pa/(s N)
    C = jnp.stack([ch.A1, -ch.A2])  # F = C P + const

    cdt = jnp.complex128 if A.dtype == jnp.float64 else jnp.complex64
    Ac, Bc, Cc = A.astype(cdt), B.astype(cdt), C.astype(cdt)
    eye = jnp.eye(2, dtype=cdt)

    def gain(w):
        s = jax.lax.complex(jnp.zeros_like(w), w)  # j w
        return jnp.abs(Cc @ jnp.linalg.solve(s * eye - Ac, Bc))

    # A is singular: the total air mass (P1 V1 + P2 V2 at rest) is a mode at s = 0 that the
    # loop neither excites nor sees, so the "DC" gain is taken at a frequency far below kp.
    dc = gain(1e-6 * jnp.ones_like(A[0, 0]))
    target = dc / jnp.sqrt(2.0)

    # the gain is monotonic for this 2-state low-pass; bracket then bisect in log w
    def body(_, lohi):
        lo, hi = lohi
        mid = jnp.sqrt(lo * hi)
        above = gain(mid) > target
        return jnp.where(above, mid, lo), jnp.where(above, hi, mid)

    w0 = jnp.ones_like(A[0, 0])
    lo, hi = jax.lax.fori_loop(0, 200, body, (1e-3 * w0, 1e7 * w0))
    w_bw = jnp.sqrt(lo * hi)
    V1, V2 = chamber_volumes(act, piston_position(act, q2))
    slew = lp.valve_max * ch.k1 * (ch.A1 / V1 + ch.A2 / V2)
    hz = w_bw / (2 * jnp.pi)
    return ForceBandwidth(
        hz=hz,
        dc_gain=dc,
        poles=jnp.linalg.eigvals(A),
        slew_rate=slew,
        full_power_amplitude=slew / w_bw,
    )
