"""ROA sweep speed: the 10-degree Spong map (paper Fig. 2, top) against a
straightforward vectorized-numpy RK4 sweep of the same grid at the same step,
measured in the same run; then a 2-degree grid to show how the cost grows.

Prints one JSON line. Run from the repository root:

    python experiments/benchmarks/roa_speed.py [--no-fine] [--devices N] [--default-xla]

Like the ``jaxacrobot`` CLI, it applies :mod:`jaxacrobot.xla` before JAX starts (the
CPU compiler options, one host device per core unless ``XLA_FLAGS`` sets a count);
``--default-xla`` leaves XLA's defaults. The JSON line also reports the warm map
under XLA's defaults, measured in a subprocess of the same run (``default_xla_warm_s``).
"""

import argparse
import hashlib
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time

import jax
import numpy as np

from _record import record

SPONG_K = np.array([-242.52, -96.33, -104.59, -49.05])


def numpy_spong_sweep(x0s, K, dt, steps, tol, lim):
    """Vectorized numpy RK4 over every initial condition for the full horizon.

    The dynamics are Spong's published closed form (d11, d12, d22, h1, h2, phi1,
    phi2), written independently of jaxacrobot.model; the criteria are the same.
    """
    m1 = m2 = 1.0
    l1, lc1, lc2, I1, I2, g = 1.0, 0.5, 1.0, 0.083, 0.33, 9.8
    x_eq = np.array([math.pi / 2, 0.0, 0.0, 0.0])

    def f(x):
        q1, q2, w1, w2 = x
        tau = -(K @ (x - x_eq[:, None]))
        c2, s2 = np.cos(q2), np.sin(q2)
        d11 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * c2) + I1 + I2
        d12 = m2 * (lc2**2 + l1 * lc2 * c2) + I2
        d22 = m2 * lc2**2 + I2
        h1 = -m2 * l1 * lc2 * s2 * w2**2 - 2 * m2 * l1 * lc2 * s2 * w2 * w1
        h2 = m2 * l1 * lc2 * s2 * w1**2
        phi2 = m2 * lc2 * g * np.cos(q1 + q2)
        phi1 = (m1 * lc1 + m2 * l1) * g * np.cos(q1) + phi2
        r1, r2 = -h1 - phi1, tau - h2 - phi2
        det = d11 * d22 - d12 * d12
        return np.stack([w1, w2, (d22 * r1 - d12 * r2) / det, (d11 * r2 - d12 * r1) / det])

    x = x0s.T.copy()
    out = np.zeros(x.shape[1], dtype=bool)
    with np.errstate(all="ignore"):
        for _ in range(steps):
            k1 = f(x)
            k2 = f(x + 0.5 * dt * k1)
            k3 = f(x + 0.5 * dt * k2)
            k4 = f(x + dt * k3)
            x = x + (dt / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
            out |= ~(np.abs(x[0] - x_eq[0]) <= lim)
        converged = ~out & np.all(np.isfinite(x), axis=0) & (np.abs(x[0] - x_eq[0]) <= tol)
    return converged


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-fine", action="store_true", help="skip the 2-degree grid")
    ap.add_argument("--devices", type=int, default=0, help="devices to shard over (0 = all)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--default-xla", action="store_true", help="leave XLA's default compiler options")
    ap.add_argument("--no-numpy", action="store_true", help="skip the numpy baseline and the default-XLA run")
    args = ap.parse_args()
    if not args.default_xla:
        from jaxacrobot import xla

        xla.configure(host_devices=xla.cpu_cores())
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from jaxacrobot import model
    from jaxacrobot.control.controllers import StateFeedback
    from jaxacrobot.roa import DEFAULT_DT, Criteria, GridSpec, certify, compile_ahead, make_grid, sweep

    dt = DEFAULT_DT
    crit = Criteria()
    p = model.spong()
    x_eq, u_eq = model.upright(p)
    devices = args.devices or None

    def one_map(spec):
        t0 = time.perf_counter()
        c = StateFeedback(jnp.asarray(SPONG_K), x_eq, u_eq)
        x0 = make_grid(np.asarray(x_eq), spec).x0
        # as `jaxacrobot roa` does: the sweep compiles while the certificate is found
        compile_ahead(model.TorquePlant(p), c, x0, dt=dt, criteria=crit, devices=devices)
        cert = certify(model.TorquePlant(p), c, x_eq, dt=dt, tolerance_deg=crit.tolerance_deg)
        res = sweep(model.TorquePlant(p), c, x0, dt=dt, criteria=crit, certificate=cert, devices=devices)
        return time.perf_counter() - t0, res

    coarse = GridSpec((-180, 180, 10), (-180, 180, 10))
    cold_s, res = one_map(coarse)
    warm = [one_map(coarse)[0] for _ in range(args.repeats)]
    warm_s = statistics.median(warm)
    ic_steps = float(np.sum(np.round(res.decided_s / dt)))

    out = {
        "benchmark": "roa_speed",
        "map": "fig2_spong_lqr 10deg (37x37)",
        "dt": dt,
        "horizon_s": crit.horizon_s,
        "cold_s": round(cold_s, 4),
        "warm_s": round(warm_s, 4),
        "warm_runs_s": [round(w, 4) for w in warm],
        "ic_steps": ic_steps,
        "ic_steps_per_s": round(ic_steps / warm_s),
        "count": res.count,
        "devices": res.devices,
        "map_sha1": hashlib.sha1(np.asarray(res.converged).tobytes()).hexdigest()[:12],
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }
    if not args.no_numpy:
        steps = int(round(crit.horizon_s / dt))
        x0s = make_grid(np.asarray(x_eq), coarse).x0
        t0 = time.perf_counter()
        conv_np = numpy_spong_sweep(x0s, SPONG_K, dt, steps, math.radians(crit.tolerance_deg),
                                    math.radians(crit.limit_deg))
        numpy_s = time.perf_counter() - t0
        out.update({
            "numpy_s": round(numpy_s, 3),
            "numpy_ic_steps_per_s": round(x0s.shape[0] * steps / numpy_s),
            "numpy_count": int(conv_np.sum()),
            "maps_identical": bool(np.array_equal(conv_np, res.converged)),
            "ratio": round(numpy_s / warm_s, 2),
        })
        if not args.default_xla:
            # the same map under XLA's default options (same devices), in a fresh process
            env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={len(jax.devices())}")
            cmd = [sys.executable, __file__, "--default-xla", "--no-fine", "--no-numpy", "--repeats", str(args.repeats),
                   "--devices", str(res.devices)]
            done = subprocess.run(cmd, env=env, capture_output=True, text=True)
            if done.returncode != 0:
                raise SystemExit(f"the default-XLA run failed:\n{done.stderr[-2000:]}")
            base = json.loads(done.stdout.strip().splitlines()[-1])
            out.update({"default_xla_cold_s": base["cold_s"], "default_xla_warm_s": base["warm_s"],
                        "default_xla_map_identical": base["map_sha1"] == out["map_sha1"],
                        "default_xla_speedup": round(base["warm_s"] / warm_s, 2)})
    if not args.no_fine:
        fine = GridSpec((-180, 180, 2), (-180, 180, 2))
        one_map(fine)  # compile for this size
        fine_s, res_f = one_map(fine)
        out.update({
            "fine_grid": "2deg (181x181)",
            "fine_warm_s": round(fine_s, 3),
            "fine_count": res_f.count,
            "fine_total": int(res_f.converged.size),
            "fine_ic_steps_per_s": round(float(np.sum(np.round(res_f.decided_s / dt))) / fine_s),
        })
    out.update({
        # a persistent compilation cache would make cold_s a cache load, not a compile
        "compilation_cache": os.environ.get("JAX_COMPILATION_CACHE_DIR") or jax.config.jax_compilation_cache_dir,
        "backend": jax.default_backend(),
        "device_kind": jax.devices()[0].device_kind,
        "cpu_count": os.cpu_count(),
        "machine": platform.machine(),
        "jax": jax.__version__,
    })
    record("roa_speed", out)


if __name__ == "__main__":
    main()
