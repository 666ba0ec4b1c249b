"""The paper's pneumatic wheeled Acrobot: plant fidelities, the ``robot()`` preset, LQR designs.

Three plant fidelities share one mechanical model (:func:`jaxacrobot.model.dynamics`):

* ``"ideal"``: 4 states ``[q1, q2, q1dot, q2dot]``; the command is the joint torque.
* ``"lag"``: 5 states ``[q1, q2, q1dot, q2dot, tau2]``; the command is ``u = J F_d`` and the
  torque follows eq. (5), corrected.
* ``"pneumatic"``: 6 states ``[q1, q2, q1dot, q2dot, P1, P2]`` (Pa, absolute); the command
  becomes ``F_d = tau_cmd / J(q2)`` for the force law (eq. 11, corrected) and
  ``tau2 = J (P1 A1 - P2 A2 - P0 A0)``.

:func:`plant_vector_field` returns ``f(x, tau_cmd)`` for any of them; it plugs into
:func:`jaxacrobot.sim.rollout` and :func:`jaxacrobot.control.controllers.closed_loop`.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxacrobot._types import Array, ArrayLike, Scalar
from jaxacrobot.model import pneumatic as pn
from jaxacrobot.model.equilibria import equilibrium
from jaxacrobot.model.mechanics import dynamics
from jaxacrobot.model.params import AcrobotParams
from jaxacrobot.model.pneumatic import PneumaticActuator

__all__ = [
    "FIDELITIES",
    "state_size",
    "lag_dynamics",
    "pneumatic_dynamics",
    "plant_vector_field",
    "joint_torque",
    "plant_state",
    "robot",
    "robot_actuator",
    "ROBOT_KP_FAST",
    "ROBOT_KP_5STATE",
    "PAPER_Q5",
    "PAPER_R5",
    "ROBOT_Q4",
    "ROBOT_R4",
    "RobotLQR",
    "robot_lqr",
    "GainSchedule",
    "gain_schedule",
    "scheduled_gain",
]

FIDELITIES = ("ideal", "lag", "pneumatic")
_SIZES = {"ideal": 4, "lag": 5, "pneumatic": 6}


def state_size(fidelity: str) -> int:
    """Number of plant states of a fidelity: 4 (ideal), 5 (lag), 6 (pneumatic)."""
    _check_fidelity(fidelity)
    return _SIZES[fidelity]


def _check_fidelity(fidelity: str) -> None:
    if fidelity not in _SIZES:
        raise ValueError(f"fidelity: expected one of {FIDELITIES}, got {fidelity!r}")


def _actuator(p: AcrobotParams, fidelity: str) -> PneumaticActuator:
    if p.actuator is None:
        raise ValueError(
            f"fidelity {fidelity!r} needs p.actuator (a PneumaticActuator); this model has an "
            "ideal torque actuator (use fidelity 'ideal' or the robot() preset)"
        )
    return p.actuator


# ---------------------------------------------------------------------------------------
# Plant fidelities
# ---------------------------------------------------------------------------------------


def lag_dynamics(p: AcrobotParams, x: Array, u: Scalar) -> Array:
    """State derivative of the 5-state torque-lag plant (paper Sec. IV, eq. 5 corrected).

    Args:
        p: parameters with ``p.actuator`` set (``kp`` and the linkage are used).
        x: (5,) ``[q1, q2, q1dot, q2dot, tau2]`` (rad, rad/s, N m).
        u: torque command ``J F_d`` (N m), scalar.

    Returns:
        (5,) ``[q1dot, q2dot, q1ddot, q2ddot, tau2dot]``.
    """
    act = _actuator(p, "lag")
    u = jnp.reshape(jnp.asarray(u), ())
    mech = dynamics(p, x[:4], x[4])  # links driven by the present joint torque
    tau_dot = pn.torque_lag_rate(act, x[1], x[3], x[4], u)  # force loop as a first-order lag
    return jnp.concatenate([mech, tau_dot[None]])


def pneumatic_dynamics(p: AcrobotParams, x: Array, tau_cmd: Scalar) -> Array:
    """State derivative of the 6-state pneumatic plant with the force law in the loop.

    The torque command becomes a desired piston force ``F_d = tau_cmd / J(q2)``; the force
    law (:func:`~jaxacrobot.model.pneumatic.valve_command`, saturated) sets the valve, the
    port flows fill the chambers (eqs. 6-8), and the piston force drives joint 2 through
    ``tau2 = J F``. The law sees the exact pressures, piston position and velocity.

    Args:
        p: parameters with ``p.actuator`` set.
        x: (6,) ``[q1, q2, q1dot, q2dot, P1, P2]`` (rad, rad/s, Pa absolute).
        tau_cmd: joint torque command (N m), scalar.

    Returns:
        (6,) ``[q1dot, q2dot, q1ddot, q2ddot, P1dot, P2dot]``.
    """
    act = _actuator(p, "pneumatic")
    tau_cmd = jnp.reshape(jnp.asarray(tau_cmd), ())
    q2, q2dot, P1, P2 = x[1], x[3], x[4], x[5]
    J = pn.moment_arm(act, q2)
    tau2 = J * pn.piston_force(act, P1, P2)  # air on the piston, through the linkage
    mech = dynamics(p, x[:4], tau2)
    P1_dot, P2_dot = pn.pressure_rates(act, q2, q2dot, P1, P2, tau_cmd / J)
    return jnp.concatenate([mech, jnp.stack([P1_dot, P2_dot])])


def plant_vector_field(
    p: AcrobotParams, fidelity: str
) -> tuple[Callable[[Array, Array], Array], int]:
    """Vector field of the plant at a fidelity, driven by a joint torque command.

    Args:
        p: parameters (``p.actuator`` required for ``"lag"`` and ``"pneumatic"``).
        fidelity: ``"ideal"`` (4 states, the command is the joint torque), ``"lag"``
            (5 states, :func:`lag_dynamics`) or ``"pneumatic"`` (6 states,
            :func:`pneumatic_dynamics`).

    Returns:
        ``(f, n)``: ``f(x, tau_cmd) -> xdot`` with ``x`` of shape (n,) and a scalar (or (1,))
        torque command in N m, and the state size n. A closed loop with a torque law
        ``law(x) -> tau_cmd`` is ``lambda x: f(x, law(x))``; the law sees all n states.

    Raises:
        ValueError: unknown fidelity, or no actuator for ``"lag"``/``"pneumatic"``.
    """
    _check_fidelity(fidelity)
    if fidelity == "ideal":
        return (lambda x, tau: dynamics(p, x, tau)), 4
    _actuator(p, fidelity)
    if fidelity == "lag":
        return (lambda x, u: lag_dynamics(p, x, u)), 5
    return (lambda x, tau: pneumatic_dynamics(p, x, tau)), 6


def joint_torque(p: AcrobotParams, fidelity: str, x: Array, tau_cmd: Scalar) -> Array:
    """Torque acting at joint 2 (N m): the command (ideal), ``tau2`` (lag) or ``J F`` (pneumatic).

    Args:
        p: parameters.
        fidelity: plant fidelity.
        x: (n,) plant state.
        tau_cmd: torque command (N m).
    """
    _check_fidelity(fidelity)
    if fidelity == "ideal":
        return jnp.reshape(jnp.asarray(tau_cmd), ())
    if fidelity == "lag":
        return x[4]
    act = _actuator(p, fidelity)
    return pn.moment_arm(act, x[1]) * pn.piston_force(act, x[4], x[5])


def torque_measurement(p: AcrobotParams, x: Array) -> Array:
    """``[q1, q2, q1dot, q2dot, tau2]`` of a pneumatic plant state, ``tau2 = J(q2) F(P1, P2)``.

    What the 5-state LQR measures on the full pneumatic plant (the robot senses both chamber
    pressures, Sec. VI). ``x`` is (6, *batch); returns (5, *batch).
    """
    act = _actuator(p, "pneumatic")
    tau2 = pn.moment_arm(act, x[1]) * pn.piston_force(act, x[4], x[5])
    return jnp.concatenate([x[:4], tau2[None]], axis=0)


def plant_state(
    p: AcrobotParams, fidelity: str, x: ArrayLike, tau: Scalar = 0.0, p_mean: Scalar | None = None
) -> Array:
    """Lift a mechanical state and a joint torque to a fidelity's state.

    Args:
        p: parameters.
        fidelity: plant fidelity.
        x: (4,) ``[q1, q2, q1dot, q2dot]``.
        tau: joint torque acting at the start (N m): appended as ``tau2`` (lag), or turned
            into chamber pressures with piston force ``tau / J(q2)`` (pneumatic,
            :func:`~jaxacrobot.model.pneumatic.pressures_for_force`); ignored for ideal.
        p_mean: mean chamber pressure for the pneumatic lift (Pa); default mid-supply.

    Returns:
        (n,) plant state.
    """
    _check_fidelity(fidelity)
    x = jnp.asarray(x)
    tau = jnp.asarray(tau, dtype=x.dtype)
    if fidelity == "ideal":
        return x
    if fidelity == "lag":
        return jnp.concatenate([x, tau[None]])
    act = _actuator(p, fidelity)
    P1, P2 = pn.pressures_for_force(act, tau / pn.moment_arm(act, x[1]), p_mean)
    return jnp.concatenate([x, jnp.stack([P1, P2])])


# ---------------------------------------------------------------------------------------
# The robot preset
# ---------------------------------------------------------------------------------------

#: Force-loop rate of the tuned loop (1/s): the paper's ~10 Hz bandwidth (Sec. VI).
ROBOT_KP_FAST = 2 * math.pi * 10.0
#: Force-loop rate (1/s) implied by the printed 5-state LQR gains (Sec. IV/VII-A: "we turned
#: kp down significantly"); fitted in experiments/results/robot_fit/result.json (0.59 Hz).
ROBOT_KP_5STATE = 3.6835499141127914

#: The paper's 5-state LQR weights (Sec. IV): Q = diag(15, 15, 1, 1, 1), R = 0.1.
PAPER_Q5 = (15.0, 15.0, 1.0, 1.0, 1.0)
PAPER_R5 = 0.1
#: 4-state weights for the ideal-torque design. The paper prints the gain
#: [11.93 17.26 6.58 4.0716] but no Q, R; on the fitted model at q1 = 45 deg this diagonal Q
#: (R = 0.1, q4 -> 0) is the closest diagonal choice, reproducing it to 1 % (result.json "k4").
ROBOT_Q4 = (0.848, 0.307, 0.511, 0.0)
ROBOT_R4 = 0.1


def robot_actuator(kp: float = ROBOT_KP_FAST, **overrides) -> PneumaticActuator:
    """The robot's pneumatic actuator (plausible values, see :func:`robot`).

    Args:
        kp: force-loop rate (1/s).
        **overrides: any other :class:`PneumaticActuator` field.
    """
    return PneumaticActuator(**{**_ROBOT_ACTUATOR, "kp": kp, **overrides})


def robot(kp: float = ROBOT_KP_FAST, **overrides) -> AcrobotParams:
    """The paper's pneumatic wheeled Acrobot (Figs. 1, 5, 6), with plausible fitted values.

    The paper prints no dimensions. This is a ~1 m aluminium lab robot: a 5 kg link 1 carrying
    a wheel/arc of radius r = 0.281 m (joint 2 sits 0.169 m above the contact point at upright,
    0.112 m below the wheel centre; link 1's centre of mass near the wheel centre, offset by
    alpha1), and a 5.6 kg body (centre of mass 0.10 m above joint 2, radius of gyration 0.30 m).
    Its unknowns (masses, centres of mass, inertias, damping, the 5-state loop rate and the
    cylinder offset) were fitted by bounded least squares through the differentiable LQR to the
    printed 5-state gains (Sec. IV; max |dK| = 0.126, rms 0.074, print rounding 0.05). The
    balance poses at q1 = 30, 45, 60 deg have q2 = 25.6, 23.3, 21.4 deg, inside the cylinder's
    stroke. Reasoning, bounds and identifiability: docs/robot.md and
    experiments/results/robot_fit/result.json.

    Args:
        kp: force-loop rate (1/s) of the actuator: by default the tuned 10 Hz loop of Sec. VI
            (:data:`ROBOT_KP_FAST`). The printed 5-state gains imply the slower loop
            :data:`ROBOT_KP_5STATE` (3.68 1/s): ``robot_lqr(robot(kp=ROBOT_KP_5STATE), q1)``
            reproduces them.
        **overrides: any :class:`AcrobotParams` field (``actuator=`` replaces the actuator).

    Returns:
        AcrobotParams with ``actuator`` a :class:`PneumaticActuator`.
    """
    fields = {**_ROBOT_LINKS, "actuator": robot_actuator(kp)}
    return AcrobotParams(**{**fields, **overrides})


# Adopted values: experiments/fit_robot.py -> experiments/results/robot_fit/result.json
# ("fitted": gains residual max |dK| = 0.126, rms 0.074 against a print rounding of 0.05).
# m1, k1 = sqrt(I1/m1) and lc1 ended on the bounds of the plausibility box (docs/robot.md).
_ROBOT_K1 = 0.1999999624538362  # m: radius of gyration of link 1 (bound of the box: 0.2 m)
_ROBOT_K2 = 0.2963563970699351  # m: radius of gyration of link 2
_ROBOT_LINKS = {
    "m1": 4.999999999999998,  # kg: wheel/arc, leg frame, cylinder barrel (bound of the box)
    "m2": 5.595225743614004,  # kg: body: valve, manifold, electronics
    "l1": 0.16868676490142814,  # m: contact point at upright (joint 1) to joint 2
    "l2": 0.6,  # m: drawing only
    "lc1": 0.02000009045260547,  # m: link-1 COM lies l1 - lc1 = 0.149 m from joint 2 ...
    "alpha1": 2.910229194838936,  # rad: ... at 166.7 deg: beyond joint 2, near the wheel centre
    "lc2": 0.09954967837720854,  # m
    "I1": 4.999999999999998 * _ROBOT_K1**2,  # kg m^2 (0.200)
    "I2": 5.595225743614004 * _ROBOT_K2**2,  # kg m^2 (0.491)
    "g": 9.8,  # m/s^2
    "r": 0.28054116421509784,  # m: wheel/arc radius; its centre lies 0.112 m beyond joint 2
    "b1": 0.6632887144462428,  # N m s/rad: rolling friction
    "b2": 2.07535211193044,  # N m s/rad: joint and cylinder-seal friction
}
# Cylinder linkage: mounts C = 0.08 m (link 2) and F = 0.25 m (link 1) as right triangles
# (C = hypot(A, B), F = hypot(D, E)) with d = 0.2 rad and the fitted offset a - d = 0.644 rad;
# S0 and stroke span q2 in [-0.2, 1.2] rad with 2 mm to spare at each end. Bore, rod, dead
# volumes, supply and valve are the PneumaticActuator defaults (27/10 mm, 6 bar, 4 g/s).
_ROBOT_ACTUATOR = {
    "A": 0.059809866072512645,
    "B": 0.05312984020668706,
    "C": 0.08,
    "D": 0.049667332698765304,
    "E": 0.2450166444603104,
    "F": 0.25,
    "S0": 0.17907059074895915,
    "stroke": 0.10526085607479335,
    "q2_min": -0.2,
    "q2_max": 1.2,
}


# ---------------------------------------------------------------------------------------
# LQR designs and gain schedules
# ---------------------------------------------------------------------------------------


class RobotLQR(NamedTuple):
    """Result of :func:`robot_lqr`.

    Attributes:
        K: (n,) gain for ``u = u_eq - K (x - x_eq)`` (N m per rad, rad/s, N m).
        x_eq: (n,) set point (the 5-state one ends with ``tau2 = u_eq``).
        u_eq: holding torque (N m).
        A: (n, n) and B: (n, 1) linearization about ``(x_eq, u_eq)``.
        poles: (n,) complex closed-loop eigenvalues of ``A - B K``.
        ok: () bool, True when a stabilizing solution was found.
    """

    K: Array
    x_eq: Array
    u_eq: Array
    A: Array
    B: Array
    poles: Array
    ok: Array


def _weights(fidelity: str, Q, R):
    if Q is None:
        Q = PAPER_Q5 if fidelity == "lag" else ROBOT_Q4
    Q = jnp.asarray(Q, dtype=jnp.result_type(float))
    if Q.ndim == 1:
        Q = jnp.diag(Q)
    if R is None:
        R = PAPER_R5 if fidelity == "lag" else ROBOT_R4
    R = jnp.reshape(jnp.asarray(R, dtype=jnp.result_type(float)), (1, 1))
    return Q, R


def _check_set_point_in_range(p: AcrobotParams, q1, x4) -> None:
    """Outside jit: the balance pose's q2 must lie in the cylinder's working range."""
    if p.actuator is None or isinstance(x4, jax.core.Tracer) or isinstance(q1, jax.core.Tracer):
        return
    q2 = float(x4[1])
    lo, hi = (float(v) for v in p.actuator.q2_range)
    if not lo <= q2 <= hi:
        raise ValueError(
            f"q1: the balance pose at q1 = {math.degrees(float(q1)):.4g} deg has q2 = {math.degrees(q2):.4g} deg, "
            f"outside the cylinder's working range [{math.degrees(lo):.4g}, {math.degrees(hi):.4g}] deg")


def robot_lqr(
    p: AcrobotParams,
    q1: Scalar,
    fidelity: str = "lag",
    Q: ArrayLike | None = None,
    R: ArrayLike | None = None,
) -> RobotLQR:
    """LQR balance design at the set point ``q1`` of link 1 (paper Sec. IV).

    The plant is linearized (``jax.jacfwd``) about the balance point of
    :func:`~jaxacrobot.model.equilibrium` with its holding torque: for ``"lag"`` the
    5-state model with input ``u = J F_d`` (including the ``tau_eq (dJ/dq2) / J`` term of
    the lag), for ``"ideal"`` the 4-state model with the joint torque as input. Pure JAX,
    differentiable in ``p`` (the LQR solve is differentiated implicitly) and vmappable.

    Args:
        p: parameters (``p.actuator`` required for ``"lag"``).
        q1: link-1 set point (rad).
        fidelity: ``"lag"`` (5 states) or ``"ideal"`` (4 states).
        Q: (n,) diagonal or (n, n) state weight; default the paper's ``diag(15, 15, 1, 1, 1)``
            for ``"lag"`` and :data:`ROBOT_Q4` for ``"ideal"``.
        R: scalar input weight; default 0.1 (paper) / :data:`ROBOT_R4`.

    Returns:
        :class:`RobotLQR`.
    """
    from jaxacrobot.control.lqr import lqr  # control sits above model; imported on use

    if fidelity not in ("lag", "ideal"):
        raise ValueError(f"robot_lqr: fidelity must be 'lag' or 'ideal', got {fidelity!r}")
    x4, tau_eq = equilibrium(p, q1)
    _check_set_point_in_range(p, q1, x4)
    f, _ = plant_vector_field(p, fidelity)
    x_eq = plant_state(p, fidelity, x4, tau_eq)
    u = jnp.reshape(tau_eq, (1,))
    A = jax.jacfwd(lambda xx: f(xx, u))(x_eq)
    B = jax.jacfwd(lambda uu: f(x_eq, uu))(u)
    Qm, Rm = _weights(fidelity, Q, R)
    res = lqr(A, B, Qm, Rm)
    return RobotLQR(K=res.K[0], x_eq=x_eq, u_eq=tau_eq, A=A, B=B, poles=res.poles, ok=res.ok)


class GainSchedule(NamedTuple):
    """LQR designs over a grid of link-1 set points (see :func:`scheduled_gain`).

    Attributes:
        q1: (N,) increasing set points (rad).
        K: (N, n) gains.
        x_eq: (N, n) set points.
        u_eq: (N,) holding torques (N m).
        ok: (N,) per-design success flags.
    """

    q1: Array
    K: Array
    x_eq: Array
    u_eq: Array
    ok: Array


def gain_schedule(
    p: AcrobotParams,
    q1_grid: ArrayLike,
    fidelity: str = "lag",
    Q: ArrayLike | None = None,
    R: ArrayLike | None = None,
) -> GainSchedule:
    """:func:`robot_lqr` at every point of an increasing grid of set points (vmapped).

    Args:
        p: parameters.
        q1_grid: (N,) increasing link-1 set points (rad), e.g. 30..60 deg.
        fidelity, Q, R: as for :func:`robot_lqr`.

    Returns:
        :class:`GainSchedule`; failures are flagged per point in ``ok``, never raised.
    """
    q1_grid = jnp.asarray(q1_grid, dtype=jnp.result_type(float))
    if q1_grid.ndim != 1 or q1_grid.shape[0] < 2:
        raise ValueError(f"gain_schedule: q1_grid must be (N,) with N >= 2, got shape {q1_grid.shape}")
    if not isinstance(q1_grid, jax.core.Tracer) and not bool(jnp.all(jnp.diff(q1_grid) > 0)):
        raise ValueError("gain_schedule: q1_grid must be strictly increasing")
    if not isinstance(q1_grid, jax.core.Tracer):
        for q in np.asarray(q1_grid):
            equilibrium(p, float(q))  # raises, naming the first infeasible set point
    design = jax.vmap(lambda q: robot_lqr(p, q, fidelity, Q, R))(q1_grid)
    return GainSchedule(q1=q1_grid, K=design.K, x_eq=design.x_eq, u_eq=design.u_eq, ok=design.ok)


def scheduled_gain(schedule: GainSchedule, q1: Scalar) -> tuple[Array, Array, Array]:
    """Gain, set point and holding torque at ``q1``, linearly interpolated in the schedule.

    Outside the grid the end values are held. Pure JAX (``jnp.interp`` per column).

    Args:
        schedule: from :func:`gain_schedule`.
        q1: link-1 set point (rad).

    Returns:
        ``(K (n,), x_eq (n,), u_eq ())``.
    """
    interp = lambda col: jnp.interp(q1, schedule.q1, col)
    K = jax.vmap(interp, in_axes=1)(schedule.K)
    x_eq = jax.vmap(interp, in_axes=1)(schedule.x_eq)
    return K, x_eq, interp(schedule.u_eq)
