"""ROA sweeps: criteria against an independent brute-force classifier, early
retirement identical to full-horizon runs, the default step against a quarter
step, sharding, configs and the CLI."""

import dataclasses
import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxacrobot.model as model
from jaxacrobot._pytree import pytree
from jaxacrobot.cli import PAPER_CONFIGS, main, paper_configs_dir
from jaxacrobot.control.controllers import LinearController, StateFeedback, closed_loop
from jaxacrobot.drivers.roa import RoaSpec, run_roa, setup
from jaxacrobot.model.plant import Plant
from jaxacrobot.roa import DEFAULT_DT, Criteria, GridSpec, certify, make_grid, offsets_deg, sweep
from jaxacrobot.sim import rollout
from jaxacrobot.spec import ConfigError, load, load_toml

from helpers import REGRESSION, run_float32, sha

DATA = Path(__file__).parent / "data"
SPONG_K = [-242.52, -96.33, -104.59, -49.05]


def _spong_controller():
    p = model.spong()
    x_eq, u_eq = model.upright(p)
    return p, StateFeedback(jnp.asarray(SPONG_K), x_eq, u_eq)


def test_grid_inclusive_and_indexed_q1_q2():
    assert len(offsets_deg((-180, 180, 10))) == 37
    g = make_grid(np.array([math.pi / 2, 0, 0, 0]), GridSpec((-180, 180, 10), (-20, 20, 10)))
    assert g.x0.shape == (37 * 5, 4) and g.shape == (37, 5)
    np.testing.assert_allclose(np.degrees(g.x0[5 * 3 + 1, :2]), [90 - 150, -10])  # [q1 offset, q2 offset]
    assert np.all(g.x0[:, 2:] == 0)
    for bad in ((0, 10, 0), (10, 0, 5), (0, 10, 3), (0, "x", 1)):
        with pytest.raises(ValueError, match="q1"):
            offsets_deg(bad, "q1")


def _brute_force(p, controller, x0s, dt, horizon, tol_deg, lim_deg):
    """Independent classifier: full rollouts, then the criteria on the whole trajectory."""
    F = closed_loop(model.TorquePlant(p), controller)
    n = int(round(horizon / dt))
    run = jax.jit(jax.vmap(lambda x0: rollout(lambda s, _: F(s), x0, jnp.zeros((n, 0)), dt)))
    xs = np.asarray(run(jnp.asarray(x0s)))
    err = np.degrees(xs[:, :, 0] - float(controller.x_eq[0]))
    with np.errstate(invalid="ignore"):
        diverged = ~np.all(np.isfinite(xs), axis=(1, 2)) | np.any(~(np.abs(err) <= lim_deg), axis=1)
        converged = ~diverged & (np.abs(err[:, -1]) <= tol_deg)
    return converged, diverged


def test_sweep_matches_brute_force_including_velocities():
    p, c = _spong_controller()
    rng = np.random.default_rng(0)
    x0s = np.asarray(c.x_eq) + rng.uniform(-1, 1, (48, 4)) * np.array([0.6, 1.2, 2.0, 2.0])
    dt, horizon = 0.002, 4.0
    conv_ref, div_ref = _brute_force(p, c, x0s, dt, horizon, 5.0, 720.0)
    assert 0 < conv_ref.sum() < 48 and div_ref.sum() > 0  # the batch exercises every outcome
    crit = Criteria(horizon, 5.0, 720.0)
    for cert in (None, certify(model.TorquePlant(p), c, c.x_eq, dt=dt, tolerance_deg=5.0)):
        res = sweep(model.TorquePlant(p), c, x0s, dt=dt, criteria=crit, certificate=cert, slots=8, chunk=10)
        np.testing.assert_array_equal(res.converged, conv_ref)
        np.testing.assert_array_equal(res.diverged, div_ref)
        assert np.all(res.decided_s <= horizon + 1e-12)
    assert res.certified.sum() > 0


def test_nonfinite_is_a_per_sample_flag():
    p, c = _spong_controller()
    x0s = np.array([np.asarray(c.x_eq), np.asarray(c.x_eq) + [0, 0, 1e150, -1e150]])
    res = sweep(model.TorquePlant(p), c, x0s, dt=0.01, criteria=Criteria(1.0, 5.0, 720.0))
    assert res.converged.tolist() == [True, False] and res.diverged.tolist() == [False, True]


def test_dynamic_controller_equals_static_feedback():
    # a LinearController with a decoupled stable internal state and D = -K is u = -K y
    p, c = _spong_controller()
    dyn = LinearController(-np.eye(2), np.zeros((2, 4)), np.zeros((1, 2)), -np.asarray(SPONG_K)[None],
                           c.x_eq, c.u_eq)
    g = make_grid(np.asarray(c.x_eq), GridSpec((-60, 60, 20), (-60, 60, 20)))
    crit = Criteria(3.0, 5.0, 720.0)
    a = sweep(model.TorquePlant(p), c, g.x0, dt=0.002, criteria=crit)
    b = sweep(model.TorquePlant(p), dyn, g.x0, dt=0.002, criteria=crit,
              certificate=certify(model.TorquePlant(p), dyn, c.x_eq, dt=0.002, tolerance_deg=5.0))
    np.testing.assert_array_equal(a.converged, b.converged)
    np.testing.assert_array_equal(a.diverged, b.diverged)


def test_suspended_runs_resume_exactly(monkeypatch):
    # the queue's round robin suspends undecided runs after each slice in a slot and
    # resumes them later; suspended after every chunk, the outcomes and decision times
    # equal those of runs that keep their slot to the end
    import importlib

    sweep_module = importlib.import_module("jaxacrobot.roa.sweep")
    p, c = _spong_controller()
    g = make_grid(np.asarray(c.x_eq), GridSpec((-90, 90, 15), (-90, 90, 15)))
    crit = Criteria(3.0, 5.0, 720.0)
    cert = certify(model.TorquePlant(p), c, c.x_eq, dt=0.002, tolerance_deg=5.0)
    monkeypatch.setattr(sweep_module, "_slice", lambda steps, chunk: steps)
    ref = sweep(model.TorquePlant(p), c, g.x0, dt=0.002, criteria=crit, certificate=cert, slots=16, chunk=10)
    monkeypatch.setattr(sweep_module, "_slice", lambda steps, chunk: chunk)
    many = sweep(model.TorquePlant(p), c, g.x0, dt=0.002, criteria=crit, certificate=cert, slots=16, chunk=10)
    assert 0 < ref.converged.sum() < g.x0.shape[0] and np.any(ref.decided_s > 0.5)  # runs span many slices
    np.testing.assert_array_equal(many.converged, ref.converged)
    np.testing.assert_array_equal(many.diverged, ref.diverged)
    np.testing.assert_array_equal(many.decided_s, ref.decided_s)


def test_float32_sweep_resumes_suspended_runs():
    # without jax_enable_x64 the queue's rows are float32: the step counters and the
    # "never beyond the limit" mark must survive suspensions (4 s = 2000 steps, a slice of 50)
    code = (
        "import numpy as np, jax, jax.numpy as jnp\n"
        "from jaxacrobot import model\n"
        "from jaxacrobot.control.controllers import StateFeedback\n"
        "from jaxacrobot.roa import Criteria, sweep\n"
        "assert not jax.config.jax_enable_x64\n"
        "p = model.spong(); x, u = model.upright(p)\n"
        "c = StateFeedback(jnp.asarray([-242.52, -96.33, -104.59, -49.05]), x, u)\n"
        "x0 = np.asarray(x) + np.array([[0.0, 0, 0, 0], [0.02, 0, 0, 0], [0, 0.02, 0, 0], [2.0, 0, 0, 0]])\n"
        "r = sweep(model.TorquePlant(p), c, x0, dt=0.002, criteria=Criteria(4.0, 5.0, 720.0))\n"
        "assert r.converged.tolist() == [True, True, True, False], r\n"
        "assert r.diverged.tolist() == [False, False, False, True], r\n"
        "assert np.allclose(r.decided_s[:3], 4.0), r\n"
        "try:\n"
        "    sweep(model.TorquePlant(p), c, x0, dt=1e-6, criteria=Criteria(20.0, 5.0, 720.0))\n"
        "    raise SystemExit('no error for 2e7 float32 steps')\n"
        "except ValueError as e:\n"
        "    assert str(e).startswith('dt:'), e\n"
    )
    run_float32(code)


def test_float32_precision_runs_the_single_precision_program_in_a_float64_process(tmp_path):
    # the reference: the same sweep in a fresh process with x64 off (one device)
    code = (
        "import sys, numpy as np, jax, jax.numpy as jnp\n"
        "from jaxacrobot import model\n"
        "from jaxacrobot.control.controllers import StateFeedback\n"
        "from jaxacrobot.roa import Criteria, GridSpec, make_grid, sweep\n"
        "assert not jax.config.jax_enable_x64\n"
        "with jax.enable_x64(True):  # the inputs as the float64 process has them, then rounded once\n"
        "    p = model.spong(); x, u = model.upright(p)\n"
        f"    c = StateFeedback(jnp.asarray({SPONG_K}), x, u)\n"
        "    x0 = make_grid(np.asarray(x), GridSpec((-180, 180, 20), (-180, 180, 20))).x0\n"
        "    single = lambda t: jax.tree.map(lambda a: np.asarray(a, np.float32), t)\n"
        "    plant, c, x0 = single(model.TorquePlant(p)), single(c), x0.astype(np.float32)\n"
        "r = sweep(plant, c, x0, dt=0.005, criteria=Criteria(6.0, 5.0, 720.0))\n"
        f"np.savez({str(tmp_path / 'f32.npz')!r}, converged=r.converged, decided=r.decided_s)\n"
    )
    run_float32(code)
    ref = np.load(tmp_path / "f32.npz")
    p, c = _spong_controller()
    x0 = make_grid(np.asarray(model.upright(p)[0]), GridSpec((-180, 180, 20), (-180, 180, 20))).x0
    crit = Criteria(6.0, 5.0, 720.0)
    assert jax.config.jax_enable_x64 and len(jax.devices()) == 2
    got = sweep(model.TorquePlant(p), c, x0, dt=0.005, criteria=crit, precision="float32")  # two queues, strict dtypes
    np.testing.assert_array_equal(got.converged, ref["converged"])
    np.testing.assert_array_equal(got.decided_s, ref["decided"].astype(np.float64))
    assert jax.config.jax_enable_x64  # restored
    double = sweep(model.TorquePlant(p), c, x0, dt=0.005, criteria=crit)
    assert not np.array_equal(double.decided_s, got.decided_s)  # another arithmetic: divergence steps differ
    assert int((double.converged != got.converged).sum()) <= 3  # and the map nearly the same
    with pytest.raises(ValueError, match="^precision"):
        sweep(model.TorquePlant(p), c, x0, dt=0.005, criteria=crit, precision="float16")
    cert = certify(model.TorquePlant(p), c, model.upright(p)[0], dt=0.005, tolerance_deg=5.0)
    with pytest.raises(ValueError, match="^certificate"):
        sweep(model.TorquePlant(p), c, x0, dt=0.005, criteria=crit, certificate=cert, precision="float32")


@pytree
@dataclasses.dataclass(frozen=True)
class _WithIntegrator(Plant):
    """Spong's Acrobot with a decoupled integrator as a fifth state."""

    params: object
    n_states: ClassVar[int] = 5
    state_names: ClassVar[tuple] = ("q1", "q2", "q1dot", "q2dot", "s")
    fidelity: ClassVar[str] = "ideal"

    def vector_field(self, x, u):
        return jnp.concatenate([model.dynamics(self.params, x[:4], u), 0.0 * x[4:]])


def test_certify_rejects_a_neutral_mode():
    # a decoupled integrator (eigenvalue 0, like the pneumatic plant's conserved air
    # mass) admits no strictly decreasing quadratic Lyapunov function
    p, c = _spong_controller()
    x_eq = np.concatenate([np.asarray(c.x_eq), [0.3]])
    assert certify(_WithIntegrator(p), c, x_eq, dt=0.002, tolerance_deg=5.0) is None
    assert certify(model.TorquePlant(p), c, c.x_eq, dt=0.002, tolerance_deg=5.0) is not None


def _paper_config(name):
    return load_toml(RoaSpec, paper_configs_dir() / f"{name}.toml")


@pytest.fixture(scope="module")
def paper_maps():
    """Every paper map at the default step, with early retirement."""
    return {name: run_roa(_paper_config(name)) for name in PAPER_CONFIGS}


@pytest.mark.parametrize("name", PAPER_CONFIGS)
def test_default_step_equals_quarter_step(paper_maps, name):
    # reference maps at DEFAULT_DT / 4, made by experiments/roa_step_study.py --write
    ref = json.loads((DATA / "roa_quarter_step.json").read_text())[name]
    assert ref["dt"] == pytest.approx(DEFAULT_DT / 4)
    doc = paper_maps[name]
    assert doc["sim"]["dt"] == DEFAULT_DT
    np.testing.assert_array_equal(np.array(doc["converged"]), np.array(ref["converged"]))


@pytest.mark.parametrize("name", PAPER_CONFIGS)
def test_paper_maps_bit_identical_to_0_1(paper_maps, name):
    # counts and converged / diverged bits of jaxacrobot 0.1.0 (tests/test_regression.py)
    ref, doc = REGRESSION["roa"][name], paper_maps[name]
    assert (doc["count"], sha(doc["converged"]), sha(doc["diverged"])) == (
        ref["count"], ref["converged_sha"], ref["diverged_sha"])


@pytest.mark.parametrize("name", PAPER_CONFIGS)
def test_early_retirement_equals_full_horizon(paper_maps, name):
    spec = _paper_config(name)
    s = setup(spec)
    g = make_grid(s.x_eq)
    full = sweep(s.plant, s.controller, g.x0, dt=spec.sim.dt, certificate=None)
    doc = paper_maps[name]
    np.testing.assert_array_equal(np.array(doc["converged"]).ravel(), full.converged)
    np.testing.assert_array_equal(np.array(doc["diverged"]).ravel(), full.diverged)
    assert doc["certified_early"] > 0 or doc["count"] == 0


def test_paper_maps_identical_under_the_cli_compiler_options(paper_maps, tmp_path):
    # the CLI compiles with jaxacrobot.xla's CPU options (multi-output fusion, small loops
    # as one function), which can move FMA contractions; in a fresh process under them,
    # every paper map, its divergences and its decision times equal the default's
    ref = {name: {k: doc[k] for k in ("converged", "diverged", "decided_s")} for name, doc in paper_maps.items()}
    (tmp_path / "ref.json").write_text(json.dumps(ref))
    code = (
        "import json, sys\n"
        "from jaxacrobot import xla\n"
        "assert xla.configure(host_devices=2)\n"
        "import jax\n"
        "jax.config.update('jax_enable_x64', True)\n"
        "from jaxacrobot.cli import paper_configs_dir\n"
        "from jaxacrobot.drivers.roa import RoaSpec, run_roa\n"
        "from jaxacrobot.spec import load_toml\n"
        "ref = json.loads(open(sys.argv[1]).read())\n"
        "bad = []\n"
        "for name, want in ref.items():\n"
        "    doc = run_roa(load_toml(RoaSpec, paper_configs_dir() / f'{name}.toml'))\n"
        "    bad += [f'{name}.{k}' for k in want if doc[k] != want[k]]\n"
        "print(json.dumps({'bad': bad, 'flags': __import__('os').environ['XLA_FLAGS']}))\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "ref.json")], capture_output=True, text=True,
                         env=env, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert "xla_cpu_use_multi_output_fusion=true" in got["flags"]
    assert got["bad"] == []


def test_compile_ahead_compiles_the_program_the_sweep_runs():
    # compile_ahead's warm-up call must hit the same compiled program as the sweep
    # (equal static arguments and argument types), or it would only add a compile
    import importlib

    from jaxacrobot.roa import compile_ahead

    sweep_module = importlib.import_module("jaxacrobot.roa.sweep")
    p, c = _spong_controller()
    g = make_grid(np.asarray(c.x_eq), GridSpec((-90, 90, 30), (-60, 60, 30)))  # a shape no other test uses
    crit = Criteria(1.5, 5.0, 720.0)
    plan = sweep_module._plan(model.TorquePlant(p), c, g.x0, 0.002, crit, None, None, None, 50, False, None)
    assert plan.fn._cache_size() == 0
    compile_ahead(model.TorquePlant(p), c, g.x0, dt=0.002, criteria=crit).result()
    assert plan.fn._cache_size() == 1
    cert = certify(model.TorquePlant(p), c, c.x_eq, dt=0.002, tolerance_deg=5.0)
    res = sweep(model.TorquePlant(p), c, g.x0, dt=0.002, criteria=crit, certificate=cert)
    assert plan.fn._cache_size() == 1
    ref = sweep(model.TorquePlant(p), c, g.x0, dt=0.002, criteria=crit, certificate=cert, slots=7)
    np.testing.assert_array_equal(res.converged, ref.converged)
    assert compile_ahead(model.TorquePlant(p), c, g.x0, dt=0.002, criteria=crit).done()  # nothing left to compile


def test_one_two_and_three_devices_give_the_identical_map(tmp_path):
    # the paper's class, the wheeled Acrobot, 361 runs: one queue per device
    # (tests/test_device_independence.py checks the robot's and the H-infinity classes)
    script = tmp_path / "three.py"
    script.write_text(
        "import jax, numpy as np, json\n"
        "jax.config.update('jax_enable_x64', True)\n"
        "import jax.numpy as jnp\n"
        "from jaxacrobot import model\n"
        "from jaxacrobot.control.controllers import StateFeedback\n"
        "from jaxacrobot.roa import sweep, make_grid, GridSpec, Criteria, certify\n"
        "p = model.wheeled(0.625); x, u = model.upright(p)\n"
        "c = StateFeedback(jnp.array([196.9, 147.8, 119.4, 70.4]), x, u)\n"
        "g = make_grid(np.asarray(x), GridSpec((-180, 180, 20), (-180, 180, 20)))\n"
        "cert = certify(model.TorquePlant(p), c, x, dt=0.002, tolerance_deg=5.0)\n"
        "kw = dict(dt=0.002, criteria=Criteria(5.0, 5.0, 720.0), certificate=cert)\n"
        "a = sweep(model.TorquePlant(p), c, g.x0, devices=1, **kw)\n"
        "same = []\n"
        "for d in (2, 3):\n"
        "    b = sweep(model.TorquePlant(p), c, g.x0, devices=d, **kw)\n"
        "    same.append(b.devices == d and bool(np.array_equal(a.converged, b.converged)\n"
        "        and np.array_equal(a.diverged, b.diverged) and np.array_equal(a.certified, b.certified)\n"
        "        and np.array_equal(a.decided_s, b.decided_s)))\n"
        "print(json.dumps({'n': len(jax.devices()), 'same': same, 'count': a.count}))\n"
    )
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=3"}
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    rep = json.loads(out.stdout.strip().splitlines()[-1])
    assert rep["n"] == 3 and rep["same"] == [True, True] and rep["count"] > 0


# ---- configs -------------------------------------------------------------------------------

_GOOD = {
    "model": {"preset": "wheeled", "r": 0.625},
    "controller": {"kind": "state_feedback", "K": [196.9, 147.8, 119.4, 70.4]},
    "grid": {"q1_deg": [-180, 180, 10], "q2_deg": [-180, 180, 10]},
    "criteria": {"horizon_s": 20.0, "tolerance_deg": 5.0, "limit_deg": 720.0},
}


def _with(section, key, value):
    doc = json.loads(json.dumps(_GOOD))
    doc.setdefault(section, {})[key] = value
    return doc


@pytest.mark.parametrize(
    "doc,key",
    [
        (_with("model", "radius", 0.6), "model.radius"),
        (_with("model", "preset", "robotz"), "model.preset"),
        (_with("model", "r", -0.1), "model.r"),
        (_with("model", "m1", "heavy"), "model.m1"),
        (_with("controller", "K", [1.0, 2.0, 3.0]), "controller.K"),
        (_with("controller", "kind", "pid"), "controller.kind"),
        (_with("controller", "gain", 3), "controller.gain"),
        (_with("grid", "q1_deg", [0, 10, 0]), "grid.q1_deg"),
        (_with("criteria", "horizon_s", 0.0), "criteria.horizon_s"),
        (_with("criteria", "tolerance_deg", -5.0), "criteria.tolerance_deg"),
        (_with("sim", "dt", -0.001), "sim.dt"),
        (_with("sim", "dt", 0.0007), "sim.dt"),
        (_with("sim", "steps", 3), "sim.steps"),
        ({**_GOOD, "extra": {}}, "extra"),
        ({k: v for k, v in _GOOD.items() if k != "controller"}, "controller"),
    ],
)
def test_bad_configs_name_the_key(doc, key):
    with pytest.raises(ConfigError) as info:
        load(RoaSpec, doc)
    assert str(info.value).startswith(key), str(info.value)


def test_lqr_config_and_defaults():
    cfg = load(RoaSpec, {"model": {"preset": "spong"}, "controller": {"kind": "lqr"}})
    assert cfg.sim.dt == DEFAULT_DT and cfg.criteria.horizon_s == 20.0 and cfg.controller.R == 1.0
    assert cfg.controller.Q == (1.0, 1.0, 1.0, 1.0) and cfg.sim.early_retirement


_TINY = """
name = "tiny"
[model]
preset = "wheeled"
r = 0.6875
[controller]
kind = "state_feedback"
K = [189.7, 154.4, 120.9, 73.9]
[grid]
q1_deg = [-90, 90, 30]
q2_deg = [-60, 60, 30]
[criteria]
horizon_s = 2.0
[sim]
dt = 0.002
"""


def test_cli_roa_writes_outputs_and_resolved_config_reruns(tmp_path):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(_TINY)
    out = tmp_path / "out"
    assert main(["roa", str(cfg), "--out", str(out)]) == 0
    doc = json.loads((out / "roa.json").read_text())
    for key in ("q1_offsets_deg", "q2_offsets_deg", "converged", "count", "total", "elapsed_s", "devices",
                "model", "controller", "criteria"):
        assert key in doc
    assert np.array(doc["converged"]).shape == (7, 5) and doc["total"] == 35
    assert doc["count"] == int(np.sum(doc["converged"])) and doc["devices"] >= 1
    assert (out / "roa.png").stat().st_size > 1000
    again = tmp_path / "again"
    assert main(["roa", str(out / "config.toml"), "--out", str(again)]) == 0
    assert json.loads((again / "roa.json").read_text())["converged"] == doc["converged"]


@pytest.mark.parametrize(
    "text,needle",
    [
        (_TINY.replace("r = 0.6875", "r = 0.6875\nrr = 1"), "model.rr"),
        (_TINY.replace("K = [189.7, 154.4, 120.9, 73.9]", "K = [1, 2]"), "controller.K"),
        (_TINY.replace("dt = 0.002", "dt = 0"), "sim.dt"),
        (_TINY.replace("horizon_s = 2.0", "horizon_s = -2.0"), "criteria.horizon_s"),
        ("[model\n", "invalid TOML"),
    ],
)
def test_cli_roa_bad_config_exit_2_nothing_written(tmp_path, capsys, text, needle):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    out = tmp_path / "out"
    assert main(["roa", str(cfg), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err
    assert not out.exists()
    assert not any(p.name.startswith(".jaxacrobot-") for p in tmp_path.iterdir())


def test_progress_reports_are_monotone_and_end_complete(monkeypatch):
    # the sweep reports (done, total) from the device loop every _REPORT_EVERY chunks
    # and once more at the end
    import importlib

    sweep_module = importlib.import_module("jaxacrobot.roa.sweep")
    monkeypatch.setattr(sweep_module, "_REPORT_EVERY", 1)
    p, c = _spong_controller()
    g = make_grid(np.asarray(c.x_eq), GridSpec((-90, 90, 30), (-90, 90, 30)))
    calls = []
    # a compile_ahead warm-up reports under no sweep's tag: nobody hears it
    sweep_module.compile_ahead(model.TorquePlant(p), c, g.x0, dt=0.002, criteria=Criteria(2.0, 5.0, 720.0), slots=8,
                               chunk=10, progress=True).result()
    assert calls == []
    res = sweep(model.TorquePlant(p), c, g.x0, dt=0.002, criteria=Criteria(2.0, 5.0, 720.0), slots=8, chunk=10,
                progress=lambda done, total: calls.append((done, total)))
    assert sweep_module._progress_sinks == {}
    n = g.x0.shape[0]
    assert calls[-1] == (n, n) and all(total == n for _, total in calls)
    assert any(done < n for done, _ in calls)  # intermediate reports from the loop
    assert all(a <= b for (a, _), (b, _) in zip(calls, calls[1:]))
    ref = sweep(model.TorquePlant(p), c, g.x0, dt=0.002, criteria=Criteria(2.0, 5.0, 720.0), slots=8, chunk=10)
    np.testing.assert_array_equal(res.converged, ref.converged)
