"""Parametrizations: unconstrained vectors ``theta`` -> designs (plant + controller).

A parametrization is a small frozen object with four methods, so design spaces
(the LQR weights and wheel radius of :class:`LQRParametrization`, the Butterworth cutoffs
of the robot's H-infinity synthesis of :class:`HinfCutoffs`, whose ``build`` returns a
:class:`~jaxacrobot.control.controllers.LinearController`) plug into the same
objective, optimizer loop, random search and exact verification:

* ``init() -> theta``: the starting point, a flat dict ``name -> ()`` float array;
* ``build(theta) -> Design``: pure JAX, differentiable in ``theta``;
* ``describe(theta) -> dict``: JSON-ready physical values (weights, radius, gain);
* ``bounds() -> dict``: ``name -> (lo, hi)`` sampling box of the random search in
  ``theta`` units.

``theta`` holds only the tuned quantities, each an unconstrained scalar: logs of the
LQR weights, and a logit for a bounded wheel radius ``r = r_min + (r_max - r_min)
sigmoid(z)``. Note that the LQR gain depends on ``Q / R`` only, so tuning every Q entry
and R leaves one direction flat; it does no harm to Adam and is kept so that any
subset can be tuned.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxacrobot._types import Array
from jaxacrobot.control.controllers import LinearController, StateFeedback
from jaxacrobot.control.linearize import linearize
from jaxacrobot.control.lqr import lqr
from jaxacrobot.model.equilibria import equilibrium, upright
from jaxacrobot.model.params import AcrobotParams

__all__ = ["Design", "RadiusBounds", "LQRParametrization", "HinfCutoffs", "bounded", "unbounded"]


class Design(NamedTuple):
    """A plant and its controller.

    Attributes:
        acrobot: rigid-body parameters (``r`` may be traced).
        controller: a controller of :mod:`jaxacrobot.control.controllers`.
        ok: () bool, the synthesis succeeded (e.g. :func:`~jaxacrobot.control.lqr` ``ok``).
    """

    acrobot: AcrobotParams
    controller: object
    ok: Array


class RadiusBounds(NamedTuple):
    """Open interval of the tuned wheel radius (m)."""

    r_min: float
    r_max: float


def bounded(z: Array, lo: float, hi: float) -> Array:
    """``lo + (hi - lo) sigmoid(z)``: an unconstrained scalar mapped into ``(lo, hi)``."""
    return lo + (hi - lo) * jax.nn.sigmoid(z)


def unbounded(v: float, lo: float, hi: float) -> float:
    """Inverse of :func:`bounded` for ``lo < v < hi``."""
    s = (v - lo) / (hi - lo)
    if not 0.0 < s < 1.0:
        raise ValueError(f"value {v!r} is not strictly inside ({lo!r}, {hi!r})")
    return math.log(s / (1.0 - s))


_Q_NAMES = ("log_q1", "log_q2", "log_q1dot", "log_q2dot")


@dataclasses.dataclass(frozen=True)
class LQRParametrization:
    """LQR on the upright linearization: diagonal ``Q``, scalar ``R``, optionally ``r``.

    Attributes:
        base: plant parameters; ``base.r`` is the radius when ``radius`` is None and the
            starting radius otherwise.
        q_diag: (4,) starting diagonal of ``Q`` for ``[q1, q2, q1dot, q2dot]`` (> 0).
        R: starting input weight (> 0).
        tune_q: indices of the ``Q`` entries tuned (logs); the others stay fixed.
        tune_R: tune ``log R``.
        radius: bounds of a tuned wheel radius, or None to keep ``base.r``.
        log_spread: half-width of the random search box around the start, in natural-log
            units of the weights (``e^2 = 7.4x`` by default).
    """

    base: AcrobotParams
    q_diag: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    R: float = 1.0
    tune_q: tuple[int, ...] = (0, 1, 2, 3)
    tune_R: bool = True
    radius: RadiusBounds | None = None
    log_spread: float = 2.0

    def __post_init__(self):
        if len(self.q_diag) != 4 or not all(q > 0 for q in self.q_diag):
            raise ValueError(f"q_diag: expected 4 numbers > 0, got {self.q_diag!r}")
        if not self.R > 0:
            raise ValueError(f"R: must be > 0, got {self.R!r}")
        if len(set(self.tune_q)) != len(self.tune_q) or not all(i in range(4) for i in self.tune_q):
            raise ValueError(f"tune_q: expected distinct indices in 0..3, got {self.tune_q!r}")
        if self.radius is not None:
            lo, hi = self.radius
            if not 0.0 <= lo < hi:
                raise ValueError(f"radius: expected 0 <= r_min < r_max, got {self.radius!r}")
            unbounded(float(self.base.r), lo, hi)  # the start must lie strictly inside
        if not self.names():
            raise ValueError("nothing to tune: give tune_q, tune_R or radius")

    def names(self) -> tuple[str, ...]:
        """Names of the entries of ``theta``, in order."""
        out = [_Q_NAMES[i] for i in sorted(self.tune_q)]
        if self.tune_R:
            out.append("log_R")
        if self.radius is not None:
            out.append("r_logit")
        return tuple(out)

    def init(self) -> dict[str, Array]:
        theta = {_Q_NAMES[i]: math.log(self.q_diag[i]) for i in self.tune_q}
        if self.tune_R:
            theta["log_R"] = math.log(self.R)
        if self.radius is not None:
            theta["r_logit"] = unbounded(float(self.base.r), *self.radius)
        return {k: jnp.asarray(v, dtype=jnp.float64) for k, v in theta.items()}

    def bounds(self) -> dict[str, tuple[float, float]]:
        start = {k: float(v) for k, v in self.init().items()}
        box = {k: (v - self.log_spread, v + self.log_spread) for k, v in start.items()}
        if self.radius is not None:
            # uniform in r over the middle 98 % of its interval
            lo, hi = self.radius
            box["r_logit"] = (unbounded(lo + 0.01 * (hi - lo), lo, hi), unbounded(hi - 0.01 * (hi - lo), lo, hi))
        return box

    def weights(self, theta: dict[str, Array]) -> tuple[Array, Array, Array]:
        """``(q_diag (4,), R (), r ())`` of ``theta``."""
        q = jnp.asarray(self.q_diag, dtype=jnp.float64)
        for i in self.tune_q:
            q = q.at[i].set(jnp.exp(theta[_Q_NAMES[i]]))
        R = jnp.exp(theta["log_R"]) if self.tune_R else jnp.asarray(self.R, dtype=jnp.float64)
        if self.radius is None:
            r = jnp.asarray(self.base.r, dtype=jnp.float64)
        else:
            r = bounded(theta["r_logit"], *self.radius)
        return q, R, r

    def build(self, theta: dict[str, Array]) -> Design:
        q, R, r = self.weights(theta)
        p = _with_radius(self.base, r)
        x_eq, u_eq = upright(p)
        A, B = linearize(p, x_eq, u_eq)
        res = lqr(A, B, jnp.diag(q), jnp.reshape(R, (1, 1)))
        return Design(p, StateFeedback(res.K[0], x_eq, u_eq), res.ok)

    def describe(self, theta: dict[str, Array]) -> dict:
        q, R, r = (np.asarray(v) for v in self.weights(theta))
        d = self.build(theta)
        return {
            "Q_diag": [float(v) for v in q],
            "R": float(R),
            "r": float(r),
            "K": [float(v) for v in np.asarray(d.controller.K)],
            "gain_norm": float(np.linalg.norm(np.asarray(d.controller.K))),
            "lqr_ok": bool(d.ok),
        }


def _with_radius(p: AcrobotParams, r: Array) -> AcrobotParams:
    """``p`` with a (possibly traced) radius; rebuilt through the pytree, not ``__init__``."""
    leaves, treedef = jax.tree_util.tree_flatten(p)
    names = [f.name for f in dataclasses.fields(AcrobotParams) if f.name != "actuator"]
    leaves = list(leaves)
    leaves[names.index("r")] = r
    return jax.tree_util.tree_unflatten(treedef, leaves)


_CUTOFFS = ("fc1", "fc2", "fh", "fn")


@dataclasses.dataclass(frozen=True)
class HinfCutoffs:
    """The Butterworth cutoffs of the robot's H-infinity design (docs/hinf.md), in log space.

    ``theta`` holds ``log_<name>`` (natural log of the cutoff in Hz) for the tuned names of
    ``fc1, fc2`` (low-pass weights on dq1, dq2), ``fh`` (high-pass weight on dtau2) and
    ``fn`` (high-pass noise weights); gains and orders stay at
    :class:`~jaxacrobot.control.weights.Weights`' defaults. ``build`` runs the Sec. V
    pipeline in pure JAX: the uncertainty model over ``q1_range_deg`` (computed once, it
    does not depend on ``theta``), the weighted generalized plant, and
    :func:`~jaxacrobot.control.hinf.hinfsyn` (gradient at the held level ``(1 + margin)
    gamma_opt``, dgamma_opt/dtheta ignored), and places the 19-state controller at
    ``q1_deg`` with its equilibrium and holding torque, as :func:`jaxacrobot.synth.hinf_controller`
    does. A failed synthesis (``ok`` False, NaN-filled under ``jit``) returns the zero
    controller (``u = u_eq``) with ``ok`` False, so nothing non-finite reaches the simulation
    or its tangents.

    Attributes:
        base: the robot model (``model.robot()``).
        q1_deg: the set point (deg) the controller is placed at.
        start: starting cutoffs ``(fc1, fc2, fh, fn)`` (Hz), > 0.
        tune: names of the tuned cutoffs (a subset of ``fc1, fc2, fh, fn``, in that order).
        q1_range_deg: set-point range of the uncertainty model (deg).
        points: linearizations of the uncertainty model.
        margin: the controller's level above ``gamma_opt``.
        gamma_range: ``(gamma_min, gamma_max)`` of the bisection.
        rtol: the bisection's relative accuracy of ``gamma_opt``.
        log_spread: random-search box half-width around the start (natural log of Hz).
        gamma: synthesize at this fixed level instead of ``(1 + margin) gamma_opt`` (no
            bisection; ``ok`` is False where it is not achievable). The gradient at the held
            level equals the gradient with ``gamma`` fixed there, which is how the tests
            compare it with finite differences.
    """

    base: AcrobotParams
    q1_deg: float = 45.0
    start: tuple[float, float, float, float] = (1.0, 1.0, 2.0, 10.0)
    tune: tuple[str, ...] = ("fc1", "fc2", "fh")
    q1_range_deg: tuple[float, float] = (30.0, 60.0)
    points: int = 7
    margin: float = 0.01
    gamma_range: tuple[float, float] = (1e-6, 1e6)
    rtol: float = 1e-7
    log_spread: float = 1.0
    gamma: float | None = None

    #: the random search simulates every draw (a synthesis costs as much as a simulation)
    precheck = False
    #: the surrogate runs on one device: jitted with the synthesis and sharded over 2 host
    #: devices it hung (every thread idle, as docs/hinf.md "Large vmaps on CPU" describes)
    max_devices = 1

    def __post_init__(self):
        if len(self.start) != 4 or not all(v > 0 for v in self.start):
            raise ValueError(f"start: expected 4 cutoffs > 0 (Hz), got {self.start!r}")
        if not self.tune or len(set(self.tune)) != len(self.tune) or not all(n in _CUTOFFS for n in self.tune):
            raise ValueError(f"tune: expected distinct names of {', '.join(_CUTOFFS)}, got {self.tune!r}")
        if getattr(self.base, "actuator", None) is None:
            raise ValueError("base: the H-infinity cutoffs need the robot model (model.robot())")

    def names(self) -> tuple[str, ...]:
        return tuple(f"log_{n}" for n in _CUTOFFS if n in self.tune)

    def init(self) -> dict[str, Array]:
        return {f"log_{n}": jnp.asarray(math.log(v), dtype=jnp.float64)
                for n, v in zip(_CUTOFFS, self.start) if n in self.tune}

    def bounds(self) -> dict[str, tuple[float, float]]:
        return {k: (float(v) - self.log_spread, float(v) + self.log_spread) for k, v in self.init().items()}

    def cutoffs(self, theta: dict[str, Array]) -> dict[str, Array]:
        """``{fc1, fc2, fh, fn}`` (Hz) of ``theta``."""
        return {n: (jnp.exp(theta[f"log_{n}"]) if n in self.tune else jnp.asarray(v, dtype=jnp.float64))
                for n, v in zip(_CUTOFFS, self.start)}

    def uncertainty(self):
        return _uncertainty(self.base, self.q1_range_deg, self.points)

    def synthesize(self, theta: dict[str, Array]):
        """``(HinfResult, generalized plant)`` of ``theta`` (pure JAX)."""
        from jaxacrobot.control.hinf import hinfsyn
        from jaxacrobot.control.uncertain import generalized_plant
        from jaxacrobot.control.weights import Weights

        P = generalized_plant(self.uncertainty(), Weights(**self.cutoffs(theta)))
        lo, hi = self.gamma_range
        return hinfsyn(P, nmeas=4, ncon=1, gamma=self.gamma, margin=self.margin, gamma_min=lo, gamma_max=hi,
                       rtol=self.rtol), P

    def build(self, theta: dict[str, Array]) -> Design:
        res, _ = self.synthesize(theta)
        ok = jnp.asarray(res.ok)
        mats = tuple(jnp.where(ok, m, 0.0) for m in res.controller)  # select: NaNs never enter
        x4, tau = equilibrium(self.base, math.radians(self.q1_deg))
        return Design(self.base, LinearController(*mats, x4, tau), ok)

    def describe(self, theta: dict[str, Array]) -> dict:
        res, _ = self.synthesize({k: jnp.asarray(v) for k, v in theta.items()})
        return {
            "cutoffs_hz": {n: float(v) for n, v in self.cutoffs(theta).items()},
            "gamma_opt": float(res.gamma_opt),
            "gamma": float(res.gamma),
            "hinf_ok": bool(res.ok),
            "order": int(np.asarray(res.controller[0]).shape[0]),
        }


@functools.lru_cache(maxsize=8)
def _uncertainty(p: AcrobotParams, q1_range_deg: tuple, points: int):
    from jaxacrobot.control.uncertain import uncertain_linearization

    lo, hi = (math.radians(v) for v in q1_range_deg)
    with jax.ensure_compile_time_eval():
        unc = uncertain_linearization(p, lo, hi, points)
    return jax.tree_util.tree_map(np.asarray, unc)
