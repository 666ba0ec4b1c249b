"""Design tuning: surrogate gradients against central differences, no NaN on diverging
designs, the torque-limited plants, resume, config errors, and a tiny end-to-end run."""

import functools
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxacrobot.model as model
from helpers import assert_edit_names_key, central_differences
from jaxacrobot.control.controllers import StateFeedback
from jaxacrobot.control.designs import LQR, Hinf
from jaxacrobot.control.weights import Weights
from jaxacrobot.drivers.tune import TuneSpec, build_problem, main
from jaxacrobot.model.plant import Saturated, TorquePlant, soft_saturate
from jaxacrobot.roa import Criteria, GridSpec, make_grid
from jaxacrobot.spec import ConfigError, dump, load, load_toml, to_toml
from jaxacrobot.tune import (
    Candidate,
    Constraint,
    Goal,
    HinfSynthesisOptions,
    OptimizerSpec,
    Parametrization,
    Problem,
    SurrogateSpec,
    Variable,
    evaluate_fn,
    exact_count,
    optimize,
    value_and_grad_fn,
)

_LQR_VARIABLES = tuple(Variable(f"controller.{n}") for n in ("R", "Q[0]", "Q[2]", "Q[1]", "Q[3]"))

SPONG_K = [-242.52, -96.33, -104.59, -49.05]


def _small_grid(p, step=30, span=30):
    x_eq, _ = model.upright(p)
    return make_grid(np.asarray(x_eq), GridSpec((-span, span, step), (-span, span, step))).x0


@functools.cache
def _wheel_problem():
    """One small co-design problem shared by several tests (its jitted functions compile once).

    The wheeled Acrobot at r = 0.7 m, Q, R and r in (0.5, 0.9) m tuned, a 20 N m torque limit
    (smooth saturation active), a +-30 degree 3 x 3 grid, 1 s at 0.02 s. tests/test_tune.py's
    end-to-end config builds the same problem.
    """
    p = model.wheeled(0.7)
    par = Parametrization(Candidate(model=p, controller=LQR()),
                          _LQR_VARIABLES + (Variable("model.r", "bounded", 0.5, 0.9),))
    return Problem(par, Constraint(torque_limit_Nm=20.0, gain_norm_max=300.0), Goal("minimize", "model.r", 0.9),
                   _small_grid(p), SurrogateSpec(0.02, 1.0, 10))


def test_surrogate_gradient_matches_central_differences():
    # Smooth regime: runs that come to rest in 1 s, temperature 5, the smooth torque
    # saturation active, Q, R and r tuned at once, both constraints' multipliers non-zero.
    # Reference: central differences, h = 1e-5 in theta; agreement to 1e-6 of the largest entry.
    # Reverse mode (through the checkpointed chunks) equals forward mode to rounding.
    prob = _wheel_problem()
    # numpy inputs, as the optimizer passes them (one compile-cache entry for the suite)
    theta = tuple(np.asarray(v) for v in prob.parametrization.init())
    T, lam = np.asarray(5.0), np.asarray([0.3, 0.2])
    f = evaluate_fn(prob)
    ev, g_fwd = value_and_grad_fn(prob, "forward")(theta, T, lam)
    _, g_rev = value_and_grad_fn(prob, "reverse")(theta, T, lam)
    assert 0 < float(ev.soft) < 1 and float(ev.diverged) == 0
    scale = max(abs(float(g)) for g in g_fwd)
    assert scale > 1e-3
    for i, fd in enumerate(central_differences(f, theta, T, lam, h=1e-5)):
        name = prob.parametrization.names[i]
        assert abs(float(g_fwd[i]) - fd) <= 1e-6 * scale, (name, float(g_fwd[i]), fd)
        assert abs(float(g_rev[i]) - float(g_fwd[i])) <= 1e-9 * scale, name


def test_no_nan_when_most_of_the_grid_diverges():
    # Spong's Acrobot, unlimited torque, +-180 degree grid. R = 1e-4 asks for |K| ~ 9e3:
    # the 0.02 s RK4 step is unstable with such gains, so every run (the set point's too)
    # blows up. R = 1e4 asks for the least gain (|K| ~ 270): the large offsets are flung
    # round and spin out. Frozen runs must leave loss and gradient finite, in both modes.
    p = model.spong()
    par = Parametrization(Candidate(model=p, controller=LQR()), (Variable("controller.R"),))
    x0s = _small_grid(p, step=45, span=180)
    prob = Problem(par, Constraint(gain_norm_max=300.0), Goal(), x0s, SurrogateSpec(0.02, 4.0, 20, speed_limit=50.0))
    for gradient in ("forward", "reverse"):
        vg = value_and_grad_fn(prob, gradient)
        for R, T in ((1e-4, 2.0), (1e4, 2.0), (1e4, 0.05)):
            ev, g = vg((jnp.asarray(math.log(R)),), jnp.asarray(T), jnp.asarray([1.0]))
            assert float(ev.diverged) > 0.9, (gradient, R)
            assert all(np.all(np.isfinite(np.asarray(v))) for v in jax.tree_util.tree_leaves(ev))
            assert all(np.isfinite(float(v)) for v in g), (gradient, R, T)


def test_torque_limited_plants_saturate():
    p = model.spong()
    x = jnp.array([[1.2, 1.5], [0.3, -0.4], [0.5, 0.0], [-1.0, 2.0]])  # (4, batch 2)
    L = 5.0
    u = jnp.array([40.0, -3.0])
    hard = Saturated(TorquePlant(p), L)
    np.testing.assert_array_equal(hard.vector_field(x, u), model.dynamics(p, x, jnp.array([L, -3.0])))
    # no limit: the clip is the identity
    free, free_smooth = Saturated(TorquePlant(p)), Saturated(TorquePlant(p), smooth=True)
    np.testing.assert_array_equal(free.vector_field(x, u), model.dynamics(p, x, u))
    np.testing.assert_array_equal(free_smooth.vector_field(x, u), model.dynamics(p, x, u))
    with pytest.raises(ValueError, match="sharpness"):
        Saturated(TorquePlant(p), L, True, 3.0)
    # smooth saturation: odd, bounded by the limit, slope 1 at 0, tends to the clip as p grows
    us = jnp.linspace(-50.0, 50.0, 201)
    s = soft_saturate(us, jnp.asarray(L), jnp.asarray(8.0))
    np.testing.assert_allclose(s, -s[::-1], atol=1e-14)
    assert float(jnp.max(jnp.abs(s))) < L
    assert float(jax.grad(lambda v: soft_saturate(v, jnp.asarray(L), jnp.asarray(8.0)))(0.0)) == pytest.approx(1.0)
    sharp = soft_saturate(us, jnp.asarray(L), jnp.asarray(64.0))
    np.testing.assert_allclose(sharp, jnp.clip(us, -L, L), atol=0.06 * L)
    # in the exact sweep (hard clip): the paper's r = 5/8 m design brings back every lean of
    # q1 up to 20 degrees with unlimited torque, none but the set point itself with 1 N m
    pw = model.wheeled(0.625)
    x_eq, u_eq = model.upright(pw)
    c = StateFeedback(jnp.asarray([196.9, 147.8, 119.4, 70.4]), x_eq, u_eq)
    grid = GridSpec((-20, 20, 10), (0, 0, 10))
    crit = Criteria(5.0, 5.0, 720.0)
    free_map = exact_count(Saturated(TorquePlant(pw)), c, x_eq, grid, crit, 0.005)["converged"].ravel()
    tight_map = exact_count(Saturated(TorquePlant(pw), 1.0), c, x_eq, grid, crit, 0.005)["converged"].ravel()
    np.testing.assert_array_equal(free_map, [True] * 5)
    np.testing.assert_array_equal(tight_map, [False, False, True, False, False])


def test_resume_reproduces_the_history(tmp_path):
    prob = _wheel_problem()
    spec = OptimizerSpec(iterations=4, learning_rate=0.2, checkpoint_every=1, temperature=(2.0, 0.5))
    straight = optimize(prob, spec, workdir=tmp_path / "a", key="k")
    first = optimize(prob, spec, workdir=tmp_path / "b", key="k", max_new_iterations=2)
    assert not first.finished and len(first.rows) == 2
    assert json.loads((tmp_path / "b" / "checkpoint.json").read_text())["next_iteration"] == 2
    resumed = optimize(prob, spec, workdir=tmp_path / "b", key="k")
    assert resumed.finished and straight.finished
    strip = lambda rows: [{k: v for k, v in r.items() if k != "elapsed_s"} for r in rows]
    assert strip(resumed.rows) == strip(straight.rows)  # bit for bit: floats compare exactly
    assert resumed.best == straight.best
    # another key starts afresh rather than resuming someone else's run
    other = optimize(prob, spec, workdir=tmp_path / "b", key="other", max_new_iterations=1)
    assert len(other.rows) == 1


_BASE = """
name = "t"
[model]
preset = "spong"
[controller]
kind = "lqr"
[[variable]]
path = "controller.Q[0]"
[[variable]]
path = "controller.R"
[constraint]
gain_norm_max = 300.0
"""


def _parse(text):
    import tomllib

    return load(TuneSpec, tomllib.loads(text))


@pytest.mark.parametrize("extra, key", [
    ("^bogus = 1\n", "bogus"),
    ("[optimizer]\niteratons = 3\n", "optimizer.iteratons"),
    ("[optimizer]\niterations = -1\n", "optimizer.iterations"),
    ("[optimizer]\ngradient = \"sideways\"\n", "optimizer.gradient"),
    ("[surrogate]\nchunk = 7\n", "surrogate.chunk"),
    ("[surrogate]\ndtt = 0.01\n", "surrogate.dtt"),
    ("[goal]\nkind = \"minimize\"\n", "goal.variable"),
    ("[goal]\nkind = \"minimize\"\nvariable = \"model.r\"\n", "goal.variable"),
    ("[goal]\ncoverage = 0.9\n", "goal.coverage"),
    ("[verify]\ngrids_deg = [7.0]\n", "verify.grids_deg[0]"),
    ("[random_search]\nsamples = 3\n", "random_search.samples"),
    ("[[baseline]]\nname = \"b\"\nKK = [1, 2, 3, 4]\n", "baseline[0].KK"),
    ("[[baseline]]\nname = \"b\"\ncontroller = { kind = \"state_feedback\", K = [1, 2, 3] }\n", "baseline[0].controller.K"),
    ("[[baseline]]\nname = \"b\"\ncontroller = { kind = \"lqr\" }\nset = { \"controller.R\" = 2.0 }\n", "baseline[0].set"),
    ("[[variable]]\npath = \"model.r\"\nscale = \"bounded\"\nlo = 0.1\nhi = 0.9\n", "variable[2].lo"),
    ("[[variable]]\npath = \"controller.K\"\n", "variable[2].path"),
    ("[[variable]]\npath = \"model.m1\"\nscale = \"sideways\"\n", "variable[2].scale"),
])
def test_bad_config_keys_raise_config_error_naming_the_key(extra, key):
    text = extra[1:] + _BASE if extra.startswith("^") else _BASE + extra  # ^: a top-level key
    with pytest.raises(ConfigError) as err:
        _parse(text)
    assert str(err.value).startswith(key), str(err.value)


def test_bad_config_sections():
    with pytest.raises(ConfigError, match=r"^variable\[1\].path"):
        _parse(_BASE.replace('path = "controller.R"', 'path = "controller.S"'))
    with pytest.raises(ConfigError, match=r"^variable\[1\].path"):
        _parse(_BASE.replace('path = "controller.R"', 'path = "controller.Q[0]"'))  # given twice
    with pytest.raises(ConfigError, match=r"^variable\[0\].scale"):
        _parse(_BASE.replace('path = "controller.Q[0]"', 'path = "model.r"'))  # log of r = 0
    with pytest.raises(ConfigError, match=r"^constraint"):
        _parse(_BASE.replace("gain_norm_max = 300.0", ""))
    with pytest.raises(ConfigError, match=r"^constraint.gain_norm_max"):
        _parse(_BASE.replace("300.0", "-1.0"))
    with pytest.raises(ConfigError, match=r"^model.preset"):
        _parse(_BASE.replace('"spong"', '"spongg"'))
    # the resolved config parses back to itself
    cfg = _parse(_BASE)
    assert _parse(to_toml(dump(cfg))) == cfg


def test_main_rejects_a_bad_config_before_writing(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(_BASE + "[optimizer]\nlearning_rat = 0.1\n")
    out = tmp_path / "out"
    with pytest.raises(ConfigError, match=r"^optimizer.learning_rat"):
        main(path, out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]


_TINY = """
name = "tiny"
[model]
preset = "wheeled"
r = 0.7
[controller]
kind = "lqr"
[[variable]]
path = "controller.R"
[[variable]]
path = "controller.Q[0]"
[[variable]]
path = "controller.Q[2]"
[[variable]]
path = "controller.Q[1]"
[[variable]]
path = "controller.Q[3]"
[[variable]]
path = "model.r"
scale = "bounded"
lo = 0.5
hi = 0.9
[constraint]
gain_norm_max = 300.0
torque_limit_Nm = 20.0
[goal]
kind = "minimize"
variable = "model.r"
coverage = 0.9
bisect_steps = 1
[surrogate]
dt = 0.02
horizon_s = 1.0
chunk = 10
[optimizer]
iterations = 2
exact_every = 2
checkpoint_every = 1
[grid]
q1_deg = [-30, 30, 30]
q2_deg = [-30, 30, 30]
[verify]
grids_deg = [180.0, 90.0]
[sim]
dt = 0.01
[criteria]
horizon_s = 2.0
[[baseline]]
name = "paper_r0.625"
controller = { kind = "state_feedback", K = [196.9, 147.8, 119.4, 70.4] }
set = { "model.r" = 0.625 }
[[baseline]]
name = "lqr_r0.75"
controller = { kind = "lqr", Q = [1.0, 1.0, 1.0, 1.0], R = 1.0 }
set = { "model.r" = 0.75 }
"""


def test_tiny_end_to_end_run_writes_its_outputs(tmp_path):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(_TINY)
    out = tmp_path / "out"
    assert build_problem(load_toml(TuneSpec, cfg)) == _wheel_problem()  # shares its compiled functions
    doc = main(cfg, out)
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(["config.toml", "history.csv", "history.png", "random_search.csv", "result.json",
                            "roa_start_180deg.png", f"roa_{doc['reported_design']}_180deg.png"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "tiny.toml"]  # no partial folder left
    res = json.loads((out / "result.json").read_text())
    for key in ("model", "controller", "constraint", "grid", "criteria", "count_before", "count_after", "total",
                "baselines", "random_search", "comparison"):
        assert key in res, key
    assert res["model"]["r"] > 0 and len(res["controller"]["K"]) == 4 and res["controller"]["kind"] == "state_feedback"
    assert res["constraint"]["torque_limit_Nm"] == 20.0 and res["constraint"]["gain_norm_max"] == 300.0
    assert res["total"] == {"180deg": 9, "90deg": 25}
    for b in res["baselines"].values():
        assert set(b["count"]) == {"180deg", "90deg"}
    for e in [res["start"], res[res["reported_design"]], *res["baselines"].values()]:
        for g in ("180deg", "90deg"):  # every count with its fragile cells' range
            lo, hi = e["count_range"][g]
            assert lo <= e["count"][g] <= hi and hi - lo <= e["fragile_count"][g]
    assert res["random_search"]["simulations"] == res["gradient_simulations"] == 3
    lines = (out / "history.csv").read_text().splitlines()
    assert len(lines) == 1 + 3 and lines[0].startswith("iteration,")
    assert res["history_summary"]["exact_counts"][0][0] == 0
    assert res["history_summary"]["nonfinite_gradients"] == 0


# ---------------------------------------------------------------- H-infinity cutoffs (robot)

_HINF = """
name = "h"
[model]
preset = "robot"
[setpoint]
q1_deg = 45.0
[plant]
fidelity = "lag"
[controller]
kind = "hinf"
[[variable]]
path = "controller.weights.fc1"
[[variable]]
path = "controller.weights.fc2"
[[variable]]
path = "controller.weights.fh"
[grid]
q1_deg = [-90, 90, 10]
q2_deg = [-90, 90, 10]
[verify]
span_deg = 90.0
[[baseline]]
name = "lqr5"
controller = { kind = "lqr", Q = [15.0, 15.0, 1.0, 1.0, 1.0], R = 0.1 }
"""


@pytest.mark.parametrize("old, new, key", [
    ('preset = "robot"', 'preset = "spong"', "setpoint.q1_deg"),         # the set point is the robot's
    ('fidelity = "lag"', 'fidelity = "ideal"', "plant.fidelity"),        # H-infinity is tuned on the lag plant
    ('[verify]', '[constraint]\ngain_norm_max = 100.0\n[verify]', "constraint.gain_norm_max"),
    ('kind = "hinf"', 'kind = "hinf"\nweights = { fh = -2.0 }', "controller.weights.fh"),
    ('q1_deg = 45.0', 'q1_deg = 95.0', "setpoint.q1_deg"),
    ('[verify]', '[synthesis]\ngamma_range = [5.0, 1.0]\n[verify]', "synthesis.gamma_range"),
    ('kind = "hinf"', 'kind = "hinf"\nfcc = 1.0', "controller.fcc"),
    ('path = "controller.weights.fc2"', 'path = "controller.R"', "variable[1].path"),
    ('path = "controller.weights.fc2"', 'path = "controller.weights.fc1"', "variable[1].path"),
    ("Q = [15.0, 15.0, 1.0, 1.0, 1.0]", "Q = [1.0, 2.0, 3.0]", "baseline[0].controller.Q"),
    ('{ kind = "lqr", Q = [15.0, 15.0, 1.0, 1.0, 1.0], R = 0.1 }', '{ kind = "hinf", weights = { fh = -1.0 } }',
     "baseline[0].controller.weights.fh"),
    ("span_deg = 90.0", "span_deg = 200.0", "verify.span_deg"),
])
def test_hinf_config_errors_name_the_key(old, new, key):
    assert_edit_names_key(TuneSpec, _HINF, old, new, key)


def test_hinf_config_round_trip():
    cfg = _parse(_HINF)
    assert isinstance(cfg.controller, Hinf) and cfg.plant.fidelity == "lag"
    assert [v.path for v in cfg.variable] == [f"controller.weights.{n}" for n in ("fc1", "fc2", "fh")]
    assert _parse(to_toml(dump(cfg))) == cfg
    exp = load_toml(TuneSpec, "experiments/configs/tune_hinf_cutoffs.toml")
    assert isinstance(exp.controller, Hinf) and exp.verify.span_deg == 90.0
    assert [b.controller.states for b in exp.baseline] == [4, 5]


@functools.cache
def _hinf_problem(fh=2.0, gamma=None, span=10, step=10, dt=0.0025, horizon=1.0, chunk=40, rtol=1e-4):
    """The robot at 45 deg on the torque-lag plant, its H-infinity cutoffs tuned (fc1, fc2, fh),
    a small grid around the set point; ``gamma`` fixed (no bisection) or None."""
    p = model.robot()
    par = Parametrization(Candidate(model=p, controller=Hinf(weights=Weights(fh=fh))),
                          tuple(Variable(f"controller.weights.{n}") for n in ("fc1", "fc2", "fh")))
    x4, tau = model.equilibrium(p, math.radians(45.0))
    x5 = np.asarray(model.TorqueLagPlant(p).lift(x4, tau))
    x0s = make_grid(x5, GridSpec((-span, span, step), (-span, span, step))).x0
    return Problem(par, Constraint(), Goal(), x0s, SurrogateSpec(dt, horizon, chunk), q1=math.radians(45.0),
                   fidelity="lag", synthesis=HinfSynthesisOptions((0.5, 50.0), rtol, gamma))


def test_hinf_surrogate_gradient_matches_central_differences():
    # Smooth regime: a 3 x 3 grid within 10 degrees of the set point, 1 s at 0.0025 s (the
    # 19-state controller's fastest closed-loop pole ~170 1/s: |lambda| dt = 0.43), T = 5.
    # The level is held at gamma = 2.2 (the default cutoffs' (1 + margin) gamma_opt is 2.19999),
    # so central differences see what autodiff differentiates (dgamma_opt/dtheta is ignored).
    prob = _hinf_problem(gamma=2.2)
    theta = tuple(np.asarray(v) for v in prob.parametrization.init())
    T, lam = np.asarray(5.0), np.zeros(0)
    f = evaluate_fn(prob)
    ev, g = value_and_grad_fn(prob, "forward")(theta, T, lam)
    assert bool(ev.ok) and 0 < float(ev.soft) < 1 and float(ev.diverged) == 0
    scale = max(abs(float(v)) for v in g)
    assert scale > 1e-4
    for i, fd in enumerate(central_differences(f, theta, T, lam, h=1e-5)):
        assert abs(float(g[i]) - fd) <= 1e-5 * scale, (prob.parametrization.names[i], float(g[i]), fd)


def test_hinf_surrogate_total_gradient_matches_central_differences():
    # gamma searched (no fixed level): the gradient includes d gamma_opt / d cutoffs (the
    # implicit derivative at the binding condition). rtol 1e-12 so that central differences
    # resolve gamma_opt itself.
    prob = _hinf_problem(rtol=1e-12)
    theta = tuple(np.asarray(v) for v in prob.parametrization.init())
    T, lam = np.asarray(5.0), np.zeros(0)
    f = evaluate_fn(prob)
    ev, g = value_and_grad_fn(prob, "forward")(theta, T, lam)
    assert bool(ev.ok)
    scale = max(abs(float(v)) for v in g)
    assert scale > 1e-4
    for i, fd in enumerate(central_differences(f, theta, T, lam, h=1e-5)):
        assert abs(float(g[i]) - fd) <= 1e-4 * scale, (prob.parametrization.names[i], float(g[i]), fd)


def test_hinf_no_nan_on_unstable_and_failed_designs():
    # fh = 5 Hz: the synthesis succeeds but the loop with the torque lag is unstable at 45 deg
    # (largest real part +0.42 1/s). gamma = 1.0 with the default cutoffs (gamma_opt 2.18):
    # the synthesis fails (ok False, NaN-filled under jit) and the zero controller stands in.
    # Large offsets (+-90 deg) over 4 s: runs fall and spin out. Loss, evaluation and gradient
    # stay finite.
    for fh, gamma in ((5.0, 1.9), (2.0, 1.0)):
        prob = _hinf_problem(fh=fh, gamma=gamma, span=90, step=90, dt=0.005, horizon=4.0, chunk=50)
        theta = tuple(np.asarray(v) for v in prob.parametrization.init())
        ev, g = value_and_grad_fn(prob, "forward")(theta, np.asarray(0.5), np.zeros(0))
        assert bool(ev.ok) == (gamma > 1.5), (fh, gamma)
        assert all(np.all(np.isfinite(np.asarray(v))) for v in jax.tree_util.tree_leaves(ev)), (fh, gamma)
        assert all(np.isfinite(float(v)) for v in g), (fh, gamma, g)
        if not bool(ev.ok):
            assert float(ev.soft) < 0.5  # u = u_eq only: everything off the set point falls
