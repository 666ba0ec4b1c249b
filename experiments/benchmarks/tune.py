"""Cost of one tuning objective evaluation with its gradient on the 10-degree grid.

Each measurement runs in a fresh subprocess: build the problem of a tuning config, compile,
then time the warm call (median of repeats). Peak memory is the growth of the process's
``ru_maxrss`` from just before the first call (compile included) to the end: XLA allocates
outside Python, so tracemalloc would not see it. The baseline is the objective alone (one
forward simulation of the grid), measured the same way in the same run; the gradient is
timed in forward mode (jacfwd, the default) and in reverse mode (grad through the
checkpointed chunks). The wall time of each committed experiment is read from its
``experiments/results/<name>/result.json``.

Prints one JSON line. Run from the repository root:

    python experiments/benchmarks/tune.py [--config experiments/configs/codesign_wheel.toml] [--repeats 3]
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
EXPERIMENTS = ("tune_lqr_spong", "tune_lqr_wheel", "codesign_wheel", "tune_hinf_cutoffs")

_CHILD = r"""
import json, os, resource, statistics, sys, time
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
from jaxacrobot.drivers.tune import TuneSpec, build_problem
from jaxacrobot.spec import load_toml
from jaxacrobot.tune.objective import constraint_names
from jaxacrobot.tune.optimize import evaluate_fn, value_and_grad_fn

config, mode, repeats = sys.argv[1], sys.argv[2], int(sys.argv[3])
cfg = load_toml(TuneSpec, config)
problem = build_problem(cfg)
theta = tuple(np.asarray(v) for v in problem.parametrization.init())
T = np.asarray(cfg.optimizer.temperature[0])
lam = np.zeros(len(constraint_names(problem)))
fn = evaluate_fn(problem) if mode == "objective" else value_and_grad_fn(problem, mode)
rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t0 = time.perf_counter()
jax.block_until_ready(fn(theta, T, lam))
compile_s = time.perf_counter() - t0
times = []
for _ in range(repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(fn(theta, T, lam))
    times.append(time.perf_counter() - t0)
rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"mode": mode, "first_call_s": round(compile_s, 2), "warm_s": round(statistics.median(times), 3),
                  "warm_all_s": [round(t, 3) for t in times], "peak_rss_delta_MB": round((rss1 - rss0) / 1024, 1),
                  "peak_rss_MB": round(rss1 / 1024, 1), "initial_conditions": int(problem.x0s.shape[0]),
                  "steps": problem.spec.steps, "parameters": len(theta), "devices": len(jax.devices())}))
"""


def _child(config: str, mode: str, repeats: int, devices: int) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    if "xla_force_host_platform_device_count" not in env.get("XLA_FLAGS", ""):
        env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={devices}").strip()
    out = subprocess.run([sys.executable, "-c", _CHILD, config, mode, str(repeats)], env=env, cwd=ROOT,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="experiments/configs/codesign_wheel.toml",
                    help="tuning config whose problem is measured (default: the co-design, 6 parameters, 10 s)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--devices", type=int, default=xla.cpu_cores(), help="host devices (default: one per core)")
    args = ap.parse_args()
    runs = {mode: _child(args.config, mode, args.repeats, args.devices) for mode in ("objective", "forward", "reverse")}
    walls = {}
    for name in EXPERIMENTS:
        path = ROOT / "experiments" / "results" / name / "result.json"
        if path.is_file():
            walls[name] = json.loads(path.read_text()).get("timing_s")
    base = runs["objective"]["warm_s"]
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    record("tune", {
        "benchmark": "tune_objective_and_gradient",
        "config": args.config,
        "initial_conditions": runs["forward"]["initial_conditions"],
        "steps": runs["forward"]["steps"],
        "parameters": runs["forward"]["parameters"],
        "objective_only_s": base,
        "objective_and_gradient_s": {"forward": runs["forward"]["warm_s"], "reverse": runs["reverse"]["warm_s"]},
        "gradient_over_objective": {m: round(runs[m]["warm_s"] / base, 2) for m in ("forward", "reverse")},
        "first_call_s": {m: r["first_call_s"] for m, r in runs.items()},
        "peak_rss_delta_MB": {m: r["peak_rss_delta_MB"] for m, r in runs.items()},
        "peak_rss_MB": {m: r["peak_rss_MB"] for m, r in runs.items()},
        "targets": {"objective_and_gradient_s": 5.0, "peak_memory_MB": 4096, "experiment_wall_s": 900},
        "experiments_wall_s": {k: (v or {}).get("total_s") for k, v in walls.items()},
        "devices": runs["forward"]["devices"],
        "load_average_1min": None if load is None else round(load, 2),
        "cpu": platform.processor() or platform.machine(),
        "python": platform.python_version(),
    })


if __name__ == "__main__":
    main()
