"""The hardware robot in experiment configs: ROA maps per fidelity, push responses, info."""

import json
import math

import numpy as np
import pytest

from jaxacrobot.cli import main
from jaxacrobot.drivers.roa import RoaSpec, setup
from jaxacrobot.spec import ConfigError, load

_WEIGHTS = {4: "Q = [0.848, 0.307, 0.511, 0.0]\nR = 0.1", 5: "Q = [15.0, 15.0, 1.0, 1.0, 1.0]\nR = 0.1"}

_BASE = """
name = "robot_tiny"
[model]
preset = "robot"
[setpoint]
q1_deg = 45.0
[plant]
fidelity = "FID"
[controller]
kind = "lqr"
WEIGHTS
[grid]
q1_deg = [-60, 60, 30]
q2_deg = [-60, 60, 30]
[criteria]
horizon_s = 2.0
[sim]
dt = 0.001
"""


@pytest.mark.parametrize("fidelity,states", [("ideal", 4), ("lag", 5), ("pneumatic", 4), ("pneumatic", 5)])
def test_robot_roa_and_response_per_fidelity(tmp_path, fidelity, states):
    cfg = tmp_path / "r.toml"
    cfg.write_text(_BASE.replace("FID", fidelity).replace("WEIGHTS", _WEIGHTS[states]))
    out = tmp_path / "roa"
    assert main(["roa", str(cfg), "--out", str(out)]) == 0
    doc = json.loads((out / "roa.json").read_text())
    n_plant = {"ideal": 4, "lag": 5, "pneumatic": 6}[fidelity]
    x_eq = doc["plant"].pop("x_eq")  # the simulated plant's set point, every plant state
    assert len(x_eq) == n_plant and math.isclose(x_eq[0], math.radians(45.0), rel_tol=1e-15)
    assert doc["plant"] == {"fidelity": fidelity, "states": n_plant, "mass_scale": 1.0, "inertia_scale": 1.0}
    assert doc["design"]["kind"] == "lqr" and len(doc["design"]["Q"]) == states and doc["design"]["R"] == 0.1
    conv = np.array(doc["converged"])
    assert conv.shape == (5, 5) and conv[2, 2] == 1  # the set point itself balances
    np.testing.assert_allclose(doc["set_point_deg"][0], 45.0)
    resp = tmp_path / "resp"
    assert main(["response", str(cfg), "--out", str(resp), "--push", "0.3", "--duration", "2"]) == 0
    r = json.loads((resp / "response.json").read_text())
    assert r["stays_up"] and len(r["t"]) == len(r["q1_deg"]) == len(r["tau2_Nm"])
    assert max(r["q1_deg"]) > 45.0  # the push moved link 1 forward first
    assert (resp / "response.png").stat().st_size > 1000


@pytest.mark.parametrize(
    "edit,key",
    [
        (lambda s: s.replace("[setpoint]\nq1_deg = 45.0\n", ""), "setpoint.q1_deg"),
        (lambda s: s.replace('fidelity = "FID"', 'fidelity = "hydraulic"'), "plant.fidelity"),
        (lambda s: s.replace("FID", "ideal").replace("WEIGHTS", _WEIGHTS[5]), "controller.Q"),
        (lambda s: s.replace("WEIGHTS", "Q = [1.0, 1.0, 1.0]"), "controller.Q"),
        (lambda s: s.replace('preset = "robot"', 'preset = "wheeled"\nr = 0.6'), "setpoint.q1_deg"),
    ],
)
def test_bad_robot_configs_name_the_key(edit, key):
    import tomllib

    text = edit(_BASE).replace("FID", "lag").replace("WEIGHTS", _WEIGHTS[4])
    with pytest.raises(ConfigError) as info:
        load(RoaSpec, tomllib.loads(text))
    assert str(info.value).startswith(key), str(info.value)


def test_info_robot_json(capsys):
    assert main(["info", "--model", "robot", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert [row["q1_deg"] for row in rep["set_points"]] == [30.0, 45.0, 60.0]
    # the printed 5-state gains of paper Sec. IV, which the preset was fitted to
    paper = {30.0: [46.0, 64.0, 25.5, 15.7, 3.5], 45.0: [49.0, 68.6, 25.2, 16.0, 3.7],
             60.0: [50.8, 71.1, 25.1, 16.1, 3.8]}
    for row in rep["set_points"]:
        assert len(row["K_5state"]) == 5 and len(row["K_4state"]) == 4
        np.testing.assert_allclose(row["K_5state"], paper[row["q1_deg"]], atol=0.35)
        assert row["poles_5state_max_real"] < 0 and row["poles_4state_max_real"] < 0


def test_5state_lqr_on_the_pneumatic_plant_measures_torque_from_pressures():
    """The 5-state law on the pneumatic plant, fed tau2 = J(q2) F(P1, P2), gives the same
    command as on the lag plant at the matching state (same mechanics, same joint torque)."""
    import jax.numpy as jnp

    from jaxacrobot import model
    from jaxacrobot.control.controllers import Measured
    from jaxacrobot.model.equilibria import equilibrium
    from jaxacrobot.model.plant import PneumaticPlant, TorqueLagPlant, torque_measurement

    p = model.robot()
    lqr5 = {"kind": "lqr", "Q": [15.0, 15.0, 1.0, 1.0, 1.0], "R": 0.1}
    spec = {"model": {"preset": "robot"}, "setpoint": {"q1_deg": 45.0}, "controller": lqr5}
    c = setup(load(RoaSpec, {**spec, "plant": {"fidelity": "pneumatic"}})).controller
    assert isinstance(c, Measured) and c.x_eq.shape == (4,)
    lag = setup(load(RoaSpec, {**spec, "plant": {"fidelity": "lag"}})).controller
    pneumatic, lagged = PneumaticPlant(p), TorqueLagPlant(p)
    x4, tau = equilibrium(p, np.radians(45.0))
    rng = np.random.default_rng(0)
    for _ in range(5):
        dx = jnp.asarray(rng.normal(0, 0.1, 4))
        t = float(tau) + rng.normal(0, 0.5)
        xp = pneumatic.lift(x4 + dx, t)
        xl = lagged.lift(x4 + dx, t)
        y = torque_measurement(p, xp)
        np.testing.assert_allclose(float(y[4]), float(pneumatic.joint_torque(xp, 0.0)), rtol=1e-12)
        np.testing.assert_allclose(np.asarray(y), np.asarray(xl), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(float(c.output(jnp.zeros(0), xp)), float(lag.output(jnp.zeros(0), xl)),
                                   rtol=1e-9)
    # batched (structure-of-arrays) states, as sweeps pass them
    xb = jnp.stack([pneumatic.lift(x4, tau)] * 3, axis=1)
    assert c.output(jnp.zeros((0, 3)), xb).shape == (3,)
