"""The one session writer for the twin and the bench (SPEC §3, crash-safe, append-only)."""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import cv2
import numpy as np
import pandas as pd

from robot.config import ParamsError, load_section
from robot.io import to_jsonable, write_json_atomic, write_parquet_atomic
from robot.session.avi import MjpegAviWriter
from robot.session.format import EVENTS, PARQUET, SCHEMA, SESSION_JSON, STREAMS, columns_for
from robot.types import Event, Frame


@dataclass(frozen=True)
class SessionConfig:
    """``session:`` section of params.yaml: how sessions are recorded."""

    video_codec: Literal["MJPG", "FFV1", "mp4v"]  # MJPG: our crash-safe AVI writer
    jpeg_quality: int  # MJPG only (measured: q75–q95 give the same pose accuracy on the twin)
    flush_interval_s: float  # streams are flushed + fsynced at least this often (wall and recorded time)
    fsync: bool

    def validate(self, name: str = "session") -> None:
        if not 1 <= self.jpeg_quality <= 100:
            raise ParamsError(f"{name}.jpeg_quality: must be in 1..100, got {self.jpeg_quality}")
        if not 0 < self.flush_interval_s <= 1.0:
            raise ParamsError(f"{name}.flush_interval_s: must be in (0, 1] (SPEC: lose at most 1 s)")


def session_config(params: dict[str, Any]) -> SessionConfig:
    """The ``session:`` section of params.yaml."""
    return load_section(SessionConfig, "session", params)


_VIDEO_FILE = {"MJPG": "video.avi", "FFV1": "video.mkv", "mp4v": "video.mp4"}


class _CvVideo:
    """cv2.VideoWriter for the non-MJPG codecs (not crash-safe: the container is finalised at close)."""

    def __init__(self, path: Path, codec: str, width: int, height: int, fps: float) -> None:
        self.path, self.size, self.fps, self.codec = path, (width, height), fps, codec
        self._w: cv2.VideoWriter | None = None
        self.frames = 0

    def write(self, image: np.ndarray) -> int:
        color = image.ndim == 3
        if self._w is None:
            self._w = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*self.codec), self.fps, self.size, color)
            if not self._w.isOpened():
                raise RuntimeError(f"{self.path}: OpenCV cannot write codec {self.codec}")
            self._color = color
        if color != self._color:
            image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR if self._color else cv2.COLOR_BGR2GRAY)
        self._w.write(image)
        self.frames += 1
        return 0

    def flush(self, fsync: bool = True) -> None:
        pass

    def close(self) -> None:
        if self._w is not None:
            self._w.release()
            self._w = None


class SessionWriter:
    """Record one session folder; use as a context manager.

    All timestamps are int64 ns of the bench clock. Rows are appended to CSV streams and
    flushed + fsynced whenever ``flush_interval_s`` of wall time or of recorded time has
    passed, so a crash (exception, SIGKILL, pulled cable) loses at most the last second.
    Leaving the ``with`` block by an exception flushes and closes the streams but does not
    convert them and leaves ``complete: false`` (the session did not stop cleanly);
    :func:`robot.session.read_session` reads it up to its last good row.
    Recorded-time flushes go to the OS (a killed process loses nothing flushed); wall-time
    flushes are also fsynced (``session.fsync``), so a power cut loses at most the last second
    of wall time — the same thing at the bench, where recorded time is wall time.
    Frames: the first frame written starts the frame table; a later gap in ``frame_index``
    becomes ``dropped`` rows whose ``t_ns`` are interpolated between the neighbours; a frame
    whose index is not above the last one is ignored and counted (``duplicate_frames``).
    """

    def __init__(self, folder: str | Path, meta: dict[str, Any], cfg: SessionConfig) -> None:
        self.folder = Path(folder)
        self.cfg = cfg
        if meta.get("schema") != SCHEMA:
            raise ValueError(f"meta.schema must be {SCHEMA!r}, got {meta.get('schema')!r}")
        if (self.folder / SESSION_JSON).exists():
            raise FileExistsError(f"{self.folder}: already holds a session (sessions are never modified)")
        self.folder.mkdir(parents=True, exist_ok=True)
        self.meta = json.loads(json.dumps(meta, default=to_jsonable))
        self.meta["complete"] = False
        self.meta.setdefault("video", {})
        self.meta["video"].update({"file": _VIDEO_FILE[self.cfg.video_codec], "codec": self.cfg.video_codec})
        self.n = int(self.meta["robot"]["n_segments"])
        cam = self.meta["camera"]
        self._w, self._h, self._fps = int(cam["width"]), int(cam["height"]), float(cam["fps"])
        write_json_atomic(self.folder / SESSION_JSON, self.meta)
        self._streams: dict[str, Any] = {}
        self._last_t: dict[str, int] = {}
        for table in ("frames", "commands", "events"):
            self._open(table)
        self._video: MjpegAviWriter | _CvVideo | None = None
        self._last_frame: tuple[int, int] | None = None  # (frame_index, t_ns)
        self.duplicate_frames = 0
        self.counts = {"frames": 0, "dropped": 0, "commands": 0, "feedback": 0, "truth": 0, "events": 0}
        self._last_flush_wall = time.monotonic()
        self._last_flush_t: int | None = None
        self._closed = False

    # ----------------------------------------------------------------- streams
    def _open(self, table: str) -> Any:
        if table == "events":
            f = open(self.folder / EVENTS, "a", buffering=1 << 16)
        else:
            f = open(self.folder / STREAMS[table], "w", buffering=1 << 16)
            f.write(",".join(columns_for(table, self.n)) + "\n")
            f.flush()
        self._streams[table] = f
        return f

    def _stream(self, table: str) -> Any:
        return self._streams.get(table) or self._open(table)

    def _check_t(self, table: str, t_ns: int, strict: bool = False) -> int:
        if isinstance(t_ns, (bool, np.bool_)) or not isinstance(t_ns, (int, np.integer)):
            raise TypeError(f"{table}: t_ns must be an int (ns), got {type(t_ns).__name__} {t_ns!r}")
        t = int(t_ns)
        last = self._last_t.get(table)
        if last is not None and (t < last or (strict and t == last)):
            raise ValueError(f"{table}: t_ns {t} goes back in time (previous {last})")
        self._last_t[table] = t
        return t

    def _q(self, q: np.ndarray, what: str) -> list[float]:
        q = np.asarray(q, dtype=np.float64).reshape(-1)
        if q.shape[0] != 2 * self.n:
            raise ValueError(f"{what}: expected {2 * self.n} rack values, got {q.shape[0]}")
        return q.tolist()

    def _maybe_flush(self, t_ns: int) -> None:
        now = time.monotonic()
        if self._last_flush_t is None:
            self._last_flush_t = t_ns
        interval = self.cfg.flush_interval_s
        if now - self._last_flush_wall >= interval:
            self.flush()  # to the disk: survives a power cut
            self._last_flush_t = t_ns
        elif t_ns - self._last_flush_t >= interval * 1e9:
            self.flush(fsync=False)  # to the OS: survives a killed process (a twin runs faster than real time)
            self._last_flush_t = t_ns

    def flush(self, fsync: bool | None = None) -> None:
        """Hand everything written so far to the OS (video first, then the tables that index it).

        With ``fsync`` (default: ``session.fsync``) also force it to the disk.
        """
        sync = self.cfg.fsync if fsync is None else (fsync and self.cfg.fsync)
        if self._video is not None:
            self._video.flush(sync)
        for f in self._streams.values():
            f.flush()
            if sync:
                os.fsync(f.fileno())
        if sync or fsync is None:
            self._last_flush_wall = time.monotonic()

    # ----------------------------------------------------------------- rows
    def write_command(self, t_ns: int, step: int, q: np.ndarray) -> None:
        """One command as sent: q (2N,) mm in rack order [q1L, q1R, ...]."""
        t = self._check_t("commands", t_ns)
        vals = self._q(q, "write_command")
        self._stream("commands").write(f"{t},{int(step)}," + ",".join(map(repr, vals)) + "\n")
        self.counts["commands"] += 1
        self._maybe_flush(t)

    def write_feedback(self, t_ns: int, q: np.ndarray) -> None:
        """Rack positions as the servos report them (mm)."""
        t = self._check_t("feedback", t_ns)
        vals = self._q(q, "write_feedback")
        self._stream("feedback").write(f"{t}," + ",".join(map(repr, vals)) + "\n")
        self.counts["feedback"] += 1
        self._maybe_flush(t)

    def write_truth(self, t_ns: int, step: int, poses: np.ndarray) -> None:
        """The plant's true node poses (N+1, 3) mm/rad (sim only)."""
        t = self._check_t("truth", t_ns)
        p = np.asarray(poses, dtype=np.float64)
        if p.shape != (self.n + 1, 3):
            raise ValueError(f"write_truth: poses must be ({self.n + 1}, 3), got {p.shape}")
        self._stream("truth").write(f"{t},{int(step)}," + ",".join(map(repr, p.reshape(-1).tolist())) + "\n")
        self.counts["truth"] += 1
        self._maybe_flush(t)

    def write_event(self, event: Event) -> None:
        """One event line of events.jsonl: {t_ns, kind, details}."""
        t = self._check_t("events", event.t_ns)
        line = json.dumps({"t_ns": t, "kind": str(event.kind), "details": event.details or {}}, default=to_jsonable)
        self._stream("events").write(line + "\n")
        self.counts["events"] += 1
        self._maybe_flush(t)

    def write_frame(self, frame: Frame) -> None:
        """Append the image to the video and a row to the frame table (gaps → dropped rows)."""
        idx = int(frame.frame_index)
        if self._last_frame is not None and idx <= self._last_frame[0]:
            self.duplicate_frames += 1
            return
        t = self._check_t("frames", frame.t_capture_ns, strict=True)
        img = frame.image
        if img.dtype != np.uint8:
            raise ValueError(f"write_frame: image must be uint8, got {img.dtype}")
        if self._video is None:
            path = self.folder / _VIDEO_FILE[self.cfg.video_codec]
            if self.cfg.video_codec == "MJPG":
                self._video = MjpegAviWriter(path, self._w, self._h, self._fps, self.cfg.jpeg_quality)
            else:
                self._video = _CvVideo(path, self.cfg.video_codec, self._w, self._h, self._fps)
        self._video.write(img)
        f = self._stream("frames")
        if self._last_frame is not None:
            i0, t0 = self._last_frame
            for k in range(i0 + 1, idx):
                tk = t0 + (t - t0) * (k - i0) // (idx - i0)
                f.write(f"{k},{tk},1\n")
                self.counts["dropped"] += 1
        f.write(f"{idx},{t},0\n")
        self.counts["frames"] += 1
        self._last_frame = (idx, t)
        self._maybe_flush(t)

    # ----------------------------------------------------------------- close
    def close(self) -> None:
        """Clean stop: streams → Parquet, video finalised, ``complete: true``, streams removed."""
        if self._closed:
            return
        self.flush()
        for f in self._streams.values():
            f.close()
        if self._video is None and self.cfg.video_codec == "MJPG":  # no frame arrived: an empty, valid video
            self._video = MjpegAviWriter(self.folder / _VIDEO_FILE["MJPG"], self._w, self._h, self._fps)
        if self._video is not None:
            self._video.close()
        for table in ("frames", "commands", "feedback", "truth"):
            src = self.folder / STREAMS[table]
            if not src.exists():
                continue
            df = _read_stream_exact(src, columns_for(table, self.n))
            write_parquet_atomic(self.folder / PARQUET[table], df)
        self.meta["complete"] = True
        self.meta["counts"] = dict(self.counts, duplicate_frames=self.duplicate_frames)
        write_json_atomic(self.folder / SESSION_JSON, self.meta)
        for table in ("frames", "commands", "feedback", "truth"):
            (self.folder / STREAMS[table]).unlink(missing_ok=True)
        self._closed = True

    def abort(self) -> None:
        """Flush and close the files without converting: the session stays ``complete: false``."""
        if self._closed:
            return
        try:
            self.flush()
        finally:
            for f in self._streams.values():
                f.close()
            if isinstance(self._video, MjpegAviWriter):
                self._video.abandon()
            elif self._video is not None:
                self._video.close()
            self._closed = True

    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        if et is None:
            self.close()
        else:
            self.abort()


def _read_stream_exact(path: Path, columns: list[str]) -> pd.DataFrame:
    """A stream written by this module, typed (int64 t_ns/step/frame_index, bool dropped, float64)."""
    dtypes: dict[str, Any] = {c: np.float64 for c in columns}
    for c in ("t_ns", "step", "frame_index"):
        if c in dtypes:
            dtypes[c] = np.int64
    if "dropped" in dtypes:
        dtypes["dropped"] = np.int8
    df = pd.read_csv(path, dtype=dtypes)
    if "dropped" in df:
        df["dropped"] = df["dropped"].astype(bool)
    return df[columns]

