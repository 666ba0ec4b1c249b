"""The `jaxacrobot` command: output, JSON, and one-line errors with status 2."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from jaxacrobot.cli import main


def test_info_json_spong(capsys):
    assert main(["info", "--model", "spong", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["model"] == "spong" and rep["params"]["r"] == 0.0
    assert np.array(rep["A"]).shape == (4, 4) and np.array(rep["B"]).shape == (4, 1)
    K = np.array(rep["lqr"]["K"])
    assert K.shape == (1, 4)
    np.testing.assert_allclose(K[0], [-246.5, -98.7, -106.5, -50.1], atol=0.05)  # docs/conventions.md
    assert len(rep["open_loop_poles"]) == 4
    assert all(re < 0 for re, _ in rep["lqr"]["closed_loop_poles"])


def test_info_text_wheeled(capsys):
    assert main(["info", "--model", "wheeled", "--r", "0.6875"]) == 0
    out = capsys.readouterr().out
    assert "r = 0.6875 m" in out and "K = [" in out and "open-loop poles" in out


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["info", "--model", "spong", "--r", "0.5"], "--r"),
        (["info", "--model", "wheeled", "--r", "-1"], "--r"),
        (["info", "--model", "wheeled", "--r", "abc"], "--r"),
        (["info", "--model", "nope"], "--model"),
        (["info"], "--model"),
        (["frobnicate"], "frobnicate"),
        ([], "COMMAND"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(argv, needle, capsys):
    assert main(argv) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], captured.err
    assert captured.out == ""


@pytest.mark.parametrize("given,expected", [(None, "1"), ("3", "3")])
def test_the_command_pins_openblas_to_one_thread_unless_set(given, expected):
    # the H-infinity synthesis rounds differently with OpenBLAS's thread count (docs/results.md):
    # the command sets one thread before numpy loads, and keeps a thread count the user set
    from jaxacrobot.drivers.provenance import BLAS_THREAD_VARIABLES

    env = {k: v for k, v in os.environ.items() if k not in BLAS_THREAD_VARIABLES}
    if given is not None:
        env["OPENBLAS_NUM_THREADS"] = given
    code = ("import contextlib, io, os, sys\n"
            "from jaxacrobot.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    status = main(['info', '--model', 'spong'])\n"
            "print(status, 'numpy' in sys.modules, os.environ.get('OPENBLAS_NUM_THREADS'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["0", "True", expected]


def test_python_dash_m_and_help():
    out = subprocess.run([sys.executable, "-m", "jaxacrobot", "info", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "--model" in out.stdout
    bad = subprocess.run([sys.executable, "-m", "jaxacrobot", "info", "--model", "x"], capture_output=True, text=True)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr and len(bad.stderr.strip().splitlines()) == 1


_TINY_MAP = """
[model]
preset = "spong"
[controller]
kind = "lqr"
[grid]
q1_deg = [-30, 30, 30]
q2_deg = [-30, 30, 30]
[criteria]
horizon_s = 2.0
"""


def _roa(tmp_path, name, env, *flags):
    out = tmp_path / name
    run = subprocess.run([sys.executable, "-m", "jaxacrobot", "roa", str(tmp_path / "tiny.toml"), "--out", str(out),
                          *flags], capture_output=True, text=True, env=env)
    assert run.returncode == 0, run.stderr[-2000:]
    doc = json.loads((out / "roa.json").read_text())
    return doc["count"], doc["converged"], doc["certificate"], doc["closed_loop_equilibrium"]


def test_the_command_keeps_its_programs_in_the_persistent_cache(tmp_path):
    # the suite runs with JAX_ENABLE_COMPILATION_CACHE=false (conftest); a user's command does not
    (tmp_path / "tiny.toml").write_text(_TINY_MAP)
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_ENABLE_COMPILATION_CACHE", "JAX_COMPILATION_CACHE_DIR")}
    env["JAXACROBOT_CACHE_DIR"] = str(tmp_path / "cache")
    xla = tmp_path / "cache" / "xla"
    cold = _roa(tmp_path, "cold", env)
    stored = sorted(p.name for p in xla.iterdir())
    assert stored, "the first command stored no program"
    warm = _roa(tmp_path, "warm", env)
    assert warm == cold  # a loaded program computes what a compiled one does
    assert sorted(p.name for p in xla.iterdir()) == stored  # nothing compiled again
    kept = {kind: sorted(p.name for p in (tmp_path / "cache" / "results" / kind).iterdir())
            for kind in ("certificate", "rest_point")}
    assert all(len(v) == 1 for v in kept.values())  # the warm command loaded them (drivers.memo)
    # --no-cache neither reads nor writes it; the user's own JAX setting wins over ours
    none = _roa(tmp_path, "none", {**env, "JAXACROBOT_CACHE_DIR": str(tmp_path / "other")}, "--no-cache")
    assert none == cold and not (tmp_path / "other" / "xla").exists() and not (tmp_path / "other" / "results").exists()
    mine = _roa(tmp_path, "mine", {**env, "JAX_COMPILATION_CACHE_DIR": str(tmp_path / "mine_xla")})
    assert mine == cold and any((tmp_path / "mine_xla").iterdir())
    assert sorted(p.name for p in xla.iterdir()) == stored


def test_outputs_are_staged_beside_out_and_a_file_in_its_place_is_refused(tmp_path):
    """``write_outputs`` and ``--save-samples`` share ``staging_folder``: a hidden folder beside
    ``--out``; a file where ``--out`` should be is a ValueError (the CLI: status 2) and nothing
    is written."""
    from jaxacrobot.drivers.output import staging_folder, write_outputs

    out = tmp_path / "run"
    tmp = staging_folder(out, "samples")
    assert tmp.parent == tmp_path and tmp.name.startswith(".run.samples-") and tmp.is_dir()
    write_outputs(out, {"a.json": b"{}", "maps/b.txt": b"x"})
    assert (out / "maps" / "b.txt").read_bytes() == b"x"
    assert sorted(p.name for p in tmp_path.iterdir()) == [tmp.name, "run"]  # write_outputs' own is gone
    blocker = tmp_path / "file"
    blocker.write_text("keep")
    for call in (lambda: staging_folder(blocker), lambda: write_outputs(blocker, {"a.json": b"{}"})):
        with pytest.raises(ValueError, match="^--out: .* exists and is not a directory"):
            call()
    assert blocker.read_text() == "keep"
    assert main(["volume", "experiments/configs/volume_spong.toml", "--out", str(blocker), "--save-samples"]) == 2
