"""Helpers shared by the test modules (not tests themselves)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from jaxacrobot.model import pneumatic as pn
from jaxacrobot.spec import ConfigError, load

_PARTS = {"linkage": pn.Linkage, "chambers": pn.Chambers, "loop": pn.ForceLoop}


def with_actuator(act: pn.PneumaticActuator | None = None, **fields) -> pn.PneumaticActuator:
    """``act`` (default: the example actuator) with fields of any of its parts replaced by name."""
    act = pn.PneumaticActuator() if act is None else act
    changes = {part: {} for part in _PARTS}
    for name, value in fields.items():
        part = next((p for p, cls in _PARTS.items() if name in {f.name for f in dataclasses.fields(cls)}), None)
        if part is None:
            raise TypeError(f"no actuator field {name!r}")
        changes[part][name] = value
    return dataclasses.replace(act, **{p: dataclasses.replace(getattr(act, p), **c)
                                       for p, c in changes.items() if c})


def central_differences(f, theta, T, lam, h):
    """d loss / d theta[i] by central differences of an evaluation ``f(theta, T, lam)``, per entry."""
    out = []
    for i in range(len(theta)):
        up = tuple(t + h if j == i else t for j, t in enumerate(theta))
        dn = tuple(t - h if j == i else t for j, t in enumerate(theta))
        out.append((float(f(up, T, lam).loss) - float(f(dn, T, lam).loss)) / (2 * h))
    return out


#: what jaxacrobot 0.1.0 computed for the shipped configs (tests/test_regression.py)
REGRESSION = json.loads((Path(__file__).parent / "data" / "regression.json").read_text())


def spong_certified(dt: float):
    """``(plant, controller, x_eq, certificate)``: Spong's Acrobot under Spong's LQR
    (fig2_spong_lqr) and its early-retirement certificate at step ``dt`` (5° band, no screen)."""
    import jax.numpy as jnp

    from jaxacrobot import model
    from jaxacrobot.control import StateFeedback
    from jaxacrobot.roa import certify

    plant = model.TorquePlant(model.spong())
    x_eq, u_eq = plant.set_point()
    c = StateFeedback(jnp.array([-242.52, -96.33, -104.59, -49.05]), x_eq, u_eq)
    return plant, c, np.asarray(x_eq), certify(plant, c, x_eq, dt=dt, tolerance_deg=5.0, directions=0)


def sha(bits) -> str:
    """A 16-hex-digit digest of a boolean map (row-major bits)."""
    return hashlib.sha256(np.packbits(np.asarray(bits, bool).ravel()).tobytes()).hexdigest()[:16]


def run_float32(code: str) -> None:
    """Run ``code`` in a fresh Python with x64 off and one host device; fail with its stderr."""
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    env["XLA_FLAGS"] = "--xla_force_host_platform_device_count=1"
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]


def assert_edit_names_key(cls, text: str, old: str, new: str, key: str) -> None:
    """Loading the TOML ``text`` into ``cls`` with (the first) ``old`` replaced by ``new`` raises a
    :class:`~jaxacrobot.spec.ConfigError` whose message starts with ``key``."""
    assert old in text
    with pytest.raises(ConfigError) as err:
        load(cls, tomllib.loads(text.replace(old, new, 1)))
    assert str(err.value).startswith(key), str(err.value)
