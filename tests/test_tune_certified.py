"""Tuning toward the certified inner estimate (goal.kind = "certified", jaxacrobot.tune.certified).

References: the band surrogate's P and level against the certificate's own (the Taylor-model
proof's step Jacobian, scipy's discrete Lyapunov solver, the band test of the proof); its box
share against roa.volume.certified_set's randomized-QMC share of the same ellipsoid (where the
ellipsoid leaves the box); its gradient against central finite differences; the exact scores
against roa.certify and roa.volume.certified_set applied directly to the LQR of
python-control's ``lqr`` (an independent synthesis).
"""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from jaxacrobot.roa import proof
from jaxacrobot.roa.certificate import _band_level, certify
from jaxacrobot.roa.volume import VolumeBox, box_bounds, certified_set
from jaxacrobot.spec import ConfigError, FieldError, load_toml

from helpers import spong_certified

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "experiments" / "configs" / "tune_certified_spong.toml"
NAMES = ("q1", "q2", "q1dot", "q2dot")
DT = 0.0005


def _spec(*overrides):
    from jaxacrobot.drivers.tune import TuneSpec

    return load_toml(TuneSpec, CONFIG, overrides)


def _problem(*overrides):
    from jaxacrobot.drivers.tune import build_problem

    return build_problem(_spec(*overrides))


def test_band_surrogate_is_the_certificates_ellipsoid():
    """P, c_band of the pure-JAX construction equal the certificate's (its Taylor model's step
    Jacobian, scipy's Lyapunov solve, the proof's band test); inside the box the share is the
    ellipsoid's volume over the box's."""
    import jax.numpy as jnp

    from jaxacrobot.tune.certified import _ball, band_surrogate

    plant, c, x_eq, cert = spong_certified(DT)
    box = VolumeBox(q1_deg=(-30.0, 30.0), q2_deg=(-60.0, 60.0), q1dot_rad_s=(-2.0, 2.0), q2dot_rad_s=(-2.0, 2.0))
    idx, lo, hi = box_bounds(box, NAMES)
    log_share, c_band, P = band_surrogate(plant, c, jnp.asarray(x_eq), idx, lo, hi, dt=DT, tolerance_deg=5.0,
                                          ball=_ball(4))
    np.testing.assert_allclose(np.asarray(P), cert.P, rtol=1e-7)
    frame = proof.ellipsoid_frame(cert.P)
    np.testing.assert_allclose(float(c_band), _band_level(frame, cert.xi_eq, math.pi / 2, math.radians(5.0)),
                               rtol=1e-6)
    assert cert.proven_level <= float(c_band) * (1 + 1e-9)  # the proof accepts at most the band's level
    # the band ellipsoid at c_band lies inside this box: its share is exact
    at_band = cert._replace(proven_level=float(c_band))
    exact = certified_set(at_band, x_eq, box, NAMES)
    assert exact.exact
    np.testing.assert_allclose(math.exp(float(log_share)), exact.fraction, rtol=1e-6)


def test_band_surrogate_share_where_the_set_leaves_the_box():
    """A box narrower than the ellipsoid: the surrogate's sigmoid share over 512 ball points
    against certified_set's randomized QMC (2^16 points) of the same ellipsoid (within 5 %)."""
    import jax.numpy as jnp

    from jaxacrobot.tune.certified import _ball, band_surrogate

    plant, c, x_eq, cert = spong_certified(DT)
    full = VolumeBox(q1_deg=(-30.0, 30.0), q2_deg=(-60.0, 60.0), q1dot_rad_s=(-2.0, 2.0), q2dot_rad_s=(-2.0, 2.0))
    _, c_band, _ = band_surrogate(plant, c, jnp.asarray(x_eq), *box_bounds(full, NAMES), dt=DT, tolerance_deg=5.0,
                                  ball=_ball(4))
    at_band = cert._replace(proven_level=float(c_band))
    half = np.sqrt(float(c_band) * np.diag(np.linalg.inv(cert.P)))  # the ellipsoid's half-widths
    # the box cut through the ellipsoid in q1 and q2dot (to 60 % and 40 % of its half-widths),
    # just wide enough in q2 and q1dot
    deg = lambda h: (-math.degrees(h), math.degrees(h))
    narrow = VolumeBox(q1_deg=deg(0.6 * half[0]), q2_deg=deg(1.01 * half[1]), q1dot_rad_s=(-1.01 * half[2],
                       1.01 * half[2]), q2dot_rad_s=(-0.4 * half[3], 0.4 * half[3]))
    idx, lo, hi = box_bounds(narrow, NAMES)
    log_cut, _, _ = band_surrogate(plant, c, jnp.asarray(x_eq), idx, lo, hi, dt=DT, tolerance_deg=5.0, ball=_ball(4))
    ref = certified_set(at_band, x_eq, narrow, NAMES, samples=1 << 18)
    assert not ref.exact and ref.fraction > 0
    # plain Monte Carlo in the ellipsoid: iid uniform points of the ball, the hard box test
    rng = np.random.default_rng(1)
    u = rng.standard_normal((1 << 18, 4))
    u *= rng.uniform(size=(len(u), 1)) ** 0.25 / np.linalg.norm(u, axis=1, keepdims=True)
    L = np.linalg.cholesky(cert.P)
    y = math.sqrt(float(c_band)) * np.linalg.solve(L.T, u.T).T
    kept = np.mean(np.all((y >= lo) & (y <= hi), axis=1))
    assert 0.2 < kept < 0.8
    vol = math.pi ** 2 / 2 * float(c_band) ** 2 / math.sqrt(np.linalg.det(cert.P))
    mc = kept * vol / np.prod(hi - lo)
    assert ref.ci95[0] <= mc <= ref.ci95[1], (mc, ref.ci95)
    np.testing.assert_allclose(math.exp(float(log_cut)), mc, rtol=0.05)


def test_surrogate_gradient_matches_finite_differences():
    import jax.numpy as jnp

    from jaxacrobot.tune.certified import surrogate_fn

    problem = _problem()
    fns = surrogate_fn(problem, DT, 5.0)
    th = np.asarray(problem.parametrization.init(), dtype=np.float64) + np.array([0.3, -0.2, 0.1, 0.4, -0.3])
    (loss, (log_share, g, ok)), grad = fns.loss_grad(jnp.asarray(th))
    assert bool(ok) and np.isfinite(float(loss))
    value = lambda t: float(fns.value(jnp.asarray(t))[0])
    assert value(th) == pytest.approx(float(log_share), rel=1e-12)
    h = 1e-3  # the value carries ~1e-9 of solver noise (the Riccati iteration): smaller steps amplify it
    fd = np.array([(value(th + h * e) - value(th - h * e)) / (2 * h) for e in np.eye(len(th))])
    # below the gain bound the penalty is 0: the loss's gradient is -d log share
    assert float(np.max(g)) < 0
    np.testing.assert_allclose(-np.asarray(grad), fd, rtol=1e-4, atol=1e-6)


def test_exact_scores_are_the_certificates_of_independent_lqrs():
    """certified_scores of two candidates against roa.certify + roa.volume.certified_set of the
    LQR python-control synthesizes from the same weights; an over-gain candidate is flagged."""
    import control

    from jaxacrobot import model
    from jaxacrobot.control import StateFeedback
    from jaxacrobot.control.linearize import linearize
    from jaxacrobot.tune.certified import BRACKET, MAX_PROOFS, certified_scores
    from jaxacrobot.tune.tuners import exact_scores

    problem = _problem()
    par = problem.parametrization
    th0 = np.asarray(par.init(), dtype=np.float64)
    thetas = np.stack([th0, th0 + np.array([0.5, -0.5, 0.2, 0.1, 0.3]), th0 + np.array([-6.0, 6.0, 0, 0, 0])])
    res = certified_scores(problem, thetas, DT, 5.0)
    assert list(res.feasible) == [True, True, False] and res.gain_norm[2] > 300.8
    assert np.isnan(res.fraction[2])
    scores = exact_scores(problem, res)
    assert scores[2] < 0 <= min(scores[:2]) and np.allclose(scores[:2], res.fraction[:2])
    plant = model.TorquePlant(model.spong())
    x_eq, u_eq = plant.set_point()
    A, B = (np.asarray(m) for m in linearize(plant, x_eq, u_eq))
    box = _spec().volume.box
    for i in range(2):
        v = dict(zip(par.names, (float(x) for x in par.values(tuple(thetas[i])))))
        Q = np.diag([v["controller.Q[0]"], v["controller.Q[1]"], v["controller.Q[2]"], v["controller.Q[3]"]])
        K, _, _ = control.lqr(A, B, Q, np.array([[v["controller.R"]]]))
        sf = StateFeedback(np.asarray(K).ravel(), x_eq, u_eq)
        cert = certify(plant, sf, x_eq, dt=DT, tolerance_deg=5.0, bracket=BRACKET, max_proofs=MAX_PROOFS)
        ref = certified_set(cert, np.asarray(x_eq), box, NAMES)
        assert ref.exact and res.exact[i]
        np.testing.assert_allclose(res.fraction[i], ref.fraction, rtol=1e-6)
        np.testing.assert_allclose(res.level[i], cert.proven_level, rtol=1e-6)


def test_certify_bracket_argument():
    plant, c, x_eq, _ = spong_certified(DT)
    with pytest.raises(ValueError, match="bracket"):
        certify(plant, c, x_eq, dt=DT, tolerance_deg=5.0, bracket=1.0)
    fine = certify(plant, c, x_eq, dt=DT, tolerance_deg=5.0, bracket=1.02, max_proofs=16, directions=0)
    assert fine.proof.holds and fine.proven_level <= _band_level(proof.ellipsoid_frame(fine.P), fine.xi_eq,
                                                                 math.pi / 2, math.radians(5.0))


def test_methods_score_what_they_report():
    """A random-search run and the recommended tuner: the reported score is the certified share
    of the reported design (certified_scores again), within the budget's accounting."""
    from jaxacrobot.drivers.tune import exact_setting
    from jaxacrobot.tune.certified import certified_scores
    from jaxacrobot.tune.tuners import run_method

    spec = _spec()
    problem = _problem()
    for method in ("random", "recommended"):
        res = run_method(problem, method, budget_s=12.0, seed=0, exact=exact_setting(spec), optimizer=spec.optimizer)
        assert res.theta is not None and res.chosen_by == "exact certified share"
        again = certified_scores(problem, np.asarray(res.theta)[None], DT, 5.0)
        assert again.feasible[0] and again.fraction[0] == pytest.approx(res.score, rel=1e-12)
        assert res.counts["certificates"] >= 1 and res.counts["exact_simulations"] == 0
    assert res.info["surrogate"]["gradient"] and res.info["surrogate"]["iterations"] >= 1
    grad = run_method(problem, "gradient", budget_s=12.0, seed=0, exact=exact_setting(spec),
                      optimizer=spec.optimizer)
    assert grad.chosen_by == "surrogate band share" and grad.counts["certificates"] == 0


@pytest.mark.parametrize("override, key", [("goal.kind=\"count\"", "goal.kind"),
                                           ("volume.tau2_Nm=[-1, 1]", "volume.tau2_Nm"),
                                           ("goal.variable=\"model.r\"", "goal.variable")])
def test_certified_goal_config_errors(override, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        _spec(override)


def test_problem_needs_a_box():
    import dataclasses

    problem = _problem()
    with pytest.raises(FieldError, match="volume"):
        dataclasses.replace(problem, box=None)


def test_cli_full_run_refused_and_method_run(tmp_path):
    full = subprocess.run([sys.executable, "-m", "jaxacrobot", "tune", str(CONFIG), "--out", str(tmp_path / "full")],
                          capture_output=True, text=True, timeout=300)
    assert full.returncode == 2 and "goal.kind" in full.stderr and len(full.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "full").exists()
    run = subprocess.run([sys.executable, "-m", "jaxacrobot", "tune", str(CONFIG), "--out", str(tmp_path / "m"),
                          "--method", "cmaes", "--budget-s", "8"], capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    doc = json.loads((tmp_path / "m" / "result.json").read_text())
    assert doc["goal"]["kind"] == "certified" and doc["method"]["certificates"] >= 1
    for name in ("start", "reported"):
        e = doc["certified"][name]
        assert e["feasible"] and 0 < e["fraction"] <= e["band_bound"] * (1 + 1e-9)
    assert doc["method"]["selection_score"] == pytest.approx(doc["certified"]["reported"]["fraction"], rel=1e-9)
    assert "certified share" in run.stdout


def test_robot_lag_loop_surrogate_against_the_certificate(tmp_path):
    """The 5-state torque-lag robot at 45 deg (volume_robot's box, whose tau2 side cuts the set):
    the surrogate's P is the certificate's, and its share of the box is certified_set's (5 %)."""
    import jax.numpy as jnp

    from jaxacrobot.drivers.tune import TuneSpec, build_problem
    from jaxacrobot.model.plant import make_plant
    from jaxacrobot.roa.population import tree_slice
    from jaxacrobot.tune.certified import _ball, band_surrogate, certificate_of, certified_scores
    from jaxacrobot.tune.verify import feasible_batch

    cfg = tmp_path / "robot.toml"
    cfg.write_text('[model]\npreset = "robot"\n[setpoint]\nq1_deg = 45.0\n[plant]\nfidelity = "lag"\n'
                   '[controller]\nkind = "lqr"\nQ = [15.0, 15.0, 1.0, 1.0, 1.0]\nR = 0.1\n'
                   '[[variable]]\npath = "controller.R"\nscale = "log"\n[goal]\nkind = "certified"\n'
                   '[volume]\ntraining_samples = 16\nq1_deg = [-60.0, 60.0]\nq2_deg = [-90.0, 90.0]\n'
                   'q1dot_rad_s = [-2.0, 2.0]\nq2dot_rad_s = [-2.0, 2.0]\ntau2_Nm = [-1.0, 1.0]\n')
    spec = load_toml(TuneSpec, cfg)
    problem = build_problem(spec)
    th = np.asarray(problem.parametrization.init(), dtype=np.float64)[None]
    rb, feasible = feasible_batch(problem, th)
    assert feasible[0]
    names = make_plant(problem.parametrization.candidate.model, "lag").state_names
    idx, lo, hi = box_bounds(problem.box, names)
    plant, ctrl = tree_slice(rb.plants, 0), tree_slice(rb.controllers, 0)
    log_share, c_band, P = band_surrogate(plant, ctrl, jnp.asarray(rb.x_eq[0]), idx, lo, hi, dt=DT,
                                          tolerance_deg=5.0, ball=_ball(len(idx)))
    cert = certificate_of(plant, ctrl, rb.x_eq[0], dt=DT, tolerance_deg=5.0)
    np.testing.assert_allclose(np.asarray(P), cert.P, rtol=1e-7)
    assert cert.proven_level <= float(c_band) * (1 + 1e-9)
    ref = certified_set(cert._replace(proven_level=float(c_band)), rb.x_eq[0], problem.box, names)
    assert not ref.exact  # the box cuts the set (tau2)
    np.testing.assert_allclose(math.exp(float(log_share)), ref.fraction, rtol=0.05)
    # the tuners' score is the volume run's share of the proven set
    sc = certified_scores(problem, th, DT, 5.0)
    own = certified_set(cert, rb.x_eq[0], problem.box, names)
    assert sc.fraction[0] == pytest.approx(own.fraction, rel=1e-12) and sc.level[0] == cert.proven_level
