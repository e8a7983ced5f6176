"""The ``robot-session/1`` raw session format (SPEC §3): file names, columns, errors.

While recording, the tables are append-only CSV streams (``*.csv``, header first, one row a
line, flushed and fsynced at least every ``flush_interval_s`` of wall time *and* of recorded
time); the video is an MJPEG AVI whose chunks are flushed at the same moments; events go
straight to ``events.jsonl``. A clean close converts the streams to the Parquet files of
SPEC §3, finalises the video, sets ``complete: true`` in ``session.json`` and removes the
streams. See docs/session-format.md.
"""

from __future__ import annotations

SCHEMA = "robot-session/1"

SESSION_JSON = "session.json"
FRAMES = "frames.parquet"
COMMANDS = "commands.parquet"
FEEDBACK = "feedback.parquet"
TRUTH = "truth.parquet"
EVENTS = "events.jsonl"
VIDEO_NAMES = ("video.avi", "video.mkv", "video.mp4")

# append-only streams used while recording, converted at close
STREAMS = {"frames": "frames.csv", "commands": "commands.csv", "feedback": "feedback.csv", "truth": "truth.csv"}
PARQUET = {"frames": FRAMES, "commands": COMMANDS, "feedback": FEEDBACK, "truth": TRUTH}


class SessionError(ValueError):
    """A session folder does not match ``robot-session/1``; the message names file, row and field."""


def rack_names(n_segments: int) -> list[str]:
    """["1L", "1R", "2L", ...]: rack order of q (SPEC §2)."""
    return [f"{i}{s}" for i in range(1, n_segments + 1) for s in ("L", "R")]


def frame_columns() -> list[str]:
    return ["frame_index", "t_ns", "dropped"]


def command_columns(n_segments: int) -> list[str]:
    return ["t_ns", "step"] + [f"q_cmd_{r}" for r in rack_names(n_segments)]


def feedback_columns(n_segments: int) -> list[str]:
    return ["t_ns"] + [f"q_meas_{r}" for r in rack_names(n_segments)]


def truth_columns(n_segments: int) -> list[str]:
    return ["t_ns", "step"] + [f"{a}_{k}" for k in range(n_segments + 1) for a in ("x", "y", "th")]


def columns_for(table: str, n_segments: int) -> list[str]:
    """Column names of ``table`` ("frames", "commands", "feedback", "truth")."""
    if table == "frames":
        return frame_columns()
    return {"commands": command_columns, "feedback": feedback_columns, "truth": truth_columns}[table](n_segments)


INT_COLUMNS = {"frame_index", "t_ns", "step"}
BOOL_COLUMNS = {"dropped"}
