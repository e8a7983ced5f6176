"""Batched, differentiable PCC in torch: the FK layer of training and the network's prior.

Same convention and formulas as :mod:`robot.kinematics.pcc` (read its docstring); the two
agree to 1e-9 in float64 (tested). Gradients are finite at θ = 0: the closed forms are
evaluated on a placeholder there and replaced by their series.
"""

from __future__ import annotations

import torch

from robot.kinematics.pcc import _SERIES_EPS


def arc_terms(theta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """a = (1−cos θ)/θ, b = sin θ/θ, a', b' (safe at 0 for values and gradients)."""
    small = theta.abs() < _SERIES_EPS
    t = torch.where(small, torch.ones_like(theta), theta)
    t2 = theta * theta
    a = torch.where(small, theta / 2 - theta * t2 / 24 + theta * t2 * t2 / 720, (1 - torch.cos(t)) / t)
    b = torch.where(small, 1 - t2 / 6 + t2 * t2 / 120, torch.sin(t) / t)
    da = torch.where(small, 0.5 - t2 / 8 + t2 * t2 / 144, (t * torch.sin(t) - (1 - torch.cos(t))) / (t * t))
    db = torch.where(
        small, -theta / 3 + theta * t2 / 30 - theta * t2 * t2 / 840, (t * torch.cos(t) - torch.sin(t)) / (t * t)
    )
    return a, b, da, db


def segment_bend_length(
    q: torch.Tensor, c_mm: torch.Tensor, length_offset_mm: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """q (B, 2N) → θ (B, N), L (B, N)."""
    qs = q.reshape(*q.shape[:-1], c_mm.shape[0], 2)
    theta = (qs[..., 0] - qs[..., 1]) / c_mm
    length = length_offset_mm + 0.5 * (qs[..., 0] + qs[..., 1])
    return theta, length


def local_poses(q: torch.Tensor, c_mm: torch.Tensor, length_offset_mm: float) -> torch.Tensor:
    """q (B, 2N) → X_loc (B, N, 3)."""
    theta, length = segment_bend_length(q, c_mm, length_offset_mm)
    a, b, _, _ = arc_terms(theta)
    return torch.stack([length * a, length * b, theta], -1)


def local_jacobians(q: torch.Tensor, c_mm: torch.Tensor, length_offset_mm: float) -> torch.Tensor:
    """q (B, 2N) → J_phy^(i) (B, N, 3, 2)."""
    theta, length = segment_bend_length(q, c_mm, length_offset_mm)
    a, b, da, db = arc_terms(theta)
    inv_c = (1.0 / c_mm).expand_as(theta)
    dx_L, dx_R = 0.5 * a + length * da * inv_c, 0.5 * a - length * da * inv_c
    dy_L, dy_R = 0.5 * b + length * db * inv_c, 0.5 * b - length * db * inv_c
    rows = [torch.stack([dx_L, dx_R], -1), torch.stack([dy_L, dy_R], -1), torch.stack([inv_c, -inv_c], -1)]
    return torch.stack(rows, -2)


def compose_local_poses(x_loc: torch.Tensor, base: torch.Tensor | None = None) -> torch.Tensor:
    """SE(2) chain: x_loc (B, N, 3), base (B, 3) or None → node poses (B, N+1, 3).

    A loop over N (the chain is sequential); each step is batched over B.
    """
    n = x_loc.shape[-2]
    prev = torch.zeros_like(x_loc[..., 0, :]) if base is None else base.expand_as(x_loc[..., 0, :])
    nodes = [prev]
    for i in range(n):
        c, s = torch.cos(prev[..., 2]), torch.sin(prev[..., 2])
        lx, ly = x_loc[..., i, 0], x_loc[..., i, 1]
        nxt = torch.stack([prev[..., 0] + c * lx + s * ly, prev[..., 1] - s * lx + c * ly, prev[..., 2] + x_loc[..., i, 2]], -1)
        nodes.append(nxt)
        prev = nxt
    return torch.stack(nodes, -2)


def pcc_forward(q: torch.Tensor, c_mm: torch.Tensor, length_offset_mm: float) -> torch.Tensor:
    """q (B, 2N) → node poses (B, N+1, 3), base at the origin."""
    return compose_local_poses(local_poses(q, c_mm, length_offset_mm))


def relative_local_poses(nodes: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`compose_local_poses`: node poses (B, N+1, 3) → local poses (B, N, 3)."""
    prev, nxt = nodes[..., :-1, :], nodes[..., 1:, :]
    d = nxt[..., :2] - prev[..., :2]
    c, s = torch.cos(prev[..., 2]), torch.sin(prev[..., 2])
    # R(φ)^T d with R = [[c, s], [−s, c]]
    lx = c * d[..., 0] - s * d[..., 1]
    ly = s * d[..., 0] + c * d[..., 1]
    return torch.stack([lx, ly, nxt[..., 2] - prev[..., 2]], -1)
