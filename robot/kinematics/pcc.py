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

import math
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
    any_small = bool(small.any())
    t = np.where(small, 1.0, theta) if any_small else theta  # placeholder where the series is used
    cos_t, sin_t = np.cos(t), np.sin(t)
    one_m_cos = 1.0 - cos_t
    a = one_m_cos / t
    b = sin_t / t
    t_sq = t * t
    da = (t * sin_t - one_m_cos) / t_sq
    db = (t * cos_t - sin_t) / t_sq
    if any_small:
        t2 = theta * theta
        a = np.where(small, theta / 2 - theta * t2 / 24 + theta * t2 * t2 / 720, a)
        b = np.where(small, 1 - t2 / 6 + t2 * t2 / 120, b)
        da = np.where(small, 0.5 - t2 / 8 + t2 * t2 / 144, da)
        db = np.where(small, -theta / 3 + theta * t2 / 30 - theta * t2 * t2 / 840, db)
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
    return _local_poses_and_jacobians(q, geom, jacobians=False)[0]


def local_jacobians(q: np.ndarray, geom: Geometry) -> np.ndarray:
    """J_phy^(i) = ∂X_loc^(i)/∂(q_iL, q_iR): q (..., 2N) → (..., N, 3, 2)."""
    return _local_poses_and_jacobians(q, geom, jacobians=True)[1]


def _local_poses_and_jacobians(q: np.ndarray, geom: Geometry, jacobians: bool) -> tuple[np.ndarray, np.ndarray | None]:
    theta, length = segment_bend_length(q, geom)
    a, b, da, db = arc_terms(theta)
    x_loc = np.stack([length * a, length * b, theta], -1)
    if not jacobians:
        return x_loc, None
    inv_c = 1.0 / geom.c_mm
    # d/dq_L = 0.5 ∂/∂L + (1/c) ∂/∂θ ; d/dq_R = 0.5 ∂/∂L − (1/c) ∂/∂θ
    lda, ldb = length * da * inv_c, length * db * inv_c
    dth = np.broadcast_to(inv_c, theta.shape)
    jl = np.stack(
        [
            np.stack([0.5 * a + lda, 0.5 * a - lda], -1),
            np.stack([0.5 * b + ldb, 0.5 * b - ldb], -1),
            np.stack([dth, -dth], -1),
        ],
        -2,
    )
    return x_loc, jl


def fk_and_jacobian(q: np.ndarray, geom: Geometry) -> tuple[np.ndarray, np.ndarray]:
    """Node poses (N+1, 3) and global J_phy (3N, 2N) of one configuration: the control-loop path.

    Same formulas as :func:`pcc_forward` + :func:`global_jacobian` (tested equal), evaluated on
    plain floats: for one configuration numpy's per-call overhead costs more than the arithmetic.
    """
    qv = np.asarray(q, dtype=np.float64).reshape(-1).tolist()
    n = geom.n_segments
    c_list = geom.c_mm.tolist()
    l0 = geom.length_offset_mm
    poses = [[0.0, 0.0, 0.0]]
    own: list[tuple[float, float, float, float, float]] = []  # world ∂p_j/∂(qL, qR), ∂θ_j/∂q_L
    for i in range(n):
        ql, qr, ci = qv[2 * i], qv[2 * i + 1], c_list[i]
        th = (ql - qr) / ci
        length = l0 + 0.5 * (ql + qr)
        if abs(th) < _SERIES_EPS:
            t2 = th * th
            a = th / 2 - th * t2 / 24 + th * t2 * t2 / 720
            b = 1 - t2 / 6 + t2 * t2 / 120
            da = 0.5 - t2 / 8 + t2 * t2 / 144
            db = -th / 3 + th * t2 / 30 - th * t2 * t2 / 840
        else:
            ct, st = math.cos(th), math.sin(th)
            a, b = (1 - ct) / th, st / th
            da, db = (th * st - (1 - ct)) / (th * th), (th * ct - st) / (th * th)
        lx, ly = length * a, length * b
        inv_c = 1.0 / ci
        jxl, jxr = 0.5 * a + length * da * inv_c, 0.5 * a - length * da * inv_c
        jyl, jyr = 0.5 * b + length * db * inv_c, 0.5 * b - length * db * inv_c
        px, py, phi = poses[-1]
        cp, sp = math.cos(phi), math.sin(phi)
        poses.append([px + cp * lx + sp * ly, py - sp * lx + cp * ly, phi + th])
        own.append((cp * jxl + sp * jyl, cp * jxr + sp * jyr, -sp * jxl + cp * jyl, -sp * jxr + cp * jyr, inv_c))
    J = np.zeros((3 * n, 2 * n))
    for j in range(n):
        oxl, oxr, oyl, oyr, dth = own[j]
        pjx, pjy = poses[j + 1][0], poses[j + 1][1]
        for k in range(j, n):
            rx, ry = poses[k + 1][0] - pjx, poses[k + 1][1] - pjy  # G (p_k − p_j) = (ry, −rx)
            r = 3 * k
            J[r, 2 * j], J[r, 2 * j + 1] = oxl + ry * dth, oxr - ry * dth
            J[r + 1, 2 * j], J[r + 1, 2 * j + 1] = oyl - rx * dth, oyr + rx * dth
            J[r + 2, 2 * j], J[r + 2, 2 * j + 1] = dth, -dth
    return np.array(poses), J


def compose_local_poses(x_loc: np.ndarray, base: np.ndarray | None = None) -> np.ndarray:
    """Chain local poses in SE(2): x_loc (..., N, 3) → node poses (..., N+1, 3), node 0 = base.

    Headings add up (φ_k = φ_0 + Σ θ_j), so the chain is two cumulative sums: each segment's
    displacement R(φ_{j−1}) p_loc_j in the world, then their running total.
    """
    x_loc = np.asarray(x_loc, dtype=np.float64)
    base = np.zeros(3) if base is None else np.asarray(base, dtype=np.float64)
    phi = base[..., 2, None] + np.cumsum(x_loc[..., 2], -1)  # (..., N) headings of nodes 1..N
    phi_prev = np.concatenate([np.broadcast_to(base[..., 2, None], phi[..., :1].shape), phi[..., :-1]], -1)
    c, s = np.cos(phi_prev), np.sin(phi_prev)
    lx, ly = x_loc[..., 0], x_loc[..., 1]
    disp = np.stack([c * lx + s * ly, -s * lx + c * ly], -1)  # R(φ_{j−1}) p_loc_j
    pos = base[..., None, :2] + np.cumsum(disp, -2)
    out = np.empty((*x_loc.shape[:-2], x_loc.shape[-2] + 1, 3))
    out[..., 0, :] = base
    out[..., 1:, :2] = pos
    out[..., 1:, 2] = phi
    return out


def pcc_forward(q: np.ndarray, geom: Geometry) -> np.ndarray:
    """Node poses of the PCC model: q (..., 2N) → (..., N+1, 3), base at the origin."""
    return compose_local_poses(local_poses(q, geom))


def global_jacobian(
    q: np.ndarray, geom: Geometry, poses: np.ndarray | None = None, local_jac: np.ndarray | None = None
) -> np.ndarray:
    """Global J_phy = ∂(x_k, y_k, θ_k)_{k=1..N}/∂q: (2N,) → (3N, 2N), block lower-triangular.

    ∂p_k/∂q_j = R(φ_{j−1}) ∂p_loc_j/∂q_j + G (p_k − p_j) ∂θ_j/∂q_j for j ≤ k, ∂φ_k/∂q_j = ∂θ_j/∂q_j.
    """
    q = np.asarray(q, dtype=np.float64)
    n = geom.n_segments
    poses = pcc_forward(q, geom) if poses is None else poses
    jl = local_jacobians(q, geom) if local_jac is None else local_jac  # (N, 3, 2)
    c, s = np.cos(poses[:-1, 2]), np.sin(poses[:-1, 2])  # R(φ_{j−1}) for j = 1..N
    # world-frame ∂p_j/∂q_j: R = [[c, s], [−s, c]] applied to the local (x, y) rows
    own_x = c[:, None] * jl[:, 0, :] + s[:, None] * jl[:, 1, :]  # (N, 2)
    own_y = -s[:, None] * jl[:, 0, :] + c[:, None] * jl[:, 1, :]
    dth = jl[:, 2, :]  # (N, 2)
    p = poses[1:, :2]
    rel = p[:, None, :] - p[None, :, :]  # (k, j, 2): p_k − p_j
    lower = np.tril(np.ones((n, n)))[:, :, None]  # k ≥ j
    # G (p_k − p_j) = (rel_y, −rel_x)
    jx = (own_x[None] + rel[..., 1, None] * dth[None]) * lower  # (k, j, 2)
    jy = (own_y[None] - rel[..., 0, None] * dth[None]) * lower
    jt = np.broadcast_to(dth[None], (n, n, 2)) * lower
    return np.stack([jx, jy, jt], 1).reshape(3 * n, 2 * n)


def position_rows(n_segments: int) -> np.ndarray:
    """Row indices of the (x, y) components in a 3N pose vector / Jacobian (the DLS subspace)."""
    k = np.arange(n_segments)
    return np.stack([3 * k, 3 * k + 1], -1).reshape(-1)


def relative_local_poses(nodes: np.ndarray) -> np.ndarray:
    """Inverse of :func:`compose_local_poses`: node poses (..., N+1, 3) → local poses (..., N, 3)."""
    nodes = np.asarray(nodes, dtype=np.float64)
    prev, nxt = nodes[..., :-1, :], nodes[..., 1:, :]
    d = nxt[..., :2] - prev[..., :2]
    c, s = np.cos(prev[..., 2]), np.sin(prev[..., 2])
    lx = c * d[..., 0] - s * d[..., 1]
    ly = s * d[..., 0] + c * d[..., 1]
    return np.stack([lx, ly, nxt[..., 2] - prev[..., 2]], -1)
