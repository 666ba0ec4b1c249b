"""Controllers as pytrees, the closed loop they make with a plant, and their JSON form.

Every controller implements one small interface (:class:`Controller`), so simulations carry
a controller state from the start (empty for static state feedback):

* ``state_size``: number of controller states (static int);
* ``x_eq``, ``u_eq``: the set point of the measured plant states and the holding input;
* ``initial_state(x)``: controller state at the start of a run, ``(state_size,)``;
* ``output(z, x)``: the plant input ``u`` (N m for the Acrobot's joint torque);
* ``state_derivative(z, x)``: ``zdot``;
* ``direct_gain()``: the static map from the measured deviation to ``u`` (``-K`` of a state
  feedback, ``D`` of a dynamic controller), whose norm tuning constraints bound.

A controller measures the first ``len(x_eq)`` plant states: the 4 mechanical states for a
4-state design, all 5 for a design on the torque-lag model. States may carry a trailing batch
axis, ``x`` (n_plant, *batch) and ``z`` (state_size, *batch), the structure-of-arrays layout
of the tuning surrogate.

:func:`to_dict` / :func:`from_dict` are the one JSON form of a controller, shared by
``roa.json``, tuning results, ``jaxacrobot synth``'s ``controller.json`` and the runtime
artifact (whose numpy-only loader, :mod:`jaxacrobot.runtime.artifact`, reads the same keys)::

    {"kind": "state_feedback", "K": [n numbers], "x_eq": [n numbers], "u_eq": number}
    {"kind": "linear", "A": [[...]], "B": [[...]], "C": [[...]], "D": [[...]],
     "x_eq": [p numbers], "u_eq": number}
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax.numpy as jnp
import numpy as np

from jaxacrobot._pytree import is_traced, pytree
from jaxacrobot._types import Array
from jaxacrobot.spec import FieldError

__all__ = ["Controller", "StateFeedback", "LinearController", "Measured", "closed_loop", "to_dict", "from_dict",
           "CONTROLLER_KINDS"]

#: The ``kind`` values of the JSON form.
CONTROLLER_KINDS = ("state_feedback", "linear")


def _deviation(x: Array, x_eq: Array) -> Array:
    """Measured states minus the set point; ``x`` is (n_plant, *batch)."""
    n = x_eq.shape[0]
    return x[:n] - jnp.reshape(x_eq, (n,) + (1,) * (x.ndim - 1))


class Controller:
    """The interface every controller implements (see the module docstring)."""

    x_eq: Array
    u_eq: Array

    @property
    def state_size(self) -> int:
        raise NotImplementedError

    def initial_state(self, x: Array) -> Array:
        return jnp.zeros((self.state_size,) + x.shape[1:], dtype=x.dtype)

    def output(self, z: Array, x: Array) -> Array:
        raise NotImplementedError

    def state_derivative(self, z: Array, x: Array) -> Array:
        raise NotImplementedError

    def direct_gain(self) -> Array:
        raise NotImplementedError


@pytree
@dataclasses.dataclass(frozen=True)
class StateFeedback(Controller):
    """Static state feedback ``u = u_eq - K (x - x_eq)`` (docs/conventions.md sign convention).

    Attributes:
        K: (n,) or (1, n) gain, N m per state unit (rad, rad/s, N m); stored as (n,).
        x_eq: (n,) set point; the controller measures the first n plant states.
        u_eq: holding input at the set point (N m).
    """

    K: Array
    x_eq: Array
    u_eq: Array

    def __post_init__(self):
        if is_traced(self.K, self.x_eq, self.u_eq):
            return
        K = np.asarray(self.K, dtype=float)
        x_eq = np.asarray(self.x_eq, dtype=float)
        if K.ndim == 2 and K.shape[0] == 1:
            K = K[0]
        if K.ndim != 1:
            raise FieldError("StateFeedback", "K", f"expected shape (n,) or (1, n), got {np.shape(self.K)}")
        if x_eq.shape != K.shape:
            raise FieldError("StateFeedback", "x_eq", f"expected shape {K.shape} to match K, got {x_eq.shape}")
        if np.ndim(self.u_eq) != 0:
            raise FieldError("StateFeedback", "u_eq", f"expected a scalar, got shape {np.shape(self.u_eq)}")
        for name, v in (("K", K), ("x_eq", x_eq), ("u_eq", np.asarray(self.u_eq, dtype=float))):
            if not np.all(np.isfinite(v)):
                raise FieldError("StateFeedback", name, "must be finite")
        object.__setattr__(self, "K", jnp.asarray(K))
        object.__setattr__(self, "x_eq", jnp.asarray(x_eq))
        object.__setattr__(self, "u_eq", jnp.asarray(float(self.u_eq)))

    @property
    def state_size(self) -> int:
        return 0

    def output(self, z: Array, x: Array) -> Array:
        d = _deviation(x, self.x_eq)
        K = jnp.reshape(self.K, (-1,))
        # an unrolled sum rather than a reduction: stays elementwise (one fused
        # loop) in batched sweeps
        acc = K[0] * d[0]
        for i in range(1, K.shape[0]):
            acc = acc + K[i] * d[i]
        return self.u_eq - acc

    def state_derivative(self, z: Array, x: Array) -> Array:
        return z

    def direct_gain(self) -> Array:
        return -jnp.reshape(self.K, (1, -1))


@pytree
@dataclasses.dataclass(frozen=True)
class LinearController(Controller):
    """Dynamic linear controller, python-control lower-LFT convention ``u = K y``.

    ``y = x[:p] - x_eq`` (p = len(x_eq)), ``zdot = A z + B y``, ``u = u_eq + C z + D y``.

    Attributes:
        A: (k, k), B: (k, p), C: (1, k), D: (1, p) continuous-time matrices.
        x_eq: (p,) set point of the measured states.
        u_eq: holding input (N m).
    """

    A: Array
    B: Array
    C: Array
    D: Array
    x_eq: Array
    u_eq: Array

    def __post_init__(self):
        if is_traced(self.A, self.B, self.C, self.D, self.x_eq, self.u_eq):
            return
        A, B, C, D = (np.atleast_2d(np.asarray(m, dtype=float)) for m in (self.A, self.B, self.C, self.D))
        x_eq = np.asarray(self.x_eq, dtype=float)
        k, p = A.shape[0], x_eq.shape[0]
        for name, m, shape in (("A", A, (k, k)), ("B", B, (k, p)), ("C", C, (1, k)), ("D", D, (1, p))):
            if m.shape != shape:
                raise FieldError("LinearController", name, f"expected shape {shape}, got {m.shape}")
            if not np.all(np.isfinite(m)):
                raise FieldError("LinearController", name, "must be finite")
        for name, m in (("A", A), ("B", B), ("C", C), ("D", D)):
            object.__setattr__(self, name, jnp.asarray(m))
        object.__setattr__(self, "x_eq", jnp.asarray(x_eq))
        object.__setattr__(self, "u_eq", jnp.asarray(float(self.u_eq)))

    @property
    def state_size(self) -> int:
        return self.A.shape[0]

    def output(self, z: Array, x: Array) -> Array:
        y = _deviation(x, self.x_eq)
        return self.u_eq + (self.C @ z + self.D @ y)[0]

    def state_derivative(self, z: Array, x: Array) -> Array:
        return self.A @ z + self.B @ _deviation(x, self.x_eq)

    def direct_gain(self) -> Array:
        return self.D


@pytree(static=("measure", "n_plant_measured"))
@dataclasses.dataclass(frozen=True)
class Measured(Controller):
    """A controller fed a computed measurement ``y = measure(params, x)`` of the plant state.

    For designs whose states are not plant states: the 5-state LQR measures the joint torque
    ``tau2``, which the full pneumatic plant does not carry as a state but the robot senses as
    ``J(q2) F(P1, P2)`` from its chamber pressures (paper Sec. VI).

    Attributes:
        inner: the controller, designed on ``y``.
        params: pytree the measurement needs (e.g. the model parameters).
        measure: ``measure(params, x) -> y``, ``x`` (n_plant, *batch) -> (n_y, *batch);
            static (a module-level function, so sweeps reuse their compiled program).
        n_plant_measured: leading entries of the inner set point that are plant states.

    ``x_eq`` is the part of the inner set point that is plant states (what sweeps pad with
    and compare link 1 against).
    """

    inner: Controller
    params: object
    measure: Callable
    n_plant_measured: int = 4

    @property
    def x_eq(self) -> Array:
        return self.inner.x_eq[: self.n_plant_measured]

    @property
    def u_eq(self) -> Array:
        return self.inner.u_eq

    @property
    def state_size(self) -> int:
        return self.inner.state_size

    def initial_state(self, x: Array) -> Array:
        return self.inner.initial_state(self.measure(self.params, x))

    def output(self, z: Array, x: Array) -> Array:
        return self.inner.output(z, self.measure(self.params, x))

    def state_derivative(self, z: Array, x: Array) -> Array:
        return self.inner.state_derivative(z, self.measure(self.params, x))

    def direct_gain(self) -> Array:
        return self.inner.direct_gain()


def closed_loop(plant, controller: Controller) -> Callable[[Array], Array]:
    """Autonomous vector field of plant + controller on ``xi = [x, z]``.

    Args:
        plant: a :class:`~jaxacrobot.model.plant.Plant` (``vector_field(x, u)``, ``n_states``).
        controller: a :class:`Controller`.

    Returns:
        ``F(xi) -> xidot``, for ``xi`` of shape (n, *batch).
    """
    n_plant = plant.n_states

    def field(xi):
        x, z = xi[:n_plant], xi[n_plant:]
        u = controller.output(z, x)
        return jnp.concatenate([plant.vector_field(x, u), controller.state_derivative(z, x)])

    def static_field(xi):
        # no controller state: skip the empty slice and concatenation, which cost
        # XLA's CPU fusion ~9x in batched sweeps
        return plant.vector_field(xi, controller.output(xi[n_plant:], xi))

    return static_field if controller.state_size == 0 else field


def _matrix(m) -> list:
    return np.asarray(m, dtype=float).tolist()


def to_dict(controller: Controller) -> dict:
    """The JSON form of a state feedback or linear controller (see the module docstring).

    A :class:`Measured` controller is written as its inner controller, with a ``"measures"``
    entry naming the measurement function.
    """
    if isinstance(controller, Measured):
        return {**to_dict(controller.inner), "measures": controller.measure.__name__}
    if isinstance(controller, StateFeedback):
        body = {"kind": "state_feedback", "K": np.asarray(controller.K, dtype=float).ravel().tolist()}
    elif isinstance(controller, LinearController):
        body = {"kind": "linear", **{k: _matrix(getattr(controller, k)) for k in "ABCD"}}
    else:
        raise ValueError(f"controller: expected StateFeedback, LinearController or Measured, got "
                         f"{type(controller).__name__}")
    return {**body, "x_eq": np.asarray(controller.x_eq, dtype=float).ravel().tolist(),
            "u_eq": float(controller.u_eq)}


def from_dict(doc: dict) -> Controller:
    """A controller from its JSON form (:func:`to_dict`).

    Raises:
        ValueError: naming the key (``controller.kind``, ``controller.K``, ...) that is missing
            or wrong.
    """
    if not isinstance(doc, dict):
        raise ValueError(f"controller: expected an object, got {type(doc).__name__}")
    kind = doc.get("kind")
    if kind not in CONTROLLER_KINDS:
        raise ValueError(f"controller.kind: expected one of {', '.join(CONTROLLER_KINDS)}, got {kind!r}")
    keys = ("K",) if kind == "state_feedback" else tuple("ABCD")
    for k in (*keys, "x_eq", "u_eq"):
        if k not in doc:
            raise ValueError(f"controller.{k}: missing")
    try:
        if kind == "state_feedback":
            return StateFeedback(np.asarray(doc["K"], dtype=float), np.asarray(doc["x_eq"], dtype=float),
                                 float(doc["u_eq"]))
        return LinearController(*(np.asarray(doc[k], dtype=float) for k in "ABCD"),
                                np.asarray(doc["x_eq"], dtype=float), float(doc["u_eq"]))
    except FieldError as err:
        raise ValueError(f"controller.{err.path}: {err.message}") from None
    except (TypeError, ValueError) as err:
        raise ValueError(f"controller: {err}") from None
