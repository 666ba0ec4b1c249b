"""The per-user cache directory, and the persistent compilation cache the CLI keeps there.

Import-light (JAX is imported only by :func:`enable_compilation_cache`). The directory is
``JAXACROBOT_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/jaxacrobot``, else
``~/.cache/jaxacrobot``. It holds the numerics fingerprints
(:mod:`jaxacrobot.drivers.provenance`) and, under ``xla/``, JAX's persistent compilation cache:
every ``jaxacrobot`` command (unless ``--no-cache``) stores the XLA programs it compiles there,
so a later process with the same programs, shapes and compiler options loads them instead of
compiling them again. A cached program is the compiled executable itself, so it computes what a
fresh compilation computes (tests/test_cli.py compares the maps of a cold and a warm process).
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["cache_dir", "compilation_cache_dir", "enable_compilation_cache"]


def cache_dir() -> Path:
    """Where jaxacrobot caches per-user data (``JAXACROBOT_CACHE_DIR`` moves it)."""
    env = os.environ.get("JAXACROBOT_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "jaxacrobot"


def compilation_cache_dir() -> Path:
    """The persistent compilation cache's folder, ``cache_dir() / "xla"``."""
    return cache_dir() / "xla"


def enable_compilation_cache() -> Path | None:
    """Turn on JAX's persistent compilation cache in :func:`compilation_cache_dir`, for every
    program whatever its compile time (the sweep's certificate is many small programs).

    The user's own JAX settings win: nothing changes when ``JAX_COMPILATION_CACHE_DIR`` (or
    ``jax_compilation_cache_dir``) names another folder or ``JAX_ENABLE_COMPILATION_CACHE`` is
    false, nor when the folder cannot be created. Returns the folder in use, or None.
    """
    import jax

    if not jax.config.jax_enable_compilation_cache:
        return None
    if jax.config.jax_compilation_cache_dir:
        return Path(jax.config.jax_compilation_cache_dir)
    path = compilation_cache_dir()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None  # an unwritable cache only costs the compilations
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return path
