"""Loss terms against hand-computed tiny cases; the FK layer's gradients and conventions."""

from __future__ import annotations

import dataclasses
import math

import torch

from robot.model.config import LossConfig
from robot.model.data import tensors_from_frame
from robot.model.loss import global_loss, local_loss, predict_global, total_loss
from robot.model.synthetic import synthetic_features
from tests.fixtures.params import section

torch.set_num_threads(1)
CFG = dataclasses.replace(section(LossConfig, "train.loss"), delta=1.0, w_x=1.0, w_y=2.0, w_theta=100.0, w_global_xy=3.0, w_global_theta=10.0, lambda_local=0.5)
D = torch.float64


def test_local_loss_hand_case() -> None:
    dx = torch.tensor([[[0.5, 2.0, 0.01]]], dtype=D)  # (B=1, N=1, 3)
    gt = torch.zeros_like(dx)
    # Huber δ=1: 0.5·0.25 = 0.125 (quadratic), 1·(2 − 0.5) = 1.5 (linear), 0.5·1e-4 = 5e-5
    expect = 1.0 * 0.125 + 2.0 * 1.5 + 100.0 * 5e-5
    assert math.isclose(local_loss(dx, gt, CFG).item(), expect, rel_tol=1e-12)
    # two segments sum, two samples average with the per-sample weights
    dx2 = torch.tensor([[[0.5, 0, 0], [0, 0, 0.1]], [[0, 1.5, 0], [0, 0, 0]]], dtype=D)
    per = torch.tensor([0.125 + 100 * 0.005, 2.0 * 1.0], dtype=D)
    w = torch.tensor([1.0, 3.0], dtype=D)
    assert math.isclose(local_loss(dx2, torch.zeros_like(dx2), CFG).item(), per.mean().item(), rel_tol=1e-12)
    got = local_loss(dx2, torch.zeros_like(dx2), CFG, w).item()
    assert math.isclose(got, (per * w).sum().item() / 4.0, rel_tol=1e-12)


def test_fk_layer_hand_case() -> None:
    base = torch.tensor([[10.0, 20.0, math.pi / 2]], dtype=D)
    x_loc = torch.tensor([[[1.0, 100.0, 0.0], [0.0, 50.0, 0.0]]], dtype=D)
    dx = torch.tensor([[[0.0, 0.0, 0.1], [0.0, 0.0, 0.0]]], dtype=D)
    nodes = predict_global(x_loc, dx, base)[0]
    # R(θ) v = (cos θ vx + sin θ vy, −sin θ vx + cos θ vy); at θ = π/2: (vy, −vx)
    assert torch.allclose(nodes[0], base[0])
    assert torch.allclose(nodes[1], torch.tensor([110.0, 19.0, math.pi / 2 + 0.1], dtype=D))
    phi = math.pi / 2 + 0.1
    n2 = torch.tensor([110.0 + 50 * math.sin(phi), 19.0 + 50 * math.cos(phi), phi], dtype=D)
    assert torch.allclose(nodes[2], n2)


def test_global_and_total_loss_hand_case() -> None:
    base = torch.zeros(1, 3, dtype=D)
    x_loc = torch.tensor([[[0.0, 100.0, 0.0]]], dtype=D)
    dx = torch.tensor([[[0.5, 0.0, 0.02]]], dtype=D)
    gt_dx = torch.zeros_like(dx)
    gt_nodes = torch.tensor([[[0.0, 0.0, 0.0], [0.0, 100.0, 0.0]]], dtype=D)
    # predicted node 1 = (0.5, 100, 0.02): ex 0.5 → 0.125; eθ 0.02 → 2e-4; node 0 excluded
    g = 3.0 * 0.125 + 10.0 * 2e-4
    assert math.isclose(global_loss(predict_global(x_loc, dx, base), gt_nodes, CFG).item(), g, rel_tol=1e-12)
    loc = 1.0 * 0.125 + 100.0 * 2e-4
    terms = total_loss(dx, x_loc, gt_dx, base, gt_nodes, CFG)
    assert math.isclose(terms.local.item(), loc, rel_tol=1e-12)
    assert math.isclose(terms.global_.item(), g, rel_tol=1e-12)
    assert math.isclose(terms.total.item(), g + 0.5 * loc, rel_tol=1e-12)
    no_fk = total_loss(dx, x_loc, gt_dx, base, gt_nodes, CFG, fk_loss=False)
    assert math.isclose(no_fk.total.item(), 0.5 * loc, rel_tol=1e-12)
    assert math.isclose(no_fk.global_.item(), g, rel_tol=1e-12)  # still reported


def test_fk_layer_gradients_match_finite_differences() -> None:
    torch.manual_seed(0)
    x_loc = (torch.randn(3, 4, 3, dtype=D) * torch.tensor([5.0, 50.0, 0.5], dtype=D)).requires_grad_()
    dx = (0.1 * torch.randn(3, 4, 3, dtype=D)).requires_grad_()
    base = torch.randn(3, 3, dtype=D).requires_grad_()
    assert torch.autograd.gradcheck(predict_global, (x_loc, dx, base), eps=1e-6, atol=1e-6)
    gt = torch.randn(3, 5, 3, dtype=D) * 3
    dx_gt = torch.randn(3, 4, 3, dtype=D)
    w = torch.rand(3, dtype=D) + 0.5

    def loss(d: torch.Tensor) -> torch.Tensor:
        return total_loss(d, x_loc.detach(), dx_gt, base.detach(), gt, CFG, w).total

    assert torch.autograd.gradcheck(loss, (dx,), eps=1e-6, atol=1e-5)


def test_ground_truth_increments_reproduce_the_next_global_poses() -> None:
    """Column conventions: X_loc(t) + ΔX_GT composed from node 0 at t gives xg1 (and zero loss)."""
    ft = tensors_from_frame(synthetic_features(50, 5, seed=3), dtype=D)
    nodes = predict_global(ft.s[..., 4:7], ft.dx_gt, ft.base)
    torch.testing.assert_close(nodes, ft.nodes1, atol=1e-9, rtol=0)
    terms = total_loss(ft.dx_gt, ft.s[..., 4:7], ft.dx_gt, ft.base, ft.nodes1, CFG, ft.weight)
    assert terms.total.item() < 1e-15
