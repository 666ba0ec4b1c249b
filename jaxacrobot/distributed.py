"""Runs that span several processes (and hosts) on ``jax.distributed``; import-light.

A sweep's initial conditions are dealt to queues, one per device of *every* process
(:func:`jaxacrobot.roa.sweep.queue_layout`); each process runs the queues of its own devices
and the outcomes are gathered everywhere, so every process holds the whole map. The tuning
surrogate shards the training grid over the same devices, and the exact counts of a
population of designs run as sweeps do. Every process runs the same command and computes the
same results; only process 0 writes files (:func:`is_writer`).

Where the processes come from (:func:`resolve`), in this order:

1. the command's flags ``--coordinator HOST:PORT --num-processes N --process-id I``;
2. the environment ``JAX_COORDINATOR_ADDRESS`` (JAX's own name) with ``JAX_NUM_PROCESSES``
   and ``JAX_PROCESS_ID``;
3. a Slurm job step of several tasks (``srun``, ``SLURM_STEP_NUM_TASKS > 1``) or an Open MPI
   launch of several ranks (``OMPI_COMM_WORLD_SIZE > 1``): JAX detects the coordinator, the
   process count and the process id itself.

``JAXACROBOT_DISTRIBUTED=0`` turns 2 and 3 off (one process whatever the environment). On CPU
the processes exchange results through Gloo (``jax_cpu_collectives_implementation``); on GPU
through NCCL, as JAX chooses. docs/scaling.md shows the commands.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Mapping

__all__ = ["Cluster", "resolve", "initialize", "is_writer", "process_count", "process_index"]


@dataclasses.dataclass(frozen=True)
class Cluster:
    """The processes of one run.

    Attributes:
        coordinator: ``"HOST:PORT"`` of process 0's coordinator (None: detected by JAX).
        num_processes: how many processes run the command (None: detected by JAX).
        process_id: this process's index, ``0 .. num_processes - 1`` (None: detected by JAX).
        source: ``"flags"``, ``"environment"``, ``"slurm"`` or ``"openmpi"``.
    """

    coordinator: str | None
    num_processes: int | None
    process_id: int | None
    source: str


def _address(value: str, name: str) -> str:
    host, sep, port = str(value).rpartition(":")
    if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ValueError(f"{name}: expected HOST:PORT (a port in 1..65535), got {value!r}")
    return f"{host}:{int(port)}"


def _integer(value, name: str, lo: int, hi: int | None = None) -> int:
    """``value`` (an int, or a string of digits from the environment) in ``lo..hi``."""
    text = str(value).strip()
    ok = (isinstance(value, int) and not isinstance(value, bool)) or (isinstance(value, str) and text.isdigit())
    n = int(text) if ok else None
    if n is None or n < lo or (hi is not None and n > hi):
        want = f"an integer >= {lo}" if hi is None else f"an integer in {lo}..{hi}"
        raise ValueError(f"{name}: expected {want}, got {value!r}")
    return n


def _tasks(environ: Mapping[str, str], key: str) -> int:
    try:
        return int(environ.get(key, "1"))
    except ValueError:
        return 1


def resolve(coordinator: str | None = None, num_processes: int | None = None, process_id: int | None = None,
            environ: Mapping[str, str] | None = None) -> Cluster | None:
    """The run's :class:`Cluster`, or None for a single process (see the module docstring).

    Args:
        coordinator, num_processes, process_id: the command's flags (all three or none).
        environ: the environment (default ``os.environ``).

    Raises:
        ValueError: a flag or variable is malformed or missing, naming it.
    """
    env = os.environ if environ is None else environ
    flags = {"--coordinator": coordinator, "--num-processes": num_processes, "--process-id": process_id}
    if any(v is not None for v in flags.values()):
        missing = [k for k, v in flags.items() if v is None]
        if missing:
            raise ValueError(f"{missing[0]}: needed with {', '.join(k for k in flags if k not in missing)} "
                             "(a multi-process run names all three)")
        n = _integer(num_processes, "--num-processes", 1)
        return Cluster(_address(coordinator, "--coordinator"), n, _integer(process_id, "--process-id", 0, n - 1),
                       "flags")
    if env.get("JAXACROBOT_DISTRIBUTED", "").strip().lower() in ("0", "false", "no", "off"):
        return None
    if env.get("JAX_COORDINATOR_ADDRESS"):
        names = ("JAX_NUM_PROCESSES", "JAX_PROCESS_ID")
        missing = [k for k in names if not env.get(k)]
        if missing:
            raise ValueError(f"{missing[0]}: needed with JAX_COORDINATOR_ADDRESS (or unset it for one process)")
        n = _integer(env["JAX_NUM_PROCESSES"], "JAX_NUM_PROCESSES", 1)
        if n == 1:
            return None
        return Cluster(_address(env["JAX_COORDINATOR_ADDRESS"], "JAX_COORDINATOR_ADDRESS"), n,
                       _integer(env["JAX_PROCESS_ID"], "JAX_PROCESS_ID", 0, n - 1), "environment")
    if _tasks(env, "SLURM_STEP_NUM_TASKS") > 1:
        return Cluster(None, None, None, "slurm")
    if _tasks(env, "OMPI_COMM_WORLD_SIZE") > 1:
        return Cluster(None, None, None, "openmpi")
    return None


def initialize(cluster: Cluster | None) -> bool:
    """Join ``cluster`` (``jax.distributed.initialize``) before the first JAX computation.

    Returns:
        True if this process is now one of several; False for None (nothing done).
    """
    if cluster is None:
        return False
    import jax

    # CPU devices of different processes exchange results through Gloo (XLA's CPU default
    # has no cross-process collectives); GPU and TPU backends ignore the option
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    if cluster.coordinator is None:
        jax.distributed.initialize()
    else:
        jax.distributed.initialize(cluster.coordinator, num_processes=cluster.num_processes,
                                   process_id=cluster.process_id)
    return True


def process_count() -> int:
    """How many processes run this computation (1 unless :func:`initialize` joined several)."""
    import sys

    if "jax" not in sys.modules:
        return 1
    import jax

    return int(jax.process_count())


def process_index() -> int:
    """This process's index (0 for a single process)."""
    import sys

    if "jax" not in sys.modules:
        return 0
    import jax

    return int(jax.process_index())


def is_writer() -> bool:
    """Whether this process writes a run's files: process 0 (every single process)."""
    return process_index() == 0
