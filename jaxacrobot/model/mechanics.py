"""Closed-form rigid-body mechanics of the wheeled Acrobot.

Equations of motion ``M(q) qddot + c(q, qdot) + g(q) + d(qdot) = [0, tau]`` from
the Lagrangian of the centre-of-mass positions (docs/conventions.md, Errata; the paper's printed
Sec. IV equations have typos). With the wheel centre ``c = (-r (q1 - pi/2), r)``
(rolling without slip, contact under joint 1 at upright), the link-1 offset
``u = ((l1 - r) - (l1 - lc1) cos alpha1, -(l1 - lc1) sin alpha1)`` of its centre
of mass from the wheel centre in link-1 coordinates, and ``ell = l1 - r``:

    p1 = c + R(q1) u
    p2 = c + ell e(q1) + lc2 e(q1 + q2)

Every function here is pure and works under ``jit``, ``vmap`` and ``grad``.
The tests prove these closed forms against autodiff of ``T - V`` built
independently from the positions.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from jaxacrobot._types import Array, Config, Scalar, State, Velocity
from jaxacrobot.model.params import AcrobotParams
from jaxacrobot.model.trig import sincos

__all__ = [
    "positions",
    "mass_matrix",
    "coriolis",
    "gravity",
    "damping",
    "bias",
    "input_map",
    "dynamics",
    "kinetic_energy",
    "potential_energy",
    "energy",
]


def _link1_offset(p: AcrobotParams):
    """Link-1 centre of mass relative to the wheel centre, in link-1 axes (m)."""
    rho = p.l1 - p.lc1  # distance of the centre of mass from joint 2
    ux = (p.l1 - p.r) - rho * jnp.cos(p.alpha1)
    uy = -rho * jnp.sin(p.alpha1)
    return ux, uy


def positions(p: AcrobotParams, q: Config) -> dict[str, Array]:
    """Points of the robot in the ground frame (m), each ``(2,)`` [x, y].

    Keys: ``contact`` (wheel-ground contact), ``wheel`` (wheel centre),
    ``joint1`` (base end of link 1), ``joint2``, ``com1``, ``com2``, ``tip``.
    """
    q1, q2 = q[0], q[1]
    e1 = jnp.stack([jnp.cos(q1), jnp.sin(q1)])
    e12 = jnp.stack([jnp.cos(q1 + q2), jnp.sin(q1 + q2)])
    centre = jnp.stack([-p.r * (q1 - jnp.pi / 2), p.r * jnp.ones_like(q1)])
    ux, uy = _link1_offset(p)
    com1 = centre + ux * e1 + uy * jnp.stack([-e1[1], e1[0]])
    joint2 = centre + (p.l1 - p.r) * e1
    return {
        "contact": centre - jnp.stack([0.0 * q1, p.r * jnp.ones_like(q1)]),
        "wheel": centre,
        "joint1": centre - p.r * e1,
        "joint2": joint2,
        "com1": com1,
        "com2": joint2 + p.lc2 * e12,
        "tip": joint2 + p.l2 * e12,
    }


class _Trig(NamedTuple):
    """Sines and cosines of a pose, computed once per evaluation (two :func:`sincos`)."""

    s1: Array
    c1: Array
    s2: Array
    c2: Array
    s12: Array
    c12: Array


def _trig(q: Config) -> _Trig:
    (s1, c1), (s2, c2) = sincos(q[0]), sincos(q[1])
    return _Trig(s1, c1, s2, c2, s1 * c2 + c1 * s2, c1 * c2 - s1 * s2)


class _Coefficients(NamedTuple):
    """Scalar coefficients of the pose's sines and cosines in M, c and g (from the parameters).

    With ``kappa = m1 ux + m2 (l1 - r)``, ``alpha = m2 r lc2``, ``beta = m2 (l1 - r) lc2``:

        M11 = m0 + 2 r (kappa s1 + m1 uy c1) + 2 (alpha s12 + beta c2)
        M12 = m22 + alpha s12 + beta c2,   M22 = m22
        dM11/dq1 = 2 r (kappa c1 - m1 uy s1) + 2 alpha c12,   dM12/dq2 = alpha c12 - beta s2
        g1 = g (kappa c1 - m1 uy s1) + g2,   g2 = g m2 lc2 c12

    The terms are grouped so that a batch pays one multiply-add per trigonometric term
    (the scalars are computed once per evaluation).
    """

    m0: Array  # M11 at s1 = c1 = s12 = c2 = 0 (kg m^2)
    m22: Array  # M22, constant (kg m^2)
    r_kappa: Array  # r kappa (kg m^2)
    r_m1uy: Array  # r m1 uy (kg m^2)
    alpha: Array  # m2 r lc2 (kg m^2)
    beta: Array  # m2 (l1 - r) lc2 (kg m^2)
    g_kappa: Array  # g kappa (N m)
    g_m1uy: Array  # g m1 uy (N m)
    g_m2lc2: Array  # g m2 lc2 (N m)


def _coefficients(p: AcrobotParams) -> _Coefficients:
    ux, uy = _link1_offset(p)
    ell = p.l1 - p.r
    kappa = p.m1 * ux + p.m2 * ell  # first moment of both links' masses along link 1 (kg m)
    m22 = p.m2 * p.lc2**2 + p.I2
    # link 1: translation of its centre of mass (rolling adds the r terms) + rotation;
    # link 2: joint-2 speed squared, cross term with the link's own rotation, rotation
    m0 = p.m1 * (p.r**2 + ux**2 + uy**2) + p.I1 + p.m2 * (p.r**2 + ell**2) + m22
    return _Coefficients(m0, m22, p.r * kappa, p.r * p.m1 * uy, p.m2 * p.r * p.lc2, p.m2 * ell * p.lc2,
                         p.g * kappa, p.g * p.m1 * uy, p.g * p.m2 * p.lc2)


def _mass_entries(k: _Coefficients, t: _Trig):
    b = k.alpha * t.s12 + k.beta * t.c2  # link 2's cross term with link 1
    m11 = k.m0 + 2.0 * (k.r_kappa * t.s1 + k.r_m1uy * t.c1) + 2.0 * b
    m12 = k.m22 + b
    return jnp.broadcast_arrays(m11, m12, k.m22)  # m22 is constant; batches ride along


def _coriolis_terms(k: _Coefficients, t: _Trig, qdot: Velocity):
    w1, w2 = qdot[0], qdot[1]
    half_dm11_dq1 = k.r_kappa * t.c1 - k.r_m1uy * t.s1 + k.alpha * t.c12
    d = k.alpha * t.c12 - k.beta * t.s2  # dM12/dq2 = dM11/dq2 / 2
    w1_sq = w1 * w1
    return half_dm11_dq1 * w1_sq + d * w2 * (2.0 * w1 + w2), k.beta * t.s2 * w1_sq


def _gravity_terms(k: _Coefficients, t: _Trig):
    g2 = k.g_m2lc2 * t.c12
    g1 = k.g_kappa * t.c1 - k.g_m1uy * t.s1 + g2
    return g1, g2


def mass_matrix(p: AcrobotParams, q: Config) -> Array:
    """Mass matrix ``M(q)``, (2, 2) (kg m^2)."""
    m11, m12, m22 = _mass_entries(_coefficients(p), _trig(q))
    return jnp.stack([jnp.stack([m11, m12]), jnp.stack([m12, m22])])


def coriolis(p: AcrobotParams, q: Config, qdot: Velocity) -> Array:
    """Coriolis and centrifugal torques ``c(q, qdot)``, (2,) (N m).

    From the Christoffel symbols of ``M``: with ``D = dM12/dq2``,
    ``c1 = 1/2 dM11/dq1 q1dot^2 + 2 D q1dot q2dot + D q2dot^2`` and
    ``c2 = m2 (l1 - r) lc2 sin(q2) q1dot^2``.
    """
    return jnp.stack(_coriolis_terms(_coefficients(p), _trig(q), qdot))


def gravity(p: AcrobotParams, q: Config) -> Array:
    """Gravity torques ``dV/dq``, (2,) (N m)."""
    return jnp.stack(_gravity_terms(_coefficients(p), _trig(q)))


def damping(p: AcrobotParams, qdot: Velocity) -> Array:
    """Viscous friction torques opposing motion, ``[b1 q1dot, b2 q2dot]`` (N m)."""
    return jnp.stack([p.b1 * qdot[0], p.b2 * qdot[1]])


def bias(p: AcrobotParams, q: Config, qdot: Velocity) -> Array:
    """All non-inertial, non-input terms: Coriolis + gravity + damping, (2,) (N m)."""
    return coriolis(p, q, qdot) + gravity(p, q) + damping(p, qdot)


def input_map() -> Array:
    """Generalized force of a unit joint-2 torque, (2,): joint 1 is unactuated."""
    return jnp.array([0.0, 1.0])


def dynamics(p: AcrobotParams, x: State, tau: Scalar) -> State:
    """State derivative of the 4-state model.

    Batches may ride along trailing axes (structure of arrays, as in the tuning
    surrogate): ``x`` of shape (4, *batch) with ``tau`` of shape ``batch``.

    Args:
        p: parameters.
        x: (4,) state ``[q1, q2, q1dot, q2dot]`` (rad, rad/s), or (4, *batch).
        tau: joint-2 torque (N m): a scalar (or (1,) array) for a single state,
            shape ``batch`` otherwise.

    Returns:
        ``[q1dot, q2dot, q1ddot, q2ddot]``, the shape of ``x``.
    """
    tau = jnp.asarray(tau)
    if x.ndim == 1:
        tau = jnp.reshape(tau, ())
    # written per component (no stacked intermediates), so that batched sweeps
    # compile to a few elementwise loops
    q1, q2, w1, w2 = x[0], x[1], x[2], x[3]
    k, t = _coefficients(p), _trig((q1, q2))
    m11, m12, m22 = _mass_entries(k, t)
    c1, c2 = _coriolis_terms(k, t, (w1, w2))
    g1, g2 = _gravity_terms(k, t)
    # generalized forces minus bias (Coriolis + gravity + damping); joint 1 is unactuated
    rhs1 = -(c1 + g1 + p.b1 * w1)
    rhs2 = tau - (c2 + g2 + p.b2 * w2)
    det = m11 * m22 - m12 * m12  # closed-form 2x2 solve
    return jnp.stack([w1, w2, (m22 * rhs1 - m12 * rhs2) / det, (m11 * rhs2 - m12 * rhs1) / det])


def kinetic_energy(p: AcrobotParams, x: State) -> Array:
    """Kinetic energy ``1/2 qdot^T M(q) qdot`` (J)."""
    qdot = x[2:]
    return 0.5 * qdot @ mass_matrix(p, x[:2]) @ qdot


def potential_energy(p: AcrobotParams, x: State) -> Array:
    """Gravitational potential energy, zero height at the ground line (J)."""
    q1, q2 = x[0], x[1]
    ux, uy = _link1_offset(p)
    y1 = p.r + ux * jnp.sin(q1) + uy * jnp.cos(q1)
    y2 = p.r + (p.l1 - p.r) * jnp.sin(q1) + p.lc2 * jnp.sin(q1 + q2)
    return p.g * (p.m1 * y1 + p.m2 * y2)


def energy(p: AcrobotParams, x: State) -> Array:
    """Total mechanical energy, kinetic + potential (J)."""
    return kinetic_energy(p, x) + potential_energy(p, x)
