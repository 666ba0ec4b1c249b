"""The tuning problem: goal, actuator constraint, and the differentiable objective.

Two goals:

* ``count``: maximize the soft fraction of the training grid brought to rest;
* ``min_radius``: minimize the wheel radius subject to a soft coverage of at least
  ``coverage`` (co-design; the parametrization must tune ``r``).

Constraints ``g(theta) <= 0`` (dimensionless) enter through the augmented Lagrangian
of Powell-Hestenes-Rockafellar for inequalities,
``psi(g, lam) = mu/2 max(0, g + lam/mu)^2 - lam^2 / (2 mu)``, with the multiplier step
``lam <- max(0, lam + mu g)`` taken after every iteration:

* ``gain``: ``||K||_2 / gain_norm_max - 1`` (the paper compared designs "with gains of
  similar magnitude");
* ``coverage`` (``min_radius`` only): ``coverage - soft fraction``.

A torque limit is not a constraint on ``theta`` but part of the plant: the surrogate
simulates a smooth saturation (:func:`~jaxacrobot.tune.plant.soft_saturate`), the exact
verification a hard clip. So is the actuator's dynamics: ``fidelity = "lag"`` simulates the
robot's 5-state torque-lag plant (the force loop as a first-order lag), which is what limits
an H-infinity design of the cutoffs (a design that ignores the lag destabilizes the loop).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec

from jaxacrobot._types import Array
from jaxacrobot.roa.sweep import device_mesh
from jaxacrobot.tune.plant import PlantParams, plants
from jaxacrobot.tune.surrogate import Margins, SurrogateSpec, hard_fraction, margins

__all__ = ["Constraint", "Goal", "Problem", "Evaluation", "evaluate", "constraint_names", "al_update",
           "plant_params", "sharded_margins"]


@dataclasses.dataclass(frozen=True)
class Constraint:
    """The actuator constraint every design of a problem is measured under.

    Attributes:
        torque_limit_Nm: joint-2 torque limit in the simulated plant (N m), or None.
        gain_norm_max: bound on the state-feedback gain's 2-norm (N m per state unit), or None.
        sharpness: even exponent of the surrogate's smooth saturation (dimensionless).
        fidelity: the simulated plant: ``"rigid"`` (the 4-state Acrobot, torque input) or
            ``"lag"`` (the robot's 5-state torque-lag plant; enough of a constraint by itself
            for an H-infinity design, whose gains are not free parameters).
    """

    torque_limit_Nm: float | None = None
    gain_norm_max: float | None = None
    sharpness: float = 8.0
    fidelity: str = "rigid"

    def __post_init__(self):
        if self.fidelity not in ("rigid", "lag"):
            raise ValueError(f"constraint.fidelity: expected \"rigid\" or \"lag\", got {self.fidelity!r}")
        for name in ("torque_limit_Nm", "gain_norm_max"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ValueError(f"constraint.{name}: must be a finite number > 0, got {v!r}")
        if not (self.sharpness >= 2 and float(self.sharpness).is_integer() and int(self.sharpness) % 2 == 0):
            raise ValueError(f"constraint.sharpness: must be an even integer >= 2, got {self.sharpness!r}")
        if self.torque_limit_Nm is None and self.gain_norm_max is None and self.fidelity == "rigid":
            raise ValueError("constraint: state torque_limit_Nm and/or gain_norm_max (with unlimited torque, "
                             "larger gains always enlarge the basin)")

    def to_dict(self) -> dict:
        out = {}
        if self.fidelity == "lag":
            out["plant"] = ("torque-lag (5 states: the force loop as a first-order lag, "
                            "jaxacrobot.model.robot.lag_dynamics), in the surrogate and the exact sweep")
            if self.torque_limit_Nm is None:
                out["torque_limit_Nm"] = None
        if self.torque_limit_Nm is not None:
            out["torque_limit_Nm"] = self.torque_limit_Nm
            out["surrogate_saturation"] = f"u / (1 + (u / limit)^{int(self.sharpness)})^(1/{int(self.sharpness)})"
            out["exact_saturation"] = "hard clip"
        if self.gain_norm_max is not None:
            out["gain_norm_max"] = self.gain_norm_max
        return out


@dataclasses.dataclass(frozen=True)
class Goal:
    """``kind = "count"`` or ``"min_radius"`` (with the soft ``coverage`` it must reach)."""

    kind: str = "count"
    coverage: float = 0.95

    def __post_init__(self):
        if self.kind not in ("count", "min_radius"):
            raise ValueError(f"goal.kind: expected \"count\" or \"min_radius\", got {self.kind!r}")
        if not 0.0 < self.coverage <= 1.0:
            raise ValueError(f"goal.coverage: must be in (0, 1], got {self.coverage!r}")


@dataclasses.dataclass(frozen=True, eq=False)
class Problem:
    """Everything the objective needs; jitted functions close over it (cached by value).

    Attributes:
        parametrization: e.g. :class:`~jaxacrobot.tune.parametrize.LQRParametrization`.
        constraint: the actuator constraint.
        goal: what to optimize.
        x0s: (N, 4) training initial conditions (numpy).
        spec: the surrogate's settings.
        penalty: ``mu`` of the augmented Lagrangian.
        devices: host devices to shard the initial conditions over (0 = all).
    """

    parametrization: object
    constraint: Constraint
    goal: Goal
    x0s: np.ndarray
    spec: SurrogateSpec
    penalty: float = 20.0
    devices: int = 0

    def __post_init__(self):
        if self.goal.kind == "min_radius" and getattr(self.parametrization, "radius", None) is None:
            raise ValueError("goal.kind: \"min_radius\" needs a tuned radius (design.r_bounds)")
        x0s = np.array(self.x0s, dtype=np.float64)
        x0s.setflags(write=False)
        object.__setattr__(self, "x0s", x0s)

    def _key(self):
        return (self.parametrization, self.constraint, self.goal, self.x0s.shape, self.x0s.tobytes(), self.spec,
                self.penalty, self.devices)

    # compared by value, so that jitted objectives are cached across identical problems
    def __eq__(self, other):
        return isinstance(other, Problem) and self._key() == other._key()

    def __hash__(self):
        return hash(self._key())


def constraint_names(problem: Problem) -> tuple[str, ...]:
    """Names of the constraints ``g <= 0`` of the problem, in multiplier order."""
    names = []
    if problem.constraint.gain_norm_max is not None:
        names.append("gain")
    if problem.goal.kind == "min_radius":
        names.append("coverage")
    return tuple(names)


class Evaluation(NamedTuple):
    """What one objective evaluation measured (all () arrays, ``g`` (n_constraints,)).

    Attributes:
        loss: the augmented Lagrangian.
        objective: the goal's term alone (``-soft`` or the normalized radius).
        soft: soft fraction at rest at the evaluation's temperature.
        hard: fraction with margin > 0 (the surrogate's hard count / N).
        diverged: fraction frozen by the surrogate's box.
        g: constraint values (<= 0 feasible).
        gain_norm: ``||K||_2`` (``||D||_2`` of a dynamic controller, see :func:`static_gain`).
        r: wheel radius (m).
        ok: the synthesis succeeded.
    """

    loss: Array
    objective: Array
    soft: Array
    hard: Array
    diverged: Array
    g: Array
    gain_norm: Array
    r: Array
    ok: Array


def plant_params(problem: Problem, acrobot) -> PlantParams:
    limit = problem.constraint.torque_limit_Nm
    return PlantParams(acrobot, jnp.asarray(math.inf if limit is None else limit),
                       jnp.asarray(float(problem.constraint.sharpness)))


def sharded_margins(problem: Problem, params: PlantParams, controller, temperature) -> Margins:
    """:func:`~jaxacrobot.tune.surrogate.margins` of the training grid, sharded over devices.

    The initial-condition axis is split over a :class:`jax.sharding.Mesh` with
    ``shard_map`` (padding repeats the first initial condition and is dropped); the
    design is replicated. Works under ``jit``, ``jvp`` and ``grad``.
    """
    x0s = jnp.asarray(problem.x0s)
    n = x0s.shape[0]
    n_dev = min(problem.devices or len(jax.devices()), len(jax.devices()), n,
                getattr(problem.parametrization, "max_devices", n))
    smooth = plants(problem.constraint.fidelity)[0]
    run = lambda pp, c, t, x: margins(smooth, pp, c, x, problem.spec, t)
    if n_dev == 1:
        return run(params, controller, temperature, x0s)
    pad = (-n) % n_dev
    x0s = jnp.concatenate([x0s, jnp.tile(x0s[:1], (pad, 1))], axis=0)
    mesh = device_mesh(n_dev)
    rep, ic = PartitionSpec(), PartitionSpec("ic")
    out = jax.shard_map(run, mesh=mesh, in_specs=(rep, rep, rep, ic), out_specs=ic, check_vma=False)(
        params, controller, temperature, x0s)
    return Margins(out.margin[:n], out.diverged[:n], out.dwell[:n])


def static_gain(controller) -> Array:
    """``K`` of a state feedback; for a dynamic controller its direct feedthrough ``D``
    (the high-frequency gain), reported as ``gain_norm`` (only state feedback is bounded)."""
    return controller.K if hasattr(controller, "K") else controller.D


def _psi(g, lam, mu):
    return 0.5 * mu * jnp.maximum(0.0, g + lam / mu) ** 2 - 0.5 * lam**2 / mu


def evaluate(problem: Problem, theta: dict, temperature: Array, multipliers: Array) -> tuple[Array, Evaluation]:
    """The augmented Lagrangian of the problem at ``theta`` (pure; differentiate with ``jax.grad``).

    Args:
        problem: the problem.
        theta: the parametrization's unconstrained parameters.
        temperature: () sigmoid temperature of the soft count (margin units, natural log).
        multipliers: (n_constraints,) current multipliers, >= 0.

    Returns:
        ``(loss, Evaluation)``.
    """
    design = problem.parametrization.build(theta)
    m = sharded_margins(problem, plant_params(problem, design.acrobot), design.controller, temperature)
    soft = jnp.mean(m.dwell)
    K = jnp.ravel(static_gain(design.controller))
    gain_norm = jnp.sqrt(jnp.sum(K * K))
    gs = []
    if problem.constraint.gain_norm_max is not None:
        gs.append(gain_norm / problem.constraint.gain_norm_max - 1.0)
    r = jnp.asarray(design.acrobot.r, dtype=jnp.float64)
    if problem.goal.kind == "min_radius":
        lo, hi = problem.parametrization.radius
        objective = (r - lo) / (hi - lo)
        gs.append(problem.goal.coverage - soft)
    else:
        objective = -soft
    g = jnp.stack(gs) if gs else jnp.zeros((0,))
    loss = objective + jnp.sum(_psi(g, multipliers, problem.penalty))
    ev = Evaluation(loss, objective, soft, hard_fraction(m.margin), jnp.mean(m.diverged.astype(jnp.float64)),
                    jax.lax.stop_gradient(g), gain_norm, r, design.ok)
    return loss, ev


def al_update(multipliers: Array, g: Array, mu: float) -> Array:
    """Multiplier step of the augmented Lagrangian: ``max(0, lam + mu g)``."""
    return jnp.maximum(0.0, multipliers + mu * g)
