"""Step-size study of the paper's ROA maps (README "Step size").

For every paper config, sweeps the map at the default step and at half and a
quarter of it, prints the counts and the cells that differ as one JSON line per
config, and stores the quarter-step maps in ``tests/data/roa_quarter_step.json``,
the reference tests/test_roa.py compares the default-step maps against.

    python experiments/roa_step_study.py [--write]
"""

import argparse
import dataclasses
import json
from pathlib import Path

import jax

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    from jaxacrobot import xla

    xla.configure()  # the CLI's compiler options (the maps are identical without them)
    jax.config.update("jax_enable_x64", True)
    import numpy as np

    from jaxacrobot.cli import PAPER_CONFIGS
    from jaxacrobot.drivers.roa import RoaSpec, run_roa
    from jaxacrobot.roa import DEFAULT_DT
    from jaxacrobot.spec import load_toml

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help="write tests/data/roa_quarter_step.json")
    args = ap.parse_args()
    refs = {}
    for name in PAPER_CONFIGS:
        cfg = load_toml(RoaSpec, ROOT / "experiments" / "configs" / f"{name}.toml")
        maps, counts, secs = {}, {}, {}
        for div in (1, 2, 4):
            dt = DEFAULT_DT / div
            doc = run_roa(dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, dt=dt)))
            maps[div], counts[str(dt)], secs[str(dt)] = np.array(doc["converged"]), doc["count"], doc["sweep_s"]
        diff = {f"dt/{d}": int((maps[1] != maps[d]).sum()) for d in (2, 4)}
        print(json.dumps({"config": name, "dt": DEFAULT_DT, "counts": counts, "cells_differing_from_dt": diff,
                          "sweep_s": secs}), flush=True)
        refs[name] = {"dt": DEFAULT_DT / 4, "count": int(maps[4].sum()), "converged": maps[4].tolist()}
    if args.write:
        out = ROOT / "tests" / "data" / "roa_quarter_step.json"
        out.write_text(json.dumps(refs) + "\n")


if __name__ == "__main__":
    main()
