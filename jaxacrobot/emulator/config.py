"""Emulator configs (TOML): the robot, its set point, faults, seed, duration, network.

```toml
name = "deploy_demo"
[model]
preset = "robot"            # the only preset with a pneumatic actuator
[setpoint]
q1_deg = 45.0               # the robot starts at rest at this balance point
[emulator]
dt = 0.001                  # s, control period
duration_s = 30.0           # s, robot time
seed = 0
pacing = "realtime"         # or "lockstep"
mode = "pneumatic"          # or "torque"
substeps = 4
q1_offset_deg = 0.0         # initial offset from the set point
q2_offset_deg = 0.0
[faults]                    # all optional, see jaxacrobot.emulator.core.Faults
loss = 0.02
push_at_s = 5.0
push_q1dot = 0.3            # rad/s
[network]
host = "127.0.0.1"
port = 47002                # the robot's (emulator's) port
runtime_port = 47001        # where the runtime listens
```
Unknown keys are errors (``ConfigError`` naming the key).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib

from jaxacrobot.config import ConfigError
from jaxacrobot.emulator.core import Faults

__all__ = ["EmulatorConfig", "load_emulator_config", "parse_emulator_config"]


@dataclasses.dataclass(frozen=True)
class EmulatorConfig:
    name: str = ""
    preset: str = "robot"
    q1_deg: float = 45.0
    dt: float = 1e-3
    duration_s: float = 10.0
    seed: int = 0
    pacing: str = "realtime"
    mode: str = "pneumatic"
    substeps: int = 4
    q1_offset_deg: float = 0.0
    q2_offset_deg: float = 0.0
    faults: Faults = Faults()
    host: str = "127.0.0.1"
    port: int = 47002
    runtime_port: int = 47001

    def robot(self):
        from jaxacrobot.model import robot

        return robot()

    def initial_state(self, p):
        """(6,) plant state at rest at the set point (plus the offsets), holding torque on."""
        import numpy as np

        from jaxacrobot.model.equilibria import equilibrium
        from jaxacrobot.model.robot import plant_state

        x4, tau = equilibrium(p, math.radians(self.q1_deg))
        x4 = np.asarray(x4, dtype=float).copy()
        x4[0] += math.radians(self.q1_offset_deg)
        x4[1] += math.radians(self.q2_offset_deg)
        return np.asarray(plant_state(p, "pneumatic", x4, tau))


def _num(key, v, lo=None, positive=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ConfigError(f"{key}: expected a finite number, got {v!r}")
    if positive and not v > 0:
        raise ConfigError(f"{key}: must be > 0, got {v!r}")
    if lo is not None and v < lo:
        raise ConfigError(f"{key}: must be >= {lo}, got {v!r}")
    return float(v)


def _int(key, v, lo=0):
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise ConfigError(f"{key}: expected an integer >= {lo}, got {v!r}")
    return int(v)


def _section(doc, name, allowed):
    t = doc.get(name, {})
    if not isinstance(t, dict):
        raise ConfigError(f"{name}: expected a table")
    for k in t:
        if k not in allowed:
            raise ConfigError(f"{name}.{k}: unknown key (allowed: {', '.join(allowed)})")
    return t


def parse_emulator_config(doc: dict) -> EmulatorConfig:
    """Validates a parsed TOML document."""
    for k in doc:
        if k not in ("name", "model", "setpoint", "emulator", "faults", "network"):
            raise ConfigError(f"{k}: unknown key")
    kw: dict = {}
    if "name" in doc:
        if not isinstance(doc["name"], str):
            raise ConfigError("name: expected a string")
        kw["name"] = doc["name"]
    m = _section(doc, "model", ("preset",))
    if m.get("preset", "robot") != "robot":
        raise ConfigError(f"model.preset: the emulator plays the pneumatic 'robot' preset, got {m['preset']!r}")
    s = _section(doc, "setpoint", ("q1_deg",))
    if "q1_deg" in s:
        kw["q1_deg"] = _num("setpoint.q1_deg", s["q1_deg"])
    e = _section(doc, "emulator", ("dt", "duration_s", "seed", "pacing", "mode", "substeps",
                                   "q1_offset_deg", "q2_offset_deg"))
    for key in ("dt", "duration_s"):
        if key in e:
            kw[key] = _num(f"emulator.{key}", e[key], positive=True)
    for key in ("q1_offset_deg", "q2_offset_deg"):
        if key in e:
            kw[key] = _num(f"emulator.{key}", e[key])
    if "seed" in e:
        kw["seed"] = _int("emulator.seed", e["seed"])
    if "substeps" in e:
        kw["substeps"] = _int("emulator.substeps", e["substeps"], 1)
    for key, choices in (("pacing", ("realtime", "lockstep")), ("mode", ("pneumatic", "torque"))):
        if key in e:
            if e[key] not in choices:
                raise ConfigError(f"emulator.{key}: expected one of {choices}, got {e[key]!r}")
            kw[key] = e[key]
    fields = [f.name for f in dataclasses.fields(Faults)]
    f = _section(doc, "faults", fields)
    fk = {}
    for key, v in f.items():
        fk[key] = _num(f"faults.{key}", v, lo=None if key == "push_q1dot" else 0.0)
    try:
        kw["faults"] = Faults(**fk)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    n = _section(doc, "network", ("host", "port", "runtime_port"))
    if "host" in n:
        if not isinstance(n["host"], str):
            raise ConfigError("network.host: expected a string")
        kw["host"] = n["host"]
    for key in ("port", "runtime_port"):
        if key in n:
            v = _int(f"network.{key}", n[key])
            if v > 65535:
                raise ConfigError(f"network.{key}: not a port number: {v}")
            kw[key] = v
    return EmulatorConfig(**kw)


def load_emulator_config(path) -> EmulatorConfig:
    """Reads and validates an emulator config file."""
    try:
        with open(path, "rb") as fh:
            doc = tomllib.load(fh)
    except OSError as err:
        raise ConfigError(f"{path}: {err.strerror}") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: {err}") from None
    return parse_emulator_config(doc)
