"""Robot co-design: the cylinder's force limit by hand, the state-dependent saturation, the
candidate validation (working range, balance point), the gradient through the mechanics, and
the codesign_robot config."""

import dataclasses
import functools
import math
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxacrobot.model as model
from helpers import assert_edit_names_key, central_differences
from jaxacrobot.control.designs import LQR
from jaxacrobot.drivers.tune import TuneSpec, build_problem
from jaxacrobot.model.plant import ForceLimited, TorqueLagPlant, lag_dynamics
from jaxacrobot.roa import Criteria
from jaxacrobot.spec import ConfigError, FieldError, load, load_toml, replace_path, replace_paths
from jaxacrobot.tune import (
    Candidate,
    Constraint,
    Goal,
    Parametrization,
    Problem,
    SurrogateSpec,
    Variable,
    evaluate_fn,
    exact_counts,
    realize,
    validity,
    value_and_grad_fn,
)
from jaxacrobot.tune.refine import evaluate_jacobian
from jaxacrobot.tune.tuners import exact_scores

CONFIG = Path(__file__).resolve().parents[1] / "experiments" / "configs" / "codesign_robot.toml"
Q45 = math.radians(45.0)


def _arm_by_hand(lk, q2):
    """J = C F sin(s) / S, s = q2 + atan(A/B) - atan(D/E), S = sqrt(C^2 + F^2 - 2 C F cos s)."""
    s = q2 + math.atan2(lk.A, lk.B) - math.atan2(lk.D, lk.E)
    S = math.sqrt(lk.C**2 + lk.F**2 - 2 * lk.C * lk.F * math.cos(s))
    return lk.C * lk.F * math.sin(s) / S


def test_force_limit_against_a_hand_computation():
    p = model.robot()
    act = p.actuator
    # 27 mm bore, 10 mm rod, 6 bar absolute supply, 1.013 bar atmosphere: the gauge supply
    # pressure on the bore pushes, on the rod-side annulus pulls
    gauge = 6e5 - 1.013e5
    push = gauge * math.pi * 0.027**2 / 4
    pull = gauge * math.pi * (0.027**2 - 0.010**2) / 4
    f_min, f_max = model.force_limits(act)
    assert float(f_max) == pytest.approx(push, rel=1e-12) and float(f_max) == pytest.approx(285.533, abs=1e-3)
    assert float(f_min) == pytest.approx(-pull, rel=1e-12) and float(f_min) == pytest.approx(-246.366, abs=1e-3)
    # through the moment arm, at a few q2 (J > 0 over the working range, J < 0 below s = 0)
    for q2 in (-0.2, 0.0, 0.4069785810, 1.0, -1.0):
        J = _arm_by_hand(act.linkage, q2)
        lo, hi = (float(v) for v in model.torque_limits(act, q2))
        want = sorted((J * -pull, J * push))
        assert (lo, hi) == pytest.approx(want, rel=1e-12), q2
        lo100, hi100 = (float(v) for v in model.torque_limits(act, q2, 100.0))
        assert (lo100, hi100) == pytest.approx((-100 * abs(J), 100 * abs(J)), rel=1e-12)
    assert _arm_by_hand(act.linkage, -1.0) < 0  # the mirrored linkage: the interval flips
    # at the 45 deg balance point: J = 0.0784 m, so 22.39 N m pushing against a 2.02 N m hold
    x_eq, tau = model.equilibrium(p, Q45)
    assert float(model.torque_limits(act, x_eq[1])[1]) == pytest.approx(22.386, abs=1e-3)


def test_force_limited_plant_clips_at_the_state_dependent_limit():
    p = model.robot()
    lag = TorqueLagPlant(p)
    q2 = jnp.array([-0.2, 0.4, 1.0, 0.4])
    x = jnp.stack([jnp.full(4, 0.8), q2, jnp.array([0.1, -0.2, 0.0, 0.3]), jnp.zeros(4), jnp.full(4, 2.0)])
    u = jnp.array([500.0, -500.0, 3.0, -1.0])
    lo, hi = model.torque_limits(p.actuator, q2)
    want_u = jnp.array([hi[0], lo[1], 3.0, -1.0])
    # the exact plant (the constraint's hard clip): exactly the lag plant driven at the limit
    for hard in (ForceLimited(lag), Constraint(force_limit="actuator").plant(lag, smooth=False)):
        np.testing.assert_array_equal(hard.vector_field(x, u), lag_dynamics(p, x, want_u))
        assert float(hard.joint_torque(x[:, 0], 500.0)) == 2.0  # the lag plant's torque is its state
        np.testing.assert_array_equal(hard.vector_field(x[:, 1], -500.0), lag_dynamics(p, x[:, 1], lo[1]))
    # the smooth one: below the limit on the command's side, slope 1 at 0
    soft = ForceLimited(lag, smooth=True)
    v = soft.saturate(x, u)
    assert float(v[0]) < float(hi[0]) and float(v[1]) > float(lo[1])
    assert float(v[0]) > 0.9 * float(hi[0]) and float(v[2]) == pytest.approx(3.0, rel=1e-6)
    slope = jax.grad(lambda w: soft.saturate(x[:, 1], w))(0.0)
    assert float(slope) == pytest.approx(1.0)
    # a symmetric bound in N, and the checks
    sym = ForceLimited(lag, force=100.0)
    J = model.moment_arm(p.actuator, 0.4)
    assert float(sym.saturate(x[:, 1], -500.0)) == pytest.approx(-100.0 * float(J), rel=1e-12)
    with pytest.raises(FieldError, match="force"):
        ForceLimited(lag, force=-1.0)
    with pytest.raises(ValueError, match="actuator"):
        ForceLimited(model.TorquePlant(model.spong()))


def test_replace_paths_builds_each_object_once():
    # a longer moment arm with a longer stroke: valid together, not one at a time
    p = model.robot()
    changes = [("actuator.linkage.C", 0.09), ("actuator.linkage.stroke", 0.12), ("actuator.linkage.S0", 0.17)]
    q = replace_paths(p, changes)
    assert (q.actuator.linkage.C, q.actuator.linkage.stroke, q.actuator.linkage.S0) == (0.09, 0.12, 0.17)
    with pytest.raises(FieldError, match="stroke"):
        replace_path(p, "actuator.linkage.C", 0.09)
    assert replace_paths(p, [("m1", 4.0), ("m1", 4.5)]).m1 == 4.5


@functools.cache
def _spec(*overrides):
    return load_toml(TuneSpec, CONFIG, overrides)


@functools.cache
def _tiny_problem():
    """The codesign_robot problem on a 3 x 3 grid (q1 +-40, q2 +-30 deg), 0.5 s of surrogate."""
    s = _spec("grid.q1_deg=[-40, 40, 40]", "grid.q2_deg=[-30, 30, 30]", "surrogate.dt=0.005",
              "surrogate.horizon_s=0.5", "surrogate.chunk=25")
    return s, build_problem(s)


def _theta(problem, **values):
    par = problem.parametrization
    th = np.asarray(par.init(), dtype=float)
    for path, v in values.items():
        i = par.index(path)
        th[i] = par.variables[i].to_theta(v)
    return th


def test_validation_accepts_the_preset_and_flags_a_short_stroke():
    s, prob = _tiny_problem()
    assert prob.checks == ("fields", "geometry", "equilibrium", "holding_force", "working_range")
    assert prob.q2_cover == pytest.approx((-math.radians(30), math.radians(30)))
    par = prob.parametrization
    g = np.asarray(validity(prob, par.candidate))
    assert np.all(g <= 0), g
    # the preset's piston sweeps 77.5 mm over the grid's 60 deg of q2 around the balance point:
    # a 75 mm stroke runs out
    th = np.stack([_theta(prob), _theta(prob, **{"model.actuator.linkage.stroke": 0.075})])
    short = par.candidate_at(tuple(jnp.asarray(t) for t in th[1]))
    g_short = np.asarray(validity(prob, short))
    assert g_short[prob.checks.index("working_range")] > 0 and np.all(np.delete(g_short, 4) <= 0), g_short
    assert not bool(realize(prob, short).ok)
    res = exact_counts(prob, th, s.grid, Criteria(2.0, 5.0, 720.0), 0.005, early_retirement=False)
    assert res.feasible.tolist() == [True, False] and res.count[1] == -1 and res.count[0] >= 0
    assert res.violation[1] > 0 >= res.violation[0]
    scores = exact_scores(prob, res)
    assert scores[1] == pytest.approx(-(1 + res.violation[1])) and scores[0] >= 0
    # no balance point: link 2's centre of mass cannot reach over the contact point
    th_flat = _theta(prob, **{"model.lc2": 0.07, "model.m2": 3.92, "model.l1": 0.12, "model.r": 0.36})
    flat = par.candidate_at(tuple(jnp.asarray(t) for t in th_flat))
    assert abs(float(model.balance_ratio(flat.model, Q45))) > 1
    g_flat = np.asarray(validity(prob, flat))  # NaN where a check needs the balance point
    assert g_flat[prob.checks.index("equilibrium")] > 0 and np.isnan(g_flat[prob.checks.index("working_range")])
    ok_of = jax.jit(lambda th: realize(prob, par.candidate_at(tuple(th[i] for i in range(len(th))))).ok)
    assert not bool(ok_of(th_flat)) and bool(ok_of(_theta(prob)))
    # a balance pose outside the declared working range (q2 = 44 deg > 40 deg): robot_lqr
    # would refuse it, so the check does
    th_lean = _theta(prob, **{"model.m1": 6.4, "model.m2": 3.92, "model.lc2": 0.07})
    lean = par.candidate_at(tuple(jnp.asarray(t) for t in th_lean))
    q2_lean = float(model.equilibrium(lean.model, Q45)[0][1])
    assert q2_lean > lean.model.actuator.linkage.q2_max
    g_lean = np.asarray(validity(prob, lean))
    assert g_lean[prob.checks.index("working_range")] >= q2_lean - 0.7 > 0 and g_lean[2] <= 0
    # a stroke that covers the span but not a wider margin
    wide = dataclasses.replace(prob, validation=dataclasses.replace(prob.validation, q2_margin_deg=20.0))
    assert np.asarray(validity(wide, par.candidate))[4] > 0


def test_objective_gradient_through_the_mechanics_matches_central_differences():
    # the tiny problem's start: the 45 deg set point, the LQR and the force limit re-solved per
    # candidate; the +-40 deg q1 offsets saturate the smooth force limit. Variables: the
    # link-2 mount C, link 2's centre of mass and the wheel radius (plus R).
    _, base = _tiny_problem()
    start = base.parametrization.candidate
    names = ("model.actuator.linkage.C", "model.lc2", "model.r", "controller.R")
    par = Parametrization(start, tuple(v for v in base.parametrization.variables if v.path in names))
    prob = dataclasses.replace(base, parametrization=par)
    theta = tuple(np.asarray(v) for v in par.init())
    T = np.asarray(1.0)
    lam = np.zeros(len(prob.checks))
    lam[prob.checks.index("working_range")] = 2.0  # its penalty active (g = -0.059 > -lam / mu)
    ev, g = value_and_grad_fn(prob, "forward")(theta, T, lam)
    assert bool(ev.ok) and 0 < float(ev.soft) < 1
    r = realize(prob, par.candidate)
    u0 = r.controller.u_eq - (prob.x0s - np.asarray(r.controller.x_eq)) @ np.asarray(r.controller.K)
    assert float(np.max(np.abs(u0))) > float(model.torque_limits(start.model.actuator, 0.4)[1])  # saturates
    assert all(np.isfinite(float(v)) for v in g)
    fd = central_differences(evaluate_fn(prob), theta, T, lam, h=1e-5)
    scale = max(abs(float(v)) for v in g)
    assert scale > 1e-4
    for i, name in enumerate(par.names):
        assert abs(float(g[i]) - fd[i]) <= 1e-3 * scale, (name, float(g[i]), fd[i])


def test_config_loads_with_at_least_twelve_variables():
    s = _spec()
    names = [v.path for v in s.variable]
    assert len(names) >= 12 and sum(n.startswith("model.") for n in names) >= 6
    assert {"model.r", "model.actuator.linkage.C", "model.actuator.linkage.F", "model.actuator.linkage.stroke",
            "controller.R"} <= set(names)
    assert s.constraint.force_limit == "actuator" and s.plant.fidelity == "lag" and s.setpoint.q1_deg == 45.0
    assert s.verify.grids_deg == (10.0, 5.0) and s.verify.grid(5.0).shape == (73, 13)
    prob = build_problem(s)
    assert prob.x0s.shape == (37 * 7, 5) and len(prob.checks) == 5


@pytest.mark.parametrize("override, key", [
    ('constraint.force_limit="supply"', "constraint.force_limit"),
    ("constraint.force_limit=-5.0", "constraint.force_limit"),
    ("validation.q2_margin_deg=-1.0", "validation.q2_margin_deg"),
    ("validation.enabled=3", "validation.enabled"),
    ("verify.q2_span_deg=0.0", "verify.q2_span_deg"),
    ("model.actuator.linkage.stroke=0.03", "model.actuator.linkage.q2_m"),
])
def test_bad_values_name_the_key(override, key):
    with pytest.raises(ConfigError) as err:
        load_toml(TuneSpec, CONFIG, (override,))
    assert str(err.value).startswith(key), str(err.value)


@pytest.mark.parametrize("old, new, key", [
    ("lo = 0.1964", "lo = 0.30", "variable[6].lo"),  # the start r = 0.2805 m outside its bounds
    ('path = "model.lc2"', 'path = "model.lc3"', "variable[10].path"),
    ('\nforce_limit = "actuator"', "\nforce_limit = 0.0", "constraint.force_limit"),
])
def test_bad_config_text_names_the_key(old, new, key):
    assert_edit_names_key(TuneSpec, CONFIG.read_text(), old, new, key)


def test_force_limit_needs_an_actuator():
    text = """
[model]
preset = "wheeled"
r = 0.6
[controller]
kind = "lqr"
[[variable]]
path = "controller.R"
[constraint]
force_limit = "actuator"
"""
    with pytest.raises(ConfigError, match=r"^constraint.force_limit"):
        load(TuneSpec, tomllib.loads(text))
    # a problem built by hand validates its candidates only where asked or where the robot's
    # model is tuned
    p = model.wheeled(0.7)
    par = Parametrization(Candidate(model=p, controller=LQR()), (Variable("model.r", "bounded", 0.5, 0.9),))
    x0 = np.array([[math.pi / 2, 0.0, 0.0, 0.0]])
    assert Problem(par, Constraint(gain_norm_max=300.0), Goal(), x0, SurrogateSpec(0.02, 1.0, 10)).checks == ()


def test_margin_jacobian_carries_the_candidate_checks_and_their_central_differences():
    # the checks' gradients that the refinement projects its ascent direction with
    _, base = _tiny_problem()
    names = ("model.actuator.linkage.C", "model.actuator.linkage.stroke", "model.lc2", "controller.R")
    par = Parametrization(base.parametrization.candidate,
                          tuple(v for v in base.parametrization.variables if v.path in names))
    prob = dataclasses.replace(base, parametrization=par)
    # off the start, where every field sits at its reference and the "fields" check's terms tie
    th = np.asarray(par.init(), dtype=float) + np.array([0.05, 0.1, -0.07, 0.03])
    mj = evaluate_jacobian(prob, th)
    assert mj.constraints.shape == (len(prob.checks),) and mj.constraint_gradient.shape == (len(prob.checks), 4)
    g_of = jax.jit(lambda t: validity(prob, par.candidate_at(tuple(t[i] for i in range(4)))))
    np.testing.assert_allclose(mj.constraints, np.asarray(g_of(th)), rtol=1e-12, atol=1e-15)
    h = 1e-6
    fd = np.stack([(np.asarray(g_of(th + h * e)) - np.asarray(g_of(th - h * e))) / (2 * h) for e in np.eye(4)], axis=1)
    wr = prob.checks.index("working_range")
    assert np.abs(fd[wr]).max() > 1e-3  # the stroke and the mount move the working range
    np.testing.assert_allclose(mj.constraint_gradient, fd, rtol=1e-5, atol=1e-7)
