"""How long a user waits for `jaxacrobot roa` end to end: the first and a later invocation.

Each invocation is a fresh process, ``jaxacrobot roa experiments/configs/fig2_spong_lqr.toml``
(the 10-degree Spong map: start-up, imports, config, certificate, sweep, rest points, figure,
outputs), timed from the outside. With an empty persistent compilation cache (a fresh
``JAXACROBOT_CACHE_DIR``): the **first** invocation compiles and stores its programs, each
**second** one loads them. The baseline, in the same run: ``--no-cache`` invocations, which
compile everything every time (what every invocation paid before the cache was on by default).
Every invocation's map must equal the first's (count and cells), or the benchmark fails.
Medians over ``--repeats`` (default 3). ``cpu_probe_s``: a pure-Python loop timed before and
after, since this shared machine's speed varies by tens of percent over minutes. The numerics fingerprint is cached beforehand, as a
user's machine has it, so no invocation computes it.

    python experiments/benchmarks/cli_startup.py [--repeats 3]
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _record import record

ROOT = Path(__file__).resolve().parents[2]
CONFIG = "experiments/configs/fig2_spong_lqr.toml"
TARGET_S = 3.0


def _cpu_probe() -> float:
    """Seconds for 1e7 additions in a pure-Python loop: how fast this (shared, variable) machine
    runs right now, recorded beside the timings so that records of different days compare."""
    t0 = time.perf_counter()
    s = 0
    for i in range(10_000_000):
        s += i
    return time.perf_counter() - t0


def _invoke(env: dict, out: Path, *flags: str) -> tuple[float, tuple]:
    t0 = time.perf_counter()
    run = subprocess.run([sys.executable, "-m", "jaxacrobot", "roa", CONFIG, "--out", str(out), *flags], cwd=ROOT,
                         env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if run.returncode != 0:
        raise SystemExit(f"jaxacrobot roa failed:\n{run.stderr[-2000:]}")
    doc = json.loads((out / "roa.json").read_text())
    return wall, (doc["count"], json.dumps(doc["converged"]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="second and --no-cache invocations (median)")
    args = ap.parse_args()
    if args.repeats < 1:
        raise SystemExit(f"--repeats: expected an integer >= 1, got {args.repeats}")
    drop = {"JAX_COMPILATION_CACHE_DIR", "JAX_ENABLE_COMPILATION_CACHE", "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        env = {k: v for k, v in os.environ.items() if k not in drop}
        env["JAXACROBOT_CACHE_DIR"] = str(tmp / "cache")
        # the fingerprint is cached on a user's machine after their first command
        subprocess.run([sys.executable, "-m", "jaxacrobot", "fingerprint"], cwd=ROOT, env=env, check=True,
                       capture_output=True)
        probe = [_cpu_probe()]
        first, ref = _invoke(env, tmp / "first")
        second, baseline = [], []
        for i in range(args.repeats):
            wall, got = _invoke(env, tmp / f"second{i}")
            second.append(wall)
            wall_nc, got_nc = _invoke(env, tmp / f"nocache{i}", "--no-cache")
            baseline.append(wall_nc)
            if got != ref or got_nc != ref:
                raise SystemExit("the maps differ between invocations")
        probe.append(_cpu_probe())
        size = sum(p.stat().st_size for p in (tmp / "cache" / "xla").rglob("*") if p.is_file())
    med2, med0 = statistics.median(second), statistics.median(baseline)
    record("cli_startup", {
        "benchmark": "cli_startup", "command": f"jaxacrobot roa {CONFIG}", "count": ref[0],
        "first_s": round(first, 2), "second_s": [round(s, 2) for s in second], "second_median_s": round(med2, 2),
        "no_cache_s": [round(s, 2) for s in baseline], "no_cache_median_s": round(med0, 2),
        "speedup_second_vs_no_cache": round(med0 / med2, 2), "cache_MB": round(size / 1e6, 2),
        "target_second_s": TARGET_S, "target_met": med2 <= TARGET_S,
        "load_average_1min": round(os.getloadavg()[0], 2), "cpu_count": os.cpu_count(),
        "cpu_probe_s": [round(p, 3) for p in probe],
    })


if __name__ == "__main__":
    main()
