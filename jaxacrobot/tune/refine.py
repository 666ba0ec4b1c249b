"""Ascent directions of the soft count with per-initial-condition gradient normalization.

The gradient of the soft count ``S = sum_i sigmoid(m_i / T)`` is ``sum_i w_i dm_i/dtheta`` with
``w_i = sigmoid'(m_i / T) / T``. Runs that tumble near the basin's edge have margins that are
chaotic in the design: their ``dm_i/dtheta`` reach norms of 1e27 to 1e65 (docs/tune.md) and
swamp the sum, so a clipped optimizer step is the sign of a few chaotic runs. Here every
initial condition's gradient is normalized before it is weighted,

    g = sum_i w_i J_i / max(|J_i|, c),    c = median |J_i| over the runs that carry weight,

so a run votes with at most its weight ``w_i`` whatever its norm, and runs with ordinary
gradients keep their relative sizes. At a small temperature the weight sits on the runs whose
margin is near 0, the ones a small design change brings to rest or loses: the count's own
frontier. Coordinates are the variables' box (``Parametrization.bounds``) scaled to the unit
cube, so a step length means the same fraction of every variable's range.

:func:`margin_jacobian_fn` computes the margins and their Jacobian in one forward-mode pass
(``jax.jacfwd``, one tangent per variable, sharded over the initial conditions like the
objective), with the gain norm and its gradient for the gain bound.
"""

from __future__ import annotations

import functools
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxacrobot.tune.objective import Problem, constraint_values, surrogate

__all__ = ["MarginJacobian", "margin_jacobian_fn", "normalized_ascent", "constrained_direction"]


class MarginJacobian(NamedTuple):
    """Margins of the training grid and their derivatives at one design (numpy).

    Attributes:
        margin: (N,) surrogate margins (> 0: at rest), every set point's grid in turn.
        jacobian: (N, d) ``d margin_i / d theta_j``.
        diverged: (N,) bool, frozen by the surrogate's box.
        ok: the synthesis succeeded.
        constraints: (n_c,) the constraints ``g <= 0`` that depend on the design alone: the gain
            bound, the robust-stability constraint and the candidate checks, in
            :func:`~jaxacrobot.tune.objective.constraint_names` order (a minimized variable's
            coverage left out; :func:`~jaxacrobot.tune.objective.constraint_values` without ``soft``).
        constraint_gradient: (n_c, d) their gradients in ``theta``.
    """

    margin: np.ndarray
    jacobian: np.ndarray
    diverged: np.ndarray
    ok: bool
    constraints: np.ndarray
    constraint_gradient: np.ndarray


@functools.lru_cache(maxsize=16)
def margin_jacobian_fn(problem: Problem) -> Callable:
    """Jitted ``theta (d,) -> ((J (N, d), dg (n_c, d)), (margin, diverged, ok, g))``
    (``g``: :attr:`MarginJacobian.constraints`).

    Forward mode: ``d`` tangents through the realization (the Riccati solve or the H-infinity
    synthesis) and the sharded surrogate simulation of the smooth-saturated plant
    (:func:`~jaxacrobot.tune.objective.surrogate`: every set point's training grid, in order).
    """
    par = problem.parametrization
    T = jnp.asarray(1.0, dtype=jnp.float64)  # the margins do not depend on it

    def f(th):
        theta = tuple(th[i] for i in range(len(par.variables)))
        sur = surrogate(problem, par.candidate_at(theta), T)
        m = sur.margins
        g = constraint_values(problem, sur.gain_norm, sur.robust, sur.validity)
        return (m.margin, g), (m.margin, m.diverged, sur.ok, g)

    return jax.jit(jax.jacfwd(f, has_aux=True))


def evaluate_jacobian(problem: Problem, theta, fn: Callable | None = None) -> MarginJacobian:
    """:class:`MarginJacobian` at ``theta`` (``fn``: a compiled :func:`margin_jacobian_fn`)."""
    fn = margin_jacobian_fn(problem) if fn is None else fn
    (J, dg), (m, div, ok, g) = fn(np.asarray(theta, dtype=np.float64))
    return MarginJacobian(np.asarray(m), np.asarray(J), np.asarray(div), bool(ok), np.asarray(g),
                          np.asarray(dg).reshape(np.shape(g) + np.shape(J)[1:]))


def constrained_direction(u_dir: np.ndarray, mj: MarginJacobian, width: np.ndarray, active: float = 0.1) -> np.ndarray:
    """The unit direction nearest ``u_dir`` that no active constraint's gradient climbs.

    A constraint is active where ``g > -active`` (the gain bound: within 10 % of it). In the
    box-normalized coordinates ``u`` the direction is projected onto the cone ``{v : n_j . v <= 0}``
    of the active constraints' gradients ``n_j`` (Moreau: ``v = u - N^T lam``, ``lam >= 0`` the
    non-negative least-squares fit of ``u`` by the ``n_j``), so to first order a step along it
    keeps every active constraint from growing. Non-finite gradients are left out; ``u_dir``
    itself is returned where nothing is active or the projection vanishes.
    """
    from scipy.optimize import nnls

    g, dg = np.asarray(mj.constraints, dtype=float), np.asarray(mj.constraint_gradient, dtype=float)
    if g.size == 0:
        return u_dir
    N = dg * width[None, :]
    norms = np.linalg.norm(N, axis=1)
    use = np.isfinite(g) & (g > -active) & np.all(np.isfinite(N), axis=1) & (norms > 0)
    if not use.any():
        return u_dir
    N = N[use] / norms[use, None]
    if np.all(N @ u_dir <= 0):
        return u_dir
    lam, _ = nnls(N.T, u_dir)
    v = u_dir - N.T @ lam
    nv = float(np.linalg.norm(v))
    return v / nv if nv > 1e-9 else u_dir


def normalized_ascent(mj: MarginJacobian, temperature: float, width: np.ndarray) -> tuple[np.ndarray, dict]:
    """Unit ascent direction of the soft count in box-normalized coordinates, per-IC normalized.

    Args:
        mj: margins and Jacobian at the design.
        temperature: the sigmoid temperature ``T`` of the soft count (margin units).
        width: (d,) the box width of every variable in ``theta`` units.

    Returns:
        ``(direction (d,), info)``: a unit vector in ``u = theta / width`` coordinates (zeros
        when no run carries weight), and ``{"raw_norm", "weighted_runs", "clip", "finite_runs"}``.
    """
    m, J = mj.margin, mj.jacobian * width[None, :]
    s = 1.0 / (1.0 + np.exp(-np.clip(m / temperature, -60.0, 60.0)))
    w = s * (1.0 - s) / temperature
    norms = np.sqrt(np.sum(J * J, axis=1))
    finite = np.isfinite(norms) & np.isfinite(w)
    raw = np.where(finite[:, None], w[:, None] * J, 0.0).sum(axis=0)
    carry = finite & (w > 1e-3 * np.max(np.where(finite, w, 0.0), initial=0.0)) & (norms > 0)
    info = {"raw_norm": float(np.sqrt(np.sum(raw * raw))), "weighted_runs": int(carry.sum()),
            "finite_runs": int(finite.sum()), "clip": 0.0}
    if not carry.any():
        return np.zeros(J.shape[1]), info
    c = float(np.median(norms[carry]))
    info["clip"] = c
    g = (w[carry, None] * J[carry] / np.maximum(norms[carry], c)[:, None]).sum(axis=0)
    n = float(np.sqrt(np.sum(g * g)))
    return (g / n if n > 0 else np.zeros_like(g)), info
