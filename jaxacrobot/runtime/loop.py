"""Fixed-rate loop runner: reads the hardware, steps the runtime, writes the command.

Timing is sleep-then-spin: ``time.sleep`` until ``spin_s`` before each deadline, then a busy
wait on ``time.perf_counter``. Deadlines are ``start + k * period`` (no drift); an iteration
that finishes after the next deadline counts as an overrun and the missed deadlines are skipped
rather than run in a burst.

Garbage collection: ``gc.freeze()`` before the loop moves everything allocated so far out of
the collector's reach, and with ``gc_disable`` (default) automatic collection is off during
the loop; the loop itself runs the young-generation collections the allocation count calls for
in the slack before a deadline (when at least ``gc_slack_s`` remain), so a collection never
lands inside ``rt.step``. ``rt.step`` allocates no container objects, so these are rare.

Every exit -- duration or step limit reached, SIGINT, SIGTERM, an exception -- ends the same
way: the runtime is tripped (``Reason.SHUTDOWN`` unless a fault is already latched),
``hw.go_safe()`` is called and the final safe command is written; only then is the log saved.
"""

from __future__ import annotations

import array
import csv
import dataclasses
import gc
import math
import os
import signal
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ._types import REASON_CODES, Reason
from .balance import BalanceRuntime
from .hardware import Hardware

#: Columns of the log, one row per step (tick with a sensor frame).
LOG_COLUMNS = (
    "tick_time_s",  # loop clock at the tick, from the start of the run (s)
    "t",  # sensor frame time (s)
    "q1",
    "q2",  # rad
    "p1",
    "p2",  # Pa
    "q1dot_hat",
    "q2dot_hat",  # rad/s
    "force",
    "force_desired",  # N (NaN in torque mode)
    "valve",
    "torque",  # N m
    "safe",  # 0/1
    "reason_code",  # index in REASON_CODES
    "step_time_s",  # wall time of rt.step (s)
)


@dataclasses.dataclass(frozen=True)
class LoopConfig:
    """Loop runner settings.

    Attributes:
        rate_hz: loop rate (Hz); None uses the artifact's ``1 / dt`` (1 kHz for dt = 1 ms). A
            dynamic (linear) controller refuses a rate more than 1 % off its ``1 / dt``.
        duration_s: stop after this long (s); None for no limit.
        max_steps: stop after this many loop ticks; None for no limit.
        spin_s: busy-wait this long before each deadline instead of sleeping (s).
        log_path: ``.npz`` (``np.savez``, one array per column) or ``.csv`` log; None: no log.
        handle_signals: stop cleanly on SIGINT/SIGTERM (main thread only).
        frame_timeout_s: trip the runtime (``Reason.WATCHDOG``) when no frame arrived for this
            long after the first (s); None uses ``limits.max_frame_age_s``.
        gc_freeze: ``gc.freeze()`` the heap before the loop so collections stay short.
        gc_disable: turn automatic garbage collection off during the loop; generations 0 and
            1 are collected by the loop in the slack before a deadline instead (module
            docstring). The previous state is restored on exit.
        gc_slack_s: least time before the next deadline for such a collection (s).
    """

    rate_hz: float | None = None
    duration_s: float | None = None
    max_steps: int | None = None
    spin_s: float = 3e-4
    log_path: str | os.PathLike | None = None
    handle_signals: bool = True
    frame_timeout_s: float | None = None
    gc_freeze: bool = True
    gc_disable: bool = True
    gc_slack_s: float = 2e-4

    def __post_init__(self):
        if self.rate_hz is not None and not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError("LoopConfig.rate_hz must be > 0")
        if self.duration_s is not None and not self.duration_s >= 0:
            raise ValueError("LoopConfig.duration_s must be >= 0")
        if self.max_steps is not None and self.max_steps < 0:
            raise ValueError("LoopConfig.max_steps must be >= 0")
        if not self.spin_s >= 0:
            raise ValueError("LoopConfig.spin_s must be >= 0")
        if not self.gc_slack_s >= 0:
            raise ValueError("LoopConfig.gc_slack_s must be >= 0")
        if self.log_path is not None and os.path.splitext(os.fspath(self.log_path))[1] not in (
            ".npz", ".csv"
        ):
            raise ValueError("LoopConfig.log_path must end in .npz or .csv")


@dataclasses.dataclass(frozen=True)
class LoopStats:
    """What a run did and how well it kept time.

    Attributes:
        ticks: loop iterations.
        steps: runtime steps (ticks that had a sensor frame).
        missed: ticks without a new sensor frame.
        overruns: ticks that finished after the next deadline.
        rate_hz: the loop rate used (Hz).
        elapsed_s: wall time of the run (s).
        period_mean_s: mean tick-to-tick period (s).
        period_jitter_std_s: standard deviation of the period (s).
        period_jitter_max_s: largest |period - 1/rate_hz| (s).
        step_median_us, step_p99_us, step_p999_us, step_max_us: ``rt.step`` wall time (us).
        gc_collections: garbage collections the loop ran in its slack (``gc_disable``).
        stop_reason: ``"duration"``, ``"max_steps"``, ``"SIGINT"``, ``"SIGTERM"`` or
            ``"exception"``.
        fault: the runtime's latched reason at the end (``"shutdown"`` for a clean stop).
    """

    ticks: int
    steps: int
    missed: int
    overruns: int
    rate_hz: float
    elapsed_s: float
    period_mean_s: float
    period_jitter_std_s: float
    period_jitter_max_s: float
    step_median_us: float
    step_p99_us: float
    step_p999_us: float
    step_max_us: float
    stop_reason: str
    fault: str | None
    gc_collections: int = 0

    def as_dict(self) -> dict[str, Any]:
        """The stats as a JSON-ready dict."""
        return dataclasses.asdict(self)


def _rate(rt: BalanceRuntime, config: LoopConfig) -> float:
    nominal = 1.0 / rt.dt
    if config.rate_hz is None:
        return nominal
    if rt.artifact.controller.kind == "linear" and abs(config.rate_hz / nominal - 1) > 0.01:
        raise ValueError(
            f"rate {config.rate_hz} Hz does not match the discrete controller's "
            f"1/dt = {nominal} Hz"
        )
    return float(config.rate_hz)


def _percentile_us(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q) * 1e6) if a.size else math.nan


def write_log(path: str | os.PathLike, rows: np.ndarray) -> None:
    """Writes a loop log.

    Args:
        path: ``.npz``: one float64 array per :data:`LOG_COLUMNS` entry plus ``reason_names``
            (a unicode array, loadable with ``allow_pickle=False``); ``.csv``: a header row and
            one row per step, the reason written by name.
        rows: (steps, len(LOG_COLUMNS)) log rows.
    """
    path = os.fspath(path)
    rows = np.asarray(rows, dtype=np.float64).reshape(-1, len(LOG_COLUMNS))
    if path.endswith(".npz"):
        arrays = {name: rows[:, i].copy() for i, name in enumerate(LOG_COLUMNS)}
        arrays["reason_names"] = np.array([r.value for r in REASON_CODES])
        np.savez(path, **arrays)
        return
    code_col = LOG_COLUMNS.index("reason_code")
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow([("reason" if i == code_col else c) for i, c in enumerate(LOG_COLUMNS)])
        for row in rows.tolist():
            row[code_col] = REASON_CODES[int(row[code_col])].value
            w.writerow([repr(v) if isinstance(v, float) else v for v in row])


def run_loop(
    rt: BalanceRuntime,
    hw: Hardware,
    config: LoopConfig = LoopConfig(),
    *,
    clock: Callable[[], float] = time.perf_counter,
    sleep: Callable[[float], None] = time.sleep,
) -> LoopStats:
    """Runs ``rt`` against ``hw`` at a fixed rate until a limit or a signal stops it.

    Each tick: ``frame = hw.read_sensors()``; if ``hw.fault`` is set the runtime is tripped
    with it; with a frame, ``cmd = rt.step(frame)`` and ``hw.write_command(cmd)``; without
    one for longer than ``frame_timeout_s`` the runtime is tripped (``Reason.WATCHDOG``) and
    its safe command written. Ticks before the first frame only wait.

    Args:
        rt: the runtime (not reset here; call ``rt.reset()`` first to re-arm it).
        hw: the hardware interface.
        config: rate, limits, logging.
        clock: monotonic clock (s) for deadlines and step times.
        sleep: sleep function (s).

    Returns:
        The run's :class:`LoopStats`.
    """
    rate = _rate(rt, config)
    period = 1.0 / rate
    timeout = rt.artifact.limits.max_frame_age_s if config.frame_timeout_s is None \
        else config.frame_timeout_s
    spin = config.spin_s
    duration = math.inf if config.duration_s is None else config.duration_s
    max_steps = math.inf if config.max_steps is None else config.max_steps
    logging = config.log_path is not None

    stop: list[int] = []
    old_handlers = {}
    if config.handle_signals and threading.current_thread() is threading.main_thread():
        def _handler(signum, _frame):
            stop.append(signum)

        for sig in (signal.SIGINT, signal.SIGTERM):
            old_handlers[sig] = signal.signal(sig, _handler)

    periods = array.array("d")
    step_times = array.array("d")
    log = array.array("d")
    ticks = steps = missed = overruns = 0
    stop_reason = "exception"
    froze = False
    gc_was_enabled = gc.isenabled()
    gc_manual = config.gc_disable
    gc_slack = config.gc_slack_s
    gc_th0, gc_th1, _ = gc.get_threshold()
    gc_runs = 0
    if config.gc_freeze:
        gc.collect()
        gc.freeze()
        froze = True
    if gc_manual:
        gc.disable()
    start = clock()
    # deadlines are start + slot * period from an integer slot count: accumulating
    # period in floating point drifts (200 additions of 1e-3 fall short of 0.2 s, one tick too many)
    slot = 0
    deadline = start
    last_slot = math.inf if math.isinf(duration) else math.ceil(duration / period - 1e-9)
    prev_tick = None
    last_frame_at = None
    codes = {r: i for i, r in enumerate(REASON_CODES)}
    try:
        while True:
            if stop:
                stop_reason = signal.Signals(stop[0]).name
                break
            if ticks >= max_steps:
                stop_reason = "max_steps"
                break
            if slot >= last_slot:
                stop_reason = "duration"
                break
            remaining = deadline - clock()
            if gc_manual and remaining > gc_slack:
                counts = gc.get_count()
                if gc_th0 and counts[0] >= gc_th0:  # what the collector would have run now
                    gc.collect(1 if gc_th1 and counts[1] >= gc_th1 else 0)
                    gc_runs += 1
                    remaining = deadline - clock()
            if remaining > spin:
                sleep(remaining - spin)
            while clock() < deadline:
                pass
            tick = clock()
            if prev_tick is not None:
                periods.append(tick - prev_tick)
            prev_tick = tick

            frame = hw.read_sensors()
            hw_fault = hw.fault
            if hw_fault is not None and rt.fault is None:
                hw.write_command(rt.trip(hw_fault if isinstance(hw_fault, Reason)
                                         else Reason.HARDWARE))
            if frame is not None:
                s0 = clock()
                cmd = rt.step(frame)
                s1 = clock()
                hw.write_command(cmd)
                step_times.append(s1 - s0)
                steps += 1
                last_frame_at = tick
                if logging:
                    tel = rt.telemetry()
                    log.extend((tick - start, *frame, *tel, cmd.valve, cmd.torque,
                                1.0 if cmd.safe else 0.0, codes[cmd.reason], s1 - s0))
            else:
                missed += 1
                if last_frame_at is not None and rt.fault is None and tick - last_frame_at > timeout:
                    hw.write_command(rt.trip(Reason.WATCHDOG))
            ticks += 1
            slot += 1
            deadline = start + slot * period
            late = clock() - deadline
            if late > 0:
                overruns += 1
                slot += math.ceil(late / period)
                deadline = start + slot * period
    finally:
        end = clock()
        final = rt.trip(Reason.SHUTDOWN)
        try:
            hw.go_safe()
        finally:
            hw.write_command(final)
            for sig, old in old_handlers.items():
                signal.signal(sig, old)
            if froze:
                gc.unfreeze()
            if gc_manual and gc_was_enabled:
                gc.enable()
        if logging:
            write_log(config.log_path, np.frombuffer(log, dtype=np.float64))

    p = np.frombuffer(periods, dtype=np.float64)
    st = np.frombuffer(step_times, dtype=np.float64)
    return LoopStats(
        ticks=ticks,
        steps=steps,
        missed=missed,
        overruns=overruns,
        rate_hz=rate,
        elapsed_s=end - start,
        period_mean_s=float(p.mean()) if p.size else math.nan,
        period_jitter_std_s=float(p.std()) if p.size else math.nan,
        period_jitter_max_s=float(np.max(np.abs(p - period))) if p.size else math.nan,
        step_median_us=_percentile_us(st, 50),
        step_p99_us=_percentile_us(st, 99),
        step_p999_us=_percentile_us(st, 99.9),
        step_max_us=float(st.max() * 1e6) if st.size else math.nan,
        stop_reason=stop_reason,
        fault=None if rt.fault is None else str(rt.fault),
        gc_collections=gc_runs,
    )
