"""The Camera contract: frames with host capture timestamps and capture-slot indices.

A camera runs on its own (a background thread for real devices) and keeps the last few
seconds of frames. ``frame_index`` is the expected capture slot, counted from the first
frame at the nominal rate, so a gap in the indices is a dropped frame; recorders pass
gaps on to the session writer, which turns them into ``dropped`` rows. ``t_capture_ns`` is
the host clock when the frame was grabbed. A camera that stops delivering is *lost*
(:meth:`Camera.is_lost`); the bench holds the robot while it is.
"""

from __future__ import annotations

import abc
import dataclasses
import threading
from collections import deque

from robot.clock import Clock, MonotonicClock
from robot.types import Event, Frame


@dataclasses.dataclass
class CameraStats:
    frames: int = 0
    dropped: int = 0  # capture slots that never produced a frame
    reconnects: int = 0
    read_failures: int = 0

    def as_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)


class Camera(abc.ABC):
    """A source of timestamped frames. Subclasses implement :meth:`start`/:meth:`stop` and feed
    frames through :meth:`_publish`; the buffer, drop accounting and queries live here."""

    fps: float

    def __init__(self, fps: float, clock: Clock | None = None, buffer_s: float = 3.0) -> None:
        self.fps = float(fps)
        self.clock = clock or MonotonicClock()
        self.stats = CameraStats()
        self._frames: deque[Frame] = deque(maxlen=max(4, int(buffer_s * fps)))
        self._events: list[Event] = []
        self._cv = threading.Condition()
        self._first: tuple[int, int] | None = None  # (t_ns, index) of the first frame
        self._last_index = -1
        self._last_t_ns: int | None = None

    # ---------------------------------------------------------------- producer side

    def _slot(self, t_ns: int) -> int:
        """Capture slot of a frame grabbed at ``t_ns`` (monotonic, gaps = drops)."""
        if self._first is None:
            self._first = (t_ns, 0)
            return 0
        t0, i0 = self._first
        idx = i0 + int(round((t_ns - t0) * self.fps / 1e9))
        return max(idx, self._last_index + 1)

    def _publish(self, image: object, t_ns: int, frame_index: int | None = None) -> Frame:
        with self._cv:
            idx = self._slot(t_ns) if frame_index is None else int(frame_index)
            if self._last_index >= 0 and idx > self._last_index + 1:
                self.stats.dropped += idx - self._last_index - 1
            f = Frame(image=image, t_capture_ns=int(t_ns), frame_index=idx)  # type: ignore[arg-type]
            self._frames.append(f)
            self._last_index, self._last_t_ns = idx, int(t_ns)
            self.stats.frames += 1
            self._cv.notify_all()
        return f

    def _event(self, kind: str, **details: object) -> None:
        with self._cv:
            self._events.append(Event(self.clock.now_ns(), kind, {"what": "camera", **details}))

    # ---------------------------------------------------------------- consumer side

    @abc.abstractmethod
    def start(self) -> Camera:
        """Open the device and begin capturing (returns self)."""

    @abc.abstractmethod
    def stop(self) -> None:
        """Stop capturing and release the device."""

    def latest(self) -> Frame | None:
        """The newest frame available now, or None."""
        with self._cv:
            return self._frames[-1] if self._frames else None

    def frames_since(self, frame_index: int) -> list[Frame]:
        """Buffered frames with an index above ``frame_index``, oldest first."""
        with self._cv:
            return [f for f in self._frames if f.frame_index > frame_index]

    def wait_frame(self, after_index: int = -1, timeout_s: float = 5.0) -> Frame | None:
        """Block (wall time) until a frame newer than ``after_index`` arrives."""
        with self._cv:
            self._cv.wait_for(lambda: self._last_index > after_index, timeout=timeout_s)
            return self._frames[-1] if self._frames and self._last_index > after_index else None

    def frame_age_s(self) -> float:
        """Seconds (of the shared clock) since the newest frame was captured; inf before the first."""
        with self._cv:
            t = self._last_t_ns
        return float("inf") if t is None else (self.clock.now_ns() - t) / 1e9

    def is_lost(self, timeout_s: float) -> bool:
        return self.frame_age_s() > timeout_s

    def pop_events(self) -> list[Event]:
        """Camera events since the last call (``gap`` on reconnect, ``fault`` when it fails)."""
        with self._cv:
            ev, self._events = self._events, []
        return ev

    def __enter__(self) -> Camera:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
