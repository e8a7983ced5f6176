"""Metrics (SPEC §6) and the paired statistics on hand-made sequences."""

from __future__ import annotations

import numpy as np

from robot.experiments.metrics import (
    actuation_cost,
    aggregate,
    backbone_points,
    chattering,
    clearance,
    e_mean,
    node_error,
    obstacle_metrics,
    t95,
    time_to,
    tracking_metrics,
)
from robot.experiments.stats import paired_test


def test_node_error_ignores_unseen_nodes() -> None:
    p = np.array([[[0.0, 0.0], [3.0, 4.0]], [[np.nan, np.nan], [0.0, 1.0]]])
    np.testing.assert_allclose(node_error(p, np.zeros((2, 2))), [2.5, 1.0])
    assert np.isnan(node_error(np.full((1, 2, 2), np.nan), np.zeros((2, 2))))[0]


def test_e_mean_t95_time_to() -> None:
    e = np.concatenate([np.linspace(10.0, 1.0, 11), np.ones(89)])  # reaches 1 at step 10
    assert e_mean(e, 50) == 1.0
    assert t95(e, 1.0) == 10  # within 5 % of 9 mm (0.45) of 1 mm from step 10 on
    assert time_to(e, 1.0) == 10
    assert np.isnan(time_to(e, 0.5))
    spike = e.copy()
    spike[60] = 3.0
    assert t95(spike, 1.0) == 61  # must stay in the band for good
    assert t95(np.ones(5), 1.0) == 0


def test_chattering_and_cost() -> None:
    q = np.zeros((10, 2))
    q[:, 0] = np.arange(10) * 1.5  # constant speed: no jerk
    assert chattering(q) == 0.0
    np.testing.assert_allclose(actuation_cost(q), 9 * 1.5)
    alt = np.zeros((10, 2))
    alt[::2, 0] = 1.0  # 1, 0, 1, 0 ...: Δ³ = ±4
    np.testing.assert_allclose(chattering(alt), 4.0)


def test_tracking_metrics_keys_and_failure() -> None:
    e = np.linspace(20.0, 6.0, 401)
    q = np.zeros((401, 4))
    m = tracking_metrics(e, q, 50, 0.05, 1.0, 5.0)
    assert set(m) >= {"e_mean_mm", "t95_steps", "chatter_mm", "cost_mm", "t_1mm_steps", "failed"}
    assert m["failed"] == 1.0 and np.isnan(m["t_1mm_steps"])


def test_aggregate_counts() -> None:
    rows = [{"e_mean_mm": 1.0, "failed": 0.0, "t_1mm_steps": 5.0}, {"e_mean_mm": 3.0, "failed": 1.0,
                                                                    "t_1mm_steps": float("nan")}]
    a = aggregate(rows, ["e_mean_mm"])
    assert a["e_mean_mm"] == {"mean": 2.0, "std": np.std([1, 3], ddof=1), "n": 2, "median": 2.0}
    assert a["never_converged"] == {"count": 1, "n": 2}
    assert a["reached_1mm"] == {"count": 1, "n": 2}


def test_backbone_arc_and_clearance() -> None:
    # a quarter circle of radius 100 from the origin heading +y, turning toward +x
    r = 100.0
    nodes = np.array([[0.0, 0.0, 0.0], [r, r, np.pi / 2]])
    pts, seg = backbone_points(nodes, 16)
    np.testing.assert_allclose(np.hypot(pts[:, 0] - r, pts[:, 1]), r, atol=1e-9)
    assert (seg == 0).all()
    straight = np.array([[0.0, 0.0, 0.0], [0.0, 100.0, 0.0], [0.0, 200.0, 0.0]])
    c = clearance(straight, np.array([10.0, 10.0]), (-50.0, 100.0, 20.0), 8)
    np.testing.assert_allclose(c, 50.0 - 20.0 - 10.0)
    assert clearance(straight, np.array([10.0, 10.0]), (0.0, 100.0, 20.0), 8) < 0


def test_obstacle_metrics() -> None:
    m = obstacle_metrics(np.array([1.0, 5.0, 2.0]), np.array([10.0, -1.0, 3.0]))
    assert m == {"tip_error_peak_mm": 5.0, "tip_error_mean_mm": 8.0 / 3, "tip_error_final_mm": 2.0,
                 "min_clearance_mm": -1.0, "collisions": 1}


def test_paired_test() -> None:
    rng = np.random.default_rng(0)
    b = rng.uniform(5, 10, 30)
    a = b - 1.0 + rng.normal(0, 0.1, 30)
    r = paired_test(a, b)
    assert r["n"] == 30 and r["p_value"] < 1e-4 and r["a_better_frac"] == 1.0
    assert r["ci_low"] < r["mean_diff"] < r["ci_high"] < 0
    same = paired_test(b, b)
    assert same["mean_diff"] == 0.0 and np.isnan(same["p_value"])
    assert paired_test(np.array([np.nan]), np.array([1.0]))["n"] == 0
