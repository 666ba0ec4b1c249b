"""Exact verification: the ROA sweep's hard criteria under the problem's actuator constraint.

Every design a tuning run reports (start, tuned, baselines, random search) is recounted
with :func:`jaxacrobot.roa.sweep` at the sweep's own step (``DEFAULT_DT``, RK4) and the
paper's criteria, with a :func:`jaxacrobot.roa.certify` certificate for early retirement
(which leaves the map identical to the full-horizon run), on the hard-clipped plant
:func:`~jaxacrobot.tune.plant.saturated_dynamics` (or, for the robot's torque-lag
fidelity, :func:`~jaxacrobot.tune.plant.lag_saturated_dynamics`).
"""

from __future__ import annotations

import math
import time

import jax.numpy as jnp
import numpy as np

from jaxacrobot.roa.certificate import certify
from jaxacrobot.roa.grid import GridSpec, make_grid
from jaxacrobot.roa.sweep import Criteria, sweep
from jaxacrobot.tune.plant import PlantParams, plants

__all__ = ["exact_count", "full_grid"]


def full_grid(step_deg: float, span_deg: float = 180.0) -> GridSpec:
    """The zero-velocity grid over +-``span_deg`` (default 180) in both joints at ``step_deg``."""
    s = float(span_deg)
    return GridSpec((-s, s, float(step_deg)), (-s, s, float(step_deg)))


def exact_count(acrobot, controller, torque_limit_Nm: float | None, grid: GridSpec, criteria: Criteria,
                dt: float, devices: int | None = None, fidelity: str = "rigid", x_eq=None) -> dict:
    """Exact ROA count of one design.

    Args:
        acrobot: concrete :class:`~jaxacrobot.model.AcrobotParams`.
        controller: concrete controller (its ``x_eq`` is the set point).
        torque_limit_Nm: hard torque clip in the plant, or None.
        grid: the zero-velocity grid.
        criteria: the paper's criteria.
        dt: RK4 step of the sweep (s).
        devices: devices to shard over (None = all).
        fidelity: ``"rigid"`` or ``"lag"`` (see :func:`~jaxacrobot.tune.plant.plants`).
        x_eq: the plant's set point (e.g. 5 states with the holding torque for ``"lag"``);
            default ``controller.x_eq``.

    Returns:
        ``{"count", "total", "certified_early", "sweep_s", "converged"}`` (the last an
        (n1, n2) bool array, not JSON).
    """
    x_eq = np.asarray(controller.x_eq if x_eq is None else x_eq, dtype=float)
    plant = plants(fidelity)[1]
    limit = math.inf if torque_limit_Nm is None else float(torque_limit_Nm)
    params = PlantParams(acrobot, jnp.asarray(limit), jnp.asarray(8.0))
    g = make_grid(x_eq, grid)
    t0 = time.perf_counter()
    cert = certify(plant, params, controller, x_eq, dt=dt, tolerance_deg=criteria.tolerance_deg)
    res = sweep(plant, params, controller, g.x0, dt=dt, criteria=criteria, certificate=cert,
                devices=devices)
    conv = res.converged.reshape(g.shape)
    return {"count": int(conv.sum()), "total": int(conv.size), "certified_early": int(res.certified.sum()),
            "sweep_s": round(time.perf_counter() - t0, 3), "converged": conv,
            "q1_offsets_deg": g.q1_offsets_deg, "q2_offsets_deg": g.q2_offsets_deg}
