"""Results a command computed before, kept on disk and loaded instead of computed again.

Some steps of every map are deterministic functions of their inputs that cost more than the
map's sweep on a coarse grid: the early-retirement certificate (a Taylor-model proof over the
whole ellipsoid, then a screen with the sweep's compiled step) and the closed loop's rest point
(Newton's method). :func:`cached` keeps such a result under the user's cache directory
(``results/KIND/``), keyed by a hash of everything it depends on: its inputs bit for bit (every
leaf of the plant's and controller's pytrees, their structure, the other arguments) and the
environment that computes it (:func:`environment_key`: the package's source files, the versions
of JAX, jaxlib, numpy and scipy, ``XLA_FLAGS``, the backend, the machine and the BLAS thread
settings). Any change of either is another key, so a stored result is what the computation
would return now, never a stale one; the test suite checks a loaded certificate against a
computed one field by field.

Off unless a command turns it on: the CLI does unless ``--no-cache``; library calls and the
test suite compute everything. An unreadable or unwritable entry only costs the computation.

Bounded: a kind keeps at most :data:`MAX_ENTRIES` entries. A hit marks its entry used (its
modification time); a write beyond the bound removes the least recently used, so entries of
code that was edited since (unreachable: their keys hold the old source hash) go first.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import pickle
import platform
from pathlib import Path
from typing import Callable, TypeVar

import numpy as np

from jaxacrobot.cache import cache_dir

__all__ = ["cached", "enable", "environment_key", "source_hash", "BLAS_THREAD_VARIABLES", "MAX_ENTRIES"]

T = TypeVar("T")

_PACKAGE = Path(__file__).resolve().parents[1]
#: environment variables that set the BLAS thread count (LAPACK rounds differently per thread count)
BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
_ON = [False]
#: entries kept per kind (the least recently used beyond it are removed when one is written)
MAX_ENTRIES = 256


def enable(on: bool = True) -> None:
    """Turn the result cache on (or off) for this process."""
    _ON[0] = bool(on)


@functools.cache
def source_hash() -> str:
    """A hash of the package's source files (every ``.py`` under ``jaxacrobot/``), once per process."""
    h = hashlib.sha256()
    for path in sorted(_PACKAGE.rglob("*.py")):
        h.update(str(path.relative_to(_PACKAGE)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def environment_key(xla_flags: str) -> dict:
    """What the arithmetic of this code on this machine depends on, beside its inputs."""
    import importlib.metadata

    import jax
    import jaxlib

    # scipy's version from its metadata: importing scipy costs a map that loads its results a
    # quarter of a second, and such a command needs nothing else of it
    return {"source": source_hash(), "jax": jax.__version__, "jaxlib": jaxlib.__version__, "numpy": np.__version__,
            "scipy": importlib.metadata.version("scipy"), "xla_flags": xla_flags, "machine": platform.machine(),
            "processor": platform.processor(), "cores": os.cpu_count(),
            "blas_threads": {k: os.environ.get(k) for k in BLAS_THREAD_VARIABLES}}


def _digest(parts) -> str:
    import jax

    h = hashlib.sha256()
    for part in parts:
        leaves, tree = jax.tree.flatten(part)
        h.update(str(tree).encode())
        for leaf in leaves:
            a = np.asarray(leaf)
            h.update(f"{a.dtype}{a.shape}".encode())
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def cached(kind: str, parts: tuple, compute: Callable[[], T]) -> T:
    """``compute()``, or the result it returned before for the same ``parts`` and environment.

    Args:
        kind: the result's name (its folder).
        parts: everything the result depends on (pytrees: arrays, floats, None, parameter
            objects), hashed bit for bit with their structure.
        compute: computes the result (picklable).
    """
    if not _ON[0]:
        return compute()
    import jax

    env = {**environment_key(os.environ.get("XLA_FLAGS", "")), "backend": jax.default_backend(),
           "x64": bool(jax.config.jax_enable_x64)}
    key = hashlib.sha256((json.dumps(env, sort_keys=True) + _digest(parts)).encode()).hexdigest()[:32]
    path = cache_dir() / "results" / kind / f"{key}.pkl"
    try:
        value = pickle.loads(path.read_bytes())
    except Exception:  # noqa: BLE001 - a missing or unreadable entry is a miss
        pass
    else:
        try:
            os.utime(path)  # used now: the pruning keeps it over older ones
        except OSError:
            pass
        return value
    value = compute()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        tmp.write_bytes(pickle.dumps(value))
        os.replace(tmp, path)
        _prune(path.parent, keep=path)
    except OSError:
        pass
    return value


def _prune(folder: Path, keep: Path) -> None:
    """Remove the least recently used entries of ``folder`` beyond :data:`MAX_ENTRIES` (never ``keep``)."""
    entries = []
    for p in folder.glob("*.pkl"):
        try:
            entries.append((p.stat().st_mtime, p.name, p))
        except OSError:  # removed meanwhile by another process
            pass
    if len(entries) <= MAX_ENTRIES:
        return
    entries.sort()
    for _, _, p in entries[:len(entries) - MAX_ENTRIES]:
        if p != keep:
            try:
                p.unlink()
            except OSError:
                pass
