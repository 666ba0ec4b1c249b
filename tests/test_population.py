"""Populations in one sweep: a batch of designs counted in one program equals the designs
counted one at a time, cell for cell; infeasible candidates are flagged, not raised."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import jaxacrobot.model as model
from jaxacrobot.control.controllers import StateFeedback
from jaxacrobot.control.designs import LQR, Hinf
from jaxacrobot.control.weights import Weights
from jaxacrobot.model.plant import Saturated, TorqueLagPlant, TorquePlant, make_plant
from jaxacrobot.roa import Criteria, GridSpec, certify, make_grid, sweep
from jaxacrobot.roa.population import stack_trees, sweep_designs, tree_slice
from jaxacrobot.tune import (
    Candidate,
    Constraint,
    Goal,
    HinfSynthesisOptions,
    Parametrization,
    Problem,
    SurrogateSpec,
    Variable,
    exact_count,
    exact_counts,
    realize,
)

SPONG_K = np.array([-242.52, -96.33, -104.59, -49.05])
CRIT = Criteria(horizon_s=6.0)
DT = 0.001


def test_population_sweep_equals_single_sweeps_cell_for_cell():
    # Spong's Acrobot, four gains (Spong's and three scalings) on a 30 degree grid over
    # +-180 degrees, with and without certificates; the third design is inactive.
    p = model.spong()
    x_eq, u_eq = model.upright(p)
    plant = Saturated(TorquePlant(p))
    ctrls = [StateFeedback(SPONG_K * s, x_eq, u_eq) for s in (1.0, 0.9, 1.05, 0.8)]
    x0s = make_grid(np.asarray(x_eq), GridSpec((-180, 180, 30), (-180, 180, 30))).x0
    certs = [certify(plant, c, np.asarray(x_eq), dt=DT, tolerance_deg=CRIT.tolerance_deg) for c in ctrls]
    assert all(c is not None for c in certs)
    singles = [sweep(plant, c, x0s, dt=DT, criteria=CRIT, certificate=ce) for c, ce in zip(ctrls, certs)]
    plants, stacked = stack_trees([plant] * 4), stack_trees(ctrls)
    active = [True, True, False, True]
    for ce in (certs, None):
        res = sweep_designs(plants, stacked, x0s, dt=DT, criteria=CRIT, certificates=ce, active=active)
        assert res.converged.shape == (4, x0s.shape[0])
        for i in (0, 1, 3):
            np.testing.assert_array_equal(res.converged[i], singles[i].converged, err_msg=f"design {i}")
            np.testing.assert_array_equal(res.diverged[i], singles[i].diverged, err_msg=f"design {i}")
        assert not res.converged[2].any() and res.counts[2] == 0
        assert res.counts[0] == singles[0].count > 0
    # per-design early retirement: certified runs are decided sooner than the horizon
    assert res.certified.sum() == 0
    res = sweep_designs(plants, stacked, x0s, dt=DT, criteria=CRIT, certificates=certs)
    assert res.certified[0].sum() == singles[0].certified.sum() > 0


def test_population_sweep_rejects_bad_shapes():
    p = model.spong()
    x_eq, u_eq = model.upright(p)
    plants = stack_trees([Saturated(TorquePlant(p))] * 2)
    ctrls = stack_trees([StateFeedback(SPONG_K, x_eq, u_eq)] * 2)
    x0s = np.tile(np.asarray(x_eq), (3, 1))
    with pytest.raises(ValueError, match="^x0s"):
        sweep_designs(plants, ctrls, np.zeros((3, 3, 4)), dt=DT, criteria=CRIT)
    with pytest.raises(ValueError, match="^active"):
        sweep_designs(plants, ctrls, x0s, dt=DT, criteria=CRIT, active=[True])
    with pytest.raises(ValueError, match="^certificates"):
        sweep_designs(plants, ctrls, x0s, dt=DT, criteria=CRIT, certificates=[None])


def _wheel_lqr_problem():
    """The wheeled Acrobot at r = 0.7 m, Q, R and r tuned, a 20 N m torque limit and the gain
    bound 300: varying models, a binding clip, and infeasible gains within reach."""
    p = model.wheeled(0.7)
    variables = tuple(Variable(f"controller.{n}") for n in ("R", "Q[0]", "Q[2]", "Q[1]", "Q[3]"))
    par = Parametrization(Candidate(model=p, controller=LQR()), variables + (Variable("model.r", "bounded", 0.5, 0.9),))
    x_eq = np.asarray(model.upright(p)[0])
    x0s = make_grid(x_eq, GridSpec((-60, 60, 30), (-60, 60, 30))).x0
    return Problem(par, Constraint(torque_limit_Nm=20.0, gain_norm_max=300.0), Goal(), x0s, SurrogateSpec(0.02, 1.0, 10))


def _one_at_a_time(problem, theta, grid, early_retirement=True):
    """The tuning driver's path: the candidate realized eagerly, counted by exact_count."""
    c = problem.parametrization.candidate_at(tuple(jnp.asarray(v) for v in theta))
    r = realize(problem, c)
    plant = problem.constraint.plant(make_plant(c.model, problem.fidelity), smooth=False)
    x_eq = np.asarray(make_plant(c.model, problem.fidelity).set_point(problem.q1)[0])
    return exact_count(plant, r.controller, x_eq, grid, CRIT, DT, early_retirement=early_retirement)


def test_exact_counts_equal_one_at_a_time_and_flag_infeasible_designs():
    prob = _wheel_lqr_problem()
    grid = GridSpec((-90, 90, 30), (-90, 90, 30))
    start = np.asarray(prob.parametrization.init())
    thetas = np.stack([
        start,
        start + np.array([-1.0, 0.5, 0.0, 0.3, 0.0, 1.5]),   # larger gains, r = 0.81 m
        start + np.array([-12.0, 0.0, 0.0, 0.0, 0.0, 0.0]),  # R = 6e-6: ||K|| far above 300
        start + np.array([0.5, -0.5, 1.0, 0.0, 0.5, -2.0]),  # r = 0.54 m
    ])
    res = exact_counts(prob, thetas, grid, CRIT, DT)
    assert res.feasible.tolist() == [True, True, False, True]
    assert res.ok.all() and res.gain_norm[2] > 300.0 and res.count[2] == -1
    assert not res.converged[2].any()
    assert res.total == 49 and res.converged.shape == (4, 7, 7)
    assert res.certified[[0, 1, 3]].all()
    np.testing.assert_allclose(res.values[1, 5], 0.5 + 0.4 / (1.0 + math.exp(-(start[5] + 1.5))))
    for i in (0, 1, 3):
        one = _one_at_a_time(prob, thetas[i], grid)
        np.testing.assert_array_equal(res.converged[i], one["converged"], err_msg=f"design {i}")
        assert res.count[i] == one["count"]
    assert len(set(res.count[[0, 1, 3]].tolist())) > 1  # the designs differ
    # without early retirement: the same maps
    full = exact_counts(prob, thetas, grid, CRIT, DT, early_retirement=False)
    np.testing.assert_array_equal(full.converged, res.converged)
    assert not full.certified.any()


def test_exact_counts_flag_a_failed_synthesis():
    # H-infinity cutoffs of the robot at 45 deg on the lag plant, gamma held at 2.2: the
    # default cutoffs synthesize (gamma_opt 2.18), fh = 0.78 Hz does not (gamma_opt 2.95).
    p = model.robot()
    par = Parametrization(Candidate(model=p, controller=Hinf(weights=Weights())),
                          tuple(Variable(f"controller.weights.{n}") for n in ("fc1", "fc2", "fh")))
    q1 = math.radians(45.0)
    x4, tau = model.equilibrium(p, q1)
    x5 = np.asarray(TorqueLagPlant(p).lift(x4, tau))
    grid = GridSpec((-10, 10, 10), (0, 0, 10))
    prob = Problem(par, Constraint(), Goal(), make_grid(x5, grid).x0, SurrogateSpec(0.0025, 1.0, 40), q1=q1,
                   fidelity="lag", synthesis=HinfSynthesisOptions((0.5, 50.0), 1e-4, 2.2))
    start = np.asarray(par.init())
    thetas = np.stack([start, start + np.array([0.0, 0.0, math.log(0.78 / 2.0)])])
    crit = Criteria(horizon_s=2.0)
    res = exact_counts(prob, thetas, grid, crit, 0.0025, early_retirement=False, devices=1)
    assert res.ok.tolist() == [True, False] and res.feasible.tolist() == [True, False]
    assert res.count[1] == -1 and res.count[0] >= 1
