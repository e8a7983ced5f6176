"""Curation end to end: frames/s of curate_session on a recorded twin session (target ≥ 150 on 2 cores).

Records one babbling session on the twin (not timed), fits the camera mapping from it (not timed),
then times ``curate_session`` — decode, detection, poses, gates, latency, jams, labels, outputs —
with ``curate.workers`` processes (default: all cores).
"""

from __future__ import annotations

import os
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from robot.data.babbling import generate_schedule
from robot.data.collect import make_sim_bench, record_session
from robot.data.curation import Calibration, curate_session, n_workers
from robot.kinematics import RackBounds
from robot.params import load_checked
from robot.session import session_meta
from robot.vision import calibrate_camera

TARGET_FRAMES_PER_S = 150.0
STEPS = 7500  # one default session: 150 s of robot time, ≈ 4500 frames


def _cpu() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def run() -> dict:
    p = load_checked()
    robot, camera = p.robot, p.camera
    cfg = p.curate
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "sim-bench"
        bounds = RackBounds.from_config(robot)
        sched = generate_schedule(p.collect.babbling, bounds, robot.rate_limit_mm, STEPS,
                                  np.full(2 * robot.n_segments, 70.0), np.random.default_rng(0))
        bench = make_sim_bench(p, 0, 0, False, 50.0)
        meta = session_meta(robot, camera, "sim", 50.0, {"name": "babbling"}, sim=bench.session_metadata()["sim"],
                            session_id=folder.name)
        t0 = time.perf_counter()
        rec = record_session(bench, folder, sched.q, meta, p.session)
        record_s = time.perf_counter() - t0
        cal = Calibration(camera=calibrate_camera([folder], camera, p.vision).to_dict())
        t0, c0 = time.perf_counter(), _cpu()
        s = curate_session(folder, Path(tmp) / "out", cfg, cal, camera=p.camera, vision=p.vision,
                           difficulty=p.difficulty, progress=False)
        wall, cpu = time.perf_counter() - t0, _cpu() - c0
    frames = s["frames"]
    return {
        "frames": frames,
        "wall_s": wall,
        "frames_per_s": frames / wall,
        "cpu_s": cpu,  # this process + its workers: the machine is shared, wall time depends on load
        "frames_per_s_if_cores_free": frames / cpu * n_workers(cfg.workers),
        "target_frames_per_s": TARGET_FRAMES_PER_S,
        "meets_target": frames / wall >= TARGET_FRAMES_PER_S,
        "workers": n_workers(cfg.workers),
        "cores": os.cpu_count(),
        "record_s": record_s,
        "record_frames_per_s": rec["counts"]["frames"] / record_s,
        "frames_kept": s["frames_kept"],
        "latency_ms": s["latency_ms"],
        "load_average_1min": os.getloadavg()[0],
    }
