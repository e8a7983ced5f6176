"""``session.json`` contents (SPEC §3) built from the typed configs."""

from __future__ import annotations

import dataclasses
import datetime as _dt
import math
import uuid
from typing import Any

import numpy as np

from robot.config import CameraConfig, RobotConfig, git_commit
from robot.session.format import SCHEMA


def camera_matrix(camera: CameraConfig) -> np.ndarray:
    """Nominal pinhole K (3×3) from the horizontal field of view; square pixels, centred.

    fx = fy = (width / 2) / tan(hfov / 2); (cx, cy) = ((width − 1) / 2, (height − 1) / 2), the
    centre of the pixel grid in OpenCV's convention (pixel centres at integer coordinates).
    """
    f = 0.5 * camera.width / math.tan(math.radians(camera.hfov_deg) / 2)
    return np.array([[f, 0.0, (camera.width - 1) / 2], [0.0, f, (camera.height - 1) / 2], [0.0, 0.0, 1.0]])


def software_version() -> str:
    try:
        from importlib.metadata import version

        return version("robot")
    except Exception:  # not installed
        return "unknown"


def session_meta(
    robot_cfg: RobotConfig,
    camera_cfg: CameraConfig,
    source: str,
    control_hz: float,
    policy: Any,
    sim: dict[str, Any] | None = None,
    K: np.ndarray | None = None,
    dist: list[float] | None = None,
    session_id: str | None = None,
) -> dict[str, Any]:
    """Every field of SPEC §3's session.json (``complete`` false until the writer closes).

    ``K``/``dist`` default to the nominal camera model (:func:`camera_matrix`, ``camera.dist``);
    pass a calibration's values where one exists. ``policy`` is a name or a dict describing it.
    """
    if source not in ("bench", "sim"):
        raise ValueError(f"source must be 'bench' or 'sim', got {source!r}")
    if source == "sim" and sim is None:
        raise ValueError("a sim session needs sim={plant params, seed}")
    sha, dirty = git_commit()
    created = _dt.datetime.now(_dt.UTC)
    K = camera_matrix(camera_cfg) if K is None else np.asarray(K, dtype=float)
    meta: dict[str, Any] = {
        "schema": SCHEMA,
        "id": session_id or f"{created.strftime('%Y%m%dT%H%M%SZ')}-{uuid.uuid4().hex[:8]}",
        "created": created.isoformat().replace("+00:00", "Z"),
        "source": source,
        "robot": {
            "n_segments": robot_cfg.n_segments,
            "c_mm": list(robot_cfg.c_mm),
            "length_offset_mm": robot_cfg.length_offset_mm,
            "rack_min_mm": robot_cfg.rack_min_mm,
            "rack_max_mm": robot_cfg.rack_max_mm,
            "rate_limit_mm": robot_cfg.rate_limit_mm,
            "bounds": dataclasses.asdict(robot_cfg.bounds),
        },
        "camera": {
            "fps": camera_cfg.fps,
            "width": camera_cfg.width,
            "height": camera_cfg.height,
            "K": K.tolist(),
            "dist": list(camera_cfg.dist if dist is None else dist),
            "marker": camera_cfg.marker,
            "tag_family": camera_cfg.tag_family,
            "tag_size_mm": camera_cfg.tag_size_mm,
            "node_tag_ids": list(camera_cfg.node_tag_ids),
            "board_family": camera_cfg.board_family,
            "board_tag_size_mm": camera_cfg.board_tag_size_mm,
            "board": {str(k): list(v) for k, v in camera_cfg.board.items()},
            "obstacle_family": camera_cfg.obstacle_family,
            "obstacle_tag_id": camera_cfg.obstacle_tag_id,
            "latency_ms": camera_cfg.latency_ms,
        },
        "control_hz": float(control_hz),
        "policy": policy,
        "software": {"version": software_version(), "commit": sha, "dirty": dirty},
        "complete": False,
    }
    if sim is not None:
        meta["sim"] = sim
    return meta


def camera_config_from_meta(meta: dict[str, Any]) -> dict[str, Any]:
    """The camera block of a session.json with board keys back as ints (readers' convenience)."""
    cam = dict(meta["camera"])
    cam["board"] = {int(k): v for k, v in cam.get("board", {}).items()}
    return cam
