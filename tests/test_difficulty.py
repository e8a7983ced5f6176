"""Difficulty levels: definitions on hand-made configurations, and level-true sampling."""

from __future__ import annotations

import numpy as np
import pytest

from robot.config import robot_config
from robot.kinematics import Geometry, RackBounds
from robot.kinematics.difficulty import LEVELS, bend_and_margin, classify, difficulty_config, sample_targets
from tests.fixtures.params import fixture_params


@pytest.fixture(scope="module")
def setup():
    r = robot_config(fixture_params())
    return Geometry.from_config(r), RackBounds.from_config(r), difficulty_config(fixture_params())


def config(geom, bends, mean=90.0):
    c = geom.c_mm
    b = np.broadcast_to(np.asarray(bends, dtype=float), c.shape)
    return np.stack([mean + 0.5 * b * c, mean - 0.5 * b * c], -1).reshape(-1)


def test_levels_of_hand_made_configurations(setup):
    geom, bounds, cfg = setup
    straight = config(geom, 0.0)
    mild = config(geom, 0.5 * cfg.easy_max_bend_rad)
    mid = config(geom, 0.5 * (cfg.easy_max_bend_rad + cfg.extreme_min_bend_rad))
    one_hard = config(geom, [0.0, 0.0, cfg.extreme_min_bend_rad + 0.05, 0.0, 0.0][: geom.n_segments])
    assert classify(straight, geom, bounds, cfg) == "easy"
    assert classify(mild, geom, bounds, cfg) == "easy"
    assert classify(mid, geom, bounds, cfg) == "medium"
    assert classify(one_hard, geom, bounds, cfg) == "extreme"
    # the widest (tip) segment on its coupling bound at a short right rack: a moderate bend, yet
    # extreme by margin
    q = straight.copy()
    k = geom.n_segments - 1
    q[2 * k + 1] = bounds.rack_min + 10.0
    _, hi = bounds.left_interval(q[1::2])
    q[2 * k] = hi[k] - 0.5 * cfg.extreme_max_margin_mm
    bend, margin = bend_and_margin(q, geom, bounds)
    assert margin <= cfg.extreme_max_margin_mm and bend < cfg.extreme_min_bend_rad
    assert classify(q, geom, bounds, cfg) == "extreme"
    q[2 * k] -= cfg.easy_min_margin_mm  # off the bound, same small bends elsewhere
    assert classify(q, geom, bounds, cfg) == "medium"
    # vectorised over leading dimensions
    batch = np.stack([[straight, mid], [one_hard, mild]])
    assert classify(batch, geom, bounds, cfg).tolist() == [["easy", "medium"], ["extreme", "easy"]]


@pytest.mark.parametrize("level", LEVELS)
def test_sample_targets_are_feasible_and_of_their_level(setup, level):
    geom, bounds, cfg = setup
    q = sample_targets(np.random.default_rng(0), level, 64, geom, bounds, cfg)
    assert q.shape == (64, 2 * geom.n_segments)
    assert bounds.is_feasible(q).all()
    assert (classify(q, geom, bounds, cfg) == level).all()
    again = sample_targets(np.random.default_rng(0), level, 64, geom, bounds, cfg)
    np.testing.assert_array_equal(q, again)


def test_unknown_level(setup):
    geom, bounds, cfg = setup
    with pytest.raises(ValueError):
        sample_targets(np.random.default_rng(0), "hard", 3, geom, bounds, cfg)
