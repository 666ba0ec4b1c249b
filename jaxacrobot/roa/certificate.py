"""Lyapunov certificates that let a sweep retire converged runs early.

The sweep simulates the closed loop ``xi' = F(xi)`` (plant + controller state)
with RK4 at step ``dt``: a step map ``xi -> S(xi)``. Linearized at the
equilibrium (central differences of ``S``, ``A_d``, stable with a margin), the
quadratic ``V(d) = d^T P d`` with ``A_d^T P A_d - P + dt I = 0`` (the discrete
form of ``A^T P + P A + I = 0``) decreases near the equilibrium. A level ``c`` is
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

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg
from jax.sharding import PartitionSpec

from jaxacrobot.roa.sweep import _DEFAULT_SLOTS, device_mesh, step_batch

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


@functools.lru_cache(maxsize=64)
def _probe(lanes, n_dev):
    """The program ``(plant, controller, xi_eq, P, d, dt) -> (d_next, V(d_next) / V(d))``.

    The sweep's step map at ``xi_eq + d``: ``d`` (k * lanes * n_dev, n) is stepped
    ``lanes`` rows at a time with :func:`jaxacrobot.roa.sweep.step_batch`, the very step
    of the sweep, sharded over the sweep's mesh of ``n_dev`` devices, so that the sweep
    reuses this trace. One compiled program serves the linearization (central
    differences, first call) and every level's check.
    """

    def probe(plant, controller, xi_eq, P, d, dt):
        n = d.shape[1]

        def one(dc):
            comps = tuple(xi_eq[i] + dc[i] for i in range(n))
            return tuple(c - xi_eq[i] for i, c in enumerate(step_batch(plant, controller, comps, dt)))

        # one (k, lanes) array per component in and out: stacked rows written inside the
        # loop would fuse the whole step into the loop's update, which multi-output
        # fusion (jaxacrobot.xla) compiles into a far slower loop
        comps_next = jax.lax.map(one, tuple(d[:, i].reshape(-1, lanes) for i in range(n)))
        d_next = jnp.stack([c.reshape(-1) for c in comps_next], axis=1)
        V = lambda dd: jnp.einsum("bi,ij,bj->b", dd, P, dd)
        return d_next, V(d_next) / V(d)

    if n_dev == 1:
        return jax.jit(probe)
    mesh = device_mesh(n_dev)
    rep, ic = PartitionSpec(), PartitionSpec("ic")
    return jax.jit(jax.shard_map(probe, mesh=mesh, in_specs=(rep, rep, rep, rep, ic, rep), out_specs=(ic, ic),
                                 check_vma=False))


def certify(
    plant,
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
        plant: the :class:`~jaxacrobot.model.plant.Plant`.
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
    if xi_eq is None:
        xi_eq = np.concatenate([x_eq, np.zeros(controller.state_size)])
    xi_eq = np.asarray(xi_eq, dtype=float)
    n = xi_eq.shape[0]
    lanes = _DEFAULT_SLOTS
    # shard like a default sweep (all devices of a single process)
    n_dev = len(jax.devices()) if jax.process_count() == 1 else 1
    rows = (directions + 2) * len(shells)
    padded = -(-max(rows, 2 * n + 1) // (lanes * n_dev)) * lanes * n_dev
    program = _probe(lanes, n_dev)
    # as the sweep passes it, with an explicit dtype (the shared trace needs equal types)
    dt_arg = jnp.asarray(dt, dtype=jax.dtypes.canonicalize_dtype(np.float64))

    def probe(d, P):
        # numpy arguments: eager jnp constructors would each compile a program
        d = np.concatenate([d, np.repeat(d[:1], padded - d.shape[0], axis=0)])
        d_next, ratios = program(plant, controller, xi_eq, P, d, dt_arg)
        return np.asarray(d_next), np.asarray(ratios)

    # linearize the step map by central differences (its ratios are not used): one
    # compiled program for everything, where a jacfwd would add its own compilation
    h = 1e-5 * (1.0 + np.abs(xi_eq))
    fd = np.concatenate([np.zeros((1, n)), np.diag(h), -np.diag(h)])
    d_next, _ = probe(fd, np.eye(n))
    A_d = (d_next[1:n + 1] - d_next[n + 1:2 * n + 1]).T / (2 * h)
    if not (np.all(np.isfinite(A_d)) and np.all(np.abs(d_next[0]) < 1e-8 * (dt + np.max(np.abs(A_d - np.eye(n)))))):
        return None  # not an equilibrium of the closed loop
    # exponentially stable with a margin (in continuous-time rates log(eig)/dt): a
    # neutral mode (e.g. the pneumatic plant's conserved air mass, eigenvalue ~1e-15)
    # admits no strictly decreasing quadratic V
    with np.errstate(divide="ignore"):  # an eigenvalue 0 of A_d is a rate of -inf
        rates = np.log(np.linalg.eigvals(A_d).astype(complex)) / dt
    finite = np.abs(rates[np.isfinite(rates)])
    if not np.max(rates.real) < -1e-9 * (1.0 + (finite.max() if finite.size else 0.0)):
        return None
    # discrete Lyapunov equation of the step map: A_d^T P A_d - P + dt I = 0, so that
    # V(step(d)) - V(d) ~ -dt |d|^2 (the continuous A^T P + P A + I = 0 to first order in dt)
    P_np = scipy.linalg.solve_discrete_lyapunov(A_d.T, dt * np.eye(n))
    P_np = 0.5 * (P_np + P_np.T)
    if not np.all(np.isfinite(P_np)):
        return None
    eig_P = np.linalg.eigvalsh(P_np)
    if eig_P.min() <= 0:
        return None
    tol = math.radians(tolerance_deg)
    level = tol**2 / np.linalg.inv(P_np)[0, 0]
    # required decrease per step: half the linear rate V' <= -|d|^2 <= -V / lmax(P)
    ratio_max = 1.0 - 0.5 * dt / eig_P.max()
    rng = np.random.default_rng(seed)
    w = rng.standard_normal((directions, n))
    w /= np.sqrt(np.einsum("bi,ij,bj->b", w, P_np, w))[:, None]  # unit V
    # include the extreme points of q1 on the ellipsoid
    e0 = np.linalg.solve(P_np, np.eye(n)[0])
    e0 /= math.sqrt(e0 @ P_np @ e0)
    w = np.concatenate([w, e0[None], -e0[None]])
    for _ in range(40):
        d = np.concatenate([w * math.sqrt(level * s) for s in shells])
        ratios = probe(d, P_np)[1][:rows]
        if np.all(np.isfinite(ratios)) and np.all(ratios <= ratio_max):
            return Certificate(P_np, 0.5 * level, np.asarray(xi_eq), rows)
        level *= 0.5
    return None
