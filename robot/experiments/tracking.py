"""Tracking experiment (paper §IV-A, SPEC §6): start q = 70 on every rack, reach a target shape.

:func:`run_tracking` runs given targets with one controller on one bench (the real bench's
``robot bench-eval`` calls it too) and returns the episodes and per-target metrics, each
computed twice: from the bench's truth (``e_mean_mm`` ...) where it has one, and from
vision (``vision_e_mean_mm`` ...). :func:`summarise_tracking` builds the JSON layout of
reports/metrics/tracking.json with paired tests of every controller against each one before it.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from robot.bench.base import Bench
from robot.control.controller import ShapeController
from robot.experiments.config import EvaluateConfig, TrackingConfig
from robot.experiments.metrics import aggregate, node_error, tracking_metrics
from robot.experiments.runner import Episode, Progress, run_episode
from robot.experiments.stats import holm, paired_test
from robot.experiments.targets import TrackingTarget

PAPER_KEYS = ("e_mean_mm", "t95_steps", "chatter_mm", "cost_mm")
EXTRA_KEYS = ("e_final_mm", "t_1mm_steps", "failed")


@dataclasses.dataclass
class TrackingResult:
    episodes: list[Episode]
    metrics: list[dict[str, Any]]  # one row per target: ids + truth metrics + vision_* metrics


def episode_errors(ep: Episode) -> tuple[np.ndarray, np.ndarray]:
    """e(t) from truth and from vision: two (T+1,) arrays (NaN where unavailable)."""
    tgt = ep.target
    return node_error(ep.truth[:, 1:, :2], tgt), node_error(ep.vision[:, 1:, :2], tgt)


def tracking_episode_metrics(ep: Episode, tc: TrackingConfig) -> dict[str, float]:
    e_true, e_vis = episode_errors(ep)
    args = (tc.steady_window, tc.t95_frac, tc.converge_mm, tc.fail_mm)
    m = tracking_metrics(e_true, ep.q_cmd, *args) if np.isfinite(e_true).any() else {}
    mv = tracking_metrics(e_vis, ep.q_cmd, *args) if np.isfinite(e_vis).any() else {}
    out = dict(m)
    out.update({f"vision_{k}": v for k, v in mv.items()})
    out["holds"] = float(sum(1 for x in ep.mode if x == "hold"))
    out["fallbacks"] = float(sum(1 for x in ep.mode if x == "fallback_phy"))
    return out


def run_tracking(
    bench: Bench, controller: ShapeController, targets: list[TrackingTarget], cfg: EvaluateConfig, observer: Any,
    progress: Progress | None = None,
) -> TrackingResult:
    """Every target in turn on ``bench`` with ``controller``; the robot returns to q = start between targets."""
    tc = cfg.tracking
    q0 = np.full(2 * controller.n, tc.start_q_mm)
    eps, rows = [], []
    q_from = None
    for tgt in targets:
        pos = np.asarray(tgt.positions, dtype=np.float64)
        meta = {"task": "tracking", "level": tgt.level, "seed": tgt.seed, "target": tgt.index, "key": tgt.key}
        ep = run_episode(bench, controller, lambda k, st, p=pos: p, tc.steps, q0, observer,
                         settle_steps=cfg.settle_steps, q_from=q_from, meta=meta, progress=progress)
        q_from = ep.q_cmd[-1]
        eps.append(ep)
        rows.append({**meta, "controller": controller.name, **tracking_episode_metrics(ep, tc)})
    return TrackingResult(eps, rows)


def summarise_tracking(
    rows: list[dict[str, Any]], levels: list[str], baselines: tuple[str, ...] = ("PHY", "PURE_NN"),
    hybrid: str = "HYBRID", n_boot: int = 2000, seed: int = 0, order: list[str] | None = None,
) -> dict[str, Any]:
    """reports/metrics/tracking.json: level → controller → metric → {mean, std, n, median} (+ the
    never-converged count); vision-based metrics under ``vision``; paired tests under ``paired``.

    Controllers are listed in ``order`` (default: ``baselines``, ``hybrid``, then the rest sorted);
    every controller is tested, paired on the same targets, against each one listed before it
    (``paired[level]["<A>_vs_<B>"][metric]``: every learned controller vs PHY and vs each other),
    with a Holm-adjusted ``p_holm`` over the comparisons of that level and metric."""
    out: dict[str, Any] = {}
    keys = PAPER_KEYS + EXTRA_KEYS
    present = {r["controller"] for r in rows}
    first = [*(order or [*baselines, hybrid])]
    controllers = [c for c in first if c in present] + sorted(present - set(first))
    for lv in levels:
        out[lv] = {}
        for c in controllers:
            sel = [r for r in rows if r["level"] == lv and r["controller"] == c]
            if not sel:
                continue
            agg = aggregate(sel, keys)
            agg["vision"] = aggregate([{k.removeprefix("vision_"): v for k, v in r.items() if k.startswith("vision_")}
                                       for r in sel], keys)
            out[lv][c] = agg
    paired: dict[str, Any] = {}
    metrics = PAPER_KEYS + ("t_1mm_steps",)
    for lv in levels:
        by = {c: {r["key"]: r for r in rows if r["level"] == lv and r["controller"] == c} for c in controllers}
        for i, a in enumerate(controllers):
            for b in controllers[:i]:
                common = sorted(set(by[a]) & set(by[b]))
                if not common:
                    continue
                paired.setdefault(lv, {})[f"{a}_vs_{b}"] = {
                    k: paired_test(np.array([by[a][t].get(k, np.nan) for t in common]),
                                   np.array([by[b][t].get(k, np.nan) for t in common]), n_boot, seed)
                    for k in metrics
                }
        for k in metrics:
            tests = [cmp[k] for cmp in paired.get(lv, {}).values()]
            for t, ph in zip(tests, holm([t["p_value"] for t in tests])):
                t["p_holm"] = ph
    out["paired"] = paired
    return out
