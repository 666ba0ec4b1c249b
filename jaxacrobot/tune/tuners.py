"""Tuners at equal cost: every method gets the same wall-clock budget (docs/tune.md, "Tuners").

A run of a method is :func:`run_method`: it starts a :class:`Budget` clock, searches, and
reports one design, chosen by what the method paid for within the budget (exact counts of the
training grid, or the gradient loop's surrogate), never by the final recount a benchmark does
afterwards. Methods:

* ``gradient``: the package's Adam loop on the soft count (:func:`~jaxacrobot.tune.optimize`,
  the config's ``[optimizer]``), stopped when the next iteration would overrun the budget;
  the iterate is selected on the surrogate (:func:`~jaxacrobot.tune.optimize.select_best`).
* ``random``: uniform draws in the variables' box (:meth:`Parametrization.bounds`), feasible
  ones counted exactly in populations of :data:`POPULATION` (:func:`exact_counts`).
* ``cmaes``: CMA-ES (the ``cma`` package, its standard settings: default population, bounds
  handled by its boundary transformation) on the box scaled to the unit cube, started at the
  start design with ``sigma0 = 0.25``, each generation counted in one population; restarted
  (same settings, a random point of the box) when its own stopping rules fire.
* ``nelder_mead``: scipy's bounded Nelder-Mead on the same cube from the start, initial simplex
  ``0.25`` along every axis (CMA-ES's ``sigma0``), one exact count per new vertex; when it
  converges it restarts from the best point with half the simplex (random axis signs), and from
  a seeded random point once the simplex is below 1e-3.
* ``recommended``: for a count goal (not an H-infinity design, whose every evaluation pays a
  synthesis) it first counts the start exactly: the baseline, and the cost ``t`` of an exact
  count. Where the global phase would fit fewer than :data:`SCREEN_GENERATIONS` exact CMA-ES
  generations (``GLOBAL_FRACTION * budget < SCREEN_GENERATIONS * popsize * t``) and a
  surrogate evaluation of the start costs at most :data:`SCREEN_COST` of ``t``, it **screens**
  (:func:`_screened`): the time of :data:`VERIFY` exact counts is kept; CMA-ES (standard settings,
  as ``cmaes``) on the surrogate's hard count (:func:`surrogate_scores`) for half the rest (each
  population realized first: an infeasible candidate scores as its exact count would, with no
  surrogate simulation, :meth:`_Run.screen`); line searches on the surrogate from its best design
  along the normalized ascent, projected off the active constraints
  (:func:`~jaxacrobot.tune.refine.constrained_direction`; steps ``sigma / 8 .. 2 sigma``, ``sigma``
  CMA-ES's step size where it stopped); then the surrogate's best designs counted exactly, best
  first, while the budget allows. Otherwise: global phase, then gradient refinement. CMA-ES (as
  ``cmaes``) for :data:`GLOBAL_FRACTION` of the budget; then, from the best :data:`STARTS` distinct
  designs, line searches along the per-initial-condition normalized ascent direction of the soft
  count (:func:`~jaxacrobot.tune.refine.normalized_ascent`, projected off the active constraints,
  temperature annealed 1 -> 0.25 over the phase; under ``goal.kind = "minimize"`` plus a unit step
  down the minimized variable, :func:`goal_direction`), geometric step lengths :data:`STEPS` of the
  unit box, the starts' steps together
  counted exactly in one population of CMA-ES's size (so no new program compiles); a start moves to
  its best candidate if it improves (its step scale doubles when the longest step won), else
  its step scale halves. The design reported is the best exact training count of the whole
  run. The margin Jacobian's program compiles in the background during the global phase
  (from its second generation on).
* ``recommended_no_gradient``: the ablation: the same run with every ascent direction replaced
  by a random unit direction (no gradient computed or compiled), screening included.

Under ``goal.kind = "certified"`` (:mod:`jaxacrobot.tune.certified`) the exact score is the
certified share of the box (one proof per feasible candidate), and three methods differ:
``gradient`` is Adam on the band surrogate (:func:`_band_ascent`, chosen on the surrogate);
``recommended`` runs that ascent for at most :data:`BAND_FRACTION` of the budget, certifies
its best iterate and runs CMA-ES on exact scores from there; its ablation replaces the ascent by
the surrogate at uniform draws (:func:`_band_draws`).

Honest accounting: each run's ``wall_s`` includes every compilation (``compile_s`` reports
their share: JAX's trace, lowering and XLA compile events), every synthesis of an infeasible
candidate, every gradient and every exact count used to choose. A method starts an evaluation
only while the elapsed time plus the last evaluation of the same kind fits the budget, and a
population is counted in parts that each fit (:meth:`_Run.count`), so a run ends within about
one evaluation (one candidate's exact count) of it. ``simulations`` counts closed-loop simulations of the
training grid (surrogate evaluations, with or without gradient, and exact counts of feasible
candidates).

The exact score a method maximizes: the count of the training grid (``goal.kind = "count"``);
the proven set's share of the box (``"certified"``);
for ``goal.kind = "minimize"`` ``1 + (hi - v) / (hi - lo)`` for a design that covers the
coverage (the smaller the variable the better) and ``count / needed`` for one that does not.
An infeasible candidate scores ``-(1 + excess)`` (the gain bound's relative excess plus the
robust-stability constraint's ``g``; the largest violation of a failed candidate check
(:mod:`jaxacrobot.tune.validation`, at most 8); 9 for a failed synthesis or a candidate without
a set point; :func:`~jaxacrobot.tune.verify.constraint_excess`), below every feasible one.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import functools
import math
import threading
import time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxacrobot.distributed import process_count
from jaxacrobot.roa.grid import GridSpec
from jaxacrobot.roa.population import _ran as _population_ran
from jaxacrobot.roa.sweep import _ran as _sweep_ran
from jaxacrobot.roa.sweep import DEFAULT_DT, Criteria
from jaxacrobot.tune.certified import certified_scores, surrogate_fn
from jaxacrobot.tune.objective import Problem, constraint_names, evaluate
from jaxacrobot.tune.optimize import OptimizerSpec, optimize, theta_of_row
from jaxacrobot.tune.refine import constrained_direction, evaluate_jacobian, margin_jacobian_fn, normalized_ascent
from jaxacrobot.tune.verify import ExactCounts, constraint_excess, exact_counts, feasible_mask, realize_batch

__all__ = ["METHODS", "STOCHASTIC", "ExactSetting", "Budget", "TunerResult", "run_method", "exact_scores",
           "infeasible_scores",
           "POPULATION", "GLOBAL_FRACTION", "STARTS", "STEPS", "SCREEN_GENERATIONS", "SCREEN_COST", "VERIFY",
           "compile_seconds", "cold_start", "goal_direction", "popsize", "surrogate_scores", "BAND_FRACTION"]

METHODS = ("recommended", "gradient", "random", "cmaes", "nelder_mead", "recommended_no_gradient")
#: methods that draw random numbers (run with several seeds)
STOCHASTIC = frozenset({"recommended", "random", "cmaes", "nelder_mead", "recommended_no_gradient"})
#: random search: candidates counted per population
POPULATION = 8
#: recommended: the share of the budget the global phase gets
GLOBAL_FRACTION = 0.5
#: recommended: designs refined from the global phase
STARTS = 2
#: recommended: the shortest and longest step of a line search (geometric), in units of the box,
#: scaled by each start's step scale
STEPS = (0.004, 0.08)
_TEMPERATURE = (1.0, 0.25)
#: recommended: screen on the surrogate when the global phase fits fewer exact CMA-ES generations
SCREEN_GENERATIONS = 3
#: recommended: ... and a surrogate evaluation costs at most this share of an exact count
SCREEN_COST = 0.25
#: recommended, screening: exact counts kept for the verification of the surrogate's best
VERIFY = 3


# ---------------------------------------------------------------- compile-time accounting

_COMPILE_EVENTS = ("/jax/core/compile/jaxpr_trace_duration", "/jax/core/compile/jaxpr_to_mlir_module_duration",
                   "/jax/core/compile/backend_compile_duration")
_intervals: list = []  # (start, end) perf_counter times of JAX's trace, lowering and compile events
_compile_lock = threading.Lock()
_listening = [False]


def _on_event(event: str, duration: float, **_kw) -> None:
    if event in _COMPILE_EVENTS:
        end = time.perf_counter()
        with _compile_lock:
            _intervals.append((end - duration, end))


def _listen() -> None:
    if not _listening[0]:
        jax.monitoring.register_event_duration_secs_listener(_on_event)
        _listening[0] = True


def compile_seconds(t0: float, t1: float) -> float:
    """Wall-clock time in ``[t0, t1]`` during which JAX traced, lowered or compiled something
    (the union of the events' intervals: nested and concurrent events count once)."""
    with _compile_lock:
        spans = sorted((max(a, t0), min(b, t1)) for a, b in _intervals if b > t0 and a < t1)
    total, end = 0.0, -math.inf
    for a, b in spans:
        if b <= end:
            continue
        total += b - max(a, end)
        end = b
    return total


def _agree(value: float) -> float:
    """``value`` as process 0 has it. Under ``jax.distributed`` every process runs the same
    method and exchanges results in every count, so each decision that rests on a clock (a
    budget's stop, the global phase's end) must come out alike everywhere."""
    if process_count() == 1:
        return value
    from jax.experimental import multihost_utils

    return float(multihost_utils.broadcast_one_to_all(np.float64(value)))


class Budget:
    """A run's wall-clock budget and what it paid for.

    Attributes:
        seconds: the budget (s).
        counts: ``{"surrogate_simulations", "gradient_evaluations", "exact_simulations",
            "certificates", "candidates", "infeasible"}`` (``certificates``: the proofs of
            ``goal.kind = "certified"``'s exact scores, one per feasible candidate).
    """

    def __init__(self, seconds: float):
        if not (isinstance(seconds, (int, float)) and math.isfinite(seconds) and seconds > 0):
            raise ValueError(f"budget_s: must be a finite number > 0, got {seconds!r}")
        _listen()
        self.seconds = float(seconds)
        self.t0 = time.perf_counter()
        self._last: dict = {}
        self.counts = {"surrogate_simulations": 0, "gradient_evaluations": 0, "exact_simulations": 0,
                       "certificates": 0, "candidates": 0, "infeasible": 0}

    def elapsed(self) -> float:
        """Seconds since the run started (process 0's clock when several processes run it)."""
        return float(_agree(time.perf_counter() - self.t0))

    def fits(self, seconds: float, until: float | None = None) -> bool:
        """Whether ``seconds`` more fit the budget, or end by ``until`` seconds of it (process 0
        decides for every process)."""
        end = self.seconds if until is None else min(self.seconds, until)
        return bool(_agree(float(time.perf_counter() - self.t0 + seconds <= end)))

    def room(self, seconds_each: float) -> int:
        """How many evaluations of ``seconds_each`` seconds fit the rest of the budget (process 0
        decides for every process)."""
        left = self.seconds - (time.perf_counter() - self.t0)
        return int(_agree(float(max(0, math.floor(left / max(seconds_each, 1e-9))))))

    def last(self, kind) -> float:
        """The last evaluation of ``kind``'s time less its compilation (s; 0 before the first)."""
        return self._last.get(kind, 0.0)

    def allows(self, kind) -> bool:
        """Whether an evaluation of ``kind`` fits: the elapsed time plus the last one of that kind,
        less its compilation (the first of a kind may start at any time before the end)."""
        return self.fits(self.last(kind))

    def spent(self, kind, t_start: float) -> None:
        """Record an evaluation of ``kind`` that started at ``t_start`` (``time.perf_counter``)."""
        t1 = time.perf_counter()
        self._last[kind] = max(0.0, t1 - t_start - compile_seconds(t_start, t1))

    @property
    def compile_s(self) -> float:
        return compile_seconds(self.t0, time.perf_counter())


@dataclasses.dataclass(frozen=True)
class ExactSetting:
    """How a method counts exactly: the training grid, the criteria and the sweep's step.

    Attributes:
        grid: the training grid (offsets from each candidate's set point).
        criteria: the paper's criteria.
        dt: RK4 step of the sweep (s).
        early_retirement: per-candidate certificates (identical maps, faster).
        devices: devices to shard over (None = all).
    """

    grid: GridSpec
    criteria: Criteria = Criteria()
    dt: float = DEFAULT_DT
    early_retirement: bool = True
    devices: int | None = None


@dataclasses.dataclass
class TunerResult:
    """One run of one method.

    Attributes:
        method, seed, budget_s: what ran.
        theta: the reported design's ``theta`` (None if no feasible design was found).
        chosen_by: ``"exact training count"`` or ``"surrogate hard count"``.
        score: the score it was chosen by (the exact score, or the surrogate's hard count).
        wall_s: the run's wall-clock time, compilations included.
        compile_s: the share of ``wall_s`` spent tracing, lowering and compiling.
        simulations: closed-loop simulations of the training grid (surrogate + exact).
        counts: :attr:`Budget.counts`.
        trace: ``[elapsed_s, best score so far]`` after every evaluation.
        info: method details (e.g. the recommended tuner's phases).
    """

    method: str
    seed: int
    budget_s: float
    theta: tuple | None
    chosen_by: str
    score: float | None
    wall_s: float
    compile_s: float
    simulations: int
    counts: dict
    trace: list
    info: dict


def infeasible_scores(problem: Problem, ok, gain_norm, robust, violation) -> np.ndarray:
    """(D,) the score of each candidate were it infeasible, ``-(1 + excess)``
    (:func:`~jaxacrobot.tune.verify.constraint_excess`): below every feasible score."""
    return -(1.0 + constraint_excess(problem, ok, gain_norm, robust, violation))


def exact_scores(problem: Problem, res) -> np.ndarray:
    """(D,) the exact score of each candidate (larger is better; see the module docstring) from
    its :class:`~jaxacrobot.tune.verify.ExactCounts`, or for ``goal.kind = "certified"`` its
    :class:`~jaxacrobot.tune.certified.CertifiedScores`."""
    robust = res.robust if res.robust is not None else np.full(res.ok.shape, np.nan)
    infeasible = infeasible_scores(problem, res.ok, res.gain_norm, robust, res.violation)
    if problem.goal.kind == "certified":
        score = np.nan_to_num(res.fraction)
    elif problem.goal.kind == "minimize":
        par = problem.parametrization
        i = par.index(problem.goal.variable)
        var = par.variables[i]
        need = problem.goal.coverage * res.total
        v = res.values[:, i]
        score = np.where(res.count >= need - 1e-9, 1.0 + (var.hi - v) / (var.hi - var.lo), res.count / need)
    else:
        score = res.count.astype(float)
    return np.where(res.feasible, score, infeasible)


class _Run:
    """State shared by the methods: the problem, the budget, the log of exact evaluations."""

    def __init__(self, problem: Problem, exact: ExactSetting, budget: Budget):
        self.problem, self.exact, self.budget = problem, exact, budget
        box = np.asarray(problem.parametrization.bounds(), dtype=float)
        self.lo, self.width = box[:, 0], box[:, 1] - box[:, 0]
        self.best_theta, self.best_score = None, -math.inf
        self.trace: list = []
        self.seen: dict = {}
        self.screened: dict = {}  # theta -> surrogate score (the screening refinement)
        self._per_candidate = None  # seconds an exact count costs per feasible candidate (the last part's)

    def theta_of(self, u) -> np.ndarray:
        return self.lo + np.clip(np.asarray(u, dtype=float), 0.0, 1.0) * self.width

    def u_of(self, theta) -> np.ndarray:
        return (np.asarray(theta, dtype=float) - self.lo) / self.width

    def count(self, thetas, drawn: bool = False) -> np.ndarray | None:
        """Exact scores of a population, or None when it does not fit the budget whole (``drawn``:
        the candidates were counted as drawn already).

        A population is counted in parts that each fit the budget: before the run knows what an
        exact count costs, one candidate alone (the first evaluation may start at any time before
        the end); after it, as many as the rest of the budget holds at the last part's cost per
        feasible candidate (infeasible candidates cost no simulation and join any part). When
        the budget ends inside a population, the part counted is recorded (its best can be the
        reported design) and None is returned.
        """
        thetas = np.atleast_2d(np.asarray(thetas, dtype=float))
        n = thetas.shape[0]
        t_start = time.perf_counter()
        todo = np.ones(n, dtype=bool)
        feasible = None  # known after the first part of an exact count (it realizes the whole population)
        scores = np.full(n, np.nan)
        while todo.any():
            pick = self._part(todo, feasible)
            if pick is None:
                break
            t0 = time.perf_counter()
            got, feasible_all, paid_rows = self._score(thetas, pick, drawn)
            t1 = time.perf_counter()
            if paid_rows:
                self._per_candidate = max(1e-6, t1 - t0 - compile_seconds(t0, t1)) / paid_rows
            feasible = feasible_all if feasible_all is not None else feasible
            scores[pick] = got
            todo &= ~pick
            for th, sc in zip(thetas[pick], got):
                self.seen[tuple(np.round(th, 12))] = float(sc)
                if sc > self.best_score:
                    self.best_score, self.best_theta = float(sc), th.copy()
            self.trace.append([round(self.budget.elapsed(), 3), self.best_score])
        if todo.all():
            return None
        self.budget.spent(("exact", n), t_start)
        return None if todo.any() else scores

    def _part(self, todo: np.ndarray, feasible: np.ndarray | None) -> np.ndarray | None:
        """The next part of a population to count (a (D,) mask), or None when none fits."""
        if not self.budget.fits(0.0):
            return None
        idx = np.flatnonzero(todo)
        if feasible is None:
            free, paid = idx[:0], idx
        else:
            free, paid = idx[~feasible[idx]], idx[feasible[idx]]
        k = 1 if self._per_candidate is None else self.budget.room(self._per_candidate)
        chosen = np.concatenate([free, paid[:k]])
        if not len(chosen):
            return None
        mask = np.zeros(len(todo), dtype=bool)
        mask[chosen] = True
        return mask

    def _score(self, thetas: np.ndarray, pick: np.ndarray, drawn: bool) -> tuple:
        """``(scores of the picked rows, feasibility of every row or None, feasible rows counted)``
        of one part; its costs go to the budget's counts."""
        c = self.budget.counts
        if self.problem.goal.kind == "certified":
            res = certified_scores(self.problem, thetas[pick], self.exact.dt, self.exact.criteria.tolerance_deg)
            feasible_picked, feasible_all, paid = res.feasible, None, "certificates"
            got = exact_scores(self.problem, res)
        else:
            res = exact_counts(self.problem, thetas, self.exact.grid, self.exact.criteria, self.exact.dt,
                               early_retirement=self.exact.early_retirement, devices=self.exact.devices,
                               counted=pick)
            feasible_picked, feasible_all, paid = res.feasible[pick], res.feasible, "exact_simulations"
            got = exact_scores(self.problem, res)[pick]
        c["candidates"] += 0 if drawn else len(got)
        c["infeasible"] += int((~feasible_picked).sum())
        c[paid] += int(feasible_picked.sum())
        return got, feasible_all, int(feasible_picked.sum())

    def screen(self, thetas, until: float) -> np.ndarray | None:
        """Surrogate scores of a population (:func:`surrogate_scores`), or None when the next
        evaluation would end after ``until`` seconds of the budget.

        The population is realized first (one compiled batch, no simulation): an infeasible
        candidate scores as its exact count would (:func:`exact_scores`, below every feasible
        one) without a surrogate simulation; the feasible ones are simulated one at a time.
        """
        thetas = np.atleast_2d(np.asarray(thetas, dtype=float))
        n = thetas.shape[0]
        if not self.budget.fits(self.budget.last(("realize", n)), until):
            return None
        t0 = time.perf_counter()
        rb = realize_batch(self.problem, thetas)
        self.budget.spent(("realize", n), t0)
        keep = feasible_mask(self.problem, rb.ok, rb.gain_norm, rb.robust)
        out = infeasible_scores(self.problem, rb.ok, rb.gain_norm, rb.robust, rb.violation)
        c = self.budget.counts
        c["candidates"] += n
        c["infeasible"] += int((~keep).sum())
        fn = _surrogate_score_fn(self.problem)
        for i in range(n):
            if keep[i]:
                if not self.budget.fits(self.budget.last("surrogate"), until):
                    return None
                t0 = time.perf_counter()
                out[i] = float(surrogate_scores(self.problem, *fn(thetas[i]))[()])
                self.budget.spent("surrogate", t0)
                c["surrogate_simulations"] += 1
            self.screened[tuple(np.round(thetas[i], 12))] = float(out[i])
        return out


def popsize(d: int) -> int:
    """CMA-ES's default population for ``d`` variables, ``4 + floor(3 ln d)``."""
    return 4 + int(3.0 * math.log(d))


@functools.lru_cache(maxsize=16)
def _surrogate_score_fn(problem: Problem) -> Callable:
    """Jitted ``theta (d,) -> (hard count, g, ok)`` of the problem's surrogate (every set point's
    training grid on the smooth-saturated plant; ``g`` the constraints, ``<= 0`` feasible)."""
    par = problem.parametrization
    zero = jnp.zeros((len(constraint_names(problem)),), dtype=jnp.float64)

    def f(th):
        _, ev = evaluate(problem, tuple(th[i] for i in range(len(par.variables))), jnp.asarray(1.0, jnp.float64),
                         zero)
        return ev.hard * problem.runs, ev.g, ev.ok

    return jax.jit(f)


def surrogate_scores(problem: Problem, hard, g, ok) -> np.ndarray:
    """The surrogate's score of candidates (larger is better): the hard count of the surrogate
    (margin > 0) where every constraint holds, else ``-(1 + sum of the violations)``, below every
    feasible one (``-9`` for a failed synthesis or a non-finite value), as :func:`exact_scores`."""
    hard, g, ok = np.asarray(hard, dtype=float), np.asarray(g, dtype=float), np.asarray(ok, dtype=bool)
    excess = np.sum(np.maximum(0.0, g), axis=-1) if g.shape[-1:] != (0,) else np.zeros(hard.shape)
    bad = ~ok | ~np.isfinite(hard) | ~np.all(np.isfinite(g), axis=-1)
    return np.where(bad, -9.0, np.where(excess > 0, -(1.0 + np.minimum(excess, 7.0)), hard))


def _feasible_draws(run: _Run, rng: np.random.Generator, n: int) -> np.ndarray | None:
    """``n`` uniform draws in the box that meet the constraint (their syntheses count against
    the budget); every draw for an H-infinity design (a synthesis costs what a count does)."""
    problem = run.problem
    d = len(run.lo)
    if problem.hinf:
        return run.theta_of(rng.uniform(size=(n, d)))
    out = []
    for _ in range(200):
        if not run.budget.allows(("synthesis", n)):
            return None
        t0 = time.perf_counter()
        th = run.theta_of(rng.uniform(size=(n, d)))
        rb = realize_batch(problem, th)
        run.budget.spent(("synthesis", n), t0)
        keep = feasible_mask(problem, rb.ok, rb.gain_norm, rb.robust)
        run.budget.counts["candidates"] += n
        run.budget.counts["infeasible"] += int((~keep).sum())
        out += list(th[keep])
        if len(out) >= n:
            return np.asarray(out[:n])
    return None


def _random(run: _Run, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    batches = 0
    while run.budget.allows(("exact", POPULATION)):
        th = _feasible_draws(run, rng, POPULATION)
        if th is None:
            break
        if run.count(th, drawn=True) is None:
            break
        batches += 1
    return {"populations": batches, "population": POPULATION}


def _cma(run: _Run, seed: int, until: float, x0=None, after_first: Callable[[], None] | None = None,
         score: Callable | None = None) -> dict:
    """CMA-ES on the unit cube until ``until`` seconds of the budget; restarts on its own stops.
    ``after_first()`` is called once the first generation is counted. ``score(thetas)``: the
    generation's scores, or None to stop (default: exact counts, :meth:`_Run.count`)."""
    score = run.count if score is None else score
    try:
        import cma
    except ImportError:  # an optional dependency (the ``bench`` extra)
        raise ValueError("method: cmaes needs the cma package (pip install jaxacrobot[bench])") from None
    rng = np.random.default_rng(seed)
    start = run.u_of(run.problem.parametrization.init()) if x0 is None else np.asarray(x0)
    gens, restarts = 0, 0
    while True:
        es = cma.CMAEvolutionStrategy(np.clip(start, 0.0, 1.0), 0.25,
                                      {"bounds": [0.0, 1.0], "seed": int(rng.integers(1, 2**31 - 1)), "verbose": -9})
        while not es.stop():
            if gens and run.budget.elapsed() >= until:  # the first generation always runs (budget allowing)
                return {"generations": gens, "restarts": restarts, "popsize": es.popsize, "sigma": float(es.sigma)}
            X = es.ask()
            scores = score(run.theta_of(np.asarray(X)))
            if scores is None:
                return {"generations": gens, "restarts": restarts, "popsize": es.popsize, "sigma": float(es.sigma)}
            es.tell(X, [-float(s) for s in scores])
            gens += 1
            if gens == 1 and after_first is not None:
                after_first()
        restarts += 1
        start = rng.uniform(size=len(run.lo))


class _Spent(Exception):
    pass


def _nelder_mead(run: _Run, seed: int) -> dict:
    import scipy.optimize

    d = len(run.lo)
    rng = np.random.default_rng(seed)
    x0 = run.u_of(run.problem.parametrization.init())
    size, restarts, evals = 0.25, 0, 0

    def f(u):
        nonlocal evals
        key = tuple(np.round(run.theta_of(u), 12))
        if key in run.seen:  # a vertex counted already costs nothing
            return -run.seen[key]
        scores = run.count(run.theta_of(u)[None])
        if scores is None:
            raise _Spent
        evals += 1
        return -float(scores[0])

    while run.budget.allows(("exact", 1)):
        # axis steps of the simplex, pointing inside the cube (random signs on a restart)
        sign = np.ones(d) if restarts == 0 else rng.choice([-1.0, 1.0], size=d)
        sign = np.where(x0 + sign * size <= 1.0, sign, -1.0)
        sign = np.where(x0 + sign * size >= 0.0, sign, 1.0)
        simplex = np.vstack([x0, x0 + size * np.diag(sign)])
        try:
            scipy.optimize.minimize(f, x0, method="Nelder-Mead", bounds=[(0.0, 1.0)] * d,
                                    options={"initial_simplex": simplex, "xatol": 1e-3, "fatol": 0.5})
        except _Spent:
            break
        restarts += 1
        # restart from the best point with half the simplex; from a random point once it is tiny
        size /= 2.0
        if size < 1e-3 or run.best_theta is None:
            size, x0 = 0.25, rng.uniform(size=d)
        else:
            x0 = run.u_of(run.best_theta)
    return {"restarts": restarts, "evaluations": evals}


def _gradient(run: _Run, spec: OptimizerSpec) -> tuple:
    problem = run.problem
    spec = dataclasses.replace(spec, exact_every=0, checkpoint_every=0)
    last = [0.0]

    def stop(_k):
        return not run.budget.fits(last[0])

    def progress(_k, _n, row):
        t1 = time.perf_counter()  # the iteration's time without its compilation
        t_it = float(row["elapsed_s"])
        last[0] = max(0.0, t_it - compile_seconds(t1 - t_it, t1))
        run.budget.counts["surrogate_simulations"] += 1
        run.budget.counts["gradient_evaluations"] += int(row.get("grad_finite", "") != "")
        run.trace.append([round(run.budget.elapsed(), 3), row["hard_count"]])

    res = optimize(problem, spec, progress=progress, stop=stop)
    theta = None if res.best is None else tuple(float(v) for v in theta_of_row(problem, res.rows[res.best]))
    score = None if res.best is None else float(res.rows[res.best]["hard_count"])
    return theta, score, {"iterations": len(res.rows), "configured_iterations": spec.iterations + 1,
                          "finished": res.finished}


def _recommended(run: _Run, seed: int, gradient: bool) -> dict:
    problem = run.problem
    d = len(run.lo)
    rng = np.random.default_rng(seed + 7919)
    compiling = []

    def compile_jacobian():  # in the background, while the global phase counts
        if problem in _jacobians:
            compiling.append(_jacobians[problem])
            return
        fn = margin_jacobian_fn(problem)
        pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="jaxacrobot-jacobian")
        th0 = np.asarray(problem.parametrization.init(), dtype=np.float64)
        fut = pool.submit(lambda: fn.lower(th0).compile())
        pool.shutdown(wait=False)
        _jacobians[problem] = fut
        compiling.append(fut)

    pop = popsize(d)
    info = {}
    if problem.goal.kind == "count" and not problem.hinf:
        # the start's exact count: the baseline, and what an exact count costs here
        th0 = np.asarray(problem.parametrization.init(), dtype=np.float64)
        if run.count(th0[None]) is not None:
            t_exact = run.budget.last(("exact", 1))
            info["start"] = {"score": run.best_score, "exact_s": round(t_exact, 3)}
            if GLOBAL_FRACTION * run.budget.seconds < SCREEN_GENERATIONS * pop * t_exact:
                # too few exact generations fit the global phase: screen on the surrogate
                # where it is much cheaper than an exact count
                if gradient:
                    compile_jacobian()
                if run.screen(th0[None], run.budget.seconds) is not None:
                    t_sur = run.budget.last("surrogate")
                    info["start"]["surrogate_s"] = round(t_sur, 3)
                    if t_sur <= SCREEN_COST * t_exact:
                        return {**info, **_screened(run, rng, t_exact, compiling[0] if gradient else None)}
    info["global"] = _cma(run, seed, GLOBAL_FRACTION * run.budget.seconds,
                          after_first=compile_jacobian if gradient and not compiling else None)
    info["global"]["best_score"] = run.best_score
    info["global"]["elapsed_s"] = round(run.budget.elapsed(), 3)
    if gradient and not compiling:  # the global phase ended within its first generation
        compile_jacobian()
    jac = compiling[0].result() if gradient else None
    # the refinement starts: the best distinct designs counted so far
    ranked = sorted(((s, k) for k, s in run.seen.items() if math.isfinite(s)), reverse=True)
    starts = []
    for s, k in ranked:
        if s < 0:
            break
        if all(np.max(np.abs(run.u_of(k) - run.u_of(t))) > 1e-6 for t, _ in starts):
            starts.append((np.asarray(k), s))
        if len(starts) == STARTS:
            break
    scale = [1.0] * len(starts)
    t_phase = run.budget.elapsed()
    iterations, moves = 0, 0
    while starts:
        frac = min(1.0, (run.budget.elapsed() - t_phase) / max(1e-9, run.budget.seconds - t_phase))
        T = _TEMPERATURE[0] * (_TEMPERATURE[1] / _TEMPERATURE[0]) ** frac
        dirs = []
        for th, _ in starts:
            if gradient:
                if not run.budget.allows("gradient"):
                    return {**info, "refine": {"iterations": iterations, "moves": moves, "starts": len(starts)}}
                t0 = time.perf_counter()
                mj = evaluate_jacobian(problem, th, jac)
                run.budget.spent("gradient", t0)
                run.budget.counts["surrogate_simulations"] += 1
                run.budget.counts["gradient_evaluations"] += 1
                u_dir = constrained_direction(goal_direction(problem, normalized_ascent(mj, T, run.width)[0]), mj,
                                              run.width)
            else:
                v = rng.standard_normal(d)
                u_dir = v / np.linalg.norm(v)
            dirs.append(u_dir)
        # the line searches fill one population of CMA-ES's size (the programs compiled already)
        sizes = [len(a) for a in np.array_split(np.arange(pop), len(starts))]
        blocks = [run.theta_of(run.u_of(th) + np.geomspace(*STEPS, n)[:, None] * sc * dv[None, :])
                  for (th, _), sc, dv, n in zip(starts, scale, dirs, sizes)]
        cands = np.concatenate(blocks)
        scores = run.count(cands)
        if scores is None:
            break
        iterations += 1
        at = 0
        for j, n in enumerate(sizes):
            starts[j], scale[j], moved = _line_outcome(starts[j], scale[j], cands[at:at + n], scores[at:at + n])
            moves += moved
            at += n
    return {**info, "refine": {"iterations": iterations, "moves": moves, "starts": len(starts),
                               "gradient": gradient}}


def _line_outcome(start: tuple, scale: float, cands: np.ndarray, scores: np.ndarray) -> tuple:
    """A line search's outcome, ``(start, scale, moved)``: its best candidate, where it beats the
    start ``(theta, score)`` (the step scale doubles, to at most 8, when the longest step won), else
    the start with half the scale (at least 1/16)."""
    b = int(np.argmax(scores))
    if scores[b] > start[1]:
        return (cands[b], float(scores[b])), (min(8.0, scale * 2.0) if b == len(scores) - 1 else scale), True
    return start, max(1.0 / 16.0, scale / 2.0), False


def _screened(run: _Run, rng: np.random.Generator, t_exact: float, jac_future) -> dict:
    """The recommended tuner where exact counts are dear, with the time of :data:`VERIFY` exact
    counts kept: CMA-ES on the surrogate for half of the rest, line searches on the surrogate from
    its best design (along the normalized ascent, or random directions without ``jac_future``:
    the ablation), then exact counts of the surrogate's best designs, best first."""
    problem = run.problem
    d = len(run.lo)
    n = popsize(d)
    until = run.budget.seconds - VERIFY * t_exact
    t_global = run.budget.elapsed() + GLOBAL_FRACTION * max(0.0, until - run.budget.elapsed())
    glob = _cma(run, int(rng.integers(2**31 - 1)), t_global, score=lambda th: run.screen(th, until))
    k, s0 = max(run.screened.items(), key=lambda kv: kv[1])
    start = (np.asarray(k), s0)
    jac = None if jac_future is None else jac_future.result()
    # the line's steps span CMA-ES's step size where the global phase ended
    sigma = glob.get("sigma", 0.25)
    steps = np.geomspace(sigma / 8.0, 2.0 * sigma, n)
    scale, iterations, moves = 1.0, 0, 0
    t_phase = run.budget.elapsed()
    while run.budget.fits(0.0, until):
        frac = min(1.0, (run.budget.elapsed() - t_phase) / max(1e-9, until - t_phase))
        T = _TEMPERATURE[0] * (_TEMPERATURE[1] / _TEMPERATURE[0]) ** frac
        line_s = n * run.budget.last("surrogate")  # the line search after the direction
        if jac is not None:
            if not run.budget.fits(run.budget.last("gradient") + line_s, until):
                break
            t0 = time.perf_counter()
            mj = evaluate_jacobian(problem, start[0], jac)
            run.budget.spent("gradient", t0)
            run.budget.counts["surrogate_simulations"] += 1
            run.budget.counts["gradient_evaluations"] += 1
            u_dir = constrained_direction(normalized_ascent(mj, T, run.width)[0], mj, run.width)
        else:
            v = rng.standard_normal(d)
            u_dir = v / np.linalg.norm(v)
        cands = run.theta_of(run.u_of(start[0]) + steps[:, None] * scale * u_dir[None, :])
        scores = run.screen(cands, until)
        if scores is None:
            break
        iterations += 1
        start, scale, moved = _line_outcome(start, scale, cands, scores)
        moves += moved
    # the surrogate's best designs, counted exactly one at a time while the budget allows
    ranked = sorted(((sc, k) for k, sc in run.screened.items() if sc >= 0 and k not in run.seen), reverse=True)
    verified = 0
    for _, k in ranked:
        if run.count(np.asarray(k)[None]) is None:
            break
        verified += 1
    return {"screen": {"global": glob, "iterations": iterations, "moves": moves, "screened": len(run.screened),
                       "screened_infeasible": sum(sc < 0 for sc in run.screened.values()),
                       "verified": verified, "best_surrogate": start[1], "gradient": jac is not None,
                       "search_until_s": round(until, 3)}}


def _band_ascent(run: _Run, spec: OptimizerSpec, until: float) -> dict:
    """``goal.kind = "certified"``: Adam (``spec.learning_rate``, constant) on the band surrogate's
    penalized loss (:func:`~jaxacrobot.tune.certified.surrogate_fn`) from the start, at most
    ``spec.iterations`` steps, until ``until`` seconds of the budget; ``theta`` stays in the box. A
    non-finite value or gradient sends the iterate back to the last finite one with half the step.
    Returns ``{"theta", "share", "iterations", ...}``: the best feasible iterate's ``theta`` and its
    surrogate share (None where no iterate was feasible)."""
    import optax

    fns = surrogate_fn(run.problem, run.exact.dt, run.exact.criteria.tolerance_deg)
    opt = optax.adam(spec.learning_rate)
    lo, hi = run.lo, run.lo + run.width
    th = np.clip(np.asarray(run.problem.parametrization.init(), dtype=np.float64), lo, hi)
    state = opt.init(jnp.asarray(th))
    best_th, best, last_good, scale, k, backs = None, -math.inf, th, 1.0, 0, 0
    while k <= spec.iterations and run.budget.fits(run.budget.last("band gradient"), until):
        t0 = time.perf_counter()
        (loss, (log_share, g, ok)), grad = fns.loss_grad(jnp.asarray(th))
        run.budget.spent("band gradient", t0)
        run.budget.counts["gradient_evaluations"] += 1
        k += 1
        loss, log_share, g, grad = float(loss), float(log_share), np.asarray(g), np.asarray(grad)
        if not (math.isfinite(loss) and np.all(np.isfinite(grad))):
            th, scale, backs = last_good, scale / 2.0, backs + 1
            continue
        last_good = th
        if bool(ok) and np.all(g <= 0.0) and log_share > best:
            best_th, best = th.copy(), log_share
        with jax.numpy_dtype_promotion("standard"):
            updates, state = opt.update(jnp.asarray(grad), state)
        th = np.clip(th + scale * np.asarray(updates), lo, hi)
    return {"theta": best_th, "share": None if best_th is None else math.exp(best), "iterations": k,
            "step_backs": backs}


def _band_draws(run: _Run, rng: np.random.Generator, until: float) -> dict:
    """The ablation of :func:`_band_ascent`: the band surrogate at the start, then at uniform draws
    in the box, until ``until`` seconds of the budget; the best feasible one (same return)."""
    fns = surrogate_fn(run.problem, run.exact.dt, run.exact.criteria.tolerance_deg)
    th = np.asarray(run.problem.parametrization.init(), dtype=np.float64)
    best_th, best, k = None, -math.inf, 0
    while run.budget.fits(run.budget.last("band value"), until):
        t0 = time.perf_counter()
        log_share, g, ok = (np.asarray(v) for v in fns.value(jnp.asarray(th)))
        run.budget.spent("band value", t0)
        run.budget.counts["surrogate_simulations"] += 1
        k += 1
        if bool(ok) and np.all(g <= 0.0) and math.isfinite(float(log_share)) and float(log_share) > best:
            best_th, best = th.copy(), float(log_share)
        th = run.theta_of(rng.uniform(size=len(run.lo)))
    return {"theta": best_th, "share": None if best_th is None else math.exp(best), "evaluations": k}


#: recommended, ``goal.kind = "certified"``: the share of the budget the surrogate phase may take
BAND_FRACTION = 0.25


def _recommended_certified(run: _Run, seed: int, spec: OptimizerSpec, gradient: bool) -> dict:
    """``goal.kind = "certified"``: the band surrogate's ascent (:func:`_band_ascent`; the
    ablation: :func:`_band_draws`) for at most :data:`BAND_FRACTION` of the budget, its best
    feasible design certified exactly, then CMA-ES (as ``cmaes``) on the exact scores from there."""
    rng = np.random.default_rng(seed + 7919)
    until = BAND_FRACTION * run.budget.seconds
    phase = _band_ascent(run, spec, until) if gradient else _band_draws(run, rng, until)
    th = phase.pop("theta")
    x0 = None
    if th is not None:
        x0 = run.u_of(th)
        run.count(th[None])
    phase["elapsed_s"] = round(run.budget.elapsed(), 3)
    return {"surrogate": {**phase, "gradient": gradient}, "global": _cma(run, seed, run.budget.seconds, x0=x0)}


_jacobians: dict = {}  # problem -> Future of its compiled margin Jacobian (cold_start() drops them)


def goal_direction(problem: Problem, ascent: np.ndarray) -> np.ndarray:
    """The refinement's direction in the unit box: the soft count's ascent for ``goal.kind =
    "count"``; for ``"minimize"`` the sum of that ascent and a unit step down the minimized
    variable (smaller while covering), normalized."""
    if problem.goal.kind != "minimize":
        return ascent
    down = -np.eye(len(ascent))[problem.parametrization.index(problem.goal.variable)]
    v = ascent + down
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else down


def cold_start() -> None:
    """Drop every compiled program of the process, so that the next run pays its compilations
    as a fresh process would (benchmarks run the methods one after another in one process)."""
    jax.clear_caches()
    _jacobians.clear()
    _surrogate_score_fn.cache_clear()
    surrogate_fn.cache_clear()
    _population_ran.clear()
    _sweep_ran.clear()


def run_method(problem: Problem, method: str, *, budget_s: float, seed: int, exact: ExactSetting,
               optimizer: OptimizerSpec = OptimizerSpec(), log: Callable[[str], None] | None = None) -> TunerResult:
    """One run of ``method`` on ``problem`` within ``budget_s`` seconds (see the module docstring).

    Args:
        problem: the tuning problem (surrogate, constraint, start, variables and box).
        method: one of :data:`METHODS`.
        budget_s: wall-clock budget (s), compilations included.
        seed: seed of the method's random numbers (deterministic methods ignore it).
        exact: how exact counts are taken.
        optimizer: the ``gradient`` method's loop (the config's ``[optimizer]``).
        log: optional ``log(line)`` at the end.

    Raises:
        ValueError: an unknown method, a bad budget or seed.
    """
    if method not in METHODS:
        raise ValueError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed: expected an integer >= 0, got {seed!r}")
    budget = Budget(budget_s)
    run = _Run(problem, exact, budget)
    certified = problem.goal.kind == "certified"
    chosen_by = "exact certified share" if certified else "exact training count"
    if method == "gradient" and certified:
        info = _band_ascent(run, optimizer, budget.seconds)
        th = info.pop("theta")
        theta = None if th is None else tuple(float(v) for v in th)
        score, chosen_by = info["share"], "surrogate band share"
    elif method == "gradient":
        theta, score, info = _gradient(run, optimizer)
        chosen_by = "surrogate hard count"
    else:
        if method == "random":
            info = _random(run, seed)
        elif method == "cmaes":
            info = _cma(run, seed, budget.seconds)
        elif method == "nelder_mead":
            info = _nelder_mead(run, seed)
        elif certified:
            info = _recommended_certified(run, seed, optimizer, gradient=method == "recommended")
        else:
            info = _recommended(run, seed, gradient=method == "recommended")
        theta = None if run.best_theta is None or run.best_score < 0 else tuple(float(v) for v in run.best_theta)
        score = None if theta is None else run.best_score
    wall = budget.elapsed()
    c = budget.counts
    res = TunerResult(method, seed, budget.seconds, theta, chosen_by, score, round(wall, 3), round(budget.compile_s, 3),
                      c["surrogate_simulations"] + c["exact_simulations"], dict(c), run.trace, info)
    if log is not None:
        log(f"{method} seed {seed}: score {score} in {wall:.1f} s ({res.simulations} simulations)")
    return res
