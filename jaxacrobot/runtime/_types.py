"""The runtime's message types: sensor frames in, commands out, and fault reasons.

These types are shared by the balance runtime, the hardware interfaces and the wire protocol.
They are plain tuples (``typing.NamedTuple``) because the control loop builds one of each per
step and a tuple is the cheapest immutable record Python has.
"""

import enum
from typing import NamedTuple


class SensorFrame(NamedTuple):
    """One sample of the robot's sensors.

    Attributes:
        t: sample time (s) on the sender's clock; must increase from frame to frame.
        q1: angle of link 1 from the horizontal ground line (rad), counter-clockwise positive.
        q2: angle of link 2 relative to link 1 (rad).
        p1: absolute pressure in cylinder chamber 1 (Pa).
        p2: absolute pressure in cylinder chamber 2 (Pa).
    """

    t: float
    q1: float
    q2: float
    p1: float
    p2: float


class Reason(enum.StrEnum):
    """Why a command was issued. ``OK`` for normal operation, anything else is a fault.

    The string values are stable and appear in logs; the wire code of each member is its index
    in :data:`REASON_CODES` and is equally stable (append new members at the end only).
    """

    OK = "ok"
    NONFINITE_SENSOR = "nonfinite_sensor"  # NaN or inf in a sensor value or the timestamp
    TIME_NOT_INCREASING = "time_not_increasing"  # frame time repeated or reversed
    STALE_FRAME = "stale_frame"  # gap since the previous frame > limits.max_frame_age_s
    Q1_LIMIT = "q1_limit"  # q1 outside [limits.q1_min, limits.q1_max]
    Q2_LIMIT = "q2_limit"  # q2 outside [limits.q2_min, limits.q2_max]
    PRESSURE_RANGE = "pressure_out_of_range"  # p1 or p2 outside [limits.p_min, limits.p_max]
    # NaN or +-inf in the controller's next state or torque (before saturation), or in the
    # valve command (before saturation): a diverged or overflowing controller / force law
    NONFINITE_COMMAND = "nonfinite_command"
    OVERRUN = "overrun"  # step wall time > limits.max_step_s
    EXCEPTION = "exception"  # step raised (malformed frame object, bug); see last_exception
    WATCHDOG = "watchdog"  # no valid sensor frame within the configured time
    HARDWARE = "hardware_fault"  # the hardware interface reported a fault
    SHUTDOWN = "shutdown"  # the loop runner stopped (end of run, SIGINT, SIGTERM)
    EXTERNAL = "external"  # tripped by the caller (BalanceRuntime.trip)
    # NaN or +-inf in another intermediate of a step: a rate estimate, the measured or desired
    # piston force, or the step clock's reading
    NONFINITE_INTERNAL = "nonfinite_internal"


#: Wire codes: ``REASON_CODES[code]`` is the reason, ``REASON_CODES.index(reason)`` its code.
REASON_CODES: tuple[Reason, ...] = tuple(Reason)


class Command(NamedTuple):
    """One actuator command.

    Attributes:
        valve: normalized servo-valve command in ``[-valve_max, valve_max]`` (dimensionless;
            +1 is full flow into chamber 1). In torque mode 0 while running.
        torque: commanded joint-2 torque (N m) in ``[-torque_max, torque_max]``; 0 when safe.
        safe: True when the runtime IS in its safe state (valve = ``valve_safe``, torque = 0),
            i.e. the command is a fault response, not a control action. Latched until reset.
        reason: :class:`Reason` for the command; ``Reason.OK`` when ``safe`` is False.
    """

    valve: float
    torque: float
    safe: bool
    reason: Reason


class Telemetry(NamedTuple):
    """Internal signals of the last successful step, for logging.

    Attributes:
        q1dot: filtered estimate of q1's rate (rad/s).
        q2dot: filtered estimate of q2's rate (rad/s).
        force: measured piston force ``P1 A1 - P2 A2 - P0 A0`` (N); NaN in torque mode.
        force_desired: desired piston force ``torque / J(q2)`` (N); NaN in torque mode.
    """

    q1dot: float
    q2dot: float
    force: float
    force_desired: float
