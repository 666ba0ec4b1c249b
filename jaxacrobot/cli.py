"""The ``jaxacrobot`` command.

Every subcommand is a thin main: parse, load the config into its spec, call one driver, write
its outputs. Bad arguments exit with status 2 and a single line on stderr naming the problem;
no traceback reaches the user, and nothing is written.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
from pathlib import Path

__all__ = ["main", "UsageError", "PAPER_CONFIGS", "paper_configs_dir"]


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


#: whether this command keeps its compiled programs in the persistent cache (``--no-cache``: no)
_CACHE = [True]
#: the processes this command runs in (jaxacrobot.distributed.Cluster; None: this one alone)
_CLUSTER = [None]


def _setup_jax(sweep_options: bool = True, host_devices: bool = True) -> None:
    # Entry points own global configuration: analysis runs in float64, and on CPU every
    # core is a JAX device so sweeps shard over all of them. The CPU compiler options of
    # jaxacrobot.xla (multi-output fusion, small loops as one function) make the sweep's
    # step faster; they must be set before JAX starts. Two programs take XLA many minutes
    # and gigabytes to compile under them: the emulator's one-state valve-driven stepper
    # and the tuning gradient, so `emulate` and `tune` start without them (xla.py).
    from jaxacrobot import xla

    if "jax" not in sys.modules and (sweep_options or host_devices):
        xla.configure(host_devices=xla.cpu_cores() if host_devices else None, options=sweep_options)
    import jax

    jax.config.update("jax_enable_x64", True)
    if _CACHE[0]:
        from jaxacrobot.cache import enable_compilation_cache
        from jaxacrobot.drivers import memo

        # deterministic results (certificates, rest points) are kept beside the programs, and
        # like them not when the user's JAX_ENABLE_COMPILATION_CACHE=false turns caching off
        memo.enable(enable_compilation_cache() is not None)
    if _CLUSTER[0] is not None:  # before the first computation: every device of every process
        from jaxacrobot.distributed import initialize

        initialize(_CLUSTER[0])


def _say(line: str) -> None:
    """Print a command's result line (process 0 only, when several processes run it)."""
    from jaxacrobot.distributed import is_writer

    if is_writer():
        print(line, flush=True)


def _load(cls, path, overrides=()):
    """A config file loaded into its spec class, errors as UsageError."""
    from jaxacrobot.spec import ConfigError, load_toml

    with _usage_errors(ConfigError):
        return load_toml(cls, path, tuple(overrides or ()))


def _write(out_dir, files: dict) -> None:
    from jaxacrobot.drivers.output import write_outputs

    with _usage_errors(ValueError):
        write_outputs(out_dir, files)


def _cmd_info(args) -> int:
    _setup_jax()
    from jaxacrobot.drivers.info import format_info, format_robot, info_report, robot_report
    from jaxacrobot.model.presets import spong, wheeled

    if args.model != "wheeled" and args.r is not None:
        raise UsageError("--r applies only to --model wheeled")
    if args.model == "robot":
        rep = robot_report()
        print(json.dumps(rep, indent=2) if args.json else format_robot(rep))
        return 0
    if args.model == "spong":
        p, name = spong(), "spong"
    else:
        try:
            p = wheeled(0.625 if args.r is None else args.r)
        except ValueError as err:
            raise UsageError(f"--r: {err}") from None
        name = f"wheeled (r = {p.r:g} m)"
    rep = {"model": args.model, **info_report(p)}
    print(json.dumps(rep, indent=2) if args.json else format_info(name, rep))
    return 0


def _with_bar(label: str, unit: str, run, proof: str | None = None):
    """``run(progress=...)`` with a progress bar on a terminal, bad input as a UsageError (e.g. no
    stabilizing design at this set point). Without a bar to draw the sweep runs without its
    progress callback: a program with host callbacks is never stored in the persistent
    compilation cache. ``proof``: the label of a second bar, over the layers of a layered proof,
    passed as ``run(progress=..., proof_progress=...)``."""
    from jaxacrobot.drivers.output import Progress

    bar = Progress(label, unit=unit)
    second = None if proof is None else Progress(proof, unit="layers")
    try:
        with _usage_errors(ValueError):
            if second is None:
                return run(progress=bar if bar.enabled else None)
            return run(progress=bar if bar.enabled else None, proof_progress=second if second.enabled else None)
    finally:
        bar.close()
        if second is not None:
            second.close()


def _run_map(spec, out_dir, label: str, args) -> dict:
    from jaxacrobot.drivers import figures
    from jaxacrobot.drivers.output import json_bytes
    from jaxacrobot.drivers.roa import run_roa
    from jaxacrobot.spec import dump, to_toml

    # matplotlib imports in a thread while the devices sweep (and hold no GIL), not before
    doc = _with_bar(label, "initial conditions",
                    lambda progress, **kw: run_roa(spec, progress=progress, before_sweep=figures.prefetch, **kw),
                    proof=f"proof {spec.name or label}" if spec.proof.kind == "layers" else None)
    doc["provenance"] = _provenance(args, hinf=doc["design"]["kind"] == "hinf")
    _write(out_dir, {
        "roa.json": json_bytes(doc),
        "roa.png": lambda path: figures.plot_map(doc, path),
        "config.toml": to_toml(dump(spec)).encode(),
    })
    return doc


def _summary(doc: dict) -> str:
    frag = "" if not doc.get("fragile_count") else (f", {doc['fragile_count']} fragile: "
                                                    f"{doc['count_range'][0]}-{doc['count_range'][1]}")
    return (f"{doc['name'] or 'roa'}: {doc['count']}/{doc['total']} converged{frag} "
            f"({doc['sweep_s']:.2f} s sweep, {doc['devices']} device(s))")


def _velocity_overrides(text: str | None) -> list[str]:
    """``--velocity Q1DOT,Q2DOT`` (rad/s) as ``grid.*`` overrides."""
    if text is None:
        return []
    import math

    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        v = []
    if len(v) != 2 or not all(math.isfinite(x) for x in v):
        raise UsageError(f"--velocity: expected Q1DOT,Q2DOT in rad/s (e.g. 1.0,0), got {text!r}")
    return [f"grid.q1dot_rad_s={v[0]!r}", f"grid.q2dot_rad_s={v[1]!r}"]


def _cmd_roa(args) -> int:
    overrides = list(args.set or ()) + _velocity_overrides(args.velocity)
    _setup_jax()
    from jaxacrobot.drivers.roa import RoaSpec

    spec = _load(RoaSpec, args.config, overrides)
    _prefetch_provenance()
    doc = _run_map(spec, args.out, f"roa {spec.name or args.config}", args)
    _say(_summary(doc))
    return 0


def _cmd_volume(args) -> int:
    overrides = list(args.set or ())
    if args.samples is not None:
        overrides.append(f"volume.samples={args.samples}")
    _setup_jax()
    from jaxacrobot.drivers import figures
    from jaxacrobot.drivers.output import json_bytes
    from jaxacrobot.drivers.volume import VolumeSpec, run_volume
    from jaxacrobot.spec import dump, to_toml

    spec = _load(VolumeSpec, args.config, overrides)
    samples_tmp = _samples_folder(args.out) if args.save_samples else None  # a bad --out: before anything starts
    try:
        _prefetch_provenance()
        figures.prefetch()
        doc = _with_bar(f"volume {spec.name or args.config}", "samples",
                        lambda progress, **kw: run_volume(spec, progress=progress, samples_dir=samples_tmp, **kw),
                        proof=f"proof {spec.name or args.config}" if spec.proof.kind == "layers" else None)
        doc["provenance"] = _provenance(args, hinf=doc["design"]["kind"] == "hinf")
        files = {"volume.json": json_bytes(doc),
                 "volume_history.png": lambda path: figures.plot_volume_history(doc, path),
                 "config.toml": to_toml(dump(spec)).encode()}
        if doc["slices"] is not None:
            files["volume_slices.png"] = lambda path: figures.plot_volume_slices(doc, path)
        if samples_tmp is not None:  # the streamed files move into place with the others
            for name in doc["sample_files"]["files"]:
                files[f"samples/{name}"] = lambda path, src=samples_tmp / name: os.replace(src, path)
        _write(args.out, files)
    finally:
        if samples_tmp is not None:
            import shutil

            shutil.rmtree(samples_tmp, ignore_errors=True)
    lo, hi = doc["ci95"]
    _say(f"{doc['name'] or 'volume'}: fraction {doc['fraction']:.4f} [{lo:.4f}, {hi:.4f}] (95 %) of the box, "
         f"{doc['samples']} samples ({doc['elapsed_s']:.1f} s)")
    return 0


def _samples_folder(out_dir):
    """A temporary folder beside ``--out`` that per-sample files stream into (process 0 only;
    None on the others), moved into ``--out/samples/`` with the other outputs."""
    from jaxacrobot.drivers.output import staging_folder

    try:
        return staging_folder(out_dir, "samples")
    except ValueError as err:
        raise UsageError(str(err)) from None


def _cmd_response(args) -> int:
    _setup_jax()
    from jaxacrobot.drivers import figures
    from jaxacrobot.drivers.output import json_bytes
    from jaxacrobot.drivers.roa import RoaSpec, response_document
    from jaxacrobot.spec import dump, to_toml

    spec = _load(RoaSpec, args.config, args.set)

    with _usage_errors(ValueError):
        doc = response_document(spec, push_q1dot=args.push, duration_s=args.duration)
    _write(args.out, {
        "response.json": json_bytes(doc, indent=None),
        "response.png": lambda path: figures.plot_response(doc, path),
        "config.toml": to_toml(dump(spec)).encode(),
    })
    print(f"{doc['name'] or 'response'}: push {args.push:g} rad/s, "
          f"{'stays up' if doc['stays_up'] else 'does not recover'} after {args.duration:g} s")
    return 0


def _provenance(args, hinf: bool) -> dict:
    """The ``"provenance"`` entry of the result files this command writes."""
    from jaxacrobot.drivers.provenance import record

    with _usage_errors(RuntimeError):
        return record(" ".join(["jaxacrobot", *args.argv]), hinf=hinf)


def _prefetch_provenance() -> None:
    from jaxacrobot.drivers.provenance import prefetch

    prefetch()


def _cmd_fingerprint(args) -> int:
    _setup_jax()
    from jaxacrobot.drivers.provenance import compute_fingerprint, fingerprint

    print(compute_fingerprint() if args.no_cache else fingerprint())
    return 0


_TUNE_METHODS = ("recommended", "gradient", "random", "cmaes", "nelder_mead", "recommended_no_gradient")


def _tune_method_args(args) -> tuple[str, float, int] | None:
    """``(method, budget_s, seed)`` of ``tune --method``, validated; None without ``--method``."""
    import importlib.util
    import math

    if args.method is None:
        for flag, value in (("--budget-s", args.budget_s), ("--seed", args.seed)):
            if value is not None:
                raise UsageError(f"{flag}: applies with --method")
        return None
    if args.method not in _TUNE_METHODS:
        raise UsageError(f"--method: expected one of {', '.join(_TUNE_METHODS)}, got {args.method!r}")
    budget = 120.0 if args.budget_s is None else args.budget_s
    if not (math.isfinite(budget) and budget > 0):
        raise UsageError(f"--budget-s: must be a finite number of seconds > 0, got {args.budget_s!r}")
    seed = 0 if args.seed is None else args.seed
    if seed < 0:
        raise UsageError(f"--seed: expected an integer >= 0, got {seed}")
    if args.method in ("cmaes", "recommended", "recommended_no_gradient") and importlib.util.find_spec("cma") is None:
        raise UsageError(f"--method: {args.method} needs the cma package (pip install 'jaxacrobot[bench]')")
    return args.method, float(budget), int(seed)


def _cmd_tune(args) -> int:
    method = _tune_method_args(args)
    _setup_jax(sweep_options=False)
    from jaxacrobot.drivers.tune import TuneSpec, run_method_tune, run_tune

    spec = _load(TuneSpec, args.config, args.set)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out: {out} exists and is not a directory")
    if method is not None:
        with _usage_errors(ValueError):
            doc, files = run_method_tune(spec, *method)
        _write(out, files)
        m = doc["method"]
        found = f"exact count {doc['count'] or 'none found'}"
        if "volume" in doc:
            vol = doc["volume"]
            fmt = lambda e: f"{e['fraction']:.4f} [{e['ci95'][0]:.4f}, {e['ci95'][1]:.4f}]"
            found = (f"volume {fmt(vol['reported'])} (start {fmt(vol['start'])})" if "reported" in vol
                     else "no design found")
        paid = f"{m['simulations']} simulations"
        if "certified" in doc:
            cert = doc["certified"]
            share = lambda e: "infeasible" if e["fraction"] is None else f"{e['fraction']:.4g}"
            found = (f"certified share {share(cert['reported'])} (start {share(cert['start'])})" if "reported" in cert
                     else "no design found")
            paid = f"{m['certificates']} certificates"
        _say(f"tune {args.config}: {m['name']} (seed {m['seed']}, {m['wall_s']:.1f} s of {m['budget_s']:g} s, "
             f"{paid}): {found} -> {args.out}")
        return 0
    _prefetch_provenance()
    with _usage_errors(ValueError):
        doc = run_tune(spec, out, provenance=_provenance(args, hinf=spec.controller.kind == "hinf"))
    before, after = doc.get("count_before"), doc.get("count_after")
    _say(f"tune {args.config}: exact count {before} -> {after} of {doc.get('total')} -> {args.out}")
    return 0


def _cmd_synth(args) -> int:
    _setup_jax()
    from jaxacrobot.drivers.output import Progress
    from jaxacrobot.drivers.synth import SynthSpec, run_synth

    spec = _load(SynthSpec, args.config, args.set)
    _prefetch_provenance()
    with _usage_errors(ValueError):
        summary, files = run_synth(spec, log=_say,
                                   progress_factory=lambda label: Progress(label, unit="initial conditions"),
                                   provenance=_provenance(args, hinf=True))
    _write(args.out, files)
    _say(f"synth {spec.name or args.config}: gamma {summary['gamma']:.4g}, {len(summary['maps'])} maps -> {args.out}")
    return 0


def paper_configs_dir() -> Path:
    """experiments/configs of the source tree this package runs from (editable install)."""
    return Path(__file__).resolve().parents[1] / "experiments" / "configs"


PAPER_CONFIGS = ("fig2_spong_lqr", "fig2_xin_kaneda", "fig3_wheel_r0.625", "fig3_wheel_r0.6875", "wheel_r0.75_lqr")


def _cmd_reproduce(args) -> int:
    cdir = Path(args.configs) if args.configs else paper_configs_dir()
    paths = [cdir / f"{name}.toml" for name in PAPER_CONFIGS]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise UsageError(f"--configs: missing {', '.join(missing)}")
    _setup_jax()
    from jaxacrobot.drivers.output import json_bytes
    from jaxacrobot.drivers.roa import RoaSpec

    specs = [(p.stem, _load(RoaSpec, p)) for p in paths]  # all validated before any run
    _prefetch_provenance()
    rows = []
    for stem, spec in specs:
        doc = _run_map(spec, Path(args.out) / stem, f"reproduce {stem}", args)
        _say(_summary(doc))
        rows.append({"config": stem, "count": doc["count"], "total": doc["total"], "sweep_s": doc["sweep_s"]})
    _write(args.out, {"summary.json": json_bytes(rows)})
    return 0


def _cmd_export(args) -> int:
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
    _setup_jax()
    from jaxacrobot.drivers.export import export_from_result, export_from_spec
    from jaxacrobot.drivers.roa import RoaSpec
    from jaxacrobot.runtime import write_artifact

    result = spec = None
    if src.suffix == ".json":
        try:
            result = json.loads(src.read_text())
        except OSError as err:
            raise UsageError(f"{src}: cannot read ({err.strerror})") from None
        except json.JSONDecodeError as err:
            raise UsageError(f"{src}: invalid JSON ({err})") from None
    else:
        if args.set_point is not None or args.reduced or args.mode is not None:
            raise UsageError("--set-point/--reduced/--mode: apply to synth or tune results (JSON), "
                             "a config states them itself")
        spec = _load(RoaSpec, src, args.set)
    with _usage_errors(ValueError):
        if result is not None:
            doc = export_from_result(result, set_point_deg=args.set_point, reduced=args.reduced, mode=args.mode,
                                     dt=args.dt, method=args.method)
            label = result.get("name") or str(src)
        else:
            doc = export_from_spec(spec, dt=args.dt, method=args.method)
            label = spec.name or str(src)
    out.parent.mkdir(parents=True, exist_ok=True)
    digest = write_artifact(doc, out)
    print(f"{label}: {doc['controller']['kind']} ({doc['actuator']['mode']}), "
          f"dt {args.dt:g} s -> {out} (sha256 {digest[:12]})")
    return 0


def _cmd_emulate(args) -> int:
    overrides = list(args.set or ())
    for key, value in (("network.port", args.port), ("network.runtime_port", args.peer_port),
                       ("emulator.duration_s", args.duration)):
        if value is not None:
            overrides.append(f"{key}={value}")
    _setup_jax(sweep_options=False, host_devices=False)
    import numpy as np

    from jaxacrobot.drivers.emulate import EmulatorSpec, run_emulate

    spec = _load(EmulatorSpec, args.config, overrides)
    n = spec.network

    def ready(addr):
        print(json.dumps({"event": "ready", "bind": list(addr), "peer": [n.host, n.runtime_port]}), flush=True)

    with _usage_errors(OSError, TimeoutError):
        res = run_emulate(spec, on_ready=ready)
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

    def with_set(p):
        p.add_argument("--set", action="append", metavar="KEY=VALUE",
                       help="override any config key, e.g. --set model.r=0.7 --set controller.R=0.5 (repeatable)")
        return with_cache(p)

    def with_processes(p):
        g = p.add_argument_group("several processes (jax.distributed; docs/scaling.md)")
        g.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                       help="process 0's address and a free port; every process names the same")
        g.add_argument("--num-processes", type=int, default=None, metavar="N", help="processes that run this command")
        g.add_argument("--process-id", type=int, default=None, metavar="I",
                       help="this process, 0..N-1 (process 0 writes --out)")
        return p

    def with_cache(p):
        p.add_argument("--no-cache", action="store_true",
                       help="compile every program afresh (skip the persistent compilation cache)")
        return p

    info = with_cache(sub.add_parser("info", help="parameters, upright linearization and LQR gain of a model"))
    info.add_argument("--model", choices=["spong", "wheeled", "robot"], required=True, help="model preset")
    info.add_argument("--r", type=float, default=None, help="wheel radius in m (wheeled only; default 0.625)")
    info.add_argument("--json", action="store_true", help="print JSON instead of text")
    info.set_defaults(func=_cmd_info)

    roa = with_processes(with_set(sub.add_parser("roa", help="region-of-attraction map of one config")))
    roa.add_argument("config", help="experiment config (TOML)")
    roa.add_argument("--out", required=True, help="output directory: roa.json, roa.png, config.toml")
    roa.add_argument("--velocity", default=None, metavar="Q1DOT,Q2DOT",
                     help="every run's initial velocities, rad/s (default: the config's, zero)")
    roa.set_defaults(func=_cmd_roa)

    vol = with_processes(with_set(sub.add_parser("volume", help="basin volume of a box of initial states "
                                                                "(velocities too), with a 95%% interval")))
    vol.add_argument("config", help="ROA config with a [volume] table, e.g. experiments/configs/volume_spong.toml")
    vol.add_argument("--out", required=True, help="output directory: volume.json, figures, config.toml")
    vol.add_argument("--samples", type=int, default=None, help="initial states in all (default: the config's)")
    vol.add_argument("--save-samples", action="store_true",
                     help="also write every sample's offsets and outcome to --out/samples/*.npy (streamed to disk)")
    vol.set_defaults(func=_cmd_volume)

    resp = with_set(sub.add_parser("response", help="Fig. 9-style time response of a config's closed loop to a push"))
    resp.add_argument("config", help="experiment config (TOML), as for roa")
    resp.add_argument("--out", required=True, help="output directory: response.json, response.png, config.toml")
    resp.add_argument("--push", type=float, default=0.5, help="initial link-1 velocity, rad/s (default 0.5)")
    resp.add_argument("--duration", type=float, default=5.0, help="simulated time, s (default 5)")
    resp.set_defaults(func=_cmd_response)

    syn = with_set(sub.add_parser("synth", help="H-infinity synthesis of a config, with maps against the robot LQRs"))
    syn.add_argument("config", help="synth config (TOML), e.g. experiments/configs/hinf_robot.toml")
    syn.add_argument("--out", required=True, help="output directory: controller.json, Bode plots, maps/, summary")
    syn.set_defaults(func=_cmd_synth)

    tn = with_processes(with_set(sub.add_parser("tune", help="gradient-based tuning of a design, verified by exact "
                                                             "ROA counts")))
    tn.add_argument("config", help="tuning config (TOML), e.g. experiments/configs/tune_lqr_spong.toml")
    tn.add_argument("--out", required=True, help="output directory: result.json, history.csv, figures")
    tn.add_argument("--method", default=None,
                    help="run one tuner within a wall-clock budget instead: " + ", ".join(_TUNE_METHODS)
                    + " (result.json, trace.csv, config.toml)")
    tn.add_argument("--budget-s", type=float, default=None, help="with --method: wall-clock budget, s (default 120)")
    tn.add_argument("--seed", type=int, default=None, help="with --method: the tuner's seed (default 0)")
    tn.set_defaults(func=_cmd_tune)

    fp = sub.add_parser("fingerprint", help="the numerics fingerprint result files record (docs/results.md)")
    fp.add_argument("--no-cache", action="store_true",
                    help="compute it in this process instead of the cache (no compilation cache either)")
    fp.set_defaults(func=_cmd_fingerprint)

    rep = with_processes(with_cache(sub.add_parser("reproduce", help="every paper ROA map (Figs. 2, 3 and the "
                                                                     "r = 3/4 m LQR)")))
    rep.add_argument("--out", required=True, help="output directory, one folder per config")
    rep.add_argument("--configs", default=None, help="folder of the paper configs (default: experiments/configs)")
    rep.set_defaults(func=_cmd_reproduce)

    exp = with_set(sub.add_parser("export", help="runtime controller artifact (JSON) of a robot config, "
                                                 "synth or tune result"))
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

    emu = with_set(sub.add_parser("emulate", help="play the robot over the runtime's UDP protocol"))
    emu.add_argument("config", help="emulator config (TOML): set point, faults, seed, duration")
    emu.add_argument("--port", type=int, default=None, help="the robot's UDP port (default: config)")
    emu.add_argument("--peer-port", type=int, default=None, help="the runtime's UDP port (default: config)")
    emu.add_argument("--duration", type=float, default=None, help="robot time to run, s (default: config)")
    emu.add_argument("--log", default=None, help="write the per-period log (.npz)")
    emu.set_defaults(func=_cmd_emulate)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    # scipy's OpenBLAS, the LAPACK behind jaxlib's CPU kernels, rounds the H-infinity synthesis
    # differently with its thread count: one thread unless the user sets one, so that results do
    # not depend on the machine's core count. OpenBLAS reads it when numpy first loads.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    parser = _build_parser()
    try:
        argv = sys.argv[1:] if argv is None else list(argv)
        args = parser.parse_args(argv)
        args.argv = argv
        _CACHE[0] = not getattr(args, "no_cache", False)
        _CLUSTER[0] = None
        if hasattr(args, "coordinator"):  # the commands that can span processes
            from jaxacrobot.distributed import resolve

            with _usage_errors(ValueError):
                _CLUSTER[0] = resolve(args.coordinator, args.num_processes, args.process_id)
        return args.func(args)
    except UsageError as err:
        print(f"jaxacrobot: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
