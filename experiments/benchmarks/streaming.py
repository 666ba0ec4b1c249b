"""Large batches in bounded memory: ``jaxacrobot volume --save-samples`` at two sample counts.

Each size runs as its own process, ``jaxacrobot volume experiments/configs/volume_spong.toml
--samples N --save-samples`` (the 4-D Spong box, rounds of the config's ``batch`` = 65536
runs, every sample's offsets and outcome streamed to ``samples/*.npy``), timed from the outside;
its peak resident memory is the child's ``ru_maxrss``. Memory is bounded when the larger run's
peak is about the smaller one's although it holds ``--factor`` times the samples (the files on
disk grow with ``N``, the process does not). Also reported: samples per second of each run
(start-up included) and the bytes on disk per sample. The stored outcomes are checked against
``volume.json`` (each replicate's fraction).

    python experiments/benchmarks/streaming.py [--samples 131072] [--factor 8]
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from _record import record

ROOT = Path(__file__).resolve().parents[2]
CONFIG = "experiments/configs/volume_spong.toml"


#: runs the command as its own child and prints that child's peak resident memory (KiB): the
#: children's ru_maxrss is a running maximum over every child, so each run gets a fresh parent
_PEAK = ("import resource, subprocess, sys\n"
         "rc = subprocess.run(sys.argv[1:]).returncode\n"
         "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, file=sys.stderr)\n"
         "sys.exit(rc)\n")


def _run(n: int, out: Path) -> dict:
    t0 = time.perf_counter()
    run = subprocess.run([sys.executable, "-c", _PEAK, sys.executable, "-m", "jaxacrobot", "volume", CONFIG, "--out",
                          str(out), "--samples", str(n), "--set", "volume.slice_points=0", "--save-samples"], cwd=ROOT,
                         capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if run.returncode != 0:
        raise SystemExit(f"jaxacrobot volume failed:\n{run.stderr[-2000:]}")
    peak = int(run.stderr.strip().splitlines()[-1])  # KiB
    doc = json.loads((out / "volume.json").read_text())
    conv = np.load(out / "samples" / "converged.npy", mmap_mode="r")
    if not np.array_equal(conv.mean(axis=1), doc["replicate_fractions"]):
        raise SystemExit("the stored outcomes differ from volume.json's replicate fractions")
    disk = sum(p.stat().st_size for p in (out / "samples").iterdir())
    return {"samples": n, "wall_s": round(wall, 2), "samples_per_s": round(n / wall, 1),
            "peak_rss_MB": round(peak / 1024, 1), "fraction": doc["fraction"],
            "ci95": doc["ci95"], "rounds": doc["rounds"], "disk_bytes_per_sample": round(disk / n, 2)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=131072, help="the smaller run's samples (a multiple of 16)")
    ap.add_argument("--factor", type=int, default=8, help="the larger run holds this many times the samples")
    args = ap.parse_args()
    if args.samples < 16 or args.samples % 16 or args.factor < 2:
        raise SystemExit(f"--samples: expected a multiple of 16 and --factor >= 2, got {args.samples}, {args.factor}")
    with tempfile.TemporaryDirectory() as tmp:
        small = _run(args.samples, Path(tmp) / "small")
        large = _run(args.samples * args.factor, Path(tmp) / "large")
    record("streaming", {
        "benchmark": "streaming", "config": CONFIG, "runs": [small, large], "factor": args.factor,
        "peak_ratio_large_vs_small": round(large["peak_rss_MB"] / small["peak_rss_MB"], 3),
        "cpu_count": os.cpu_count(), "load_average_1min": round(os.getloadavg()[0], 2),
    })


if __name__ == "__main__":
    main()
