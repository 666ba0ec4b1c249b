"""The tuning problem: goal, actuator constraint, and the differentiable objective.

The goals:

* ``count``: maximize the soft fraction of the training grid brought to rest; with
  ``set_points_deg``, of the training grid around each of several set points of the robot
  (the summed basins: :attr:`Problem.parts`, one single-set-point problem per set point);
* ``volume``: the same of a fixed sample of a box of initial states (the full-state basin);
* ``certified``: maximize the share of a box of initial states that the candidate's proven
  invariant set covers (:mod:`jaxacrobot.tune.certified`, which has its own surrogate);
* ``minimize``: minimize one bounded design variable (e.g. the wheel radius ``model.r``)
  subject to a soft coverage of at least ``coverage`` (co-design).

Constraints ``g(theta) <= 0`` (dimensionless) enter through the augmented Lagrangian
of Powell-Hestenes-Rockafellar for inequalities,
``psi(g, lam) = mu/2 max(0, g + lam/mu)^2 - lam^2 / (2 mu)``, with the multiplier step
``lam <- max(0, lam + mu g)`` taken after every iteration:

* ``gain``: ``||K||_2 / gain_norm_max - 1`` (the paper compared designs "with gains of
  similar magnitude");
* ``robust``: ``(max_i alpha_i + robust_decay) / robust_scale``, ``alpha_i`` the spectral
  abscissa of the linearized closed loop on the nominal model and the four corners of a
  ``+-robust_mass_inertia`` error in the link masses and inertias
  (:mod:`jaxacrobot.control.robust`): every model's loop decays at least at ``robust_decay``;
* ``coverage`` (``minimize`` only): ``coverage - soft fraction``;
* the candidate checks of :mod:`jaxacrobot.tune.validation` (co-design of the robot: working
  range, balance point, holding force, physical fields), one ``g`` per check; a candidate that
  fails one is infeasible (``ok`` False).

A torque limit is not a constraint on ``theta`` but part of the plant
(:class:`~jaxacrobot.model.plant.Saturated`): the surrogate simulates a smooth saturation,
the exact verification a hard clip. So is the cylinder's force limit
(:class:`~jaxacrobot.model.plant.ForceLimited`, ``force_limit``): a torque limit
``J(q2) [F_min, F_max]`` that moves with the state and with the candidate's actuator. So is
the actuator's dynamics: ``fidelity = "lag"`` simulates the robot's 5-state torque-lag plant
(the force loop as a first-order lag), which is what limits an H-infinity design of the
cutoffs (a design that ignores the lag destabilizes the loop).
"""

import dataclasses
import math
from typing import Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec

from jaxacrobot._types import Array
from jaxacrobot.control.controllers import LinearController, StateFeedback
from jaxacrobot.control.designs import LQR, Gains, Hinf, OutputFeedback, ScheduledGains
from jaxacrobot.control.hinf import hinfsyn
from jaxacrobot.control.robust import perturbed_linearizations, robust_abscissae
from jaxacrobot.control.uncertain import generalized_plant, uncertain_linearization
from jaxacrobot.model.equilibria import equilibrium
from jaxacrobot.model.plant import ForceLimited, Saturated, make_plant
from jaxacrobot.roa.sweep import device_mesh
from jaxacrobot.roa.volume import VolumeBox
from jaxacrobot.spec import FieldError
from jaxacrobot.tune.surrogate import Margins, SurrogateSpec, hard_fraction, margins
from jaxacrobot.tune.validation import Validation, check_names, field_bounds
from jaxacrobot.tune.validation import checks as _checks_of
from jaxacrobot.tune.variables import Parametrization

__all__ = ["Constraint", "Goal", "HinfSynthesisOptions", "Problem", "Evaluation", "Realized", "realize",
           "Surrogate", "surrogate", "evaluate", "constraint_names", "al_update", "sharded_margins", "validity", "grid_shift",
           "robust_margin", "constraint_values", "direct_gain_norm"]


@dataclasses.dataclass(frozen=True)
class Constraint:
    """The constraints every design of a problem is measured under.

    Attributes:
        torque_limit_Nm: joint-2 torque limit in the simulated plant (N m), or None.
        gain_norm_max: bound on the state-feedback gain's 2-norm (N m per state unit), or None.
        sharpness: even exponent of the surrogate's smooth saturation (dimensionless).
        force_limit: the cylinder's force limit in the simulated plant
            (:class:`~jaxacrobot.model.plant.ForceLimited`): ``"actuator"`` for what the supply
            gives on the piston areas (each candidate's own), a number for ``|F| <=`` it (N), or
            None. A state-dependent torque limit ``J(q2) [F_min, F_max]``; needs an actuator.
        robust_mass_inertia: robust stability: the relative error ``delta`` in the link masses
            (m1, m2 together) and inertias (I1, I2 together) at whose four corners
            ``(1 +- delta, 1 +- delta)``, and on the nominal model, the linearized closed loop
            must be stable (:mod:`jaxacrobot.control.robust`), or None.
        robust_decay: the decay rate every one of those loops must reach (1/s, >= 0): the
            constraint is ``max Re(lambda) <= -robust_decay``.
        robust_scale: the rate that makes the constraint dimensionless (1/s, > 0):
            ``g = (max Re(lambda) + robust_decay) / robust_scale``.
    """

    torque_limit_Nm: float | None = None
    gain_norm_max: float | None = None
    sharpness: float = 8.0
    force_limit: float | str | None = None
    robust_mass_inertia: float | None = None
    robust_decay: float = 0.0
    robust_scale: float = 1.0

    def __post_init__(self):
        for name in ("torque_limit_Nm", "gain_norm_max"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise FieldError("Constraint", name, f"must be a finite number > 0, got {v!r}")
        if not (self.sharpness >= 2 and float(self.sharpness).is_integer() and int(self.sharpness) % 2 == 0):
            raise FieldError("Constraint", "sharpness", f"must be an even integer >= 2, got {self.sharpness!r}")
        f = self.force_limit
        if isinstance(f, str) and f != "actuator":
            raise FieldError("Constraint", "force_limit", f"expected \"actuator\" or a force (N), got {f!r}")
        if f is not None and not isinstance(f, str) and not (math.isfinite(f) and f > 0):
            raise FieldError("Constraint", "force_limit", f"must be a finite force > 0 (N) or \"actuator\", got {f!r}")
        d = self.robust_mass_inertia
        if d is not None and not (math.isfinite(d) and 0.0 < d < 1.0):
            raise FieldError("Constraint", "robust_mass_inertia", f"must be a relative error in (0, 1), got {d!r}")
        if not (math.isfinite(self.robust_decay) and self.robust_decay >= 0):
            raise FieldError("Constraint", "robust_decay", f"must be a finite rate >= 0 (1/s), got {self.robust_decay!r}")
        if not (math.isfinite(self.robust_scale) and self.robust_scale > 0):
            raise FieldError("Constraint", "robust_scale", f"must be a finite rate > 0 (1/s), got {self.robust_scale!r}")
        if d is None and (self.robust_decay, self.robust_scale) != (0.0, 1.0):
            raise FieldError("Constraint", "robust_decay", "belongs to robust_mass_inertia (not given)")

    @property
    def force(self) -> float | None:
        """The force bound of :class:`~jaxacrobot.model.plant.ForceLimited` (N); None: the actuator's."""
        return None if self.force_limit in (None, "actuator") else float(self.force_limit)

    @property
    def robust(self) -> bool:
        """True when the problem has the robust-stability constraint."""
        return self.robust_mass_inertia is not None

    @property
    def limit(self) -> float:
        """The torque limit (N m), ``inf`` for none."""
        return math.inf if self.torque_limit_Nm is None else float(self.torque_limit_Nm)

    def admits(self, ok, gain_norm, robust) -> np.ndarray:
        """Which designs meet the constraint (numpy, elementwise): ``ok`` (synthesis and candidate
        checks), a finite ``gain_norm`` within the gain bound, and the robust-stability
        constraint's ``g`` (``robust``, NaN fails) ``<= 0`` when there is one."""
        norm = np.asarray(gain_norm, dtype=float)
        keep = np.asarray(ok, dtype=bool) & np.isfinite(norm)
        if self.gain_norm_max is not None:
            keep = keep & (norm <= self.gain_norm_max)
        if self.robust:
            keep = keep & (np.asarray(robust, dtype=float) <= 0.0)  # False on NaN
        return keep

    def plant(self, plant, smooth: bool) -> Saturated:
        """``plant`` behind this constraint's torque limit (and force limit): smooth (surrogate)
        or hard (exact)."""
        if self.force_limit is not None:
            plant = ForceLimited(plant, self.force, smooth, float(self.sharpness))
        return Saturated(plant, self.limit, smooth, float(self.sharpness))


@dataclasses.dataclass(frozen=True)
class Goal:
    """What to optimize.

    Attributes:
        kind: ``"count"`` (the soft count of the training grid), ``"volume"`` (the same of a
            fixed sample of a box of initial states, velocities too: the full-state basin; the
            tuning driver builds it), ``"certified"`` (the share of the box, :attr:`Problem.box`,
            inside the candidate's proven invariant set: :mod:`jaxacrobot.tune.certified`) or
            ``"minimize"`` (a bounded variable, with the soft ``coverage`` as a constraint).
        variable: the minimized variable's path (``"model.r"``), for ``"minimize"``.
        coverage: ``"minimize"``: the fraction of the training grid to cover (default 0.95).
        bisect_steps: ``"minimize"``: exact bisection steps on the variable with the others
            held at the tuned values, done by the tuning driver (0 = off; default 6).
        set_points_deg: ``"count"`` on the robot: count the training grid around each of
            these link-1 set points (deg, distinct, in (0, 90)) and sum the basins (a gain
            schedule's goal); None: the problem's one set point.
    """

    kind: Literal["count", "volume", "certified", "minimize"] = "count"
    variable: str | None = None
    coverage: float | None = None
    bisect_steps: int | None = None
    set_points_deg: tuple[float, ...] | None = None

    def __post_init__(self):
        if self.kind not in ("count", "volume", "certified", "minimize"):
            raise FieldError("Goal", "kind",
                             f"expected 'count', 'volume', 'certified' or 'minimize', got {self.kind!r}")
        sp = self.set_points_deg
        if sp is not None:
            if self.kind != "count":
                raise FieldError("Goal", "set_points_deg", "only with kind = \"count\" (the summed basins)")
            if not sp or any(not 0.0 < float(q) < 90.0 for q in sp) or len(set(sp)) != len(sp):
                raise FieldError("Goal", "set_points_deg", f"expected distinct set points in (0, 90) deg, got {list(sp)}")
        if self.kind in ("count", "volume", "certified"):
            for name in ("variable", "coverage", "bisect_steps"):
                if getattr(self, name) is not None:
                    raise FieldError("Goal", name, "only with kind = \"minimize\"")
            return
        if self.variable is None:
            raise FieldError("Goal", "variable", "required with kind = \"minimize\" (e.g. \"model.r\")")
        if self.coverage is None:
            object.__setattr__(self, "coverage", 0.95)
        if self.bisect_steps is None:
            object.__setattr__(self, "bisect_steps", 6)
        if not 0.0 < self.coverage <= 1.0:
            raise FieldError("Goal", "coverage", f"must be in (0, 1], got {self.coverage!r}")
        if self.bisect_steps < 0:
            raise FieldError("Goal", "bisect_steps", f"expected an integer >= 0, got {self.bisect_steps!r}")


@dataclasses.dataclass(frozen=True)
class HinfSynthesisOptions:
    """How the tuning loop synthesizes H-infinity designs (its gamma bisection).

    Attributes:
        gamma_range: ``(gamma_min, gamma_max)`` of the bisection.
        rtol: the bisection's relative accuracy of ``gamma_opt``.
        gamma: synthesize at this fixed level instead (no bisection; ``ok`` is False where it
            is not achievable).
    """

    gamma_range: tuple[float, float] = (1e-6, 1e6)
    rtol: float = 1e-7
    gamma: float | None = None

    def __post_init__(self):
        lo, hi = self.gamma_range
        if not 0.0 < lo < hi:
            raise FieldError("HinfSynthesisOptions", "gamma_range",
                             f"expected 0 < gamma_min < gamma_max, got {list(self.gamma_range)}")
        if not 0.0 < self.rtol < 0.1:
            raise FieldError("HinfSynthesisOptions", "rtol", f"must be in (0, 0.1), got {self.rtol!r}")


@dataclasses.dataclass(frozen=True, eq=False)
class Problem:
    """Everything the objective needs; jitted functions close over it (cached by value).

    Attributes:
        parametrization: the start and the tuned variables.
        constraint: the actuator constraint.
        goal: what to optimize.
        x0s: (N, n) training initial conditions (numpy).
        spec: the surrogate's settings.
        q1: the set point (rad), None for upright.
        fidelity: the simulated plant, ``"ideal"`` or ``"lag"``.
        synthesis: how H-infinity designs are synthesized.
        penalty: ``mu`` of the augmented Lagrangian.
        devices: host devices to shard the initial conditions over (0 = all).
        validation: the candidate checks (:mod:`jaxacrobot.tune.validation`).
        q2_span: ``(lo, hi)`` q2 offsets (rad) from each candidate's set point that its
            cylinder's working range must cover; None: the training grid's (``x0s``). The
            validation's margin widens it.
        box: ``goal.kind = "certified"``: the box of initial-state offsets
            (:class:`~jaxacrobot.roa.volume.VolumeBox`) whose share the proven set covers.

    With ``goal.set_points_deg`` the problem is the sum of :attr:`parts`: one problem per set
    point, whose training grid is ``x0s`` moved from the start's balance point at ``q1`` to
    the start's balance point there (the same offsets around every set point).
    """

    parametrization: Parametrization
    constraint: Constraint
    goal: Goal
    x0s: np.ndarray
    spec: SurrogateSpec
    q1: float | None = None
    fidelity: Literal["ideal", "lag"] = "ideal"
    synthesis: HinfSynthesisOptions = HinfSynthesisOptions()
    penalty: float = 20.0
    devices: int = 0
    validation: Validation = Validation()
    q2_span: tuple[float, float] | None = None
    box: VolumeBox | None = None

    def __post_init__(self):
        if (self.goal.kind == "certified") != (self.box is not None):
            raise FieldError("", "volume", "goal.kind = \"certified\" and a box go together")
        if self.goal.kind == "minimize":
            names = self.parametrization.names
            if self.goal.variable not in names or \
                    self.parametrization.variables[names.index(self.goal.variable)].scale != "bounded":
                raise FieldError("", "goal.variable", f"{self.goal.variable!r} must be a bounded [[variable]]")
        if self.fidelity not in ("ideal", "lag"):
            raise FieldError("", "plant.fidelity", f"tuning simulates \"ideal\" or \"lag\", got {self.fidelity!r}")
        x0s = np.array(self.x0s, dtype=np.float64)
        x0s.setflags(write=False)
        object.__setattr__(self, "x0s", x0s)
        # the uncertainty model of an H-infinity design does not depend on theta unless the
        # model is tuned: computed once here, as constants
        design = self.parametrization.candidate.controller
        fixed_model = not any(n.startswith("model") for n in self.parametrization.names)
        unc = None
        if isinstance(design, Hinf) and fixed_model:
            lo, hi = (math.radians(v) for v in design.q1_range_deg)
            with jax.ensure_compile_time_eval():
                unc = uncertain_linearization(self.parametrization.candidate.model, lo, hi, design.points)
            unc = jax.tree_util.tree_map(np.asarray, unc)
        object.__setattr__(self, "_uncertainty", unc)
        # likewise the perturbed plants of the robust-stability constraint
        lin = None
        if self.constraint.robust and fixed_model:
            with jax.ensure_compile_time_eval():
                lin = perturbed_linearizations(self.parametrization.candidate.model, self.q1, self.fidelity,
                                               self.constraint.robust_mass_inertia)
            lin = tuple(np.asarray(m) for m in lin)
        object.__setattr__(self, "_robust_plants", lin)
        self._init_validation()
        self._init_parts()

    def _init_parts(self) -> None:
        sp = self.goal.set_points_deg
        if sp is None:
            object.__setattr__(self, "_parts", None)
            return
        if self.q1 is None:
            raise FieldError("", "goal.set_points_deg", "sums basins at set points of the robot (a model with an "
                             "actuator and setpoint.q1_deg)")
        plant = make_plant(self.parametrization.candidate.model, self.fidelity)
        with jax.ensure_compile_time_eval():
            ref = np.asarray(plant.set_point(self.q1)[0], dtype=np.float64)
            parts = []
            for q in sp:
                x = np.asarray(plant.set_point(math.radians(float(q)))[0], dtype=np.float64)
                parts.append(dataclasses.replace(self, goal=Goal(), q1=math.radians(float(q)), x0s=self.x0s - ref + x))
        object.__setattr__(self, "_parts", tuple(parts))

    @property
    def parts(self) -> tuple["Problem", ...]:
        """The single-set-point problems whose counts the goal sums: one per
        ``goal.set_points_deg`` (their ``q1`` each set point, their goal a plain count), or
        ``(self,)``."""
        return (self,) if self._parts is None else self._parts

    @property
    def runs(self) -> int:
        """Training runs of one surrogate evaluation: ``x0s`` times the number of set points."""
        return int(self.x0s.shape[0]) * len(self.parts)

    def _init_validation(self) -> None:
        start = self.parametrization.candidate
        p = start.model
        tuned = self.parametrization.names
        names = check_names(self.validation, p, tuned, self.q1, self.constraint.force_limit is not None)
        object.__setattr__(self, "_checks", names)
        object.__setattr__(self, "_bounds", field_bounds(start, tuned))
        moving = self.q1 is not None and any(n.startswith("model.") for n in tuned)
        x_start = None
        if moving or names:
            with jax.ensure_compile_time_eval():
                x_start = np.asarray(make_plant(p, self.fidelity).set_point(self.q1)[0], dtype=np.float64)
        # the training grid follows each candidate's set point (as the exact counts' grids do)
        object.__setattr__(self, "_set_point", x_start if moving else None)
        span = self.q2_span if names else None  # only the working-range check reads it
        if span is None and names:
            d = self.x0s[:, 1] - (x_start[1] if x_start is not None else 0.0)
            span = (float(np.min(d)), float(np.max(d)))
        if span is not None:
            m = math.radians(self.validation.q2_margin_deg)
            span = (float(span[0]) - m, float(span[1]) + m)
        object.__setattr__(self, "_q2_cover", span)

    @property
    def checks(self) -> tuple[str, ...]:
        """The candidate checks that apply (:func:`jaxacrobot.tune.validation.check_names`)."""
        return self._checks

    @property
    def q2_cover(self) -> tuple[float, float] | None:
        """The q2 offsets (rad) from the set point the working range must cover (margin included)."""
        return self._q2_cover

    @property
    def hinf(self) -> bool:
        """True when the tuned design is an H-infinity synthesis."""
        return isinstance(self.parametrization.candidate.controller, Hinf)

    @property
    def max_devices(self) -> int:
        # an H-infinity surrogate runs on one device: jitted with the synthesis and sharded over
        # 2 host devices it hung (every thread idle, docs/hinf.md "Large vmaps on CPU")
        return 1 if self.hinf else self.x0s.shape[0]

    def _key(self):
        goal = (self.goal.kind, self.goal.variable, self.goal.coverage, self.goal.set_points_deg)  # bisect_steps: the driver's
        return (self.parametrization, self.constraint, goal, self.x0s.shape, self.x0s.tobytes(), self.spec,
                self.q1, self.fidelity, self.synthesis, self.penalty, self.devices, self._checks, self._q2_cover,
                self.box)

    # compared by value, so that jitted objectives are cached across identical problems
    def __eq__(self, other):
        return isinstance(other, Problem) and self._key() == other._key()

    def __hash__(self):
        return hash(self._key())


class Realized(NamedTuple):
    """A candidate as the surrogate simulates it.

    Attributes:
        plant: the simulated plant (without the torque limit).
        controller: the controller.
        ok: () bool, the synthesis succeeded and the candidate passed its checks.
        info: what the synthesis reports (``gamma``, ``gamma_opt`` of an H-infinity design);
            ``validity``: the checks' ``g`` (:attr:`Problem.checks` order) when any apply.
    """

    plant: object
    controller: object
    ok: Array
    info: dict


def realize(problem: Problem, candidate) -> Realized:
    """The plant and controller of a candidate (pure JAX, differentiable in its fields).

    A failed H-infinity synthesis (``ok`` False, NaN-filled under ``jit``) gives the zero
    controller (``u = u_eq``), so nothing non-finite reaches the simulation or its tangents.
    Where the problem validates candidates (:attr:`Problem.checks`), ``ok`` also requires
    every check's ``g <= 0`` (False on NaN), and ``info["validity"]`` holds the ``g``.
    """
    r = _realize_design(problem, candidate)
    if not problem.checks:
        return r
    g = validity(problem, candidate)
    return Realized(r.plant, r.controller, jnp.logical_and(r.ok, jnp.all(g <= 0.0)), {**r.info, "validity": g})


def validity(problem: Problem, candidate) -> Array:
    """``g`` (len(problem.checks),) of the candidate's checks (:func:`jaxacrobot.tune.validation.checks`)."""
    return _checks_of(problem.checks, candidate, problem.q1, problem.q2_cover, problem.constraint.force,
                      problem._bounds)


def grid_shift(problem: Problem, plant) -> Array | None:
    """How far the candidate's set point (as a state of ``plant``) moved from the start's, or
    None when it cannot move (no model field tuned, or upright): the surrogate's training grid
    is the start's grid moved by it, as each exact count's grid is centred on its own set point."""
    if problem._set_point is None:
        return None
    return plant.set_point(problem.q1)[0] - jnp.asarray(problem._set_point)


def _realize_design(problem: Problem, candidate) -> Realized:
    p, design = candidate.model, candidate.controller
    plant = make_plant(p, problem.fidelity)
    if isinstance(design, LQR):
        res = design.solve(p, problem.q1)
        return Realized(plant, StateFeedback(res.K, res.x_eq, res.u_eq), res.ok, {})
    if isinstance(design, (Gains, OutputFeedback, ScheduledGains)):
        return Realized(plant, design.build(p, problem.q1, problem.fidelity), jnp.asarray(True), {})
    if isinstance(design, Hinf):
        start = problem.parametrization.candidate
        same = (p is start.model and isinstance(start.controller, Hinf)
                and (design.q1_range_deg, design.points) == (start.controller.q1_range_deg, start.controller.points))
        unc = problem._uncertainty if same else None
        if unc is None:
            lo, hi = (math.radians(v) for v in design.q1_range_deg)
            unc = uncertain_linearization(p, lo, hi, design.points)
        P = generalized_plant(unc, design.weights)
        opt = problem.synthesis
        lo, hi = opt.gamma_range
        res = hinfsyn(P, nmeas=4, ncon=1, gamma=opt.gamma, margin=design.margin, gamma_min=lo, gamma_max=hi,
                      rtol=opt.rtol)
        ok = jnp.asarray(res.ok)
        mats = tuple(jnp.where(ok, m, 0.0) for m in res.controller)  # select: NaNs never enter
        x4, tau = equilibrium(p, problem.q1)
        return Realized(plant, LinearController(*mats, x4, tau), ok, {"gamma": res.gamma, "gamma_opt": res.gamma_opt})
    raise ValueError(f"controller: cannot tune a {type(design).__name__}")


def robust_margin(problem: Problem, model, controller) -> Array:
    """``g`` of the robust-stability constraint (:class:`Constraint`): ``(max_i alpha_i +
    robust_decay) / robust_scale`` over the nominal and the four corner models (pure JAX).

    Args:
        problem: the problem (its constraint, set point and plant fidelity).
        model: the candidate's model (when it is the start's, which it is whenever no model
            field is tuned, the perturbed plants computed with the problem are used).
        controller: the realized controller.
    """
    c = problem.constraint
    if not c.robust:
        raise ValueError("constraint.robust_mass_inertia: the problem has no robust-stability constraint")
    same = model is problem.parametrization.candidate.model  # the start's model: its plants are computed
    alpha = robust_abscissae(controller, model, problem.q1, problem.fidelity, c.robust_mass_inertia,
                             linearizations=problem._robust_plants if same else None)
    return (jnp.max(alpha) + c.robust_decay) / c.robust_scale


def constraint_names(problem: Problem) -> tuple[str, ...]:
    """Names of the constraints ``g <= 0`` of the problem, in multiplier order."""
    names = []
    if problem.constraint.gain_norm_max is not None:
        names.append("gain")
    if problem.constraint.robust:
        names.append("robust")
    if problem.goal.kind == "minimize":
        names.append("coverage")
    names += list(problem.checks)
    return tuple(names)


def direct_gain_norm(controller) -> Array:
    """``||K||_2`` of the controller's direct gain (its entries' root sum of squares): what the
    gain bound ``gain_norm_max`` limits."""
    K = jnp.ravel(controller.direct_gain())
    return jnp.sqrt(jnp.sum(K * K))


def constraint_values(problem: Problem, gain_norm, robust=None, validity=None, soft=None) -> Array:
    """``g`` (:func:`constraint_names` order, ``<= 0`` feasible): the gain bound's ``|K| / max - 1``,
    the robust-stability constraint's ``robust``, ``goal.coverage - soft`` of a minimized variable
    (left out when ``soft`` is None: the constraints of the design alone), the candidate checks'
    ``validity``."""
    gs = []
    if problem.constraint.gain_norm_max is not None:
        gs.append(gain_norm / problem.constraint.gain_norm_max - 1.0)
    if problem.constraint.robust:
        gs.append(robust)
    if problem.goal.kind == "minimize" and soft is not None:
        gs.append(problem.goal.coverage - soft)
    if problem.checks:
        gs += list(validity)
    return jnp.stack(gs) if gs else jnp.zeros((0,))


class Evaluation(NamedTuple):
    """What one objective evaluation measured (all () arrays, ``g`` (n_constraints,)).

    Attributes:
        loss: the augmented Lagrangian.
        objective: the goal's term alone (``-soft`` or the normalized minimized variable).
        soft: soft fraction at rest at the evaluation's temperature.
        hard: fraction with margin > 0 (the surrogate's hard count / N).
        diverged: fraction frozen by the surrogate's box.
        g: constraint values (<= 0 feasible).
        gain_norm: ``||K||_2`` (``||D||_2`` of a dynamic controller: its direct gain).
        values: (n_variables,) the tuned fields' values.
        ok: the synthesis succeeded.
    """

    loss: Array
    objective: Array
    soft: Array
    hard: Array
    diverged: Array
    g: Array
    gain_norm: Array
    values: Array
    ok: Array


def sharded_margins(problem: Problem, plant, controller, temperature, shift=None) -> Margins:
    """:func:`~jaxacrobot.tune.surrogate.margins` of the training grid, sharded over devices.

    The initial-condition axis is split over a :class:`jax.sharding.Mesh` with
    ``shard_map`` (padding repeats the first initial condition and is dropped); the
    design is replicated. Works under ``jit``, ``jvp`` and ``grad``. ``shift`` (n,), when
    given, moves every initial condition (:func:`grid_shift`).
    """
    x0s = jnp.asarray(problem.x0s)
    if shift is not None:
        x0s = x0s + shift[None, :]
    n = x0s.shape[0]
    n_dev = min(problem.devices or len(jax.devices()), len(jax.devices()), n, problem.max_devices)
    run = lambda pl, c, t, x: margins(pl, c, x, problem.spec, t)
    if n_dev == 1:
        return run(plant, controller, temperature, x0s)
    pad = (-n) % n_dev
    x0s = jnp.concatenate([x0s, jnp.tile(x0s[:1], (pad, 1))], axis=0)
    mesh = device_mesh(n_dev)
    rep, ic = PartitionSpec(), PartitionSpec("ic")
    out = jax.shard_map(run, mesh=mesh, in_specs=(rep, rep, rep, ic), out_specs=ic, check_vma=False)(
        plant, controller, temperature, x0s)
    return Margins(out.margin[:n], out.diverged[:n], out.dwell[:n])


class Surrogate(NamedTuple):
    """The surrogate simulation of one candidate over every set point of a problem (pure JAX).

    Attributes:
        margins: the training grid's :class:`~jaxacrobot.tune.surrogate.Margins`, the set
            points' grids one after another (:attr:`Problem.parts` order).
        gain_norm: () the largest ``||direct gain||_2`` over the set points.
        robust: () the largest ``g`` of the robust-stability constraint, None without one.
        validity: the candidate checks' ``g`` (the largest over the set points), None without any.
        ok: () every set point's synthesis succeeded and passed its checks.
    """

    margins: Margins
    gain_norm: Array
    robust: Array | None
    validity: Array | None
    ok: Array


def surrogate(problem: Problem, candidate, temperature) -> Surrogate:
    """Realize ``candidate`` at every set point of ``problem`` (:attr:`Problem.parts`) and
    simulate its training grids on the smooth-saturated plant (:func:`sharded_margins`)."""
    outs = []
    for part in problem.parts:
        r = realize(part, candidate)
        plant = part.constraint.plant(r.plant, smooth=True)
        m = sharded_margins(part, plant, r.controller, temperature, grid_shift(part, r.plant))
        robust = robust_margin(part, r.plant.model, r.controller) if part.constraint.robust else None
        outs.append(Surrogate(m, direct_gain_norm(r.controller), robust, r.info.get("validity"), r.ok))
    if len(outs) == 1:
        return outs[0]
    worst = lambda xs: None if xs[0] is None else jnp.max(jnp.stack(xs), axis=0)
    return Surrogate(jax.tree_util.tree_map(lambda *a: jnp.concatenate(a), *(o.margins for o in outs)),
                     worst([o.gain_norm for o in outs]), worst([o.robust for o in outs]),
                     worst([o.validity for o in outs]), jnp.all(jnp.stack([o.ok for o in outs])))


def _psi(g, lam, mu):
    return 0.5 * mu * jnp.maximum(0.0, g + lam / mu) ** 2 - 0.5 * lam**2 / mu


def evaluate(problem: Problem, theta, temperature: Array, multipliers: Array) -> tuple[Array, Evaluation]:
    """The augmented Lagrangian of the problem at ``theta`` (pure; differentiate with ``jax.grad``).

    Args:
        problem: the problem.
        theta: the parametrization's unconstrained coordinates (a tuple of () arrays).
        temperature: () sigmoid temperature of the soft count (margin units, natural log).
        multipliers: (n_constraints,) current multipliers, >= 0.

    Returns:
        ``(loss, Evaluation)``.
    """
    par = problem.parametrization
    sur = surrogate(problem, par.candidate_at(theta), temperature)
    m, gain_norm = sur.margins, sur.gain_norm
    soft = jnp.mean(m.dwell)
    values = jnp.stack([jnp.asarray(v, dtype=jnp.float64) for v in par.values(theta)])
    if problem.goal.kind == "minimize":
        i = par.index(problem.goal.variable)
        var = par.variables[i]
        objective = (values[i] - var.lo) / (var.hi - var.lo)
    else:
        objective = -soft
    g = constraint_values(problem, gain_norm, sur.robust, sur.validity, soft)
    loss = objective + jnp.sum(_psi(g, multipliers, problem.penalty))
    ev = Evaluation(loss, objective, soft, hard_fraction(m.margin), jnp.mean(m.diverged.astype(jnp.float64)),
                    jax.lax.stop_gradient(g), gain_norm, values, sur.ok)
    return loss, ev


def al_update(multipliers: Array, g: Array, mu: float) -> Array:
    """Multiplier step of the augmented Lagrangian: ``max(0, lam + mu g)``."""
    return jnp.maximum(0.0, multipliers + mu * g)
