"""Basin volume of Spong's Acrobot (Spong's LQR) in the 4-D box of experiments/configs/volume_spong.toml.

* ``jax``: :func:`jaxacrobot.roa.volume` of ``--samples`` initial states (16 scrambled Sobol'
  replicates, streamed in rounds of ``--batch``, the certificate's early retirement, every
  core a host device, the CLI's compiler options), timed warm (its programs compiled by a
  first estimate of one round) and cold (that first estimate); the estimate, its 95 %
  interval, and the interval's width against the number of samples.
* ``numpy``: the vectorized-numpy RK4 sweep of Spong's closed form (``roa_speed.py``, full
  horizon, no early retirement) on the first ``--numpy-samples`` of the same samples, in the
  same run; its samples per second, and the outcomes it shares with the sweep.

Goal: 1e5 samples within 60 s on this 2-core CPU. Prints one JSON line (recorded in
experiments/results/benchmarks/volume.json). Run from the repository root:

    python experiments/benchmarks/volume.py [--samples 100000] [--numpy-samples 2000]
"""

import argparse
import math
import os
import platform
import sys
import time
from pathlib import Path

from _record import record

from jaxacrobot import xla

ROOT = Path(__file__).resolve().parents[2]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=100_000, help="samples in all (a multiple of 16)")
    ap.add_argument("--batch", type=int, default=65536, help="runs per sweep")
    ap.add_argument("--numpy-samples", type=int, default=2000, help="samples the numpy baseline runs")
    args = ap.parse_args()
    samples = args.samples // 16 * 16
    xla.configure(host_devices=xla.cpu_cores())
    import jax
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    from roa_speed import SPONG_K, numpy_spong_sweep

    from jaxacrobot.drivers.roa import reference, setup
    from jaxacrobot.drivers.volume import VolumeSpec
    from jaxacrobot.roa.volume import box_bounds, round_size, rqmc_fraction, volume
    from jaxacrobot.spec import load_toml
    from jaxacrobot.sim.integrate import whole_steps

    spec = load_toml(VolumeSpec, ROOT / "experiments" / "configs" / "volume_spong.toml")
    s = setup(spec)
    ref = reference(spec, s)
    opts = spec.volume
    kw = dict(dt=spec.sim.dt, criteria=spec.criteria, replicates=16, seed=opts.seed, certificate=ref.certificate,
              q1_star=ref.q1_star, batch=args.batch)
    t0 = time.perf_counter()  # one round first: it compiles the rounds' program
    volume(s.plant, s.controller, s.x_eq, opts.box, samples=round_size(samples, 16, args.batch), **kw)
    cold = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = volume(s.plant, s.controller, s.x_eq, opts.box, samples=samples, **kw)
    warm = time.perf_counter() - t0
    est = res.estimate

    # the numpy baseline on the first samples of the same replicates (the sequences' first points)
    idx, lo, hi = box_bounds(opts.box, s.plant.state_names)
    pts = []
    rqmc_fraction(lambda p: pts.append(p) or np.zeros(len(p), bool), lo, hi, samples=samples, replicates=16,
                  seed=opts.seed, batch=args.batch)
    first = np.concatenate(pts)[:args.numpy_samples]
    x0 = np.tile(s.x_eq, (len(first), 1))
    x0[:, idx] += first
    steps = whole_steps(spec.criteria.horizon_s, spec.sim.dt)
    t0 = time.perf_counter()
    conv_np = numpy_spong_sweep(x0, np.asarray(SPONG_K), spec.sim.dt, steps, math.radians(spec.criteria.tolerance_deg),
                                math.radians(spec.criteria.limit_deg))
    numpy_s = time.perf_counter() - t0
    from jaxacrobot.roa import sweep

    conv_jax = sweep(s.plant, s.controller, x0, dt=spec.sim.dt, criteria=spec.criteria,
                     certificate=ref.certificate).converged
    rate_jax, rate_np = samples / warm, len(first) / numpy_s
    record("volume", {
        "benchmark": "volume",
        "config": "experiments/configs/volume_spong.toml",
        "samples": samples,
        "replicates": 16,
        "fraction": round(est.fraction, 6),
        "ci95": [round(v, 6) for v in est.ci95],
        "ci_width_vs_samples": [[int(h[0]), round(h[3] - h[2], 6)] for h in est.history],
        "warm_s": round(warm, 2),
        "cold_first_round_s": round(cold, 2),
        "samples_per_s": round(rate_jax, 1),
        "certified_early": res.certified_early,
        "rounds": res.rounds,
        "numpy_samples": len(first),
        "numpy_s": round(numpy_s, 2),
        "numpy_samples_per_s": round(rate_np, 2),
        "speedup_vs_numpy": round(rate_jax / rate_np, 1),
        "numpy_agreement": int((conv_np == conv_jax).sum()),
        "target_s_for_1e5": 60.0,
        "time_for_1e5_s": round(1e5 / rate_jax, 1),
        "target_met": bool(1e5 / rate_jax <= 60.0),
        "devices": len(jax.devices()),
        "cpu_count": os.cpu_count(),
        "machine": platform.machine(),
    })


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    main()
