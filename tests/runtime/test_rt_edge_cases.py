"""Failures inside ``BalanceRuntime.step`` go safe in the step where they happen.

A clock that raises (at the start or at the end of a step), a clock that reads NaN or +-inf,
and NaN/inf intermediates -- the dynamic controller's next state, the rate estimates, the torque
before saturation (an overflow to +-inf, not only NaN), the desired piston force and the valve
command before saturation -- each return the safe command (valve_safe, 0, safe, a reason) in
that same step, latched until ``reset()``. Large but finite values are saturated as before.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rt_helpers import FakeClock, eq_frame, linear_doc, make_doc, runtime_for

from jaxacrobot.runtime import (
    REASON_CODES, BalanceRuntime, Command, Reason, SensorFrame, from_document,
)
from jaxacrobot.runtime.udp import decode_command, encode_command


class ScriptedClock:
    """Returns ``values[i]`` on the i-th call, or raises it when it is an exception; after the
    script, a constant (a step then takes no time)."""

    def __init__(self, values, after: float = 100.0):
        self.values = list(values)
        self.after = after
        self.calls = 0

    def __call__(self) -> float:
        i = self.calls
        self.calls += 1
        if i < len(self.values):
            v = self.values[i]
            if isinstance(v, BaseException):
                raise v
            return v
        return self.after


def _frames(doc, n, dt=1e-3, dq1=0.01):
    return [eq_frame(doc, t=1.0 + i * dt, dq1=dq1) for i in range(n)]


def _assert_safe(cmd, doc, reason):
    assert cmd == Command(doc["limits"]["valve_safe"], 0.0, True, reason)


# ---------------------------------------------------------------------------- the step clock


@pytest.mark.parametrize("kind", ["lqr", "hinf"])
@pytest.mark.parametrize("call", [0, 1, 2, 3], ids=["start1", "end1", "start2", "end2"])
def test_raising_clock_goes_safe_in_that_step(kind, call):
    doc = make_doc(kind, "pneumatic")
    error = RuntimeError("clock failed")
    values = [100.0] * 4
    values[call] = error
    rt = runtime_for(doc, clock=ScriptedClock(values))
    frames = _frames(doc, 4)
    failing_step = call // 2  # two clock reads per completed step
    for i, f in enumerate(frames):
        cmd = rt.step(f)
        if i < failing_step:
            assert not cmd.safe and cmd.reason == Reason.OK
        else:
            _assert_safe(cmd, doc, Reason.EXCEPTION)  # that step, and latched after it
    assert rt.fault == Reason.EXCEPTION and rt.last_exception is error
    rt.reset()
    assert rt.last_exception is None
    assert rt.step(frames[0]).reason == Reason.OK


def test_latched_runtime_does_not_read_the_clock():
    doc = make_doc("lqr", "torque")
    clock = ScriptedClock([RuntimeError("first"), RuntimeError("second")])
    rt = runtime_for(doc, clock=clock)
    _assert_safe(rt.step(_frames(doc, 1)[0]), doc, Reason.EXCEPTION)
    _assert_safe(rt.step(_frames(doc, 1)[0]), doc, Reason.EXCEPTION)
    assert clock.calls == 1 and str(rt.last_exception) == "first"


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("call", [0, 1, 2, 3], ids=["start1", "end1", "start2", "end2"])
def test_nonfinite_clock_reading_goes_safe_in_that_step(value, call):
    doc = make_doc("lqr", "pneumatic")
    values = [100.0] * 4
    values[call] = value
    rt = runtime_for(doc, clock=ScriptedClock(values))
    failing_step = call // 2
    for i, f in enumerate(_frames(doc, 3)):
        cmd = rt.step(f)
        if i < failing_step:
            assert cmd.reason == Reason.OK
        else:
            _assert_safe(cmd, doc, Reason.NONFINITE_INTERNAL)


def test_finite_clock_overrun_is_still_an_overrun():
    doc = make_doc("lqr", "torque")
    rt = runtime_for(doc, clock=ScriptedClock([0.0, 1e300]))
    _assert_safe(rt.step(_frames(doc, 1)[0]), doc, Reason.OVERRUN)


@pytest.mark.parametrize("exc", [KeyboardInterrupt, SystemExit])
def test_base_exception_latches_safe_state_and_propagates(exc):
    doc = make_doc("lqr", "torque")
    rt = runtime_for(doc, clock=ScriptedClock([100.0, 100.0, exc()]))
    frames = _frames(doc, 3)
    assert rt.step(frames[0]).reason == Reason.OK
    with pytest.raises(exc):
        rt.step(frames[1])
    assert rt.fault == Reason.SHUTDOWN and isinstance(rt.last_exception, exc)
    _assert_safe(rt.step(frames[2]), doc, Reason.SHUTDOWN)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=2, max_size=24))
def test_clock_readings_property(readings):
    """Any clock readings: the step whose elapsed time is not in (-inf, max_step_s] trips in
    that step (overrun if finite, nonfinite_internal if not); every other step runs."""
    doc = make_doc("hinf", "pneumatic", n_states=5, seed=1)
    max_step = doc["limits"]["max_step_s"]
    rt = runtime_for(doc, clock=ScriptedClock(readings, after=math.nan))
    for i, f in enumerate(_frames(doc, len(readings) // 2 + 1)):
        start = readings[2 * i] if 2 * i < len(readings) else math.nan
        end = readings[2 * i + 1] if 2 * i + 1 < len(readings) else math.nan
        cmd = rt.step(f)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            elapsed = end - start
        if -math.inf < elapsed <= max_step:
            assert cmd.reason == Reason.OK
            continue
        _assert_safe(cmd, doc, Reason.OVERRUN if math.isfinite(elapsed)
                     else Reason.NONFINITE_INTERNAL)
        break


# --------------------------------------------------------------- non-finite intermediates


def _reference_first_nonfinite(doc, frames):
    """Step index at which the dynamic controller's next state or du first turns NaN/inf
    (numpy, rates 0 for these constant-angle frames), or None."""
    d = doc["controller"]["discrete"]
    Ad, Bd, Cd, Dd = (np.array(d[k]) for k in ("Ad", "Bd", "Cd", "Dd"))
    x_eq = np.array(doc["controller"]["x_eq"])
    xk = np.zeros(Ad.shape[0])
    with np.errstate(all="ignore"):
        for i, f in enumerate(frames):
            y = np.array([f.q1, f.q2, 0.0, 0.0]) - x_eq
            du = Cd @ xk + Dd @ y
            xk = Ad @ xk + Bd @ y
            if not (np.all(np.isfinite(xk)) and np.all(np.isfinite(du))):
                return i
    return None


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
@pytest.mark.parametrize("actuator", ["torque", "pneumatic"])
@pytest.mark.parametrize("unstable", [0, 1, 2])
def test_overflowing_controller_state_goes_safe_in_that_step(unstable, actuator):
    """One state of a 3-state controller grows by e^20 per step and overflows while the output
    does not depend on it (du stays finite): the step that makes it infinite is safe."""
    a = np.full(3, -1.0)
    a[unstable] = 2e4
    C = np.ones((1, 3))
    C[0, unstable] = 0.0
    doc = linear_doc(np.diag(a), np.array([[1.0, 0, 0, 0]] * 3), C, np.zeros((1, 4)),
                      actuator=actuator)
    frames = _frames(doc, 60)
    k = _reference_first_nonfinite(doc, frames)
    assert k is not None and k > 10
    rt = runtime_for(doc)
    for i, f in enumerate(frames):
        cmd = rt.step(f)
        if i < k:  # states up to ~1e300: finite, so a normal command
            assert cmd.reason == Reason.OK, i
            assert np.all(np.isfinite(rt.controller_state()))
        else:
            _assert_safe(cmd, doc, Reason.NONFINITE_COMMAND)
    assert rt.fault == Reason.NONFINITE_COMMAND


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
def test_overflowing_anti_windup_update_goes_safe_in_that_step():
    """du = 1.21e308 (finite) saturates; the back-calculation L (torque_sat - torque) with
    L = 1.9 overflows the state: safe in that step, not one step later."""
    doc = linear_doc([[-1.0]], [[1.0, 0, 0, 0]], [[1.0]], [[1e308, 0, 0, 0]], actuator="torque")
    art = from_document(doc, verify_checksum=False)
    rt = BalanceRuntime(art, clock=FakeClock(), anti_windup=np.array([1.9]))
    x_eq = doc["controller"]["x_eq"]
    f = SensorFrame(1.0, 2.0, x_eq[1], 3e5, 2.5e5)  # q1 - x_eq[0] = 1.21: du = 1.21e308
    _assert_safe(rt.step(f), doc, Reason.NONFINITE_COMMAND)
    # the same with L = 1, a finite update: saturated normally
    rt2 = BalanceRuntime(art, clock=FakeClock(), anti_windup=np.array([1.0]))
    cmd = rt2.step(f)
    assert cmd.reason == Reason.OK and cmd.torque == doc["limits"]["torque_max"]
    assert np.all(np.isfinite(rt2.controller_state()))


@pytest.mark.parametrize("actuator", ["torque", "pneumatic"])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_torque_overflowing_to_inf_goes_safe_in_that_step(actuator, sign):
    """State feedback with a rate gain of 1e308: the second frame's rate estimate (~30 rad/s)
    makes the torque +-inf. Before, it was clipped to +-torque_max and sent as a normal
    command."""
    doc = make_doc("lqr", actuator)
    doc["controller"]["K"] = [0.0, 0.0, 0.0, 1e308]
    rt = runtime_for(doc)
    x_eq = doc["controller"]["x_eq"]
    f0 = SensorFrame(1.0, x_eq[0], x_eq[1], 3e5, 2.5e5)
    f1 = SensorFrame(1.001, x_eq[0], x_eq[1] - sign * 0.1, 3e5, 2.5e5)
    assert rt.step(f0).reason == Reason.OK  # rates 0 on the first frame
    _assert_safe(rt.step(f1), doc, Reason.NONFINITE_COMMAND)
    assert rt.fault == Reason.NONFINITE_COMMAND


def test_huge_finite_torque_is_still_saturated():
    doc = make_doc("lqr", "torque")
    doc["controller"]["K"] = [0.0, 0.0, 0.0, 1e300]
    rt = runtime_for(doc)
    x_eq = doc["controller"]["x_eq"]
    rt.step(SensorFrame(1.0, x_eq[0], x_eq[1], 3e5, 2.5e5))
    cmd = rt.step(SensorFrame(1.001, x_eq[0], x_eq[1] - 0.1, 3e5, 2.5e5))
    assert cmd == Command(0.0, doc["limits"]["torque_max"], False, Reason.OK)


@pytest.mark.parametrize("kp, reason", [(1e308, Reason.NONFINITE_COMMAND), (1e300, Reason.OK)])
def test_valve_command_overflowing_to_inf_goes_safe_in_that_step(kp, reason):
    """kp = 1e308 (kp/k1 = 8.5e306 with c1 = 1e-4): u = kg (... - kp/k1 (F - F_d)) overflows
    to +-inf with every intermediate finite (before: clipped to +-valve_max and sent as a
    normal command). kp = 1e300: huge but finite, saturated."""
    doc = make_doc("lqr", "pneumatic")
    doc["actuator"]["force_loop"]["kp"] = kp
    doc["actuator"]["pneumatic"]["c1"] = 1e-4
    rt = runtime_for(doc)
    cmd = rt.step(_frames(doc, 1)[0])
    if reason == Reason.OK:
        assert not cmd.safe and abs(cmd.valve) == doc["limits"]["valve_max"]
    else:
        _assert_safe(cmd, doc, reason)


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
@pytest.mark.parametrize("doc_kind", [("lqr", "torque"), ("lqr", "pneumatic"),
                                      ("hinf", "torque"), ("hinf", "pneumatic")],
                         ids=lambda p: "-".join(p))
def test_infinite_rate_estimate_goes_safe_in_that_step(doc_kind):
    """cutoff 1e308 Hz (w = 2 pi cutoff overflows to inf) and dt = 5e-324: the rate estimate is
    inf, whatever the controller; reported as nonfinite_internal."""
    doc = make_doc(*doc_kind)
    doc["velocity_filter"]["cutoff_hz"] = 1e308
    rt = runtime_for(doc)
    x_eq = doc["controller"]["x_eq"]
    assert rt.step(SensorFrame(0.0, x_eq[0], x_eq[1], 3e5, 2.5e5)).reason == Reason.OK
    cmd = rt.step(SensorFrame(5e-324, x_eq[0] + 0.01, x_eq[1], 3e5, 2.5e5))
    _assert_safe(cmd, doc, Reason.NONFINITE_INTERNAL)


@pytest.mark.parametrize("kp", [60.0, 0.0])
def test_infinite_desired_force_goes_safe_in_that_step(kp):
    """A cylinder with C = 1e-310 m: moment arm J ~ 1e-310 m (nonzero, accepted by the loader),
    so F_d = torque / J = +-inf; it reaches u also with kp = 0 (0 * inf is NaN)."""
    doc = make_doc("lqr", "pneumatic")
    doc["actuator"]["cylinder"]["C"] = 1e-310
    doc["actuator"]["force_loop"]["kp"] = kp
    rt = runtime_for(doc)
    _assert_safe(rt.step(_frames(doc, 1, dq1=0.05)[0]), doc, Reason.NONFINITE_INTERNAL)


def test_nonfinite_internal_reason_code():
    assert REASON_CODES.index(Reason.NONFINITE_INTERNAL) == 14  # appended: codes 0-13 unchanged
    assert REASON_CODES[:14] == tuple(Reason)[:14]
    cmd = Command(0.0, 0.0, True, Reason.NONFINITE_INTERNAL)
    assert decode_command(encode_command(7, 1.5, cmd)) == (7, 1.5, cmd)
