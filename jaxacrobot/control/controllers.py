"""Controllers as pytrees, and the closed loop they make with a plant.

Every controller implements the same small interface, so simulations carry a
controller state from the start (empty for static state feedback):

* ``state_size``: number of controller states (static int).
* ``initial_state(x)``: controller state at the start of a run, ``(state_size,)``.
* ``output(z, x)``: the plant input ``u`` (N m for the Acrobot's joint torque).
* ``state_derivative(z, x)``: ``zdot``.

A controller measures the first ``len(x_eq)`` plant states: the 4 mechanical
states for a 4-state design, all 5 for a design on the torque-lag model.
States may carry a trailing batch axis, ``x`` (n_plant, *batch) and ``z``
(state_size, *batch), the structure-of-arrays layout sweeps use.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxacrobot._types import Array

__all__ = ["StateFeedback", "LinearController", "Measured", "closed_loop"]


def _is_concrete(*xs) -> bool:
    return not any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(xs))


def _deviation(x: Array, x_eq: Array) -> Array:
    """Measured states minus the set point; ``x`` is (n_plant, *batch)."""
    n = x_eq.shape[0]
    return x[:n] - jnp.reshape(x_eq, (n,) + (1,) * (x.ndim - 1))


def _register(cls, fields):
    jax.tree_util.register_pytree_node(
        cls,
        lambda c: (tuple(getattr(c, f) for f in fields), None),
        lambda _, leaves: _bare(cls, fields, leaves),
    )
    return cls


def _bare(cls, fields, leaves):
    obj = object.__new__(cls)
    for f, leaf in zip(fields, leaves):
        object.__setattr__(obj, f, leaf)
    return obj


@dataclasses.dataclass(frozen=True)
class StateFeedback:
    """Static state feedback ``u = u_eq - K (x - x_eq)`` (DESIGN.md sign convention).

    Attributes:
        K: (n,) or (1, n) gain, N m per state unit (rad, rad/s, N m).
        x_eq: (n,) set point; the controller measures the first n plant states.
        u_eq: holding input at the set point (N m).
    """

    K: Array
    x_eq: Array
    u_eq: Array

    def __post_init__(self):
        if not _is_concrete(self.K, self.x_eq, self.u_eq):
            return
        K = np.asarray(self.K, dtype=float)
        x_eq = np.asarray(self.x_eq, dtype=float)
        if K.ndim == 2 and K.shape[0] == 1:
            K = K[0]
        if K.ndim != 1:
            raise ValueError(f"StateFeedback.K: expected shape (n,) or (1, n), got {np.shape(self.K)}")
        if x_eq.shape != K.shape:
            raise ValueError(f"StateFeedback.x_eq: expected shape {K.shape} to match K, got {x_eq.shape}")
        if np.ndim(self.u_eq) != 0:
            raise ValueError(f"StateFeedback.u_eq: expected a scalar, got shape {np.shape(self.u_eq)}")
        for name, v in (("K", K), ("x_eq", x_eq), ("u_eq", np.asarray(self.u_eq, dtype=float))):
            if not np.all(np.isfinite(v)):
                raise ValueError(f"StateFeedback.{name}: must be finite")
        object.__setattr__(self, "K", jnp.asarray(K))
        object.__setattr__(self, "x_eq", jnp.asarray(x_eq))
        object.__setattr__(self, "u_eq", jnp.asarray(float(self.u_eq)))

    @property
    def state_size(self) -> int:
        return 0

    def initial_state(self, x: Array) -> Array:
        return jnp.zeros((0,) + x.shape[1:], dtype=x.dtype)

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


@dataclasses.dataclass(frozen=True)
class LinearController:
    """Dynamic linear controller, python-control lower-LFT convention ``u = K y``.

    ``y = x[:p] - x_eq`` (p = len(x_eq)), ``zdot = A z + B y``,
    ``u = u_eq + C z + D y``.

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
        if not _is_concrete(self.A, self.B, self.C, self.D, self.x_eq, self.u_eq):
            return
        A, B, C, D = (np.atleast_2d(np.asarray(m, dtype=float)) for m in (self.A, self.B, self.C, self.D))
        x_eq = np.asarray(self.x_eq, dtype=float)
        k, p = A.shape[0], x_eq.shape[0]
        for name, m, shape in (("A", A, (k, k)), ("B", B, (k, p)), ("C", C, (1, k)), ("D", D, (1, p))):
            if m.shape != shape:
                raise ValueError(f"LinearController.{name}: expected shape {shape}, got {m.shape}")
            if not np.all(np.isfinite(m)):
                raise ValueError(f"LinearController.{name}: must be finite")
        for name, m in (("A", A), ("B", B), ("C", C), ("D", D)):
            object.__setattr__(self, name, jnp.asarray(m))
        object.__setattr__(self, "x_eq", jnp.asarray(x_eq))
        object.__setattr__(self, "u_eq", jnp.asarray(float(self.u_eq)))

    @property
    def state_size(self) -> int:
        return self.A.shape[0]

    def initial_state(self, x: Array) -> Array:
        return jnp.zeros((self.A.shape[0],) + x.shape[1:], dtype=x.dtype)

    def output(self, z: Array, x: Array) -> Array:
        y = _deviation(x, self.x_eq)
        return self.u_eq + (self.C @ z + self.D @ y)[0]

    def state_derivative(self, z: Array, x: Array) -> Array:
        return self.A @ z + self.B @ _deviation(x, self.x_eq)


_register(StateFeedback, ("K", "x_eq", "u_eq"))
_register(LinearController, ("A", "B", "C", "D", "x_eq", "u_eq"))


@dataclasses.dataclass(frozen=True)
class Measured:
    """A controller fed a computed measurement ``y = measure(params, x)`` of the plant state.

    For designs whose states are not plant states: the 5-state LQR measures the joint torque
    ``tau2``, which the full pneumatic plant does not carry as a state but the robot senses as
    ``J(q2) F(P1, P2)`` from its chamber pressures (paper Sec. VI).

    Attributes:
        inner: the controller, designed on ``y``.
        params: pytree the measurement needs (e.g. the model parameters).
        measure: ``measure(params, x) -> y``, ``x`` (n_plant, *batch) -> (n_y, *batch);
            static (a module-level function, so sweeps reuse their compiled program).

    ``x_eq`` is the part of the inner set point that is plant states (``n_plant_measured``
    leading entries), what sweeps pad with and compare link 1 against.
    """

    inner: object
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
    def K(self) -> Array:
        return self.inner.K

    @property
    def state_size(self) -> int:
        return self.inner.state_size

    def initial_state(self, x: Array) -> Array:
        return self.inner.initial_state(self.measure(self.params, x))

    def output(self, z: Array, x: Array) -> Array:
        return self.inner.output(z, self.measure(self.params, x))

    def state_derivative(self, z: Array, x: Array) -> Array:
        return self.inner.state_derivative(z, self.measure(self.params, x))


jax.tree_util.register_pytree_node(
    Measured,
    lambda c: ((c.inner, c.params), (c.measure, c.n_plant_measured)),
    lambda aux, ch: Measured(ch[0], ch[1], aux[0], aux[1]),
)


def closed_loop(plant: Callable[[Array, Array], Array], controller, n_plant: int) -> Callable[[Array], Array]:
    """Autonomous vector field of plant + controller on ``xi = [x, z]``.

    Args:
        plant: ``f(x, u) -> xdot`` with scalar input ``u``.
        controller: any controller of this module's interface.
        n_plant: number of plant states in ``xi``.

    Returns:
        ``F(xi) -> xidot``.
    """

    def field(xi):
        x, z = xi[:n_plant], xi[n_plant:]
        u = controller.output(z, x)
        return jnp.concatenate([plant(x, u), controller.state_derivative(z, x)])

    def static_field(xi):
        # no controller state: skip the empty slice and concatenation, which cost
        # XLA's CPU fusion ~9x in batched sweeps
        return plant(xi, controller.output(xi[n_plant:], xi))

    return static_field if controller.state_size == 0 else field
