"""Boundary-aware curation of one raw session: video → node poses → gates → labels.

:func:`curate_session` reads a ``robot-session/1`` folder (closed or not, never modifying it)
and writes into ``out_dir``:

* ``poses.parquet`` — SPEC §3: one row per frame-table row, ``frame_index``, ``t_ns`` (as
  recorded), ``t_capture_ns`` (latency-corrected), ``x_k, y_k, th_k`` for k = 0..N (mm/rad,
  robot frame, NaN where unknown, headings unwrapped along the backbone), ``kept``, ``reason``.
* ``samples.parquet`` — per frame row: perception quality (markers found, reprojection error,
  sharpness) and labels (margin to the bounds, difficulty) at the capture time.
* ``steps.parquet`` — per control step: commands, ``margins`` (min over racks), ``difficulty``,
  ``excluded`` + ``exclude_reason`` (nonfinite, jam, snap, beyond_bounds), what the features stage uses.
* ``curation.json`` — latency estimate (``latency_ms``), counts per reason, jams/snaps
  detected (and the bench's own jam/snap events for comparison), warnings, the run record.

Reasons for a frame not kept, first match wins: ``dropped`` (the slot never arrived),
``gap`` (part of a run of ≥ ``gates.gap_frames`` dropped slots), ``missing_markers``,
``reprojection``, ``blur``, ``implausible`` (a segment bent beyond ``gates.max_local_bend_rad``),
``jump`` (an implausible spike against the command-predicted
motion), ``jam``, ``snap`` (the robot was jammed/slipping: pose fine, dynamics not nominal),
``beyond_bounds`` (commanded outside the refitted bounds). Curation never reads
``truth.parquet``; the validation against the twin lives in :mod:`robot.data.curation_validate`.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from robot.config import CameraConfig, load_section, require
from robot.data.curation_perception import PerceptionConfig, PerceptionResult, perceive_session
from robot.data.curation_signals import (
    InferConfig,
    JamConfig,
    LatencyConfig,
    chain_unwrap_headings,
    detect_jams,
    dilate,
    estimate_latency,
    estimate_latency_and_servo,
    fit_servo_lag,
    infer_missing_nodes,
    interp_rows,
    length_prior,
    observed_racks,
    runs,
    servo_response,
    spike_mask,
)
from robot.data.features import interpolate_poses, node_pose_columns
from robot.io import write_json_atomic, write_parquet_atomic
from robot.kinematics import Geometry, RackBounds, pcc_forward, relative_local_poses, segment_bend_length
from robot.kinematics.difficulty import DifficultyConfig, classify
from robot.session import SessionError, read_session
from robot.session.format import COMMANDS, FRAMES
from robot.vision import VisionConfig

log = logging.getLogger(__name__)

REASONS = ("dropped", "gap", "unreadable", "missing_markers", "reprojection", "blur", "implausible", "partial",
           "jump", "jam", "snap", "beyond_bounds")
PERCEPTION_REASONS = ("dropped", "gap", "unreadable", "missing_markers", "reprojection", "blur", "implausible",
                      "partial", "jump")
STEP_REASONS = ("nonfinite", "jam", "snap", "beyond_bounds", "no_pose")


@dataclass(frozen=True)
class GateConfig:
    """Perception quality gates (every dropped/flagged frame gets one reason)."""

    gap_frames: int  # a run of at least this many dropped slots is a "gap"
    max_reprojection_px: float  # tag corner reprojection error (homography/PnP residual)
    blur_ratio: float  # sharpness below this fraction of the session median: "blur"
    jump_mm: float  # spike of the observed-minus-predicted node position beyond its running median
    jump_window_frames: int  # running-median window of the spike gate (odd)
    min_nodes: int  # fewer nodes seen: "missing_markers"; more but not all: "partial" (-1: all N+1 needed)
    max_local_bend_rad: float  # an observed segment bend beyond this is not a physical pose


@dataclass(frozen=True)
class CurateConfig:
    """The ``curate`` section of params.yaml."""

    workers: int  # processes for decoding + detection (0: all cores)
    chunk_frames: int  # frames per work unit
    roi_margin_px: int  # node tags searched within this margin of the previous frame's (0: full frame)
    boundary_margin_mm: float  # a state this close to a bound is a "boundary" state (labels)
    beyond_tol_mm: float  # commands further outside the refitted bounds are "beyond_bounds"
    use_bench_events: bool  # also exclude steps around the bench's own jam/snap events
    event_pad_steps: int
    gates: GateConfig
    latency: LatencyConfig
    jams: JamConfig
    infer: InferConfig

    def validate(self, name: str = "curate") -> None:
        require(self.workers >= 0, f"{name}.workers", "processes, >= 0 (0: all cores)", self.workers)
        require(self.chunk_frames >= 1, f"{name}.chunk_frames", "frames per work unit, >= 1", self.chunk_frames)
        require(self.roi_margin_px >= 0, f"{name}.roi_margin_px", "must be >= 0 (0: full frame)", self.roi_margin_px)
        require(self.boundary_margin_mm >= 0, f"{name}.boundary_margin_mm", "must be >= 0", self.boundary_margin_mm)
        require(self.beyond_tol_mm >= 0, f"{name}.beyond_tol_mm", "must be >= 0", self.beyond_tol_mm)
        require(self.event_pad_steps >= 0, f"{name}.event_pad_steps", "must be >= 0", self.event_pad_steps)


@dataclass
class Calibration:
    """What curation takes from the calibrate stage: camera mapping and refitted bounds."""

    camera: dict[str, Any] | None = None  # data/calibration/camera.json (None: nominal camera of the session)
    bounds: RackBounds | None = None  # refitted bounds (None: the bounds recorded in the session)
    source: dict[str, str] = field(default_factory=dict)

    @classmethod
    def load(cls, folder: str | Path | None) -> Calibration:
        """Read ``camera.json`` and ``bounds.json`` from a calibration folder (missing: None)."""
        if folder is None:
            return cls()
        folder = Path(folder)
        cam = bounds = None
        src: dict[str, str] = {}
        if (folder / "camera.json").exists():
            cam = json.loads((folder / "camera.json").read_text())
            src["camera"] = str(folder / "camera.json")
        if (folder / "bounds.json").exists():
            bounds = RackBounds.from_mapping(json.loads((folder / "bounds.json").read_text()), str(folder / "bounds.json"))
            src["bounds"] = str(folder / "bounds.json")
        return cls(cam, bounds, src)


def _session_bounds(meta: dict[str, Any]) -> RackBounds:
    """The bounds recorded in session.json (its ``robot`` block)."""
    return RackBounds.from_mapping(meta["robot"], "session.json robot")


def _geometry(meta: dict[str, Any]) -> Geometry:
    r = meta["robot"]
    return Geometry(np.asarray(r["c_mm"], dtype=np.float64), float(r["length_offset_mm"]))


def require_curatable(sess: Any) -> None:
    """Stop with a :class:`SessionError` naming the table when a readable session holds nothing to curate."""
    problems = []
    if len(sess.commands) == 0:
        problems.append(f"{sess.folder / COMMANDS}: no command rows (nothing to align the video with)")
    if int((~sess.frames["dropped"].to_numpy(bool)).sum()) == 0:
        problems.append(f"{sess.folder / FRAMES}: no received frame ({len(sess.frames)} rows, all dropped or none; "
                        f"empty video)")
    if problems:
        raise SessionError("nothing to curate: " + "; ".join(problems))


def n_workers(cfg_workers: int) -> int:
    return max(1, cfg_workers if cfg_workers > 0 else (os.cpu_count() or 1))


# --------------------------------------------------------------------------- difficulty


def difficulty_labels(q: np.ndarray, geom: Geometry, bounds: RackBounds, cfg: DifficultyConfig) -> np.ndarray:
    """Difficulty bin per configuration via robot.kinematics.difficulty.classify (batched; ``cfg``: the
    ``difficulty`` section).

    Falls back to a margin/bend rule when the classifier fails (a warning in the log): extreme if the
    smallest rack margin < 3 mm or max |θ_i| > 1.2 rad, medium if < 12 mm or > 0.6 rad, else easy.
    """
    try:
        out = np.asarray(classify(q, geom, bounds, cfg))
        if out.shape == q.shape[:-1]:
            return out.astype(object)
    except Exception as e:  # noqa: BLE001 - report and fall back rather than lose the session
        log.warning("difficulty.classify failed (%s); using the margin/bend fallback", e)
    m = bounds.margins(q).min(-1)
    qs = q.reshape(*q.shape[:-1], geom.n_segments, 2)
    th = np.abs(qs[..., 0] - qs[..., 1]) / geom.c_mm
    bend = th.max(-1)
    return np.where((m < 3.0) | (bend > 1.2), "extreme", np.where((m < 12.0) | (bend > 0.6), "medium", "easy")).astype(
        object
    )


# --------------------------------------------------------------------------- main entry


def curate_session(
    session_dir: str | Path,
    out_dir: str | Path,
    cfg: CurateConfig,
    calibration: Calibration | None = None,
    *,
    camera: CameraConfig,
    vision: VisionConfig,
    difficulty: DifficultyConfig,
    perception: PerceptionResult | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Curate one session folder into ``out_dir`` (see the module doc); returns the summary.

    ``camera``, ``vision``, ``difficulty``: those sections of params (the session's own marker/tag
    fields go on top of ``camera``). ``perception`` lets a caller that already decoded the video (the
    stage, which parallelises across sessions) pass it in; otherwise the video is decoded here on
    ``cfg.workers`` cores. Reader errors (:class:`robot.session.SessionError`) propagate, naming the file.
    """
    session_dir, out_dir = Path(session_dir), Path(out_dir)
    calibration = calibration or Calibration()
    sess = read_session(session_dir)
    warnings = list(sess.warnings)
    for w in warnings:
        log.warning("%s: %s", session_dir.name, w)
    meta = sess.meta
    require_curatable(sess)
    geom = _geometry(meta)
    bounds = calibration.bounds or _session_bounds(meta)
    if calibration.bounds is None:
        warnings.append("no refitted bounds: margins use the bounds recorded in session.json")
    if perception is None:
        pcfg = PerceptionConfig(camera, vision, cfg.roi_margin_px)
        perception = perceive_session(session_dir, calibration.camera, pcfg, n_workers(cfg.workers), cfg.chunk_frames,
                                      progress=progress)
    frames = sess.frames.reset_index(drop=True)
    result = _curate_arrays(sess, frames, perception, geom, bounds, cfg, difficulty, warnings)
    poses_df, samples_df, steps_df, summary = result
    summary.update({"session": sess.id, "folder": str(session_dir), "complete": bool(sess.complete),
                    "calibration": calibration.source})
    write_parquet_atomic(out_dir / "poses.parquet", poses_df)
    write_parquet_atomic(out_dir / "samples.parquet", samples_df)
    write_parquet_atomic(out_dir / "steps.parquet", steps_df)
    write_json_atomic(out_dir / "curation.json", summary)
    return summary


@dataclass
class _FrameArrays:
    """Per frame-table row: what perception saw (NaN/False on dropped rows) and why a frame is not kept."""

    t_ns: np.ndarray
    dropped: np.ndarray
    poses: np.ndarray  # (F, N+1, 3), headings unwrapped along the backbone
    found: np.ndarray
    reproj: np.ndarray
    sharp: np.ndarray
    readable: np.ndarray
    reason: np.ndarray  # "" while the frame is kept, else the first reason that matched
    inferred: np.ndarray

    def flag(self, mask: np.ndarray, why: str) -> None:
        """Give ``why`` to the frames in ``mask`` that have no reason yet (first match wins)."""
        sel = mask & (self.reason == "")
        self.reason[sel] = why

    def usable(self) -> np.ndarray:
        """The frames without a reason so far."""
        return self.reason == ""


@dataclass
class _Commands:
    """The command stream as the signal work uses it (alignment, predicted motion)."""

    cols: list[str]
    t: np.ndarray
    q: np.ndarray  # a nonfinite row holds the last finite command
    bad: np.ndarray  # the nonfinite rows (their steps are excluded)
    control_dt: float


@dataclass
class _Reference:
    """What the camera's latency is measured against: servo feedback when there is enough, else the commands."""

    use_fb: bool
    t: np.ndarray
    q: np.ndarray
    fps: float


@dataclass
class _Steps:
    """Per control step labels: why a step is excluded, its margin and difficulty, jams/snaps found."""

    reason: np.ndarray
    margin_min: np.ndarray
    difficulty: np.ndarray
    has_pose: np.ndarray
    jam_recs: list[dict[str, Any]]
    bench_events: dict[str, int]


def _too_bent(poses: np.ndarray, max_bend_rad: float) -> np.ndarray:
    """Frames with an observed segment bend beyond ``max_bend_rad`` (not a physical pose); NaN bends pass."""
    with np.errstate(invalid="ignore"):
        bend = np.abs(relative_local_poses(poses)[..., 2])
    return np.nan_to_num(bend, nan=0.0).max(-1) > max_bend_rad


def _scatter_perception(frames: pd.DataFrame, perc: PerceptionResult, n: int, warnings: list[str]) -> _FrameArrays:
    """Perception's arrays (one row per received frame, in order) scattered onto the frame-table rows."""
    f = len(frames)
    dropped = frames["dropped"].to_numpy(bool)
    poses = np.full((f, n + 1, 3), np.nan)
    found = np.zeros((f, n + 1), bool)
    reproj = np.full(f, np.nan)
    sharp = np.full(f, np.nan)
    readable = np.zeros(f, bool)
    rows = np.flatnonzero(~dropped)
    m = min(len(rows), len(perc.poses))
    if m < len(rows):
        warnings.append(f"perception returned {len(perc.poses)} frames for {len(rows)} frame rows")
    rows = rows[:m]
    poses[rows] = perc.poses[:m]
    found[rows] = perc.found[:m]
    reproj[rows] = perc.reproj_px[:m]
    sharp[rows] = perc.sharpness[:m]
    readable[rows] = perc.readable[:m]
    return _FrameArrays(frames["t_ns"].to_numpy(np.int64), dropped, chain_unwrap_headings(poses), found, reproj,
                        sharp, readable, np.full(f, "", dtype=object), np.zeros_like(found))


def _perception_gates(fa: _FrameArrays, g: GateConfig, n: int) -> None:
    """Flag dropped/gap/unreadable/missing_markers/reprojection/blur/implausible/partial frames, in that order."""
    gap = np.zeros(len(fa.dropped), bool)
    for a, b in runs(fa.dropped):
        if b - a >= g.gap_frames:
            gap[a:b] = True
    fa.flag(fa.dropped & ~gap, "dropped")
    fa.flag(gap, "gap")
    fa.flag(~fa.dropped & ~fa.readable, "unreadable")
    # fewer than min_nodes seen: nothing worth keeping; some but not all: "partial" (flagged after the
    # image gates, so a partial frame whose missing nodes are inferred has passed every other gate)
    need = n + 1 if g.min_nodes < 0 else max(1, g.min_nodes)
    n_found = fa.found.sum(1)
    fa.flag(n_found < need, "missing_markers")
    fa.flag(fa.reproj > g.max_reprojection_px, "reprojection")
    med_sharp = float(np.nanmedian(fa.sharp)) if np.isfinite(fa.sharp).any() else np.nan
    if np.isfinite(med_sharp):
        fa.flag(fa.sharp < g.blur_ratio * med_sharp, "blur")
    fa.flag(_too_bent(fa.poses, g.max_local_bend_rad), "implausible")
    fa.flag(~fa.dropped & (n_found < n + 1), "partial")


def _read_commands(sess: Any) -> _Commands:
    """The commands; a NaN/inf row (SPEC §3: never data, its step is excluded as nonfinite) holds the last finite one.

    The held command is what a controller that refuses a non-finite target holds, so the signal
    work (alignment, predicted motion) stays defined; the steps table keeps the values as recorded.
    """
    cmd = sess.commands
    cols = [c for c in cmd.columns if c.startswith("q_cmd_")]
    q_cmd = cmd[cols].to_numpy(np.float64)
    bad = np.asarray(sess.nonfinite.get("commands", np.zeros(len(cmd), bool)), bool)
    if bad.any():
        if bad.all():
            raise SessionError(f"{sess.folder}: every commands row holds a NaN/inf value: nothing to curate")
        good = np.flatnonzero(~bad)
        src = good[np.clip(np.searchsorted(good, np.arange(len(cmd)), side="right") - 1, 0, good.size - 1)]
        src = np.where(np.arange(len(cmd)) < good[0], good[0], src)
        q_cmd = q_cmd[src]
    return _Commands(cols, cmd["t_ns"].to_numpy(np.int64), q_cmd, bad, 1.0 / float(sess.meta["control_hz"]))


def _latency_reference(sess: Any, cfg: LatencyConfig, cmds: _Commands, warnings: list[str]) -> _Reference:
    """Feedback (finite rows) when ``latency.reference`` allows it and the session has enough, else the commands."""
    ref = cfg.reference
    fb = sess.feedback
    use_fb = fb is not None and len(fb) > 10 and ref in ("auto", "feedback")
    if ref == "feedback" and not use_fb:
        warnings.append("latency.reference is feedback but the session has none: using commands")
    fps = float(sess.meta["camera"]["fps"])
    if not use_fb:
        return _Reference(False, cmds.t, cmds.q, fps)
    fb_ok = ~np.asarray(sess.nonfinite.get("feedback", np.zeros(len(fb), bool)), bool)
    q_meas = fb[[c for c in fb.columns if c.startswith("q_meas_")]].to_numpy(np.float64)[fb_ok]
    return _Reference(True, fb["t_ns"].to_numpy(np.int64)[fb_ok], q_meas, fps)


def _estimate_timing(fa: _FrameArrays, mask: np.ndarray, cmds: _Commands, ref: _Reference, geom: Geometry,
                     cfg: LatencyConfig) -> dict[str, Any]:
    """One latency estimate from the frames in ``mask`` ({"latency_ns": None} with too little data).

    Against feedback the lag found is the camera's alone; against the commands camera latency
    and servo lag are estimated together.
    """
    if len(cmds.t) < 4 or mask.sum() < 10:
        return {"latency_ns": None}
    if ref.use_fb:
        out = estimate_latency(fa.t_ns, fa.poses, mask, ref.t, ref.q, geom, cfg)
        out.pop("curve", None)
        return out
    return estimate_latency_and_servo(fa.t_ns, fa.poses, mask, cmds.t, cmds.q, geom, cfg, cmds.control_dt, ref.fps)


def _servo_of(lat: dict[str, Any]) -> dict[str, Any]:
    """The servo part of a joint latency + servo estimate (commands as the reference)."""
    return {"servo_delay_ms": lat["servo_delay_ms"], "servo_tau_ms": lat["servo_tau_ms"],
            "servo_lag_ms": lat["servo_lag_ms"], "score": lat["score"]}


def _first_latency(fa: _FrameArrays, cmds: _Commands, ref: _Reference, geom: Geometry,
                   cfg: LatencyConfig) -> tuple[dict[str, Any], dict[str, Any]]:
    """Latency over the frames that passed the perception gates, and the servo lag (fitted on feedback if any)."""
    servo: dict[str, Any] = {}
    if ref.use_fb:  # the servos' own lag, commands → feedback (no camera involved)
        servo = fit_servo_lag(cmds.t, cmds.q, ref.t, ref.q, cmds.control_dt, cfg)
    lat = _estimate_timing(fa, fa.usable(), cmds, ref, geom, cfg)
    if not ref.use_fb and lat.get("latency_ns") is not None:
        servo = _servo_of(lat)
    return lat, servo


def _command_model(lat: dict[str, Any], servo: dict[str, Any], cmds: _Commands, t_ns: np.ndarray,
                   warnings: list[str]) -> tuple[int, np.ndarray | None]:
    """Command → observation model: the total lag (ns) and the servo response at the frames' capture times.

    The lag is the response's low-frequency equivalent delay, for aligning observations with
    command steps: camera latency + servo dead time + τ + half a period of zero-order hold.
    """
    latency_ns = lat.get("latency_ns")
    servo_ok = servo.get("servo_lag_ms") is not None
    s_delay = float(servo["servo_delay_ms"]) if servo_ok else 0.0
    s_tau = float(servo["servo_tau_ms"]) if servo_ok else 0.0
    if latency_ns is None:
        warnings.append("latency could not be estimated (too little usable motion): assuming 0")
        latency_ns = 0
    t_srv, q_srv = servo_response(cmds.t, cmds.q, cmds.control_dt, s_tau, s_delay)
    total_lag_ns = int(round(latency_ns + (s_delay + s_tau) * 1e6 + 0.5 * cmds.control_dt * 1e9))
    q_at_frames = interp_rows(t_srv, q_srv, t_ns - int(latency_ns)) if len(cmds.t) >= 2 else None
    return total_lag_ns, q_at_frames


def _infer_partial(fa: _FrameArrays, q_at_frames: np.ndarray | None, geom: Geometry,
                   cfg: CurateConfig) -> dict[str, Any]:
    """Infer a partial frame's missing nodes from its neighbours + PCC where well-posed; returns the counts.

    A frame whose every node is then known is kept again, unless the inferred pose is implausible.
    """
    cand = fa.reason == "partial"
    if q_at_frames is None or not cand.any():
        return {}
    lengths = segment_bend_length(q_at_frames, geom)[1]
    bias, l_sd, l_rec = length_prior(fa.poses, fa.usable(), lengths, geom, cfg.infer)
    fa.poses, fa.inferred, counts = infer_missing_nodes(fa.poses, fa.found, lengths + bias, cand, cfg.infer, l_sd)
    done = cand & np.all(np.isfinite(fa.poses[..., :2]), axis=(1, 2))
    fa.reason[done] = ""
    fa.flag(done & _too_bent(fa.poses, cfg.gates.max_local_bend_rad), "implausible")
    return {**counts, "length_prior": l_rec}


def _jump_gate(fa: _FrameArrays, q_at_frames: np.ndarray | None, geom: Geometry, g: GateConfig) -> None:
    """Flag "jump": a spike of observed minus command-predicted node positions."""
    if q_at_frames is None:
        return
    pred = pcc_forward(q_at_frames, geom)
    resid = fa.poses[:, 1:, :2] - pred[:, 1:, :2]
    fa.flag(spike_mask(resid, fa.usable(), g.jump_window_frames, g.jump_mm), "jump")


def _mark_bench_events(ev: pd.DataFrame | None, t_cmd: np.ndarray, jam: np.ndarray, snap: np.ndarray,
                       cfg: CurateConfig) -> dict[str, int]:
    """Count the bench's own jam/snap events and (``use_bench_events``) add their padded steps to jam/snap in place."""
    big_t = len(t_cmd)
    bench_events: dict[str, int] = {}
    if ev is None or not len(ev):
        return bench_events
    for kind in ("jam", "snap"):
        te = ev.loc[ev["kind"] == kind, "t_ns"].to_numpy(np.int64)
        bench_events[kind] = int(te.size)
        if cfg.use_bench_events and te.size and big_t:
            idx = np.clip(np.searchsorted(t_cmd, te), 0, big_t - 1)
            mark = np.zeros(big_t, bool)
            mark[idx] = True
            target = jam if kind == "jam" else snap
            target |= dilate(mark, cfg.event_pad_steps)
    return bench_events


def _step_labels(sess: Any, fa: _FrameArrays, cmds: _Commands, total_lag_ns: int, fps: float, geom: Geometry,
                 bounds: RackBounds, cfg: CurateConfig, diff_cfg: DifficultyConfig) -> _Steps:
    """Per control step: observed racks, jams/snaps, bounds margins, difficulty and the exclusion reason."""
    big_t = len(cmds.t)
    ok_idx = np.flatnonzero(fa.usable())
    p_steps, ok_steps = interpolate_poses(fa.t_ns[ok_idx] - total_lag_ns, fa.poses[ok_idx], cmds.t,
                                          int(round(3.5 / fps * 1e9)))
    q_obs = np.where(ok_steps[:, None], observed_racks(np.nan_to_num(p_steps), geom), np.nan)
    margins = bounds.margins(cmds.q) if big_t else np.zeros((0, 2 * geom.n_segments))
    jam, snap, jam_recs = detect_jams(cmds.q, np.nan_to_num(q_obs), ok_steps, margins, cfg.jams)
    bench_events = _mark_bench_events(sess.events, cmds.t, jam, snap, cfg)
    margin_min = margins.min(-1) if big_t else np.zeros(0)
    beyond = margin_min < -cfg.beyond_tol_mm
    difficulty = difficulty_labels(cmds.q, geom, bounds, diff_cfg) if big_t else np.zeros(0, object)
    step_reason = np.full(big_t, "", dtype=object)
    for mask, why in ((cmds.bad, "nonfinite"), (beyond, "beyond_bounds"), (snap, "snap"), (jam, "jam")):
        step_reason[mask & (step_reason == "")] = why
    return _Steps(step_reason, margin_min, difficulty, ok_steps, jam_recs, bench_events)


def _steps_frame(commands: pd.DataFrame, cmds: _Commands, st: _Steps, boundary_margin_mm: float) -> pd.DataFrame:
    """steps.parquet: the commands as recorded (a nonfinite step keeps its NaN/inf, and is excluded) + labels."""
    steps_df = pd.DataFrame({"step": commands["step"].to_numpy(np.int64), "t_ns": cmds.t})
    q_sent = commands[cmds.cols].to_numpy(np.float64)
    for j, c in enumerate(cmds.cols):
        steps_df[c] = q_sent[:, j]
    steps_df["margin_min_mm"] = st.margin_min
    steps_df["boundary"] = st.margin_min < boundary_margin_mm
    steps_df["difficulty"] = pd.Series(st.difficulty, dtype=object)
    steps_df["has_pose"] = st.has_pose
    steps_df["excluded"] = st.reason != ""
    steps_df["exclude_reason"] = pd.Series(st.reason, dtype=object)
    return steps_df


def _frame_step_labels(fa: _FrameArrays, t_cmd: np.ndarray, st: _Steps,
                       total_lag_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """Frames inside jam/snap/beyond_bounds steps get the step's reason (after perception's); their margin, difficulty."""
    big_t = len(t_cmd)
    if not big_t:
        return np.full(len(fa.t_ns), np.nan), np.full(len(fa.t_ns), "", dtype=object)
    k = np.clip(np.searchsorted(t_cmd, fa.t_ns - total_lag_ns, side="right") - 1, 0, big_t - 1)
    fr_step_reason = st.reason[k]
    for why in ("jam", "snap", "beyond_bounds"):
        fa.flag(fr_step_reason == why, why)
    return st.margin_min[k], st.difficulty[k]


def _second_latency_pass(fa: _FrameArrays, lat: dict[str, Any], servo: dict[str, Any], n_unusable: int,
                         cmds: _Commands, ref: _Reference, geom: Geometry,
                         cfg: LatencyConfig) -> tuple[dict[str, Any], dict[str, Any]]:
    """Latency again without the jammed/slipping stretches (their motion is not the reference's), when any were found.

    ``n_unusable`` counts the frames not kept before the step reasons were applied; this is the
    estimate the poses are aligned with.
    """
    kept = fa.usable()
    if lat.get("latency_ns") is None or (fa.reason != "").sum() <= n_unusable or kept.sum() < 10:
        return lat, servo
    lat2 = _estimate_timing(fa, kept, cmds, ref, geom, cfg)
    if lat2.get("latency_ns") is None:
        return lat, servo
    lat = dict(lat2, first_pass_ms=lat["latency_ms"])
    return lat, (servo if ref.use_fb else _servo_of(lat))


def _poses_frame(frames: pd.DataFrame, fa: _FrameArrays, t_cap: np.ndarray, n: int) -> pd.DataFrame:
    """poses.parquet (SPEC §3): per frame row, times, node poses, kept and reason."""
    poses_df = pd.DataFrame({"frame_index": frames["frame_index"].to_numpy(np.int64), "t_ns": fa.t_ns,
                             "t_capture_ns": t_cap.astype(np.int64)})
    flat = fa.poses.reshape(len(fa.t_ns), 3 * (n + 1))
    for j, c in enumerate(node_pose_columns(n)):
        poses_df[c] = flat[:, j]
    poses_df["kept"] = fa.usable()
    poses_df["reason"] = pd.Series(fa.reason, dtype=object).astype(str)
    return poses_df


def _samples_frame(frame_index: pd.Series, fa: _FrameArrays, fr_margin: np.ndarray, fr_diff: np.ndarray,
                   boundary_margin_mm: float, n: int) -> pd.DataFrame:
    """samples.parquet: per frame row, perception quality and the labels at the capture time."""
    return pd.DataFrame({
        "frame_index": frame_index,
        "markers_found": fa.found.sum(1).astype(np.int64),
        "nodes_inferred": fa.inferred.sum(1).astype(np.int64),
        # bit k set: node k seen (found) / inferred from its neighbours
        "found_mask": (fa.found.astype(np.int64) << np.arange(n + 1)).sum(1),
        "inferred_mask": (fa.inferred.astype(np.int64) << np.arange(n + 1)).sum(1),
        "reprojection_px": fa.reproj,
        "sharpness": fa.sharp,
        "margin_min_mm": fr_margin,
        "boundary": fr_margin < boundary_margin_mm,
        "difficulty": pd.Series(fr_diff, dtype=object).astype(str),
    })


def _latency_summary(lat: dict[str, Any], servo: dict[str, Any], use_fb: bool, total_lag_ns: int) -> dict[str, Any]:
    """curation.json's latency and servo part."""
    return {
        "latency_ms": None if lat.get("latency_ns") is None else float(lat["latency_ms"]),
        "latency": {k: v for k, v in lat.items() if k != "curve"},
        "latency_reference": "feedback" if use_fb else "commands",
        # SPEC §3: the servos' own lag behind their commands, apart from the camera's latency
        "servo_lag_ms": servo.get("servo_lag_ms"),
        "servo": {**servo, "model": "first-order lag of zero-order-held commands + dead time",
                  "source": "feedback" if use_fb else "commands vs poses (dead time counted in latency)"},
        "latency_uncertainty_ms": lat.get("latency_uncertainty_ms"),
        "latency_separable": lat.get("separable", True if use_fb and lat.get("latency_ns") is not None else None),
        "command_to_observation_lag_ms": total_lag_ns / 1e6,
    }


def _frame_summary(fa: _FrameArrays, n: int, infer_counts: dict[str, Any]) -> dict[str, Any]:
    """curation.json's frame part: kept frames, the node funnel, counts per reason."""
    kept, found, inferred, arrived = fa.usable(), fa.found, fa.inferred, ~fa.dropped
    counts = {r: int((fa.reason == r).sum()) for r in REASONS}
    return {
        "frames": int(len(fa.t_ns)),
        "frames_kept": int(kept.sum()),
        # the funnel at node level: of the nodes of the frames that arrived, seen / inferred / known in kept frames
        "nodes": {
            "arrived": int(arrived.sum() * (n + 1)),
            "seen": int(found[arrived].sum()),
            "inferred": int(inferred.sum()),
            "known_in_kept_frames": int(((found | inferred) & kept[:, None]).sum()),
            "seen_fraction": float(found[arrived].mean()) if arrived.any() else None,
            "kept_fraction": float((found | inferred)[kept].sum() / max(arrived.sum() * (n + 1), 1)),
        },
        "frames_partial_inferred": int((inferred.any(1) & kept).sum()),
        "inference": infer_counts,
        "counts": counts,
        "perception_dropped": int(sum(counts[r] for r in PERCEPTION_REASONS)),
    }


def _step_summary(st: _Steps) -> dict[str, Any]:
    """curation.json's step part: excluded steps per reason, jams/snaps found and the bench's own events."""
    return {
        "steps": int(len(st.reason)),
        "steps_excluded": {r: int((st.reason == r).sum()) for r in ("nonfinite", "jam", "snap", "beyond_bounds")},
        "steps_with_pose": int(st.has_pose.sum()),
        "jams_detected": sum(1 for r in st.jam_recs if r["kind"] == "jam"),
        "snaps_detected": sum(1 for r in st.jam_recs if r["kind"] == "snap"),
        "bench_events": st.bench_events,
        "jam_records": st.jam_recs[:500],
        "difficulty_counts": {str(k): int(v) for k, v in pd.Series(st.difficulty).value_counts().items()},
    }


def _curate_arrays(
    sess: Any,
    frames: pd.DataFrame,
    perc: PerceptionResult,
    geom: Geometry,
    bounds: RackBounds,
    cfg: CurateConfig,
    diff_cfg: DifficultyConfig,
    warnings: list[str],
) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame, dict[str, Any]]:
    """Curation of one read session's arrays, in the module doc's order: poses, samples, steps, summary.

    Perception gates → latency (first pass) → partial-frame inference → jump gate → step labels
    → step reasons on the frames → second latency pass (the one the poses are aligned with).
    """
    n, g = geom.n_segments, cfg.gates
    fa = _scatter_perception(frames, perc, n, warnings)
    _perception_gates(fa, g, n)
    cmds = _read_commands(sess)
    ref = _latency_reference(sess, cfg.latency, cmds, warnings)
    lat, servo = _first_latency(fa, cmds, ref, geom, cfg.latency)
    total_lag_ns, q_at_frames = _command_model(lat, servo, cmds, fa.t_ns, warnings)
    infer_counts = _infer_partial(fa, q_at_frames, geom, cfg)
    _jump_gate(fa, q_at_frames, geom, g)
    n_unusable = int((fa.reason != "").sum())
    st = _step_labels(sess, fa, cmds, total_lag_ns, ref.fps, geom, bounds, cfg, diff_cfg)
    steps_df = _steps_frame(sess.commands, cmds, st, cfg.boundary_margin_mm)
    fr_margin, fr_diff = _frame_step_labels(fa, cmds.t, st, total_lag_ns)
    lat, servo = _second_latency_pass(fa, lat, servo, n_unusable, cmds, ref, geom, cfg.latency)
    if lat.get("warning") and lat.get("latency_ns") is not None:
        warnings.append(lat["warning"])
    t_cap = fa.t_ns - int(lat.get("latency_ns") or 0)
    poses_df = _poses_frame(frames, fa, t_cap, n)
    samples_df = _samples_frame(poses_df["frame_index"], fa, fr_margin, fr_diff, cfg.boundary_margin_mm, n)
    summary = {**_latency_summary(lat, servo, ref.use_fb, total_lag_ns), **_frame_summary(fa, n, infer_counts),
               **_step_summary(st), "warnings": warnings}
    return poses_df, samples_df, steps_df, summary


def curation_config(params: dict[str, Any]) -> CurateConfig:
    return load_section(CurateConfig, "curate", params)


__all__ = [
    "Calibration",
    "CurateConfig",
    "GateConfig",
    "REASONS",
    "curate_session",
    "curation_config",
    "difficulty_labels",
    "require_curatable",
]
