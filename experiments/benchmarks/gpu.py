"""The sweep on whatever accelerator JAX finds: one JSON line for a lent device (gpu.sh runs it).

On the default backend (a GPU when one is present), float64 throughout:

* the lock-step width (``slots``) and the steps per chunk chosen by measurement: the fine map's
  warm sweep at every candidate, the fastest kept, every map compared with the first width's;
* the 10-degree and fine (default 2-degree) Spong maps of Fig. 2 at the chosen width: counts,
  warm seconds (median of ``--repeats``), initial-condition steps per second (every run's steps
  up to its decision, over the sweep's time), cold seconds of the first map;
* a basin-volume estimate of ``--volume-samples`` samples of experiments/configs/volume_spong.toml
  (16 scrambled Sobol' replicates, rounds of ``--batch``), warm.

``--dry-run`` runs every part at toy sizes (a 30-degree map for both, 2 widths, 1024 volume
samples, one repeat) on whatever backend is there, CPU included: the CI's check that the
prepared command works. Each map also runs in float32 (``sweep(..., precision="float32")``,
without early retirement, which is proven for float64 only): its count, the cells that differ
from the float64 map, and both precisions' full-horizon speeds. Not built yet (the JSON line
says so): native ``sin``/``cos`` against the polynomial on the GPU. Goal on one H100: 1e9
initial-condition steps per second in float64.

    bash experiments/benchmarks/gpu.sh [--dry-run]
"""

import argparse
import hashlib
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dry-run", action="store_true", help="toy sizes: check that every part runs")
    ap.add_argument("--fine-deg", type=float, default=2.0, help="step of the fine map (deg)")
    ap.add_argument("--slots", default="64,256,1024,4096,16384", help="lock-step widths to measure")
    ap.add_argument("--chunks", default="25,50,100,200", help="steps per chunk to measure (at the chosen width)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--volume-samples", type=int, default=1_000_000)
    ap.add_argument("--batch", type=int, default=262144, help="runs per sweep of the volume estimate")
    args = ap.parse_args()
    if args.dry_run:
        args.fine_deg, args.slots, args.repeats, args.volume_samples, args.batch = 30.0, "16,64", 1, 1024, 512
        args.chunks = "50,100"
    from jaxacrobot import xla

    xla.configure(host_devices=xla.cpu_cores())  # CPU only: the options and one device per core
    import jax
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    from jaxacrobot import model
    from jaxacrobot.control.controllers import StateFeedback
    from jaxacrobot.drivers.roa import reference, setup
    from jaxacrobot.drivers.volume import VolumeSpec
    from jaxacrobot.roa import DEFAULT_DT, Criteria, GridSpec, certify, make_grid, sweep
    from jaxacrobot.roa.volume import round_size, volume
    from jaxacrobot.spec import load_toml

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _record import record
    from roa_speed import SPONG_K

    dt, crit = DEFAULT_DT, Criteria()
    p = model.spong()
    x_eq, u_eq = model.upright(p)
    plant = model.TorquePlant(p)
    ctrl = StateFeedback(np.asarray(SPONG_K), x_eq, u_eq)
    t0 = time.perf_counter()
    cert = certify(plant, ctrl, x_eq, dt=dt, tolerance_deg=crit.tolerance_deg)
    cert_s = time.perf_counter() - t0

    def grid(step):
        return make_grid(np.asarray(x_eq), GridSpec((-180, 180, step), (-180, 180, step))).x0

    def timed(x0, slots, repeats, chunk=50, **kw):
        """(the sweep's result, median warm seconds); ``kw``: sweep's, the certificate by default."""
        kw = {"certificate": cert, **kw}
        run = lambda: sweep(plant, ctrl, x0, dt=dt, criteria=crit, slots=slots, chunk=chunk, **kw)
        res = run()  # compiles
        runs = []
        for _ in range(repeats):
            t = time.perf_counter()
            res = run()
            runs.append(time.perf_counter() - t)
        return res, statistics.median(runs)

    coarse_step = 30.0 if args.dry_run else 10.0
    fine = grid(args.fine_deg)
    widths = [int(w) for w in args.slots.split(",")]
    by_width, ref = {}, None
    for w in widths:
        res, s = timed(fine, w, args.repeats)
        ref = res.converged if ref is None else ref
        by_width[w] = {"warm_s": round(s, 4), "count": res.count,
                       "cells_differing_from_first": int((res.converged != ref).sum())}
    best = min(widths, key=lambda w: by_width[w]["warm_s"])
    by_chunk = {}
    for c in [int(c) for c in args.chunks.split(",")]:
        res, s_ = timed(fine, best, args.repeats, chunk=c)
        by_chunk[c] = {"warm_s": round(s_, 4), "count": res.count,
                       "cells_differing_from_first": int((res.converged != ref).sum())}
    chunk = min(by_chunk, key=lambda c: by_chunk[c]["warm_s"])

    def map_line(step):
        x0 = grid(step)
        t = time.perf_counter()
        res = sweep(plant, ctrl, x0, dt=dt, criteria=crit, certificate=cert, slots=best, chunk=chunk)
        first = time.perf_counter() - t
        res, warm = timed(x0, best, args.repeats, chunk)
        steps = ic_steps(res)
        return {"step_deg": step, "points": int(x0.shape[0]), "count": res.count, "first_s": round(first, 4),
                "warm_s": round(warm, 4), "ic_steps": steps, "ic_steps_per_s": round(steps / warm),
                "map_sha1": hashlib.sha1(np.asarray(res.converged).tobytes()).hexdigest()[:12],
                "float32": single(x0, res)}

    def single(x0, ref_res):
        """The float32 sweep of the map (no early retirement: it is proven for float64) against
        the float64 one: count, cells that differ, warm speeds of both without retirement."""
        r32, w32 = timed(x0, best, args.repeats, chunk, certificate=None, precision="float32")
        r64, w64 = timed(x0, best, args.repeats, chunk, certificate=None)
        return {"count": r32.count, "cells_differing_from_float64": int((r32.converged != ref_res.converged).sum()),
                "full_horizon_warm_s": round(w32, 4), "full_horizon_ic_steps_per_s": round(ic_steps(r32) / w32),
                "float64_full_horizon_warm_s": round(w64, 4),
                "float64_full_horizon_ic_steps_per_s": round(ic_steps(r64) / w64)}

    def ic_steps(res):
        """Every run's steps up to its decision."""
        return float(np.sum(np.round(res.decided_s / dt)))

    maps = {"coarse": map_line(coarse_step), "fine": map_line(args.fine_deg)}

    spec = load_toml(VolumeSpec, ROOT / "experiments" / "configs" / "volume_spong.toml")
    s = setup(spec)
    vref = reference(spec, s)
    kw = dict(dt=spec.sim.dt, criteria=spec.criteria, replicates=16, seed=spec.volume.seed,
              certificate=vref.certificate, q1_star=vref.q1_star, batch=args.batch)
    n = args.volume_samples // 16 * 16
    volume(s.plant, s.controller, s.x_eq, spec.volume.box, samples=round_size(n, 16, args.batch), **kw)  # compiles
    t = time.perf_counter()
    vol = volume(s.plant, s.controller, s.x_eq, spec.volume.box, samples=n, **kw)
    vol_s = time.perf_counter() - t
    dev = jax.devices()[0]
    fine_rate = maps["fine"]["ic_steps_per_s"]
    record("gpu_dry_run" if args.dry_run else "gpu", {
        "benchmark": "gpu",
        "dry_run": args.dry_run,
        "backend": jax.default_backend(),
        "device": getattr(dev, "device_kind", str(dev)),
        "devices": len(jax.devices()),
        "dtype": "float64",
        "certificate_s": round(cert_s, 2),
        "slots_measured": by_width,
        "slots_chosen": best,
        "chunks_measured": by_chunk,
        "chunk_chosen": chunk,
        "maps": maps,
        "volume": {"samples": n, "fraction": round(vol.estimate.fraction, 6),
                   "ci95": [round(v, 6) for v in vol.estimate.ci95], "warm_s": round(vol_s, 2),
                   "samples_per_s": round(n / vol_s, 1)},
        "goal_ic_steps_per_s": 1e9,
        "goal_met": bool(fine_rate >= 1e9),
        "not_built": ["native sin/cos against the polynomial on the GPU"],
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "horizon_s": crit.horizon_s,
        "dt": dt,
    })


if __name__ == "__main__":
    main()
