"""One ROA experiment from a config: build, sweep, and the JSON-ready result."""

from __future__ import annotations

import dataclasses
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxacrobot.config import RoaConfig
from jaxacrobot.control.controllers import StateFeedback
from jaxacrobot.control.linearize import linearize
from jaxacrobot.control.lqr import lqr
from jaxacrobot.model.equilibria import equilibrium, upright
from jaxacrobot.model.mechanics import dynamics
from jaxacrobot.model.robot import lag_dynamics, plant_state, pneumatic_dynamics, robot_lqr
from jaxacrobot.roa.certificate import certify
from jaxacrobot.roa.grid import GridSpec, make_grid
from jaxacrobot.roa.sweep import Criteria, sweep

__all__ = ["build_controller", "run_roa"]


_PLANTS = {"ideal": dynamics, "lag": lag_dynamics, "pneumatic": pneumatic_dynamics}


def plant_and_set_point(cfg: RoaConfig, p):
    """The config's plant function and its equilibrium state (plant states)."""
    if cfg.model.preset != "robot":
        x_eq, u_eq = upright(p)
        return dynamics, np.asarray(x_eq), float(u_eq)
    x4, tau_eq = equilibrium(p, math.radians(cfg.setpoint.q1_deg))
    x_eq = plant_state(p, cfg.plant.fidelity, x4, tau_eq)
    return _PLANTS[cfg.plant.fidelity], np.asarray(x_eq), float(tau_eq)


def build_controller(cfg: RoaConfig, p) -> StateFeedback:
    """The config's state feedback (LQR designs on the set point's linearization)."""
    if cfg.controller.kind == "robot_lqr":
        fidelity = "lag" if cfg.controller.states == 5 else "ideal"
        Q = None if cfg.controller.Q is None else jnp.asarray(cfg.controller.Q[0])
        res = robot_lqr(p, math.radians(cfg.setpoint.q1_deg), fidelity, Q, cfg.controller.R)
        if not bool(res.ok):
            raise ValueError("controller: the robot LQR found no stabilizing gain at this set point")
        return StateFeedback(res.K, res.x_eq, res.u_eq)
    x_eq, u_eq = upright(p)
    if cfg.controller.kind == "state_feedback":
        return StateFeedback(jnp.asarray(cfg.controller.K), x_eq, u_eq)
    A, B = linearize(p, x_eq, u_eq)
    res = lqr(A, B, jnp.asarray(cfg.controller.Q), jnp.asarray([[cfg.controller.R]]))
    return StateFeedback(res.K[0], x_eq, u_eq)


def run_roa(cfg: RoaConfig, *, progress=None) -> dict:
    """Run the config's sweep; returns the ``roa.json`` document.

    Args:
        cfg: a validated config.
        progress: optional callable ``progress(done, total)`` (host side).
    """
    t0 = time.perf_counter()
    p = cfg.model.build()
    controller = build_controller(cfg, p)
    plant, x_eq, _ = plant_and_set_point(cfg, p)
    grid = make_grid(x_eq, GridSpec(cfg.grid.q1_deg, cfg.grid.q2_deg))
    criteria = Criteria(cfg.criteria.horizon_s, cfg.criteria.tolerance_deg, cfg.criteria.limit_deg)
    cert = certify(plant, p, controller, x_eq, dt=cfg.sim.dt, tolerance_deg=criteria.tolerance_deg)
    res = sweep(plant, p, controller, grid.x0, dt=cfg.sim.dt, criteria=criteria, certificate=cert,
                devices=cfg.sim.devices or None, progress=progress)
    conv = res.converged.reshape(grid.shape)
    return {
        "name": cfg.name,
        "q1_offsets_deg": grid.q1_offsets_deg.tolist(),
        "q2_offsets_deg": grid.q2_offsets_deg.tolist(),
        "converged": conv.astype(int).tolist(),
        "diverged": res.diverged.reshape(grid.shape).astype(int).tolist(),
        "decided_s": np.round(res.decided_s.reshape(grid.shape), 6).tolist(),
        "count": int(conv.sum()),
        "total": int(conv.size),
        "certified_early": int(res.certified.sum()),
        "elapsed_s": round(time.perf_counter() - t0, 4),
        "sweep_s": round(res.elapsed_s, 4),
        "devices": res.devices,
        "backend": jax.default_backend(),
        "model": {"preset": cfg.model.preset, **p.to_dict()},
        "plant": {"fidelity": cfg.plant.fidelity, "states": int(x_eq.shape[0])},
        "controller": {
            "kind": "state_feedback",
            "designed_as": cfg.controller.kind,
            "K": np.asarray(controller.K).ravel().tolist(),
            "x_eq": x_eq.tolist(),
            "u_eq": float(controller.u_eq),
            **({"Q": [list(r) for r in cfg.controller.Q], "R": cfg.controller.R}
               if cfg.controller.kind == "lqr" else {}),
            **({"states": cfg.controller.states} if cfg.controller.kind == "robot_lqr" else {}),
        },
        "criteria": dataclasses.asdict(cfg.criteria),
        "sim": {"dt": cfg.sim.dt, "integrator": "rk4", "dtype": "float64"},
        "certificate": None if cert is None else {"level": cert.level, "samples": cert.samples},
        "set_point_deg": [math.degrees(x_eq[0]), math.degrees(x_eq[1])],
    }
