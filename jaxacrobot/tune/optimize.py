"""The gradient loop: optax Adam on the augmented Lagrangian, annealed, checkpointed, resumable.

Iteration ``k = 0 .. iterations`` evaluates ``theta_k`` (one simulation of the training
grid, with its gradient for ``k < iterations``), records a history row, then takes the
optimizer step and the multiplier step. The last row evaluates the final parameters
(no step), so a run costs ``iterations + 1`` simulations of the grid; the random search
gets the same number.

Gradients are forward-mode by default (``jax.jacfwd``: a few tuned parameters against
``4 N steps`` simulated states, so tangents are cheaper than a reverse pass; memory is
one state per tangent, whatever the horizon), or reverse-mode (``jax.grad`` through the
checkpointed chunks of :mod:`jaxacrobot.tune.surrogate`, memory bounded by the chunking).
A non-finite gradient is never applied (``optax.apply_if_finite``) and is counted in the
history; the tests check that none occurs on designs that diverge on most of the grid.

Deterministic: no randomness, so a resumed run reproduces the uninterrupted one exactly.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import time
from pathlib import Path
from typing import Callable, Literal

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxacrobot.spec import FieldError
from jaxacrobot.tune.objective import Problem, al_update, constraint_names, evaluate

__all__ = ["OptimizerSpec", "OptimizeResult", "optimize", "value_and_grad_fn", "select_best", "temperature_at"]

CHECKPOINT_VERSION = 2


@dataclasses.dataclass(frozen=True)
class OptimizerSpec:
    """Settings of the gradient loop.

    Attributes:
        iterations: optimizer steps.
        learning_rate: Adam's initial step (theta units: natural-log weights, radius logit).
        schedule: ``"cosine"`` (to ``final_lr_fraction``), ``"exponential"`` (likewise) or
            ``"constant"``.
        final_lr_fraction: learning rate at the last step relative to the first.
        temperature: ``(start, end)`` of the geometric annealing of the sigmoid temperature
            (margin units: natural log of the V ratio).
        clip_norm: global gradient-norm clip before Adam.
        gradient: ``"forward"`` (jacfwd) or ``"reverse"`` (grad through checkpoints).
        exact_every: also record the exact count every this many iterations (0 = never).
        checkpoint_every: write a checkpoint every this many iterations (0 = never).
        penalty: ``mu`` of the augmented Lagrangian (the problem's, see
            :mod:`jaxacrobot.tune.objective`).
    """

    iterations: int = 40
    learning_rate: float = 0.05
    schedule: Literal["cosine", "exponential", "constant"] = "cosine"
    final_lr_fraction: float = 0.1
    temperature: tuple[float, float] = (2.0, 0.5)
    clip_norm: float = 1.0
    gradient: Literal["forward", "reverse"] = "forward"
    exact_every: int = 0
    checkpoint_every: int = 5
    penalty: float = 20.0

    def __post_init__(self):
        owner = "OptimizerSpec"
        if not (isinstance(self.iterations, int) and self.iterations >= 0):
            raise FieldError(owner, "iterations", f"must be an integer >= 0, got {self.iterations!r}")
        if self.schedule not in ("cosine", "exponential", "constant"):
            raise FieldError(owner, "schedule", f"expected cosine, exponential or constant, got {self.schedule!r}")
        if self.gradient not in ("forward", "reverse"):
            raise FieldError(owner, "gradient", f"expected forward or reverse, got {self.gradient!r}")
        for name in ("learning_rate", "final_lr_fraction", "clip_norm", "penalty"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise FieldError(owner, name, f"must be a finite number > 0, got {v!r}")
        if len(self.temperature) != 2 or not all(math.isfinite(t) and t > 0 for t in self.temperature):
            raise FieldError(owner, "temperature", f"expected [start, end] > 0, got {self.temperature!r}")
        for name in ("exact_every", "checkpoint_every"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 0):
                raise FieldError(owner, name, f"must be an integer >= 0, got {v!r}")

    def learning_rate_schedule(self) -> Callable:
        n = max(1, self.iterations)
        if self.schedule == "cosine":
            return optax.cosine_decay_schedule(self.learning_rate, n, alpha=self.final_lr_fraction)
        if self.schedule == "exponential":
            return optax.exponential_decay(self.learning_rate, n, self.final_lr_fraction)
        return optax.constant_schedule(self.learning_rate)

    def transformation(self) -> optax.GradientTransformation:
        inner = optax.chain(
            optax.clip_by_global_norm(self.clip_norm),
            optax.scale_by_adam(),
            optax.scale_by_learning_rate(self.learning_rate_schedule()),
        )
        return optax.apply_if_finite(inner, max_consecutive_errors=1_000_000)


def temperature_at(spec: OptimizerSpec, k: int) -> float:
    """Geometric annealing from ``temperature[0]`` at k = 0 to ``temperature[1]`` at the end."""
    t0, t1 = spec.temperature
    return t0 * (t1 / t0) ** (k / max(1, spec.iterations))


@functools.lru_cache(maxsize=16)
def value_and_grad_fn(problem: Problem, gradient: str = "forward") -> Callable:
    """Jitted ``(theta, temperature, multipliers) -> (Evaluation, grad)``.

    Cached per problem (problems compare by value), so repeated runs of one problem
    (resume, random search, tests) compile once.
    """
    f = lambda th, t, lam: evaluate(problem, th, t, lam)
    if gradient == "forward":
        def vg(th, t, lam):
            grad, ev = jax.jacfwd(f, has_aux=True)(th, t, lam)
            return ev, grad
    else:
        def vg(th, t, lam):
            (_, ev), grad = jax.value_and_grad(f, has_aux=True)(th, t, lam)
            return ev, grad
    return jax.jit(vg)


@functools.lru_cache(maxsize=16)
def evaluate_fn(problem: Problem) -> Callable:
    """Jitted ``(theta, temperature, multipliers) -> Evaluation`` (no gradient)."""
    return jax.jit(lambda th, t, lam: evaluate(problem, th, t, lam)[1])


def _host(tree):
    return jax.tree_util.tree_map(np.asarray, tree)


@functools.lru_cache(maxsize=16)
def _step_fn(spec: OptimizerSpec) -> Callable:
    """Jitted optimizer step ``(grad, opt_state, theta) -> (theta, opt_state)``."""
    tx = spec.transformation()

    @jax.jit
    def step(grad, opt_state, theta):
        # optax mixes Python floats with int32 step counts: not clean under strict promotion
        with jax.numpy_dtype_promotion("standard"):
            updates, opt_state = tx.update(grad, opt_state, theta)
            return optax.apply_updates(theta, updates), opt_state

    return step


@dataclasses.dataclass
class OptimizeResult:
    """History and outcome of :func:`optimize`.

    Attributes:
        rows: one dict per evaluated iterate (the ``history.csv`` rows).
        finished: all iterations done (False when stopped by ``max_new_iterations``).
        best: index into ``rows`` of the selected iterate (see :func:`select_best`).
        theta_best: its parameters (a tuple in the parametrization's order).
    """

    rows: list
    finished: bool
    best: int | None
    theta_best: tuple | None


def _row(problem, k, t, lr, ev, grad, lam, theta, cnames, elapsed):
    n = problem.runs
    names = problem.parametrization.names
    row = {"iteration": k, "temperature": t, "learning_rate": lr, "loss": float(ev.loss),
           "objective": float(ev.objective), "soft_count": float(ev.soft) * n,
           "hard_count": int(round(float(ev.hard) * n)), "diverged": int(round(float(ev.diverged) * n)),
           "gain_norm": float(ev.gain_norm), "ok": bool(ev.ok)}
    for name, v in zip(names, np.asarray(ev.values)):
        row[f"value_{name}"] = float(v)
    for i, c in enumerate(cnames):
        row[f"g_{c}"] = float(ev.g[i])
        row[f"lambda_{c}"] = float(lam[i])
    if grad is None:
        row["grad_norm"], row["grad_finite"] = "", ""
    else:
        leaves = [np.asarray(v) for v in jax.tree_util.tree_leaves(grad)]
        row["grad_finite"] = bool(all(np.all(np.isfinite(v)) for v in leaves))
        row["grad_norm"] = float(np.sqrt(sum(float(np.sum(v * v)) for v in leaves))) if row["grad_finite"] else ""
    for name, v in zip(names, theta):
        row[f"theta_{name}"] = float(v)
    row["exact_count"] = ""
    row["elapsed_s"] = round(elapsed, 3)
    return row


def select_best(problem: Problem, rows: list) -> int | None:
    """The iterate a run reports, chosen on the surrogate (never on the exact count).

    Feasible rows (synthesis ok, gain bound and robust-stability constraint met) only.
    ``count``: the largest hard surrogate count, ties to the later iterate. ``min_radius``:
    among rows whose hard count reaches the coverage, the smallest radius; if none does, the
    largest count.
    """
    feas = [i for i, r in enumerate(rows)
            if r["ok"] and r.get("g_gain", -1.0) <= 0.0 and r.get("g_robust", -1.0) <= 0.0]
    if not feas:
        return None
    if problem.goal.kind == "minimize":
        need = problem.goal.coverage * problem.runs
        cover = [i for i in feas if rows[i]["hard_count"] >= need - 1e-9]
        if cover:
            return min(cover, key=lambda i: (rows[i][f"value_{problem.goal.variable}"], -i))
    return max(feas, key=lambda i: (rows[i]["hard_count"], i))


def theta_of_row(problem: Problem, row: dict) -> tuple:
    """``theta`` of a history row."""
    return tuple(jnp.asarray(row[f"theta_{n}"], dtype=jnp.float64) for n in problem.parametrization.names)


# ---------------------------------------------------------------- checkpoints (NPZ + JSON)

def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def save_checkpoint(workdir: Path, key: str, k_next: int, theta, opt_state, lam, rows) -> None:
    """``checkpoint.npz`` (arrays) and ``checkpoint.json`` (history, key); JSON last, as the commit."""
    import io

    workdir.mkdir(parents=True, exist_ok=True)
    arrays = {f"theta/{i:04d}": np.asarray(v) for i, v in enumerate(theta)}
    for i, leaf in enumerate(jax.tree_util.tree_leaves(opt_state)):
        arrays[f"opt/{i:04d}"] = np.asarray(leaf)
    arrays["lambda"] = np.asarray(lam)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    _atomic_write(workdir / "checkpoint.npz", buf.getvalue())
    meta = {"version": CHECKPOINT_VERSION, "key": key, "next_iteration": k_next, "rows": rows,
            "theta_size": len(theta), "opt_leaves": len(jax.tree_util.tree_leaves(opt_state))}
    _atomic_write(workdir / "checkpoint.json", (json.dumps(meta) + "\n").encode())


def load_checkpoint(workdir: Path, key: str, theta0, opt_state0, lam0):
    """The saved ``(k_next, theta, opt_state, lam, rows)``, or None if absent or from another run.

    Raises:
        ValueError: a checkpoint of this run whose arrays do not match its structure.
    """
    meta_path, npz_path = workdir / "checkpoint.json", workdir / "checkpoint.npz"
    if not (meta_path.is_file() and npz_path.is_file()):
        return None
    meta = json.loads(meta_path.read_text())
    if meta.get("version") != CHECKPOINT_VERSION or meta.get("key") != key:
        return None
    with np.load(npz_path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    leaves0, treedef = jax.tree_util.tree_flatten(opt_state0)
    if meta["theta_size"] != len(theta0) or meta["opt_leaves"] != len(leaves0):
        raise ValueError(f"{workdir}: checkpoint does not match this run's parameters")
    theta = tuple(jnp.asarray(arrays[f"theta/{i:04d}"]) for i in range(len(theta0)))
    leaves = []
    for i, ref in enumerate(leaves0):
        a = arrays[f"opt/{i:04d}"]
        if a.shape != np.shape(ref):
            raise ValueError(f"{workdir}: checkpoint optimizer leaf {i} has shape {a.shape}, expected {np.shape(ref)}")
        leaves.append(jnp.asarray(a, dtype=jnp.asarray(ref).dtype))
    lam = jnp.asarray(arrays["lambda"])
    if lam.shape != np.shape(lam0):
        raise ValueError(f"{workdir}: checkpoint multipliers have shape {lam.shape}, expected {np.shape(lam0)}")
    return meta["next_iteration"], theta, jax.tree_util.tree_unflatten(treedef, leaves), lam, meta["rows"]


# ---------------------------------------------------------------- the loop

def optimize(
    problem: Problem,
    spec: OptimizerSpec,
    *,
    workdir: str | Path | None = None,
    key: str = "",
    exact: Callable[[dict], int] | None = None,
    progress: Callable[[int, int, dict], None] | None = None,
    max_new_iterations: int | None = None,
    stop: Callable[[int], bool] | None = None,
) -> OptimizeResult:
    """Run (or resume) the gradient loop.

    Args:
        problem: the tuning problem.
        spec: loop settings.
        workdir: folder for checkpoints; a checkpoint there with the same ``key`` is resumed.
        key: identifies the run (e.g. a hash of the resolved config).
        exact: ``exact(theta) -> count`` recorded every ``spec.exact_every`` iterations.
        progress: ``progress(k, total, row)`` after every row.
        max_new_iterations: stop (with a checkpoint) after this many new rows; for tests
            and time-boxed sessions.
        stop: ``stop(k) -> bool`` asked before iteration ``k``; True ends the run there (a
            wall-clock budget): ``finished`` is False and the best of the rows so far is selected.

    Returns:
        :class:`OptimizeResult`.
    """
    par = problem.parametrization
    cnames = constraint_names(problem)
    tx = spec.transformation()
    sched = spec.learning_rate_schedule()
    theta = _host(par.init())
    with jax.numpy_dtype_promotion("standard"):
        opt_state = _host(tx.init(theta))
    lam = np.zeros(len(cnames))
    rows: list = []
    k0 = 0
    wd = None if workdir is None else Path(workdir)
    if wd is not None:
        loaded = load_checkpoint(wd, key, theta, opt_state, lam)
        if loaded is not None:
            k0, theta, opt_state, lam, rows = loaded
            theta, opt_state, lam = _host(theta), _host(opt_state), _host(lam)
    vg = value_and_grad_fn(problem, spec.gradient)
    step = _step_fn(spec)
    ev_only = evaluate_fn(problem)
    n_total = spec.iterations + 1
    new = 0
    stopped = False
    for k in range(k0, n_total):
        if max_new_iterations is not None and new >= max_new_iterations:
            if wd is not None:
                save_checkpoint(wd, key, k, theta, opt_state, lam, rows)
            break
        if stop is not None and stop(k):
            stopped = True
            break
        t0 = time.perf_counter()
        t = temperature_at(spec, k)
        if k < spec.iterations:
            ev, grad = vg(theta, np.asarray(t), lam)
        else:
            ev, grad = ev_only(theta, np.asarray(t), lam), None
        with jax.numpy_dtype_promotion("standard"):
            lr = float(sched(k))
        row = _row(problem, k, t, lr, ev, grad, lam, theta, cnames, 0.0)
        if exact is not None and spec.exact_every and (k % spec.exact_every == 0 or k == spec.iterations):
            row["exact_count"] = int(exact(theta))
        if k < spec.iterations:
            theta, opt_state = step(grad, opt_state, theta)
            lam = al_update(lam, ev.g, problem.penalty)
            # host copies: jit outputs are committed to a device, fresh inputs are not, and
            # the two hit different compile-cache entries (a recompile on iteration 1)
            theta, opt_state, lam = _host(theta), _host(opt_state), _host(lam)
        row["elapsed_s"] = round(time.perf_counter() - t0, 3)
        rows.append(row)
        new += 1
        if progress is not None:
            progress(k + 1, n_total, row)
        last = k + 1 == n_total
        if wd is not None and (last or (spec.checkpoint_every and (k + 1) % spec.checkpoint_every == 0)):
            save_checkpoint(wd, key, k + 1, theta, opt_state, lam, rows)
    finished = len(rows) == n_total
    best = select_best(problem, rows) if (finished or stopped) and rows else None
    return OptimizeResult(rows, finished, best, None if best is None else theta_of_row(problem, rows[best]))
