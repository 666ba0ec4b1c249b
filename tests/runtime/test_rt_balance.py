"""BalanceRuntime.step against an independent numpy implementation of the formulas, the force
law's physics, and the safety latch for every fault kind."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rt_helpers import FakeClock, eq_frame, make_doc, runtime_for, unstable_doc

from jaxacrobot.runtime import BalanceRuntime, Command, Reason, SensorFrame, from_document


class Reference:
    """Straightforward numpy transcription of the runtime's physics (docs/runtime.md)."""

    def __init__(self, doc):
        self.doc = doc
        self.x_eq = np.array(doc["controller"]["x_eq"], dtype=float)
        self.u_eq = doc["controller"]["u_eq"]
        self.lim = doc["limits"]
        self.c = doc["controller"]
        self.fc = doc["velocity_filter"]["cutoff_hz"]
        self.act = doc["actuator"]
        if self.c["kind"] == "linear":
            d = self.c["discrete"]
            self.Ad, self.Bd = np.array(d["Ad"]), np.array(d["Bd"])
            self.Cd, self.Dd = np.array(d["Cd"]), np.array(d["Dd"])
            self.xk = np.zeros(self.Ad.shape[0])
        self.prev = None
        self.qdot = np.zeros(2)

    def kinematics(self, q2):
        cy = self.act["cylinder"]
        a = np.arctan(cy["A"] / cy["B"])
        d = np.arctan(cy["D"] / cy["E"])
        s = q2 + a - d
        S = np.sqrt(cy["C"] ** 2 + cy["F"] ** 2 - 2 * cy["C"] * cy["F"] * np.cos(s))
        J = cy["C"] * cy["F"] * np.sin(s) / S
        return S, J

    def step(self, t, q1, q2, p1, p2):
        q = np.array([q1, q2])
        if self.prev is not None:
            t0, q0 = self.prev
            dt = t - t0
            decay = np.exp(-2 * np.pi * self.fc * dt)
            self.qdot = decay * self.qdot + (1 - decay) * (q - q0) / dt
        self.prev = (t, q)
        y = np.concatenate([q, self.qdot]) - self.x_eq
        if self.c["kind"] == "state_feedback":
            K = np.ravel(self.c["K"])
            torque = self.u_eq - K @ y
        else:
            du = (self.Cd @ self.xk + self.Dd @ y)[0]
            self.xk = self.Ad @ self.xk + self.Bd @ y
            torque = self.u_eq + du
        torque = float(np.clip(torque, -self.lim["torque_max"], self.lim["torque_max"]))
        if self.act["mode"] == "torque":
            return 0.0, torque
        cy, pn, fl = self.act["cylinder"], self.act["pneumatic"], self.act["force_loop"]
        S, J = self.kinematics(q2)
        x = S - cy["S0"]
        xdot = J * self.qdot[1]
        V1 = pn["A1"] * x + pn["V10"]
        V2 = pn["A2"] * (cy["stroke"] - x) + pn["V20"]
        V1dot, V2dot = pn["A1"] * xdot, -pn["A2"] * xdot
        F = p1 * pn["A1"] - p2 * pn["A2"] - pn["P0"] * pn["A0"]
        Fd = torque / J
        k1 = pn["k"] * pn["R_gas"] * pn["T"] * pn["c1"]
        kg = V1 * V2 / (pn["A1"] * V2 + pn["A2"] * V1)
        u = kg * (-(fl["kp"] / k1) * (F - Fd)
                  + fl["kv"] * (pn["k"] / k1) * (p1 * V1dot * pn["A1"] / V1
                                                 - p2 * V2dot * pn["A2"] / V2))
        return float(np.clip(u, -self.lim["valve_max"], self.lim["valve_max"])), torque


def _trajectory(doc, n=400, seed=0):
    """Frames wandering around the set point, inside every limit, with jittered dt."""
    rng = np.random.default_rng(seed)
    x = doc["controller"]["x_eq"]
    t = 5.0
    frames = []
    for i in range(n):
        t += 1e-3 * (1 + 0.3 * rng.uniform(-1, 1))
        frames.append(SensorFrame(
            t,
            x[0] + 0.2 * math.sin(i / 40) + 0.01 * rng.standard_normal(),
            x[1] + 0.4 * math.sin(i / 25) + 0.01 * rng.standard_normal(),
            rng.uniform(1.2e5, 6e5),
            rng.uniform(1.2e5, 6e5),
        ))
    return frames


def test_moment_arm_is_derivative_of_cylinder_length():
    ref = Reference(make_doc())
    for q2 in np.linspace(-0.9, 0.9, 7):
        h = 1e-6
        dS = (ref.kinematics(q2 + h)[0] - ref.kinematics(q2 - h)[0]) / (2 * h)
        assert ref.kinematics(q2)[1] == pytest.approx(dS, rel=1e-8)


def test_step_matches_reference(any_doc):
    """Every command of a 400-frame run equals the numpy transcription (rtol 1e-9: only the
    order of floating-point operations differs)."""
    rt = runtime_for(any_doc)
    ref = Reference(any_doc)
    saturated = 0
    for f in _trajectory(any_doc):
        cmd = rt.step(f)
        valve, torque = ref.step(*f)
        assert not cmd.safe and cmd.reason == Reason.OK
        assert cmd.torque == pytest.approx(torque, rel=1e-9, abs=1e-12)
        assert cmd.valve == pytest.approx(valve, rel=1e-9, abs=1e-12)
        saturated += abs(cmd.torque) == any_doc["limits"]["torque_max"]
        if any_doc["actuator"]["mode"] == "torque":
            assert cmd.valve == 0.0
    assert saturated < 400  # the comparison is not all clipping


def test_velocity_filter_exact_for_any_dt():
    """Constant rate w: after the first frame the estimate follows v_k = w (1 - prod decay)."""
    doc = make_doc("lqr", "torque")
    rt = runtime_for(doc)
    omega = 2 * math.pi * doc["velocity_filter"]["cutoff_hz"]
    rate = 0.3  # rad/s on q1
    rng = np.random.default_rng(3)
    t, q1 = 0.0, doc["controller"]["x_eq"][0]
    rt.step(SensorFrame(t, q1, -0.3, 3e5, 3e5))
    expected = 0.0
    for _ in range(50):
        dt = rng.uniform(1e-4, 5e-3)
        t, q1 = t + dt, q1 + rate * dt
        rt.step(SensorFrame(t, q1, -0.3, 3e5, 3e5))
        decay = math.exp(-omega * dt)
        expected = decay * expected + (1 - decay) * rate
        assert rt.telemetry().q1dot == pytest.approx(expected, rel=1e-12)
    assert rt.telemetry().q2dot == 0.0


def _balanced_pressures(doc, q2, torque):
    """(p1, p2) giving exactly the piston force torque / J(q2)."""
    ref = Reference(doc)
    pn = doc["actuator"]["pneumatic"]
    _, J = ref.kinematics(q2)
    p2 = 2.5e5
    p1 = (torque / J + p2 * pn["A2"] + pn["P0"] * pn["A0"]) / pn["A1"]
    return p1, p2


def test_force_law_zero_error_zero_motion_gives_zero_valve():
    doc = make_doc("lqr")
    doc["controller"]["K"] = [0.0, 0.0, 0.0, 0.0]  # torque = u_eq exactly
    rt = runtime_for(doc)
    q1, q2 = doc["controller"]["x_eq"][:2]
    p1, p2 = _balanced_pressures(doc, q2, doc["controller"]["u_eq"])
    cmd = rt.step(SensorFrame(0.0, q1, q2, p1, p2))  # first frame: rate estimate 0
    tel = rt.telemetry()
    assert tel.force == pytest.approx(tel.force_desired, rel=1e-12)
    assert abs(cmd.valve) < 1e-12
    # Force below target -> positive valve (flow into chamber 1, P1 rises); above -> negative.
    rt.reset()
    assert rt.step(SensorFrame(0.0, q1, q2, p1 - 2e3, p2)).valve > 0
    rt.reset()
    assert rt.step(SensorFrame(0.0, q1, q2, p1 + 2e3, p2)).valve < 0


def _chamber_force_rate(doc, x, xdot, p1, p2, u):
    """dF/dt from the chamber equations (paper eqs. 6-8), independent of the force law."""
    pn, cy = doc["actuator"]["pneumatic"], doc["actuator"]["cylinder"]
    V1 = pn["A1"] * x + pn["V10"]
    V2 = pn["A2"] * (cy["stroke"] - x) + pn["V20"]
    RT = pn["R_gas"] * pn["T"]
    m1, m2 = pn["c1"] * u, -pn["c1"] * u
    P1dot = pn["k"] * (m1 * RT / V1 - p1 * pn["A1"] * xdot / V1)
    P2dot = pn["k"] * (m2 * RT / V2 - p2 * (-pn["A2"] * xdot) / V2)
    return pn["A1"] * P1dot - pn["A2"] * P2dot


def test_force_law_linearizes_chamber_dynamics():
    """With the model matched and kv = 1, the commanded flow gives dF/dt = -kp (F - F_d) even
    with the piston moving (tolerance 1e-9 relative: round-off only)."""
    doc = make_doc("lqr")
    rt = runtime_for(doc)
    ref = Reference(doc)
    kp = doc["actuator"]["force_loop"]["kp"]
    q1, q2 = doc["controller"]["x_eq"][:2]
    rt.step(SensorFrame(0.0, q1, q2, 3e5, 2.5e5))
    q2b = q2 + 4e-4  # moving: q2dot ~ 0.4 rad/s before filtering
    cmd = rt.step(SensorFrame(1e-3, q1 + 1e-4, q2b, 3.05e5, 2.45e5))
    assert not cmd.safe and abs(cmd.valve) < doc["limits"]["valve_max"]
    tel = rt.telemetry()
    assert tel.q2dot != 0.0
    S, J = ref.kinematics(q2b)
    x = S - doc["actuator"]["cylinder"]["S0"]
    Fdot = _chamber_force_rate(doc, x, J * tel.q2dot, 3.05e5, 2.45e5, cmd.valve)
    assert Fdot == pytest.approx(-kp * (tel.force - tel.force_desired), rel=1e-9)


def test_force_error_decays_at_kp():
    """Closed force loop on the chamber ODE (piston held, RK4 between frames): the force error
    decays as exp(-kp t) up to the sample-and-hold error O(kp dt) (dt = 0.1 ms: 3 % bound)."""
    doc = make_doc("lqr")
    doc["controller"]["K"] = [0.0, 0.0, 0.0, 0.0]
    doc["controller"]["dt"] = 1e-4
    rt = runtime_for(doc)
    ref = Reference(doc)
    pn = doc["actuator"]["pneumatic"]
    kp = doc["actuator"]["force_loop"]["kp"]
    q1, q2 = doc["controller"]["x_eq"][:2]
    S, J = ref.kinematics(q2)
    x = S - doc["actuator"]["cylinder"]["S0"]
    Fd = doc["controller"]["u_eq"] / J
    p1, p2 = _balanced_pressures(doc, q2, doc["controller"]["u_eq"])
    p1 -= 20.0 / pn["A1"]  # 20 N below target
    e0 = p1 * pn["A1"] - p2 * pn["A2"] - pn["P0"] * pn["A0"] - Fd
    dt, n = 1e-4, 500

    def rhs(P, u):
        V1 = pn["A1"] * x + pn["V10"]
        V2 = pn["A2"] * (doc["actuator"]["cylinder"]["stroke"] - x) + pn["V20"]
        RT = pn["R_gas"] * pn["T"]
        return np.array([pn["k"] * pn["c1"] * u * RT / V1, -pn["k"] * pn["c1"] * u * RT / V2])

    P = np.array([p1, p2])
    for i in range(n):
        u = rt.step(SensorFrame(i * dt, q1, q2, P[0], P[1])).valve
        h = dt
        k1 = rhs(P, u)
        k2 = rhs(P + h / 2 * k1, u)
        k3 = rhs(P + h / 2 * k2, u)
        k4 = rhs(P + h * k3, u)
        P = P + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    e = P[0] * pn["A1"] - P[1] * pn["A2"] - pn["P0"] * pn["A0"] - Fd
    assert e / e0 == pytest.approx(math.exp(-kp * n * dt), rel=0.03)


def test_torque_mode_ignores_pressures():
    doc = make_doc("lqr", "torque")
    rt = runtime_for(doc)
    cmd = rt.step(eq_frame(doc)._replace(p1=math.nan, p2=-1.0))
    assert cmd == Command(0.0, doc["controller"]["u_eq"], False, Reason.OK)


def test_dynamic_controller_state_and_reset():
    doc = make_doc("hinf", n_states=5)
    rt = runtime_for(doc)
    ref = Reference(doc)
    for f in _trajectory(doc, n=20):
        rt.step(f)
        ref.step(*f)
    np.testing.assert_allclose(rt.controller_state(), ref.xk, rtol=1e-10, atol=1e-14)
    rt.reset()
    assert not rt.controller_state().any()
    assert rt.telemetry().q1dot == 0.0


# ------------------------------------ safety -------------------------------------------------

NAN, INF = math.nan, math.inf


def _fault_cases():
    doc = make_doc()
    lim = doc["limits"]
    base = eq_frame(doc, t=1.0)
    second = lambda **kw: base._replace(**{"t": 1.001, **kw})  # noqa: E731
    return [
        ("t_nan", second(t=NAN), Reason.NONFINITE_SENSOR),
        ("t_inf", second(t=INF), Reason.NONFINITE_SENSOR),
        ("q1_nan", second(q1=NAN), Reason.NONFINITE_SENSOR),
        ("q2_inf", second(q2=-INF), Reason.NONFINITE_SENSOR),
        ("p1_nan", second(p1=NAN), Reason.NONFINITE_SENSOR),
        ("p2_inf", second(p2=INF), Reason.NONFINITE_SENSOR),
        ("t_repeated", base, Reason.TIME_NOT_INCREASING),
        ("t_reversed", second(t=0.9), Reason.TIME_NOT_INCREASING),
        ("stale", second(t=1.0 + lim["max_frame_age_s"] * 1.01), Reason.STALE_FRAME),
        ("q1_low", second(q1=lim["q1_min"] - 1e-9), Reason.Q1_LIMIT),
        ("q1_high", second(q1=lim["q1_max"] + 0.5), Reason.Q1_LIMIT),
        ("q2_low", second(q2=lim["q2_min"] - 0.1), Reason.Q2_LIMIT),
        ("q2_high", second(q2=lim["q2_max"] + 1e-9), Reason.Q2_LIMIT),
        ("p1_low", second(p1=lim["p_min"] - 1.0), Reason.PRESSURE_RANGE),
        ("p2_high", second(p2=lim["p_max"] * 2), Reason.PRESSURE_RANGE),
        ("not_a_frame", ("a", 1, 2, 3, 4), Reason.EXCEPTION),
        ("short_frame", (1.001, 0.7, 0.0, 3e5), Reason.EXCEPTION),
        ("none", None, Reason.EXCEPTION),
    ]


@pytest.mark.parametrize("name,frame,reason", _fault_cases(), ids=[c[0] for c in _fault_cases()])
def test_fault_latches_in_the_same_step(name, frame, reason):
    doc = make_doc()
    rt = runtime_for(doc)
    assert not rt.step(eq_frame(doc, t=1.0)).safe
    cmd = rt.step(frame)
    safe = Command(doc["limits"]["valve_safe"], 0.0, True, reason)
    assert cmd == safe
    assert rt.fault == reason
    # Latched: a perfectly good frame still gets the safe command with the first reason.
    assert rt.step(eq_frame(doc, t=1.002)) == safe
    assert rt.step(eq_frame(doc, t=1.003)) == safe
    # reset() re-arms.
    rt.reset()
    assert rt.fault is None
    assert not rt.step(eq_frame(doc, t=5.0)).safe


def test_first_frame_checks():
    doc = make_doc()
    for frame, reason in [(eq_frame(doc, t=NAN), Reason.NONFINITE_SENSOR),
                          (eq_frame(doc, dq2=5.0), Reason.Q2_LIMIT)]:
        rt = runtime_for(doc)
        assert rt.step(frame).reason == reason


def test_overrun_trips_in_the_same_step():
    doc = make_doc("hinf")
    clock = FakeClock()
    rt = BalanceRuntime(from_document(doc, verify_checksum=False), clock=clock)
    assert not rt.step(eq_frame(doc, t=0.0)).safe
    clock.tick = doc["limits"]["max_step_s"] * 1.5  # each clock read advances: step "took" 1.5x
    cmd = rt.step(eq_frame(doc, t=1e-3))
    assert cmd.safe and cmd.reason == Reason.OVERRUN and cmd.torque == 0.0
    clock.tick = 0.0
    assert rt.step(eq_frame(doc, t=2e-3)).reason == Reason.OVERRUN


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
def test_diverging_controller_goes_safe():
    doc = unstable_doc()
    rt = runtime_for(doc)
    reasons = set()
    for i in range(200):
        cmd = rt.step(eq_frame(doc, t=i * 1e-3, dq1=0.01))
        assert math.isfinite(cmd.valve) and math.isfinite(cmd.torque)
        assert abs(cmd.torque) <= doc["limits"]["torque_max"]
        reasons.add(cmd.reason)
    assert rt.fault == Reason.NONFINITE_COMMAND
    assert reasons == {Reason.OK, Reason.NONFINITE_COMMAND}


def test_trip_keeps_first_reason_and_safe_valve():
    doc = make_doc()
    doc["limits"]["valve_safe"] = -0.25
    rt = runtime_for(doc)
    assert rt.trip(Reason.WATCHDOG) == Command(-0.25, 0.0, True, Reason.WATCHDOG)
    assert rt.trip(Reason.SHUTDOWN).reason == Reason.WATCHDOG
    assert rt.safe_command.reason == Reason.WATCHDOG
    assert rt.step(eq_frame(doc)).valve == -0.25


def test_from_file(artifact_file):
    doc = make_doc("hinf")
    rt = BalanceRuntime.from_file(artifact_file(doc), clock=FakeClock())
    assert rt.dt == 1e-3
    assert not rt.step(eq_frame(doc)).safe
