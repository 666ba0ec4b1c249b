"""Grids of initial conditions for region-of-attraction maps.

Grids are offsets from the set point in degrees, both ends inclusive
(docs/conventions.md): ``(-180, 180, 10)`` gives 37 values, a 37 x 37 = 1369-point map
indexed ``[q1 offset, q2 offset]``. The initial velocities are zero (the paper's maps) unless a
grid fixes others: the map of a robot pushed at ``q1dot = 1 rad/s``.
"""

import dataclasses
import math
from typing import NamedTuple

import numpy as np

from jaxacrobot.spec import FieldError

__all__ = ["GridSpec", "Grid", "offsets_deg", "make_grid"]


@dataclasses.dataclass(frozen=True)
class GridSpec:
    """A grid of initial angles at fixed velocities, the config's ``[grid]`` table.

    Attributes:
        q1_deg: ``[start, stop, step]`` of the q1 offsets from the set point (deg), stop inclusive.
        q2_deg: the same for q2.
        q1dot_rad_s: every run's initial link-1 velocity (rad/s); None: zero (the paper's maps).
        q2dot_rad_s: the same for link 2.
    """

    q1_deg: tuple[float, float, float] = (-180.0, 180.0, 10.0)
    q2_deg: tuple[float, float, float] = (-180.0, 180.0, 10.0)
    q1dot_rad_s: float | None = None
    q2dot_rad_s: float | None = None

    def __post_init__(self):
        for name in ("q1_deg", "q2_deg"):
            try:
                offsets_deg(getattr(self, name), name)
            except ValueError as err:
                raise FieldError("GridSpec", name, str(err).split(": ", 1)[1]) from None
        for name in ("q1dot_rad_s", "q2dot_rad_s"):
            v = getattr(self, name)
            if v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise FieldError("GridSpec", name, f"expected a finite velocity (rad/s), got {v!r}")
            object.__setattr__(self, name, float(v))

    def initial_states(self, x_eq) -> np.ndarray:
        """(N, n) the grid's initial states around the set point ``x_eq`` (:func:`make_grid`)."""
        return make_grid(x_eq, self).x0

    @property
    def velocities(self) -> tuple[float, float]:
        """``(q1dot, q2dot)`` of every run (rad/s)."""
        return (self.q1dot_rad_s or 0.0, self.q2dot_rad_s or 0.0)

    @property
    def shape(self) -> tuple[int, int]:
        """``(n1, n2)``: the number of q1 and q2 offsets."""
        return (len(offsets_deg(self.q1_deg)), len(offsets_deg(self.q2_deg)))


class Grid(NamedTuple):
    """A zero-velocity grid of initial conditions.

    Attributes:
        x0: (N, n) initial plant states, N = len(q1_offsets_deg) * len(q2_offsets_deg),
            row-major in ``[q1 offset, q2 offset]``.
        q1_offsets_deg: (n1,) offsets of q1 from the set point (deg).
        q2_offsets_deg: (n2,) offsets of q2 (deg).
    """

    x0: np.ndarray
    q1_offsets_deg: np.ndarray
    q2_offsets_deg: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        return (len(self.q1_offsets_deg), len(self.q2_offsets_deg))


def offsets_deg(spec, name: str = "range") -> np.ndarray:
    """Inclusive ``[start, stop, step]`` range in degrees.

    Raises:
        ValueError: naming ``name`` if the step is not positive, stop < start,
            or the range does not land on stop within rounding.
    """
    try:
        start, stop, step = (float(v) for v in spec)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected [start, stop, step] in degrees, got {spec!r}") from None
    if not all(np.isfinite([start, stop, step])):
        raise ValueError(f"{name}: values must be finite, got {spec!r}")
    if step <= 0:
        raise ValueError(f"{name}: step must be > 0, got {step:g}")
    if stop < start:
        raise ValueError(f"{name}: stop ({stop:g}) is below start ({start:g})")
    n = (stop - start) / step
    if abs(n - round(n)) > 1e-9 * max(1.0, abs(n)):
        raise ValueError(f"{name}: (stop - start) = {stop - start:g} is not a multiple of step {step:g}")
    return start + step * np.arange(int(round(n)) + 1)


def make_grid(x_eq, spec: GridSpec = GridSpec()) -> Grid:
    """Initial conditions around a set point, at the grid's velocities (default zero).

    Args:
        x_eq: (n,) set point; q1 and q2 are offset, the velocities are the grid's, every
            other state keeps its set-point value (the equilibrium torque on 5-state plants).
        spec: the two ranges and the velocities.

    Returns:
        The grid, rows = q1 offsets, columns = q2 offsets.
    """
    x_eq = np.asarray(x_eq, dtype=float)
    d1 = offsets_deg(spec.q1_deg, "q1_deg")
    d2 = offsets_deg(spec.q2_deg, "q2_deg")
    g1, g2 = np.meshgrid(np.deg2rad(d1), np.deg2rad(d2), indexing="ij")
    x0 = np.tile(x_eq, (g1.size, 1))
    x0[:, 0] += g1.ravel()
    x0[:, 1] += g2.ravel()
    x0[:, 2:4] = spec.velocities
    return Grid(x0, d1, d2)
