"""Validation of curation against the twin's truth — the ONLY curation code that reads truth.

Run by the ``curate`` stage after curation proper (which never opens ``truth.parquet``), on
sim sessions only. What "true" means on the twin (robot/bench/sim.py):

* The pose in frame k is the plant's pose at the first control tick at or after the frame's
  capture slot ``first_capture + k / fps`` (the twin renders the pose of that tick), i.e. the
  truth row at that tick. Node/heading errors compare kept curated frames with it.
* The true latency of a frame is its recorded ``t_ns`` minus that tick; the session's true
  latency is the median over frames. ``latency_error_frames`` = |estimated − true| · fps.
* The hidden jam boundary of rack L of segment i is f_max_i(q_R) + jam_offset (upper) and
  f_min_i(q_R) − jam_offset (lower), jam_offset drawn per session (``sim.session_draw``).
  ``bounds_rms_mm`` compares the refitted f_min/f_max (data/calibration/bounds.json) with the
  session-mean hidden boundary over the q_R range the probes visited, per segment and side.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.polynomial import polynomial as P

from robot.data.curation import PERCEPTION_REASONS, _session_bounds
from robot.data.features import node_pose_columns
from robot.kinematics import relative_local_poses
from robot.session import read_session

_SPLIT_KEYS = ("train", "val", "test")
TAG_CLEARANCE = 1.25  # node tags closer than 1.25 tag sizes (centre to centre) touch or overlap


def true_frame_pose_times(meta: dict[str, Any], frame_index: np.ndarray) -> np.ndarray:
    """Bench time (ns) of the pose shown in each frame: the control tick at/after its capture slot."""
    sim = meta.get("sim", {})
    # sim.capture in session.json (sim.bench in sessions recorded before the rename, issue 13)
    first_ms = float(sim.get("capture", sim.get("bench", {})).get("first_capture_ms", 0.0))
    fps = float(meta["camera"]["fps"])
    dt_ns = int(round(1e9 / float(meta["control_hz"])))
    t_cap = np.round(first_ms * 1e6 + frame_index.astype(np.float64) * (1e9 / fps)).astype(np.int64)
    return -(-t_cap // dt_ns) * dt_ns  # ceil to the tick


def validate_session(raw_dir: str | Path, curated_dir: str | Path) -> dict[str, Any]:
    """Errors of one curated sim session against its truth table (arrays kept for pooling)."""
    sess = read_session(raw_dir)
    if sess.truth is None:
        return {"session": sess.id, "has_truth": False}
    poses = pd.read_parquet(Path(curated_dir) / "poses.parquet")
    summary = _read_json(Path(curated_dir) / "curation.json")
    n = sess.n_segments
    t_pose, tp, j, est, kept = _truth_at_frames(sess, poses, n)
    err_xy = np.linalg.norm(est[kept, :, :2] - tp[j[kept], :, :2], axis=-1)  # (F, N+1)
    err_th = np.abs(np.angle(np.exp(1j * (est[kept, :, 2] - tp[j[kept], :, 2]))))
    not_dropped, physical, separated, perception_ok = _frame_masks(poses, tp[j], n,
                                                                   float(sess.meta["camera"]["tag_size_mm"]))
    true_lat_ms = float(np.median((poses["t_ns"].to_numpy(np.int64) - t_pose)[not_dropped]) / 1e6)
    est_lat = summary.get("latency_ms")
    fps = float(sess.meta["camera"]["fps"])
    # node-level funnel: nodes known (seen or inferred) in kept frames, of the nodes of arrived frames
    # (a partial frame's seen nodes count: they are kept, NaN only where not seen)
    known = np.isfinite(est[..., 0]) & (perception_ok | (poses["reason"] == "partial").to_numpy())[:, None]
    nodes_arrived = int(not_dropped.sum() * (n + 1))
    act = ((sess.meta.get("sim", {}).get("plant", {}) or {}).get("actuators", {}) or {})
    true_tau_ms = 1e3 * float(act["tau_s"]) if act.get("enabled", False) and "tau_s" in act else None
    policy = sess.meta.get("policy", {}) if isinstance(sess.meta.get("policy"), dict) else {}
    return {
        "session": sess.id,
        "has_truth": True,
        "degraded": bool(policy.get("degraded", False)),
        "err_xy": err_xy[:, 1:].reshape(-1),  # nodes 1..N (node 0 is the fixed base)
        "err_th": err_th[:, 1:].reshape(-1),
        **_frame_counts(not_dropped, physical, separated, perception_ok),
        "latency_true_ms": true_lat_ms,
        "latency_est_ms": est_lat,
        "servo_lag_ms": summary.get("servo_lag_ms"),
        "servo_tau_true_ms": true_tau_ms,
        "nodes_arrived": nodes_arrived,
        "nodes_kept": int(known[not_dropped].sum()),
        "nodes_inferred": int((summary.get("nodes") or {}).get("inferred", 0)),
        "latency_error_frames": None if est_lat is None else abs(float(est_lat) - true_lat_ms) * fps / 1e3,
        "jam_offset_mm": (sess.meta.get("sim", {}).get("session_draw", {}) or {}).get("jam_offset_mm"),
        "probes": (policy.get("schedule", {}) or {}).get("probes", []),
        "bounds_nominal": _session_bounds(sess.meta),
    }


def _truth_at_frames(sess: Any, poses: pd.DataFrame,
                     n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The truth shown in each curated frame: (pose times, truth poses, truth row per frame, curated poses,
    kept frames whose truth row is exact)."""
    cols = node_pose_columns(n)
    truth = sess.truth.sort_values("t_ns")
    t_truth = truth["t_ns"].to_numpy(np.int64)
    tp = truth[cols].to_numpy(np.float64).reshape(-1, n + 1, 3)
    fi = poses["frame_index"].to_numpy(np.int64)
    t_pose = true_frame_pose_times(sess.meta, fi)
    j = np.clip(np.searchsorted(t_truth, t_pose), 0, len(t_truth) - 1)
    exact = t_truth[j] == t_pose
    est = poses[cols].to_numpy(np.float64).reshape(-1, n + 1, 3)
    kept = poses["kept"].to_numpy(bool) & exact
    return t_pose, tp, j, est, kept


def _frame_masks(poses: pd.DataFrame, tp_frames: np.ndarray, n: int,
                 tag_size_mm: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per frame: arrived (not dropped), twin state physical, node tags separated, passed perception."""
    not_dropped = ~poses["reason"].isin(["dropped", "gap"]).to_numpy()
    # frames where the twin's own state is physical (no runaway bend): a twin fault otherwise
    physical = np.abs(relative_local_poses(tp_frames)[..., 2]).max(-1) <= np.pi
    # frames whose node tags cannot all be seen because two of them physically touch or overlap
    # (true centres closer than TAG_CLEARANCE × tag size): no camera pipeline could keep those
    xy = tp_frames[..., :2]
    dist = np.linalg.norm(xy[:, :, None] - xy[:, None], axis=-1)
    dist[:, np.arange(n + 1), np.arange(n + 1)] = np.inf
    separated = dist.min((1, 2)) >= TAG_CLEARANCE * tag_size_mm
    perception_ok = ~poses["reason"].isin(list(PERCEPTION_REASONS)).to_numpy()
    return not_dropped, physical, separated, perception_ok


def _frame_counts(not_dropped: np.ndarray, physical: np.ndarray, separated: np.ndarray,
                  perception_ok: np.ndarray) -> dict[str, int]:
    """The frame funnel of one session: arrived, kept by perception, each also among the physical /
    separated frames."""
    return {
        "frames_arrived": int(not_dropped.sum()),
        "frames_perception_kept": int((perception_ok & not_dropped).sum()),
        "frames_arrived_physical": int((not_dropped & physical).sum()),
        "frames_perception_kept_physical": int((perception_ok & not_dropped & physical).sum()),
        "frames_twin_unphysical": int((~physical).sum()),
        "frames_arrived_separated": int((not_dropped & physical & separated).sum()),
        "frames_perception_kept_separated": int((perception_ok & not_dropped & physical & separated).sum()),
        "frames_tags_touching": int((not_dropped & ~separated).sum()),
    }


def bounds_rms(vals: list[dict[str, Any]], refit: Any) -> dict[str, Any]:
    """RMS (mm) of refitted vs hidden jam boundary over the probed q_R range, per segment/side."""
    if refit is None:
        return {"bounds_rms_mm": None, "note": "no refitted bounds"}
    offs = [np.asarray(v["jam_offset_mm"], dtype=np.float64) for v in vals if v.get("jam_offset_mm") is not None]
    if not offs:
        return {"bounds_rms_mm": None, "note": "sessions carry no jam offsets"}
    off = np.mean(offs, axis=0)  # (2N,)
    nominal = vals[0]["bounds_nominal"]
    probed: dict[tuple[int, str], list[float]] = {}
    for v in vals:
        for p in v.get("probes", []):
            if p.get("segment") is None:
                continue
            probed.setdefault((int(p["segment"]) - 1, str(p["side"])), []).append(float(p["q_right_mm"]))
    per: dict[str, float] = {}
    sq: list[np.ndarray] = []
    for (i, side), qrs in sorted(probed.items()):
        if len(qrs) < 2:
            continue
        grid = np.linspace(min(qrs), max(qrs), 64)
        o = off[2 * i]
        if side == "max":
            hidden = P.polyval(grid, nominal.f_max[i]) + o
            fitted = P.polyval(grid, refit.f_max[i])
        else:
            hidden = P.polyval(grid, nominal.f_min[i]) - o
            fitted = P.polyval(grid, refit.f_min[i])
        d = fitted - hidden
        per[f"{i + 1}{side}"] = float(np.sqrt(np.mean(d * d)))
        sq.append(d * d)
    total = float(np.sqrt(np.mean(np.concatenate(sq)))) if sq else None
    return {"bounds_rms_mm": total, "per_segment_side": per}


def aggregate(vals: list[dict[str, Any]], refit: Any, transitions: dict[str, int] | None) -> dict[str, Any]:
    """The reports/metrics/curation.json figures (keys of issue 4) from validated sessions."""
    v = [x for x in vals if x.get("has_truth")]
    exy = np.concatenate([x["err_xy"] for x in v]) if v else np.zeros(0)
    eth = np.concatenate([x["err_th"] for x in v]) if v else np.zeros(0)
    clean = [x for x in v if not x["degraded"]] or v
    arrived = sum(x["frames_arrived"] for x in clean)
    kept = sum(x["frames_perception_kept"] for x in clean)
    arrived_p = sum(x["frames_arrived_physical"] for x in clean)
    kept_p = sum(x["frames_perception_kept_physical"] for x in clean)
    arrived_s = sum(x["frames_arrived_separated"] for x in clean)
    kept_s = sum(x["frames_perception_kept_separated"] for x in clean)
    lat = [x["latency_error_frames"] for x in v if x["latency_error_frames"] is not None]
    b = bounds_rms(v, refit)
    return {
        "node_error_median_mm": float(np.median(exy)) if exy.size else None,
        "node_error_p99_mm": float(np.percentile(exy, 99)) if exy.size else None,
        "heading_error_median_deg": float(np.degrees(np.median(eth))) if eth.size else None,
        "frames_kept_fraction_clean": kept / arrived if arrived else None,
        # the same over the frames where the twin's true state is physical (max |θ_i| ≤ π): the
        # twin's E3 cascade can run away, and curation rightly drops those frames
        "frames_kept_fraction_clean_physical": kept_p / arrived_p if arrived_p else None,
        "frames_twin_unphysical": int(sum(x["frames_twin_unphysical"] for x in v)),
        # ... and over the frames where no two node tags touch (true centres ≥ 1.25 tag sizes apart)
        "frames_kept_fraction_clean_separated": kept_s / arrived_s if arrived_s else None,
        "frames_tags_touching": int(sum(x["frames_tags_touching"] for x in v)),
        # node level: nodes known (seen or inferred) in kept frames / nodes of the frames that arrived
        "nodes_kept_fraction_clean": (sum(x["nodes_kept"] for x in clean) / max(sum(x["nodes_arrived"] for x in clean), 1)
                                      if clean else None),
        "nodes_inferred": int(sum(x["nodes_inferred"] for x in v)),
        "latency_error_frames": float(np.max(lat)) if lat else None,
        "latency_error_frames_mean": float(np.mean(lat)) if lat else None,
        "bounds_rms_mm": b["bounds_rms_mm"],
        "bounds_rms_per_segment_side": b.get("per_segment_side", {}),
        "transitions": {k: int((transitions or {}).get(k, 0)) for k in _SPLIT_KEYS},
        "sessions_validated": len(v),
        "per_session": {
            x["session"]: {
                "degraded": x["degraded"],
                "node_error_median_mm": float(np.median(x["err_xy"])) if x["err_xy"].size else None,
                "latency_true_ms": x["latency_true_ms"],
                "latency_est_ms": x["latency_est_ms"],
                "servo_lag_ms": x.get("servo_lag_ms"),
                "servo_tau_true_ms": x.get("servo_tau_true_ms"),
                "nodes_kept_fraction": x["nodes_kept"] / max(x["nodes_arrived"], 1),
                "nodes_inferred": x["nodes_inferred"],
                "frames_perception_kept_fraction": x["frames_perception_kept"] / max(x["frames_arrived"], 1),
                "frames_twin_unphysical": x["frames_twin_unphysical"],
            }
            for x in v
        },
    }


def _read_json(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text())
