"""Property tests: no input whatsoever makes the runtime command anything outside its limits.

Checked for every command: finite floats, valve in [-valve_max, valve_max], torque in
[-torque_max, torque_max]; safe commands are exactly (valve_safe, 0) with a fault reason;
non-safe ones carry Reason.OK; once safe, safe with the same reason until reset.
"""

from __future__ import annotations

import math
import warnings

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from rt_helpers import FakeClock, make_doc, unstable_doc

from jaxacrobot.runtime import BalanceRuntime, Reason, SensorFrame, from_document


def _tight_doc():
    doc = make_doc("hinf", "pneumatic", n_states=7, seed=4)
    doc["limits"].update(valve_max=0.8, valve_safe=-0.3, torque_max=1.5)
    return doc


DOCS = {
    "lqr-pneumatic": make_doc("lqr", "pneumatic"),
    "hinf-pneumatic": make_doc("hinf", "pneumatic"),
    "lqr-torque": make_doc("lqr", "torque"),
    "hinf-torque": make_doc("hinf", "torque", method="tustin"),
    "tight-limits": _tight_doc(),
    "tight-limits-anti-windup": _tight_doc(),
    "unstable": unstable_doc(),
}
#: runtime options per document (anti-windup acts on the often-saturated tight torque limit)
OPTIONS = {"tight-limits-anti-windup": {"anti_windup": "observer"}}
ARTIFACTS = {name: from_document(doc, verify_checksum=False) for name, doc in DOCS.items()}

any_float = st.floats(allow_nan=True, allow_infinity=True)
arbitrary_frame = st.tuples(any_float, any_float, any_float, any_float, any_float).map(
    lambda v: SensorFrame(*v)
)


def _plausible_sequences(doc):
    """Valid frames with extreme values (limits reached exactly, dt down to one ulp of t: huge rate
    estimates), so the control path runs, then optionally arbitrary frames."""
    lim = doc["limits"]
    valid = st.tuples(
        st.floats(1e-300, 0.999 * lim["max_frame_age_s"]),  # 0.999: t + dt - t rounds
        st.floats(lim["q1_min"], lim["q1_max"]),
        st.floats(lim["q2_min"], lim["q2_max"]),
        st.floats(lim["p_min"], lim["p_max"]),
        st.floats(lim["p_min"], lim["p_max"]),
    )

    def build(args):
        t0, steps, tail = args
        t, frames = t0, []
        for dt, q1, q2, p1, p2 in steps:
            t = max(t + dt, math.nextafter(t, math.inf))  # tiny dt: the smallest increase
            frames.append(SensorFrame(t, q1, q2, p1, p2))
        return frames + tail

    return st.tuples(st.floats(-10.0, 10.0), st.lists(valid, min_size=5, max_size=40),
                     st.lists(arbitrary_frame, max_size=3)).map(build)


def _check(name, frames):
    doc = DOCS[name]
    lim = doc["limits"]
    rt = BalanceRuntime(ARTIFACTS[name], clock=FakeClock(), **OPTIONS.get(name, {}))
    ok_steps = 0
    latched = None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # numpy overflow in a diverging state
        for f in frames:
            cmd = rt.step(f)
            valve, torque = cmd.valve, cmd.torque
            assert isinstance(valve, float) and isinstance(torque, float)
            assert math.isfinite(valve) and math.isfinite(torque)
            assert -lim["valve_max"] <= valve <= lim["valve_max"]
            assert -lim["torque_max"] <= torque <= lim["torque_max"]
            if doc["actuator"]["mode"] == "torque" and not cmd.safe:
                assert valve == 0.0
            if cmd.safe:
                assert (valve, torque) == (lim["valve_safe"], 0.0)
                assert cmd.reason != Reason.OK and rt.fault == cmd.reason
                if latched is not None:
                    assert cmd.reason == latched
                latched = cmd.reason
            else:
                assert latched is None and cmd.reason == Reason.OK and rt.fault is None
                ok_steps += 1
    return ok_steps


SETTINGS = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@pytest.mark.parametrize("name", list(DOCS))
@SETTINGS
@given(data=st.data())
def test_arbitrary_frames_stay_within_limits(name, data):
    _check(name, data.draw(st.lists(arbitrary_frame, min_size=1, max_size=30)))


@pytest.mark.parametrize("name", list(DOCS))
@SETTINGS
@given(data=st.data())
def test_plausible_sequences_stay_within_limits(name, data):
    ok_steps = _check(name, data.draw(_plausible_sequences(DOCS[name])))
    event(f"steps on the control path: {min(ok_steps, 10)}{'+' if ok_steps >= 10 else ''}")


@SETTINGS
@given(frames=st.lists(st.one_of(arbitrary_frame, st.just(None), st.just(("x",) * 5),
                                 st.tuples(any_float)), max_size=10))
def test_malformed_objects_never_raise(frames):
    doc = DOCS["lqr-pneumatic"]
    rt = BalanceRuntime(ARTIFACTS["lqr-pneumatic"])
    for f in frames:
        cmd = rt.step(f)
        assert math.isfinite(cmd.valve) and abs(cmd.torque) <= doc["limits"]["torque_max"]
