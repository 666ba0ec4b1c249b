"""Anti-windup for the dynamic controller: observer-form back-calculation (numpy only).

When the torque saturates, a dynamic controller that keeps integrating its unsaturated output
winds up: its state grows (without bound for an integrating or unstable controller), and when
the saturation ends the stored state produces a large, late command. The standard remedy for
a general state-space controller (Astrom & Wittenmark, *Computer-Controlled Systems*, 3rd ed.,
Sec. 9.4; Astrom & Murray, *Feedback Systems*, Sec. 10.4) writes the controller as an observer
of its own output and feeds back the saturation excess::

    u     = u_eq + Cd xk + Dd y              (unsaturated torque)
    u_sat = clip(u, -torque_max, torque_max)
    xk'   = Ad xk + Bd y + L (u_sat - u)

Without saturation ``u_sat - u = 0`` and the controller is exactly the exported one. Under
saturation the state obeys ``xk' = (Ad - L Cd) xk + (Bd - L Dd) y + L (u_sat - u_eq)``, so
with ``Ad - L Cd`` Schur stable the state stays bounded for bounded ``y``, whatever the
controller's own poles.

:func:`observer_gain` picks ``L`` as the steady-state Kalman predictor gain of ``(Ad, Cd)``
with state noise ``I`` and output noise ``rho |Cd|^2`` (a discrete Riccati equation solved by
the structured doubling algorithm), which makes ``Ad - L Cd`` Schur whenever ``(Cd, Ad)`` is
detectable. A hand-designed ``L`` can be given instead.
"""

from __future__ import annotations

import numpy as np

__all__ = ["observer_gain", "dare", "check_gain"]


def dare(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, *,
         tol: float = 1e-12, max_iter: int = 100) -> np.ndarray:
    """Stabilizing solution ``X`` of ``X = A' X A - A' X B (R + B' X B)^-1 B' X A + Q``.

    Structured doubling algorithm (Chu, Fan, Lin & Wang 2004): quadratic convergence when
    ``(A, B)`` is stabilizable and ``(Q^(1/2), A)`` detectable.

    Raises:
        ValueError: no convergence within ``max_iter`` doublings or a singular step.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    n = A.shape[0]
    I = np.eye(n)
    Ak = A.copy()
    Gk = B @ np.linalg.solve(np.atleast_2d(R), B.T)
    Hk = np.asarray(Q, dtype=float).copy()
    for _ in range(max_iter):
        W = I + Gk @ Hk
        try:
            S = np.linalg.solve(W, np.hstack([Ak, Gk]))
        except np.linalg.LinAlgError:
            raise ValueError("anti-windup: singular step in the Riccati doubling") from None
        SA, SG = S[:, :n], S[:, n:]
        H_new = Hk + Ak.T @ Hk @ SA
        Gk = Gk + Ak @ SG @ Ak.T
        Ak = Ak @ SA
        H_new = 0.5 * (H_new + H_new.T)
        Gk = 0.5 * (Gk + Gk.T)
        done = np.linalg.norm(H_new - Hk, 1) <= tol * max(1.0, np.linalg.norm(H_new, 1))
        Hk = H_new
        if not np.all(np.isfinite(Hk)):
            break
        if done:
            return Hk
    raise ValueError("anti-windup: the Riccati doubling did not converge "
                     "(is (Cd, Ad) detectable?)")


def check_gain(Ad: np.ndarray, Cd: np.ndarray, L) -> np.ndarray:
    """Validates a back-calculation gain: shape (n,), finite, ``Ad - L Cd`` Schur stable
    (spectral radius below ``1 - 1e-9``).

    Returns:
        ``L`` as a contiguous float64 array of shape (n,).

    Raises:
        ValueError: naming what is wrong.
    """
    n = Ad.shape[0]
    L = np.ascontiguousarray(np.asarray(L, dtype=float).reshape(-1))
    if L.shape != (n,):
        raise ValueError(f"anti-windup gain: expected shape ({n},), got {L.shape}")
    if not np.all(np.isfinite(L)):
        raise ValueError("anti-windup gain: not finite")
    rho = float(np.max(np.abs(np.linalg.eigvals(Ad - np.outer(L, Cd[0])))))
    if not rho < 1.0 - 1e-9:  # a margin: a discretized integrator sits at 1 - 1e-16
        raise ValueError(f"anti-windup gain: Ad - L Cd is not Schur stable (spectral radius "
                         f"{rho:.12g})")
    return L


def observer_gain(Ad: np.ndarray, Cd: np.ndarray, rho: float = 1.0) -> np.ndarray:
    """Kalman predictor gain ``L`` (n,) of ``(Ad, Cd)``: ``Ad - L Cd`` is Schur stable.

    Args:
        Ad: (n, n) discrete controller state matrix.
        Cd: (1, n) discrete controller output matrix.
        rho: output-noise weight relative to ``|Cd|^2`` (smaller: faster conditioning).

    Raises:
        ValueError: ``(Cd, Ad)`` not detectable (no stabilizing gain found).
    """
    Ad = np.asarray(Ad, dtype=float)
    Cd = np.asarray(Cd, dtype=float).reshape(1, -1)
    if not (np.isfinite(rho) and rho > 0):
        raise ValueError(f"anti-windup rho: must be > 0, got {rho!r}")
    r = rho * max(float((Cd @ Cd.T).item()), 1e-300)
    P = dare(Ad.T, Cd.T, np.eye(Ad.shape[0]), np.array([[r]]))
    L = (Ad @ P @ Cd.T / (r + (Cd @ P @ Cd.T).item())).reshape(-1)
    return check_gain(Ad, Cd, L)
