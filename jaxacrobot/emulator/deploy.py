"""Runtime process + emulated robot over loopback UDP: one bounded deployment run.

:func:`run_deployment` writes the artifact, starts ``python -m jaxacrobot.runtime run`` as a
child process (numpy only), plays the robot in this process with :func:`serve_udp`, then stops
the runtime with SIGTERM (a clean stop: safe command, log written) and collects both sides'
reports. "Stays up" means: the runtime never went safe before the end, the robot did not fall,
and at the end ``|q1 - q1*|`` is within ``tolerance_deg``.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np

from jaxacrobot.emulator.core import Emulator, Faults, Link
from jaxacrobot.emulator.server import serve_udp
from jaxacrobot.runtime import REASON_CODES, write_artifact

__all__ = ["run_deployment", "free_udp_port"]


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port that is free now (bind to 0, read it back)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def run_deployment(doc: dict, p, x0, *, out_dir, duration_s: float, faults: Faults = Faults(),
                   seed: int = 0, pacing: str = "realtime", host: str = "127.0.0.1",
                   tolerance_deg: float = 5.0, runtime_timeout_s: float = 20.0,
                   runtime_args: tuple[str, ...] = ()) -> dict:
    """One run; returns a JSON-ready report (the logs are written to ``out_dir``).

    Args:
        doc: artifact document (written to ``out_dir/controller.json``).
        p: robot parameters of the emulated plant.
        x0: (6,) initial plant state.
        out_dir: output folder (created).
        duration_s: robot time (s).
        faults: fault injection.
        seed: random seed (noise and the link).
        pacing: ``"realtime"`` or ``"lockstep"``.
        tolerance_deg: "stays up" tolerance on link 1 at the end.
        runtime_timeout_s: how long to wait for the runtime process to start / to stop.
        runtime_args: extra arguments of ``python -m jaxacrobot.runtime run`` (e.g.
            ``("--watchdog", "0.2", "--max-age", "0.1")``).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    art_path = out / "controller.json"
    write_artifact(doc, art_path)
    dt = float(doc["controller"]["dt"] if doc["controller"]["kind"] == "state_feedback"
               else doc["controller"]["discrete"]["dt"])
    rt_port, robot_port = free_udp_port(host), free_udp_port(host)
    emu = Emulator(p, x0, dt, mode=doc["actuator"]["mode"], faults=faults, seed=seed)
    emu.warm_up()
    link = Link(faults, np.random.default_rng(seed + 1))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(Path(__file__).resolve().parents[2]), os.environ.get("PYTHONPATH", "")])}
    cmd = [sys.executable, "-m", "jaxacrobot.runtime", "run", str(art_path),
           "--bind", f"{host}:{rt_port}", "--peer", f"{host}:{robot_port}",
           "--duration", str(duration_s + runtime_timeout_s), "--log", str(out / "runtime_log.npz"), *runtime_args]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env)
    try:
        ready = json.loads(proc.stdout.readline() or "{}")
        if ready.get("event") != "ready":
            raise RuntimeError(f"runtime did not start: {proc.stderr.read()[-2000:]}")
        res = serve_udp(emu, link, bind=(host, robot_port), peer=(host, rt_port),
                        duration_s=duration_s, pacing=pacing, start_timeout_s=runtime_timeout_s)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        try:
            stdout, stderr = proc.communicate(timeout=runtime_timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            stdout, stderr = proc.communicate()
    stopped = {}
    for line in stdout.splitlines():
        try:
            ev = json.loads(line)
        except json.JSONDecodeError:
            continue
        if ev.get("event") == "stopped":
            stopped = ev
    log = res["log"]
    np.savez(out / "emulator_log.npz", **log)
    q1_eq = float(doc["controller"]["x_eq"][0])
    dq1 = np.degrees(log["q1"] - q1_eq)
    safe = log["safe"] > 0.5
    first_safe = float(log["t"][np.argmax(safe)]) if safe.any() else None
    reasons = sorted({REASON_CODES[int(c)] for c in log["reason_code"][safe]}) if safe.any() else []
    stays_up = bool(not safe.any() and not res["stats"]["fallen"]
                    and abs(dq1[-1]) <= tolerance_deg)
    return {
        "stays_up": stays_up,
        "duration_s": duration_s,
        "max_abs_dq1_deg": float(np.max(np.abs(dq1))),
        "final_dq1_deg": float(dq1[-1]),
        "first_safe_t": first_safe,
        "safe_reasons": reasons,
        "emulator": res["stats"],
        "runtime": stopped,
        "runtime_command": cmd[2:],
        "runtime_returncode": proc.returncode,
        "runtime_stderr_tail": stderr[-500:] if proc.returncode else "",
    }
