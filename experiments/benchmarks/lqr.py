"""Benchmark: batched, jitted JAX LQR vs a Python loop over scipy's CARE solver.

1000 seeded random 4-state, single-input, controllable systems (A = N(0, 1)/2, B = N(0, 1),
Q = I, R = 1). Times ``jax.jit(jax.vmap(lqr))`` cold (first call, compile included) and
warm (median of repetitions), and the scipy loop (``solve_continuous_are`` + ``K = R^{-1}
B^T S``) on the same systems in the same run, and reports the largest relative difference
in K. Prints one JSON line.

Run from the repository root: ``python experiments/benchmarks/lqr.py``.
"""

import os

# Small-matrix LAPACK calls are fastest single-threaded, and OpenBLAS's own thread pool
# fights XLA's for the cores (we measured a 10x slowdown of the scipy loop in a process
# that had run JAX). One BLAS thread for both sides; must be set before numpy loads.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import statistics  # noqa: E402
import time  # noqa: E402

import jax  # noqa: E402
import numpy as np  # noqa: E402
import scipy.linalg as sla  # noqa: E402

from jaxacrobot.control.lqr import lqr  # noqa: E402

from _record import record  # noqa: E402

SYSTEMS = 1000
N_STATES = 4
REPEATS = 5
SEED = 0


def random_systems(rng, count, n):
    """Controllable (A, B) pairs: A (count, n, n), B (count, n, 1)."""
    A = np.empty((count, n, n))
    B = np.empty((count, n, 1))
    i = 0
    while i < count:
        a = rng.normal(size=(n, n)) / np.sqrt(n)
        b = rng.normal(size=(n, 1))
        ctrb = np.hstack([np.linalg.matrix_power(a, k) @ b for k in range(n)])
        if np.linalg.matrix_rank(ctrb) == n:
            A[i], B[i] = a, b
            i += 1
    return A, B


def scipy_loop(A, B, Q, R):
    K = np.empty((A.shape[0], R.shape[0], A.shape[1]))
    for i in range(A.shape[0]):
        S = sla.solve_continuous_are(A[i], B[i], Q, R)
        K[i] = np.linalg.solve(R, B[i].T @ S)
    return K


def main():
    jax.config.update("jax_enable_x64", True)
    rng = np.random.default_rng(SEED)
    A, B = random_systems(rng, SYSTEMS, N_STATES)
    Q = np.eye(N_STATES)
    R = np.eye(1)
    Qb = np.broadcast_to(Q, A.shape).copy()
    Rb = np.broadcast_to(R, (SYSTEMS, 1, 1)).copy()
    args = [jax.device_put(x) for x in (A, B, Qb, Rb)]

    batched = jax.jit(jax.vmap(lqr))
    t0 = time.perf_counter()
    res = jax.block_until_ready(batched(*args))
    cold = time.perf_counter() - t0

    warm_times = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        res = jax.block_until_ready(batched(*args))
        warm_times.append(time.perf_counter() - t0)
    warm = statistics.median(warm_times)

    scipy_times = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        K_ref = scipy_loop(A, B, Q, R)
        scipy_times.append(time.perf_counter() - t0)
    scipy_s = statistics.median(scipy_times)

    K = np.asarray(res.K)
    rel = np.linalg.norm(K - K_ref, axis=(1, 2)) / np.linalg.norm(K_ref, axis=(1, 2))
    record(
        "lqr",
            {
                "benchmark": "lqr",
                "systems": SYSTEMS,
                "n": N_STATES,
                "m": 1,
                "repeats": REPEATS,
                "jax_cold_s": round(cold, 4),
                "jax_warm_s": round(warm, 5),
                "scipy_loop_s": round(scipy_s, 4),
                "ratio": round(scipy_s / warm, 2),
                "max_rel_err_K": float(rel.max()),
                "median_rel_err_K": float(np.median(rel)),
                "all_ok": bool(np.all(np.asarray(res.ok))),
                "devices": len(jax.devices()),
                "backend": jax.default_backend(),
                "openblas_threads": os.environ.get("OPENBLAS_NUM_THREADS"),
            },
    )


if __name__ == "__main__":
    main()
