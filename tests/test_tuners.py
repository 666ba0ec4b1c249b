"""Tuners at equal cost: every method reports a feasible design within its budget, the budget
is respected to about one evaluation, the exact scores order designs as the goals say, the
`tune --method` command rejects bad values before writing, and the benchmark writes its
summary in the issue's form (a smoke run with a tiny budget on a small grid)."""

import functools
import importlib.util
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import jaxacrobot.model as model
from jaxacrobot.cli import _TUNE_METHODS, main
from jaxacrobot.control.designs import LQR
from jaxacrobot.roa import Criteria, GridSpec, make_grid
from jaxacrobot.tune import Candidate, Constraint, Goal, Parametrization, Problem, SurrogateSpec, Variable
from jaxacrobot.tune import tuners
from jaxacrobot.tune.verify import ExactCounts

ROOT = Path(__file__).resolve().parents[1]
GRID = GridSpec((-20, 20, 10), (-20, 20, 10))
EXACT = tuners.ExactSetting(GRID, Criteria(horizon_s=2.0), 0.005, early_retirement=False)


@functools.cache
def _problem():
    """Spong's Acrobot, R and Q[0] tuned under the gain bound 300.8, a 5 x 5 grid within 20 deg,
    1 s of surrogate at 0.02 s, exact counts over 2 s at 0.005 s: seconds per run once compiled."""
    p = model.spong()
    par = Parametrization(Candidate(model=p, controller=LQR()), (Variable("controller.R"), Variable("controller.Q[0]")))
    x0s = make_grid(np.asarray(model.upright(p)[0]), GRID).x0
    return Problem(par, Constraint(gain_norm_max=300.8), Goal(), x0s, SurrogateSpec(0.02, 1.0, 10))


def test_the_cli_knows_every_method():
    assert _TUNE_METHODS == tuners.METHODS


@pytest.mark.skipif(importlib.util.find_spec("cma") is None, reason="the cma package (test extra)")
@pytest.mark.parametrize("method", tuners.METHODS)
def test_every_method_reports_a_feasible_design_within_its_budget(method):
    prob = _problem()
    # a first run compiles what the method needs (a cold run may spend a small budget on that
    # alone, on a loaded machine); the second one is checked
    tuners.run_method(prob, method, budget_s=3.0, seed=0, exact=EXACT)
    res = tuners.run_method(prob, method, budget_s=6.0, seed=3, exact=EXACT)
    assert res.method == method and res.theta is not None and len(res.theta) == 2
    assert res.simulations >= 1 and res.wall_s > 0
    assert res.chosen_by == ("surrogate hard count" if method == "gradient" else "exact training count")
    c = res.counts
    assert res.simulations == c["surrogate_simulations"] + c["exact_simulations"]
    if method == "gradient":
        assert c["gradient_evaluations"] >= 1
    elif method != "recommended":  # its refinement starts after half the budget: on a loaded
        assert c["gradient_evaluations"] == 0  # machine 6 s may end before it, so no count is asserted
    # the reported design meets the bound, and (chosen by exact counts) is the best counted
    norm = tuners.realize_batch(prob, np.asarray([res.theta]))[3][0]
    assert norm <= 300.8
    if method != "gradient":
        assert res.score == max(b for _, b in res.trace)


def test_the_budget_is_respected_within_one_evaluation():
    prob = _problem()
    tuners.run_method(prob, "random", budget_s=1.0, seed=0, exact=EXACT)  # compiles
    for budget in (3.0, 5.0):
        res = tuners.run_method(prob, "random", budget_s=budget, seed=1, exact=EXACT)
        times = [0.0] + [t for t, _ in res.trace]
        one = max(b - a for a, b in zip(times, times[1:]))
        assert res.wall_s <= budget + one + 0.5, (budget, res.wall_s, one)
        assert res.counts["exact_simulations"] >= 2 * tuners.POPULATION  # warm: several populations fit


def _counts(count, feasible, ok, norm, values, total=25):
    n = len(count)
    return ExactCounts(np.asarray(count), np.asarray(feasible), np.asarray(ok), np.asarray(norm, dtype=float),
                       np.asarray(values, dtype=float), np.zeros((n, 5, 5), bool), np.zeros(n, bool), total, {})


def test_a_part_of_a_population_counts_as_the_whole_batch_does():
    prob = _problem()
    th = tuners._Run(prob, EXACT, tuners.Budget(60.0)).theta_of(np.random.default_rng(0).uniform(size=(6, 2)))
    full = tuners.exact_counts(prob, th, GRID, EXACT.criteria, EXACT.dt, early_retirement=False)
    assert full.feasible.sum() >= 3  # the draws mix feasible and infeasible candidates
    mask = np.zeros(6, dtype=bool)
    mask[np.flatnonzero(full.feasible)[:2]] = True
    mask[np.flatnonzero(~full.feasible)[:1]] = True
    part = tuners.exact_counts(prob, th, GRID, EXACT.criteria, EXACT.dt, early_retirement=False, counted=mask)
    np.testing.assert_array_equal(part.feasible, full.feasible)
    np.testing.assert_array_equal(part.count, np.where(mask, full.count, -1))
    with pytest.raises(ValueError, match="^counted"):
        tuners.exact_counts(prob, th, GRID, EXACT.criteria, EXACT.dt, counted=np.ones(5, dtype=bool))


def _slow_counts(monkeypatch, seconds_each):
    """exact_counts that take ``seconds_each`` per counted feasible candidate; returns the parts' sizes."""
    real, parts = tuners.exact_counts, []

    def slow(problem, thetas, *args, counted=None, **kw):
        res = real(problem, thetas, *args, counted=counted, **kw)
        paid = int((res.feasible & (np.ones(len(thetas), bool) if counted is None else counted)).sum())
        parts.append(paid)
        time.sleep(seconds_each * paid)
        return res

    monkeypatch.setattr(tuners, "exact_counts", slow)
    return parts


def test_a_population_is_counted_in_parts_that_fit_the_budget(monkeypatch):
    prob = _problem()
    th = tuners._Run(prob, EXACT, tuners.Budget(60.0)).theta_of(np.random.default_rng(1).uniform(size=(8, 2)))
    feasible = tuners.exact_counts(prob, th, GRID, EXACT.criteria, EXACT.dt, early_retirement=False).feasible
    parts = _slow_counts(monkeypatch, 0.4)
    # no cost known yet: one feasible candidate first, then the rest together while it fits
    run = tuners._Run(prob, EXACT, tuners.Budget(30.0))
    scores = run.count(th)
    assert scores is not None and np.all(np.isfinite(scores))
    assert parts[-1] == feasible.sum() - sum(parts[:-1]) and max(parts[:-1]) == 1
    assert run.budget.counts["exact_simulations"] == feasible.sum() and run.budget.counts["candidates"] == 8
    # a budget that holds about 2.5 more: the run counts up to two of the next population (the
    # first part's realization and infeasible candidates cost a little too), records them, stops
    parts.clear()
    spent = run.budget.elapsed()
    run.budget.seconds = spent + 2.5 * 0.4 + 0.05
    run._per_candidate = 0.4
    nxt = tuners._Run(prob, EXACT, tuners.Budget(1.0)).theta_of(np.random.default_rng(2).uniform(size=(8, 2)))
    before = dict(run.budget.counts)
    assert run.count(nxt) is None
    assert 1 <= sum(parts) <= 2
    assert run.budget.counts["exact_simulations"] - before["exact_simulations"] == sum(parts)
    assert len(run.seen) == 8 + run.budget.counts["candidates"] - before["candidates"] < 16
    counted = list(parts)
    assert run.count(nxt) is None and parts == counted  # nothing more fits


def test_exact_scores_order_designs_as_the_goal_says():
    prob = _problem()
    s = tuners.exact_scores(prob, _counts([10, 12, -1, -1], [True, True, False, False], [True, True, True, False],
                                          [100.0, 200.0, 450.0, np.nan], [[1, 1]] * 4))
    assert s[1] > s[0] > 0 > s[2] > s[3]  # more counted; infeasible below all; failed synthesis lowest
    assert s[2] == pytest.approx(-(1 + 450.0 / 300.8 - 1))
    # minimize the wheel radius: covering designs beat non-covering ones, smaller r first
    p = model.wheeled(0.7)
    par = Parametrization(Candidate(model=p, controller=LQR()),
                          (Variable("controller.R"), Variable("model.r", "bounded", 0.5, 0.9)))
    co = Problem(par, Constraint(gain_norm_max=300.0), Goal("minimize", "model.r", 0.8), _problem().x0s,
                 SurrogateSpec(0.02, 1.0, 10))
    s = tuners.exact_scores(co, _counts([20, 20, 19, 5], [True] * 4, [True] * 4, [1.0] * 4,
                                        [[1, 0.8], [1, 0.6], [1, 0.55], [1, 0.51]]))
    assert s[1] > s[0] > 1 > s[2] > s[3] > 0


def test_refinement_direction_follows_the_goal():
    up = np.array([0.6, 0.8])
    np.testing.assert_array_equal(tuners.goal_direction(_problem(), up), up)
    p = model.wheeled(0.7)
    par = Parametrization(Candidate(model=p, controller=LQR()),
                          (Variable("controller.R"), Variable("model.r", "bounded", 0.5, 0.9)))
    co = Problem(par, Constraint(gain_norm_max=300.0), Goal("minimize", "model.r", 0.8), _problem().x0s,
                 SurrogateSpec(0.02, 1.0, 10))
    d = tuners.goal_direction(co, up)
    assert d[1] < 0.8 and abs(np.linalg.norm(d) - 1.0) < 1e-12
    np.testing.assert_allclose(tuners.goal_direction(co, np.zeros(2)), [0.0, -1.0])
    assert [tuners.popsize(d) for d in (2, 3, 5, 6, 12)] == [6, 7, 8, 9, 11]


@pytest.mark.skipif(importlib.util.find_spec("cma") is None, reason="the cma package (test extra)")
@pytest.mark.parametrize("method", ["recommended", "recommended_no_gradient"])
def test_the_recommended_tuner_screens_on_the_surrogate_where_exact_counts_are_dear(method, monkeypatch):
    # the rule's thresholds moved so that the tiny problem's exact counts count as dear
    monkeypatch.setattr(tuners, "SCREEN_GENERATIONS", 10**6)
    monkeypatch.setattr(tuners, "SCREEN_COST", math.inf)
    monkeypatch.setattr(tuners, "VERIFY", 20)  # the reserve: 20 of its (millisecond) counts
    prob = _problem()
    tuners.run_method(prob, method, budget_s=3.0, seed=0, exact=EXACT)  # compiles
    # a budget that the start's count and the surrogate's first evaluation fit on a loaded machine
    res = tuners.run_method(prob, method, budget_s=20.0, seed=2, exact=EXACT)
    info = res.info
    assert info["start"]["exact_s"] > 0 and "screen" in info and "global" not in info
    scr = info["screen"]
    assert scr["gradient"] == (method == "recommended")
    assert scr["screened"] >= 2 and scr["verified"] >= 1
    c = res.counts
    assert c["exact_simulations"] == 1 + scr["verified"]  # the start and the verified designs
    # infeasible candidates are screened without a surrogate simulation
    assert c["surrogate_simulations"] == scr["screened"] - scr["screened_infeasible"] + c["gradient_evaluations"]
    if method == "recommended_no_gradient":
        assert c["gradient_evaluations"] == 0
    # reported: the best exact count, never below the start's
    assert res.chosen_by == "exact training count" and res.score == max(b for _, b in res.trace)
    assert res.score >= info["start"]["score"]


def test_screening_scores_an_infeasible_candidate_without_simulating_it():
    prob = _problem()
    thetas = np.array([[0.0, 0.0], [-3.0, 0.0], [0.5, -0.5]])  # the middle one exceeds the gain bound
    run = tuners._Run(prob, EXACT, tuners.Budget(600.0))
    scores = run.screen(thetas, 600.0)
    c = run.budget.counts
    assert c["surrogate_simulations"] == 2 and c["candidates"] == 3 and c["infeasible"] == 1
    fn = tuners._surrogate_score_fn(prob)
    for i in (0, 2):  # the feasible ones: the surrogate's own score
        assert scores[i] == tuners.surrogate_scores(prob, *fn(thetas[i]))[()] >= 0
    # the infeasible one: what its exact count scores, below every feasible one, with no simulation
    exact = tuners.exact_counts(prob, thetas[1:2], EXACT.grid, EXACT.criteria, EXACT.dt, early_retirement=False)
    assert not exact.feasible[0]
    np.testing.assert_allclose(scores[1], tuners.exact_scores(prob, exact)[0], rtol=1e-12)
    assert scores[1] < 0
    assert run.screened == {tuple(np.round(th, 12)): float(s) for th, s in zip(thetas, scores)}
    # a budget that ends before the next evaluation: None, and nothing more is simulated
    assert run.screen(thetas, run.budget.elapsed()) is None
    assert c["surrogate_simulations"] == 2


def test_surrogate_scores_put_infeasible_candidates_below_feasible_ones():
    s = tuners.surrogate_scores(_problem(), [20.0, 3.0, 25.0, np.nan], [[-0.1], [-0.5], [0.4], [0.0]],
                                [True, True, True, True])
    np.testing.assert_allclose(s, [20.0, 3.0, -1.4, -9.0])
    assert tuners.surrogate_scores(_problem(), [20.0], [[-1.0]], [False])[0] == -9.0


def test_compile_seconds_count_nested_and_concurrent_events_once(monkeypatch):
    monkeypatch.setattr(tuners, "_intervals", [(1.0, 3.0), (2.0, 2.5), (2.8, 4.0), (6.0, 7.0), (9.0, 12.0)])
    assert tuners.compile_seconds(0.0, 10.0) == pytest.approx(3.0 + 1.0 + 1.0)
    assert tuners.compile_seconds(2.0, 6.5) == pytest.approx(2.0 + 0.5)


def test_budget_rejects_a_bad_value():
    for bad in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match="^budget_s"):
            tuners.Budget(bad)
    with pytest.raises(ValueError, match="^method"):
        tuners.run_method(_problem(), "simplex", budget_s=1.0, seed=0, exact=EXACT)
    with pytest.raises(ValueError, match="^seed"):
        tuners.run_method(_problem(), "random", budget_s=1.0, seed=-1, exact=EXACT)


_CONFIG = """
name = "tiny_spong"
[model]
preset = "spong"
[controller]
kind = "lqr"
[[variable]]
path = "controller.R"
[[variable]]
path = "controller.Q[0]"
[constraint]
gain_norm_max = 300.8
[surrogate]
dt = 0.02
horizon_s = 1.0
chunk = 10
[optimizer]
iterations = 3
[grid]
q1_deg = [-20, 20, 10]
q2_deg = [-20, 20, 10]
[verify]
grids_deg = [10.0, 5.0]
span_deg = 20.0
[sim]
dt = 0.005
[criteria]
horizon_s = 2.0
"""


@pytest.mark.parametrize("flags, needle", [
    (["--method", "simplex"], "--method"),
    (["--method", "random", "--budget-s", "0"], "--budget-s"),
    (["--method", "random", "--budget-s", "nan"], "--budget-s"),
    (["--method", "random", "--budget-s", "-3"], "--budget-s"),
    (["--method", "random", "--budget-s", "abc"], "--budget-s"),
    (["--method", "random", "--seed", "-1"], "--seed"),
    (["--method", "random", "--seed", "1.5"], "--seed"),
    (["--budget-s", "10"], "--budget-s"),
    (["--seed", "2"], "--seed"),
])
def test_tune_method_flags_exit_2_with_one_line_and_write_nothing(tmp_path, capsys, flags, needle):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(_CONFIG)
    assert main(["tune", str(cfg), "--out", str(tmp_path / "out"), *flags]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], captured.err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tiny.toml"]


def test_tune_method_writes_its_result(tmp_path, capsys):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(_CONFIG)
    out = tmp_path / "out"
    assert main(["tune", str(cfg), "--out", str(out), "--method", "random", "--budget-s", "4", "--seed", "2"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["config.toml", "result.json", "trace.csv"]
    doc = json.loads((out / "result.json").read_text())
    assert doc["format"] == "jaxacrobot.tune_result" and doc["method"]["name"] == "random"
    assert doc["method"]["seed"] == 2 and doc["method"]["budget_s"] == 4.0
    assert set(doc["count"]) == {"10deg", "5deg"} and doc["total"] == {"10deg": 25, "5deg": 81}
    assert doc["feasible"] and doc["gain_norm"] <= 300.8 and doc["controller"]["kind"] == "state_feedback"
    assert "random" in capsys.readouterr().out


def test_ranking_fidelity_compares_the_surrogate_with_exact_counts(tmp_path):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(_CONFIG)
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    run = subprocess.run([sys.executable, "experiments/ranking_fidelity.py", "--config", str(cfg), "--candidates", "3",
                          "--out", str(tmp_path / "out")], cwd=ROOT, env=env, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr[-3000:]
    line = json.loads(run.stdout.strip().splitlines()[-1])
    doc = json.loads((tmp_path / "out" / "tiny_spong.json").read_text())
    assert line["designs"] == doc["designs"] == 4 and line["training_runs"] == 25
    exact, sur = np.asarray(doc["counts"]["exact"]), np.asarray(doc["counts"]["surrogate"])
    assert exact.shape == sur.shape == (4,) and np.all((exact >= 0) & (exact <= 25)) and np.all(sur >= 0)
    assert doc["max_abs_diff"] == int(np.max(np.abs(exact - sur))) and doc["exact_best"] == exact.max()
    assert doc["start"]["exact"] == exact[0] and -1.0 <= doc["spearman"] <= 1.0 or math.isnan(doc["spearman"])
    # the start's exact count, as the library counts it
    prob = _problem()
    res = tuners.exact_counts(prob, np.zeros((1, 2)), GRID, Criteria(horizon_s=2.0), 0.005)
    assert int(res.count[0]) == exact[0]


def test_benchmark_smoke_run_writes_the_summary(tmp_path):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(_CONFIG)
    summary = tmp_path / "summary.json"
    env = {**os.environ, "JAXACROBOT_BENCH_DIR": str(tmp_path / "bench"),
           "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    run = subprocess.run([sys.executable, "experiments/benchmarks/tuners.py", "--config", str(cfg), "--budget-s", "2",
                          "--seeds", "0,1", "--methods", "random,gradient", "--summary", str(summary)],
                         cwd=ROOT, env=env, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr[-3000:]
    line = json.loads(run.stdout.strip().splitlines()[-1])
    doc = json.loads(summary.read_text())
    assert doc["budget_s"] == 2.0 and list(doc["problems"]) == ["tiny_spong"]
    prob = doc["problems"]["tiny_spong"]
    assert prob["dims"] == 2 and prob["recommended"] == "recommended"
    assert list(prob["methods"]) == ["random", "gradient"] == list(line["methods"])
    for method, seeds in (("random", [0, 1]), ("gradient", [0])):
        m = prob["methods"][method]
        assert m["seeds"] == seeds
        for key in ("count_10deg", "count_5deg", "wall_s", "simulations"):
            assert len(m[key]) == len(seeds), (method, key)
    assert (tmp_path / "bench" / "tuners_tiny_spong.json").is_file()
    # another budget does not merge into the file
    sys.path.insert(0, str(ROOT / "experiments" / "benchmarks"))
    try:
        import tuners as bench
    finally:
        sys.path.pop(0)
    with pytest.raises(SystemExit, match="budget_s"):
        bench.merge_summary(summary, 120.0, "other", {})
    merged = bench.merge_summary(summary, 2.0, "another", {"dims": 1, "methods": {}})
    assert list(merged["problems"]) == ["another", "tiny_spong"]
    assert "| method |" in bench.table(doc)
