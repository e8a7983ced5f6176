"""PCC kinematics: Jacobians vs finite differences (θ = 0 included), numpy vs torch, geometry."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from robot.config import robot_config
from robot.kinematics import (
    Geometry,
    RackBounds,
    compose_local_poses,
    global_jacobian,
    local_jacobians,
    local_poses,
    pcc_forward,
    relative_local_poses,
    sample_feasible,
    torch_pcc,
)
from tests.fixtures.params import fixture_params

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def robot():
    cfg = robot_config(fixture_params())
    return Geometry.from_config(cfg), RackBounds.from_config(cfg)


def geometry(n: int) -> Geometry:
    return Geometry(np.linspace(90.0, 160.0, n), 8.0)


def fd_global(q: np.ndarray, geom: Geometry, eps: float = 1e-4) -> np.ndarray:
    cols = []
    for k in range(q.shape[0]):
        dq = np.zeros_like(q)
        dq[k] = eps
        cols.append((pcc_forward(q + dq, geom)[1:].reshape(-1) - pcc_forward(q - dq, geom)[1:].reshape(-1)) / (2 * eps))
    return np.stack(cols, 1)


def test_global_jacobian_matches_finite_differences_random(robot):
    geom, bounds = robot
    for q in sample_feasible(np.random.default_rng(1), bounds, 20):
        assert np.abs(global_jacobian(q, geom) - fd_global(q, geom)).max() < 1e-6


@pytest.mark.parametrize("n", [1, 3, 5, 8])
def test_global_jacobian_at_zero_bend_exactly(n):
    geom = geometry(n)
    q = np.full(2 * n, 70.0)  # θ_i = 0 exactly on every segment
    J = global_jacobian(q, geom)
    assert np.all(np.isfinite(J))
    assert np.abs(J - fd_global(q, geom)).max() < 1e-6
    # block lower-triangular: node k does not depend on racks of segments beyond k
    for k in range(n):
        assert np.all(J[3 * k : 3 * k + 3, 2 * (k + 1) :] == 0)


def test_local_jacobian_matches_fd_near_and_at_zero(robot):
    geom, _ = robot
    n = geom.n_segments
    for d in [0.0, 1e-9, 1e-5, 5e-4, 2e-3, 0.3]:
        q = np.tile([70.0 + d, 70.0], n)
        jl = local_jacobians(q, geom)
        for k in range(2 * n):
            dq = np.zeros(2 * n)
            dq[k] = 1e-4  # larger steps: 1 − cos θ in the FD itself loses digits at small θ
            fd = (local_poses(q + dq, geom) - local_poses(q - dq, geom)) / 2e-4
            assert np.abs(jl[k // 2, :, k % 2] - fd[k // 2]).max() < 1e-7


def test_straight_robot_tip_at_sum_of_lengths(robot):
    geom, _ = robot
    q = np.full(2 * geom.n_segments, 100.0)
    tip = pcc_forward(q, geom)[-1]
    assert tip == pytest.approx([0.0, geom.n_segments * (geom.length_offset_mm + 100.0), 0.0], abs=1e-12)


def test_sign_convention_longer_left_rack_bends_toward_plus_x():
    geom = geometry(1)
    tip = pcc_forward(np.array([120.0, 80.0]), geom)[-1]
    assert tip[2] > 0 and tip[0] > 0  # θ > 0 and the tip swings to +x
    tip = pcc_forward(np.array([80.0, 120.0]), geom)[-1]
    assert tip[2] < 0 and tip[0] < 0


def test_quarter_circle_closed_form():
    geom = Geometry(np.array([100.0]), 0.0)
    theta = np.pi / 2
    d = theta * 100.0  # q_L - q_R
    L = 100.0
    q = np.array([L + d / 2, L - d / 2])
    r = L / theta
    assert pcc_forward(q, geom)[-1] == pytest.approx([r, r, theta], abs=1e-9)


def test_numpy_and_torch_agree_float64(robot):
    geom, bounds = robot
    q = sample_feasible(np.random.default_rng(2), bounds, 256)
    q[:8] = 70.0  # include θ = 0 exactly
    c = torch.tensor(geom.c_mm)
    qt = torch.tensor(q)
    assert np.abs(torch_pcc.pcc_forward(qt, c, geom.length_offset_mm).numpy() - pcc_forward(q, geom)).max() < 1e-9
    assert np.abs(torch_pcc.local_jacobians(qt, c, geom.length_offset_mm).numpy() - local_jacobians(q, geom)).max() < 1e-9


def test_torch_gradients_finite_at_zero_bend(robot):
    geom, _ = robot
    q = torch.full((1, 2 * geom.n_segments), 70.0, dtype=torch.float64, requires_grad=True)
    tip = torch_pcc.pcc_forward(q, torch.tensor(geom.c_mm), geom.length_offset_mm)[0, -1]
    (tip[0] + tip[1]).backward()
    assert torch.all(torch.isfinite(q.grad))
    assert torch.autograd.gradcheck(
        lambda x: torch_pcc.pcc_forward(x, torch.tensor(geom.c_mm), geom.length_offset_mm), (q.detach().clone().requires_grad_(),)
    )


def test_relative_local_poses_inverts_composition(robot):
    geom, bounds = robot
    q = sample_feasible(np.random.default_rng(3), bounds, 32)
    xl = local_poses(q, geom)
    nodes = compose_local_poses(xl)
    assert np.abs(relative_local_poses(nodes) - xl).max() < 1e-9
    nt = torch.tensor(nodes)
    assert np.abs(torch_pcc.relative_local_poses(nt).numpy() - xl).max() < 1e-9


def test_fk_and_jacobian_equals_separate_calls(robot):
    from robot.kinematics import fk_and_jacobian

    geom, bounds = robot
    qs = sample_feasible(np.random.default_rng(4), bounds, 50)
    qs[0] = 70.0  # θ = 0 exactly on every segment (series branch)
    qs[1, ::2] += 1e-4  # just inside the series threshold
    for q in qs:
        poses, J = fk_and_jacobian(q, geom)
        assert np.abs(poses - pcc_forward(q, geom)).max() < 1e-10
        assert np.abs(J - global_jacobian(q, geom)).max() < 1e-12
