"""Fixed-order dynamic output feedback (issue 16): the design realizes the controller it says,
the observer-based start obeys the separation principle, the robust-stability constraint equals
eigenvalues of independently built perturbed loops and its derivative equals central
differences, bad config values name their key, and an infeasible candidate is flagged and never
counted."""

import dataclasses
import functools
import math
import tomllib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
from helpers import assert_edit_names_key

import jaxacrobot.model as model
from jaxacrobot.control.controllers import LinearController, closed_loop
from jaxacrobot.control.designs import ROBOT_Q4, ROBOT_R4, ObserverInit, OutputFeedback, observer_design
from jaxacrobot.control.robust import corner_scales
from jaxacrobot.drivers.tune import TuneSpec, build_problem
from jaxacrobot.model.plant import TorqueLagPlant, TorquePlant
from jaxacrobot.roa import Criteria, GridSpec, make_grid
from jaxacrobot.spec import FieldError, dump, load, to_toml
from jaxacrobot.tune import Candidate, Constraint, Goal, Parametrization, Problem, SurrogateSpec, Variable
from jaxacrobot.tune import evaluate_fn, exact_counts, realize
from jaxacrobot.tune.objective import robust_margin
from jaxacrobot.tune.tuners import exact_scores

Q1 = math.radians(45.0)
_MATRICES = tuple(Variable(f"controller.{m}", "linear", spread=0.05, relative_spread=0.1) for m in "ABCD")


@functools.cache
def _start() -> OutputFeedback:
    """The config's start: the robot's 4-state LQR and a Kalman observer from (q1, q2) at 45 deg."""
    return OutputFeedback(init="observer").resolve(model.robot(), Q1)


@functools.cache
def _problem() -> Problem:
    """The output-feedback problem on the lag plant: 30 matrix entries, robust stability at
    +-20 % mass and inertia with a 0.25 1/s decay, a 19.3 N m torque limit, a 3 x 3 grid."""
    p = model.robot()
    par = Parametrization(Candidate(model=p, controller=_start()), _MATRICES)
    x_eq = np.asarray(TorqueLagPlant(p).set_point(Q1)[0])
    x0s = make_grid(x_eq, GridSpec((-20, 20, 20), (-20, 20, 20))).x0
    return Problem(par, Constraint(torque_limit_Nm=19.3, robust_mass_inertia=0.2, robust_decay=0.25), Goal(), x0s,
                   SurrogateSpec(0.01, 1.0, 10), q1=Q1, fidelity="lag")


def _poles(F, xi):
    return np.linalg.eigvals(np.asarray(jax.jacfwd(F)(jnp.asarray(xi))))


def _match(a, b, tol):
    """Every eigenvalue of ``a`` has a partner in ``b`` within ``tol`` (a bipartite match by sorting)."""
    a, b = np.sort_complex(np.asarray(a)), np.sort_complex(np.asarray(b))
    assert a.shape == b.shape
    np.testing.assert_allclose(a, b, atol=tol, rtol=0)


def test_the_design_realizes_the_controller_it_says():
    p = model.robot()
    rng = np.random.default_rng(0)
    A, B, C, D = rng.normal(size=(3, 3)), rng.normal(size=(3, 2)), rng.normal(size=(1, 3)), rng.normal(size=(1, 2))
    rows = lambda m: tuple(tuple(float(v) for v in r) for r in m)
    design = OutputFeedback(rows(A), rows(B), rows(C), rows(D))
    x4, tau = model.equilibrium(p, Q1)
    hand = LinearController(A, B, C, D, np.asarray(x4)[:2], float(tau))
    for fidelity, n in (("ideal", 4), ("lag", 5)):
        par = Parametrization(Candidate(model=p, controller=design), (Variable("controller.D[0][1]", "linear"),))
        prob = Problem(par, Constraint(torque_limit_Nm=19.3), Goal(), np.zeros((1, n)), SurrogateSpec(0.01, 1.0, 10),
                       q1=Q1, fidelity=fidelity)
        for ctrl in (design.build(p, Q1, fidelity), realize(prob, par.candidate_at(par.init())).controller):
            assert isinstance(ctrl, LinearController) and ctrl.state_size == 3
            x = np.asarray(TorqueLagPlant(p).lift(x4, tau))[:n, None] + rng.normal(size=(n, 4))
            z = rng.normal(size=(3, 4))
            y = x[:2] - np.asarray(x4)[:2, None]  # only q1, q2 are measured
            np.testing.assert_allclose(np.asarray(ctrl.output(jnp.asarray(z), jnp.asarray(x))),
                                       float(tau) + (C @ z + D @ y)[0], rtol=1e-13, atol=1e-12)
            np.testing.assert_allclose(np.asarray(ctrl.state_derivative(jnp.asarray(z), jnp.asarray(x))),
                                       np.asarray(hand.state_derivative(jnp.asarray(z), jnp.asarray(x))), rtol=1e-13)
            np.testing.assert_allclose(np.asarray(ctrl.state_derivative(jnp.asarray(z), jnp.asarray(x))),
                                       A @ z + B @ y, rtol=1e-12, atol=1e-12)
    # a path naming a matrix stands for its entries, row-major, with per-entry boxes
    par = Parametrization(Candidate(model=p, controller=design), _MATRICES)
    assert len(par.names) == 9 + 6 + 3 + 2
    assert par.names[:4] == ("controller.A[0][0]", "controller.A[0][1]", "controller.A[0][2]", "controller.A[1][0]")
    lo, hi = par.bounds()[1]
    assert hi - lo == pytest.approx(2 * (0.05 + 0.1 * abs(A[0, 1])))
    assert par.candidate_at(par.init()) == par.candidate


@pytest.mark.parametrize("states", [4, 5])
def test_the_observer_start_obeys_the_separation_principle(states):
    p = model.robot()
    init = ObserverInit() if states == 4 else ObserverInit(Q=(15.0, 15.0, 1.0, 1.0, 1.0), R=0.1)
    d = observer_design(p, Q1, init)
    # the Kalman gain against scipy's filter Riccati equation
    Cy = np.eye(2, states)
    P = scipy.linalg.solve_continuous_are(d.plant_A.T, Cy.T, np.diag(init.process_noise), np.diag(init.V))
    np.testing.assert_allclose(d.L, P @ Cy.T @ np.linalg.inv(np.diag(init.V)), rtol=1e-8)
    assert d.A.shape == (states, states) and d.B.shape == (states, 2) and d.D.shape == (1, 2)
    # the nonlinear closed loop on the design plant, linearized by autodiff, has exactly the
    # LQR poles and the observer poles; and it is stable
    design = OutputFeedback(init="observer", observer=init)
    plant = TorquePlant(p) if states == 4 else TorqueLagPlant(p)
    ctrl = design.build(p, Q1, plant.fidelity)
    assert ctrl.state_size == states and np.asarray(ctrl.x_eq).shape == (2,)
    x_eq, _ = plant.set_point(Q1)
    poles = _poles(closed_loop(plant, ctrl), np.concatenate([np.asarray(x_eq), np.zeros(states)]))
    scale = np.max(np.abs(poles))
    _match(poles, np.concatenate([d.lqr_poles, d.observer_poles]), 1e-8 * scale)
    assert np.max(poles.real) < 0
    # numpy cross-check of the LQR part: eig(A - B K)
    _match(d.lqr_poles, np.linalg.eigvals(d.plant_A - d.plant_B @ d.K[None, :]), 1e-10 * scale)


def test_the_config_start_is_stable_on_the_lag_plant():
    # the shipped start (a 4-state design) on the 5-state lag plant the problem simulates
    p = model.robot()
    plant = TorqueLagPlant(p)
    ctrl = _start().build(p, Q1, "lag")
    x_eq, _ = plant.set_point(Q1)
    xi = np.concatenate([np.asarray(x_eq), np.zeros(4)])
    poles = _poles(closed_loop(plant, ctrl), xi)
    assert np.max(poles.real) < -1.0
    # numpy: central differences of the closed-loop field instead of autodiff
    F = jax.jit(closed_loop(plant, ctrl))
    h = 1e-6
    J = np.stack([(np.asarray(F(jnp.asarray(xi + h * e))) - np.asarray(F(jnp.asarray(xi - h * e)))) / (2 * h)
                  for e in np.eye(9)], axis=1)
    _match(poles, np.linalg.eigvals(J), 1e-5 * np.max(np.abs(poles)))


def _perturbed_abscissa(p, ctrl_design, ms, js):
    """The corner model built by hand, the controller placed at its own balance point, the
    closed-loop Jacobian by central differences (numpy), its largest real eigenvalue."""
    ps = dataclasses.replace(p, m1=p.m1 * ms, m2=p.m2 * ms, I1=p.I1 * js, I2=p.I2 * js)
    plant = TorqueLagPlant(ps)
    x4, tau = model.equilibrium(ps, Q1)
    c = ctrl_design
    ctrl = LinearController(*(np.asarray(m) for m in (c.A, c.B, c.C, c.D)), np.asarray(x4)[:2], float(tau))
    F = jax.jit(closed_loop(plant, ctrl))
    xi = np.concatenate([np.asarray(plant.lift(x4, tau)), np.zeros(ctrl.state_size)])
    h = 1e-6
    J = np.stack([(np.asarray(F(jnp.asarray(xi + h * e))) - np.asarray(F(jnp.asarray(xi - h * e)))) / (2 * h)
                  for e in np.eye(xi.shape[0])], axis=1)
    return float(np.max(np.linalg.eigvals(J).real))


def test_robust_constraint_equals_eigenvalues_of_independent_linearizations():
    prob = _problem()
    par = prob.parametrization
    p = par.candidate.model
    r = realize(prob, par.candidate)
    g = float(robust_margin(prob, p, r.controller))
    alphas = [_perturbed_abscissa(p, par.candidate.controller, ms, js) for ms, js in corner_scales(0.2)]
    assert g == pytest.approx((max(alphas) + 0.25) / 1.0, abs=1e-6)
    assert g < 0  # the start is feasible ...
    assert max(alphas) > alphas[0] + 0.3  # ... and a corner, not the nominal model, is its worst case
    # the model-explicit path (a tuned model) gives the same value as the cached plants
    assert float(robust_margin(prob, dataclasses.replace(p), r.controller)) == pytest.approx(g, abs=1e-12)


def test_robust_constraint_gradient_matches_central_differences():
    prob = _problem()
    par = prob.parametrization

    def g(th):
        theta = tuple(th[i] for i in range(th.shape[0]))
        c = par.candidate_at(theta)
        return robust_margin(prob, c.model, realize(prob, c).controller)

    th0 = jnp.asarray(np.asarray(par.init()))
    fwd = np.asarray(jax.jit(jax.jacfwd(g))(th0))
    rev = np.asarray(jax.jit(jax.grad(g))(th0))
    h = 1e-6
    gj = jax.jit(g)
    fd = np.array([(float(gj(th0.at[i].add(h))) - float(gj(th0.at[i].add(-h)))) / (2 * h)
                   for i in range(th0.shape[0])])
    scale = np.max(np.abs(fd))
    assert scale > 1e-3
    np.testing.assert_allclose(fwd, fd, atol=1e-6 * scale)
    np.testing.assert_allclose(rev, fwd, atol=1e-10 * scale)


def test_evaluate_enters_the_robust_constraint_in_the_lagrangian():
    prob = _problem()
    theta = tuple(np.asarray(v) for v in prob.parametrization.init())
    f = evaluate_fn(prob)
    ev0 = f(theta, np.asarray(1.0), np.zeros(1))
    ev1 = f(theta, np.asarray(1.0), np.asarray([2.0]))
    assert all(np.all(np.isfinite(np.asarray(v))) for v in ev0)
    assert 0 < float(ev0.hard) <= 1 and ev0.g.shape == (1,) and float(ev0.g[0]) < 0
    # psi(g, lam) = mu/2 max(0, g + lam/mu)^2 - lam^2/(2 mu): inactive here, -lam^2 / (2 mu)
    g = float(ev0.g[0])
    mu = prob.penalty
    expect = 0.5 * mu * max(0.0, g + 2.0 / mu) ** 2 - 2.0**2 / (2 * mu)
    assert float(ev1.loss) - float(ev0.loss) == pytest.approx(expect, abs=1e-12)


def test_an_infeasible_candidate_is_flagged_and_never_counted():
    prob = _problem()
    par = prob.parametrization
    th0 = np.asarray(par.init())
    bad = th0.copy()
    bad[par.index("controller.A[0][0]")] += 40.0  # the q1 estimate's error grows: unstable
    res = exact_counts(prob, np.stack([th0, bad]), GridSpec((-20, 20, 20), (-20, 20, 20)), Criteria(horizon_s=2.0),
                       0.005, early_retirement=False)
    assert res.feasible.tolist() == [True, False]
    assert res.robust[0] < 0 < res.robust[1]
    assert res.count[0] > 0 and res.count[1] == -1 and not res.converged[1].any()
    s = exact_scores(prob, res)
    assert s[0] == res.count[0] and s[1] == pytest.approx(-(1.0 + res.robust[1]))


_CONFIG = """
[model]
preset = "robot"
[setpoint]
q1_deg = 45.0
[plant]
fidelity = "lag"
[controller]
kind = "output_feedback"
init = "observer"
[controller.observer]
Q = [0.848, 0.307, 0.511, 0.0]
R = 0.1
[[variable]]
path = "controller.A"
scale = "linear"
spread = 0.05
relative_spread = 0.1
[[variable]]
path = "controller.D"
scale = "linear"
spread = 1.0
[constraint]
torque_limit_Nm = 19.3
robust_mass_inertia = 0.2
robust_decay = 0.25
[grid]
q1_deg = [-20, 20, 20]
q2_deg = [-20, 20, 20]
[verify]
span_deg = 90.0
"""


def _parse(text):
    return load(TuneSpec, tomllib.loads(text))


def test_the_config_resolves_the_observer_start_and_round_trips():
    s = _parse(_CONFIG)
    assert s.controller.init == "matrices" and s.controller.order == 4
    start = _start()
    np.testing.assert_allclose(np.asarray(s.controller.A), np.asarray(start.A), rtol=1e-12)
    assert len(s.parametrization().names) == 16 + 2
    assert _parse(to_toml(dump(s))) == s  # the resolved config holds the matrices
    assert build_problem(s).constraint.robust


@pytest.mark.parametrize("old, new, key", [
    ('init = "observer"', 'init = "kalman"', "controller.init"),
    ('init = "observer"', 'init = "observer"\nA = [[1.0]]', "controller.A"),
    ('init = "observer"', 'init = "matrices"', "controller.A"),
    ('init = "observer"', 'init = "matrices"\nA = [[1.0]]\nB = [[1.0]]\nC = [[1.0]]\nD = [[0.0, 0.0]]',
     "controller.B"),
    ('init = "observer"', 'init = "matrices"\nA = [[1.0, 0.0]]\nB = [[1.0, 0.0]]\nC = [[1.0]]\nD = [[0.0, 0.0]]',
     "controller.A"),
    ("R = 0.1", "R = 0.0", "controller.observer.R"),
    ("R = 0.1", "R = 0.1\nV = [0.0, 1e-4]", "controller.observer.V"),
    ("R = 0.1", "R = 0.1\nW = [1.0, 1.0]", "controller.observer.W"),
    ("Q = [0.848, 0.307, 0.511, 0.0]", "Q = [1.0, 1.0]", "controller.observer.Q"),
    ("robust_mass_inertia = 0.2", "robust_mass_inertia = 1.5", "constraint.robust_mass_inertia"),
    ("robust_decay = 0.25", "robust_decay = -1.0", "constraint.robust_decay"),
    ("robust_decay = 0.25", "robust_decay = 0.25\nrobust_scale = 0.0", "constraint.robust_scale"),
    ("spread = 1.0", "spread = 1.0\nrelative_spread = -0.1", "variable[1].relative_spread"),
    ('path = "controller.D"\nscale = "linear"', 'path = "controller.D"\nscale = "log"\nrelative_spread = 0.1',
     "variable[1].relative_spread"),
    ('path = "controller.D"', 'path = "controller.E"', "variable[1].path"),
    ('path = "controller.D"', 'path = "controller.A[0]"', "variable[1].path"),  # entries given twice
])
def test_bad_config_values_name_the_key(old, new, key):
    assert_edit_names_key(TuneSpec, _CONFIG, old, new, key)


def test_the_design_validates_itself():
    with pytest.raises(FieldError, match="D"):
        OutputFeedback(((1.0,),), ((1.0, 0.0),), ((1.0,),), ((0.0,),))
    with pytest.raises(FieldError, match="C"):
        OutputFeedback(((1.0,),), ((1.0, 0.0),), ((math.nan,),), ((0.0, 0.0),))
    assert OutputFeedback().init == "observer" and OutputFeedback().states == 4
    assert OutputFeedback(((1.0,),), ((1.0, 0.0),), ((1.0,),), ((0.0, 0.0),)).init == "matrices"
    assert ObserverInit(Q=ROBOT_Q4, R=ROBOT_R4).process_noise == (0, 0, 1, 1)
