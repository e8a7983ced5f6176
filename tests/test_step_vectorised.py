"""The control step's vectorised parts equal their per-segment forms (issue 18).

project_command (all segments at once, per-segment fallback) equals the per-segment
projection bit for bit; the controller's J_phy (scalar FK + J) equals the batched
global_jacobian; chain_positions (cumulative sums) equals the sequential SE(2) chain.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from numpy.polynomial import polynomial as P

from robot.config import robot_config
from robot.control.config import ControlConfig
from robot.control.controller import ShapeController
from robot.control.jnet import chain_positions
from robot.kinematics import (
    Geometry,
    InfeasibleCommandError,
    RackBounds,
    global_jacobian,
    pcc_forward,
    position_rows,
    project_command,
    sample_feasible,
)
from robot.kinematics.bounds import _project_all, _project_segment
from tests.fixtures.params import fixture_params, section


def _per_segment(prop: np.ndarray, prev: np.ndarray, bounds: RackBounds, rate: float) -> np.ndarray:
    prop = np.clip(np.where(np.isfinite(prop), prop, prev), -1e12, 1e12)
    return np.concatenate([_project_segment(prop[2 * i : 2 * i + 2], prev[2 * i : 2 * i + 2], rate, bounds, i)
                           for i in range(bounds.n_segments)])


def test_projection_equals_per_segment_bitwise() -> None:
    cfg = robot_config(fixture_params())
    bounds, rate = RackBounds.from_config(cfg), float(cfg.rate_limit_mm)
    rng = np.random.default_rng(0)
    prev = sample_feasible(rng, bounds, 400)
    scale = rng.choice([0.3, 3.0, 30.0, 300.0], (400, 1))  # inside the rate box, at its edge, far
    prop = prev + rng.normal(0, 1, prev.shape) * scale
    prop[::17, 3] = np.nan
    prop[::23, 0] = np.inf
    # and previous commands on the coupling bounds with q_R moving: empty q_L intervals (grid scan)
    edge = sample_feasible(rng, bounds, 200)
    for i in range(bounds.n_segments):
        qr = edge[:, 2 * i + 1]
        on_max = np.maximum(bounds.rack_min, P.polyval(qr, bounds.f_max[i]))
        on_min = np.minimum(bounds.rack_max, P.polyval(qr, bounds.f_min[i]))
        edge[:, 2 * i] = np.where(rng.random(200) < 0.5, on_max, on_min)
    prev = np.concatenate([prev, edge])
    prop = np.concatenate([prop, edge + rng.choice([-3.0, 3.0], edge.shape) * rate])
    fallbacks = 0
    for p, q in zip(prop, prev, strict=True):
        try:
            want = _per_segment(p, q, bounds, rate)
        except InfeasibleCommandError as e:
            with pytest.raises(InfeasibleCommandError, match=str(e)[:20]):
                project_command(p, q, bounds, rate)
            continue
        np.testing.assert_array_equal(project_command(p, q, bounds, rate), want)
        fallbacks += int(np.isnan(_project_all(np.clip(np.where(np.isfinite(p), p, q), -1e12, 1e12), q, rate, bounds)).any())
    assert fallbacks > 0  # the per-segment fallback (empty q_L interval) was exercised too


def test_projection_still_raises_when_infeasible() -> None:
    cfg = robot_config(fixture_params())
    bounds = RackBounds.from_config(cfg)
    prev = sample_feasible(np.random.default_rng(1), bounds, 1)[0]
    prev[3] = bounds.rack_max + 10.0  # q_R far outside the racks: no command within the rate limit
    with pytest.raises(InfeasibleCommandError, match="segment 2"):
        project_command(prev, prev, bounds, 1.0)


def test_controller_jphy_equals_batched_global_jacobian() -> None:
    cfg = robot_config(fixture_params())
    geom = Geometry.from_config(cfg)
    rows = position_rows(geom.n_segments)
    ctrl = ShapeController(cfg, section(ControlConfig, "control"))
    for q in sample_feasible(np.random.default_rng(2), RackBounds.from_config(cfg), 20):
        nodes = pcc_forward(q, geom)
        np.testing.assert_allclose(ctrl.jphy(q, nodes), global_jacobian(q, geom, nodes)[rows], rtol=0, atol=1e-10)
    vis = ShapeController(cfg, dataclasses.replace(section(ControlConfig, "control"), jphy_at="vision"))
    noisy = nodes + 0.5
    np.testing.assert_array_equal(vis.jphy(q, noisy), global_jacobian(q, geom, noisy)[rows])


def test_chain_positions_equals_sequential_chain() -> None:
    rng = np.random.default_rng(3)
    x, base = rng.normal(0, 20, (9, 5, 3)), rng.normal(0, 1, 3)
    px, py, ph = np.full(9, base[0]), np.full(9, base[1]), np.full(9, base[2])
    ref = []
    for i in range(5):
        c, s = np.cos(ph), np.sin(ph)
        px, py = px + c * x[:, i, 0] + s * x[:, i, 1], py - s * x[:, i, 0] + c * x[:, i, 1]
        ph = ph + x[:, i, 2]
        ref.append(np.stack([px, py], -1))
    np.testing.assert_allclose(chain_positions(x, base), np.stack(ref, 1).reshape(9, 10), rtol=0, atol=1e-11)
