"""Validation of co-design candidates: the physical checks a candidate passes before it is simulated.

When a tuning run varies the robot's mechanics (masses, lengths, the cylinder's mounts and
stroke), a candidate can be a robot that cannot exist or cannot work: a negative mass, a
centre of mass beyond its link, no balance point at the set point, a holding torque the
cylinder cannot give, or a cylinder that runs out of stroke inside the region the basin is
counted on. :func:`checks` measures each of these as a dimensionless ``g <= 0`` (pure JAX,
differentiable almost everywhere, NaN where the candidate has no set point at all):

* ``fields``: every tuned model field within its declared sign (``quantity(bound=...)``:
  ``pos`` > 0, ``nonneg`` >= 0, ``unit`` in (0, 1]), relative to its start value;
* ``geometry``: ``lc1 <= l1`` and ``lc2 <= l2`` (each link's centre-of-mass parameter within its
  length) and, with an actuator, a supply above atmosphere (``Ps > P0``);
* ``equilibrium`` (a leaning set point): the balance point exists, ``|cos(q1 + q2)| <= 1`` of
  :func:`~jaxacrobot.model.balance_ratio`;
* ``holding_force`` (under a force limit): the piston force that holds the set point,
  ``tau_eq / J(q2_eq)``, within ``[F_min, F_max]``;
* ``working_range`` (with an actuator): the cylinder's working range covers the grid. Over the
  q2 the cylinder must reach -- the declared working range ``[q2_min, q2_max]`` (the least
  range the designer asks for) together with the grids' q2 offsets (and a margin) around the
  candidate's own balance point ``q2_eq`` -- the piston position ``x = S(q2) - S0`` stays in
  ``[0, stroke]`` (the cylinder's length in ``[S0, S0 + stroke]``) and the moment arm ``J``
  keeps one sign with ``|J| >= 5 %`` of ``min(C, F)``; and the balance pose lies in the
  declared range (as :func:`~jaxacrobot.control.robot_lqr` requires). On the declared range
  this is the check :class:`~jaxacrobot.model.Linkage` makes on construction (so a feasible
  candidate can always be built with concrete values); here it is written as smooth terms.

The tuning objective (:func:`jaxacrobot.tune.objective.realize`) folds them into the
candidate's ``ok``: an infeasible candidate is never simulated by the exact counts, scores
below every feasible one, and enters the augmented Lagrangian with these ``g``.
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp

from jaxacrobot._pytree import is_traced, quantities
from jaxacrobot._types import Array
from jaxacrobot.model import pneumatic as pn
from jaxacrobot.model.equilibria import balance_ratio, equilibrium
from jaxacrobot.model.params import AcrobotParams
from jaxacrobot.spec import FieldError, get_path

__all__ = ["Validation", "CHECKS", "check_names", "checks", "field_bounds", "J_MIN_FRACTION"]

#: every check, in the order :func:`checks` returns them
CHECKS = ("fields", "geometry", "equilibrium", "holding_force", "working_range")
#: the moment arm must stay above this fraction of ``min(C, F)`` over the working range (as
#: :class:`~jaxacrobot.model.Linkage` requires)
J_MIN_FRACTION = pn._J_MIN_FRACTION


@dataclasses.dataclass(frozen=True)
class Validation:
    """Which candidates a tuning run accepts (the config's ``[validation]`` table).

    Attributes:
        enabled: None (the default): on when a field of the model is tuned and the model has
            an actuator (the robot); ``true`` / ``false`` force it on or off.
        q2_margin_deg: the working range must cover the grids' q2 span around the candidate's
            set point widened by this much at each end (deg, >= 0): room for the runs'
            excursions beyond their initial conditions.
    """

    enabled: bool | None = None
    q2_margin_deg: float = 0.0

    def __post_init__(self):
        if not (math.isfinite(self.q2_margin_deg) and 0.0 <= self.q2_margin_deg < 180.0):
            raise FieldError("Validation", "q2_margin_deg", f"must be in [0, 180) deg, got {self.q2_margin_deg!r}")


def field_bounds(candidate, paths) -> tuple[tuple[str, str, float], ...]:
    """``(path, bound, |start value| or 1)`` of the tuned model fields with a sign bound."""
    out = []
    for path in paths:
        if not path.startswith("model.") or path.endswith("]"):
            continue
        owner_path, name = path.rsplit(".", 1)
        owner = get_path(candidate, owner_path)
        bound = quantities(type(owner)).get(name, (None, "any"))[1]
        if bound != "any":
            ref = abs(float(get_path(candidate, path)))
            out.append((path, bound, ref if ref > 0 else 1.0))
    return tuple(out)


def check_names(validation: Validation, p: AcrobotParams, tuned: tuple[str, ...], q1, force_limited: bool) -> tuple:
    """The checks that apply (a subset of :data:`CHECKS`, in order); empty when validation is off."""
    on = validation.enabled
    if on is None:
        on = p.actuator is not None and any(t.startswith("model.") for t in tuned)
    if not on:
        return ()
    names = ["fields", "geometry"]
    if q1 is not None:
        names.append("equilibrium")
    if force_limited and p.actuator is not None:
        names.append("holding_force")
    if p.actuator is not None:
        names.append("working_range")
    return tuple(names)


def _fields(candidate, bounds) -> Array:
    terms = [jnp.asarray(-1.0)]
    for path, bound, ref in bounds:
        v = get_path(candidate, path)
        if bound == "pos":
            terms.append((1e-6 * ref - v) / ref)
        elif bound == "nonneg":
            terms.append(-v / ref)
        elif bound == "unit":
            terms.append(jnp.maximum(-v, v - 1.0))
    return jnp.max(jnp.stack([jnp.asarray(t, dtype=jnp.float64) for t in terms]))


def _geometry(p: AcrobotParams) -> Array:
    terms = [p.lc1 / p.l1 - 1.0, p.lc2 / p.l2 - 1.0]
    if p.actuator is not None:
        ch = p.actuator.chambers
        terms.append(1.0 - ch.Ps / ch.P0)
    return jnp.max(jnp.stack([jnp.asarray(t, dtype=jnp.float64) for t in terms]))


def _holding_force(p: AcrobotParams, q2_eq, tau_eq, force) -> Array:
    act = p.actuator
    f_min, f_max = pn.force_limits(act) if force is None else (-force, force)
    F_eq = tau_eq / pn.moment_arm(act, q2_eq)
    return jnp.maximum(F_eq / f_max - 1.0, F_eq / f_min - 1.0)


def _working_range(p: AcrobotParams, q2_eq, q2_span) -> Array:
    act = p.actuator
    lk = act.linkage
    # the range the cylinder must reach: the declared working range and the grid around the set point
    lo = jnp.minimum(lk.q2_min, q2_eq + q2_span[0])
    hi = jnp.maximum(lk.q2_max, q2_eq + q2_span[1])
    terms = [(hi - lo) / jnp.pi - 1.0,  # shorter than a half-turn: J has one zero at most
             lk.q2_min - q2_eq, q2_eq - lk.q2_max]  # the balance pose inside the declared range (rad)
    floor = J_MIN_FRACTION * jnp.minimum(lk.C, lk.F)
    sign = jnp.sign(pn.moment_arm(act, 0.5 * (lo + hi)))
    for end in (lo, hi):
        x = pn.piston_position(act, end)  # S is monotonic where J keeps its sign: the ends bound it
        terms += [-x / lk.stroke, x / lk.stroke - 1.0, (floor - sign * pn.moment_arm(act, end)) / floor]
    return jnp.max(jnp.stack([jnp.asarray(t, dtype=jnp.float64) for t in terms]))


def checks(names: tuple, candidate, q1, q2_span, force, bounds) -> Array:
    """``g`` (len(names),) of a candidate: each check's largest violation, ``<= 0`` when it passes.

    Args:
        names: the checks (:func:`check_names`).
        candidate: the candidate (its ``model`` is checked).
        q1: the set point (rad), None for upright.
        q2_span: ``(lo, hi)`` q2 offsets (rad) from the set point the working range must cover.
        force: the force limit: None for the actuator's supply, or a bound (N).
        bounds: :func:`field_bounds` of the tuned fields.
    """
    p = candidate.model
    if q1 is None:
        q2_eq, tau_eq = jnp.asarray(0.0), jnp.asarray(0.0)
    elif not is_traced(p) and not bool(jnp.abs(balance_ratio(p, q1)) <= 1.0):
        q2_eq = tau_eq = jnp.asarray(jnp.nan)  # concrete and no balance point (traced: NaN anyway)
    else:
        x4, tau_eq = equilibrium(p, q1)
        q2_eq = x4[1]
    out = []
    for name in names:
        if name == "fields":
            out.append(_fields(candidate, bounds))
        elif name == "geometry":
            out.append(_geometry(p))
        elif name == "equilibrium":
            out.append(jnp.abs(balance_ratio(p, q1)) - 1.0)
        elif name == "holding_force":
            out.append(_holding_force(p, q2_eq, tau_eq, force))
        elif name == "working_range":
            out.append(_working_range(p, q2_eq, q2_span))
        else:
            raise ValueError(f"validation: unknown check {name!r}")
    return jnp.stack([jnp.asarray(g, dtype=jnp.float64) for g in out])
