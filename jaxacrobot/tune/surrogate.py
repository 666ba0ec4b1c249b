"""A smooth surrogate of the number of initial conditions a design brings to rest.

Each initial condition of the training grid is simulated on the closed loop (plant +
controller state) with fixed-step RK4, at a coarser step and for at most the criteria's
horizon; its *margin* is

    m = log(rho^2) - log(V(x_T) + floor),
    V(x) = dq1^2 + dq2^2 + w^2 (dq1dot^2 + dq2dot^2),

the log-ratio of a fixed quadratic measure of the final deviation from the set point
to the level ``rho^2`` (``rho`` = the criteria's 5 degree tolerance). ``m > 0`` means
"at rest near the set point at the end of the run" (the hard count); the soft count is
``sum sigmoid(m / T)`` with a temperature ``T`` that the optimizer anneals (``score =
"final"``), or the sum of the time averages of ``sigmoid(m(x_t) / T)``, the fraction of
the horizon each run spends at rest (``score = "dwell"``). A converging run has ``log V``
falling linearly in time, so its margin grows with the horizon; runs far on either side
of the basin's edge saturate the sigmoid and carry little gradient.

Differentiability and safety:

* the scan over steps is split into chunks, each wrapped in ``jax.checkpoint``, so a
  reverse pass stores one state per chunk and recomputes inside it (memory grows with
  ``horizon / (dt * chunk) + chunk``, not with the step count);
* a run is *frozen* (marked diverged, its state held) the step it leaves a box:
  ``|dq1|`` beyond ``limit_deg`` (the paper's 720 degrees, the exact criterion), a joint
  speed beyond ``speed_limit`` (an overflow guard only), or a non-finite value. ``q2`` is
  not boxed: the criteria do not limit it, and runs that wind link 2 round many times
  do come to rest (Spong's designs have such runs). The step is computed from a safe
  state (the set point) for frozen runs and the result discarded with ``jnp.where``, so
  no inf or NaN is produced in the forward pass nor multiplied into the backward pass;
  inside the box one RK4 step cannot overflow (``q2`` grows at most at the speed limit);
* ``V`` has a floor, so ``log`` is finite at the set point itself.

See docs/tune.md for the surrogate's fidelity measured against the exact sweep;
exactness comes from the verification sweep every run ends with.
"""

import dataclasses
import math
from typing import Literal, NamedTuple

import jax
import jax.numpy as jnp

from jaxacrobot._types import Array
from jaxacrobot.control.controllers import closed_loop
from jaxacrobot.sim.integrate import rk4_step
from jaxacrobot.spec import FieldError

__all__ = ["SurrogateSpec", "Margins", "margins", "soft_fraction", "hard_fraction"]

_FLOOR = 1e-12  # V floor relative to rho^2: margins are at most log(1e12) = 27.6


@dataclasses.dataclass(frozen=True)
class SurrogateSpec:
    """How the surrogate simulates and scores (all static).

    Attributes:
        dt: RK4 step (s).
        horizon_s: simulated time (s); a whole number of chunks of steps.
        chunk: steps per checkpointed chunk.
        level_deg: ``rho``, the deviation counted as "at rest" (deg); a tuning config's
            default is the criteria's tolerance.
        velocity_weight_s: ``w``, the weight of the joint speeds in ``V`` (s).
        limit_deg: ``|dq1|`` beyond this freezes a run as diverged (deg): a tuning run takes
            the criteria's limit (not a config key of its own).
        speed_limit: joint speeds beyond this freeze a run as diverged (rad/s); only an
            overflow guard, far above the speeds of runs that come to rest.
        score: ``"final"``: the soft count is ``sum sigmoid(m / T)`` of the final margin;
            ``"dwell"``: it is the sum over runs of the time-averaged
            ``sigmoid(m(x_t) / T)``, the fraction of the horizon spent at rest (see the
            module docstring). Either way the hard count is ``#(m > 0)`` of the final margin.
    """

    dt: float = 0.01
    horizon_s: float = 8.0
    chunk: int = 40
    level_deg: float = 5.0
    velocity_weight_s: float = 0.25
    limit_deg: float = dataclasses.field(default=720.0, metadata={"config": False})
    speed_limit: float = 1000.0
    score: Literal["final", "dwell"] = "final"

    @property
    def steps(self) -> int:
        return int(round(self.horizon_s / self.dt))

    def __post_init__(self):
        for name in ("dt", "horizon_s", "level_deg", "velocity_weight_s", "limit_deg", "speed_limit"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise FieldError("SurrogateSpec", name, f"must be a finite number > 0, got {v!r}")
        if not (isinstance(self.chunk, int) and self.chunk >= 1):
            raise FieldError("SurrogateSpec", "chunk", f"must be an integer >= 1, got {self.chunk!r}")
        steps = self.horizon_s / self.dt
        if abs(steps - round(steps)) > 1e-9 * steps:
            raise FieldError("SurrogateSpec", "dt", f"the horizon {self.horizon_s:g} s is not a whole number of steps")
        if self.score not in ("final", "dwell"):
            raise FieldError("SurrogateSpec", "score", f"expected \"final\" or \"dwell\", got {self.score!r}")
        if self.steps % self.chunk:
            raise FieldError("SurrogateSpec", "chunk", f"{self.chunk} does not divide the {self.steps} steps of the horizon")


class Margins(NamedTuple):
    """Per-initial-condition outcome of the surrogate simulation.

    Attributes:
        margin: (N,) ``log(rho^2) - log(V(x_T) + floor)``; > 0 counts as at rest.
        diverged: (N,) bool, frozen by the box before the horizon.
        dwell: (N,) time average of ``sigmoid(m(x_t) / T)`` over the steps (``score =
            "dwell"``), else the final ``sigmoid(m / T)``; in [0, 1].
    """

    margin: Array
    diverged: Array
    dwell: Array


def margins(plant, controller, x0s: Array, spec: SurrogateSpec, temperature: Array = 1.0) -> Margins:
    """Simulate every initial condition and score its final state.

    Pure and un-jitted (the caller jits); differentiable in the plant's parameters and the
    controller (reverse mode through checkpointed chunks).

    Args:
        plant: a :class:`~jaxacrobot.model.plant.Plant`, simulated in the trailing-batch layout
            (states (n_plant, N), inputs (N,)).
        controller: a controller of :mod:`jaxacrobot.control.controllers`; its ``x_eq``
            is the set point.
        x0s: (N, n_plant) initial plant states.
        spec: the surrogate's settings.
        temperature: () sigmoid temperature of ``dwell`` (margin units).

    Returns:
        :class:`Margins`.
    """
    x0s = jnp.asarray(x0s)
    n_plant = x0s.shape[1]
    x_eq = jnp.asarray(controller.x_eq)
    n_meas = x_eq.shape[0]
    F = closed_loop(plant, controller)
    xs0 = x0s.T  # structure of arrays: (n_plant, N)
    xi0 = jnp.concatenate([xs0, controller.initial_state(xs0)], axis=0)
    # set point of the whole closed loop (unmeasured plant states from the first IC)
    x_set = jnp.concatenate([x_eq, xs0[n_meas:, 0]]) if n_plant > n_meas else x_eq
    xi_set = jnp.concatenate([x_set, jnp.zeros(controller.state_size, dtype=x_set.dtype)])
    # the mechanical set point the margin measures from: a controller measuring fewer than the
    # 4 mechanical states (an output feedback of q1, q2) is at rest there, velocities zero
    x_ref = x_eq[:4] if n_meas >= 4 else jnp.concatenate([x_eq, jnp.zeros(4 - n_meas, dtype=x_eq.dtype)])
    lim = math.radians(spec.limit_deg)
    dt = spec.dt

    w2 = spec.velocity_weight_s**2
    rho2 = math.radians(spec.level_deg) ** 2

    def margin_of(xi):
        d = xi[:4] - x_ref[:, None]
        V = d[0] ** 2 + d[1] ** 2 + w2 * (d[2] ** 2 + d[3] ** 2)
        return math.log(rho2) - jnp.log(V + _FLOOR * rho2)

    def step(carry, _):
        xi, frozen, dwell = carry
        safe = jnp.where(frozen[None, :], xi_set[:, None], xi)
        nxt = rk4_step(lambda s, _u: F(s), safe, None, dt)
        # comparisons are False on NaN: test the complement of "inside the box"
        inside = ((jnp.abs(nxt[0] - x_eq[0]) <= lim)
                  & (jnp.abs(nxt[2]) <= spec.speed_limit) & (jnp.abs(nxt[3]) <= spec.speed_limit)
                  & jnp.all(jnp.isfinite(nxt), axis=0))
        frozen = frozen | ~inside
        xi = jnp.where(frozen[None, :], xi, nxt)
        if spec.score == "dwell":
            dwell = dwell + jax.nn.sigmoid(margin_of(xi) / temperature)
        return (xi, frozen, dwell), None

    @jax.checkpoint
    def chunk(carry):
        carry, _ = jax.lax.scan(step, carry, None, length=spec.chunk)
        return carry

    carry0 = (xi0, jnp.zeros(x0s.shape[0], dtype=bool), jnp.zeros(x0s.shape[0], dtype=xi0.dtype))
    (xi, frozen, dwell), _ = jax.lax.scan(lambda c, _: (chunk(c), None), carry0, None,
                                          length=spec.steps // spec.chunk)
    margin = margin_of(xi)
    dwell = dwell / spec.steps if spec.score == "dwell" else jax.nn.sigmoid(margin / temperature)
    return Margins(margin, frozen, dwell)


def soft_fraction(margin: Array, temperature: Array) -> Array:
    """Mean of ``sigmoid(margin / temperature)``: the smooth fraction at rest."""
    return jnp.mean(jax.nn.sigmoid(margin / temperature))


def hard_fraction(margin: Array) -> Array:
    """Fraction with ``margin > 0`` (the surrogate's own hard count, no gradient)."""
    return jnp.mean((jax.lax.stop_gradient(margin) > 0).astype(margin.dtype))
