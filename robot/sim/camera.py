"""The twin's overhead camera (E9): renders grayscale frames that real vision code can read.

Geometry: a pinhole camera ``camera.height_mm`` above the table (z = 0) whose optical axis
passes through ``camera.look_at_mm``; untilted it looks straight down with image x along the
robot's +x and image y along −y; ``camera.tilt_deg`` tips the axis (first value toward +y,
second toward +x, degrees) and ``camera.dist`` distorts it
(OpenCV k1 k2 p1 p2 k3 model). :meth:`CameraRenderer.project` is that exact model.

Rendering: an undistorted canvas (table, board tags, backbone, node markers, obstacle) is
drawn with homographies of the table plane — tags are ``cv2.aruco`` images warped into
small regions — then one ``cv2.remap`` applies the lens distortion, followed by blur,
lighting drift and sensor noise (a seeded noise bank, so frames are deterministic and cheap).
Node tags are oriented with the node frame: the tag image's "up" (its first corner edge, TL→TR,
is the top) points along the node tangent (+y local), its right along local +x. Dropped frames
and latency are :class:`robot.bench.sim.SimBench`'s job.
"""

from __future__ import annotations

import math
from typing import ClassVar

import cv2
import numpy as np

from robot.config import CameraConfig
from robot.sim.config import SimCameraConfig

_CIRCLE_VERTS = 48
_ARC_SAMPLES = 8
_SHIFT = 4  # fixed-point bits for sub-pixel drawing
_UNDISTORT_ITERS = 30
_SUPERSAMPLE = 4  # tag warps are drawn at this factor and area-averaged


def aruco_dictionary(family: str) -> cv2.aruco.Dictionary:
    """The cv2.aruco dictionary named by a params family (``APRILTAG_36h11``, ``DICT_4X4_50``...)."""
    name = family if family.startswith("DICT_") else f"DICT_{family}"
    if not hasattr(cv2.aruco, name):
        raise ValueError(f"unknown tag family {family!r} (no cv2.aruco.{name})")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


def camera_matrix(camera: CameraConfig) -> np.ndarray:
    """K from the horizontal field of view, principal point at the image centre."""
    f = 0.5 * camera.width / math.tan(math.radians(camera.hfov_deg) / 2)
    return np.array([[f, 0.0, (camera.width - 1) / 2], [0.0, f, (camera.height - 1) / 2], [0.0, 0.0, 1.0]])


def camera_pose(camera: CameraConfig, tilt: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """World→camera rotation R (3×3) and translation t (3,) of the true camera."""
    r0 = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    # tilt_deg[0] > 0 tips the optical axis toward +y, tilt_deg[1] > 0 toward +x
    ax, ay = (-math.radians(v) for v in camera.tilt_deg) if tilt else (0.0, 0.0)
    rx = np.array([[1, 0, 0], [0, math.cos(ax), -math.sin(ax)], [0, math.sin(ax), math.cos(ax)]])
    ry = np.array([[math.cos(ay), 0, math.sin(ay)], [0, 1, 0], [-math.sin(ay), 0, math.cos(ay)]])
    r = rx @ ry @ r0
    # the optical axis passes through look_at; the camera sits height_mm above the table
    axis = r.T @ np.array([0.0, 0.0, 1.0])  # world direction of the optical axis (axis_z < 0)
    target = np.array([camera.look_at_mm[0], camera.look_at_mm[1], 0.0])
    centre = target - (camera.height_mm / -axis[2]) * axis
    return r, -r @ centre


def distort_normalized(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """OpenCV's radial–tangential distortion of normalised image points (..., 2)."""
    k1, k2, p1, p2, k3 = dist
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([xd, yd], -1)


def undistort_normalized(xyd: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Inverse of :func:`distort_normalized` by fixed-point iteration (mild lens distortion)."""
    k1, k2, p1, p2, k3 = dist
    xd, yd = xyd[..., 0], xyd[..., 1]
    x, y = xd.copy(), yd.copy()
    for _ in range(_UNDISTORT_ITERS):
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        x, y = (xd - dx) / radial, (yd - dy) / radial
    return np.stack([x, y], -1)


class CameraRenderer:
    """Renders the overhead view of the robot, the reference board and the obstacle."""

    _map_cache: ClassVar[dict[tuple, tuple[np.ndarray, np.ndarray, np.ndarray, tuple[int, int]]]] = {}

    def __init__(self, camera: CameraConfig, cfg: SimCameraConfig, n_segments: int, seed: int) -> None:
        if len(camera.node_tag_ids) != n_segments + 1:
            raise ValueError(
                f"camera.node_tag_ids has {len(camera.node_tag_ids)} ids, need n_segments + 1 = {n_segments + 1}"
            )
        self.camera, self.cfg, self.n_segments, self.seed = camera, cfg, int(n_segments), int(seed)
        self.width, self.height = int(camera.width), int(camera.height)
        self.K = camera_matrix(camera)
        self._ones_cache: dict[int, np.ndarray] = {}
        self.dist = np.asarray(camera.dist if cfg.distortion else [0.0] * 5, dtype=np.float64)
        self.R, self.t = camera_pose(camera, cfg.tilt)
        self._build_maps()
        h_ideal = self.K @ np.column_stack([self.R[:, 0], self.R[:, 1], self.t])
        shift = np.array([[1.0, 0.0, self._origin[0]], [0.0, 1.0, self._origin[1]], [0.0, 0.0, 1.0]])
        self._H = shift @ h_ideal  # table plane (x, y, 1) → canvas pixel
        self._scale = float(self.K[0, 0] / camera.height_mm)  # px per mm near the image centre
        self._node_tags = self._tag_images(camera.tag_family, camera.node_tag_ids, camera.tag_size_mm)
        self._board_tags = self._tag_images(camera.board_family, list(camera.board), camera.board_tag_size_mm)
        self._obstacle_tag = self._tag_images(
            camera.obstacle_family, [camera.obstacle_tag_id], cfg.obstacle_tag_size_mm
        )[0]
        self._base = np.full(self._canvas_shape, cfg.table_level, np.uint8)
        for (img, half), (tid, xy) in zip(self._board_tags, camera.board.items()):
            self._draw_tag(self._base, img, half, np.array([xy[0], xy[1], 0.0]))
            del tid
        rng = np.random.default_rng([self.seed, 9])
        bank = max(1, int(cfg.noise_bank))
        noise = rng.normal(0.0, cfg.noise_sigma, (bank, self.height, self.width))
        noise = np.clip(np.round(noise), -255, 255)
        self._noise_pos = np.clip(noise, 0, 255).astype(np.uint8)
        self._noise_neg = np.clip(-noise, 0, 255).astype(np.uint8)
        self._bright_phase = float(rng.uniform(0, 2 * math.pi))

    # ------------------------------------------------------------------ geometry

    def project(self, points_mm: np.ndarray) -> np.ndarray:
        """Table points (M, 2) mm → pixel coordinates (M, 2) of the rendered (distorted) image."""
        pts = np.asarray(points_mm, dtype=np.float64).reshape(-1, 2)
        cam = pts @ self.R[:, :2].T + self.t
        xy = cam[:, :2] / cam[:, 2:3]
        xy = distort_normalized(xy, self.dist)
        return xy @ self.K[:2, :2].T + self.K[:2, 2]

    def _build_maps(self) -> None:
        key = (self.width, self.height, tuple(self.K.ravel()), tuple(self.dist))
        if key not in self._map_cache:
            u, v = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
            xd = np.stack([(u - self.K[0, 2]) / self.K[0, 0], (v - self.K[1, 2]) / self.K[1, 1]], -1)
            xi = undistort_normalized(xd, self.dist)
            ui = xi[..., 0] * self.K[0, 0] + self.K[0, 2]
            vi = xi[..., 1] * self.K[1, 1] + self.K[1, 2]
            pad = 4
            ox = pad - math.floor(min(ui.min(), 0.0))
            oy = pad - math.floor(min(vi.min(), 0.0))
            cw = int(math.ceil(max(ui.max(), self.width - 1) + ox + pad))
            ch = int(math.ceil(max(vi.max(), self.height - 1) + oy + pad))
            m1, m2 = cv2.convertMaps(
                (ui + ox).astype(np.float32), (vi + oy).astype(np.float32), cv2.CV_16SC2
            )
            self._map_cache[key] = (m1, m2, np.array([ox, oy], dtype=np.float64), (ch, cw))
        self._map1, self._map2, self._origin, self._canvas_shape = self._map_cache[key]

    def _to_canvas(self, pts_mm: np.ndarray) -> np.ndarray:
        """Table points (..., 2) → undistorted canvas pixels (..., 2)."""
        h = pts_mm @ self._H[:, :2].T + self._H[:, 2]
        return h[..., :2] / h[..., 2:3]

    # ------------------------------------------------------------------ tags

    def _tag_images(self, family: str, ids: list[int], size_mm: float) -> list[tuple[np.ndarray, float]]:
        """cv2.aruco marker images with a white quiet zone; returns (image, half size in mm)."""
        d = aruco_dictionary(family)
        cells = d.markerSize + 2
        px_per_cell = size_mm / cells * self._scale
        cell_px = max(2, int(math.ceil(1.5 * px_per_cell)))
        q = max(0, int(round(self.cfg.quiet_zone_cells * cell_px)))
        out = []
        for tid in ids:
            if not 0 <= int(tid) < d.bytesList.shape[0]:
                raise ValueError(f"tag id {tid} is outside family {family} (0..{d.bytesList.shape[0] - 1})")
            img = cv2.aruco.generateImageMarker(d, int(tid), cells * cell_px, borderBits=1)
            img = cv2.copyMakeBorder(img, q, q, q, q, cv2.BORDER_CONSTANT, value=255)
            half = 0.5 * size_mm * img.shape[0] / (cells * cell_px)
            out.append((img, half))
        return out

    def _draw_tag(self, canvas: np.ndarray, img: np.ndarray, half: float, pose: np.ndarray) -> None:
        """Warp one tag image onto the canvas, centred at pose (x, y) with heading θ."""
        c, s = math.cos(pose[2]), math.sin(pose[2])
        local = np.array([[-half, half], [half, half], [half, -half], [-half, -half]])  # TL TR BR BL
        world = pose[:2] + local @ np.array([[c, -s], [s, c]])  # R(θ) v, rows
        dst = self._to_canvas(world)
        x0, y0 = np.floor(dst.min(0)).astype(int) - 1
        x1, y1 = np.ceil(dst.max(0)).astype(int) + 2
        ch, cw = canvas.shape
        if x1 <= 0 or y1 <= 0 or x0 >= cw or y0 >= ch:
            return
        x0c, y0c, x1c, y1c = max(x0, 0), max(y0, 0), min(x1, cw), min(y1, ch)
        n = img.shape[0]
        src = np.array([[-0.5, -0.5], [n - 0.5, -0.5], [n - 0.5, n - 0.5], [-0.5, n - 0.5]], np.float32)
        w, h = x1c - x0c, y1c - y0c
        # supersample, then area-average: anti-aliased edges keep tag centres sub-pixel exact
        hi = ((dst - [x0c, y0c] + 0.5) * _SUPERSAMPLE - 0.5).astype(np.float32)
        m = cv2.getPerspectiveTransform(src, hi)
        size = (w * _SUPERSAMPLE, h * _SUPERSAMPLE)
        tag = cv2.warpPerspective(img, m, size, flags=cv2.INTER_LINEAR, borderValue=0)
        cover = cv2.warpPerspective(self._ones(n), m, size, flags=cv2.INTER_LINEAR, borderValue=0)
        tag = cv2.resize(tag, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32)
        cover = cv2.resize(cover, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32) * (1.0 / 255)
        roi = canvas[y0c:y1c, x0c:x1c]
        roi[...] = np.clip(roi * (1.0 - cover) + tag + 0.5, 0, 255).astype(np.uint8)

    def _ones(self, n: int) -> np.ndarray:
        if n not in self._ones_cache:
            self._ones_cache[n] = np.full((n, n), 255, np.uint8)
        return self._ones_cache[n]

    # ------------------------------------------------------------------ drawing

    def _fill(self, canvas: np.ndarray, pts_mm: np.ndarray, level: int) -> None:
        pix = np.round(self._to_canvas(pts_mm) * (1 << _SHIFT)).astype(np.int32)
        cv2.fillPoly(canvas, [pix], int(level), lineType=cv2.LINE_AA, shift=_SHIFT)

    def _circle(self, centre: np.ndarray, r_mm: float) -> np.ndarray:
        a = np.linspace(0, 2 * math.pi, _CIRCLE_VERTS, endpoint=False)
        return centre[:2] + r_mm * np.stack([np.cos(a), np.sin(a)], -1)

    def _backbone(self, nodes: np.ndarray) -> np.ndarray:
        """Points along each segment's arc (from each node's pose and the next node's heading)."""
        prev, nxt = nodes[:-1], nodes[1:]
        d = nxt[:, :2] - prev[:, :2]
        theta = nxt[:, 2] - prev[:, 2]
        s = np.linspace(0.0, 1.0, _ARC_SAMPLES)[None, :]
        # blend the straight chord with a circular bulge whose sagitta matches the bend
        chord = np.linalg.norm(d, axis=-1)
        normal = np.stack([d[:, 1], -d[:, 0]], -1) / np.maximum(chord, 1e-9)[:, None]
        sag = chord * np.tan(theta / 4) / 2  # sagitta of an arc of angle θ over the chord
        bulge = 4 * s * (1 - s)
        pts = prev[:, None, :2] + s[..., None] * d[:, None, :] - (bulge[..., None] * sag[:, None, None]) * normal[:, None]
        return pts.reshape(-1, 2)

    def render(
        self, node_poses: np.ndarray, obstacle: tuple[float, float, float] | None, t_ns: int
    ) -> np.ndarray:
        """One grayscale frame (height, width) uint8 of the scene at capture time ``t_ns``."""
        cfg, cam = self.cfg, self.camera
        nodes = np.asarray(node_poses, dtype=np.float64).reshape(self.n_segments + 1, 3)
        canvas = self._base.copy()
        if obstacle is not None and not cfg.occlusion:
            self._draw_obstacle(canvas, obstacle)
        line = self._backbone(nodes)
        pix = np.round(self._to_canvas(line) * (1 << _SHIFT)).astype(np.int32)
        width_px = max(1, int(round(cfg.robot_width_mm * self._scale)))
        cv2.polylines(canvas, [pix], False, int(cfg.robot_level), width_px, cv2.LINE_AA, _SHIFT)
        if cam.marker == "blob":
            for p in nodes:
                self._fill(canvas, self._circle(p, 0.5 * cfg.blob_diameter_mm), cfg.blob_level)
        else:
            for (img, half), p in zip(self._node_tags, nodes):
                self._draw_tag(canvas, img, half, p)
        if obstacle is not None and cfg.occlusion:
            self._draw_obstacle(canvas, obstacle)
        frame = cv2.remap(canvas, self._map1, self._map2, cv2.INTER_LINEAR)
        rng = np.random.default_rng([self.seed, abs(int(t_ns))])
        if cfg.blur and cfg.blur_sigma_px > 0:
            frame = cv2.GaussianBlur(frame, (0, 0), cfg.blur_sigma_px)
        if cfg.brightness:
            t = t_ns * 1e-9
            gain = 1.0 + cfg.brightness_amplitude * math.sin(2 * math.pi * t / cfg.brightness_period_s + self._bright_phase)
            offset = float(rng.normal(0.0, cfg.brightness_offset_sd))
            frame = cv2.convertScaleAbs(frame, alpha=gain, beta=offset)
        if cfg.noise and cfg.noise_sigma > 0:
            k = int(rng.integers(self._noise_pos.shape[0]))
            frame = cv2.subtract(cv2.add(frame, self._noise_pos[k]), self._noise_neg[k])
        return frame

    def _draw_obstacle(self, canvas: np.ndarray, obstacle: tuple[float, float, float]) -> None:
        x, y, r = (float(v) for v in obstacle)
        self._fill(canvas, self._circle(np.array([x, y]), r), self.cfg.obstacle_level)
        img, half = self._obstacle_tag
        self._draw_tag(canvas, img, half, np.array([x, y, 0.0]))
