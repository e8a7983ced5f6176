"""The serial link to the servo controller: pyserial, framing, timeouts, retries, reconnect.

:class:`SerialLink` sends one request and returns its ACK. A reply that does not come within
``timeout_s``, a corrupt reply, or a NACK ``BAD_CRC``/``BUSY`` makes it send the same frame
again (same sequence number, so the controller answers a duplicate from its cache without
executing it twice), up to ``retries`` times. When the port itself fails (the cable is
pulled, the USB adapter re-enumerates) it closes it and reopens the same path with back-off
for up to ``reconnect_timeout_s``; when the link comes back it reports a ``gap`` event with
the time lost. While the link is down the controller's watchdog holds the servos.
Any port pyserial opens works: a device path, ``/dev/serial/by-id/...``, ``socket://``,
``rfc2217://`` or the emulator's pseudo-terminal.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable
from typing import Any

import serial

from robot.clock import Clock, MonotonicClock
from robot.motors import protocol as P


class LinkError(RuntimeError):
    """A request failed after every retry, or the port stayed down past the reconnect timeout."""


class LinkDown(LinkError):
    """The port could not be reopened within ``reconnect_timeout_s``."""


class NackError(LinkError):
    """The controller refused a request (not retryable): ``err`` says why."""

    def __init__(self, cmd: int, err: P.Err | int) -> None:
        super().__init__(f"controller refused {_name(cmd)}: {_name_err(err)}")
        self.cmd, self.err = cmd, err


def _name(cmd: int) -> str:
    try:
        return P.Cmd(cmd).name
    except ValueError:
        return f"0x{cmd:02x}"


def _name_err(err: int) -> str:
    try:
        return P.Err(err).name
    except ValueError:
        return f"error {err}"


@dataclasses.dataclass(frozen=True)
class SerialConfig:
    """How the host talks to the servo controller (params ``bench``: port, baud, timeouts, retries)."""

    port: str  # device path or pyserial URL; "auto": probe ports (robot find-port)
    baud: int
    timeout_s: float  # per attempt: request written → reply decoded (docs/bench.md: measured)
    retries: int  # extra attempts per request
    reconnect_timeout_s: float  # give up reopening a dropped port after this long
    reconnect_backoff_s: float  # first wait between reopen attempts (doubles, ≤ 0.5 s)


@dataclasses.dataclass
class LinkStats:
    requests: int = 0
    retries: int = 0
    timeouts: int = 0
    crc_errors: int = 0  # corrupt replies seen by the host
    nacks: int = 0
    stale: int = 0  # replies to an earlier sequence number (late duplicates), discarded
    reconnects: int = 0
    garbage_bytes: int = 0

    def as_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)


EventSink = Callable[[str, dict[str, Any]], None]


class SerialLink:
    """One request at a time over a pyserial port (thread-safe; requests are serialised).

    ``on_event(kind, details)`` receives ``gap`` (link restored after a drop: ``t_lost_ns``,
    ``t_restored_ns``, ``duration_s``, ``reason``) and ``fault`` (link lost for good) events,
    stamped with ``clock``.
    """

    def __init__(
        self,
        cfg: SerialConfig,
        port: str | None = None,
        clock: Clock | None = None,
        on_event: EventSink | None = None,
    ) -> None:
        self.cfg = cfg
        self.port = port or cfg.port
        if self.port == "auto":
            raise ValueError("SerialLink needs a concrete port; find one with `robot find-port`")
        self.clock = clock or MonotonicClock()
        self.on_event = on_event or (lambda kind, details: None)
        self.stats = LinkStats()
        self._ser: serial.SerialBase | None = None
        self._parser = P.FrameParser()
        self._seq = 0
        self._lock = threading.RLock()

    # ---------------------------------------------------------------- port handling

    def open(self) -> None:
        """Open the port; a port that cannot be opened (no such device, an unknown ``xyz://`` URL
        scheme, no permission) is a :class:`LinkError` naming the port, never a traceback."""
        with self._lock:
            if self._ser is None:
                try:
                    self._ser = self._open_port()
                except ValueError as e:  # pyserial: unknown URL protocol, bad URL parameters
                    raise LinkError(f"cannot open serial port {self.port!r}: {e} (a device path such as "
                                    "/dev/ttyUSB0, or a pyserial URL: socket://, rfc2217://, loop://)") from e
                except (serial.SerialException, OSError) as e:
                    raise LinkError(f"cannot open serial port {self.port!r}: {e}") from e

    def _open_port(self) -> serial.SerialBase:
        ser = serial.serial_for_url(self.port, baudrate=self.cfg.baud, timeout=0.005, write_timeout=0.5)
        try:
            ser.reset_input_buffer()
        except (serial.SerialException, OSError):
            pass
        self._parser.reset()
        return ser

    def close(self) -> None:
        with self._lock:
            if self._ser is not None:
                try:
                    self._ser.close()
                except (serial.SerialException, OSError):
                    pass
                self._ser = None

    def _reconnect(self, reason: str) -> None:
        """Reopen the port after a failure; emit ``gap`` when it is back, raise LinkDown if not."""
        t_lost = self.clock.now_ns()
        self.close()
        wall_deadline = time.monotonic() + self.cfg.reconnect_timeout_s
        backoff = self.cfg.reconnect_backoff_s
        last_err = reason
        while True:
            try:
                self._ser = self._open_port()
                break
            except (serial.SerialException, OSError, ValueError) as e:
                last_err = str(e)
            if time.monotonic() + backoff > wall_deadline:
                t = self.clock.now_ns()
                self.on_event(
                    "fault",
                    {"what": "serial_link", "reason": f"port {self.port} lost: {reason}; reopen: {last_err}",
                     "t_lost_ns": t_lost, "duration_s": (t - t_lost) / 1e9},
                )
                raise LinkDown(f"serial port {self.port} lost ({reason}) and not back within "
                               f"{self.cfg.reconnect_timeout_s} s: {last_err}")
            time.sleep(backoff)
            backoff = min(0.5, 2 * backoff)
        self.stats.reconnects += 1
        t_back = self.clock.now_ns()
        self.on_event(
            "gap",
            {"what": "serial_link", "reason": reason, "t_lost_ns": t_lost, "t_restored_ns": t_back,
             "duration_s": (t_back - t_lost) / 1e9},
        )

    # ---------------------------------------------------------------- requests

    def request(self, cmd: int, payload: bytes = b"", timeout_s: float | None = None) -> P.Packet:
        """Send ``cmd`` and return its ACK; retries, reconnects, or raises :class:`LinkError`."""
        timeout_s = self.cfg.timeout_s if timeout_s is None else timeout_s
        with self._lock:
            self._seq = (self._seq + 1) & 0xFF
            seq = self._seq
            frame = P.encode(seq, cmd, payload)
            self.stats.requests += 1
            why = "no attempt"
            for attempt in range(self.cfg.retries + 1):
                if attempt:
                    self.stats.retries += 1
                try:
                    if self._ser is None:
                        self._reconnect("port closed")
                    assert self._ser is not None
                    self._ser.write(frame)
                    reply, why = self._await(seq, cmd, timeout_s)
                except (serial.SerialException, OSError) as e:
                    self._reconnect(f"{type(e).__name__}: {e}")
                    why = "port dropped"
                    continue
                if reply is None:
                    continue
                if reply.is_nack:
                    self.stats.nacks += 1
                    _, err = reply.nack_info()
                    if err in P.RETRYABLE:
                        why = f"NACK {_name_err(err)}"
                        continue
                    raise NackError(cmd, err)
                return reply
            raise LinkError(f"{_name(cmd)} failed after {self.cfg.retries + 1} attempts: {why}")

    def _await(self, seq: int, cmd: int, timeout_s: float) -> tuple[P.Packet | None, str]:
        """Read until the reply to ``seq`` arrives, a corrupt frame is seen, or the timeout."""
        assert self._ser is not None
        deadline = time.monotonic() + timeout_s
        ack = (cmd | P.ACK_BIT) & 0xFF
        while True:
            n = self._ser.in_waiting
            data = self._ser.read(n if n > 0 else 1)
            timed_out = not data and time.monotonic() >= deadline
            if data or (timed_out and self._parser.pending):
                g0 = self._parser.garbage_bytes
                items = self._parser.feed(data) if data else self._parser.resync()
                self.stats.garbage_bytes += self._parser.garbage_bytes - g0
                for item in items:
                    if isinstance(item, P.BadFrame):
                        self.stats.crc_errors += 1
                        return None, "corrupt reply"
                    if item.seq == seq and (item.cmd == ack or (item.is_nack and item.payload[:1] == bytes([cmd]))):
                        return item, "ok"
                    if item.is_nack and item.seq == seq:
                        return item, "nack"
                    self.stats.stale += 1
            if time.monotonic() >= deadline:
                self.stats.timeouts += 1
                return None, f"no reply within {timeout_s * 1e3:.0f} ms"
