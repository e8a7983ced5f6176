"""Decode + detect + node poses for whole sessions, in parallel chunks of frames.

The per-frame work (robot.vision.estimate_node_poses with the calibrated TableMapping) is the
expensive part of curation; it is split into chunks of ``chunk_frames`` non-dropped frames
that worker processes decode independently (MJPEG-AVI frames are random-access through the
session reader). Results come back in order as a :class:`PerceptionResult` per session.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from robot.config import CameraConfig
from robot.session import read_session
from robot.session.meta import session_camera_config
from robot.vision import (
    TableMapping,
    TagDetection,
    VisionConfig,
    detect_tags,
    estimate_node_poses,
    nominal_mapping,
)
from robot.vision.markers import FALLBACK_PASSES


@dataclass
class PerceptionResult:
    """Per non-dropped frame row, in order: poses (M, N+1, 3), found (M, N+1), quality (M,)."""

    poses: np.ndarray
    found: np.ndarray
    reproj_px: np.ndarray  # worst node's corner RMS against the fitted square
    sharpness: np.ndarray  # median variance-of-Laplacian around the markers
    readable: np.ndarray

    @classmethod
    def concat(cls, parts: list[PerceptionResult], n_nodes: int) -> PerceptionResult:
        if not parts:
            return cls(np.zeros((0, n_nodes, 3)), np.zeros((0, n_nodes), bool), np.zeros(0), np.zeros(0),
                       np.zeros(0, bool))
        return cls(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in dataclasses.fields(cls)))


@dataclass(frozen=True)
class PerceptionConfig:
    """What perception reads of params: the ``camera`` and ``vision`` sections and ``curate.roi_margin_px``.

    The session's own marker/tag fields go on top of ``camera`` (:func:`robot.session.meta.session_camera_config`).
    """

    camera: CameraConfig
    vision: VisionConfig
    roi_margin_px: int  # node tags searched within this margin of the previous frame's (0: full frame)


def mapping_for(meta: dict[str, Any], camera: dict[str, Any] | None, camera_cfg: Any) -> Any:
    """The calibrated TableMapping (camera.json) or, without one, the nominal camera of the session."""
    if camera is not None:
        return TableMapping.from_dict(camera)
    return nominal_mapping(camera_cfg, np.asarray(meta["camera"]["K"], dtype=np.float64))


class _RoiDetector:
    """Node-tag detection in a window around the previous frame's tags, full frame as fallback.

    The robot covers a small part of the image and moves little between frames, so detecting
    inside the previous tags' bounding box (+ ``margin_px``) is several times faster than a
    full-frame pass. Whenever the window finds fewer node tags than the previous frame, or (with
    ``vision.fallback_passes``) misses any node tag, the full frame is searched again, so the
    window never hides a tag that is visible. A window pass, or a full-frame pass without a usable
    window, that misses an expected tag adds the fallback passes of
    :func:`robot.vision.detect_tags` (cv2.aruco defaults, CLAHE, 2× upscaled window): the
    "second pass near the last known positions"; the extra full-frame pass is then a fast one.
    """

    def __init__(self, cam_cfg: Any, vis_cfg: Any, margin_px: int) -> None:
        self.cam, self.vis, self.margin = cam_cfg, vis_cfg, int(margin_px)
        self._ids = frozenset(cam_cfg.node_tag_ids)
        self.box: tuple[int, int, int, int] | None = None
        self.last_count = 0
        self.full_passes = 0

    def _detect(self, img: np.ndarray, passes: tuple[str, ...] | None = None) -> dict:
        return detect_tags(img, self.cam.tag_family, self.vis, expect=self._ids,
                           passes=FALLBACK_PASSES if passes is None else passes)

    def __call__(self, img: np.ndarray) -> dict:
        ids = set(self.cam.node_tag_ids)
        tags: dict | None = None
        if self.box is not None and self.margin > 0:
            x0, y0, x1, y1 = self.box
            sub = self._detect(np.ascontiguousarray(img[y0:y1, x0:x1]))
            sub = {k: v for k, v in sub.items() if k in ids}
            if len(sub) >= self.last_count:
                off = np.array([x0, y0], dtype=np.float64)
                tags = {k: TagDetection(v.tag_id, v.corners + off, v.centre + off) for k, v in sub.items()}
        if tags is None:  # no window, or it lost a tag: the whole frame (fallback passes included)
            tags = {k: v for k, v in self._detect(img).items() if k in ids}
            self.full_passes += 1
        elif len(tags) < len(ids) and getattr(self.vis, "fallback_passes", False):
            # the window (with its fallback passes) still misses a node tag: the whole frame with the
            # fast pass and cv2.aruco's defaults (a tag that left the window; never below plain
            # cv2.aruco); the CLAHE and upscaled passes stay on the window
            full = {k: v for k, v in self._detect(img, passes=("plain",)).items() if k in ids}
            tags = {**full, **tags}
            self.full_passes += 1
        self.last_count = len(tags)
        if tags:
            c = np.concatenate([t.corners for t in tags.values()])
            h, w = img.shape[:2]
            x0, y0 = np.floor(c.min(0)).astype(int) - self.margin
            x1, y1 = np.ceil(c.max(0)).astype(int) + self.margin
            self.box = (max(int(x0), 0), max(int(y0), 0), min(int(x1), w), min(int(y1), h))
        else:
            self.box = None
        return tags


def perceive_chunk(args: tuple[str, int, int, dict | None, PerceptionConfig]) -> tuple[str, int, PerceptionResult]:
    """Worker: frames [start, stop) of the session's non-dropped rows → PerceptionResult."""
    import cv2  # cv2: its threads pinned to one in the worker

    cv2.setNumThreads(1)
    folder, start, stop, camera, pcfg = args
    sess = read_session(folder)
    cam_cfg = session_camera_config(sess.meta, pcfg.camera)
    vis_cfg = pcfg.vision
    mapping = mapping_for(sess.meta, camera, cam_cfg)
    roi = _RoiDetector(cam_cfg, vis_cfg, pcfg.roi_margin_px) if cam_cfg.marker == "apriltag" else None
    n = sess.n_segments
    m = stop - start
    poses = np.full((m, n + 1, 3), np.nan)
    found = np.zeros((m, n + 1), bool)
    reproj = np.full(m, np.nan)
    sharp = np.full(m, np.nan)
    readable = np.zeros(m, bool)
    for j, (_, img) in enumerate(sess.iter_video(start=start, stop=stop, unreadable="none")):
        if img is None:  # a JPEG that does not decode: this frame only is lost (reason unreadable)
            continue
        tags = roi(img) if roi is not None else None
        p, q = estimate_node_poses(img, mapping, cam_cfg, n, vis_cfg, tags=tags)
        poses[j] = p
        found[j] = q["found"]
        r = q["reproj_px"][q["found"]]
        reproj[j] = float(np.nanmax(r)) if r.size and np.isfinite(r).any() else np.nan
        b = q["blur"][q["found"]]
        sharp[j] = float(np.nanmedian(b)) if b.size and np.isfinite(b).any() else np.nan
        readable[j] = True
    return folder, start, PerceptionResult(poses, found, reproj, sharp, readable)


def _chunks(folder: Path, chunk: int) -> tuple[list[tuple[int, int]], int, int]:
    sess = read_session(folder)
    m = int((~sess.frames["dropped"].to_numpy(bool)).sum())
    return [(a, min(a + chunk, m)) for a in range(0, m, chunk)], m, sess.n_segments


def perceive_many(
    folders: Iterable[str | Path],
    camera: dict[str, Any] | None,
    pcfg: PerceptionConfig,
    workers: int,
    chunk_frames: int,
    progress: bool = True,
) -> dict[str, PerceptionResult]:
    """PerceptionResult per session folder (key: str(folder)), chunks spread over ``workers``.

    ``camera``: the calibrated mapping (camera.json; None: the nominal camera of each session).
    """
    jobs: list[tuple[str, int, int, dict | None, PerceptionConfig]] = []
    sizes: dict[str, tuple[int, int]] = {}
    for f in folders:
        ch, m, n = _chunks(Path(f), chunk_frames)
        sizes[str(f)] = (m, n)
        jobs += [(str(f), a, b, camera, pcfg) for a, b in ch]
    parts: dict[str, dict[int, PerceptionResult]] = {k: {} for k in sizes}
    total = sum(m for m, _ in sizes.values())
    bar = tqdm(total=total, unit="frame", desc="curate", disable=not progress, mininterval=1.0)
    try:
        if workers <= 1 or len(jobs) <= 1:
            for j in jobs:
                key, start, res = perceive_chunk(j)
                parts[key][start] = res
                bar.update(len(res.poses))
        else:
            ctx = mp.get_context("spawn")  # fork after OpenCV has run threads can deadlock
            with ctx.Pool(min(workers, len(jobs))) as pool:
                for key, start, res in pool.imap_unordered(perceive_chunk, jobs):
                    parts[key][start] = res
                    bar.update(len(res.poses))
    finally:
        bar.close()
    return {k: PerceptionResult.concat([parts[k][s] for s in sorted(parts[k])], sizes[k][1] + 1) for k in sizes}


def perceive_session(
    folder: str | Path,
    camera: dict[str, Any] | None,
    pcfg: PerceptionConfig,
    workers: int,
    chunk_frames: int,
    progress: bool = True,
) -> PerceptionResult:
    """PerceptionResult of one session (chunks on ``workers`` processes)."""
    return perceive_many([folder], camera, pcfg, workers, chunk_frames, progress)[str(folder)]
