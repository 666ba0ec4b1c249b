"""Lyapunov certificates that let a sweep retire converged runs early.

For the closed loop ``xi' = F(xi)`` (plant + controller state) linearized at
its equilibrium, ``A_cl`` Hurwitz, the quadratic ``V(d) = d^T P d`` with
``A_cl^T P + P A_cl + I = 0`` decreases near the equilibrium. A level ``c`` is
accepted when

1. the ellipsoid ``{V <= c}`` lies inside the tolerance band: its largest
   ``|q1 - q1*|`` is ``sqrt(c (P^-1)_00) <= tolerance``; and
2. ``V`` decreases along the *integrator's step map* (RK4 at the sweep's ``dt``,
   which is what the sweep simulates), with margin, at every sample of a dense
   set on nested shells of the ellipsoid; the accepted level is then halved
   once more as a safety factor.

A state inside such a set stays inside (so within the tolerance at the
horizon, and never beyond the limit): its outcome is certain. Condition 2 is
checked on samples, not proved; the sweep tests prove that maps with early
retirement equal full-horizon maps cell for cell on every paper configuration.
"""

from __future__ import annotations

import functools
import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

from jaxacrobot.control.controllers import closed_loop
from jaxacrobot.sim.integrate import rk4_step

__all__ = ["Certificate", "certify"]


class Certificate(NamedTuple):
    """A verified sublevel set ``{(xi - xi_eq)^T P (xi - xi_eq) <= level}``.

    Attributes:
        P: (n, n) Lyapunov matrix of the closed loop (plant + controller states).
        level: accepted level (dimensionless, V's units).
        xi_eq: (n,) closed-loop equilibrium.
        samples: number of states at which the decrease was checked.
    """

    P: np.ndarray
    level: float
    xi_eq: np.ndarray
    samples: int


@functools.partial(jax.jit, static_argnums=(0, 1))
def _probe(plant, n_plant, params, controller, xi_eq, P, d, dt):
    """``F(xi_eq)``, its Jacobian ``A``, and ``V(step(xi_eq + d) - xi_eq) / V(d)`` per sample.

    One compiled program serves the linearization (first call, any ``P``) and every
    level's check (compilation dominates the certificate's cost).
    """
    F = closed_loop(lambda x, u: plant(params, x, u), controller, n_plant)
    n = d.shape[1]

    def field(comps, _):
        f = F(jnp.stack(comps))
        return tuple(f[i] for i in range(n))

    # the sweep's step map, in the sweep's layout (one array per state component)
    step = jax.vmap(lambda comps: rk4_step(field, comps, None, dt))
    d_next = jnp.stack(step(tuple(xi_eq[i] + d[:, i] for i in range(n))), axis=1) - xi_eq
    V = lambda dd: jnp.einsum("bi,ij,bj->b", dd, P, dd)
    return F(xi_eq), jax.jacfwd(F)(xi_eq), V(d_next) / V(d)


def certify(
    plant: Callable,
    params,
    controller,
    x_eq,
    *,
    dt: float,
    tolerance_deg: float,
    directions: int = 2048,
    shells: tuple[float, ...] = (1.0, 0.7, 0.4, 0.15, 0.02),
    seed: int = 0,
    xi_eq=None,
) -> Certificate | None:
    """Find a verified sublevel set of the closed loop's quadratic Lyapunov function.

    Args:
        plant: ``plant(params, x, u) -> xdot``.
        params: plant parameters.
        controller: the controller (its state is zero at the equilibrium).
        x_eq: (n_plant,) plant equilibrium.
        dt: the sweep's RK4 step (s); the decrease is checked for that step map.
        tolerance_deg: the convergence tolerance on q1 (deg).
        directions: random directions per shell.
        shells: relative levels ``V / c`` checked.
        seed: seed of the sample directions.
        xi_eq: the closed-loop equilibrium ``[x, z]`` to certify; default ``[x_eq, 0]``
            (e.g. the rest point of a loop with a model error instead).

    Returns:
        The certificate, or None when the equilibrium is not exponentially
        stable for the linearized closed loop or no level verifies (the sweep
        then runs every non-diverging initial condition to the horizon).
    """
    x_eq = np.asarray(x_eq, dtype=float)
    n_plant = x_eq.shape[0]
    if xi_eq is None:
        xi_eq = np.concatenate([x_eq, np.zeros(controller.state_size)])
    xi_eq = np.asarray(xi_eq, dtype=float)
    n = xi_eq.shape[0]
    d_shape = ((directions + 2) * len(shells), n)
    # linearize (the ratios of this first call are not used)
    # numpy arguments: eager jnp constructors would each compile a program
    f_eq, A, _ = _probe(plant, n_plant, params, controller, xi_eq, np.eye(n), np.ones(d_shape), dt)
    f_eq, A = np.asarray(f_eq), np.asarray(A)
    # the small dense linear algebra runs in numpy/scipy (no gradients are needed here)
    if not (np.all(np.isfinite(A)) and np.all(np.abs(f_eq) < 1e-8 * (1 + np.max(np.abs(A))))):
        return None  # not an equilibrium of the closed loop
    eig = np.linalg.eigvals(A)
    # exponentially stable with a margin: a neutral mode (e.g. the pneumatic plant's
    # conserved air mass, eigenvalue ~1e-15) admits no strictly decreasing quadratic V
    if not np.max(eig.real) < -1e-9 * (1.0 + np.max(np.abs(eig))):
        return None
    P_np = scipy.linalg.solve_continuous_lyapunov(A.T, -np.eye(n))  # A^T P + P A + I = 0
    P_np = 0.5 * (P_np + P_np.T)
    if not np.all(np.isfinite(P_np)) or np.linalg.eigvalsh(P_np).min() <= 0:
        return None
    P = P_np
    tol = math.radians(tolerance_deg)
    level = tol**2 / np.linalg.inv(P_np)[0, 0]
    # required decrease per step: half the linear rate V' <= -|d|^2 <= -V / lmax(P)
    ratio_max = 1.0 - 0.5 * dt / np.linalg.eigvalsh(P_np).max()
    rng = np.random.default_rng(seed)
    w = rng.standard_normal((directions, n))
    w /= np.sqrt(np.einsum("bi,ij,bj->b", w, P_np, w))[:, None]  # unit V
    # include the extreme points of q1 on the ellipsoid
    e0 = np.linalg.solve(P_np, np.eye(n)[0])
    e0 /= math.sqrt(e0 @ P_np @ e0)
    w = np.concatenate([w, e0[None], -e0[None]])
    for _ in range(40):
        d = np.concatenate([w * math.sqrt(level * s) for s in shells])
        ratios = np.asarray(_probe(plant, n_plant, params, controller, xi_eq, P, d, dt)[2])
        if np.all(np.isfinite(ratios)) and np.all(ratios <= ratio_max):
            return Certificate(P_np, 0.5 * level, np.asarray(xi_eq), int(d.shape[0]))
        level *= 0.5
    return None
