"""The paper's uncertainty model and generalized plant for H-infinity balance control (Sec. V).

**Uncertainty model.** The 4-state robot (ideal joint torque input) is linearized at balance
points ``q1`` across a range (30-60 deg in the paper), and every entry of ``A`` and ``B`` is
written ``a = a_mid + a_half * delta`` with ``delta in [-1, 1]``: the midpoint/half-range fit

    a_mid = (max_q a(q) + min_q a(q)) / 2,
    a_half = s * (max_q a(q) - min_q a(q)) / 2,

over the sampled set points, with the sign ``s = sign(a(q_last) - a(q_first))`` (+1 when
equal), so that for entries monotone in ``q1`` the single parameter ``delta = -1`` is the
first set point and ``delta = +1`` the last, as the paper's ``delta = -1 to 1``. Rows 1-2 of
``A`` and ``B`` are the kinematic identities ``q1' = q1dot``, ``q2' = q2dot`` and carry no
uncertainty; rows 3-4 carry it in every column (the paper's ``a..f``; with joint damping the
velocity columns vary too and are kept, in the paper's model they are zero).

**Generalized plant** (Sec. V, built from its written equations; the printed table of P has
misplaced ones, see the errata in docs/conventions.md)::

    dx'  = A_mid dx + [0; 0; xi1; xi2] + [db1; db2; 0; 0] + B_mid dtau2
    zeta = A_half[2:4] dx + B_half[2:4] dtau2            (zeta1, zeta2: uncertainty outputs)
    xi   = delta * zeta                                    (closed by the uncertainty)
    z1 = w_low1 * dx1,  z2 = w_low2 * dx2,  z3 = w_h * dtau2
    y_k  = dx_k + w_high * n_k,  k = 1..4

Inputs ``[xi1, xi2, db1, db2, n1, n2, n3, n4, dtau2]`` (8 exogenous, 1 control), outputs
``[zeta1, zeta2, z1, z2, z3, y1, y2, y3, y4]`` (5 performance, 4 measured). States: the 4
mechanical deviations, then the states of ``w_low1``, ``w_low2``, ``w_h`` and the four noise
filters, in that order. Units: rad, rad/s, N m; the noise inputs are in the units of the
sensor they enter, scaled by the weight's gain.

The H-infinity design closes ``xi = Delta zeta`` with any ``||Delta|| < 1 / gamma`` (a full 2x2
block, of which the paper's ``delta I`` is a special case); :func:`coverage` measures how
well the sampled linearizations fit that structure.
"""

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxacrobot._types import Array, ArrayLike
from jaxacrobot.control.linearize import linearize
from jaxacrobot.control.weights import Weights, append
from jaxacrobot.model.equilibria import balance_ratio, equilibrium
from jaxacrobot.model.params import AcrobotParams
from jaxacrobot.model.plant import TorquePlant

__all__ = [
    "UncertainLinearization",
    "Coverage",
    "PLANT_INPUTS",
    "PLANT_OUTPUTS",
    "linearize_family",
    "fit_uncertainty",
    "uncertain_linearization",
    "coverage",
    "generalized_plant",
    "generalized_plant_statespace",
]

#: Input names of :func:`generalized_plant` (exogenous first, the control last).
PLANT_INPUTS = ("xi1", "xi2", "db1", "db2", "n1", "n2", "n3", "n4", "dtau2")
#: Output names of :func:`generalized_plant` (performance first, the measurements last).
PLANT_OUTPUTS = ("zeta1", "zeta2", "z1", "z2", "z3", "y1", "y2", "y3", "y4")
#: Measured outputs and control inputs of the generalized plant (for ``hinfsyn``).
NMEAS, NCON = 4, 1

_UNCERTAIN_ROWS = slice(2, 4)  # q1ddot, q2ddot rows; rows 0-1 are kinematic identities


class UncertainLinearization(NamedTuple):
    """Linearizations over a set-point range as ``M = M_mid + M_half * delta`` entrywise.

    Attributes:
        A_mid: (4, 4) midpoint state matrix (1/s, 1/s^2).
        A_half: (4, 4) signed half-ranges of ``A``; rows 0-1 are zero.
        B_mid: (4, 1) midpoint input matrix (rad/s^2 per N m).
        B_half: (4, 1) signed half-ranges of ``B``.
        q1: (N,) set points the fit used (rad).
    """

    A_mid: Array
    A_half: Array
    B_mid: Array
    B_half: Array
    q1: Array


class Coverage(NamedTuple):
    """How the uncertainty model covers a set of linearizations (see :func:`coverage`).

    Attributes:
        delta: (N, 2, 5) entrywise ``delta`` of rows 3-4 of ``[A | B]`` (NaN where the
            half-range is zero; those entries must equal the midpoint).
        covered: (N,) True where every entry lies in its interval ``[mid - |half|, mid + |half|]``
            (entrywise ``|delta| <= 1``, up to ``tol``).
        spread: (N,) ``max - min`` of the finite ``delta`` per point; 0 means one scalar
            ``delta`` reproduces the linearization exactly (the paper's ``delta I`` structure).
        channel_delta: (N, 2) least-squares ``diag(delta1, delta2)`` with
            ``M ~ diag(delta) N`` (``M`` the deviation of rows 3-4 from the midpoint, ``N``
            their half-ranges): one scalar per uncertainty channel ``xi_i = delta_i zeta_i``.
        channel_residual: (N,) ``||M - diag(delta) N||_F / ||N||_F``: 0 means the two
            uncertainty channels represent the linearization exactly with
            ``||Delta|| = max |delta_i|``; the synthesis guards ``||Delta|| < 1 / gamma``.
    """

    delta: Array
    covered: Array
    spread: Array
    channel_delta: Array
    channel_residual: Array


def linearize_family(p: AcrobotParams, q1: ArrayLike) -> tuple[Array, Array]:
    """4-state linearizations (ideal joint torque input) at the balance points ``q1``.

    Each point is :func:`jaxacrobot.model.equilibrium` (``q2`` and the holding torque) and
    :func:`jaxacrobot.control.linearize` about it; vmapped over ``q1``. Differentiable in ``p``.

    Args:
        p: parameters.
        q1: (N,) link-1 set points (rad).

    Returns:
        ``(A, B)``: (N, 4, 4) and (N, 4, 1).
    """
    q1 = jnp.atleast_1d(jnp.asarray(q1, dtype=jnp.result_type(float)))
    if not isinstance(q1, jax.core.Tracer) and not any(
        isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(p)
    ):
        bad = ~(np.abs(np.asarray(balance_ratio(p, q1))) <= 1.0)
        if np.any(bad):
            equilibrium(p, float(np.asarray(q1)[np.argmax(bad)]))  # raises, naming the set point

    return _linearize_family(p, q1)


@jax.jit
def _linearize_family(p, q1):
    def one(q):
        x_eq, tau_eq = equilibrium(p, q)
        return linearize(TorquePlant(p), x_eq, tau_eq)

    return jax.vmap(one)(q1)


def fit_uncertainty(A: Array, B: Array) -> tuple[Array, Array, Array, Array]:
    """Entrywise midpoint/half-range fit of a family of linearizations.

    Args:
        A: (N, n, n) state matrices, ordered along the set-point path.
        B: (N, n, m) input matrices.

    Returns:
        ``(A_mid, A_half, B_mid, B_half)``; half-ranges are signed by the change from the
        first to the last member (+1 where equal).
    """

    def fit(M):
        hi, lo = jnp.max(M, axis=0), jnp.min(M, axis=0)
        sign = jnp.where(M[-1] >= M[0], 1.0, -1.0).astype(M.dtype)
        return 0.5 * (hi + lo), sign * 0.5 * (hi - lo)

    A_mid, A_half = fit(jnp.asarray(A))
    B_mid, B_half = fit(jnp.asarray(B))
    return A_mid, A_half, B_mid, B_half


def uncertain_linearization(
    p: AcrobotParams,
    q1_min: float = math.radians(30.0),
    q1_max: float = math.radians(60.0),
    num: int = 7,
) -> UncertainLinearization:
    """The paper's uncertainty model: linearize at ``num`` set points, fit entrywise.

    Args:
        p: parameters.
        q1_min, q1_max: ends of the set-point range (rad); the paper's 30 and 60 deg.
        num: number of equally spaced set points (static), ends included.

    Returns:
        :class:`UncertainLinearization`.

    Raises:
        ValueError: (concrete data) no equilibrium at a set point, or rows 1-2 of the
            linearization are not the constant kinematic rows.
    """
    if num < 2:
        raise ValueError(f"uncertain_linearization: num must be >= 2, got {num}")
    q1 = jnp.linspace(q1_min, q1_max, num)
    A, B = linearize_family(p, q1)
    A_mid, A_half, B_mid, B_half = fit_uncertainty(A, B)
    if not isinstance(A_half, jax.core.Tracer):
        scale = max(1.0, float(jnp.max(jnp.abs(A_mid))))
        kin = float(jnp.max(jnp.abs(A_half[:2]))) + float(jnp.max(jnp.abs(B_half[:2])))
        if kin > 1e-9 * scale:
            raise ValueError(
                "uncertain_linearization: rows 1-2 of A, B vary over the set points; "
                "they should be the kinematic identities q' = qdot"
            )
    return UncertainLinearization(A_mid=A_mid, A_half=A_half, B_mid=B_mid, B_half=B_half, q1=q1)


def coverage(model: UncertainLinearization, A: Array, B: Array, tol: float = 1e-9) -> Coverage:
    """Checks that linearizations lie in the uncertainty model (entrywise and by channel).

    Args:
        model: the fitted model.
        A: (N, 4, 4) linearizations to check (e.g. on a dense set of set points).
        B: (N, 4, 1).
        tol: relative slack on the intervals (relative to ``max(1, |mid|)`` entrywise).

    Returns:
        :class:`Coverage`.
    """
    return _coverage(model, jnp.asarray(A), jnp.asarray(B), tol)


@functools.partial(jax.jit, static_argnums=3)
def _coverage(model, A, B, tol):
    AB = jnp.concatenate([jnp.asarray(A), jnp.asarray(B)], axis=-1)  # (N, 4, 5)
    mid = jnp.concatenate([model.A_mid, model.B_mid], axis=-1)
    half = jnp.concatenate([model.A_half, model.B_half], axis=-1)
    dev = (AB - mid[None])[:, _UNCERTAIN_ROWS]  # (N, 2, 5)
    N = half[_UNCERTAIN_ROWS]  # (2, 5)
    slack = tol * jnp.maximum(1.0, jnp.abs(mid[_UNCERTAIN_ROWS]))
    nonzero = jnp.abs(N) > slack
    delta = jnp.where(nonzero[None], dev / jnp.where(nonzero, N, 1.0)[None], jnp.nan)
    inside = jnp.abs(dev) <= (jnp.abs(N) + slack)[None]
    # the certain rows must match exactly (up to tol)
    fixed_ok = jnp.all(jnp.abs((AB - mid[None])[:, :2]) <= (tol * jnp.maximum(1.0, jnp.abs(mid[:2])))[None], axis=(1, 2))
    covered = jnp.all(inside, axis=(1, 2)) & fixed_ok
    finite = jnp.isfinite(delta)
    spread = jnp.max(jnp.where(finite, delta, -jnp.inf), axis=(1, 2)) - jnp.min(
        jnp.where(finite, delta, jnp.inf), axis=(1, 2)
    )
    # Row-wise least squares: delta_i = <M_i, N_i> / <N_i, N_i> (rows with N_i = 0 get 0).
    nn = jnp.sum(N * N, axis=1)
    ch = jnp.sum(dev * N[None], axis=2) / jnp.where(nn > 0, nn, 1.0)[None]  # (N, 2)
    res = jnp.linalg.norm(dev - ch[:, :, None] * N[None], axis=(1, 2)) / jnp.linalg.norm(N)
    return Coverage(
        delta=delta, covered=covered, spread=spread, channel_delta=ch, channel_residual=res
    )


def generalized_plant(model: UncertainLinearization, weights: Weights) -> tuple[Array, Array, Array, Array]:
    """Weighted generalized plant of Sec. V (see the module docstring for the equations).

    Args:
        model: the uncertainty model (midpoints and half-ranges).
        weights: the weighting filters.

    Returns:
        ``(A, B, C, D)`` with ``4 + weights.order`` states, 9 inputs
        (:data:`PLANT_INPUTS`) and 9 outputs (:data:`PLANT_OUTPUTS`); for ``hinfsyn`` use
        ``nmeas=4, ncon=1``. Differentiable in the model and in the weights' cutoffs and gains.
    """
    return _generalized_plant(model, weights)


# Jitted internally so eager calls are cheap; under an outer jit/vmap/grad it simply inlines.
@jax.jit
def _generalized_plant(model, weights):
    A0 = jnp.asarray(model.A_mid)
    dtype = A0.dtype
    B0 = jnp.asarray(model.B_mid, dtype=dtype)
    Nx = jnp.asarray(model.A_half, dtype=dtype)[_UNCERTAIN_ROWS]  # (2, 4)
    Nu = jnp.asarray(model.B_half, dtype=dtype)[_UNCERTAIN_ROWS]  # (2, 1)
    eye = jnp.eye(4, dtype=dtype)
    B_xi = eye[:, 2:4]  # xi1, xi2 enter the dx3, dx4 rows
    B_db = eye[:, 0:2]  # db1, db2 enter the dx1, dx2 rows

    # Weights, as one block-diagonal system: inputs [dx1, dx2, dtau2, n1..n4],
    # outputs [z1, z2, z3, wn1..wn4] (the filtered noises added to the sensors).
    Wn = weights.noise()
    W = append(weights.low1(), weights.low2(), weights.high(), Wn, Wn, Wn, Wn)
    Aw, Bw, Cw, Dw = (jnp.asarray(M, dtype=dtype) for M in W)
    nw = Aw.shape[0]
    # The weights' inputs as functions of [dx; (xi, db, n); dtau2]:
    #   [dx1, dx2] = E_x dx,  dtau2 = u,  n = w[4:8].
    Ex = jnp.zeros((7, 4), dtype=dtype).at[0, 0].set(1.0).at[1, 1].set(1.0)
    Ew = jnp.zeros((7, 8), dtype=dtype).at[3:7, 4:8].set(jnp.eye(4, dtype=dtype))
    Eu = jnp.zeros((7, 1), dtype=dtype).at[2, 0].set(1.0)

    z = lambda r, c: jnp.zeros((r, c), dtype=dtype)
    A = jnp.block([[A0, z(4, nw)], [Bw @ Ex, Aw]])
    B = jnp.block([[B_xi, B_db, z(4, 4), B0], [Bw @ Ew, Bw @ Eu]])
    # Outputs: zeta (2), z (3) = Cw/Dw rows 0-2, y (4) = dx + rows 3-6.
    Cz = jnp.concatenate([Dw[:3] @ Ex, Cw[:3]], axis=1)
    Cy = jnp.concatenate([eye + Dw[3:] @ Ex, Cw[3:]], axis=1)
    C = jnp.concatenate([jnp.concatenate([Nx, z(2, nw)], axis=1), Cz, Cy], axis=0)
    D = jnp.concatenate(
        [
            jnp.concatenate([z(2, 8), Nu], axis=1),
            jnp.concatenate([Dw[:3] @ Ew, Dw[:3] @ Eu], axis=1),
            jnp.concatenate([Dw[3:] @ Ew, Dw[3:] @ Eu], axis=1),
        ],
        axis=0,
    )
    return A, B, C, D


def generalized_plant_statespace(model: UncertainLinearization, weights: Weights):
    """:func:`generalized_plant` as a named ``control.StateSpace`` (python-control).

    Returns:
        ``control.StateSpace`` with inputs :data:`PLANT_INPUTS` and outputs
        :data:`PLANT_OUTPUTS`.
    """
    import control

    A, B, C, D = (np.asarray(M) for M in generalized_plant(model, weights))
    return control.ss(A, B, C, D, inputs=list(PLANT_INPUTS), outputs=list(PLANT_OUTPUTS))
