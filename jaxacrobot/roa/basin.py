"""A proven inner estimate of the basin beyond the tolerance band: layers of decrease.

The early-retirement certificate (:mod:`jaxacrobot.roa.certificate`) proves a sublevel set
``E_0 = {V <= c_0}`` of the loop's quadratic ``V(d) = d^T P d`` (``d = xi - xi_eq``)
invariant under the sweep's floating-point RK4 step ``S`` and inside the tolerance band.
Its level stops at the band. :func:`prove_basin` proves a larger sublevel set
``E_K = {V <= c_K}`` inside the basin by the paper's criteria, under the same step:

1. Levels ``c_0 < c_1 < ... < c_K`` (a geometric ladder) cut ``E_K \\ E_0`` into layers
   ``L_j = {c_{j-1} <= V <= c_j}``. On every layer it proves a decrease per step,
   ``V(S(xi)) <= V(xi) - delta_j`` with ``delta_j > 0``, for every state of the layer.
2. A run that starts in ``E_K`` therefore never leaves it, and leaves layer ``j`` within
   ``floor((c_j - c_{j-1}) / delta_j) + 1`` steps; it is in ``E_0`` after at most
   ``N = sum_j`` of them, and stays there. When ``N`` steps fit in the horizon and
   ``E_K`` lies inside the divergence limit, every state of ``E_K`` converges by the
   paper's criteria (within the tolerance at the horizon, never beyond the limit).

**The decrease on a layer** is proven piece by piece. In the frame ``d = T y`` of the
certificate (``V = y^T Q y``, ``Q ~ I``) the layer lies in a shell of ``|y|``; the shell is
covered by pieces, the parts of cones over the cells of a cube's faces (``y = t u``, ``u`` on
a face cell, ``t`` over the shell's range), each inside a ball ``|y - y_p| <= r_p``. On a
ball the step is enclosed by the certificate's Taylor-model interpreter
(:func:`jaxacrobot.roa.proof.enclose_steps`, all balls of a batch in one pass):
``S(x_p + T y) - xi_eq = s + A y + q(y)/2 + t(y)/6 + E eps`` (``s`` an interval holding
the rounding). Then, exactly,

    V(S) - V(x) = F(y) + 2 (A y)^T P q/2 + s^T P t/3 + 2 (A y)^T P t/6 + 2 (s + A y)^T P E eps + V(z)

with the quadratic ``F(y) = V(s + A y) + s^T P q(y) - V(d_p + T y)`` (coefficients
enclosed in interval arithmetic) and ``z = q/2 + t/6 + E eps``. ``max F`` over the ball is
bounded through the S-lemma: for ``lambda >= 0`` with ``B = lambda I - M`` positive
definite (``M`` the quadratic part), ``F <= F(0) + lambda r^2 + G x - x^T B x + |G - 2 B x|^2
/ (4 t)`` for any ``x``, with ``B >= t I`` verified by an interval Cholesky factorization of
``B - t I``; ``lambda`` and ``x`` minimize the bound in floating point. The other terms are
bounded by norms over the ball. A piece whose bound is not negative is split (its cell
into ``2^(n-1)`` cells), up to ``depth`` times; a layer with a piece that still fails ends
the ladder at the level below it.

Bounds of norms and of sums of non-negative floats are :mod:`jaxacrobot.roa.interval`'s
(``norm_up``, ``sum_up``: ``gamma_k`` and underflow), products are rounded up; sums of terms of
either sign (the traces) add the positive and negative terms apart with their ``gamma_N``
bounds; the enclosure's quadratic coefficients must be exactly symmetric (else no bound);
quantities with cancellation (``F``'s coefficients, the
residual ``G - 2 B x``, the Cholesky) are interval computations. The assumptions are the
certificate's (docs/certificate.md).
"""

import math
import time
from typing import NamedTuple

import numpy as np

from jaxacrobot.roa import interval as iv
from jaxacrobot.roa import proof
from jaxacrobot.roa.interval import Iv
from jaxacrobot.sim.integrate import whole_steps

__all__ = ["BasinProof", "prove_basin", "piece_decrease", "MAX_STATES", "DEFAULT_RATIO"]

#: Most closed-loop states covered (the cube's faces have 2^(n-1) cells per split).
MAX_STATES = 6

#: The ladder's ratio of levels by default.
DEFAULT_RATIO = 1.3

_LANES = 127  # balls per interpreter pass: a prime, so no other axis of the step has its size


class BasinProof(NamedTuple):
    """The outcome of :func:`prove_basin`.

    Attributes:
        P: (n, n) the certificate's Lyapunov matrix.
        xi_eq: (n,) the closed-loop equilibrium.
        level: the proven level ``c_K``: every state with ``V <= level`` converges
            (the certificate's own level when no layer is proven).
        inner_level: ``c_0``, the certificate's proven level.
        levels: ``(c_0, ..., c_K)``.
        decrease: per layer, the proven decrease of ``V`` per step (V's units).
        steps: bound on the steps from ``E_K`` into ``E_0`` (0 with no layer).
        horizon_steps: the sweep's steps to the horizon.
        pieces: balls proven (every layer's leaves).
        enclosures: balls enclosed, those split included.
        q1_extent: bound on ``|q1 - q1*|`` over ``E_K`` (rad).
        stopped: why the ladder ended.
        elapsed_s: wall time of the proof (s).
    """

    P: np.ndarray
    xi_eq: np.ndarray
    level: float
    inner_level: float
    levels: tuple
    decrease: tuple
    steps: int
    horizon_steps: int
    pieces: int
    enclosures: int
    q1_extent: float
    stopped: str
    elapsed_s: float

    @property
    def proven_level(self) -> float:
        """``level``, under a certificate's name (:func:`jaxacrobot.roa.volume.certified_set` takes either)."""
        return self.level


def _signed_sum_up(x, axes):
    """An upper bound on the exact sum of floats ``x`` of either sign over ``axes``: the positive
    and the negative terms summed apart, each with its rounding bound (``gamma_N``)."""
    N = int(np.prod([x.shape[a] for a in axes]))
    g = 2.0 * iv.gamma(N + 2)
    flat = lambda v: v.reshape(v.shape[:v.ndim - len(axes)] + (-1,))
    pos = iv.sum_up(flat(np.moveaxis(np.maximum(x, 0.0), axes, range(-len(axes), 0))))
    neg = np.sum(np.maximum(-x, 0.0), axis=axes)  # fl(sum) >= (1 - gamma_N) sum: a lower bound after the factor
    return iv.up(pos - iv.down(neg * (1.0 - g)))


def _pnorm(v, absP):
    """``sqrt(v^T |P| v)`` for non-negative ``v`` (..., n): an upper bound of ``|w|_P`` for ``|w| <= v``."""
    terms = iv.up(iv.up(v[..., :, None] * absP) * v[..., None, :])
    return iv.up(np.sqrt(iv.sum_up(terms.reshape(terms.shape[:-2] + (-1,)))))


def _col(a: Iv) -> Iv:
    return Iv(a.lo[..., :, None], a.hi[..., :, None])


def _row(a: Iv) -> Iv:
    return Iv(a.lo[..., None, :], a.hi[..., None, :])


def _vec(a: Iv) -> Iv:
    return Iv(a.lo[..., 0], a.hi[..., 0])


def _scalar(a: Iv) -> Iv:
    return Iv(a.lo[..., 0, 0], a.hi[..., 0, 0])


def _t(a: Iv) -> Iv:
    return Iv(np.swapaxes(a.lo, -1, -2), np.swapaxes(a.hi, -1, -2))


def _cholesky_pd(B: Iv) -> np.ndarray:
    """Per matrix of the batch: every symmetric matrix in ``B`` is positive definite (interval Cholesky)."""
    n = B.lo.shape[-1]
    L = [[None] * n for _ in range(n)]
    ok = np.ones(B.lo.shape[:-2], dtype=bool)
    for j in range(n):
        acc = Iv(B.lo[..., j, j], B.hi[..., j, j])
        for k in range(j):
            acc = iv.sub(acc, iv.sqr(L[j][k]))
        ok &= acc.lo > 0
        acc = Iv(np.where(acc.lo > 0, acc.lo, 1.0), np.where(acc.lo > 0, acc.hi, 1.0))
        L[j][j] = iv.isqrt(acc)
        for i in range(j + 1, n):
            acc = Iv(B.lo[..., i, j], B.hi[..., i, j])
            for k in range(j):
                acc = iv.sub(acc, iv.mul(L[i][k], L[j][k]))
            L[i][j] = iv.div(acc, L[j][j])
    for row in L:
        for v in row:
            if v is not None:
                ok &= np.isfinite(v.lo) & np.isfinite(v.hi)
    return ok


def _lambda(Mm, Gm, r):
    """``lambda >= max(0, lambda_max(M))`` minimizing ``lambda r^2 + G^T (lambda I - M)^-1 G / 4`` (float)."""
    w, V = np.linalg.eigh(Mm)
    g2 = np.einsum("...ij,...i->...j", V, Gm) ** 2 / 4.0
    base = np.maximum(w[..., -1], 0.0)
    scale = np.maximum(np.abs(w).max(axis=-1), 1e-300)
    lo = base + 1e-9 * scale + 1e-300
    hi = base + scale + np.sqrt(g2.sum(axis=-1)) / max(r, 1e-300) + 1e-300

    def slope(lam):  # derivative of the bound in lambda
        return r * r - np.sum(g2 / (lam[..., None] - w) ** 2, axis=-1)

    done = slope(lo) >= 0
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        neg = slope(mid) < 0
        lo = np.where(neg, mid, lo)
        hi = np.where(neg, hi, mid)
    return np.where(done, lo, hi)


def _ball_max(F0: Iv, G: Iv, M: Iv, r: float):
    """Upper bounds of ``F0 + G.y + y^T M y`` over ``|y| <= r`` per lane (``inf``: none verified).

    For ``lambda >= 0`` and ``B = lambda I - M >= t I`` (``t > 0``, verified by an interval
    Cholesky factorization of ``B - t I``): ``G.y + y^T M y <= lambda r^2 + G.y - y^T B y``
    on the ball, and for any ``x``, ``G.y - y^T B y = G.x - x^T B x + e.(y - x) - (y - x)^T B
    (y - x) <= G.x - x^T B x + |e|^2 / (4 t)`` with ``e = G - 2 B x``.
    """
    n = G.lo.shape[-1]
    eye = np.eye(n)
    Mm = 0.5 * (M.lo + M.hi)
    Mm = 0.5 * (Mm + np.swapaxes(Mm, -1, -2))
    Gm = 0.5 * (G.lo + G.hi)
    with np.errstate(all="ignore"):
        lam = _lambda(Mm, Gm, r)
        B = iv.sub(iv.point(lam[:, None, None] * eye), M)
        Bm = 0.5 * (B.lo + B.hi)
        Bm = 0.5 * (Bm + np.swapaxes(Bm, -1, -2))
        t = 0.5 * np.linalg.eigvalsh(Bm)[..., 0]
        pd = (t > 0) & _cholesky_pd(iv.sub(B, iv.point(t[:, None, None] * eye)))
        x = 0.5 * np.linalg.solve(Bm + (~pd)[:, None, None] * eye, Gm[..., None])[..., 0]
        xi = iv.point(x)
        gx = _scalar(iv.matmul(_row(G), _col(xi)))
        xBx = _scalar(iv.matmul(_row(xi), iv.matmul(B, _col(xi))))
        e = iv.sub(G, _vec(iv.scale(iv.matmul(B, _col(xi)), 2.0)))
        e2 = iv.up(iv.norm_up(iv.mag(e)) ** 2)
        top = iv.up(iv.up(iv.up(F0.hi + iv.up(lam * iv.up(r * r))) + iv.up(gx.hi - xBx.lo))
                    + iv.up(e2 / iv.down(4.0 * t)))
    return np.where(pd & np.isfinite(top), top, np.inf)


#: The weights ``mu / m`` tried in :func:`piece_decrease` (``m`` the relative decrease at the centre).
_MU_FACTORS = (0.0, 0.4, 0.7, 0.9, 1.0)


def piece_decrease(enc: proof.Enclosure, P, xi_eq, frame: proof.Frame, x0, r: float, inner: float = 0.0):
    """Upper bounds of ``V(S(x)) - V(x)`` over the states of balls ``{x0[b] + T y : |y| <= r}`` with ``V(x) >= inner``.

    For ``0 <= mu < 1``, where ``V(x) >= inner``: ``V(S) - V(x) <= V(S) - (1 - mu) V(x) - mu
    inner``; the bound is the least over a few ``mu`` (``mu = 0``: the whole ball).

    Args:
        enc: :func:`jaxacrobot.roa.proof.enclose_steps` over those balls (leading lane axis).
        P: the Lyapunov matrix.
        xi_eq: the equilibrium.
        frame: the frame ``T`` of the balls (:func:`jaxacrobot.roa.proof.ellipsoid_frame`).
        x0: (L, n) the balls' centres (floats).
        r: the balls' radius in the frame's coordinates.
        inner: a level ``V`` is known to reach on the states bounded (0: none).

    Returns:
        (L,) upper bounds (V's units); ``inf`` where none could be verified.
    """
    P = np.asarray(P, dtype=np.float64)
    n = P.shape[0]
    Pi = iv.point(P)
    absP = np.abs(P)
    A = iv.point(enc.A)
    At = iv.point(np.swapaxes(enc.A, -1, -2))
    d0 = iv.sub(iv.point(x0), iv.point(xi_eq))
    s = iv.add(iv.sub(iv.point(enc.c), iv.point(xi_eq)), Iv(enc.lo, enc.hi))
    Ps = iv.matmul(Pi, _col(s))  # (L, n, 1)
    Pd = iv.matmul(Pi, _col(d0))
    vs = _scalar(iv.matmul(_row(s), Ps))
    vd = _scalar(iv.matmul(_row(d0), Pd))
    APs = _vec(iv.matmul(At, Ps))
    TPd = _vec(iv.matmul(iv.point(frame.T.T), Pd))
    H = enc.H  # q_i(y) = y^T H_i y; the bounds below need each H_i exactly symmetric
    L = H.shape[0]
    symmetric = np.all(H == np.swapaxes(H, -1, -2), axis=(-3, -2, -1))
    PsH = iv.matmul(_t(Ps), iv.point(H.reshape(L, n, n * n)))  # sum_i (P s)_i H_i
    PsH = Iv(PsH.lo.reshape(L, n, n), PsH.hi.reshape(L, n, n))
    APA = iv.matmul(iv.matmul(At, Pi), A)
    quad = iv.add(APA, PsH)
    # the rest, bounded by norms over the ball: with q(y) = K (y x y), t(y) = K3 (y x y x y),
    # (A y)^T P q = y^T (A^T P K) (y x y) <= |A^T P K|_F r^3, q^T P q <= trace(K^T P K) r^4, ...
    r2 = float(iv.up(r * r))
    r3 = float(iv.up(r2 * r))
    r4 = float(iv.up(r3 * r))
    K = iv.point(H.reshape(L, n, n * n))
    K3 = iv.point(enc.C.reshape(L, n, -1))
    E = iv.point(enc.E)
    APt = iv.matmul(At, Pi)
    sP = _t(Ps)
    fro = lambda X: iv.norm_up(iv.mag(X).reshape(X.lo.shape[:-2] + (-1,)))  # |X|_F per lane
    tr = lambda X, Y: np.maximum(_signed_sum_up(iv.mul(X, Y).hi, (-2, -1)), 0.0)  # trace(X^T Y) upper
    root = lambda x: iv.up(np.sqrt(x))  # sqrt is correctly rounded
    PK, PK3, PE = iv.matmul(Pi, K), iv.matmul(Pi, K3), iv.matmul(Pi, E)
    Ayq = iv.up(fro(iv.matmul(APt, K)) * r3)  # 2 (A y)^T P q / 2
    Ayt = iv.up(iv.up(fro(iv.matmul(APt, K3)) * r4) / 3.0)  # 2 (A y)^T P t / 6
    sPt = iv.up(iv.up(fro(iv.matmul(sP, K3)) * r3) / 3.0)  # 2 s^T P t / 6
    sPE = 2.0 * iv.sum_up(iv.mag(iv.matmul(sP, E))[..., 0, :])  # 2 s^T P E eps
    AyE = iv.up(2.0 * r * iv.sum_up(iv.norm_up(iv.mag(iv.matmul(APt, E)), axis=-2)))  # 2 (A y)^T P E eps
    qP = iv.up(root(tr(K, PK)) * r2)  # |q(y)|_P
    tP = iv.up(iv.up(root(tr(K3, PK3)) * r3) / 6.0)  # |t(y) / 6|_P
    EkP = root(np.maximum(_signed_sum_up(iv.mul(E, PE).hi, (-2,)), 0.0))  # |E_k|_P
    zP = iv.sum_up(np.stack([0.5 * qP, tP, iv.sum_up(EkP)], axis=-1))
    rest = iv.sum_up(np.stack([Ayq, Ayt, sPt, sPE, AyE, iv.up(zP * zP)], axis=-1))
    # the centre's relative decrease scales the weights mu
    with np.errstate(all="ignore"):
        m = np.clip(-(0.5 * (vs.lo + vs.hi) - 0.5 * (vd.lo + vd.hi)) / (0.5 * (vd.lo + vd.hi)), 0.0, 0.5)
    best = np.full(L, np.inf)
    for f in (_MU_FACTORS if inner > 0 else (0.0,)):
        kappa = 1.0 - f * m  # the weight (1 - mu), a float; mu >= down(1 - kappa)
        mu_lo = np.maximum(iv.down(1.0 - kappa), 0.0)
        F0 = iv.sub(vs, iv.scale(vd, kappa))
        G = iv.scale(iv.sub(APs, iv.scale(TPd, kappa[:, None])), 2.0)
        M = iv.sub(quad, iv.scale(frame.Q, kappa[:, None, None]))
        top = _ball_max(F0, G, M, r)
        out = iv.up(iv.up(top + rest) - iv.down(mu_lo * inner))
        best = np.minimum(best, np.where(np.isfinite(out), out, np.inf))
    return np.where(symmetric, best, np.inf)


def _face_cells(n: int, per_side: int):
    """Cells of the cube's faces: ``(face, sign, centre (n-1,))`` of half-width ``1 / per_side``."""
    h = 1.0 / per_side
    ticks = -1.0 + h * (2 * np.arange(per_side) + 1)
    grids = np.meshgrid(*([ticks] * (n - 1)), indexing="ij")
    centres = np.stack([g.reshape(-1) for g in grids], axis=1) if n > 1 else np.zeros((1, 0))
    faces, signs, cs = [], [], []
    for k in range(n):
        for sgn in (1.0, -1.0):
            faces.append(np.full(len(centres), k))
            signs.append(np.full(len(centres), sgn))
            cs.append(centres)
    return np.concatenate(faces), np.concatenate(signs), np.concatenate(cs), h


def _embed(face, sign, w, n):
    """``u = sign e_face + w``, ``w`` (N, ..., n-1) placed in the other coordinates: (N, ..., n)."""
    u = np.zeros(w.shape[:-1] + (n,))
    for k in range(n):
        rows = face == k
        if np.any(rows):
            others = [j for j in range(n) if j != k]
            sub = np.zeros(w[rows].shape[:-1] + (n,))
            sub[..., others] = w[rows]
            sub[..., k] = np.reshape(sign[rows], (-1,) + (1,) * (w.ndim - 2))
            u[rows] = sub
    return u


def _pieces(face, sign, wc, h, R_in, R_out, n):
    """Balls ``(centres (N, n), radii (N,))`` in the frame holding each cell's part of the shell.

    A cell ``|w - wc| <= h`` (max-norm) of a face is the box of directions ``u = sign e_face +
    w``; its part of the shell ``R_in <= |y| <= R_out`` is ``{t u : R_in / |u| <= t <= R_out /
    |u|}``, which lies in the convex hull of the points ``t0 u_v``, ``t1 u_v`` at the box's
    corners ``u_v`` (``t0``, ``t1`` the extremes of ``t`` over the cell). The cells are widened
    by ``1e-12`` so that neighbours overlap whatever the rounding of ``wc +- h``.
    """
    lo, hi = wc - h - 1e-12, wc + h + 1e-12
    near = np.where((lo <= 0) & (hi >= 0), 0.0, np.minimum(lo * lo, hi * hi))
    far = np.maximum(lo * lo, hi * hi)
    umin = np.sqrt(1.0 + near.sum(axis=1))
    umax = np.sqrt(1.0 + far.sum(axis=1))
    t0 = R_in / umax * (1 - 1e-12)
    t1 = R_out / umin * (1 + 1e-12)
    corners = np.array(np.meshgrid(*([[-1.0, 1.0]] * (n - 1)), indexing="ij")).reshape(n - 1, -1).T
    uc = _embed(face, sign, wc[:, None, :] + (h + 1e-12) * corners[None], n)  # (N, 2^(n-1), n)
    verts = np.concatenate([t0[:, None, None] * uc, t1[:, None, None] * uc], axis=1)
    yc = 0.5 * (t0 + t1)[:, None] * _embed(face, sign, wc[:, None, :], n)[:, 0]
    rad = np.sqrt(np.max(np.sum((verts - yc[:, None, :]) ** 2, axis=-1), axis=1))
    return yc, rad * (1 + 1e-9) + 1e-300


def _split(face, sign, wc, h, n):
    corners = np.array(np.meshgrid(*([[-0.5, 0.5]] * (n - 1)), indexing="ij")).reshape(n - 1, -1).T
    k = len(corners)
    return (np.repeat(face, k), np.repeat(sign, k),
            (wc[:, None, :] + h * corners[None]).reshape(-1, n - 1), h / 2)


def _offset_slack(xi_eq, T, yc, x0, P, lam_T):
    """``|T^-1 (xi_eq + T y_c - x0)|``, upper bounds: the float centre's distance from the exact one."""
    exact = iv.add(iv.point(xi_eq), _vec(iv.matmul(iv.point(T), _col(iv.point(yc)))))
    delta = iv.up(np.maximum(np.abs(exact.lo - x0), np.abs(exact.hi - x0)))
    return iv.up(_pnorm(delta, np.abs(P)) / iv.down(math.sqrt(lam_T)))


def _bounds_for(program, P, xi_eq, frame, yc, rad, order, inner=0.0):
    """``piece_decrease`` of every ball, ``program.lanes`` at a time (the radius per batch: its largest)."""
    N = len(yc)
    out = np.full(N, np.inf)
    lanes = program.lanes
    order_idx = np.argsort(rad)  # batches of similar radii
    for start in range(0, N, lanes):
        idx = order_idx[start:start + lanes]
        y = yc[idx]
        if len(idx) < lanes:
            y = np.concatenate([y, np.repeat(y[-1:], lanes - len(idx), axis=0)])
        x0 = xi_eq + y @ frame.T.T
        slack = _offset_slack(xi_eq, frame.T, y, x0, P, frame.lam_T)
        r = float(iv.up(float(np.max(rad[idx])) + float(np.max(slack))))
        try:
            enc = proof.enclose_steps(program, x0, frame.T, r, order=order)
        except proof.Unsupported:
            continue
        out[idx] = piece_decrease(enc, P, xi_eq, frame, x0, r, inner)[:len(idx)]
    return out


def prove_basin(plant, controller, certificate, *, dt: float, horizon_s: float, limit_deg: float,
                q1_star: float | None = None, ratio: float = DEFAULT_RATIO, max_ratio: float = 400.0,
                share: float = 0.25, per_side: int = 4, depth: int = 3, max_enclosures: int = 200_000, order: int = 3,
                progress=None) -> BasinProof | None:
    """Prove a sublevel set of the certificate's ``V`` larger than its level inside the basin.

    Args:
        plant: the plant the certificate was proven for.
        controller: its controller.
        certificate: a :class:`jaxacrobot.roa.certificate.Certificate` of that loop and step.
        dt: the sweep's RK4 step (s), the certificate's.
        horizon_s: the sweep's horizon (s): every run of the set must be in ``E_0`` by then.
        limit_deg: the divergence limit on ``|q1 - q1*|`` (deg).
        q1_star: the angle the sweep measures from (rad); default ``certificate.xi_eq[0]``.
        ratio: the ladder's ratio of levels ``c_j / c_{j-1}`` (> 1).
        max_ratio: the largest ``c_K / c_0`` tried.
        share: every piece of a layer must decrease ``V`` per step by this share of the
            linear part's proven relative decrease (``certificate.proof.mu``) times the
            layer's lower level; a smaller share accepts pieces sooner and takes longer to
            cross a layer (the horizon bounds the sum).
        per_side: cells per side of each cube face at the start of a layer.
        depth: how many times a failing cell is split.
        max_enclosures: most balls enclosed in all (the proof stops at the last proven layer).
        order: the enclosures' order (2 or 3).
        progress: optional callable ``(level_ratio, layers, enclosures)`` after each layer.

    Returns:
        The :class:`BasinProof` (``level == inner_level`` when no layer is proven), or None
        when the loop has more than :data:`MAX_STATES` states or no certificate.

    Raises:
        ValueError: an argument out of range (named in the message).
    """
    for name, v, lo in (("dt", dt, 0.0), ("horizon_s", horizon_s, 0.0), ("limit_deg", limit_deg, 0.0)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > lo):
            raise ValueError(f"{name}: must be a finite number > {lo:g}, got {v!r}")
    if not (isinstance(ratio, (int, float)) and 1.0 < ratio <= 4.0):
        raise ValueError(f"ratio: must lie in (1, 4], got {ratio!r}")
    if not (isinstance(share, (int, float)) and 0.0 < share < 1.0):
        raise ValueError(f"share: must lie in (0, 1), got {share!r}")
    if not (isinstance(max_ratio, (int, float)) and max_ratio > 1.0):
        raise ValueError(f"max_ratio: must be > 1, got {max_ratio!r}")
    for name, v, lo in (("per_side", per_side, 1), ("depth", depth, 0), ("max_enclosures", max_enclosures, 1)):
        if not (isinstance(v, int) and v >= lo):
            raise ValueError(f"{name}: must be an int >= {lo}, got {v!r}")
    if order not in (2, 3):
        raise ValueError(f"order: must be 2 or 3, got {order!r}")
    if certificate is None or not math.isfinite(getattr(certificate, "proven_level", math.nan)):
        return None
    t_start = time.perf_counter()
    P = np.asarray(certificate.P, dtype=np.float64)
    xi_eq = np.asarray(certificate.xi_eq, dtype=np.float64)
    n = xi_eq.shape[0]
    if n > MAX_STATES:
        return None
    frame = proof.ellipsoid_frame(P)
    if frame is None:
        return None
    q1_star = float(xi_eq[0]) if q1_star is None else float(q1_star)
    lim = math.radians(limit_deg)
    horizon_steps = whole_steps(horizon_s, dt, "horizon_s")
    lam_max = float(-iv.lambda_min_lower(iv.neg(frame.Q)))
    program = proof.step_program(plant, controller, dt, lanes=_LANES)
    c0 = float(certificate.proven_level)
    mu = float(getattr(certificate.proof, "mu", math.nan))
    if not mu > 0:
        return None
    levels, decrease = [c0], []
    steps = enclosures = pieces = 0
    stopped = "max_ratio reached"
    base = _face_cells(n, per_side)

    def extent(c):
        rho = float(iv.up(math.sqrt(iv.up(c / frame.lam_T))))
        return float(iv.up(float(iv.up(abs(float(xi_eq[0]) - q1_star))) + float(iv.up(rho * iv.norm_up(frame.T[0])))))

    while levels[-1] * ratio <= c0 * max_ratio * (1 + 1e-12):
        lo_c, hi_c = levels[-1], levels[-1] * ratio
        if not extent(hi_c) <= lim * (1.0 - 4.0 * iv.U):
            stopped = "the divergence limit"
            break
        R_in = float(iv.down(math.sqrt(iv.down(lo_c / lam_max))))
        R_out = float(iv.up(math.sqrt(iv.up(hi_c / frame.lam_T))))
        face, sign, wc, h = base
        need = share * mu * lo_c  # the decrease required of every piece: a share of the linear part's
        worst = math.inf
        ok = True
        layer_pieces = 0
        for level_of_split in range(depth + 1):
            yc, rad = _pieces(face, sign, wc, h, R_in, R_out, n)
            if enclosures + len(yc) > max_enclosures:
                ok, stopped = False, "max_enclosures"
                break
            U = _bounds_for(program, P, xi_eq, frame, yc, rad, order, lo_c)
            enclosures += len(yc)
            good = U <= -need
            if np.any(good):
                worst = min(worst, float(np.min(-U[good])))
            layer_pieces += int(np.sum(good))
            if np.all(good):
                break
            if level_of_split == depth:
                ok, stopped = False, f"a layer not proven (level {hi_c / c0:.4g} c_0)"
                break
            face, sign, wc, h = _split(face[~good], sign[~good], wc[~good], h, n)
        if not ok:
            break
        d = float(worst)
        n_steps = int(math.floor(iv.up(iv.up(hi_c - lo_c) / d))) + 1
        if steps + n_steps > horizon_steps:
            stopped = "the horizon"
            break
        steps += n_steps
        pieces += layer_pieces
        levels.append(hi_c)
        decrease.append(d)
        if progress is not None:
            progress(hi_c / c0, len(decrease), enclosures)
    return BasinProof(P, xi_eq, levels[-1], c0, tuple(levels), tuple(decrease), steps, horizon_steps, pieces,
                      enclosures, extent(levels[-1]), stopped, time.perf_counter() - t_start)
