"""Early retirement changes no outcome: on every configuration class that ships, a map with the
proven certificate equals, cell for cell, the same map run to the full horizon
(``[sim] early_retirement = false``). The paper maps are checked on their whole grids in
tests/test_roa.py; here the robot maps (every plant fidelity, 4- and 5-state LQRs), the
H-infinity maps (full and reduced, nominal and with model errors, both criteria) and every
tuned design of experiments/results/, on coarse grids over the part of the state space where
runs both converge and tumble, at the paper's criteria (20 s, 5 deg, 720 deg).

Two classes have no certificate, so nothing retires early and the check is that this is so:
the pneumatic plant (its chambers' conserved air mass is a neutral mode) and a model-error map
measured against the set point (the loop rests elsewhere)."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from jaxacrobot.control.controllers import from_dict
from jaxacrobot.control.designs import design_hinf, hinf_controller, reduce_design
from jaxacrobot.drivers.roa import RoaSpec, run_roa
from jaxacrobot.drivers.synth import SynthSpec, case_specs
from jaxacrobot.drivers.tune import TuneSpec
from jaxacrobot.model.params import AcrobotParams
from jaxacrobot.model.plant import make_plant
from jaxacrobot.model.presets import PRESETS
from jaxacrobot.roa.grid import GridSpec
from jaxacrobot.roa.sweep import SimOptions
from jaxacrobot.spec import load, load_toml
from jaxacrobot.tune.verify import exact_count

ROOT = Path(__file__).parents[1]
CONFIGS = ROOT / "experiments" / "configs"
ROBOT_GRID = GridSpec((-90.0, 90.0, 30.0), (-90.0, 90.0, 30.0))
NO_CHECK = {"fragility_rad": 0.0}


def _both(spec: RoaSpec, controller=None, synthesis=None):
    on = dataclasses.replace(spec, sim=dataclasses.replace(spec.sim, early_retirement=True, **NO_CHECK))
    off = dataclasses.replace(spec, sim=dataclasses.replace(spec.sim, early_retirement=False, **NO_CHECK))
    return (run_roa(on, controller=controller, synthesis=synthesis),
            run_roa(off, controller=controller, synthesis=synthesis))


def _assert_same(early, full):
    assert full["certified_early"] == 0
    assert early["converged"] == full["converged"]
    assert early["diverged"] == full["diverged"]


@pytest.mark.parametrize("name", ["robot_q45_lqr4_ideal", "robot_q30_lqr4_lag", "robot_q60_lqr5_lag",
                                  "robot_q30_lqr5_pneumatic"])
def test_robot_maps(name):
    spec = dataclasses.replace(load_toml(RoaSpec, CONFIGS / f"{name}.toml"), grid=ROBOT_GRID)
    early, full = _both(spec)
    _assert_same(early, full)
    assert 0 < early["count"] < early["total"]
    if spec.plant.fidelity == "pneumatic":
        # the chambers' conserved air mass is a neutral mode: no sublevel set is proven to
        # shrink, so nothing retires early (docs/certificate.md) and the two runs are one
        assert early["certificate"] is None and early["certified_early"] == 0
    else:
        assert early["certified_early"] > 0


@pytest.fixture(scope="module")
def hinf_cases():
    spec = load_toml(SynthSpec, CONFIGS / "hinf_robot.toml")
    spec = dataclasses.replace(spec, grid=ROBOT_GRID)
    design = design_hinf(spec.model, spec.controller)
    syntheses = {"hinf": design, "hinf_r8": reduce_design(design, spec.evaluate.reduced_order)}
    return spec, syntheses, {info["case"]: rs for info, rs in case_specs(spec)}


@pytest.mark.parametrize("case", ["q45_lag_hinf", "q45_lag_hinf_r8", "q60_lag_hinf_m1.2_i1.2",
                                  "q45_lag_hinf_m1.2_i1.2_rest", "q30_lag_hinf_r8_m0.8_i1.2_rest"])
def test_hinf_maps(hinf_cases, case):
    spec, syntheses, cases = hinf_cases
    rs = cases[case]
    d = syntheses["hinf_r8" if "_r8" in case else "hinf"]
    ctrl = hinf_controller(d, spec.model, rs.setpoint.q1_deg)
    early, full = _both(rs, controller=ctrl, synthesis={"gamma": d.gamma})
    _assert_same(early, full)
    assert 0 < early["count"] < early["total"]
    if "_m" in case and not case.endswith("_rest"):
        # with a model error the loop does not rest at the set point: no certificate there,
        # nothing retires early (measured against the rest point, the certificate is at the rest point)
        assert early["certificate"] is None and early["certified_early"] == 0
    else:
        assert early["certified_early"] > 0
    if case.endswith("_rest"):
        assert early["criteria"]["reference_used"] == "rest"


@pytest.mark.parametrize("name,grid", [
    ("tune_lqr_spong", GridSpec((-40.0, 40.0, 10.0), (-80.0, 80.0, 20.0))),
    ("tune_lqr_wheel", GridSpec((-60.0, 60.0, 15.0), (-120.0, 120.0, 30.0))),
    ("codesign_wheel", GridSpec((-180.0, 180.0, 45.0), (-180.0, 180.0, 45.0))),
    ("tune_hinf_cutoffs", ROBOT_GRID),
])
def test_tuned_designs(name, grid):
    spec = load_toml(TuneSpec, CONFIGS / f"{name}.toml")
    result = json.loads((ROOT / "experiments" / "results" / name / "result.json").read_text())
    design = result[result["reported_design"]] if result["reported_design"] in result else result["tuned"]
    p = load(AcrobotParams, design["model"], "model", presets=PRESETS)
    ctrl = from_dict(design["controller"])
    plant = spec.constraint.plant(make_plant(p, spec.plant.fidelity), smooth=False)
    x_eq = np.asarray(make_plant(p, spec.plant.fidelity).set_point(spec.q1)[0])
    sim = SimOptions()
    early = exact_count(plant, ctrl, x_eq, grid, spec.criteria, sim.dt, early_retirement=True)
    full = exact_count(plant, ctrl, x_eq, grid, spec.criteria, sim.dt, early_retirement=False)
    assert full["certified_early"] == 0 and early["certified_early"] > 0
    np.testing.assert_array_equal(early["converged"], full["converged"])
    assert 0 < early["count"] < early["total"]
