"""OpenCV capture in a background thread: device index, video file or stream URL.

The thread grabs frames as fast as the source delivers them, stamps each with the host clock
right after ``VideoCapture.read`` returns, assigns its capture slot (gaps = dropped frames)
and keeps the last ``buffer_s`` seconds. A read failure on a device or URL closes the
capture and reopens it with back-off (a ``gap`` event when frames flow again); a video file
(:class:`VideoFileCamera`, the test source) is paced at its frame rate and either loops or
ends (then the camera counts as lost).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import cv2
import numpy as np

from robot.cameras.base import Camera
from robot.clock import Clock, LoopThread
from robot.config import require


@dataclasses.dataclass(frozen=True)
class CameraSourceConfig:
    """The bench camera (params ``bench.camera``); fps/size default to the ``camera`` section."""

    source: str  # device index ("0"), a video file path, or a URL (rtsp://, http://)
    grayscale: bool  # store frames as (H, W) uint8
    lost_after_s: float  # no frame for this long: the camera is lost → the bench holds
    abort_after_s: float  # lost for this long: the run stops with a fault
    reconnect_backoff_s: float
    buffer_s: float
    loop_file: bool  # a video file restarts at its end instead of ending

    def validate(self, name: str = "bench.camera") -> None:
        require(self.lost_after_s > 0, f"{name}.lost_after_s", "seconds, > 0", self.lost_after_s)
        require(self.abort_after_s >= self.lost_after_s, f"{name}.abort_after_s",
                f"seconds, >= lost_after_s ({self.lost_after_s})", self.abort_after_s)
        require(self.reconnect_backoff_s > 0, f"{name}.reconnect_backoff_s", "seconds, > 0", self.reconnect_backoff_s)
        require(self.buffer_s > 0, f"{name}.buffer_s", "seconds, > 0", self.buffer_s)


def parse_source(source: str | int) -> int | str:
    """A device index stays an int; anything else is a path or URL."""
    if isinstance(source, int):
        return source
    s = str(source).strip()
    return int(s) if s.isdigit() else s


class OpenCVCamera(Camera):
    """A ``cv2.VideoCapture`` source (device, file, URL) captured on a background thread."""

    def __init__(
        self,
        source: str | int,
        fps: float,
        clock: Clock | None = None,
        width: int | None = None,
        height: int | None = None,
        grayscale: bool = True,
        reconnect_backoff_s: float = 0.2,
        buffer_s: float = 3.0,
        pace: bool = False,
        loop: bool = False,
    ) -> None:
        super().__init__(fps, clock, buffer_s)
        self.source = parse_source(source)
        self.width, self.height, self.grayscale = width, height, grayscale
        self.backoff_s = reconnect_backoff_s
        self.pace, self.loop = pace, loop
        self.is_file = isinstance(self.source, str) and Path(self.source).exists()
        self.ended = False
        self._cap: cv2.VideoCapture | None = None
        self._worker = LoopThread(self._run, "camera-capture")

    def _open(self) -> cv2.VideoCapture | None:
        cap = cv2.VideoCapture(self.source)
        if not cap.isOpened():
            cap.release()
            return None
        if not self.is_file:
            if self.width:
                cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.width)
            if self.height:
                cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height)
            cap.set(cv2.CAP_PROP_FPS, self.fps)
            cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        return cap

    def start(self) -> OpenCVCamera:
        self._cap = self._open()
        if self._cap is None:
            raise RuntimeError(f"camera {self.source!r}: OpenCV cannot open it")
        self._worker.start()
        return self

    def stop(self) -> None:
        self._worker.stop()
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def _convert(self, img: np.ndarray) -> np.ndarray:
        if self.grayscale and img.ndim == 3:
            return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        return img

    def _run(self) -> None:
        period_ns = int(1e9 / self.fps)
        t_next = self.clock.now_ns()
        lost_at: int | None = None
        backoff = self.backoff_s
        while self._worker.running:
            cap = self._cap
            if cap is None:
                time.sleep(backoff)
                backoff = min(2.0, 2 * backoff)
                self._cap = self._open()
                if self._cap is not None:
                    self.stats.reconnects += 1
                continue
            if self.pace:
                self.clock.sleep_until(t_next)
                t_next = max(t_next + period_ns, self.clock.now_ns() - period_ns)
            ok, img = cap.read()
            t = self.clock.now_ns()
            if not ok or img is None:
                self.stats.read_failures += 1
                if self.is_file:
                    if self.loop:
                        cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                        continue
                    self.ended = True
                    self._event("fault", reason="video file ended")
                    self._worker.running = False
                    break
                if lost_at is None:
                    lost_at = t
                    self._event("fault", reason=f"camera {self.source!r}: read failed, reconnecting")
                cap.release()
                self._cap = None
                continue
            if lost_at is not None:
                self._event("gap", reason="camera reconnected", t_lost_ns=lost_at, t_restored_ns=t,
                            duration_s=(t - lost_at) / 1e9)
                lost_at = None
                backoff = self.backoff_s
            self._publish(self._convert(img), t)


class VideoFileCamera(OpenCVCamera):
    """A recorded video played back at its frame rate as if it were a live camera (tests, replays)."""

    def __init__(self, path: str | Path, fps: float | None = None, clock: Clock | None = None,
                 grayscale: bool = True, loop: bool = False) -> None:
        if not Path(path).exists():
            raise FileNotFoundError(path)
        if fps is None:
            cap = cv2.VideoCapture(str(path))
            fps = cap.get(cv2.CAP_PROP_FPS) or 30.0
            cap.release()
        super().__init__(str(path), float(fps), clock, grayscale=grayscale, pace=True, loop=loop)
