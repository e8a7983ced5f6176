"""The host ↔ servo-controller wire protocol (docs/protocol.md is the normative text).

Every message, in both directions, is one frame::

    +------+------+---------+-----+-----+-----------+---------+
    | 0xA5 | 0x5A | len u16 | seq | cmd | payload   | crc u16 |
    +------+------+---------+-----+-----+-----------+---------+

``len`` is the payload length (little endian), ``crc`` is CRC-16/CCITT-FALSE (poly 0x1021,
init 0xFFFF) over ``len .. payload``. The host numbers each new request with ``seq``
(wrapping u8; a retry reuses it); the controller answers every frame it can decode with an
ACK (``cmd | 0x80``, same ``seq``) or a NACK (``cmd 0xFF``, payload ``[request cmd, error]``).
The controller never speaks unprompted. This module is pure: no I/O, no robot imports, so
the host link (:mod:`robot.motors.transport`) and the emulator (:mod:`robot.motors.emulator`)
share one codec.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass

import numpy as np

SYNC = b"\xa5\x5a"
HEADER = struct.Struct("<HBB")  # len, seq, cmd (after the two sync bytes)
HEADER_SIZE = len(SYNC) + HEADER.size  # 6
CRC_SIZE = 2
MAX_PAYLOAD = 1024  # bytes; a longer len field is treated as line noise
PROTOCOL_VERSION = 1
ACK_BIT = 0x80


class Cmd(enum.IntEnum):
    """Request codes (host → controller). The ACK code is ``cmd | 0x80``."""

    PING = 0x01  # payload: any bytes (≤ 64), echoed back
    GET_INFO = 0x02  # reply: version u8, n_racks u16, watchdog_ms u16, name (ASCII)
    SET_TARGETS = 0x10  # payload: n_racks × int32 counts; reply: state
    READ_STATE = 0x11  # reply: state
    SET_LIMITS = 0x12  # payload: n_racks × (int32 lo, int32 hi) counts
    SET_WATCHDOG = 0x13  # payload: u16 ms (≥ MIN_WATCHDOG_MS)
    ESTOP = 0x14  # freeze at the current position; SET_TARGETS is refused until CLEAR_ESTOP
    CLEAR_ESTOP = 0x15
    NACK = 0xFF  # reply only


class Err(enum.IntEnum):
    """NACK error codes."""

    BAD_CRC = 1  # the frame's checksum failed (the host retries)
    BAD_LENGTH = 2  # payload length wrong for the command
    UNKNOWN_CMD = 3
    ESTOPPED = 4  # SET_TARGETS while the e-stop is latched
    BAD_VALUE = 5  # e.g. a watchdog period below the minimum, lo > hi
    BUSY = 6  # try again


RETRYABLE = frozenset({Err.BAD_CRC, Err.BUSY})
MIN_WATCHDOG_MS = 20


class Status(enum.IntFlag):
    """Status flags in every state reply."""

    OK = 0
    ESTOP = 0x01  # e-stop latched (host command or the controller's button)
    WATCHDOG_HOLD = 0x02  # no valid command within the watchdog period: holding position
    LIMITED = 0x04  # the last target was clamped by the controller's own limits
    FAULT = 0x08  # a servo reports a fault (stall, overload)
    BOOTED = 0x10  # set from power-up until the host's first SET_WATCHDOG


# --------------------------------------------------------------------------- CRC-16/CCITT-FALSE


def _crc_table() -> list[int]:
    table = []
    for b in range(256):
        c = b << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x1021) if c & 0x8000 else (c << 1)
        table.append(c & 0xFFFF)
    return table


_TABLE = _crc_table()


def crc16(data: bytes | bytearray | memoryview, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE; ``crc16(b"123456789") == 0x29B1``."""
    t = _TABLE
    for b in bytes(data):
        crc = ((crc << 8) & 0xFFFF) ^ t[((crc >> 8) ^ b) & 0xFF]
    return crc


# --------------------------------------------------------------------------- frames


@dataclass(frozen=True)
class Packet:
    """One decoded frame."""

    seq: int
    cmd: int
    payload: bytes

    @property
    def is_nack(self) -> bool:
        return self.cmd == Cmd.NACK

    def nack_info(self) -> tuple[int, Err | int]:
        """(request cmd, error) of a NACK."""
        if len(self.payload) < 2:
            return -1, 0
        req, err = self.payload[0], self.payload[1]
        try:
            return req, Err(err)
        except ValueError:
            return req, err


@dataclass(frozen=True)
class BadFrame:
    """A frame whose header decoded but whose CRC failed (``seq``/``cmd`` may themselves be corrupt)."""

    seq: int
    cmd: int


def encode(seq: int, cmd: int, payload: bytes = b"") -> bytes:
    """The bytes of one frame."""
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    body = HEADER.pack(len(payload), seq & 0xFF, cmd & 0xFF) + payload
    return SYNC + body + struct.pack("<H", crc16(body))


def nack(seq: int, req_cmd: int, err: Err) -> bytes:
    return encode(seq, Cmd.NACK, bytes([req_cmd & 0xFF, int(err)]))


class FrameParser:
    """Incremental decoder: feed it any bytes, get whole frames back; never raises on input.

    Bytes before a sync pattern are skipped (counted in ``garbage_bytes``); a length above
    :data:`MAX_PAYLOAD` or a failed CRC discards only the first sync byte and rescans, so
    a corrupt length field cannot swallow the frames after it.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.garbage_bytes = 0
        self.crc_errors = 0
        self.frames = 0

    def reset(self) -> None:
        self._buf.clear()

    @property
    def pending(self) -> int:
        """Bytes held back waiting for the rest of a frame."""
        return len(self._buf)

    def resync(self) -> list[Packet | BadFrame]:
        """The line went idle: an incomplete frame at the head is noise (a corrupt length field).

        Drop it byte by byte, decoding whatever whole frames hide behind it; afterwards the
        buffer is empty. Both ends call this after an inter-frame idle time.
        """
        out: list[Packet | BadFrame] = []
        while self._buf:
            self.garbage_bytes += 1
            del self._buf[:1]
            out += self.feed(b"")
        return out

    def feed(self, data: bytes) -> list[Packet | BadFrame]:
        self._buf += data
        out: list[Packet | BadFrame] = []
        buf = self._buf
        while True:
            i = buf.find(SYNC)
            if i < 0:
                keep = 1 if buf[-1:] == SYNC[:1] else 0
                self.garbage_bytes += len(buf) - keep
                del buf[: len(buf) - keep]
                break
            if i:
                self.garbage_bytes += i
                del buf[:i]
            if len(buf) < HEADER_SIZE:
                break
            length, seq, cmd = HEADER.unpack_from(buf, len(SYNC))
            if length > MAX_PAYLOAD:
                self.garbage_bytes += 1
                del buf[:1]
                continue
            total = HEADER_SIZE + length + CRC_SIZE
            if len(buf) < total:
                break
            body = bytes(buf[len(SYNC) : HEADER_SIZE + length])
            (crc,) = struct.unpack_from("<H", buf, HEADER_SIZE + length)
            if crc16(body) != crc:
                self.crc_errors += 1
                out.append(BadFrame(seq, cmd))
                self.garbage_bytes += 1
                del buf[:1]
                continue
            out.append(Packet(seq, cmd, body[HEADER.size :]))
            self.frames += 1
            del buf[:total]
        return out


# --------------------------------------------------------------------------- payloads

STATE_HEAD = struct.Struct("<BI")  # status u8, device time ms u32
INFO_HEAD = struct.Struct("<BHH")  # version, n_racks, watchdog_ms


@dataclass(frozen=True)
class ServoState:
    """What a state reply carries: status flags, controller uptime, every rack's position."""

    status: Status
    device_time_ms: int
    positions: np.ndarray  # int64 counts, (n_racks,)


@dataclass(frozen=True)
class FirmwareInfo:
    version: int
    n_racks: int
    watchdog_ms: int
    name: str


def pack_counts(counts: np.ndarray) -> bytes:
    """n_racks int32 counts (little endian); values are rounded and saturated to int32."""
    c = np.clip(np.rint(np.asarray(counts, dtype=np.float64)), -(2**31), 2**31 - 1)
    return c.astype("<i4").tobytes()


def unpack_counts(payload: bytes, n_racks: int) -> np.ndarray:
    if len(payload) != 4 * n_racks:
        raise ValueError(f"expected {4 * n_racks} bytes of counts, got {len(payload)}")
    return np.frombuffer(payload, dtype="<i4").astype(np.int64)


def pack_state(state: ServoState) -> bytes:
    return STATE_HEAD.pack(int(state.status) & 0xFF, state.device_time_ms & 0xFFFFFFFF) + pack_counts(
        state.positions
    )


def unpack_state(payload: bytes, n_racks: int) -> ServoState:
    if len(payload) != STATE_HEAD.size + 4 * n_racks:
        raise ValueError(f"state payload of {len(payload)} bytes, expected {STATE_HEAD.size + 4 * n_racks}")
    status, t_ms = STATE_HEAD.unpack_from(payload)
    return ServoState(Status(status), t_ms, unpack_counts(payload[STATE_HEAD.size :], n_racks))


def pack_limits(lo: np.ndarray, hi: np.ndarray) -> bytes:
    return pack_counts(np.stack([np.asarray(lo), np.asarray(hi)], -1).reshape(-1))


def unpack_limits(payload: bytes, n_racks: int) -> tuple[np.ndarray, np.ndarray]:
    c = unpack_counts(payload, 2 * n_racks).reshape(n_racks, 2)
    return c[:, 0], c[:, 1]


def pack_info(info: FirmwareInfo) -> bytes:
    return INFO_HEAD.pack(info.version, info.n_racks, info.watchdog_ms) + info.name.encode("ascii", "replace")[:64]


def unpack_info(payload: bytes) -> FirmwareInfo:
    if len(payload) < INFO_HEAD.size:
        raise ValueError(f"info payload of {len(payload)} bytes is too short")
    v, n, wd = INFO_HEAD.unpack_from(payload)
    return FirmwareInfo(v, n, wd, payload[INFO_HEAD.size :].decode("ascii", "replace"))
