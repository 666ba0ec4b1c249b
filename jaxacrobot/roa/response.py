"""Fig. 9-style time responses: the closed loop after a hand-like push."""

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxacrobot.roa.sweep import step_batch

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


@functools.partial(jax.jit, static_argnums=3)
def _advance(plant, controller, comps, steps, dt):
    return jax.lax.fori_loop(0, steps, lambda _, c: step_batch(plant, controller, c, dt), comps)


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
    every = max(1, int(round(sample_s / dt)))
    # the sweep's own step map (roa.step_batch, a batch of one), advanced one sample at a time
    # from the host: a small compiled loop instead of one scan over the whole horizon, whose
    # compile under the CLI's XLA options grew past 24 GB for the robot's loops
    comps = tuple(xi0[i][None] for i in range(xi0.shape[0]))
    samples = [comps]
    for _ in range(steps // every):
        comps = _advance(plant, controller, comps, every, dt)
        samples.append(comps)
    xs = jnp.stack([jnp.concatenate(c) for c in samples])
    tau_cmd = jax.vmap(lambda xi: controller.output(xi[n:], xi[:n]))(xs)
    tau2 = jax.vmap(lambda xi, u: plant.joint_torque(xi[:n], u))(xs, tau_cmd)
    xs = np.asarray(xs)
    stays_up = bool(np.all(np.isfinite(xs)) and abs(math.degrees(xs[-1, 0] - float(x_eq[0]))) <= 5.0)
    return Response(t=(np.arange(xs.shape[0]) * every * dt).round(6), x=xs[:, :n], tau2=np.asarray(tau2),
                    tau_cmd=np.asarray(tau_cmd), stays_up=stays_up)
