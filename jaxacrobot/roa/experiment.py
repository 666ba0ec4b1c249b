"""One ROA experiment from a config: build, sweep, and the JSON-ready result."""

from __future__ import annotations

import dataclasses
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxacrobot.config import RoaConfig
from jaxacrobot.control.controllers import LinearController, Measured, StateFeedback, closed_loop
from jaxacrobot.control.linearize import linearize
from jaxacrobot.control.lqr import lqr
from jaxacrobot.model.equilibria import equilibrium, upright
from jaxacrobot.model.mechanics import dynamics
from jaxacrobot.model.robot import lag_dynamics, plant_state, pneumatic_dynamics, robot_lqr, torque_measurement
from jaxacrobot.roa.certificate import certify
from jaxacrobot.roa.grid import GridSpec, make_grid
from jaxacrobot.roa.sweep import Criteria, compile_ahead, sweep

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


def build_controller(cfg: RoaConfig, p) -> StateFeedback | LinearController:
    """The config's controller, designed on the model ``p`` (not on a perturbed plant).

    LQR designs use the set point's linearization; ``kind = "hinf"`` is one controller for
    the whole set-point range (:func:`jaxacrobot.synth.design_hinf`), placed at the set point.
    """
    if cfg.controller.kind == "hinf":
        from jaxacrobot.synth import design_hinf, hinf_controller

        return hinf_controller(design_hinf(p, cfg.controller.hinf), p, cfg.setpoint.q1_deg)
    if cfg.controller.kind == "robot_lqr":
        fidelity = "lag" if cfg.controller.states == 5 else "ideal"
        Q = None if cfg.controller.Q is None else jnp.asarray(cfg.controller.Q[0])
        res = robot_lqr(p, math.radians(cfg.setpoint.q1_deg), fidelity, Q, cfg.controller.R)
        if not bool(res.ok):
            raise ValueError("controller: the robot LQR found no stabilizing gain at this set point")
        law = StateFeedback(res.K, res.x_eq, res.u_eq)
        if cfg.controller.states == 5 and cfg.plant.fidelity == "pneumatic":
            return Measured(law, p, torque_measurement)  # tau2 = J(q2) F(P1, P2), sensed
        return law
    x_eq, u_eq = upright(p)
    if cfg.controller.kind == "state_feedback":
        return StateFeedback(jnp.asarray(cfg.controller.K), x_eq, u_eq)
    A, B = linearize(p, x_eq, u_eq)
    res = lqr(A, B, jnp.asarray(cfg.controller.Q), jnp.asarray([[cfg.controller.R]]))
    return StateFeedback(res.K[0], x_eq, u_eq)


def describe_controller(cfg: RoaConfig, p, controller, x_eq) -> dict:
    """JSON-ready description of a controller built on the model ``p`` (``roa.json``'s ``controller``)."""
    d = {"designed_as": cfg.controller.kind, "x_eq": np.asarray(x_eq).tolist(), "u_eq": float(controller.u_eq)}
    if isinstance(controller, LinearController):
        d = {"kind": "linear", **d, "order": int(controller.state_size),
             **{k: np.asarray(getattr(controller, k)).tolist() for k in ("A", "B", "C", "D")},
             "hinf": dataclasses.asdict(cfg.controller.hinf)}
        from jaxacrobot.synth import design_hinf

        design = design_hinf(p, cfg.controller.hinf)  # memoized: the design build_controller made
        d.update(gamma=design.gamma, gamma_opt=design.gamma_opt)
        return d
    d = {"kind": "state_feedback", **d, "K": np.asarray(controller.K).ravel().tolist()}
    if cfg.controller.kind == "lqr":
        d.update(Q=[list(r) for r in cfg.controller.Q], R=cfg.controller.R)
    if cfg.controller.kind == "robot_lqr":
        d["states"] = cfg.controller.states
    if isinstance(controller, Measured):
        d["x_eq_design"] = np.asarray(controller.inner.x_eq).tolist()
        d["measures"] = "[q1, q2, q1dot, q2dot, J(q2) F(P1, P2)]"
    return d


def closed_loop_equilibrium(plant, p_sim, controller, x_eq, *, iters: int = 30) -> dict:
    """Where the closed loop actually rests: Newton on ``F(xi) = 0`` from the set point.

    With a model error the set point is no equilibrium (the holding torque is the design
    model's), so the loop settles at an offset; the paper's criterion (link 1 within the
    tolerance of the *set point*) then fails for every initial condition once the offset
    exceeds the tolerance. Reported with every map so counts can be read against it.

    Returns:
        ``{"q1_offset_deg", "q2_offset_deg", "max_real_eig", "found", "xi"}`` (offsets from
        ``x_eq``; ``xi`` the rest state ``[x, z]``; NaN / None when Newton does not converge
        to a residual below 1e-9).
    """
    n = x_eq.shape[0]
    F = jax.jit(closed_loop(lambda x, u: plant(p_sim, x, u), controller, n))
    J = jax.jit(jax.jacfwd(F))
    xi = jnp.concatenate([jnp.asarray(x_eq), jnp.zeros(controller.state_size, dtype=jnp.asarray(x_eq).dtype)])
    for _ in range(iters):
        r = F(xi)
        if not bool(jnp.all(jnp.isfinite(r))):
            break
        if float(jnp.max(jnp.abs(r))) < 1e-11:
            break
        xi = xi - jnp.linalg.solve(J(xi), r)
    found = bool(jnp.all(jnp.isfinite(F(xi)))) and float(jnp.max(jnp.abs(F(xi)))) < 1e-9
    if not found:
        return {"q1_offset_deg": math.nan, "q2_offset_deg": math.nan, "max_real_eig": math.nan, "found": False,
                "xi": None}
    eig = np.linalg.eigvals(np.asarray(J(xi)))
    return {"q1_offset_deg": math.degrees(float(xi[0] - x_eq[0])), "q2_offset_deg": math.degrees(float(xi[1] - x_eq[1])),
            "max_real_eig": float(np.max(eig.real)), "found": True, "xi": np.asarray(xi).tolist()}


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
    p_sim = cfg.plant.perturb(p)  # model error: the simulated plant differs from the design model
    grid = make_grid(x_eq, GridSpec(cfg.grid.q1_deg, cfg.grid.q2_deg))
    criteria = Criteria(cfg.criteria.horizon_s, cfg.criteria.tolerance_deg, cfg.criteria.limit_deg)
    # the sweep's program compiles in the background while the rest point and the
    # certificate are computed (it depends on shapes, not on their values)
    compile_ahead(plant, p_sim, controller, grid.x0, dt=cfg.sim.dt, criteria=criteria,
                  devices=cfg.sim.devices or None, progress=progress is not None)
    rest = closed_loop_equilibrium(plant, p_sim, controller, x_eq)
    # criteria.reference = "rest": measure against the closed loop's stable rest point; when
    # there is none, against the set point (recorded as reference_used)
    # (a neutral mode, the pneumatic plant's conserved air mass, counts as stable)
    use_rest = cfg.criteria.reference == "rest" and rest["found"] and rest["max_real_eig"] < 1e-8
    xi_ref = np.asarray(rest["xi"]) if use_rest else None
    cert = certify(plant, p_sim, controller, x_eq, dt=cfg.sim.dt, tolerance_deg=criteria.tolerance_deg,
                   xi_eq=xi_ref)
    res = sweep(plant, p_sim, controller, grid.x0, dt=cfg.sim.dt, criteria=criteria, certificate=cert,
                devices=cfg.sim.devices or None, progress=progress,
                q1_star=None if xi_ref is None else float(xi_ref[0]))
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
        "plant": {"fidelity": cfg.plant.fidelity, "states": int(x_eq.shape[0]),
                  "mass_scale": cfg.plant.mass_scale, "inertia_scale": cfg.plant.inertia_scale},
        "controller": describe_controller(cfg, p, controller, x_eq),
        "criteria": {**dataclasses.asdict(cfg.criteria), "reference_used": "rest" if use_rest else "set_point"},
        "sim": {"dt": cfg.sim.dt, "integrator": "rk4", "dtype": "float64"},
        "certificate": None if cert is None else {"level": cert.level, "samples": cert.samples},
        "set_point_deg": [math.degrees(x_eq[0]), math.degrees(x_eq[1])],
        "closed_loop_equilibrium": {k: v for k, v in rest.items() if k != "xi"},
    }
