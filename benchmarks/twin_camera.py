"""Rendered camera frames per second at the default size (all E9 effects on), one OpenCV thread."""

from __future__ import annotations

import dataclasses
import time

import cv2
import numpy as np

from robot.kinematics import Geometry, pcc_forward
from robot.params import load_checked
from robot.sim.camera import CameraRenderer

TARGET_FPS = 200.0
FRAMES = 200


def _fps(r: CameraRenderer, poses: np.ndarray, obstacle, clock=time.perf_counter) -> float:
    """Frames per second by ``clock`` (wall, or process CPU time: less inflated by a loaded machine)."""
    for k in range(10):
        r.render(poses[k], obstacle, k)
    t0 = clock()
    for k in range(FRAMES):
        r.render(poses[k % len(poses)], obstacle, k * 33_333_333)
    return FRAMES / (clock() - t0)


def run() -> dict:
    p = load_checked()
    robot, camera, sim = p.robot, p.camera, p.sim
    n = robot.n_segments
    rng = np.random.default_rng(0)
    mean = rng.uniform(90, 150, (50, n))
    bend = rng.uniform(-0.4, 0.4, (50, n)) * np.asarray(robot.c_mm)
    q = np.stack([mean + bend / 2, mean - bend / 2], -1).reshape(50, 2 * n)
    poses = pcc_forward(q, Geometry.from_config(robot))
    threads = cv2.getNumThreads()
    out = {"width": camera.width, "height": camera.height, "fps_target": TARGET_FPS}
    t0 = time.perf_counter()
    r = CameraRenderer(camera, sim.camera, n, seed=0)
    out["init_s"] = time.perf_counter() - t0
    try:
        cv2.setNumThreads(1)
        out["fps_one_thread"] = _fps(r, poses, (-250.0, 300.0, 60.0))
        out["fps_per_cpu_s_one_thread"] = _fps(r, poses, (-250.0, 300.0, 60.0), time.process_time)
        blob = CameraRenderer(dataclasses.replace(camera, marker="blob"), sim.camera, n, seed=0)
        out["fps_one_thread_blob"] = _fps(blob, poses, None)
    finally:
        cv2.setNumThreads(threads)
    out["fps_default_threads"] = _fps(r, poses, (-250.0, 300.0, 60.0))
    out["opencv_threads"] = threads
    return out
