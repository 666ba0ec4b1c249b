"""The ``jaxacrobot`` command.

Every subcommand is a thin main: parse, call one library function, write its
outputs. Bad arguments exit with status 2 and a single line on stderr naming the
problem; no traceback reaches the user.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import sys

__all__ = ["main", "UsageError"]


class UsageError(Exception):
    """A user-facing input error: printed as one line, exit status 2."""


@contextlib.contextmanager
def _usage_errors(*errors):
    """Turn the given exceptions (bad input found by the library) into a UsageError."""
    try:
        yield
    except errors as err:
        raise UsageError(str(err)) from None


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, status 2 (argparse prints usage too)
        raise UsageError(message)


def _setup_jax() -> None:
    # Entry points own global configuration (STYLE.md): analysis runs in float64,
    # and on CPU every core is a JAX device so sweeps shard over all of them.
    # The CPU compiler options of jaxacrobot.xla (multi-output fusion, small loops as
    # one function) make the sweep's step ~1.9x faster; set before JAX starts.
    from jaxacrobot import xla

    if "jax" not in sys.modules:
        xla.configure(host_devices=xla.cpu_cores())
    import jax

    jax.config.update("jax_enable_x64", True)


def _model_from_args(args):
    from jaxacrobot import model

    if args.model == "spong":
        if args.r is not None:
            raise UsageError("--r applies only to --model wheeled")
        return model.spong()
    r = 0.625 if args.r is None else args.r
    try:
        return model.wheeled(r)
    except ValueError as err:
        raise UsageError(f"--r: {err}") from None


def info_report(p) -> dict:
    """Parameters, upright linearization, open-loop poles and the Q = I, R = 1 LQR."""
    import jax.numpy as jnp
    import numpy as np

    from jaxacrobot import control, model

    x_eq, u_eq = model.upright(p)
    A, B = control.linearize(p, x_eq, u_eq)
    res = control.lqr(A, B, jnp.eye(4), jnp.eye(1))
    poles = np.asarray(jnp.linalg.eigvals(A))

    def cplx(z):
        return [[float(v.real), float(v.imag)] for v in np.sort_complex(z)]

    return {
        "params": p.to_dict(),
        "units": p.units(),
        "x_eq": np.asarray(x_eq).tolist(),
        "u_eq": float(u_eq),
        "A": np.asarray(A).tolist(),
        "B": np.asarray(B).tolist(),
        "open_loop_poles": cplx(poles),
        "lqr": {
            "Q": "identity(4)",
            "R": 1.0,
            "K": np.asarray(res.K).tolist(),
            "closed_loop_poles": cplx(np.asarray(res.poles)),
        },
    }


def _format_info(name: str, rep: dict) -> str:
    import numpy as np

    def mat(rows):
        return "\n".join("    [" + "  ".join(f"{v: 12.6f}" for v in row) + "]" for row in rows)

    def poles(ps):
        return ", ".join(f"{re:.4f}{im:+.4f}j" for re, im in ps)

    lines = [f"model: {name}", "parameters (SI):"]
    for key, value in rep["params"].items():
        lines.append(f"  {key:7s}= {value:<10g} {rep['units'][key]}")
    lines += [
        f"upright equilibrium: x_eq = {np.round(rep['x_eq'], 6).tolist()}, u_eq = {rep['u_eq']:g} N m",
        "linearization, state [q1, q2, q1dot, q2dot]:",
        "  A =", mat(rep["A"]),
        "  B =", mat(rep["B"]),
        f"open-loop poles: {poles(rep['open_loop_poles'])}",
        "LQR, Q = I, R = 1 (u = u_eq - K (x - x_eq)):",
        "  K = [" + "  ".join(f"{v:.4f}" for v in rep["lqr"]["K"][0]) + "]",
        f"closed-loop poles: {poles(rep['lqr']['closed_loop_poles'])}",
    ]
    return "\n".join(lines)


def robot_report(set_points_deg=(30.0, 45.0, 60.0)) -> dict:
    """Equilibria and LQR gains of the hardware robot at the paper's set points."""
    import math

    import numpy as np

    from jaxacrobot import model

    from jaxacrobot.model.robot import ROBOT_KP_5STATE

    p = model.robot()
    # the paper turned the force loop down for its 5-state design (Sec. VII-A)
    p_slow = model.robot(kp=ROBOT_KP_5STATE)
    d = {k: v for k, v in dataclasses.asdict(p).items() if k != "actuator"}
    rows = []
    for q1 in set_points_deg:
        x_eq, tau_eq = model.equilibrium(p, math.radians(q1))
        lag = model.robot_lqr(p_slow, math.radians(q1), "lag")
        ideal = model.robot_lqr(p, math.radians(q1), "ideal")
        rows.append({
            "q1_deg": q1,
            "q2_deg": math.degrees(float(x_eq[1])),
            "tau_eq_Nm": float(tau_eq),
            "K_5state": np.asarray(lag.K).tolist(),
            "K_4state": np.asarray(ideal.K).tolist(),
            "poles_5state_max_real": float(np.max(np.real(np.asarray(lag.poles)))),
            "poles_4state_max_real": float(np.max(np.real(np.asarray(ideal.poles)))),
        })
    act = p.actuator
    return {
        "model": "robot",
        "params": {k: float(v) for k, v in d.items()},
        "actuator": {f.name: float(getattr(act, f.name)) for f in dataclasses.fields(act)},
        "lqr_5state": {"Q": [15, 15, 1, 1, 1], "R": 0.1, "input": "u = J F_d (N m)", "kp_per_s": ROBOT_KP_5STATE},
        "lqr_4state": {"input": "joint torque (N m)"},
        "set_points": rows,
    }


def _format_robot(rep: dict) -> str:
    lines = ["model: robot (pneumatic wheeled Acrobot)", "parameters (SI):"]
    lines += [f"  {k:7s}= {v:<12.6g}" for k, v in rep["params"].items()]
    lines.append("actuator: " + ", ".join(f"{k}={v:.4g}" for k, v in rep["actuator"].items()))
    lines.append(f"set points (5-state LQR: Q = diag(15, 15, 1, 1, 1), R = 0.1, "
                 f"kp = {rep['lqr_5state']['kp_per_s']:.3f} 1/s; 4-state: ideal torque):")
    for row in rep["set_points"]:
        k5 = "  ".join(f"{v:.2f}" for v in row["K_5state"])
        k4 = "  ".join(f"{v:.3f}" for v in row["K_4state"])
        lines.append(f"  q1 = {row['q1_deg']:4.0f} deg: q2 = {row['q2_deg']:8.3f} deg, "
                     f"tau_eq = {row['tau_eq_Nm']:8.4f} N m")
        lines.append(f"      K5 = [{k5}]")
        lines.append(f"      K4 = [{k4}]")
    return "\n".join(lines)


def _cmd_info(args) -> int:
    _setup_jax()
    if args.model == "robot":
        if args.r is not None:
            raise UsageError("--r applies only to --model wheeled")
        rep = robot_report()
        print(json.dumps(rep, indent=2) if args.json else _format_robot(rep))
        return 0
    p = _model_from_args(args)
    rep = info_report(p)
    rep = {"model": args.model, **rep}
    if args.json:
        print(json.dumps(rep, indent=2))
    else:
        print(_format_info(args.model if args.model == "spong" else f"wheeled (r = {p.r:g} m)", rep))
    return 0


class _Progress:
    """A one-line progress bar on stderr (only when stderr is a terminal)."""

    def __init__(self, label: str):
        self.label = label
        self.tty = sys.stderr.isatty()
        self.last = -1

    def __call__(self, done: int, total: int) -> None:
        if not self.tty:
            return
        pct = int(100 * done / max(total, 1))
        if pct != self.last:
            self.last = pct
            bar = "#" * (pct // 4)
            sys.stderr.write(f"\r{self.label} [{bar:<25s}] {done}/{total} initial conditions decided")
            sys.stderr.flush()

    def close(self) -> None:
        if self.tty and self.last >= 0:
            sys.stderr.write("\n")


def _write_outputs(out_dir, files: dict) -> None:
    """Write {name: bytes|callable(path)} into out_dir all-or-nothing (temp dir, then rename).

    Names may contain sub-folders (``maps/q45_lag_hinf/roa.json``); every file is written
    before any is moved into place.
    """
    import os
    import shutil
    import tempfile
    from pathlib import Path

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out: {out} exists and is not a directory")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".jaxacrobot-", dir=out.parent))
    try:
        for name, content in files.items():
            target = tmp / name
            target.parent.mkdir(parents=True, exist_ok=True)
            if callable(content):
                content(target)
            else:
                target.write_bytes(content)
        out.mkdir(exist_ok=True)
        for name in files:
            (out / name).parent.mkdir(parents=True, exist_ok=True)
            os.replace(tmp / name, out / name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _load_config(path):
    from jaxacrobot.config import ConfigError, load_roa_config

    with _usage_errors(ConfigError):
        return load_roa_config(path)


def _run_one(cfg, out_dir, label: str) -> dict:
    from jaxacrobot.config import to_toml
    from jaxacrobot.roa import plot_map, run_roa

    bar = _Progress(label)
    try:
        with _usage_errors(ValueError):  # e.g. no stabilizing design at this set point
            doc = run_roa(cfg, progress=bar)
    finally:
        bar.close()
    _write_outputs(out_dir, {
        "roa.json": (json.dumps(doc, indent=1) + "\n").encode(),
        "roa.png": lambda path: plot_map(doc, path),
        "config.toml": to_toml(cfg).encode(),
    })
    return doc


def _summary(doc: dict) -> str:
    return (f"{doc['name'] or 'roa'}: {doc['count']}/{doc['total']} converged "
            f"({doc['sweep_s']:.2f} s sweep, {doc['devices']} device(s))")


def _cmd_roa(args) -> int:
    _setup_jax()
    cfg = _load_config(args.config)
    doc = _run_one(cfg, args.out, f"roa {cfg.name or args.config}")
    print(_summary(doc))
    return 0


def _cmd_response(args) -> int:
    from jaxacrobot.config import to_toml
    from jaxacrobot.roa.response import plot_response, push_response

    _setup_jax()
    cfg = _load_config(args.config)
    with _usage_errors(ValueError):
        doc = push_response(cfg, push_q1dot=args.push, duration_s=args.duration)
    _write_outputs(args.out, {
        "response.json": (json.dumps(doc) + "\n").encode(),
        "response.png": lambda path: plot_response(doc, path),
        "config.toml": to_toml(cfg).encode(),
    })
    print(f"{doc['name'] or 'response'}: push {args.push:g} rad/s, "
          f"{'stays up' if doc['stays_up'] else 'does not recover'} after {args.duration:g} s")
    return 0


def _cmd_tune(args) -> int:
    from jaxacrobot.config import ConfigError

    _setup_jax()
    from jaxacrobot import tune

    with _usage_errors(ConfigError):
        doc = tune.main(args.config, args.out)
    before, after = doc.get("count_before"), doc.get("count_after")
    print(f"tune {args.config}: exact count {before} -> {after} of {doc.get('total')} -> {args.out}")
    return 0


def _cmd_synth(args) -> int:
    from jaxacrobot.config import ConfigError

    _setup_jax()
    from jaxacrobot.synth import load_synth_config, run_synth

    with _usage_errors(ConfigError):
        cfg = load_synth_config(args.config)
    with _usage_errors(ValueError):
        summary, files = run_synth(cfg, log=lambda s: print(s, flush=True), progress_factory=_Progress)
    _write_outputs(args.out, files)
    print(f"synth {cfg.name or args.config}: gamma {summary['gamma']:.4g}, {len(summary['maps'])} maps -> {args.out}")
    return 0


def paper_configs_dir():
    """experiments/configs of the source tree this package runs from (editable install)."""
    from pathlib import Path

    return Path(__file__).resolve().parents[1] / "experiments" / "configs"


PAPER_CONFIGS = ("fig2_spong_lqr", "fig2_xin_kaneda", "fig3_wheel_r0.625", "fig3_wheel_r0.6875", "wheel_r0.75_lqr")


def _cmd_reproduce(args) -> int:
    from pathlib import Path

    _setup_jax()
    cdir = Path(args.configs) if args.configs else paper_configs_dir()
    paths = [cdir / f"{name}.toml" for name in PAPER_CONFIGS]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise UsageError(f"--configs: missing {', '.join(missing)}")
    cfgs = [(p.stem, _load_config(p)) for p in paths]  # all validated before any run
    rows = []
    for stem, cfg in cfgs:
        doc = _run_one(cfg, Path(args.out) / stem, f"reproduce {stem}")
        print(_summary(doc), flush=True)
        rows.append({"config": stem, "count": doc["count"], "total": doc["total"], "sweep_s": doc["sweep_s"]})
    _write_outputs(args.out, {"summary.json": (json.dumps(rows, indent=1) + "\n").encode()})
    return 0


def _cmd_export(args) -> int:
    from pathlib import Path

    from jaxacrobot.export import export_from_config, export_from_result
    from jaxacrobot.runtime import write_artifact

    _setup_jax()
    if args.method not in ("zoh", "tustin"):
        raise UsageError(f"--method: expected zoh or tustin, got {args.method!r}")
    if not args.dt > 0:
        raise UsageError(f"--dt: must be > 0, got {args.dt}")
    if args.mode not in (None, "pneumatic", "torque"):
        raise UsageError(f"--mode: expected pneumatic or torque, got {args.mode!r}")
    src = Path(args.source)
    if src.is_dir():  # a synth or tune output directory
        src = next((src / n for n in ("controller.json", "result.json") if (src / n).is_file()), src / "result.json")
    out = Path(args.out)
    if out.is_dir():
        raise UsageError(f"--out: {out} is a directory; name the artifact file")
    with _usage_errors(ValueError):
        if src.suffix == ".json":
            try:
                result = json.loads(src.read_text())
            except OSError as err:
                raise UsageError(f"{src}: cannot read ({err.strerror})") from None
            except json.JSONDecodeError as err:
                raise UsageError(f"{src}: invalid JSON ({err})") from None
            doc = export_from_result(result, set_point_deg=args.set_point, reduced=args.reduced, mode=args.mode,
                                     dt=args.dt, method=args.method)
            label = result.get("name") or str(src)
        else:
            if args.set_point is not None or args.reduced or args.mode is not None:
                raise UsageError("--set-point/--reduced/--mode: apply to synth or tune results (JSON), "
                                 "a config states them itself")
            cfg = _load_config(src)
            doc = export_from_config(cfg, dt=args.dt, method=args.method)
            label = cfg.name or str(src)
    out.parent.mkdir(parents=True, exist_ok=True)
    digest = write_artifact(doc, out)
    print(f"{label}: {doc['controller']['kind']} ({doc['actuator']['mode']}), "
          f"dt {args.dt:g} s -> {out} (sha256 {digest[:12]})")
    return 0


def _cmd_emulate(args) -> int:
    import dataclasses as dc

    import numpy as np

    from jaxacrobot.config import ConfigError
    from jaxacrobot.emulator import Emulator, Link
    from jaxacrobot.emulator.config import load_emulator_config
    from jaxacrobot.emulator.server import serve_udp

    _setup_jax()
    with _usage_errors(ConfigError):
        cfg = load_emulator_config(args.config)
    over = {k: v for k, v in (("port", args.port), ("runtime_port", args.peer_port),
                              ("duration_s", args.duration)) if v is not None}
    cfg = dc.replace(cfg, **over)
    if not 0 <= cfg.port <= 65535 or not 0 < cfg.runtime_port <= 65535:
        raise UsageError("--port/--peer-port: not a port number")
    p = cfg.robot()
    emu = Emulator(p, cfg.initial_state(p), cfg.dt, mode=cfg.mode, faults=cfg.faults,
                   seed=cfg.seed, substeps=cfg.substeps)
    link = Link(cfg.faults, np.random.default_rng(cfg.seed + 1))
    emu.warm_up()  # jit-compile before the handshake

    def ready(addr):
        print(json.dumps({"event": "ready", "bind": list(addr),
                          "peer": [cfg.host, cfg.runtime_port]}), flush=True)

    with _usage_errors(OSError, TimeoutError):
        res = serve_udp(emu, link, bind=(cfg.host, cfg.port), peer=(cfg.host, cfg.runtime_port),
                        duration_s=cfg.duration_s, pacing=cfg.pacing, on_ready=ready)
    if args.log:
        np.savez(args.log, **res["log"])
    print(json.dumps({"event": "stopped", **res["stats"]}), flush=True)
    return 0


def _build_parser() -> argparse.ArgumentParser:
    from jaxacrobot import __version__

    parser = _Parser(prog="jaxacrobot", description="Balance control of the (wheeled) Acrobot in JAX.")
    parser.add_argument("--version", action="version", version=f"jaxacrobot {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    info = sub.add_parser("info", help="parameters, upright linearization and LQR gain of a model")
    info.add_argument("--model", choices=["spong", "wheeled", "robot"], required=True, help="model preset")
    info.add_argument("--r", type=float, default=None, help="wheel radius in m (wheeled only; default 0.625)")
    info.add_argument("--json", action="store_true", help="print JSON instead of text")
    info.set_defaults(func=_cmd_info)

    roa = sub.add_parser("roa", help="region-of-attraction map of one config")
    roa.add_argument("config", help="experiment config (TOML)")
    roa.add_argument("--out", required=True, help="output directory: roa.json, roa.png, config.toml")
    roa.set_defaults(func=_cmd_roa)

    resp = sub.add_parser("response", help="Fig. 9-style time response of a config's closed loop to a push")
    resp.add_argument("config", help="experiment config (TOML), as for roa")
    resp.add_argument("--out", required=True, help="output directory: response.json, response.png, config.toml")
    resp.add_argument("--push", type=float, default=0.5, help="initial link-1 velocity, rad/s (default 0.5)")
    resp.add_argument("--duration", type=float, default=5.0, help="simulated time, s (default 5)")
    resp.set_defaults(func=_cmd_response)

    syn = sub.add_parser("synth", help="H-infinity synthesis of a config, with maps against the robot LQRs")
    syn.add_argument("config", help="synth config (TOML), e.g. experiments/configs/hinf_robot.toml")
    syn.add_argument("--out", required=True, help="output directory: controller.json, Bode plots, maps/, summary")
    syn.set_defaults(func=_cmd_synth)

    tn = sub.add_parser("tune", help="gradient-based tuning of a design, verified by exact ROA counts")
    tn.add_argument("config", help="tuning config (TOML), e.g. experiments/configs/tune_lqr_spong.toml")
    tn.add_argument("--out", required=True, help="output directory: result.json, history.csv, figures")
    tn.set_defaults(func=_cmd_tune)

    rep = sub.add_parser("reproduce", help="every paper ROA map (Figs. 2, 3 and the r = 3/4 m LQR)")
    rep.add_argument("--out", required=True, help="output directory, one folder per config")
    rep.add_argument("--configs", default=None, help="folder of the paper configs (default: experiments/configs)")
    rep.set_defaults(func=_cmd_reproduce)

    exp = sub.add_parser("export", help="runtime controller artifact (JSON) of a robot config, synth or tune result")
    exp.add_argument("source", help="a robot config (TOML, as for roa), a synth controller.json, a tune "
                                    "result.json, or the output directory of either")
    exp.add_argument("--out", required=True, help="artifact file to write, e.g. controller.json")
    exp.add_argument("--set-point", type=float, default=None,
                     help="synth results: set point q1 in deg (default: the only one listed)")
    exp.add_argument("--reduced", action="store_true", help="synth results: the reduced controller")
    exp.add_argument("--mode", default=None, help="pneumatic|torque (default: pneumatic with an actuator)")
    exp.add_argument("--dt", type=float, default=0.001, help="controller period, s (default 0.001)")
    exp.add_argument("--method", default="zoh", help="discretization of a dynamic controller: zoh|tustin")
    exp.set_defaults(func=_cmd_export)

    emu = sub.add_parser("emulate", help="play the robot over the runtime's UDP protocol")
    emu.add_argument("config", help="emulator config (TOML): set point, faults, seed, duration")
    emu.add_argument("--port", type=int, default=None, help="the robot's UDP port (default: config)")
    emu.add_argument("--peer-port", type=int, default=None, help="the runtime's UDP port (default: config)")
    emu.add_argument("--duration", type=float, default=None, help="robot time to run, s (default: config)")
    emu.add_argument("--log", default=None, help="write the per-period log (.npz)")
    emu.set_defaults(func=_cmd_emulate)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    parser = _build_parser()
    try:
        args = parser.parse_args(argv)
        return args.func(args)
    except UsageError as err:
        print(f"jaxacrobot: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
