"""Parametrizations: unconstrained vectors ``theta`` -> designs (plant + controller).

A parametrization is a small frozen object with four methods, so new design spaces
(e.g. the Butterworth cutoffs of an H-infinity synthesis, whose ``build`` would return
a :class:`~jaxacrobot.control.controllers.LinearController`) plug into the same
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
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxacrobot._types import Array
from jaxacrobot.control.controllers import StateFeedback
from jaxacrobot.control.linearize import linearize
from jaxacrobot.control.lqr import lqr
from jaxacrobot.model.equilibria import upright
from jaxacrobot.model.params import AcrobotParams

__all__ = ["Design", "RadiusBounds", "LQRParametrization", "bounded", "unbounded"]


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
