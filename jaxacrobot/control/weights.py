"""Butterworth weighting filters in pure JAX, differentiable in their cutoffs.

A Butterworth filter of order ``n`` and cutoff ``wc = 2 pi fc`` (rad/s) has its poles on the
circle of radius ``wc`` at ``wc exp(j pi (2k + n - 1) / (2n))``, k = 1..n (the analog
prototype). Low-pass: ``H(s) = g wc^n / prod(s - p_k)``; high-pass: ``H(s) = g s^n / prod(s - p_k)``
(the prototype with ``s -> wc / s``), as ``scipy.signal.butter(n, wc, btype, analog=True)``
with an extra gain ``g`` (the passband gain).

The state-space realization is a cascade of second-order sections, one per conjugate pole
pair ``s^2 + a_k wc s + wc^2`` with ``a_k = 2 sin((2k - 1) pi / (2n))``, and a first-order
section ``s + wc`` when ``n`` is odd. Each section is realized with states scaled by ``wc``,

    x1' = wc x2,   x2' = -wc x1 - a wc x2 + wc u,

so that ``x1 = wc^2 / den * u`` (low-pass output ``y = x1``) and ``x2 = wc s / den * u``
(high-pass output ``y = u - x1 - a x2``). Every entry of (A, B, C, D) is an affine function of
``wc`` (or a constant), so the weighted plant is smooth in the cutoffs and well conditioned
for any ``wc``. Orders are static (Python ints); cutoffs and gains may be traced.

The weights of the paper's Sec. V live in :class:`Weights`: low-pass ``w_low1``/``w_low2``
on the link angles (cutoffs ``fc1``, ``fc2``), high-pass ``w_h`` on the joint torque
(``fh``) and high-pass ``w_high`` on each of the four sensor noises (``fn``).

References:
    S. Butterworth, "On the theory of filter amplifiers", Wireless Engineer 7 (1930).
    A. V. Oppenheim, R. W. Schafer, *Discrete-Time Signal Processing*, 3rd ed., Sec. 7.2.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxacrobot._pytree import pytree
from jaxacrobot._types import Scalar
from jaxacrobot.spec import FieldError

__all__ = [
    "Weights",
    "butterworth",
    "series",
    "append",
    "weight_order",
    "DEFAULT_ORDERS",
]

#: Default filter orders ``(low1, low2, high, noise)``. The generalized plant then has
#: 4 (mechanics) + 2 + 2 + 3 + 4 x 2 (one noise filter per sensor) = 19 states, the order of
#: the paper's controller (Sec. VII-B; the central H-infinity controller has the order of
#: the generalized plant).
DEFAULT_ORDERS = (2, 2, 3, 2)

_KINDS = ("low", "high")


def _section_coefficients(order: int) -> tuple[list[float], bool]:
    """Damping coefficients ``a_k`` of the Butterworth biquads and whether a real pole remains."""
    a = [2.0 * math.sin((2 * k - 1) * math.pi / (2 * order)) for k in range(1, order // 2 + 1)]
    return a, order % 2 == 1


def _ss_empty(dtype):
    z = lambda r, c: jnp.zeros((r, c), dtype=dtype)
    return z(0, 0), z(0, 1), z(1, 0), jnp.ones((1, 1), dtype=dtype)


def series(first, second):
    """Series connection ``second(first(u))`` of two state-space systems.

    Args:
        first: ``(A1, B1, C1, D1)``, applied first.
        second: ``(A2, B2, C2, D2)``, fed by ``first``'s output.

    Returns:
        ``(A, B, C, D)`` with state ``[x1, x2]``.
    """
    A1, B1, C1, D1 = first
    A2, B2, C2, D2 = second
    n1, n2 = A1.shape[0], A2.shape[0]
    A = jnp.block([[A1, jnp.zeros((n1, n2), dtype=A1.dtype)], [B2 @ C1, A2]])
    B = jnp.concatenate([B1, B2 @ D1], axis=0)
    C = jnp.concatenate([D2 @ C1, C2], axis=1)
    return A, B, C, D2 @ D1


def append(*systems):
    """Block-diagonal (parallel, unconnected) stack of state-space systems.

    Args:
        *systems: ``(A_i, B_i, C_i, D_i)``.

    Returns:
        ``(A, B, C, D)`` with inputs, outputs and states stacked in order.
    """
    from jax.scipy.linalg import block_diag

    return tuple(block_diag(*(s[k] for s in systems)) for k in range(4))


def butterworth(order: int, cutoff_hz: Scalar, kind: str = "low", gain: Scalar = 1.0):
    """Analog Butterworth filter as a state-space system (pure JAX).

    Args:
        order: filter order n >= 0 (static); 0 gives the static gain ``gain``.
        cutoff_hz: -3 dB cutoff frequency ``fc`` (Hz), > 0; may be traced.
        kind: ``"low"`` or ``"high"`` (static).
        gain: passband gain (DC gain of a low-pass, high-frequency gain of a high-pass).

    Returns:
        ``(A, B, C, D)``: (n, n), (n, 1), (1, n), (1, 1) arrays; the transfer function equals
        ``gain * scipy.signal.butter(n, 2 pi fc, kind, analog=True)``.

    Raises:
        ValueError: bad order or kind.
    """
    if not isinstance(order, (int, np.integer)) or order < 0:
        raise ValueError(f"butterworth: order must be an int >= 0, got {order!r}")
    if kind not in _KINDS:
        raise ValueError(f"butterworth: kind must be one of {_KINDS}, got {kind!r}")
    fc = jnp.asarray(cutoff_hz, dtype=jnp.result_type(float))
    dtype = fc.dtype
    wc = 2.0 * jnp.pi * fc
    one = jnp.ones((), dtype=dtype)
    sys = _ss_empty(dtype)
    coeffs, real_pole = _section_coefficients(order)
    for a in coeffs:
        A = wc * jnp.array([[0.0, 1.0], [-1.0, -a]], dtype=dtype)
        B = wc * jnp.array([[0.0], [1.0]], dtype=dtype)
        if kind == "low":
            C, D = jnp.array([[1.0, 0.0]], dtype=dtype), jnp.zeros((1, 1), dtype=dtype)
        else:
            C, D = jnp.array([[-1.0, -a]], dtype=dtype), jnp.ones((1, 1), dtype=dtype)
        sys = series(sys, (A, B, C, D))
    if real_pole:
        A, B = -wc * jnp.ones((1, 1), dtype=dtype), wc * jnp.ones((1, 1), dtype=dtype)
        if kind == "low":
            C, D = jnp.ones((1, 1), dtype=dtype), jnp.zeros((1, 1), dtype=dtype)
        else:
            C, D = -jnp.ones((1, 1), dtype=dtype), jnp.ones((1, 1), dtype=dtype)
        sys = series(sys, (A, B, C, D))
    A, B, C, D = sys
    g = jnp.asarray(gain, dtype=dtype) * one
    return A, B, g * C, g * D


@pytree(static=("order1", "order2", "order_h", "order_n"))
@dataclasses.dataclass(frozen=True)
class Weights:
    """Weighting filters of the paper's H-infinity design (Sec. V), a JAX pytree.

    Cutoffs and gains are leaves (traceable, differentiable); orders are static metadata.
    Defaults: the orders of :data:`DEFAULT_ORDERS` (19-state controller) and cutoffs chosen
    on the paper's plant as documented in ``docs/hinf.md`` (synthesis feasible with
    gamma_opt well defined; the torque weight penalizes what the ~10 Hz force loop cannot
    deliver, the noise weights stand for sensor noise above a few Hz).

    Attributes:
        fc1: cutoff of the low-pass weight ``w_low1`` on ``z1 = dx1`` (Hz).
        fc2: cutoff of the low-pass weight ``w_low2`` on ``z2 = dx2`` (Hz).
        fh: cutoff of the high-pass weight ``w_h`` on ``z3 = dtau2`` (Hz).
        fn: cutoff of the high-pass weight ``w_high`` on each sensor noise ``n_k`` (Hz).
        g1, g2: passband gains of ``w_low1``, ``w_low2`` (1/rad).
        gh: high-frequency gain of ``w_h`` (1/(N m)).
        gn: high-frequency gain of ``w_high`` (rad or rad/s per unit noise input).
        order1, order2, order_h, order_n: filter orders (static ints).
    """

    fc1: float = 1.0
    fc2: float = 1.0
    fh: float = 2.0
    fn: float = 10.0
    g1: float = 1.0
    g2: float = 1.0
    gh: float = 1.0
    gn: float = 1.0
    order1: int = DEFAULT_ORDERS[0]
    order2: int = DEFAULT_ORDERS[1]
    order_h: int = DEFAULT_ORDERS[2]
    order_n: int = DEFAULT_ORDERS[3]

    def __post_init__(self):
        for name in ("order1", "order2", "order_h", "order_n"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 0:
                raise FieldError("Weights", name, f"expected an int >= 0, got {v!r}")
        for name in ("fc1", "fc2", "fh", "fn", "g1", "g2", "gh", "gn"):
            v = getattr(self, name)
            if isinstance(v, jax.core.Tracer):
                continue  # traced: checked where the concrete value was made
            arr = np.asarray(v, dtype=float)
            if not np.all(np.isfinite(arr)) or not np.all(arr > 0):
                unit = "Hz" if name.startswith("f") else "gain"
                raise FieldError("Weights", name, f"must be finite and > 0 ({unit}), got {v!r}")

    def low1(self):
        """``w_low1``: (A, B, C, D) low-pass on ``dx1``."""
        return butterworth(self.order1, self.fc1, "low", self.g1)

    def low2(self):
        """``w_low2``: (A, B, C, D) low-pass on ``dx2``."""
        return butterworth(self.order2, self.fc2, "low", self.g2)

    def high(self):
        """``w_h``: (A, B, C, D) high-pass on ``dtau2``."""
        return butterworth(self.order_h, self.fh, "high", self.gh)

    def noise(self):
        """``w_high``: (A, B, C, D) high-pass on one sensor noise input."""
        return butterworth(self.order_n, self.fn, "high", self.gn)

    @property
    def order(self) -> int:
        """Number of weight states: ``order1 + order2 + order_h + 4 order_n``."""
        return weight_order(self)


def weight_order(w: Weights) -> int:
    """States added by the weights: ``order1 + order2 + order_h + 4 order_n`` (four sensors)."""
    return w.order1 + w.order2 + w.order_h + 4 * w.order_n
