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

import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from robot.data.curation_perception import PerceptionResult, perceive_session
from robot.data.curation_signals import (
    InferConfig,
    JamConfig,
    LatencyConfig,
    chain_unwrap_headings,
    detect_jams,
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


@dataclass
class Calibration:
    """What curation takes from the calibrate stage: camera mapping and refitted bounds."""

    camera: dict[str, Any] | None = None  # data/calibration/camera.json (None: nominal camera of the session)
    bounds: RackBounds | None = None  # refitted bounds (None: the bounds recorded in the session)
    source: dict[str, str] = field(default_factory=dict)

    @classmethod
    def load(cls, folder: str | Path | None) -> Calibration:
        """Read ``camera.json`` and ``bounds.json`` from a calibration folder (missing: None)."""
        import json

        if folder is None:
            return cls()
        folder = Path(folder)
        cam = bounds = None
        src: dict[str, str] = {}
        if (folder / "camera.json").exists():
            cam = json.loads((folder / "camera.json").read_text())
            src["camera"] = str(folder / "camera.json")
        if (folder / "bounds.json").exists():
            bounds = bounds_from_json(json.loads((folder / "bounds.json").read_text()))
            src["bounds"] = str(folder / "bounds.json")
        return cls(cam, bounds, src)


def bounds_from_json(d: dict[str, Any]) -> RackBounds:
    """RackBounds from a bounds JSON: {rack_min_mm, rack_max_mm, f_min, f_max} (optionally under "bounds")."""
    b = d.get("bounds", d)
    f_min = b["f_min"]
    f_max = b["f_max"]
    return RackBounds(
        float(d.get("rack_min_mm", b.get("rack_min_mm", 10.0))),
        float(d.get("rack_max_mm", b.get("rack_max_mm", 160.0))),
        tuple(np.asarray(c, dtype=np.float64) for c in f_min),
        tuple(np.asarray(c, dtype=np.float64) for c in f_max),
    )


def _session_bounds(meta: dict[str, Any]) -> RackBounds:
    r = meta["robot"]
    return RackBounds(
        float(r["rack_min_mm"]),
        float(r["rack_max_mm"]),
        tuple(np.asarray(c, dtype=np.float64) for c in r["bounds"]["f_min"]),
        tuple(np.asarray(c, dtype=np.float64) for c in r["bounds"]["f_max"]),
    )


def _geometry(meta: dict[str, Any]) -> Geometry:
    r = meta["robot"]
    return Geometry(np.asarray(r["c_mm"], dtype=np.float64), float(r["length_offset_mm"]))


def require_curatable(sess: Any) -> None:
    """Stop with a :class:`SessionError` naming the table when a readable session holds nothing to curate."""
    from robot.session import SessionError
    from robot.session.format import COMMANDS, FRAMES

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


def difficulty_labels(q: np.ndarray, geom: Geometry, bounds: RackBounds, params: dict[str, Any] | None) -> np.ndarray:
    """Difficulty bin per configuration via robot.kinematics.difficulty.classify (batched).

    Falls back to a margin/bend rule when the classifier is unavailable (documented in
    docs/curation.md): extreme if the smallest rack margin < 3 mm or max |θ_i| > 1.2 rad,
    medium if < 12 mm or > 0.6 rad, else easy.
    """
    try:
        from robot.kinematics import difficulty as _diff  # the twin engineer's classifier
    except ImportError:
        _diff = None
    if _diff is not None:
        cfg = None
        if hasattr(_diff, "difficulty_config"):
            cfg = _diff.difficulty_config(params) if params is not None else None
        try:
            out = _diff.classify(q, geom, bounds, cfg)
            out = np.asarray(out)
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
    params: dict[str, Any] | None = None,
    perception: PerceptionResult | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Curate one session folder into ``out_dir`` (see the module doc); returns the summary.

    ``perception`` lets a caller that already decoded the video (the stage, which parallelises
    across sessions) pass it in; otherwise the video is decoded here on ``cfg.workers`` cores.
    Reader errors (:class:`robot.session.SessionError`) propagate, naming the file.
    """
    from robot.session import read_session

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
        perception = perceive_session(session_dir, calibration.camera, params, n_workers(cfg.workers),
                                      cfg.chunk_frames, progress=progress)
    frames = sess.frames.reset_index(drop=True)
    result = _curate_arrays(sess, frames, perception, geom, bounds, cfg, params, warnings)
    poses_df, samples_df, steps_df, summary = result
    summary.update({"session": sess.id, "folder": str(session_dir), "complete": bool(sess.complete),
                    "calibration": calibration.source})
    write_parquet_atomic(out_dir / "poses.parquet", poses_df)
    write_parquet_atomic(out_dir / "samples.parquet", samples_df)
    write_parquet_atomic(out_dir / "steps.parquet", steps_df)
    write_json_atomic(out_dir / "curation.json", summary)
    return summary


def _curate_arrays(
    sess: Any,
    frames: pd.DataFrame,
    perc: PerceptionResult,
    geom: Geometry,
    bounds: RackBounds,
    cfg: CurateConfig,
    params: dict[str, Any] | None,
    warnings: list[str],
) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame, dict[str, Any]]:
    n = geom.n_segments
    g = cfg.gates
    f = len(frames)
    dropped = frames["dropped"].to_numpy(bool)
    t_ns = frames["t_ns"].to_numpy(np.int64)
    # perception arrays are per non-dropped row, in order: scatter to frame rows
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
    poses = chain_unwrap_headings(poses)

    reason = np.full(f, "", dtype=object)

    def flag(mask: np.ndarray, why: str) -> None:
        sel = mask & (reason == "")
        reason[sel] = why

    gap = np.zeros(f, bool)
    for a, b in runs(dropped):
        if b - a >= g.gap_frames:
            gap[a:b] = True
    flag(dropped & ~gap, "dropped")
    flag(gap, "gap")
    flag(~dropped & ~readable, "unreadable")
    # fewer than min_nodes seen: nothing worth keeping; some but not all: "partial" (flagged after the
    # image gates, so a partial frame whose missing nodes are inferred has passed every other gate)
    need = n + 1 if g.min_nodes < 0 else max(1, g.min_nodes)
    n_found = found.sum(1)
    flag(n_found < need, "missing_markers")
    flag(reproj > g.max_reprojection_px, "reprojection")
    med_sharp = float(np.nanmedian(sharp)) if np.isfinite(sharp).any() else np.nan
    if np.isfinite(med_sharp):
        flag(sharp < g.blur_ratio * med_sharp, "blur")
    with np.errstate(invalid="ignore"):
        bend = np.abs(relative_local_poses(poses)[..., 2])
    flag(np.nan_to_num(bend, nan=0.0).max(-1) > g.max_local_bend_rad, "implausible")
    flag(~dropped & (n_found < n + 1), "partial")
    usable = reason == ""

    # ---- latency: align the observed motion with the command (or feedback) stream
    cmd = sess.commands
    cmd_cols = [c for c in cmd.columns if c.startswith("q_cmd_")]
    t_cmd = cmd["t_ns"].to_numpy(np.int64)
    q_cmd = cmd[cmd_cols].to_numpy(np.float64)
    # SPEC §3: a NaN/inf command is never data. Its step is excluded (reason nonfinite); for the
    # signal work (alignment, predicted motion) the last finite command stands in, which is what a
    # controller that refuses a non-finite target holds.
    cmd_bad = np.asarray(getattr(sess, "nonfinite", {}).get("commands", np.zeros(len(cmd), bool)), bool)
    if cmd_bad.any():
        if cmd_bad.all():
            from robot.session import SessionError

            raise SessionError(f"{sess.folder}: every commands row holds a NaN/inf value: nothing to curate")
        good = np.flatnonzero(~cmd_bad)
        src = good[np.clip(np.searchsorted(good, np.arange(len(cmd)), side="right") - 1, 0, good.size - 1)]
        src = np.where(np.arange(len(cmd)) < good[0], good[0], src)
        q_cmd = q_cmd[src]
    control_dt = 1.0 / float(sess.meta["control_hz"])
    ref = cfg.latency.reference
    fb = sess.feedback
    use_fb = fb is not None and len(fb) > 10 and ref in ("auto", "feedback")
    if ref == "feedback" and not use_fb:
        warnings.append("latency.reference is feedback but the session has none: using commands")
    if use_fb:
        fb_ok = ~np.asarray(getattr(sess, "nonfinite", {}).get("feedback", np.zeros(len(fb), bool)), bool)
        t_ref = fb["t_ns"].to_numpy(np.int64)[fb_ok]
        q_ref = fb[[c for c in fb.columns if c.startswith("q_meas_")]].to_numpy(np.float64)[fb_ok]
    else:
        t_ref, q_ref = t_cmd, q_cmd
    fps = float(sess.meta["camera"]["fps"])
    servo: dict[str, Any] = {}
    if use_fb:  # the servos' own lag, commands → feedback (no camera involved)
        servo = fit_servo_lag(t_cmd, q_cmd, t_ref, q_ref, control_dt, cfg.latency)

    def timing(mask: np.ndarray) -> dict[str, Any]:
        if len(t_cmd) < 4 or mask.sum() < 10:
            return {"latency_ns": None}
        if use_fb:
            out = estimate_latency(t_ns, poses, mask, t_ref, q_ref, geom, cfg.latency)
            out.pop("curve", None)
            return out
        return estimate_latency_and_servo(t_ns, poses, mask, t_cmd, q_cmd, geom, cfg.latency, control_dt, fps)

    lat = timing(usable)
    if not use_fb and lat.get("latency_ns") is not None:
        servo = {"servo_delay_ms": lat["servo_delay_ms"], "servo_tau_ms": lat["servo_tau_ms"],
                 "servo_lag_ms": lat["servo_lag_ms"], "score": lat["score"]}
    latency_ns = lat.get("latency_ns")
    servo_ok = servo.get("servo_lag_ms") is not None
    s_delay = float(servo["servo_delay_ms"]) if servo_ok else 0.0
    s_tau = float(servo["servo_tau_ms"]) if servo_ok else 0.0
    if latency_ns is None:
        warnings.append("latency could not be estimated (too little usable motion): assuming 0")
        latency_ns = 0
    # command → observation model: the servo response to the commands, seen latency_ns later
    t_srv, q_srv = servo_response(t_cmd, q_cmd, control_dt, s_tau, s_delay)
    # its low-frequency equivalent delay (for aligning observations with command steps):
    # camera latency + servo dead time + τ + half a period of zero-order hold
    total_lag_ns = int(round(latency_ns + (s_delay + s_tau) * 1e6 + 0.5 * control_dt * 1e9))
    t_cap = t_ns - int(latency_ns)

    # ---- partial frames: infer a missing node from its neighbours + PCC where well-posed
    q_at_frames = interp_rows(t_srv, q_srv, t_ns - int(latency_ns)) if len(t_cmd) >= 2 else None
    inferred = np.zeros_like(found)
    infer_counts: dict[str, Any] = {}
    cand = reason == "partial"
    if q_at_frames is not None and cand.any():
        lengths = segment_bend_length(q_at_frames, geom)[1]
        bias, l_sd, l_rec = length_prior(poses, usable, lengths, geom, cfg.infer)
        poses, inferred, infer_counts = infer_missing_nodes(poses, found, lengths + bias, cand, cfg.infer, l_sd)
        infer_counts = {**infer_counts, "length_prior": l_rec}
        done = cand & np.all(np.isfinite(poses[..., :2]), axis=(1, 2))
        with np.errstate(invalid="ignore"):
            bend2 = np.abs(relative_local_poses(poses)[..., 2])
        reason[done] = ""
        flag(done & (np.nan_to_num(bend2, nan=0.0).max(-1) > g.max_local_bend_rad), "implausible")
    usable = reason == ""

    # ---- implausible jumps: spike of observed minus command-predicted node positions
    if q_at_frames is not None:
        pred = pcc_forward(q_at_frames, geom)
        resid = poses[:, 1:, :2] - pred[:, 1:, :2]
        flag(spike_mask(resid, usable, g.jump_window_frames, g.jump_mm), "jump")
    usable = reason == ""

    # ---- per control step: observed racks, jams/snaps, bounds margins, difficulty
    big_t = len(t_cmd)
    ok_idx = np.flatnonzero(usable)
    p_steps, ok_steps = interpolate_poses(t_ns[ok_idx] - total_lag_ns, poses[ok_idx], t_cmd,
                                          int(round(3.5 / float(sess.meta["camera"]["fps"]) * 1e9)))
    q_obs = np.where(ok_steps[:, None], observed_racks(np.nan_to_num(p_steps), geom), np.nan)
    margins = bounds.margins(q_cmd) if big_t else np.zeros((0, 2 * n))
    jam, snap, jam_recs = detect_jams(q_cmd, np.nan_to_num(q_obs), ok_steps, margins, cfg.jams)
    ev = sess.events
    bench_events: dict[str, int] = {}
    if ev is not None and len(ev):
        for kind in ("jam", "snap"):
            te = ev.loc[ev["kind"] == kind, "t_ns"].to_numpy(np.int64)
            bench_events[kind] = int(te.size)
            if cfg.use_bench_events and te.size and big_t:
                idx = np.clip(np.searchsorted(t_cmd, te), 0, big_t - 1)
                mark = np.zeros(big_t, bool)
                mark[idx] = True
                from robot.data.curation_signals import dilate

                target = jam if kind == "jam" else snap
                target |= dilate(mark, cfg.event_pad_steps)
    margin_min = margins.min(-1) if big_t else np.zeros(0)
    beyond = margin_min < -cfg.beyond_tol_mm
    difficulty = difficulty_labels(q_cmd, geom, bounds, params) if big_t else np.zeros(0, object)
    step_reason = np.full(big_t, "", dtype=object)
    for mask, why in ((cmd_bad, "nonfinite"), (beyond, "beyond_bounds"), (snap, "snap"), (jam, "jam")):
        step_reason[mask & (step_reason == "")] = why
    steps_df = pd.DataFrame({"step": cmd["step"].to_numpy(np.int64), "t_ns": t_cmd})
    q_sent = cmd[cmd_cols].to_numpy(np.float64)  # as recorded: a nonfinite step keeps its NaN/inf (and is excluded)
    for j, c in enumerate(cmd_cols):
        steps_df[c] = q_sent[:, j]
    steps_df["margin_min_mm"] = margin_min
    steps_df["boundary"] = margin_min < cfg.boundary_margin_mm
    steps_df["difficulty"] = pd.Series(difficulty, dtype=object)
    steps_df["has_pose"] = ok_steps
    steps_df["excluded"] = step_reason != ""
    steps_df["exclude_reason"] = pd.Series(step_reason, dtype=object)

    # ---- frames inside excluded steps carry the step's reason (after perception reasons)
    if big_t:
        k = np.clip(np.searchsorted(t_cmd, t_ns - total_lag_ns, side="right") - 1, 0, big_t - 1)
        fr_step_reason = step_reason[k]
        for why in ("jam", "snap", "beyond_bounds"):
            flag(fr_step_reason == why, why)
        fr_margin = margin_min[k]
        fr_diff = difficulty[k]
    else:
        fr_margin = np.full(f, np.nan)
        fr_diff = np.full(f, "", dtype=object)
    kept = reason == ""
    # ---- second latency pass without the jammed/slipping stretches (their motion is not the
    # reference's): the estimate the poses are aligned with
    if lat.get("latency_ns") is not None and (reason != "").sum() > (~usable).sum() and kept.sum() >= 10:
        lat2 = timing(kept)
        if lat2.get("latency_ns") is not None:
            lat = dict(lat2, first_pass_ms=lat["latency_ms"])
            latency_ns = int(lat["latency_ns"])
            t_cap = t_ns - latency_ns
            if not use_fb:
                servo = {"servo_delay_ms": lat["servo_delay_ms"], "servo_tau_ms": lat["servo_tau_ms"],
                         "servo_lag_ms": lat["servo_lag_ms"], "score": lat["score"]}
    if lat.get("warning") and lat.get("latency_ns") is not None:
        warnings.append(lat["warning"])

    poses_df = pd.DataFrame({"frame_index": frames["frame_index"].to_numpy(np.int64), "t_ns": t_ns,
                             "t_capture_ns": t_cap.astype(np.int64)})
    flat = poses.reshape(f, 3 * (n + 1))
    for j, c in enumerate(node_pose_columns(n)):
        poses_df[c] = flat[:, j]
    poses_df["kept"] = kept
    poses_df["reason"] = pd.Series(reason, dtype=object).astype(str)
    samples_df = pd.DataFrame({
        "frame_index": poses_df["frame_index"],
        "markers_found": found.sum(1).astype(np.int64),
        "nodes_inferred": inferred.sum(1).astype(np.int64),
        # bit k set: node k seen (found) / inferred from its neighbours
        "found_mask": (found.astype(np.int64) << np.arange(n + 1)).sum(1),
        "inferred_mask": (inferred.astype(np.int64) << np.arange(n + 1)).sum(1),
        "reprojection_px": reproj,
        "sharpness": sharp,
        "margin_min_mm": fr_margin,
        "boundary": fr_margin < cfg.boundary_margin_mm,
        "difficulty": pd.Series(fr_diff, dtype=object).astype(str),
    })
    counts = {r: int((reason == r).sum()) for r in REASONS}
    summary: dict[str, Any] = {
        "latency_ms": None if lat.get("latency_ns") is None else float(lat["latency_ms"]),
        "latency": {k2: v for k2, v in lat.items() if k2 != "curve"},
        "latency_reference": "feedback" if use_fb else "commands",
        # SPEC §3: the servos' own lag behind their commands, apart from the camera's latency
        "servo_lag_ms": servo.get("servo_lag_ms"),
        "servo": {**servo, "model": "first-order lag of zero-order-held commands + dead time",
                  "source": "feedback" if use_fb else "commands vs poses (dead time counted in latency)"},
        "latency_uncertainty_ms": lat.get("latency_uncertainty_ms"),
        "latency_separable": lat.get("separable", True if use_fb and lat.get("latency_ns") is not None else None),
        "command_to_observation_lag_ms": total_lag_ns / 1e6,
        "frames": int(f),
        "frames_kept": int(kept.sum()),
        # the funnel at node level: of the nodes of the frames that arrived, seen / inferred / known in kept frames
        "nodes": {
            "arrived": int((~dropped).sum() * (n + 1)),
            "seen": int(found[~dropped].sum()),
            "inferred": int(inferred.sum()),
            "known_in_kept_frames": int(((found | inferred) & kept[:, None]).sum()),
            "seen_fraction": float(found[~dropped].mean()) if (~dropped).any() else None,
            "kept_fraction": float((found | inferred)[kept].sum() / max((~dropped).sum() * (n + 1), 1)),
        },
        "frames_partial_inferred": int((inferred.any(1) & kept).sum()),
        "inference": infer_counts,
        "counts": counts,
        "perception_dropped": int(sum(counts[r] for r in PERCEPTION_REASONS)),
        "steps": int(big_t),
        "steps_excluded": {r: int((step_reason == r).sum()) for r in ("nonfinite", "jam", "snap", "beyond_bounds")},
        "steps_with_pose": int(ok_steps.sum()),
        "jams_detected": sum(1 for r in jam_recs if r["kind"] == "jam"),
        "snaps_detected": sum(1 for r in jam_recs if r["kind"] == "snap"),
        "bench_events": bench_events,
        "jam_records": jam_recs[:500],
        "difficulty_counts": {str(k2): int(v) for k2, v in pd.Series(difficulty).value_counts().items()},
        "warnings": warnings,
    }
    return poses_df, samples_df, steps_df, summary


def curation_config(params: dict[str, Any] | None = None) -> CurateConfig:
    from robot.config import load_section

    return load_section(CurateConfig, "curate", params)


__all__ = [
    "Calibration",
    "CurateConfig",
    "GateConfig",
    "REASONS",
    "bounds_from_json",
    "curate_session",
    "curation_config",
    "difficulty_labels",
    "require_curatable",
]
