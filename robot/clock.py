"""The host clock the bench, the servo link and the cameras share (int64 ns, monotonic).

At the lab it is :class:`MonotonicClock` (``time.monotonic_ns``). Against the twin it is a
:class:`ScaledClock`: simulated time that runs ``time_scale`` times faster than the wall, so
tests can cover 30 s of control in a few seconds while every component (host loop, emulated
firmware, simulated camera) still agrees on one timeline.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable


class Clock:
    """A monotonic clock with a matching sleep."""

    time_scale: float = 1.0

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until(self, t_ns: int) -> None:
        """Sleep until the clock reads at least ``t_ns`` (returns at once if it already does)."""
        while True:
            dt = t_ns - self.now_ns()
            if dt <= 0:
                return
            time.sleep(dt / 1e9 / self.time_scale)

    def to_wall_s(self, dt_ns: int) -> float:
        """Wall seconds that ``dt_ns`` of this clock take."""
        return dt_ns / 1e9 / self.time_scale


class MonotonicClock(Clock):
    """The host's own monotonic clock: what sessions at the bench are stamped with."""


class ScaledClock(Clock):
    """Simulated time: starts at 0 and runs ``time_scale`` × the wall clock."""

    def __init__(self, time_scale: float = 1.0) -> None:
        if not time_scale > 0:
            raise ValueError(f"time_scale must be positive, got {time_scale}")
        self.time_scale = float(time_scale)
        self._t0 = time.monotonic_ns()

    def now_ns(self) -> int:
        return int((time.monotonic_ns() - self._t0) * self.time_scale)


class LoopThread:
    """A daemon thread that runs ``body`` once; ``body`` loops while :attr:`running` is true.

    The one start/stop of the background loops (the OpenCV camera's capture, the firmware
    emulator's physics + serial loop): :meth:`stop` clears the flag and waits at most ``join_s``
    wall seconds, so a loop blocked in I/O cannot hang the caller (being a daemon, it ends with
    the process). ``body`` may clear :attr:`running` itself to end the loop.
    """

    def __init__(self, body: Callable[[], None], name: str, join_s: float = 2.0) -> None:
        self._body = body
        self.name = name
        self.join_s = join_s
        self.running = False
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self.running = True
        self._thread = threading.Thread(target=self._body, name=self.name, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self.running = False
        if self._thread is not None:
            self._thread.join(timeout=self.join_s)
            self._thread = None
