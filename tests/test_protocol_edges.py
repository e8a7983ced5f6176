"""Edge cases and exact values of robot/motors/protocol.py that its main tests left open:
each test here kills mutants that survived them (scripts/mutation.sh; docs/mutation.md)."""

from __future__ import annotations

import struct
import warnings

import numpy as np
import pytest

from robot.motors import protocol as P


def _frame(seq: int, cmd: int, payload: bytes) -> bytes:
    """A frame built by hand from docs/protocol.md (sync, len u16 LE, seq, cmd, payload, CRC u16 LE over
    len..payload), with a bitwise CRC-16/CCITT-FALSE written independently of the module's table."""
    body = struct.pack("<HBB", len(payload), seq, cmd) + payload
    crc = 0xFFFF
    for b in body:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return b"\xa5\x5a" + body + struct.pack("<H", crc)


def test_crc_table_is_the_bitwise_crc_of_each_byte() -> None:
    """The lookup table, entry by entry, against the bitwise CRC of one byte from a zero register (catches
    a wrong shift, polynomial, top-bit test or mask in the table's construction)."""
    table = P._crc_table()
    want = []
    for b in range(256):
        c = b << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x1021) & 0xFFFF if c & 0x8000 else (c << 1) & 0xFFFF
        want.append(c)
    assert table == want
    assert table[:3] == [0x0000, 0x1021, 0x2042] and table[0x80] == 0x9188 and table[255] == 0x1EF0


def test_encode_exact_bytes_default_payload_and_the_size_limit() -> None:
    """A frame with no payload has len 0 (a non-empty default payload shows); a payload of exactly
    MAX_PAYLOAD bytes is allowed, one more is refused with a message naming both sizes."""
    assert P.encode(0x37, P.Cmd.READ_STATE) == _frame(0x37, 0x11, b"")
    assert P.encode(0x37, P.Cmd.READ_STATE)[:6] == b"\xa5\x5a\x00\x00\x37\x11"
    big = bytes(range(256)) * 4  # 1024 bytes
    assert P.encode(9, P.Cmd.PING, big) == _frame(9, 0x01, big)
    with pytest.raises(ValueError, match=r"^payload of 1025 bytes exceeds 1024$"):
        P.encode(9, P.Cmd.PING, big + b"!")


def test_parser_decodes_a_max_payload_frame() -> None:
    """A len field of exactly MAX_PAYLOAD is a frame, not line noise (catches ``>=`` for ``>``)."""
    big = bytes(reversed(range(256))) * 4
    p = P.FrameParser()
    assert p.feed(_frame(200, 0x01, big)) == [P.Packet(200, 0x01, big)]
    assert (p.frames, p.garbage_bytes, p.crc_errors, p.pending) == (1, 0, 0, 0)


def test_parser_counters_count_from_zero_and_accumulate() -> None:
    """frames / garbage_bytes / crc_errors start at 0 and add up over calls (catches ``=`` or ``-=``
    for ``+=``, a start at 1, a step of 2). Garbage before a sync pattern is counted byte for byte."""
    p = P.FrameParser()
    assert (p.frames, p.garbage_bytes, p.crc_errors, p.pending) == (0, 0, 0, 0)
    a, b, c = _frame(1, 0x01, b"x"), _frame(2, 0x11, b""), _frame(3, 0x02, b"yz")
    assert p.feed(b"\x01\x02\x03" + a) == [P.Packet(1, 0x01, b"x")]
    assert (p.frames, p.garbage_bytes) == (1, 3)
    assert p.feed(b"\x04\x05" + b + c) == [P.Packet(2, 0x11, b""), P.Packet(3, 0x02, b"yz")]
    assert (p.frames, p.garbage_bytes, p.crc_errors, p.pending) == (3, 5, 0, 0)


def test_parser_garbage_without_sync_keeps_only_a_trailing_first_sync_byte() -> None:
    """No sync pattern in the buffer: every byte is garbage except a last 0xA5, which may start the
    next frame (catches a kept byte that is not 0xA5, two bytes kept, the wrong byte tested)."""
    p = P.FrameParser()
    assert p.feed(b"\x00\x01\x5a") == []
    assert (p.garbage_bytes, p.pending) == (3, 0)  # nothing kept: the last byte is not 0xA5
    assert p.feed(b"\x10\x11\xa5") == []
    assert (p.garbage_bytes, p.pending) == (5, 1)  # 0xA5 held back
    frame = _frame(4, 0x01, b"ok")
    assert p.feed(frame[1:]) == [P.Packet(4, 0x01, b"ok")]  # the held 0xA5 completes the sync
    assert (p.garbage_bytes, p.pending, p.frames) == (5, 0, 1)
    q = P.FrameParser()
    assert q.feed(b"\x5a\xa5\xa5") == []  # 0xA5 0xA5 is not a sync: one A5 is garbage, the last kept
    assert (q.garbage_bytes, q.pending) == (2, 1)


def test_parser_length_above_max_drops_one_byte_and_rescans_at_once() -> None:
    """A header whose len exceeds MAX_PAYLOAD costs its first sync byte only; the scan goes on in the
    same call, so the frame behind it comes out now (catches ``break`` for ``continue``, two bytes
    dropped, the garbage count set or lowered). A bare 6-byte header is examined, not waited on."""
    p = P.FrameParser()
    bogus = b"\xa5\x5a\x01\x04\x07\x01"  # len 1025
    good = _frame(8, 0x11, b"\x09")
    assert p.feed(bogus + good) == [P.Packet(8, 0x11, b"\x09")]
    assert (p.garbage_bytes, p.pending, p.frames, p.crc_errors) == (6, 0, 1, 0)
    q = P.FrameParser()
    assert q.feed(b"\xa5\x5a\xff\xff\x00\x00") == []  # exactly HEADER_SIZE bytes, len 0xFFFF
    assert (q.garbage_bytes, q.pending) == (6, 0)
    assert q.feed(b"\xa5\x5a\xff\xff\x00\x00") == []
    assert (q.garbage_bytes, q.pending) == (12, 0)


def test_parser_crc_failures_count_each_and_drop_one_byte() -> None:
    """Each failed CRC is one BadFrame and one crc_error; only the first sync byte is dropped, the rest
    rescanned as garbage (catches ``crc_errors = 1``, the garbage count set, lowered or stepped by 2,
    two bytes dropped)."""
    bad1 = bytearray(_frame(5, 0x10, b"\x01\x02"))
    bad1[-1] ^= 0xFF
    bad2 = bytearray(_frame(6, 0x12, b""))
    bad2[-2] ^= 0x01
    good = _frame(7, 0x14, b"")
    p = P.FrameParser()
    got = p.feed(bytes(bad1) + bytes(bad2) + good)
    assert got == [P.BadFrame(5, 0x10), P.BadFrame(6, 0x12), P.Packet(7, 0x14, b"")]
    assert (p.crc_errors, p.frames, p.pending) == (2, 1, 0)
    assert p.garbage_bytes == len(bad1) + len(bad2)  # 10 + 8: every byte of both bad frames


def test_resync_drops_an_incomplete_head_and_decodes_what_hides_behind() -> None:
    """After an idle line the stuck frame at the head is noise: resync drops it byte by byte, returns the
    frames behind it and leaves the buffer empty (resync had no test)."""
    stuck = b"\xa5\x5a\x00\x02\x01\x01"  # len 512: waits for bytes that never come
    a, b = _frame(10, 0x01, b"abc"), _frame(11, 0x13, b"\x14\x00")
    p = P.FrameParser()
    assert p.feed(stuck + a + b) == []
    assert p.pending == len(stuck) + len(a) + len(b)
    assert p.resync() == [P.Packet(10, 0x01, b"abc"), P.Packet(11, 0x13, b"\x14\x00")]
    assert (p.pending, p.garbage_bytes, p.frames, p.crc_errors) == (0, 6, 2, 0)
    assert p.resync() == [] and p.garbage_bytes == 6
    r = P.FrameParser()  # two stuck heads: resync's frames come from two rescans, all of them kept
    assert r.feed(stuck + a + stuck + b) == []
    assert r.resync() == [P.Packet(10, 0x01, b"abc"), P.Packet(11, 0x13, b"\x14\x00")]  # catches out = for out +=
    assert (r.pending, r.garbage_bytes, r.frames) == (0, 12, 2)
    q = P.FrameParser()  # trailing bytes that are no frame: all garbage, buffer empty
    assert q.feed(b"\x33" + stuck[:5]) == []
    assert (q.garbage_bytes, q.pending) == (1, 5)
    assert q.resync() == []
    assert (q.garbage_bytes, q.pending) == (6, 0)


def test_nack_info_short_payload_and_error_type() -> None:
    """A NACK shorter than 2 bytes reads as (-1, 0); a known error code comes back as the Err member
    itself (an IntEnum compares equal to its int, so the identity is what shows a lost conversion)."""
    assert P.Packet(1, P.Cmd.NACK, b"").nack_info() == (-1, 0)
    req, err = P.Packet(1, P.Cmd.NACK, b"\x14").nack_info()
    assert (req, err) == (-1, 0) and type(err) is int
    req, err = P.Packet(2, P.Cmd.NACK, b"\x10\x04").nack_info()
    assert req == 0x10 and err is P.Err.ESTOPPED
    req, err = P.Packet(3, P.Cmd.NACK, b"\x12\x63").nack_info()
    assert (req, err) == (0x12, 99) and type(err) is int


def test_pack_counts_saturates_without_overflow_or_warning() -> None:
    """Counts beyond int32 saturate to its bounds, from float32 input too, with no invalid-cast warning
    (catches a lost or widened clip bound: the cast would wrap or warn; a lost float64 conversion:
    float32 rounds 2**31 - 1 up to 2**31, which overflows)."""
    lo, hi = -(2**31), 2**31 - 1
    want = struct.pack("<6i", hi, lo, hi, lo, -7, 8)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert P.pack_counts(np.array([3e9, -3e9, 2**40, -(2**40), -7.4, 7.6])) == want
        assert P.pack_counts(np.array([3e9, -3e9, 1e12, -1e12, -7.4, 7.6], dtype=np.float32)) == want
        assert P.pack_counts([2.5, -2.5, 3.5]) == struct.pack("<3i", 2, -2, 4)  # round half to even


def test_pack_limits_single_rack_as_scalars() -> None:
    """One rack's limits given as 0-d values pack as (lo, hi) (catches stacking on axis +1: a 0-d stack
    has no axis 1); and the interleaving of several racks exactly."""
    assert P.pack_limits(np.array(-30), np.array(45)) == struct.pack("<2i", -30, 45)
    assert P.pack_limits(np.array([1, 2, 3]), np.array([10, 20, 30])) == struct.pack("<6i", 1, 10, 2, 20, 3, 30)


def test_unpack_counts_dtype_and_length_message() -> None:
    """Counts come back as int64 (catches astype(None) → float64); a wrong length names the sizes."""
    c = P.unpack_counts(struct.pack("<3i", -(2**31), 5, 2**31 - 1), 3)
    assert c.dtype == np.int64 and c.tolist() == [-(2**31), 5, 2**31 - 1]
    with pytest.raises(ValueError, match=r"^expected 12 bytes of counts, got 11$"):
        P.unpack_counts(bytes(11), 3)


def test_unpack_state_length_message() -> None:
    """A state payload of the wrong size names its size and the expected one (5 + 4 × n_racks)."""
    with pytest.raises(ValueError, match=r"^state payload of 20 bytes, expected 21$"):
        P.unpack_state(bytes(20), 4)
    with pytest.raises(ValueError, match=r"^state payload of 9 bytes, expected 17$"):
        P.unpack_state(bytes(9), 3)


def test_info_name_non_ascii_truncation_and_header_only() -> None:
    """The name is ASCII with "?" for what is not (encode) and U+FFFD for bytes above 0x7F (decode), cut to
    64 bytes; a payload of just the 5-byte head is valid with an empty name; shorter is refused with its
    size (catches a strict codec, an unknown error handler, [:65], ``<=`` for ``<``, a lost message)."""
    info = P.FirmwareInfo(3, 12, 250, "sérvo-ç")
    assert P.pack_info(info) == struct.pack("<BHH", 3, 12, 250) + b"s?rvo-?"
    long = P.FirmwareInfo(1, 2, 40, "".join(chr(ord("a") + i % 26) for i in range(70)))
    packed = P.pack_info(long)
    assert len(packed) == 5 + 64 and packed[5:] == long.name[:64].encode()
    assert P.unpack_info(struct.pack("<BHH", 2, 7, 100)) == P.FirmwareInfo(2, 7, 100, "")
    assert P.unpack_info(struct.pack("<BHH", 2, 7, 100) + b"ok\xff") == P.FirmwareInfo(2, 7, 100, "ok\ufffd")
    with pytest.raises(ValueError, match=r"^info payload of 4 bytes is too short$"):
        P.unpack_info(b"\x01\x02\x03\x04")
