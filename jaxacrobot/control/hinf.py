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
   (``solve_are`` ok flags) and positive semidefinite, ``rho(X Y) < gamma^2``.
5. *gamma-iteration*: bisection on ``log gamma`` between ``max(gamma_min, bound (i))`` and
   ``gamma_max`` with a fixed number of steps (``lax.fori_loop``), so it jits and vmaps.
6. *Central controller* (``Q = 0`` in the parametrization) at
   ``gamma = (1 + margin) gamma_opt``; near ``gamma_opt`` the central controller becomes
   ill conditioned (``I - Y X / gamma^2`` nearly singular), hence the margin.

Differentiation: ``gamma_opt`` is found with ``lax.stop_gradient`` on the data, so
gradients of a result are those of the synthesis at the *held* level
``gamma = (1 + margin) gamma_opt`` (the dependence of ``gamma_opt`` on the data is not
differentiated). They flow through the Riccati solutions (implicit function theorem in
``solve_are``), the scalings and the controller formulas, and equal the derivatives of
``hinfsyn(P, ..., gamma=g)`` with ``g`` fixed at the result's ``gamma``.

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
from jaxacrobot.control.riccati import _float_dtype, solve_are

__all__ = [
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
    """

    gamma: Array
    gamma_opt: Array
    controller: StateSpaceTuple
    closed_loop: StateSpaceTuple
    ok: Array
    X: Array
    Y: Array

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


class _Riccatis(NamedTuple):
    X: Array
    Y: Array
    F: Array  # (m, n)
    L: Array  # (n, p)
    ok: Array  # both stabilizing (solve_are's flags)


def _riccatis(s: _Scaled, gamma, are_kwargs) -> _Riccatis:
    pl = s.pl
    A, B1, B2, C1, C2, D11, D12, D21 = pl.A, pl.B1, pl.B2, pl.C1, pl.C2, pl.D11, pl.D12, pl.D21
    dt = A.dtype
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
    RiD1C1, RiBt = RiS[:, : A.shape[0]], RiS[:, A.shape[0]:]
    Ax = A - B @ RiD1C1
    Gx = B @ RiBt
    Qx = C1.T @ C1 - (C1.T @ D1o) @ RiD1C1
    # Y: J_inf = [A' 0; -B1B1' -A] - [C'; -B1Do1'] Rt^-1 [Do1B1', C]
    RtS = jnp.linalg.solve(Rt, jnp.concatenate([Do1 @ B1.T, C], axis=1))
    RtDB1, RtC = RtS[:, : A.shape[0]], RtS[:, A.shape[0]:]
    Ay = A.T - C.T @ RtDB1
    Gy = C.T @ RtC
    Qy = B1 @ B1.T - (B1 @ Do1.T) @ RtDB1
    # Both equations in one batched solve: one Riccati solver in the compiled program.
    rr = jax.vmap(lambda a, g, q: solve_are(a, g, q, **are_kwargs))(
        jnp.stack([Ax, Ay]), jnp.stack([Gx, Gy]), jnp.stack([Qx, Qy])
    )
    X, Y = rr.X[0], rr.X[1]
    F = -(RiD1C1 + RiBt @ X)  # -R^-1 (D1o'C1 + B'X)
    L = -(RtDB1.T + Y @ RtC.T)  # -(B1 Do1' + Y C') Rt^-1  (Rt symmetric)
    return _Riccatis(X=X, Y=Y, F=F, L=L, ok=rr.ok[0] & rr.ok[1])


def _psd(M) -> Array:
    ev = jnp.linalg.eigvalsh(M)
    scale = jnp.maximum(jnp.max(jnp.abs(ev)), jnp.finfo(M.dtype).tiny)
    return jnp.min(ev) >= -1e-8 * scale


def _spectral_radius_xy(X, Y) -> Array:
    """rho(X Y) for symmetric PSD X, Y: lambda_max(Y^1/2 X Y^1/2) (eigh only)."""
    ev, V = jnp.linalg.eigh(Y)
    Yh = (V * jnp.sqrt(jnp.maximum(ev, 0.0))[None, :]) @ V.T
    return jnp.max(jnp.linalg.eigvalsh(Yh @ X @ Yh))


def _feasible(s: _Scaled, gamma, are_kwargs) -> Array:
    """ZDG Thm 17.1 (a): the conditions (i), X, Y stabilizing and >= 0, rho(XY) < gamma^2."""
    r = _riccatis(s, gamma, are_kwargs)
    cond_i = gamma > _gamma_lower_bound(s)
    Xs = jnp.where(r.ok, r.X, 0.0)
    Ys = jnp.where(r.ok, r.Y, 0.0)
    rho = _spectral_radius_xy(Xs, Ys)
    return cond_i & r.ok & _psd(Xs) & _psd(Ys) & (rho < gamma**2)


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


def _synthesize(s: _Scaled, pl: _Plant, gamma, are_kwargs):
    r = _riccatis(s, gamma, are_kwargs)
    Xs, Ys = (lax.stop_gradient(jnp.where(r.ok, M, 0.0)) for M in (r.X, r.Y))
    feasible = (
        (gamma > _gamma_lower_bound(s)) & r.ok & _psd(Xs) & _psd(Ys)
        & (_spectral_radius_xy(Xs, Ys) < gamma**2)
    )
    K = _unscale(_central_controller(s, gamma, r), s, pl.D22)
    CL = _lft(pl, K)
    Acl = lax.stop_gradient(CL[0])
    finite = jnp.all(jnp.isfinite(Acl))
    stable = jnp.max(jnp.real(jnp.linalg.eigvals(jnp.where(finite, Acl, 0.0)))) < 0
    ok = feasible & finite & stable
    nan = lambda M: jnp.where(ok, M, jnp.nan)
    return (
        tuple(nan(M) for M in K),
        tuple(nan(M) for M in CL),
        ok,
        r.X,
        r.Y,
    )


def _bisect(s: _Scaled, gamma_min, gamma_max, iters, are_kwargs):
    """Smallest feasible gamma in [max(gamma_min, bound (i)), gamma_max], log bisection.

    Step 0 tests ``gamma_max`` itself; steps 1..iters bisect. Keeping every feasibility
    test inside one loop leaves a single Riccati solver in the compiled program (about
    half the compile time of a separate test of ``gamma_max``).
    """
    s = jax.tree_util.tree_map(lax.stop_gradient, s)
    lo0 = jnp.maximum(gamma_min, _gamma_lower_bound(s) * (1.0 + 1e-12))
    hi0 = jnp.maximum(jnp.asarray(gamma_max, dtype=lo0.dtype), lo0)

    def body(k, state):
        lo, hi, top = state
        mid = jnp.where(k == 0, hi0, jnp.sqrt(lo * hi))
        f = _feasible(s, mid, are_kwargs)
        first = k == 0
        top = jnp.where(first, f, top)
        lo = jnp.where(first | f, lo, mid)
        hi = jnp.where(~first & f, mid, hi)
        return lo, hi, top

    _, hi, top = lax.fori_loop(0, iters + 1, body, (lo0, hi0, jnp.asarray(False)))
    return jnp.where(top, hi, jnp.nan)


@functools.partial(jax.jit, static_argnames=("nmeas", "ncon", "iters", "are_items"))
def _gamma_opt(A, B, C, D, gamma_min, gamma_max, *, nmeas, ncon, iters, are_items):
    A, B, C, D = (lax.stop_gradient(M) for M in (A, B, C, D))
    s = _scale(_partition(A, B, C, D, nmeas, ncon))
    # Feasibility needs no Newton-Kleinman refinement (the ok flag already tests the
    # residual); without it the loop has no n^2 x n^2 solves. Batched refinement inside
    # the bisection loop also hung XLA's CPU runtime for batches of ~100 19-state plants
    # (jax 0.10.2). A caller's are_options still take precedence.
    return _bisect(s, gamma_min, gamma_max, iters, {"refine": 0, **dict(are_items)})


@functools.partial(jax.jit, static_argnames=("nmeas", "ncon", "are_items"))
def _hinfsyn_at(A, B, C, D, gamma, *, nmeas, ncon, are_items):
    pl = _partition(A, B, C, D, nmeas, ncon)
    s = _scale(pl)
    K, CL, ok, X, Y = _synthesize(s, pl, gamma, dict(are_items))
    nan = jnp.full((), jnp.nan, dtype=A.dtype)
    return HinfResult(gamma=gamma, gamma_opt=nan, controller=K, closed_loop=CL, ok=ok, X=X, Y=Y)


def hinfsyn(
    P,
    nmeas: int,
    ncon: int,
    *,
    gamma=None,
    margin: float = 0.01,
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
        margin: relative margin above the bisection estimate of ``gamma_opt``.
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
        # Two jitted stages, so the gradient of a result (stage 2 only) and a synthesis at
        # a given gamma share one compiled program; under an outer jit both inline.
        # stop_gradient here (not only inside) keeps stage 1 off the autodiff trace, so
        # eager gradients reuse its compiled program.
        Ag, Bg, Cg, Dg = (lax.stop_gradient(M) for M in (A, B, C, D))
        gamma_opt = _gamma_opt(
            Ag, Bg, Cg, Dg, jnp.asarray(gamma_min, dtype=dt), jnp.asarray(gamma_max, dtype=dt),
            nmeas=nmeas, ncon=ncon, iters=iters, are_items=are_items,
        )
        found = jnp.isfinite(gamma_opt)
        g = jnp.where(found, (1.0 + jnp.asarray(margin, dtype=dt)) * gamma_opt, gamma_max)
        res = _hinfsyn_at(A, B, C, D, g, nmeas=nmeas, ncon=ncon, are_items=are_items)
        res = res._replace(
            gamma=jnp.where(found, g, jnp.nan), gamma_opt=gamma_opt, ok=res.ok & found
        )
        if concrete and not bool(found):
            raise ValueError(
                f"hinfsyn: no stabilizing controller achieves ||Fl(P, K)||_inf < gamma for any "
                f"gamma up to gamma_max = {gamma_max:g}; raise gamma_max or check the plant"
            )
    else:
        g = jnp.asarray(gamma, dtype=A.dtype)
        res = _hinfsyn_at(A, B, C, D, g, nmeas=nmeas, ncon=ncon, are_items=are_items)
        if concrete and not _is_tracer(res.ok) and not _is_tracer(g) and not bool(res.ok):
            raise ValueError(
                f"hinfsyn: gamma = {float(g):g} is not achievable (the conditions of ZDG "
                "Thm 17.1 fail or the closed loop is unstable); call without gamma to search"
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
