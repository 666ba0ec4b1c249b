"""The emulated robot over the runtime's UDP protocol (``docs/runtime.md``, version 1).

Each period ``k`` the emulator sends the sensor frame of sample ``t_k = k dt`` (through the
:class:`~jaxacrobot.emulator.core.Link`'s faults), waits for the command that answers it,
holds the newest valid command received (by sequence number) over ``[t_k, t_{k+1}]`` and
integrates the plant. Two pacings:

* ``"realtime"``: period ``k`` starts at wall time ``start + k dt``; the command is awaited until
  ``command_wait_s`` after that deadline (default 0.6 periods), then the last command is held;
  a late period does not wait, so the robot's clock never falls behind the wall clock for
  long. The transit time of a command that arrives within the wait is neglected (it is applied
  from ``t_k``).
* ``"lockstep"``: no wall-clock deadlines; period ``k`` starts when the command answering
  ``t_k`` arrived, or after ``lockstep_timeout_s`` without one (a lost frame: the last command
  is held, so that period is no longer lockstep). The timeout (default 0.25 s) must exceed any
  scheduling stall of the runtime process: a loaded host can deschedule the runtime for several
  periods, and a timeout shorter than that stall makes the robot move on with the held command,
  so the closed loop leaves the JAX simulation. The robot's clock runs slower than the wall clock
  (every wait adds lag), while the runtime's UDP age filter assumes a robot clock at wall-clock
  rate: against ``python -m jaxacrobot.runtime run`` give a generous ``--max-age`` (and
  ``--watchdog``) or lockstep frames are soon dropped as ``stale``. Without faults lockstep over
  UDP reproduces the JAX simulation to 1e-6 (``tests/test_emulator.py``, cross-process test);
  with packet loss use ``"realtime"`` (each lost datagram costs a timeout in lockstep).

A command frame is accepted when it decodes (CRC, lengths, reason code) and its sequence
number is newer than the last accepted one; others are counted in ``drops``.
"""

from __future__ import annotations

import select
import socket
import time

import numpy as np

from jaxacrobot.emulator.core import Emulator, Link
from jaxacrobot.runtime import REASON_CODES, Command, SensorFrame
from jaxacrobot.runtime.udp import FrameError, decode_command, encode_sensor, seq_newer

__all__ = ["serve_udp", "run_inprocess", "LOG_FIELDS"]

#: Per-period log columns of the emulator.
LOG_FIELDS = ("t", "q1", "q2", "q1dot", "q2dot", "p1", "p2", "valve", "torque", "safe",
              "reason_code", "answered")


def _command_input(emu: Emulator, cmd: Command) -> float:
    return cmd.valve if emu.mode == "pneumatic" else cmd.torque


def run_inprocess(rt, emu: Emulator, steps: int) -> dict[str, np.ndarray]:
    """Closed loop without sockets: ``rt.step`` on each of the emulator's frames, lockstep.

    Args:
        rt: a :class:`~jaxacrobot.runtime.BalanceRuntime`.
        emu: the emulator (sensor faults and the push apply; network faults do not).
        steps: periods to run.

    Returns:
        The log (:data:`LOG_FIELDS` -> arrays of length ``steps``).
    """
    rows = []
    for _ in range(steps):
        frame = emu.sensor_frame()
        x = emu.x.copy()
        cmd = rt.step(frame)
        rows.append((emu.t, *x, cmd.valve, cmd.torque, float(cmd.safe),
                     float(REASON_CODES.index(cmd.reason)), 1.0))
        emu.advance(_command_input(emu, cmd))
    arr = np.asarray(rows, dtype=float).reshape(-1, len(LOG_FIELDS))
    return {name: arr[:, i] for i, name in enumerate(LOG_FIELDS)}


def serve_udp(
    emu: Emulator,
    link: Link,
    *,
    bind: tuple[str, int],
    peer: tuple[str, int],
    duration_s: float,
    pacing: str = "realtime",
    command_wait_s: float | None = None,
    lockstep_timeout_s: float = 0.25,
    start_timeout_s: float = 10.0,
    on_ready=None,
) -> dict:
    """Plays the robot over UDP for ``duration_s`` of robot time.

    Args:
        emu: the emulator.
        link: network faults of the robot's side.
        bind: local (host, port) of the robot.
        peer: the runtime's (host, port).
        duration_s: robot time to run (s).
        pacing: ``"realtime"`` or ``"lockstep"`` (module docstring).
        command_wait_s: real time: how long after the period's deadline the answering command
            is awaited (s); default ``0.6 dt``, which leaves the rest for the integration.
        lockstep_timeout_s: lockstep wait for the answering command before the last command is
            held (s); longer than any stall of the runtime process (module docstring).
        start_timeout_s: until the first command arrives a frame is sent every 5 ms for up to
            this long (the runtime may still be starting); the robot is held still meanwhile
            (its clock advances, the plant does not).
        on_ready: called with the bound address once the socket is bound.

    Returns:
        ``{"log": {field: array}, "stats": {...}}``.
    """
    if pacing not in ("realtime", "lockstep"):
        raise ValueError(f"pacing: expected 'realtime' or 'lockstep', got {pacing!r}")
    dt = emu.dt
    wait = 0.6 * dt if command_wait_s is None else float(command_wait_s)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(bind)
    sock.setblocking(False)
    peer = (socket.gethostbyname(peer[0]), int(peer[1]))
    if on_ready is not None:
        on_ready(sock.getsockname())
    drops = {"wrong_peer": 0, "bad_frame": 0, "old": 0, "lost": 0}
    last_seq: int | None = None
    cmd = Command(0.0, 0.0, True, REASON_CODES[0])
    tx = 0
    rows = []
    answered = 0
    steps = int(round(duration_s / dt))

    def send(now: float, frame: SensorFrame) -> None:
        nonlocal tx
        link.push(now, encode_sensor(tx, frame))
        tx += 1

    def flush(now: float) -> None:
        for data in link.due(now):
            try:
                sock.sendto(data, peer)
            except (BlockingIOError, ConnectionRefusedError):
                pass

    def drain() -> tuple[bool, float | None]:
        """Reads every pending command; returns (got any, t of the newest accepted)."""
        nonlocal last_seq, cmd
        got, t_ans = False, None
        while True:
            try:
                data, addr = sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                return got, t_ans
            except ConnectionRefusedError:
                continue
            if (addr[0], addr[1]) != peer:
                drops["wrong_peer"] += 1
                continue
            if link.lose():
                drops["lost"] += 1
                continue
            try:
                seq, t_c, c = decode_command(data)
            except FrameError:
                drops["bad_frame"] += 1
                continue
            if last_seq is not None and not seq_newer(seq, last_seq):
                drops["old"] += 1
                continue
            last_seq, cmd, got, t_ans = seq, c, True, t_c

    try:
        # Handshake: resend sample 0 until the runtime answers (it may still be starting).
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < start_timeout_s:
            now = time.perf_counter()
            # the robot is held still (time advances, the plant does not) until answered
            sock.sendto(encode_sensor(tx, emu.sensor_frame()), peer)
            tx += 1
            time.sleep(0.005)
            got, _ = drain()
            emu.hold()
            if got:
                break
        else:
            raise TimeoutError(f"no command from {peer} within {start_timeout_s} s")
        start = time.perf_counter() - emu.t
        for _ in range(steps):
            t_k = emu.t
            if pacing == "realtime":
                deadline = start + t_k
                while True:
                    rem = deadline - time.perf_counter()
                    if rem <= 0:
                        break
                    if rem > 3e-4:
                        time.sleep(rem - 2e-4)
                drain()
            x = emu.x.copy()
            now = time.perf_counter()
            send(now, emu.sensor_frame())
            flush(now)
            # real time: wait at most until `wait` after the deadline (never past it when late)
            limit = start + t_k + wait if pacing == "realtime" else now + lockstep_timeout_s
            ok = False
            while True:
                got, t_ans = drain()
                if got and t_ans is not None and t_ans >= t_k - 1e-12:
                    ok = True
                    break
                now = time.perf_counter()
                flush(now)
                if now >= limit:
                    break
                # block on the socket rather than spin: the runtime needs the CPU more
                select.select([sock], [], [], min(limit - now, 2e-4))
            answered += ok
            rows.append((t_k, *x, cmd.valve, cmd.torque, float(cmd.safe),
                         float(REASON_CODES.index(cmd.reason)), float(ok)))
            emu.advance(_command_input(emu, cmd))
            flush(time.perf_counter())
    finally:
        sock.close()
    arr = np.asarray(rows, dtype=float).reshape(-1, len(LOG_FIELDS))
    log = {name: arr[:, i] for i, name in enumerate(LOG_FIELDS)}
    stats = {"periods": len(rows), "answered": int(answered), "drops": drops,
             "link": dict(link.counts), "fallen": bool(emu.fallen),
             "final_safe": bool(rows and rows[-1][9] > 0.5)}
    return {"log": log, "stats": stats}
