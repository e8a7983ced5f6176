"""Node-tag detection on the twin's hardest images: this project's detector vs plain cv2.aruco.

Frames: random feasible PCC shapes rendered by the twin with its camera effects pushed hard
(sensor noise σ 8, blur σ 1.4 px, ±30 % lighting swing with 12-level flicker, tilt and lens
distortion on), 30 mm node tags instead of 40, then a left-to-right light gradient (gain 0.45 → 1)
and MJPEG compression at quality 75, as a session video would hold them. Per node tag: the
fraction of frames in which it is found by (a) ``robot.vision.detect_tags`` with the params'
vision section and the node ids expected (fast pass + fallback passes), (b) ``cv2.aruco`` with
default ``DetectorParameters``. Also: frames where (a) sees fewer tags than (b) (target 0), ms/frame.
"""

from __future__ import annotations

import dataclasses
import time

import cv2
import numpy as np

from robot.data.curation_perception import _RoiDetector
from robot.kinematics import Geometry, RackBounds, pcc_forward, sample_feasible
from robot.params import Params, load_checked
from robot.sim.camera import CameraRenderer
from robot.vision.markers import _default_detector

N_FRAMES = 60
HARD_SIM_CAMERA = {"noise_sigma": 8.0, "blur_sigma_px": 1.4, "brightness_amplitude": 0.3,
                   "brightness_offset_sd": 12.0, "tilt": True, "distortion": True, "noise": True, "blur": True,
                   "brightness": True}
HARD_TAG_MM = 32.0
GRADIENT = (0.45, 1.0)
JPEG_QUALITY = 75


def hard_frames(p: Params, n_frames: int = N_FRAMES, seed: int = 11) -> tuple[list[np.ndarray], list[int]]:
    """(frames, node tag ids): a smooth motion through random feasible shapes, the twin's hardest camera
    (``p``'s camera and twin camera with the hard settings)."""
    rc = p.robot
    cc = dataclasses.replace(p.camera, tag_size_mm=HARD_TAG_MM)
    sc = dataclasses.replace(p.sim.camera, **HARD_SIM_CAMERA)
    r = CameraRenderer(cc, sc, rc.n_segments, seed)
    geom, bounds = Geometry.from_config(rc), RackBounds.from_config(rc)
    keys = sample_feasible(np.random.default_rng(seed), bounds, max(2, n_frames // 15 + 2))
    s = np.linspace(0, len(keys) - 1, n_frames)
    j = np.minimum(s.astype(int), len(keys) - 2)
    q = keys[j] + (s - j)[:, None] * (keys[j + 1] - keys[j])
    poses = pcc_forward(q, geom)
    ramp = np.linspace(*GRADIENT, cc.width)[None, :]
    out = []
    for k, pk in enumerate(poses):
        img = r.render(pk, None, int(k * 0.7e9))  # spread over the lighting cycle
        img = np.clip(img.astype(np.float64) * ramp, 0, 255).astype(np.uint8)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        out.append(cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE))
    return out, list(cc.node_tag_ids)


def compare(p: Params, frames: list[np.ndarray], ids: list[int]) -> dict:
    """Per-node detection rates of curation's detector (``p``'s camera, vision and curate sections) vs
    plain cv2.aruco, frames where ours sees fewer."""
    cam = dataclasses.replace(p.camera, node_tag_ids=list(ids))
    vis = p.vision
    roi = _RoiDetector(cam, vis, int(p.curate.roi_margin_px))  # curation's own path
    plain = _default_detector(cam.tag_family)
    ours_hits = np.zeros((len(frames), len(ids)), bool)
    plain_hits = np.zeros_like(ours_hits)
    t_ours = t_plain = 0.0
    for f, img in enumerate(frames):
        t0 = time.perf_counter()
        got = roi(img)
        t1 = time.perf_counter()
        _, pid, _ = plain.detectMarkers(img)
        t2 = time.perf_counter()
        t_ours += t1 - t0
        t_plain += t2 - t1
        pset = set(np.asarray(pid).reshape(-1).tolist()) if pid is not None else set()
        ours_hits[f] = [i in got for i in ids]
        plain_hits[f] = [i in pset for i in ids]
    return {
        "frames": len(frames),
        "per_node_rate_ours": ours_hits.mean(0).round(3).tolist(),
        "per_node_rate_plain_cv2_aruco": plain_hits.mean(0).round(3).tolist(),
        "node_rate_ours": float(ours_hits.mean()),
        "node_rate_plain_cv2_aruco": float(plain_hits.mean()),
        "frames_ours_sees_fewer": int((ours_hits.sum(1) < plain_hits.sum(1)).sum()),
        "tags_plain_sees_ours_misses": int((plain_hits & ~ours_hits).sum()),
        "ms_per_frame_ours": 1e3 * t_ours / len(frames),
        "ms_per_frame_plain": 1e3 * t_plain / len(frames),
    }


def run() -> dict:
    p = load_checked()
    frames, ids = hard_frames(p)
    fig = compare(p, frames, ids)
    fig["settings"] = {"sim_camera": HARD_SIM_CAMERA, "tag_size_mm": HARD_TAG_MM, "gradient": list(GRADIENT),
                       "jpeg_quality": JPEG_QUALITY}
    fig["targets"] = {"frames_ours_sees_fewer": 0, "node_rate_ours": ">= node_rate_plain_cv2_aruco"}
    return fig
