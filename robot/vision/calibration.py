"""Camera-to-table mapping from the reference board tags.

Model: a pinhole camera with OpenCV distortion (K, dist) looking at the table plane. The
pose of the camera relative to the robot frame (rvec, tvec: table → camera) is fitted with
``solvePnP`` (IPPE, then Levenberg–Marquardt) to the board-tag centres — known [x, y] in
the robot frame at height ``board_tag_height_mm`` — detected in a sample of frames (median
per tag over the sample). Image points are undistorted with K/dist first, so the mapping of
a pixel to the table is exact for the model: undistort → ray → intersect the plane
z = height (z up, toward the camera). ``homography`` is the same mapping for z = 0 expressed
on undistorted pixels, for tools that want a 3×3 matrix.

K/dist come from the session metadata (the lab's intrinsic calibration; the nominal model
from params for the twin). With ``refine_intrinsics`` the focal length and k1 are refined
jointly with the pose from the board centres *and* the node tags' known size (every node
tag seen in the sample must map to a square of ``tag_size_mm``); a four-tag board alone
does not constrain intrinsics. See docs/vision.md.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from robot.config import CameraConfig
from robot.io import write_json_atomic
from robot.session import read_session
from robot.session.meta import camera_matrix, session_camera_config
from robot.vision.markers import VisionConfig, detect_tags_multi, diagonal_centre

_UNDIST_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-12)


@dataclass
class TableMapping:
    """Image pixels ↔ table (robot frame, mm) for one fixed camera."""

    K: np.ndarray  # (3, 3)
    dist: np.ndarray  # (5,) k1 k2 p1 p2 k3
    rvec: np.ndarray  # (3,) table → camera rotation (Rodrigues)
    tvec: np.ndarray  # (3,) mm
    width: int
    height: int
    reprojection_error_px: float = float("nan")  # RMS over board centres (median positions)
    board_residuals_mm: dict[int, list[float]] = field(default_factory=dict)
    frames_used: int = 0
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.K = np.asarray(self.K, np.float64).reshape(3, 3)
        self.dist = np.asarray(self.dist, np.float64).reshape(-1)
        self.rvec = np.asarray(self.rvec, np.float64).reshape(3)
        self.tvec = np.asarray(self.tvec, np.float64).reshape(3)
        self._R = cv2.Rodrigues(self.rvec)[0]
        self._C = -self._R.T @ self.tvec  # camera centre in the table frame

    @property
    def camera_centre_mm(self) -> np.ndarray:
        return self._C.copy()

    @property
    def homography(self) -> np.ndarray:
        """3×3 H mapping undistorted pixels (homogeneous) to table mm at z = 0."""
        M = self.K @ np.column_stack([self._R[:, 0], self._R[:, 1], self.tvec])
        H = np.linalg.inv(M)
        return H / H[2, 2]

    def undistort(self, px: np.ndarray) -> np.ndarray:
        """Pixels (M, 2) → normalised undistorted image coordinates (M, 2)."""
        px = np.asarray(px, np.float64).reshape(-1, 1, 2)
        if px.shape[0] == 0:
            return np.zeros((0, 2))
        if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4
            out = cv2.undistortPointsIter(px, self.K, self.dist, None, None, _UNDIST_CRITERIA)
        else:  # OpenCV 5: criteria on undistortPoints
            out = cv2.undistortPoints(px, self.K, self.dist, criteria=_UNDIST_CRITERIA)
        return out.reshape(-1, 2)

    def image_to_table(self, px: np.ndarray, z_mm: float = 0.0) -> np.ndarray:
        """Pixels (M, 2) → table points (M, 2) mm on the plane at height ``z_mm``."""
        n = self.undistort(px)
        d = np.column_stack([n, np.ones(len(n))]) @ self._R  # rows: R^T d_cam
        s = (z_mm - self._C[2]) / d[:, 2]
        return self._C[:2] + s[:, None] * d[:, :2]

    def distort(self, xy: np.ndarray) -> np.ndarray:
        """Normalised undistorted coordinates (M, 2) → pixels (M, 2) (the lens model forward)."""
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        obj = np.column_stack([xy, np.ones(len(xy))])
        return cv2.projectPoints(obj, np.zeros(3), np.zeros(3), self.K, self.dist)[0].reshape(-1, 2)

    def tag_centre_px(self, corners_px: np.ndarray) -> np.ndarray:
        """Pixel where a planar tag's true centre appears: diagonals intersected after undistortion.

        corners (..., 4, 2) → (..., 2). Under lens distortion the diagonals of the *distorted*
        quad miss the centre by up to ~0.5 px for a 40 px tag in the image corners.
        """
        c = np.asarray(corners_px, np.float64)
        n = self.undistort(c.reshape(-1, 2)).reshape(c.shape)
        return self.distort(diagonal_centre(n).reshape(-1, 2)).reshape(c.shape[:-2] + (2,))

    def table_to_image(self, mm: np.ndarray, z_mm: float = 0.0) -> np.ndarray:
        """Table points (M, 2) mm at height ``z_mm`` → pixels (M, 2)."""
        mm = np.asarray(mm, np.float64).reshape(-1, 2)
        if mm.shape[0] == 0:
            return np.zeros((0, 2))
        obj = np.column_stack([mm, np.full(len(mm), z_mm)])
        return cv2.projectPoints(obj, self.rvec, self.tvec, self.K, self.dist)[0].reshape(-1, 2)

    # --------------------------------------------------------------- persistence
    def to_dict(self) -> dict[str, Any]:
        return {
            "model": "pinhole+opencv-distortion, plane z (mm, up); rvec/tvec table->camera",
            "K": self.K.tolist(),
            "dist": self.dist.tolist(),
            "rvec": self.rvec.tolist(),
            "tvec": self.tvec.tolist(),
            "width": self.width,
            "height": self.height,
            "homography_undistorted_px_to_table_mm": self.homography.tolist(),
            "camera_centre_mm": self._C.tolist(),
            "reprojection_error_px": self.reprojection_error_px,
            "board_residuals_mm": {str(k): v for k, v in self.board_residuals_mm.items()},
            "frames_used": self.frames_used,
            "info": self.info,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TableMapping:
        return cls(
            np.array(d["K"]), np.array(d["dist"]), np.array(d["rvec"]), np.array(d["tvec"]),
            int(d["width"]), int(d["height"]), float(d.get("reprojection_error_px", float("nan"))),
            {int(k): v for k, v in d.get("board_residuals_mm", {}).items()}, int(d.get("frames_used", 0)),
            dict(d.get("info", {})),
        )

    def save(self, path: str | Path, extra: dict[str, Any] | None = None) -> None:
        write_json_atomic(path, {**self.to_dict(), **(extra or {})})

    @classmethod
    def load(cls, path: str | Path) -> TableMapping:
        return cls.from_dict(json.loads(Path(path).read_text()))


def nominal_mapping(camera: CameraConfig, K: np.ndarray | None = None) -> TableMapping:
    """The mapping the camera config describes (height, look-at point, tilts), before calibration.

    Used as an initial guess and in tests; the twin's renderer may place its camera differently.
    """
    K = camera_matrix(camera) if K is None else K
    # looking straight down with image x = +x and image y = −y, then tilted (same convention as the
    # twin's renderer: tilt_deg[0] > 0 tips the optical axis toward +y, tilt_deg[1] > 0 toward +x)
    r0 = np.diag([1.0, -1.0, -1.0])
    ax, ay = (-np.radians(v) for v in camera.tilt_deg)
    rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
    ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
    R = rx @ ry @ r0
    axis = R.T @ np.array([0.0, 0.0, 1.0])  # optical axis through look_at, camera height_mm above the table
    C = np.array([camera.look_at_mm[0], camera.look_at_mm[1], 0.0]) - (camera.height_mm / -axis[2]) * axis
    return TableMapping(K, np.array(camera.dist, float), cv2.Rodrigues(R)[0].reshape(3), -R @ C,
                        camera.width, camera.height)


def fit_mapping(
    board_px: dict[int, np.ndarray],
    board_mm: dict[int, list[float]],
    K: np.ndarray,
    dist: np.ndarray,
    width: int,
    height: int,
    board_z_mm: float = 0.0,
) -> TableMapping:
    """Camera pose from board-tag centres: {id: (2,) px} and {id: [x_mm, y_mm]} (≥ 4 common ids)."""
    ids = sorted(set(board_px) & {int(k) for k in board_mm})
    if len(ids) < 4:
        raise ValueError(f"need at least 4 board tags for the camera pose, saw {len(ids)}: {ids}")
    img = np.array([board_px[i] for i in ids], np.float64).reshape(-1, 1, 2)
    obj = np.array([[*board_mm[i], board_z_mm] for i in ids], np.float64)
    K = np.asarray(K, np.float64)
    dist = np.asarray(dist, np.float64)
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise ValueError("solvePnP failed on the board tags")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, rvec, tvec)
    m = TableMapping(K, dist, rvec.reshape(3), tvec.reshape(3), width, height)
    proj = m.table_to_image(obj[:, :2], board_z_mm)
    err = np.linalg.norm(proj - img.reshape(-1, 2), axis=1)
    m.reprojection_error_px = float(np.sqrt(np.mean(err**2)))
    back = m.image_to_table(img.reshape(-1, 2), board_z_mm)
    m.board_residuals_mm = {i: (back[k] - obj[k, :2]).tolist() for k, i in enumerate(ids)}
    return m


def _refine_intrinsics(m: TableMapping, board_px: dict[int, np.ndarray], board_mm: dict[int, list[float]],
                       node_corners: list[np.ndarray], tag_size: float, z_board: float, z_node: float) -> TableMapping:
    """Refine (f, k1) with the pose: board centres + node-tag squares of known size."""
    from scipy.optimize import least_squares  # scipy: loaded only when intrinsics are refined

    ids = sorted(set(board_px) & set(board_mm))
    img = np.array([board_px[i] for i in ids])
    obj = np.array([board_mm[i] for i in ids], float)
    corners = np.array(node_corners, float).reshape(-1, 4, 2) if node_corners else np.zeros((0, 4, 2))
    K0, d0 = m.K.copy(), m.dist.copy()

    def build(p: np.ndarray) -> TableMapping:
        K = K0.copy()
        K[0, 0] = K[1, 1] = K0[0, 0] * (1 + p[6])
        d = d0.copy()
        d[0] = d0[0] + p[7]
        return TableMapping(K, d, p[:3], p[3:6], m.width, m.height)

    def resid(p: np.ndarray) -> np.ndarray:
        mm = build(p)
        r1 = (mm.table_to_image(obj, z_board) - img).reshape(-1)
        if len(corners) == 0:
            return r1
        t = mm.image_to_table(corners.reshape(-1, 2), z_node).reshape(-1, 4, 2)
        sides = np.linalg.norm(t - np.roll(t, 1, axis=1), axis=2) - tag_size
        diag = np.linalg.norm(t[:, 0] - t[:, 2], axis=1) - tag_size * np.sqrt(2)
        diag2 = np.linalg.norm(t[:, 1] - t[:, 3], axis=1) - tag_size * np.sqrt(2)
        px_per_mm = mm.K[0, 0] / abs(mm.camera_centre_mm[2])
        # f and the camera distance are nearly degenerate for a near-frontal plane: a weak prior
        # (σ = 5 % of f) keeps f near its nominal value
        prior = np.array([p[6] / 0.05])
        return np.concatenate([r1, px_per_mm * np.concatenate([sides.reshape(-1), diag, diag2]), prior])

    p0 = np.concatenate([m.rvec, m.tvec, [0.0, 0.0]])
    sol = least_squares(resid, p0, x_scale=np.r_[[1e-3] * 3, [1.0] * 3, 1e-3, 1e-3], loss="soft_l1", f_scale=0.5)
    out = build(sol.x)
    proj = out.table_to_image(obj, z_board)
    out.reprojection_error_px = float(np.sqrt(np.mean(np.sum((proj - img) ** 2, axis=1))))
    back = out.image_to_table(img, z_board)
    out.board_residuals_mm = {i: (back[k] - obj[k]).tolist() for k, i in enumerate(ids)}
    out.info = {"refined": ["f", "k1"], "f_scale": float(1 + sol.x[6]), "dk1": float(sol.x[7]),
                "node_tags_used": int(len(corners))}
    return out


def calibrate_from_images(
    images: Iterable[np.ndarray],
    camera_cfg: CameraConfig,
    vision_cfg: VisionConfig,
    K: np.ndarray,
    dist: np.ndarray,
) -> TableMapping:
    """Fit the mapping from board tags seen in ``images`` (median centre per tag)."""
    seen: dict[int, list[np.ndarray]] = {}
    node_corners: list[np.ndarray] = []
    board_ids = {int(k) for k in camera_cfg.board}
    node_ids = set(camera_cfg.node_tag_ids) if camera_cfg.marker == "apriltag" else set()
    n_img = 0
    lens = TableMapping(K, dist, np.zeros(3), np.array([0.0, 0.0, 1.0]), camera_cfg.width, camera_cfg.height)
    for img in images:
        n_img += 1
        fams = [camera_cfg.board_family] + ([camera_cfg.tag_family] if vision_cfg.refine_intrinsics else [])
        det = detect_tags_multi(img, fams, vision_cfg)
        for i, d in det[camera_cfg.board_family].items():
            if i in board_ids:
                seen.setdefault(i, []).append(lens.tag_centre_px(d.corners))
        if vision_cfg.refine_intrinsics and camera_cfg.tag_family in det:
            for i, d in det[camera_cfg.tag_family].items():
                if i in node_ids and (camera_cfg.tag_family != camera_cfg.board_family or i not in board_ids):
                    node_corners.append(d.corners)
    med = {i: np.median(np.array(v), axis=0) for i, v in seen.items()}
    board = {int(k): v for k, v in camera_cfg.board.items()}
    if len(med) < 4:
        raise ValueError(f"calibration: only {len(med)} of {len(board)} board tags ({sorted(board)}) were seen "
                         f"in {n_img} frames (family {camera_cfg.board_family})")
    m = fit_mapping(med, board, K, dist, camera_cfg.width, camera_cfg.height, vision_cfg.board_tag_height_mm)
    if vision_cfg.refine_intrinsics:
        m = _refine_intrinsics(m, med, board, node_corners, camera_cfg.tag_size_mm,
                               vision_cfg.board_tag_height_mm, vision_cfg.node_tag_height_mm)
    spread = {i: float(np.sqrt(np.mean(np.sum((np.array(v) - med[i]) ** 2, axis=1)))) for i, v in seen.items()}
    m.frames_used = n_img
    m.info = {**m.info, "board_tags_seen": {str(i): len(v) for i, v in seen.items()},
              "board_centre_spread_px": {str(i): s for i, s in spread.items()}}
    return m


def calibrate_camera(
    session_folders: Iterable[str | Path], camera_cfg: CameraConfig, vision_cfg: VisionConfig
) -> TableMapping:
    """Camera-to-table mapping from the board tags of a sample of frames of the given sessions.

    K/dist and the board (family, ids, positions, tag size): from the first session's metadata, never
    params (``camera_cfg`` supplies only what a session does not record). Frames: up to
    ``calib_frames_per_session`` evenly spaced frames of up to ``calib_max_sessions`` sessions
    (``vision_cfg``: the ``vision`` section).
    """
    folders = sorted(Path(p) for p in session_folders)[: vision_cfg.calib_max_sessions]
    if not folders:
        raise ValueError("calibrate_camera: no session folders given")
    sessions = [read_session(f) for f in folders]
    camera_cfg = session_camera_config(sessions[0].meta, camera_cfg)  # the session's board, not params'
    K = np.array(sessions[0].meta["camera"]["K"], float)
    dist = np.array(sessions[0].meta["camera"]["dist"], float)

    def frames() -> Iterable[np.ndarray]:
        for s in sessions:
            n = int((~s.frames["dropped"]).sum())
            if n == 0:
                continue
            step = max(1, n // max(1, vision_cfg.calib_frames_per_session))
            for _, img in s.iter_video(step=step, stop=step * vision_cfg.calib_frames_per_session):
                yield img

    m = calibrate_from_images(frames(), camera_cfg, vision_cfg, K, dist)
    m.info["sessions"] = [s.id for s in sessions]
    return m
