"""A quadratic V shaped by gradient for a larger proven basin (jaxacrobot.roa.shape).

* ``certify(P=)`` with the Lyapunov equation's own ``P`` is the default certificate; a bad ``P``
  is refused by name.
* On Spong's loop the shaped ``V`` covers at least the start's share of the box sample, its
  sampled decrease holds, and the sound certificate proves a level of it (``certify(P=)``,
  the Taylor-model proof, not samples); every state sampled on that proven set's boundary
  converges in full-horizon runs without a certificate (the reference: the sweep itself).
* ``[proof] lyapunov = "shaped"`` in a volume config records the shaped ``V``'s proven set;
  a map config refuses it by name.
"""

import math

import numpy as np
import pytest
from scipy.stats import qmc

from jaxacrobot.roa import Criteria, certify, sweep
from jaxacrobot.roa.shape import shape_lyapunov

from helpers import spong_certified

DT = 5e-4
BOX = np.array([math.radians(30.0), math.radians(60.0), 2.0, 2.0])  # volume_spong.toml's half-widths


@pytest.fixture(scope="module")
def spong():
    return spong_certified(DT)


def test_certify_with_the_equations_own_P_is_the_default(spong):
    plant, c, x_eq, cert = spong
    again = certify(plant, c, x_eq, dt=DT, tolerance_deg=5.0, directions=0, P=cert.P)
    assert again.proven_level == cert.proven_level and np.array_equal(again.P, cert.P)
    for bad in (np.eye(3), cert.P + np.triu(np.ones((4, 4)), 1) * 1e-3, -cert.P, np.full((4, 4), np.nan)):
        with pytest.raises(ValueError, match="P"):
            certify(plant, c, x_eq, dt=DT, tolerance_deg=5.0, directions=0, P=bad)


@pytest.fixture(scope="module")
def shaped(spong):
    plant, c, x_eq, cert = spong
    z = (qmc.Sobol(4, seed=0).random(4096) * 2.0 - 1.0) * BOX + x_eq - cert.xi_eq
    return z, shape_lyapunov(plant, c, cert, z, dt=DT, limit_deg=720.0, tolerance_deg=5.0, horizon_steps=40000,
                             iterations=60, seed=0)


def test_shaped_V_covers_more_of_the_box_and_its_set_is_proven(spong, shaped):
    plant, c, x_eq, cert = spong
    z, sh = shaped
    assert sh.iterations == len(sh.history) == 60 and 0 <= sh.chosen <= 60
    assert np.array_equal(sh.P, sh.P.T) and np.linalg.eigvalsh(sh.P).min() > 0
    inside = lambda P: float(np.mean(np.einsum("bi,ij,bj->b", z, P, z) <= 1.0))
    assert sh.fraction == inside(sh.P) and sh.start_fraction == inside(sh.start_P)
    assert sh.fraction >= sh.start_fraction > 0 and sh.worst_decrease <= -sh.kappa < 0
    # the start: the equation's P scaled to a level of its ladder above the certificate's
    ratio = cert.P[0, 0] / sh.start_P[0, 0] / cert.proven_level
    assert ratio >= 1.0 and np.allclose(sh.start_P * cert.P[0, 0] / sh.start_P[0, 0], cert.P)
    # the proof decides: a level of the shaped V proven invariant inside the band
    own = certify(plant, c, x_eq, dt=DT, tolerance_deg=5.0, directions=0, P=sh.P)
    assert own is not None and own.proven_level > 0 and np.array_equal(own.P, sh.P)
    rng = np.random.default_rng(3)
    w = rng.standard_normal((256, 4))
    w /= np.sqrt(np.einsum("bi,ij,bj->b", w, sh.P, w))[:, None]
    res = sweep(plant, c, own.xi_eq + w * math.sqrt(own.proven_level) * (1 - 1e-9), dt=DT, criteria=Criteria(),
                certificate=None)
    assert np.all(res.converged)


@pytest.mark.parametrize("kw, name", [({"iterations": 0}, "iterations"), ({"share": 1.0}, "share"),
                                      ({"outer": 0.5}, "outer"), ({"margin": 0.5}, "margin"),
                                      ({"learning_rate": -1.0}, "learning_rate"), ({"dt": 0.0}, "dt"),
                                      ({"horizon_steps": 0}, "horizon_steps")])
def test_shape_lyapunov_names_bad_arguments(spong, kw, name):
    plant, c, x_eq, cert = spong
    args = dict(dt=DT, limit_deg=720.0, tolerance_deg=5.0, horizon_steps=40000)
    args.update(kw)
    with pytest.raises(ValueError, match=name):
        shape_lyapunov(plant, c, cert, np.zeros((8, 4)), **args)
    with pytest.raises(ValueError, match="offsets"):
        shape_lyapunov(plant, c, cert, np.zeros((8, 3)), dt=DT, limit_deg=720.0, tolerance_deg=5.0, horizon_steps=40000)


def test_volume_config_records_the_shaped_set_and_maps_refuse_it():
    from jaxacrobot.drivers.roa import RoaSpec
    from jaxacrobot.drivers.volume import VolumeSpec, run_volume
    from jaxacrobot.spec import ConfigError, load_toml
    from pathlib import Path

    configs = Path(__file__).resolve().parents[1] / "experiments" / "configs"
    spec = load_toml(VolumeSpec, configs / "volume_spong.toml",
                     ("volume.samples=256", "volume.replicates=8", "volume.slice_points=0",
                      "proof.lyapunov=\"shaped\""))
    doc = run_volume(spec)
    cert = doc["certified"]
    sh = cert["shaping"]
    assert cert["lyapunov"] == "shaped" and sh["proven"] and cert["proof"] == "band"
    assert sh["box_share"] >= sh["start_box_share"] > 0 and sh["worst_decrease"] <= -sh["kappa"]
    assert cert["proven_level"] == sh["inner_level"] and cert["fraction"] > 0
    with pytest.raises(ConfigError, match=r"proof\.lyapunov"):
        load_toml(RoaSpec, configs / "fig2_spong_lqr.toml", ("proof.lyapunov=\"shaped\"",))
    with pytest.raises(ConfigError, match=r"proof\.lyapunov"):
        load_toml(VolumeSpec, configs / "volume_spong.toml", ("proof.lyapunov=\"sos\"",))


def test_volume_config_records_the_union_of_the_equations_and_the_shaped_sets():
    from pathlib import Path

    from jaxacrobot.drivers.volume import VolumeSpec, run_volume
    from jaxacrobot.spec import load_toml

    configs = Path(__file__).resolve().parents[1] / "experiments" / "configs"
    spec = load_toml(VolumeSpec, configs / "volume_spong.toml",
                     ("volume.samples=256", "volume.replicates=8", "volume.slice_points=0",
                      "proof.lyapunov=\"union\""))
    cert = run_volume(spec)["certified"]
    eq, sh = cert["pieces"]
    assert cert["lyapunov"] == "union" and (eq["lyapunov"], sh["lyapunov"]) == ("equation", "shaped")
    assert cert["shaping"]["proven"] and sh["proven_level"] == cert["shaping"]["inner_level"]
    # the union holds each set, and no more than both
    lo, hi = cert["ci95"]
    assert lo <= cert["fraction"] <= hi and cert["fraction"] == pytest.approx(eq["share"] + sh["share"], rel=1e-12)
    assert hi >= max(eq["fraction"], sh["fraction"]) and lo <= eq["fraction"] + sh["fraction"]
    assert eq["share"] == pytest.approx(eq["fraction"], rel=0.05)  # the first piece's share: its own set
