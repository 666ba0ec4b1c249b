"""Exact verification: the ROA sweep's hard criteria under the problem's actuator constraint.

Every design a tuning run reports (start, tuned, baselines, random search) is recounted
with :func:`jaxacrobot.roa.sweep` at the sweep's own step (``DEFAULT_DT``, RK4) and the
paper's criteria, with a :func:`jaxacrobot.roa.certify` certificate for early retirement
(which leaves the map identical to the full-horizon run), on the plant behind the hard torque
clip (:class:`~jaxacrobot.model.plant.Saturated`).
"""

from __future__ import annotations

import time

import numpy as np

from jaxacrobot.roa.certificate import certify
from jaxacrobot.roa.fragile import count_range, fragile_cells
from jaxacrobot.roa.grid import GridSpec, make_grid
from jaxacrobot.roa.sweep import Criteria, sweep

__all__ = ["exact_count", "full_grid"]


def full_grid(step_deg: float, span_deg: float = 180.0) -> GridSpec:
    """The zero-velocity grid over +-``span_deg`` (default 180) in both joints at ``step_deg``."""
    s = float(span_deg)
    return GridSpec((-s, s, float(step_deg)), (-s, s, float(step_deg)))


def exact_count(plant, controller, x_eq, grid: GridSpec, criteria: Criteria, dt: float,
                devices: int | None = None, early_retirement: bool = True, fragility_rad: float = 0.0) -> dict:
    """Exact ROA count of one design.

    Args:
        plant: the simulated plant, e.g. ``Saturated(TorquePlant(p), limit)``.
        controller: concrete controller.
        x_eq: the plant's set point (e.g. 5 states with the holding torque on the lag plant).
        grid: the zero-velocity grid.
        criteria: the paper's criteria.
        dt: RK4 step of the sweep (s).
        devices: devices to shard over (None = all).
        early_retirement: retire runs in a certified sublevel set (False: the full horizon).
        fragility_rad: > 0: also rerun from initial conditions moved by this much (rad) in
            q1 and in q2 and report the cells that flip (:mod:`jaxacrobot.roa.fragile`).

    Returns:
        ``{"count", "total", "certified_early", "sweep_s", "converged", "q1_offsets_deg",
        "q2_offsets_deg", "fragile_count", "count_range"}`` (``converged`` an (n1, n2) bool
        array, not JSON; the last two None without the fragility check).
    """
    x_eq = np.asarray(x_eq, dtype=float)
    g = make_grid(x_eq, grid)
    t0 = time.perf_counter()
    cert = certify(plant, controller, x_eq, dt=dt, tolerance_deg=criteria.tolerance_deg) if early_retirement else None
    res = sweep(plant, controller, g.x0, dt=dt, criteria=criteria, certificate=cert, devices=devices)
    conv = res.converged.reshape(g.shape)
    frag = None
    if fragility_rad > 0:
        frag = fragile_cells(plant, controller, g.x0, res.converged, delta=fragility_rad, dt=dt, criteria=criteria,
                             certificate=cert, devices=devices).fragile
    return {"count": int(conv.sum()), "total": int(conv.size), "certified_early": int(res.certified.sum()),
            "sweep_s": round(time.perf_counter() - t0, 3), "converged": conv,
            "q1_offsets_deg": g.q1_offsets_deg, "q2_offsets_deg": g.q2_offsets_deg,
            "fragile_count": None if frag is None else int(frag.sum()),
            "count_range": None if frag is None else list(count_range(res.converged, frag))}
