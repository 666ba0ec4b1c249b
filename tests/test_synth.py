"""H-infinity design from configs, ``jaxacrobot synth`` and model-error plants.

References: SLICOT SB10AD (``control.hinfsyn``) for gamma_opt; the linearized closed loop's
eigenvalues for the stability claims of docs/hinf.md; the LQR path for the config plumbing.
"""

import dataclasses
import json
import math

import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxacrobot import model
from jaxacrobot.cli import main
from jaxacrobot.control.controllers import LinearController, closed_loop
from jaxacrobot.control.designs import Hinf, design_hinf, hinf_controller, reduce_design
from jaxacrobot.control.hinf import hinf_norm, lower_lft
from jaxacrobot.control.weights import Weights
from jaxacrobot.drivers.roa import RoaSpec, run_roa, setup
from jaxacrobot.drivers.synth import SynthSpec
from jaxacrobot.model.equilibria import equilibrium
from jaxacrobot.model.plant import PlantSpec, make_plant
from jaxacrobot.spec import ConfigError, dump, load, to_toml

TINY = {
    "name": "tiny",
    "model": {"preset": "robot"},
    "controller": {"kind": "hinf"},
    "evaluate": {"set_points_deg": [45.0], "fidelities": ["lag"], "reduced_order": 8, "compare_lqr": [4],
                 "model_errors": [[1.2, 1.2]], "response_s": 0.5},
    "grid": {"q1_deg": [-20, 20, 20], "q2_deg": [0, 0, 10]},
    "criteria": {"horizon_s": 1.0},
}


def _toml(doc: dict) -> str:
    lines = []
    for k, v in doc.items():
        if not isinstance(v, dict):
            lines.append(f"{k} = {json.dumps(v)}")
    for k, v in doc.items():
        if isinstance(v, dict):
            lines.append(f"[{k}]")
            lines += [f"{kk} = {json.dumps(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def p():
    return model.robot()


@pytest.fixture(scope="module")
def design(p):
    return design_hinf(p, Hinf(order=8))


def _max_re(p, fidelity, K, q1_deg):
    x4, tau = equilibrium(p, math.radians(q1_deg))
    plant = make_plant(p, fidelity)
    x_eq = plant.lift(x4, tau)
    c = LinearController(*K, x4, tau)
    F = closed_loop(plant, c)
    xi = jnp.concatenate([x_eq, jnp.zeros(c.state_size)])
    assert float(jnp.max(jnp.abs(F(xi)))) < 1e-9  # the set point is an equilibrium of the loop
    return float(np.max(np.linalg.eigvals(np.asarray(jax.jacfwd(F)(xi))).real))


def test_design_matches_slicot_and_is_19_states(design):
    assert design.full[0].shape == (19, 19) and design.full[1].shape == (19, 4)
    assert design.reduced[0].shape == (8, 8)
    _, _, gam, _ = control.hinfsyn(control.ss(*design.plant), 4, 1)
    assert abs(design.gamma_opt / gam - 1) < 1e-4
    assert design.gamma == pytest.approx(1.01 * design.gamma_opt, rel=1e-12)
    # independent norm of the closed loop with the full controller
    norm, _ = hinf_norm(tuple(np.asarray(m) for m in lower_lft(design.plant, design.full, 4, 1)))
    assert norm <= design.gamma * (1 + 1e-6)
    # the reduction's bound holds on the controller itself (dense frequency sweep)
    w = np.logspace(-3, 4, 600)
    Kf = control.ss(*design.full)
    Kr = control.ss(*design.reduced)
    err = np.max(np.abs(Kf(1j * w) - Kr(1j * w)))
    assert err <= design.bound * (1 + 1e-9)


def test_design_stabilizes_lag_plant_over_the_range(p, design):
    """docs/hinf.md: the default weights (fh = 2 Hz) give a loop stable with the 10 Hz force
    loop at every set point of the range; fh = 5 Hz does not (the reason for the default)."""
    for q in (30.0, 45.0, 60.0):
        for K in (design.full, design.reduced):
            assert _max_re(p, "ideal", K, q) < -0.5
            assert _max_re(p, "lag", K, q) < -0.5
    fast = design_hinf(p, Hinf(weights=Weights(fh=5.0)))
    assert _max_re(p, "lag", fast.full, 45.0) > 0


def test_reduction_reuses_the_synthesis(p, design):
    full = design_hinf(p, Hinf())
    np.testing.assert_array_equal(full.full[0], design.full[0])
    again = reduce_design(full, 8)
    assert again.spec == Hinf(order=8) and again.gamma == design.gamma
    np.testing.assert_array_equal(again.reduced[0], design.reduced[0])


def test_hinf_config_builds_a_linear_controller(p, design):
    spec = load(RoaSpec, {"model": {"preset": "robot"}, "setpoint": {"q1_deg": 30.0},
                          "plant": {"fidelity": "lag"}, "controller": {"kind": "hinf", "order": 8}})
    s = setup(spec)
    c = s.controller
    assert isinstance(c, LinearController) and c.state_size == 8
    assert s.synthesis["gamma"] == design.gamma
    x4, tau = equilibrium(p, math.radians(30.0))
    np.testing.assert_allclose(np.asarray(c.x_eq), np.asarray(x4), atol=1e-14)
    assert float(c.u_eq) == pytest.approx(float(tau), abs=1e-12)
    c2 = hinf_controller(design, p, 30.0)
    np.testing.assert_array_equal(np.asarray(c2.A), np.asarray(c.A))
    # the resolved config round-trips through TOML
    import tomllib

    assert load(RoaSpec, tomllib.loads(to_toml(dump(spec)))) == spec


@pytest.mark.parametrize("patch, key", [
    ({"controller": {"kind": "hinf", "weights": {"fh": -1.0}}}, "controller.weights.fh"),
    ({"controller": {"kind": "hinf", "order": 19}}, "controller.order"),
    ({"controller": {"kind": "hinf", "q1_range_deg": [60, 30]}}, "controller.q1_range_deg"),
    ({"controller": {"kind": "hinf", "points": 1}}, "controller.points"),
    ({"controller": {"kind": "hinf", "gain": 1.0}}, "controller.gain"),
    ({"plant": {"fidelity": "lag", "mass_scale": 0.0}}, "plant.mass_scale"),
    ({"model": {"preset": "spong"}, "setpoint": {}}, "controller.kind"),
])
def test_hinf_config_errors_name_the_key(patch, key):
    doc = {"model": {"preset": "robot"}, "setpoint": {"q1_deg": 45.0}, "controller": {"kind": "hinf"}}
    doc.update(patch)
    with pytest.raises(ConfigError, match=f"^{key}"):
        load(RoaSpec, doc)


_LQR4 = {"kind": "lqr", "Q": [0.848, 0.307, 0.511, 0.0], "R": 0.1}


def test_model_error_scales_the_simulated_plant(p):
    q = PlantSpec("lag", 1.2, 0.8).perturb(p)
    assert (q.m1, q.m2, q.I1, q.I2) == pytest.approx((1.2 * p.m1, 1.2 * p.m2, 0.8 * p.I1, 0.8 * p.I2))
    assert (q.l1, q.lc2, q.r) == (p.l1, p.lc2, p.r)
    assert PlantSpec("lag").perturb(p) is p
    base = {"model": {"preset": "robot"}, "setpoint": {"q1_deg": 45.0}, "controller": _LQR4,
            "grid": {"q1_deg": [0, 0, 10], "q2_deg": [-40, 40, 40]}, "criteria": {"horizon_s": 0.5}}
    nominal = run_roa(load(RoaSpec, base))
    heavy = run_roa(load(RoaSpec, {**base, "plant": {"mass_scale": 1.5, "inertia_scale": 1.5}}))
    assert heavy["plant"]["mass_scale"] == 1.5
    assert heavy["controller"]["K"] == nominal["controller"]["K"]  # designed on the model
    assert heavy["certificate"] is None  # the set point is no equilibrium of the wrong plant
    assert nominal["certificate"] is not None
    assert nominal["closed_loop_equilibrium"]["q1_offset_deg"] == pytest.approx(0.0, abs=1e-9)


def test_rest_reference_counts_where_the_loop_balances():
    """+20 % mass: the 4-state LQR at 45 deg rests 5.2 deg below the set point (no integral
    action), outside the 5 deg tolerance, so the paper's criterion counts nothing; measured
    against the rest point the same runs converge."""
    doc = {"model": {"preset": "robot"}, "setpoint": {"q1_deg": 45.0},
           "plant": {"fidelity": "lag", "mass_scale": 1.2, "inertia_scale": 1.2},
           "controller": _LQR4, "grid": {"q1_deg": [-10, 10, 10], "q2_deg": [0, 0, 10]},
           "criteria": {"horizon_s": 8.0}}
    at_set_point = run_roa(load(RoaSpec, doc))
    at_rest = run_roa(load(RoaSpec, {**doc, "criteria": {"horizon_s": 8.0, "reference": "rest"}}))
    eq = at_set_point["closed_loop_equilibrium"]
    assert eq["found"] and eq["max_real_eig"] < 0 and -5.5 < eq["q1_offset_deg"] < -5.0
    assert at_set_point["count"] == 0 and at_set_point["criteria"]["reference_used"] == "set_point"
    assert at_rest["count"] == 3 and at_rest["criteria"]["reference_used"] == "rest"
    assert at_rest["certificate"] is not None  # certified at the rest point
    with pytest.raises(ConfigError, match="^criteria.reference"):
        load(RoaSpec, {**doc, "criteria": {"reference": "origin"}})


def test_synth_config_errors():
    with pytest.raises(ConfigError, match="^evaluate.fidelities"):
        load(SynthSpec, {**TINY, "evaluate": {"fidelities": ["hydraulic"]}})
    with pytest.raises(ConfigError, match="^evaluate.model_errors"):
        load(SynthSpec, {**TINY, "evaluate": {"model_errors": [[1.2]]}})
    with pytest.raises(ConfigError, match="^setpoint"):
        load(SynthSpec, {**TINY, "setpoint": {"q1_deg": 45.0}})
    with pytest.raises(ConfigError, match="^controller.kind"):
        load(SynthSpec, {**TINY, "controller": {"kind": "lqr"}})
    with pytest.raises(ConfigError, match="^controller.order"):
        load(SynthSpec, {**TINY, "controller": {"kind": "hinf", "order": 8}})
    with pytest.raises(ConfigError, match="^evaluate.speed"):
        load(SynthSpec, {**TINY, "evaluate": {"speed": 1}})


def test_synth_cli_writes_controller_maps_and_plots(tmp_path, design, capsys):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(_toml(TINY))
    out = tmp_path / "out"
    assert main(["synth", str(cfg), "--out", str(out)]) == 0
    doc = json.loads((out / "controller.json").read_text())
    assert doc["format"] == "jaxacrobot.hinf_controller" and doc["version"] == 2
    np.testing.assert_allclose(np.array(doc["controller"]["A"]), design.full[0], rtol=1e-12, atol=1e-12)
    assert doc["controller"]["kind"] == "linear"
    assert doc["reduced"]["order"] == 8 and doc["gamma"] == pytest.approx(design.gamma, rel=1e-12)
    assert doc["design"]["weights"]["fh"] == 2.0 and len(doc["generalized_plant"]["A"]) == 19
    assert doc["set_points"][0]["q1_deg"] == 45.0
    summary = json.loads((out / "summary.json").read_text())
    cases = {r["case"] for r in summary["maps"]}
    errs = {"q45_lag_hinf_m1.2_i1.2", "q45_lag_hinf_r8_m1.2_i1.2", "q45_lag_lqr4_m1.2_i1.2"}
    assert cases == {"q45_lag_hinf", "q45_lag_hinf_r8", "q45_lag_lqr4"} | errs | {c + "_rest" for c in errs}
    for r in summary["maps"]:
        m = json.loads((out / "maps" / r["case"] / "roa.json").read_text())
        assert m["count"] == r["count"] and m["total"] == 3
    for f in ("bode_weights.png", "bode_closed_loop.png", "counts.png", "responses.png", "summary.md"):
        assert (out / f).stat().st_size > 0
    assert "synth tiny: gamma" in capsys.readouterr().out
    # the synth result exports to a runtime artifact: the reduced controller at its set point
    from jaxacrobot.runtime import load_artifact

    art = tmp_path / "hinf_r8.json"
    assert main(["export", str(out), "--out", str(art), "--reduced"]) == 0
    a = load_artifact(art)
    np.testing.assert_allclose(np.asarray(a.controller.A), design.reduced[0], rtol=1e-12, atol=1e-12)
    assert a.actuator.mode == "pneumatic"
    x4, tau = equilibrium(model.robot(), math.radians(45.0))
    np.testing.assert_allclose(np.asarray(a.set_point.x_eq), np.asarray(x4), atol=1e-12)
    assert main(["export", str(out / "controller.json"), "--out", str(tmp_path / "x.json"), "--set-point", "75"]) == 2
    assert "outside the design range" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()


def test_synth_cli_bad_config_exits_2_and_writes_nothing(tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(_toml({**TINY, "evaluate": {"set_points_deg": [95.0]}}))
    out = tmp_path / "out"
    assert main(["synth", str(cfg), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "evaluate.set_points_deg" in err[0]
    assert not out.exists()


def test_hinf_export_artifact(tmp_path, p):
    """An H-infinity config exports a runtime artifact with the controller's matrices."""
    from jaxacrobot.drivers.export import export_from_spec

    spec = load(RoaSpec, {"model": {"preset": "robot"}, "setpoint": {"q1_deg": 45.0},
                          "plant": {"fidelity": "pneumatic"}, "controller": {"kind": "hinf", "order": 8}})
    doc = export_from_spec(spec, dt=0.001)
    assert doc["controller"]["kind"] == "linear" and len(doc["controller"]["A"]) == 8
    assert spec.controller.order == 8


def test_shipped_configs_parse():
    from pathlib import Path

    from jaxacrobot.spec import load_toml

    cfg = load_toml(SynthSpec, Path(__file__).parents[1] / "experiments/configs/hinf_robot.toml")
    assert cfg.controller.weights.fh == 2.0 and cfg.evaluate.reduced_order == 8
    assert cfg.evaluate.set_points_deg == (30.0, 45.0, 60.0)
    for q in (30, 45, 60):
        c = load_toml(RoaSpec, Path(__file__).parents[1] / f"experiments/configs/robot_q{q}_lqr5_pneumatic.toml")
        assert (c.controller.states, c.plant.fidelity) == (5, "pneumatic")


def test_export_from_a_tune_result(tmp_path, capsys):
    """The committed tune_hinf_cutoffs result exports its 19-state controller."""
    from pathlib import Path

    from jaxacrobot.runtime import load_artifact

    src = Path(__file__).parents[1] / "experiments/results/tune_hinf_cutoffs/result.json"
    doc = json.loads(src.read_text())
    art = tmp_path / "tuned.json"
    assert main(["export", str(src), "--out", str(art), "--mode", "torque"]) == 0
    a = load_artifact(art)
    np.testing.assert_allclose(np.asarray(a.controller.A), np.array(doc["controller"]["A"]), rtol=1e-12)
    assert a.actuator.mode == "torque"
    assert main(["export", str(src), "--out", str(tmp_path / "y.json"), "--reduced"]) == 2
    assert "--reduced" in capsys.readouterr().err
    old = tmp_path / "old.json"
    old.write_text(json.dumps({k: v for k, v in doc.items() if k not in ("format", "version")}))
    assert main(["export", str(old), "--out", str(tmp_path / "o.json")]) == 2
    assert "a tune result of version 1" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text("{\"a\": 1}")
    assert main(["export", str(bad), "--out", str(tmp_path / "z.json")]) == 2
    assert "source: not a jaxacrobot" in capsys.readouterr().err
