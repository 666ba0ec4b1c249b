"""Regenerate every committed result and every published table: ``make results``.

Runs each command that produces a file under ``experiments/results/`` with the current code
(``JAXACROBOT_FINGERPRINT=1``, so each result records the numerics fingerprint of the code that
made it; docs/results.md), then rewrites the tables of README.md and docs/*.md between their
``<!-- results: NAME -->`` markers from those files and writes
``experiments/results/index.json`` (experiments/results_tables.py). Takes long (the H-infinity
evaluation and the four tuning runs dominate); not part of CI, which only checks that the
committed results are current and that the tables equal them (tests/test_results.py).

    python experiments/make_results.py              # everything
    python experiments/make_results.py --only roa   # one stage: roa, synth, surrogate, tune, volume, tables
    python experiments/make_results.py --only tune --config tune_hinf_cutoffs   # one config of a stage
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "experiments" / "configs"
RESULTS = ROOT / "experiments" / "results"
sys.path.insert(0, str(ROOT / "experiments"))

#: what each stage keeps of a command's output folder (figures a reader looks at, the JSON)
KEEP = {
    "roa": ("roa.json", "roa.png"),
    "synth": ("summary.json", "summary.md", "controller.json", "counts.png", "responses.png", "bode_weights.png",
              "bode_closed_loop.png"),
    "tune": ("result.json",),
    "volume": ("volume.json", "volume_slices.png", "volume_history.png"),
}


def roa_configs() -> list[Path]:
    return sorted(p for p in CONFIGS.glob("*.toml") if p.stem.startswith(("fig", "wheel", "robot_")))


#: the tuning runs whose results are committed (the other tuning configs are problems of the
#: tuner benchmark, experiments/benchmarks/tuners.py, which records its own summary)
TUNE_RESULTS = ("codesign_wheel", "tune_hinf_cutoffs", "tune_lqr_spong", "tune_lqr_wheel")


def volume_configs() -> list[Path]:
    return sorted(CONFIGS.glob("volume_*.toml"))


def tune_configs() -> list[Path]:
    return [CONFIGS / f"{name}.toml" for name in TUNE_RESULTS]


def run(stage: str, config: Path, dest: Path) -> None:
    """One command writing into ``dest``; then only the files of :data:`KEEP` stay there."""
    cli = Path(sys.executable).with_name("jaxacrobot")
    exe = [str(cli)] if cli.exists() else [sys.executable, "-m", "jaxacrobot"]
    cmd = [*exe, stage, str(config.relative_to(ROOT)), "--out", str(dest.relative_to(ROOT))]
    print("$ jaxacrobot", *cmd[len(exe):], flush=True)
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=ROOT, check=True, env={**os.environ, "JAXACROBOT_FINGERPRINT": "1"})
    for path in list(dest.iterdir()):
        if path.name not in KEEP[stage]:
            shutil.rmtree(path) if path.is_dir() else path.unlink()
    print(f"  {time.perf_counter() - t0:.0f} s", flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=("roa", "synth", "surrogate", "tune", "volume", "tables"), action="append",
                    help="run only these stages (repeatable)")
    ap.add_argument("--config", action="append", metavar="NAME",
                    help="of the roa, tune and volume stages, run only these configs (file stem, repeatable)")
    args = ap.parse_args(argv)
    known = {p.stem for p in roa_configs() + tune_configs() + volume_configs()}
    bad = sorted(set(args.config or ()) - known)
    if bad:
        ap.error(f"--config: unknown config {bad[0]!r} (known: {', '.join(sorted(known))})")

    def chosen(cfgs: list[Path]) -> list[Path]:
        return [c for c in cfgs if not args.config or c.stem in args.config]

    stages = args.only or ["roa", "synth", "surrogate", "tune", "volume", "tables"]
    if "roa" in stages:
        for cfg in chosen(roa_configs()):
            run("roa", cfg, RESULTS / "roa" / cfg.stem)
    if "synth" in stages:
        run("synth", CONFIGS / "hinf_robot.toml", RESULTS / "hinf_robot")
    if "surrogate" in stages:
        print("$ python experiments/surrogate_fidelity.py", flush=True)
        subprocess.run([sys.executable, str(ROOT / "experiments" / "surrogate_fidelity.py")], cwd=ROOT, check=True,
                       env={**os.environ, "JAXACROBOT_FINGERPRINT": "1"})
        print("$ python experiments/ranking_fidelity.py --problem codesign_robot", flush=True)
        subprocess.run([sys.executable, str(ROOT / "experiments" / "ranking_fidelity.py"), "--problem",
                        "codesign_robot"], cwd=ROOT, check=True, env={**os.environ, "JAXACROBOT_FINGERPRINT": "1"})
    if "tune" in stages:
        for cfg in chosen(tune_configs()):
            run("tune", cfg, RESULTS / cfg.stem)
    if "volume" in stages:
        for cfg in chosen(volume_configs()):
            run("volume", cfg, RESULTS / "volume" / cfg.stem)
    if "tables" in stages:
        import results_tables

        changed = results_tables.write_all(ROOT)
        print("tables rewritten:", ", ".join(changed) if changed else "none changed")
    if not args.only and not args.config:
        record_machine()
    return 0


def _machine() -> str:
    """This machine's CPU in words (model, cores, whether it has AVX-512)."""
    import platform

    try:
        info = Path("/proc/cpuinfo").read_text()
    except OSError:
        return f"{platform.machine()}, {os.cpu_count()} cores"
    model = next((ln.split(":", 1)[1].strip() for ln in info.splitlines() if ln.startswith("model name")),
                 platform.machine())
    return f"{model}, {os.cpu_count()} cores{', AVX-512' if ' avx512f' in info else ''}"


def record_machine() -> None:
    """Rewrite ``experiments/results/fingerprints/machines.json`` to this machine alone: every result
    was just made here, so the fingerprints other machine types had for older code no longer apply
    (docs/results.md, "Machine types")."""
    import datetime
    import json

    # as tests/test_results.py computes it: the CLI's configuration, no cache, no inherited XLA or BLAS settings
    drop = {"JAXACROBOT_CACHE_DIR", "XLA_FLAGS", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"}
    out = subprocess.run([sys.executable, "-m", "jaxacrobot", "fingerprint", "--no-cache"], cwd=ROOT, check=True,
                         capture_output=True, text=True, env={k: v for k, v in os.environ.items() if k not in drop})
    dyn, _, hinf = out.stdout.strip().splitlines()[-1].partition(".")
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    path = RESULTS / "fingerprints" / "machines.json"
    doc = json.loads(path.read_text()) if path.is_file() else {"what": ""}
    doc["machines"] = [{"fingerprint": dyn, "hinf_fingerprint": hinf,
                        "machine": f"{_machine()} ({datetime.date.today().isoformat()})",
                        "verified_at": commit or None}]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"fingerprint {dyn}.{hinf} recorded for this machine in {path.relative_to(ROOT)}")


if __name__ == "__main__":
    raise SystemExit(main())
