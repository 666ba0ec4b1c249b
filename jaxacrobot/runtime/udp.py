"""UDP transport: the runtime's wire protocol and a :class:`Hardware` that speaks it.

Every datagram is one frame, little-endian, with a CRC-32 over all bytes before it::

    offset size type  field
    0      4    bytes magic  b"JXAC"
    4      1    u8    protocol version (1)
    5      1    u8    message type: 1 = sensor (robot -> runtime), 2 = command (runtime -> robot)
    6      2    u16   reserved, sent as 0, ignored on receipt
    8      4    u32   sequence number, per sender, +1 per frame, wraps 2**32 - 1 -> 0
    12     8    f64   timestamp (s)
    20     ...        payload
    -4     4    u32   CRC-32 (zlib.crc32, IEEE 802.3) of bytes [0, len - 4)

    sensor payload (frame length 56):  20 q1 f64 (rad), 28 q2 f64 (rad), 36 p1 f64 (Pa abs),
                                       44 p2 f64 (Pa abs); timestamp = sample time t
    command payload (frame length 44): 20 valve f64, 28 torque f64 (N m), 36 flags u8
                                       (bit 0 = safe), 37 reason u8 (index in REASON_CODES),
                                       38 reserved u16 (0); timestamp = t of the newest
                                       accepted sensor frame (0.0 before the first)

``docs/runtime.md`` has the same table. :func:`encode_sensor`, :func:`decode_sensor`,
:func:`encode_command` and :func:`decode_command` are the reference encoder/decoder.
"""

from __future__ import annotations

import dataclasses
import math
import socket
import struct
import time
import zlib
from collections.abc import Callable

from ._types import REASON_CODES, Command, Reason, SensorFrame

MAGIC = b"JXAC"
PROTOCOL_VERSION = 1
MSG_SENSOR = 1
MSG_COMMAND = 2

_SENSOR = struct.Struct("<4sBBHId4d")  # header (20) + q1, q2, p1, p2
_COMMAND = struct.Struct("<4sBBHId2dBBH")  # header (20) + valve, torque, flags, reason, reserved
_CRC = struct.Struct("<I")
SENSOR_FRAME_SIZE = _SENSOR.size + 4  # 56 bytes
COMMAND_FRAME_SIZE = _COMMAND.size + 4  # 44 bytes
_HEADER_SIZE = 20
_SEQ_MOD = 1 << 32
_SAFE_BIT = 0x01

#: Kinds of dropped datagrams, as counted in :attr:`UdpHardware.drops`.
DROP_KINDS = (
    "wrong_peer",  # sender address is not the configured peer
    "bad_length",  # shorter than a header, or not the size of its message type
    "bad_magic",
    "bad_version",
    "bad_type",  # not a sensor frame
    "bad_crc",
    "bad_payload",  # undefined reason code (command frames only)
    "duplicate",  # same sequence number as the last accepted frame
    "out_of_order",  # sequence number older than the last accepted one (mod 2**32)
    "stale",  # older than max_age_s by the sender-clock estimate
    "superseded",  # valid, but a newer valid frame arrived in the same read
)


class FrameError(ValueError):
    """A datagram is not a valid frame.

    Attributes:
        kind: one of :data:`DROP_KINDS` (``bad_length``, ``bad_magic``, ...).
    """

    def __init__(self, kind: str, message: str):
        super().__init__(f"{kind}: {message}")
        self.kind = kind


def _seal(body: bytes) -> bytes:
    return body + _CRC.pack(zlib.crc32(body))


def _open(data: bytes, msg_type: int, size: int) -> None:
    """Checks length, magic, version, type and CRC of a frame of the given type."""
    if len(data) < _HEADER_SIZE + 4:
        raise FrameError("bad_length", f"{len(data)} bytes is shorter than a header")
    if data[0:4] != MAGIC:
        raise FrameError("bad_magic", f"magic {bytes(data[0:4])!r} != {MAGIC!r}")
    if data[4] != PROTOCOL_VERSION:
        raise FrameError("bad_version", f"version {data[4]} != {PROTOCOL_VERSION}")
    if data[5] != msg_type:
        raise FrameError("bad_type", f"message type {data[5]} != {msg_type}")
    if len(data) != size:
        raise FrameError("bad_length", f"{len(data)} bytes, message type {msg_type} has {size}")
    (crc,) = _CRC.unpack_from(data, size - 4)
    if zlib.crc32(memoryview(data)[: size - 4]) != crc:
        raise FrameError("bad_crc", "CRC-32 mismatch")


def encode_sensor(seq: int, frame: SensorFrame) -> bytes:
    """Encodes a sensor frame (robot -> runtime).

    Args:
        seq: sequence number, taken mod 2**32.
        frame: ``SensorFrame(t, q1, q2, p1, p2)``; ``t`` becomes the timestamp.

    Returns:
        56 bytes.
    """
    t, q1, q2, p1, p2 = frame
    body = _SENSOR.pack(
        MAGIC, PROTOCOL_VERSION, MSG_SENSOR, 0, seq % _SEQ_MOD, t, q1, q2, p1, p2
    )
    return _seal(body)


def decode_sensor(data: bytes) -> tuple[int, SensorFrame]:
    """Decodes a sensor frame.

    Args:
        data: one datagram.

    Returns:
        ``(seq, SensorFrame(t, q1, q2, p1, p2))``; values are passed through unchecked (a NaN
        reading is the runtime's to judge).

    Raises:
        FrameError: malformed; ``kind`` says how.
    """
    _open(data, MSG_SENSOR, SENSOR_FRAME_SIZE)
    _, _, _, _, seq, t, q1, q2, p1, p2 = _SENSOR.unpack_from(data)
    return seq, SensorFrame(t, q1, q2, p1, p2)


def encode_command(seq: int, t: float, cmd: Command) -> bytes:
    """Encodes a command frame (runtime -> robot).

    Args:
        seq: sequence number, taken mod 2**32.
        t: timestamp: the ``t`` of the sensor frame the command answers (s).
        cmd: the command.

    Returns:
        44 bytes.
    """
    valve, torque, safe, reason = cmd
    body = _COMMAND.pack(
        MAGIC, PROTOCOL_VERSION, MSG_COMMAND, 0, seq % _SEQ_MOD, t, valve, torque,
        _SAFE_BIT if safe else 0, REASON_CODES.index(reason), 0,
    )
    return _seal(body)


def decode_command(data: bytes) -> tuple[int, float, Command]:
    """Decodes a command frame.

    Args:
        data: one datagram.

    Returns:
        ``(seq, t, Command(valve, torque, safe, reason))``.

    Raises:
        FrameError: malformed (``bad_payload`` for an undefined reason code).
    """
    _open(data, MSG_COMMAND, COMMAND_FRAME_SIZE)
    _, _, _, _, seq, t, valve, torque, flags, code, _ = _COMMAND.unpack_from(data)
    if code >= len(REASON_CODES):
        raise FrameError("bad_payload", f"undefined reason code {code}")
    return seq, t, Command(valve, torque, bool(flags & _SAFE_BIT), REASON_CODES[code])


def seq_newer(seq: int, last: int) -> bool:
    """Whether ``seq`` is newer than ``last`` in u32 serial-number arithmetic (RFC 1982):
    newer means ahead by 1 .. 2**31 - 1, so 0 is newer than 2**32 - 1."""
    return 0 < (seq - last) % _SEQ_MOD < (1 << 31)


@dataclasses.dataclass(frozen=True)
class UdpConfig:
    """Addresses and timing of the UDP transport (IPv4).

    Attributes:
        bind_host: local address to bind (loopback unless the robot is elsewhere).
        bind_port: local port; 0 picks a free one (see :attr:`UdpHardware.address`).
        peer_host: the only address datagrams are accepted from, and commands go to.
        peer_port: the peer's port (exact match required).
        watchdog_s: go safe when no valid sensor frame arrived for this long (s); armed by
            the first valid frame.
        max_age_s: drop frames older than this (s), age measured against the sender's clock
            through a minimum-delay offset estimate (clocks need not be synchronized).
        clock_drift: largest relative rate difference between the two clocks that the offset
            estimate tolerates (dimensionless, e.g. 1e-4 = 100 ppm).
        safe_valve: valve command sent in the safe state (use the artifact's valve_safe).
        max_drain: most datagrams read per :meth:`UdpHardware.read_sensors` call.
    """

    bind_host: str = "127.0.0.1"
    bind_port: int = 47001
    peer_host: str = "127.0.0.1"
    peer_port: int = 47002
    watchdog_s: float = 0.05
    max_age_s: float = 0.02
    clock_drift: float = 1e-4
    safe_valve: float = 0.0
    max_drain: int = 64

    def __post_init__(self):
        for name in ("watchdog_s", "max_age_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"UdpConfig.{name} must be > 0")
        if not 0 <= self.clock_drift < 0.01:
            raise ValueError("UdpConfig.clock_drift must be in [0, 0.01)")
        if not (math.isfinite(self.safe_valve) and abs(self.safe_valve) <= 1):
            raise ValueError("UdpConfig.safe_valve must be in [-1, 1]")
        if self.max_drain < 1:
            raise ValueError("UdpConfig.max_drain must be >= 1")


class UdpHardware:
    """The robot over UDP: sensor frames in, command frames out (see the module docstring).

    Only datagrams from ``(peer_host, peer_port)`` are considered; each is checked for length,
    magic, version, type, CRC, sequence (duplicate, out of order) and age (stale), and every
    drop is counted by kind in :attr:`drops`. :meth:`read_sensors` drains the socket and
    returns the newest valid frame. The watchdog (checked in every :meth:`read_sensors`) sends
    the safe command and latches :attr:`fault` when no valid frame arrived for ``watchdog_s``;
    while latched, no frames are delivered and every command sent is the safe command.

    Args:
        config: addresses and timing.
        clock: monotonic clock (s) for the watchdog and frame ages.
    """

    def __init__(self, config: UdpConfig = UdpConfig(), *,
                 clock: Callable[[], float] = time.monotonic):
        self.config = config
        self._clock = clock
        self._peer = (socket.gethostbyname(config.peer_host), int(config.peer_port))
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setblocking(False)
            self._sock.bind((config.bind_host, config.bind_port))
        except BaseException:
            self._sock.close()
            raise
        self.drops: dict[str, int] = dict.fromkeys(DROP_KINDS, 0)
        self.accepted = 0
        self.sent = 0
        self._tx_seq = 0
        self.reset()

    # ----------------------------------------------------------------------------------------

    @property
    def address(self) -> tuple[str, int]:
        """The bound local (host, port)."""
        return self._sock.getsockname()

    @property
    def peer(self) -> tuple[str, int]:
        """The peer (ip, port) datagrams are accepted from and commands sent to."""
        return self._peer

    @property
    def fault(self) -> Reason | None:
        """``Reason.WATCHDOG`` once the watchdog tripped (until :meth:`reset`), else None."""
        return self._fault

    def reset(self) -> None:
        """Re-arms: clears the watchdog fault and forced safe state, forgets sequence and clock
        offset (the next valid frame is accepted whatever its sequence number)."""
        self._fault: Reason | None = None
        self._safe_reason: Reason | None = None
        self._last_seq: int | None = None
        self._last_valid: float | None = None
        self._last_t = 0.0
        self._offset: float | None = None
        self._offset_at = 0.0

    def close(self) -> None:
        """Closes the socket."""
        self._sock.close()

    def __enter__(self) -> UdpHardware:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ----------------------------------------------------------------------------------------

    def _accept_age(self, t: float, now: float) -> bool:
        """Minimum-delay clock-offset filter: offset = min over frames of (now - t), allowed to
        grow at ``clock_drift``; a frame's age is its delay beyond that minimum."""
        delay = now - t
        if not math.isfinite(delay):
            return True  # a non-finite timestamp goes to the runtime, which goes safe on it
        if self._offset is None:
            est = delay
        else:
            est = min(self._offset + self.config.clock_drift * (now - self._offset_at), delay)
        if delay - est > self.config.max_age_s:
            return False
        self._offset = est
        self._offset_at = now
        return True

    def read_sensors(self) -> SensorFrame | None:
        """Drains the socket; returns the newest valid sensor frame, or None.

        Returns None while the watchdog fault or forced safe state is latched.
        """
        best = None
        drops = self.drops
        peer = self._peer
        for _ in range(self.config.max_drain):
            try:
                data, addr = self._sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:  # ICMP from an earlier send; not a frame
                continue
            if addr[0] != peer[0] or addr[1] != peer[1]:
                drops["wrong_peer"] += 1
                continue
            try:
                seq, frame = decode_sensor(data)
            except FrameError as e:
                drops[e.kind] += 1
                continue
            last = self._last_seq
            if last is not None and not seq_newer(seq, last):
                drops["duplicate" if seq == last else "out_of_order"] += 1
                continue
            if not self._accept_age(frame.t, self._clock()):
                drops["stale"] += 1
                continue
            self._last_seq = seq
            if best is not None:
                drops["superseded"] += 1
            best = frame
        now = self._clock()
        if best is not None:
            self._last_valid = now
            self._last_t = best.t
            self.accepted += 1
        elif (
            self._fault is None
            and self._last_valid is not None
            and now - self._last_valid > self.config.watchdog_s
        ):
            self._fault = Reason.WATCHDOG
            self.go_safe(Reason.WATCHDOG)
        if self._fault is not None or self._safe_reason is not None:
            return None
        return best

    def _send(self, cmd: Command) -> None:
        data = encode_command(self._tx_seq, self._last_t if math.isfinite(self._last_t) else 0.0,
                              cmd)
        self._tx_seq = (self._tx_seq + 1) % _SEQ_MOD
        try:
            self._sock.sendto(data, self._peer)
            self.sent += 1
        except (BlockingIOError, ConnectionRefusedError):
            pass  # best effort: UDP gives no delivery guarantee anyway

    def write_command(self, cmd: Command) -> None:
        """Sends a command; the safe command instead while the safe state is latched or when
        the command is not finite."""
        valve, torque, safe, reason = cmd
        forced = self._safe_reason
        if forced is not None or not (math.isfinite(valve) and math.isfinite(torque)):
            cmd = Command(self.config.safe_valve, 0.0, True,
                          reason if safe else (forced or Reason.NONFINITE_COMMAND))
        self._send(cmd)

    def go_safe(self, reason: Reason = Reason.EXTERNAL) -> None:
        """Sends the safe command and latches the safe state until :meth:`reset`.

        Args:
            reason: carried by the safe command (kept from the first call while latched).
        """
        if self._safe_reason is None:
            self._safe_reason = reason
        self._send(Command(self.config.safe_valve, 0.0, True, self._safe_reason))
