"""Loop runner against an in-process fake robot, and a real runner process stopped by a
signal (over UDP on 127.0.0.1)."""

from __future__ import annotations

import csv
import json
import math
import select
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from rt_helpers import REPO_ROOT, eq_frame, make_doc, subprocess_env

from jaxacrobot.runtime import (
    BalanceRuntime,
    Command,
    LoopConfig,
    Reason,
    from_document,
    run_loop,
    write_artifact,
)
from jaxacrobot.runtime.loop import LOG_COLUMNS
from jaxacrobot.runtime.udp import decode_command, encode_sensor


def _doc(controller="lqr"):
    doc = make_doc(controller)
    # A generous step budget: these tests check the loop, not this machine's scheduler.
    doc["limits"]["max_step_s"] = 0.5
    return doc


class FakeHardware:
    """Gives a frame per read (robot clock advancing 1 ms per frame) and records commands."""

    def __init__(self, doc, frames=None, fault_after=None, raise_after=None):
        self.doc = doc
        self.frames = frames
        self.fault_after = fault_after
        self.raise_after = raise_after
        self.reads = 0
        self.commands: list[Command] = []
        self.go_safe_at: list[int] = []

    def read_sensors(self):
        self.reads += 1
        if self.raise_after is not None and self.reads > self.raise_after:
            raise OSError("sensor bus gone")
        if self.frames is not None and self.reads > self.frames:
            return None
        return eq_frame(self.doc, t=self.reads * 1e-3, dq1=0.02 * math.sin(self.reads / 30))

    def write_command(self, cmd):
        self.commands.append(cmd)

    def go_safe(self):
        self.go_safe_at.append(len(self.commands))

    @property
    def fault(self):
        if self.fault_after is not None and self.reads > self.fault_after:
            return Reason.HARDWARE
        return None


def _runtime(doc):
    return BalanceRuntime(from_document(doc, verify_checksum=False))


def _assert_safe_shutdown(hw, reason):
    assert hw.go_safe_at == [len(hw.commands) - 1]  # go_safe, then the final command
    assert hw.commands[-1] == Command(hw.doc["limits"]["valve_safe"], 0.0, True, reason)


def test_runs_for_duration_and_logs_npz(tmp_path):
    doc = _doc("hinf")
    hw = FakeHardware(doc)
    log = tmp_path / "run.npz"
    stats = run_loop(_runtime(doc), hw, LoopConfig(duration_s=0.2, log_path=log))
    assert stats.stop_reason == "duration" and stats.fault == "shutdown"
    assert stats.rate_hz == 1000.0
    assert 1 <= stats.ticks <= 200  # one deadline per ms at most; a busy machine skips some
    assert stats.steps == stats.ticks and stats.missed == 0
    # timing is the host's: only what the loop guarantees whatever the load
    assert stats.elapsed_s >= 0.2 - 1e-3 and stats.period_mean_s > 0
    assert math.isfinite(stats.step_median_us) and stats.step_p999_us >= stats.step_median_us
    assert all(not c.safe for c in hw.commands[:-1])
    _assert_safe_shutdown(hw, Reason.SHUTDOWN)
    with np.load(log, allow_pickle=False) as z:
        assert set(z.files) == set(LOG_COLUMNS) | {"reason_names"}
        assert all(z[c].shape == (stats.steps,) for c in LOG_COLUMNS)
        np.testing.assert_array_equal(z["torque"], [c.torque for c in hw.commands[:-1]])
        assert np.all(np.diff(z["t"]) > 0) and not z["safe"].any()
        assert list(z["reason_names"][:2]) == ["ok", "nonfinite_sensor"]
    json.dumps(stats.as_dict())


def test_step_limit_and_csv_log(tmp_path):
    doc = _doc()
    hw = FakeHardware(doc)
    log = tmp_path / "run.csv"
    stats = run_loop(_runtime(doc), hw, LoopConfig(max_steps=30, log_path=log, rate_hz=2000.0))
    assert stats.stop_reason == "max_steps" and stats.ticks == 30 and stats.rate_hz == 2000.0
    with open(log, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0][LOG_COLUMNS.index("valve")] == "valve" and rows[0][13] == "reason"
    assert len(rows) == 31 and {r[13] for r in rows[1:]} == {"ok"}
    assert float(rows[-1][LOG_COLUMNS.index("torque")]) == hw.commands[-2].torque


def test_missing_frames_trip_the_watchdog():
    doc = _doc()
    hw = FakeHardware(doc, frames=20)
    stats = run_loop(_runtime(doc), hw, LoopConfig(duration_s=0.1))
    assert stats.steps == 20 and stats.missed == stats.ticks - 20
    assert stats.fault == "watchdog"
    safe = [c for c in hw.commands if c.safe]
    assert safe[0].reason == Reason.WATCHDOG
    _assert_safe_shutdown(hw, Reason.WATCHDOG)  # the first reason is kept


def test_hardware_fault_trips_the_runtime():
    doc = _doc()
    hw = FakeHardware(doc, fault_after=10)
    stats = run_loop(_runtime(doc), hw, LoopConfig(max_steps=25))
    assert stats.fault == "hardware_fault"
    assert [c.safe for c in hw.commands[:10]] == [False] * 10
    assert all(c.safe and c.reason == Reason.HARDWARE for c in hw.commands[10:])


def test_exception_still_leaves_hardware_safe():
    doc = _doc()
    hw = FakeHardware(doc, raise_after=5)
    with pytest.raises(OSError, match="sensor bus gone"):
        run_loop(_runtime(doc), hw, LoopConfig(max_steps=50))
    _assert_safe_shutdown(hw, Reason.SHUTDOWN)


def test_rate_must_match_dynamic_controller():
    doc = _doc("hinf")
    with pytest.raises(ValueError, match="does not match"):
        run_loop(_runtime(doc), FakeHardware(doc), LoopConfig(rate_hz=500.0, max_steps=1))


# ------------------------------- runner process --------------------------------------------


def _spawn(args, tmp_path):
    return subprocess.Popen(
        [sys.executable, "-m", "jaxacrobot.runtime", *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=subprocess_env(),
        cwd=REPO_ROOT,
    )


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=lambda s: s.name)
def test_signal_stops_runner_with_safe_command(tmp_path, sig):
    doc = _doc()
    path = tmp_path / "c.json"
    write_artifact(doc, path)
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.setblocking(False)
    log = tmp_path / "run.npz"
    proc = _spawn(["run", str(path), "--bind", "127.0.0.1:0",
                   "--peer", f"127.0.0.1:{peer.getsockname()[1]}", "--duration", "5",
                   "--watchdog", "0.5", "--max-age", "0.5", "--log", str(log)], tmp_path)
    try:
        readable, _, _ = select.select([proc.stdout], [], [], 5.0)
        assert readable, "runner did not start within 5 s"
        ready = json.loads(proc.stdout.readline())
        assert ready["event"] == "ready"
        target = tuple(ready["bind"])
        commands = []
        t0 = time.monotonic()
        seq = 0
        signalled = None
        while proc.poll() is None and time.monotonic() - t0 < 3.0:
            seq += 1
            frame = eq_frame(doc, t=time.monotonic())
            peer.sendto(encode_sensor(seq, frame), target)
            time.sleep(0.001)
            while True:
                try:
                    commands.append(decode_command(peer.recv(2048))[2])
                except BlockingIOError:
                    break
            if signalled is None and (len(commands) >= 50 or time.monotonic() - t0 > 2.0):
                proc.send_signal(sig)
                signalled = len(commands)
        out, err = proc.communicate(timeout=4)
        time.sleep(0.05)
        while True:
            try:
                commands.append(decode_command(peer.recv(2048))[2])
            except BlockingIOError:
                break
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        peer.close()
    assert proc.returncode == 0, err
    stopped = json.loads(out.strip().splitlines()[-1])
    assert stopped["event"] == "stopped" and stopped["stop_reason"] == sig.name
    assert signalled and signalled >= 1, "no command came back before the signal"
    assert not commands[0].safe  # the loop was controlling before the signal
    final = commands[-1]
    assert final.safe and final.valve == doc["limits"]["valve_safe"] and final.torque == 0.0
    assert final.reason == stopped["fault"]  # "shutdown" unless something tripped earlier
    assert commands[-2].safe  # go_safe's own safe command precedes the final one
    with np.load(log, allow_pickle=False) as z:
        assert z["t"].size == stopped["steps"]


def test_cli_check(tmp_path):
    path = tmp_path / "c.json"
    write_artifact(make_doc("hinf"), path)
    out = subprocess.run([sys.executable, "-m", "jaxacrobot.runtime", "check", str(path)],
                         capture_output=True, text=True, env=subprocess_env(), cwd=REPO_ROOT,
                         timeout=8, check=True)
    summary = json.loads(out.stdout)
    assert summary["ok"] and summary["n_states"] == 19 and summary["controller"] == "linear"
    path.write_text(path.read_text().replace('"torque_max": 5.0', '"torque_max": 4.0'))
    bad = subprocess.run([sys.executable, "-m", "jaxacrobot.runtime", "check", str(path)],
                         capture_output=True, text=True, env=subprocess_env(), cwd=REPO_ROOT,
                         timeout=8)
    assert bad.returncode == 2 and "sha256: checksum mismatch" in bad.stderr


class _GarbageHardware(FakeHardware):
    """Leaves cyclic garbage behind on every read, enough to call for a collection per tick."""

    def read_sensors(self):
        for _ in range(800):
            a = []
            a.append(a)
        return super().read_sensors()


class _WatchedRuntime(BalanceRuntime):
    __slots__ = ()
    in_step = [False]

    def step(self, frame):
        _WatchedRuntime.in_step[0] = True
        try:
            return super().step(frame)
        finally:
            _WatchedRuntime.in_step[0] = False


def test_loop_collects_garbage_in_the_slack_never_inside_a_step():
    import gc

    doc = _doc("hinf")
    rt = _WatchedRuntime(from_document(doc, verify_checksum=False))
    during_step = []

    def watch(phase, info):
        if phase == "start":
            during_step.append(_WatchedRuntime.in_step[0])

    was_enabled = gc.isenabled()
    gc.callbacks.append(watch)
    try:
        stats = run_loop(rt, _GarbageHardware(doc), LoopConfig(max_steps=60, rate_hz=1000.0,
                                                              handle_signals=False))
    finally:
        gc.callbacks.remove(watch)
    assert gc.isenabled() == was_enabled  # restored
    assert stats.steps == 60 and stats.gc_collections > 0
    assert during_step and not any(during_step)  # collections ran, none inside rt.step
    # without enough slack (gc_slack_s longer than the period) the loop runs none
    stats = run_loop(_runtime(doc), _GarbageHardware(doc),
                     LoopConfig(max_steps=20, rate_hz=1000.0, handle_signals=False,
                                gc_slack_s=1.0))
    assert stats.gc_collections == 0 and gc.isenabled() == was_enabled


def test_loop_gc_disable_off_leaves_the_collector_alone():
    import gc

    doc = _doc()
    seen = []
    hw = FakeHardware(doc, frames=5)
    orig = hw.read_sensors

    def read():
        seen.append(gc.isenabled())
        return orig()

    hw.read_sensors = read
    stats = run_loop(_runtime(doc), hw, LoopConfig(max_steps=10, handle_signals=False,
                                                   gc_disable=False))
    assert all(seen) and stats.gc_collections == 0
    with pytest.raises(ValueError, match="gc_slack_s"):
        LoopConfig(gc_slack_s=-1.0)


def test_duration_counts_whole_periods_at_any_clock_offset(tmp_path):
    # a simulated clock at 33000.5 s: adding 1e-3 two hundred times there falls short of
    # 0.2 s (float rounding), which once gave a 201st tick; deadlines from an integer
    # slot count give exactly duration / period ticks
    doc = _doc("hinf")
    now = [33000.5]

    def sleep(s):
        now[0] += max(s, 0.0)

    def clock():  # each read advances a little, so the busy-wait ends
        now[0] += 1e-6
        return now[0]

    stats = run_loop(_runtime(doc), FakeHardware(doc), LoopConfig(duration_s=0.2), clock=clock, sleep=sleep)
    assert stats.stop_reason == "duration"
    assert stats.ticks == 200
