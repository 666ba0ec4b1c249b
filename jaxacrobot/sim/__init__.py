"""Fixed-step integrators and rollouts."""

from jaxacrobot.sim.integrate import rk4_step as rk4_step
from jaxacrobot.sim.integrate import rollout as rollout
from jaxacrobot.sim.integrate import whole_steps as whole_steps
