"""Provenance of result files: a numerics fingerprint of the code that computed them.

A count in a result file is only as current as the arithmetic that produced it. The
**fingerprint** is a hash of a small canonical computation that runs every numerical layer
a map, a synthesis or a tuning result goes through: the closed-loop RK4 step of each plant
fidelity (Spong's Acrobot, the wheeled one, the robot's torque-lag and pneumatic plants,
with a model error) under each controller kind (a given gain, the LQRs of the Riccati
solver, the reduced H-infinity controller of the robot's synthesis), the sweep's own
program, the proven certificate and the rest-point solve. Its inputs are fixed; every
float of its outputs is hashed bit for bit, so any change of the arithmetic (a reordered
sum, another polynomial, a new solver) changes the fingerprint, while a change that leaves
every bit alone (a refactor, a new option, documentation) does not.

Every result file the CLI writes records it (``"provenance"``) when it is cached for the
installed code, or computes it first when ``JAXACROBOT_FINGERPRINT=1`` (``make results`` sets
it; ``jaxacrobot fingerprint`` computes and caches it); the test suite computes it afresh and
reports every committed result whose fingerprint differs as stale (``make results``
regenerates them).

The computation runs in a separate process with the CLI's configuration of JAX (float64,
the sweep's XLA options, one host device per core; :mod:`jaxacrobot.xla`), since compiler
options can move the last bit of a multiply-add: the same code gives one fingerprint
whichever command asks for it. The fingerprint has two parts, ``DYNAMICS.HINF``: the arithmetic of every map (plants,
controllers, the Riccati solver, the sweep, rest points, certificates) and that of the
H-infinity synthesis, so a change of the synthesis leaves the maps of the LQRs and given gains
current. It is cached on disk under the user's cache directory
(``JAXACROBOT_CACHE_DIR``, else ``$XDG_CACHE_HOME/jaxacrobot``, else ``~/.cache/jaxacrobot``),
keyed by a hash of the package's source files, the versions of JAX, jaxlib, numpy and scipy,
``XLA_FLAGS`` and the machine, so a second command pays nothing. A fingerprint belongs to a
machine type as much as to the code: another CPU can round differently.
"""

from __future__ import annotations

import concurrent.futures
import functools
import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxacrobot import __version__, xla
from jaxacrobot.cache import cache_dir
from jaxacrobot.control.designs import LQR, Gains, Hinf, paper_lqr
from jaxacrobot.drivers import memo
from jaxacrobot.drivers.memo import BLAS_THREAD_VARIABLES, source_hash
from jaxacrobot.drivers.roa import RoaSpec, setup
from jaxacrobot.model.equilibria import SetPoint
from jaxacrobot.model.plant import PlantSpec
from jaxacrobot.model.presets import robot, spong, wheeled
from jaxacrobot.roa.certificate import certify
from jaxacrobot.roa.grid import GridSpec, make_grid
from jaxacrobot.roa.rest import rest_point
from jaxacrobot.roa.sweep import DEFAULT_DT, Criteria, step_batch, sweep

__all__ = ["fingerprint", "cached_fingerprint", "compute_fingerprint", "requested", "source_hash", "prefetch", "record",
           "cache_dir"]

_PACKAGE = Path(__file__).resolve().parents[1]
_STEPS = 2000  # 1 s of the maps' RK4 step
_GRID = GridSpec((-60.0, 60.0, 40.0), (-60.0, 60.0, 40.0))  # 16 initial conditions


def _cases() -> list[tuple[str, RoaSpec]]:
    h = Hinf(q1_range_deg=(30.0, 60.0), points=7, margin=0.01, order=8)
    return [
        ("spong_gain", RoaSpec(model=spong(), controller=Gains((-242.52, -96.33, -104.59, -49.05)))),
        ("wheeled_lqr", RoaSpec(model=wheeled(0.625), controller=LQR((1.0, 1.0, 1.0, 1.0), 1.0))),
        ("robot_lag_lqr5", RoaSpec(model=robot(), controller=paper_lqr(5), setpoint=SetPoint(45.0),
                                   plant=PlantSpec("lag"))),
        ("robot_pneumatic_lqr4", RoaSpec(model=robot(), controller=paper_lqr(4), setpoint=SetPoint(45.0),
                                         plant=PlantSpec("pneumatic"))),
        ("robot_lag_hinf8_error", RoaSpec(model=robot(), controller=h, setpoint=SetPoint(45.0),
                                          plant=PlantSpec("lag", 1.2, 0.8))),
    ]


@functools.partial(jax.jit, static_argnums=3)
def _roll(plant, controller, comps, steps):
    return jax.lax.fori_loop(0, steps, lambda _, c: step_batch(plant, controller, c, DEFAULT_DT), comps)


def compute_fingerprint() -> str:
    """The fingerprint computed in this process, under its JAX configuration (float64 required):
    ``"DYNAMICS.HINF"``, two 16-digit hashes, of the maps' arithmetic (plants, the Riccati
    solver's LQRs, the sweep, rest points, certificates) and of the H-infinity synthesis
    (with its reduced controller's closed loop).

    Raises:
        ValueError: JAX is not in float64 mode.
    """
    if not jax.config.jax_enable_x64:
        raise ValueError("jax_enable_x64: the fingerprint is defined in float64")
    parts = {"dynamics": hashlib.sha256(), "hinf": hashlib.sha256()}
    for name, spec in _cases():
        digest = parts["hinf" if isinstance(spec.controller, Hinf) else "dynamics"]

        def add(tag, *arrays):
            digest.update((name + "/" + tag).encode())
            for a in arrays:
                digest.update(np.ascontiguousarray(np.asarray(a, dtype=np.float64)).tobytes())

        s = setup(spec)
        x0 = make_grid(s.x_eq, _GRID).x0
        comps = tuple(jnp.asarray(x0[:, i]) for i in range(x0.shape[1]))
        comps += tuple(jnp.zeros(x0.shape[0]) for _ in range(s.controller.state_size))
        add("controller", *jax.tree.leaves(s.controller))
        add("rollout", *_roll(s.plant, s.controller, comps, _STEPS))
        res = sweep(s.plant, s.controller, x0, dt=DEFAULT_DT, criteria=Criteria(horizon_s=2.0), devices=1)
        add("sweep", res.converged, res.diverged, res.decided_s)
        rest = rest_point(s.plant, s.controller, s.x_eq)
        add("rest", rest["xi"])
        if name in ("spong_gain", "robot_lag_lqr5"):
            cert = certify(s.plant, s.controller, s.x_eq, dt=DEFAULT_DT, tolerance_deg=5.0)
            add("certificate", cert.P, cert.level, cert.proven_level)
    return parts["dynamics"].hexdigest()[:16] + "." + parts["hinf"].hexdigest()[:16]


def _child_flags() -> str:
    """``XLA_FLAGS`` as the child's CLI configuration will set them (settings present win)."""
    return xla.merged_flags(os.environ.get("XLA_FLAGS", ""), xla.cpu_cores(), options=True)


def _cache_key() -> str:
    # the LAPACK behind jaxlib's CPU kernels (scipy's OpenBLAS) rounds differently per thread count,
    # so the BLAS thread settings are part of the environment (memo.environment_key)
    key = memo.environment_key(_child_flags())
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:24]


def _cache_path() -> Path:
    return cache_dir() / "fingerprints" / f"{_cache_key()}.txt"


def cached_fingerprint() -> str | None:
    """The fingerprint if it is cached for this code and machine, else None (computes nothing)."""
    path = _cache_path()
    return path.read_text().strip() if path.is_file() else None


def requested() -> bool:
    """Whether result files must carry a fingerprint even when none is cached:
    ``JAXACROBOT_FINGERPRINT=1`` (``make results`` sets it)."""
    return os.environ.get("JAXACROBOT_FINGERPRINT", "") == "1"


@functools.cache
def fingerprint(use_cache: bool = True) -> str:
    """The numerics fingerprint of the installed code (see the module docstring).

    Computed by ``python -m jaxacrobot fingerprint --no-cache`` in a child process with the
    CLI's JAX configuration, and cached on disk (``use_cache=False`` recomputes).

    Raises:
        RuntimeError: the child process failed (its last line of stderr is quoted).
    """
    path = _cache_path()
    if use_cache and path.is_file():
        return path.read_text().strip()
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(_PACKAGE.parent), *filter(None, [os.environ.get("PYTHONPATH")])])
    out = subprocess.run([sys.executable, "-m", "jaxacrobot", "fingerprint", "--no-cache"], capture_output=True,
                         text=True, env=env)
    if out.returncode != 0:
        last = (out.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise RuntimeError(f"fingerprint: the child process failed: {last}")
    value = out.stdout.strip().splitlines()[-1]
    if use_cache:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
            tmp.write_text(value + "\n")
            os.replace(tmp, path)
        except OSError:
            pass  # an unwritable cache only costs the next command the computation
    return value


_prefetched: concurrent.futures.Future | None = None


def prefetch() -> None:
    """When a fingerprint is :func:`requested` and not cached, start computing it in a
    background thread (a command calls this first, so it overlaps the command's own work)."""
    global _prefetched
    if _prefetched is None and requested() and cached_fingerprint() is None:
        _prefetched = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="jaxacrobot-fingerprint").submit(
            fingerprint)


def record(command: str, hinf: bool = False) -> dict:
    """The ``"provenance"`` entry of a result file written by ``command``.

    Args:
        command: the command line.
        hinf: whether the result depends on the H-infinity synthesis.

    Returns:
        ``{"fingerprint", "hinf_fingerprint", "jaxacrobot", "command"}``: the two parts of the
        fingerprint (None when it is neither cached nor :func:`requested`; the second also
        None for a result without an H-infinity design), the version and the command.
    """
    if _prefetched is not None:
        fp = _prefetched.result()
    else:
        fp = cached_fingerprint() or (fingerprint() if requested() else None)
    dyn, _, hf = (fp or "").partition(".")
    return {"fingerprint": dyn or None, "hinf_fingerprint": (hf or None) if hinf else None,
            "jaxacrobot": __version__, "command": command}
