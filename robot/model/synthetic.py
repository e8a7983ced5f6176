"""Synthetic feature tables (the :mod:`robot.data.schema` columns) for tests and benchmarks.

A toy plant richer than PCC: each segment's bend is pushed by the proximal bend
(Δθ_i = k · θ_{i−1}|θ_{i−1}|, the bend-dependent coupling that gives a learned model
headroom, SPEC §4) and its arc shortens with bend. X_loc comes from the plant, J_phy from
PCC at q_t, exactly as the features stage writes them from vision and commands. Not the
digital twin: only for exercising the model, the loss and the training loop.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from robot.data import schema
from robot.kinematics.pcc import (
    Geometry,
    arc_terms,
    compose_local_poses,
    local_jacobians,
    segment_bend_length,
)


def default_geometry(n_segments: int) -> Geometry:
    """Widths spread like the published robot's (92 → 156 mm), 8 mm length offset."""
    return Geometry(np.linspace(92.0, 156.0, n_segments), 8.0)


def plant_local_poses(q: np.ndarray, geom: Geometry, coupling: float = 0.6, shorten: float = 0.05) -> np.ndarray:
    """The toy plant: q (..., 2N) → X_loc (..., N, 3). ``coupling=shorten=0`` is PCC exactly."""
    theta, length = segment_bend_length(q, geom)
    prox = np.concatenate([np.zeros_like(theta[..., :1]), theta[..., :-1]], -1)
    theta = theta + coupling * prox * np.abs(prox)
    length = length * (1.0 - shorten * theta * theta)
    a, b, _, _ = arc_terms(theta)
    return np.stack([length * a, length * b, theta], -1)


def synthetic_features(
    n_samples: int,
    n_segments: int = 5,
    seed: int = 0,
    coupling: float = 0.6,
    shorten: float = 0.05,
    split: str = "train",
) -> pd.DataFrame:
    """A feature table of ``n_samples`` independent transitions t → t+1 (schema columns)."""
    rng = np.random.default_rng(seed)
    geom = default_geometry(n_segments)
    n = n_segments
    q_r = rng.uniform(20.0, 150.0, (n_samples, n))
    q_l = np.clip(q_r + rng.uniform(-0.6, 0.6, (n_samples, n)) * geom.c_mm, 10.0, 160.0)
    q = np.stack([q_l, q_r], -1).reshape(n_samples, 2 * n)
    dq_cmd = rng.uniform(-1.5, 1.5, q.shape)
    dq_hist = rng.uniform(-1.5, 1.5, q.shape)
    x_t = plant_local_poses(q, geom, coupling, shorten)
    x_t1 = plant_local_poses(q + dq_cmd, geom, coupling, shorten)
    jac = local_jacobians(q, geom)  # (M, N, 3, 2) PCC at q_t
    s = schema.build_segment_inputs(q, dq_hist, x_t, dq_cmd, jac)  # (M, N, 15)
    g_t, g_t1 = compose_local_poses(x_t), compose_local_poses(x_t1)

    cols: dict[str, np.ndarray] = {}
    for name, v in zip(schema.input_columns(n), s.reshape(n_samples, -1).T):
        cols[name] = v
    for name, v in zip(schema.local_target_columns(n), (x_t1 - x_t).reshape(n_samples, -1).T):
        cols[name] = v
    for name, v in zip(schema.global_columns(n, False), g_t.reshape(n_samples, -1).T):
        cols[name] = v
    for name, v in zip(schema.global_columns(n, True), g_t1.reshape(n_samples, -1).T):
        cols[name] = v
    bend = np.abs(segment_bend_length(q, geom)[0]).max(-1)
    df = pd.DataFrame(cols)
    df["session"] = f"synthetic-{seed}"
    df["step"] = np.arange(n_samples, dtype=np.int64)
    df["t_ns"] = np.arange(n_samples, dtype=np.int64) * 20_000_000
    df["split"] = split
    df["difficulty"] = np.where(bend < 0.25, "easy", np.where(bend < 0.45, "medium", "extreme"))
    df["margin_min_mm"] = np.minimum(q - 10.0, 160.0 - q).min(-1)
    df["boundary"] = df["margin_min_mm"] < 5.0
    df["weight"] = 1.0
    return df
