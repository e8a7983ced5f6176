"""The one recording loop: a command schedule played on a bench into a session writer.

Both the ``collect`` stage (the twin, :func:`robot.data.collect.record_session`) and
``robot record`` (the bench over a serial link, :func:`record_on_bench`) play their schedules
through :func:`play_schedule`, so a step is recorded the same way everywhere: the bench time
at the step, the command (as the bench sent it, after its clamp), the servo reading, the truth
(twin), one control period, then every frame that arrived and every bench event in time order.

:func:`record_on_bench` adds what a real robot needs around it: move to the start pose, the
operator stops (Ctrl-C, SIGTERM, SIGHUP: :mod:`robot.bench.signals`), faults, the slow return
home, and the rule that a session is ``complete: true`` only after a clean stop (the schedule
played to its end and the robot home); every other end leaves it ``complete: false`` with the
reason in events.jsonl (an ``end`` note).
"""

from __future__ import annotations

import sys
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from robot.bench.base import BenchFault
from robot.bench.signals import OperatorStop, operator_stop_signals, stop_name
from robot.session import SessionWriter
from robot.types import Event, Frame

FRAME_STAMPS = ("host_receipt", "bench")


class OrderedEvents:
    """Writes events to a session in time order: an event that reaches the host after a later one
    (a camera thread's, say) is stamped with the last written time, its own time kept in ``t_event_ns``."""

    def __init__(self, writer: Any) -> None:
        self.writer, self.last = writer, -(2**62)

    def write(self, e: Event) -> None:
        if e.t_ns < self.last:
            e = Event(self.last, e.kind, {**e.details, "t_event_ns": int(e.t_ns)})
        self.last = int(e.t_ns)
        self.writer.write_event(e)

    def drain(self, bench: Any) -> None:
        """Write every event the bench has pending."""
        for e in bench.pop_events():
            self.write(e)


def play_schedule(
    bench: Any,
    writer: Any,
    q_schedule: np.ndarray,
    beyond: np.ndarray | None = None,
    *,
    truth: bool = False,
    frame_stamp: str = "host_receipt",
    events: OrderedEvents | None = None,
    stop_after: int | None = None,
) -> int:
    """Play ``q_schedule`` (T, 2N) on ``bench`` into an open SessionWriter; returns the steps played.

    ``beyond`` flags boundary-probe steps (benches that clamp take ``beyond_bounds``).
    ``frame_stamp`` "host_receipt" records each frame at the bench time the recorder received
    it (strictly increasing), "bench" keeps ``Frame.t_capture_ns`` (a real camera's host stamp).
    ``stop_after`` stops early (tests of a recording killed mid-way). Exceptions (faults,
    operator stops) propagate after the pending events are written.
    """
    if frame_stamp not in FRAME_STAMPS:
        raise ValueError(f"frame_stamp must be one of {FRAME_STAMPS}, got {frame_stamp!r}")
    ev = events if events is not None else OrderedEvents(writer)
    truth_fn = getattr(bench, "truth", None) if truth else None
    last_frame, last_t = -1, -1
    done = 0
    try:
        for step, q in enumerate(q_schedule):
            if stop_after is not None and step >= stop_after:
                return done
            t = int(bench.now_ns())
            if beyond is None:
                bench.send_command(q)
            else:
                bench.send_command(q, beyond_bounds=bool(beyond[step]))
            sent = getattr(bench, "last_command", None)
            writer.write_command(t, step, q if sent is None else sent)
            fb = bench.measured_positions()
            if fb is not None:
                writer.write_feedback(t, fb)
            if truth_fn is not None:
                tr = truth_fn()
                poses = tr.get("poses") if isinstance(tr, dict) else tr
                if poses is not None:
                    writer.write_truth(t, step, poses)
            bench.wait_next_step()
            last_frame, last_t = _write_frames(writer, bench, last_frame, last_t, frame_stamp)
            ev.drain(bench)
            done = step + 1
        _write_frames(writer, bench, last_frame, last_t, frame_stamp)
    finally:
        ev.drain(bench)
    return done


def _write_frames(writer: Any, bench: Any, last_frame: int, last_t: int, stamp: str) -> tuple[int, int]:
    """Write the frames that arrived since ``last_frame``; returns the new (last index, last t_ns)."""
    now = int(bench.now_ns())
    for fr in bench.frames_since(last_frame):
        if stamp == "host_receipt":
            t = max(now, last_t + 1_000)  # two frames in one poll: keep t strictly increasing
            fr = Frame(fr.image, t, fr.frame_index)
        writer.write_frame(fr)
        last_frame = max(last_frame, int(fr.frame_index))
        last_t = max(last_t, int(fr.t_capture_ns))
    return last_frame, last_t


@dataclass
class RecordResult:
    """How a bench recording ended."""

    folder: Path
    steps: int  # schedule steps played
    of: int  # schedule length
    ended: str  # "done" | "signal" | "fault" | "error"
    reason: str
    home_reached: bool | None  # False: the robot is NOT home (it holds; see the fault events)
    complete: bool  # session.json ``complete``
    signal: str | None = None  # SIGINT / SIGTERM / SIGHUP for ended == "signal"
    exit_code: int = 0


def close_bench(bench: Any) -> None:
    """Close the bench (slow return home); a second stop signal stops at once and the watchdog holds.

    The second stop is a ``fault return_home`` event ("NOT home", the signal) and ``home_reached``
    False, so the session and the exit code say the robot is not home.
    """
    try:
        bench.close()
    except KeyboardInterrupt as e:
        why = f"second stop ({stop_name(e)}) during the slow return home: stopped at once"
        abandon = getattr(bench, "abandon_return", None)
        if abandon is not None:
            abandon(why)
        print(f"{why} (the firmware watchdog holds the servos)", file=sys.stderr)


def record_on_bench(
    bench: Any,
    folder: str | Path,
    meta: dict[str, Any],
    session_cfg: Any,
    q_schedule: np.ndarray,
    beyond: np.ndarray | None = None,
    *,
    truth: bool = False,
    frame_stamp: str = "bench",
    policy_name: str = "",
    exit_fault: int = 2,
) -> RecordResult:
    """Record ``q_schedule`` on a bench that moves a robot, and always end safely.

    Moves to the start pose, plays the schedule, then closes the bench (slow return home from wherever
    the robot is). Ctrl-C, SIGTERM and SIGHUP hold and return home; a bench fault or any other exception
    is recorded with its reason. Only a schedule played to its end with the robot home closes the session
    as complete; exit: 0 clean, 128 + signum a signal, ``exit_fault`` a fault, an error, or not home.
    """
    folder = Path(folder)
    n = int(len(q_schedule))
    try:
        writer = SessionWriter(folder, meta, session_cfg)
    except BaseException:
        bench.close(return_home=False)  # nothing has moved yet: release the link and the camera
        raise
    ev = OrderedEvents(writer)
    ended, reason, sig, code = "error", "did not start", None, exit_fault
    with operator_stop_signals():
        try:
            try:
                ev.drain(bench)
                at_start = bench.move_to(q_schedule[0]) if n else True
                ev.drain(bench)
                ev.write(Event(bench.now_ns(), "note", {"what": "policy", "policy": policy_name,
                                                       "at_start_pose": bool(at_start)}))
                play_schedule(bench, writer, q_schedule, beyond, truth=truth, frame_stamp=frame_stamp, events=ev)
                ended, reason, code = "done", "schedule played to its end", 0
            except KeyboardInterrupt as e:  # Ctrl-C, SIGTERM, SIGHUP
                sig = stop_name(e)
                bench.hold()
                ended, reason = "signal", f"{sig}{' (Ctrl-C)' if sig == 'SIGINT' else ''}: hold, slow return home"
                code = e.exit_code if isinstance(e, OperatorStop) else 130
                ev.write(Event(bench.now_ns(), "estop", {"reason": reason, "signal": sig}))
            except BenchFault as e:
                ended, reason, code = "fault", str(e), exit_fault
                ev.write(Event(bench.now_ns(), "fault", {"reason": reason}))
            except Exception as e:  # noqa: BLE001  (a bug must still leave the robot home and the session honest)
                ended, reason, code = "error", f"{type(e).__name__}: {e}", exit_fault
                traceback.print_exc(file=sys.stderr)
                ev.write(Event(bench.now_ns(), "fault", {"what": "error", "reason": reason}))
        finally:
            res = _end_recording(bench, writer, ev, RecordResult(folder, 0, n, ended, reason, None, False, sig, code),
                                 exit_fault)
    return res


def _end_recording(bench: Any, writer: Any, ev: OrderedEvents, res: RecordResult, exit_fault: int) -> RecordResult:
    """Close the bench (the way home), then the session: the ``end`` note with the bench's summary,
    ``complete`` only for a schedule played to its end with the robot home."""
    res.steps = int(writer.counts.get("commands", 0))
    close_bench(bench)
    ev.drain(bench)
    res.home_reached = getattr(bench, "home_reached", None)
    if res.home_reached is False:
        res.exit_code = exit_fault
    res.complete = res.ended == "done" and res.home_reached is not False
    summary = bench.summary() if hasattr(bench, "summary") else {}
    ev.write(Event(bench.now_ns(), "note", {"what": "end", "ended": res.ended, "reason": res.reason,
                                           "steps": res.steps, "of": res.of, "home_reached": res.home_reached,
                                           "complete": res.complete, "exit": res.exit_code, **summary}))
    writer.meta["summary"] = {"ended": res.ended, "home_reached": res.home_reached, **summary}
    if res.complete:
        writer.close()
    else:
        writer.abort()
    return res
