"""Suite-wide JAX configuration: float64, strict dtype and rank promotion, two host devices."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")
# scipy's BLAS threads fight JAX's for the two cores; one BLAS thread is faster here.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# the suite compiles in memory only: the CLI's persistent compilation cache (jaxacrobot.cache)
# would store its ~21,000 programs in the user's cache directory (tests/test_cli.py tests it)
os.environ.setdefault("JAX_ENABLE_COMPILATION_CACHE", "false")
# Two host devices, so sweeps in the suite shard over both CI cores (set before JAX starts).
if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")
jax.config.update("jax_numpy_rank_promotion", "raise")

import gc

import pytest


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Free every compiled XLA program after each test module.

    Each CPU executable keeps its JIT code in memory maps of its own (about three per
    program), and jit caches keep every program of the session alive: the whole suite
    compiles enough programs to pass Linux's default ``vm.max_map_count`` (65530), after
    which the next compilation segfaults. Clearing the caches between modules costs only the
    recompiles of programs that two modules both use.
    """
    yield
    _release()


def _release() -> None:
    jax.clear_caches()
    gc.collect()


def _memory_maps() -> int:
    try:
        with open("/proc/self/maps", "rb") as f:
            return sum(1 for _ in f)
    except OSError:  # not Linux
        return 0


@pytest.fixture(autouse=True)
def _bound_memory_maps():
    """Within a module too: free the compiled programs after a test once the process holds more
    than half of ``vm.max_map_count``'s default (tests/test_hinf.py alone compiles programs for
    over 30,000 maps)."""
    yield
    if _memory_maps() > 32000:
        _release()
