"""Fig. 9-style time responses: the closed loop after a hand-like push."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxacrobot.config import RoaConfig
from jaxacrobot.control.controllers import closed_loop
from jaxacrobot.model.robot import joint_torque
from jaxacrobot.roa.experiment import build_controller, describe_controller, plant_and_set_point
from jaxacrobot.sim.integrate import rollout

__all__ = ["push_response", "plot_response"]


def push_response(cfg: RoaConfig, *, push_q1dot: float = 0.5, duration_s: float = 5.0) -> dict:
    """Simulate the config's closed loop from its set point after a push.

    The push is an initial link-1 velocity ``push_q1dot`` (rad/s) at ``t = 0``, as a
    hand would give (paper Sec. VII: "perturbing the robot by hand").

    Returns:
        A JSON-ready document: ``t`` (s), ``q1_deg``, ``q2_deg``, ``tau2_Nm`` (the torque
        acting at joint 2), ``tau_cmd_Nm`` (the controller's command), and what was run.
    """
    if not (math.isfinite(push_q1dot)):
        raise ValueError(f"push_q1dot: must be finite, got {push_q1dot!r}")
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"duration_s: must be > 0, got {duration_s!r}")
    p = cfg.model.build()
    controller = build_controller(cfg, p)
    plant, x_eq, _ = plant_and_set_point(cfg, p)
    n = x_eq.shape[0]
    dt = cfg.sim.dt
    steps = int(round(duration_s / dt))
    x0 = jnp.asarray(x_eq).at[2].add(push_q1dot)
    xi0 = jnp.concatenate([x0, controller.initial_state(x0)])
    p_sim = cfg.plant.perturb(p)
    F = closed_loop(lambda x, u: plant(p_sim, x, u), controller, n)
    xs = jax.jit(lambda xi: rollout(lambda s, _: F(s), xi, jnp.zeros((steps, 0)), dt))(xi0)
    every = max(1, int(round(0.005 / dt)))  # 200 samples/s is plenty for a figure
    xs = xs[::every]
    tau_cmd = jax.vmap(lambda xi: controller.output(xi[n:], xi[:n]))(xs)
    tau2 = jax.vmap(lambda xi, u: joint_torque(p_sim, cfg.plant.fidelity, xi[:n], u))(xs, tau_cmd)
    xs = np.asarray(xs)
    return {
        "name": cfg.name,
        "push_q1dot_rad_s": push_q1dot,
        "dt": dt,
        "t": (np.arange(xs.shape[0]) * every * dt).round(6).tolist(),
        "q1_deg": np.degrees(xs[:, 0]).tolist(),
        "q2_deg": np.degrees(xs[:, 1]).tolist(),
        "tau2_Nm": np.asarray(tau2).tolist(),
        "tau_cmd_Nm": np.asarray(tau_cmd).tolist(),
        "set_point_deg": [math.degrees(x_eq[0]), math.degrees(x_eq[1])],
        "fidelity": cfg.plant.fidelity,
        "controller": describe_controller(cfg, p, controller, x_eq),
        "stays_up": bool(np.all(np.isfinite(xs)) and abs(math.degrees(xs[-1, 0] - x_eq[0])) <= 5.0),
    }


def plot_response(doc: dict, path=None):
    """q1, q2 and the joint torque against time, one panel each (paper Fig. 9)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(6, 6), sharex=True)
    t = doc["t"]
    axes[0].plot(t, doc["q1_deg"], "k")
    axes[0].axhline(doc["set_point_deg"][0], color="0.6", lw=0.8, ls="--")
    axes[0].set_ylabel("q1 (deg)")
    axes[1].plot(t, doc["q2_deg"], "k")
    axes[1].axhline(doc["set_point_deg"][1], color="0.6", lw=0.8, ls="--")
    axes[1].set_ylabel("q2 (deg)")
    axes[2].plot(t, doc["tau2_Nm"], "k", label="tau2 acting")
    if doc["fidelity"] != "ideal":
        axes[2].plot(t, doc["tau_cmd_Nm"], color="0.5", lw=0.8, label="command")
        axes[2].legend(fontsize=7)
    axes[2].set_ylabel("tau2 (N m)")
    axes[2].set_xlabel("t (s)")
    for ax in axes:
        ax.grid(True, lw=0.3, alpha=0.5)
    fig.suptitle(f"{doc['name'] or 'response'}: push q1dot = {doc['push_q1dot_rad_s']:g} rad/s "
                 f"({doc['fidelity']} plant)", fontsize=9)
    if path is not None:
        fig.savefig(path, dpi=120, bbox_inches="tight")
        plt.close(fig)
    return fig
