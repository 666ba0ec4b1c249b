"""A quadratic Lyapunov function shaped by gradient, for a larger proven basin in a box.

The layered proof (:func:`jaxacrobot.roa.basin.prove_basin`) proves a sublevel set of a
quadratic ``V(d) = d^T P d`` (``d = xi - xi_eq``) inside the basin when ``V`` decreases by a
share of the linear part's rate on every layer. With ``P`` of the Lyapunov equation
(:func:`jaxacrobot.roa.certificate.lyapunov_matrix`) the ladder ends where the first direction
loses that decrease, and the ellipsoid's shape is whatever the equation gave, not the one that
covers most of the box of initial states a volume estimate measures.

:func:`shape_lyapunov` chooses ``P`` by gradient (optax Adam on a log-Cholesky factor) for the
set ``E = {V <= 1}``:

* **objective**: the share of the box that ``E`` covers, a sigmoid-smoothed mean over a fixed
  sample of the box (``-log`` of it is minimized), through the closed loop's equilibrium offset;
* **decrease**: on samples of a shell around ``E``'s boundary (fresh each iteration, radii
  ``|y|`` in ``[inner, outer]`` of the frame ``d = L^-T y``, ``P = L L^T``; ``outer > 1`` asks
  the decrease a little beyond ``E``, room for the proof's bounds), the sweep's RK4 step must
  shrink ``V`` by the relative amount ``kappa = share * mu`` (``mu`` the start certificate's
  proven linear rate, ``share`` the layered proof's), penalized by a softplus of the shortfall;
* **divergence limit**: ``E``'s extent in ``q1`` at most ``limit_deg`` (softplus penalty);
* **horizon**: the layers' step bound, were every layer to decrease ``V`` by exactly what the
  proof asks (``share * mu(P)`` of its lower level, ``mu(P)`` the linear step's least relative
  decrease), from the tolerance band's level to ``V = 1``, at most :data:`STEP_ROOM` of the
  horizon's steps (softplus penalty): a ``V`` whose linear part decreases slowly runs out of
  horizon before its layers reach the set.

Validation: an iterate holds when a separate, fixed sample of the shell (four times the
training's) decreases by ``kappa`` and the step bound fits. The search starts from the given
``P`` scaled to the largest level of its ladder (``1.3^j`` times the certificate's proven
level) that holds, and reports the iterate of largest hard box share among those that hold (the
start when none beats it). Samples only *choose* ``P``: the claim is what
:func:`~jaxacrobot.roa.certificate.certify` (with ``P=``) and
:func:`~jaxacrobot.roa.basin.prove_basin` prove for it (docs/certificate.md, "A shaped V").
Quadratic forms only: the proofs bound quadratic ``V``.
"""

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxacrobot.roa.basin import DEFAULT_RATIO
from jaxacrobot.roa.sweep import step_batch

__all__ = ["ShapedLyapunov", "shape_lyapunov", "STEP_ROOM"]

#: the share of the horizon's steps the layers' estimated step bound may take
STEP_ROOM = 0.8


class ShapedLyapunov(NamedTuple):
    """The outcome of :func:`shape_lyapunov`.

    Attributes:
        P: (n, n) the shaped matrix, scaled so that the shaped set is ``{V <= 1}``.
        fraction: the share of the box sample inside ``{V <= 1}`` (hard indicator).
        start_P: (n, n) the start matrix scaled to the last level of its ladder that holds.
        start_fraction: the same share for ``start_P``.
        kappa: the relative decrease per step the samples had to show.
        worst_decrease: max over the validation sample of ``V(S(d)) / V(d) - 1`` (<= -kappa).
        iterations: Adam steps taken.
        chosen: the iteration whose iterate is reported (0: the start).
        history: ``[[loss, smoothed share, hard share, chosen (0/1)], ...]`` per iteration (only
            an iterate whose hard share beats the best so far is validated).
    """

    P: np.ndarray
    fraction: float
    start_P: np.ndarray
    start_fraction: float
    kappa: float
    worst_decrease: float
    iterations: int
    chosen: int
    history: list


def _check(name, v, lo, hi=math.inf, integer=False):
    if integer:
        ok = isinstance(v, int) and not isinstance(v, bool) and lo <= v <= hi
    else:
        ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and lo < v < hi
    if not ok:
        kind = "an int" if integer else "a finite number"
        raise ValueError(f"{name}: must be {kind} in {'[' if integer else '('}{lo:g}, {hi:g}{']' if integer else ')'}, "
                         f"got {v!r}")


def _shell(key, m, n, inner, outer=1.0):
    """(m, n) points of the shell ``inner <= |y| <= outer``, uniform in volume."""
    k1, k2 = jax.random.split(key)
    u = jax.random.normal(k1, (m, n), dtype=jnp.float64)
    u = u / jnp.linalg.norm(u, axis=1, keepdims=True)
    r = (inner ** n + (outer ** n - inner ** n) * jax.random.uniform(k2, (m, 1), dtype=jnp.float64)) ** (1.0 / n)
    return u * r


def _unpack(th, n):
    L = jnp.zeros((n, n), dtype=jnp.float64).at[jnp.tril_indices(n)].set(th)
    L = L.at[jnp.diag_indices(n)].set(jnp.exp(jnp.diag(L)))
    return L


def _pack(P):
    L = np.linalg.cholesky(P)
    L[np.diag_indices(L.shape[0])] = np.log(np.diag(L))
    return jnp.asarray(L[np.tril_indices(L.shape[0])])


def shape_lyapunov(plant, controller, certificate, offsets, *, dt: float, limit_deg: float, tolerance_deg: float,
                   horizon_steps: int, share: float = 0.25,
                   iterations: int = 300, learning_rate: float = 0.02, shell_samples: int = 2048,
                   inner: float = 0.3, outer: float = 1.15, margin: float = 1.0, temperature: float = 0.05,
                   seed: int = 0) -> "ShapedLyapunov | None":
    """Shape the certificate's quadratic ``V`` for the largest share of a box (module docstring).

    Args:
        plant: the plant of the certificate's loop.
        controller: its controller.
        certificate: the loop's :class:`~jaxacrobot.roa.certificate.Certificate` (its ``P``
            starts the search, its ``xi_eq`` and ``proof.mu`` set the frame and ``kappa``).
        offsets: (m, n) the box sample as offsets ``xi - xi_eq`` of the closed-loop state.
        dt: the sweep's RK4 step (s).
        limit_deg: the divergence limit on ``|q1 - q1*|`` (deg).
        tolerance_deg: the convergence tolerance on ``q1`` (deg): the band the layers start in.
        horizon_steps: the sweep's steps to the horizon: the layers' step bound must fit.
        share: the layered proof's share of the linear rate (``kappa = share * mu``), in (0, 1).
        iterations: Adam steps (>= 1).
        learning_rate: Adam's step (> 0).
        shell_samples: shell points per iteration (the validation sample has four times as many).
        inner: the shell's inner radius (the layers start at the certificate's set), in (0, 1).
        outer: the shell's outer radius (>= 1: the decrease is asked beyond the set, a room for
            the proof's bounds).
        margin: ``kappa = margin * share * mu`` (>= 1).
        temperature: the sigmoid's width in ``V`` (> 0).
        seed: seed of the shell samples.

    Returns:
        The :class:`ShapedLyapunov`, or None when the certificate's own proven level does not
        hold (its shell sample does not decrease by ``kappa``, or its step bound does not fit:
        no start).

    Raises:
        ValueError: an argument out of range (named in the message), or a certificate without
            a proven linear rate.
    """
    import optax  # here: roa's other users (maps, volumes) never load it

    _check("dt", dt, 0.0)
    _check("limit_deg", limit_deg, 0.0)
    _check("tolerance_deg", tolerance_deg, 0.0)
    _check("horizon_steps", horizon_steps, 1, 2**53, integer=True)
    _check("share", share, 0.0, 1.0)
    _check("iterations", iterations, 1, 100_000, integer=True)
    _check("learning_rate", learning_rate, 0.0)
    _check("shell_samples", shell_samples, 16, 1 << 22, integer=True)
    _check("inner", inner, 0.0, 1.0)
    _check("outer", outer, 1.0 - 1e-12, 4.0)
    _check("margin", margin, 1.0 - 1e-12, 1e3)
    _check("temperature", temperature, 0.0)
    _check("seed", seed, 0, 2**31 - 1, integer=True)
    mu = float(getattr(getattr(certificate, "proof", None), "mu", math.nan))
    if not mu > 0:
        raise ValueError("certificate: needs a proven linear rate (certificate.proof.mu > 0)")
    xi_eq = np.asarray(certificate.xi_eq, dtype=np.float64)
    n = xi_eq.shape[0]
    Z = np.asarray(offsets, dtype=np.float64)
    if Z.ndim != 2 or Z.shape[1] != n or Z.shape[0] == 0 or not np.all(np.isfinite(Z)):
        raise ValueError(f"offsets: expected a finite (m, {n}) array, got shape {Z.shape}")
    kappa = margin * share * mu
    lim = math.radians(limit_deg)

    def step(rows):  # offsets as n (B,) components -> the components after one of the sweep's steps
        out = step_batch(plant, controller, tuple(xi_eq[i] + rows[i] for i in range(n)), dt)
        return [out[i] - xi_eq[i] for i in range(n)]

    def decrease(L, Y):
        """``V(S(d)) / V(d) - 1`` at ``d = L^-T y`` (``V(d) = |y|^2``), component by component:
        a stacked state would fuse the whole step into one far slower loop under the CLI's
        multi-output fusion (jaxacrobot.xla; as the certificate's screen)."""
        D = jax.scipy.linalg.solve_triangular(L.T, Y.T, lower=False)  # (n, B): one row per component
        Dn = step([D[i] for i in range(n)])
        Vn = sum(sum(L[i, j] * Dn[i] for i in range(n)) ** 2 for j in range(n))  # |L^T d_next|^2
        return Vn / jnp.sum(Y * Y, axis=1) - 1.0

    decrease_j = jax.jit(decrease)
    A = jax.jacfwd(lambda d: jnp.stack([c[0] for c in step([d[i:i + 1] for i in range(n)])]))(
        jnp.zeros(n, dtype=jnp.float64))  # the step's Jacobian at xi_eq
    tol = math.radians(tolerance_deg)

    def layer_steps(L):
        """The layers' step bound from the band's level to ``V = 1`` if every layer decreased ``V``
        by exactly its need, ``share * mu(P) * c_lo`` (``mu(P)``: the linear step's least relative
        decrease of ``V``; the band's level: the largest ellipsoid inside the tolerance band)."""
        B = L.T @ A @ jnp.linalg.inv(L.T)
        mu_p = 1.0 - jnp.max(jnp.linalg.eigvalsh(B.T @ B))
        c_band = tol ** 2 / jnp.linalg.inv(L @ L.T)[0, 0]
        layers = jnp.maximum(0.0, -jnp.log(c_band)) / math.log(DEFAULT_RATIO)
        return layers * (DEFAULT_RATIO - 1.0) / (share * jnp.maximum(mu_p, 1e-12))

    steps_j = jax.jit(layer_steps)
    room = STEP_ROOM * horizon_steps
    Zj = jnp.asarray(Z)

    def hard_share(P):
        return float(np.mean(np.einsum("bi,ij,bj->b", Z, P, Z) <= 1.0))

    # the start: the certificate's P at the last level of its ladder that passes the validation
    # (the shell decreases, the step bound fits), so that the search only ever improves on it
    key = jax.random.PRNGKey(seed)
    Yv = _shell(jax.random.fold_in(key, 2**30), 4 * shell_samples, n, inner, outer)

    def validated(L):
        """``(holds, worst)``: the validation sample's worst relative change of ``V``, and whether
        it decreases by ``kappa`` with the layers' step bound inside the horizon's room."""
        w = float(jnp.max(decrease_j(L, Yv)))
        return w <= -kappa and float(steps_j(L)) <= room, w

    P0 = np.asarray(certificate.P, dtype=np.float64)
    L0 = np.linalg.cholesky(P0)
    c = float(certificate.proven_level)
    holds, worst = validated(jnp.asarray(L0 / math.sqrt(c)))
    if not holds:
        return None
    while c < 1e6 * float(certificate.proven_level):
        up, w = validated(jnp.asarray(L0 / math.sqrt(DEFAULT_RATIO * c)))
        if not up:
            break
        c, worst = DEFAULT_RATIO * c, w
    start_P = P0 / c

    def loss(th, Y):
        L = _unpack(th, n)
        P = L @ L.T
        v = decrease(L, Y)
        short = jnp.sum(jax.nn.softplus(20.0 * (v + kappa) / kappa) / 20.0)
        soft = jnp.mean(jax.nn.sigmoid((1.0 - jnp.einsum("bi,ij,bj->b", Zj, P, Zj)) / temperature))
        ext = jnp.sqrt(jnp.linalg.inv(P)[0, 0])
        over = jax.nn.softplus(20.0 * (ext / lim - 1.0)) / 20.0
        late = jax.nn.softplus(20.0 * (layer_steps(L) / room - 1.0)) / 20.0
        return -jnp.log(soft) + short + 100.0 * (over + late), soft

    opt = optax.adam(learning_rate)

    @jax.jit
    def adam_step(th, state, Y):
        (val, soft), g = jax.value_and_grad(loss, has_aux=True)(th, Y)
        with jax.numpy_dtype_promotion("standard"):  # optax's bias correction mixes its int32 count
            upd, state = opt.update(g, state)
        return optax.apply_updates(th, upd), state, val, soft, jnp.all(jnp.isfinite(g))

    th = _pack(start_P)
    with jax.numpy_dtype_promotion("standard"):
        state = opt.init(th)
    best_P, best_f, chosen = start_P, hard_share(start_P), 0
    start_fraction = best_f
    history = []
    for k in range(1, iterations + 1):
        th_new, state, val, soft, finite = adam_step(th, state, _shell(jax.random.fold_in(key, k), shell_samples, n,
                                                                        inner, outer))
        if not bool(finite):
            break
        th = th_new
        L = _unpack(th, n)
        P = np.asarray(L @ L.T)
        f = hard_share(P)
        holds = False
        if f > best_f:  # only an iterate that would be chosen is validated
            holds, w = validated(L)
            if holds:
                best_P, best_f, chosen, worst = P, f, k, w
        history.append([float(val), float(soft), f, int(holds)])
    return ShapedLyapunov(0.5 * (best_P + best_P.T), best_f, start_P, start_fraction, kappa, worst, len(history),
                          chosen, history)
