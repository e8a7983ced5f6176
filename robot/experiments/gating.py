"""Gating analysis (paper §IV-B): start q = 10, the 400-step waypoint trajectory, β per segment.

The target shape moves along the waypoints of ``evaluate.gating`` (extend leftward ~T120,
retroflex past the base's y ~T240, unfurl ~T400); the controller tracks it and the gate
β^(i) = (β_x, β_y, β_θ) of every segment is recorded at every step. Summaries per segment:
mean / std / min / max of β_x and β_y over the run and per phase between snapshots, plus
the robot's shape (truth and vision) at the snapshot steps.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from robot.bench.base import Bench
from robot.control.controller import ShapeController
from robot.experiments.config import EvaluateConfig
from robot.experiments.metrics import node_error
from robot.experiments.runner import Episode, Progress, run_episode
from robot.experiments.targets import ShapeFn


@dataclasses.dataclass
class GatingResult:
    episode: Episode
    summary: dict[str, Any]


def gating_targets(q_traj: np.ndarray, shape_fn: ShapeFn) -> np.ndarray:
    """Target node positions per step from the configuration trajectory (T+1, 2N) → (T+1, N, 2)."""
    return np.stack([np.asarray(shape_fn(q))[1:, :2] for q in q_traj])


def beta_summary(beta: np.ndarray, snapshots: list[int]) -> dict[str, Any]:
    """β (T+1, N, 3) → per segment {beta_x, beta_y: {mean, std, min, max}, phases: [...]}."""
    n = beta.shape[1]
    out: dict[str, Any] = {}
    edges = sorted({0, *[s for s in snapshots if 0 <= s < beta.shape[0]], beta.shape[0] - 1})

    def stats(v: np.ndarray) -> dict[str, float]:
        v = v[np.isfinite(v)]
        if v.size == 0:
            return {"mean": float("nan"), "std": float("nan"), "min": float("nan"), "max": float("nan"), "n": 0}
        return {"mean": float(v.mean()), "std": float(v.std()), "min": float(v.min()), "max": float(v.max()),
                "n": int(v.size)}

    for i in range(n):
        seg: dict[str, Any] = {"beta_x": stats(beta[:, i, 0]), "beta_y": stats(beta[:, i, 1]),
                               "beta_th": stats(beta[:, i, 2])}
        seg["phases"] = [
            {"from": a, "to": b, "beta_x_mean": stats(beta[a : b + 1, i, 0])["mean"],
             "beta_y_mean": stats(beta[a : b + 1, i, 1])["mean"]}
            for a, b in zip(edges[:-1], edges[1:], strict=False)
        ]
        out[f"segment_{i + 1}"] = seg
    return out


def run_gating(
    bench: Bench, controller: ShapeController, q_traj: np.ndarray, targets: np.ndarray, cfg: EvaluateConfig,
    observer: Any, progress: Progress | None = None,
) -> GatingResult:
    """Track the moving target shape ``targets`` (T+1, N, 2); ``q_traj`` is logged for reference."""
    gc = cfg.gating
    q0 = np.full(2 * controller.n, gc.start_q_mm)
    steps = targets.shape[0] - 1
    ep = run_episode(bench, controller, lambda k, st: targets[min(k, steps)], steps, q0, observer,
                     settle_steps=cfg.settle_steps, meta={"task": "gating", "seed": gc.seed},
                     progress=progress)
    e_true = node_error(ep.truth[:, 1:, :2], ep.target)
    e_vis = node_error(ep.vision[:, 1:, :2], ep.target)
    ep.extra["e_truth_mm"] = e_true
    ep.extra["e_vision_mm"] = e_vis
    snaps = {}
    for s in gc.snapshots:
        k = min(max(int(s), 0), steps)
        snaps[str(s)] = {"truth": ep.truth[k, :, :2].tolist(), "vision": ep.vision[k, :, :2].tolist(),
                         "target": ep.target[k].tolist(), "q_cmd": ep.q_cmd[k].tolist(),
                         "q_target": q_traj[min(k, q_traj.shape[0] - 1)].tolist()}
    tip_true = np.linalg.norm(ep.truth[:, -1, :2] - ep.target[:, -1], axis=1)
    summary = {
        "controller": controller.name,
        "steps": steps,
        "beta": beta_summary(ep.beta, gc.snapshots) if np.isfinite(ep.beta).any() else None,
        "e_mean_truth_mm": float(np.nanmean(e_true)) if np.isfinite(e_true).any() else float("nan"),
        "e_mean_vision_mm": float(np.nanmean(e_vis)) if np.isfinite(e_vis).any() else float("nan"),
        "tip_error_mean_mm": float(np.nanmean(tip_true)) if np.isfinite(tip_true).any() else float("nan"),
        "snapshots": snaps,
        "min_tip_y_target_mm": float(np.min(targets[:, -1, 1])),
    }
    return GatingResult(ep, summary)
