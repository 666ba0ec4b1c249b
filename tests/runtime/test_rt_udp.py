"""Wire protocol and UDP transport, on 127.0.0.1 with a peer socket in the test."""

from __future__ import annotations

import math
import socket
import struct
import time
import zlib

import pytest
from rt_helpers import FakeClock

from jaxacrobot.runtime import Command, Reason, SensorFrame, UdpConfig, UdpHardware
from jaxacrobot.runtime.udp import (
    COMMAND_FRAME_SIZE,
    MAGIC,
    SENSOR_FRAME_SIZE,
    FrameError,
    decode_command,
    decode_sensor,
    encode_command,
    encode_sensor,
    seq_newer,
)

FRAME = SensorFrame(12.5, 0.78, -0.3, 3.1e5, 2.4e5)


# ------------------------------------ codec --------------------------------------------------


def test_sensor_frame_layout_byte_by_byte():
    data = encode_sensor(7, FRAME)
    assert len(data) == SENSOR_FRAME_SIZE == 56
    assert data[0:4] == MAGIC == b"JXAC"
    assert data[4] == 1 and data[5] == 1 and data[6:8] == b"\0\0"
    assert struct.unpack_from("<I", data, 8) == (7,)
    assert struct.unpack_from("<5d", data, 12) == tuple(FRAME)
    assert struct.unpack_from("<I", data, 52) == (zlib.crc32(data[:52]),)
    assert decode_sensor(data) == (7, FRAME)


def test_command_frame_layout_byte_by_byte():
    cmd = Command(-0.25, 1.5, True, Reason.WATCHDOG)
    data = encode_command(2**32 + 3, 9.75, cmd)  # seq taken mod 2**32
    assert len(data) == COMMAND_FRAME_SIZE == 44
    assert data[0:4] == b"JXAC" and data[4] == 1 and data[5] == 2
    assert struct.unpack_from("<Id2d", data, 8) == (3, 9.75, -0.25, 1.5)
    assert data[36] == 1  # flags: bit 0 safe
    assert data[37] == list(Reason).index(Reason.WATCHDOG)
    assert struct.unpack_from("<I", data, 40) == (zlib.crc32(data[:40]),)
    assert decode_command(data) == (3, 9.75, cmd)
    assert decode_command(encode_command(0, 0.0, Command(0.1, 0.2, False, Reason.OK)))[2] == \
        Command(0.1, 0.2, False, Reason.OK)


def test_nonfinite_values_pass_through_the_codec():
    seq, f = decode_sensor(encode_sensor(1, SensorFrame(math.nan, math.inf, 0.0, 1.0, 2.0)))
    assert math.isnan(f.t) and f.q1 == math.inf


def _with_crc(body: bytes) -> bytes:
    return body + struct.pack("<I", zlib.crc32(body))


@pytest.mark.parametrize("kind,data", [
    ("bad_length", b"JXAC\x01\x01"),
    ("bad_length", _with_crc(encode_sensor(1, FRAME)[:-4] + b"\0")),
    ("bad_magic", b"JXAD" + encode_sensor(1, FRAME)[4:]),
    ("bad_version", _with_crc(b"JXAC\x02" + encode_sensor(1, FRAME)[5:-4])),
    ("bad_type", encode_command(1, 0.0, Command(0.0, 0.0, True, Reason.OK))),
    ("bad_crc", encode_sensor(1, FRAME)[:30] + b"\xff" + encode_sensor(1, FRAME)[31:]),
])
def test_decode_rejects(kind, data):
    with pytest.raises(FrameError) as info:
        decode_sensor(data)
    assert info.value.kind == kind


def test_decode_command_rejects_unknown_reason():
    body = encode_command(1, 0.0, Command(0.0, 0.0, True, Reason.OK))[:-4]
    body = body[:37] + bytes([200]) + body[38:]
    with pytest.raises(FrameError) as info:
        decode_command(_with_crc(body))
    assert info.value.kind == "bad_payload"


def test_sequence_wraparound():
    assert seq_newer(1, 0) and not seq_newer(0, 1) and not seq_newer(5, 5)
    assert seq_newer(0, 2**32 - 1) and seq_newer(3, 2**32 - 2)
    assert not seq_newer(2**32 - 1, 0)
    assert seq_newer(2**31 - 1, 0) and not seq_newer(2**31, 0)


# ------------------------------------ transport ----------------------------------------------


class Link:
    """A peer socket and a UdpHardware bound to ephemeral loopback ports."""

    def __init__(self, clock=None, **config):
        self.peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.peer.bind(("127.0.0.1", 0))
        self.peer.settimeout(2.0)
        port = self.peer.getsockname()[1]
        cfg = UdpConfig(bind_host="127.0.0.1", bind_port=0, peer_host="127.0.0.1",
                        peer_port=port, **config)
        kw = {} if clock is None else {"clock": clock}
        self.hw = UdpHardware(cfg, **kw)
        self.seq = 0

    def send(self, frame=FRAME, seq=None, raw=None, sock=None):
        if seq is None:
            self.seq += 1
            seq = self.seq
        data = raw if raw is not None else encode_sensor(seq, frame)
        (sock or self.peer).sendto(data, self.hw.address)

    def read(self, expect_total: int, timeout: float = 2.0):
        """read_sensors() until `expect_total` datagrams were handled (loopback is fast, but
        delivery is asynchronous)."""
        deadline = time.monotonic() + timeout
        got = None
        while True:
            f = self.hw.read_sensors()
            got = f if f is not None else got
            handled = self.hw.accepted + sum(self.hw.drops.values())
            if handled >= expect_total or time.monotonic() > deadline:
                return got
            time.sleep(0.001)

    def recv_command(self):
        data, _ = self.peer.recvfrom(2048)
        return decode_command(data)

    def close(self):
        self.hw.close()
        self.peer.close()


@pytest.fixture
def link():
    lk = Link()
    yield lk
    lk.close()


def _total(hw):
    return hw.accepted + sum(v for k, v in hw.drops.items() if k != "superseded")


def test_good_frames_and_commands(link):
    link.send(FRAME)
    assert link.read(1) == FRAME
    assert link.hw.accepted == 1 and not any(link.hw.drops.values())
    link.hw.write_command(Command(0.4, -1.2, False, Reason.OK))
    seq, t, cmd = link.recv_command()
    assert (seq, t, cmd) == (0, FRAME.t, Command(0.4, -1.2, False, Reason.OK))
    link.send(FRAME._replace(t=12.501))
    assert link.read(2).t == 12.501
    assert link.hw.read_sensors() is None  # nothing new


def test_malformed_frames_are_dropped_and_counted(link):
    good = encode_sensor(1, FRAME)
    bad = {
        "bad_length": good[:20],
        "bad_magic": b"XXXX" + good[4:],
        "bad_version": _with_crc(b"JXAC\x09" + good[5:-4]),
        "bad_type": encode_command(1, 0.0, Command(0.0, 0.0, True, Reason.OK)),
        "bad_crc": good[:-1] + bytes([good[-1] ^ 0xFF]),
    }
    for raw in bad.values():
        link.send(raw=raw)
    assert link.read(len(bad)) is None
    for kind in bad:
        assert link.hw.drops[kind] == 1, kind
    assert link.hw.accepted == 0


def test_wrong_peer_dropped(link):
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    try:
        link.send(sock=other)
        assert link.read(1) is None
        assert link.hw.drops["wrong_peer"] == 1
    finally:
        other.close()


def test_duplicate_and_out_of_order_dropped(link):
    link.send(seq=10)
    assert link.read(1) is not None
    link.send(seq=10)  # duplicate
    link.send(seq=9)  # older
    link.send(seq=10 - 2**31)  # more than half the sequence space behind: older
    assert link.read(4) is None
    assert link.hw.drops["duplicate"] == 1
    assert link.hw.drops["out_of_order"] == 2
    link.send(FRAME._replace(t=13.0), seq=11)
    assert link.read(5).t == 13.0


def test_sequence_wraps_around(link):
    link.send(seq=2**32 - 1)
    assert link.read(1) is not None
    link.send(FRAME._replace(t=12.6), seq=0)
    assert link.read(2).t == 12.6
    assert link.hw.accepted == 2 and not any(link.hw.drops.values())


def test_newest_of_a_burst_wins(link):
    for i in range(3):
        link.send(FRAME._replace(t=20.0 + i))
    time.sleep(0.05)  # loopback delivers at once on Linux; the wait is a margin
    f = link.hw.read_sensors()
    assert f.t == 22.0
    assert link.hw.drops["superseded"] == 2


def test_stale_frames_dropped():
    clock = FakeClock(start=50.0)
    lk = Link(clock=clock, max_age_s=0.02)
    try:
        lk.send(SensorFrame(1000.0, 0.7, 0.0, 3e5, 3e5))  # sender clock offset -950 s: fine
        assert lk.read(1) is not None
        clock.advance(0.001)
        lk.send(SensorFrame(1000.001, 0.7, 0.0, 3e5, 3e5))
        assert lk.read(2) is not None
        clock.advance(0.001)
        lk.send(SensorFrame(999.5, 0.7, 0.0, 3e5, 3e5))  # newer seq, but 0.5 s old
        assert lk.read(3) is None
        assert lk.hw.drops["stale"] == 1
        clock.advance(0.001)
        lk.send(SensorFrame(1000.003 - 0.005, 0.7, 0.0, 3e5, 3e5))  # 5 ms late: within 20 ms
        assert lk.read(4) is not None
        assert lk.hw.drops["stale"] == 1
    finally:
        lk.close()


def test_watchdog_goes_safe_and_latches():
    clock = FakeClock(start=10.0)
    lk = Link(clock=clock, watchdog_s=0.05, safe_valve=-0.2)
    try:
        assert lk.hw.read_sensors() is None
        clock.advance(1.0)  # not armed before the first frame
        assert lk.hw.read_sensors() is None and lk.hw.fault is None
        lk.send(FRAME)
        assert lk.read(1) is not None
        clock.advance(0.04)
        assert lk.hw.read_sensors() is None and lk.hw.fault is None
        clock.advance(0.02)  # 60 ms without a frame
        assert lk.hw.read_sensors() is None
        assert lk.hw.fault == Reason.WATCHDOG
        _, _, cmd = lk.recv_command()
        assert cmd == Command(-0.2, 0.0, True, Reason.WATCHDOG)
        # Latched: frames are not delivered, commands are replaced by the safe command.
        lk.send(FRAME._replace(t=13.0))
        time.sleep(0.02)
        assert lk.hw.read_sensors() is None
        lk.hw.write_command(Command(0.9, 3.0, False, Reason.OK))
        assert lk.recv_command()[2] == Command(-0.2, 0.0, True, Reason.WATCHDOG)
        lk.hw.reset()
        assert lk.hw.fault is None
        lk.send(FRAME._replace(t=14.0), seq=1)  # any sequence accepted after reset
        assert lk.read(3).t == 14.0
    finally:
        lk.close()


def test_nonfinite_command_never_sent(link):
    link.hw.write_command(Command(math.nan, 1.0, False, Reason.OK))
    assert link.recv_command()[2] == Command(0.0, 0.0, True, Reason.NONFINITE_COMMAND)


def test_go_safe_sends_safe_command(link):
    link.hw.go_safe()
    assert link.recv_command()[2] == Command(0.0, 0.0, True, Reason.EXTERNAL)
    link.hw.write_command(Command(0.5, 0.5, False, Reason.OK))
    assert link.recv_command()[2].safe
