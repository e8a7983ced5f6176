"""Fidelity probe: the oracle Jacobian, the DLS loop and the report's shape."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from robot.config import robot_config
from robot.kinematics import Geometry, RackBounds, global_jacobian, position_rows, sample_feasible
from robot.kinematics.difficulty import LEVELS, difficulty_config
from robot.sim.config import plant_config
from robot.sim.fidelity import column_cosines, evaluate, fidelity_config, has_negative_eig, oracle_jacobian
from robot.sim.plant import Plant
from tests.fixtures.params import fixture_params


@pytest.fixture(scope="module")
def setup():
    return robot_config(fixture_params()), plant_config(fixture_params()), fidelity_config(fixture_params()), difficulty_config(fixture_params())


def test_oracle_equals_jphy_on_the_ideal_plant(setup):
    robot, pcfg, fcfg, _ = setup
    geom = Geometry.from_config(robot)
    plant = Plant(robot, pcfg.ideal(), seed=0)
    for q in sample_feasible(np.random.default_rng(0), RackBounds.from_config(robot), 5):
        np.testing.assert_allclose(oracle_jacobian(plant, q, fcfg.fd_step_mm), global_jacobian(q, geom), atol=1e-6)


def test_default_plant_misleads_pcc_on_extreme_bends(setup):
    robot, pcfg, fcfg, _ = setup
    geom = Geometry.from_config(robot)
    rows = position_rows(geom.n_segments)
    plant = Plant(robot, pcfg, seed=0)
    q = np.tile([125.0, 45.0], geom.n_segments)  # every segment bent hard the same way
    jt, jp = oracle_jacobian(plant, q, fcfg.fd_step_mm)[rows], global_jacobian(q, geom)[rows]
    assert column_cosines(jt, jp).min() < 0.7
    assert has_negative_eig(jt, jp)
    assert not has_negative_eig(jp, jp)


def test_report_shape_and_ideal_has_no_headroom(setup):
    robot, pcfg, fcfg, dcfg = setup
    small = dataclasses.replace(
        fcfg, n_configs=6, headroom=dataclasses.replace(fcfg.headroom, n_targets=2, steps=60, steady_window=10)
    )
    report, extra = evaluate(Plant(robot, pcfg.ideal(), seed=0), robot, dcfg, small)
    for lv in LEVELS:
        assert report[lv]["node_error_mean_mm"] < 1e-9
        assert report[lv]["jacobian_cosine_mean"] == pytest.approx(1.0, abs=1e-9)
        h = report["headroom"][lv]
        assert set(h) >= {"phy", "oracle", "negative_eig_fraction"}
        assert set(h["phy"]) >= {"e_mean_mm", "e_median_mm", "t_1mm_steps", "failed"}
        assert h["phy"]["e_mean_mm"] == pytest.approx(h["oracle"]["e_mean_mm"], abs=1e-3)
        assert h["negative_eig_fraction"] == 0.0
        assert extra["curves"][lv]["phy"].shape == (2, 61)
