"""Anti-windup of the dynamic controller (observer-form back-calculation, off by default)."""

from __future__ import annotations

import numpy as np
import pytest
from rt_helpers import FakeClock, eq_frame, make_doc

from jaxacrobot.runtime import BalanceRuntime, from_document
from jaxacrobot.runtime.antiwindup import check_gain, dare, observer_gain
from jaxacrobot.runtime.artifact import discretize


def _integrating_doc(ki: float = 20.0) -> dict:
    """A PI-type dynamic controller: the paper's LQR gain plus the integral of the q1 error,
    ``du = -K y - ki * int(y_q1)``: one marginally stable (integrating) state, the classic
    windup case."""
    doc = make_doc("lqr", "torque")
    K = np.array(doc["controller"]["K"], dtype=float)
    A = np.zeros((1, 1))
    B = np.array([[1.0, 0.0, 0.0, 0.0]])
    C = np.array([[-ki]])
    D = -K[None, :]
    dt = doc["controller"]["dt"]
    Ad, Bd, Cd, Dd = discretize(A, B, C, D, dt, "zoh")
    doc["controller"] = {
        "kind": "linear", "A": A.tolist(), "B": B.tolist(), "C": C.tolist(), "D": D.tolist(),
        "x_eq": doc["controller"]["x_eq"], "u_eq": doc["controller"]["u_eq"],
        "discrete": {"method": "zoh", "dt": dt, "Ad": Ad.tolist(), "Bd": Bd.tolist(),
                     "Cd": Cd.tolist(), "Dd": Dd.tolist()},
    }
    return doc


def _rt(doc, **kw):
    return BalanceRuntime(from_document(doc, verify_checksum=False), clock=FakeClock(), **kw)


def _saturate(rt, doc, steps, dq1=0.6):
    """Holds the robot 0.6 rad off its set point: the torque saturates on every step."""
    states, torques = [], []
    for k in range(steps):
        cmd = rt.step(eq_frame(doc, t=1e-3 * (k + 1), dq1=dq1))
        assert not cmd.safe, cmd
        torques.append(cmd.torque)
        states.append(rt.controller_state().copy())
    return np.array(states), np.array(torques)


def test_default_is_off_and_windup_grows_without_bound():
    doc = _integrating_doc()
    rt = _rt(doc)
    assert rt.anti_windup_gain is None
    xs, ts = _saturate(rt, doc, 4000)
    tmax = doc["limits"]["torque_max"]
    assert np.all(np.abs(ts) == tmax)
    # the integrator keeps integrating the error the saturated torque cannot remove
    n1, n2 = np.abs(xs[1999]).max(), np.abs(xs[3999]).max()
    assert n2 > 1.9 * n1 > 0


def test_back_calculation_bounds_the_state_under_sustained_saturation():
    doc = _integrating_doc()
    rt_off, rt_on = _rt(doc), _rt(doc, anti_windup="observer")
    x_off, t_off = _saturate(rt_off, doc, 4000)
    x_on, t_on = _saturate(rt_on, doc, 4000)
    np.testing.assert_array_equal(t_on, t_off)  # the same saturated command is sent
    # bounded: the conditioned state settles (Ad - L Cd is Schur) instead of growing
    assert np.abs(x_on[-1] - x_on[1999]).max() <= 1e-9 * max(1.0, np.abs(x_on[-1]).max())
    assert np.abs(x_on).max() < 0.05 * np.abs(x_off).max()
    # and the state is consistent with the limit: its unsaturated output is (about) the limit
    tmax = doc["limits"]["torque_max"]
    d = doc["controller"]["discrete"]
    y = np.array(eq_frame(doc, t=0.0, dq1=0.6)[1:3] + (0.0, 0.0)) - doc["controller"]["x_eq"]
    u = doc["controller"]["u_eq"] + (np.array(d["Cd"]) @ x_on[-1] + np.array(d["Dd"]) @ y).item()
    assert abs(u) < 2.0 * tmax

    # recovery: the robot is brought back to the set point slowly (1 s ramp, then held): the
    # wound-up integrator keeps the torque saturated against the robot; the conditioned one
    # leaves saturation
    def recover(rt):
        out = []
        for k in range(1200):
            dq1 = 0.6 * max(0.0, 1.0 - (k + 1) / 1000)
            out.append(rt.step(eq_frame(doc, t=4.0 + 1e-3 * (k + 1), dq1=dq1)).torque)
        return np.array(out)

    r_off, r_on = recover(rt_off), recover(rt_on)
    assert np.all(r_off[-200:] == -tmax)  # still saturated, now pushing the robot over
    assert np.abs(r_on[-200:]).max() < tmax


def test_no_effect_without_saturation():
    doc = make_doc("hinf", n_states=19)
    rt_off, rt_on = _rt(doc), _rt(doc, anti_windup="observer")
    for k in range(1000):
        f = eq_frame(doc, t=1e-3 * (k + 1), dq1=0.05 * np.sin(k / 60), dq2=0.05 * np.sin(k / 90))
        a, b = rt_off.step(f), rt_on.step(f)
        assert abs(a.torque) < doc["limits"]["torque_max"]
        assert a == b
    np.testing.assert_array_equal(rt_on.controller_state(), rt_off.controller_state())


def test_observer_gain_stabilizes_the_19_state_controller():
    d = make_doc("hinf", n_states=19)["controller"]["discrete"]
    Ad, Cd = np.array(d["Ad"]), np.array(d["Cd"])
    L = observer_gain(Ad, Cd)
    assert L.shape == (19,)
    assert np.max(np.abs(np.linalg.eigvals(Ad - np.outer(L, Cd[0])))) < 1.0


def test_dare_solves_the_riccati_equation():
    rng = np.random.default_rng(1)
    A = rng.standard_normal((4, 4))
    B = rng.standard_normal((4, 1))
    Q, R = np.eye(4), np.array([[0.5]])
    X = dare(A, B, Q, R)
    res = A.T @ X @ A - A.T @ X @ B @ np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A) + Q - X
    assert np.abs(res).max() <= 1e-8 * np.abs(X).max()
    K = np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A)
    assert np.max(np.abs(np.linalg.eigvals(A - B @ K))) < 1.0


def test_bad_anti_windup_settings_are_rejected():
    doc = _integrating_doc()
    with pytest.raises(ValueError, match="anti_windup"):
        _rt(doc, anti_windup="clamp")
    with pytest.raises(ValueError, match=r"shape \(1,\)"):
        _rt(doc, anti_windup=[1.0, 2.0])
    with pytest.raises(ValueError, match="Schur"):
        _rt(doc, anti_windup=[0.0])  # leaves the integrator marginal
    with pytest.raises(ValueError, match="state feedback"):
        _rt(make_doc("lqr"), anti_windup="observer")
    L = _rt(doc, anti_windup=[-0.02]).anti_windup_gain
    np.testing.assert_array_equal(L, [-0.02])
    d = doc["controller"]["discrete"]
    np.testing.assert_array_equal(check_gain(np.array(d["Ad"]), np.array(d["Cd"]), [-0.02]),
                                  [-0.02])


def test_runner_cli_rejects_anti_windup_for_state_feedback(tmp_path):
    import subprocess
    import sys

    from rt_helpers import REPO_ROOT, subprocess_env

    from jaxacrobot.runtime import write_artifact

    path = tmp_path / "lqr.json"
    write_artifact(make_doc("lqr"), path)
    out = subprocess.run([sys.executable, "-m", "jaxacrobot.runtime", "run", str(path),
                          "--bind", "127.0.0.1:0", "--anti-windup", "observer", "--steps", "1"],
                         capture_output=True, text=True, env=subprocess_env(), cwd=REPO_ROOT,
                         timeout=60)
    assert out.returncode == 2 and "state feedback" in out.stderr
