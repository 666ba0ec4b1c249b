"""The vmapped region-of-attraction sweep, one work queue per device.

Each initial condition is simulated with fixed-step RK4 on the closed loop
(plant + controller state) and classified by the paper's criteria (Sec. II):

* converged: link 1 within ``tolerance_deg`` of its set point at ``horizon_s``;
* diverged: ``|q1 - q1*|`` beyond ``limit_deg`` at any step (no angle
  wrapping), or any non-finite state;
* otherwise: neither (still outside the tolerance at the horizon).

Initial conditions are retired as soon as their outcome is certain and never
sooner: on divergence, or on entering a sublevel set of the closed-loop
Lyapunov function proven invariant under the sweep's floating-point step and
contained in the tolerance band (:mod:`jaxacrobot.roa.certificate`). The map is
therefore identical to the full-horizon run (tests check it on the paper's
configurations).

Work is organised as a queue per device: a fixed number of slots (64) is
integrated in lock-step; every ``chunk`` steps the slots whose outcome is decided
write their result and take the next waiting initial condition. The queue is a
round robin: a run still undecided after a slice of 1/40 of the horizon in its slot
is suspended to the back of the queue and resumes on its next turn, so the few long
runs share the slots with the rest and finish together instead of straggling one by
one behind a drained queue (suspending and resuming changes nothing in a run).
Shapes stay static, so one compiled program serves a whole map. On several devices
the initial conditions are split into one queue per device, and every device runs the
one-device program on its own queue, all at once (:func:`run_on_devices`); not a
``shard_map``, which XLA compiles through another pipeline, so that a map would depend
on the device count (:func:`_compiled`). The lock-step width depends on the grid and
``slots`` only, never on the device count, so a map is the same, bit for bit, on any
number of devices (tests/test_device_independence.py).

The per-step cost is what XLA's CPU fusion makes of the step: states are kept as one
array per component and the RK4 stages combine components directly (no stacked
intermediates), and the model's sines and cosines come from
:func:`jaxacrobot.model.trig.sincos` (polynomials that fuse and vectorize) instead of XLA's
scalar ``sin``/``cos``; the compiler options of :mod:`jaxacrobot.xla`, which entry points set,
make it faster still (the paper maps are identical either way; a map's fragile cells,
:mod:`jaxacrobot.roa.fragile`, can differ; README, Benchmarks).
"""

import collections
import concurrent.futures
import dataclasses
import functools
import itertools
import math
import threading
import time
from typing import Callable, Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxacrobot._pytree import check_quantities, quantity
from jaxacrobot.control.controllers import closed_loop
from jaxacrobot.sim.integrate import rk4_step, whole_steps
from jaxacrobot.spec import FieldError

__all__ = ["Criteria", "SimOptions", "SweepResult", "sweep", "compile_ahead", "step_batch", "device_mesh", "STATUS",
           "DEFAULT_DT", "PRECISIONS"]

#: The RK4 step of every published map (s): each paper map equals, cell for cell, its map at
#: a quarter of this step (tests/test_roa.py; README "Step size").
DEFAULT_DT = 0.0005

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


@dataclasses.dataclass(frozen=True)
class Criteria:
    """The paper's ROA criteria (Sec. II), the config's ``[criteria]`` table.

    Attributes:
        horizon_s: simulated time (s).
        tolerance_deg: link 1 within this of its reference at the horizon (deg).
        limit_deg: ``|q1 - q1*|`` may never exceed this (deg).
        reference: what the tolerance is measured against: ``"set_point"`` (the paper's) or
            ``"rest"``, the closed loop's rest point, which differs from the set point under a
            model error (experiment drivers find it; :func:`sweep` takes it as ``q1_star``).
    """

    horizon_s: float = quantity(20.0, unit="s", bound="pos", doc="simulated time")
    tolerance_deg: float = quantity(5.0, unit="deg", bound="pos", doc="final tolerance on link 1")
    limit_deg: float = quantity(720.0, unit="deg", bound="pos", doc="largest excursion of link 1")
    reference: Literal["set_point", "rest"] = "set_point"

    def __post_init__(self):
        check_quantities(self)
        if not self.limit_deg > self.tolerance_deg:
            raise FieldError("Criteria", "limit_deg", f"must exceed tolerance_deg = {self.tolerance_deg}, "
                             f"got {self.limit_deg}")
        if self.reference not in ("set_point", "rest"):
            raise FieldError("Criteria", "reference", f"expected 'set_point' or 'rest', got {self.reference!r}")


@dataclasses.dataclass(frozen=True)
class SimOptions:
    """How a sweep integrates (the config's ``[sim]`` table).

    Attributes:
        dt: RK4 step (s); the horizon must be a whole number of steps.
        devices: devices to split the initial conditions over (0 = all); the map is the
            same, bit for bit, for every device count.
        early_retirement: retire converged runs as soon as they enter a certified Lyapunov
            sublevel set (:mod:`jaxacrobot.roa.certificate`); False runs every initial
            condition to the horizon (divergence still ends a run at once).
        fragility_rad: the perturbation of the fragility check (rad): maps are swept again
            from initial conditions moved by this much in ``q1`` and in ``q2``, and the cells
            whose outcome flips are reported (:mod:`jaxacrobot.roa.fragile`); 0 skips the check.
    """

    dt: float = quantity(DEFAULT_DT, unit="s", bound="pos", doc="RK4 step")
    devices: int = 0
    early_retirement: bool = True
    fragility_rad: float = quantity(1e-9, unit="rad", bound="nonneg", doc="perturbation of the fragility check")

    def __post_init__(self):
        check_quantities(self)
        if isinstance(self.devices, bool) or not isinstance(self.devices, int) or self.devices < 0:
            raise FieldError("SimOptions", "devices", f"expected an integer >= 0 (0 = all), got {self.devices!r}")


class SweepResult(NamedTuple):
    """Per-initial-condition outcome of a sweep (all arrays (N,), numpy).

    Attributes:
        converged: link 1 within the tolerance at the horizon.
        diverged: beyond the limit or non-finite at some step.
        certified: decided early by the Lyapunov certificate (subset of converged).
        decided_s: simulated time at which the outcome became certain (s).
        elapsed_s: wall-clock time of the sweep (s).
        devices: number of devices the sweep was given (one queue each; a map that fits
            the lock-step width runs on one).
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


# Lock-step width per device. Measured on the 10-degree Spong map (2 host devices):
# 64 slots keep every slot busy under the round robin (~99 long runs per device share
# them) and stay fast per lane; 32 pay more per lane, 128 leave slots idle at the end.
_DEFAULT_SLOTS = 64
#: the arithmetic a sweep can run in (:func:`sweep`'s ``precision``)
PRECISIONS = ("float64", "float32")


def _single(tree):
    """``tree`` with its floating-point leaves rounded to float32 numpy values."""
    def leaf(a):
        arr = np.asarray(a)
        return arr.astype(np.float32) if np.issubdtype(arr.dtype, np.floating) else a

    return jax.tree.map(leaf, tree)

_REPORT_EVERY = 32  # chunks between progress reports (the last one is reported by sweep() itself)
# progress sinks of the sweeps running now, by the tag their program reports with, one per
# device's queue (a compile_ahead warm-up reports with tag -1, which has none)
_progress_sinks: dict = {}
_progress_tags = itertools.count()


def _report(tag, done, total):
    sink = _progress_sinks.get(int(tag))
    if sink is not None:
        sink(int(done), int(total))


@jax.jit
def step_batch(plant, controller, comps, dt):
    """One RK4 step of the closed loop (plant + controller) for a batch, the sweep's step map.

    Structure of arrays: ``comps`` is a tuple with one (B,) array per closed-loop state
    component; plants and controllers are written for one state and vmapped over the
    batch, and the RK4 stages combine components directly, so a step compiles to a
    few fused loops. Jitted so that its trace is shared by the sweep and the
    certificate (inside their programs it is inlined).

    Args:
        plant: a :class:`~jaxacrobot.model.plant.Plant` (its parameters are traced).
        controller: the controller.
        comps: tuple of (B,) arrays, the closed-loop state components.
        dt: RK4 step (s).
    """
    F = closed_loop(plant, controller)
    n_xi = len(comps)

    def field(c, _):
        d = F(jnp.stack(c))
        return tuple(d[i] for i in range(n_xi))

    return jax.vmap(lambda c: rk4_step(field, c, None, dt))(tuple(comps))


def _queue_sweep(steps, chunk, slots, slice_steps, report, plant, controller, x0s, xi_eq, P, level, q1_star, dt, tol,
                 lim, tag):
    """Run one device's work queue. Returns (status int8 (N,), decided_step int32 (N,))."""
    xi0 = jnp.concatenate([x0s, jax.vmap(controller.initial_state)(x0s)], axis=1)
    step_all = lambda comps: step_batch(plant, controller, comps, dt)

    def inside(xi):
        d = jnp.stack(xi) - xi_eq[:, None]
        return jnp.einsum("ib,ij,jb->b", d, P, d) <= level

    return run_queue(steps, chunk, slots, slice_steps, report, lambda idx: (step_all, q1_star, inside), xi0, tol, lim,
                     tag)


def run_queue(steps, chunk, slots, slice_steps, report, lanes, xi0, tol, lim, tag):
    """One device's work queue over the closed-loop initial states ``xi0`` (N, n_xi).

    ``lanes(idx)`` gives, for the initial conditions ``idx`` (slots,) now in the slots (``N``
    for an idle slot), ``(step, q1_star, inside)``: the RK4 step of the slots' states (a tuple
    of (slots,) components), the link-1 reference ((slots,) or a scalar) and the
    certificate's test ``inside(components) -> (slots,) bool``. :func:`sweep` runs one design
    (``lanes`` ignores ``idx``); :func:`jaxacrobot.roa.population.sweep_designs` a population,
    each slot with its own design. Progress is reported under ``tag``, one per device's queue.
    Returns (status int8 (N,), decided_step int32 (N,)).
    """
    n_ic = xi0.shape[0]
    n_xi = xi0.shape[1]

    def advance_with(step_all, q1_star):
        def advance(carry, k):
            xi, first, base = carry
            xi = step_all(xi)
            # "beyond the limit at any step": NaN compares False, so test the complement
            out = ~(jnp.abs(xi[0] - q1_star) <= lim)
            first = jnp.where((first == _NEVER) & out, base + k + 1, first)
            return (xi, first, base), None

        return advance

    # The queue holds every initial condition's current state, its step count and the
    # step it first went beyond the limit, and a ring of the runs waiting for a slot
    # (positions head..tail-1, modulo N). Round robin: a run that is still undecided
    # after slice_steps in its slot is suspended (written back to the queue and put at
    # the back of the ring) and resumes when its turn comes again, so the few long runs
    # share the slots fairly with the rest and finish together instead of straggling
    # behind a drained queue (suspending and resuming changes nothing in a run).
    def body(state):
        xi, count, first, start, idx, ring, head, tail, queue, status, decided, it = state
        step_all, q1_star, inside_set = lanes(idx)
        # chunk divides the horizon and the slice, and slots start on chunk boundaries,
        # so every slot reaches them exactly at a chunk end
        (xi, first, _), _ = jax.lax.scan(advance_with(step_all, q1_star), (xi, first, count),
                                         jnp.arange(chunk, dtype=jnp.int32))
        count = count + jnp.int32(chunk)
        inside = inside_set(xi)
        finite = functools.reduce(jnp.logical_and, [jnp.isfinite(c) for c in xi])
        diverged = (first != _NEVER) | ~finite
        at_end = count >= steps
        ok_end = jnp.abs(xi[0] - q1_star) <= tol
        code = jnp.where(diverged, _DIVERGED,
               jnp.where(inside, _CERTIFIED,
               jnp.where(at_end, jnp.where(ok_end, _CONVERGED, _NOT_CONVERGED), _PENDING))).astype(jnp.int8)
        busy = idx < n_ic
        retired = (code != _PENDING) & busy
        suspended = (code == _PENDING) & busy & (count - start >= slice_steps)
        target = jnp.where(retired, idx, n_ic)  # out of range -> dropped
        status = status.at[target].set(code, mode="drop")
        decided = decided.at[target].set(jnp.minimum(first, count), mode="drop")
        # the queue packs each run's state, step count and first step beyond the limit
        # (-1 for never) in one float row, one scatter and one gather; the integers are
        # exact (sweep() checks the step count fits the float type's mantissa)
        rows = jnp.stack(xi + (count.astype(xi[0].dtype), jnp.where(first == _NEVER, -1, first).astype(xi[0].dtype)),
                         axis=1)
        queue = queue.at[jnp.where(suspended, idx, n_ic)].set(rows, mode="drop")
        # suspended runs join the back of the ring (it never holds more than N runs)
        back = tail + jnp.cumsum(suspended, dtype=jnp.int32) - 1
        ring = ring.at[jnp.where(suspended, back % n_ic, n_ic)].set(idx, mode="drop")
        tail = tail + jnp.sum(suspended, dtype=jnp.int32)
        # freed slots take the runs at the front of the ring, in order
        free = retired | suspended
        pos = head + jnp.cumsum(free, dtype=jnp.int32) - 1
        idx = jnp.where(free, jnp.where(pos < tail, ring[pos % n_ic], n_ic), idx)
        head = jnp.minimum(head + jnp.sum(free, dtype=jnp.int32), tail)
        rows = jnp.where(free[:, None], queue[jnp.minimum(idx, n_ic - 1)], rows)
        xi, count, first = _unpack(rows, n_xi)
        start = jnp.where(free, count, start)
        if report:  # every _REPORT_EVERY chunks: a host callback costs about as much as a chunk
            done = jnp.sum(status != _PENDING)
            jax.lax.cond(it % _REPORT_EVERY == 0, lambda: jax.debug.callback(_report, tag, done, n_ic), lambda: None)
        return xi, count, first, start, idx, ring, head, tail, queue, status, decided, it + 1

    queue = jnp.concatenate([xi0, jnp.zeros((n_ic, 1), xi0.dtype), jnp.full((n_ic, 1), -1, xi0.dtype)], axis=1)
    ring = jnp.arange(n_ic, dtype=jnp.int32)
    idx = jnp.arange(slots, dtype=jnp.int32)  # slots <= N
    xi, count, first = _unpack(queue[idx], n_xi)
    state = (xi, count, first, count, idx, ring, jnp.int32(slots), jnp.int32(n_ic), queue,
             jnp.zeros(n_ic, jnp.int8), jnp.zeros(n_ic, jnp.int32), jnp.int32(0))
    state = jax.lax.while_loop(lambda st: jnp.any(st[4] < n_ic), body, state)
    return state[9], state[10]


def _unpack(rows, n_xi):
    """Queue rows (slots, n_xi + 2) -> (state components, step count, first step beyond the limit)."""
    first = rows[:, n_xi + 1]
    return (tuple(rows[:, i] for i in range(n_xi)), rows[:, n_xi].astype(jnp.int32),
            jnp.where(first < 0, _NEVER, first.astype(jnp.int32)))


def _slice(steps: int, chunk: int) -> int:
    """Steps a run may use per turn in a slot: 1/40 of the horizon on a chunk multiple (at least a chunk)."""
    return max(chunk, steps // 40 // chunk * chunk)


def device_mesh(n_dev: int) -> Mesh:
    """The 1-D mesh ``("ic",)`` over the first ``n_dev`` devices.

    A sweep's queues run on these devices (and are gathered over this mesh across
    processes); the tuning surrogate (:mod:`jaxacrobot.tune.objective`) shards over it.
    """
    return Mesh(np.array(jax.devices()[:n_dev]), ("ic",))


@functools.lru_cache(maxsize=64)
def _compiled(steps, chunk, slots, slice_steps, report):
    """The one-device program of one queue; on several devices each runs it on its own queue.

    Not a ``shard_map``: XLA compiles a program partitioned over several devices through its
    SPMD partitioner, whose clean-up passes (common-subexpression elimination among them)
    run before the algebraic simplifier, and a one-device program without them. The
    simplifier's rewrites depend on how many uses a value has: ``a / sqrt(b)`` becomes
    ``a * rsqrt(b)``, which rounds differently, only for a ``sqrt`` with one use, so the
    torque-lag and pneumatic plants' moment arm (``C F sin(s) / S``, whose ``S`` the linkage
    computes twice until CSE merges the two) rounded apart in the last bit, and a
    trajectory near the basin's edge turned that into another outcome. The same one-device
    program on every device computes the same step whatever the device count.
    """
    return jax.jit(functools.partial(_queue_sweep, steps, chunk, slots, slice_steps, report))


def queue_layout(n_runs: int, n_dev: int, slots: int) -> tuple[int, int, int]:
    """How ``n_runs`` runs are split into queues: ``(width, per_dev, n_queues)``.

    ``width`` is the lock-step width, ``min(slots, n_runs)`` whatever the device count;
    ``n_queues`` queues (one per device, at most ``n_dev``) take ``ceil(n_runs / n_dev)``
    runs each (the last one fewer) and are padded up to ``per_dev``, at least the width.
    Runs move between slots (the round robin), differently for each split, so a map is
    independent of the device count when every slot computes alike at one width: the width
    is never the device count's, and runs that fit the width run in one queue, the
    one-device sweep's. (At the default 64 slots every lane of the package's loops computes
    alike, tests/test_device_independence.py; a matrix-product kernel can treat the last
    lane of some widths apart, e.g. 49 for a dynamic controller, so a ``slots`` of such a
    width can make a map depend on the device count.)
    """
    width = int(min(max(1, slots), n_runs))
    if n_runs <= width or n_dev == 1:
        return width, n_runs, 1
    block = -(-n_runs // n_dev)
    return width, max(block, width), -(-n_runs // block)


def run_on_devices(fn, calls) -> list:
    """``fn(*args)`` for every ``(device, args)`` of ``calls``, all at once (a thread each).

    ``args`` holds the device's queue committed to it, so each call runs there (the
    executable is compiled once per device, from the same program). The threads run with
    the caller's ``jax_enable_x64`` (a float32 sweep sets it off for its own thread only).
    Returns the outputs in the order of ``calls``, ready.
    """
    x64 = bool(jax.config.jax_enable_x64)  # the caller's (a context manager's setting is per thread)

    def run(call):
        with jax.enable_x64(x64):
            return jax.block_until_ready(fn(*call[1]))

    if len(calls) <= 1:
        return [run(call) for call in calls]
    # trace once before the threads start: concurrent first calls would each trace the same
    # program (the trace depends on the arguments' shapes, not on their devices)
    fn.trace(*calls[0][1])
    with concurrent.futures.ThreadPoolExecutor(len(calls), thread_name_prefix="jaxacrobot-device") as pool:
        return list(pool.map(run, calls))


def gather(parts, per_dev: int, devices) -> np.ndarray:
    """The queues' outputs (this process's, in queue order) as one numpy array of every queue."""
    if len(devices) == 1 or jax.process_count() == 1:
        return np.concatenate([np.asarray(a) for a in parts])
    # under jax.distributed each process ran the queues of its own devices: assemble the
    # global array over the queues' devices and gather it everywhere
    from jax.experimental import multihost_utils

    shape = (per_dev * len(devices),) + parts[0].shape[1:]
    sharding = NamedSharding(Mesh(np.array(devices), ("ic",)), PartitionSpec("ic"))
    return np.asarray(multihost_utils.process_allgather(
        jax.make_array_from_single_device_arrays(shape, sharding, list(parts)), tiled=True))


def queue_calls(devices, per_dev: int, queues: tuple, make_args) -> tuple:
    """``(device, args)`` of the queues this process runs: queue ``k`` (rows ``k * per_dev``
    to ``(k + 1) * per_dev - 1`` of each array of ``queues``) on ``devices[k]``, with
    ``make_args(*queue_k)``.

    One queue runs as the one-device sweep does, on the default device (under
    ``jax.distributed`` every process computes it); several are committed to their devices.
    """
    if len(devices) == 1:
        return ((devices[0], make_args(*(jnp.asarray(q) for q in queues))),)
    return tuple((dev, make_args(*(jax.device_put(q[k * per_dev:(k + 1) * per_dev], dev) for q in queues)))
                 for k, dev in enumerate(devices) if dev.process_index == jax.process_index())


class _Plan(NamedTuple):
    fn: Callable
    calls: tuple  # (device, args) of the queues this process runs, in queue order
    key: tuple  # what the compiled programs depend on
    n_ic: int
    n_dev: int
    per_dev: int  # every queue's length
    devices: tuple  # the devices that run a queue
    src: np.ndarray  # the initial condition at each position of the queues (-1: padding)


def _plan(plant, controller, x0s, dt, criteria, certificate, devices, slots, chunk, report, q1_star, warm_up=False):
    """Validate a sweep's arguments; the compiled program and its calls."""
    if not isinstance(criteria, Criteria):
        raise ValueError(f"criteria: expected a Criteria, got {type(criteria).__name__}")
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt: must be a finite number > 0, got {dt!r}")
    x0s = np.asarray(x0s, dtype=float)
    if x0s.ndim != 2 or x0s.shape[0] == 0:
        raise ValueError(f"x0s: expected a non-empty (N, n) array, got shape {x0s.shape}")
    if not np.all(np.isfinite(x0s)):
        raise ValueError("x0s: initial conditions must be finite")
    n_ic, n_plant = x0s.shape
    if n_plant != plant.n_states:
        raise ValueError(f"x0s: the plant has {plant.n_states} states, the initial conditions {n_plant}")
    n_dev = len(jax.devices()) if devices is None else int(devices)
    if not 1 <= n_dev <= len(jax.devices()):
        raise ValueError(f"devices: must be in 1..{len(jax.devices())}, got {devices!r}")
    steps = whole_steps(criteria.horizon_s, dt)

    float_type = jax.dtypes.canonicalize_dtype(np.float64)  # float32 unless jax_enable_x64
    if steps >= 2 ** (np.finfo(float_type).nmant + 1):
        raise ValueError(f"dt: {steps} steps exceed what a {float_type} queue can count exactly "
                         "(enable jax_enable_x64)")
    chunk = max(k for k in range(1, max(1, int(chunk)) + 1) if steps % k == 0)
    slots, per_dev, n_queues = queue_layout(n_ic, n_dev, _DEFAULT_SLOTS if slots is None else slots)
    # queue k holds runs k * block .. (k + 1) * block - 1, padded up to per_dev with
    # non-finite states, which diverge in their first chunk and are dropped below
    block = -(-n_ic // n_queues)
    x_all = np.full((per_dev * n_queues, n_plant), np.nan)
    for k in range(n_queues):
        part = x0s[k * block:(k + 1) * block]
        x_all[k * per_dev:k * per_dev + part.shape[0]] = part
    src = np.full(per_dev * n_queues, -1)
    for k in range(n_queues):
        n_k = min(block, n_ic - k * block)
        src[k * per_dev:k * per_dev + n_k] = np.arange(k * block, k * block + n_k)

    n_xi = n_plant + controller.state_size
    if certificate is None:
        P, level, xi_eq = np.zeros((n_xi, n_xi)), -1.0, np.zeros(n_xi)
    else:
        P, level, xi_eq = certificate.P, certificate.level, certificate.xi_eq
        if np.shape(P) != (n_xi, n_xi):
            raise ValueError(f"certificate: P has shape {np.shape(P)}, expected ({n_xi}, {n_xi})")

    if warm_up:  # non-finite states: every run diverges in its first chunk
        x_all = np.full_like(x_all, np.nan)
    static = (steps, int(chunk), slots, _slice(steps, int(chunk)), report)
    fn = _compiled(*static)
    scalar = lambda v: jnp.asarray(v, dtype=float_type)  # explicit dtype: equal avals whatever the source
    shared = (jnp.asarray(xi_eq, float_type), jnp.asarray(P, float_type), scalar(level),
              scalar(float(controller.x_eq[0] if q1_star is None else q1_star)), scalar(dt),
              scalar(math.radians(criteria.tolerance_deg)), scalar(math.radians(criteria.limit_deg)),
              jnp.asarray(-1, jnp.int32))  # progress tag: sweep() replaces it
    queue_devices = tuple(jax.devices()[:n_queues])
    calls = queue_calls(queue_devices, per_dev, (x_all,), lambda q: (plant, controller, q) + shared)
    leaves, tree = jax.tree.flatten((plant, controller))
    key = (static, per_dev, tuple(d.id for d in queue_devices), tree,
           tuple((np.shape(v), str(getattr(v, "dtype", type(v).__name__))) for v in leaves))
    return _Plan(fn, calls, key, n_ic, n_dev, per_dev, queue_devices, src)


_ahead: dict = {}  # plan key -> Future of a warm-up call (compile_ahead)
_ran: collections.OrderedDict = collections.OrderedDict()  # keys whose program has run (bounded like _compiled)
_ahead_lock = threading.Lock()
_ahead_pool = None


def compile_ahead(plant, controller, x0s, *, dt: float, criteria: Criteria = Criteria(),
                  devices: int | None = None, slots: int | None = None, chunk: int = 50, progress: bool = False):
    """Start compiling, in a background thread, the program a later :func:`sweep` will run.

    The sweep's program depends on shapes, not on the certificate's values, so it can
    compile while :func:`jaxacrobot.roa.certificate.certify` compiles and runs its probe
    (XLA compiles without holding the GIL; on two cores the two compilations overlap).
    Takes the arguments :func:`sweep` will get (``progress`` only as whether there will
    be one); the matching :func:`sweep` waits for this compilation instead of starting
    its own. The warm-up runs the program once on non-finite states, which diverge in
    their first chunk.

    Returns:
        A :class:`concurrent.futures.Future` of the warm-up call.
    """
    global _ahead_pool
    plan = _plan(plant, controller, x0s, dt, criteria, None, devices, slots, chunk, bool(progress), None, warm_up=True)
    with _ahead_lock:
        for k in [k for k, f in _ahead.items() if f.done() and k != plan.key]:
            del _ahead[k]  # finished: a later sweep finds the program compiled without waiting
        fut = _ahead.get(plan.key)
        if fut is None and plan.key in _ran:  # compiled already
            fut = concurrent.futures.Future()
            fut.set_result(None)
        elif fut is None:
            if _ahead_pool is None:
                _ahead_pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="jaxacrobot-compile")
            fut = _ahead_pool.submit(run_on_devices, plan.fn, plan.calls)
            _ahead[plan.key] = fut
    return fut


def _await_ahead(key):
    """Wait for a compile_ahead of this program, if one is under way."""
    with _ahead_lock:
        fut = _ahead.pop(key, None)
    if fut is not None:
        fut.exception()  # wait; a failure there is raised again by the sweep's own call


def _mark_ran(key):
    with _ahead_lock:
        _ran[key] = True
        _ran.move_to_end(key)
        while len(_ran) > 64:
            _ran.popitem(last=False)


def sweep(
    plant,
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
    precision: str = "float64",
) -> SweepResult:
    """Classify a batch of initial conditions by the paper's criteria.

    Args:
        plant: a :class:`~jaxacrobot.model.plant.Plant`; its parameters are traced, so sweeps
            of plants of one kind (and controllers of one shape) reuse the compiled program.
        controller: a controller of :mod:`jaxacrobot.control.controllers`; its
            ``x_eq[0]`` is the set point ``q1*`` of the criteria.
        x0s: (N, n) initial plant states (any velocities).
        dt: RK4 step (s).
        criteria: horizon, tolerance and limit.
        certificate: a :class:`jaxacrobot.roa.certificate.Certificate` for early
            retirement of converged runs, or None for none (divergence still retires).
        devices: devices to split the initial conditions over (default: all); the map
            is the same, bit for bit, for every device count.
        slots: trajectories integrated in lock-step on each device (default 64, at
            most N; the same for every device count).
        chunk: at most this many steps between retirements (the largest divisor
            of the horizon's step count not above it is used).
        progress: optional ``progress(done, total)`` called from the host as
            initial conditions are decided.
        q1_star: the link-1 angle the criteria measure against (rad); default the
            controller's set point ``x_eq[0]`` (e.g. the closed loop's rest point instead,
            under a model error).
        precision: ``"float64"`` (the default; float32 where ``jax_enable_x64`` is off) or
            ``"float32"``: the program runs in single precision (inputs rounded to float32,
            XLA's own ``sin``/``cos``) whatever ``jax_enable_x64`` says. Its map can differ
            from the float64 one in cells near the basin's edge (docs/scaling.md measures
            them); it takes no certificate (early retirement is proven for the float64 step).

    Returns:
        A :class:`SweepResult`.

    Raises:
        ValueError: a bad argument, named (e.g. ``precision``, or a certificate with
            ``precision="float32"``).
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision: expected one of {', '.join(map(repr, PRECISIONS))}, got {precision!r}")
    if precision == "float32" and certificate is not None:
        raise ValueError('certificate: early retirement is proven for the float64 step; a precision="float32" '
                         "sweep takes certificate=None")
    if precision == "float32" and jax.config.jax_enable_x64:
        with jax.enable_x64(False):
            res = sweep(_single(plant), _single(controller), np.asarray(x0s, dtype=np.float32), dt=dt,
                        criteria=criteria, devices=devices, slots=slots, chunk=chunk, progress=progress,
                        q1_star=None if q1_star is None else float(np.float32(q1_star)))
        return res._replace(decided_s=np.asarray(res.decided_s, dtype=np.float64))
    plan = _plan(plant, controller, x0s, dt, criteria, certificate, devices, slots, chunk, progress is not None,
                 q1_star)
    _await_ahead(plan.key)
    n_ic, n_dev, calls = plan.n_ic, plan.n_dev, plan.calls
    tags = []
    if progress is not None:
        done_by_queue = {}

        def sink(queue, done, _total):
            done_by_queue[queue] = done
            progress(min(n_ic, sum(done_by_queue.values())), n_ic)

        # one tag per queue, so each reports as its own
        for k in range(len(calls)):
            tag = next(_progress_tags) % (2**31 - 1)
            _progress_sinks[tag] = functools.partial(sink, k)
            tags.append(tag)
        calls = tuple((dev, args[:-1] + (jnp.asarray(tag, jnp.int32),)) for (dev, args), tag in zip(calls, tags))

    t0 = time.perf_counter()
    try:
        outs = run_on_devices(plan.fn, calls)
        status, decided = (gather([o[i] for o in outs], plan.per_dev, plan.devices) for i in (0, 1))
    finally:
        for tag in tags:
            _progress_sinks.pop(tag, None)
    real = plan.src >= 0
    status, decided = _ordered(status, plan.src, real), _ordered(decided, plan.src, real)
    _mark_ran(plan.key)
    elapsed = time.perf_counter() - t0
    if progress is not None:
        progress(n_ic, n_ic)
    return SweepResult(
        converged=(status == _CONVERGED) | (status == _CERTIFIED),
        diverged=status == _DIVERGED,
        certified=status == _CERTIFIED,
        decided_s=decided * dt,
        elapsed_s=elapsed,
        devices=n_dev,
    )


def _ordered(a, src, real):
    """Queue outputs (by queue position) in the order of the initial conditions."""
    out = np.empty(int(np.sum(real)), dtype=a.dtype)
    out[src[real]] = a[real]
    return out
