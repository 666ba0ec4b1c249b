"""Controller order reduction by balanced truncation, with unstable modes kept exactly.

For a stable system the square-root method (Tombs & Postlethwaite 1987) balances the
controllability and observability Gramians, ``A P + P A^T + B B^T = 0`` and
``A^T Q + Q A + C^T C = 0``, and keeps the states of the ``r`` largest Hankel singular
values ``sigma_k = sqrt(lambda_k(P Q))``. The truncation error obeys the a-priori bound
``||G - G_r||_inf <= 2 sum_{k > r} sigma_k`` (Enns 1984; Glover 1984).

H-infinity central controllers of unstable plants are often unstable themselves. Their
unstable modes have no finite Gramians, so they are split off first and kept unchanged
(the usual additive decomposition, as SLICOT AB09MD does): with ``S = sign(A)`` (Newton
iteration), the spectral projectors ``(I -/+ S) / 2`` give bases of the stable and the
antistable invariant subspaces, which block-diagonalize ``A``; ``G = G_s + G_u``, the stable
part ``G_s`` (with the feedthrough) is balanced and truncated, and ``G_r = G_s,r + G_u``.
The bound then holds for ``||G - G_r||_inf = ||G_s - G_s,r||_inf`` with the Hankel singular
values of ``G_s``. Modes on the imaginary axis cannot be split and raise ``ValueError``.

Pure JAX (jit-able once the number of unstable modes is given as a static argument).

References:
    D. F. Enns, "Model reduction with balanced realizations: an error bound and a frequency
    weighted generalization", IEEE CDC 1984.
    K. Glover, "All optimal Hankel-norm approximations of linear multivariable systems and
    their L-infinity error bounds", Int. J. Control 39 (1984).
    M. S. Tombs, I. Postlethwaite, "Truncated balanced realization of a stable non-minimal
    state-space system", Int. J. Control 46 (1987).
    A. Varga, "Balancing related methods for minimal realization of periodic systems" /
    SLICOT AB09MD documentation (stable/unstable splitting).
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxacrobot._types import Array
from jaxacrobot.control.riccati import _float_dtype, _matrix_sign, solve_lyapunov

__all__ = ["ReductionResult", "reduce", "balanced_truncation", "split_unstable", "hankel_singular_values"]


class ReductionResult(NamedTuple):
    """Result of :func:`reduce`.

    Attributes:
        controller: ``(Ar, Br, Cr, Dr)`` reduced system of the requested order; states are
            the kept balanced states of the stable part, then the unstable modes.
        hsv: (n - n_unstable,) Hankel singular values of the stable part, decreasing.
        bound: () a-priori bound ``2 sum(discarded hsv)`` on ``||G - G_r||_inf``.
        n_unstable: number of unstable modes kept exactly (static int).
    """

    controller: tuple
    hsv: Array
    bound: Array
    n_unstable: int


def _sqrt_psd(M):
    """Factor ``L`` with ``M = L L^T`` for symmetric PSD ``M`` (eigh; tiny negative eigenvalues clipped)."""
    ev, V = jnp.linalg.eigh(0.5 * (M + M.T))
    return V * jnp.sqrt(jnp.maximum(ev, 0.0))[None, :]


def hankel_singular_values(sys) -> Array:
    """Hankel singular values of a stable ``(A, B, C, D)``, decreasing.

    Returns:
        (n,) ``sqrt(eig(P Q))``.
    """
    A, B, C, _ = (jnp.asarray(M) for M in sys)
    Lc = _sqrt_psd(solve_lyapunov(A.T, B @ B.T))
    Lo = _sqrt_psd(solve_lyapunov(A, C.T @ C))
    return jnp.linalg.svd(Lo.T @ Lc, compute_uv=False)


def balanced_truncation(sys, order: int):
    """Square-root balanced truncation of a stable system.

    Args:
        sys: ``(A, B, C, D)``, ``A`` Hurwitz (not checked here; see :func:`reduce`).
        order: kept order ``r``, ``0 <= r <= n`` (static).

    Returns:
        ``((Ar, Br, Cr, Dr), hsv (n,), bound ())``.
    """
    A, B, C, D = (jnp.asarray(M) for M in sys)
    n = A.shape[0]
    if not 0 <= order <= n:
        raise ValueError(f"balanced_truncation: order must be in [0, {n}], got {order}")
    Lc = _sqrt_psd(solve_lyapunov(A.T, B @ B.T))  # P = Lc Lc^T
    Lo = _sqrt_psd(solve_lyapunov(A, C.T @ C))  # Q = Lo Lo^T
    U, s, Vt = jnp.linalg.svd(Lo.T @ Lc)
    r = order
    sr = s[:r]
    inv_sqrt = 1.0 / jnp.sqrt(sr)
    Tr = (Lc @ Vt[:r].T) * inv_sqrt[None, :]  # (n, r)
    Tl = (U[:, :r].T @ Lo.T) * inv_sqrt[:, None]  # (r, n), Tl Tr = I_r
    red = (Tl @ A @ Tr, Tl @ B, C @ Tr, D)
    return red, s, 2.0 * jnp.sum(s[r:])


def split_unstable(sys, n_unstable: int):
    """Additive split ``G = G_s + G_u`` into stable and antistable parts.

    Args:
        sys: ``(A, B, C, D)`` with no eigenvalues on the imaginary axis.
        n_unstable: number of eigenvalues with positive real part (static).

    Returns:
        ``(G_s, G_u)``: ``G_s`` keeps ``D``, ``G_u`` has zero feedthrough.
    """
    A, B, C, D = (jnp.asarray(M) for M in sys)
    n = A.shape[0]
    k = n_unstable
    if k == 0:
        z = jnp.zeros
        return (A, B, C, D), (z((0, 0), A.dtype), z((0, B.shape[1]), A.dtype), z((C.shape[0], 0), A.dtype), jnp.zeros_like(D))
    eps = float(jnp.finfo(A.dtype).eps)
    S = _matrix_sign(A, eps**0.5, 100)
    eye = jnp.eye(n, dtype=A.dtype)
    Uu = jnp.linalg.svd(0.5 * (eye + S))[0][:, :k]  # range of the antistable projector
    Us = jnp.linalg.svd(0.5 * (eye - S))[0][:, : n - k]  # range of the stable projector
    T = jnp.concatenate([Us, Uu], axis=1)
    Ti = jnp.linalg.inv(T)
    At, Bt, Ct = Ti @ A @ T, Ti @ B, C @ T  # block diagonal up to rounding
    ns = n - k
    Gs = (At[:ns, :ns], Bt[:ns], Ct[:, :ns], D)
    Gu = (At[ns:, ns:], Bt[ns:], Ct[:, ns:], jnp.zeros_like(D))
    return Gs, Gu


def _count_unstable(A: np.ndarray) -> int:
    ev = np.linalg.eigvals(A)
    scale = max(1.0, float(np.max(np.abs(ev)))) if ev.size else 1.0
    on_axis = np.abs(ev.real) <= 1e-9 * scale
    if np.any(on_axis):
        raise ValueError(
            f"reduce: the system has eigenvalue(s) {ev[on_axis]} on the imaginary axis; "
            "balanced truncation needs them strictly stable or strictly unstable"
        )
    return int(np.sum(ev.real > 0))


def reduce(controller, order: int, *, n_unstable: int | None = None) -> ReductionResult:
    """Balanced truncation of a controller to ``order`` states, unstable modes kept.

    Args:
        controller: ``(Ak, Bk, Ck, Dk)`` or a ``control.StateSpace``.
        order: states of the reduced controller (static), at least the number of unstable
            modes.
        n_unstable: number of unstable modes (static). Counted from the eigenvalues when
            omitted, which needs concrete data (pass it under ``jit``).

    Returns:
        :class:`ReductionResult`.

    Raises:
        ValueError: eigenvalues on the imaginary axis (concrete data), ``order`` out of
            range, or ``order`` smaller than the number of unstable modes.
    """
    if hasattr(controller, "A"):
        controller = (controller.A, controller.B, controller.C, controller.D)
    dtype = _float_dtype(*controller)
    A, B, C, D = (jnp.atleast_2d(jnp.asarray(M, dtype=dtype)) for M in controller)
    n = A.shape[0]
    if n_unstable is None:
        if isinstance(A, jax.core.Tracer):
            raise ValueError("reduce: pass n_unstable (static) when the controller is traced")
        n_unstable = _count_unstable(np.asarray(A))
    if not 0 <= order <= n:
        raise ValueError(f"reduce: order must be in [0, {n}], got {order}")
    if order < n_unstable:
        raise ValueError(
            f"reduce: the controller has {n_unstable} unstable modes, which are kept exactly; "
            f"order must be >= {n_unstable}, got {order}"
        )
    Gs, Gu = split_unstable((A, B, C, D), n_unstable)
    (As, Bs, Cs, Ds), hsv, bound = balanced_truncation(Gs, order - n_unstable)
    Au, Bu, Cu, _ = Gu
    from jax.scipy.linalg import block_diag

    red = (block_diag(As, Au), jnp.concatenate([Bs, Bu], axis=0), jnp.concatenate([Cs, Cu], axis=1), Ds)
    return ReductionResult(controller=red, hsv=hsv, bound=bound, n_unstable=n_unstable)
