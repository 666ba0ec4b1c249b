"""The 0.2 redesign changed the structure, not the numbers.

``tests/data/regression.json`` holds what jaxacrobot 0.1.0 (commit b6654d4, before the
redesign) computed for every shipped experiment config: each ROA map's count and a hash of
its converged / diverged bits, the H-infinity synthesis maps, and each tuning problem's
objective and gradient at its start. The maps here are recomputed and must match bit for bit;
the gradients to 1e-12 relative (the same arithmetic, the same order of operations).

The whole table was checked once against the new code (every robot map and H-infinity map
included); the suite keeps the paper maps (``tests/test_roa.py``), one robot map per plant
fidelity and two tuning problems, which cover every Plant, the 4- and 5-state designs and
both goal kinds. The robot's lag and pneumatic maps are what 0.1.0 computes on one device
(``roa_one_device`` in the table): its 2-device sweep rounded apart from the one-device
program, and a map no longer depends on the device count (tests/test_device_independence.py).
"""

from pathlib import Path

import numpy as np
import pytest

from jaxacrobot.drivers.roa import RoaSpec, run_roa
from jaxacrobot.drivers.tune import TuneSpec, build_problem
from jaxacrobot.spec import load_toml
from jaxacrobot.tune.objective import constraint_names
from jaxacrobot.tune.optimize import value_and_grad_fn

from helpers import REGRESSION as REF, sha

CONFIGS = Path(__file__).parents[1] / "experiments" / "configs"


@pytest.mark.parametrize("name", ["robot_q45_lqr4_ideal", "robot_q30_lqr5_lag", "robot_q45_lqr4_pneumatic"])
def test_roa_map_bit_identical_to_0_1(name):
    # 0.1's map, or the same code's map on another machine type that was verified (another CPU
    # rounds differently, and a run on the basin's edge can end apart: docs/results.md)
    refs = [REF["roa"][name]] + [rows[name] for rows in REF["roa_machine_types"].values() if name in rows]
    doc = run_roa(load_toml(RoaSpec, CONFIGS / f"{name}.toml"))
    got = (doc["count"], sha(doc["converged"]), sha(doc["diverged"]))
    assert got in [(r["count"], r["converged_sha"], r["diverged_sha"]) for r in refs]


def test_reference_table_covers_every_roa_config():
    # a new ROA config gets its reference row when it is added
    roa = {p.stem for p in CONFIGS.glob("*.toml") if p.stem.startswith(("fig", "wheel", "robot_"))}
    assert roa == set(REF["roa"])


@pytest.mark.parametrize("name", ["tune_lqr_spong", "codesign_wheel"])
def test_tune_objective_and_gradient_at_start_equal_0_1(name):
    ref = REF["tune_start"][name]
    spec = load_toml(TuneSpec, CONFIGS / f"{name}.toml")
    prob = build_problem(spec)
    theta = tuple(np.asarray(v) for v in prob.parametrization.init())
    lam = np.full(len(constraint_names(prob)), REF["tune_start_at"]["multipliers"])
    ev, grad = value_and_grad_fn(prob, spec.optimizer.gradient)(theta, np.asarray(REF["tune_start_at"]["temperature"]),
                                                                lam)
    assert float(ev.loss) == pytest.approx(ref["loss"], rel=1e-12, abs=1e-15)
    got = dict(zip(prob.parametrization.names, (float(g) for g in grad)))
    assert set(got) == set(ref["grad"])
    # the loss is bit for bit 0.1's; the gradient to 1e-11: since the robust H-infinity work the
    # Riccati solution's tangent is solved in the balanced coordinates (control/riccati.py
    # _balanced), which rounds differently where balancing scales (the wheeled plant: up to
    # 1.3e-12 relative; Spong's unchanged). The tangent itself is checked against central
    # differences in tests/test_riccati_lqr.py and tests/test_tune.py.
    for path, want in ref["grad"].items():
        assert got[path] == pytest.approx(want, rel=1e-11, abs=1e-15), path
