"""Runs over several processes (jax.distributed on localhost CPU processes, Gloo collectives).

Reference: the same computation in one process with as many devices as the processes hold
together (one each here), so the initial conditions are split into the same queues and the
surrogate's training grid into the same shards; the outcomes must be identical, bit for bit.
"""

import json
import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from jaxacrobot.distributed import Cluster, resolve

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "experiments" / "configs"


# ------------------------------------------------------------------ where the processes come from


def test_resolve_single_process_by_default():
    assert resolve(environ={}) is None
    assert resolve(environ={"SLURM_JOB_ID": "7", "SLURM_NTASKS": "4"}) is None  # a batch script, not srun
    assert resolve(environ={"SLURM_STEP_NUM_TASKS": "1"}) is None
    assert resolve(environ={"JAX_COORDINATOR_ADDRESS": "h:1", "JAX_NUM_PROCESSES": "1", "JAX_PROCESS_ID": "0"}) is None


def test_resolve_flags_environment_and_launchers():
    assert resolve("node1:1234", 4, 3, environ={}) == Cluster("node1:1234", 4, 3, "flags")
    env = {"JAX_COORDINATOR_ADDRESS": "10.0.0.1:999", "JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": "1"}
    assert resolve(environ=env) == Cluster("10.0.0.1:999", 2, 1, "environment")
    assert resolve("h:5", 2, 0, environ=env).source == "flags"  # the flags win
    assert resolve(environ={"SLURM_STEP_NUM_TASKS": "8"}) == Cluster(None, None, None, "slurm")
    assert resolve(environ={"OMPI_COMM_WORLD_SIZE": "2"}) == Cluster(None, None, None, "openmpi")
    assert resolve(environ={"SLURM_STEP_NUM_TASKS": "8", "JAXACROBOT_DISTRIBUTED": "0"}) is None


@pytest.mark.parametrize("args, env, name", [
    (("h:1", 2, None), {}, "--process-id"),
    ((None, 2, 0), {}, "--coordinator"),
    (("h", 2, 0), {}, "--coordinator"),
    (("h:0", 2, 0), {}, "--coordinator"),
    (("h:70000", 2, 0), {}, "--coordinator"),
    (("h:1", 0, 0), {}, "--num-processes"),
    (("h:1", 2, 2), {}, "--process-id"),
    (("h:1", 2, -1), {}, "--process-id"),
    ((None, None, None), {"JAX_COORDINATOR_ADDRESS": "h:1"}, "JAX_NUM_PROCESSES"),
    ((None, None, None), {"JAX_COORDINATOR_ADDRESS": "h:1", "JAX_NUM_PROCESSES": "2"}, "JAX_PROCESS_ID"),
    ((None, None, None), {"JAX_COORDINATOR_ADDRESS": "h:1", "JAX_NUM_PROCESSES": "two", "JAX_PROCESS_ID": "0"},
     "JAX_NUM_PROCESSES"),
    ((None, None, None), {"JAX_COORDINATOR_ADDRESS": "h:1", "JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": "5"},
     "JAX_PROCESS_ID"),
])
def test_resolve_bad_values_name_them(args, env, name):
    with pytest.raises(ValueError, match=name):
        resolve(*args, environ=env)


@pytest.mark.parametrize("flags, name", [
    (["--coordinator", "localhost", "--num-processes", "2", "--process-id", "0"], "--coordinator"),
    (["--coordinator", "localhost:1", "--num-processes", "2", "--process-id", "2"], "--process-id"),
    (["--coordinator", "localhost:1", "--num-processes", "2"], "--process-id"),
])
def test_cli_bad_process_flags_exit_2(tmp_path, flags, name):
    out = tmp_path / "out"
    run = subprocess.run([sys.executable, "-m", "jaxacrobot", "roa", str(CONFIGS / "fig2_spong_lqr.toml"),
                          "--out", str(out), *flags], capture_output=True, text=True, timeout=120)
    assert run.returncode == 2, run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and name in lines[0], run.stderr
    assert not out.exists()


# ------------------------------------------------------------------ two processes against one


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(devices: int) -> dict:
    env = dict(os.environ)
    env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices}"
    env["JAXACROBOT_DISTRIBUTED"] = "0"  # whatever launched the suite: only the flags start processes
    env.pop("JAX_COORDINATOR_ADDRESS", None)
    return env


def _together(commands: list[list[str]], timeout: float = 900) -> list[subprocess.CompletedProcess]:
    """Start every command at once (the processes of one run) and wait for all of them."""
    procs = [subprocess.Popen(c, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(1))
             for c in commands]
    try:
        outs = [p.communicate(timeout=timeout) for p in procs]
    finally:
        for p in procs:
            p.kill()
    return [subprocess.CompletedProcess(c, p.returncode, o, e) for c, p, (o, e) in zip(commands, procs, outs)]


def _flags(port: int, n: int, i: int) -> list[str]:
    return ["--coordinator", f"127.0.0.1:{port}", "--num-processes", str(n), "--process-id", str(i)]


def test_two_processes_draw_the_one_process_map(tmp_path):
    cfg = str(CONFIGS / "fig2_spong_lqr.toml")
    one = subprocess.run([sys.executable, "-m", "jaxacrobot", "roa", cfg, "--out", str(tmp_path / "one")],
                         capture_output=True, text=True, env=_env(2), timeout=900)
    assert one.returncode == 0, one.stderr
    port = _free_port()
    runs = _together([[sys.executable, "-m", "jaxacrobot", "roa", cfg, "--out", str(tmp_path / f"p{i}"),
                       *_flags(port, 2, i)] for i in range(2)])
    for r in runs:
        assert r.returncode == 0, r.stderr[-3000:]
    ref = json.loads((tmp_path / "one" / "roa.json").read_text())
    got = json.loads((tmp_path / "p0" / "roa.json").read_text())
    assert got["devices"] == ref["devices"] == 2
    assert got["count"] == ref["count"] == 107  # the paper's Fig. 2 count (docs/paper.md)
    assert got["converged"] == ref["converged"]
    assert not (tmp_path / "p1").exists()  # process 1 writes nothing
    # the result line comes from process 0 only (Gloo's own connection notice aside)
    assert "107/1369 converged" in runs[0].stdout and "converged" not in runs[1].stdout


_OBJECTIVE = textwrap.dedent("""
    import json, sys
    import numpy as np
    from jaxacrobot import xla
    xla.configure(options=False)
    import jax
    jax.config.update("jax_enable_x64", True)
    from jaxacrobot import distributed
    if len(sys.argv) > 1:
        distributed.initialize(distributed.resolve(sys.argv[1], 2, int(sys.argv[2])))
    from jaxacrobot.drivers.tune import TuneSpec, build_problem
    from jaxacrobot.spec import load_toml
    from jaxacrobot.tune.optimize import evaluate_fn
    from jaxacrobot.tune.verify import exact_counts
    spec = load_toml(TuneSpec, {cfg!r}, ())
    problem = build_problem(spec)
    par = problem.parametrization
    th = tuple(jax.numpy.asarray(v) for v in par.init())
    ev = evaluate_fn(problem)(th, jax.numpy.asarray(0.5), jax.numpy.zeros(1))
    box = np.asarray(par.bounds())
    thetas = box[:, 0] + np.random.default_rng(3).uniform(size=(3, box.shape[0])) * (box[:, 1] - box[:, 0])
    res = exact_counts(problem, np.vstack([np.asarray(par.init())[None], thetas]), spec.grid)
    print(json.dumps({{"devices": jax.device_count(), "soft": float(ev.soft).hex(), "hard": float(ev.hard).hex(),
                      "count": res.count.tolist(), "feasible": res.feasible.tolist()}}))
""")


def test_two_processes_compute_the_one_process_objective_and_counts(tmp_path):
    script = tmp_path / "objective.py"
    script.write_text(_OBJECTIVE.format(cfg=str(CONFIGS / "tune_lqr_spong.toml")))
    one = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=_env(2), timeout=900)
    assert one.returncode == 0, one.stderr[-3000:]
    port = _free_port()
    runs = _together([[sys.executable, str(script), f"127.0.0.1:{port}", str(i)] for i in range(2)])
    ref = json.loads(one.stdout.strip().splitlines()[-1])
    assert ref["devices"] == 2 and sum(ref["feasible"]) >= 2
    for r in runs:
        assert r.returncode == 0, r.stderr[-3000:]
        assert json.loads(r.stdout.strip().splitlines()[-1]) == ref  # bit for bit (floats as hex)


def test_two_processes_run_one_budgeted_tuner(tmp_path):
    """A budgeted method decides on process 0's clock everywhere: both processes stop together
    and only process 0 writes the result."""
    cfg = str(CONFIGS / "tune_lqr_spong.toml")
    port = _free_port()
    runs = _together([[sys.executable, "-m", "jaxacrobot", "tune", cfg, "--out", str(tmp_path / f"p{i}"),
                       "--method", "random", "--budget-s", "15", *_flags(port, 2, i)] for i in range(2)])
    for r in runs:
        assert r.returncode == 0, r.stderr[-3000:]
    doc = json.loads((tmp_path / "p0" / "result.json").read_text())
    assert doc["method"]["name"] == "random" and doc["method"]["simulations"] > 0
    assert doc["count"] is not None
    assert not (tmp_path / "p1").exists()


def test_two_processes_estimate_the_one_process_volume(tmp_path):
    cfg = str(CONFIGS / "volume_spong.toml")
    small = ["--samples", "1024", "--set", "volume.replicates=8", "--set", "volume.slice_points=4"]
    one = subprocess.run([sys.executable, "-m", "jaxacrobot", "volume", cfg, "--out", str(tmp_path / "one"), *small],
                         capture_output=True, text=True, env=_env(2), timeout=900)
    assert one.returncode == 0, one.stderr[-3000:]
    port = _free_port()
    runs = _together([[sys.executable, "-m", "jaxacrobot", "volume", cfg, "--out", str(tmp_path / f"p{i}"), *small,
                       *_flags(port, 2, i)] for i in range(2)])
    for r in runs:
        assert r.returncode == 0, r.stderr[-3000:]
    ref = json.loads((tmp_path / "one" / "volume.json").read_text())
    got = json.loads((tmp_path / "p0" / "volume.json").read_text())
    for key in ("fraction", "ci95", "replicate_fractions", "hits", "history", "certified_early"):
        assert got[key] == ref[key], key
    assert got["slices"]["converged"] == ref["slices"]["converged"]
    assert not (tmp_path / "p1").exists()
