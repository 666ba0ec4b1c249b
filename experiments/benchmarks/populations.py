"""Populations in one sweep: the exact counts of 64 designs in one call against 64 calls.

The designs are feasible random candidates of a tuning config (uniform in its variables'
box, seeded, drawn until 64 meet the constraint), counted exactly on its training grid with
the paper's criteria at the default step:

* ``one_call``: :func:`jaxacrobot.tune.exact_counts` on all 64 at once (one vmapped
  synthesis, one certificate per design, one sharded sweep of the 64 x N runs), cold: its
  first call compiles;
* ``calls``: the tuning driver's path, one design at a time (synthesis, certificate and
  :func:`jaxacrobot.tune.exact_count`'s sweep), cold as well, as a tuner that counts its
  candidates one by one runs them.

Both run in fresh subprocesses of this run (so each pays its own compilation) and must give
the same 64 counts. Like ``jaxacrobot tune``, the processes start without the sweep's CPU
compiler options (``--xla-options`` sets them) and with one host device per core.

Prints one JSON line. Run from the repository root:

    python experiments/benchmarks/populations.py [--config experiments/configs/tune_lqr_spong.toml] [--designs 64]
"""

import argparse
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

from _record import record

from jaxacrobot import xla

ROOT = Path(__file__).resolve().parents[2]

_CHILD = r"""
import json, sys, time
t_start = time.perf_counter()
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
from jaxacrobot.drivers.tune import TuneSpec, build_problem, _Cache, _count, _Designs
from jaxacrobot.spec import load_toml
from jaxacrobot.tune import exact_counts
from jaxacrobot.tune.verify import realize_batch

config, mode, n, seed = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
spec = load_toml(TuneSpec, config)
problem = build_problem(spec)
box = np.asarray(problem.parametrization.bounds())
rng = np.random.default_rng(seed)
gmax = spec.constraint.gain_norm_max
thetas, draws = [], 0
while len(thetas) < n:  # feasible draws (an LQR solve each; not timed)
    th = rng.uniform(box[:, 0], box[:, 1], size=(4 * n, len(box)))
    draws += len(th)
    _, _, ok, norm, *_ = realize_batch(problem, th)
    keep = np.asarray(ok) & (True if gmax is None else np.asarray(norm) <= gmax)
    thetas += list(th[keep])
thetas = np.asarray(thetas[:n])
devices = spec.sim.devices or None
t0 = time.perf_counter()
if mode == "one_call":
    res = exact_counts(problem, thetas, spec.grid, spec.criteria, spec.sim.dt,
                       early_retirement=spec.sim.early_retirement, devices=devices)
    counts = [int(c) for c in res.count]
    first_s = None
else:
    designs, cache = _Designs(spec, problem), _Cache(None)
    counts, times = [], []
    for i, th in enumerate(thetas):
        t1 = time.perf_counter()
        counts.append(_count(cache, spec, str(i), designs.of_theta(tuple(th)), spec.grid)["count"])
        times.append(time.perf_counter() - t1)
    first_s = round(times[0], 3)
wall = time.perf_counter() - t0
print(json.dumps({"mode": mode, "wall_s": round(wall, 3), "first_s": first_s, "counts": counts,
                  "devices": len(jax.devices()) if devices is None else devices, "draws": draws,
                  "initial_conditions": int(problem.x0s.shape[0])}))
"""


def _child(config: str, mode: str, designs: int, seed: int, devices: int, options: bool) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    env["XLA_FLAGS"] = xla.merged_flags(env.get("XLA_FLAGS", ""), host_devices=devices, options=options)
    out = subprocess.run([sys.executable, "-c", _CHILD, config, mode, str(designs), str(seed)], env=env, cwd=ROOT,
                         capture_output=True, text=True)
    if out.returncode:
        raise SystemExit(f"{mode}: the child failed:\n{out.stderr[-4000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="experiments/configs/tune_lqr_spong.toml",
                    help="tuning config whose candidates are counted (default: Spong's LQR weights)")
    ap.add_argument("--designs", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--devices", type=int, default=xla.cpu_cores(), help="host devices (default: one per core)")
    ap.add_argument("--xla-options", action="store_true", help="the sweep's CPU compiler options (jaxacrobot.xla)")
    args = ap.parse_args()
    one = _child(args.config, "one_call", args.designs, args.seed, args.devices, args.xla_options)
    many = _child(args.config, "calls", args.designs, args.seed, args.devices, args.xla_options)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    record("populations", {
        "benchmark": "populations",
        "config": args.config,
        "designs": args.designs,
        "initial_conditions": one["initial_conditions"],
        "one_call_s": one["wall_s"],
        "calls_s": many["wall_s"],
        "ratio": round(many["wall_s"] / one["wall_s"], 2),
        "first_of_calls_s": many["first_s"],
        "counts_equal": one["counts"] == many["counts"],
        "counts_min_median_max": [min(one["counts"]), sorted(one["counts"])[len(one["counts"]) // 2],
                                  max(one["counts"])],
        "cold": True,
        "xla_options": args.xla_options,
        "devices": one["devices"],
        "load_average_1min": None if load is None else round(load, 2),
        "cpu": platform.processor() or platform.machine(),
        "python": platform.python_version(),
    })


if __name__ == "__main__":
    main()
