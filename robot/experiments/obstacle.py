"""Obstacle avoidance (paper §IV-C): start q = 100 (straight), a moving tagged circular obstacle.

The obstacle intrudes from the left toward the straight robot, holds, and recedes
(``evaluate.obstacle``: x(t) piecewise linear between ``x_start_mm`` and ``x_peak_mm`` over
``t_in`` and ``t_out``, at height ``y_mm``). The bench shows it to the camera
(``bench.set_obstacle``); the planner (:mod:`robot.control.planner`) sees only the vision
estimate of its centre and re-plans target shapes with the tip fixed at its start
position; the controller tracks them. Metrics from the bench's truth: peak / mean / final
tip error, minimum clearance of the robot envelope to the obstacle, collision steps.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from robot.bench.base import Bench
from robot.control.config import PlannerConfig
from robot.control.controller import ShapeController
from robot.control.planner import ObstaclePlanner
from robot.experiments.config import EvaluateConfig, ObstacleConfig
from robot.experiments.metrics import clearance, obstacle_metrics
from robot.experiments.runner import Episode, EpisodeState, Progress, run_episode


@dataclasses.dataclass
class ObstacleResult:
    episode: Episode
    metrics: dict[str, Any]


def obstacle_x(k: int, oc: ObstacleConfig) -> float:
    """Obstacle centre x at step k (in, hold, out)."""
    a0, a1 = oc.t_in
    b0, b1 = oc.t_out
    span = oc.x_peak_mm - oc.x_start_mm
    if k <= a0 or k >= b1:
        return oc.x_start_mm
    if k < a1:
        return oc.x_start_mm + span * (k - a0) / max(a1 - a0, 1)
    if k <= b0:
        return oc.x_peak_mm
    return oc.x_peak_mm - span * (k - b0) / max(b1 - b0, 1)


def run_obstacle(
    bench: Bench, controller: ShapeController, planner_cfg: PlannerConfig, cfg: EvaluateConfig, observer: Any,
    progress: Progress | None = None,
) -> ObstacleResult:
    """One avoidance episode; returns the episode (with obstacle, clearance and tip-error series) and metrics."""
    oc = cfg.obstacle
    n = controller.n
    q0 = np.full(2 * n, oc.start_q_mm)
    planner = ObstaclePlanner(controller.robot_cfg, planner_cfg, q0, oc.radius_mm)
    half = 0.5 * np.asarray(controller.robot_cfg.c_mm, dtype=np.float64)
    if hasattr(observer, "want_obstacle"):
        observer.want_obstacle = True

    def on_step(k: int, b: Bench) -> dict[str, float]:
        x = obstacle_x(k, oc)
        if hasattr(b, "set_obstacle"):
            b.set_obstacle(x, oc.y_mm, oc.radius_mm)
        if hasattr(observer, "obstacle_xy"):
            observer.obstacle_xy = (x, oc.y_mm)
        return {"obs_x_mm": x, "obs_y_mm": oc.y_mm, "obs_r_mm": oc.radius_mm}

    def target_fn(k: int, st: EpisodeState) -> np.ndarray:
        return planner.plan(st.obstacle_xy)

    saved = controller.node_gain.copy()
    controller.node_gain[-1] *= oc.tip_weight
    try:
        ep = run_episode(bench, controller, target_fn, oc.steps, q0, observer, settle_steps=cfg.settle_steps,
                         meta={"task": "obstacle", "seed": oc.seed}, on_step=on_step, progress=progress)
    finally:
        controller.node_gain = saved
    if hasattr(bench, "clear_obstacle"):
        bench.clear_obstacle()
    tip_target = planner.tip_target
    tip_err = np.linalg.norm(ep.truth[:, -1, :2] - tip_target, axis=1)
    tip_err_vis = np.linalg.norm(ep.vision[:, -1, :2] - tip_target, axis=1)
    clear = np.array([
        clearance(ep.truth[k], half, (ep.extra["obs_x_mm"][k], oc.y_mm, oc.radius_mm), oc.samples_per_segment)
        for k in range(ep.truth.shape[0])
    ])
    ep.extra.update({"tip_error_mm": tip_err, "tip_error_vision_mm": tip_err_vis, "clearance_mm": clear})
    m = obstacle_metrics(tip_err, clear) if np.isfinite(tip_err).any() else {}
    mv = obstacle_metrics(tip_err_vis, np.full_like(clear, np.nan)) if np.isfinite(tip_err_vis).any() else {}
    metrics: dict[str, Any] = {"controller": controller.name, **m,
                               "vision": {k: v for k, v in mv.items() if k.startswith("tip_")},
                               "tip_target_mm": tip_target.tolist()}
    return ObstacleResult(ep, metrics)
