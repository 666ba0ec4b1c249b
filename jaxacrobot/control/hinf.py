"""H-infinity output-feedback synthesis in pure JAX (two-Riccati / Glover-Doyle formulas).

Plant partition (python-control / SLICOT convention; ``nmeas`` measurements are the last
outputs, ``ncon`` controls the last inputs)::

    x' = A x + B1 w + B2 u
    z  = C1 x + D11 w + D12 u            K: u = K y (lower LFT, positive feedback)
    y  = C2 x + D21 w + D22 u

Method (Zhou, Doyle & Glover 1996, ch. 17; Glover & Doyle 1988; Safonov, Limebeer & Chiang
1989 for the loop shifting):

1. *Loop shifting*: ``D22`` is removed (``y0 = y - D22 u``) and put back at the end,
   ``K = K0 (I + D22 K0)^{-1}``.
2. *Scaling*: ``u = Su u~`` and ``y~ = Sy y0`` with Cholesky factors so that
   ``D12~^T D12~ = I`` and ``D21~ D21~^T = I``. The orthogonal rotations that would make
   ``D12 = [0; I]``, ``D21 = [0, I]`` are never formed: the general-``D11`` formulas of
   ZDG Thm 17.1 are written with the projectors ``Pu = I - D12 D12^T`` and
   ``Pv = I - D21^T D21`` (basis-free, hence smooth in the data; the central controller
   does not depend on the complement bases). E.g. condition (i) is
   ``gamma > max(||Pu D11||, ||D11 Pv||)``.
3. *Riccati equations* for ``gamma``: ``X = Ric(H_inf)``, ``Y = Ric(J_inf)`` (ZDG (17.3)),
   each solved as ``A^T X + X A - X G X + Q = 0`` with indefinite ``G`` by
   :func:`jaxacrobot.control.riccati.solve_are`.
4. *Feasibility* of ``gamma`` (ZDG Thm 17.1): condition (i), ``X`` and ``Y`` stabilizing
   and positive semidefinite, ``rho(X Y) < gamma^2``, each measured in the Riccati
   solver's balanced coordinates (:class:`HinfConditions`): a solve counts as stabilizing
   when its relative residual *or* the backward error of its invariant subspace is small
   (a solution at rounding level of zero has a meaningless relative residual), its closed
   loop is off the imaginary axis relative to each eigenvalue's own modulus (a stiff
   plant's slow weight pole is tiny next to the Hamiltonian's norm, not on the axis), and
   near a blow-up of ``X`` the PSD test reads ``X^-1`` from the same subspace. ``Q`` of the
   Y (X) equation is exactly 0 when ``D21`` (``D12``) is square, and is set so.
5. *gamma-iteration*: bisection on ``log gamma`` between ``max(gamma_min, bound (i))`` and
   ``gamma_max`` with a fixed number of steps (``lax.fori_loop``), so it jits and vmaps.
   The loop records which condition fails just below the result (``HinfResult.binding``)
   and, where the test fails early near a blow-up, extrapolates that condition's distance
   to its zero.
6. *Central controller* (``Q = 0`` in the parametrization) at
   ``gamma = (1 + margin) gamma_opt`` (default margin 1e-4).

Differentiation: ``gamma_opt`` has a total derivative (``custom_jvp`` of the search). At
``gamma_opt`` the binding condition ``phi(theta, gamma) = 0`` holds, so
``d gamma_opt = -phi_theta dtheta / phi_gamma`` (implicit function theorem): ``phi`` is
``rho(X Y) - gamma^2`` (coupling; eigenvector perturbation with the Riccati tangents),
the vanishing eigenvalue of ``X^-1`` or ``Y^-1`` (PSD lost through infinity), a
Hamiltonian eigenvalue pair colliding on the imaginary axis, or condition (i). Where two
conditions bind at once (``BINDING[binding] == "several"``) ``gamma_opt`` is not
differentiable and its tangent is NaN, never a silent zero; on the ``gamma_min`` floor it
is 0. The controller is built at ``(1 + margin) gamma_opt`` with that level traced, so its
derivative includes ``d gamma_opt``; the rest flows through the Riccati solutions
(implicit function theorem in ``solve_are``), the scalings and the controller formulas.

References:
    K. Glover, J. C. Doyle, "State-space formulae for all stabilizing controllers that
    satisfy an H-infinity norm bound and relations to risk sensitivity", Systems &
    Control Letters 11 (1988).
    J. C. Doyle, K. Glover, P. P. Khargonekar, B. A. Francis, "State-space solutions to
    standard H2 and H-infinity control problems", IEEE TAC 34 (1989).
    M. G. Safonov, D. J. N. Limebeer, R. Y. Chiang, "Simplifying the H-infinity theory via
    loop-shifting, matrix-pencil and descriptor concepts", Int. J. Control 50 (1989).
    K. Zhou, J. C. Doyle, K. Glover, *Robust and Optimal Control*, Prentice Hall 1996, ch. 17.
    S. Boyd, V. Balakrishnan, P. Kabamba, "A bisection method for computing the
    H-infinity norm of a transfer matrix", Math. Control Signals Systems 2 (1989);
    N. A. Bruinsma, M. Steinbuch, "A fast algorithm to compute the H-infinity norm of a
    transfer function matrix", Systems & Control Letters 14 (1990).
"""

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from jaxacrobot._types import Array
from jaxacrobot.control.riccati import (_after, _balanced, _float_dtype, _hamiltonian, _lyapunov_operator,
                                       _solve_are_info)

__all__ = [
    "BINDING",
    "HinfConditions",
    "HinfResult",
    "hinfsyn",
    "check_assumptions",
    "lower_lft",
    "frequency_response",
    "hinf_norm",
    "to_statespace",
]

StateSpaceTuple = tuple  # (A, B, C, D)


# ---------------------------------------------------------------------------------------
# Results and conversions
# ---------------------------------------------------------------------------------------


class HinfResult(NamedTuple):
    """Result of :func:`hinfsyn`.

    Attributes:
        gamma: () the level the controller was synthesized at, ``(1 + margin) gamma_opt``
            (or the requested ``gamma``); ``||Fl(P, K)||_inf < gamma`` when ``ok``.
        gamma_opt: () bisection estimate of the optimal level (the smallest feasible
            ``gamma`` found, within ``rtol``); NaN when ``gamma`` was given or no level up
            to ``gamma_max`` is feasible.
        controller: ``(Ak, Bk, Ck, Dk)``, shapes (n, n), (n, nmeas), (ncon, n),
            (ncon, nmeas); ``u = K y``. NaN-filled when not ok.
        closed_loop: ``(A, B, C, D)`` of ``Fl(P, K)`` from ``w`` to ``z``, state ``[x, xk]``.
        ok: () bool. True when ``gamma`` is feasible (all conditions of ZDG Thm 17.1 hold
            numerically) and the closed loop is stable.
        X: (n, n) the ``X_inf`` Riccati solution at ``gamma`` (of the scaled problem).
        Y: (n, n) the ``Y_inf`` Riccati solution at ``gamma``.
        binding: () int32, which condition fixes ``gamma_opt``: ``BINDING[binding]``
            (``"coupling"``, ``"x_hamiltonian"``, ... ``"several"`` where two bind at once and
            ``gamma_opt`` has no derivative, ``"none"`` when ``gamma`` was given).
        conditions: :class:`HinfConditions` at ``gamma``, each with how well it holds.
    """

    gamma: Array
    gamma_opt: Array
    controller: StateSpaceTuple
    closed_loop: StateSpaceTuple
    ok: Array
    X: Array
    Y: Array
    binding: Array
    conditions: "HinfConditions"

    def to_statespace(self):
        """The controller as a ``control.StateSpace`` (python-control)."""
        return to_statespace(self.controller)

    def closed_loop_statespace(self):
        """The closed loop ``Fl(P, K)`` as a ``control.StateSpace``."""
        return to_statespace(self.closed_loop)


def to_statespace(sys, **kwargs):
    """``(A, B, C, D)`` arrays to a ``control.StateSpace`` (``kwargs`` go to ``control.ss``)."""
    import control

    return control.ss(*(np.asarray(M) for M in sys), **kwargs)


def _is_tracer(x) -> bool:
    return isinstance(x, jax.core.Tracer)


def _as_arrays(P):
    """``control.StateSpace`` or ``(A, B, C, D)`` -> four 2-d float arrays of one dtype."""
    if hasattr(P, "A") and hasattr(P, "B") and hasattr(P, "C") and hasattr(P, "D"):
        mats = (P.A, P.B, P.C, P.D)
        if getattr(P, "dt", 0) not in (0, None):
            raise ValueError("hinfsyn: only continuous-time plants are supported (P.dt must be 0)")
    else:
        try:
            mats = tuple(P)
        except TypeError:
            raise ValueError("hinfsyn: P must be a control.StateSpace or an (A, B, C, D) tuple") from None
        if len(mats) != 4:
            raise ValueError(f"hinfsyn: P must be (A, B, C, D); got a sequence of length {len(mats)}")
    dtype = _float_dtype(*mats)
    mats = tuple(jnp.asarray(M, dtype=dtype) for M in mats)
    A, B, C, D = mats
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"hinfsyn: A must be square, got shape {A.shape}")
    n = A.shape[0]
    if B.ndim != 2 or B.shape[0] != n:
        raise ValueError(f"hinfsyn: B must be (n, m) = ({n}, m), got shape {B.shape}")
    if C.ndim != 2 or C.shape[1] != n:
        raise ValueError(f"hinfsyn: C must be (p, n) = (p, {n}), got shape {C.shape}")
    if D.shape != (C.shape[0], B.shape[1]):
        raise ValueError(f"hinfsyn: D must be (p, m) = {(C.shape[0], B.shape[1])}, got shape {D.shape}")
    return A, B, C, D


class _Plant(NamedTuple):
    A: Array
    B1: Array
    B2: Array
    C1: Array
    C2: Array
    D11: Array
    D12: Array
    D21: Array
    D22: Array


def _partition(A, B, C, D, nmeas, ncon) -> _Plant:
    m1 = B.shape[1] - ncon
    p1 = C.shape[0] - nmeas
    return _Plant(
        A=A, B1=B[:, :m1], B2=B[:, m1:], C1=C[:p1], C2=C[p1:],
        D11=D[:p1, :m1], D12=D[:p1, m1:], D21=D[p1:, :m1], D22=D[p1:, m1:],
    )


def _check_sizes(A, B, C, nmeas, ncon):
    for name, v in (("nmeas", nmeas), ("ncon", ncon)):
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
            raise ValueError(f"hinfsyn: {name} must be an int >= 1, got {v!r}")
    m, p, n = B.shape[1], C.shape[0], A.shape[0]
    if n == 0:
        raise ValueError("hinfsyn: the plant needs at least one state")
    if ncon >= m:
        raise ValueError(f"hinfsyn: ncon = {ncon} leaves no exogenous input (P has {m} inputs)")
    if nmeas >= p:
        raise ValueError(f"hinfsyn: nmeas = {nmeas} leaves no performance output (P has {p} outputs)")
    if ncon > p - nmeas:
        raise ValueError(
            f"hinfsyn: D12 ({p - nmeas} x {ncon}) cannot have full column rank: need "
            f"ncon <= number of performance outputs"
        )
    if nmeas > m - ncon:
        raise ValueError(
            f"hinfsyn: D21 ({nmeas} x {m - ncon}) cannot have full row rank: need "
            f"nmeas <= number of exogenous inputs"
        )


# ---------------------------------------------------------------------------------------
# Assumptions (concrete data, numpy)
# ---------------------------------------------------------------------------------------


def _axis_modes(Ar, Cr, rtol=1e-9):
    """Eigenvalues of ``Ar`` on the imaginary axis that are unobservable from ``Cr``."""
    n = Ar.shape[0]
    scale = max(1.0, np.linalg.norm(Ar, 2), np.linalg.norm(Cr, 2) if Cr.size else 0.0)
    bad = []
    for lam in np.linalg.eigvals(Ar):
        if abs(lam.real) <= 1e-7 * max(1.0, abs(lam)):
            w = lam.imag
            M = np.vstack([Ar - 1j * w * np.eye(n), Cr])
            smin = np.linalg.svd(M, compute_uv=False)[-1]
            if smin <= rtol * scale:
                bad.append(w)
    return bad


def _pbh_failures(A, M, rtol=1e-9, side="B"):
    """Eigenvalues ``lam`` of A with ``Re lam >= 0`` where ``[A - lam I, M]`` (B side) or
    ``[A - lam I; M]`` (C side) loses rank."""
    n = A.shape[0]
    scale = max(1.0, np.linalg.norm(A, 2), np.linalg.norm(M, 2) if M.size else 0.0)
    bad = []
    for lam in np.linalg.eigvals(A):
        if lam.real >= -1e-9 * max(1.0, abs(lam)):
            P = np.hstack([A - lam * np.eye(n), M]) if side == "B" else np.vstack([A - lam * np.eye(n), M])
            if np.linalg.svd(P, compute_uv=False)[-1] <= rtol * scale:
                bad.append(lam)
    return bad


def check_assumptions(P, nmeas: int, ncon: int) -> None:
    """Checks the standing assumptions of H-infinity synthesis on concrete data (numpy).

    (A1) ``(A, B2)`` stabilizable and ``(C2, A)`` detectable; (A2) ``D12`` full column rank and
    ``D21`` full row rank; (A3) ``[A - jwI, B2; C1, D12]`` full column rank for every real
    ``w``; (A4) ``[A - jwI, B1; C2, D21]`` full row rank for every real ``w``. (A3) is tested
    as "no imaginary-axis eigenvalue of ``A - B2 D12^+ C1`` is unobservable from
    ``(I - D12 D12^+) C1``", (A4) dually; rank decisions use a relative tolerance of 1e-9.

    Args:
        P: ``control.StateSpace`` or ``(A, B, C, D)``.
        nmeas: number of measurements (last outputs).
        ncon: number of controls (last inputs).

    Raises:
        ValueError: naming the first condition that fails.
    """
    A, B, C, D = (np.asarray(M, dtype=float) for M in _as_arrays(P))
    _check_sizes(A, B, C, nmeas, ncon)
    for name, M in (("A", A), ("B", B), ("C", C), ("D", D)):
        if not np.all(np.isfinite(M)):
            raise ValueError(f"hinfsyn: {name} must be finite")
    pl = _partition(A, B, C, D, nmeas, ncon)
    pl = _Plant(*(np.asarray(M) for M in pl))
    sv12 = np.linalg.svd(pl.D12, compute_uv=False)
    if sv12[-1] <= 1e-9 * max(1.0, sv12[0]):
        raise ValueError(
            f"hinfsyn: D12 must have full column rank (assumption A2); its singular values are {sv12}"
        )
    sv21 = np.linalg.svd(pl.D21, compute_uv=False)
    if sv21[-1] <= 1e-9 * max(1.0, sv21[0]):
        raise ValueError(
            f"hinfsyn: D21 must have full row rank (assumption A2); its singular values are {sv21}"
        )
    bad = _pbh_failures(pl.A, pl.B2, side="B")
    if bad:
        raise ValueError(f"hinfsyn: (A, B2) is not stabilizable (assumption A1): mode(s) {bad} not reachable")
    bad = _pbh_failures(pl.A, pl.C2, side="C")
    if bad:
        raise ValueError(f"hinfsyn: (C2, A) is not detectable (assumption A1): mode(s) {bad} not observable")
    D12p = np.linalg.pinv(pl.D12)
    Ar = pl.A - pl.B2 @ D12p @ pl.C1
    Cr = (np.eye(pl.D12.shape[0]) - pl.D12 @ D12p) @ pl.C1
    bad = _axis_modes(Ar, Cr)
    if bad:
        raise ValueError(
            "hinfsyn: [A - jwI, B2; C1, D12] loses column rank on the imaginary axis "
            f"(assumption A3; the control-to-error path has a j-omega-axis zero) at w = {bad} rad/s"
        )
    D21p = np.linalg.pinv(pl.D21)
    Ar = pl.A - pl.B1 @ D21p @ pl.C2
    Br = pl.B1 @ (np.eye(pl.D21.shape[1]) - D21p @ pl.D21)
    bad = _axis_modes(Ar.T, Br.T)
    if bad:
        raise ValueError(
            "hinfsyn: [A - jwI, B1; C2, D21] loses row rank on the imaginary axis "
            f"(assumption A4; the disturbance-to-measurement path has a j-omega-axis zero) at w = {bad} rad/s"
        )


# ---------------------------------------------------------------------------------------
# The gamma-dependent core (pure JAX)
# ---------------------------------------------------------------------------------------


class _Scaled(NamedTuple):
    """The loop-shifted, scaled problem (D22 = 0, D12^T D12 = I, D21 D21^T = I)."""

    pl: _Plant
    Su: Array  # (m2, m2): u = Su u~
    Sy: Array  # (p2, p2): y~ = Sy (y - D22 u)
    Pu: Array  # (p1, p1): I - D12 D12^T
    Pv: Array  # (m1, m1): I - D21^T D21


def _scale(pl: _Plant) -> _Scaled:
    Lu = jnp.linalg.cholesky(pl.D12.T @ pl.D12)  # D12^T D12 = Lu Lu^T
    Su = jax.scipy.linalg.solve_triangular(Lu, jnp.eye(Lu.shape[0], dtype=Lu.dtype), lower=True).T
    Ly = jnp.linalg.cholesky(pl.D21 @ pl.D21.T)  # D21 D21^T = Ly Ly^T
    Sy = jax.scipy.linalg.solve_triangular(Ly, jnp.eye(Ly.shape[0], dtype=Ly.dtype), lower=True)
    B2, D12 = pl.B2 @ Su, pl.D12 @ Su
    C2, D21 = Sy @ pl.C2, Sy @ pl.D21
    sp = _Plant(A=pl.A, B1=pl.B1, B2=B2, C1=pl.C1, C2=C2, D11=pl.D11, D12=D12, D21=D21,
                D22=jnp.zeros_like(pl.D22))
    Pu = jnp.eye(D12.shape[0], dtype=D12.dtype) - D12 @ D12.T
    Pv = jnp.eye(D21.shape[1], dtype=D21.dtype) - D21.T @ D21
    return _Scaled(pl=sp, Su=Su, Sy=Sy, Pu=Pu, Pv=Pv)


def _gamma_lower_bound(s: _Scaled) -> Array:
    """ZDG Thm 17.1 (i): max(||[D1111, D1112]||, ||[D1111; D1121]||) = max(||Pu D11||, ||D11 Pv||)."""
    D11 = s.pl.D11
    if D11.size == 0:
        return jnp.zeros((), dtype=D11.dtype)
    return jnp.maximum(jnp.linalg.norm(s.Pu @ D11, 2), jnp.linalg.norm(D11 @ s.Pv, 2))


class _AREData(NamedTuple):
    """The X and Y Riccati equations at one ``gamma``, stacked (index 0: X, 1: Y).

    Each is ``A^T P + P A - P G P + Q = 0`` (the Y equation in its transposed, X-like
    form), plus the factors that give ``F`` and ``L`` from the solutions.
    """

    A: Array  # (2, n, n)
    G: Array  # (2, n, n)
    Q: Array  # (2, n, n)
    RiD1C1: Array  # (m, n): R^-1 D1o^T C1
    RiBt: Array  # (m, n): R^-1 B^T
    RtDB1: Array  # (p, n): Rt^-1 Do1 B1^T
    RtC: Array  # (p, n): Rt^-1 C


def _are_data(s: _Scaled, gamma) -> _AREData:
    """ZDG (17.3): ``X = Ric(H_inf)``, ``Y = Ric(J_inf)`` with general ``D11`` (pure data, no solve)."""
    pl = s.pl
    A, B1, B2, C1, C2, D11, D12, D21 = pl.A, pl.B1, pl.B2, pl.C1, pl.C2, pl.D11, pl.D12, pl.D21
    dt = A.dtype
    n = A.shape[0]
    m1, m2 = B1.shape[1], B2.shape[1]
    p1, p2 = C1.shape[0], C2.shape[0]
    g2 = gamma**2
    B = jnp.concatenate([B1, B2], axis=1)
    C = jnp.concatenate([C1, C2], axis=0)
    D1o = jnp.concatenate([D11, D12], axis=1)  # (p1, m)
    Do1 = jnp.concatenate([D11, D21], axis=0)  # (p, m1)
    Jm = jnp.concatenate([jnp.ones(m1, dt), jnp.zeros(m2, dt)])
    Jp = jnp.concatenate([jnp.ones(p1, dt), jnp.zeros(p2, dt)])
    R = D1o.T @ D1o - g2 * jnp.diag(Jm)
    Rt = Do1 @ Do1.T - g2 * jnp.diag(Jp)
    # X: H_inf = [A 0; -C1'C1 -A'] - [B; -C1'D1o] R^-1 [D1o'C1, B'] (ZDG 17.1)
    RiS = jnp.linalg.solve(R, jnp.concatenate([D1o.T @ C1, B.T], axis=1))  # R^-1 [D1o'C1, B']
    RiD1C1, RiBt = RiS[:, :n], RiS[:, n:]
    Ax = A - B @ RiD1C1
    Gx = B @ RiBt
    Qx = C1.T @ C1 - (C1.T @ D1o) @ RiD1C1
    # Y: J_inf = [A' 0; -B1B1' -A] - [C'; -B1Do1'] Rt^-1 [Do1B1', C]
    RtS = jnp.linalg.solve(Rt, jnp.concatenate([Do1 @ B1.T, C], axis=1))
    RtDB1, RtC = RtS[:, :n], RtS[:, n:]
    Ay = A.T - C.T @ RtDB1
    Gy = C.T @ RtC
    Qy = B1 @ B1.T - (B1 @ Do1.T) @ RtDB1
    sym = lambda M: 0.5 * (M + M.T)
    # With D21 square (as many measurements as disturbances) Rt^-1 Do1 = [0; D21^-T], so
    # Qy = B1 (I - Do1' Rt^-1 Do1) B1' is exactly 0 for every gamma; formed as a
    # difference it is a rounding residue, which the Y equation (often stiff: weight poles
    # near the imaginary axis) can amplify into a visibly indefinite Y. Likewise Qx = 0
    # for square D12. Both are static shape facts.
    if m1 == p2:
        Qy = jnp.zeros_like(Qy)
    if p1 == m2:
        Qx = jnp.zeros_like(Qx)
    return _AREData(
        A=jnp.stack([Ax, Ay]), G=jnp.stack([sym(Gx), sym(Gy)]), Q=jnp.stack([sym(Qx), sym(Qy)]),
        RiD1C1=RiD1C1, RiBt=RiBt, RtDB1=RtDB1, RtC=RtC,
    )


class _Riccatis(NamedTuple):
    X: Array
    Y: Array
    F: Array  # (m, n)
    L: Array  # (n, p)
    ok: Array  # (2,) solve_are's flags of X and Y
    residual: Array  # (2,) their relative residuals
    backward_error: Array  # (2,) subspace backward errors (balanced coordinates)
    Z: Array  # (2, n, n) X^-1 and Y^-1 from the invariant subspaces (no derivative)
    z_rcond: Array  # (2,) reciprocal condition of those (small: X or Y singular)


def _riccatis(s: _Scaled, gamma, are_kwargs, d: _AREData | None = None) -> _Riccatis:
    d = _are_data(s, gamma) if d is None else d
    # Both equations in one batched solve: one Riccati solver in the compiled program.
    rr, bres, Z, rcond = jax.vmap(lambda a, g, q: _solve_are_info(a, g, q, inverse=True, **are_kwargs))(
        d.A, d.G, d.Q)
    X, Y = rr.X[0], rr.X[1]
    F = -(d.RiD1C1 + d.RiBt @ X)  # -R^-1 (D1o'C1 + B'X)
    L = -(d.RtDB1.T + Y @ d.RtC.T)  # -(B1 Do1' + Y C') Rt^-1  (Rt symmetric)
    return _Riccatis(X=X, Y=Y, F=F, L=L, ok=rr.ok, residual=rr.residual, backward_error=bres, Z=Z,
                     z_rcond=rcond)


#: relative tolerance of the positive-semidefiniteness tests (``HinfConditions.x_min_eig``)
_PSD_TOL = 1e-8


#: reciprocal condition above which ``Z = X^-1`` from the invariant subspace is trusted
_Z_RCOND = 1e-6
#: closed-loop eigenvalues of a Riccati solution nearer the imaginary axis than this
#: (relative to their modulus plus sqrt(eps) times the balanced Hamiltonian's norm) count as on it
_AXIS_TOL = 1e-11
#: eigenvalues this close (relative) count as repeated: gamma_opt is not differentiable there
_REPEATED = 1e-6
#: smallest relative spacing of the two feasible levels that extrapolate gamma_opt
_SPACING = 1e-6
#: how far below the smallest feasible level the extrapolated gamma_opt may lie (relative)
_EXTRAPOLATE = 1e-6
#: ``X`` counts as near a blow-up (its inverse decides the PSD test) above this times its natural size
_BIG = 1e4


def _solution_measures(A, G, Q, P, Z, z_rcond):
    """``(min_eig, blowup, collision)`` of a Riccati solution ``P``, in the Riccati solver's
    balanced coordinates (``P_z = D P D``, ``Z_z = D^-1 Z D^-1``, ``Z = P^-1``).

    ``min_eig``: the smallest eigenvalue of ``P_z`` relative to ``||P_z||_2 + nu``, where
    ``nu = ||Q_z|| / ||A_z|| + ||A_z|| / ||G_z||`` is the solution's natural size there, so a
    solution at rounding level of zero passes the PSD test. Where ``P`` is large (above
    1e4 ``nu``: near the level where it passes through infinity) ``P`` is computed
    inaccurately but ``Z`` is not, and ``nu lambda_min(Z_z)`` changes sign at that level:
    it decides the test there. ``blowup`` (``nu lambda_min(Z_z)``, or ``nu /
    lambda_max(P_z)`` away from a blow-up) and ``collision`` (the squared gap of
    ``A_z - G_z P_z`` to the imaginary axis, relative to the Hamiltonian) fall linearly to 0
    at the level where ``P`` passes through infinity, respectively where two Hamiltonian
    eigenvalues collide on the axis: the gamma search extrapolates them to that level.
    """
    Az, Gz, Qz, dd = _balanced(A, G, Q, 4)
    Pz = P * dd
    ev = jnp.linalg.eigvalsh(Pz)
    tiny = jnp.finfo(P.dtype).tiny
    nA = jnp.maximum(jnp.linalg.norm(Az), tiny)
    nu = jnp.linalg.norm(Qz) / nA + nA / jnp.maximum(jnp.linalg.norm(Gz), tiny)
    min_eig = ev[0] / jnp.maximum(jnp.max(jnp.abs(ev)) + nu, tiny)
    # Near a blow-up (P large) P is inaccurate; Z = P^-1 from the subspace is not, and its
    # eigenvalue through zero marks the blow-up. Elsewhere Z may not exist (P singular).
    Zz = _finite(_after(Z / dd, ev))  # factorizations one at a time (riccati._after)
    z_min = jnp.linalg.eigvalsh(Zz)[0] * nu
    big = ev[-1] > _BIG * nu
    z_valid = big & (z_rcond > _Z_RCOND) & jnp.all(jnp.isfinite(Z))
    min_eig = jnp.where(z_valid, jnp.minimum(min_eig, z_min), min_eig)
    blowup = jnp.where(z_valid, z_min, nu / jnp.maximum(ev[-1], tiny))
    lam = jnp.linalg.eigvals(_after(Az - Gz @ Pz, z_min))
    normH = jnp.maximum(jnp.sqrt(2 * jnp.sum(Az**2) + jnp.sum(Gz**2) + jnp.sum(Qz**2)), tiny)
    # each eigenvalue's distance to the axis relative to its own size (plus a rounding-level
    # floor): a stiff plant's slow real modes (e.g. a weight pole at 1e-2 next to one at
    # 1e5) are far from the axis although tiny relative to the Hamiltonian's norm
    floor = jnp.sqrt(jnp.finfo(P.dtype).eps) * normH
    collision = jnp.min(jnp.abs(jnp.real(lam)) / (jnp.abs(lam) + floor)) ** 2
    return min_eig, blowup, collision


def _spectral_radius_xy(X, Y) -> Array:
    """rho(X Y) for symmetric PSD X, Y: lambda_max(Y^1/2 X Y^1/2) (eigh only)."""
    ev, V = jnp.linalg.eigh(Y)
    Yh = (V * jnp.sqrt(jnp.maximum(ev, 0.0))[None, :]) @ V.T
    return jnp.max(jnp.linalg.eigvalsh(Yh @ X @ Yh))


def _axis_gap(A, G, Q) -> Array:
    """min |Re lambda| over the Hamiltonian's eigenvalues, relative to its Frobenius norm."""
    H = _hamiltonian(A, G, Q)
    lam = jnp.linalg.eigvals(jnp.where(jnp.all(jnp.isfinite(H)), H, 0.0))
    return jnp.min(jnp.abs(jnp.real(lam))) / jnp.maximum(jnp.linalg.norm(H), jnp.finfo(A.dtype).tiny)


#: backward error below which a failed Riccati solve counts as "subspace found, not a graph"
_SUBSPACE_TOL = 1e-8


class HinfConditions(NamedTuple):
    """The conditions of ZDG Thm 17.1 at one level ``gamma``, with how well each holds.

    ``gamma`` is feasible (``feasible``) when ``gamma > d11_bound``, both Riccati
    equations have stabilizing solutions (``x_ok``, ``y_ok``: ``solve_are``'s flag, i.e.
    a finite solution with ``A - G X`` Hurwitz and a small residual), both are positive
    semidefinite (``x_min_eig``, ``y_min_eig`` >= -1e-8) and ``rho < 1``. A Riccati solve
    fails in one of two ways: eigenvalues of the Hamiltonian on the imaginary axis (the
    sign iteration does not converge: large ``x_backward_error``, ``x_gap`` ~ 0), or a
    stable invariant subspace that is found accurately (``x_backward_error`` at rounding
    level) but is not the graph of a stabilizing solution: ``X_inf`` passes through
    infinity, the way ``X_inf >= 0`` is lost as ``gamma`` decreases. No field carries a
    derivative.

    Attributes:
        gamma: () the level.
        d11_bound: () condition (i), ``max(||Pu D11||, ||D11 Pv||)``.
        x_ok, y_ok: () bool, stabilizing solutions found.
        x_residual, y_residual: () relative residuals of the solutions.
        x_backward_error, y_backward_error: () backward errors of the computed stable
            invariant subspaces (relative to the Hamiltonian, balanced coordinates).
        x_gap, y_gap: () smallest ``|Re lambda|`` of the Hamiltonian, relative to its norm
            (NaN where not evaluated: inside the gamma search).
        x_min_eig, y_min_eig: () smallest eigenvalue of the solution relative to its size
            (balanced coordinates); below -1e-8 means it is not PSD.
        rho: () ``rho(X Y) / gamma^2``, the coupling condition holds when < 1.
        feasible: () bool, all of the above hold.
    """

    gamma: Array
    d11_bound: Array
    x_ok: Array
    y_ok: Array
    x_residual: Array
    y_residual: Array
    x_backward_error: Array
    y_backward_error: Array
    x_gap: Array
    y_gap: Array
    x_min_eig: Array
    y_min_eig: Array
    rho: Array
    feasible: Array

    def failures(self) -> list[str]:
        """Concrete data: one line per condition that fails, with by how much."""
        out = []
        if not float(self.gamma) > float(self.d11_bound):
            out.append(f"condition (i): gamma <= max(||Pu D11||, ||D11 Pv||) = {float(self.d11_bound):.6g}")
        for k, name in (("x", "X"), ("y", "Y")):
            bres = float(getattr(self, f"{k}_backward_error"))
            gap = float(getattr(self, f"{k}_gap"))
            if not bool(getattr(self, f"{k}_ok")):
                if bres <= _SUBSPACE_TOL:
                    out.append(f"{name}_inf >= 0 fails: {name}_inf passes through infinity (the stable "
                               f"invariant subspace is found, backward error {bres:.2g}, but is not the "
                               "graph of a stabilizing solution)")
                else:
                    out.append(f"{name}_inf Riccati equation has no stabilizing solution: Hamiltonian "
                               f"eigenvalues on or near the imaginary axis (relative gap {gap:.2g}, "
                               f"subspace backward error {bres:.2g})")
            elif not float(getattr(self, f"{k}_min_eig")) >= -_PSD_TOL:
                out.append(f"{name}_inf >= 0 fails: relative smallest eigenvalue "
                           f"{float(getattr(self, f'{k}_min_eig')):.3g}")
        if bool(self.x_ok) and bool(self.y_ok) and not float(self.rho) < 1:
            out.append(f"coupling: rho(X_inf Y_inf) = {float(self.rho):.6g} gamma^2 >= gamma^2")
        return out


def _evaluate(s: _Scaled, gamma, are_kwargs, gaps: bool = False):
    """``(HinfConditions, _Riccatis, _AREData, boundary distances)`` at ``gamma``."""
    d = _are_data(s, gamma)
    r = _riccatis(s, gamma, are_kwargs, d)
    Xs = lax.stop_gradient(jnp.where(r.ok[0], r.X, 0.0))
    Ys = lax.stop_gradient(jnp.where(r.ok[1], r.Y, 0.0))
    dA, dG, dQ = (lax.stop_gradient(M) for M in (d.A, d.G, d.Q))
    Zs, rc = lax.stop_gradient(r.Z), lax.stop_gradient(r.z_rcond)
    mins, blow, coll = jax.vmap(_solution_measures)(dA, dG, dQ, jnp.stack([Xs, Ys]), Zs, rc)
    nan = jnp.full((2,), jnp.nan, dtype=Xs.dtype)
    gamma_s = lax.stop_gradient(jnp.asarray(gamma, dtype=Xs.dtype))
    # every factorization after the previous one (riccati._after)
    rho = _spectral_radius_xy(Xs, _after(Ys, coll)) / gamma_s**2
    gap = jax.vmap(_axis_gap)(_after(dA, rho), dG, dQ) if gaps else nan
    bound = lax.stop_gradient(_gamma_lower_bound(s))
    # A stabilizing solution whose closed loop has eigenvalues at rounding distance of the
    # imaginary axis is not one: there, just past a collision of Hamiltonian eigenvalues on
    # the axis, the sign iteration still converges (rounding picks the sides).
    ok_x = r.ok[0] & (coll[0] > _AXIS_TOL**2)
    ok_y = r.ok[1] & (coll[1] > _AXIS_TOL**2)
    feasible = (
        (gamma_s > bound) & ok_x & ok_y & (mins[0] >= -_PSD_TOL) & (mins[1] >= -_PSD_TOL) & (rho < 1)
    )
    res, bres = (lax.stop_gradient(v) for v in (r.residual, r.backward_error))
    c = HinfConditions(
        gamma=gamma_s, d11_bound=bound, x_ok=ok_x, y_ok=ok_y, x_residual=res[0], y_residual=res[1],
        x_backward_error=bres[0], y_backward_error=bres[1], x_gap=gap[0], y_gap=gap[1],
        x_min_eig=mins[0], y_min_eig=mins[1], rho=rho, feasible=feasible,
    )
    # distances to the boundary of each condition, ~linear in gamma near it (_bisect)
    mu = jnp.stack([1 - rho, blow[0], blow[1], coll[0], coll[1], 1 - bound / gamma_s])
    return c, r, d, mu


def _central_controller(s: _Scaled, gamma, r: _Riccatis):
    """Central controller of ZDG Thm 17.1 (b) for the scaled problem, basis-free form.

    With ``F = [F1; F2]`` (rows for w, u) and ``L = [L1, L2]`` (columns for z, y), the
    partition blocks of the theorem are ``F12 = D21 F1`` and ``L12 = L1 D12``. The factors
    ``D^12`` and ``D^21`` cancel from the central controller:
    ``B^1 = -Z L2 + Z (B2 + L12) D^11``, ``C^1 = F2 - D^11 (C2 + F12)``,
    ``A^ = A + B F - B^1 (C2 + F12)``, ``D^11`` as below, ``Z = (I - Y X / gamma^2)^-1``.
    """
    pl = s.pl
    A, B1, B2, C2, D11, D12, D21 = pl.A, pl.B1, pl.B2, pl.C2, pl.D11, pl.D12, pl.D21
    n = A.shape[0]
    m1, p1 = B1.shape[1], pl.C1.shape[0]
    X, Y, F, L = r.X, r.Y, r.F, r.L
    F1, F2 = F[:m1], F[m1:]
    L1, L2 = L[:, :p1], L[:, p1:]
    F12 = D21 @ F1
    L12 = L1 @ D12
    g2 = gamma**2
    # D^11 = -D1121 D1111' (g2 I - D1111 D1111')^-1 D1112 - D1122, with the blocks
    # written through Pu, Pv: D1111 D1111' ~ Pu D11 Pv D11' Pu, etc.
    Pu, Pv = s.Pu, s.Pv
    M = Pu @ D11 @ Pv @ D11.T @ Pu
    inner = jnp.linalg.solve(g2 * jnp.eye(p1, dtype=A.dtype) - M, Pu @ D11 @ D21.T)
    Dh = -(D12.T @ D11 @ Pv @ D11.T @ Pu) @ inner - D12.T @ D11 @ D21.T
    Zinv = jnp.eye(n, dtype=A.dtype) - Y @ X / g2
    ZB = jnp.linalg.solve(Zinv, jnp.concatenate([B2 + L12, L2], axis=1))
    ZB2, ZL2 = ZB[:, : B2.shape[1]], ZB[:, B2.shape[1]:]
    Bh1 = -ZL2 + ZB2 @ Dh
    Cbar = C2 + F12
    Ch1 = F2 - Dh @ Cbar
    Ah = A + B1 @ F1 + B2 @ F2 - Bh1 @ Cbar
    return Ah, Bh1, Ch1, Dh


def _unscale(K, s: _Scaled, D22):
    """Controller of the original plant from that of the scaled, D22-free one."""
    Ak, Bk, Ck, Dk = K
    Bk, Ck, Dk = Bk @ s.Sy, s.Su @ Ck, s.Su @ Dk @ s.Sy  # u = Su u~, y~ = Sy y0
    # Loop shift back: u = K0 (y - D22 u)  =>  u = (I + Dk D22)^-1 (Ck xk + Dk y).
    m2 = Dk.shape[0]
    Mx = jnp.linalg.inv(jnp.eye(m2, dtype=Dk.dtype) + Dk @ D22)
    Ak2 = Ak - Bk @ D22 @ Mx @ Ck
    Bk2 = Bk - Bk @ D22 @ Mx @ Dk
    return Ak2, Bk2, Mx @ Ck, Mx @ Dk


def _lft(pl: _Plant, K):
    Ak, Bk, Ck, Dk = K
    A, B1, B2, C1, C2, D11, D12, D21, D22 = pl
    m2, p2 = B2.shape[1], C2.shape[0]
    Ru = jnp.linalg.inv(jnp.eye(m2, dtype=A.dtype) - Dk @ D22)
    Ry = jnp.linalg.inv(jnp.eye(p2, dtype=A.dtype) - D22 @ Dk)
    Acl = jnp.block([[A + B2 @ Ru @ Dk @ C2, B2 @ Ru @ Ck], [Bk @ Ry @ C2, Ak + Bk @ Ry @ D22 @ Ck]])
    Bcl = jnp.concatenate([B1 + B2 @ Ru @ Dk @ D21, Bk @ Ry @ D21], axis=0)
    Ccl = jnp.concatenate([C1 + D12 @ Ru @ Dk @ C2, D12 @ Ru @ Ck], axis=1)
    Dcl = D11 + D12 @ Ru @ Dk @ D21
    return Acl, Bcl, Ccl, Dcl


def lower_lft(P, K, nmeas: int, ncon: int):
    """Closed loop ``Fl(P, K)`` from ``w`` to ``z`` with ``u = K y`` (pure JAX).

    Args:
        P: ``(A, B, C, D)`` or ``control.StateSpace`` of the generalized plant.
        K: ``(Ak, Bk, Ck, Dk)`` controller, ``ncon`` outputs and ``nmeas`` inputs.
        nmeas: number of measurements (last outputs of P).
        ncon: number of controls (last inputs of P).

    Returns:
        ``(A, B, C, D)`` with state ``[x, xk]``.
    """
    A, B, C, D = _as_arrays(P)
    Kt = tuple(jnp.asarray(M, dtype=A.dtype) for M in (K if not hasattr(K, "A") else (K.A, K.B, K.C, K.D)))
    return _lft(_partition(A, B, C, D, nmeas, ncon), Kt)


#: ``HinfResult.binding``: which condition of ZDG Thm 17.1 fixes ``gamma_opt`` (index = code)
BINDING = (
    "coupling",  # rho(X Y) reaches gamma^2
    "x_hamiltonian",  # an eigenvalue of the X Hamiltonian reaches the imaginary axis
    "y_hamiltonian",  # an eigenvalue of the Y Hamiltonian reaches the imaginary axis
    "x_psd",  # X_inf leaves the PSD cone (through infinity: X^-1 becomes singular)
    "y_psd",  # Y_inf leaves the PSD cone
    "d11",  # condition (i): gamma_opt = max(||Pu D11||, ||D11 Pv||)
    "gamma_min",  # every level tested was feasible: gamma_opt sits on the gamma_min floor
    "several",  # two or more conditions bind at once: gamma_opt is not differentiable there
    "none",  # no gamma_opt (gamma given, or no level up to gamma_max is feasible)
)
_B = {name: k for k, name in enumerate(BINDING)}


def _failing(c: HinfConditions) -> Array:
    """(3,) bool: whether the coupling, the X conditions or the Y conditions fail here."""
    x_bad = ~c.x_ok | (c.x_min_eig < -_PSD_TOL)
    y_bad = ~c.y_ok | (c.y_min_eig < -_PSD_TOL)
    coupling = ~x_bad & ~y_bad & ~(c.rho < 1)
    return jnp.stack([coupling, x_bad, y_bad])


class _Search(NamedTuple):
    gamma_opt: Array  # () NaN when not found
    binding: Array  # () int32, index into BINDING
    X: Array  # solutions at gamma_eval (no derivative)
    Y: Array
    Z: Array  # (2, n, n) X^-1, Y^-1 there, from the invariant subspaces
    gamma_eval: Array  # () the smallest feasible level tested (X, Y are its solutions)


def _bisect(s: _Scaled, gamma_min, gamma_max, iters, are_kwargs) -> _Search:
    """Smallest feasible gamma in [max(gamma_min, bound (i)), gamma_max], log bisection.

    Step 0 tests ``gamma_max`` itself; steps 1..iters bisect. Keeping every feasibility
    test inside one loop leaves a single Riccati solver in the compiled program. The loop
    also keeps the conditions at the largest infeasible level (which of them fails there
    is the binding one) and the solutions at the smallest feasible level (for the
    derivative).
    """
    s = jax.tree_util.tree_map(lax.stop_gradient, s)
    bound = _gamma_lower_bound(s)
    lo0 = jnp.maximum(gamma_min, bound * (1.0 + 1e-12))
    hi0 = jnp.maximum(jnp.asarray(gamma_max, dtype=lo0.dtype), lo0)
    n = s.pl.A.shape[0]
    zero = jnp.zeros((n, n), dtype=lo0.dtype)
    c0 = jax.eval_shape(lambda: _evaluate(s, hi0, are_kwargs)[0])
    c0 = jax.tree_util.tree_map(lambda a: jnp.zeros(a.shape, a.dtype), c0)
    nmu = 6
    nan_mu = jnp.full((nmu,), jnp.nan, dtype=lo0.dtype)

    def body(k, state):
        lo, hi, top, moved, c_lo, X, Y, Z, g2, mu1, mu2 = state
        mid = jnp.where(k == 0, hi0, jnp.sqrt(lo * hi))
        c, r, _, mu = _evaluate(s, mid, are_kwargs)
        f = c.feasible
        first = k == 0
        top = jnp.where(first, f, top)
        down = ~first & ~f  # an infeasible level above lo: it becomes lo
        lo = jnp.where(down, mid, lo)
        # g2: a previous feasible level at least _SPACING above the newest one, for a
        # well-conditioned slope of the distances (bisection levels end up ~rtol apart)
        far = f & (hi >= mid * (1 + _SPACING))
        g2 = jnp.where(far, hi, g2)
        mu2 = jnp.where(far, mu1, mu2)
        mu1 = jnp.where(f, mu, mu1)
        hi = jnp.where(~first & f, mid, hi)
        moved = moved | down
        c_lo = jax.tree_util.tree_map(lambda a, b: jnp.where(down, b, a), c_lo, c)
        X = jnp.where(f, r.X, X)
        Y = jnp.where(f, r.Y, Y)
        Z = jnp.where(f, r.Z, Z)
        return lo, hi, top, moved, c_lo, X, Y, Z, g2, mu1, mu2

    init = (lo0, hi0, jnp.asarray(False), jnp.asarray(False), c0, zero, zero, jnp.stack([zero, zero]),
            jnp.asarray(jnp.nan, lo0.dtype), nan_mu, nan_mu)
    lo, hi, top, moved, c_lo, X, Y, Z, g2, mu1, mu2 = lax.fori_loop(0, iters + 1, body, init)
    fails = _failing(c_lo)
    nfail = jnp.sum(fails.astype(jnp.int32))
    # A lost Riccati condition is an eigenvalue collision on the imaginary axis when the
    # Hamiltonian's gap to the axis closes between hi and lo (from ~sqrt(hi - lo) to
    # rounding level); otherwise the solution passed through infinity (X >= 0 lost).
    d_lo, d_hi = _are_data(s, lo), _are_data(s, hi)
    # factorizations one at a time (riccati._after)
    gap_lo = jax.vmap(_axis_gap)(_after(d_lo.A, c_lo.rho, X, Y, Z), d_lo.G, d_lo.Q)
    gap_hi = jax.vmap(_axis_gap)(_after(d_hi.A, gap_lo), d_hi.G, d_hi.Q)
    collided = gap_lo < 0.1 * gap_hi
    xh, yh = collided[0], collided[1]
    code = jnp.select(
        [nfail != 1, fails[0], fails[1] & xh, fails[1], fails[2] & yh],
        [_B["several"], _B["coupling"], _B["x_hamiltonian"], _B["x_psd"], _B["y_hamiltonian"]],
        _B["y_psd"],
    )
    # Two conditions binding at once inside one equation: a repeated top eigenvalue of
    # X Y (coupling), or two eigenvalues of X^-1 (Y^-1) through zero together (blow-up).
    ev, V = jnp.linalg.eigh(_after(_finite(Y), gap_hi))
    Yh = (V * jnp.sqrt(jnp.maximum(ev, 0.0))[None, :]) @ V.T
    lxy = jnp.linalg.eigvalsh(Yh @ _finite(X) @ Yh)
    repeated_c = (lxy[-1] - lxy[-2]) <= _REPEATED * jnp.abs(lxy[-1])
    lz = jax.vmap(lambda Zi: jnp.linalg.eigvalsh(_finite(Zi)))(_after(Z, lxy))
    repeated_z = jnp.abs(lz[:, 1]) <= 100 * jnp.abs(lz[:, 0])  # the second one as near zero
    code = jnp.where(
        ((code == _B["coupling"]) & repeated_c) | ((code == _B["x_psd"]) & repeated_z[0])
        | ((code == _B["y_psd"]) & repeated_z[1]), _B["several"], code)
    floor = jnp.where(bound * (1.0 + 1e-12) >= gamma_min, _B["d11"], _B["gamma_min"])
    code = jnp.where(moved, code, floor)
    code = jnp.where(top, code, _B["none"]).astype(jnp.int32)
    # Refine: the binding condition's distance to its boundary is ~linear in gamma near
    # it, so two feasible levels (hi < g2) extrapolate it to its zero. That is far more
    # accurate than hi where the feasibility test cannot resolve the boundary itself.
    k = jnp.select([code == _B[b] for b in ("coupling", "x_psd", "y_psd", "x_hamiltonian", "y_hamiltonian")],
                   [0, 1, 2, 3, 4], -1)
    m1 = jnp.take(mu1, jnp.maximum(k, 0))
    m2 = jnp.take(mu2, jnp.maximum(k, 0))
    slope_ok = (k >= 0) & jnp.isfinite(m1) & jnp.isfinite(m2) & (m1 > 0) & (m2 > m1) & (g2 > hi)
    root = hi - m1 * (g2 - hi) / jnp.where(slope_ok, m2 - m1, 1.0)
    # The zero may lie a little below lo: within ~1e-7 of a blow-up the feasibility test
    # (through X itself) fails early, while the distance (through X^-1) stays accurate.
    # Only a zero below lo replaces hi: where the test resolved the boundary (the zero lies
    # in [lo, hi]) hi is already within rtol, and keeping it keeps the bisection's own
    # result (and the designs built on it) unchanged.
    accept = slope_ok & (root >= hi * (1 - _EXTRAPOLATE)) & (root < lo)
    refined = jnp.where(accept, root, hi)
    return _Search(gamma_opt=jnp.where(top, refined, jnp.nan), binding=code, X=X, Y=Y, Z=Z,
                   gamma_eval=jnp.where(top, hi, jnp.nan))


@functools.partial(jax.jit, static_argnames=("nmeas", "ncon", "iters", "are_items"))
def _gamma_search(A, B, C, D, gamma_min, gamma_max, *, nmeas, ncon, iters, are_items) -> _Search:
    A, B, C, D = (lax.stop_gradient(M) for M in (A, B, C, D))
    s = _scale(_partition(A, B, C, D, nmeas, ncon))
    # Feasibility needs no Newton-Kleinman refinement (the ok flag already tests the
    # residual); without it the loop has no n^2 x n^2 solves. Batched refinement inside
    # the bisection loop also hung XLA's CPU runtime for batches of ~100 19-state plants
    # (jax 0.10.2). A caller's are_options still take precedence.
    return _bisect(s, gamma_min, gamma_max, iters, {"refine": 0, **dict(are_items)})


# ---------------------------------------------------------------------------------------
# The derivative of gamma_opt (implicit function theorem at the binding condition)
# ---------------------------------------------------------------------------------------


def _finite(M):
    return jnp.where(jnp.isfinite(M), M, 0.0)


class _TangentFactors(NamedTuple):
    """Coefficients of the linear maps of every binding condition's rate (data only), one
    stacked factorization of the four Lyapunov operators and one batched eigendecomposition
    of the two Hamiltonians, computed in sequence (:func:`_after`)."""

    dd: Array  # (2, n, n) balancing of the X and Y equations
    ra: Array  # (2, n, n) d_j / d_i
    Pz: Array  # (2, n, n) X, Y in balanced coordinates
    Zz: Array  # (2, n, n) X^-1, Y^-1 in balanced coordinates
    lu: tuple  # LU of the operators (4, n^2, n^2): closed loops A - G P (X, Y), (A + Z Q)^T (X, Y)
    x_ham: Array  # (2, 2n, 2) eigenvectors of the two Hamiltonian eigenvalues nearest the axis
    v_z: Array  # (2, n) null directions of Z (the eigenvector of its smallest eigenvalue)
    v_c: Array  # (n,) left eigenvector of X Y for rho (v^T X v = rho)
    u_c: Array  # (n,) right eigenvector, X v
    rho: Array  # () rho(X Y) (1 where not positive)


def _tangent_factors(d: _AREData, X, Y, Z) -> _TangentFactors:
    T = lambda M: jnp.swapaxes(M, -1, -2)
    Az, Gz, Qz, dd = jax.vmap(lambda a, g, q: _balanced(a, g, q, 4))(d.A, d.G, d.Q)
    dvec = jnp.sqrt(jnp.diagonal(dd, axis1=1, axis2=2))
    ra = dvec[:, None, :] / dvec[:, :, None]
    Pz = _finite(jnp.stack([X, Y]) * dd)
    Zz = _finite(Z / dd)
    Ms = jnp.concatenate([Az - Gz @ Pz, T(Az + Zz @ Qz)])
    lu = jax.scipy.linalg.lu_factor(jax.vmap(_lyapunov_operator)(Ms))
    H = _after(_finite(jax.vmap(_hamiltonian)(Az, Gz, Qz)), lu)
    lam, V = jnp.linalg.eig(H)
    key = jnp.where(jnp.imag(lam) >= 0, jnp.abs(jnp.real(lam)), jnp.inf)
    idx = jnp.argsort(key, axis=-1)[:, :2]
    x_ham = jnp.take_along_axis(V, idx[:, None, :], axis=2)
    ev, W = jnp.linalg.eigh(_after(_finite(Y), lam, V))
    Yh = (W * jnp.sqrt(jnp.maximum(ev, 0.0))[None, :]) @ W.T
    lxy, Zv = jnp.linalg.eigh(Yh @ _finite(X) @ Yh)
    v_c = Yh @ Zv[:, -1]
    _, Vz = jnp.linalg.eigh(_after(Zz, lxy, Zv))
    return _TangentFactors(dd=dd, ra=ra, Pz=Pz, Zz=Zz, lu=lu, x_ham=x_ham, v_z=Vz[:, :, 0], v_c=v_c,
                           u_c=_finite(X) @ v_c, rho=jnp.where(lxy[-1] > 0, lxy[-1], 1.0))


def _rates(f: _TangentFactors, dA, dG, dQ, masks):
    """Rates of the binding conditions along one data tangent ``(dA, dG, dQ)`` (each (2, n, n),
    X and Y equations): ``(coupling, (collision X, collision Y) per eigenvector (2, 2),
    (blow-up X, blow-up Y))``, linear in the tangent. ``masks``: per condition (coupling,
    x/y collision, x/y blow-up), whether its rate is wanted; the others read a zero tangent
    (see :func:`_gamma_opt_tangent`). All four Lyapunov solves are one stacked solve."""
    T = lambda M: jnp.swapaxes(M, -1, -2)
    m_c, m_h, m_b = masks
    w = lambda sel, t: jnp.where(sel, t, jnp.zeros_like(t))
    # balanced coordinates
    dA, dG, dQ = dA * f.ra, dG / f.dd, dQ * f.dd
    n = dA.shape[-1]
    # Riccati tangents: (A - G P)^T dP + dP (A - G P) + (dA^T P + P dA - P dG P + dQ) = 0
    a, g, q = (w(m_c, t) for t in (dA, dG, dQ))
    Cp = T(a) @ f.Pz + f.Pz @ a - f.Pz @ g @ f.Pz + q
    # Z = P^-1: (A + Z Q) dZ + dZ (A + Z Q)^T + (dA Z + Z dA^T + Z dQ Z - dG) = 0
    a, g, q = (jnp.stack([w(m_b[i], t[i]) for i in range(2)]) for t in (dA, dG, dQ))
    Cz = a @ f.Zz + f.Zz @ T(a) + f.Zz @ q @ f.Zz - g
    rhs = -jnp.concatenate([Cp, Cz]).reshape(4, n * n, 1)
    sol = jax.scipy.linalg.lu_solve(f.lu, rhs).reshape(4, n, n)
    dP = 0.5 * (sol[:2] + T(sol[:2])) / f.dd
    coupling = f.v_c @ dP[0] @ f.v_c + f.u_c @ dP[1] @ f.u_c / f.rho
    blowup = jnp.einsum("ei,eij,ej->e", f.v_z, sol[2:], f.v_z)
    # J dH = [[-dQ, -dA^T], [-dA, dG]] (symmetric), so x^H J dH x is real
    a, g, q = (jnp.stack([w(m_h[i], t[i]) for i in range(2)]) for t in (dA, dG, dQ))
    JdH = jnp.concatenate([jnp.concatenate([-q, -T(a)], axis=-1), jnp.concatenate([-a, g], axis=-1)], axis=-2)
    xr, xi = jnp.real(f.x_ham), jnp.imag(f.x_ham)
    collision = jnp.einsum("bie,bij,bje->be", xr, JdH, xr) + jnp.einsum("bie,bij,bje->be", xi, JdH, xi)
    return coupling, collision, blowup


def _ratio(num, den):
    """``(num / den, ok)`` with ``den`` data only (``num`` linear in the tangent); where ``den``
    is 0 or not finite the quotient uses 1 (and ``ok`` is False), so no NaN coefficient enters
    the linear map (under ``jax.grad`` a NaN coefficient of an unselected branch would poison
    the cotangent)."""
    ok = jnp.isfinite(den) & (den != 0)
    return num / jnp.where(ok, den, 1.0), ok


@functools.partial(jax.jit, static_argnames=("nmeas", "ncon"))
def _gamma_opt_tangent(P, dP, search: _Search, *, nmeas, ncon):
    """d gamma_opt for the plant tangent ``dP`` (linear in ``dP``).

    At ``gamma_opt`` the binding condition ``phi(theta, gamma) = 0`` holds, so
    ``d gamma = -phi_theta dtheta / phi_gamma``; ``phi`` is ``rho(X Y) - gamma^2``
    (coupling), the collision of two Hamiltonian eigenvalues on the imaginary axis
    (``x^H J dH x = 0`` for the collision's eigenvector, Hamiltonian conditions), the
    vanishing eigenvalue of ``X^-1`` (PSD conditions) or condition (i).
    """
    gamma = lax.stop_gradient(search.gamma_eval)
    code = search.binding
    X, Y = (lax.stop_gradient(M) for M in (search.X, search.Y))
    P = tuple(lax.stop_gradient(M) for M in P)
    safe_gamma = jnp.where(jnp.isfinite(gamma), gamma, 1.0)

    def data(th, g):
        s = _scale(_partition(*th, nmeas, ncon))
        d = _are_data(s, g)
        return (d.A, d.G, d.Q), _gamma_lower_bound(s)

    pick = [code == k for k in range(len(BINDING))]
    # Each condition's rate reads its theta tangent through ``where(selected, t, 0)``.
    # Forward, the unselected rates are discarded by the select below whatever they hold;
    # reverse, their linear maps may have non-finite coefficients (e.g. a Lyapunov operator
    # built on the Y^-1 of a Y that does not blow up, singular), and the zero cotangent they
    # receive would come back as 0 * inf = NaN. The transpose of the where zeroes it instead.
    mask = lambda sel, T: jax.tree_util.tree_map(lambda t: jnp.where(sel, t, jnp.zeros_like(t)), T)
    dP = tuple(dP)
    (dat, _), (dth, _) = jax.jvp(lambda th: data(th, safe_gamma), (P,), (dP,))
    _, dbound = jax.jvp(lambda th: data(th, safe_gamma)[1], (P,), (mask(pick[_B["d11"]], dP),))
    (_, _), (dg, _) = jax.jvp(lambda g: data(P, g), (safe_gamma,), (jnp.ones_like(safe_gamma),))
    d = _are_data(_scale(_partition(*P, nmeas, ncon)), safe_gamma)
    f = _tangent_factors(d, X, Y, lax.stop_gradient(search.Z))
    # The theta direction (linear in dP) and the gamma direction (data only) are evaluated
    # separately, so the tangent is linear in dP as JAX sees it (transposable: jax.grad).
    masks = (pick[_B["coupling"]], (pick[_B["x_hamiltonian"]], pick[_B["y_hamiltonian"]]),
             (pick[_B["x_psd"]], pick[_B["y_psd"]]))
    every = (True, (True, True), (True, True))
    rc_ga, q_ga, rb_ga = _rates(f, *(_after(t, f.v_z) for t in dg), every)
    rc_th, q_th, rb_th = _rates(f, *(_after(t, rc_ga, q_ga, rb_ga) for t in dth), masks)
    g_coupling, ok_c = _ratio(rc_th, 2 * safe_gamma - rc_ga)

    def ham(i):
        (r0, ok0), (r1, ok1) = _ratio(q_th[i, 0], q_ga[i, 0]), _ratio(q_th[i, 1], q_ga[i, 1])
        return -0.5 * (r0 + r1), ok0 & ok1

    def psd(i):
        r, ok = _ratio(rb_th[i], rb_ga[i])
        return -r, ok

    (h0, okh0), (h1, okh1), (p0, okp0), (p1, okp1) = ham(0), ham(1), psd(0), psd(1)
    zero = jnp.zeros((), gamma.dtype)
    # "several" and "none": a zero that depends on every plant tangent through finite
    # coefficients, so the NaN factor below reaches the cotangent of each (a masked branch
    # would drop it: a silent zero under jax.grad)
    lin0 = zero * sum(jnp.sum(t) for t in dP)
    branches = [g_coupling, h0, h1, p0, p1, dbound, zero, lin0, lin0]
    oks = [ok_c, okh0, okh1, okp0, okp1, True, True, False, False]  # several, none: no derivative
    ok = jnp.select(pick, [jnp.asarray(v) for v in oks], False)
    # Not differentiable ("several"), no gamma_opt ("none") or a degenerate rate: the result
    # times NaN (a data-only factor), so the NaN reaches forward and reverse derivatives
    # alike; a NaN constant branch would be dropped by the transpose (a silent zero under
    # jax.grad).
    return jnp.select(pick, branches, lin0) * jnp.where(ok, 1.0, jnp.nan)


@functools.partial(jax.custom_jvp, nondiff_argnums=(6, 7, 8, 9))
def _gamma_opt(A, B, C, D, gamma_min, gamma_max, nmeas, ncon, iters, are_items) -> _Search:
    return _gamma_search(A, B, C, D, gamma_min, gamma_max, nmeas=nmeas, ncon=ncon, iters=iters,
                         are_items=are_items)


@_gamma_opt.defjvp
def _gamma_opt_jvp(nmeas, ncon, iters, are_items, primals, tangents):
    A, B, C, D, gmin, gmax = primals
    out = _gamma_opt(A, B, C, D, gmin, gmax, nmeas, ncon, iters, are_items)
    dg = _gamma_opt_tangent((A, B, C, D), tangents[:4], out, nmeas=nmeas, ncon=ncon)
    dout = _Search(
        gamma_opt=dg, binding=np.zeros(np.shape(out.binding), dtype=jax.dtypes.float0),
        X=jnp.zeros_like(out.X), Y=jnp.zeros_like(out.Y), Z=jnp.zeros_like(out.Z),
        gamma_eval=jnp.zeros_like(out.gamma_eval),
    )
    return out, dout


def _synthesize(s: _Scaled, pl: _Plant, gamma, are_kwargs):
    c, r, _, _ = _evaluate(s, gamma, are_kwargs, gaps=True)
    # the controller's solves after the conditions' factorizations (riccati._after)
    r = r._replace(X=_after(r.X, c.x_gap, c.y_gap))
    K = _unscale(_central_controller(s, gamma, r), s, pl.D22)
    CL = _lft(pl, K)
    Acl = lax.stop_gradient(CL[0])
    finite = jnp.all(jnp.isfinite(Acl))
    stable = jnp.max(jnp.real(jnp.linalg.eigvals(jnp.where(finite, Acl, 0.0)))) < 0
    ok = c.feasible & finite & stable
    nan = lambda M: jnp.where(ok, M, jnp.nan)
    return tuple(nan(M) for M in K), tuple(nan(M) for M in CL), ok, r.X, r.Y, c


@functools.partial(jax.jit, static_argnames=("nmeas", "ncon", "are_items"))
def _hinfsyn_at(A, B, C, D, gamma, *, nmeas, ncon, are_items):
    pl = _partition(A, B, C, D, nmeas, ncon)
    s = _scale(pl)
    K, CL, ok, X, Y, c = _synthesize(s, pl, gamma, dict(are_items))
    nan = jnp.full((), jnp.nan, dtype=A.dtype)
    return HinfResult(gamma=gamma, gamma_opt=nan, controller=K, closed_loop=CL, ok=ok, X=X, Y=Y,
                      binding=jnp.asarray(_B["none"], dtype=jnp.int32), conditions=c)


def hinfsyn(
    P,
    nmeas: int,
    ncon: int,
    *,
    gamma=None,
    margin: float = 1e-4,
    gamma_max: float = 1e6,
    gamma_min: float = 1e-6,
    rtol: float = 1e-7,
    check: bool = True,
    are_options: dict | None = None,
) -> HinfResult:
    """H-infinity synthesis: gamma-iteration and the central controller (pure JAX).

    Called like ``control.hinfsyn(P, nmeas, ncon)``. Without ``gamma`` the optimal level is
    found by bisection on the feasibility conditions of ZDG Thm 17.1 and the central
    controller is built at ``(1 + margin) gamma_opt``; with ``gamma`` the controller is built
    at that level (suboptimal synthesis). Jit-, vmap- and grad-compatible (see the module
    docstring for what is differentiated). With concrete data the assumptions are checked
    first and failures raise; with traced data nothing is raised and ``ok`` reports success.

    Args:
        P: generalized plant, ``control.StateSpace`` or ``(A, B, C, D)`` (continuous time).
        nmeas: number of measurements, the last ``nmeas`` outputs (static).
        ncon: number of controls, the last ``ncon`` inputs (static).
        gamma: synthesize at this level instead of searching (may be traced).
        margin: relative margin above the bisection estimate of ``gamma_opt`` (the robot
            designs set their own, ``control.designs.Hinf.margin``).
        gamma_max: upper end of the search; if it is infeasible, no controller is returned.
        gamma_min: lower end of the search (a positive floor; the true lower end is
            ``max(gamma_min, bound (i))``). A ``gamma_opt`` below it is reported as ``gamma_min``.
        rtol: relative accuracy of ``gamma_opt`` (sets the static number of bisection steps,
            ``ceil(log2(log(gamma_max / gamma_min) / log1p(rtol)))``).
        check: check the standing assumptions (concrete data only) with
            :func:`check_assumptions`.
        are_options: keyword arguments for :func:`~jaxacrobot.control.riccati.solve_are`.

    Returns:
        :class:`HinfResult`.

    Raises:
        ValueError: bad sizes; (concrete data, ``check``) an assumption fails, named; or
            (concrete data) no gamma up to ``gamma_max`` is feasible, or the requested
            ``gamma`` is infeasible.
    """
    A, B, C, D = _as_arrays(P)
    _check_sizes(A, B, C, nmeas, ncon)
    concrete = not any(_is_tracer(M) for M in (A, B, C, D))
    if check and concrete:
        check_assumptions((A, B, C, D), nmeas, ncon)
    are_items = tuple(sorted((are_options or {}).items()))
    if gamma is None:
        if not (0 < gamma_min < gamma_max) or not math.isfinite(gamma_max):
            raise ValueError(f"hinfsyn: need 0 < gamma_min < gamma_max < inf; got {gamma_min}, {gamma_max}")
        if not (0 < rtol < 1):
            raise ValueError(f"hinfsyn: rtol must be in (0, 1), got {rtol}")
        iters = max(1, math.ceil(math.log2(math.log(gamma_max / gamma_min) / math.log1p(rtol))))
        dt = A.dtype
        # Two jitted stages: the gamma search (whose derivative is the implicit one of
        # _gamma_opt's rule) and the synthesis at a level, shared with gamma=...
        search = _gamma_opt(
            A, B, C, D, jnp.asarray(gamma_min, dtype=dt), jnp.asarray(gamma_max, dtype=dt),
            nmeas, ncon, iters, are_items,
        )
        gamma_opt = search.gamma_opt
        found = jnp.isfinite(lax.stop_gradient(gamma_opt))
        g = jnp.where(found, (1.0 + jnp.asarray(margin, dtype=dt)) * gamma_opt, gamma_max)
        res = _hinfsyn_at(A, B, C, D, g, nmeas=nmeas, ncon=ncon, are_items=are_items)
        res = res._replace(
            gamma=jnp.where(found, g, jnp.nan), gamma_opt=gamma_opt, ok=res.ok & found,
            binding=search.binding,
        )
        if concrete and not _is_tracer(found) and not bool(found):
            why = "; ".join(res.conditions.failures()) or "the closed loop is unstable"
            raise ValueError(
                f"hinfsyn: no stabilizing controller achieves ||Fl(P, K)||_inf < gamma for any "
                f"gamma up to gamma_max = {gamma_max:g} (at gamma_max: {why}); raise gamma_max "
                "or check the plant"
            )
    else:
        g = jnp.asarray(gamma, dtype=A.dtype)
        res = _hinfsyn_at(A, B, C, D, g, nmeas=nmeas, ncon=ncon, are_items=are_items)
        if concrete and not _is_tracer(res.ok) and not _is_tracer(g) and not bool(res.ok):
            why = "; ".join(res.conditions.failures()) or "the closed loop is unstable"
            raise ValueError(
                f"hinfsyn: gamma = {float(g):g} is not achievable ({why}); call without gamma "
                "to search"
            )
    return res


# ---------------------------------------------------------------------------------------
# Analysis helpers
# ---------------------------------------------------------------------------------------


def frequency_response(sys, w: Array) -> Array:
    """Frequency response ``G(jw) = C (jw I - A)^-1 B + D`` (pure JAX, real arithmetic).

    Solves ``[[-A, -wI], [wI, -A]] [Xr; Xi] = [B; 0]`` for ``(jwI - A)^-1 B = Xr + j Xi``,
    so it needs no complex dtype and differentiates cleanly.

    Args:
        sys: ``(A, B, C, D)``.
        w: (k,) angular frequencies (rad/s).

    Returns:
        ``(re, im)``: (k, p, m) real and imaginary parts.
    """
    A, B, C, D = sys
    n = A.shape[0]
    eye = jnp.eye(n, dtype=A.dtype)
    rhs = jnp.concatenate([B, jnp.zeros_like(B)], axis=0)

    def one(wi):
        M = jnp.block([[-A, -wi * eye], [wi * eye, -A]])
        Xs = jnp.linalg.solve(M, rhs)
        return C @ Xs[:n] + D, C @ Xs[n:]

    return jax.vmap(one)(jnp.asarray(w, dtype=A.dtype))


def hinf_norm(sys, tol: float = 1e-8) -> tuple[float, float]:
    """H-infinity norm of a stable system (numpy, eager), Bruinsma-Steinbuch iteration.

    Lower bound from a frequency grid, then repeatedly: the imaginary-axis eigenvalues of
    the Hamiltonian at ``(1 + 2 tol)`` times the bound give the intervals where
    ``sigma_max > level``; their midpoints raise the bound. Returns ``inf`` for an unstable
    system.

    Args:
        sys: ``(A, B, C, D)`` or ``control.StateSpace``.
        tol: relative accuracy.

    Returns:
        ``(norm, w_peak)`` with the peak frequency in rad/s.
    """
    if hasattr(sys, "A"):
        sys = (sys.A, sys.B, sys.C, sys.D)
    A, B, C, D = (np.atleast_2d(np.asarray(M, dtype=float)) for M in sys)
    n = A.shape[0]
    if n and np.max(np.linalg.eigvals(A).real) >= 0:
        return math.inf, math.nan

    def smax(w):
        G = C @ np.linalg.solve(1j * w * np.eye(n) - A, B) + D if n else D
        return np.linalg.svd(np.atleast_2d(G), compute_uv=False)[0]

    sd = np.linalg.svd(D, compute_uv=False)[0] if D.size else 0.0
    if n == 0:
        return float(sd), 0.0
    ev = np.linalg.eigvals(A)
    grid = np.concatenate([[0.0], np.abs(ev), np.logspace(-4, 4, 60) * max(1.0, np.max(np.abs(ev)))])
    vals = [smax(w) for w in grid]
    k = int(np.argmax(vals))
    lb, wpk = max(vals[k], sd), grid[k]
    for _ in range(60):
        g = (1 + 2 * tol) * lb
        # Boyd-Balakrishnan-Kabamba: g is a singular value of G(jw) iff jw is an
        # eigenvalue of this Hamiltonian.
        Ri = np.linalg.inv(g**2 * np.eye(D.shape[1]) - D.T @ D)
        Ah = A + B @ Ri @ D.T @ C
        H = np.block([
            [Ah, B @ Ri @ B.T],
            [-C.T @ (np.eye(D.shape[0]) + D @ Ri @ D.T) @ C, -Ah.T],
        ])
        lam = np.linalg.eigvals(H)
        on_axis = np.abs(lam.real) <= 1e-8 * max(1.0, np.max(np.abs(lam)))
        ws = np.sort(lam[on_axis].imag)
        if ws.size < 2:
            break
        mids = np.abs(0.5 * (ws[:-1] + ws[1:]))
        vals = [smax(w) for w in mids]
        k = int(np.argmax(vals))
        if vals[k] <= lb * (1 + tol):
            break
        lb, wpk = vals[k], mids[k]
    return float(lb), float(wpk)
