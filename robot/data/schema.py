"""Column names of the feature tables (one row per transition t → t+1), shared by the
features stage, training and one-step evaluation. Segments are 1-based, nodes 0-based.

Per segment i (SPEC §2 order, 15 inputs):
    q_L_i, q_R_i                 q_t^(i)           measured-from-command rack positions at t (mm)
    dqh_L_i, dqh_R_i             Δq_hist^(i)       q_t − q_{t−1} (mm)
    xloc_x_i, xloc_y_i, xloc_th_i X_loc^(i) at t  from vision (mm, mm, rad)
    dqc_L_i, dqc_R_i             Δq_cmd^(i)        q_{t+1} − q_t commanded (mm)
    jphy_i_0 .. jphy_i_5         vec J_phy^(i)     row-major 3×2 at q_t
Targets:
    dxloc_x_i, dxloc_y_i, dxloc_th_i   ΔX_GT local = X_loc(t+1) − X_loc(t)
    xg_x_k, xg_y_k, xg_th_k            X_GT global at t, nodes k = 0..N
    xg1_x_k, xg1_y_k, xg1_th_k         X_GT global at t+1, nodes k = 0..N
Bookkeeping: session, step, t_ns, split, difficulty ("easy"/"medium"/"extreme"),
margin_min_mm (smallest rack margin at t), boundary (bool), weight (balancing weight).
"""

from __future__ import annotations

import numpy as np

INPUT_WIDTH = 15  # per-segment input size (SPEC §2)
META_COLUMNS = ["session", "step", "t_ns", "split", "difficulty", "margin_min_mm", "boundary", "weight"]


def segment_input_columns(i: int) -> list[str]:
    """The 15 input columns of segment i (1-based), in network order."""
    return (
        [f"q_L_{i}", f"q_R_{i}", f"dqh_L_{i}", f"dqh_R_{i}"]
        + [f"xloc_x_{i}", f"xloc_y_{i}", f"xloc_th_{i}"]
        + [f"dqc_L_{i}", f"dqc_R_{i}"]
        + [f"jphy_{i}_{k}" for k in range(6)]
    )


def input_columns(n_segments: int) -> list[str]:
    """All inputs, segment-major: reshape to (B, N, 15)."""
    return [c for i in range(1, n_segments + 1) for c in segment_input_columns(i)]


def local_target_columns(n_segments: int) -> list[str]:
    """ΔX_GT local, segment-major: reshape to (B, N, 3)."""
    return [f"dxloc_{a}_{i}" for i in range(1, n_segments + 1) for a in ("x", "y", "th")]


def global_columns(n_segments: int, next_step: bool) -> list[str]:
    """Global node poses at t (or t+1), node-major: reshape to (B, N+1, 3)."""
    p = "xg1" if next_step else "xg"
    return [f"{p}_{a}_{k}" for k in range(n_segments + 1) for a in ("x", "y", "th")]


def n_segments_of(columns: list[str]) -> int:
    """N from a feature table's columns (the model takes N from the data)."""
    n = 0
    while f"q_L_{n + 1}" in columns:
        n += 1
    if n == 0:
        raise ValueError("no q_L_1 column: not a feature table")
    return n


def build_segment_inputs(q_t, dq_hist, x_loc, dq_cmd, jphy):  # noqa: ANN001, ANN201 (numpy or torch)
    """Stack the per-segment network input in SPEC §2 order — the one builder used by the
    features stage (offline) and the controller (online), numpy or torch alike.

    q_t, dq_hist, dq_cmd: (B, 2N); x_loc: (B, N, 3); jphy: (B, N, 3, 2) → (B, N, 15).
    """
    b, n = x_loc.shape[0], x_loc.shape[1]
    parts = [
        q_t.reshape(b, n, 2),
        dq_hist.reshape(b, n, 2),
        x_loc,
        dq_cmd.reshape(b, n, 2),
        jphy.reshape(b, n, 6),
    ]
    if hasattr(x_loc, "detach"):  # torch
        import torch  # torch: only for torch inputs (the features stage runs without it)

        return torch.cat(parts, -1)
    return np.concatenate(parts, -1)
