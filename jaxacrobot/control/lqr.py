"""Continuous-time infinite-horizon LQR, differentiable and batchable.

Minimizes ``integral x^T Q x + u^T R u dt`` subject to ``xdot = A x + B u`` with state
feedback ``u = -K x`` (in the package convention ``u = u_eq - K (x - x_eq)``), where
``K = R^{-1} B^T S`` and ``S`` is the stabilizing solution of
``A^T S + S A - S B R^{-1} B^T S + Q = 0``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import cho_solve

from jaxacrobot.control.riccati import _float_dtype, solve_are

__all__ = ["LQRResult", "lqr"]


class LQRResult(NamedTuple):
    """Result of :func:`lqr`.

    Attributes:
        K: (m, n) feedback gain for ``u = -K x``; NaN-filled when ``ok`` is False.
        S: (n, n) stabilizing Riccati solution (cost-to-go ``x^T S x``); NaN when not ok.
        poles: (n,) complex closed-loop eigenvalues of ``A - B K``; NaN when not ok.
        ok: () bool. True when the problem is valid (R positive definite, Q positive
            semidefinite) and a stabilizing solution was found.
    """

    K: jax.Array
    S: jax.Array
    poles: jax.Array
    ok: jax.Array


def _is_tracer(x) -> bool:
    return isinstance(x, jax.core.Tracer)


def _check_values(name: str, x: np.ndarray) -> None:
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} must be finite; it contains NaN or inf")


def _sym_tol(M: np.ndarray) -> float:
    eps = np.finfo(M.dtype).eps
    return 1e3 * eps * max(1.0, float(np.linalg.norm(M)))


def _validate(A, B, Q, R):
    """Converts to a common float dtype and checks shapes (always) and values (when concrete)."""
    dtype = _float_dtype(A, B, Q, R)
    A, B, Q, R = (jnp.asarray(x, dtype=dtype) for x in (A, B, Q, R))

    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"A must be a square (n, n) matrix; got shape {A.shape}")
    n = A.shape[0]
    if B.ndim != 2 or B.shape[0] != n:
        raise ValueError(f"B must be an (n, m) = ({n}, m) matrix; got shape {B.shape}")
    m = B.shape[1]
    if Q.shape != (n, n):
        raise ValueError(f"Q must be an (n, n) = ({n}, {n}) matrix; got shape {Q.shape}")
    if R.ndim == 0 and m == 1:
        R = R.reshape(1, 1)
    if R.shape != (m, m):
        raise ValueError(
            f"R must be an (m, m) = ({m}, {m}) matrix (or a scalar when m == 1); "
            f"got shape {R.shape}"
        )
    if n == 0 or m == 0:
        raise ValueError(f"lqr needs n >= 1 states and m >= 1 inputs; got A {A.shape}, B {B.shape}")

    # Value checks only where the data are concrete; traced data are checked in-graph (ok flag).
    for name, x in (("A", A), ("B", B), ("Q", Q), ("R", R)):
        if not _is_tracer(x):
            _check_values(name, np.asarray(x))
    if not _is_tracer(Q):
        Qn = np.asarray(Q)
        tol = _sym_tol(Qn)
        if np.linalg.norm(Qn - Qn.T) > tol:
            raise ValueError("Q must be symmetric")
        if np.min(np.linalg.eigvalsh(0.5 * (Qn + Qn.T))) < -tol:
            raise ValueError("Q must be positive semidefinite")
    if not _is_tracer(R):
        Rn = np.asarray(R)
        tol = _sym_tol(Rn)
        if np.linalg.norm(Rn - Rn.T) > tol:
            raise ValueError("R must be symmetric")
        eps = np.finfo(Rn.dtype).eps
        if np.min(np.linalg.eigvalsh(0.5 * (Rn + Rn.T))) <= 1e3 * eps * np.linalg.norm(Rn):
            raise ValueError("R must be positive definite")
    return A, B, Q, R


def _diagnose(A: np.ndarray, B: np.ndarray, Q: np.ndarray, residual: float) -> str:
    """Explains, for concrete data, why no stabilizing solution was found."""
    n = A.shape[0]
    eigs = np.linalg.eigvals(A)
    scale = max(1.0, np.linalg.norm(A))
    for lam in eigs:
        if lam.real >= -1e-10 * scale:
            pbh = np.hstack([A - lam * np.eye(n), B])
            if np.linalg.matrix_rank(pbh, tol=1e-9 * max(1.0, np.linalg.norm(pbh))) < n:
                return (
                    f"(A, B) is not stabilizable: the mode at eigenvalue {lam:.6g} of A "
                    "(real part >= 0) is not reachable from B, so no stabilizing LQR gain exists"
                )
    for lam in eigs:
        if abs(lam.real) <= 1e-10 * scale:
            pbh = np.vstack([A - lam * np.eye(n), Q])
            if np.linalg.matrix_rank(pbh, tol=1e-9 * max(1.0, np.linalg.norm(pbh))) < n:
                return (
                    f"(Q, A) has an unobservable mode on the imaginary axis (eigenvalue {lam:.6g} "
                    "of A), so the Hamiltonian has imaginary-axis eigenvalues and no stabilizing "
                    "solution exists"
                )
    return (
        "the Riccati solve did not find a stabilizing solution (relative residual "
        f"{residual:.3g}); the problem is unsolvable or too ill-conditioned"
    )


def lqr(A: jax.Array, B: jax.Array, Q: jax.Array, R: jax.Array) -> LQRResult:
    """Continuous-time LQR gain ``K = R^{-1} B^T S`` for ``u = -K x``.

    Shapes are always checked (they are static). With concrete inputs the values are
    checked too (finite, ``Q`` symmetric PSD, ``R`` symmetric PD) and an unsolvable
    problem (e.g. ``(A, B)`` not stabilizable) raises ``ValueError``. Under ``jit``,
    ``vmap`` or ``grad`` (traced data) nothing is raised on values: an unsolvable or
    invalid problem gives ``ok=False`` and NaN-filled ``K``, ``S``, ``poles``.
    Differentiable in all arguments (implicit differentiation of the Riccati equation),
    ``poles`` included.

    Args:
        A: (n, n) state matrix.
        B: (n, m) input matrix.
        Q: (n, n) symmetric positive semidefinite state weight.
        R: (m, m) symmetric positive definite input weight, or a scalar when m == 1.

    Returns:
        LQRResult(K (m, n), S (n, n), poles (n,) complex, ok () bool).

    Raises:
        ValueError: bad shapes (always), or, for concrete inputs, bad values or no
            stabilizing solution. The message names the offending argument.
    """
    A, B, Q, R = _validate(A, B, Q, R)
    result, residual = _lqr(A, B, Q, R)
    if not _is_tracer(result.ok) and not bool(result.ok):
        raise ValueError(
            "lqr: " + _diagnose(np.asarray(A), np.asarray(B), np.asarray(Q), float(residual))
        )
    return result


# Jitted internally so eager calls are cheap; under an outer jit/vmap/grad it simply inlines.
@jax.jit
def _lqr(A, B, Q, R):
    R = 0.5 * (R + R.T)
    Q = 0.5 * (Q + Q.T)
    # Cholesky doubles as the in-graph PD check on R: it is NaN unless R is PD.
    L = jnp.linalg.cholesky(R)
    RinvBt = cho_solve((L, True), B.T)  # (m, n)
    are = solve_are(A, B @ RinvBt, Q)
    S = are.X
    K = RinvBt @ S

    # In-graph validity: the only check available for traced data.
    eps = jnp.finfo(A.dtype).eps
    q_eig = jnp.linalg.eigvalsh(jax.lax.stop_gradient(Q))
    q_psd = jnp.min(q_eig) >= -1e3 * eps * jnp.maximum(1.0, jnp.max(jnp.abs(q_eig)))
    ok = are.ok & q_psd & jnp.all(jnp.isfinite(L)) & jnp.all(jnp.isfinite(K))
    poles = jnp.linalg.eigvals(jnp.where(ok, A - B @ K, 0.0))
    result = LQRResult(
        K=jnp.where(ok, K, jnp.nan),
        S=jnp.where(ok, S, jnp.nan),
        poles=jnp.where(ok, poles, complex(jnp.nan, jnp.nan)),
        ok=ok,
    )
    return result, are.residual
