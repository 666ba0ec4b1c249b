"""Fig. 9-style time responses: the closed loop after a hand-like push."""

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxacrobot.control.controllers import closed_loop
from jaxacrobot.sim.integrate import rollout

__all__ = ["Response", "push_response"]


class Response(NamedTuple):
    """A simulated push response (numpy arrays, sampled at ``t``).

    Attributes:
        t: (k,) time (s).
        x: (k, n) plant states.
        tau2: (k,) torque acting at joint 2 (N m).
        tau_cmd: (k,) the controller's command (N m).
        stays_up: link 1 ends within 5 degrees of the set point and every state is finite.
    """

    t: np.ndarray
    x: np.ndarray
    tau2: np.ndarray
    tau_cmd: np.ndarray
    stays_up: bool


def push_response(plant, controller, x_eq, *, push_q1dot: float = 0.5, duration_s: float = 5.0,
                  dt: float = 0.0005, sample_s: float = 0.005) -> Response:
    """Simulate the closed loop from its set point after a push.

    The push is an initial link-1 velocity ``push_q1dot`` (rad/s) at ``t = 0``, as a hand
    would give (paper Sec. VII: "perturbing the robot by hand").

    Args:
        plant: the simulated :class:`~jaxacrobot.model.plant.Plant`.
        controller: the controller.
        x_eq: (n,) the set point as a plant state.
        push_q1dot: initial link-1 velocity (rad/s).
        duration_s: simulated time (s).
        dt: RK4 step (s).
        sample_s: spacing of the returned samples (s), a multiple of ``dt`` (rounded).

    Returns:
        :class:`Response`.
    """
    if not math.isfinite(push_q1dot):
        raise ValueError(f"push_q1dot: must be finite, got {push_q1dot!r}")
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"duration_s: must be > 0, got {duration_s!r}")
    n = plant.n_states
    steps = int(round(duration_s / dt))
    x0 = jnp.asarray(x_eq).at[2].add(push_q1dot)
    xi0 = jnp.concatenate([x0, controller.initial_state(x0)])
    F = closed_loop(plant, controller)
    xs = jax.jit(lambda xi: rollout(lambda s, _: F(s), xi, jnp.zeros((steps, 0)), dt))(xi0)
    every = max(1, int(round(sample_s / dt)))
    xs = xs[::every]
    tau_cmd = jax.vmap(lambda xi: controller.output(xi[n:], xi[:n]))(xs)
    tau2 = jax.vmap(lambda xi, u: plant.joint_torque(xi[:n], u))(xs, tau_cmd)
    xs = np.asarray(xs)
    stays_up = bool(np.all(np.isfinite(xs)) and abs(math.degrees(xs[-1, 0] - float(x_eq[0]))) <= 5.0)
    return Response(t=(np.arange(xs.shape[0]) * every * dt).round(6), x=xs[:, :n], tau2=np.asarray(tau2),
                    tau_cmd=np.asarray(tau_cmd), stays_up=stays_up)
