"""Fragile cells: initial conditions whose outcome flips under a tiny perturbation.

Near the edge of a basin the closed loop is chaotic: two runs that start 1e-9 rad apart
(or differ in the last bit of one multiply, e.g. because a compiler contracted a
multiply-add differently on another machine) can end one balanced and one tumbling. A map
whose count moves by a cell or two under such a change is not wrong, but its count is only
known to within those cells. :func:`fragile_cells` reruns the sweep from the initial
conditions moved by ``delta`` in ``q1`` and, separately, in ``q2`` (:func:`perturbed`), and
marks every cell whose converged flag differs in either run from the nominal one
(:func:`compare`). A driver that sweeps the nominal and the moved initial conditions in one
call (each run's outcome does not depend on the runs beside it) uses the two halves. The honest count of a map
is then the range :func:`count_range` gives: from every fragile converged cell lost to every
fragile unconverged cell won.

The check is a sampled one (two perturbations per cell): a cell it does not mark may still
flip under some other perturbation, so the range is a lower bound on the count's
uncertainty, not an enclosure.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np

from jaxacrobot.roa.sweep import Criteria, sweep

__all__ = ["Fragility", "fragile_cells", "perturbed", "compare", "count_range"]


class Fragility(NamedTuple):
    """What the perturbed reruns found (arrays (N,), numpy).

    Attributes:
        fragile: the converged flag differs between the nominal run and a perturbed one.
        converged_q1: converged when started at ``q1 + delta``.
        converged_q2: converged when started at ``q2 + delta``.
        delta: the perturbation (rad).
        elapsed_s: wall-clock time of the reruns (s).
    """

    fragile: np.ndarray
    converged_q1: np.ndarray
    converged_q2: np.ndarray
    delta: float
    elapsed_s: float


def fragile_cells(plant, controller, x0s, converged, *, delta: float, dt: float, criteria: Criteria = Criteria(),
                  certificate=None, devices: int | None = None, q1_star: float | None = None,
                  progress: Callable[[int, int], None] | None = None) -> Fragility:
    """Rerun a sweep from perturbed initial conditions and mark the cells that flip.

    Args:
        plant, controller, dt, criteria, certificate, devices, q1_star: as for
            :func:`jaxacrobot.roa.sweep` (pass the nominal sweep's own).
        x0s: (N, n) the nominal initial plant states.
        converged: (N,) the nominal sweep's converged flags.
        delta: the perturbation of ``q1`` and of ``q2`` (rad), > 0.
        progress: optional ``progress(done, total)`` over the 2 N reruns.

    Returns:
        A :class:`Fragility`.

    Raises:
        ValueError: ``delta`` is not > 0, or ``converged`` does not match ``x0s``.
    """
    x0s = np.asarray(x0s, dtype=float)
    converged = np.asarray(converged, dtype=bool)
    if x0s.ndim != 2 or converged.shape != (x0s.shape[0],):
        raise ValueError(f"converged: expected shape ({x0s.shape[0]},) to match x0s {x0s.shape}, "
                         f"got {converged.shape}")
    moved = perturbed(x0s, delta)
    res = sweep(plant, controller, moved, dt=dt, criteria=criteria, certificate=certificate, devices=devices,
                progress=progress, q1_star=q1_star)
    return compare(converged, res.converged, delta, res.elapsed_s)


def perturbed(x0s, delta: float) -> np.ndarray:
    """(2 N, n) the initial conditions moved by ``delta`` in ``q1`` (first N) and in ``q2`` (last N).

    Raises:
        ValueError: ``delta`` is not > 0, or ``x0s`` is not (N, n) with n >= 2.
    """
    x0s = np.asarray(x0s, dtype=float)
    if not (np.isfinite(delta) and delta > 0):
        raise ValueError(f"delta: expected a perturbation > 0 (rad), got {delta!r}")
    if x0s.ndim != 2 or x0s.shape[1] < 2:
        raise ValueError(f"x0s: expected initial states (N, n) with n >= 2, got shape {x0s.shape}")
    n = x0s.shape[0]
    moved = np.concatenate([x0s, x0s])
    moved[:n, 0] += delta
    moved[n:, 1] += delta
    return moved


def compare(converged, converged_moved, delta: float, elapsed_s: float) -> Fragility:
    """The :class:`Fragility` of the nominal flags (N,) against the reruns' (2 N,) of :func:`perturbed`."""
    converged = np.asarray(converged, dtype=bool)
    moved = np.asarray(converged_moved, dtype=bool)
    n = converged.shape[0]
    if moved.shape != (2 * n,):
        raise ValueError(f"converged_moved: expected shape ({2 * n},) for {n} nominal runs, got {moved.shape}")
    c1, c2 = moved[:n], moved[n:]
    return Fragility((c1 != converged) | (c2 != converged), c1, c2, float(delta), float(elapsed_s))


def count_range(converged, fragile) -> tuple[int, int]:
    """The count's range: every fragile converged cell lost, every fragile unconverged one won."""
    converged = np.asarray(converged, dtype=bool)
    fragile = np.asarray(fragile, dtype=bool)
    count = int(converged.sum())
    return count - int((converged & fragile).sum()), count + int((~converged & fragile).sum())
