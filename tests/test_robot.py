"""The robot preset, its equilibria, plant fidelities, LQR designs and COM identification.

References: (1) the dynamics residual at the computed equilibria (closed form: zero);
(2) python-control's ``lqr`` (SLICOT/scipy) on the same linearization; (3) the paper's printed
5-state gains (Sec. IV), to the residual recorded in experiments/results/robot_fit/result.json;
(4) exactness of the force law: with the valve unsaturated the 6-state pneumatic plant
reproduces the 5-state torque-lag plant; (5) Gauss-Newton covariance for identification.
"""

import dataclasses
import json
import math
import os

import control as ct
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxacrobot.model as model
from helpers import with_actuator
from jaxacrobot.control.designs import PAPER_Q5, PAPER_R5, gain_schedule, robot_lqr, scheduled_gain
from jaxacrobot.model import pneumatic as pn
from jaxacrobot.sim import rollout

RESULT = os.path.join(os.path.dirname(__file__), "..", "experiments", "results", "robot_fit", "result.json")
SET_POINTS = np.radians([30.0, 45.0, 60.0])
K5_PAPER = np.array([[46.0, 64.0, 25.5, 15.7, 3.5], [49.0, 68.6, 25.2, 16.0, 3.7], [50.8, 71.1, 25.1, 16.1, 3.8]])


# one compiled design function for the whole file (robot_lqr traces jacfwd + the Riccati solve)
_lqr = jax.jit(robot_lqr, static_argnums=2)


@pytest.fixture(scope="module")
def p():
    return model.robot()


@pytest.fixture(scope="module")
def p5():
    return model.robot(kp=model.ROBOT_KP_5STATE)


# ---------------------------------------------------------------------------------------
# Equilibria
# ---------------------------------------------------------------------------------------


def test_equilibrium_residual_and_stroke(p):
    q1s = jnp.radians(jnp.linspace(30.0, 60.0, 31))
    x_eq, tau_eq = jax.jit(jax.vmap(lambda q: model.equilibrium(p, q)))(q1s)
    resid = jax.vmap(lambda x, u: model.dynamics(p, x, u))(x_eq, tau_eq)
    assert float(jnp.max(jnp.abs(resid))) <= 1e-10
    np.testing.assert_array_equal(x_eq[:, 0], q1s)
    # link 2's centre of mass above joint 2: the balancing branch
    assert bool(jnp.all(jnp.sin(x_eq[:, 0] + x_eq[:, 1]) > 0))
    act = p.actuator
    assert bool(jnp.all((x_eq[:, 1] > act.linkage.q2_min) & (x_eq[:, 1] < act.linkage.q2_max)))
    x = pn.piston_position(act, x_eq[:, 1])
    assert bool(jnp.all((x > 0) & (x < act.linkage.stroke)))
    # the lag and pneumatic plants are at rest there too, at their own set points
    for fid in ("lag", "pneumatic"):
        plant = model.make_plant(p, fid)
        n = plant.n_states
        for i in (0, 15, 30):
            z = plant.lift(x_eq[i], tau_eq[i])
            assert z.shape == (n,)
            scale = 1.0 if fid == "lag" else 1e5  # Pa/s for the pressures
            assert float(jnp.max(jnp.abs(plant.vector_field(z, tau_eq[i])) / jnp.array([1, 1, 1, 1, scale, scale][:n]))) <= 1e-9
        z_eq, u_eq = plant.set_point(q1s[15])
        np.testing.assert_allclose(z_eq, plant.lift(x_eq[15], tau_eq[15]), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(u_eq, tau_eq[15], rtol=1e-12)


def test_equilibrium_matches_wheeled_closed_form_and_is_differentiable():
    pw = dataclasses.replace(model.wheeled(0.625), alpha1=0.2)
    q1 = 1.2
    x_eq, tau = model.equilibrium(pw, q1)
    assert float(jnp.max(jnp.abs(model.dynamics(pw, x_eq, tau)))) <= 1e-12
    # derivative of the balance angle with respect to lc2, against central differences
    g = jax.grad(lambda lc2: model.equilibrium(dataclasses.replace(pw, lc2=lc2), q1)[0][1])(pw.lc2)
    h = 1e-6
    fd = (model.equilibrium(dataclasses.replace(pw, lc2=pw.lc2 + h), q1)[0][1]
          - model.equilibrium(dataclasses.replace(pw, lc2=pw.lc2 - h), q1)[0][1]) / (2 * h)
    np.testing.assert_allclose(g, fd, rtol=1e-6)


def test_no_equilibrium_raises_or_gives_nan():
    # Spong's Acrobot leaning 60 deg from vertical: link 2 cannot bring the COM back
    with pytest.raises(ValueError, match="no balance point"):
        model.equilibrium(model.spong(), math.radians(30.0))
    x_eq, tau = jax.jit(model.equilibrium)(model.spong(), math.radians(30.0))
    assert bool(jnp.all(jnp.isnan(x_eq[1]))) and bool(jnp.isnan(tau))


# ---------------------------------------------------------------------------------------
# Plant fidelities
# ---------------------------------------------------------------------------------------


def test_plant_vector_field_shapes_and_errors(p):
    for fid, n in (("ideal", 4), ("lag", 5), ("pneumatic", 6)):
        plant = model.make_plant(p, fid)
        assert plant.n_states == n == len(plant.state_names) == model.PlantSpec(fid).n_states
        x = plant.lift(jnp.array([0.8, 0.4, 0.1, -0.2]), 1.0)
        assert plant.vector_field(x, 1.0).shape == (n,)
        # a batch in the trailing axes (the tuning surrogate's layout) equals the vmapped field
        xs = jnp.stack([x, x + 0.01, x - 0.02], axis=1)
        us = jnp.array([1.0, 0.5, -0.3])
        np.testing.assert_array_equal(plant.vector_field(xs, us),
                                      jax.vmap(plant.vector_field, in_axes=(1, 0), out_axes=1)(xs, us))
    with pytest.raises(ValueError, match="fidelity"):
        model.make_plant(p, "hydraulic")
    with pytest.raises(ValueError, match="actuator"):
        model.make_plant(model.spong(), "lag")


def test_pneumatic_plant_reproduces_torque_lag_when_unsaturated(p5):
    """With kv = 1 and the valve inside its range the force law is exact: tau2 = J F obeys
    the lag of eq. (5), so the 6- and 5-state closed loops coincide."""
    q1 = SET_POINTS[1]
    design = _lqr(p5, q1, "lag")
    law = lambda z5: design.u_eq - design.K @ (z5 - design.x_eq)
    x0 = design.x_eq[:4] + jnp.array([0.03, -0.03, 0.0, 0.0])
    f5 = model.TorqueLagPlant(p5).vector_field
    pneumatic = model.PneumaticPlant(p5)
    f6 = pneumatic.vector_field
    act = p5.actuator

    def lag_state(z6):  # the pneumatic state seen as the lag state
        return jnp.append(z6[:4], pneumatic.joint_torque(z6, 0.0))

    n, dt = 3000, 1e-3
    z5 = jax.jit(lambda: rollout(lambda z, _: f5(z, law(z)), jnp.append(x0, design.u_eq), jnp.zeros((n, 0)), dt))()
    z6 = jax.jit(lambda: rollout(lambda z, _: f6(z, law(lag_state(z))),
                                 pneumatic.lift(x0, design.u_eq), jnp.zeros((n, 0)), dt))()
    u_v = jax.vmap(lambda z: pn.force_law(act, pn.piston_position(act, z[1]), pn.piston_velocity(act, z[1], z[3]),
                                           z[4], z[5], law(lag_state(z)) / pn.moment_arm(act, z[1])))(z6)
    ch = act.chambers
    assert float(jnp.max(jnp.abs(u_v))) < act.loop.valve_max
    assert float(jnp.max(jnp.abs(z6[:, 4:] - jnp.clip(z6[:, 4:], ch.P0 + ch.p_band, ch.Ps - ch.p_band)))) == 0.0
    np.testing.assert_allclose(z6[:, :4], z5[:, :4], atol=1e-7)
    np.testing.assert_allclose(jax.vmap(lag_state)(z6)[:, 4], z5[:, 4], atol=1e-6)
    # and the design balances: the 0.03 rad offset has shrunk tenfold after 3 s
    assert float(jnp.max(jnp.abs(z5[-1, :4] - design.x_eq[:4]))) < 3e-3


# ---------------------------------------------------------------------------------------
# LQR designs
# ---------------------------------------------------------------------------------------


def test_robot_lqr_matches_python_control_and_the_paper(p5):
    with open(RESULT) as fh:
        saved = json.load(fh)
    for i, q1 in enumerate(SET_POINTS):
        d = _lqr(p5, q1, "lag")
        K_ref, _, _ = ct.lqr(np.asarray(d.A), np.asarray(d.B), np.diag(PAPER_Q5), PAPER_R5)
        np.testing.assert_allclose(d.K, K_ref[0], rtol=1e-8)
        assert bool(d.ok) and bool(jnp.all(d.poles.real < 0))
        # the fit's recorded residual, and the printed gains to within it
        np.testing.assert_allclose(d.K, saved["residual"]["K_fit"][i], atol=1e-3)
        assert float(jnp.max(jnp.abs(d.K - K5_PAPER[i]))) <= saved["residual"]["max_abs_dK"] + 1e-3
        # the linearization of the lag carries the equilibrium torque through dJ/dq2
        act = p5.actuator
        c = d.u_eq * pn.moment_arm_slope(act, d.x_eq[1]) / pn.moment_arm(act, d.x_eq[1])
        np.testing.assert_allclose(d.A[4, 3], c, rtol=1e-10)
        np.testing.assert_allclose(d.A[4, 4], -act.loop.kp, rtol=1e-12)
    d4 = robot_lqr(p5, SET_POINTS[1], "ideal", Q=[1.0, 2.0, 0.5, 0.1], R=0.3)
    K_ref, _, _ = ct.lqr(np.asarray(d4.A), np.asarray(d4.B), np.diag([1.0, 2.0, 0.5, 0.1]), 0.3)
    np.testing.assert_allclose(d4.K, K_ref[0], rtol=1e-8)
    assert d4.K.shape == (4,)


def test_gain_schedule_interpolates_designs(p5):
    grid = jnp.radians(jnp.array([30.0, 40.0, 50.0, 60.0]))
    sched = gain_schedule(p5, grid, "lag")
    assert sched.K.shape == (4, 5) and bool(jnp.all(sched.ok))
    for i in range(4):
        K, x_eq, u_eq = scheduled_gain(sched, grid[i])
        np.testing.assert_allclose(K, _lqr(p5, grid[i], "lag").K, rtol=1e-9)
        np.testing.assert_allclose(x_eq, sched.x_eq[i], rtol=1e-12)
    K_mid, _, _ = scheduled_gain(sched, 0.5 * (grid[1] + grid[2]))
    np.testing.assert_allclose(K_mid, 0.5 * (sched.K[1] + sched.K[2]), rtol=1e-12)
    with pytest.raises(ValueError, match="increasing"):
        gain_schedule(p5, grid[::-1])


def test_robot_preset_matches_fit_result(p):
    with open(RESULT) as fh:
        saved = json.load(fh)
    fitted = saved["fitted"]
    for name in ("m1", "m2", "l1", "r", "lc1", "alpha1", "lc2", "b1", "b2"):
        assert getattr(p, name) == pytest.approx(fitted[name], rel=1e-5, abs=1e-6), name
    assert p.I1 == pytest.approx(fitted["m1"] * fitted["k1"] ** 2, rel=1e-5)
    assert p.I2 == pytest.approx(fitted["m2"] * fitted["k2"] ** 2, rel=1e-5)
    assert model.ROBOT_KP_5STATE == pytest.approx(fitted["kp"], rel=1e-5)
    assert p.actuator.loop.kp == pytest.approx(2 * math.pi * 10.0)
    assert float(pn.force_bandwidth(p.actuator).hz) == pytest.approx(10.0, rel=1e-6)


# ---------------------------------------------------------------------------------------
# Centre-of-mass identification
# ---------------------------------------------------------------------------------------


def _synthetic(p_true, sigma_q2, sigma_tau, seed, with_tau):
    q1 = jnp.radians(jnp.linspace(25.0, 65.0, 12))
    x_eq, tau = jax.vmap(lambda q: model.equilibrium(p_true, q))(q1)
    rng = np.random.default_rng(seed)
    q2 = x_eq[:, 1] + sigma_q2 * rng.standard_normal(q1.shape[0])
    t = tau + sigma_tau * rng.standard_normal(q1.shape[0]) if with_tau else None
    return model.PoseObservations(q1, jnp.asarray(q2), None if t is None else jnp.asarray(t))


def test_identify_com_recovers_parameters_within_three_sigma(p):
    sigma_q2, sigma_tau = math.radians(0.3), 0.02
    guess = dataclasses.replace(p, lc1=p.lc1 * 1.2, alpha1=p.alpha1 + 0.1, lc2=p.lc2 * 0.85)
    obs = _synthetic(p, sigma_q2, sigma_tau, seed=1, with_tau=True)
    fit = model.identify_com(guess, obs, sigma_q2=sigma_q2, sigma_tau=sigma_tau)
    assert fit.names == ("lc1", "alpha1", "lc2")
    truth = np.array([p.lc1, p.alpha1, p.lc2])
    assert np.all(np.abs(np.asarray(fit.values) - truth) <= 3 * np.asarray(fit.std)), (fit.values, truth, fit.std)
    assert 0.3 < float(fit.chi2) < 3.0
    # poses alone: two of the three (lc2 known)
    obs_q = _synthetic(p, sigma_q2, 0.0, seed=2, with_tau=False)
    fit_q = model.identify_com(dataclasses.replace(p, lc1=p.lc1 * 1.2, alpha1=p.alpha1 + 0.1), obs_q, sigma_q2=sigma_q2)
    assert fit_q.names == ("lc1", "alpha1")
    assert np.all(np.abs(np.asarray(fit_q.values) - truth[:2]) <= 3 * np.asarray(fit_q.std))
    # ... and asking poses for all three is refused, naming the combination
    with pytest.raises(ValueError, match="cannot separate"):
        model.identify_com(guess, obs_q, fit=("lc1", "alpha1", "lc2"), sigma_q2=sigma_q2)


def test_robot_lqr_refuses_a_balance_pose_outside_the_cylinder_range():
    p = model.robot()
    narrow = dataclasses.replace(p, actuator=with_actuator(p.actuator, q2_min=0.6, q2_max=1.2))
    with pytest.raises(ValueError, match=r"^q1: .*outside the cylinder's working range"):
        robot_lqr(narrow, math.radians(45.0), "ideal")
    robot_lqr(p, math.radians(45.0), "ideal")  # q2 = 23.3 deg is inside [-11.5, 68.8] deg
