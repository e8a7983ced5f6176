"""The twin's overhead camera (E9): renders grayscale frames that real vision code can read.

Geometry: a pinhole camera ``camera.height_mm`` above the table (z = 0) whose optical axis
passes through ``camera.look_at_mm``; untilted it looks straight down with image x along the
robot's +x and image y along −y; ``camera.tilt_deg`` tips the axis (first value toward +y,
second toward +x, degrees) and ``camera.dist`` distorts it
(OpenCV k1 k2 p1 p2 k3 model). :meth:`CameraRenderer.project` is that exact model.

Rendering draws straight into the distorted image: outlines (backbone, blobs, obstacle) are
projected point by point through the full model, and each tag — a ``cv2.aruco`` image — is
warped by the homography onto its four projected corners (over one tag the lens is projective
to ~0.05 px), at 4x and area-averaged for anti-aliased edges. Then blur, lighting drift and
sensor noise (a seeded noise bank, so frames are deterministic and cheap).
Node tags are oriented with the node frame: the tag image's "up" (its first corner edge, TL→TR,
is the top) points along the node tangent (+y local), its right along local +x. Dropped frames
and latency are :class:`robot.bench.sim.SimBench`'s job.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from robot.config import CameraConfig
from robot.session.meta import camera_matrix
from robot.sim.config import SimCameraConfig

_CIRCLE_VERTS = 48
_ARC_SAMPLES = 8
_SHIFT = 4  # fixed-point bits for sub-pixel drawing
_VIEW_MARGIN = 1.5  # draw only what lies within 1.5x the image corner's normalised radius
_SUPERSAMPLE = 2  # tag warps are drawn at this factor and area-averaged


def aruco_dictionary(family: str) -> cv2.aruco.Dictionary:
    """The cv2.aruco dictionary named by a params family (``APRILTAG_36h11``, ``DICT_4X4_50``...)."""
    name = family if family.startswith("DICT_") else f"DICT_{family}"
    if not hasattr(cv2.aruco, name):
        raise ValueError(f"unknown tag family {family!r} (no cv2.aruco.{name})")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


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


class CameraRenderer:
    """Renders the overhead view of the robot, the reference board and the obstacle."""

    def __init__(self, camera: CameraConfig, cfg: SimCameraConfig, n_segments: int, seed: int) -> None:
        if len(camera.node_tag_ids) != n_segments + 1:
            raise ValueError(
                f"camera.node_tag_ids has {len(camera.node_tag_ids)} ids, need n_segments + 1 = {n_segments + 1}"
            )
        self.camera, self.cfg, self.n_segments, self.seed = camera, cfg, int(n_segments), int(seed)
        self.width, self.height = int(camera.width), int(camera.height)
        self.K = camera_matrix(camera)
        self._dirty = [0, 0, 0, 0]
        self.dist = np.asarray(camera.dist if cfg.distortion else [0.0] * 5, dtype=np.float64)
        self.R, self.t = camera_pose(camera, cfg.tilt)
        # beyond this normalised radius the polynomial lens model is not trusted (it can fold back)
        corner = np.array([[0.0, 0.0], [self.width - 1.0, self.height - 1.0]])
        xn = (corner - self.K[:2, 2]) / np.diag(self.K)[:2]
        self._r_max = float(_VIEW_MARGIN * np.linalg.norm(xn, axis=1).max())
        self._scale = float(self.K[0, 0] / camera.height_mm)  # px per mm near the image centre
        self._node_tags = self._tag_images(camera.tag_family, camera.node_tag_ids, camera.tag_size_mm)
        self._board_tags = self._tag_images(camera.board_family, list(camera.board), camera.board_tag_size_mm)
        self._obstacle_tag = None if camera.obstacle_tag_id is None else self._tag_images(
            camera.obstacle_family, [camera.obstacle_tag_id], cfg.obstacle_tag_size_mm
        )[0]
        self._base = np.full((self.height, self.width), cfg.table_level, np.uint8)
        for (img, half), (tid, xy) in zip(self._board_tags, camera.board.items()):
            self._draw_tag(self._base, img, half, np.array([xy[0], xy[1], 0.0]))
            del tid
        self._blur_pad = int(math.ceil(4 * cfg.blur_sigma_px)) + 2
        self._base_blurred = (
            cv2.GaussianBlur(self._base, (0, 0), cfg.blur_sigma_px) if cfg.blur and cfg.blur_sigma_px > 0 else self._base
        )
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

    def _to_image(self, pts_mm: np.ndarray) -> np.ndarray | None:
        """Table points (M, 2) → image pixels, or None if any lies where the lens model is not valid."""
        cam = pts_mm @ self.R[:, :2].T + self.t
        xy = cam[:, :2] / cam[:, 2:3]
        if np.any(cam[:, 2] <= 0) or np.max(np.einsum("ij,ij->i", xy, xy)) > self._r_max**2:
            return None
        return distort_normalized(xy, self.dist) @ self.K[:2, :2].T + self.K[:2, 2]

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
            out.append((cv2.merge([img, np.full_like(img, 255)]), half))  # (value, coverage)
        return out

    def _draw_tag(self, canvas: np.ndarray, img: np.ndarray, half: float, pose: np.ndarray) -> None:
        """Warp one tag image onto the canvas, centred at pose (x, y) with heading θ."""
        c, s = math.cos(pose[2]), math.sin(pose[2])
        local = np.array([[-half, half], [half, half], [half, -half], [-half, -half]])  # TL TR BR BL
        world = pose[:2] + local @ np.array([[c, -s], [s, c]])  # R(θ) v, rows
        dst = self._to_image(world)
        if dst is None:
            return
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
        warped = cv2.warpPerspective(img, m, size, flags=cv2.INTER_LINEAR, borderValue=(0, 0))
        small = cv2.resize(warped, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32)
        roi = canvas[y0c:y1c, x0c:x1c]  # value channel is premultiplied by coverage
        roi[...] = np.clip(roi * (1.0 - small[..., 1] * (1.0 / 255)) + small[..., 0] + 0.5, 0, 255).astype(np.uint8)
        self._mark(x0c, y0c, x1c, y1c)

    def _mark(self, x0: int, y0: int, x1: int, y1: int) -> None:
        """Grow the region drawn since the static base (only it needs blurring)."""
        d = self._dirty
        self._dirty = [min(d[0], x0), min(d[1], y0), max(d[2], x1), max(d[3], y1)]

    # ------------------------------------------------------------------ drawing

    def _fill(self, canvas: np.ndarray, pts_mm: np.ndarray, level: int) -> None:
        img = self._to_image(pts_mm)
        if img is None:
            return
        pix = np.round(img * (1 << _SHIFT)).astype(np.int32)
        lo, hi = np.floor(img.min(0)).astype(int) - 2, np.ceil(img.max(0)).astype(int) + 3
        self._mark(lo[0], lo[1], hi[0], hi[1])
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
        canvas = self._base_blurred.copy()
        self._dirty = [self.width, self.height, 0, 0]
        if obstacle is not None and not cfg.occlusion:
            self._draw_obstacle(canvas, obstacle)
        line = self._backbone(nodes)
        line_px = self._to_image(line)
        if line_px is not None:
            pix = np.round(line_px * (1 << _SHIFT)).astype(np.int32)
            width_px = max(1, int(round(cfg.robot_width_mm * self._scale)))
            cv2.polylines(canvas, [pix], False, int(cfg.robot_level), width_px, cv2.LINE_AA, _SHIFT)
            lo = np.floor(line_px.min(0)).astype(int) - width_px - 2
            hi = np.ceil(line_px.max(0)).astype(int) + width_px + 3
            self._mark(lo[0], lo[1], hi[0], hi[1])
        if cam.marker == "blob":
            for p in nodes:
                self._fill(canvas, self._circle(p, 0.5 * cfg.blob_diameter_mm), cfg.blob_level)
        else:
            for (img, half), p in zip(self._node_tags, nodes):
                self._draw_tag(canvas, img, half, p)
        if obstacle is not None and cfg.occlusion:
            self._draw_obstacle(canvas, obstacle)
        frame = canvas
        rng = np.random.default_rng([self.seed, abs(int(t_ns))])
        if cfg.blur and cfg.blur_sigma_px > 0:
            self._blur_dirty(frame)
        gain, offset = 1.0, 0.0
        if cfg.brightness:
            t = t_ns * 1e-9
            gain = 1.0 + cfg.brightness_amplitude * math.sin(2 * math.pi * t / cfg.brightness_period_s + self._bright_phase)
            offset = float(rng.normal(0.0, cfg.brightness_offset_sd))
        if cfg.noise and cfg.noise_sigma > 0:
            k = int(rng.integers(self._noise_pos.shape[0]))
            frame = cv2.addWeighted(frame, gain, self._noise_pos[k], 1.0, offset)  # saturating, one pass
            cv2.subtract(frame, self._noise_neg[k], dst=frame)
        elif cfg.brightness:
            frame = cv2.convertScaleAbs(frame, alpha=gain, beta=offset)
        return frame

    def _blur_dirty(self, frame: np.ndarray) -> None:
        """Blur, in place, the region drawn over the pre-blurred static base (the rest is already blurred;
        where the region overlaps a board tag that tag is blurred twice, σ·√2 — negligible)."""
        x0, y0, x1, y1 = self._dirty
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, self.width), min(y1, self.height)
        if x1 <= x0 or y1 <= y0:
            return
        r = self._blur_pad
        px0, py0, px1, py1 = max(x0 - r, 0), max(y0 - r, 0), min(x1 + r, self.width), min(y1 + r, self.height)
        out = cv2.GaussianBlur(frame[py0:py1, px0:px1], (0, 0), self.cfg.blur_sigma_px)
        frame[y0:y1, x0:x1] = out[y0 - py0 : y1 - py0, x0 - px0 : x1 - px0]

    def _draw_obstacle(self, canvas: np.ndarray, obstacle: tuple[float, float, float]) -> None:
        x, y, r = (float(v) for v in obstacle)
        self._fill(canvas, self._circle(np.array([x, y]), r), self.cfg.obstacle_level)
        if self._obstacle_tag is not None:  # no obstacle tag id: the disc alone
            img, half = self._obstacle_tag
            self._draw_tag(canvas, img, half, np.array([x, y, 0.0]))
