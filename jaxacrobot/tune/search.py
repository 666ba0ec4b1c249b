"""Derivative-free baseline: random search with the gradient run's number of simulations.

Candidates are drawn uniformly in the parametrization's box (``bounds()``, in ``theta``
units: log-uniform for log-scale variables, uniform inside a bounded variable's interval), in
the variables' order. The gain bound and the robust-stability constraint are checked before
simulating (an LQR solve or a few eigenvalues cost nothing next to a simulation), so only
feasible candidates are simulated and counted; the best is chosen by the same rule as the gradient run's
(:func:`~jaxacrobot.tune.optimize.select_best`), on the same surrogate. For the
H-infinity cutoffs every draw is simulated (no pre-check; see ``random_search``), one at a
time: a ``jit(vmap(hinfsyn))`` over many plants can hang XLA's CPU runtime (docs/hinf.md).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Callable

import numpy as np

from jaxacrobot.tune.objective import Problem, constraint_names
from jaxacrobot.tune.optimize import _row, evaluate_fn, select_best, theta_of_row
from jaxacrobot.tune.verify import _realize_fn, feasible_mask

__all__ = ["SearchResult", "random_search"]


@dataclasses.dataclass
class SearchResult:
    """Attributes: rows (one per simulated candidate), best (index or None), theta_best, draws
    (candidates drawn, feasible or not)."""

    rows: list
    best: int | None
    theta_best: tuple | None
    draws: int


def random_search(
    problem: Problem,
    simulations: int,
    *,
    seed: int,
    temperature: float,
    progress: Callable[[int, int, dict], None] | None = None,
    max_draws: int | None = None,
) -> SearchResult:
    """Simulate ``simulations`` feasible random candidates; return them and the best.

    Args:
        problem: the tuning problem (its surrogate and constraint).
        simulations: number of grid simulations (the gradient run's ``iterations + 1``).
        seed: numpy generator seed.
        temperature: temperature of the recorded soft count (the gradient run's last).
        progress: ``progress(done, total, row)``.
        max_draws: give up after this many draws (default ``200 * simulations``).
    """
    par = problem.parametrization
    cnames = constraint_names(problem)
    box = par.bounds()
    rng = np.random.default_rng(seed)

    # an LQR solve is free next to a simulation; an H-infinity synthesis is not (it is most of
    # an evaluation), so H-infinity designs simulate every draw: a failed synthesis counts as
    # a simulation and is never selected (ok False)
    precheck = not problem.hinf
    synth = _realize_fn(problem, False) if precheck else None  # the exact counts' realization
    ev_fn = evaluate_fn(problem)
    lam = np.zeros(len(cnames))  # numpy inputs throughout: one compile-cache entry (see optimize)
    rows, draws = [], 0
    max_draws = 200 * max(1, simulations) if max_draws is None else max_draws
    while len(rows) < simulations and draws < max_draws:
        draws += 1
        theta = tuple(np.asarray(rng.uniform(*b), dtype=np.float64) for b in box)
        if precheck:
            _, _, ok, norm, _, _, _, robust = synth(np.asarray(theta))
            if not feasible_mask(problem, np.asarray([ok]), np.asarray([norm]), np.asarray([robust]))[0]:
                continue
        t0 = time.perf_counter()
        ev = ev_fn(theta, np.asarray(temperature, dtype=np.float64), lam)
        row = _row(problem, len(rows), temperature, 0.0, ev, None, lam, theta, cnames, time.perf_counter() - t0)
        row["draws"] = draws
        rows.append(row)
        if progress is not None:
            progress(len(rows), simulations, row)
    best = select_best(problem, rows) if rows else None
    return SearchResult(rows, best, None if best is None else theta_of_row(problem, rows[best]), draws)
