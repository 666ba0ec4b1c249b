"""XLA compiler options that make the CPU sweeps fast; import-light (never imports JAX).

XLA reads ``XLA_FLAGS`` once, when JAX starts its first backend, so these options
must be in the environment before the first JAX computation of a process. The
``jaxacrobot`` CLI and the benchmarks call :func:`configure` at start-up; scripts
may do the same as their first step::

    from jaxacrobot import xla
    xla.configure()          # before any JAX computation
    import jax ...

Two options of XLA's CPU backend (``xla_backend_extra_options``), measured on the
sweep's RK4 step (10-degree Spong map, 2-core CPU; README, Benchmarks):

* ``xla_cpu_use_multi_output_fusion``: XLA's CPU fusion otherwise duplicates cheap
  producers into every consumer, so each RK4 stage is emitted as two loops (one per
  acceleration) that both recompute the stage's sines, cosines and mass matrix.
  With multi-output fusion each intermediate is computed once.
* ``xla_cpu_small_while_loop_byte_threshold``: while loops whose buffers are small
  (the sweep's inner loop of RK4 steps) are compiled into one function instead of
  one runtime call per fused loop per step. It matters together with multi-output
  fusion, whose many smaller loops would each pay that call (the gain is measured
  by ``experiments/benchmarks/roa_speed.py``; README, Benchmarks).

Neither changes the arithmetic of an operation; where fusion boundaries move,
floating-point contraction (FMA) can differ at the last bit, so the test suite
checks that the paper's maps are identical with and without these options (a map's
fragile cells, :mod:`jaxacrobot.roa.fragile`, can differ). They
apply to every JAX program of the process, which is why a library import never
sets them: only entry points (the CLI, benchmarks, scripts) that own the process do.
Not every program gains: the emulator's one-state valve-driven stepper, and the tuning
loop's forward-mode gradient of the basin surrogate, take XLA many minutes and gigabytes
to compile under these options (and compile normally without them), so ``jaxacrobot
emulate`` and ``jaxacrobot tune`` start without them (``tune`` still exposes one host
device per core).
"""

from __future__ import annotations

import os
import sys

__all__ = ["CPU_OPTIONS", "cpu_cores", "merged_flags", "configure"]

#: ``xla_backend_extra_options`` entries for the CPU backend (other backends ignore them)
CPU_OPTIONS = {
    "xla_cpu_use_multi_output_fusion": "true",
    # any while loop without scatter, dot, custom call or collectives (XLA's own
    # exclusions) whose bytes accessed are below this is hoisted into one function
    "xla_cpu_small_while_loop_byte_threshold": str(1 << 30),
}

_EXTRA = "--xla_backend_extra_options="


def cpu_cores() -> int:
    """CPU cores this process may run on (its affinity set where the OS reports one): one host device each."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def merged_flags(flags: str, host_devices: int | None = None, options: bool = True) -> str:
    """``flags`` (an ``XLA_FLAGS`` value) with :data:`CPU_OPTIONS` and a host device count added.

    Settings already present in ``flags`` win: an ``xla_backend_extra_options`` entry
    of the same key is kept, and ``--xla_force_host_platform_device_count`` is added
    only when absent.

    Args:
        flags: the current ``XLA_FLAGS`` (may be empty).
        host_devices: CPU devices to expose (one per core makes sweeps shard over
            every core); None leaves the count alone.
        options: add :data:`CPU_OPTIONS` (False: only the device count changes).
    """
    tokens = flags.split()
    extra: dict[str, str] = {}
    rest = []
    for tok in tokens:
        if tok.startswith(_EXTRA):
            for item in tok[len(_EXTRA):].split(","):
                if item:
                    key, _, value = item.partition("=")
                    extra[key] = value
        else:
            rest.append(tok)
    merged = {**(CPU_OPTIONS if options else {}), **extra}
    if host_devices is not None and not any(t.startswith("--xla_force_host_platform_device_count") for t in rest):
        if int(host_devices) < 1:
            raise ValueError(f"host_devices: must be >= 1, got {host_devices!r}")
        rest.append(f"--xla_force_host_platform_device_count={int(host_devices)}")
    if merged:
        rest.append(_EXTRA + ",".join(f"{k}={v}" for k, v in merged.items()))
    return " ".join(rest)


def _backends_started() -> bool:
    if "jax" not in sys.modules:
        return False
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):  # unknown JAX internals: assume the worst
        return True


def configure(host_devices: int | None = None, options: bool = True) -> bool:
    """Put :data:`CPU_OPTIONS` (and a host device count) into ``XLA_FLAGS`` for this process.

    Args:
        host_devices: CPU devices to expose; None leaves the count as it is.
        options: False sets only the device count.

    Returns:
        True if the options will take effect; False if a JAX backend has already
        started in this process (XLA has read its flags; nothing is changed).
    """
    if _backends_started():
        return False
    os.environ["XLA_FLAGS"] = merged_flags(os.environ.get("XLA_FLAGS", ""), host_devices, options)
    return True
