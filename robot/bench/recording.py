"""Recording a command schedule on a bench into a raw session (``robot record``'s loop)."""

from __future__ import annotations

from typing import Any

import numpy as np


class OrderedEvents:
    """Writes events to a session in time order: an event that reaches the host after a later one
    (a camera thread's, say) is stamped with the last written time, its own time kept in ``t_event_ns``."""

    def __init__(self, writer: Any) -> None:
        self.writer, self.last = writer, -(2**62)

    def write(self, e: Any) -> None:
        from robot.types import Event

        if e.t_ns < self.last:
            e = Event(self.last, e.kind, {**e.details, "t_event_ns": int(e.t_ns)})
        self.last = int(e.t_ns)
        self.writer.write_event(e)


def record_session(bench: Any, writer: Any, q_sched: np.ndarray, beyond: np.ndarray | None = None,
                   write_truth: bool = False) -> dict[str, Any]:
    """Play a command schedule on the bench into an open SessionWriter; returns counts.

    Every command as sent (after the bench's clamp), every servo reading, every camera frame
    (gaps become dropped rows), every bench event. KeyboardInterrupt and bench faults
    propagate (the caller records them and closes the bench).
    """
    from robot.types import Event

    last_idx = -1
    n = q_sched.shape[0]
    k = -1
    events = writer if isinstance(writer, OrderedEvents) else OrderedEvents(writer)
    writer = events.writer
    try:
        for k in range(n):
            bench.send_command(q_sched[k], beyond_bounds=bool(beyond[k]) if beyond is not None else False)
            t = bench.now_ns()
            writer.write_command(t, k, bench.last_command)
            meas = bench.measured_positions()
            if meas is not None:
                writer.write_feedback(t, meas)
            if write_truth:
                writer.write_truth(t, k, bench.truth())
            for f in bench.frames_since(last_idx):
                writer.write_frame(f)
                last_idx = f.frame_index
            for e in bench.pop_events():
                events.write(e)
            bench.wait_next_step()
    finally:
        for e in bench.pop_events():
            events.write(e)
        events.write(Event(bench.now_ns(), "note", {"what": "steps_done", "steps": k + 1, "of": n}))
    return {"steps": k + 1}
