"""Exact verification: the ROA sweep's hard criteria under the problem's actuator constraint.

Every design a tuning run reports (start, tuned, baselines, random search) is recounted
with :func:`jaxacrobot.roa.sweep` at the sweep's own step (``DEFAULT_DT``, RK4) and the
paper's criteria, with a :func:`jaxacrobot.roa.certify` certificate for early retirement
(which leaves the map identical to the full-horizon run), on the plant behind the hard torque
clip (:class:`~jaxacrobot.model.plant.Saturated`).

:func:`exact_counts` counts a population of candidates (a batch of ``theta``) the same way in
one sharded program (:func:`jaxacrobot.roa.population.sweep_designs`): realized under ``jit``
(``vmap`` over the batch; one compiled synthesis at a time for H-infinity designs), each with
its own grid around its own set point and its own certificate. A candidate whose synthesis
fails, that violates the gain bound or the robust-stability constraint (:func:`feasible_mask`),
or that fails the problem's candidate checks (:mod:`jaxacrobot.tune.validation`) is flagged
infeasible and not simulated. A problem that sums basins at several set points
(``goal.set_points_deg``, :attr:`~jaxacrobot.tune.objective.Problem.parts`) counts each set
point's grid and sums; a candidate is feasible when it is at every set point.
"""

from __future__ import annotations

import functools
import time
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxacrobot.model.plant import make_plant
from jaxacrobot.roa.certificate import certify
from jaxacrobot.roa.fragile import count_range, fragile_cells
from jaxacrobot.roa.grid import GridSpec, make_grid
from jaxacrobot.roa.population import compile_designs_ahead, stack_trees, sweep_designs, tree_slice
from jaxacrobot.roa.sweep import DEFAULT_DT, Criteria, sweep
from jaxacrobot.tune.objective import Problem, direct_gain_norm, realize, robust_margin

__all__ = ["exact_count", "full_grid", "ExactCounts", "exact_counts", "realize_batch", "RealizedBatch",
           "feasible_mask", "feasible_batch", "constraint_excess"]


def full_grid(step_deg: float, span_deg: float = 180.0, q2_span_deg: float | None = None) -> GridSpec:
    """The zero-velocity grid over +-``span_deg`` (default 180) in both joints at ``step_deg``
    (q2 over +-``q2_span_deg`` instead when given)."""
    s = float(span_deg)
    s2 = s if q2_span_deg is None else float(q2_span_deg)
    return GridSpec((-s, s, float(step_deg)), (-s2, s2, float(step_deg)))


def exact_count(plant, controller, x_eq, grid: GridSpec, criteria: Criteria, dt: float,
                devices: int | None = None, early_retirement: bool = True, fragility_rad: float = 0.0) -> dict:
    """Exact ROA count of one design.

    Args:
        plant: the simulated plant, e.g. ``Saturated(TorquePlant(p), limit)``.
        controller: concrete controller.
        x_eq: the plant's set point (e.g. 5 states with the holding torque on the lag plant).
        grid: the zero-velocity grid.
        criteria: the paper's criteria.
        dt: RK4 step of the sweep (s).
        devices: devices to shard over (None = all).
        early_retirement: retire runs in a certified sublevel set (False: the full horizon).
        fragility_rad: > 0: also rerun from initial conditions moved by this much (rad) in
            q1 and in q2 and report the cells that flip (:mod:`jaxacrobot.roa.fragile`).

    Returns:
        ``{"count", "total", "certified_early", "sweep_s", "converged", "q1_offsets_deg",
        "q2_offsets_deg", "fragile_count", "count_range"}`` (``converged`` an (n1, n2) bool
        array, not JSON; the last two None without the fragility check).
    """
    x_eq = np.asarray(x_eq, dtype=float)
    g = make_grid(x_eq, grid)
    t0 = time.perf_counter()
    cert = certify(plant, controller, x_eq, dt=dt, tolerance_deg=criteria.tolerance_deg) if early_retirement else None
    res = sweep(plant, controller, g.x0, dt=dt, criteria=criteria, certificate=cert, devices=devices)
    conv = res.converged.reshape(g.shape)
    frag = None
    if fragility_rad > 0:
        frag = fragile_cells(plant, controller, g.x0, res.converged, delta=fragility_rad, dt=dt, criteria=criteria,
                             certificate=cert, devices=devices).fragile
    return {"count": int(conv.sum()), "total": int(conv.size), "certified_early": int(res.certified.sum()),
            "sweep_s": round(time.perf_counter() - t0, 3), "converged": conv,
            "q1_offsets_deg": g.q1_offsets_deg, "q2_offsets_deg": g.q2_offsets_deg,
            "fragile_count": None if frag is None else int(frag.sum()),
            "count_range": None if frag is None else list(count_range(res.converged, frag))}


class ExactCounts(NamedTuple):
    """Exact counts of a population of candidates (:func:`exact_counts`); arrays over the D candidates.

    Attributes:
        count: (D,) int, converged initial conditions (summed over the set points); -1 where
            infeasible or not counted (:func:`exact_counts`' ``counted``).
        feasible: (D,) bool: synthesis succeeded, finite, gain bound met (those counted were
            simulated).
        ok: (D,) bool, the synthesis succeeded.
        gain_norm: (D,) ``||direct gain||_2``.
        values: (D, n_variables) the tuned fields' values.
        converged: (D, n1, n2) bool maps (all False where infeasible); (D, P, n1, n2) for a
            problem of P set points.
        certified: (D,) bool, the candidate had an early-retirement certificate (at every set point).
        total: initial conditions per map (summed over the set points).
        timing_s: ``{"synthesis", "certify", "sweep", "total"}`` (s).
        violation: (D,) the largest finite ``g`` of the problem's candidate checks (> 0: failed;
            a candidate without a balance point has NaN for the checks that need one), -1 where
            the problem has none.
        robust: (D,) ``g`` of the robust-stability constraint (NaN without one), or None.
    """

    count: np.ndarray
    feasible: np.ndarray
    ok: np.ndarray
    gain_norm: np.ndarray
    values: np.ndarray
    converged: np.ndarray
    certified: np.ndarray
    total: int
    timing_s: dict
    violation: np.ndarray | None = None
    robust: np.ndarray | None = None


class RealizedBatch(NamedTuple):
    """A batch of candidates as the exact sweep runs them (:func:`realize_batch`), stacked.

    Attributes:
        plants: the plants behind the problem's hard torque clip.
        controllers: the controllers.
        ok: (D,) the synthesis succeeded and the candidate checks passed.
        gain_norm: (D,) ``||direct gain||_2``.
        x_eq: (D, n) the plants' set points.
        values: (D, n_variables) the tuned fields' values.
        violation: (D,) the largest finite ``g`` of the candidate checks (-1 without any).
        robust: (D,) ``g`` of the robust-stability constraint (NaN without one).
    """

    plants: object
    controllers: object
    ok: np.ndarray
    gain_norm: np.ndarray
    x_eq: np.ndarray
    values: np.ndarray
    violation: np.ndarray
    robust: np.ndarray


@functools.lru_cache(maxsize=16)
def _realize_fn(problem: Problem, batched: bool) -> Callable:
    """Jitted ``theta (D, d) ->`` the fields of :class:`RealizedBatch`."""
    par = problem.parametrization

    def one(th):
        theta = tuple(th[i] for i in range(len(par.variables)))
        r = realize(problem, par.candidate_at(theta))
        plant = problem.constraint.plant(r.plant, smooth=False)
        x_eq = r.plant.set_point(problem.q1)[0]
        values = jnp.stack([jnp.asarray(v, dtype=th.dtype) for v in par.values(theta)])
        g = r.info.get("validity")
        # the largest finite violation: a candidate without a balance point has NaN checks, but
        # its equilibrium check says how far it is from one
        violation = (jnp.max(jnp.where(jnp.isnan(g), -jnp.inf, g)) if g is not None
                     else jnp.asarray(-1.0, dtype=th.dtype))
        robust = (robust_margin(problem, r.plant.model, r.controller) if problem.constraint.robust
                  else jnp.asarray(jnp.nan, dtype=th.dtype))
        return plant, r.controller, r.ok, direct_gain_norm(r.controller), x_eq, values, violation, robust

    return jax.jit(jax.vmap(one) if batched else one)


def feasible_mask(problem: Problem, ok, gain_norm, robust) -> np.ndarray:
    """(D,) bool: synthesis succeeded and candidate checks passed (``ok``), finite gain, gain
    bound met, robust-stability constraint met (:meth:`~jaxacrobot.tune.objective.Constraint.admits`)."""
    return problem.constraint.admits(ok, gain_norm, robust)


def constraint_excess(problem: Problem, ok, gain_norm, robust, violation=None) -> np.ndarray:
    """(D,) how far each candidate is outside the constraints (0 inside): the gain bound's
    relative excess plus the robust constraint's ``g`` where positive; where ``ok`` is False,
    the largest violation of a failed candidate check (capped at 8), or 8 (a failed synthesis,
    a non-finite value)."""
    gmax = problem.constraint.gain_norm_max
    norm = np.asarray(gain_norm, dtype=float)
    excess = np.zeros(norm.shape) if gmax is None else np.maximum(0.0, norm / gmax - 1.0)
    if problem.constraint.robust:
        excess = excess + np.maximum(0.0, np.asarray(robust, dtype=float))
    ok = np.asarray(ok, dtype=bool)
    failed = np.full(norm.shape, 8.0)
    if violation is not None:
        v = np.asarray(violation, dtype=float)
        failed = np.where(np.isfinite(v) & (v > 0), np.minimum(v, 8.0), failed)
    excess = np.where(ok, excess, failed)
    return np.where(np.isfinite(excess), excess, 8.0)


def realize_batch(problem: Problem, thetas) -> RealizedBatch:
    """:class:`RealizedBatch` of a batch of candidates (``theta`` rows).

    ``plants`` are behind the problem's hard torque clip (the exact sweep's plant). One
    compiled ``vmap`` over the batch; H-infinity designs are synthesized one at a time by one
    compiled program (no ``vmap`` over ``hinfsyn``, docs/hinf.md). ``ok`` includes the
    problem's candidate checks. For a problem of several set points (``Problem.parts``) the
    flags hold over all of them (``ok`` at every one, the largest ``gain_norm``, ``violation``
    and ``robust``) and ``plants``, ``controllers``, ``x_eq`` are the first set point's.
    """
    thetas = np.asarray(thetas, dtype=np.float64)
    if thetas.ndim != 2 or thetas.shape[1] != len(problem.parametrization.variables):
        raise ValueError(f"thetas: expected a (D, {len(problem.parametrization.variables)}) array, "
                         f"got shape {thetas.shape}")
    if len(problem.parts) > 1:
        rbs = [realize_batch(part, thetas) for part in problem.parts]
        return rbs[0]._replace(ok=np.all(np.stack([r.ok for r in rbs]), axis=0), gain_norm=_largest(rbs, "gain_norm"),
                               violation=_largest(rbs, "violation"), robust=_largest(rbs, "robust"))
    if problem.hinf:
        fn = _realize_fn(problem, False)
        outs = [jax.tree_util.tree_map(np.asarray, fn(th)) for th in thetas]
        return RealizedBatch(*(stack_trees([o[k] for o in outs]) for k in range(8)))
    return RealizedBatch(*jax.tree_util.tree_map(np.asarray, _realize_fn(problem, True)(thetas)))


def feasible_batch(problem: Problem, thetas) -> tuple[RealizedBatch, np.ndarray]:
    """``(realized, feasible)``: :func:`realize_batch` of the candidates and which are feasible
    (a finite controller and :func:`feasible_mask`). When no model field is tuned, every
    candidate's ``x_eq`` is the start's set point, evaluated as the tuning driver evaluates it."""
    rb = realize_batch(problem, thetas)
    D = rb.values.shape[0]
    leaves = jax.tree_util.tree_leaves(rb.controllers)
    finite = np.array([all(np.all(np.isfinite(np.asarray(leaf[i]))) for leaf in leaves) for i in range(D)])
    feasible = finite & feasible_mask(problem, rb.ok, rb.gain_norm, rb.robust)
    if not any(v.path.startswith("model") for v in problem.parametrization.variables):
        start = make_plant(problem.parametrization.candidate.model, problem.fidelity)
        rb = rb._replace(x_eq=np.broadcast_to(np.asarray(start.set_point(problem.q1)[0]), np.shape(rb.x_eq)))
    return rb, feasible


def exact_counts(problem: Problem, thetas, grid: GridSpec, criteria: Criteria = Criteria(), dt: float = DEFAULT_DT,
                 *, early_retirement: bool = True, devices: int | None = None, counted=None,
                 _realized=None) -> ExactCounts:
    """Exact ROA counts of a batch of candidates in one sharded sweep.

    Args:
        problem: the tuning problem (its parametrization, constraint, set point and plant).
        thetas: (D, n_variables) unconstrained coordinates, one row per candidate.
        grid: the grid (:class:`~jaxacrobot.roa.grid.GridSpec`) or the samples
            (:class:`~jaxacrobot.roa.volume.SampleSet`), offsets from each candidate's own set point.
        criteria: the paper's criteria.
        dt: RK4 step of the sweep (s).
        early_retirement: certify each feasible candidate (:func:`jaxacrobot.roa.certify`)
            and retire its runs in the proven set (the map is identical; False: every run to
            the horizon).
        devices: devices to shard over (None = all).
        counted: (D,) bool, the candidates to count (None: all). The others are realized
            (their ``feasible`` is reported) but neither certified nor simulated, and count
            ``-1``; the program is the whole batch's, so counting a batch in parts compiles once.

    Returns:
        :class:`ExactCounts`. Infeasible candidates (failed synthesis, non-finite design,
        gain bound or robust-stability constraint violated, a failed candidate check) are
        flagged, not raised, and cost no simulation. A problem of several set points
        (``Problem.parts``) is counted set point by set point (only candidates feasible at
        every one are simulated) and the counts summed.
    """
    if len(problem.parts) > 1:
        return _summed_counts(problem, thetas, grid, criteria, dt, early_retirement, devices, counted)
    t0 = time.perf_counter()
    # _realized: (RealizedBatch, feasible) of these candidates, computed already (a part of a
    # problem of several set points, feasible only where every part is)
    rb, feasible = feasible_batch(problem, thetas) if _realized is None else _realized
    plants, ctrls, ok, norm, x_eq, values, violation, robust = rb
    D = values.shape[0]
    active = feasible & _counted_mask(counted, D)
    shape = grid.shape
    # stand-ins for infeasible candidates (never simulated): a feasible one's parameters and
    # set point, so that no non-finite value enters the program
    ref = int(np.argmax(feasible)) if feasible.any() else None
    if ref is not None and not feasible.all():
        fix = lambda a: np.where(feasible.reshape((D,) + (1,) * (a.ndim - 1)), a, a[ref])
        plants, ctrls = jax.tree_util.tree_map(fix, plants), jax.tree_util.tree_map(fix, ctrls)
        x_eq = fix(np.asarray(x_eq))
    x0s = np.stack([grid.initial_states(x_eq[i]) for i in range(D)])
    t_synth = time.perf_counter() - t0
    t1 = time.perf_counter()
    certs = [None] * D
    if early_retirement and active.any():
        # the sweep's program compiles in the background while the certificates are proven
        ahead = compile_designs_ahead(plants, ctrls, x0s, dt=dt, criteria=criteria, devices=devices)
        for i in np.flatnonzero(active):
            certs[i] = certify(tree_slice(plants, i), tree_slice(ctrls, i), x_eq[i], dt=dt,
                               tolerance_deg=criteria.tolerance_deg)
        ahead.exception()  # wait for the compilation (a failure there is raised again by the sweep)
    t_cert = time.perf_counter() - t1
    if not active.any():
        conv = np.zeros((D,) + shape, dtype=bool)
        t_sweep = 0.0
    else:
        res = sweep_designs(plants, ctrls, x0s, dt=dt, criteria=criteria, certificates=certs, active=active,
                            devices=devices)
        conv, t_sweep = res.converged.reshape((D,) + shape), res.elapsed_s
    count = np.where(active, conv.reshape(D, -1).sum(axis=1), -1)
    return ExactCounts(count.astype(int), feasible, np.asarray(ok, dtype=bool), np.asarray(norm, dtype=float),
                       np.asarray(values), conv, np.array([c is not None for c in certs]), int(np.prod(shape)),
                       {"synthesis": round(t_synth, 3), "certify": round(t_cert, 3), "sweep": round(t_sweep, 3),
                        "total": round(time.perf_counter() - t0, 3)}, np.asarray(violation, dtype=float),
                       np.asarray(robust, dtype=float))


def _largest(results, name: str) -> np.ndarray:
    """(D,) the largest ``name`` field of the set points' results, candidate by candidate."""
    return np.max(np.stack([getattr(r, name) for r in results]), axis=0)


def _counted_mask(counted, D: int) -> np.ndarray:
    """:func:`exact_counts`' ``counted`` as a (D,) bool array."""
    if counted is None:
        return np.ones(D, dtype=bool)
    mask = np.asarray(counted)
    if mask.shape != (D,) or mask.dtype != bool:
        raise ValueError(f"counted: expected a ({D},) bool array, got {mask.dtype} of shape {mask.shape}")
    return mask


def _summed_counts(problem: Problem, thetas, grid, criteria, dt, early_retirement, devices, counted) -> ExactCounts:
    """:func:`exact_counts` of a problem of several set points: each part's, summed."""
    t0 = time.perf_counter()
    realized = [feasible_batch(part, thetas) for part in problem.parts]  # each part realized once
    need = np.all(np.stack([f for _, f in realized]), axis=0)
    t_realize = time.perf_counter() - t0
    res = [exact_counts(part, thetas, grid, criteria, dt, early_retirement=early_retirement, devices=devices,
                        counted=counted, _realized=(rb, need.copy())) for part, (rb, _) in zip(problem.parts, realized)]
    feasible = np.all(np.stack([r.feasible for r in res]), axis=0)
    active = feasible & _counted_mask(counted, len(feasible))
    count = np.where(active, np.sum(np.stack([r.count for r in res]), axis=0), -1)
    timing = {k: round(sum(r.timing_s[k] for r in res), 3) for k in ("synthesis", "certify", "sweep")}
    timing["synthesis"] = round(timing["synthesis"] + t_realize, 3)
    timing["total"] = round(time.perf_counter() - t0, 3)
    return ExactCounts(count.astype(int), feasible, np.all(np.stack([r.ok for r in res]), axis=0),
                       _largest(res, "gain_norm"),
                       res[0].values, np.stack([r.converged for r in res], axis=1),
                       np.all(np.stack([r.certified for r in res]), axis=0), sum(r.total for r in res), timing,
                       _largest(res, "violation"), _largest(res, "robust"))
