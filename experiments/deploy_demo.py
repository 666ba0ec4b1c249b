"""Deployment demo: exported controller in the numpy runtime vs the emulated robot over UDP.

    python experiments/deploy_demo.py [experiments/configs/deploy_demo.toml] [--out DIR]

The controller is the 4-state robot LQR (``robot_lqr(robot(), q1*, "ideal")``, the default
weights) at the config's set point, exported in pneumatic mode (valve commands through the
runtime's force loop) with :func:`jaxacrobot.drivers.export.export_artifact`. The runtime runs as a
separate process (``python -m jaxacrobot.runtime run``, 1 kHz loop); the robot is the full
6-state pneumatic plant driven by the valve command (:mod:`jaxacrobot.emulator`), in real time
with the config's faults (2 % packet loss both ways, push at 5 s). Writes to DIR
(default ``out/deploy_demo``, git-ignored: the logs are ~3 MB each): ``report.json`` (one JSON line also printed),
``response.png`` (Fig. 9 style: q1, q2, torque vs t), ``controller.json``, both logs (.npz).
The UDP ports come from the OS (free ports), not from the config's [network].
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


#: Timing limits for a shared, oversubscribed host, where preemption rather than the runtime
#: sets the latency tail (docs/runtime.md, Loop runner): a 20 ms step-time limit and 100 ms of
#: frame age / 200 ms of watchdog. On the robot (isolated core, RT priority) use --strict.
HOST_TOLERANT = {"limits": {"max_step_s": 0.02, "max_frame_age_s": 0.1},
                 "runtime_args": ("--max-age", "0.1", "--watchdog", "0.2")}


def plot(log: dict, p, q1_eq: float, q2_eq: float, push_at, path) -> None:
    import matplotlib.pyplot as plt
    import numpy as np

    from jaxacrobot.model import pneumatic as pn

    t = log["t"]
    act = p.actuator
    tau = np.asarray(pn.moment_arm(act, log["q2"]) * pn.piston_force(act, log["p1"], log["p2"]))
    fig, ax = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    ax[0].plot(t, np.degrees(log["q1"]), lw=1)
    ax[0].axhline(math.degrees(q1_eq), color="k", ls=":", lw=0.8)
    ax[0].set_ylabel("q1 (deg)")
    ax[1].plot(t, np.degrees(log["q2"]), lw=1)
    ax[1].axhline(math.degrees(q2_eq), color="k", ls=":", lw=0.8)
    ax[1].set_ylabel("q2 (deg)")
    ax[2].plot(t, log["torque"], lw=0.8, label="commanded (runtime)")
    ax[2].plot(t, tau, lw=0.8, label="J F (cylinder)")
    ax[2].set_ylabel("torque (N m)")
    ax[2].set_xlabel("t (s)")
    ax[2].legend(loc="upper right", fontsize=8)
    if push_at is not None:
        for a in ax:
            a.axvline(push_at, color="r", lw=0.6, alpha=0.5)
    fig.suptitle("runtime + emulated pneumatic robot over UDP (loopback)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", nargs="?", default=str(ROOT / "experiments/configs/deploy_demo.toml"))
    ap.add_argument("--out", default=str(ROOT / "out/deploy_demo"))
    ap.add_argument("--strict", action="store_true",
                    help="the export's robot timing limits (max_step_s 2 ms, max_frame_age_s "
                         "20 ms, UDP max age 20 ms, watchdog 50 ms) instead of the shared-host "
                         "ones (HOST_TOLERANT)")
    args = ap.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    from jaxacrobot.control.controllers import StateFeedback
    from jaxacrobot.control.designs import robot_lqr
    from jaxacrobot.drivers.emulate import EmulatorSpec
    from jaxacrobot.drivers.export import export_artifact
    from jaxacrobot.emulator.deploy import run_deployment
    from jaxacrobot.spec import load_toml

    cfg = load_toml(EmulatorSpec, args.config)
    p = cfg.model
    res = robot_lqr(p, math.radians(cfg.setpoint.q1_deg), "ideal")
    if not bool(res.ok):
        raise SystemExit("robot LQR found no stabilizing gain at this set point")
    e = cfg.emulator
    doc = export_artifact(p, StateFeedback(res.K, res.x_eq, res.u_eq), dt=e.dt, mode=e.mode,
                          limits=None if args.strict else HOST_TOLERANT["limits"], model_info={"name": cfg.name})
    rep = run_deployment(doc, p, cfg.initial_state(), out_dir=args.out, duration_s=e.duration_s, faults=cfg.faults,
                         seed=e.seed, pacing=e.pacing,
                         runtime_args=() if args.strict else HOST_TOLERANT["runtime_args"])
    log = dict(np.load(Path(args.out) / "emulator_log.npz"))
    plot(log, p, float(res.x_eq[0]), float(res.x_eq[1]), cfg.faults.push_at_s,
         Path(args.out) / "response.png")
    rep = {"name": cfg.name, "strict": args.strict, "limits": doc["limits"], "K": np.asarray(res.K).tolist(), "u_eq": float(res.u_eq), **rep}
    (Path(args.out) / "report.json").write_text(json.dumps(rep, indent=1) + "\n")
    print(json.dumps({k: rep[k] for k in ("name", "stays_up", "max_abs_dq1_deg",
                                           "final_dq1_deg", "first_safe_t")}
                     | {"link": rep["emulator"]["link"],
                        "runtime_fault": rep["runtime"].get("fault"),
                        "runtime_steps": rep["runtime"].get("steps"),
                        "runtime_missed": rep["runtime"].get("missed")}))
    return 0 if rep["stays_up"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
