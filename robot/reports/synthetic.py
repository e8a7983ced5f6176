"""Synthetic pipeline outputs for the report's tests and docs demos (never used by the stage).

:func:`write_synthetic` lays out, under a root folder, every input the report reads, in the
formats the producing stages promise, with a switch that makes the twin reproduce the
paper's claims or fail them. Trajectories come from PCC so shapes are plausible.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from robot.kinematics.pcc import Geometry, pcc_forward

CONTROLLERS = ("PHY", "PURE_NN", "HYBRID")
LEVELS = ("easy", "medium", "extreme")


def _geometry(n: int) -> Geometry:
    return Geometry(np.linspace(92.0, 156.0, n), 8.0)


def _cell(mean: float, rel: float = 0.15, n: int = 12) -> dict[str, float]:
    return {"mean": float(mean), "std": float(abs(mean) * rel), "n": n}


def tracking_metrics(reproduce: bool) -> dict[str, Any]:
    """tracking.json where HYBRID wins (``reproduce``) or loses to both baselines."""
    base = {"easy": (2.0, 1.2, 0.8), "medium": (7.5, 6.3, 5.8), "extreme": (26.0, 7.1, 6.0)}
    t95 = {"easy": (23, 47, 45), "medium": (106, 127, 98), "extreme": (311, 230, 180)}
    chat = {"easy": (0.09, 0.18, 0.15), "medium": (0.06, 0.64, 0.62), "extreme": (0.02, 0.56, 0.55)}
    cost = {"easy": (409, 378, 372), "medium": (2078, 1749, 1559), "extreme": (3285, 3831, 3604)}
    out: dict[str, Any] = {}
    paired: dict[str, Any] = {}
    for lv in LEVELS:
        out[lv] = {}
        e, t, ch, co = list(base[lv]), list(t95[lv]), list(chat[lv]), list(cost[lv])
        if not reproduce:  # HYBRID worst everywhere, PHY not smoothest, PHY not degrading
            e[0], ch[0] = 3.0, 1.0
            e[2], t[2], co[2] = max(e) * 1.3, max(t) * 1.2, max(co) * 1.1
        for j, c in enumerate(CONTROLLERS):
            out[lv][c] = {"e_mean_mm": _cell(e[j]), "t95_steps": _cell(t[j], 0.1), "chatter_mm": _cell(ch[j]),
                          "cost_mm": _cell(co[j], 0.05), "e_median_mm": _cell(e[j] * 0.9), "t_1mm_steps":
                          _cell(t[j] * 1.5), "failed": {"mean": 0.0 if c == "HYBRID" else 1.0, "std": 0.0, "n": 12}}
        paired[lv] = {}
        for j, b in ((0, "PHY"), (1, "PURE_NN")):
            paired[lv][f"HYBRID_vs_{b}"] = {
                m: {"test": "wilcoxon", "n": 12, "mean_diff": float(v[2] - v[j]),
                    "p_value": 0.001 if reproduce else 0.4}
                for m, v in (("e_mean_mm", e), ("t95_steps", t), ("chatter_mm", ch), ("cost_mm", co))
            }
    out["paired"] = paired
    return out


def _run_rows(q_path: np.ndarray, targets_nodes: np.ndarray, geom: Geometry, meta: dict[str, Any],
              rng: np.random.Generator, beta: np.ndarray | None = None) -> pd.DataFrame:
    nodes = pcc_forward(q_path, geom)  # (T, N+1, 3)
    nodes[..., :2] += rng.normal(0, 0.3, nodes[..., :2].shape)
    n = geom.n_segments
    tgt = targets_nodes[..., 1:, :2]  # (T, N, 2)
    d = np.linalg.norm(nodes[:, 1:, :2] - tgt, axis=-1)
    df = pd.DataFrame({"step": np.arange(len(q_path)), "e_mm": d.mean(1), "tip_error_mm": d[:, -1]})
    for k in range(n + 1):
        df[f"x_{k}"], df[f"y_{k}"], df[f"th_{k}"] = nodes[:, k, 0], nodes[:, k, 1], nodes[:, k, 2]
    for k in range(1, n + 1):
        df[f"tx_{k}"], df[f"ty_{k}"] = tgt[:, k - 1, 0], tgt[:, k - 1, 1]
    for i in range(1, n + 1):
        df[f"q_{i}L"], df[f"q_{i}R"] = q_path[:, 2 * i - 2], q_path[:, 2 * i - 1]
        bx = np.full(len(q_path), np.nan) if beta is None else beta[0, i - 1]
        by = np.full(len(q_path), np.nan) if beta is None else beta[1, i - 1]
        df[f"beta_x_{i}"], df[f"beta_y_{i}"] = bx, by
    for k, v in meta.items():
        df[k] = v
    return df


def write_trajectories(root: Path, n_segments: int = 5, steps: int = 420, seed: int = 0,
                       n_targets: int = 2, reproduce: bool = True) -> None:
    """Canonical Parquet trajectories under root/data/eval/{tracking,gating,obstacle}/."""
    rng = np.random.default_rng(seed)
    geom = _geometry(n_segments)
    n = n_segments
    ev = root / "data" / "eval"
    amp = {"easy": 15.0, "medium": 40.0, "extreme": 65.0}
    rate = {"PHY": 0.03, "PURE_NN": 0.02, "HYBRID": 0.025}
    bias = {"PHY": {"easy": 0.1, "medium": 0.3, "extreme": 0.6}, "PURE_NN": {"easy": 0.05, "medium": 0.1,
            "extreme": 0.15}, "HYBRID": {"easy": 0.03, "medium": 0.08, "extreme": 0.1}}
    t = np.arange(steps)[:, None]
    per_mode: dict[str, list[pd.DataFrame]] = {}
    for lv in LEVELS:
        frames = {c: [] for c in CONTROLLERS}
        for tid in range(n_targets):
            q_t = 70 + rng.uniform(-1, 1, 2 * n) * amp[lv]
            q_t = np.clip(q_t, 10, 160)
            tgt_nodes = np.broadcast_to(pcc_forward(q_t, geom), (steps, n + 1, 3))
            for c in CONTROLLERS:
                b = bias[c][lv] if reproduce else bias["PHY"][lv]
                q0 = np.full(2 * n, 70.0)
                q_end = q_t + b * rng.normal(0, 5, 2 * n)
                path = q_end + (q0 - q_end) * np.exp(-rate[c] * t) + rng.normal(0, 0.05 + 0.1 * (c != "PHY"),
                                                                                  (steps, 2 * n))
                frames[c].append(_run_rows(path, tgt_nodes, geom, {"experiment": "tracking", "level": lv,
                                                                   "target": tid, "seed": 0}, rng))
        for c, fr in frames.items():
            per_mode.setdefault(c, []).extend(fr)
    for c, fr in per_mode.items():  # the evaluation's layout: data/eval/<mode>/<task>/episodes.parquet
        p = ev / c.lower() / "tracking" / "episodes.parquet"
        p.parent.mkdir(parents=True, exist_ok=True)
        pd.concat(fr).to_parquet(p, index=False)
    # gating: q = 10 start, lean left (~120), retroflex (~240), unfurl (~400)
    T = 401
    s = np.arange(T)
    q = np.full((T, 2 * n), 10.0)
    phase1 = np.clip(s / 120, 0, 1)[:, None]
    phase2 = np.clip((s - 120) / 120, 0, 1)[:, None]
    phase3 = np.clip((s - 240) / 160, 0, 1)[:, None]
    left = np.tile([40.0, 70.0], n)
    curl = np.tile([150.0, 40.0], n)
    unfurl = np.tile([110.0, 80.0], n)
    q = q + phase1 * (left - 10) + phase2 * (curl - left) + phase3 * (unfurl - curl)
    tgt_nodes = pcc_forward(q, geom)
    beta = np.empty((2, n, T))
    smooth = 1 / (1 + np.exp(-(s - 200) / 25))
    for i in range(n):
        if reproduce:  # base: β_y ≈ 1, β_x ≈ 0.5; distal low; all rise once the shape is smooth
            bx0, by0, rise = (0.5, 0.95, 0.25) if i == 0 else (0.25, 0.25, 0.25)
        else:  # base distrusts the prior, distal trusts it, and β falls in smooth shapes
            bx0, by0, rise = (0.3, 0.3, 0.0) if i == 0 else (0.9, 0.9, -0.3)
        beta[0, i] = np.clip(bx0 + rise * smooth + rng.normal(0, 0.03, T), 0, 1)
        beta[1, i] = np.clip(by0 + (rise * smooth if i > 0 else 0.0) + rng.normal(0, 0.03, T), 0, 1)
    g = _run_rows(q + rng.normal(0, 0.2, q.shape), tgt_nodes, geom,
                  {"experiment": "gating", "level": "", "target": 0, "seed": 0}, rng, beta)
    (ev / "hybrid" / "gating").mkdir(parents=True, exist_ok=True)
    g.to_parquet(ev / "hybrid" / "gating" / "episodes.parquet", index=False)
    # obstacle: q = 100 straight, obstacle from the left and back
    T = 300
    s = np.arange(T)
    push = np.sin(np.pi * s / T) ** 2
    q = np.full((T, 2 * n), 100.0)
    for i in range(n):
        sign = 1 if i % 2 == 0 else -1
        q[:, 2 * i] += sign * 25 * push
        q[:, 2 * i + 1] -= sign * 25 * push
    tgt_nodes = pcc_forward(q, geom)
    ob = _run_rows(q + rng.normal(0, 0.3, q.shape), tgt_nodes, geom,
                   {"experiment": "obstacle", "level": "", "target": 0, "seed": 0}, rng)
    tip0 = pcc_forward(np.full(2 * n, 100.0), geom)[-1, :2]
    ob["tip_error_mm"] = np.abs(30 * push * np.sin(s / 9)) + rng.uniform(0, 2, T) * (1 - s / T)
    ob["obs_x"], ob["obs_y"], ob["obs_r"] = -250 + 180 * push, tip0[1] * 0.5, 40.0
    (ev / "hybrid" / "obstacle").mkdir(parents=True, exist_ok=True)
    ob.to_parquet(ev / "hybrid" / "obstacle" / "episodes.parquet", index=False)


def write_synthetic(root: Path, reproduce: bool = True, n_segments: int = 5, trajectories: bool = True,
                    optional: bool = True) -> Path:
    """Every report input under ``root``; ``optional=False`` leaves out everything but the required ones."""
    root = Path(root)
    m = root / "reports" / "metrics"
    m.mkdir(parents=True, exist_ok=True)

    def dump(p: Path, obj: Any) -> None:
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(obj, indent=1))

    dump(m / "tracking.json", tracking_metrics(reproduce))
    if not optional:
        return root
    dump(m / "obstacle.json", {"tip_error_peak_mm": 31.0 if reproduce else 80.0,
                               "tip_error_mean_mm": 8.2 if reproduce else 25.0,
                               "tip_error_final_mm": 1.4 if reproduce else 30.0,
                               "min_clearance_mm": 6.0 if reproduce else -3.0, "collisions": 0 if reproduce else 4})
    dump(m / "gating.json", {"steps": 401, "beta_mean": {"x": [0.5] * n_segments, "y": [0.9] * n_segments}})
    hr = {lv: {"phy": {"e_mean_mm": e, "e_median_mm": e * 0.8, "t_1mm_steps": 200, "failed": 1},
               "oracle": {"e_mean_mm": o, "e_median_mm": o * 0.8, "t_1mm_steps": 120, "failed": 0},
               "negative_eig_fraction": f}
          for lv, e, o, f in (("easy", 0.4, 0.35, 0.0), ("medium", 2.5, 0.6, 0.05), ("extreme", 9.0, 0.8, 0.3))}
    dump(m / "twin_fidelity.json", {"easy": {"node_error_mean_mm": 1.2, "node_error_p95_mm": 2.5,
                                             "jacobian_cosine_mean": 0.98},
                                    "medium": {"node_error_mean_mm": 6.0, "node_error_p95_mm": 12.0,
                                               "jacobian_cosine_mean": 0.85},
                                    "extreme": {"node_error_mean_mm": 21.0, "node_error_p95_mm": 40.0,
                                                "jacobian_cosine_mean": 0.62}, "headroom": hr})
    dump(m / "curation.json", {"node_error_median_mm": 0.4, "node_error_p99_mm": 2.1,
                               "heading_error_median_deg": 0.6, "frames_kept_fraction_clean": 0.97,
                               "latency_error_frames": 0.2, "bounds_rms_mm": 1.1,
                               "transitions": {"train": 40000, "val": 5000, "test": 5000}})
    dump(m / "curation_funnel.json", {"sessions": {
        f"sim-{k:03d}": {"total": 10000, "kept": 9000 - 300 * k, "dropped": {
            "dropped_frame": 200, "tag_missing": 300 + 100 * k, "occluded": 250 + 200 * k, "jam": 150,
            "snap": 20, "outlier": 80}, "latency_ms": 71.0, "warnings": []} for k in range(3)},
        "totals": {"frames": 30000}, "wall_s": 12.0})
    modes = ["PHY", "PURE_NN", "HYBRID", "NO_GRU", "RESIDUAL"]
    dump(m / "one_step.json", {md: {lv: v * (1 + 0.5 * j) for lv, v in (("easy", 0.3), ("medium", 0.9),
                                                                        ("extreme", 2.0))}
                               for j, md in enumerate(modes)})
    ep = np.arange(0, 31)
    for j, md in enumerate(["phy", "pure_nn", "hybrid", "no_gru"]):
        dump(m / "train" / f"{md}.json", {"val_node_err_mm": float(0.5 + 0.1 * j), "epochs": 30, "best_epoch": 28})
        p = root / "reports" / "plots" / "train" / f"{md}.csv"
        p.parent.mkdir(parents=True, exist_ok=True)
        if md == "phy":  # nothing to train: one evaluation row
            pd.DataFrame({"epoch": [0], "val_total": [2.0], "val_node_err_mm": [1.5]}).to_csv(p, index=False)
            continue
        e1 = np.maximum(ep, 1)
        df = pd.DataFrame({"epoch": ep, "lr": 0.002, "train_total": 1.0 / e1 + 0.05 * j,
                           "train_local": 0.4 / e1, "train_global": 0.6 / e1, "val_total": 1.1 / e1 + 0.07 * j,
                           "val_local": 0.45 / e1, "val_global": 0.65 / e1, "val_node_err_mm": 3.0 / e1 + 0.2 * j,
                           "val_beta_x": 0.6, "val_beta_x_1": 0.7, "epoch_s": 3.0, "samples_per_s": 3400.0})
        df.loc[0, ["train_total", "train_local", "train_global"]] = np.nan
        df.to_csv(p, index=False)
    if trajectories:
        write_trajectories(root, n_segments=n_segments, reproduce=reproduce)
    return root
