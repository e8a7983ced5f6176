"""The wire protocol's codec: CRC, framing, resynchronisation, payloads (no I/O)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from robot.motors import protocol as P


def test_crc16_check_value() -> None:
    assert P.crc16(b"123456789") == 0x29B1  # CRC-16/CCITT-FALSE catalogue check value
    assert P.crc16(b"") == 0xFFFF


def test_roundtrip_split_anywhere() -> None:
    frames = [P.encode(s, P.Cmd.SET_TARGETS, P.pack_counts(np.arange(10) * s)) for s in range(5)]
    stream = b"".join(frames)
    for cut in range(1, len(stream), 7):
        p = P.FrameParser()
        got = p.feed(stream[:cut]) + p.feed(stream[cut:])
        assert [g.seq for g in got] == list(range(5))
        assert all(isinstance(g, P.Packet) for g in got)


def test_corrupt_frame_rejected_next_frame_kept() -> None:
    good = P.encode(7, P.Cmd.PING, b"abc")
    bad = bytearray(P.encode(6, P.Cmd.PING, b"xyz"))
    bad[8] ^= 0x01  # payload byte
    p = P.FrameParser()
    got = p.feed(bytes(bad) + good)
    assert isinstance(got[0], P.BadFrame) and got[0].seq == 6
    assert got[-1] == P.Packet(7, P.Cmd.PING, b"abc")
    assert p.crc_errors == 1


def test_corrupt_length_does_not_swallow_following_frames() -> None:
    bad = bytearray(P.encode(1, P.Cmd.PING, b""))
    bad[2] = 0xFF  # length 0x..FF > any frame that follows
    bad[3] = 0x03  # 1023 bytes
    good = P.encode(2, P.Cmd.PING, b"ok")
    p = P.FrameParser()
    got = p.feed(bytes(bad) + good)
    got += p.feed(bytes(P.MAX_PAYLOAD + 16))  # line idle, zeros: the bogus frame completes and fails
    packets = [g for g in got if isinstance(g, P.Packet)]
    assert packets and packets[0].seq == 2


def test_payload_codecs() -> None:
    c = np.array([-5, 0, 7, 2**31 - 1, -(2**31)])
    assert np.array_equal(P.unpack_counts(P.pack_counts(c), 5), c)
    s = P.ServoState(P.Status.ESTOP | P.Status.FAULT, 123456, np.arange(6))
    s2 = P.unpack_state(P.pack_state(s), 6)
    assert s2.status == s.status and s2.device_time_ms == 123456 and np.array_equal(s2.positions, s.positions)
    info = P.FirmwareInfo(1, 10, 200, "emu")
    assert P.unpack_info(P.pack_info(info)) == info
    lo, hi = P.unpack_limits(P.pack_limits(np.array([1, 2]), np.array([3, 4])), 2)
    assert lo.tolist() == [1, 2] and hi.tolist() == [3, 4]


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400), st.binary(max_size=400), st.integers(0, 255), st.binary(max_size=40))
def test_garbage_never_raises_and_frames_survive(pre: bytes, post: bytes, seq: int, payload: bytes) -> None:
    p = P.FrameParser()
    frame = P.encode(seq, P.Cmd.PING, payload)
    got = p.feed(pre) + p.feed(frame) + p.feed(post) + p.feed(bytes(P.MAX_PAYLOAD + 16))
    assert any(isinstance(g, P.Packet) and g.seq == seq and g.payload == payload for g in got)


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=0, max_size=64))
def test_malformed_payloads_raise_valueerror_only(payload: bytes) -> None:
    for fn in (lambda: P.unpack_state(payload, 4), lambda: P.unpack_info(payload),
               lambda: P.unpack_counts(payload, 3), lambda: P.Packet(0, P.Cmd.NACK, payload).nack_info()):
        try:
            fn()
        except ValueError:
            pass
