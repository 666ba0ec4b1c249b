"""Published numbers cannot go stale: every committed result records the numerics fingerprint
of the code that made it and must carry the current one, and every table of README.md and
docs/*.md between ``<!-- results: NAME -->`` markers equals what the committed results render
to (experiments/results_tables.py), as does experiments/results/index.json."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from jaxacrobot.drivers import provenance

ROOT = Path(__file__).parents[1]
RESULTS = ROOT / "experiments" / "results"
sys.path.insert(0, str(ROOT / "experiments"))

import results_tables  # noqa: E402

#: results made by scripts outside the CLI, which record no fingerprint: the benchmark
#: records (timings, which go stale by design) and the robot's parameter fit
#: (experiments/fit_robot.py; model parameters, not counts)
UNSTAMPED = ("benchmarks", "robot_fit")


def _stamped_results() -> list[Path]:
    out = []
    for path in sorted(RESULTS.rglob("*.json")):
        rel = path.relative_to(RESULTS)
        if rel.parts[0] in UNSTAMPED or rel.name == "index.json":
            continue
        out.append(path)
    return out


def test_tables_equal_the_committed_results():
    tables, _ = results_tables.render()
    for name, (file, _) in results_tables.TABLES.items():
        text = (ROOT / file).read_text()
        got = results_tables.blocks(text)
        assert name in got, f"{file}: no <!-- results: {name} --> marker"
        assert got[name] == tables[name], f"{file}#{name} differs from the result files: run `make results`"


def test_index_lists_every_quoted_count():
    _, entries = results_tables.render()
    index = json.loads((RESULTS / "index.json").read_text())
    assert index == entries, "experiments/results/index.json is not current: run `make results`"
    for e in index:
        assert set(e) == {"table", "label", "command", "count", "total", "result"}
        assert (ROOT / e["result"]).is_file(), e
        assert e["command"].startswith("jaxacrobot ") and 0 <= e["count"] <= e["total"]
    quoted = {e["result"] for e in index}
    assert {str(p.relative_to(ROOT)) for p in (RESULTS / "roa").glob("*/roa.json")} <= quoted


def test_every_committed_result_carries_the_current_fingerprint():
    # computed afresh, in the CLI's configuration, ignoring any cache
    env = {k: v for k, v in os.environ.items() if k != "JAXACROBOT_CACHE_DIR"}
    out = subprocess.run([sys.executable, "-m", "jaxacrobot", "fingerprint", "--no-cache"], capture_output=True,
                         text=True, env=env, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    current = out.stdout.strip().splitlines()[-1]
    dyn, _, hinf = current.partition(".")
    assert len(dyn) == len(hinf) == 16
    files = _stamped_results()
    assert len(files) >= 20
    stale = []
    for path in files:
        text = path.read_text()
        prov = json.loads(text).get("provenance") or {}
        # a result depends on the synthesis when it holds an H-infinity design anywhere
        uses_hinf = path.relative_to(RESULTS).parts[0] == "hinf_robot" or '"kind": "hinf"' in text
        if prov.get("fingerprint") != dyn or (uses_hinf and prov.get("hinf_fingerprint") != hinf):
            stale.append(f"{path.relative_to(ROOT)} ({prov.get('fingerprint')}.{prov.get('hinf_fingerprint')})")
    assert not stale, (f"results computed by other arithmetic than the current code's ({current}); "
                       f"run `make results`: {', '.join(stale)}")


def test_a_result_records_the_cached_fingerprint_and_none_when_not_asked(tmp_path, monkeypatch):
    monkeypatch.setenv("JAXACROBOT_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv("JAXACROBOT_FINGERPRINT", raising=False)
    assert provenance.cached_fingerprint() is None
    rec = provenance.record("jaxacrobot roa x.toml --out y")
    assert rec["fingerprint"] is None and rec["command"] == "jaxacrobot roa x.toml --out y"
    path = provenance._cache_path()
    path.parent.mkdir(parents=True)
    path.write_text("0123456789abcdef.fedcba9876543210\n")
    assert provenance.record("c")["fingerprint"] == "0123456789abcdef"
    assert provenance.record("c")["hinf_fingerprint"] is None
    assert provenance.record("c", hinf=True)["hinf_fingerprint"] == "fedcba9876543210"


def test_the_cache_key_follows_the_source(tmp_path, monkeypatch):
    key = provenance._cache_key()
    assert key == provenance._cache_key()
    monkeypatch.setattr(provenance, "source_hash", lambda: "another")
    assert provenance._cache_key() != key


def test_fingerprint_needs_float64():
    code = ("import jax; jax.config.update('jax_enable_x64', False)\n"
            "from jaxacrobot.drivers.provenance import compute_fingerprint\n"
            "try:\n    compute_fingerprint()\nexcept ValueError as e:\n    print(e)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert "jax_enable_x64" in out.stdout


@pytest.mark.parametrize("stage", ["roa", "synth", "tune"])
def test_make_results_names_what_each_stage_keeps(stage):
    import make_results

    assert make_results.KEEP[stage]
    assert all(p.stem.startswith(("fig", "wheel", "robot_")) for p in make_results.roa_configs())
    assert len(make_results.tune_configs()) == 4
