"""Piecewise-constant-curvature kinematics for N rack-driven planar segments (numpy path).

Sign convention (the one place it is written down)
--------------------------------------------------
World frame: the table plane, origin at the base node, +y along the base tangent, +x to
the right when looking along +y from above. A pose is X = (x, y, θ) where θ is the node
tangent's heading measured from +y, **positive toward +x** (clockwise seen from above).
Segment i bends by θ_i = (q_iL − q_iR) / c_i: a longer left rack (on the −x side of the
backbone) bends the segment toward +x, i.e. θ_i > 0. Heading θ rotates a local vector
v = (vx, vy) into the world as R(θ) v with R(θ) = [[cos θ, sin θ], [−sin θ, cos θ]].

Segment i's local pose (node i in node i−1's frame), arc length L_i = l0 + (q_iL + q_iR)/2:
    x = L (1 − cos θ)/θ,  y = L sin θ / θ,  θ_loc = θ_i
with series expansions near θ = 0 so nothing divides by zero.

Shapes: q (2N,) ordered [q1L, q1R, q2L, q2R, ...]; node poses (N+1, 3) with node 0 the
base; local poses (N, 3); J_phy^(i) (3, 2); global J_phy (3N, 2N) over nodes 1..N.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robot.config import RobotConfig

_SERIES_EPS = 1e-3  # below this |θ| the closed forms lose digits; the series are exact to ~1e-18


@dataclass(frozen=True)
class Geometry:
    """What PCC needs of a robot: widths c_i and the fixed length offset."""

    c_mm: np.ndarray  # (N,)
    length_offset_mm: float

    @property
    def n_segments(self) -> int:
        return int(self.c_mm.shape[0])

    @classmethod
    def from_config(cls, cfg: RobotConfig) -> Geometry:
        return cls(np.asarray(cfg.c_mm, dtype=np.float64), float(cfg.length_offset_mm))


def rotation(theta: np.ndarray | float) -> np.ndarray:
    """R(θ) of the convention above; (..., 2, 2)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], -2)


def arc_terms(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """a = (1−cos θ)/θ, b = sin θ/θ and their derivatives a', b', safe at θ = 0."""
    theta = np.asarray(theta, dtype=np.float64)
    small = np.abs(theta) < _SERIES_EPS
    t = np.where(small, 1.0, theta)  # placeholder where the series is used
    t2 = theta * theta
    a = np.where(small, theta / 2 - theta * t2 / 24 + theta * t2 * t2 / 720, (1 - np.cos(t)) / t)
    b = np.where(small, 1 - t2 / 6 + t2 * t2 / 120, np.sin(t) / t)
    da = np.where(small, 0.5 - t2 / 8 + t2 * t2 / 144, (t * np.sin(t) - (1 - np.cos(t))) / (t * t))
    db = np.where(small, -theta / 3 + theta * t2 / 30 - theta * t2 * t2 / 840, (t * np.cos(t) - np.sin(t)) / (t * t))
    return a, b, da, db


def segment_bend_length(q: np.ndarray, geom: Geometry) -> tuple[np.ndarray, np.ndarray]:
    """(θ_i, L_i) for every segment; q (..., 2N) → (..., N), (..., N)."""
    q = np.asarray(q, dtype=np.float64)
    qs = q.reshape(*q.shape[:-1], geom.n_segments, 2)
    theta = (qs[..., 0] - qs[..., 1]) / geom.c_mm
    length = geom.length_offset_mm + 0.5 * (qs[..., 0] + qs[..., 1])
    return theta, length


def local_poses(q: np.ndarray, geom: Geometry) -> np.ndarray:
    """X_loc^(i) for every segment: q (..., 2N) → (..., N, 3)."""
    theta, length = segment_bend_length(q, geom)
    a, b, _, _ = arc_terms(theta)
    return np.stack([length * a, length * b, theta], -1)


def local_jacobians(q: np.ndarray, geom: Geometry) -> np.ndarray:
    """J_phy^(i) = ∂X_loc^(i)/∂(q_iL, q_iR): q (..., 2N) → (..., N, 3, 2)."""
    theta, length = segment_bend_length(q, geom)
    a, b, da, db = arc_terms(theta)
    inv_c = 1.0 / geom.c_mm
    # d/dq_L = 0.5 ∂/∂L + (1/c) ∂/∂θ ; d/dq_R = 0.5 ∂/∂L − (1/c) ∂/∂θ
    dx_L, dx_R = 0.5 * a + length * da * inv_c, 0.5 * a - length * da * inv_c
    dy_L, dy_R = 0.5 * b + length * db * inv_c, 0.5 * b - length * db * inv_c
    dth = np.broadcast_to(inv_c, theta.shape)
    rows = [np.stack([dx_L, dx_R], -1), np.stack([dy_L, dy_R], -1), np.stack([dth, -dth], -1)]
    return np.stack(rows, -2)


def compose_local_poses(x_loc: np.ndarray, base: np.ndarray | None = None) -> np.ndarray:
    """Chain local poses in SE(2): x_loc (..., N, 3) → node poses (..., N+1, 3), node 0 = base."""
    x_loc = np.asarray(x_loc, dtype=np.float64)
    lead = x_loc.shape[:-2]
    n = x_loc.shape[-2]
    out = np.empty((*lead, n + 1, 3))
    out[..., 0, :] = 0.0 if base is None else base
    for i in range(n):
        prev = out[..., i, :]
        r = rotation(prev[..., 2])  # (..., 2, 2)
        out[..., i + 1, :2] = prev[..., :2] + np.einsum("...ij,...j->...i", r, x_loc[..., i, :2])
        out[..., i + 1, 2] = prev[..., 2] + x_loc[..., i, 2]
    return out


def pcc_forward(q: np.ndarray, geom: Geometry) -> np.ndarray:
    """Node poses of the PCC model: q (..., 2N) → (..., N+1, 3), base at the origin."""
    return compose_local_poses(local_poses(q, geom))


_G = np.array([[0.0, 1.0], [-1.0, 0.0]])  # dR(φ)/dφ = G R(φ) in this convention


def global_jacobian(q: np.ndarray, geom: Geometry, poses: np.ndarray | None = None) -> np.ndarray:
    """Global J_phy = ∂(x_k, y_k, θ_k)_{k=1..N}/∂q: (2N,) → (3N, 2N), block lower-triangular.

    ∂p_k/∂q_j = R(φ_{j−1}) ∂p_loc_j/∂q_j + G (p_k − p_j) ∂θ_j/∂q_j for j ≤ k, ∂φ_k/∂q_j = ∂θ_j/∂q_j.
    """
    q = np.asarray(q, dtype=np.float64)
    n = geom.n_segments
    poses = pcc_forward(q, geom) if poses is None else poses
    jl = local_jacobians(q, geom)  # (N, 3, 2)
    r_prev = rotation(poses[:-1, 2])  # (N, 2, 2): R(φ_{j−1}) for j = 1..N
    dp_own = np.einsum("jab,jbc->jac", r_prev, jl[:, :2, :])  # (N, 2, 2) world-frame ∂p_j/∂q_j
    dth = jl[:, 2, :]  # (N, 2)
    J = np.zeros((3 * n, 2 * n))
    p = poses[1:, :2]  # (N, 2) nodes 1..N
    for j in range(n):
        rel = p[j:] - p[j]  # (N−j, 2): p_k − p_j for k ≥ j
        swing = rel @ _G.T  # G (p_k − p_j)
        blk = dp_own[j][None] + swing[:, :, None] * dth[j][None, None, :]  # (N−j, 2, 2)
        rows = np.arange(j, n)
        J[3 * rows[:, None] + np.arange(2)[None], 2 * j : 2 * j + 2] = blk
        J[3 * rows + 2, 2 * j : 2 * j + 2] = dth[j]
    return J


def position_rows(n_segments: int) -> np.ndarray:
    """Row indices of the (x, y) components in a 3N pose vector / Jacobian (the DLS subspace)."""
    k = np.arange(n_segments)
    return np.stack([3 * k, 3 * k + 1], -1).reshape(-1)


def straight_length(q: np.ndarray, geom: Geometry) -> float:
    """Total arc length of all segments (a straight robot's tip lies this far along +y)."""
    _, length = segment_bend_length(q, geom)
    return float(np.sum(length))


def relative_local_poses(nodes: np.ndarray) -> np.ndarray:
    """Inverse of :func:`compose_local_poses`: node poses (..., N+1, 3) → local poses (..., N, 3)."""
    nodes = np.asarray(nodes, dtype=np.float64)
    prev, nxt = nodes[..., :-1, :], nodes[..., 1:, :]
    d = nxt[..., :2] - prev[..., :2]
    c, s = np.cos(prev[..., 2]), np.sin(prev[..., 2])
    lx = c * d[..., 0] - s * d[..., 1]
    ly = s * d[..., 0] + c * d[..., 1]
    return np.stack([lx, ly, nxt[..., 2] - prev[..., 2]], -1)
