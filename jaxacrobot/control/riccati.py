"""Differentiable continuous-time algebraic Riccati and Lyapunov solvers in pure JAX.

The Riccati solver handles the general ("Hamiltonian") equation

    A^T X + X A - X G X + Q = 0,        G = G^T, Q = Q^T,

with ``G`` allowed to be indefinite, so the same routine serves LQR
(``G = B R^{-1} B^T``) and H-infinity synthesis (``G = B2 B2^T - B1 B1^T / gamma^2``).
It returns the stabilizing solution (``A - G X`` Hurwitz) or a NaN-filled ``X`` with
``ok=False``; it never raises on values, so it is safe under ``jit`` and ``vmap``.

Method: symplectic power-of-two balancing of the Hamiltonian
``H = [[A, -G], [-Q, -A^T]]``, its matrix sign function by Newton's iteration with
determinant scaling (Roberts 1971, Byers 1987), the stabilizing solution from the stable
invariant subspace by least squares (QR), then Newton-Kleinman refinement steps (each a
Lyapunov solve) only when the residual is above rounding level. Gradients are implicit
(a Lyapunov solve with the closed-loop matrix), never through the iteration.

Why refinement is conditional: at rounding level a double-precision Newton step adds
Lyapunov-amplified rounding noise. Against extended-precision references, unconditional
Newton-Kleinman steps made the forward error 10-1000x worse on ill-conditioned problems
(nearly uncontrollable modes, gamma within a few percent of optimal) and gained nothing
on well-conditioned ones; the sign-function solution alone matched or beat scipy.

References:
    J. D. Roberts, "Linear model reduction and solution of the algebraic Riccati
    equation by use of the sign function", Int. J. Control 32 (1980) [report 1971].
    R. Byers, "Solving the algebraic Riccati equation with the matrix sign function",
    Linear Algebra Appl. 85 (1987).
    D. L. Kleinman, "On an iterative technique for Riccati equation computations",
    IEEE TAC 13 (1968).
    N. J. Higham, *Functions of Matrices*, SIAM 2008, ch. 5.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.scipy.linalg import lu_factor, lu_solve, solve_triangular

__all__ = ["AREResult", "care", "solve_are", "solve_lyapunov"]


class AREResult(NamedTuple):
    """Result of :func:`solve_are`.

    Attributes:
        X: (n, n) stabilizing solution, symmetric; NaN-filled when ``ok`` is False.
        ok: () bool. True when ``X`` is finite, ``A - G X`` is Hurwitz and the relative
            residual is at most ``rtol``.
        residual: () relative residual
            ``||A^T X + X A - X G X + Q||_F / (||Q||_F + 2 ||A||_F ||X||_F + ||G||_F ||X||_F^2)``
            of the solution before NaN-filling (may itself be NaN).
    """

    X: jax.Array
    ok: jax.Array
    residual: jax.Array


def _float_dtype(*xs):
    """Common real floating dtype of the inputs (default float for integer data)."""
    xs = [x if isinstance(x, jax.Array) else np.asarray(x) for x in xs]
    with jax.numpy_dtype_promotion("standard"):
        dt = jnp.result_type(*xs)
    if jnp.issubdtype(dt, jnp.complexfloating):
        raise ValueError(f"real matrices are required; got dtype {dt}")
    if not jnp.issubdtype(dt, jnp.floating):
        dt = jnp.result_type(float)  # float64 under jax_enable_x64
    return dt


def _sym(M: jax.Array) -> jax.Array:
    return 0.5 * (M + M.T)


def _hamiltonian(A, G, Q):
    """The Hamiltonian ``[[A, -G], [-Q, -A^T]]`` of the Riccati equation of (A, G, Q)."""
    return jnp.block([[A, -G], [-Q, -A.T]])


def _lyapunov_operator(A):
    """The ``n^2 x n^2`` operator of ``X -> A^T X + X A`` in row-major vec:
    ``vec(M X N) = (M kron N^T) vec(X)``, so ``A^T X -> kron(A^T, I)`` and ``X A -> kron(I, A^T)``."""
    eye = jnp.eye(A.shape[-1], dtype=A.dtype)
    return jnp.kron(A.T, eye) + jnp.kron(eye, A.T)


def solve_lyapunov(A: jax.Array, C: jax.Array) -> jax.Array:
    """Solves the continuous Lyapunov equation ``A^T X + X A + C = 0``.

    Uses the Kronecker (vectorized) form, an ``n^2 x n^2`` dense LU solve: O(n^6) work and
    O(n^4) memory, meant for the small systems of this package (fine up to n of about 30).
    The solve is linear in ``C`` and transposable, so it can be used inside JVP rules
    that are reverse-differentiated. A unique solution exists iff no two eigenvalues of
    ``A`` sum to zero; otherwise the result contains inf/NaN.

    Args:
        A: (n, n) matrix.
        C: (n, n) right-hand side (symmetric ``C`` gives symmetric ``X``).

    Returns:
        (n, n) solution ``X``.
    """
    n = A.shape[-1]
    x = jnp.linalg.solve(_lyapunov_operator(A), -C.reshape(n * n))
    return x.reshape(n, n)


def _riccati_residual(A, G, Q, X):
    return A.T @ X + X @ A - X @ G @ X + Q


def _relative_residual(A, G, Q, X):
    """||Res(X)||_F / (||Q||_F + 2 ||A||_F ||X||_F + ||G||_F ||X||_F^2), a backward error."""
    normX = jnp.linalg.norm(X)
    scale = jnp.linalg.norm(Q) + 2 * jnp.linalg.norm(A) * normX + jnp.linalg.norm(G) * normX**2
    tiny = jnp.finfo(scale.dtype).tiny
    return jnp.linalg.norm(_riccati_residual(A, G, Q, X)) / jnp.maximum(scale, tiny)


def _after(x, *deps):
    """``x``, as a value XLA can compute only once ``deps`` are: ``x - 0 |e|``, ``e`` an entry of
    each (exactly ``x``, signed zeros included; a non-finite entry counts as 0).

    jaxlib 0.10.2's batched LAPACK kernels (LU, QR, eig, eigh, ...) split a large batch
    (batch times n^3 above 2e5) over XLA's CPU intra-op thread pool and block the calling
    pool thread until the parts are done. Two such calls running at once on a 2-thread pool
    (a 2-core machine) wait for each other for ever: every thread idles in
    ``BlockingCounter::Wait`` under ``jax::ParallelBatchMap``. XLA runs independent
    operations concurrently, so under ``vmap`` two independent factorizations can hang the
    program; this data dependency runs them one after the other. (An
    ``optimization_barrier`` is no ordering for XLA's CPU runtime, which schedules by the
    buffers an operation reads.)
    """
    zero = jnp.zeros((), x.dtype)
    for dep in jax.tree_util.tree_leaves(deps):
        e = jnp.abs(jnp.real(dep.reshape(-1)[0])).astype(x.dtype)
        zero = zero + 0.0 * jnp.where(jnp.isfinite(e), e, 0.0)
    return x - zero


def _matrix_sign(H: jax.Array, tol: float, max_iter: int) -> jax.Array:
    """Sign of ``H`` by the determinant-scaled Newton iteration Z <- (mu Z + (mu Z)^{-1}) / 2."""
    N = H.shape[-1]
    eye = jnp.eye(N, dtype=H.dtype)

    def cond(state):
        k, _, err = state
        # NaN err (singular iterate) stops the loop too.
        return (k < max_iter) & (err > tol)

    def body(state):
        k, Z, _ = state
        lu, piv = lu_factor(Z)
        Zinv = lu_solve((lu, piv), eye)
        # |det Z|^(-1/N) from the LU diagonal, in logs to avoid overflow.
        mu = jnp.exp(-jnp.sum(jnp.log(jnp.abs(jnp.diagonal(lu)))) / N)
        Znew = 0.5 * (mu * Z + Zinv / mu)
        err = jnp.sum(jnp.abs(Znew - Z)) / jnp.sum(jnp.abs(Znew))
        return k + 1, Znew, err

    init = (jnp.asarray(0), H, jnp.asarray(jnp.inf, dtype=H.dtype))
    _, W, _ = lax.while_loop(cond, body, init)
    return W


def _newton_kleinman_step(A, G, Q, X):
    # Newton on the Riccati operator: (A - G X)^T D + D (A - G X) = -Res(X), X <- X + D.
    # Valid for indefinite G; the correction form keeps the residual computed directly.
    D = solve_lyapunov(A - G @ X, _riccati_residual(A, G, Q, X))
    return _sym(X + D)


def _balancing_exponents(A, G, Q, sweeps):
    """Symplectic diagonal balancing of H = [[A, -G], [-Q, -A^T]]: (n,) exponents e.

    With d = 2^e and x = diag(d) z, the scaled Hamiltonian diag(d, 1/d)^{-1} H diag(d, 1/d)
    has rows and columns of comparable norm; powers of two make the scaling exact, so it
    changes rounding only. Sweeps of simultaneous (Jacobi-style) Parlett-Reinsch updates on
    |H| with zero diagonal, then the nearest symplectic scaling, as
    ``scipy.linalg.solve_continuous_are`` does with LAPACK's gebal (Benner 2001).
    """
    n = A.shape[-1]
    N = 2 * n
    H = _hamiltonian(A, G, Q)
    M = jnp.abs(H) * (1.0 - jnp.eye(N, dtype=H.dtype))

    def sweep(_, e):
        Ms = M * jnp.exp2(e[None, :] - e[:, None])  # D^{-1} M D, D = diag(2^e)
        c = jnp.sqrt(jnp.sum(Ms**2, axis=0))
        r = jnp.sqrt(jnp.sum(Ms**2, axis=1))
        usable = (c > 0) & (r > 0) & jnp.isfinite(c) & jnp.isfinite(r)
        ratio = jnp.where(usable, r / jnp.where(usable, c, 1.0), 1.0)
        return e + jnp.round(0.5 * jnp.log2(ratio))

    e = lax.fori_loop(0, sweeps, sweep, jnp.zeros(N, dtype=H.dtype))
    return jnp.round(0.5 * (e[:n] - e[n:]))


def _sign_solution(A, G, Q, tol, max_iter, inverse=False):
    """Stabilizing X from the matrix sign of the Hamiltonian (no refinement).

    With ``inverse`` also ``(Z, rcond)``: ``Z = X^-1`` from the same invariant subspace
    (its basis ``[Z; I]``) and the reciprocal condition estimate of that least-squares
    problem (small where ``X`` is singular and ``Z`` does not exist). ``Z`` stays accurate
    where ``X`` passes through infinity, where ``X`` itself is not.
    """
    n = A.shape[-1]
    eye = jnp.eye(n, dtype=A.dtype)
    H = _hamiltonian(A, G, Q)
    W = _matrix_sign(H, tol, max_iter)
    W11, W12 = W[:n, :n], W[:n, n:]
    W21, W22 = W[n:, :n], W[n:, n:]
    # The stable invariant subspace span [I; X] is the null space of W + I.
    M = jnp.concatenate([W12, W22 + eye], axis=0)
    rhs = -jnp.concatenate([W11 + eye, W21], axis=0)
    Qm, Rm = jnp.linalg.qr(M, mode="reduced")
    X = _sym(solve_triangular(Rm, Qm.T @ rhs, lower=False))
    if not inverse:
        return X
    # the second factorization only after the first solve (_after: two at once can hang a
    # batched program)
    M2 = _after(jnp.concatenate([W11 + eye, W21], axis=0), X)
    rhs2 = -jnp.concatenate([W12, W22 + eye], axis=0)
    Q2, R2 = jnp.linalg.qr(M2, mode="reduced")
    Z = _sym(solve_triangular(R2, Q2.T @ rhs2, lower=False))
    dR = jnp.abs(jnp.diagonal(R2))
    rcond = jnp.min(dR) / jnp.maximum(jnp.max(dR), jnp.finfo(A.dtype).tiny)
    return X, Z, rcond


@functools.partial(jax.custom_jvp, nondiff_argnums=(3, 4, 5, 6, 7))
def _stabilizing_solution(A, G, Q, tol, max_iter, refine, refine_rtol, inverse=False):
    """Stabilizing X of (already balanced) data: sign function, then conditional refinement.

    With ``inverse``, ``(X, Z, rcond)`` as :func:`_sign_solution` (``Z`` and ``rcond``
    unrefined and without derivative).
    """
    out = _sign_solution(A, G, Q, tol, max_iter, inverse)
    X = out[0] if inverse else out

    # Newton-Kleinman refinement only while the residual is above rounding level (see the
    # module docstring). Under vmap the loop costs nothing when no sample needs it.
    def cond(state):
        k, _, res = state
        return (k < refine) & (res > refine_rtol)

    def body(state):
        k, X, _ = state
        X = _newton_kleinman_step(A, G, Q, X)
        return k + 1, X, _relative_residual(A, G, Q, X)

    init = (jnp.asarray(0), _after(X, *out[1:]) if inverse else X, _relative_residual(A, G, Q, X))
    _, X, _ = lax.while_loop(cond, body, init)
    return (X, out[1], out[2]) if inverse else X


@_stabilizing_solution.defjvp
def _stabilizing_solution_jvp(tol, max_iter, refine, refine_rtol, inverse, primals, tangents):
    A, G, Q = primals
    dA, dG, dQ = tangents
    out = _stabilizing_solution(A, G, Q, tol, max_iter, refine, refine_rtol, inverse)
    X = out[0] if inverse else out
    # Differentiating the Riccati equation:
    # (A - G X)^T dX + dX (A - G X) = -(dA^T X + X dA - X dG X + dQ).
    C = dA.T @ X + X @ dA - X @ dG @ X + dQ
    dX = _sym(solve_lyapunov(_after(A - G @ X, *out) if inverse else A - G @ X, C))
    if inverse:
        return out, (dX, jnp.zeros_like(out[1]), jnp.zeros_like(out[2]))
    return X, dX


def _balanced(A, G, Q, balance):
    """``(A_z, G_z, Q_z, dd)``: the data in the balanced coordinates ``x = diag(d) z``.

    ``A_z = D^-1 A D``, ``G_z = D^-1 G D^-1``, ``Q_z = D Q D`` and ``X = X_z / dd`` with
    ``dd = d d^T``. The exponents are piecewise constant in the data, so they carry no
    derivative (``stop_gradient`` is exact) and the scaling is exact in binary arithmetic.
    """
    if not balance:
        return A, G, Q, jnp.ones_like(A)
    e = lax.stop_gradient(_balancing_exponents(A, G, Q, sweeps=balance))
    d = jnp.exp2(e)
    dd = jnp.outer(d, d)
    return A * (d[None, :] / d[:, None]), G / dd, Q * dd, dd


def _subspace_backward_error(A, G, Q, X):
    """``||Res(X)||_F / (||H||_F (1 + ||X||_F)^2)``, H the Hamiltonian of (A, G, Q).

    The residual of the invariant-subspace basis ``[I; X]`` of ``H`` relative to the size
    of ``H`` and of the basis: what a backward-stable subspace computation keeps at
    rounding level. Unlike the relative residual it stays meaningful when ``X`` is at
    rounding level of zero (e.g. ``Q = 0`` with ``A`` Hurwitz, whose solution is 0), and
    it is evaluated in the balanced coordinates, where ``1`` is the natural unit of ``X``.
    """
    normH = jnp.sqrt(2 * jnp.sum(A**2) + jnp.sum(G**2) + jnp.sum(Q**2))
    scale = normH * (1 + jnp.linalg.norm(X)) ** 2
    tiny = jnp.finfo(scale.dtype).tiny
    return jnp.linalg.norm(_riccati_residual(A, G, Q, X)) / jnp.maximum(scale, tiny)


def solve_are(
    A: jax.Array,
    G: jax.Array,
    Q: jax.Array,
    *,
    tol: float | None = None,
    max_iter: int = 100,
    refine: int = 2,
    refine_rtol: float | None = None,
    balance: int = 4,
    rtol: float | None = None,
) -> AREResult:
    """Stabilizing solution of ``A^T X + X A - X G X + Q = 0``.

    ``G`` and ``Q`` are symmetrized (``(M + M^T) / 2``) first, so derivatives with respect
    to them are those of the symmetrized problem. ``G`` may be indefinite. Pure JAX: jit-,
    vmap- and grad-compatible; gradients come from the implicit function theorem (one
    Lyapunov solve with ``A - G X``), not from the iteration. Value problems (no
    stabilizing solution, Hamiltonian eigenvalues on the imaginary axis, non-finite
    data) give ``ok=False`` and a NaN-filled ``X``; nothing is raised.

    Accuracy: comparable to ``scipy.linalg.solve_continuous_are`` (about 1e-15 relative
    on well-conditioned problems, growing with the Riccati condition number; measured
    against extended-precision references on random, badly scaled, nearly uncontrollable
    and near-optimal H-infinity problems).

    Args:
        A: (n, n) state matrix.
        G: (n, n) symmetric quadratic-term matrix (e.g. ``B R^{-1} B^T``).
        Q: (n, n) symmetric constant term.
        tol: relative 1-norm change at which the sign iteration stops; default
            ``sqrt(eps)`` of the dtype (the iteration converges quadratically, so the
            next iterate would change at rounding level).
        max_iter: maximum number of sign iterations (static).
        refine: maximum number of Newton-Kleinman refinement steps (static), each one
            ``n^2 x n^2`` linear solve, taken only while the relative residual exceeds
            ``refine_rtol``.
        refine_rtol: relative residual above which refinement steps are taken; default
            ``1e3 * eps`` (rounding level).
        balance: number of symplectic balancing sweeps (static); 0 turns balancing off.
            Balancing (exact power-of-two state scaling) only affects rounding.
        rtol: largest relative residual accepted as ``ok``; default ``sqrt(eps)``.

    Returns:
        AREResult(X (n, n), ok (), residual ()).
    """
    return _solve_are_info(A, G, Q, tol=tol, max_iter=max_iter, refine=refine, refine_rtol=refine_rtol,
                           balance=balance, rtol=rtol)[0]


def _solve_are_info(A, G, Q, *, tol=None, max_iter=100, refine=2, refine_rtol=None, balance=4, rtol=None,
                    inverse=False):
    """:func:`solve_are` and the subspace backward error of its solution (balanced coordinates).

    ``ok`` False with a backward error at rounding level means the stable invariant
    subspace was found accurately but is (nearly) not the graph ``[I; X]`` of a stabilizing
    solution: ``X`` passes through infinity there (H-infinity's ``X >= 0`` fails that way).
    With eigenvalues on the imaginary axis the sign iteration does not converge and the
    backward error is large. With ``inverse`` also ``Z = X^-1`` (from the subspace, without
    derivative; accurate where ``X`` is near infinity) and the reciprocal condition
    estimate of its computation (small where ``X`` is singular).
    """
    dtype = _float_dtype(A, G, Q)
    A, G, Q = (jnp.asarray(M, dtype=dtype) for M in (A, G, Q))
    n = A.shape[-1] if A.ndim else 0
    if A.shape != (n, n) or G.shape != (n, n) or Q.shape != (n, n):
        raise ValueError(
            f"solve_are needs square A, G, Q of one size; got A {A.shape}, G {G.shape}, Q {Q.shape}"
        )
    eps = float(jnp.finfo(dtype).eps)
    tol = eps**0.5 if tol is None else float(tol)
    refine_rtol = 1e3 * eps if refine_rtol is None else float(refine_rtol)
    rtol = eps**0.5 if rtol is None else float(rtol)
    return _solve_are(A, G, Q, tol, int(max_iter), int(refine), refine_rtol, int(balance), rtol, bool(inverse))


# Jitted internally so eager calls are cheap; under an outer jit/vmap/grad it simply inlines.
@functools.partial(jax.jit, static_argnums=(3, 4, 5, 6, 7, 8, 9))
def _solve_are(A, G, Q, tol, max_iter, refine, refine_rtol, balance, rtol, inverse=False):
    G = _sym(G)
    Q = _sym(Q)
    Az, Gz, Qz, dd = _balanced(A, G, Q, balance)
    out = _stabilizing_solution(Az, Gz, Qz, tol, max_iter, refine, refine_rtol, inverse)
    Xz = out[0] if inverse else out
    X = Xz / dd

    Xs, Xzs = lax.stop_gradient(X), lax.stop_gradient(Xz)
    As, Gs, Qs = (lax.stop_gradient(M) for M in (A, G, Q))
    Azs, Gzs, Qzs = (lax.stop_gradient(M) for M in (Az, Gz, Qz))
    finite = jnp.all(jnp.isfinite(Xzs))
    Acl = jnp.where(finite, Azs - Gzs @ Xzs, 0.0)  # eig of a NaN matrix is never needed
    if inverse:  # after the factorizations of Z (_after)
        Acl = _after(Acl, *(lax.stop_gradient(v) for v in out[1:]))
    hurwitz = jnp.max(jnp.real(jnp.linalg.eigvals(Acl))) < 0
    res = _relative_residual(As, Gs, Qs, Xs)
    bres = _subspace_backward_error(Azs, Gzs, Qzs, Xzs)
    ok = finite & hurwitz & ((res <= rtol) | (bres <= rtol))
    result = AREResult(X=jnp.where(ok, X, jnp.nan), ok=ok, residual=res), jnp.where(finite, bres, jnp.inf)
    if inverse:
        Z, rcond = (lax.stop_gradient(v) for v in out[1:])
        result = result + (Z * dd, rcond)
    return result


def care(
    A: jax.Array,
    B: jax.Array,
    Q: jax.Array,
    R: jax.Array,
    **kwargs,
) -> AREResult:
    """Continuous algebraic Riccati equation ``A^T X + X A - X B R^{-1} B^T X + Q = 0``.

    Convenience wrapper: ``solve_are(A, B R^{-1} B^T, Q)`` with ``R^{-1} B^T`` from a
    linear solve. ``R`` need only be symmetric and invertible here (indefinite ``R`` gives
    an indefinite ``G``); :func:`jaxacrobot.control.lqr.lqr` checks definiteness.

    Args:
        A: (n, n) state matrix.
        B: (n, m) input matrix.
        Q: (n, n) symmetric state weight.
        R: (m, m) symmetric input weight.
        **kwargs: forwarded to :func:`solve_are`.

    Returns:
        AREResult(X (n, n), ok (), residual ()).
    """
    dtype = _float_dtype(A, B, Q, R)
    B = jnp.asarray(B, dtype=dtype)
    R = _sym(jnp.asarray(R, dtype=dtype))
    G = _sym(B @ jnp.linalg.solve(R, B.T))
    return solve_are(A, G, Q, **kwargs)
