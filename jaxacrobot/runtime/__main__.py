"""On-robot entry point (numpy and the standard library only).

``python -m jaxacrobot.runtime check ARTIFACT``
    validates an artifact and prints a one-line JSON summary.

``python -m jaxacrobot.runtime run ARTIFACT [--bind HOST:PORT] [--peer HOST:PORT] ...``
    runs the balance loop over UDP. Prints ``{"event": "ready", ...}`` once the socket is bound
    and ``{"event": "stopped", ...}`` with the loop statistics at exit; SIGINT and SIGTERM stop
    it cleanly (safe command sent). Exit status 0 on a clean stop.
"""

from __future__ import annotations

import argparse
import json
import sys

from .artifact import ArtifactError, load_artifact
from .balance import BalanceRuntime
from .loop import LoopConfig, run_loop
from .udp import UdpConfig, UdpHardware


def _addr(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return host, int(port)


def _print(obj) -> None:
    print(json.dumps(obj), flush=True)


def main(argv: list[str] | None = None) -> int:
    """Runs the command line; returns the exit status."""
    ap = argparse.ArgumentParser(prog="python -m jaxacrobot.runtime")
    sub = ap.add_subparsers(dest="cmd", required=True)
    chk = sub.add_parser("check", help="validate an artifact")
    chk.add_argument("artifact")
    run = sub.add_parser("run", help="run the balance loop over UDP")
    run.add_argument("artifact")
    run.add_argument("--bind", type=_addr, default=("127.0.0.1", 47001), help="HOST:PORT")
    run.add_argument("--peer", type=_addr, default=("127.0.0.1", 47002), help="HOST:PORT")
    run.add_argument("--rate", type=float, default=None, help="Hz (default 1/dt)")
    run.add_argument("--duration", type=float, default=None, help="s (default: until signal)")
    run.add_argument("--steps", type=int, default=None, help="loop ticks")
    run.add_argument("--watchdog", type=float, default=0.05, help="UDP watchdog (s)")
    run.add_argument("--max-age", type=float, default=0.02, help="UDP frame age limit (s)")
    run.add_argument("--log", default=None, help=".npz or .csv log file")
    run.add_argument("--anti-windup", choices=["none", "observer"], default="none",
                     help="dynamic controllers: observer-form back-calculation on torque "
                          "saturation (default none: the exported design exactly)")
    args = ap.parse_args(argv)

    try:
        art = load_artifact(args.artifact)
    except (ArtifactError, OSError) as e:
        print(f"error: {args.artifact}: {e}", file=sys.stderr)
        return 2
    if args.cmd == "check":
        c = art.controller
        _print({"ok": True, "sha256": art.sha256, "controller": c.kind, "dt": c.dt,
                "n_states": getattr(c, "n_states", 0), "actuator": art.actuator.mode})
        return 0

    try:
        rt = BalanceRuntime(art, anti_windup=None if args.anti_windup == "none"
                            else args.anti_windup)
    except ValueError as e:
        print(f"error: --anti-windup: {e}", file=sys.stderr)
        return 2
    udp = UdpConfig(bind_host=args.bind[0], bind_port=args.bind[1], peer_host=args.peer[0],
                    peer_port=args.peer[1], watchdog_s=args.watchdog, max_age_s=args.max_age,
                    safe_valve=art.limits.valve_safe)
    with UdpHardware(udp) as hw:
        _print({"event": "ready", "bind": list(hw.address), "peer": list(hw.peer),
                "sha256": art.sha256})
        stats = run_loop(rt, hw, LoopConfig(rate_hz=args.rate, duration_s=args.duration,
                                            max_steps=args.steps, log_path=args.log))
        _print({"event": "stopped", **stats.as_dict(), "udp_drops": hw.drops,
                "udp_accepted": hw.accepted, "udp_sent": hw.sent})
    return 0


if __name__ == "__main__":
    sys.exit(main())
