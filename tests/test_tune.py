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
from jaxacrobot.config import ConfigError
from jaxacrobot.control.controllers import StateFeedback
from jaxacrobot.roa import Criteria, GridSpec, make_grid
from jaxacrobot.tune import (
    Constraint,
    Goal,
    LQRParametrization,
    OptimizerSpec,
    PlantParams,
    Problem,
    RadiusBounds,
    SurrogateSpec,
    exact_count,
    main,
    optimize,
    parse_tune_config,
    saturated_dynamics,
    smooth_saturated_dynamics,
    soft_saturate,
    tune_to_toml,
    value_and_grad_fn,
)
from jaxacrobot.tune.optimize import evaluate_fn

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
    par = LQRParametrization(p, radius=RadiusBounds(0.5, 0.9))
    return Problem(par, Constraint(torque_limit_Nm=20.0, gain_norm_max=300.0), Goal("min_radius", 0.9),
                   _small_grid(p), SurrogateSpec(0.02, 1.0, 10))


def _central_differences(f, theta, T, lam, h):
    """d loss / d theta[name] by central differences of the evaluation ``f``, per parameter."""
    out = {}
    for name in theta:
        up = dict(theta, **{name: theta[name] + h})
        dn = dict(theta, **{name: theta[name] - h})
        out[name] = (float(f(up, T, lam).loss) - float(f(dn, T, lam).loss)) / (2 * h)
    return out


def test_surrogate_gradient_matches_central_differences():
    # Smooth regime: runs that come to rest in 1 s, temperature 5, the smooth torque
    # saturation active, Q, R and r tuned at once, both constraints' multipliers non-zero.
    # Reference: central differences, h = 1e-5 in theta; agreement to 1e-6 of the largest entry.
    # Reverse mode (through the checkpointed chunks) equals forward mode to rounding.
    prob = _wheel_problem()
    # numpy inputs, as the optimizer passes them (one compile-cache entry for the suite)
    theta = {k: np.asarray(v) for k, v in prob.parametrization.init().items()}
    T, lam = np.asarray(5.0), np.asarray([0.3, 0.2])
    f = evaluate_fn(prob)
    ev, g_fwd = value_and_grad_fn(prob, "forward")(theta, T, lam)
    _, g_rev = value_and_grad_fn(prob, "reverse")(theta, T, lam)
    assert 0 < float(ev.soft) < 1 and float(ev.diverged) == 0
    scale = max(abs(float(g_fwd[k])) for k in theta)
    assert scale > 1e-3
    for name, fd in _central_differences(f, theta, T, lam, h=1e-5).items():
        assert abs(float(g_fwd[name]) - fd) <= 1e-6 * scale, (name, float(g_fwd[name]), fd)
        assert abs(float(g_rev[name]) - float(g_fwd[name])) <= 1e-9 * scale, name


def test_no_nan_when_most_of_the_grid_diverges():
    # Spong's Acrobot, unlimited torque, +-180 degree grid. R = 1e-4 asks for |K| ~ 9e3:
    # the 0.02 s RK4 step is unstable with such gains, so every run (the set point's too)
    # blows up. R = 1e4 asks for the least gain (|K| ~ 270): the large offsets are flung
    # round and spin out. Frozen runs must leave loss and gradient finite, in both modes.
    p = model.spong()
    par = LQRParametrization(p, tune_q=(), tune_R=True)
    x0s = _small_grid(p, step=45, span=180)
    prob = Problem(par, Constraint(gain_norm_max=300.0), Goal(), x0s, SurrogateSpec(0.02, 4.0, 20, speed_limit=50.0))
    for gradient in ("forward", "reverse"):
        vg = value_and_grad_fn(prob, gradient)
        for R, T in ((1e-4, 2.0), (1e4, 2.0), (1e4, 0.05)):
            ev, g = vg({"log_R": jnp.asarray(math.log(R))}, jnp.asarray(T), jnp.asarray([1.0]))
            assert float(ev.diverged) > 0.9, (gradient, R)
            assert all(np.all(np.isfinite(np.asarray(v))) for v in jax.tree_util.tree_leaves(ev))
            assert all(np.isfinite(float(v)) for v in g.values()), (gradient, R, T)


def test_torque_limited_plants_saturate():
    p = model.spong()
    x = jnp.array([[1.2, 1.5], [0.3, -0.4], [0.5, 0.0], [-1.0, 2.0]])  # (4, batch 2)
    L = 5.0
    pp = PlantParams(p, jnp.asarray(L), jnp.asarray(8.0))
    u = jnp.array([40.0, -3.0])
    np.testing.assert_array_equal(saturated_dynamics(pp, x, u), model.dynamics(p, x, jnp.array([L, -3.0])))
    # no limit: the clip is the identity
    free = PlantParams(p, jnp.asarray(math.inf), jnp.asarray(8.0))
    np.testing.assert_array_equal(saturated_dynamics(free, x, u), model.dynamics(p, x, u))
    np.testing.assert_array_equal(smooth_saturated_dynamics(free, x, u), model.dynamics(p, x, u))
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
    free_map = exact_count(pw, c, None, grid, crit, 0.005)["converged"].ravel()
    tight_map = exact_count(pw, c, 1.0, grid, crit, 0.005)["converged"].ravel()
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
[design]
tune = ["Q", "R"]
[constraint]
gain_norm_max = 300.0
"""


@pytest.mark.parametrize("extra, key", [
    ("^bogus = 1\n", "bogus"),
    ("[optimizer]\niteratons = 3\n", "optimizer.iteratons"),
    ("[optimizer]\niterations = -1\n", "optimizer.iterations"),
    ("[optimizer]\ngradient = \"sideways\"\n", "optimizer.gradient"),
    ("[surrogate]\nchunk = 7\n", "surrogate.chunk"),
    ("[surrogate]\ndtt = 0.01\n", "surrogate.dtt"),
    ("[goal]\nkind = \"min_radius\"\n", "goal.kind"),
    ("[goal]\ncoverage = 0.9\n", "goal.coverage"),
    ("[verify]\ngrids_deg = [7.0]\n", "verify.grids_deg[0]"),
    ("[random_search]\nsamples = 3\n", "random_search.samples"),
    ("[[baseline]]\nname = \"b\"\nKK = [1, 2, 3, 4]\n", "baseline[0].KK"),
    ("[[baseline]]\nname = \"b\"\nK = [1, 2, 3]\n", "baseline[0].K"),
    ("[[baseline]]\nname = \"b\"\nK = [1, 2, 3, 4]\nr = 0.5\n", "baseline[0].r"),
])
def test_bad_config_keys_raise_config_error_naming_the_key(extra, key):
    import tomllib

    text = extra[1:] + _BASE if extra.startswith("^") else _BASE + extra  # ^: a top-level key
    with pytest.raises(ConfigError) as err:
        parse_tune_config(tomllib.loads(text))
    assert str(err.value).startswith(key), str(err.value)


def test_bad_config_sections():
    import tomllib

    bad = _BASE.replace('tune = ["Q", "R"]', 'tune = ["Q", "S"]')
    with pytest.raises(ConfigError, match=r"^design.tune\[1\]"):
        parse_tune_config(tomllib.loads(bad))
    with pytest.raises(ConfigError, match=r"^design.tune"):
        parse_tune_config(tomllib.loads(_BASE.replace('tune = ["Q", "R"]', 'tune = ["r"]')))
    with pytest.raises(ConfigError, match=r"^constraint"):
        parse_tune_config(tomllib.loads(_BASE.replace("gain_norm_max = 300.0", "")))
    with pytest.raises(ConfigError, match=r"^constraint.gain_norm_max"):
        parse_tune_config(tomllib.loads(_BASE.replace("300.0", "-1.0")))
    with pytest.raises(ConfigError, match=r"^model.preset"):
        parse_tune_config(tomllib.loads(_BASE.replace('"spong"', '"spongg"')))
    # the resolved config parses back to itself
    cfg = parse_tune_config(tomllib.loads(_BASE))
    assert parse_tune_config(tomllib.loads(tune_to_toml(cfg))) == cfg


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
[design]
tune = ["Q", "R", "r"]
r_bounds = [0.5, 0.9]
[constraint]
gain_norm_max = 300.0
torque_limit_Nm = 20.0
[goal]
kind = "min_radius"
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
dt = 0.01
[criteria]
horizon_s = 2.0
[[baseline]]
name = "paper_r0.625"
K = [196.9, 147.8, 119.4, 70.4]
r = 0.625
[[baseline]]
name = "lqr_r0.75"
Q = [1.0, 1.0, 1.0, 1.0]
R = 1.0
r = 0.75
"""


def test_tiny_end_to_end_run_writes_its_outputs(tmp_path):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(_TINY)
    out = tmp_path / "out"
    from jaxacrobot.tune import build_problem, load_tune_config

    assert build_problem(load_tune_config(cfg)) == _wheel_problem()  # shares its compiled functions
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
[design]
kind = "hinf"
tune = ["fc1", "fc2", "fh"]
[constraint]
fidelity = "lag"
[grid]
q1_deg = [-90, 90, 10]
q2_deg = [-90, 90, 10]
[verify]
span_deg = 90.0
[[baseline]]
name = "lqr5"
robot_lqr = 5
"""


@pytest.mark.parametrize("old, new, key", [
    ('preset = "robot"', 'preset = "spong"', "design.kind"),          # hinf needs the robot
    ('fidelity = "lag"', 'torque_limit_Nm = 50.0', "constraint.fidelity"),
    ('fidelity = "lag"', 'fidelity = "lag"\ngain_norm_max = 100.0', "constraint.gain_norm_max"),
    ('kind = "hinf"', 'kind = "hinf"\nQ = [1.0, 1.0, 1.0, 1.0]', "design.Q"),
    ('kind = "hinf"', 'kind = "hinf"\nfh = -2.0', "design.fh"),
    ('kind = "hinf"', 'kind = "hinf"\nset_point_deg = 95.0', "design.set_point_deg"),
    ('kind = "hinf"', 'kind = "hinf"\ngamma_range = [5.0, 1.0]', "design.gamma_range"),
    ('kind = "hinf"', 'kind = "hinf"\nfcc = 1.0', "design.fcc"),
    ('["fc1", "fc2", "fh"]', '["fc1", "R"]', "design.tune[1]"),
    ('["fc1", "fc2", "fh"]', '["fh", "fh"]', "design.tune[1]"),
    ('kind = "hinf"', 'kind = "lqr"', "design.kind"),                 # lqr does not tune the robot
    ("robot_lqr = 5", "robot_lqr = 3", "baseline[0].robot_lqr"),
    ("robot_lqr = 5", "K = [1.0, 2.0, 3.0, 4.0]", "baseline[0].K"),
    ("robot_lqr = 5", "cutoffs = [1.0, 1.0, 2.0]", "baseline[0].cutoffs"),
    ("span_deg = 90.0", "span_deg = 200.0", "verify.span_deg"),
])
def test_hinf_config_errors_name_the_key(old, new, key):
    import tomllib

    assert old in _HINF
    with pytest.raises(ConfigError) as err:
        parse_tune_config(tomllib.loads(_HINF.replace(old, new, 1)))
    assert str(err.value).startswith(key), str(err.value)


def test_hinf_config_round_trip_and_lag_only_with_hinf():
    import tomllib

    cfg = parse_tune_config(tomllib.loads(_HINF))
    assert cfg.design.kind == "hinf" and cfg.constraint.fidelity == "lag" and cfg.design.tune == ("fc1", "fc2", "fh")
    assert parse_tune_config(tomllib.loads(tune_to_toml(cfg))) == cfg
    with pytest.raises(ConfigError, match=r"^constraint.fidelity"):
        parse_tune_config(tomllib.loads(_BASE.replace("gain_norm_max = 300.0", 'fidelity = "lag"')))
    from jaxacrobot.tune.config import load_tune_config

    exp = load_tune_config("experiments/configs/tune_hinf_cutoffs.toml")
    assert exp.design.kind == "hinf" and exp.verify.span_deg == 90.0
    assert [b.robot_lqr for b in exp.baselines] == [4, 5]


@functools.cache
def _hinf_problem(fh=2.0, gamma=None, span=10, step=10, dt=0.0025, horizon=1.0, chunk=40):
    """The robot at 45 deg on the torque-lag plant, its H-infinity cutoffs tuned (fc1, fc2, fh),
    a small grid around the set point; ``gamma`` fixed (no bisection) or None."""
    from jaxacrobot.model.robot import plant_state
    from jaxacrobot.tune.parametrize import HinfCutoffs

    p = model.robot()
    par = HinfCutoffs(p, 45.0, start=(1.0, 1.0, fh, 10.0), tune=("fc1", "fc2", "fh"), gamma=gamma,
                      gamma_range=(0.5, 50.0), rtol=1e-4)
    x4, tau = model.equilibrium(p, math.radians(45.0))
    x5 = np.asarray(plant_state(p, "lag", x4, tau))
    x0s = make_grid(x5, GridSpec((-span, span, step), (-span, span, step))).x0
    return Problem(par, Constraint(fidelity="lag"), Goal(), x0s, SurrogateSpec(dt, horizon, chunk).validate())


def test_hinf_surrogate_gradient_matches_central_differences():
    # Smooth regime: a 3 x 3 grid within 10 degrees of the set point, 1 s at 0.0025 s (the
    # 19-state controller's fastest closed-loop pole ~170 1/s: |lambda| dt = 0.43), T = 5.
    # The level is held at gamma = 2.2 (the default cutoffs' (1 + margin) gamma_opt is 2.19999),
    # so central differences see what autodiff differentiates (dgamma_opt/dtheta is ignored).
    prob = _hinf_problem(gamma=2.2)
    theta = {k: np.asarray(v) for k, v in prob.parametrization.init().items()}
    T, lam = np.asarray(5.0), np.zeros(0)
    f = evaluate_fn(prob)
    ev, g = value_and_grad_fn(prob, "forward")(theta, T, lam)
    assert bool(ev.ok) and 0 < float(ev.soft) < 1 and float(ev.diverged) == 0
    scale = max(abs(float(g[k])) for k in theta)
    assert scale > 1e-4
    for name, fd in _central_differences(f, theta, T, lam, h=1e-5).items():
        assert abs(float(g[name]) - fd) <= 1e-5 * scale, (name, float(g[name]), fd)


def test_hinf_no_nan_on_unstable_and_failed_designs():
    # fh = 5 Hz: the synthesis succeeds but the loop with the torque lag is unstable at 45 deg
    # (largest real part +0.42 1/s). gamma = 1.0 with the default cutoffs (gamma_opt 2.18):
    # the synthesis fails (ok False, NaN-filled under jit) and the zero controller stands in.
    # Large offsets (+-90 deg) over 4 s: runs fall and spin out. Loss, evaluation and gradient
    # stay finite.
    for fh, gamma in ((5.0, 1.9), (2.0, 1.0)):
        prob = _hinf_problem(fh=fh, gamma=gamma, span=90, step=90, dt=0.005, horizon=4.0, chunk=50)
        theta = {k: np.asarray(v) for k, v in prob.parametrization.init().items()}
        ev, g = value_and_grad_fn(prob, "forward")(theta, np.asarray(0.5), np.zeros(0))
        assert bool(ev.ok) == (gamma > 1.5), (fh, gamma)
        assert all(np.all(np.isfinite(np.asarray(v))) for v in jax.tree_util.tree_leaves(ev)), (fh, gamma)
        assert all(np.isfinite(float(v)) for v in g.values()), (fh, gamma, g)
        if not bool(ev.ok):
            assert float(ev.soft) < 0.5  # u = u_eq only: everything off the set point falls
