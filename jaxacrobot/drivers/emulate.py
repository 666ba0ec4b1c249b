"""Play the robot over the runtime's UDP protocol: ``jaxacrobot emulate CONFIG``.

:class:`EmulatorSpec` is the config as domain objects::

    name = "deploy_demo"
    [model]
    preset = "robot"            # a model with a pneumatic actuator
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
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Literal

import numpy as np

from jaxacrobot.emulator.core import Emulator, Faults, Link
from jaxacrobot.emulator.server import serve_udp
from jaxacrobot.model.equilibria import SetPoint, equilibrium
from jaxacrobot.model.params import AcrobotParams
from jaxacrobot.model.plant import PneumaticPlant
from jaxacrobot.model.presets import PRESETS, robot
from jaxacrobot.spec import FieldError

__all__ = ["EmulatorOptions", "Network", "EmulatorSpec", "run_emulate"]


@dataclasses.dataclass(frozen=True)
class EmulatorOptions:
    """How the emulator runs (the config's ``[emulator]`` table).

    Attributes:
        dt: control period (s).
        duration_s: robot time to run (s).
        seed: random seed of the sensor noise (the link uses ``seed + 1``).
        pacing: ``"realtime"`` or ``"lockstep"`` (:func:`~jaxacrobot.emulator.serve_udp`).
        mode: ``"pneumatic"`` (the runtime sends valve commands) or ``"torque"``.
        substeps: RK4 steps per control period.
        q1_offset_deg, q2_offset_deg: initial offsets from the set point (deg).
    """

    dt: float = 1e-3
    duration_s: float = 10.0
    seed: int = 0
    pacing: Literal["realtime", "lockstep"] = "realtime"
    mode: Literal["pneumatic", "torque"] = "pneumatic"
    substeps: int = 4
    q1_offset_deg: float = 0.0
    q2_offset_deg: float = 0.0

    def __post_init__(self):
        for name in ("dt", "duration_s"):
            if not getattr(self, name) > 0:
                raise FieldError("EmulatorOptions", name, f"must be > 0, got {getattr(self, name)!r}")
        if self.seed < 0:
            raise FieldError("EmulatorOptions", "seed", f"expected an integer >= 0, got {self.seed!r}")
        if self.substeps < 1:
            raise FieldError("EmulatorOptions", "substeps", f"expected an integer >= 1, got {self.substeps!r}")


@dataclasses.dataclass(frozen=True)
class Network:
    """Where the emulator and the runtime talk (the config's ``[network]`` table)."""

    host: str = "127.0.0.1"
    port: int = 47002
    runtime_port: int = 47001

    def __post_init__(self):
        if not 0 <= self.port <= 65535:
            raise FieldError("Network", "port", f"not a port number: {self.port}")
        if not 0 < self.runtime_port <= 65535:
            raise FieldError("Network", "runtime_port", f"not a port number: {self.runtime_port}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class EmulatorSpec:
    """An emulated robot (see the module docstring for the TOML form)."""

    model: AcrobotParams = dataclasses.field(default_factory=robot, metadata={"presets": PRESETS})
    setpoint: SetPoint = SetPoint(45.0)
    emulator: EmulatorOptions = EmulatorOptions()
    faults: Faults = Faults()
    network: Network = Network()
    name: str = ""

    def __post_init__(self):
        if self.model.actuator is None:
            raise FieldError("", "model.preset", "the emulator plays the pneumatic robot (a model with an actuator)")
        if self.setpoint.q1_deg is None:
            raise FieldError("", "setpoint.q1_deg", "required (the robot's balance point, e.g. 45)")

    def initial_state(self) -> np.ndarray:
        """(6,) plant state at rest at the set point (plus the offsets), holding torque on."""
        p = self.model
        x4, tau = equilibrium(p, math.radians(self.setpoint.q1_deg))
        x4 = np.asarray(x4, dtype=float).copy()
        x4[0] += math.radians(self.emulator.q1_offset_deg)
        x4[1] += math.radians(self.emulator.q2_offset_deg)
        return np.asarray(PneumaticPlant(p).lift(x4, tau))

    def emulator_for(self) -> tuple[Emulator, Link]:
        """The emulated robot and its network link."""
        e = self.emulator
        emu = Emulator(self.model, self.initial_state(), e.dt, mode=e.mode, faults=self.faults, seed=e.seed,
                       substeps=e.substeps)
        return emu, Link(self.faults, np.random.default_rng(e.seed + 1))


def run_emulate(spec: EmulatorSpec, *, on_ready: Callable | None = None) -> dict:
    """Play the robot over UDP until ``spec.emulator.duration_s``; returns :func:`serve_udp`'s result."""
    emu, link = spec.emulator_for()
    emu.warm_up()  # jit-compile before the handshake
    n = spec.network
    return serve_udp(emu, link, bind=(n.host, n.port), peer=(n.host, n.runtime_port),
                     duration_s=spec.emulator.duration_s, pacing=spec.emulator.pacing, on_ready=on_ready)
