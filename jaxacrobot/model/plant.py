"""Plants: the robot's vector fields at every fidelity, behind one interface.

A plant is a frozen dataclass pytree holding its parameters (traced under ``jit``/``grad``)
with one small interface, so the sweep, the tuning surrogate, the synthesis, the export and
the emulator treat every fidelity alike:

* ``n_states`` and ``state_names``: the state vector;
* ``vector_field(x, u)``: ``xdot`` for a state ``(n,)`` and a scalar input, or for a batch in
  the trailing axes (``x`` of shape ``(n, *batch)``, ``u`` of shape ``batch``), the layout of
  the tuning surrogate; written per component, so a batch compiles to elementwise loops;
* ``set_point(q1)``: the balance point of link 1 at ``q1`` (upright when None) as a plant
  state, and the input that holds it;
* ``lift(x4, tau)``: a mechanical state ``[q1, q2, q1dot, q2dot]`` with the joint torque
  ``tau`` acting, as a plant state;
* ``joint_torque(x, u)``: the torque acting at joint 2.

The fidelities (docs/conventions.md):

* :class:`TorquePlant` (``"ideal"``): 4 states, the input is the joint torque;
* :class:`TorqueLagPlant` (``"lag"``): 5 states ``[..., tau2]``, the input is ``u = J F_d`` and
  the torque follows eq. (5), corrected;
* :class:`PneumaticPlant` (``"pneumatic"``): 6 states ``[..., P1, P2]``; the torque command becomes
  ``F_d = tau_cmd / J(q2)`` for the force law (eq. 11, corrected);
* :class:`RobotPlant`: the 6-state robot as the runtime drives it, by valve command (or by an
  ideal torque with the pressures held, the runtime's torque mode): the emulator's plant;
* :class:`Saturated`: any plant behind a torque limit, a hard clip (the exact sweep) or a
  smooth saturation (the differentiable surrogate);
* :class:`ForceLimited`: a plant with the pneumatic actuator behind the cylinder's force limit,
  the state-dependent torque limit ``J(q2) [F_min, F_max]`` (hard or smooth, as ``Saturated``).

:class:`PlantSpec` is the config's ``[plant]`` table: the fidelity and a model error of the
simulated plant against the design model. :func:`as_diffrax` adapts a closed-loop field to
diffrax's ``f(t, y, args)``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, ClassVar, Literal

import jax
import jax.numpy as jnp

from jaxacrobot._pytree import check_quantities, is_traced, pytree, quantity
from jaxacrobot._types import Array, ArrayLike, Scalar
from jaxacrobot.model import pneumatic as pn
from jaxacrobot.model.equilibria import equilibrium, upright
from jaxacrobot.model.mechanics import dynamics
from jaxacrobot.model.params import AcrobotParams
from jaxacrobot.spec import FieldError

__all__ = [
    "Fidelity",
    "FIDELITIES",
    "Plant",
    "TorquePlant",
    "TorqueLagPlant",
    "PneumaticPlant",
    "RobotPlant",
    "Saturated",
    "ForceLimited",
    "PlantSpec",
    "make_plant",
    "soft_saturate",
    "lag_dynamics",
    "pneumatic_dynamics",
    "valve_dynamics",
    "torque_measurement",
    "as_diffrax",
]

Fidelity = Literal["ideal", "lag", "pneumatic"]
FIDELITIES: tuple[str, ...] = ("ideal", "lag", "pneumatic")


def _actuator(p: AcrobotParams, what: str) -> pn.PneumaticActuator:
    if p.actuator is None:
        raise ValueError(
            f"{what} needs params.actuator (a PneumaticActuator); this model has an ideal torque actuator "
            "(use the ideal-torque plant or the robot() preset)")
    return p.actuator


def _scalar_input(x: Array, u) -> Array:
    """``u`` as a scalar for a single state (a (1,) array is accepted), as is for a batch."""
    u = jnp.asarray(u)
    return jnp.reshape(u, ()) if x.ndim == 1 else u


# ---------------------------------------------------------------------------------------
# Vector fields (named physical terms live in model.mechanics and model.pneumatic)
# ---------------------------------------------------------------------------------------


def _per_state(f):
    """``f(p, x, u)`` written for one state, applied to a trailing batch by ``vmap`` (so a batch
    computes exactly what each state alone does)."""

    def batched(p, x, u):
        x = jnp.asarray(x)
        if x.ndim == 1:
            return f(p, x, u)
        flat_x = jnp.reshape(x, (x.shape[0], -1))
        flat_u = jnp.reshape(jnp.broadcast_to(jnp.asarray(u), x.shape[1:]), (-1,))
        out = jax.vmap(f, in_axes=(None, 1, 0), out_axes=1)(p, flat_x, flat_u)
        return jnp.reshape(out, (out.shape[0],) + x.shape[1:])

    batched.__name__, batched.__doc__ = f.__name__, f.__doc__
    return batched


@_per_state
def lag_dynamics(p: AcrobotParams, x: Array, u: Scalar) -> Array:
    """State derivative of the 5-state torque-lag plant (paper Sec. IV, eq. 5 corrected).

    Args:
        p: parameters with ``p.actuator`` set (``kp`` and the linkage are used).
        x: (5,) ``[q1, q2, q1dot, q2dot, tau2]`` (rad, rad/s, N m), or (5, *batch).
        u: torque command ``J F_d`` (N m): a scalar, or of shape ``batch``.

    Returns:
        ``[q1dot, q2dot, q1ddot, q2ddot, tau2dot]``, the shape of ``x``.
    """
    act = _actuator(p, "the torque-lag plant")
    u = jnp.reshape(jnp.asarray(u), ())
    mech = dynamics(p, x[:4], x[4])  # links driven by the present joint torque
    tau_dot = pn.torque_lag_rate(act, x[1], x[3], x[4], u)  # force loop as a first-order lag
    return jnp.concatenate([mech, tau_dot[None]])


@_per_state
def pneumatic_dynamics(p: AcrobotParams, x: Array, tau_cmd: Scalar) -> Array:
    """State derivative of the 6-state pneumatic plant with the force law in the loop.

    The torque command becomes a desired piston force ``F_d = tau_cmd / J(q2)``; the force
    law (:func:`~jaxacrobot.model.pneumatic.valve_command`, saturated) sets the valve, the
    port flows fill the chambers (eqs. 6-8), and the piston force drives joint 2 through
    ``tau2 = J F``. The law sees the exact pressures, piston position and velocity.

    Args:
        p: parameters with ``p.actuator`` set.
        x: (6,) ``[q1, q2, q1dot, q2dot, P1, P2]`` (rad, rad/s, Pa absolute), or (6, *batch).
        tau_cmd: joint torque command (N m).

    Returns:
        ``[q1dot, q2dot, q1ddot, q2ddot, P1dot, P2dot]``, the shape of ``x``.
    """
    act = _actuator(p, "the pneumatic plant")
    tau_cmd = jnp.reshape(jnp.asarray(tau_cmd), ())
    q2, q2dot, P1, P2 = x[1], x[3], x[4], x[5]
    J = pn.moment_arm(act, q2)
    tau2 = J * pn.piston_force(act, P1, P2)  # air on the piston, through the linkage
    mech = dynamics(p, x[:4], tau2)
    P1_dot, P2_dot = pn.pressure_rates(act, q2, q2dot, P1, P2, tau_cmd / J)
    return jnp.concatenate([mech, jnp.stack([P1_dot, P2_dot])])


@_per_state
def valve_dynamics(p: AcrobotParams, x: Array, u_v: Scalar) -> Array:
    """State derivative of the 6-state pneumatic plant driven by the valve command.

    The force law is out of the loop: the input is the valve command the runtime sends,
    saturated here to ``[-valve_max, valve_max]``.

    Args:
        p: parameters with ``p.actuator`` set.
        x: (6,) ``[q1, q2, q1dot, q2dot, P1, P2]`` (rad, rad/s, Pa absolute), or (6, *batch).
        u_v: valve command (dimensionless).

    Returns:
        ``[q1dot, q2dot, q1ddot, q2ddot, P1dot, P2dot]``, the shape of ``x``.
    """
    act = _actuator(p, "the valve-driven plant")
    u_v = jnp.clip(jnp.reshape(jnp.asarray(u_v), ()), -act.loop.valve_max, act.loop.valve_max)
    q2, q2dot, P1, P2 = x[1], x[3], x[4], x[5]
    tau2 = pn.moment_arm(act, q2) * pn.piston_force(act, P1, P2)  # air on the piston
    mech = dynamics(p, x[:4], tau2)
    xp = pn.piston_position(act, q2)
    xd = pn.piston_velocity(act, q2, q2dot)
    mdot1, mdot2 = pn.valve_mass_flows(act, u_v, P1, P2)
    P1_dot, P2_dot = pn.chamber_pressure_rates(act, xp, xd, P1, P2, mdot1, mdot2)
    return jnp.concatenate([mech, jnp.stack([P1_dot, P2_dot])])


def torque_measurement(p: AcrobotParams, x: Array) -> Array:
    """``[q1, q2, q1dot, q2dot, tau2]`` of a pneumatic plant state, ``tau2 = J(q2) F(P1, P2)``.

    What the 5-state LQR measures on the full pneumatic plant (the robot senses both chamber
    pressures, Sec. VI). ``x`` is (6, *batch); returns (5, *batch).
    """
    act = _actuator(p, "the torque measurement")
    tau2 = pn.moment_arm(act, x[1]) * pn.piston_force(act, x[4], x[5])
    return jnp.concatenate([x[:4], tau2[None]], axis=0)


def soft_saturate(u: Array, limit: Array, sharpness: Array) -> Array:
    """Smooth saturation ``u / (1 + (u / limit)^p)^(1/p)`` (N m).

    Odd, smooth (``p`` even), slope 1 at 0, tends to ``+-limit``; ``p -> inf`` is the hard
    clip. At ``|u| = limit`` it gives ``2^(-1/p) limit`` (0.917 limit for p = 8);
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


# ---------------------------------------------------------------------------------------
# The Plant interface
# ---------------------------------------------------------------------------------------


class Plant:
    """The interface every plant implements (see the module docstring).

    Subclasses are frozen dataclass pytrees whose ``params`` field (or wrapped plant) holds
    the :class:`~jaxacrobot.model.AcrobotParams`.
    """

    n_states: ClassVar[int]
    state_names: ClassVar[tuple[str, ...]]
    fidelity: ClassVar[str]

    @property
    def model(self) -> AcrobotParams:
        """The mechanical parameters."""
        return self.params

    def vector_field(self, x: Array, u) -> Array:
        raise NotImplementedError

    def lift(self, x4: ArrayLike, tau: Scalar = 0.0) -> Array:
        """The plant state of the mechanical state ``x4`` with the joint torque ``tau`` acting."""
        return jnp.asarray(x4)

    def input_at(self, tau: Scalar) -> Array:
        """The input that holds the joint torque ``tau`` at rest."""
        return jnp.asarray(tau)

    def set_point(self, q1: Scalar | None = None) -> tuple[Array, Array]:
        """``(x_eq, u_eq)``: the balance point of link 1 at ``q1`` (rad; None for upright) as a
        plant state, and the input holding it (:func:`~jaxacrobot.model.equilibrium`,
        :func:`~jaxacrobot.model.upright`)."""
        x4, tau = upright(self.model) if q1 is None else equilibrium(self.model, q1)
        return self.lift(x4, tau), self.input_at(tau)

    def joint_torque(self, x: Array, u) -> Array:
        """Torque acting at joint 2 (N m) in state ``x`` under input ``u``."""
        return jnp.reshape(jnp.asarray(u), ())


_MECH_NAMES = ("q1", "q2", "q1dot", "q2dot")


@pytree
@dataclasses.dataclass(frozen=True)
class TorquePlant(Plant):
    """The 4-state Acrobot driven by the joint torque (an ideal torque actuator)."""

    params: AcrobotParams
    n_states: ClassVar[int] = 4
    state_names: ClassVar[tuple[str, ...]] = _MECH_NAMES
    fidelity: ClassVar[str] = "ideal"

    def vector_field(self, x: Array, u) -> Array:
        return dynamics(self.params, x, u)


@pytree
@dataclasses.dataclass(frozen=True)
class TorqueLagPlant(Plant):
    """The 5-state torque-lag plant (:func:`lag_dynamics`): the force loop as a first-order lag."""

    params: AcrobotParams
    n_states: ClassVar[int] = 5
    state_names: ClassVar[tuple[str, ...]] = (*_MECH_NAMES, "tau2")
    fidelity: ClassVar[str] = "lag"

    def __post_init__(self):
        _actuator(self.params, "TorqueLagPlant")

    def vector_field(self, x: Array, u) -> Array:
        return lag_dynamics(self.params, x, u)

    def lift(self, x4: ArrayLike, tau: Scalar = 0.0) -> Array:
        x4 = jnp.asarray(x4)
        return jnp.concatenate([x4, jnp.asarray(tau, dtype=x4.dtype)[None]])

    def joint_torque(self, x: Array, u) -> Array:
        return x[4]


@pytree
@dataclasses.dataclass(frozen=True)
class PneumaticPlant(Plant):
    """The 6-state pneumatic plant with the force law in the loop (:func:`pneumatic_dynamics`).

    ``lift`` turns a torque into chamber pressures with piston force ``tau / J(q2)`` about the
    mid-supply pressure (:func:`~jaxacrobot.model.pneumatic.pressures_for_force`).
    """

    params: AcrobotParams
    n_states: ClassVar[int] = 6
    state_names: ClassVar[tuple[str, ...]] = (*_MECH_NAMES, "P1", "P2")
    fidelity: ClassVar[str] = "pneumatic"

    def __post_init__(self):
        _actuator(self.params, "PneumaticPlant")

    def vector_field(self, x: Array, u) -> Array:
        return pneumatic_dynamics(self.params, x, u)

    def lift(self, x4: ArrayLike, tau: Scalar = 0.0) -> Array:
        x4 = jnp.asarray(x4)
        act = self.params.actuator
        P1, P2 = pn.pressures_for_force(act, jnp.asarray(tau, dtype=x4.dtype) / pn.moment_arm(act, x4[1]))
        return jnp.concatenate([x4, jnp.stack([P1, P2])])

    def joint_torque(self, x: Array, u) -> Array:
        act = self.params.actuator
        return pn.moment_arm(act, x[1]) * pn.piston_force(act, x[4], x[5])


@pytree(static=("command",))
@dataclasses.dataclass(frozen=True)
class RobotPlant(Plant):
    """The 6-state robot as the runtime drives it: the emulator's plant.

    Attributes:
        params: parameters with ``params.actuator`` set.
        command: ``"valve"``: the input is the valve command (:func:`valve_dynamics`, the real
            robot); ``"torque"``: an ideal joint torque with the chamber pressures held (the
            runtime's torque mode).
    """

    params: AcrobotParams
    command: Literal["valve", "torque"] = "valve"
    n_states: ClassVar[int] = 6
    state_names: ClassVar[tuple[str, ...]] = (*_MECH_NAMES, "P1", "P2")
    fidelity: ClassVar[str] = "pneumatic"

    def __post_init__(self):
        if self.command not in ("valve", "torque"):
            raise FieldError("RobotPlant", "command", f"expected 'valve' or 'torque', got {self.command!r}")
        _actuator(self.params, "RobotPlant")

    def vector_field(self, x: Array, u) -> Array:
        if self.command == "valve":
            return valve_dynamics(self.params, x, u)
        u = _scalar_input(x, u)
        return jnp.concatenate([dynamics(self.params, x[:4], u), jnp.zeros((2,) + x.shape[1:], dtype=x.dtype)])

    lift = PneumaticPlant.lift

    def input_at(self, tau: Scalar) -> Array:
        return jnp.zeros_like(jnp.asarray(tau)) if self.command == "valve" else jnp.asarray(tau)

    def joint_torque(self, x: Array, u) -> Array:
        if self.command == "torque":
            return jnp.reshape(jnp.asarray(u), ())
        act = self.params.actuator
        return pn.moment_arm(act, x[1]) * pn.piston_force(act, x[4], x[5])


@pytree(static=("smooth",))
@dataclasses.dataclass(frozen=True)
class Saturated(Plant):
    """A plant behind a torque limit on its input.

    Attributes:
        plant: the plant.
        limit: largest input magnitude (N m), > 0; ``inf`` for none (the identity).
        smooth: False: a hard clip (the exact sweep); True: :func:`soft_saturate` (the
            differentiable surrogate).
        sharpness: even exponent of the smooth saturation (dimensionless, >= 2).
    """

    plant: Plant
    limit: float = float("inf")
    smooth: bool = False
    sharpness: float = 8.0

    def __post_init__(self):
        if not isinstance(self.plant, Plant):
            raise FieldError("Saturated", "plant", f"expected a Plant, got {type(self.plant).__name__}")
        if is_traced(self.limit, self.sharpness):
            return
        if not float(self.limit) > 0:
            raise FieldError("Saturated", "limit", f"must be > 0 (N m; inf for none), got {self.limit!r}")
        s = float(self.sharpness)
        if not (s >= 2 and s.is_integer() and int(s) % 2 == 0):
            raise FieldError("Saturated", "sharpness", f"must be an even integer >= 2, got {self.sharpness!r}")

    @property
    def n_states(self) -> int:
        return self.plant.n_states

    @property
    def state_names(self) -> tuple[str, ...]:
        return self.plant.state_names

    @property
    def fidelity(self) -> str:
        return self.plant.fidelity

    @property
    def model(self) -> AcrobotParams:
        return self.plant.model

    def saturate(self, u) -> Array:
        """The input that reaches the plant."""
        if self.smooth:
            return soft_saturate(u, self.limit, self.sharpness)
        return jnp.clip(u, -self.limit, self.limit)

    def vector_field(self, x: Array, u) -> Array:
        return self.plant.vector_field(x, self.saturate(u))

    def lift(self, x4: ArrayLike, tau: Scalar = 0.0) -> Array:
        return self.plant.lift(x4, tau)

    def input_at(self, tau: Scalar) -> Array:
        return self.plant.input_at(tau)

    def joint_torque(self, x: Array, u) -> Array:
        return self.plant.joint_torque(x, self.saturate(u))


# a vanishing moment arm leaves no torque at all; the smooth saturation divides by the limit
_SOFT_LIMIT_FLOOR = 1e-9  # N m


@pytree(static=("smooth",))
@dataclasses.dataclass(frozen=True)
class ForceLimited(Plant):
    """A plant with a pneumatic actuator behind the cylinder's force limit.

    The input (the joint-torque command; ``u = J F_d`` on the torque-lag plant) is held to the
    torques the piston can produce at the present ``q2``, ``J(q2) [F_min, F_max]``
    (:func:`~jaxacrobot.model.pneumatic.torque_limits`): a state-dependent, asymmetric torque
    limit. ``[F_min, F_max]`` is the supply's reach on the piston areas
    (:func:`~jaxacrobot.model.pneumatic.force_limits`: gauge supply pressure on the bore
    pushing, on the annulus pulling), or ``[-force, force]`` for a given bound. Both follow
    the model's actuator, so a tuned piston area, supply pressure or linkage moves the limit.

    On the torque-lag plant the piston force ``F = tau2 / J`` follows ``F_d = u / J`` as a
    first-order lag, so a command inside the interval keeps ``F`` inside ``[F_min, F_max]``
    from any start inside it: the joint torque never exceeds what the supply can give.

    Attributes:
        plant: a plant whose model has an actuator.
        force: None for the actuator's supply limit, or a symmetric bound (N), > 0.
        smooth: False: a hard clip (the exact sweep); True: :func:`soft_saturate` towards the
            limit on the command's side (the differentiable surrogate).
        sharpness: even exponent of the smooth saturation (dimensionless, >= 2).
    """

    plant: Plant
    force: float | None = None
    smooth: bool = False
    sharpness: float = 8.0

    def __post_init__(self):
        if not isinstance(self.plant, Plant):
            raise FieldError("ForceLimited", "plant", f"expected a Plant, got {type(self.plant).__name__}")
        _actuator(self.plant.model, "ForceLimited")
        if is_traced(self.force, self.sharpness):
            return
        if self.force is not None and not (float(self.force) > 0 and math.isfinite(float(self.force))):
            raise FieldError("ForceLimited", "force", f"must be a finite number > 0 (N) or None, got {self.force!r}")
        s = float(self.sharpness)
        if not (s >= 2 and s.is_integer() and int(s) % 2 == 0):
            raise FieldError("ForceLimited", "sharpness", f"must be an even integer >= 2, got {self.sharpness!r}")

    @property
    def n_states(self) -> int:
        return self.plant.n_states

    @property
    def state_names(self) -> tuple[str, ...]:
        return self.plant.state_names

    @property
    def fidelity(self) -> str:
        return self.plant.fidelity

    @property
    def model(self) -> AcrobotParams:
        return self.plant.model

    def limits(self, q2) -> tuple[Array, Array]:
        """``(tau_min, tau_max)`` (N m) at joint angle ``q2`` (any shape)."""
        return pn.torque_limits(self.model.actuator, q2, self.force)

    def saturate(self, x: Array, u) -> Array:
        """The input that reaches the plant in state ``x`` ((n,) or (n, *batch))."""
        lo, hi = self.limits(x[1])
        u = _scalar_input(x, u)
        if self.smooth:
            side = jnp.maximum(jnp.where(u >= 0, hi, -lo), _SOFT_LIMIT_FLOOR)
            return soft_saturate(u, side, self.sharpness)
        return jnp.clip(u, lo, hi)

    def vector_field(self, x: Array, u) -> Array:
        return self.plant.vector_field(x, self.saturate(x, u))

    def lift(self, x4: ArrayLike, tau: Scalar = 0.0) -> Array:
        return self.plant.lift(x4, tau)

    def input_at(self, tau: Scalar) -> Array:
        return self.plant.input_at(tau)

    def joint_torque(self, x: Array, u) -> Array:
        return self.plant.joint_torque(x, self.saturate(x, u))


_CLASSES = {"ideal": TorquePlant, "lag": TorqueLagPlant, "pneumatic": PneumaticPlant}


def make_plant(params: AcrobotParams, fidelity: str) -> Plant:
    """The plant of a fidelity: ``"ideal"``, ``"lag"`` or ``"pneumatic"``.

    Raises:
        ValueError: unknown fidelity, or no actuator for ``"lag"``/``"pneumatic"``.
    """
    if fidelity not in _CLASSES:
        raise ValueError(f"fidelity: expected one of {', '.join(FIDELITIES)}, got {fidelity!r}")
    return _CLASSES[fidelity](params)


@dataclasses.dataclass(frozen=True)
class PlantSpec:
    """The simulated plant of an experiment (the config's ``[plant]`` table).

    Attributes:
        fidelity: ``"ideal"`` (4 states), ``"lag"`` (5) or ``"pneumatic"`` (6); the last two
            need a model with an actuator.
        mass_scale: model error: the simulated plant's ``m1``, ``m2`` are this times the design
            model's.
        inertia_scale: likewise ``I1``, ``I2``. Controllers are designed on the model.
    """

    fidelity: Fidelity = "ideal"
    mass_scale: float = quantity(1.0, unit="1", bound="pos", doc="m1, m2 of the plant over the model's")
    inertia_scale: float = quantity(1.0, unit="1", bound="pos", doc="I1, I2 of the plant over the model's")

    def __post_init__(self):
        if self.fidelity not in FIDELITIES:
            raise FieldError("PlantSpec", "fidelity", f"expected one of {', '.join(FIDELITIES)}, got {self.fidelity!r}")
        check_quantities(self)

    @property
    def n_states(self) -> int:
        return _CLASSES[self.fidelity].n_states

    def perturb(self, p: AcrobotParams) -> AcrobotParams:
        """The simulated parameters: ``p`` with m1, m2 and I1, I2 scaled (the model error)."""
        if self.mass_scale == 1.0 and self.inertia_scale == 1.0:
            return p
        return dataclasses.replace(p, m1=p.m1 * self.mass_scale, m2=p.m2 * self.mass_scale,
                                   I1=p.I1 * self.inertia_scale, I2=p.I2 * self.inertia_scale)

    def build(self, model: AcrobotParams) -> Plant:
        """The simulated plant of the design model ``model``."""
        return make_plant(self.perturb(model), self.fidelity)


def as_diffrax(field: Callable[[Array], Array]) -> Callable:
    """An autonomous field ``F(x)`` as diffrax's ``f(t, y, args)``."""
    return lambda t, y, args: field(y)
