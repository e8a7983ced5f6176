"""Target shapes of the experiments.

* Tracking: per level and seed, feasible configurations q* from the twin's difficulty
  definitions (:func:`robot.kinematics.difficulty.sample_targets`, the same as the fidelity
  report) and their node positions through ``shape_fn`` (the twin's own static shape, so
  the targets are reachable; PCC at a bench without a twin).
* Gating: the waypoint trajectory (extend leftward, retroflex past the base's y, unfurl),
  waypoints in params, interpolated linearly in q and projected into the bounds.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import numpy as np

from robot.config import RobotConfig
from robot.experiments.config import Waypoint
from robot.kinematics import Geometry, RackBounds, pcc_forward, project_to_bounds
from robot.kinematics.difficulty import DifficultyConfig, sample_targets

ShapeFn = Callable[[np.ndarray], np.ndarray]  # q (2N,) → node poses (N+1, 3)

LEVELS = ("easy", "medium", "extreme")


@dataclasses.dataclass(frozen=True)
class TrackingTarget:
    level: str
    seed: int
    index: int
    q_star: np.ndarray  # (2N,)
    positions: np.ndarray  # (N, 2) target positions of nodes 1..N

    @property
    def key(self) -> str:
        return f"{self.level}-s{self.seed}-{self.index:03d}"


def pcc_shape(robot_cfg: RobotConfig) -> ShapeFn:
    geom = Geometry.from_config(robot_cfg)
    return lambda q: pcc_forward(q, geom)


def tracking_targets(
    level: str, seed: int, n: int, robot_cfg: RobotConfig, shape_fn: ShapeFn | None = None, *,
    difficulty_cfg: DifficultyConfig,
) -> list[TrackingTarget]:
    """``n`` targets of one level for one seed (deterministic in (level, seed)), drawn by params'
    ``difficulty`` (``difficulty_cfg``)."""
    geom, bounds = Geometry.from_config(robot_cfg), RackBounds.from_config(robot_cfg)
    shape_fn = shape_fn or pcc_shape(robot_cfg)
    rng = np.random.default_rng([int(seed), LEVELS.index(level) if level in LEVELS else 99, 6])
    qs = np.asarray(sample_targets(rng, level, n, geom, bounds, difficulty_cfg), dtype=np.float64)
    out = []
    for i, q in enumerate(qs.reshape(n, -1)):
        out.append(TrackingTarget(level, int(seed), i, q, np.asarray(shape_fn(q))[1:, :2].copy()))
    return out


def waypoint_config(wp: Waypoint, robot_cfg: RobotConfig) -> np.ndarray:
    """The rack command of one gating waypoint (projected into the bounds): (2N,)."""
    c = np.asarray(robot_cfg.c_mm, dtype=np.float64)
    n = c.shape[0]
    idx = np.arange(n) - (n - 1) / 2.0
    w = 1.0 + wp.taper * idx / max((n - 1) / 2.0, 1.0)
    w = np.maximum(w, 0.0)
    w = w / w.sum()
    theta = np.deg2rad(wp.bend_deg) * w + np.deg2rad(wp.alt_deg) * (-1.0) ** np.arange(n)
    q = np.empty(2 * n)
    q[0::2] = wp.mean_mm + 0.5 * c * theta
    q[1::2] = wp.mean_mm - 0.5 * c * theta
    return project_to_bounds(q, RackBounds.from_config(robot_cfg))


def gating_commands(waypoints: Sequence[Waypoint], steps: int, robot_cfg: RobotConfig) -> np.ndarray:
    """Target configurations for steps 0..steps, linear in q between waypoints: (steps+1, 2N)."""
    wps = sorted(waypoints, key=lambda w: w.step)
    qs = np.stack([waypoint_config(w, robot_cfg) for w in wps])
    t = np.array([w.step for w in wps], dtype=np.float64)
    k = np.arange(steps + 1, dtype=np.float64)
    bounds = RackBounds.from_config(robot_cfg)
    out = np.stack([np.interp(k, t, qs[:, j]) for j in range(qs.shape[1])], -1)
    return np.stack([project_to_bounds(q, bounds) for q in out])
