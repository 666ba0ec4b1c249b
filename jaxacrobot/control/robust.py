"""Robust stability against link mass and inertia: the linearized closed loop on perturbed models.

The model error is the one the ROA maps use (``[plant] mass_scale``, ``inertia_scale``,
:meth:`~jaxacrobot.model.plant.PlantSpec.perturb`): ``m1, m2`` scaled together by ``s_m``,
``I1, I2`` together by ``s_I``. :func:`corner_scales` lists the nominal model and the four
corners ``(s_m, s_I) in {1 - delta, 1 + delta}^2``. Each perturbed plant is linearized at its
own balance point at the set point ``q1`` with its own holding torque (the linear model family
"this plant at this set point"; the controller is linear and acts on deviations, so the closed
loop's matrix does not depend on where its equilibrium sits); :func:`closed_loop_matrix`
closes it with the controller, and the robustness margin is the largest spectral abscissa
``max Re(lambda)`` over the models (:func:`robust_abscissae`). Pure JAX: differentiable in the
controller's matrices (the eigenvalues' forward and reverse derivatives, defined where the
eigenvalues are simple) and in the model.
"""

from __future__ import annotations

import math

import jax.numpy as jnp

from jaxacrobot._types import Array
from jaxacrobot.control.controllers import Controller, LinearController, StateFeedback
from jaxacrobot.control.linearize import linearize
from jaxacrobot.model.equilibria import equilibrium, upright
from jaxacrobot.model.params import AcrobotParams
from jaxacrobot.model.plant import PlantSpec, make_plant

__all__ = ["corner_scales", "perturbed_linearizations", "closed_loop_matrix", "spectral_abscissa",
           "robust_abscissae"]


def corner_scales(delta: float) -> tuple[tuple[float, float], ...]:
    """``(mass_scale, inertia_scale)`` of the nominal model and the four corners at ``+-delta``.

    Raises:
        ValueError: ``delta`` outside ``[0, 1)``.
    """
    if not (isinstance(delta, (int, float)) and 0.0 <= delta < 1.0 and math.isfinite(delta)):
        raise ValueError(f"delta: expected a number in [0, 1), got {delta!r}")
    lo, hi = 1.0 - float(delta), 1.0 + float(delta)
    return ((1.0, 1.0), (lo, lo), (lo, hi), (hi, lo), (hi, hi))


def perturbed_linearizations(p: AcrobotParams, q1, fidelity: str, delta: float) -> tuple[Array, Array]:
    """``(A (M, n, n), B (M, n, 1))`` of the plant of ``fidelity`` on every model of
    :func:`corner_scales`, each at its own balance point at ``q1`` (rad; None: upright)."""
    As, Bs = [], []
    for ms, js in corner_scales(delta):
        ps = PlantSpec(mass_scale=ms, inertia_scale=js).perturb(p)
        plant = make_plant(ps, fidelity)
        x4, tau = upright(ps) if q1 is None else equilibrium(ps, q1)
        A, B = linearize(plant, plant.lift(x4, tau), plant.input_at(tau))
        As.append(A)
        Bs.append(B)
    return jnp.stack(As), jnp.stack(Bs)


def closed_loop_matrix(A: Array, B: Array, controller: Controller) -> Array:
    """The linear closed loop of the plant ``xdot = A x + B u`` (deviations) and ``controller``.

    A :class:`StateFeedback` (``u = -K x[:q]``) gives ``A - B K`` (padded with zeros to n);
    a :class:`LinearController` measuring ``y = x[:p]`` (``zdot = Ak z + Bk y``,
    ``u = Ck z + Dk y``) gives ``[[A + B Dk Cy, B Ck], [Bk Cy, Ak]]`` on ``[x, z]`` with
    ``Cy = [I_p 0]``.

    Args:
        A: (n, n), B: (n, 1) plant linearization.
        controller: the controller.

    Raises:
        ValueError: another controller type (e.g. :class:`~jaxacrobot.control.Measured`).
    """
    n = A.shape[0]
    if isinstance(controller, StateFeedback):
        K = jnp.reshape(controller.K, (1, -1))
        K = jnp.concatenate([K, jnp.zeros((1, n - K.shape[1]), dtype=K.dtype)], axis=1)
        return A - B @ K
    if isinstance(controller, LinearController):
        p = controller.x_eq.shape[0]
        Cy = jnp.eye(p, n, dtype=A.dtype)
        top = jnp.concatenate([A + B @ controller.D @ Cy, B @ controller.C], axis=1)
        bottom = jnp.concatenate([controller.B @ Cy, controller.A], axis=1)
        return jnp.concatenate([top, bottom], axis=0)
    raise ValueError(f"controller: the closed-loop matrix needs a StateFeedback or LinearController, got "
                     f"{type(controller).__name__}")


def spectral_abscissa(M: Array) -> Array:
    """``max Re(lambda)`` of the eigenvalues of ``M`` (1/s for a continuous-time matrix)."""
    return jnp.max(jnp.real(jnp.linalg.eigvals(M)))


def robust_abscissae(controller: Controller, p: AcrobotParams | None = None, q1=None, fidelity: str = "ideal",
                     delta: float = 0.2, linearizations: tuple | None = None) -> Array:
    """(M,) the spectral abscissa of the linearized closed loop on every model of :func:`corner_scales`.

    Args:
        controller: the controller.
        p: the nominal model (not needed with ``linearizations``).
        q1: the set point (rad; None: upright).
        fidelity: the plant, ``"ideal"`` or ``"lag"``.
        delta: the relative mass and inertia error.
        linearizations: ``(A, B)`` of :func:`perturbed_linearizations`, when computed already.

    Returns:
        The abscissae in the order of :func:`corner_scales` (nominal first); all < 0 means the
        loop is stable on every model.
    """
    if linearizations is None:
        linearizations = perturbed_linearizations(p, q1, fidelity, delta)
    As, Bs = (jnp.asarray(m) for m in linearizations)
    return jnp.stack([spectral_abscissa(closed_loop_matrix(As[i], Bs[i], controller)) for i in range(As.shape[0])])
