"""The latency benchmark runs, prints one JSON line with the agreed keys and records the same
document with its provenance (no timing asserts)."""

from __future__ import annotations

import json
import subprocess
import sys

from rt_helpers import REPO_ROOT, subprocess_env


def test_benchmark_prints_one_json_line(tmp_path):
    script = REPO_ROOT / "experiments" / "benchmarks" / "runtime_latency.py"
    env = {**subprocess_env(), "JAXACROBOT_BENCH_DIR": str(tmp_path)}  # not the committed results
    out = subprocess.run([sys.executable, str(script), "--samples", "3000",
                          "--baseline-samples", "500"], capture_output=True, text=True,
                         env=env, cwd=REPO_ROOT, timeout=120, check=True)  # a hang guard, not a timing
    lines = out.stdout.strip().splitlines()
    assert len(lines) == 1
    result = json.loads(lines[0])
    for key in ("lqr_median_us", "lqr_p999_us", "hinf_median_us", "hinf_p999_us",
                "naive_lqr_median_us", "naive_hinf_median_us", "samples", "hinf_states"):
        assert key in result, key
    assert result["hinf_states"] == 19 and result["samples"] == 3000
    doc = json.loads((tmp_path / "runtime_latency.json").read_text())
    assert doc["benchmark"] == "runtime_latency" and doc["result"] == result
    assert doc["recorded"]["commit"] and doc["recorded"]["cpu_count"] >= 1
