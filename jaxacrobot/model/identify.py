"""Centre-of-mass identification from observed balance poses (paper Sec. IV).

The paper "obtained the centers of mass by fitting the equilibrium points of the model to the
observed equilibrium points, using a nonlinear least-squares algorithm". At rest the
unactuated joint balances when (:func:`~jaxacrobot.model.equilibria.balance_ratio`)

    m1 (ux cos q1 - uy sin q1) + m2 (l1 - r) cos q1 + m2 lc2 cos(q1 + q2) = 0,

with ``ux = (l1 - r) - (l1 - lc1) cos alpha1`` and ``uy = -(l1 - lc1) sin alpha1``. Divided
by ``m2 lc2`` only two combinations of the centre-of-mass parameters appear,

    beta_c = (m1 ux + m2 (l1 - r)) / (m2 lc2),    beta_s = m1 uy / (m2 lc2),

so **poses alone identify two of (lc1, alpha1, lc2)** (e.g. ``lc1`` and ``alpha1`` with
``lc2`` known); the holding torque ``tau = g m2 lc2 cos(q1 + q2)`` fixes ``m2 lc2`` and with it
all three (masses, lengths and the wheel radius taken as measured).
"""

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxacrobot._types import Array
from jaxacrobot.model.equilibria import equilibrium
from jaxacrobot.model.params import AcrobotParams

__all__ = ["PoseObservations", "COMFit", "identify_com"]


class PoseObservations(NamedTuple):
    """Measured balance poses of the robot at rest.

    Attributes:
        q1: (N,) link-1 angles (rad), taken as exact (the set points).
        q2: (N,) measured joint-2 angles (rad).
        tau: (N,) measured holding torques (N m), or None.
    """

    q1: Array
    q2: Array
    tau: Array | None = None


class COMFit(NamedTuple):
    """Result of :func:`identify_com`.

    Attributes:
        params: ``p`` with the fitted fields replaced by their estimates.
        names: the fitted field names.
        values: (k,) estimates.
        covariance: (k, k) Gauss-Newton covariance ``(J^T J)^{-1}`` of the estimates, for
            residuals weighted by the given sigmas (so it is right when they are).
        std: (k,) standard deviations, ``sqrt(diag(covariance))``.
        chi2: residual sum of squares per degree of freedom (about 1 when the sigmas are right).
        singular_values: (k,) of the weighted Jacobian at the estimate.
        iterations: Gauss-Newton iterations taken.
    """

    params: AcrobotParams
    names: tuple[str, ...]
    values: Array
    covariance: Array
    std: Array
    chi2: Array
    singular_values: Array
    iterations: int


def _as_observations(observations) -> PoseObservations:
    if isinstance(observations, PoseObservations):
        obs = observations
    elif isinstance(observations, dict):
        unknown = set(observations) - {"q1", "q2", "tau"}
        if unknown:
            raise ValueError(f"identify_com: unknown observation keys {sorted(unknown)}")
        obs = PoseObservations(observations["q1"], observations["q2"], observations.get("tau"))
    else:
        raise ValueError("identify_com: observations must be a PoseObservations or a dict with q1, q2[, tau]")
    q1 = jnp.atleast_1d(jnp.asarray(obs.q1, dtype=jnp.result_type(float)))
    q2 = jnp.atleast_1d(jnp.asarray(obs.q2, dtype=q1.dtype))
    tau = None if obs.tau is None else jnp.atleast_1d(jnp.asarray(obs.tau, dtype=q1.dtype))
    if q1.ndim != 1 or q2.shape != q1.shape or (tau is not None and tau.shape != q1.shape):
        raise ValueError("identify_com: q1, q2 (and tau) must be (N,) arrays of one length")
    return PoseObservations(q1, q2, tau)


def identify_com(
    p: AcrobotParams,
    observations: PoseObservations | dict,
    fit: tuple[str, ...] | None = None,
    sigma_q2: float = 1e-3,
    sigma_tau: float = 1e-2,
    max_iter: int = 50,
    tol: float = 1e-12,
) -> COMFit:
    """Fit centre-of-mass parameters to observed balance poses by Gauss-Newton.

    Residuals are ``(q2_model(q1_i) - q2_i) / sigma_q2`` with ``q2_model`` from
    :func:`~jaxacrobot.model.equilibrium`, plus ``(tau_model - tau_i) / sigma_tau`` when torques
    are given; Jacobians by ``jax.jacfwd`` through the equilibrium's Newton iteration. Steps
    are halved until the cost decreases.

    Args:
        p: parameters: the starting guess for the fitted fields, the known values for the rest.
        observations: :class:`PoseObservations` (or a dict with ``q1``, ``q2``, ``tau``).
        fit: names of the :class:`AcrobotParams` fields to fit; default
            ``("lc1", "alpha1", "lc2")`` with torques, ``("lc1", "alpha1")`` with poses alone.
        sigma_q2: standard deviation of the measured q2 (rad).
        sigma_tau: standard deviation of the measured torques (N m).
        max_iter: iteration limit.
        tol: stop when the relative cost decrease falls below this.

    Returns:
        :class:`COMFit`.

    Raises:
        ValueError: bad observations, unknown field names, too few observations, or a
            Jacobian without full rank (the data cannot separate the requested parameters);
            the message names the unidentifiable combination.
    """
    obs = _as_observations(observations)
    if fit is None:
        fit = ("lc1", "alpha1", "lc2") if obs.tau is not None else ("lc1", "alpha1")
    fit = tuple(fit)
    fields = set(AcrobotParams.units())
    bad = [n for n in fit if n not in fields]
    if bad:
        raise ValueError(f"identify_com: unknown parameter names {bad}; fields are {sorted(fields)}")
    n_res = obs.q1.shape[0] * (1 if obs.tau is None else 2)
    if n_res <= len(fit):
        raise ValueError(f"identify_com: {n_res} residuals cannot fit {len(fit)} parameters")

    def residuals(theta):
        pp = _with(p, fit, theta)
        x_eq, tau_eq = jax.vmap(lambda q: equilibrium(pp, q))(obs.q1)
        r = (x_eq[:, 1] - obs.q2) / sigma_q2
        if obs.tau is not None:
            r = jnp.concatenate([r, (tau_eq - obs.tau) / sigma_tau])
        return r

    res_fn = jax.jit(residuals)
    jac_fn = jax.jit(jax.jacfwd(residuals))
    theta = jnp.asarray([float(getattr(p, n)) for n in fit])
    r = res_fn(theta)
    if not bool(jnp.all(jnp.isfinite(r))):
        raise ValueError("identify_com: the starting parameters have no balance point at some observed q1")
    cost = float(r @ r)
    it = 0
    for it in range(1, max_iter + 1):
        J = jac_fn(theta)
        step = jnp.linalg.lstsq(J, -r)[0]
        t = 1.0
        while True:
            cand = theta + t * step
            r_c = res_fn(cand)
            c_c = float(r_c @ r_c) if bool(jnp.all(jnp.isfinite(r_c))) else np.inf
            if c_c <= cost or t < 1e-6:
                break
            t *= 0.5
        if not c_c <= cost:
            break
        decrease = (cost - c_c) / max(cost, 1e-300)
        theta, r, cost = cand, r_c, c_c
        if decrease < tol:
            break

    J = jac_fn(theta)
    U, s, Vt = jnp.linalg.svd(J, full_matrices=False)
    if not bool(s[-1] > 1e-8 * s[0]):
        null = ", ".join(f"{v:+.3f} {n}" for v, n in zip(np.asarray(Vt[-1]), fit))
        raise ValueError(
            f"identify_com: the observations cannot separate {fit}: the combination [{null}] "
            "does not change the fitted poses (poses alone identify only two of lc1, alpha1, "
            "lc2; add holding torques or fix one)"
        )
    cov = (Vt.T / (s**2)[None, :]) @ Vt
    dof = max(n_res - len(fit), 1)
    return COMFit(
        params=dataclasses.replace(p, **{n: float(v) for n, v in zip(fit, np.asarray(theta))}),
        names=fit,
        values=theta,
        covariance=cov,
        std=jnp.sqrt(jnp.diag(cov)),
        chi2=jnp.asarray(cost / dof),
        singular_values=s,
        iterations=it,
    )


def _with(p: AcrobotParams, names: tuple[str, ...], values: Array) -> AcrobotParams:
    """``p`` with fields replaced, without re-validation (values may be tracers)."""
    leaves, tree = jax.tree_util.tree_flatten(p)
    new = jax.tree_util.tree_unflatten(tree, leaves)
    for i, n in enumerate(names):
        object.__setattr__(new, n, values[i])
    return new
