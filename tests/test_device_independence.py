"""A map does not depend on the device count: the robot's H-infinity class (reduced controller,
torque-lag plant, 10 % mass error, rest-point criterion), the pneumatic class and a population
of designs on the lag plant give the same map, bit for bit, on 1, 2 and 3 devices, and every
lane of the sweep's lock-step batch computes the same trajectory (the paper's class:
tests/test_roa.py).

Sweeps on several devices used to be one ``shard_map`` program, which XLA compiles through its
SPMD partitioner: its clean-up (CSE) runs before the algebraic simplifier, whose
``a / sqrt(b) -> a * rsqrt(b)`` applies only to a ``sqrt`` of one use, so the lag plant's
moment arm rounded apart from the one-device program's. On the 15-degree grid at 2 s the
H-infinity map then differed in the divergence of 50 of 169 cells, and at 20 s in the count
(95 against 94 of 169, under the CLI). Now every device runs the one-device program on its own queue,
at the one-device lock-step width (jaxacrobot/roa/sweep.py ``_compiled``, ``queue_layout``).
"""

import copy
import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxacrobot.roa.sweep import queue_layout

ROOT = Path(__file__).resolve().parents[1]
# the robot's H-infinity synthesis (its full 19-state and reduced 8-state controllers), read
# rather than synthesized again
HINF_DESIGN = ROOT / "experiments" / "results" / "hinf_robot" / "controller.json"

# 10 x 10 = 100 initial conditions: more than the 64-lane width, so two and three devices
# split them into queues of their own (64 runs each, padded), one device runs them all
GRID = {"q1_deg": [-90, 90, 20], "q2_deg": [-90, 90, 20]}
# the report's configuration class (issue 15): the reduced (8-state) H-infinity controller on
# the lag plant with a 10 % mass error, measured at the loop's rest point
HINF = {
    "model": {"preset": "robot"},
    "setpoint": {"q1_deg": 45.0},
    "plant": {"fidelity": "lag", "mass_scale": 1.1},
    "controller": {"kind": "hinf", "order": 8},
    "criteria": {"reference": "rest", "horizon_s": 2.0},
    "grid": GRID,
}
# the pneumatic plant with the 4-state LQR of robot_q45_lqr4_pneumatic (no certificate: the
# chambers' air mass is a neutral mode)
PNEUMATIC = {
    "model": {"preset": "robot"},
    "setpoint": {"q1_deg": 45.0},
    "plant": {"fidelity": "pneumatic"},
    "controller": {"kind": "state_feedback", "K": [12.0014, 17.2534, 6.5166, 4.1007]},
    "criteria": {"horizon_s": 2.0},
    "grid": GRID,
}
# a population: the lag plant under the 5-state LQR of robot_q45_lqr5_lag, with three mass errors
LAG_LQR5 = {
    "model": {"preset": "robot"},
    "setpoint": {"q1_deg": 45.0},
    "plant": {"fidelity": "lag"},
    "controller": {"kind": "state_feedback", "K": [42.0902, 59.4674, 22.4381, 14.1600, 2.4005]},
    "grid": GRID,
}
CASES = {"hinf": HINF, "pneumatic": PNEUMATIC}
DEVICES = (1, 2, 3)
# everything of a map that must not depend on the devices
KEYS = ("converged", "diverged", "decided_s", "count", "certified_early", "certificate", "closed_loop_equilibrium")


def _hinf_controllers():
    """The robot's H-infinity controllers at 45 degrees: ``{"reduced": ..., "full": ...}``."""
    from jaxacrobot.control.controllers import LinearController

    doc = json.loads(HINF_DESIGN.read_text())
    at = next(sp for sp in doc["set_points"] if sp["q1_deg"] == 45.0)
    forms = {"reduced": doc["reduced"]["controller"], "full": doc["controller"]}
    return {label: LinearController(*(np.asarray(f[m]) for m in ("A", "B", "C", "D")), np.asarray(at["x_eq"]),
                                    np.asarray(at["u_eq"]))
            for label, f in forms.items()}


def _child() -> dict:
    """In a process with 3 host devices: every case's map on 1, 2 and 3 devices, a population's
    maps likewise, and the lanes of a 64-wide step batch of the H-infinity loops."""
    jax.config.update("jax_enable_x64", True)
    from jaxacrobot.drivers.roa import RoaSpec, run_roa, setup
    from jaxacrobot.roa import Criteria, make_grid
    from jaxacrobot.roa.population import stack_trees, sweep_designs
    from jaxacrobot.roa.sweep import step_batch
    from jaxacrobot.spec import load

    spec_of = lambda doc, **sim: load(RoaSpec, {**copy.deepcopy(doc), "sim": {"fragility_rad": 0.0, **sim}})
    hinf = _hinf_controllers()
    out = {"n": len(jax.devices()), "maps": {}}
    for name, doc in CASES.items():
        ctrl = hinf["reduced"] if name == "hinf" else setup(spec_of(doc)).controller
        out["maps"][name] = [{k: res[k] for k in KEYS + ("devices", "total")}
                             for res in (run_roa(spec_of(doc, devices=d), controller=ctrl) for d in DEVICES)]

    spec = spec_of(LAG_LQR5)
    s = setup(spec)
    x0 = make_grid(s.x_eq, spec.grid).x0[::3]  # 34 runs per design, 102 in all
    plants = stack_trees([dataclasses.replace(spec.plant, mass_scale=m).build(spec.model) for m in (1.0, 1.1, 0.9)])
    ctrls = stack_trees([s.controller] * 3)
    out["population"] = []
    for d in DEVICES:
        res = sweep_designs(plants, ctrls, x0, dt=spec.sim.dt, criteria=Criteria(horizon_s=2.0), devices=d)
        out["population"].append({"converged": res.converged.tolist(), "diverged": res.diverged.tolist(),
                                  "decided_s": res.decided_s.tolist(), "devices": res.devices})

    # one initial condition in every lane of the sweep's 64-wide batch, 300 steps, under the
    # reduced and the full controller (whose matrix products compile to a product kernel)
    spec = spec_of(HINF)
    plant, x_eq = spec.plant.build(spec.model), setup(spec_of(LAG_LQR5)).x_eq
    run = jax.jit(lambda c, k: jax.lax.fori_loop(0, 300, lambda i, st: step_batch(plant, k, st, spec.sim.dt), c))
    out["lanes"] = {}
    for label, ctrl in hinf.items():
        x = np.concatenate([x_eq + np.array([0.5, -0.7, 0.3, -0.2, 0.0]), np.zeros(ctrl.state_size)])
        end = np.stack([np.asarray(v) for v in run(tuple(jnp.full(64, v) for v in x), ctrl)], axis=1)
        out["lanes"][label] = {"finite": bool(np.all(np.isfinite(end))),
                               "differ": [i for i in range(64) if not np.array_equal(end[i], end[0])]}
    return out


@pytest.fixture(scope="module")
def child():
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=3",
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run([sys.executable, __file__], capture_output=True, text=True, env=env, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    rep = json.loads(done.stdout.strip().splitlines()[-1])
    assert rep["n"] == 3
    return rep


def test_the_lock_step_width_does_not_depend_on_the_device_count():
    for n_runs in (1, 5, 35, 64, 65, 100, 169, 1369):
        for slots in (1, 7, 64):
            width, per_dev, n_queues = queue_layout(n_runs, 1, slots)
            assert (width, per_dev, n_queues) == (min(slots, n_runs), n_runs, 1)
            for n_dev in (2, 3, 4):
                w, p, q = queue_layout(n_runs, n_dev, slots)
                assert w == width and p >= w and p * q >= n_runs and q <= n_dev
                # a map that fits the width runs on one device, in the one-device queue
                assert (q == 1) == (n_runs <= width) and (q > 1 or p == n_runs)
                # every queue but the last holds a full share; none is empty
                block = -(-n_runs // n_dev)
                assert (q - 1) * block < n_runs


@pytest.mark.parametrize("name", list(CASES))
def test_a_map_is_the_same_on_one_two_and_three_devices(child, name):
    maps = child["maps"][name]
    assert [m["devices"] for m in maps] == list(DEVICES)
    one = maps[0]
    for other in maps[1:]:
        for k in KEYS:
            assert other[k] == one[k], f"{name}: {k} on {other['devices']} devices"
    assert 0 < one["count"] < one["total"] and one["total"] > 64
    if name == "hinf":  # the class the report found: rest-point criterion, early retirement
        assert one["certificate"] is not None and one["certified_early"] > 0
        assert one["closed_loop_equilibrium"]["found"]
    if name == "pneumatic":
        assert one["certificate"] is None


def test_a_population_is_the_same_on_one_two_and_three_devices(child):
    one, *others = child["population"]
    assert [m.pop("devices") for m in child["population"]] == list(DEVICES)
    for other in others:
        assert other == one
    conv = np.array(one["converged"])
    assert conv.shape == (3, 34) and 0 < conv.sum() < conv.size


@pytest.mark.parametrize("controller", ["reduced", "full"])
def test_every_lane_of_the_batch_computes_alike(child, controller):
    # runs move between slots (the round robin), differently on each device count
    lanes = child["lanes"][controller]
    assert lanes["finite"] and lanes["differ"] == []


if __name__ == "__main__":
    print(json.dumps(_child()))
