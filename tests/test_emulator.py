"""Export (JAX design -> runtime artifact) and the emulated robot (plant, faults, UDP)."""

from __future__ import annotations

import json
import math
import os
import select
import signal
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxacrobot.cli import main
from jaxacrobot.control.controllers import LinearController, StateFeedback
from jaxacrobot.control.designs import robot_lqr
from jaxacrobot.drivers.emulate import EmulatorSpec
from jaxacrobot.drivers.export import export_artifact
from jaxacrobot.emulator import Emulator, Faults, Link, run_inprocess
from jaxacrobot.emulator.plant import make_stepper
from jaxacrobot.model import pneumatic as pn
from jaxacrobot.model import robot
from jaxacrobot.model.plant import PneumaticPlant, RobotPlant, pneumatic_dynamics, valve_dynamics
from jaxacrobot.spec import load_toml
from jaxacrobot.runtime import BalanceRuntime, Reason, from_document, load_artifact, write_artifact

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "experiments" / "configs"
DT = 1e-3


@pytest.fixture(scope="module")
def design():
    p = robot()
    res = robot_lqr(p, math.radians(45.0), "ideal")
    assert bool(res.ok)
    ctrl = StateFeedback(res.K, res.x_eq, res.u_eq)
    x0 = np.asarray(PneumaticPlant(p).lift(res.x_eq, res.u_eq))
    return p, ctrl, x0


def _runtime(doc):
    return BalanceRuntime(from_document(doc, verify_checksum=False), clock=lambda: 0.0)


# ---------------------------------------------------------------------------------------
# export
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["zoh", "tustin"])
def test_export_linear_controller_matches_sample_system(design, method, tmp_path):
    import control

    p, sf, _ = design
    rng = np.random.default_rng(3)
    n = 5
    A = rng.standard_normal((n, n)) - 6.0 * np.eye(n)
    B, C = rng.standard_normal((n, 4)), rng.standard_normal((1, n))
    D = -np.asarray(sf.K)[None, :]
    lc = LinearController(A, B, C, D, sf.x_eq, sf.u_eq)
    doc = export_artifact(p, lc, dt=DT, method=method)
    path = tmp_path / "c.json"
    write_artifact(doc, path)
    art = load_artifact(path)
    ref = control.sample_system(control.ss(A, B, C, D), DT, method=method)
    c = art.controller
    assert c.method == method and c.dt == DT
    for got, want in ((c.Ad, ref.A), (c.Bd, ref.B), (c.Cd, ref.C), (c.Dd, ref.D)):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-10)
    np.testing.assert_array_equal(c.A, A)
    np.testing.assert_allclose(art.set_point.x_eq, np.asarray(sf.x_eq), atol=0)


def test_export_state_feedback_pneumatic(design, tmp_path):
    p, sf, _ = design
    doc = export_artifact(p, sf, dt=DT)
    path = tmp_path / "c.json"
    write_artifact(doc, path)
    art = load_artifact(path)
    np.testing.assert_array_equal(art.controller.K, np.asarray(sf.K))
    assert art.set_point.u_eq == float(sf.u_eq)
    g = p.actuator.runtime_groups()
    assert art.actuator.mode == "pneumatic"
    assert art.actuator.force_loop.kp == g["force_loop"]["kp"] == p.actuator.loop.kp
    assert art.limits.q2_min == g["limits"]["q2_min"] and art.limits.q2_max == g["limits"]["q2_max"]
    assert abs(art.set_point.u_eq) < art.limits.torque_max
    assert art.limits.q1_min < float(sf.x_eq[0]) < art.limits.q1_max


def test_export_rejects_bad_inputs(design):
    p, sf, _ = design
    with pytest.raises(ValueError, match="limits.bogus"):
        export_artifact(p, sf, dt=DT, limits={"bogus": 1.0})
    with pytest.raises(ValueError, match="4 states"):
        export_artifact(p, StateFeedback(jnp.ones(5), jnp.zeros(5), 0.0), dt=DT)
    with pytest.raises(ValueError, match="torque_max"):  # the runtime loader's message
        export_artifact(p, sf, dt=DT, limits={"torque_max": 0.1})


def test_cli_export(tmp_path, capsys):
    out = tmp_path / "controller.json"
    assert main(["export", str(CONFIGS / "robot_q45_lqr4_pneumatic.toml"), "--out", str(out)]) == 0
    art = load_artifact(out)
    assert art.actuator.mode == "pneumatic" and art.controller.dt == 0.001
    assert "controller.json" in capsys.readouterr().out
    # a 5-state (lag) design cannot run on the 4-state runtime: one line, status 2
    assert main(["export", str(CONFIGS / "robot_q45_lqr5_lag.toml"), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "4 states" in err[0]


def test_cli_emulate_bad_config(tmp_path, capsys):
    bad = tmp_path / "e.toml"
    bad.write_text("[faults]\nloss = 2.0\n")
    assert main(["emulate", str(bad), "--port", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "faults.loss" in err[0]
    bad.write_text("[emulator]\nbogus = 1\n")
    assert main(["emulate", str(bad)]) == 2
    assert "emulator.bogus" in capsys.readouterr().err


def test_demo_config_parses():
    cfg = load_toml(EmulatorSpec, CONFIGS / "deploy_demo.toml")
    assert cfg.setpoint.q1_deg == 45.0 and cfg.emulator.duration_s == 30.0
    assert cfg.faults.loss == 0.02 and cfg.faults.push_at_s == 5.0


# ---------------------------------------------------------------------------------------
# plant driven by the valve command
# ---------------------------------------------------------------------------------------


def test_valve_dynamics_with_force_law_is_pneumatic_dynamics(design):
    p, _, x0 = design
    act = p.actuator
    rng = np.random.default_rng(0)
    for _ in range(5):
        x = jnp.asarray(x0 + rng.normal(size=6) * np.array([0.05, 0.05, 0.3, 0.3, 2e4, 2e4]))
        tau = 2.0 + rng.normal()
        u_v = pn.valve_command(act, pn.piston_position(act, x[1]), pn.piston_velocity(act, x[1], x[3]),
                               x[4], x[5], tau / pn.moment_arm(act, x[1]))
        np.testing.assert_allclose(valve_dynamics(p, x, u_v), pneumatic_dynamics(p, x, tau),
                                   rtol=1e-12, atol=1e-9)


def test_stepper_holds_equilibrium(design):
    p, _, x0 = design
    step = make_stepper(RobotPlant(p), DT)
    x = jnp.asarray(x0)
    for _ in range(100):
        x = step(x, 0.0)  # valve closed: the held pressures keep the robot balanced
    np.testing.assert_allclose(np.asarray(x)[:2], x0[:2], atol=1e-9)


# ---------------------------------------------------------------------------------------
# equivalence: runtime + emulator (lockstep, in process) vs an independent JAX simulation
# ---------------------------------------------------------------------------------------


def _assert_matches_reference(log, xs, us, ts):
    """The runtime + emulator log equals the JAX simulation: angles and rates to 1e-6 (rad,
    rad/s), pressures to 1e-6 relative, valve command and torque to 1e-6."""
    for i, name in enumerate(("q1", "q2", "q1dot", "q2dot")):
        np.testing.assert_allclose(log[name], xs[:, i], rtol=0, atol=1e-6, err_msg=name)
    for i, name in ((4, "p1"), (5, "p2")):
        np.testing.assert_allclose(log[name], xs[:, i], rtol=1e-6, atol=0, err_msg=name)
    np.testing.assert_allclose(log["valve"], us, rtol=0, atol=1e-6)
    np.testing.assert_allclose(log["torque"], ts, rtol=0, atol=1e-6)


def _reference(p, doc, x0, steps, push_step, push_q1dot):
    """The exported discrete-time design simulated in JAX: the runtime's rate filter, state
    feedback, torque clip and force law (pneumatic module's valve_command) per period, the
    valve command held over the period, the same RK4 plant stepper."""
    act = p.actuator
    K = jnp.asarray(doc["controller"]["K"])
    xe = jnp.asarray(doc["controller"]["x_eq"])
    ue = doc["controller"]["u_eq"]
    tmax = doc["limits"]["torque_max"]
    w = 2 * math.pi * doc["velocity_filter"]["cutoff_hz"]
    a = -math.expm1(-w * DT)
    g = a / DT
    step = make_stepper(RobotPlant(p), DT)

    def body(carry, k):
        x, qp, v = carry
        q = x[:2]
        v = jnp.where(k == 0, jnp.zeros(2), v - a * v + g * (q - qp))
        y = jnp.concatenate([q - xe[:2], v - xe[2:]])
        torque = jnp.clip(ue - K @ y, -tmax, tmax)
        J = pn.moment_arm(act, q[1])
        u = pn.valve_command(act, pn.piston_position(act, q[1]), J * v[1], x[4], x[5], torque / J)
        xk = x
        x = x.at[2].add(jnp.where(k == push_step, push_q1dot, 0.0))
        return (step(x, u), q, v), (xk, u, torque)

    _, (xs, us, ts) = jax.lax.scan(body, (jnp.asarray(x0), jnp.zeros(2), jnp.zeros(2)),
                                   jnp.arange(steps))
    return np.asarray(xs), np.asarray(us), np.asarray(ts)


def test_lockstep_closed_loop_matches_jax_simulation(design):
    p, sf, x0 = design
    doc = export_artifact(p, sf, dt=DT)
    steps, push_at, push = 5000, 1.0, 0.3
    emu = Emulator(p, x0, DT, faults=Faults(push_at_s=push_at, push_q1dot=push))
    log = run_inprocess(_runtime(doc), emu, steps)
    xs, us, ts = _reference(p, doc, x0, steps, round(push_at / DT), push)
    assert log["safe"].max() == 0.0
    assert np.degrees(np.abs(xs[:, 0] - x0[0]).max()) > 5.0  # the push does move the robot
    _assert_matches_reference(log, xs, us, ts)


# ---------------------------------------------------------------------------------------
# faults
# ---------------------------------------------------------------------------------------


def test_sensor_nan_trips_runtime(design):
    p, sf, x0 = design
    emu = Emulator(p, x0, DT, faults=Faults(nan_at_s=0.05))
    log = run_inprocess(_runtime(export_artifact(p, sf, dt=DT)), emu, 100)
    k = np.argmax(log["safe"] > 0)
    assert log["t"][k] == pytest.approx(0.05)
    assert log["safe"][:k].max() == 0 and log["safe"][k:].min() == 1
    from jaxacrobot.runtime import REASON_CODES
    assert REASON_CODES[int(log["reason_code"][k])] == Reason.NONFINITE_SENSOR


def test_stuck_and_noisy_sensors(design):
    p, _, x0 = design
    emu = Emulator(p, x0, DT, faults=Faults(stuck_at_s=0.002, push_at_s=0.0, push_q1dot=0.5))
    frames = []
    for _ in range(6):
        frames.append(emu.sensor_frame())
        emu.advance(0.0)
    assert frames[2].q1 == frames[5].q1 and frames[2].q2 == frames[5].q2
    assert emu.x[0] != frames[5].q1  # the robot moves on, the reading does not
    emu = Emulator(p, x0, DT, faults=Faults(noise_q_rad=1e-3, noise_p_pa=100.0), seed=1)
    f = np.array([emu.sensor_frame()[1:] for _ in range(2000)])
    np.testing.assert_allclose(f.std(axis=0), [1e-3, 1e-3, 100.0, 100.0], rtol=0.1)


def test_push_is_a_q1_velocity_impulse(design):
    p, _, x0 = design
    emu = Emulator(p, x0, DT, faults=Faults(push_at_s=0.0105, push_q1dot=0.4))
    for _ in range(10):
        emu.advance(0.0)
    assert not emu.pushed
    x_before = emu.x.copy()
    emu.advance(0.0)
    assert emu.pushed and emu.x[0] > x_before[0]
    assert emu.x[2] == pytest.approx(x_before[2] + 0.4, abs=0.01)


def test_link_loss_duplication_reordering_delay():
    rng = np.random.default_rng(0)
    link = Link(Faults(loss=0.1), rng)
    for i in range(2000):
        link.push(0.0, bytes([i % 256]))
    assert 150 < link.counts["lost"] < 250 and len(link.due(0.0)) == 2000 - link.counts["lost"]
    link = Link(Faults(duplicate=0.5, reorder=0.3, reorder_s=0.002, delay_s=0.001), rng)
    for i in range(100):
        link.push(i * 1e-3, i.to_bytes(2, "little"))
    assert link.due(0.0005) == []  # delayed
    out = [int.from_bytes(b, "little") for b in link.due(1.0)]
    assert len(out) == 100 + link.counts["duplicated"]
    assert out != sorted(out) and sorted(set(out)) == list(range(100))


def test_fall_freezes_on_the_ground(design):
    p, _, x0 = design
    x = x0.copy()
    x[2] = -3.0
    emu = Emulator(p, x, DT)
    for _ in range(2000):
        emu.advance(0.0)
        if emu.fallen:
            break
    assert emu.fallen and emu.x[0] == 0.0


# ---------------------------------------------------------------------------------------
# loopback UDP: runtime process + emulator, real time, 2 % loss
# ---------------------------------------------------------------------------------------


def test_loopback_udp_with_packet_loss_stays_up(design, tmp_path):
    from jaxacrobot.emulator.deploy import run_deployment

    p, sf, x0 = design
    # shared-host timing limits: on an oversubscribed CI host preemption, not the runtime,
    # sets the latency tail (experiments/deploy_demo.py HOST_TOLERANT)
    doc = export_artifact(p, sf, dt=DT, limits={"max_step_s": 0.02, "max_frame_age_s": 0.1})
    rep = run_deployment(doc, p, x0, out_dir=tmp_path, duration_s=4.0,
                         faults=Faults(loss=0.02, push_at_s=1.0, push_q1dot=0.2), seed=0,
                         runtime_timeout_s=10.0,
                         runtime_args=("--max-age", "0.1", "--watchdog", "0.2"))
    assert rep["stays_up"], json.dumps(rep)[:2000]
    assert rep["runtime_returncode"] == 0
    assert rep["emulator"]["link"]["lost"] > 0
    assert rep["runtime"]["steps"] > 2000  # of 4000 periods (lost frames, missed ticks)
    assert rep["max_abs_dq1_deg"] > 2.0  # the push was felt
    assert (tmp_path / "runtime_log.npz").is_file() and (tmp_path / "emulator_log.npz").is_file()


# ---------------------------------------------------------------------------------------
# equivalence across processes: `python -m jaxacrobot.runtime run` and `jaxacrobot emulate`
# (lockstep) as two child processes over loopback UDP vs the same JAX simulation
# ---------------------------------------------------------------------------------------


def _first_json_line(proc, timeout_s: float) -> dict:
    """The child's first stdout line as JSON, waiting at most ``timeout_s`` (never blocks
    longer: a child that hangs before printing fails the test instead of hanging it)."""
    ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
    if not ready:
        raise AssertionError(f"{proc.args[:4]}: no output within {timeout_s} s")
    line = proc.stdout.readline()
    try:
        return json.loads(line)
    except json.JSONDecodeError:
        raise AssertionError(f"{proc.args[:4]}: not JSON: {line!r}") from None


def _stop(proc, timeout_s: float = 10.0) -> tuple[str, str]:
    """SIGTERM (then SIGKILL) a child if it still runs; returns its (stdout, stderr)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.communicate()


def _events(stdout: str) -> dict[str, dict]:
    out = {}
    for line in stdout.splitlines():
        try:
            ev = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(ev, dict) and "event" in ev:
            out[ev["event"]] = ev
    return out


def test_cross_process_lockstep_udp_matches_jax_simulation(design, tmp_path):
    """Item 7 across process boundaries: the runtime (numpy only, its own process, the real
    fixed-rate loop runner and UDP transport) and the emulator (`jaxacrobot emulate`, its own
    process, lockstep pacing) close the loop over loopback UDP for 5 s without faults; the
    emulator's log equals the JAX simulation of the exported design to 1e-6.

    Only limits that do not enter the control law are loosened for the shared host: the step
    overrun limit, the frame-gap / loop watchdog limit, the UDP frame-age and watchdog limits
    (in lockstep the robot's clock falls behind the wall clock, which the UDP age filter would
    otherwise call stale)."""
    from jaxacrobot.emulator.deploy import free_udp_port

    p, sf, _ = design
    # max_frame_age_s is also the loop runner's frame timeout: the emulator process, too, is
    # descheduled for tens of ms on a loaded host (69 ms seen), which is not a lost frame
    doc = export_artifact(p, sf, dt=DT, limits={"max_step_s": 0.05, "max_frame_age_s": 2.0})
    art = tmp_path / "controller.json"
    write_artifact(doc, art)
    steps = 5000
    cfg_path = tmp_path / "emulate.toml"
    cfg_path.write_text(
        '[setpoint]\nq1_deg = 45.0\n'
        f'[emulator]\ndt = {DT}\nduration_s = {steps * DT}\npacing = "lockstep"\n'
        'q1_offset_deg = 4.0\nq2_offset_deg = -3.0\n')  # a real transient, no fault injection
    cfg = load_toml(EmulatorSpec, cfg_path)
    x0 = cfg.initial_state()
    host = "127.0.0.1"
    rt_port, robot_port = free_udp_port(host), free_udp_port(host)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    popen = dict(stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    runtime = subprocess.Popen(
        [sys.executable, "-m", "jaxacrobot.runtime", "run", str(art),
         "--bind", f"{host}:{rt_port}", "--peer", f"{host}:{robot_port}",
         "--duration", "240", "--max-age", "240", "--watchdog", "5",
         "--log", str(tmp_path / "runtime_log.npz")], **popen)
    emulator = None
    try:
        ev = _first_json_line(runtime, 60.0)
        assert ev.get("event") == "ready", ev
        emulator = subprocess.Popen(
            [sys.executable, "-m", "jaxacrobot.cli", "emulate", str(cfg_path),
             "--port", str(robot_port), "--peer-port", str(rt_port),
             "--log", str(tmp_path / "emulator_log.npz")], **popen)
        try:
            emu_out, emu_err = emulator.communicate(timeout=240)
        except subprocess.TimeoutExpired:
            emu_out, emu_err = _stop(emulator)
            raise AssertionError(f"emulator did not finish within 240 s: {emu_err[-2000:]}")
        assert emulator.returncode == 0, emu_err[-2000:]
    finally:
        rt_out, rt_err = _stop(runtime)
        if emulator is not None:
            _stop(emulator)
    assert runtime.returncode == 0, rt_err[-2000:]
    emu_ev, rt_ev = _events(emu_out), _events(rt_out)
    assert emu_ev["stopped"]["periods"] == steps and not emu_ev["stopped"]["fallen"]
    assert rt_ev["stopped"]["udp_drops"]["stale"] == 0, rt_ev["stopped"]
    with np.load(tmp_path / "emulator_log.npz") as z:
        log = {k: z[k] for k in z.files}
    # every period was closed by the command answering its own frame (no held command)
    assert log["answered"].min() == 1.0, np.flatnonzero(log["answered"] < 1)[:10]
    assert log["safe"].max() == 0.0
    xs, us, ts = _reference(p, doc, x0, steps, -1, 0.0)
    assert np.degrees(np.abs(xs[:, 0] - xs[-1, 0]).max()) > 2.0  # a real transient
    _assert_matches_reference(log, xs, us, ts)
