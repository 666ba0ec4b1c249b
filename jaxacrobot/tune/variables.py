"""Design variables: any field of the candidate design, by name, in unconstrained coordinates.

A tuning run varies fields of a :class:`Candidate` -- the model and the controller design --
named by their paths (``"model.r"``, ``"controller.Q[0]"``, ``"controller.R"``,
``"controller.weights.fh"``, ``"model.actuator.linkage.C"``). Each :class:`Variable` maps its
field to an unconstrained scalar ``theta``:

* ``"log"``: ``theta = ln v`` (positive quantities: weights, cutoffs, lengths, masses);
* ``"linear"``: ``theta = v``;
* ``"bounded"``: ``v = lo + (hi - lo) sigmoid(theta)``, strictly inside ``(lo, hi)``.

:class:`Parametrization` holds the starting candidate and the variables; ``theta`` is a tuple
of () arrays in the variables' order (the order the random search draws in), and
``candidate_at(theta)`` rebuilds the candidate with :func:`jaxacrobot.spec.replace_paths` (every
object on the way rebuilt once, with all of its new fields) -- one name from the config to the
gradient, no re-packing on the way.

A path that names a list or a matrix (``"controller.A"`` of an output-feedback design,
``"controller.Q"``, ``"controller.K"``) stands for every entry: :class:`Parametrization`
expands it into one variable per number, in row-major order (``controller.A[0][0]``,
``controller.A[0][1]``, ...), each with the table's scale, bounds and spreads.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from jaxacrobot._types import Array
from jaxacrobot.control.designs import Design
from jaxacrobot.model.params import AcrobotParams
from jaxacrobot.model.presets import PRESETS
from jaxacrobot.spec import FieldError, get_path, parse_path, replace_paths

__all__ = ["Variable", "Candidate", "Parametrization", "bounded", "unbounded"]


def bounded(z: Array, lo: float, hi: float) -> Array:
    """``lo + (hi - lo) sigmoid(z)``: an unconstrained scalar mapped into ``(lo, hi)``."""
    return lo + (hi - lo) * jax.nn.sigmoid(z)


def unbounded(v: float, lo: float, hi: float) -> float:
    """Inverse of :func:`bounded` for ``lo < v < hi``."""
    s = (v - lo) / (hi - lo)
    if not 0.0 < s < 1.0:
        raise ValueError(f"value {v!r} is not strictly inside ({lo!r}, {hi!r})")
    return math.log(s / (1.0 - s))


@dataclasses.dataclass(frozen=True)
class Variable:
    """One tuned field (the config's ``[[variable]]`` tables).

    Attributes:
        path: the field's path in the candidate (``"model.r"``, ``"controller.Q[0]"``).
        scale: ``"log"``, ``"linear"`` or ``"bounded"`` (see the module docstring).
        lo, hi: the open interval of a ``"bounded"`` variable (its start must lie inside).
        spread: the random search's box half-width around the start, in ``theta`` units
            (``"log"``: natural-log units, ``e^2 = 7.4x`` for 2); a ``"bounded"`` variable is
            drawn uniformly over the middle 98 % of its interval instead.
        relative_spread: ``"linear"`` only: a part of the half-width proportional to the
            start, ``spread + relative_spread |start|`` (for entries of a matrix whose
            magnitudes differ: each moves in proportion to its own size, and ``spread`` keeps
            a zero entry's box open).
    """

    path: str
    scale: Literal["log", "linear", "bounded"] = "log"
    lo: float | None = None
    hi: float | None = None
    spread: float = 2.0
    relative_spread: float = 0.0

    def __post_init__(self):
        try:
            parse_path(self.path)
        except ValueError as err:
            raise FieldError("Variable", "path", str(err)) from None
        if not (isinstance(self.path, str) and self.path.split(".")[0].split("[")[0] in ("model", "controller")):
            raise FieldError("Variable", "path", f"expected a path under model. or controller., got {self.path!r}")
        if self.scale not in ("log", "linear", "bounded"):
            raise FieldError("Variable", "scale", f"expected 'log', 'linear' or 'bounded', got {self.scale!r}")
        if self.scale == "bounded":
            if self.lo is None or self.hi is None or not self.lo < self.hi:
                raise FieldError("Variable", "hi", f"a bounded variable needs lo < hi, got lo = {self.lo!r}, "
                                 f"hi = {self.hi!r}")
        elif self.lo is not None or self.hi is not None:
            raise FieldError("Variable", "lo", f"lo and hi belong to scale = \"bounded\", not {self.scale!r}")
        if not (math.isfinite(self.spread) and self.spread > 0):
            raise FieldError("Variable", "spread", f"must be > 0, got {self.spread!r}")
        if not (math.isfinite(self.relative_spread) and self.relative_spread >= 0):
            raise FieldError("Variable", "relative_spread", f"must be >= 0, got {self.relative_spread!r}")
        if self.relative_spread and self.scale != "linear":
            raise FieldError("Variable", "relative_spread", f"belongs to scale = \"linear\", not {self.scale!r}")

    def to_theta(self, v: float) -> float:
        """The unconstrained coordinate of a concrete value."""
        if self.scale == "log":
            if not v > 0:
                raise ValueError(f"{self.path}: a log-scale variable needs a value > 0, got {v!r}")
            return math.log(v)
        if self.scale == "bounded":
            try:
                return unbounded(v, self.lo, self.hi)
            except ValueError:
                raise ValueError(f"{self.path}: the start {v!r} must lie strictly inside "
                                 f"({self.lo!r}, {self.hi!r})") from None
        return float(v)

    def from_theta(self, t: Array) -> Array:
        """The field's value at ``theta`` (pure JAX)."""
        if self.scale == "log":
            return jnp.exp(t)
        if self.scale == "bounded":
            return bounded(t, self.lo, self.hi)
        return t

    def box(self, start: float) -> tuple[float, float]:
        """The random search's sampling interval in ``theta`` units."""
        if self.scale == "bounded":
            w = self.hi - self.lo
            return unbounded(self.lo + 0.01 * w, self.lo, self.hi), unbounded(self.hi - 0.01 * w, self.lo, self.hi)
        half = self.spread + self.relative_spread * abs(start)
        return start - half, start + half


@dataclasses.dataclass(frozen=True, kw_only=True)
class Candidate:
    """What a tuning run varies: the model and the controller design.

    Attributes:
        model: the design model (config presets ``spong``, ``wheeled``, ``robot``).
        controller: the controller design.
    """

    model: AcrobotParams = dataclasses.field(metadata={"presets": PRESETS})
    controller: Design


@dataclasses.dataclass(frozen=True)
class Parametrization:
    """The starting candidate and the variables tuned in it.

    Attributes:
        candidate: the start.
        variables: the tuned fields, in ``theta`` order.
    """

    candidate: Candidate
    variables: tuple[Variable, ...]

    def __post_init__(self):
        if not self.variables:
            raise FieldError("", "variable", "nothing to tune: give at least one [[variable]]")
        # a path naming a list or a matrix stands for each of its entries
        expanded, origin = [], []
        for i, v in enumerate(self.variables):
            try:
                value = get_path(self.candidate, v.path)
            except ValueError as err:
                raise FieldError("", f"variable[{i}].path", str(err).split(": ", 1)[1]) from None
            paths = _entry_paths(v.path, value) if isinstance(value, (tuple, list)) else [v.path]
            if not paths:
                raise FieldError("", f"variable[{i}].path", f"{v.path} has no entries")
            expanded += [v if p == v.path else dataclasses.replace(v, path=p) for p in paths]
            origin += [i] * len(paths)
        object.__setattr__(self, "variables", tuple(expanded))
        seen = set()
        for v, i in zip(self.variables, origin):
            if v.path in seen:
                raise FieldError("", f"variable[{i}].path", f"{v.path!r} given twice")
            seen.add(v.path)
            value = get_path(self.candidate, v.path)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
                raise FieldError("", f"variable[{i}].path", f"{v.path} is not a number (got {value!r})")
            try:
                v.to_theta(float(value))
            except ValueError as err:
                key = "lo" if v.scale == "bounded" else "scale"
                raise FieldError("", f"variable[{i}].{key}", str(err)) from None

    @property
    def names(self) -> tuple[str, ...]:
        """The variables' paths, in ``theta`` order."""
        return tuple(v.path for v in self.variables)

    def start(self) -> tuple[float, ...]:
        """The start's field values."""
        return tuple(float(get_path(self.candidate, v.path)) for v in self.variables)

    def init(self) -> tuple[Array, ...]:
        """``theta`` of the start."""
        return tuple(jnp.asarray(v.to_theta(s), dtype=jnp.float64) for v, s in zip(self.variables, self.start()))

    def bounds(self) -> tuple[tuple[float, float], ...]:
        """The random search's box, per variable, in ``theta`` units."""
        return tuple(v.box(float(t)) for v, t in zip(self.variables, self.init()))

    def values(self, theta) -> tuple[Array, ...]:
        """The tuned fields' values at ``theta``."""
        return tuple(v.from_theta(t) for v, t in zip(self.variables, theta))

    def candidate_at(self, theta) -> Candidate:
        """The candidate with every variable's field set from ``theta`` (traceable)."""
        return replace_paths(self.candidate, [(v.path, value) for v, value in zip(self.variables, self.values(theta))])

    def index(self, path: str) -> int:
        """The position of ``path`` in ``theta``."""
        return self.names.index(path)


def _entry_paths(path: str, value) -> list[str]:
    """``path[i]...`` of every entry of a nested list, row-major."""
    out = []
    for i, item in enumerate(value):
        sub = f"{path}[{i}]"
        out += _entry_paths(sub, item) if isinstance(item, (tuple, list)) else [sub]
    return out
