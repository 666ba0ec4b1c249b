"""Lyapunov certificates that let a sweep retire converged runs early, with a proof.

The sweep simulates the closed loop ``xi' = F(xi)`` (plant + controller state) with
RK4 at step ``dt`` in float64, a step map ``xi -> S(xi)``, and retires a run as
converged when ``(xi - xi_eq)^T P (xi - xi_eq) <= level`` at a chunk boundary. That
is sound when the set ``E = {V <= c}`` holding every state the sweep's float test
accepts is (a) forward invariant under the floating-point step the sweep executes
and (b) inside the tolerance band ``|q1 - q1*| <= tolerance``: a state in it stays
there to the horizon, never beyond the divergence limit.

:func:`certify` proves both (docs/certificate.md gives the argument and its
assumptions):

1. ``A_d``, the step map's Jacobian at ``xi_eq``, must be stable with a margin (rate
   ``alpha`` of its slowest mode); a neutral mode (e.g. the pneumatic plant's conserved
   air mass) admits no such certificate.
2. ``P`` solves the discrete Lyapunov equation of the shifted map
   ``e^{g dt} A_d`` (``g = decay * alpha``), so that the linear part decreases ``V`` by
   the fraction ``~2 g dt`` per step in every direction.
3. For a candidate level ``c`` the floating-point step is enclosed over the whole
   ellipsoid by a Taylor-model evaluation (order 3, or 2 above 8 states) of the
   sweep's own jaxpr (:func:`jaxacrobot.roa.proof.enclose_step`), with every
   operation's rounding, the error of the polynomial sine/cosine and the numerical
   equilibrium's residual accounted for; :func:`jaxacrobot.roa.proof.prove_level`
   bounds ``V`` after the step by ``c`` over the ellipsoid. The largest proven level up
   to the tolerance band's is searched.
4. The accepted level is the proven one reduced by a bound on the rounding of the
   sweep's float test of ``V <= level``.

Sampling never accepts a level. With ``directions > 0`` the accepted set is screened
afterwards with the sweep's compiled step on nested shells (a cross-check of the
proof's assumptions about the compiled program): a sample with ``V(S(d)) > c`` there
withdraws the certificate with a warning.
"""

import functools
import math
import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxacrobot.roa import interval as iv
from jaxacrobot.roa import proof
from jaxacrobot.roa.sweep import _DEFAULT_SLOTS, step_batch

__all__ = ["Certificate", "certify", "lyapunov_matrix", "DECAY"]


class Certificate(NamedTuple):
    """A proven invariant sublevel set ``{(xi - xi_eq)^T P (xi - xi_eq) <= level}``.

    Attributes:
        P: (n, n) Lyapunov matrix of the closed loop (plant + controller states).
        level: the level the sweep tests against (dimensionless, V's units): every
            state whose float test passes lies in the proven set.
        xi_eq: (n,) closed-loop equilibrium.
        samples: number of states of the screen (0 when it was skipped).
        proven_level: the level proven invariant (>= ``level``).
        proof: the :class:`jaxacrobot.roa.proof.LevelProof` of ``proven_level``.
    """

    P: np.ndarray
    level: float
    xi_eq: np.ndarray
    samples: int
    proven_level: float = math.nan
    proof: object = None


@functools.lru_cache(maxsize=64)
def _probe(lanes):
    """The program ``(plant, controller, xi_eq, P, d, dt) -> (d_next, V(d_next) / V(d))``.

    The sweep's step map at ``xi_eq + d``: ``d`` (k * lanes, n) is stepped ``lanes`` rows at
    a time with :func:`jaxacrobot.roa.sweep.step_batch`, the very step of the sweep (which
    reuses this trace), on one device whatever the number of devices: a program partitioned
    over several devices compiles the step differently (:func:`jaxacrobot.roa.sweep._compiled`),
    and the screen must not depend on the device count. It serves the screen of the proven
    set.
    """

    def probe(plant, controller, xi_eq, P, d, dt):
        n = d.shape[1]

        def one(dc):
            comps = tuple(xi_eq[i] + dc[i] for i in range(n))
            return tuple(c - xi_eq[i] for i, c in enumerate(step_batch(plant, controller, comps, dt)))

        # one (k, lanes) array per component in and out: stacked rows written inside the
        # loop would fuse the whole step into the loop's update, which multi-output
        # fusion (jaxacrobot.xla) compiles into a far slower loop
        comps_next = jax.lax.map(one, tuple(d[:, i].reshape(-1, lanes) for i in range(n)))
        d_next = jnp.stack([c.reshape(-1) for c in comps_next], axis=1)
        V = lambda dd: jnp.einsum("bi,ij,bj->b", dd, P, dd)
        return d_next, V(d_next) / V(d)

    return jax.jit(probe)


#: the share of the slowest mode's decay rate built into ``P`` by default (:func:`lyapunov_matrix`)
DECAY = 0.5


def lyapunov_matrix(A_d, dt: float, decay: float = DECAY):
    """``P`` with ``(e^{g dt} A_d)^T P (e^{g dt} A_d) - P = -dt I`` (``g = decay * alpha``), or None.

    ``alpha`` is the slowest mode's decay rate ``-max Re log(eig(A_d)) / dt``. Then
    ``A_d^T P A_d = e^{-2 g dt} (P - dt I)``: the linear step shrinks ``V`` by the factor
    ``e^{-2 g dt}`` or more in every direction, where ``decay = 0`` (the plain discrete
    Lyapunov equation) guarantees only ``1 - dt / lambda_max(P)``, which for the
    package's loops is orders of magnitude below what their nonlinear terms need.

    Returns:
        ``(P, alpha)``; None when ``A_d`` is not stable with a margin.

    Raises:
        ValueError: ``A_d`` not square, or ``decay`` outside ``[0, 1)``.
    """
    A_d = np.asarray(A_d, dtype=float)
    if A_d.ndim != 2 or A_d.shape[0] != A_d.shape[1]:
        raise ValueError(f"A_d: expected a square matrix, got shape {A_d.shape}")
    if not 0 <= decay < 1:
        raise ValueError(f"decay: must lie in [0, 1), got {decay!r}")
    n = A_d.shape[0]
    if not np.all(np.isfinite(A_d)):
        return None
    with np.errstate(divide="ignore"):  # an eigenvalue 0 of A_d is a rate of -inf
        rates = np.log(np.linalg.eigvals(A_d).astype(complex)) / dt
    finite = np.abs(rates[np.isfinite(rates)])
    # exponentially stable with a margin: a neutral mode (the pneumatic plant's conserved
    # air mass, eigenvalue ~1e-15) admits no strictly decreasing quadratic V
    alpha = -float(np.max(rates.real))
    if not alpha > 1e-9 * (1.0 + (finite.max() if finite.size else 0.0)):
        return None
    As = A_d * math.exp(decay * alpha * dt)
    import scipy.linalg  # here: a map whose certificate is kept (drivers.memo) never loads it

    P = scipy.linalg.solve_discrete_lyapunov(As.T, dt * np.eye(n))
    P = 0.5 * (P + P.T)
    if not np.all(np.isfinite(P)) or np.linalg.eigvalsh(P).min() <= 0:
        return None
    return P, alpha


def _band_level(frame: proof.Frame, xi_eq, q1_star: float, tol: float) -> float:
    """The largest level whose ellipsoid passes the band test of :func:`jaxacrobot.roa.proof.prove_level`."""
    room = float(iv.down(iv.down(tol * (1.0 - 4.0 * iv.U)) - float(iv.up(abs(float(xi_eq[0]) - q1_star)))))
    if not room > 0:
        return 0.0
    rho = room / float(iv.norm_up(frame.T[0]))
    return float(frame.lam_T * rho * rho * (1.0 - 1e-9))


def _search(program, P, xi_eq, frame, c_band, q1_star, tol, max_proofs, bracket=1.3):
    """The largest proven level found up to ``c_band`` in at most ``max_proofs`` proofs.

    A proof's ``margin`` is ``1 - r`` with ``r`` its bound over what it must stay below;
    ``r`` grows like a power ``c^q`` of the level (``q`` between 1/2 and 1 for quadratic and
    cubic remainders), fitted from the proofs so far, and the next level aims at ``r = 0.95``
    (first 0.9, with the conservative ``q = 1/2``) inside the bracket of the best proven and
    the least failed level. Stops when that bracket is within ``bracket`` (the ratio of the
    least failed to the best proven level; default 30%) or the fit promises less than 10% more
    (``(bracket - 1) / 3`` when ``bracket`` is below 1.3).
    """
    best = failed = None
    points = []  # (log c, log r) of proofs with a finite margin
    c = c_band
    decrease = None
    for _ in range(max_proofs):
        res = proof.prove_level(program, P, xi_eq, frame, c, q1_star=q1_star, tolerance=tol, decrease=decrease)
        decrease = res.decrease or decrease
        if res.holds:
            best = res
        else:
            failed = res if failed is None or c < failed.level else failed
        if best is not None and (failed is None or failed.level <= bracket * best.level):
            break
        if math.isfinite(res.margin) and res.margin < 1:
            points.append((math.log(c), math.log(1.0 - res.margin)))
        lo = best.level if best is not None else 0.0
        hi = failed.level
        if not points:
            nxt = 0.1 * hi  # no usable bound at this size (no enclosure, no decrease)
        else:
            q = 0.5
            if len(points) >= 2:
                (x0, y0), (x1, y1) = points[-2], points[-1]
                if abs(x1 - x0) > 1e-9:
                    q = min(1.5, max(0.25, (y1 - y0) / (x1 - x0)))
            x, y = points[-1]
            target = 0.9 if best is None else 0.95
            nxt = math.exp(x + (math.log(target) - y) / q)
        # stay strictly inside the bracket; stop when the model promises less than 10% more
        if best is not None:
            gain = min(0.1, (bracket - 1.0) / 3.0)
            if nxt <= (1.0 + gain) * lo:
                break
            inner = min(1.05, 1.0 + gain / 2.0)
            nxt = min(max(nxt, lo * inner), hi / inner)
            if not lo < nxt < hi:
                nxt = math.sqrt(lo * hi)
        else:
            nxt = min(max(nxt, 0.02 * hi), 0.8 * hi)
        c = nxt
    return best, failed


def certify(
    plant,
    controller,
    x_eq,
    *,
    dt: float,
    tolerance_deg: float,
    directions: int = 2048,
    shells: tuple[float, ...] = (1.0, 0.7, 0.4, 0.15, 0.02),
    seed: int = 0,
    xi_eq=None,
    q1_star: float | None = None,
    decay: float = DECAY,
    max_proofs: int = 8,
    P=None,
    bracket: float = 1.3,
) -> Certificate | None:
    """Find a proven invariant sublevel set of the closed loop's quadratic Lyapunov function.

    Args:
        plant: the :class:`~jaxacrobot.model.plant.Plant`.
        controller: the controller (its state is zero at the equilibrium).
        x_eq: (n_plant,) plant equilibrium.
        dt: the sweep's RK4 step (s); the invariance is proven for that step map.
        tolerance_deg: the convergence tolerance on q1 (deg).
        directions: random directions per shell of the screen of the accepted set
            (0: no screen).
        shells: relative levels ``V / c`` the screen samples.
        seed: seed of the screen's directions.
        xi_eq: the closed-loop equilibrium ``[x, z]`` to certify; default ``[x_eq, 0]``
            (e.g. the rest point of a loop with a model error instead).
        q1_star: the angle the sweep measures the tolerance from (rad); default
            ``xi_eq[0]`` when ``xi_eq`` is given, else ``controller.x_eq[0]`` (what
            :func:`jaxacrobot.roa.sweep` uses by default). Pass the sweep the same one.
        decay: the fraction of the slowest mode's decay rate built into ``P``
            (:func:`lyapunov_matrix`), in (0, 1).
        max_proofs: most levels tried.
        P: (n, n) a symmetric positive definite matrix to certify instead of the Lyapunov
            equation's (e.g. :func:`jaxacrobot.roa.shape.shape_lyapunov`'s); ``decay`` is
            then unused. Its level is searched and proven alike.
        bracket: the level search stops once the least failed level is within this factor
            of the best proven one (> 1; smaller: a level closer to the largest provable one,
            at more proofs, e.g. a tuning goal's, :mod:`jaxacrobot.tune.certified`).

    Returns:
        The certificate, or None when the equilibrium is not exponentially stable for
        the linearized closed loop, the sweep runs in float32, the step uses an
        operation the proof cannot bound, or no level is proven (the sweep then runs
        every non-diverging initial condition to the horizon).

    Raises:
        ValueError: an argument out of range (named in the message).
    """
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt: must be a finite number > 0, got {dt!r}")
    if not (isinstance(tolerance_deg, (int, float)) and math.isfinite(tolerance_deg) and tolerance_deg > 0):
        raise ValueError(f"tolerance_deg: must be a finite number > 0, got {tolerance_deg!r}")
    if not (isinstance(directions, int) and directions >= 0):
        raise ValueError(f"directions: must be an int >= 0, got {directions!r}")
    if directions and not (len(shells) > 0 and all(0 < float(s) <= 1 for s in shells)):
        raise ValueError(f"shells: must be relative levels in (0, 1], got {shells!r}")
    if not 0 < decay < 1:
        raise ValueError(f"decay: must lie in (0, 1), got {decay!r}")
    if not (isinstance(max_proofs, int) and max_proofs >= 1):
        raise ValueError(f"max_proofs: must be an int >= 1, got {max_proofs!r}")
    if not (isinstance(bracket, (int, float)) and math.isfinite(bracket) and bracket > 1):
        raise ValueError(f"bracket: must be a finite number > 1, got {bracket!r}")
    if jax.dtypes.canonicalize_dtype(np.float64) != np.float64:
        return None  # the proof covers float64 sweeps (the float32 sweep retires nothing early)
    x_eq = np.asarray(x_eq, dtype=float)
    n_plant = plant.n_states
    if P is not None:
        P = np.asarray(P, dtype=np.float64)
        m = n_plant + controller.state_size
        if P.shape != (m, m) or not np.all(np.isfinite(P)) or not np.array_equal(P, P.T):
            raise ValueError(f"P: expected a finite symmetric ({m}, {m}) matrix, got shape {P.shape}")
        if not np.linalg.eigvalsh(P).min() > 0:
            raise ValueError("P: must be positive definite")
    if x_eq.shape != (n_plant,):
        raise ValueError(f"x_eq: expected shape ({n_plant},), got {x_eq.shape}")
    if xi_eq is None:
        xi_eq = np.concatenate([x_eq, np.zeros(controller.state_size)])
        q1_default = float(np.asarray(controller.x_eq)[0])
    else:
        q1_default = None
    xi_eq = np.asarray(xi_eq, dtype=float)
    n = xi_eq.shape[0]
    if xi_eq.shape != (n_plant + controller.state_size,):
        raise ValueError(f"xi_eq: expected shape ({n_plant + controller.state_size},), got {xi_eq.shape}")
    if not np.all(np.isfinite(xi_eq)):
        raise ValueError("xi_eq: must be finite")
    q1_star = float(xi_eq[0] if q1_default is None else q1_default) if q1_star is None else float(q1_star)
    tol = math.radians(tolerance_deg)

    try:
        program = proof.step_program(plant, controller, dt)
        # the step's Jacobian at xi_eq: the Taylor model's linear part over a point
        at_eq = proof.enclose_step(program, xi_eq, np.eye(n), 0.0, order=1)
    except proof.Unsupported:
        return None
    A_d = at_eq.A
    residual = at_eq.c - xi_eq
    if not (np.all(np.isfinite(A_d)) and np.all(np.abs(residual) < 1e-8 * (dt + np.max(np.abs(A_d - np.eye(n)))))):
        return None  # not an equilibrium of the closed loop
    if P is None:
        lyap = lyapunov_matrix(A_d, dt, decay)
        if lyap is None:
            return None
        P = lyap[0]
    frame = proof.ellipsoid_frame(P)
    if frame is None:
        return None
    c_band = _band_level(frame, xi_eq, q1_star, tol)
    if not c_band > 0:
        return None
    best, _ = _search(program, P, xi_eq, frame, c_band, q1_star, tol, max_proofs, bracket)
    if best is None:
        return None
    # the sweep's test fl(V) <= level: |fl(V) - V| <= gamma |d|^T |P| |d| <= gamma abs_ratio V
    shrink = iv.gamma(n * n + 2 * n + 6) * frame.abs_ratio
    if not shrink < 0.5:
        return None
    level = float(iv.down(iv.down(best.level * iv.down(1.0 - shrink)) * (1.0 - 4.0 * iv.U)))
    samples = 0
    if directions:
        worst, samples = _screen(plant, controller, xi_eq, P, best.level, dt, directions, shells, seed)
        if not worst <= best.level:
            warnings.warn(f"certify: the proven level {best.level:.6g} failed its screen (V after a step "
                          f"{worst:.6g}); no certificate", RuntimeWarning, stacklevel=2)
            return None
    return Certificate(P, level, xi_eq, samples, best.level, best)


def _screen(plant, controller, xi_eq, P, level, dt, directions, shells, seed):
    """``(max V(S(d)), samples)`` over random directions and the extremes of q1 on nested shells.

    ``S`` is the sweep's compiled step (:func:`_probe`, on one device).
    """
    n = xi_eq.shape[0]
    rng = np.random.default_rng(seed)
    w = rng.standard_normal((directions, n))
    w /= np.sqrt(np.einsum("bi,ij,bj->b", w, P, w))[:, None]  # unit V
    e0 = np.linalg.solve(P, np.eye(n)[0])
    e0 /= math.sqrt(e0 @ P @ e0)
    w = np.concatenate([w, e0[None], -e0[None]])
    d = np.concatenate([w * math.sqrt(level * s) for s in shells])
    rows = d.shape[0]
    lanes = _DEFAULT_SLOTS
    padded = -(-rows // lanes) * lanes
    # numpy arguments (eager jnp constructors would each compile a program); dt as the sweep
    # passes it, with an explicit dtype (the shared trace needs equal types)
    d = np.concatenate([d, np.repeat(d[:1], padded - rows, axis=0)])
    dt_arg = jnp.asarray(dt, dtype=jax.dtypes.canonicalize_dtype(np.float64))
    d_next, _ = _probe(lanes)(plant, controller, xi_eq, P, d, dt_arg)
    d_next = np.asarray(d_next)[:rows]
    v = np.einsum("bi,ij,bj->b", d_next, P, d_next)
    worst = float(np.max(v)) if np.all(np.isfinite(v)) else math.inf
    return worst, rows
