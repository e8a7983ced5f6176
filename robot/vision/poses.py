"""Node poses (x, y, θ) in the robot frame from one camera image.

Conventions: robot/kinematics/pcc.py — θ measured from +y, positive toward +x. AprilTag
markers: tag i of ``node_tag_ids`` sits on node i with its printed "up" edge (TL→TR top
side) facing along the node tangent, so the tag's up axis is the heading; θ is the mean of
the up-axis and right-axis estimates in table coordinates. All four corners are mapped to
the table (undistort → ray → plane at ``node_tag_height_mm``) and the centre is the
intersection of the mapped diagonals (exact under the camera model).
Blobs: one blob per node; nodes are ordered by chaining nearest neighbours from the base
(node 0 at the origin); θ is rebuilt from the chords — the chord of a constant-curvature arc
bisects the end headings, so θ_k = 2 φ_k − θ_{k−1} with φ_k the chord heading and θ_0 = 0
(the base tangent defines +y).
"""

from __future__ import annotations

import numpy as np

from robot.config import CameraConfig
from robot.vision.calibration import TableMapping
from robot.vision.markers import (
    TagDetection,
    VisionConfig,
    blur_metric,
    detect_blobs,
    detect_tags_multi,
    diagonal_centre,
)


def heading_from_corners(corners_mm: np.ndarray) -> np.ndarray:
    """θ (rad) of tags from table-space corners (..., 4, 2) in TL, TR, BR, BL order."""
    c = np.asarray(corners_mm, np.float64)
    up = 0.5 * (c[..., 0, :] + c[..., 1, :]) - 0.5 * (c[..., 3, :] + c[..., 2, :])
    right = 0.5 * (c[..., 1, :] + c[..., 2, :]) - 0.5 * (c[..., 0, :] + c[..., 3, :])
    # up = |u| (sin θ, cos θ), right = |r| (cos θ, −sin θ)
    return np.arctan2(up[..., 0] - right[..., 1], up[..., 1] + right[..., 0])


def square_corners(centre: np.ndarray, theta: np.ndarray, size: float) -> np.ndarray:
    """Corners TL, TR, BR, BL (..., 4, 2) of squares of side ``size`` at centre/heading (mm)."""
    h = size / 2
    local = np.array([[-h, h], [h, h], [h, -h], [-h, -h]])
    c, s = np.cos(theta)[..., None], np.sin(theta)[..., None]
    x = local[:, 0] * c + local[:, 1] * s
    y = -local[:, 0] * s + local[:, 1] * c
    return np.asarray(centre)[..., None, :] + np.stack([x, y], -1)


def _empty(n_nodes: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    poses = np.full((n_nodes, 3), np.nan)
    q = {"found": np.zeros(n_nodes, bool), "reproj_px": np.full(n_nodes, np.nan),
         "blur": np.full(n_nodes, np.nan), "side_px": np.full(n_nodes, np.nan)}
    return poses, q


def poses_from_tags(
    tags: dict[int, TagDetection],
    image: np.ndarray | None,
    mapping: TableMapping,
    camera_cfg: CameraConfig,
    n_segments: int,
    vision_cfg: VisionConfig,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Node poses from already detected node tags (see :func:`estimate_node_poses`)."""
    n_nodes = n_segments + 1
    ids = list(camera_cfg.node_tag_ids)
    if len(ids) != n_nodes:
        raise ValueError(f"camera.node_tag_ids has {len(ids)} ids, the robot has {n_nodes} nodes")
    poses, q = _empty(n_nodes)
    ks = [k for k, i in enumerate(ids) if i in tags]
    if not ks:
        return poses, q
    corners_px = np.array([tags[ids[k]].corners for k in ks])  # (M, 4, 2)
    z = vision_cfg.node_tag_height_mm
    corners_mm = mapping.image_to_table(corners_px.reshape(-1, 2), z).reshape(-1, 4, 2)
    centre = diagonal_centre(corners_mm)
    theta = heading_from_corners(corners_mm)
    fit = square_corners(centre, theta, camera_cfg.tag_size_mm)
    back = mapping.table_to_image(fit.reshape(-1, 2), z).reshape(-1, 4, 2)
    err = np.sqrt(np.mean(np.sum((back - corners_px) ** 2, axis=2), axis=1))
    for j, k in enumerate(ks):
        poses[k] = (centre[j, 0], centre[j, 1], theta[j])
        q["found"][k] = True
        q["reproj_px"][k] = err[j]
        side = tags[ids[k]].side_px
        q["side_px"][k] = side
        if image is not None:
            q["blur"][k] = blur_metric(image, tags[ids[k]].centre, int(side / 2))
    return poses, q


def chain_blobs(points_mm: np.ndarray, n_nodes: int, max_step_mm: float,
                merged: np.ndarray | None = None, max_turn_rad: float = 4.5) -> np.ndarray:
    """Order blob positions into a chain from the base (origin): (M, 2) → (n_nodes, 2), NaN if missing.

    Node 0 is the blob nearest the origin (within ``max_step_mm``). The rest is a depth-first
    search over chains whose steps are at most ``max_step_mm`` long and whose implied segment
    bends (θ_k − θ_{k−1} = 2 (φ_k − θ_{k−1}), φ_k the chord heading) stay within
    ``max_turn_rad``; the longest chain wins, then the smallest Σ bend² + Σ (step/max)². Greedy
    nearest-neighbour chaining fails when a curled tip comes back near a proximal node. A chain
    ends at the first node from which a blob flagged in ``merged`` (several nodes in one blob)
    is within reach: every later node is left unknown (labels beyond would be guesses).
    """
    out = np.full((n_nodes, 2), np.nan)
    pts = np.asarray(points_mm, float).reshape(-1, 2)
    if len(pts) == 0:
        return out
    merged = np.zeros(len(pts), bool) if merged is None else np.asarray(merged, bool)
    d0 = np.linalg.norm(pts, axis=1)
    j0 = int(np.argmin(d0))
    if d0[j0] > max_step_mm or merged[j0]:
        return out
    best: tuple[int, float, list[int]] = (1, 0.0, [j0])
    budget = [20000]  # node expansions: bounded even on cluttered frames

    def dfs(path: list[int], theta: float, cost: float) -> None:
        nonlocal best
        if len(path) > best[0] or (len(path) == best[0] and cost < best[1]):
            best = (len(path), cost, list(path))
        if len(path) == n_nodes or budget[0] <= 0:
            return
        budget[0] -= 1
        p = pts[path[-1]]
        d = pts - p
        dist = np.linalg.norm(d, axis=1)
        phi = np.arctan2(d[:, 0], d[:, 1])
        turn = 2 * np.angle(np.exp(1j * (phi - theta)))
        ok = (dist <= max_step_mm) & (dist > 0) & (np.abs(turn) <= max_turn_rad)
        ok[path] = False
        if (ok & merged).any():  # a merged blob (several nodes) is within reach: labels beyond are guesses
            return
        for j in np.flatnonzero(ok)[np.argsort(dist[ok])]:
            dfs([*path, int(j)], theta + turn[j], cost + turn[j] ** 2 + (dist[j] / max_step_mm) ** 2)

    dfs([j0], 0.0, 0.0)
    chain = best[2]
    out[: len(chain)] = pts[chain]
    return out


def headings_from_chords(xy: np.ndarray, theta0: float = 0.0) -> np.ndarray:
    """θ_k from consecutive node positions (n_nodes, 2): θ_k = 2 φ_k − θ_{k−1}; NaN after a gap."""
    n = len(xy)
    th = np.full(n, np.nan)
    th[0] = theta0
    for k in range(1, n):
        d = xy[k] - xy[k - 1]
        phi = np.arctan2(d[0], d[1])
        th[k] = 2 * phi - th[k - 1]
        th[k] = th[k - 1] + np.angle(np.exp(1j * (th[k] - th[k - 1])))  # keep the step in (−π, π]
    return th


def estimate_node_poses(
    image: np.ndarray,
    mapping: TableMapping,
    camera_cfg: CameraConfig,
    n_segments: int,
    vision_cfg: VisionConfig,
    tags: dict[int, TagDetection] | None = None,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Node poses (N+1, 3) mm/rad in the robot frame, NaN where unknown, and per-node quality.

    Quality: {"found": bool (N+1,), "reproj_px": RMS px of the detected corners against the best
    fitting square of ``tag_size_mm`` (NaN for blobs), "blur": variance of the Laplacian around
    the marker, "side_px": marker size in the image}. Pass ``tags`` (node-family detections)
    to reuse a detection pass (see :func:`detect_frame`). ``vision_cfg``: the ``vision`` section.
    """
    if camera_cfg.marker == "apriltag":
        if tags is None:
            tags = detect_tags_multi(image, [camera_cfg.tag_family], vision_cfg)[camera_cfg.tag_family]
        return poses_from_tags(tags, image, mapping, camera_cfg, n_segments, vision_cfg)
    n_nodes = n_segments + 1
    poses, q = _empty(n_nodes)
    blobs = detect_blobs(image, vision_cfg)
    if not blobs:
        return poses, q
    px = np.array([b.centre for b in blobs])
    area = np.array([b.area_px for b in blobs])
    mm = mapping.image_to_table(px, vision_cfg.node_tag_height_mm)
    top = np.sort(area)[::-1][:n_nodes]  # the node blobs are the big ones; tag cells are smaller
    keep = area >= vision_cfg.blob_min_area_ratio * np.median(top)
    mm, area = mm[keep], area[keep]
    xy = chain_blobs(mm, n_nodes, vision_cfg.blob_max_chord_mm,
                     merged=area > vision_cfg.blob_merge_ratio * np.median(area[: n_nodes]),
                     max_turn_rad=vision_cfg.blob_max_bend_rad)
    found = np.isfinite(xy[:, 0])
    poses[:, :2] = xy
    poses[:, 2] = headings_from_chords(xy)
    q["found"] = found
    back = mapping.table_to_image(np.nan_to_num(xy), vision_cfg.node_tag_height_mm)
    for k in np.flatnonzero(found):
        q["blur"][k] = blur_metric(image, back[k], 8)
    return poses, q


def estimate_obstacle(
    image: np.ndarray,
    mapping: TableMapping,
    camera_cfg: CameraConfig,
    vision_cfg: VisionConfig,
    tags: dict[int, TagDetection] | None = None,
) -> tuple[float, float] | None:
    """Centre (x_mm, y_mm) of the obstacle tag in the robot frame, or None when not seen."""
    if camera_cfg.obstacle_tag_id is None:  # the session has no obstacle
        return None
    if tags is None:
        tags = detect_tags_multi(image, [camera_cfg.obstacle_family], vision_cfg)[camera_cfg.obstacle_family]
    d = tags.get(camera_cfg.obstacle_tag_id)
    if d is None:
        return None
    mm = mapping.image_to_table(d.corners, vision_cfg.obstacle_tag_height_mm)
    c = diagonal_centre(mm[None])[0]
    return float(c[0]), float(c[1])


def detect_frame(image: np.ndarray, camera_cfg: CameraConfig, vision_cfg: VisionConfig,
                 obstacle: bool = True) -> dict[str, dict[int, TagDetection]]:
    """One detection pass for the node and obstacle families: {family: {id: TagDetection}}."""
    fams = [camera_cfg.tag_family] if camera_cfg.marker == "apriltag" else []
    if obstacle and camera_cfg.obstacle_tag_id is not None:
        fams.append(camera_cfg.obstacle_family)
    if not fams:
        return {}
    return detect_tags_multi(image, fams, vision_cfg)
