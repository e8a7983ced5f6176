"""Client API of the servo controller: one method per protocol command, in counts.

:class:`ServoController` knows nothing about millimetres (that is
:mod:`robot.motors.calibration`) nor about bounds (the bench clamps before it calls). It
checks every reply's shape, so a garbled but CRC-valid reply raises :class:`LinkError`
rather than producing nonsense positions.
"""

from __future__ import annotations

import struct
import time

import numpy as np

from robot.motors import protocol as P
from robot.motors.transport import LinkError, SerialLink


class ServoController:
    """The 2N rack servos behind one serial link."""

    def __init__(self, link: SerialLink, n_racks: int) -> None:
        self.link = link
        self.n_racks = n_racks
        self.last_state: P.ServoState | None = None

    def _state(self, reply: P.Packet) -> P.ServoState:
        try:
            st = P.unpack_state(reply.payload, self.n_racks)
        except ValueError as e:
            raise LinkError(f"malformed state reply: {e}") from e
        self.last_state = st
        return st

    def ping(self, payload: bytes = b"robot") -> float:
        """Round-trip time in seconds of one PING (checks the echo)."""
        t0 = time.perf_counter()
        reply = self.link.request(P.Cmd.PING, payload)
        if reply.payload != payload:
            raise LinkError("PING echo does not match")
        return time.perf_counter() - t0

    def info(self) -> P.FirmwareInfo:
        try:
            return P.unpack_info(self.link.request(P.Cmd.GET_INFO).payload)
        except ValueError as e:
            raise LinkError(f"malformed info reply: {e}") from e

    def check_racks(self) -> P.FirmwareInfo:
        """GET_INFO and check that the controller drives as many racks as the robot has."""
        info = self.info()
        if info.n_racks != self.n_racks:
            raise LinkError(f"controller drives {info.n_racks} racks, the robot has {self.n_racks} (2N)")
        return info

    def set_targets(self, counts: np.ndarray) -> P.ServoState:
        """Command every rack (counts); returns the state the controller reports."""
        counts = np.asarray(counts)
        if counts.shape != (self.n_racks,):
            raise ValueError(f"{counts.shape} targets for {self.n_racks} racks")
        return self._state(self.link.request(P.Cmd.SET_TARGETS, P.pack_counts(counts)))

    def read_state(self) -> P.ServoState:
        return self._state(self.link.request(P.Cmd.READ_STATE))

    def set_limits(self, lo: np.ndarray, hi: np.ndarray) -> None:
        """The controller's own per-rack limits (counts): a second line of defence below the clamp."""
        self.link.request(P.Cmd.SET_LIMITS, P.pack_limits(lo, hi))

    def set_watchdog(self, period_ms: int) -> None:
        self.link.request(P.Cmd.SET_WATCHDOG, struct.pack("<H", int(period_ms)))

    def estop(self) -> None:
        self.link.request(P.Cmd.ESTOP)

    def clear_estop(self) -> None:
        self.link.request(P.Cmd.CLEAR_ESTOP)
