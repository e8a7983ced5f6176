"""Feature building: transitions/s of build_feature_tables on synthetic curated sessions (target ≥ 200k)."""

from __future__ import annotations

import os
import time

import numpy as np
import pandas as pd

from robot.data.features import build_feature_tables, command_columns, node_pose_columns
from robot.kinematics import Geometry, RackBounds, pcc_forward, sample_feasible
from robot.params import load_checked

TARGET_TRANSITIONS_PER_S = 200_000.0


def _session(geom: Geometry, bounds: RackBounds, steps: int, seed: int) -> tuple[pd.DataFrame, pd.DataFrame]:
    rng = np.random.default_rng(seed)
    n = geom.n_segments
    # a smooth random walk through feasible configurations (no projection: speed of features only)
    anchors = sample_feasible(rng, bounds, steps // 200 + 2)
    x = np.linspace(0, len(anchors) - 1, steps)
    q = np.stack([np.interp(x, np.arange(len(anchors)), anchors[:, j]) for j in range(2 * n)], -1)
    t_cmd = np.arange(steps, dtype=np.int64) * 20_000_000
    st = pd.DataFrame({"step": np.arange(steps), "t_ns": t_cmd})
    for j, c in enumerate(command_columns(n)):
        st[c] = q[:, j]
    st["margin_min_mm"] = bounds.margins(q).min(1)
    st["difficulty"] = np.where(st["margin_min_mm"] < 5, "extreme", "easy").astype(object)
    st["excluded"] = False
    st["exclude_reason"] = ""
    t_f = np.arange(0, t_cmd[-1], 33_333_333, dtype=np.int64)
    k = np.clip(np.searchsorted(t_cmd, t_f, side="right") - 1, 0, steps - 1)
    p = pcc_forward(q[k], geom).reshape(len(t_f), -1)
    po = pd.DataFrame({"frame_index": np.arange(len(t_f)), "t_ns": t_f, "t_capture_ns": t_f})
    for j, c in enumerate(node_pose_columns(n)):
        po[c] = p[:, j]
    po["kept"] = True
    po["reason"] = ""
    return po, st


def run() -> dict:
    p = load_checked()
    cfg, fcfg = p.robot, p.features
    geom, bounds = Geometry.from_config(cfg), RackBounds.from_config(cfg)
    sessions = {f"s{k:02d}": _session(geom, bounds, 25_000, k) for k in range(10)}
    build_feature_tables({k: sessions[k] for k in list(sessions)[:3]}, geom, fcfg)  # warm-up
    t0, c0 = time.perf_counter(), time.process_time()
    tables, _, summary = build_feature_tables(sessions, geom, fcfg)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    total = sum(summary["transitions"].values())
    return {
        "transitions": total,
        "wall_s": wall,
        "transitions_per_s": total / wall,
        "cpu_s": cpu,
        "transitions_per_cpu_s": total / cpu,  # load-independent: the machine is shared
        "load_average_1min": os.getloadavg()[0],
        "target_transitions_per_s": TARGET_TRANSITIONS_PER_S,
        "meets_target": total / wall >= TARGET_TRANSITIONS_PER_S,
        "sessions": len(sessions),
        "columns": int(tables["train"].shape[1]),
    }
