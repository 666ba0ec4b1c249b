"""The hardware interface the loop runner drives.

Any object with these four members can stand in for the robot: the UDP transport
(:class:`~jaxacrobot.runtime.udp.UdpHardware`), an emulator, or an in-process fake in tests.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from ._types import Command, Reason, SensorFrame


@runtime_checkable
class Hardware(Protocol):
    """Sensor source and actuator sink of the balance loop.

    Methods must not block for longer than a small fraction of the loop period.
    """

    def read_sensors(self) -> SensorFrame | None:
        """The newest sensor frame that arrived since the last call, or None if none did."""
        ...

    def write_command(self, cmd: Command) -> None:
        """Sends one actuator command (valve, torque, safe flag, reason)."""
        ...

    def go_safe(self) -> None:
        """Puts the actuators in their safe state now and keeps them there until reset.

        Called by the loop runner on every shutdown path, before the final safe command.
        """
        ...

    @property
    def fault(self) -> Reason | None:
        """The interface's own latched fault (e.g. its watchdog), or None when healthy."""
        ...
