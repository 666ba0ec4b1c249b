"""Populations in one sweep: the region-of-attraction maps of many designs in one program.

:func:`sweep_designs` classifies the initial conditions of ``D`` designs (plants and
controllers stacked on a leading axis, each with its own grid) by the paper's criteria, as
:func:`jaxacrobot.roa.sweep` does for one: the ``D x N`` runs share one work queue per device
(the same round-robin queue, :func:`jaxacrobot.roa.sweep.run_queue`), each slot carrying the
parameters of its run's design. One compiled program serves every population of the same
shape, so a random search, a CMA-ES generation or a multi-start pays one compilation, and
the runs are dealt to the devices in turn (run ``j`` to device ``j mod n_dev``), so every
device gets an equal share of every design and the cores stay busy to the end. As for a
single sweep, every device runs the one-device program on its own queue, at a lock-step
width that does not depend on the device count (:func:`jaxacrobot.roa.sweep.queue_layout`),
so the maps are the same, bit for bit, on any number of devices.

Each slot's step is the single-design sweep's step map (:func:`jaxacrobot.roa.sweep.step_batch`'s
RK4 of the closed loop) with the design's parameters as per-lane values instead of
scalars: the same arithmetic, so the maps equal the single sweeps' cell for cell
(tests/test_population.py). Early retirement takes one
:class:`~jaxacrobot.roa.certificate.Certificate` per design (or None: that design's
converged runs go to the horizon); an inactive design (an infeasible candidate) is not
simulated: its runs start non-finite and retire in their first chunk.
"""

from __future__ import annotations

import concurrent.futures
import functools
import math
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxacrobot.control.controllers import closed_loop
from jaxacrobot.roa.sweep import (
    _CERTIFIED,
    _CONVERGED,
    _DEFAULT_SLOTS,
    _DIVERGED,
    Criteria,
    _slice,
    gather,
    queue_calls,
    queue_layout,
    run_on_devices,
    run_queue,
)
from jaxacrobot.sim.integrate import rk4_step, whole_steps

__all__ = ["PopulationResult", "sweep_designs", "compile_designs_ahead", "stack_trees", "tree_slice"]


class PopulationResult(NamedTuple):
    """Per-design, per-initial-condition outcome of :func:`sweep_designs` (numpy, (D, N)).

    Attributes:
        converged: link 1 within the tolerance at the horizon (False for inactive designs).
        diverged: beyond the limit or non-finite at some step.
        certified: decided early by the design's certificate (subset of converged).
        decided_s: simulated time at which the outcome became certain (s).
        active: (D,) the designs that were simulated.
        elapsed_s: wall-clock time of the sweep (s).
        devices: number of devices the sweep was given (one queue each).
    """

    converged: np.ndarray
    diverged: np.ndarray
    certified: np.ndarray
    decided_s: np.ndarray
    active: np.ndarray
    elapsed_s: float
    devices: int

    @property
    def counts(self) -> np.ndarray:
        """(D,) converged initial conditions per design."""
        return np.sum(self.converged, axis=1)


def stack_trees(trees) -> object:
    """Pytrees of one structure stacked leaf by leaf on a new leading axis (numpy)."""
    return jax.tree_util.tree_map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *trees)


def tree_slice(tree, i: int) -> object:
    """Design ``i`` of a stacked pytree."""
    return jax.tree_util.tree_map(lambda a: a[i], tree)


def _lane_step(tree, varies, shared, per_lane, comps, dt):
    """RK4 step of the closed loop, one design per lane: :func:`~jaxacrobot.roa.sweep.step_batch`
    with the leaves of ``(plant, controller)`` that differ between designs per lane
    (``per_lane``, leading axis slots) and the others shared (scalars, as in a single sweep)."""
    n_xi = len(comps)

    def one(lane_leaves, c):
        it_lane, it_shared = iter(lane_leaves), iter(shared)
        leaves = [next(it_lane) if v else next(it_shared) for v in varies]
        plant, controller = jax.tree_util.tree_unflatten(tree, leaves)
        F = closed_loop(plant, controller)

        def field(cc, _):
            d = F(jnp.stack(cc))
            return tuple(d[i] for i in range(n_xi))

        return rk4_step(field, c, None, dt)

    return jax.vmap(one)(tuple(per_lane), tuple(comps))


def _population_queue(steps, chunk, slots, slice_steps, tree, varies, shared, varying, xi0, design, xi_eqs, Ps, levels,
                      q1s, dt, tol, lim):
    n_ic = xi0.shape[0]

    def lanes(idx):
        dsg = design[jnp.minimum(idx, n_ic - 1)]
        per_lane = tuple(a[dsg] for a in varying)
        xe, P, level = xi_eqs[dsg], Ps[dsg], levels[dsg]

        def inside(xi):
            d = jnp.stack(xi) - xe.T
            return jnp.einsum("ib,bij,jb->b", d, P, d) <= level

        return (lambda comps: _lane_step(tree, varies, shared, per_lane, comps, dt)), q1s[dsg], inside

    return run_queue(steps, chunk, slots, slice_steps, False, lanes, xi0, tol, lim, jnp.int32(-1))


@functools.lru_cache(maxsize=32)
def _compiled(steps, chunk, slots, slice_steps, tree, varies):
    """The one-device program of one queue, run by every device on its own (as
    :func:`jaxacrobot.roa.sweep._compiled`, which says why it is no ``shard_map``)."""
    return jax.jit(functools.partial(_population_queue, steps, chunk, slots, slice_steps, tree, varies))


@jax.jit
def _initial_states(controllers, x0s):
    """(D, N, n_xi): each design's initial closed-loop states (plant state + controller state)."""
    return jax.vmap(lambda c, x: jnp.concatenate([x, jax.vmap(c.initial_state)(x)], axis=1))(controllers, x0s)


class _Plan(NamedTuple):
    fn: object
    calls: tuple  # (device, args) of the queues this process runs, in queue order
    per_dev: int  # every queue's length
    devices: tuple  # the devices that run a queue
    src: np.ndarray  # the run held at each queue position
    real: np.ndarray  # positions holding a run (not padding)
    shape: tuple  # (D, N)
    active: np.ndarray
    dt: float
    n_dev: int


def _plan(plants, controllers, x0s, dt, criteria, certificates, active, devices, slots, chunk, q1_star,
          warm_up=False) -> _Plan:
    """Validate :func:`sweep_designs`' arguments; its compiled program and arguments."""
    if not isinstance(criteria, Criteria):
        raise ValueError(f"criteria: expected a Criteria, got {type(criteria).__name__}")
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt: must be a finite number > 0, got {dt!r}")
    x_eq_ctrl = np.asarray(controllers.x_eq, dtype=float)
    if x_eq_ctrl.ndim != 2:
        raise ValueError(f"controllers: expected a stacked controller (x_eq of shape (D, n)), got {x_eq_ctrl.shape}")
    D = x_eq_ctrl.shape[0]
    x0s = np.asarray(x0s, dtype=float)
    if x0s.ndim == 2:
        x0s = np.broadcast_to(x0s, (D,) + x0s.shape)
    if x0s.ndim != 3 or x0s.shape[0] != D or x0s.shape[1] == 0:
        raise ValueError(f"x0s: expected a (D = {D}, N, n) array of initial states, got shape {x0s.shape}")
    if x0s.shape[2] != plants.n_states:
        raise ValueError(f"x0s: the plants have {plants.n_states} states, the initial conditions {x0s.shape[2]}")
    leaves, tree = jax.tree_util.tree_flatten((plants, controllers))
    leaves = [np.asarray(a) for a in leaves]
    for leaf in leaves:
        if leaf.shape[:1] != (D,):
            raise ValueError(f"plants, controllers: every leaf needs the leading axis of {D} designs, "
                             f"got a leaf of shape {leaf.shape}")
    act = np.ones(D, dtype=bool) if active is None else np.asarray(active, dtype=bool)
    if act.shape != (D,):
        raise ValueError(f"active: expected shape ({D},), got {act.shape}")
    q1s = x_eq_ctrl[:, 0] if q1_star is None else np.asarray(q1_star, dtype=float)
    if q1s.shape != (D,):
        raise ValueError(f"q1_star: expected shape ({D},), got {q1s.shape}")
    n_dev = len(jax.devices()) if devices is None else int(devices)
    if not 1 <= n_dev <= len(jax.devices()):
        raise ValueError(f"devices: must be in 1..{len(jax.devices())}, got {devices!r}")
    steps = whole_steps(criteria.horizon_s, dt)
    float_type = jax.dtypes.canonicalize_dtype(np.float64)
    if steps >= 2 ** (np.finfo(float_type).nmant + 1):
        raise ValueError(f"dt: {steps} steps exceed what a {float_type} queue can count exactly "
                         "(enable jax_enable_x64)")
    chunk = max(k for k in range(1, max(1, int(chunk)) + 1) if steps % k == 0)

    xi0 = np.asarray(_initial_states(controllers, jnp.asarray(x0s, float_type)))  # (D, N, n_xi)
    N, n_xi = xi0.shape[1], xi0.shape[2]
    # inactive designs (and a warm-up's every run) start non-finite: retired in their first chunk
    xi0 = np.where(act[:, None, None] & (not warm_up), xi0, np.nan)
    xi_eqs = np.zeros((D, n_xi))
    Ps = np.zeros((D, n_xi, n_xi))
    levels = np.full(D, -1.0)
    if certificates is not None:
        if len(certificates) != D:
            raise ValueError(f"certificates: expected {D} entries (a Certificate or None each), got {len(certificates)}")
        for i, cert in enumerate(certificates):
            if cert is None:
                continue
            if np.shape(cert.P) != (n_xi, n_xi):
                raise ValueError(f"certificates[{i}]: P has shape {np.shape(cert.P)}, expected ({n_xi}, {n_xi})")
            xi_eqs[i], Ps[i], levels[i] = cert.xi_eq, cert.P, cert.level

    # deal the D*N runs to the queues in turn (position i of queue k holds run i * n_queues
    # + k); the padding is non-finite (retired at once)
    M = D * N
    slots, per_dev, n_queues = queue_layout(M, n_dev, _DEFAULT_SLOTS if slots is None else slots)
    pos = np.arange(per_dev * n_queues)
    src = (pos % per_dev) * n_queues + pos // per_dev
    real = src < M
    src_c = np.where(real, src, 0)
    flat = xi0.reshape(M, n_xi)[src_c]
    flat[~real] = np.nan
    design = np.where(real, src_c // N, 0).astype(np.int32)
    # leaves equal in every design (the plant when only gains are tuned) stay shared scalars,
    # as in a single sweep: only what differs is loaded per lane
    varies = tuple(bool(not np.array_equal(a, np.broadcast_to(a[:1], a.shape), equal_nan=a.dtype.kind in "fc"))
                   for a in leaves)
    shared = tuple(a[0] for a, v in zip(leaves, varies) if not v)
    varying = tuple(a for a, v in zip(leaves, varies) if v)
    fn = _compiled(steps, int(chunk), slots, _slice(steps, int(chunk)), tree, varies)
    scalar = lambda v: jnp.asarray(v, dtype=float_type)
    rest = (jnp.asarray(xi_eqs, float_type), jnp.asarray(Ps, float_type), jnp.asarray(levels, float_type),
            jnp.asarray(q1s, float_type), scalar(dt), scalar(math.radians(criteria.tolerance_deg)),
            scalar(math.radians(criteria.limit_deg)))
    devs = tuple(jax.devices()[:n_queues])
    calls = queue_calls(devs, per_dev, (flat, design), lambda f, d: (shared, varying, f, d) + rest)
    return _Plan(fn, calls, per_dev, devs, src, real, (D, N), act, float(dt), n_dev)


_ahead_pool = None


def compile_designs_ahead(plants, controllers, x0s, *, dt: float, criteria: Criteria = Criteria(),
                          devices: int | None = None, slots: int | None = None, chunk: int = 50):
    """Start compiling, in a background thread, the program :func:`sweep_designs` will run.

    The program depends on the shapes and on which leaves differ between the designs, not on
    the certificates, so it can compile while they are computed (XLA compiles without holding
    the GIL). Takes :func:`sweep_designs`' arguments but the certificates; runs the program
    once on non-finite states. Returns a :class:`concurrent.futures.Future`.
    """
    global _ahead_pool
    plan = _plan(plants, controllers, x0s, dt, criteria, None, None, devices, slots, chunk, None, warm_up=True)
    if _key(plan) in _ran:  # compiled already
        fut = concurrent.futures.Future()
        fut.set_result(None)
        return fut
    if _ahead_pool is None:
        _ahead_pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="jaxacrobot-population")

    def warm():
        run_on_devices(plan.fn, plan.calls)
        _ran.add(_key(plan))

    return _ahead_pool.submit(warm)


_ran: set = set()  # programs (with their argument types) that have run


def _key(plan: _Plan):
    args = plan.calls[0][1] if plan.calls else ()
    return (plan.fn, tuple(d.id for d in plan.devices),
            tuple((np.shape(a), str(a.dtype)) for a in jax.tree_util.tree_leaves(args)))


def sweep_designs(
    plants,
    controllers,
    x0s,
    *,
    dt: float,
    criteria: Criteria = Criteria(),
    certificates=None,
    active=None,
    devices: int | None = None,
    slots: int | None = None,
    chunk: int = 50,
    q1_star=None,
) -> PopulationResult:
    """Classify the initial conditions of a population of designs by the paper's criteria.

    Args:
        plants: a plant pytree whose every leaf has a leading axis of ``D`` designs
            (:func:`stack_trees` of ``D`` plants of one kind).
        controllers: controllers of one kind and shape, stacked likewise.
        x0s: (D, N, n) initial plant states of every design (or (N, n), shared).
        dt: RK4 step (s).
        criteria: horizon, tolerance and limit.
        certificates: None, or ``D`` entries, each a
            :class:`~jaxacrobot.roa.certificate.Certificate` of that design or None.
        active: (D,) bool, the designs to simulate (default all); the others report no
            converged run.
        devices: devices to split the runs over (default: all); the maps are the same,
            bit for bit, for every device count.
        slots: runs integrated in lock-step on each device (default 64, at most D * N; the
            same for every device count).
        chunk: at most this many steps between retirements (the largest divisor of the
            horizon's step count not above it).
        q1_star: (D,) link-1 references (rad); default each controller's ``x_eq[0]``.

    Returns:
        A :class:`PopulationResult`.
    """
    plan = _plan(plants, controllers, x0s, dt, criteria, certificates, active, devices, slots, chunk, q1_star)
    t0 = time.perf_counter()
    outs = run_on_devices(plan.fn, plan.calls)
    status, decided = (gather([o[i] for o in outs], plan.per_dev, plan.devices) for i in (0, 1))
    elapsed = time.perf_counter() - t0
    _ran.add(_key(plan))
    D, N = plan.shape
    src, real, act = plan.src, plan.real, plan.active
    out_status = np.zeros(D * N, dtype=status.dtype)
    out_decided = np.zeros(D * N, dtype=decided.dtype)
    out_status[src[real]] = status[real]
    out_decided[src[real]] = decided[real]
    out_status, out_decided = out_status.reshape(D, N), out_decided.reshape(D, N)
    conv = ((out_status == _CONVERGED) | (out_status == _CERTIFIED)) & act[:, None]
    return PopulationResult(
        converged=conv,
        diverged=(out_status == _DIVERGED) & act[:, None],
        certified=(out_status == _CERTIFIED) & act[:, None],
        decided_s=out_decided * plan.dt,
        active=act,
        elapsed_s=elapsed,
        devices=plan.n_dev,
    )
