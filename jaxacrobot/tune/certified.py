"""Tuning toward the certified inner estimate (``goal.kind = "certified"``, docs/tune.md).

The goal's exact score of a candidate is the share of the ``[volume]`` box that its
certificate's proven set covers (:func:`certified_scores`): the closed loop's quadratic
Lyapunov function from :func:`jaxacrobot.roa.certify` (the sweep's own RK4 step map, its
equilibrium, the Lyapunov equation with the decay margin) and the largest level the Taylor-model
proof accepts, with the level search run to within :data:`BRACKET` of the largest provable one;
the set restricted to the box (:func:`jaxacrobot.roa.volume.certified_set`). Every state of it
is in the basin: the score is a proof, not a sample. A candidate without a certificate scores 0.

The proof is not differentiable. Its differentiable counterpart (:func:`band_surrogate`) is the
same construction in pure JAX up to the proof: the step map's Jacobian at the equilibrium
(``jax.jacfwd`` of the RK4 step), the decay margin from its spectral radius, ``P`` from the
Lyapunov equation (a Kronecker solve), and the ellipsoid at the tolerance band's level
``c_band = tol^2 / (P^-1)_11``, the largest level the proof can accept; its share of the box is
the ellipsoid's volume times the share of its points inside the box (fixed points of the unit
ball, a sigmoid at the box's faces). Where the set lies inside the box it bounds the score
from above: the proof accepts ``c_band`` or a smaller level, which the surrogate does not see;
where the box cuts the set both shares are estimates (the surrogate's within a few percent).
"""

from __future__ import annotations

import functools
import math
import time
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from scipy.stats import qmc

from jaxacrobot.control.controllers import closed_loop
from jaxacrobot.model.plant import make_plant
from jaxacrobot.roa.certificate import DECAY, certify
from jaxacrobot.roa.population import tree_slice
from jaxacrobot.roa.volume import box_bounds, certified_set
from jaxacrobot.sim.integrate import rk4_step
from jaxacrobot.tune.objective import Problem, constraint_values, direct_gain_norm, realize, robust_margin
from jaxacrobot.tune.verify import feasible_batch

__all__ = ["BRACKET", "MAX_PROOFS", "BALL_POINTS", "CertifiedScores", "certified_scores",
           "certificate_of", "band_surrogate", "surrogate_fn", "SurrogateFns"]

#: the goal's level search stops once the least failed level is within this factor of the best
#: proven one (the map's certificates stop within 1.3: a retirement test, not a goal)
BRACKET = 1.05
#: most proofs per candidate
MAX_PROOFS = 16
#: points of the unit ball the surrogate's box share averages over (scrambled Sobol', seed 0)
BALL_POINTS = 512
#: the surrogate's sigmoid width at the box's faces, a share of each side
SOFTNESS = 0.01


class CertifiedScores(NamedTuple):
    """The certified sets of a population of candidates (:func:`certified_scores`), over the D candidates.

    Attributes:
        fraction: (D,) the proven set's share of the box (0 without a certificate; NaN where infeasible).
        exact: (D,) bool, the share is exact (the set lies inside the box) rather than estimated
            by randomized QMC.
        level: (D,) the proven level of ``V`` (NaN without a certificate).
        feasible: (D,) bool: synthesis succeeded, finite, gain bound, robust constraint and the
            candidate checks met (these were certified).
        ok, gain_norm, values, violation, robust: as :class:`~jaxacrobot.tune.verify.ExactCounts`.
        timing_s: ``{"synthesis", "certify", "total"}`` (s).
    """

    fraction: np.ndarray
    exact: np.ndarray
    level: np.ndarray
    feasible: np.ndarray
    ok: np.ndarray
    gain_norm: np.ndarray
    values: np.ndarray
    violation: np.ndarray
    robust: np.ndarray
    timing_s: dict


def certificate_of(plant, controller, x_eq, *, dt: float, tolerance_deg: float):
    """The goal's certificate of one design: :func:`jaxacrobot.roa.certify` with the level search
    to within :data:`BRACKET` (at most :data:`MAX_PROOFS` proofs) and its default screen."""
    return certify(plant, controller, x_eq, dt=dt, tolerance_deg=tolerance_deg, bracket=BRACKET,
                   max_proofs=MAX_PROOFS)


def certified_scores(problem: Problem, thetas, dt: float, tolerance_deg: float, *, samples: int = 1 << 20,
                     seed: int = 0) -> CertifiedScores:
    """The certified set of each candidate (``theta`` rows) and its share of ``problem.box``.

    Args:
        problem: a problem with a box (``goal.kind = "certified"``).
        thetas: (D, n_variables) unconstrained coordinates.
        dt: the sweep's RK4 step (s): the step map the certificate is proven for.
        tolerance_deg: the convergence tolerance on q1 (deg): the band the set must stay in.
        samples: randomized QMC points of the share where the set leaves the box (the default:
            a volume run's, so that a design scores what ``jaxacrobot volume`` records for it).
        seed: their seed.

    Raises:
        ValueError: a problem without a box, or ``thetas`` of the wrong shape.
    """
    if problem.box is None:
        raise ValueError("problem: has no box (goal.kind = \"certified\" with a [volume] table)")
    t0 = time.perf_counter()
    rb, feasible = feasible_batch(problem, thetas)
    plants, ctrls, ok, norm, x_eq, values, violation, robust = rb
    D = values.shape[0]
    names = make_plant(problem.parametrization.candidate.model, problem.fidelity).state_names
    t_synth = time.perf_counter() - t0
    frac, exact, level = np.full(D, np.nan), np.zeros(D, dtype=bool), np.full(D, np.nan)
    for i in np.flatnonzero(feasible):
        cert = certificate_of(tree_slice(plants, i), tree_slice(ctrls, i), x_eq[i], dt=dt,
                              tolerance_deg=tolerance_deg)
        cs = certified_set(cert, x_eq[i], problem.box, names, samples=samples, seed=seed)
        frac[i] = 0.0 if cs is None else cs.fraction
        exact[i] = cs is None or cs.exact
        level[i] = np.nan if cert is None else float(cert.proven_level)
    t1 = time.perf_counter()
    return CertifiedScores(frac, exact, level, feasible, np.asarray(ok, dtype=bool), np.asarray(norm, dtype=float),
                           np.asarray(values), np.asarray(violation, dtype=float), np.asarray(robust, dtype=float),
                           {"synthesis": round(t_synth, 3), "certify": round(t1 - t0 - t_synth, 3),
                            "total": round(t1 - t0, 3)})


def _ball(k: int) -> np.ndarray:
    """:data:`BALL_POINTS` points of the unit k-ball (Sobol' radius and Gaussian directions)."""
    u = qmc.Sobol(k + 1, seed=0).random(BALL_POINTS)
    v = np.asarray(jax.scipy.special.ndtri(np.clip(u[:, :k], 1e-12, 1 - 1e-12)))
    return v / np.linalg.norm(v, axis=1, keepdims=True) * u[:, k:] ** (1.0 / k)


def band_surrogate(plant, controller, x_eq, index, lo, hi, *, dt: float, tolerance_deg: float, ball):
    """``(log share, c_band, P)``: the smooth counterpart of the goal's score (pure JAX).

    ``P`` solves the certificate's Lyapunov equation for the RK4 step map's Jacobian at
    ``[x_eq, 0]``; the ellipsoid ``{d^T P d <= c_band}`` touches the tolerance band in q1; its
    section through the set point in the states ``index`` (the controller states at rest) is
    ``{y^T S y <= c_band}``, ``S = P[index][:, index]``; the log of its share of the box
    ``lo <= y <= hi`` is ``log vol(section) + log mean_ball(sigmoid box test) - log vol(box)``.

    Args:
        plant, controller, x_eq: the design (the plant behind the exact sweep's torque clip).
        index, lo, hi: the box (:func:`jaxacrobot.roa.volume.box_bounds`).
        dt: the sweep's RK4 step (s).
        tolerance_deg: the tolerance band on q1 (deg).
        ball: (M, k) points of the unit ball (:func:`_ball`).
    """
    n = plant.n_states + controller.state_size
    xi_eq = jnp.concatenate([jnp.asarray(x_eq), jnp.zeros((controller.state_size,), dtype=jnp.asarray(x_eq).dtype)])
    F = closed_loop(plant, controller)
    A = jax.jacfwd(lambda xi: rk4_step(lambda x, _u: F(x), xi, None, dt))(xi_eq)
    # the certificate's shift e^{g dt}, g = DECAY * alpha, alpha = -log(spectral radius) / dt
    radius = jnp.max(jnp.abs(jnp.linalg.eigvals(A)))
    As = A * radius ** (-DECAY)
    P = jnp.linalg.solve(jnp.eye(n * n) - jnp.kron(As.T, As.T), dt * jnp.eye(n).ravel()).reshape(n, n)
    P = 0.5 * (P + P.T)
    tol = math.radians(tolerance_deg)
    c = tol * tol / jnp.linalg.inv(P)[0, 0]
    idx = np.asarray(index)
    S = P[idx][:, idx]
    k = len(idx)
    L = jnp.linalg.cholesky(S)
    # points of the section: y = sqrt(c) L^-T u, |u| <= 1
    Y = jnp.sqrt(c) * jax.scipy.linalg.solve_triangular(L.T, jnp.asarray(ball).T, lower=False).T
    lo, hi = jnp.asarray(lo, dtype=Y.dtype)[None, :], jnp.asarray(hi, dtype=Y.dtype)[None, :]
    w = SOFTNESS * (hi - lo)
    inside = jnp.prod(jax.nn.sigmoid((hi - Y) / w) * jax.nn.sigmoid((Y - lo) / w), axis=1)
    log_ball = (k / 2) * math.log(math.pi) - math.lgamma(k / 2 + 1)
    log_section = log_ball + (k / 2) * jnp.log(c) - jnp.sum(jnp.log(jnp.diag(L)))
    log_share = log_section + jnp.log(jnp.mean(inside) + 1e-300) - jnp.sum(jnp.log(hi - lo))
    return log_share, c, P


class SurrogateFns(NamedTuple):
    """The jitted surrogate of a problem (:func:`surrogate_fn`).

    Attributes:
        value: ``theta (d,) -> (log share, g, ok)``: :func:`band_surrogate`'s log share of the box,
            the constraints ``g`` (``<= 0`` feasible, :func:`~jaxacrobot.tune.objective.constraint_values`)
            and whether the synthesis succeeded and the candidate checks passed.
        loss_grad: ``theta -> ((loss, (log share, g, ok)), dloss/dtheta)`` of the penalized loss
            ``-log share + penalty / 2 * sum(max(0, g)^2)``.
    """

    value: Callable
    loss_grad: Callable


@functools.lru_cache(maxsize=16)
def surrogate_fn(problem: Problem, dt: float, tolerance_deg: float) -> SurrogateFns:
    """:class:`SurrogateFns` of the problem's candidates at the sweep's step ``dt`` (s) and
    tolerance band ``tolerance_deg`` (deg)."""
    par = problem.parametrization
    names = make_plant(par.candidate.model, problem.fidelity).state_names
    idx, lo, hi = box_bounds(problem.box, names)
    ball = _ball(len(idx))

    def f(th):
        r = realize(problem, par.candidate_at(tuple(th[i] for i in range(len(par.variables)))))
        plant = problem.constraint.plant(r.plant, smooth=False)
        x_eq = r.plant.set_point(problem.q1)[0]
        log_share, _, _ = band_surrogate(plant, r.controller, x_eq, idx, lo, hi, dt=dt, tolerance_deg=tolerance_deg,
                                         ball=ball)
        robust = robust_margin(problem, r.plant.model, r.controller) if problem.constraint.robust else None
        g = constraint_values(problem, direct_gain_norm(r.controller), robust, r.info.get("validity"))
        return log_share, g, r.ok

    def loss(th):
        log_share, g, ok = f(th)
        return -log_share + 0.5 * problem.penalty * jnp.sum(jnp.maximum(0.0, g) ** 2), (log_share, g, ok)

    return SurrogateFns(jax.jit(f), jax.jit(jax.value_and_grad(loss, has_aux=True)))
