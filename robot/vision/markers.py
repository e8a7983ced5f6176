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
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np

from robot.config import load_section
from robot.session.meta import canonical_family


@dataclass(frozen=True)
class VisionConfig:
    """``vision:`` section of params.yaml."""

    # "edges": sub-pixel edge lines of the black border (robot.vision.markers.refine_quads), measured
    # best in docs/vision.md; the others are cv2.aruco's own corner refinements
    corner_refine: Literal["edges", "subpix", "none", "contour", "apriltag"]
    subpix_window_px: int  # half-window of cornerSubPix ("subpix" only)
    adaptive_win_min: int  # adaptive-threshold windows (px): one scale is ~3x faster than OpenCV's 3
    adaptive_win_max: int
    adaptive_win_step: int
    min_perimeter_rate: float  # tag perimeter / max(width, height): rejects small contours early
    max_perimeter_rate: float
    node_tag_height_mm: float  # height of the node tags/blobs above the table plane
    obstacle_tag_height_mm: float
    board_tag_height_mm: float
    blob_gray_threshold: int  # gray images: pixels above are blob candidates
    blob_hsv_lo: list[int]  # yellow, OpenCV HSV (H 0..180)
    blob_hsv_hi: list[int]
    blob_min_area_px: int
    blob_max_area_px: int
    blob_min_fill: float  # area / bounding-box area (a disc: π/4): rejects rings, tag quiet zones
    blob_max_aspect: float  # bounding-box aspect ratio
    blob_max_chord_mm: float  # chaining: farthest next node (≈ length offset + rack max + margin)
    blob_merge_ratio: float  # a blob this many times the median area holds merged nodes: chain stops
    blob_min_area_ratio: float  # blobs below this × the median of the N+1 largest are not nodes
    blob_max_bend_rad: float  # chaining: largest bend of one segment (the twin's E3 reaches ~3.8)
    # when a fast pass misses an expected tag: passes with cv2.aruco's default parameters (three
    # adaptive-threshold windows) on the image and on a contrast-normalised (CLAHE) copy, merged in,
    # so detection never sees fewer tags than plain cv2.aruco on the same frame
    fallback_passes: bool
    clahe_clip: float
    clahe_tile: int
    upscale_max_px: int  # images up to this size (ROI windows) also get a 2× upscaled pass ...
    upscale_below_side_px: float  # ... when the tags found there are smaller than this (or none)
    calib_frames_per_session: int  # frames sampled per session by calibrate_camera
    calib_max_sessions: int
    refine_intrinsics: bool  # calibrate_camera: also refine focal length and k1 (see docs/vision.md)


def vision_config(params: dict[str, Any]) -> VisionConfig:
    """The ``vision:`` section of params.yaml."""
    return load_section(VisionConfig, "vision", params)


def dictionary_id(family: str) -> int:
    """cv2.aruco predefined dictionary id from a family name (``36h11``, ``tag36h11``, ``APRILTAG_36h11``)."""
    name = f"DICT_{canonical_family(family)}"
    if not hasattr(cv2.aruco, name):
        raise ValueError(f"unknown tag family {family!r} (cv2.aruco has no {name})")
    return int(getattr(cv2.aruco, name))


_REFINE = {
    "edges": cv2.aruco.CORNER_REFINE_NONE,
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


def _to_dict(corners: tuple, ids: np.ndarray | None, image: np.ndarray | None = None) -> dict[int, TagDetection]:
    out: dict[int, TagDetection] = {}
    if ids is None or len(ids) == 0:
        return out
    if image is not None:  # "edges" refinement, all tags of the frame in one batch
        corners = tuple(refine_quads(image, np.asarray(corners, np.float64).reshape(-1, 4, 2)))
    for c, i in zip(corners, np.asarray(ids).reshape(-1)):
        c = np.asarray(c, dtype=np.float64).reshape(4, 2)
        det = TagDetection(int(i), c, diagonal_centre(c))
        prev = out.get(int(i))
        if prev is None or det.side_px > prev.side_px:  # a duplicate id: keep the larger (false positives are small)
            out[int(i)] = det
    return out


@functools.lru_cache(maxsize=8)
def _default_detector(family: str) -> cv2.aruco.ArucoDetector:
    """cv2.aruco with its default DetectorParameters: the baseline detection must never fall below."""
    return cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(dictionary_id(family)),
                                   cv2.aruco.DetectorParameters())


def _clahe(gray: np.ndarray, cfg: VisionConfig) -> np.ndarray:
    tile = max(1, int(cfg.clahe_tile))
    return cv2.createCLAHE(clipLimit=float(cfg.clahe_clip), tileGridSize=(tile, tile)).apply(gray)


FALLBACK_PASSES = ("plain", "clahe", "upscale")


def detect_tags(image: np.ndarray, family: str, cfg: VisionConfig,
                expect: set[int] | frozenset[int] | None = None,
                passes: tuple[str, ...] = FALLBACK_PASSES) -> dict[int, TagDetection]:
    """Tags of one family in a gray or BGR image: {id: TagDetection}.

    With ``expect`` (the ids that should be there, e.g. the node tags) and ``cfg.fallback_passes``,
    a missed id triggers cv2.aruco's default parameters on the image, then on a CLAHE-normalised
    copy (uneven light, low contrast), then (small tags in a small window) 2× upscaled; new ids are
    merged in, the fast pass's detections kept. ``passes`` picks which of :data:`FALLBACK_PASSES` run.
    ``cfg``: the ``vision`` section.
    """
    det = _detector((family,), cfg)
    gray = _gray(image)
    refine_img = gray if cfg.corner_refine == "edges" else None
    corners, ids, _ = det.detectMarkers(gray)
    out = _to_dict(corners, ids, refine_img)
    if expect is None or not cfg.fallback_passes or set(expect) <= set(out):
        return out
    base = _default_detector(family)
    sides = [d.side_px for d in out.values()]
    small = not sides or float(np.median(sides)) < cfg.upscale_below_side_px
    passes = tuple(p for p in passes if p != "upscale" or (small and 0 < gray.size <= cfg.upscale_max_px))
    clahe = None
    for name in passes:
        if name == "plain":
            c2, i2, _ = base.detectMarkers(gray)
        else:
            clahe = _clahe(gray, cfg) if clahe is None else clahe
            if name == "clahe":
                c2, i2, _ = base.detectMarkers(clahe)
            else:  # a 2× upscaled window: tags below ~3 px per cell become detectable
                big = cv2.resize(clahe, None, fx=2.0, fy=2.0, interpolation=cv2.INTER_CUBIC)
                c2, i2, _ = base.detectMarkers(big)
                c2 = tuple((np.asarray(c, np.float64) + 0.5) / 2.0 - 0.5 for c in c2)  # pixel centres
        for k, v in _to_dict(c2, i2, refine_img).items():
            out.setdefault(k, v)
        if set(expect) <= set(out):
            break
    return out


def detect_tags_multi(
    image: np.ndarray, families: list[str] | tuple[str, ...], cfg: VisionConfig
) -> dict[str, dict[int, TagDetection]]:
    """Several families in one pass (candidate search shared): {family: {id: TagDetection}}."""
    fams = tuple(dict.fromkeys(families))
    if len(fams) == 1:
        return {fams[0]: detect_tags(image, fams[0], cfg)}
    det = _detector(fams, cfg)
    gray = _gray(image)
    corners, ids, _, dict_idx = det.detectMarkersMultiDict(gray)
    out: dict[str, dict[int, TagDetection]] = {f: {} for f in fams}
    if ids is None or len(ids) == 0:
        return out
    dict_idx = np.asarray(dict_idx).reshape(-1)
    ids = np.asarray(ids).reshape(-1)
    for k, fam in enumerate(fams):
        sel = np.flatnonzero(dict_idx == k)
        out[fam] = _to_dict(tuple(corners[j] for j in sel), ids[sel], gray if cfg.corner_refine == "edges" else None)
    return out


@dataclass(frozen=True)
class Blob:
    centre: np.ndarray  # (2,) px
    area_px: float


def detect_blobs(image: np.ndarray, cfg: VisionConfig) -> list[Blob]:
    """Bright (gray image) or yellow (BGR image) blobs, largest first."""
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
        if area < cfg.blob_min_fill * w * h or max(w, h) > cfg.blob_max_aspect * min(w, h):
            continue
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


def refine_quads(
    image: np.ndarray,
    corners: np.ndarray,
    K: np.ndarray | None = None,
    dist: np.ndarray | None = None,
    samples: int = 12,
    passes: tuple[float, ...] = (2.5, 1.5),
    step_px: float = 0.25,
) -> np.ndarray:
    """Refine tag corners from sub-pixel edge points of the outer black border: (T, 4, 2) → (T, 4, 2).

    For each side, ``samples`` intensity profiles across the edge (central 70 % of the side,
    ± reach px along the normal, bilinear) locate the black→white crossing at the mid level
    nearest the current edge; a line is fitted (total least squares, one round of outlier
    rejection) and adjacent lines are intersected. ``passes`` gives the reach of successive
    passes (each starts from the previous corners). With K and dist the edge points are
    undistorted before the fit, so sides are straight lines of the pinhole model (corners are
    returned re-distorted, in pixels). Tags whose fit fails, or whose corners move more than
    max(2 px, 15 % of the side), keep their input corners. cv2.aruco's contour corners snap to
    integers on axis-aligned edges (up to 0.5 px off); these do not (docs/vision.md).
    """
    c0 = np.asarray(corners, np.float64).reshape(-1, 4, 2)
    if c0.shape[0] == 0:
        return c0.copy()
    gray = _gray(image)
    pad = int(np.ceil(max(passes))) + 4  # only the tags' neighbourhood is converted to float
    h, w = gray.shape
    x0, y0 = np.maximum(np.floor(c0.reshape(-1, 2).min(0)).astype(int) - pad, 0)
    x1, y1 = np.minimum(np.ceil(c0.reshape(-1, 2).max(0)).astype(int) + pad, [w, h])
    g = gray[y0:y1, x0:x1].astype(np.float32)
    off = np.array([x0, y0], np.float64)
    if K is not None:  # the ROI's pixel coordinates for the lens model
        K = np.asarray(K, np.float64).copy()
        K[0, 2] -= x0
        K[1, 2] -= y0
    c = c0 - off
    for k, reach in enumerate(passes):
        c = _refine_pass(g, c, K, dist, samples, reach, step_px, integral=k > 0)
    c = c + off
    side = np.linalg.norm(c0 - np.roll(c0, 1, axis=1), axis=-1).mean(-1, keepdims=True)
    moved = np.linalg.norm(c - c0, axis=-1) > np.maximum(2.0, 0.15 * side)
    return np.where(moved.any(-1)[:, None, None], c0, c)


def _refine_pass(g: np.ndarray, c: np.ndarray, K: np.ndarray | None, dist: np.ndarray | None, samples: int,
                 reach_px: float, step_px: float, integral: bool) -> np.ndarray:
    """One refinement pass. The edge offset along each profile is the mid-level crossing nearest
    the profile centre (first pass), or — once the edge is known to ±0.3 px — the integral of the
    normalised profile, t = R − ∫ n(x) dx, which is unbiased for area-sampled steps at any
    sub-pixel phase (the crossing of an interpolated profile is biased by up to ~0.1 px on
    near-axis-aligned edges)."""
    pts, normal, offs, prof = _side_profiles(g, c, samples, reach_px, step_px)
    t, ok = _edge_offsets(prof, offs, step_px, integral)
    edge = pts.reshape(-1, 2) + t[:, None] * np.repeat(normal[:, :, None, :], samples, axis=2).reshape(-1, 2)
    return _corners_from_edges(edge, ok, c, K, dist, samples)


def _side_profiles(g: np.ndarray, c: np.ndarray, samples: int, reach_px: float,
                   step_px: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Intensity profiles across the sides of quads ``c`` (T, 4, 2): ``samples`` per side (central 70 %),
    ± ``reach_px`` along the outward normal every ``step_px``, bilinear.

    Returns the profile centres (T, 4, S, 2), the outward normals (T, 4, 2), the offsets (L,) and the
    profiles (T·4·S, L).
    """
    a = c
    b = np.roll(c, -1, axis=1)  # side k runs from corner k to corner k+1
    s = np.linspace(0.15, 0.85, samples)
    pts = a[:, :, None, :] + s[None, None, :, None] * (b - a)[:, :, None, :]  # (T, 4, S, 2)
    d = b - a
    u = d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-9)
    normal = np.stack([u[..., 1], -u[..., 0]], -1)
    mid = 0.5 * (a + b)
    flip = np.sum((mid - c.mean(axis=1, keepdims=True)) * normal, axis=-1, keepdims=True) < 0
    normal = np.where(flip, -normal, normal)  # outward
    offs = np.arange(-reach_px, reach_px + 1e-9, step_px)
    L = offs.size
    prof_xy = pts[..., None, :] + offs[None, None, None, :, None] * normal[:, :, None, None, :]  # (T,4,S,L,2)
    mx = prof_xy[..., 0].reshape(-1, L).astype(np.float32)
    my = prof_xy[..., 1].reshape(-1, L).astype(np.float32)
    prof = cv2.remap(g, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
    return pts, normal, offs, prof


def _edge_offsets(prof: np.ndarray, offs: np.ndarray, step_px: float,
                  integral: bool) -> tuple[np.ndarray, np.ndarray]:
    """The edge's offset along each profile and whether it was found (see :func:`_refine_pass`)."""
    L = offs.size
    half = L // 2
    inner = prof[:, : half + 1].min(1)
    outer = prof[:, half:].max(1)
    z = prof - 0.5 * (inner + outer)[:, None]
    cross = (z[:, :-1] < 0) & (z[:, 1:] >= 0)
    ok = cross.any(1) & (outer - inner > 20)
    # the crossing nearest the current edge (profile centre)
    dist_to_centre = np.where(cross, np.abs(np.arange(L - 1) + 0.5 - (L - 1) / 2), np.inf)
    i = np.argmin(dist_to_centre, axis=1)
    r = np.arange(len(i))
    z0, z1 = z[r, i], z[r, np.minimum(i + 1, L - 1)]
    frac = np.where(ok, -z0 / np.where(z1 - z0 == 0, 1, z1 - z0), 0.0)
    t = offs[i] + frac * step_px
    if integral:
        lo = prof[:, :3].mean(1)
        hi = prof[:, -3:].mean(1)
        span = hi - lo
        nrm = np.clip((prof - lo[:, None]) / np.where(span > 0, span, 1)[:, None], 0.0, 1.0)
        area = step_px * (nrm[:, 1:] + nrm[:, :-1]).sum(1) / 2
        t_int = offs[-1] - area
        ok = ok & (span > 20) & (np.abs(t_int - t) < 0.75)
        t = t_int
    return t, ok


def _corners_from_edges(edge: np.ndarray, ok: np.ndarray, c: np.ndarray, K: np.ndarray | None,
                        dist: np.ndarray | None, samples: int) -> np.ndarray:
    """Lines fitted to each side's edge points (undistorted with K and dist), adjacent lines intersected;
    a tag whose fit fails keeps its corners ``c``."""
    T = c.shape[0]
    undist = K is not None and dist is not None
    if undist:
        edge = cv2.undistortPoints(edge.reshape(-1, 1, 2), np.asarray(K, np.float64),
                                   np.asarray(dist, np.float64)).reshape(-1, 2)
        scale = float(np.asarray(K)[0, 0])  # px per normalised unit, for the outlier threshold
    else:
        scale = 1.0
    edge = edge.reshape(T, 4, samples, 2)
    w = ok.reshape(T, 4, samples).astype(np.float64)
    n, rho = _fit_lines(edge, w)
    res = np.abs(np.sum(edge * n[:, :, None, :], -1) - rho[..., None]) * scale
    w = w * (res < 0.5)  # one round of outlier rejection
    n, rho = _fit_lines(edge, w)
    cnt = w.sum(-1)
    n_prev, rho_prev = np.roll(n, 1, axis=1), np.roll(rho, 1, axis=1)
    A = np.stack([n_prev, n], axis=-2)  # corner k = side k−1 ∩ side k
    rhs = np.stack([rho_prev, rho], axis=-1)
    good = (np.abs(np.linalg.det(A)) > 1e-6) & (cnt >= 4) & (np.roll(cnt, 1, axis=1) >= 4)
    A = np.where(good[..., None, None], A, np.eye(2))
    sol = np.linalg.solve(A, rhs[..., None])[..., 0]
    if undist:
        obj = np.concatenate([sol.reshape(-1, 2), np.ones((T * 4, 1))], 1)
        sol = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), np.asarray(K, np.float64),
                                np.asarray(dist, np.float64))[0].reshape(T, 4, 2)
    good = good.all(-1, keepdims=True)  # refine a tag's corners together or not at all
    return np.where(good[..., None], sol, c)


def _fit_lines(pts: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted total-least-squares lines n·p = rho of point sets (..., S, 2)."""
    nw = np.maximum(w.sum(-1, keepdims=True), 1e-9)
    mean = (pts * w[..., None]).sum(-2) / nw
    dev = pts - mean[..., None, :]
    cov = np.einsum("...si,...sj->...ij", dev * w[..., None], dev)
    _, vecs = np.linalg.eigh(cov)
    n = vecs[..., :, 0]
    return n, np.sum(n * mean, -1)
