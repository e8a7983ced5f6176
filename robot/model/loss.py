"""Physics-constrained loss (paper §III-B): Huber on local increments + Huber through a
differentiable FK layer. L_total = L_global + λ · L_local.

    L_local  = Σ_i w_x H_δ(e_x^(i)) + w_y H_δ(e_y^(i)) + w_θ H_δ(e_θ^(i)),  e = ΔX_hybrid − ΔX_GT (local)
    L_global = Σ_{k=1..N} w_gxy (H_δ(ex_k) + H_δ(ey_k)) + w_gθ H_δ(eθ_k)
               with X_pred,global,t+1 = FK(X_GT,global,t node 0 ; X_loc(t) + ΔX_hybrid)

Both terms are summed over segments / nodes and averaged over samples with the per-sample
``weight`` column (boundary balancing): Σ_b w_b ℓ_b / Σ_b w_b. H_δ(e) = ½e² for |e| ≤ δ,
else δ(|e| − ½δ) (``torch.nn.functional.huber_loss``), in raw units (mm, rad).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F

from robot.kinematics.torch_pcc import compose_local_poses
from robot.model.config import LossConfig


class LossTerms(NamedTuple):
    """Scalar tensors: total = global_ + λ local."""

    total: torch.Tensor
    local: torch.Tensor
    global_: torch.Tensor


def predict_global(x_loc_t: torch.Tensor, dx: torch.Tensor, base_t: torch.Tensor) -> torch.Tensor:
    """The FK layer: x_loc_t, dx (B, N, 3), base_t (B, 3) → node poses at t+1 (B, N+1, 3)."""
    return compose_local_poses(x_loc_t + dx, base_t)


def weighted_mean(per_sample: torch.Tensor, weight: torch.Tensor | None) -> torch.Tensor:
    """Σ w ℓ / Σ w over the batch (plain mean when weight is None)."""
    if weight is None:
        return per_sample.mean()
    return (per_sample * weight).sum() / weight.sum().clamp_min(1e-12)


def local_loss(
    dx: torch.Tensor, dx_gt: torch.Tensor, cfg: LossConfig, weight: torch.Tensor | None = None
) -> torch.Tensor:
    """L_local: dx, dx_gt (B, N, 3) → scalar."""
    w = dx.new_tensor([cfg.w_x, cfg.w_y, cfg.w_theta])
    h = F.huber_loss(dx, dx_gt, reduction="none", delta=cfg.delta)  # (B, N, 3)
    return weighted_mean((h * w).sum((-1, -2)), weight)


def global_loss(
    nodes_pred: torch.Tensor, nodes_gt: torch.Tensor, cfg: LossConfig, weight: torch.Tensor | None = None
) -> torch.Tensor:
    """L_global over nodes 1..N: nodes_pred, nodes_gt (B, N+1, 3) → scalar."""
    w = nodes_pred.new_tensor([cfg.w_global_xy, cfg.w_global_xy, cfg.w_global_theta])
    h = F.huber_loss(nodes_pred[:, 1:], nodes_gt[:, 1:], reduction="none", delta=cfg.delta)  # (B, N, 3)
    return weighted_mean((h * w).sum((-1, -2)), weight)


def total_loss(
    dx_hybrid: torch.Tensor,
    x_loc_t: torch.Tensor,
    dx_gt: torch.Tensor,
    base_t: torch.Tensor,
    nodes_gt_t1: torch.Tensor,
    cfg: LossConfig,
    weight: torch.Tensor | None = None,
    fk_loss: bool = True,
) -> LossTerms:
    """L_total = L_global + λ L_local (``fk_loss=False``: the no_fk_loss ablation, L = λ L_local;
    L_global is still returned, for monitoring).

    dx_hybrid, x_loc_t, dx_gt (B, N, 3); base_t (B, 3) = GT node 0 at t; nodes_gt_t1 (B, N+1, 3).
    """
    loc = local_loss(dx_hybrid, dx_gt, cfg, weight)
    glob = global_loss(predict_global(x_loc_t, dx_hybrid, base_t), nodes_gt_t1, cfg, weight)
    total = cfg.lambda_local * loc + (glob if fk_loss else glob.detach() * 0.0)
    return LossTerms(total, loc, glob)
