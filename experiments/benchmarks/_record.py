"""Where a benchmark's result goes: one JSON line on stdout, and the same document in
``experiments/results/benchmarks/<name>.json`` with the commit and machine that measured it.

The README quotes those files, so every timing it states has a file behind it. Set
``JAXACROBOT_BENCH_RECORD=0`` to print without writing (e.g. a quick local check), or
``JAXACROBOT_BENCH_DIR`` to write somewhere else (the tests do).
"""

from __future__ import annotations

import datetime
import json
import os
import platform
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "experiments" / "results" / "benchmarks"


def _git(*args: str) -> str | None:
    try:
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def record(name: str, result: dict) -> dict:
    """Print ``result`` as one JSON line and write it, with provenance, to ``<name>.json``."""
    print(json.dumps(result), flush=True)
    doc = {
        "benchmark": name,
        "result": result,
        "recorded": {
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "commit": _git("rev-parse", "HEAD"),
            "dirty": bool(_git("status", "--porcelain", "--untracked-files=no")),
            "cpu_count": os.cpu_count(),
            "load_average_1min": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None,
            "machine": platform.machine(),
            "processor": platform.processor() or None,
            "python": platform.python_version(),
        },
    }
    if os.environ.get("JAXACROBOT_BENCH_RECORD", "1") != "0":
        folder = Path(os.environ.get("JAXACROBOT_BENCH_DIR") or RESULTS)
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"{name}.json"
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(doc, indent=1) + "\n")
        os.replace(tmp, path)
    return doc
