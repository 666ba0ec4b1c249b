"""Plays the pneumatic robot over the runtime's UDP wire protocol (uses JAX).

* :mod:`.plant`: the robot plant (:class:`~jaxacrobot.model.plant.RobotPlant`) RK4-stepped per period;
* :mod:`.core`: :class:`Emulator` (plant, sensor faults, the push), :class:`Link` (packet loss,
  duplication, reordering, delay), :class:`Faults`;
* :mod:`.server`: :func:`serve_udp` (real time or lockstep over UDP), :func:`run_inprocess`
  (lockstep closed loop with a :class:`~jaxacrobot.runtime.BalanceRuntime`, no sockets);
The ``jaxacrobot emulate`` config is :class:`jaxacrobot.drivers.emulate.EmulatorSpec`.
"""

from jaxacrobot.emulator.core import Emulator as Emulator
from jaxacrobot.emulator.core import Faults as Faults
from jaxacrobot.emulator.core import Link as Link
from jaxacrobot.emulator.plant import make_stepper as make_stepper
from jaxacrobot.emulator.server import run_inprocess as run_inprocess
from jaxacrobot.emulator.server import serve_udp as serve_udp
