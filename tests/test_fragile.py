"""Fragile cells: reported in every map, each one a real flip, and the count's range from them."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from jaxacrobot.cli import main
from jaxacrobot.drivers import figures
from jaxacrobot.drivers.roa import RoaSpec, run_roa, setup
from jaxacrobot.roa import count_range, fragile_cells, make_grid, sweep
from jaxacrobot.roa.grid import GridSpec
from jaxacrobot.roa.sweep import SimOptions
from jaxacrobot.spec import FieldError, load_toml

CONFIGS = Path(__file__).parents[1] / "experiments" / "configs"


@pytest.fixture(scope="module")
def robot_corner():
    # four cells of the 10-degree robot_q30_lqr5_lag map, two of them at its chaotic edge
    # (found by the full map's own fragility check): (40, -80) and (80, 80)
    spec = load_toml(RoaSpec, CONFIGS / "robot_q30_lqr5_lag.toml")
    spec = dataclasses.replace(spec, grid=GridSpec((40.0, 80.0, 40.0), (-80.0, 80.0, 160.0)))
    return spec, run_roa(spec)


def test_map_reports_fragile_cells_and_the_count_range(robot_corner):
    _, doc = robot_corner
    conv = np.asarray(doc["converged"], dtype=bool)
    frag = np.asarray(doc["fragile"], dtype=bool)
    assert frag.shape == conv.shape and doc["fragile_count"] == int(frag.sum()) >= 1
    lo, hi = doc["count_range"]
    assert lo == doc["count"] - int((conv & frag).sum()) and hi == doc["count"] + int((~conv & frag).sum())
    assert lo <= doc["count"] <= hi and hi - lo == doc["fragile_count"]


def test_every_fragile_cell_flips_when_rerun_alone(robot_corner):
    # independent of the batch: each fragile cell's perturbed start, swept by itself, ends
    # with the other outcome; the perturbation is exactly sim.fragility_rad
    spec, doc = robot_corner
    s = setup(spec)
    grid = make_grid(s.x_eq, spec.grid)
    conv = np.asarray(doc["converged"], dtype=bool).ravel()
    frag = np.asarray(doc["fragile"], dtype=bool).ravel()
    d = spec.sim.fragility_rad
    for k in np.flatnonzero(frag):
        outcomes = []
        for axis in (0, 1):
            x0 = grid.x0[k].copy()
            x0[axis] += d
            outcomes.append(bool(sweep(s.plant, s.controller, x0[None], dt=spec.sim.dt, criteria=spec.criteria,
                                       devices=1).converged[0]))
        assert any(o != conv[k] for o in outcomes), k


def test_no_fragile_cells_on_the_paper_map_and_none_without_the_check():
    spec = load_toml(RoaSpec, CONFIGS / "fig2_spong_lqr.toml")
    spec = dataclasses.replace(spec, grid=GridSpec((-30.0, 30.0, 10.0), (-30.0, 30.0, 10.0)))
    doc = run_roa(spec)
    assert doc["fragile_count"] == 0 and doc["count_range"] == [doc["count"], doc["count"]]
    off = run_roa(dataclasses.replace(spec, sim=SimOptions(fragility_rad=0.0)))
    assert off["fragile"] is None and off["count_range"] is None
    assert off["runs"] == 49 and doc["runs"] == 3 * 49  # the reruns ran in the nominal sweep
    assert off["converged"] == doc["converged"]


def test_count_range_arithmetic():
    conv = np.array([1, 1, 0, 0, 1], bool)
    frag = np.array([1, 0, 1, 1, 0], bool)
    assert count_range(conv, frag) == (2, 5)
    assert count_range(conv, np.zeros(5, bool)) == (3, 3)


def test_bad_arguments(robot_corner):
    spec, doc = robot_corner
    s = setup(spec)
    x0 = make_grid(s.x_eq, spec.grid).x0
    conv = np.asarray(doc["converged"], dtype=bool).ravel()
    with pytest.raises(ValueError, match="delta"):
        fragile_cells(s.plant, s.controller, x0, conv, delta=0.0, dt=spec.sim.dt)
    with pytest.raises(ValueError, match="converged"):
        fragile_cells(s.plant, s.controller, x0, conv[:2], delta=1e-9, dt=spec.sim.dt)
    with pytest.raises(FieldError, match="fragility_rad"):
        SimOptions(fragility_rad=-1e-9)


def test_cli_rejects_a_negative_perturbation(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["roa", str(CONFIGS / "fig2_spong_lqr.toml"), "--out", str(out),
                 "--set", "sim.fragility_rad=-1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "sim.fragility_rad" in err[0]
    assert not out.exists()


def test_figure_marks_fragile_cells(robot_corner, tmp_path):
    _, doc = robot_corner
    fig = figures.plot_map(doc)
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert any(t.startswith(f"fragile ({doc['fragile_count']}") for t in labels)
    figures.plot_map(doc, tmp_path / "roa.png")
    assert (tmp_path / "roa.png").stat().st_size > 0
