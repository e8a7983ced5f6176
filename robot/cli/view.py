"""`robot view SESSION`: a recorded session as a Rerun recording (``.rrd``), as LeRobot's dataset viewer.

One timeline, ``time`` (seconds since the session's first stamp, the session's own clock), plus
``frame`` and ``step`` indices. Entities:

* ``camera/image``: every received frame (JPEG); ``camera/image/tags``: the tags detected in it
  (node and board families of the session, outlines with their ids);
* ``robot/nodes/truth`` (twin sessions) and ``robot/nodes/vision`` (curated: node poses in mm,
  the backbone as a line; kept frames green, dropped ones red);
* ``commands/<rack>``, ``racks/<rack>`` (servo feedback): rack positions over time, mm;
* ``events``: every event (jam, snap, fault, gap, estop, note) as a log line, warnings for faults;
* ``curation/kept`` (1/0 per frame), ``curation/reason`` (the gate that dropped a frame),
  ``curation/steps`` (control steps excluded and why), ``curation/summary`` (kept/dropped per reason).

The curated part comes from ``--curated DIR`` (``robot curate SESSION --out DIR``) or, when it
exists, ``data/curated/<id>``. The file is written to ``--out`` (default ``reports/view/<id>.rrd``,
git-ignored); ``--spawn`` also opens it in the Rerun viewer (``python -m rerun FILE``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd

from robot.cli.exits import EXIT_OK, EXIT_USAGE
from robot.config import ParamsError, repo_root
from robot.params import load_checked
from robot.session import SessionError, read_session
from robot.vision.markers import VisionConfig, detect_tags

APP_ID = "robot-session"
KEPT, DROPPED = (40, 200, 80), (220, 60, 60)


def register(subparsers: Any, name: str) -> None:
    p = subparsers.add_parser(name, help="a session (raw or curated) as a Rerun recording (.rrd)",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("session_dir", type=Path, help="a raw session folder (robot-session/1)")
    p.add_argument("--curated", type=Path, help="its curation output (default: data/curated/<id> if present)")
    p.add_argument("--out", type=Path, help="the .rrd file (default: reports/view/<id>.rrd)")
    p.add_argument("--every", type=_stride, default=1, help="log every k-th video frame (default: 1, all)")
    p.add_argument("--no-detect", action="store_true", help="no tag detection on the frames")
    p.add_argument("--spawn", action="store_true", help="open the recording in the Rerun viewer as well")
    p.set_defaults(func=run)


def _stride(text: str) -> int:
    """argparse type: a frame stride ≥ 1."""
    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"a positive whole number of frames, got {text!r}")
    return int(text)


def _seconds(t_ns: Any, t0: int) -> np.ndarray:
    return (np.asarray(t_ns, dtype=np.int64) - t0) / 1e9


def _send_scalars(rec: Any, prefix: str, table: pd.DataFrame, t0: int, index: str | None) -> list[str]:
    """One scalar series per rack column (``q_cmd_1L`` → ``<prefix>/1L``), all rows in one call each."""
    import rerun as rr  # rerun: loaded only when a recording is written (`robot --help` stays fast)

    cols = [c for c in table.columns if c.startswith(("q_cmd_", "q_meas_"))]
    times = [rr.TimeColumn("time", duration=_seconds(table["t_ns"], t0))]
    if index:
        times.append(rr.TimeColumn(index, sequence=table[index].to_numpy(dtype=np.int64)))
    paths = []
    for c in cols:
        path = f"{prefix}/{c.split('_', 2)[2]}"
        rec.send_columns(path, indexes=times, columns=rr.Scalars.columns(scalars=table[c].to_numpy(dtype=float)))
        paths.append(path)
    return paths


def _log_events(rec: Any, events: pd.DataFrame, t0: int) -> int:
    import rerun as rr  # rerun: loaded only when a recording is written (`robot --help` stays fast)

    for t_ns, kind, details in zip(events["t_ns"], events["kind"], events["details"]):
        rec.set_time("time", duration=float(_seconds(t_ns, t0)))
        level = rr.TextLogLevel.WARN if kind in ("fault", "estop", "jam", "snap", "gap") else rr.TextLogLevel.INFO
        rec.log("events", rr.TextLog(f"{kind}: {json.dumps(details, default=str)}", level=level))
    return len(events)


def _backbone(row: Any, n: int) -> np.ndarray:
    return np.array([[row[f"x_{k}"], row[f"y_{k}"]] for k in range(n + 1)], dtype=float)


def _log_truth(rec: Any, truth: pd.DataFrame, n: int, t0: int) -> None:
    import rerun as rr  # rerun: loaded only when a recording is written (`robot --help` stays fast)

    for row in truth.itertuples(index=False):
        rec.set_time("time", duration=float(_seconds(row.t_ns, t0)))
        rec.set_time("step", sequence=int(row.step))
        rec.log("robot/nodes/truth", rr.LineStrips2D([_backbone(row._asdict(), n)], colors=[(120, 120, 255)]))


def _log_curated_frames(rec: Any, poses: pd.DataFrame, n: int, t0: int) -> None:
    import rerun as rr  # rerun: loaded only when a recording is written (`robot --help` stays fast)

    for row in poses.to_dict("records"):
        rec.set_time("time", duration=float(_seconds(row["t_ns"], t0)))
        rec.set_time("frame", sequence=int(row["frame_index"]))
        kept = bool(row["kept"])
        rec.log("curation/kept", rr.Scalars(1.0 if kept else 0.0))
        if not kept:
            rec.log("curation/reason", rr.TextLog(str(row["reason"]), level=rr.TextLogLevel.WARN))
        pts = _backbone(row, n)
        if np.isfinite(pts).all(axis=1).any():
            rec.log("robot/nodes/vision", rr.LineStrips2D([pts[np.isfinite(pts).all(axis=1)]],
                                                          colors=[KEPT if kept else DROPPED]))


def _log_curated_steps(rec: Any, steps: pd.DataFrame, t0: int) -> int:
    import rerun as rr  # rerun: loaded only when a recording is written (`robot --help` stays fast)

    excluded = steps[steps["excluded"].astype(bool)]
    for row in excluded.itertuples(index=False):
        rec.set_time("time", duration=float(_seconds(row.t_ns, t0)))
        rec.set_time("step", sequence=int(row.step))
        rec.log("curation/steps", rr.TextLog(f"step {row.step} excluded: {row.exclude_reason}",
                                             level=rr.TextLogLevel.WARN))
    return len(excluded)


def curation_summary_md(poses: pd.DataFrame, steps: pd.DataFrame | None) -> str:
    """Kept / dropped frames per reason (and excluded control steps per reason), as Markdown."""
    reasons = poses.loc[~poses["kept"].astype(bool), "reason"].value_counts()
    lines = ["| frames | count |", "|---|---|", f"| kept | {int(poses['kept'].astype(bool).sum())} |"]
    lines += [f"| dropped: {r} | {int(c)} |" for r, c in reasons.items()]
    if steps is not None:
        ex = steps.loc[steps["excluded"].astype(bool), "exclude_reason"].value_counts()
        lines += ["", "| control steps | count |", "|---|---|", f"| used | {int((~steps['excluded'].astype(bool)).sum())} |"]
        lines += [f"| excluded: {r} | {int(c)} |" for r, c in ex.items()]
    return "\n".join(lines)


def _log_curated(rec: Any, folder: Path, n: int, t0: int) -> dict[str, int]:
    import rerun as rr  # rerun: loaded only when a recording is written (`robot --help` stays fast)

    poses = pd.read_parquet(folder / "poses.parquet")
    steps = pd.read_parquet(folder / "steps.parquet") if (folder / "steps.parquet").is_file() else None
    _log_curated_frames(rec, poses, n, t0)
    n_steps = _log_curated_steps(rec, steps, t0) if steps is not None else 0
    rec.log("curation/summary", rr.TextDocument(curation_summary_md(poses, steps), media_type=rr.MediaType.MARKDOWN),
            static=True)
    return {"curated_frames": len(poses), "kept": int(poses["kept"].astype(bool).sum()), "steps_excluded": n_steps}


def _tag_strips(tags: dict[int, Any], name: Any) -> tuple[list[np.ndarray], list[str]]:
    """Closed outlines of the tags and their labels (``name(tag_id)``)."""
    return [np.vstack([d.corners, d.corners[:1]]) for d in tags.values()], [name(i) for i in tags]


def _log_video(rec: Any, session: Any, t0: int, every: int, detect: Any | None) -> int:
    """Every ``every``-th received frame as JPEG, with the detected tags' outlines when ``detect``."""
    import rerun as rr  # rerun: loaded only when a recording is written (`robot --help` stays fast)

    stamps = dict(zip(session.frames["frame_index"], session.frames["t_ns"]))
    n = 0
    for frame_index, image in session.iter_video(step=max(1, every)):
        rec.set_time("time", duration=float(_seconds(stamps[frame_index], t0)))
        rec.set_time("frame", sequence=int(frame_index))
        ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 85])
        rec.log("camera/image", rr.EncodedImage(contents=jpeg.tobytes(), media_type="image/jpeg"))
        if detect is not None:
            strips, labels = detect(image)
            rec.log("camera/image/tags", rr.LineStrips2D(strips, labels=labels, colors=[(255, 200, 0)]))
        n += 1
    return n


def tag_detector(meta: dict[str, Any], vcfg: VisionConfig) -> Any:
    """image → (outlines, labels) of the session's node and board tags (families and ids from session.json;
    detection knobs ``vision`` of params)."""
    cam = meta["camera"]
    nodes = {int(i): k for k, i in enumerate(cam["node_tag_ids"])}
    board = {int(i) for i in cam["board"]}

    def detect(image: np.ndarray) -> tuple[list[np.ndarray], list[str]]:
        found = detect_tags(image, cam["tag_family"], vcfg, expect=set(nodes))
        strips, labels = _tag_strips({i: d for i, d in found.items() if i in nodes}, lambda i: f"node {nodes[i]}")
        fam = cam["board_family"]  # read_session filled it (tag_family where the session has none)
        btags = found if fam == cam["tag_family"] else detect_tags(image, fam, vcfg)
        bs, bl = _tag_strips({i: d for i, d in btags.items() if i in board}, lambda i: f"board {i}")
        return strips + bs, labels + bl

    return detect


def write_recording(session_dir: Path, out: Path, vision: VisionConfig, curated: Path | None = None,
                    every: int = 1, detect: bool = True) -> dict[str, Any]:
    """Write ``out`` (.rrd) for the session in ``session_dir`` (tags detected with ``vision``, the params'
    section); returns what went in (counts)."""
    import rerun as rr  # rerun: loaded only when a recording is written (`robot --help` stays fast)

    s = read_session(session_dir)
    n = s.n_segments
    starts = [int(t.iloc[0]) for t in (s.frames["t_ns"], s.commands["t_ns"]) if len(t)]
    t0 = min(starts) if starts else 0
    out.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(APP_ID, recording_id=s.id)
    rec.save(str(out))
    rec.log("session", rr.TextDocument(f"```json\n{json.dumps(s.meta, indent=1, default=str)}\n```",
                                       media_type=rr.MediaType.MARKDOWN), static=True)
    what: dict[str, Any] = {"session": s.id, "file": str(out)}
    what["commands"] = _send_scalars(rec, "commands", s.commands, t0, "step")
    if s.feedback is not None and len(s.feedback):
        what["racks"] = _send_scalars(rec, "racks", s.feedback, t0, None)
    what["events"] = _log_events(rec, s.events, t0)
    if s.truth is not None and len(s.truth):
        _log_truth(rec, s.truth, n, t0)
    what["frames"] = _log_video(rec, s, t0, every, tag_detector(s.meta, vision) if detect else None)
    if curated is not None:
        what.update(_log_curated(rec, curated, n, t0))
    rec.flush()
    rec.disconnect()  # closes the file sink
    return what


def run(args: argparse.Namespace) -> int:
    try:
        p = load_checked()
        sid = json.loads((args.session_dir / "session.json").read_text())["id"]
        curated = args.curated or (repo_root() / "data" / "curated" / sid)
        if args.curated is not None and not (curated / "poses.parquet").is_file():
            raise SessionError(f"{curated}: no poses.parquet (robot curate SESSION --out DIR writes one)")
        out = args.out or repo_root() / "reports" / "view" / f"{sid}.rrd"
        what = write_recording(args.session_dir, out, p.vision, curated if (curated / "poses.parquet").is_file() else None,
                               args.every, not args.no_detect)
    except (SessionError, ParamsError, OSError, KeyError, ValueError) as e:
        print(f"robot view: {e}", file=sys.stderr)
        return EXIT_USAGE
    print(f"wrote {what['file']}: {what['frames']} frames, {len(what['commands'])} command series, "
          f"{what['events']} events" + (f", curation of {what['curated_frames']} frames ({what['kept']} kept)"
                                        if "curated_frames" in what else ", not curated"))
    if args.spawn:
        subprocess.Popen([sys.executable, "-m", "rerun", str(out)])
    return EXIT_OK
