"""The gain schedule over set points (issue 16): the design interpolates the gains it is given
and starts from the LQR gains at its knots (against robot_lqr); a problem of several set points
trains on each set point's own grid (against make_grid), its surrogate is the concatenation of
the single-set-point problems' (against each one evaluated alone), its exact counts are the sums
of independent one-design sweeps (roa.sweep through verify.exact_count), and the tune command
writes the per-set-point counts; bad values name their key and write nothing."""

import functools
import json
import math
import tomllib

import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_edit_names_key

import jaxacrobot.model as model
from jaxacrobot.cli import main
from jaxacrobot.control.controllers import StateFeedback
from jaxacrobot.control.designs import PAPER_Q5, PAPER_R5, ScheduledGains, robot_lqr
from jaxacrobot.drivers.tune import TuneSpec, build_problem
from jaxacrobot.model.plant import TorqueLagPlant
from jaxacrobot.roa import Criteria, GridSpec, make_grid
from jaxacrobot.spec import ConfigError, FieldError, dump, load, to_toml
from jaxacrobot.tune import Candidate, Constraint, Goal, Parametrization, Problem, SurrogateSpec, Variable
from jaxacrobot.tune import exact_counts, realize
from jaxacrobot.tune.objective import evaluate
from jaxacrobot.tune.refine import evaluate_jacobian
from jaxacrobot.tune.verify import exact_count

KNOTS = (30.0, 40.0, 50.0, 60.0)
SET_POINTS = (30.0, 45.0, 60.0)
GRID = GridSpec((-40, 40, 40), (-40, 40, 40))  # 3 x 3 offsets around each set point
CRITERIA = Criteria(horizon_s=3.0)
DT = 0.002


@functools.cache
def _start() -> ScheduledGains:
    return ScheduledGains(KNOTS).resolve(model.robot())


@functools.cache
def _problem(set_points=SET_POINTS) -> Problem:
    """Every gain entry of the schedule on the lag plant behind the cylinder's force limit."""
    p = model.robot()
    par = Parametrization(Candidate(model=p, controller=_start()),
                          (Variable("controller.K", "linear", spread=0.1, relative_spread=0.5),))
    x0s = make_grid(np.asarray(TorqueLagPlant(p).set_point(math.radians(45.0))[0]), GRID).x0
    return Problem(par, Constraint(force_limit="actuator"), Goal(set_points_deg=set_points), x0s,
                   SurrogateSpec(0.01, 1.0, 10), q1=math.radians(45.0), fidelity="lag")


def test_the_lqr_start_holds_robot_lqr_gains_at_the_knots():
    s = _start()
    assert s.init == "gains" and s.states == 5 and len(s.K) == 4
    for q, row in zip(KNOTS, s.K):
        ref = robot_lqr(model.robot(), math.radians(q), "lag", jnp.asarray(PAPER_Q5), PAPER_R5)
        np.testing.assert_allclose(row, np.asarray(ref.K), rtol=1e-12)


def test_the_schedule_interpolates_its_gains_and_places_them_at_the_set_point():
    K = tuple(tuple(float(10 * i + j) for j in range(5)) for i in range(4))
    s = ScheduledGains(KNOTS, K)
    p = model.robot()
    for q, expect in ((30.0, K[0]), (60.0, K[3]), (45.0, np.mean([K[1], K[2]], axis=0)),
                      (34.0, 0.6 * np.asarray(K[0]) + 0.4 * np.asarray(K[1])), (20.0, K[0]), (70.0, K[3])):
        np.testing.assert_allclose(np.asarray(s.gain_at(math.radians(q))), expect, rtol=1e-12)
    c = s.build(p, math.radians(45.0), "lag")
    x_eq, u_eq = TorqueLagPlant(p).set_point(math.radians(45.0))
    assert isinstance(c, StateFeedback)
    np.testing.assert_allclose(np.asarray(c.x_eq), np.asarray(x_eq), rtol=1e-12)
    np.testing.assert_allclose(float(c.u_eq), float(u_eq), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(c.K), np.mean([K[1], K[2]], axis=0), rtol=1e-12)


def test_the_design_validates_itself():
    K = ((1.0,) * 5,) * 4
    for kwargs, key in (({"q1_deg": (30.0,)}, "q1_deg"), ({"q1_deg": (40.0, 30.0, 50.0, 60.0), "K": K}, "q1_deg"),
                        ({"q1_deg": (30.0, 95.0), "init": "lqr"}, "q1_deg"), ({"K": K[:3]}, "K"),
                        ({"K": ((1.0,) * 3,) * 4}, "K"), ({"K": K, "init": "lqr"}, "K"),
                        ({"K": ((math.nan,) * 5,) * 4}, "K"), ({"init": "pid"}, "init"),
                        ({"init": "lqr", "R": 0.0}, "R"), ({"init": "lqr", "Q": (1.0, 1.0)}, "Q")):
        with pytest.raises(FieldError) as err:
            ScheduledGains(**kwargs)
        assert err.value.path.endswith(key), (kwargs, err.value.path)
    with pytest.raises(ValueError, match="setpoint"):
        ScheduledGains(KNOTS, K).build(model.robot(), None, "lag")


def test_each_set_point_trains_on_its_own_grid():
    prob = _problem()
    assert [round(math.degrees(p.q1), 9) for p in prob.parts] == list(SET_POINTS)
    assert prob.runs == 3 * 9
    p = model.robot()
    for part in prob.parts:
        x_eq = np.asarray(TorqueLagPlant(p).set_point(part.q1)[0])
        np.testing.assert_allclose(part.x0s, make_grid(x_eq, GRID).x0, atol=1e-12)
        assert part.goal == Goal() and part.parts == (part,)
    assert _problem((45.0,)).runs == 9


def test_the_surrogate_is_every_set_point_evaluated_alone():
    prob = _problem()
    th = prob.parametrization.init()
    th = tuple(t * (1.0 + 0.05 * math.sin(i)) for i, t in enumerate(th))
    T, lam = jnp.asarray(0.5), jnp.zeros((0,))
    _, ev = evaluate(prob, th, T, lam)
    alone = [evaluate(part, th, T, lam)[1] for part in prob.parts]
    np.testing.assert_allclose(float(ev.soft), np.mean([float(a.soft) for a in alone]), rtol=1e-12)
    np.testing.assert_allclose(float(ev.hard), np.mean([float(a.hard) for a in alone]), rtol=1e-12)
    np.testing.assert_allclose(float(ev.gain_norm), max(float(a.gain_norm) for a in alone), rtol=1e-12)
    mj = evaluate_jacobian(prob, np.asarray(th))
    parts = [evaluate_jacobian(part, np.asarray(th)) for part in prob.parts]
    assert mj.jacobian.shape == (27, 20)
    np.testing.assert_allclose(mj.margin, np.concatenate([m.margin for m in parts]), rtol=1e-12)
    np.testing.assert_allclose(mj.jacobian, np.concatenate([m.jacobian for m in parts]), rtol=1e-9, atol=1e-12)


def test_exact_counts_are_the_sums_of_independent_sweeps():
    prob = _problem()
    th0 = np.asarray(prob.parametrization.init())
    thetas = np.stack([th0, th0 * 0.7, th0 * 1.3])
    res = exact_counts(prob, thetas, GRID, CRITERIA, DT)
    assert res.converged.shape == (3, 3, 3, 3) and res.total == 27 and res.feasible.all()
    p = model.robot()
    par = prob.parametrization
    for i, th in enumerate(thetas):
        cand = par.candidate_at(tuple(jnp.asarray(t) for t in th))
        counts = []
        for j, part in enumerate(prob.parts):
            ctrl = cand.controller.build(p, part.q1, "lag")
            plant = prob.constraint.plant(TorqueLagPlant(p), smooth=False)
            x_eq = np.asarray(TorqueLagPlant(p).set_point(part.q1)[0])
            one = exact_count(plant, ctrl, x_eq, GRID, CRITERIA, DT, early_retirement=False)
            np.testing.assert_array_equal(res.converged[i, j], one["converged"])
            counts.append(one["count"])
        assert res.count[i] == sum(counts)
    # realize agrees with the design built by hand at each set point
    c = realize(prob.parts[1], par.candidate).controller
    np.testing.assert_allclose(np.asarray(c.K), np.asarray(_start().gain_at(math.radians(45.0))), rtol=1e-12)


_CONFIG = """
name = "tiny_schedule"
[model]
preset = "robot"
[setpoint]
q1_deg = 45.0
[plant]
fidelity = "lag"
[controller]
kind = "gain_schedule"
q1_deg = [30.0, 40.0, 50.0, 60.0]
init = "lqr"
Q = [15.0, 15.0, 1.0, 1.0, 1.0]
R = 0.1
[[variable]]
path = "controller.K"
scale = "linear"
spread = 0.1
relative_spread = 0.5
[constraint]
force_limit = "actuator"
[goal]
set_points_deg = [30.0, 45.0, 60.0]
[surrogate]
dt = 0.01
horizon_s = 1.0
chunk = 10
[grid]
q1_deg = [-40, 40, 40]
q2_deg = [-40, 40, 40]
[verify]
grids_deg = [40.0, 20.0]
span_deg = 40.0
[sim]
dt = 0.002
[criteria]
horizon_s = 3.0
"""


def test_the_config_resolves_the_lqr_start_and_round_trips():
    s = load(TuneSpec, tomllib.loads(_CONFIG))
    assert s.controller.init == "gains" and s.controller == _start()
    assert len(s.parametrization().names) == 20 and s.set_points == tuple(math.radians(q) for q in SET_POINTS)
    assert load(TuneSpec, tomllib.loads(to_toml(dump(s)))) == s
    assert build_problem(s).runs == 27
    shipped = tomllib.loads(open("experiments/configs/tune_gain_schedule.toml").read())
    assert len(load(TuneSpec, shipped).parametrization().names) >= 16


@pytest.mark.parametrize("old, new, key", [
    ("set_points_deg = [30.0, 45.0, 60.0]", "set_points_deg = [30.0, 30.0]", "goal.set_points_deg"),
    ("set_points_deg = [30.0, 45.0, 60.0]", "set_points_deg = [30.0, 95.0]", "goal.set_points_deg"),
    ("set_points_deg = [30.0, 45.0, 60.0]", "set_points_deg = [30.0]\nkind = \"minimize\"\nvariable = \"model.r\"",
     "goal.set_points_deg"),
    ('init = "lqr"', 'init = "lqr"\nK = [[1.0, 1.0, 1.0, 1.0, 1.0]]', "controller.K"),
    ("q1_deg = [30.0, 40.0, 50.0, 60.0]", "q1_deg = [40.0, 30.0]", "controller.q1_deg"),
    ("R = 0.1", "R = -1.0", "controller.R"),
])
def test_bad_config_values_name_the_key(old, new, key):
    assert_edit_names_key(TuneSpec, _CONFIG, old, new, key)


def test_set_points_and_schedules_need_the_robot():
    text = _CONFIG.replace('preset = "robot"', 'preset = "spong"').replace("[setpoint]\nq1_deg = 45.0\n", "")
    text = text.replace('fidelity = "lag"', 'fidelity = "ideal"').replace('force_limit = "actuator"',
                                                                         "torque_limit_Nm = 10.0")
    with pytest.raises(ConfigError, match="^controller.kind: a gain schedule"):
        load(TuneSpec, tomllib.loads(text))
    lqr = text[:text.index("[controller]")] + '[controller]\nkind = "lqr"\n[[variable]]\npath = "controller.R"\n' \
        + text[text.index("[constraint]"):]
    with pytest.raises(ConfigError, match="^goal.set_points_deg: sums basins at set points of the robot"):
        load(TuneSpec, tomllib.loads(lqr))


def test_the_full_run_exits_2_and_writes_nothing(tmp_path, capsys):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(_CONFIG)
    assert main(["tune", str(cfg), "--out", str(tmp_path / "out")]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("jaxacrobot: error: goal.set_points_deg:"), lines
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tiny.toml"]


def test_tune_method_writes_the_counts_of_every_set_point(tmp_path):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(_CONFIG)
    out = tmp_path / "out"
    assert main(["tune", str(cfg), "--out", str(out), "--method", "random", "--budget-s", "6", "--seed", "1"]) == 0
    doc = json.loads((out / "result.json").read_text())
    assert doc["found"] and doc["feasible"]
    assert doc["total"] == {"40deg": 27, "20deg": 75}
    rows = doc["set_points"]
    assert [r["q1_deg"] for r in rows] == list(SET_POINTS)
    for g in ("40deg", "20deg"):
        assert doc["count"][g] == sum(r["count"][g] for r in rows)
    # each row's controller is the reported schedule placed at that set point
    s = load(TuneSpec, tomllib.loads(_CONFIG))
    values = [doc["values"][n] for n in s.parametrization().names]
    K = np.asarray(values).reshape(4, 5)
    sched = ScheduledGains(KNOTS, tuple(map(tuple, K)))
    for r in rows:
        np.testing.assert_allclose(np.ravel(r["controller"]["K"]), np.asarray(sched.gain_at(math.radians(r["q1_deg"]))),
                                   rtol=1e-12)
