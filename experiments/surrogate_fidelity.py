"""How well the tuning surrogate's hard count tracks the exact count (docs/tune.md, "Fidelity").

For six designs of the paper (Spong's and Xin-Kaneda's gains, Spong's Q = I, R = 1, the
wheeled Acrobot's printed gains at r = 5/8 and 11/16 m and its Q = I, R = 1 LQR at 3/4 m),
counts the 10-degree grid (1369 zero-velocity initial conditions) exactly (``roa.sweep`` at the
maps' step, 20 s, 5 deg) and with the surrogate (``tune.margins``: RK4 at a coarser step over a
shorter horizon, a run counts when it ends inside the 5-degree Lyapunov level) at each
(step, horizon) setting. Writes ``experiments/results/surrogate_fidelity/result.json``
(``make results`` runs it; the docs table is rendered from it).

    python experiments/surrogate_fidelity.py [--out DIR]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

from jaxacrobot import xla

xla.configure(host_devices=xla.cpu_cores(), options=False)  # as `jaxacrobot tune`: the surrogate compiles slowly under them

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from jaxacrobot.control.designs import LQR, Gains  # noqa: E402
from jaxacrobot.drivers import provenance  # noqa: E402
from jaxacrobot.drivers.roa import RoaSpec, run_roa, setup  # noqa: E402
from jaxacrobot.model.presets import spong, wheeled  # noqa: E402
from jaxacrobot.roa.grid import GridSpec, make_grid  # noqa: E402
from jaxacrobot.roa.sweep import SimOptions  # noqa: E402
from jaxacrobot.tune.surrogate import SurrogateSpec, margins  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
GRID = GridSpec((-180.0, 180.0, 10.0), (-180.0, 180.0, 10.0))
#: (step s, horizon s) of the surrogate
SETTINGS = ((0.01, 8.0), (0.01, 10.0), (0.01, 12.0), (0.01, 20.0), (0.005, 8.0), (0.0025, 8.0))
DESIGNS = {
    "spong_K": RoaSpec(model=spong(), controller=Gains((-242.52, -96.33, -104.59, -49.05))),
    "spong_QI_R1": RoaSpec(model=spong(), controller=LQR((1.0, 1.0, 1.0, 1.0), 1.0)),
    "xin_kaneda_K": RoaSpec(model=spong(), controller=Gains((-253.3632, -106.7316, -110.0362, -52.7513))),
    "wheel_r0.625_K": RoaSpec(model=wheeled(0.625), controller=Gains((196.9, 147.8, 119.4, 70.4))),
    "wheel_r0.6875_K": RoaSpec(model=wheeled(0.6875), controller=Gains((189.7, 154.4, 120.9, 73.9))),
    "wheel_r0.75_QI_R1": RoaSpec(model=wheeled(0.75), controller=LQR((1.0, 1.0, 1.0, 1.0), 1.0)),
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "experiments" / "results" / "surrogate_fidelity"))
    args = ap.parse_args(argv)
    provenance.prefetch()
    t0 = time.perf_counter()
    rows = {}
    for name, spec in DESIGNS.items():
        spec = dataclasses.replace(spec, grid=GRID, sim=SimOptions(fragility_rad=0.0))
        exact = run_roa(spec)["count"]
        s = setup(spec)
        x0 = make_grid(s.x_eq, GRID).x0
        sur = {}
        for dt, horizon in SETTINGS:
            m = margins(s.plant, s.controller, x0, SurrogateSpec(dt=dt, horizon_s=horizon, chunk=40))
            sur[f"dt{dt:g}_{horizon:g}s"] = int(np.sum(np.asarray(m.margin) > 0))
        rows[name] = {"exact": exact, "surrogate": sur}
        print(name, exact, sur, flush=True)
    doc = {"grid": dataclasses.asdict(GRID), "settings": [list(s) for s in SETTINGS], "designs": rows,
           "total": int(make_grid(np.zeros(4), GRID).x0.shape[0]), "elapsed_s": round(time.perf_counter() - t0, 1),
           "provenance": provenance.record(" ".join(["python experiments/surrogate_fidelity.py", *sys.argv[1:]]))}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "result.json").write_text(json.dumps(doc, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
