"""Vision on the twin's rendered frames: accuracy and speed per video codec, detection speed.

For each codec the same rendered 1280×720 frames (random feasible PCC shapes, the twin's full
camera effects) are written through a real video file and decoded back, then node poses are
estimated with a mapping calibrated from the decoded frames and compared with the truth:
tag-centre error (px, against the renderer's projection), node position error (mm) and
heading error (deg), detections found, bytes per frame, encode and decode time per frame.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from robot.kinematics import Geometry, RackBounds, pcc_forward, sample_feasible
from robot.params import Params, load_checked
from robot.session import camera_matrix
from robot.session.avi import MjpegAviWriter, scan_avi
from robot.sim.camera import CameraRenderer
from robot.vision import calibrate_from_images, detect_tags, estimate_node_poses

N_FRAMES = 120
CODECS = [("MJPG_q95", "MJPG", 95), ("MJPG_q85", "MJPG", 85), ("MJPG_q80", "MJPG", 80), ("MJPG_q75", "MJPG", 75),
          ("FFV1", "FFV1", None),
          ("mp4v", "mp4v", None), ("raw", None, None)]


def _frames(p: Params) -> tuple[list[np.ndarray], np.ndarray, object]:
    """Rendered frames of random feasible shapes (the twin's camera of ``p``), their poses, the renderer."""
    rc, cc = p.robot, p.camera
    r = CameraRenderer(cc, p.sim.camera, rc.n_segments, 0)
    geom, bounds = Geometry.from_config(rc), RackBounds.from_config(rc)
    poses = pcc_forward(sample_feasible(np.random.default_rng(11), bounds, N_FRAMES), geom)
    return [r.render(q, None, k * 33_333_333) for k, q in enumerate(poses)], poses, r


def _roundtrip(frames: list[np.ndarray], codec: str | None, quality: int | None, folder: Path
               ) -> tuple[list[np.ndarray], float, float, float]:
    """Decoded frames, bytes/frame, encode ms/frame, decode ms/frame."""
    if codec is None:
        return frames, float(frames[0].nbytes), 0.0, 0.0
    h, w = frames[0].shape
    if codec == "MJPG":
        path = folder / "v.avi"
        t0 = time.perf_counter()
        wr = MjpegAviWriter(path, w, h, 30.0, quality or 95)
        for f in frames:
            wr.write(f)
        wr.close()
        enc = time.perf_counter() - t0
        t0 = time.perf_counter()
        scan = scan_avi(path)
        with open(path, "rb") as fh:
            out = []
            for off, size in zip(scan.offsets, scan.sizes):
                fh.seek(int(off))
                out.append(cv2.imdecode(np.frombuffer(fh.read(int(size)), np.uint8), cv2.IMREAD_GRAYSCALE))
        dec = time.perf_counter() - t0
    else:
        path = folder / ("v.mkv" if codec == "FFV1" else "v.mp4")
        t0 = time.perf_counter()
        wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*codec), 30.0, (w, h), False)
        for f in frames:
            wr.write(f)
        wr.release()
        enc = time.perf_counter() - t0
        t0 = time.perf_counter()
        cap = cv2.VideoCapture(str(path))
        out = []
        while True:
            ok, img = cap.read()
            if not ok:
                break
            out.append(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img)
        dec = time.perf_counter() - t0
    n = len(frames)
    return out, path.stat().st_size / n, enc / n * 1e3, dec / n * 1e3


def run() -> dict:
    cv2.setNumThreads(1)
    p = load_checked()
    rc, cc, vc = p.robot, p.camera, p.vision
    frames, poses, renderer = _frames(p)
    K, dist = camera_matrix(cc), np.array(cc.dist)
    out: dict = {"frames": N_FRAMES, "width": cc.width, "height": cc.height, "marker": cc.marker,
                 "corner_refine": vc.corner_refine, "codecs": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for name, codec, q in CODECS:
            dec, size, enc_ms, dec_ms = _roundtrip(frames, codec, q, Path(tmp))
            if len(dec) != len(frames):
                out["codecs"][name] = {"error": f"decoded {len(dec)} of {len(frames)} frames"}
                continue
            m = calibrate_from_images(dec[:12], cc, vc, K, dist)
            pos, head, cen, found, t_est = [], [], [], 0, 0.0
            for img, truth in zip(dec, poses):
                t0 = time.perf_counter()
                est, qual = estimate_node_poses(img, m, cc, rc.n_segments, vc)
                t_est += time.perf_counter() - t0
                f = qual["found"]
                found += int(f.sum())
                pos.append(np.linalg.norm(est[f, :2] - truth[f, :2], axis=1))
                head.append(np.degrees(np.abs(np.angle(np.exp(1j * (est[f, 2] - truth[f, 2]))))))
                det = detect_tags(img, cc.tag_family, vc)
                proj = renderer.project(truth[:, :2])
                for k, tid in enumerate(cc.node_tag_ids):
                    if tid in det:
                        cen.append(np.linalg.norm(m.tag_centre_px(det[tid].corners) - proj[k]))
            e, h, c = np.concatenate(pos), np.concatenate(head), np.array(cen)
            out["codecs"][name] = {
                "bytes_per_frame": round(size),
                "encode_ms_per_frame": round(enc_ms, 2),
                "decode_ms_per_frame": round(dec_ms, 2),
                "nodes_found": found,
                "nodes_total": N_FRAMES * (rc.n_segments + 1),
                "tag_centre_err_px_median": round(float(np.median(c)), 4),
                "tag_centre_err_px_p99": round(float(np.percentile(c, 99)), 4),
                "node_err_mm_median": round(float(np.median(e)), 4),
                "node_err_mm_p99": round(float(np.percentile(e, 99)), 4),
                "heading_err_deg_median": round(float(np.median(h)), 4),
                "heading_err_deg_p99": round(float(np.percentile(h, 99)), 4),
                "calib_reprojection_px": round(m.reprojection_error_px, 4),
                "estimate_node_poses_ms": round(t_est / len(dec) * 1e3, 2),
            }
        # detection speed alone on the raw frames
        t0 = time.perf_counter()
        for img in frames:
            detect_tags(img, cc.tag_family, vc)
        out["detect_tags_ms_per_frame"] = round((time.perf_counter() - t0) / len(frames) * 1e3, 2)
        out["targets"] = {"node_err_mm_median": 1.0, "node_err_mm_p99": 3.0, "heading_err_deg_median": 1.0}
    return out
