"""Marker detection: AprilTags/ArUco via ``cv2.aruco`` and colour/bright blobs.

Tags: ``cv2.aruco.ArucoDetector`` with sub-pixel corner refinement (``CORNER_REFINE_SUBPIX``,
≈50× faster than the AprilTag refinement, FACTS). Corners come in cv2.aruco order — the
printed tag's top-left, top-right, bottom-right, bottom-left (pupil-apriltags winds the other
way) — and the centre is the intersection of the corner diagonals, which perspective maps
exactly (the corner mean is biased under perspective).
Blobs: bright (gray image) or yellow (BGR image, HSV threshold) connected components with an
intensity-weighted centroid; see :func:`detect_blobs`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np


@dataclass(frozen=True)
class VisionConfig:
    """``vision:`` section of params.yaml."""

    corner_refine: Literal["subpix", "none", "contour", "apriltag"] = "contour"  # measured best: docs/vision.md
    subpix_window_px: int = 3  # half-window of cornerSubPix ("subpix" only)
    adaptive_win_min: int = 13  # adaptive-threshold windows (px): one scale is ~3x faster than OpenCV's 3
    adaptive_win_max: int = 13
    adaptive_win_step: int = 10
    min_perimeter_rate: float = 0.04  # tag perimeter / max(width, height): rejects small contours early
    max_perimeter_rate: float = 0.5
    node_tag_height_mm: float = 0.0  # height of the node tags/blobs above the table plane
    obstacle_tag_height_mm: float = 0.0
    board_tag_height_mm: float = 0.0
    blob_gray_threshold: int = 200  # gray images: pixels above are blob candidates
    blob_hsv_lo: list[int] = field(default_factory=lambda: [18, 80, 80])  # yellow, OpenCV HSV (H 0..180)
    blob_hsv_hi: list[int] = field(default_factory=lambda: [40, 255, 255])
    blob_min_area_px: int = 12
    blob_max_area_px: int = 4000
    calib_frames_per_session: int = 12  # frames sampled per session by calibrate_camera
    calib_max_sessions: int = 8
    refine_intrinsics: bool = False  # calibrate_camera: also refine focal length and k1 (see docs/vision.md)


def vision_config(params: dict | None = None) -> VisionConfig:
    """The ``vision:`` section of params.yaml."""
    from robot.config import load_section

    return load_section(VisionConfig, "vision", params)


def dictionary_id(family: str) -> int:
    """cv2.aruco predefined dictionary id from a family name without ``DICT_`` (e.g. APRILTAG_36h11)."""
    name = family if family.startswith("DICT_") else f"DICT_{family}"
    if not hasattr(cv2.aruco, name):
        raise ValueError(f"unknown tag family {family!r} (cv2.aruco has no {name})")
    return int(getattr(cv2.aruco, name))


_REFINE = {
    "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
    "none": cv2.aruco.CORNER_REFINE_NONE,
    "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
    "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG,
}


def _detector(families: tuple[str, ...], cfg: VisionConfig) -> cv2.aruco.ArucoDetector:
    key = (cfg.corner_refine, cfg.subpix_window_px, cfg.adaptive_win_min, cfg.adaptive_win_max,
           cfg.adaptive_win_step, cfg.min_perimeter_rate, cfg.max_perimeter_rate)
    return _cached_detector(families, key)


@functools.lru_cache(maxsize=32)
def _cached_detector(families: tuple[str, ...], key: tuple) -> cv2.aruco.ArucoDetector:
    refine, window, wmin, wmax, wstep, minp, maxp = key
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = _REFINE[refine]
    params.cornerRefinementWinSize = int(window)
    params.adaptiveThreshWinSizeMin = int(wmin)
    params.adaptiveThreshWinSizeMax = int(wmax)
    params.adaptiveThreshWinSizeStep = int(wstep)
    params.minMarkerPerimeterRate = float(minp)
    params.maxMarkerPerimeterRate = float(maxp)
    params.cornerRefinementMaxIterations = 50
    params.cornerRefinementMinAccuracy = 0.01
    dicts = [cv2.aruco.getPredefinedDictionary(dictionary_id(f)) for f in families]
    det = cv2.aruco.ArucoDetector(dicts[0], params)
    if len(dicts) > 1:
        det.setDictionaries(dicts)
    return det


@dataclass(frozen=True)
class TagDetection:
    """One detected tag in image pixels."""

    tag_id: int
    corners: np.ndarray  # (4, 2) px: printed TL, TR, BR, BL
    centre: np.ndarray  # (2,) px: intersection of the diagonals

    @property
    def side_px(self) -> float:
        return float(np.mean(np.linalg.norm(self.corners - np.roll(self.corners, 1, axis=0), axis=1)))


def diagonal_centre(corners: np.ndarray) -> np.ndarray:
    """Intersection of the diagonals 0–2 and 1–3 of quadrilaterals: (..., 4, 2) → (..., 2)."""
    c = np.asarray(corners, dtype=np.float64)
    p, r = c[..., 0, :], c[..., 2, :] - c[..., 0, :]
    q, s = c[..., 1, :], c[..., 3, :] - c[..., 1, :]
    cross = r[..., 0] * s[..., 1] - r[..., 1] * s[..., 0]
    qp = q - p
    t = (qp[..., 0] * s[..., 1] - qp[..., 1] * s[..., 0]) / np.where(cross == 0, np.nan, cross)
    out = p + t[..., None] * r
    return np.where(np.isfinite(out), out, c.mean(axis=-2))


def _gray(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image


def _to_dict(corners: tuple, ids: np.ndarray | None) -> dict[int, TagDetection]:
    out: dict[int, TagDetection] = {}
    if ids is None:
        return out
    for c, i in zip(corners, ids.reshape(-1)):
        c = np.asarray(c, dtype=np.float64).reshape(4, 2)
        det = TagDetection(int(i), c, diagonal_centre(c))
        prev = out.get(int(i))
        if prev is None or det.side_px > prev.side_px:  # a duplicate id: keep the larger (false positives are small)
            out[int(i)] = det
    return out


def detect_tags(image: np.ndarray, family: str, cfg: VisionConfig | None = None) -> dict[int, TagDetection]:
    """Tags of one family in a gray or BGR image: {id: TagDetection}."""
    cfg = cfg or VisionConfig()
    det = _detector((family,), cfg)
    corners, ids, _ = det.detectMarkers(_gray(image))
    return _to_dict(corners, ids)


def detect_tags_multi(
    image: np.ndarray, families: list[str] | tuple[str, ...], cfg: VisionConfig | None = None
) -> dict[str, dict[int, TagDetection]]:
    """Several families in one pass (candidate search shared): {family: {id: TagDetection}}."""
    cfg = cfg or VisionConfig()
    fams = tuple(dict.fromkeys(families))
    if len(fams) == 1:
        return {fams[0]: detect_tags(image, fams[0], cfg)}
    det = _detector(fams, cfg)
    corners, ids, _, dict_idx = det.detectMarkersMultiDict(_gray(image))
    out: dict[str, dict[int, TagDetection]] = {f: {} for f in fams}
    if ids is None or len(ids) == 0:
        return out
    dict_idx = np.asarray(dict_idx).reshape(-1)
    ids = np.asarray(ids).reshape(-1)
    for k, fam in enumerate(fams):
        sel = np.flatnonzero(dict_idx == k)
        out[fam] = _to_dict(tuple(corners[j] for j in sel), ids[sel])
    return out


@dataclass(frozen=True)
class Blob:
    centre: np.ndarray  # (2,) px
    area_px: float


def detect_blobs(image: np.ndarray, cfg: VisionConfig | None = None) -> list[Blob]:
    """Bright (gray image) or yellow (BGR image) blobs, largest first."""
    cfg = cfg or VisionConfig()
    if image.ndim == 3:
        hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
        mask = cv2.inRange(hsv, np.array(cfg.blob_hsv_lo, np.uint8), np.array(cfg.blob_hsv_hi, np.uint8))
        weight = hsv[..., 2]
    else:
        mask = (image > cfg.blob_gray_threshold).astype(np.uint8) * 255
        weight = image
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    blobs: list[Blob] = []
    for k in range(1, n):
        area = stats[k, cv2.CC_STAT_AREA]
        if not cfg.blob_min_area_px <= area <= cfg.blob_max_area_px:
            continue
        x, y, w, h = (stats[k, j] for j in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP, cv2.CC_STAT_WIDTH, cv2.CC_STAT_HEIGHT))
        roi = (labels[y : y + h, x : x + w] == k) * weight[y : y + h, x : x + w].astype(np.float64)
        s = roi.sum()
        yy, xx = np.mgrid[0:h, 0:w]
        blobs.append(Blob(np.array([x + (roi * xx).sum() / s, y + (roi * yy).sum() / s]), float(area)))
    blobs.sort(key=lambda b: -b.area_px)
    return blobs


def blur_metric(image: np.ndarray, centre: np.ndarray, half: int) -> float:
    """Variance of the Laplacian in a square window around ``centre`` (higher = sharper)."""
    g = _gray(image)
    x, y = int(round(centre[0])), int(round(centre[1]))
    h = max(int(half), 2)
    roi = g[max(0, y - h) : y + h + 1, max(0, x - h) : x + h + 1]
    if roi.size < 9:
        return float("nan")
    return float(cv2.Laplacian(roi, cv2.CV_32F).var())
