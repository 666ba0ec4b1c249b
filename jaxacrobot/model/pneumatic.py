"""Pneumatic joint-2 actuator: cylinder linkage, torque lag, chamber pressures, force law.

Paper Sec. III (cylinder kinematics), Sec. IV eq. (5) (torque lag) and Sec. VI (chamber
pressures and the feedback-linearizing force law), with the DESIGN.md errata applied:

* ``F`` of the cylinder triangle is a length (m), not a force.
* Torque lag: ``tau2dot = tau2 (Jdot / J - kp) + kp u`` with ``u = J F_d`` and
  ``Jdot = (dJ/dq2) q2dot``; it follows from ``tau2 = J F`` and ``Fdot = -kp (F - F_d)``.
* Force law (eq. 11): the velocity terms are ``P1 V1dot A1 / V1 - P2 V2dot A2 / V2``.

Sign conventions: the piston position ``x = S(q2) - S0`` grows with the cylinder length
``S``; side 1 (full bore, area ``A1``) grows with ``x``; the piston force
``F = P1 A1 - P2 A2 - P0 A0`` (absolute pressures, Pa) pushes ``x`` up, so the joint torque
``tau2 = J F`` with ``J = dS/dq2`` (virtual work). The valve command ``u_v`` in
``[-1, 1]`` feeds side 1 from the supply and vents side 2 when positive.

The numpy runtime (:mod:`jaxacrobot.runtime.balance`) implements the same formulas with the
same names; :meth:`PneumaticActuator.runtime_groups` gives its artifact fields.

Every function is pure and works under ``jit``, ``vmap`` and ``grad``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxacrobot._types import Array, Scalar

__all__ = [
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

# (unit, kind) for every field; "pos" > 0, "nonneg" >= 0, "any" finite, "unit" in (0, 1].
_FIELDS = {
    # cylinder linkage (Sec. III)
    "A": ("m", "nonneg"),
    "B": ("m", "pos"),
    "C": ("m", "pos"),
    "D": ("m", "nonneg"),
    "E": ("m", "pos"),
    "F": ("m", "pos"),
    "S0": ("m", "pos"),
    "stroke": ("m", "pos"),
    "q2_min": ("rad", "any"),
    "q2_max": ("rad", "any"),
    # cylinder and valve (Sec. VI)
    "A1": ("m^2", "pos"),
    "A2": ("m^2", "pos"),
    "A0": ("m^2", "nonneg"),
    "V10": ("m^3", "pos"),
    "V20": ("m^3", "pos"),
    "P0": ("Pa", "pos"),
    "Ps": ("Pa", "pos"),
    "k": ("1", "pos"),
    "R_gas": ("J/(kg K)", "pos"),
    "T": ("K", "pos"),
    "c1": ("kg/s", "pos"),
    "p_band": ("Pa", "pos"),
    # force loop (eq. 11)
    "kp": ("1/s", "pos"),
    "kv": ("1", "nonneg"),
    "valve_max": ("1", "unit"),
}


@dataclasses.dataclass(frozen=True)
class PneumaticActuator:
    """Pneumatic cylinder, servo-valve and force loop driving joint 2 (SI units).

    The defaults are the example actuator of the runtime (``jaxacrobot.runtime._examples``):
    a 27 mm bore / 10 mm rod cylinder of 0.1 m stroke, 6 bar absolute supply, the loop at
    ``kp = 2 pi 10`` 1/s (the paper's 10 Hz force loop, Sec. VI). :func:`jaxacrobot.model.robot`
    builds the one fitted to the paper's robot.

    Attributes:
        A, B: legs of the link-2 triangle, ``a = atan(A / B)`` (m).
        C: distance of the link-2 cylinder mount from joint 2 (m).
        D, E: legs of the link-1 triangle, ``d = atan(D / E)`` (m).
        F: distance of the link-1 cylinder mount from joint 2 (m); a length, not a force.
        S0: cylinder length (mount to mount) at piston position ``x = 0`` (m).
        stroke: piston stroke (m); ``x`` must stay in ``[0, stroke]``.
        q2_min, q2_max: working range of ``q2`` (rad), the ``q2_range``. Construction checks
            that over it the piston stays inside its stroke and the moment arm ``J`` keeps
            one sign with ``|J| >= 5 % of min(C, F)`` (the largest arm the linkage can have).
        A1: piston area on side 1, the cap side that grows with ``x`` (m^2).
        A2: piston area on side 2, the rod side (m^2); ``A1 - A0`` for a single rod.
        A0: rod area, exposed to atmosphere (m^2).
        V10, V20: dead volumes of sides 1 and 2 at the stroke ends: ports and plumbing (m^3).
        P0: atmospheric (exhaust) pressure, absolute (Pa).
        Ps: supply pressure, absolute (Pa); ``Ps > P0``.
        k: ratio of specific heats c_p / c_v (1.4 for air).
        R_gas: specific gas constant (287 J/(kg K) for air).
        T: gas temperature (K).
        c1: valve mass flow at full command, ``mdot1 = c1 u_v`` (kg/s).
        p_band: pressure band (Pa) over which a port's flow fades to zero: flow through an
            open port scales with ``clip(dp / p_band, -1, 1)``, ``dp`` the pressure drop across
            the port, so the valve never drives a chamber past the supply or exhaust pressure
            it is connected to (see :func:`valve_mass_flows`).
        kp: force-loop rate (1/s): with the model matched the force error decays as
            ``exp(-kp t)``; the small-signal force bandwidth is ``kp / (2 pi)`` Hz.
        kv: fraction of the piston-motion feed-forward applied (1 = exact cancellation).
        valve_max: valve command saturation, in (0, 1].

    Construction rejects bad values with a ``ValueError`` naming the field; tracers (inside
    ``jit``/``grad``/``vmap``) are not checked. ``dataclasses.replace`` re-validates.
    """

    A: float = 0.1
    B: float = 0.02
    C: float = 0.05
    D: float = 0.02
    E: float = 0.1
    F: float = 0.25
    S0: float = 0.19
    stroke: float = 0.1
    q2_min: float = -1.0
    q2_max: float = 1.0
    A1: float = math.pi * 0.027**2 / 4
    A2: float = math.pi * (0.027**2 - 0.010**2) / 4
    A0: float = math.pi * 0.010**2 / 4
    V10: float = 2e-5
    V20: float = 2e-5
    P0: float = 1.013e5
    Ps: float = 6e5
    k: float = 1.4
    R_gas: float = 287.0
    T: float = 293.0
    c1: float = 0.004
    p_band: float = 5e3
    kp: float = 2 * math.pi * 10.0
    kv: float = 1.0
    valve_max: float = 1.0

    def __post_init__(self):
        values = {}
        for name, (unit, kind) in _FIELDS.items():
            value = getattr(self, name)
            if isinstance(value, jax.core.Tracer):
                return  # traced: validated where the concrete value was made
            arr = np.asarray(value)
            if arr.dtype.kind not in "fiu":
                raise ValueError(f"PneumaticActuator.{name}: expected a real number ({unit}), got {value!r}")
            if arr.ndim:
                return  # batched parameters: each member was checked when built
            if not np.isfinite(arr):
                raise ValueError(f"PneumaticActuator.{name}: must be finite, got {value!r}")
            if kind == "pos" and not arr > 0:
                raise ValueError(f"PneumaticActuator.{name}: must be > 0 ({unit}), got {value!r}")
            if kind == "nonneg" and not arr >= 0:
                raise ValueError(f"PneumaticActuator.{name}: must be >= 0 ({unit}), got {value!r}")
            if kind == "unit" and not 0 < arr <= 1:
                raise ValueError(f"PneumaticActuator.{name}: must be in (0, 1], got {value!r}")
            values[name] = float(arr)
        v = values
        if not v["Ps"] > v["P0"]:
            raise ValueError(f"PneumaticActuator.Ps: supply must exceed P0 = {v['P0']} Pa, got {v['Ps']}")
        if not v["k"] > 1:
            raise ValueError(f"PneumaticActuator.k: ratio of specific heats must be > 1, got {v['k']}")
        if not v["q2_min"] < v["q2_max"]:
            raise ValueError(
                f"PneumaticActuator.q2_max: must exceed q2_min = {v['q2_min']} rad, got {v['q2_max']}"
            )
        _check_q2_range(v)

    @property
    def q2_range(self) -> tuple[Scalar, Scalar]:
        """Working range ``(q2_min, q2_max)`` of joint 2 (rad)."""
        return self.q2_min, self.q2_max

    @property
    def k1(self) -> Scalar:
        """``k R_gas T c1``: force rate per unit valve command and unit ``(A1/V1 + A2/V2)`` (N m/s)."""
        return self.k * self.R_gas * self.T * self.c1

    def to_dict(self) -> dict:
        """Field name -> float (concrete parameters only)."""
        return {name: float(getattr(self, name)) for name in _FIELDS}

    @staticmethod
    def units() -> dict:
        """Field name -> SI unit string."""
        return {name: unit for name, (unit, _) in _FIELDS.items()}

    def runtime_groups(self) -> dict:
        """The artifact groups of the numpy runtime (:mod:`jaxacrobot.runtime.artifact`).

        Returns:
            ``{"cylinder": {A..F, S0, stroke}, "pneumatic": {A1, A2, A0, V10, V20, P0, Ps, k,
            R_gas, T, c1}, "force_loop": {kp, kv}, "limits": {valve_max, q2_min, q2_max}}``.
        """
        d = self.to_dict()
        pick = lambda names: {n: d[n] for n in names}
        return {
            "cylinder": pick(("A", "B", "C", "D", "E", "F", "S0", "stroke")),
            "pneumatic": pick(("A1", "A2", "A0", "V10", "V20", "P0", "Ps", "k", "R_gas", "T", "c1")),
            "force_loop": pick(("kp", "kv")),
            "limits": pick(("valve_max", "q2_min", "q2_max")),
        }


def _flatten(a):
    return tuple(getattr(a, n) for n in _FIELDS), None


def _unflatten(_, leaves):
    # Bypass __init__: leaves may be tracers, None or sentinels during transformations.
    obj = object.__new__(PneumaticActuator)
    for name, leaf in zip(_FIELDS, leaves):
        object.__setattr__(obj, name, leaf)
    return obj


jax.tree_util.register_pytree_node(PneumaticActuator, _flatten, _unflatten)


def _check_q2_range(v: dict) -> None:
    """Raise ``ValueError`` unless, over [q2_min, q2_max], J keeps one sign and the piston
    stays inside its stroke (S is monotonic there, so the two ends bound it)."""
    off = math.atan2(v["A"], v["B"]) - math.atan2(v["D"], v["E"])
    s_lo, s_hi = v["q2_min"] + off, v["q2_max"] + off
    k_lo = math.floor(s_lo / math.pi)
    C, F = v["C"], v["F"]
    if s_lo == k_lo * math.pi or math.floor(s_hi / math.pi) != k_lo or math.sin(s_hi) == 0.0:
        raise ValueError(
            f"PneumaticActuator.q2_range: the moment arm J(q2) vanishes in [q2_min, q2_max] = "
            f"[{v['q2_min']}, {v['q2_max']}] rad: s = q2 + a - d spans [{s_lo:.6g}, {s_hi:.6g}] "
            "rad, which reaches a multiple of pi"
        )
    j_floor = _J_MIN_FRACTION * min(C, F)
    for name in ("q2_min", "q2_max"):
        s = v[name] + off
        S = math.sqrt(C**2 + F**2 - 2 * C * F * math.cos(s))
        J = C * F * math.sin(s) / S
        if abs(J) < j_floor:
            raise ValueError(
                f"PneumaticActuator.{name}: moment arm |J({name} = {v[name]})| = {abs(J):.4g} m is "
                f"below {_J_MIN_FRACTION:.0%} of min(C, F) = {min(C, F)} m; narrow the q2 range"
            )
        x = S - v["S0"]
        if not -_STROKE_TOL <= x <= v["stroke"] + _STROKE_TOL:
            raise ValueError(
                f"PneumaticActuator.{name}: piston position x({name} = {v[name]}) = {x:.6g} m is "
                f"outside [0, stroke = {v['stroke']}] m (check S0, stroke and the q2 range)"
            )


# ---------------------------------------------------------------------------------------
# Cylinder kinematics (Sec. III)
# ---------------------------------------------------------------------------------------


def cylinder_angle(act: PneumaticActuator, q2: Scalar) -> Array:
    """Angle ``s = q2 + a - d`` at joint 2 between the two cylinder mounts (rad)."""
    a = jnp.arctan2(act.A, act.B)
    d = jnp.arctan2(act.D, act.E)
    return q2 + a - d


def cylinder_length(act: PneumaticActuator, q2: Scalar) -> Array:
    """Cylinder length ``S(q2) = sqrt(C^2 + F^2 - 2 C F cos s)`` mount to mount (m)."""
    s = cylinder_angle(act, q2)
    return jnp.sqrt(act.C**2 + act.F**2 - 2 * act.C * act.F * jnp.cos(s))


def moment_arm(act: PneumaticActuator, q2: Scalar) -> Array:
    """Moment arm ``J(q2) = dS/dq2 = C F sin(s) / S`` (m): ``tau2 = J F``, ``xdot = J q2dot``."""
    s = cylinder_angle(act, q2)
    return act.C * act.F * jnp.sin(s) / cylinder_length(act, q2)


def moment_arm_slope(act: PneumaticActuator, q2: Scalar) -> Array:
    """``dJ/dq2 = (C F cos s - J^2) / S`` (m/rad), from differentiating ``J = C F sin(s) / S``
    with ``dS/dq2 = J``."""
    s = cylinder_angle(act, q2)
    S = cylinder_length(act, q2)
    J = act.C * act.F * jnp.sin(s) / S
    return (act.C * act.F * jnp.cos(s) - J**2) / S


def piston_position(act: PneumaticActuator, q2: Scalar) -> Array:
    """Piston position ``x = S(q2) - S0`` (m); in ``[0, stroke]`` over the q2 range."""
    return cylinder_length(act, q2) - act.S0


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
    S = act.S0 + x
    cos_s = (act.C**2 + act.F**2 - S**2) / (2 * act.C * act.F)
    base = jnp.arccos(cos_s)  # in [0, pi]
    s_mid = cylinder_angle(act, 0.5 * (act.q2_min + act.q2_max))
    k = jnp.floor(s_mid / jnp.pi)
    # even half-turn: s = 2 pi m + base; odd: s = 2 pi m + 2 pi - base  (k = 2m or 2m+1)
    m = jnp.floor(k / 2)
    odd = k - 2 * m
    s = 2 * jnp.pi * m + jnp.where(odd > 0.5, 2 * jnp.pi - base, base)
    return s - cylinder_angle(act, 0.0)


def mid_stroke_q2(act: PneumaticActuator) -> Array:
    """``q2`` at which the piston is at mid-stroke, ``x = stroke / 2`` (rad)."""
    return q2_at_piston(act, 0.5 * act.stroke)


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
    J = moment_arm(act, q2)
    J_dot = moment_arm_slope(act, q2) * q2dot  # arm change as the linkage moves
    return tau2 * (J_dot / J - act.kp) + act.kp * u


# ---------------------------------------------------------------------------------------
# Chamber pressures (Sec. VI)
# ---------------------------------------------------------------------------------------


def chamber_volumes(act: PneumaticActuator, x: Scalar) -> tuple[Array, Array]:
    """``V1 = A1 x + V10`` and ``V2 = A2 (stroke - x) + V20`` (m^3)."""
    return act.A1 * x + act.V10, act.A2 * (act.stroke - x) + act.V20


def chamber_volume_rates(act: PneumaticActuator, xdot: Scalar) -> tuple[Array, Array]:
    """``V1dot = A1 xdot`` and ``V2dot = -A2 xdot`` (m^3/s)."""
    return act.A1 * xdot, -act.A2 * xdot


def piston_force(act: PneumaticActuator, P1: Scalar, P2: Scalar) -> Array:
    """Net force of the air on the piston ``F = P1 A1 - P2 A2 - P0 A0`` (N, absolute Pa in)."""
    return P1 * act.A1 - P2 * act.A2 - act.P0 * act.A0


def _port(act: PneumaticActuator, dp: Scalar) -> Array:
    """Flow fraction through an open port with pressure drop ``dp`` (Pa): 1 beyond ``p_band``,
    fading linearly to 0 (and reversing) as the drop vanishes (changes sign)."""
    return jnp.clip(dp / act.p_band, -1.0, 1.0)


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
    u_pos = jnp.maximum(u_v, 0.0)
    u_neg = jnp.minimum(u_v, 0.0)
    # u_v > 0: side 1 from the supply, side 2 to the exhaust; u_v < 0: the reverse
    mdot1 = act.c1 * (u_pos * _port(act, act.Ps - P1) + u_neg * _port(act, P1 - act.P0))
    mdot2 = -act.c1 * (u_pos * _port(act, P2 - act.P0) + u_neg * _port(act, act.Ps - P2))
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
    V1, V2 = chamber_volumes(act, x)
    V1_dot, V2_dot = chamber_volume_rates(act, xdot)
    P1_dot = act.k * (mdot1 * act.R_gas * act.T / V1 - P1 * V1_dot / V1)
    P2_dot = act.k * (mdot2 * act.R_gas * act.T / V2 - P2 * V2_dot / V2)
    return P1_dot, P2_dot


# ---------------------------------------------------------------------------------------
# Force law (Sec. VI eq. 11, corrected)
# ---------------------------------------------------------------------------------------


def loop_gain(act: PneumaticActuator, x: Scalar) -> Array:
    """Nonlinear loop gain ``kg(x) = V1 V2 / (A1 V2 + A2 V1)`` (m); largest near mid-stroke."""
    V1, V2 = chamber_volumes(act, x)
    return V1 * V2 / (act.A1 * V2 + act.A2 * V1)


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
    V1, V2 = chamber_volumes(act, x)
    V1_dot, V2_dot = chamber_volume_rates(act, xdot)
    error = piston_force(act, P1, P2) - F_d  # force error (N)
    motion = P1 * V1_dot * act.A1 / V1 - P2 * V2_dot * act.A2 / V2  # compression by the piston
    return loop_gain(act, x) * (-(act.kp / act.k1) * error + act.kv * (act.k / act.k1) * motion)


def valve_command(
    act: PneumaticActuator, x: Scalar, xdot: Scalar, P1: Scalar, P2: Scalar, F_d: Scalar
) -> Array:
    """:func:`force_law` saturated to ``[-valve_max, valve_max]``: what reaches the valve."""
    u = force_law(act, x, xdot, P1, P2, F_d)
    return jnp.clip(u, -act.valve_max, act.valve_max)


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
    if p_mean is None:
        p_mean = 0.5 * (act.P0 + act.Ps)
    dF = F + act.P0 * act.A0 - p_mean * (act.A1 - act.A2)
    return p_mean + dF / (2 * act.A1), p_mean - dF / (2 * act.A2)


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
    if q2 is None:
        q2 = mid_stroke_q2(act)
    P10, P20 = pressures_for_force(act, F0)
    z0 = jnp.stack([P10, P20])

    def f(z, F_d):
        return jnp.stack(pressure_rates(act, q2, 0.0, z[0], z[1], F_d))

    F_d0 = piston_force(act, P10, P20)
    A = jax.jacfwd(f, argnums=0)(z0, F_d0)  # (2, 2) 1/s
    B = jax.jacfwd(f, argnums=1)(z0, F_d0)  # (2,) Pa/(s N)
    C = jnp.stack([act.A1, -act.A2])  # F = C P + const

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
    slew = act.valve_max * act.k1 * (act.A1 / V1 + act.A2 / V2)
    hz = w_bw / (2 * jnp.pi)
    return ForceBandwidth(
        hz=hz,
        dc_gain=dc,
        poles=jnp.linalg.eigvals(A),
        slew_rate=slew,
        full_power_amplitude=slew / w_bw,
    )
