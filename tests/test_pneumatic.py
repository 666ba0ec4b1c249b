"""The pneumatic actuator against references that do not share its derivation.

References: (1) autodiff of the cylinder length (J = dS/dq2, dJ/dq2 = d^2 S/dq2^2);
(2) closed forms: adiabatic compression P V^k = const with the valve shut, exp(-kp t) decay
of the force error with the law matched, kp / (s + kp) for the small-signal force response;
(3) the 4-state ideal-torque model as the kp -> infinity limit of the torque lag;
(4) a time-domain sine sweep of the nonlinear pressure dynamics for the bandwidth.
"""

import dataclasses
import math

import control as ct
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxacrobot.model as model
from helpers import with_actuator
from jaxacrobot.model import pneumatic as pn
from jaxacrobot.model.plant import lag_dynamics
from jaxacrobot.sim import rollout

ACT = pn.PneumaticActuator()


def _random_actuator(rng):
    """A random linkage whose q2 range sits in the middle of one half-turn of s."""
    C, F = rng.uniform(0.03, 0.1), rng.uniform(0.15, 0.3)
    A, B, D, E = rng.uniform(0.01, 0.1, 4)
    off = math.atan2(A, B) - math.atan2(D, E)
    s_mid = rng.uniform(1.2, 1.9)
    q2_mid = s_mid - off
    q2_min, q2_max = q2_mid - 0.5, q2_mid + 0.5
    S = lambda q2: math.sqrt(C**2 + F**2 - 2 * C * F * math.cos(q2 + off))
    S0 = S(q2_min) - 0.001
    return pn.PneumaticActuator(linkage=pn.Linkage(A=A, B=B, C=C, D=D, E=E, F=F, S0=S0, stroke=S(q2_max) - S0 + 0.001,
                                                   q2_min=q2_min, q2_max=q2_max))


# ---------------------------------------------------------------------------------------
# 1. Cylinder kinematics
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_moment_arm_is_derivative_of_cylinder_length(seed):
    act = ACT if seed == 0 else _random_actuator(np.random.default_rng(seed))
    q2 = jnp.linspace(act.linkage.q2_min, act.linkage.q2_max, 41)
    dS = jax.vmap(jax.grad(lambda q: pn.cylinder_length(act, q)))(q2)
    dJ = jax.vmap(jax.grad(lambda q: pn.moment_arm(act, q)))(q2)
    np.testing.assert_allclose(pn.moment_arm(act, q2), dS, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(pn.moment_arm_slope(act, q2), dJ, rtol=1e-11, atol=1e-14)
    # tau2 = J F is the virtual work of the piston force: tau2 q2dot = F Sdot
    x_dot = pn.piston_velocity(act, q2, 0.7)
    np.testing.assert_allclose(x_dot, 0.7 * dS, rtol=1e-12)


def test_q2_range_keeps_piston_in_stroke_and_arm_away_from_zero():
    for act in (ACT, _random_actuator(np.random.default_rng(3))):
        q2 = jnp.linspace(act.linkage.q2_min, act.linkage.q2_max, 201)
        x = pn.piston_position(act, q2)
        J = pn.moment_arm(act, q2)
        assert float(x.min()) >= -1e-9 and float(x.max()) <= act.linkage.stroke + 1e-9
        assert float(jnp.abs(J).min()) >= 0.05 * min(act.linkage.C, act.linkage.F)
        # inverse kinematics on the range's branch
        np.testing.assert_allclose(pn.q2_at_piston(act, x), q2, atol=1e-9)
        np.testing.assert_allclose(pn.piston_position(act, pn.mid_stroke_q2(act)), act.linkage.stroke / 2, atol=1e-12)


@pytest.mark.parametrize(
    "overrides,field",
    [
        ({"q2_max": 1.6}, "q2_max"),  # piston beyond the end of its stroke
        ({"S0": 0.22}, "q2_min"),  # x < 0 at the low end
        ({"A": 0.02, "B": 0.1, "q2_min": -0.5, "q2_max": 0.5}, "q2_max: the moment arm"),  # s crosses 0: J = 0
        ({"q2_min": 1.0, "q2_max": 0.5}, "q2_max"),
        ({"Ps": 9e4}, "Ps"),
        ({"valve_max": 1.5}, "valve_max"),
        ({"kp": 0.0}, "kp"),
        ({"stroke": -0.1}, "stroke"),
        ({"V10": 0.0}, "V10"),
        ({"F": float("nan")}, "F"),
        ({"k": 1.0}, "k"),
    ],
)
def test_invalid_actuator_rejected_naming_the_field(overrides, field):
    with pytest.raises(ValueError, match=field):
        with_actuator(ACT, **overrides)


def test_small_moment_arm_rejected():
    # s = q2 + a - d within 0.01 rad of pi at q2_max: one sign, but |J| ~ 0
    off = math.atan2(ACT.linkage.A, ACT.linkage.B) - math.atan2(ACT.linkage.D, ACT.linkage.E)
    with pytest.raises(ValueError, match="moment arm"):
        with_actuator(ACT, q2_min=math.pi - off - 0.3, q2_max=math.pi - off - 0.01, S0=0.25, stroke=0.1)


def test_actuator_is_a_pytree_inside_params():
    p = dataclasses.replace(model.wheeled(0.625), actuator=ACT)
    leaves, tree = jax.tree_util.tree_flatten(p)
    assert len(leaves) == 13 + sum(len(dataclasses.fields(part)) for part in (ACT.linkage, ACT.chambers, ACT.loop))
    assert jax.tree_util.tree_unflatten(tree, leaves) == p
    x = jnp.array([1.4, 0.2, 0.1, -0.3])
    # the rigid-body model ignores the actuator
    np.testing.assert_array_equal(model.dynamics(p, x, 0.3), model.dynamics(model.wheeled(0.625), x, 0.3))
    # grad with respect to an actuator field through jit
    g = jax.jit(jax.grad(lambda pp: lag_dynamics(pp, jnp.append(x, 0.5), 0.8)[4]))(p)
    fd = (lag_dynamics(dataclasses.replace(p, actuator=with_actuator(ACT, kp=ACT.loop.kp + 1e-4)),
                       jnp.append(x, 0.5), 0.8)[4]
          - lag_dynamics(dataclasses.replace(p, actuator=with_actuator(ACT, kp=ACT.loop.kp - 1e-4)),
                         jnp.append(x, 0.5), 0.8)[4]) / 2e-4
    np.testing.assert_allclose(g.actuator.loop.kp, fd, rtol=1e-7)
    with pytest.raises(ValueError, match="actuator"):
        dataclasses.replace(p, actuator="pneumatic")
    assert set(ACT.runtime_groups()) == {"cylinder", "pneumatic", "force_loop", "limits"}


# ---------------------------------------------------------------------------------------
# 2. Torque lag: converges to the ideal torque actuator as kp grows
# ---------------------------------------------------------------------------------------


def test_torque_lag_converges_to_ideal_torque_as_one_over_kp():
    p = dataclasses.replace(model.wheeled(0.625), actuator=ACT)
    x_eq, u_eq = model.upright(p)
    # a stabilizing state feedback of the 4-state model (Q = I, R = 1 LQR, python-control)
    A, B = jax.jacfwd(model.dynamics, argnums=(1, 2))(p, x_eq, u_eq)
    K = jnp.asarray(ct.lqr(np.asarray(A), np.asarray(B)[:, None], np.eye(4), 1.0)[0][0])
    x0 = x_eq + jnp.array([0.08, -0.1, 0.0, 0.0])
    dt, n = 5e-4, 3000
    law = lambda x: u_eq - K @ (x[:4] - x_eq)

    ideal = jax.jit(lambda: rollout(lambda x, _: model.dynamics(p, x, law(x)), x0, jnp.zeros((n, 0)), dt))()

    @jax.jit
    def lagged(kp):
        pk = dataclasses.replace(p, actuator=with_actuator(ACT, kp=kp))
        z0 = jnp.append(x0, law(x0))  # the torque starts at the command
        return rollout(lambda z, _: lag_dynamics(pk, z, law(z)), z0, jnp.zeros((n, 0)), dt)

    kps = [100.0, 200.0, 400.0, 800.0]
    errors = [float(jnp.max(jnp.abs(lagged(jnp.asarray(kp))[:, :4] - ideal))) for kp in kps]
    slope = np.polyfit(np.log(kps), np.log(errors), 1)[0]
    assert -1.1 < slope < -0.9, (errors, slope)
    assert errors[-1] < 5e-3


def test_torque_lag_rate_matches_lag_of_the_piston_force():
    # tau2 = J F with Fdot = -kp (F - F_d): differentiate J(q2(t)) F(t) along a path
    q2, q2dot, F, F_d = 0.3, 1.7, 120.0, 80.0
    J = pn.moment_arm(ACT, q2)
    tau_dot_ref = pn.moment_arm_slope(ACT, q2) * q2dot * F + J * (-ACT.loop.kp * (F - F_d))
    np.testing.assert_allclose(pn.torque_lag_rate(ACT, q2, q2dot, J * F, J * F_d), tau_dot_ref, rtol=1e-12)


# ---------------------------------------------------------------------------------------
# 3. Chamber pressures and the force law
# ---------------------------------------------------------------------------------------


def _prescribed_motion(amplitude=0.4, w=9.0, q2_0=0.0):
    """q2(t) = q2_0 + amplitude sin(w t): the link moved by hand."""
    return (lambda t: q2_0 + amplitude * jnp.sin(w * t)), (lambda t: amplitude * w * jnp.cos(w * t))


def test_shut_valve_is_adiabatic_compression():
    q2_of, q2dot_of = _prescribed_motion()

    def f(z, _):
        t, P1, P2 = z
        x, xdot = pn.piston_position(ACT, q2_of(t)), pn.piston_velocity(ACT, q2_of(t), q2dot_of(t))
        P1d, P2d = pn.chamber_pressure_rates(ACT, x, xdot, P1, P2, 0.0, 0.0)
        return jnp.stack([jnp.ones_like(t), P1d, P2d])

    zs = jax.jit(lambda: rollout(f, jnp.array([0.0, 3e5, 2e5]), jnp.zeros((4000, 0)), 5e-4))()
    V1, V2 = pn.chamber_volumes(ACT, pn.piston_position(ACT, q2_of(zs[:, 0])))
    inv1, inv2 = zs[:, 1] * V1**ACT.chambers.k, zs[:, 2] * V2**ACT.chambers.k
    assert float(jnp.ptp(zs[:, 1]) / 3e5) > 0.1  # the motion really compresses the gas
    np.testing.assert_allclose(inv1, inv1[0], rtol=1e-9)
    np.testing.assert_allclose(inv2, inv2[0], rtol=1e-9)


def test_matched_force_law_error_decays_as_exp_minus_kp_t():
    # the piston moves while the law holds a constant F_d; kv = 1, no saturation
    q2_of, q2dot_of = _prescribed_motion(amplitude=0.2, w=6.0)
    F_d, e0 = 50.0, 30.0
    P10, P20 = pn.pressures_for_force(ACT, F_d + e0)

    def f(z, _):
        t, P1, P2 = z
        P1d, P2d = pn.pressure_rates(ACT, q2_of(t), q2dot_of(t), P1, P2, F_d)
        return jnp.stack([jnp.ones_like(t), P1d, P2d])

    dt = 1e-4
    n = int(4.0 / ACT.loop.kp / dt)
    zs = jax.jit(lambda: rollout(f, jnp.array([0.0, P10, P20]), jnp.zeros((n, 0)), dt))()
    t, e = zs[:, 0], pn.piston_force(ACT, zs[:, 1], zs[:, 2]) - F_d
    # unsaturated throughout, so the law is exact
    x = pn.piston_position(ACT, q2_of(t))
    u = pn.force_law(ACT, x, pn.piston_velocity(ACT, q2_of(t), q2dot_of(t)), zs[:, 1], zs[:, 2], F_d)
    assert float(jnp.max(jnp.abs(u))) < ACT.loop.valve_max
    tau_fit = -1.0 / np.polyfit(np.asarray(t), np.log(np.asarray(e)), 1)[0]
    assert abs(tau_fit * ACT.loop.kp - 1.0) < 0.05
    np.testing.assert_allclose(e, e0 * jnp.exp(-ACT.loop.kp * t), rtol=1e-6)


def test_without_feed_forward_the_motion_disturbs_the_force():
    q2_of, q2dot_of = _prescribed_motion(amplitude=0.2, w=6.0)
    no_ff = with_actuator(ACT, kv=0.0)
    P10, P20 = pn.pressures_for_force(no_ff, 50.0)

    def f(z, _):
        t, P1, P2 = z
        P1d, P2d = pn.pressure_rates(no_ff, q2_of(t), q2dot_of(t), P1, P2, 50.0)
        return jnp.stack([jnp.ones_like(t), P1d, P2d])

    zs = jax.jit(lambda: rollout(f, jnp.array([0.0, P10, P20]), jnp.zeros((10000, 0)), 1e-4))()
    e = pn.piston_force(no_ff, zs[:, 1], zs[:, 2]) - 50.0
    assert float(jnp.max(jnp.abs(e))) > 1.0  # N: the compression the feed-forward cancels


def test_valve_cannot_push_pressures_past_supply_or_exhaust():
    # a huge force demand saturates the valve; side 1 fills to Ps, side 2 empties to P0
    q2 = pn.mid_stroke_q2(ACT)

    def f(z, _):
        return jnp.stack(pn.pressure_rates(ACT, q2, 0.0, z[0], z[1], 1e5))

    zs = jax.jit(lambda: rollout(f, jnp.array([3e5, 3e5]), jnp.zeros((20000, 0)), 1e-4))()
    assert float(zs[:, 0].max()) <= ACT.chambers.Ps * (1 + 1e-12)
    assert float(zs[:, 1].min()) >= ACT.chambers.P0 * (1 - 1e-12)
    np.testing.assert_allclose(zs[-1], [ACT.chambers.Ps, ACT.chambers.P0], rtol=1e-3)
    x = pn.piston_position(ACT, q2)
    u = pn.valve_command(ACT, x, 0.0, zs[:, 0], zs[:, 1], 1e5)
    assert float(jnp.max(jnp.abs(u))) <= ACT.loop.valve_max
    # mass flows follow eq. (8) away from the port pressures
    m1, m2 = pn.valve_mass_flows(ACT, 0.3, 3e5, 3e5)
    np.testing.assert_allclose([m1, m2], [0.3 * ACT.chambers.c1, -0.3 * ACT.chambers.c1], rtol=1e-14)


def test_force_bandwidth_is_kp_over_two_pi_and_matches_a_sine_sweep():
    bw = pn.force_bandwidth(ACT)
    np.testing.assert_allclose(bw.hz, ACT.loop.kp / (2 * math.pi), rtol=1e-9)
    np.testing.assert_allclose(bw.dc_gain, 1.0, rtol=1e-9)
    assert np.sort(np.abs(np.asarray(bw.poles)))[1] == pytest.approx(ACT.loop.kp, rel=1e-9)
    assert float(bw.full_power_amplitude) > 10.0  # N: a usable large-signal range

    # independent check: drive the nonlinear pressure dynamics with a small sine at the
    # bandwidth frequency and measure the force amplitude over the last periods
    q2 = pn.mid_stroke_q2(ACT)
    w = 2 * math.pi * float(bw.hz)
    a = 2.0  # N, small signal
    P10, P20 = pn.pressures_for_force(ACT, 0.0)

    def f(z, _):
        t, P1, P2 = z
        P1d, P2d = pn.pressure_rates(ACT, q2, 0.0, P1, P2, a * jnp.sin(w * t))
        return jnp.stack([jnp.ones_like(t), P1d, P2d])

    dt = 2 * math.pi / w / 400
    zs = jax.jit(lambda: rollout(f, jnp.array([0.0, P10, P20]), jnp.zeros((4000, 0)), dt))()
    F = pn.piston_force(ACT, zs[-800:, 1], zs[-800:, 2])
    assert float(jnp.max(jnp.abs(F))) / a == pytest.approx(1 / math.sqrt(2), rel=0.01)
