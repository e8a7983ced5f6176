"""Difficulty levels of configurations: the one definition the twin report, targets and curation share.

A configuration's difficulty follows from two numbers (documented in docs/twin.md):

* bend = max_i |θ_i|, the largest segment bend (rad) under PCC, θ_i = (q_iL − q_iR)/c_i;
* margin = min_i of the distance (mm) of q_iL to its coupling bounds f_min(q_iR), f_max(q_iR)
  — the bend limits of ``robot.bounds``. Rack-travel limits (rack_min/rack_max) are not counted:
  a fully extended straight robot is not a hard state.

Levels: **easy** when bend ≤ ``easy_max_bend_rad`` and margin ≥ ``easy_min_margin_mm``;
**extreme** when bend ≥ ``extreme_min_bend_rad`` or margin ≤ ``extreme_max_margin_mm``;
**medium** otherwise. Thresholds live in params (``difficulty``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.polynomial import polynomial as P

from robot.config import ParamsError, load_section
from robot.kinematics.bounds import RackBounds
from robot.kinematics.pcc import Geometry, segment_bend_length

Level = Literal["easy", "medium", "extreme"]
LEVELS: tuple[str, ...] = ("easy", "medium", "extreme")


@dataclass(frozen=True)
class DifficultyConfig:
    """Thresholds of the levels (``difficulty`` in params.yaml)."""

    easy_max_bend_rad: float
    easy_min_margin_mm: float
    extreme_min_bend_rad: float
    extreme_max_margin_mm: float
    max_batches: int  # rejection-sampling rounds before sample_targets gives up

    def validate(self, name: str = "difficulty") -> None:
        if not self.easy_max_bend_rad < self.extreme_min_bend_rad:
            raise ParamsError(f"{name}.easy_max_bend_rad: must be below extreme_min_bend_rad")
        if not self.extreme_max_margin_mm < self.easy_min_margin_mm:
            raise ParamsError(f"{name}.extreme_max_margin_mm: must be below easy_min_margin_mm")


def difficulty_config(params: dict[str, Any]) -> DifficultyConfig:
    return load_section(DifficultyConfig, "difficulty", params)


def bend_and_margin(q: np.ndarray, geom: Geometry, bounds: RackBounds) -> tuple[np.ndarray, np.ndarray]:
    """(max |θ_i| rad, min coupling-bound margin mm) of configurations (..., 2N) → (...), (...)."""
    q = np.asarray(q, dtype=np.float64)
    theta, _ = segment_bend_length(q, geom)
    qs = q.reshape(*q.shape[:-1], geom.n_segments, 2)
    lo = np.stack([P.polyval(qs[..., i, 1], bounds.f_min[i]) for i in range(geom.n_segments)], -1)
    hi = np.stack([P.polyval(qs[..., i, 1], bounds.f_max[i]) for i in range(geom.n_segments)], -1)
    margin = np.minimum(qs[..., 0] - lo, hi - qs[..., 0]).min(-1)
    return np.abs(theta).max(-1), margin


def classify(q: np.ndarray, geom: Geometry, bounds: RackBounds, cfg: DifficultyConfig) -> np.ndarray:
    """Level of each configuration: q (..., 2N) → array (...) of "easy" | "medium" | "extreme"."""
    bend, margin = bend_and_margin(q, geom, bounds)
    easy = (bend <= cfg.easy_max_bend_rad) & (margin >= cfg.easy_min_margin_mm)
    extreme = (bend >= cfg.extreme_min_bend_rad) | (margin <= cfg.extreme_max_margin_mm)
    return np.where(easy, "easy", np.where(extreme, "extreme", "medium"))


def _propose(rng: np.random.Generator, level: str, m: int, geom: Geometry, bounds: RackBounds,
             cfg: DifficultyConfig) -> np.ndarray:
    """Candidates biased toward ``level``: bends drawn in the level's range, q_R uniform."""
    n = geom.n_segments
    qr = rng.uniform(bounds.rack_min, bounds.rack_max, (m, n))
    lo, hi = bounds.left_interval(qr)
    if level == "extreme":
        ql = rng.uniform(lo, np.maximum(hi, lo))
    else:
        cap = cfg.easy_max_bend_rad if level == "easy" else cfg.extreme_min_bend_rad
        ql = qr + geom.c_mm * rng.uniform(-cap, cap, (m, n))
    return np.stack([ql, qr], -1).reshape(m, 2 * n)


def sample_targets(
    rng: np.random.Generator,
    level: str,
    n: int,
    geom: Geometry,
    bounds: RackBounds,
    cfg: DifficultyConfig,
) -> np.ndarray:
    """n feasible configurations (n, 2N) of one difficulty level (rejection sampling)."""
    if level not in LEVELS:
        raise ValueError(f"level must be one of {LEVELS}, got {level!r}")
    out: list[np.ndarray] = []
    got = 0
    for _ in range(cfg.max_batches):
        cand = _propose(rng, level, max(256, 4 * (n - got)), geom, bounds, cfg)
        keep = cand[bounds.is_feasible(cand) & (classify(cand, geom, bounds, cfg) == level)]
        out.append(keep[: n - got])
        got += len(out[-1])
        if got >= n:
            return np.concatenate(out)
    raise RuntimeError(f"could not sample {n} {level!r} configurations in {cfg.max_batches} batches")
