"""The vmapped, sharded region-of-attraction sweep.

Each initial condition is simulated with fixed-step RK4 on the closed loop
(plant + controller state) and classified by the paper's criteria (Sec. II):

* converged: link 1 within ``tolerance_deg`` of its set point at ``horizon_s``;
* diverged: ``|q1 - q1*|`` beyond ``limit_deg`` at any step (no angle
  wrapping), or any non-finite state;
* otherwise: neither (still outside the tolerance at the horizon).

Initial conditions are retired as soon as their outcome is certain and never
sooner: on divergence, or on entering a sublevel set of the closed-loop
Lyapunov function verified invariant for the integrator's step map and
contained in the tolerance band (:mod:`jaxacrobot.roa.certificate`). The map is
therefore identical to the full-horizon run (tests prove it on the paper's
configurations).

Work is organised as a queue per device: a fixed number of slots (128) is
integrated in lock-step; every ``chunk`` steps the slots whose outcome is decided
write their result and take the next pending initial condition. The queue runs
in passes with growing step budgets (1/20, 1/5, all of the horizon): a run still
undecided when it has used the pass's budget is suspended and resumes in the
next pass, where the long runs start together instead of straggling one by one
behind a drained queue (suspending and resuming changes nothing in a run).
Shapes stay static, so one compiled program serves a whole map. The
initial-condition axis is sharded over a :class:`jax.sharding.Mesh` of all
devices with ``shard_map``; each device runs its own queue.

The per-step cost is what XLA's CPU fusion makes of the step: states are kept
as one array per component and the RK4 stages combine components directly (no
stacked intermediates), and the model's sines and cosines come from
:func:`jaxacrobot.model.trig.sincos` (polynomials that fuse and vectorize)
instead of XLA's scalar ``sin``/``cos``; together about 2.7x fewer nanoseconds
per trajectory step than vmapping the stacked-array step with ``jnp.sin``.
"""

from __future__ import annotations

import functools
import math
import time
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxacrobot.control.controllers import closed_loop
from jaxacrobot.sim.integrate import rk4_step

__all__ = ["Criteria", "SweepResult", "sweep", "step_batch", "device_mesh", "STATUS"]

# Outcome codes stored per initial condition.
_PENDING, _CONVERGED, _DIVERGED, _NOT_CONVERGED, _CERTIFIED = 0, 1, 2, 3, 4
# "first step beyond the limit" of a run that never went beyond it
_NEVER = int(np.iinfo(np.int32).max)
STATUS = {
    _CONVERGED: "converged at the horizon",
    _DIVERGED: "diverged",
    _NOT_CONVERGED: "outside the tolerance at the horizon",
    _CERTIFIED: "converged (certified by the Lyapunov sublevel set)",
}


class Criteria(NamedTuple):
    """The paper's ROA criteria (Sec. II).

    Attributes:
        horizon_s: simulated time (s).
        tolerance_deg: link 1 within this of its set point at the horizon (deg).
        limit_deg: ``|q1 - q1*|`` may never exceed this (deg).
    """

    horizon_s: float = 20.0
    tolerance_deg: float = 5.0
    limit_deg: float = 720.0

    def validate(self) -> "Criteria":
        for name in self._fields:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"criteria.{name}: must be a finite number > 0, got {v!r}")
        if self.limit_deg <= self.tolerance_deg:
            raise ValueError("criteria.limit_deg: must exceed criteria.tolerance_deg")
        return self


class SweepResult(NamedTuple):
    """Per-initial-condition outcome of a sweep (all arrays (N,), numpy).

    Attributes:
        converged: link 1 within the tolerance at the horizon.
        diverged: beyond the limit or non-finite at some step.
        certified: decided early by the Lyapunov certificate (subset of converged).
        decided_s: simulated time at which the outcome became certain (s).
        elapsed_s: wall-clock time of the sweep (s).
        devices: number of devices the sweep was sharded over.
    """

    converged: np.ndarray
    diverged: np.ndarray
    certified: np.ndarray
    decided_s: np.ndarray
    elapsed_s: float
    devices: int

    @property
    def count(self) -> int:
        return int(np.sum(self.converged))


# Lock-step width per device: on CPU the per-lane cost of a step is nearly flat from 32
# to ~176 lanes (the step's intermediates stay in L1) and rises beyond.
_DEFAULT_SLOTS = 128

_progress_sink = None  # set by sweep() for the duration of a call with progress


def _report(shard, done, total):
    if _progress_sink is not None:
        _progress_sink(int(shard), int(done), int(total))


@functools.partial(jax.jit, static_argnums=(0, 1))
def step_batch(plant, n_plant, params, controller, comps, dt):
    """One RK4 step of the closed loop (plant + controller) for a batch, the sweep's step map.

    Structure of arrays: ``comps`` is a tuple with one (B,) array per closed-loop state
    component; plants and controllers are written for one state and vmapped over the
    batch, and the RK4 stages combine components directly, so a step compiles to a
    few fused loops. Jitted so that its trace is shared by the sweep and the
    certificate (inside their programs it is inlined).

    Args:
        plant: ``plant(params, x, u) -> xdot`` (static).
        n_plant: plant states at the front of the closed-loop state (static).
        params: plant parameters.
        controller: the controller.
        comps: tuple of (B,) arrays, the closed-loop state components.
        dt: RK4 step (s).
    """
    F = closed_loop(lambda x, u: plant(params, x, u), controller, n_plant)
    n_xi = len(comps)

    def field(c, _):
        d = F(jnp.stack(c))
        return tuple(d[i] for i in range(n_xi))

    return jax.vmap(lambda c: rk4_step(field, c, None, dt))(tuple(comps))


def _queue_sweep(plant, n_plant, steps, chunk, slots, budgets, report, sharded, params, controller, x0s, xi_eq, P,
                 level, q1_star, dt, tol, lim):
    """Run one device's work queue. Returns (status int8 (N,), decided_step int32 (N,))."""
    n_ic = x0s.shape[0]
    xi0 = jnp.concatenate([x0s, jax.vmap(controller.initial_state)(x0s)], axis=1)
    n_xi = xi0.shape[1]
    step_all = lambda comps: step_batch(plant, n_plant, params, controller, comps, dt)

    def queued(order, pos, n_pending):
        # the run at position pos of this pass's pending list, or n_ic (none) past its end
        return jnp.where(pos < n_pending, order[jnp.minimum(pos, n_ic - 1)], n_ic)

    def advance(carry, k):
        xi, first, base = carry
        xi = step_all(xi)
        # "beyond the limit at any step": NaN compares False, so test the complement
        out = ~(jnp.abs(xi[0] - q1_star) <= lim)
        first = jnp.where((first == _NEVER) & out, base + k + 1, first)
        return (xi, first, base), None

    # The queue holds every initial condition's current state, its step count and the
    # step it first went beyond the limit. Passes with growing step budgets: a run
    # that is undecided when it has used the pass's budget is suspended (written back
    # to the queue) and resumes in the next pass, when every slot starts together, so
    # the few long runs do not straggle alone behind a drained queue.
    def body(state):
        xi, count, first, idx, ptr, queue, status, decided, order, n_pending, budget = state
        # chunk divides the horizon and every budget, and slots start on chunk
        # boundaries, so every slot reaches them exactly at a chunk end
        (xi, first, _), _ = jax.lax.scan(advance, (xi, first, count), jnp.arange(chunk, dtype=jnp.int32))
        count = count + jnp.int32(chunk)
        d = jnp.stack(xi) - xi_eq[:, None]
        inside = jnp.einsum("ib,ij,jb->b", d, P, d) <= level
        finite = functools.reduce(jnp.logical_and, [jnp.isfinite(c) for c in xi])
        diverged = (first != _NEVER) | ~finite
        at_end = count >= steps
        ok_end = jnp.abs(xi[0] - q1_star) <= tol
        code = jnp.where(diverged, _DIVERGED,
               jnp.where(inside, _CERTIFIED,
               jnp.where(at_end, jnp.where(ok_end, _CONVERGED, _NOT_CONVERGED), _PENDING))).astype(jnp.int8)
        busy = idx < n_ic
        retired = (code != _PENDING) & busy
        suspended = (code == _PENDING) & busy & (count >= budget)
        target = jnp.where(retired, idx, n_ic)  # out of range -> dropped
        status = status.at[target].set(code, mode="drop")
        decided = decided.at[target].set(jnp.minimum(first, count), mode="drop")
        # the queue packs each run's state, step count and first step beyond the limit
        # (-1 for never) in one float row, one scatter and one gather; the integers are
        # exact (sweep() checks the step count fits the float type's mantissa)
        rows = jnp.stack(xi + (count.astype(xi[0].dtype), jnp.where(first == _NEVER, -1, first).astype(xi[0].dtype)),
                         axis=1)
        queue = queue.at[jnp.where(suspended, idx, n_ic)].set(rows, mode="drop")
        # refill freed slots with the next pending runs of this pass
        free = retired | suspended
        pos = ptr + jnp.cumsum(free, dtype=jnp.int32) - 1
        idx = jnp.where(free, queued(order, pos, n_pending), idx)
        ptr = ptr + jnp.sum(free, dtype=jnp.int32)
        rows = jnp.where(free[:, None], queue[jnp.minimum(idx, n_ic - 1)], rows)
        xi, count, first = _unpack(rows, n_xi)
        if report:
            shard = jax.lax.axis_index("ic") if sharded else 0
            jax.debug.callback(_report, shard, jnp.sum(status != _PENDING), n_ic)
        return xi, count, first, idx, ptr, queue, status, decided, order, n_pending, budget

    def run_pass(k, carry):
        queue, status, decided = carry
        pending = status == _PENDING
        order = jnp.argsort(~pending, stable=True).astype(jnp.int32)
        n_pending = jnp.sum(pending, dtype=jnp.int32)
        budget = jnp.asarray(budgets, jnp.int32)[k]
        pos = jnp.arange(slots, dtype=jnp.int32)
        idx = queued(order, pos, n_pending)
        xi, count, first = _unpack(queue[jnp.minimum(idx, n_ic - 1)], n_xi)
        state = (xi, count, first, idx, jnp.int32(slots), queue, status, decided, order, n_pending, budget)
        state = jax.lax.while_loop(lambda st: jnp.any(st[3] < n_ic), body, state)
        return state[5], state[6], state[7]

    queue = jnp.concatenate([xi0, jnp.zeros((n_ic, 1), xi0.dtype), jnp.full((n_ic, 1), -1, xi0.dtype)], axis=1)
    carry = (queue, jnp.zeros(n_ic, jnp.int8), jnp.zeros(n_ic, jnp.int32))
    _, status, decided = jax.lax.fori_loop(0, len(budgets), run_pass, carry)
    return status, decided


def _unpack(rows, n_xi):
    """Queue rows (slots, n_xi + 2) -> (state components, step count, first step beyond the limit)."""
    first = rows[:, n_xi + 1]
    return (tuple(rows[:, i] for i in range(n_xi)), rows[:, n_xi].astype(jnp.int32),
            jnp.where(first < 0, _NEVER, first.astype(jnp.int32)))


def _budgets(steps: int, chunk: int) -> tuple[int, ...]:
    """Step budgets of the passes: 1/20 and 1/5 of the horizon (on chunk multiples), then all of it."""
    out = []
    for b in (steps // 20, steps // 5):
        b = b // chunk * chunk
        if b >= 8 * chunk and (not out or b > out[-1]):
            out.append(b)
    return tuple(out) + (steps,)


def device_mesh(n_dev: int) -> Mesh:
    """The 1-D mesh ``("ic",)`` over the first ``n_dev`` devices that sweeps shard over.

    Everything sharded like a sweep builds its mesh here (the certificate's probe shares
    the sweep's traced step only under an equal mesh).
    """
    return Mesh(np.array(jax.devices()[:n_dev]), ("ic",))


@functools.lru_cache(maxsize=64)
def _compiled(plant, n_plant, steps, chunk, slots, budgets, n_dev, report):
    fn = functools.partial(_queue_sweep, plant, n_plant, steps, chunk, slots, budgets, report, n_dev > 1)
    if n_dev == 1:
        return jax.jit(fn)
    mesh = device_mesh(n_dev)
    ic, rep = PartitionSpec("ic"), PartitionSpec()
    sharded = jax.shard_map(
        fn, mesh=mesh,
        in_specs=(rep, rep, ic, rep, rep, rep, rep, rep, rep, rep),
        out_specs=(ic, ic), check_vma=False,
    )
    return jax.jit(sharded)


def sweep(
    plant: Callable,
    params,
    controller,
    x0s,
    *,
    dt: float,
    criteria: Criteria = Criteria(),
    certificate=None,
    devices: int | None = None,
    slots: int | None = None,
    chunk: int = 50,
    progress: Callable[[int, int], None] | None = None,
    q1_star: float | None = None,
) -> SweepResult:
    """Classify a batch of initial conditions by the paper's criteria.

    Args:
        plant: ``plant(params, x, u) -> xdot`` for one (n,) state and a scalar input
            (e.g. :func:`jaxacrobot.model.dynamics`, :func:`jaxacrobot.model.lag_dynamics`);
            a module-level function, so repeated sweeps reuse the compiled program.
        params: plant parameters (a pytree; traced, so changing them does not recompile).
        controller: a controller of :mod:`jaxacrobot.control.controllers`; its
            ``x_eq[0]`` is the set point ``q1*`` of the criteria.
        x0s: (N, n) initial plant states (any velocities).
        dt: RK4 step (s).
        criteria: horizon, tolerance and limit.
        certificate: a :class:`jaxacrobot.roa.certificate.Certificate` for early
            retirement of converged runs, or None for none (divergence still retires).
        devices: devices to shard over (default: all).
        slots: trajectories integrated in lock-step per device (default 128, at
            most N per device).
        chunk: at most this many steps between retirements (the largest divisor
            of the horizon's step count not above it is used).
        progress: optional ``progress(done, total)`` called from the host as
            initial conditions are decided.
        q1_star: the link-1 angle the criteria measure against (rad); default the
            controller's set point ``x_eq[0]`` (e.g. the closed loop's rest point instead,
            under a model error).

    Returns:
        A :class:`SweepResult`.
    """
    criteria = Criteria(*criteria).validate()
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt: must be a finite number > 0, got {dt!r}")
    x0s = np.asarray(x0s, dtype=float)
    if x0s.ndim != 2 or x0s.shape[0] == 0:
        raise ValueError(f"x0s: expected a non-empty (N, n) array, got shape {x0s.shape}")
    if not np.all(np.isfinite(x0s)):
        raise ValueError("x0s: initial conditions must be finite")
    n_ic, n_plant = x0s.shape
    n_dev = len(jax.devices()) if devices is None else int(devices)
    if not 1 <= n_dev <= len(jax.devices()):
        raise ValueError(f"devices: must be in 1..{len(jax.devices())}, got {devices!r}")
    steps = int(round(criteria.horizon_s / dt))
    if abs(steps * dt - criteria.horizon_s) > 1e-9 * criteria.horizon_s:
        raise ValueError(f"dt: the horizon {criteria.horizon_s:g} s is not a whole number of steps of {dt:g} s")

    float_type = jax.dtypes.canonicalize_dtype(np.float64)  # float32 unless jax_enable_x64
    if steps >= 2 ** (np.finfo(float_type).nmant + 1):
        raise ValueError(f"dt: {steps} steps exceed what a {float_type} queue can count exactly "
                         "(enable jax_enable_x64)")
    chunk = max(k for k in range(1, max(1, int(chunk)) + 1) if steps % k == 0)
    per_dev = -(-n_ic // n_dev)
    if slots is None:
        slots = _DEFAULT_SLOTS
    slots = int(min(max(1, slots), per_dev))
    pad = per_dev * n_dev - n_ic
    # padding repeats the set point: decided at once, and dropped below
    x_pad = np.tile(_plant_eq(x0s, np.asarray(controller.x_eq, dtype=float)), (pad, 1))
    x_all = np.concatenate([x0s, x_pad], axis=0)

    n_xi = n_plant + controller.state_size
    if certificate is None:
        P, level, xi_eq = np.zeros((n_xi, n_xi)), -1.0, np.zeros(n_xi)
    else:
        P, level, xi_eq = certificate.P, certificate.level, certificate.xi_eq
        if np.shape(P) != (n_xi, n_xi):
            raise ValueError(f"certificate: P has shape {np.shape(P)}, expected ({n_xi}, {n_xi})")

    fn = _compiled(plant, n_plant, steps, int(chunk), slots, _budgets(steps, int(chunk)), n_dev, progress is not None)
    args = (params, controller, _shard(x_all, n_dev), jnp.asarray(xi_eq), jnp.asarray(P),
            jnp.asarray(level), jnp.asarray(float(controller.x_eq[0] if q1_star is None else q1_star)),
            jnp.asarray(dt),
            jnp.asarray(math.radians(criteria.tolerance_deg)), jnp.asarray(math.radians(criteria.limit_deg)))
    global _progress_sink
    if progress is not None:
        done_by_shard = {}

        def _progress_sink(shard, done, _total):
            done_by_shard[shard] = done
            progress(min(n_ic, sum(done_by_shard.values())), n_ic)

    t0 = time.perf_counter()
    try:
        status, decided = fn(*args)
        status, decided = np.asarray(_gather(status))[:n_ic], np.asarray(_gather(decided))[:n_ic]
    finally:
        _progress_sink = None
    elapsed = time.perf_counter() - t0
    return SweepResult(
        converged=(status == _CONVERGED) | (status == _CERTIFIED),
        diverged=status == _DIVERGED,
        certified=status == _CERTIFIED,
        decided_s=decided * dt,
        elapsed_s=elapsed,
        devices=n_dev,
    )


def _plant_eq(x0s, x_eq_measured):
    """A plant state at the controller's set point (unmeasured states from x0s[0])."""
    x = np.array(x0s[0], dtype=float)
    x[: len(x_eq_measured)] = x_eq_measured
    return x


def _shard(x, n_dev):
    if n_dev == 1:
        return jnp.asarray(x)
    mesh = device_mesh(n_dev)
    sharding = NamedSharding(mesh, PartitionSpec("ic"))
    # make_array_from_callback also works across hosts under jax.distributed:
    # each process fills only the shards it can address.
    return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])


def _gather(a):
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return multihost_utils.process_allgather(a, tiled=True)
    return a
