"""APF + envelope obstacle planner (paper §IV-C): target shapes with the tip held fixed.

The planner keeps its own configuration q_plan and improves it a few projected-gradient
iterations per control step (warm started), in the null space of the tip:

    U(q) = ½ w_restore ‖q − q_nominal‖² + w_repulse Σ_p ½ (1/d_p − 1/d0)²  (d_p < d0)
    Δq = −lr · N_tip ∇U  (clipped to step_mm)  +  tip_gain · J_tip⁺ (tip* − tip(q))

with d_p the clearance of envelope point p (the PCC backbone sampled along each arc,
inflated by half the segment width c_i/2) to the obstacle circle, N_tip = I − J_tip⁺ J_tip
the tip's null-space projector and J_tip the tip rows of the PCC Jacobian. ∇U is taken by
forward differences on a batch (numpy). Each iterate is projected into the rack bounds.
The target handed to the controller is the planned shape's nodes 1..N with the tip
replaced by the fixed tip target (the hard constraint).
"""

from __future__ import annotations

import numpy as np

from robot.config import RobotConfig
from robot.control.config import PlannerConfig
from robot.kinematics import Geometry, RackBounds, global_jacobian, pcc_forward, project_to_bounds
from robot.kinematics.pcc import arc_terms, rotation, segment_bend_length


def envelope_points(q: np.ndarray, geom: Geometry, per_segment: int) -> tuple[np.ndarray, np.ndarray]:
    """PCC backbone points for a batch q (B, 2N): (B, N·S, 2) points and (N·S,) half-widths."""
    q = np.atleast_2d(q)
    theta, length = segment_bend_length(q, geom)  # (B, N)
    nodes = pcc_forward(q, geom)  # (B, N+1, 3)
    u = (np.arange(per_segment) + 1.0) / per_segment  # fractions along each arc (node 0 excluded)
    th_u = theta[..., None] * u  # (B, N, S)
    a, b, _, _ = arc_terms(th_u)
    loc = np.stack([length[..., None] * u * a, length[..., None] * u * b], -1)  # (B, N, S, 2)
    r = rotation(nodes[:, :-1, 2])  # (B, N, 2, 2)
    pts = nodes[:, :-1, None, :2] + np.einsum("bnij,bnsj->bnsi", r, loc)
    half = np.repeat(0.5 * geom.c_mm, per_segment)
    return pts.reshape(q.shape[0], -1, 2), half


class ObstaclePlanner:
    """Target node positions (N, 2) that avoid a circular obstacle with the tip held at ``tip_target``."""

    def __init__(self, robot_cfg: RobotConfig, cfg: PlannerConfig, q_nominal: np.ndarray, radius_mm: float) -> None:
        self.geom = Geometry.from_config(robot_cfg)
        self.bounds = RackBounds.from_config(robot_cfg)
        self.cfg = cfg
        self.q_nom = np.asarray(q_nominal, dtype=np.float64).copy()
        self.q = self.q_nom.copy()
        self.radius = float(radius_mm)
        self.tip_target = pcc_forward(self.q_nom, self.geom)[-1, :2].copy()
        self.n = self.geom.n_segments

    def potential(self, q: np.ndarray, obstacle: tuple[float, float] | None) -> np.ndarray:
        """U for a batch q (B, 2N) → (B,)."""
        c = self.cfg
        q = np.atleast_2d(q)
        u = 0.5 * c.w_restore * np.sum((q - self.q_nom) ** 2, -1)
        if obstacle is None:
            return u
        pts, half = envelope_points(q, self.geom, c.samples_per_segment)
        d = np.hypot(pts[..., 0] - obstacle[0], pts[..., 1] - obstacle[1]) - self.radius - half
        d = np.maximum(d, c.min_clearance_mm)
        rep = np.where(d < c.d0_mm, 0.5 * (1.0 / d - 1.0 / c.d0_mm) ** 2, 0.0)
        return u + c.w_repulse * c.d0_mm**2 * rep.sum(-1)

    def clearance(self, q: np.ndarray, obstacle: tuple[float, float]) -> float:
        pts, half = envelope_points(q, self.geom, self.cfg.samples_per_segment)
        return float(np.min(np.hypot(pts[0, :, 0] - obstacle[0], pts[0, :, 1] - obstacle[1]) - self.radius - half))

    def plan(self, obstacle: tuple[float, float] | None) -> np.ndarray:
        """A few iterations from the previous plan; returns target positions of nodes 1..N (N, 2)."""
        c = self.cfg
        m = 2 * self.n
        h = 1e-3
        for _ in range(c.iters):
            batch = np.repeat(self.q[None], m + 1, 0)
            batch[1 + np.arange(m), np.arange(m)] += h
            u = self.potential(batch, obstacle)
            grad = (u[1:] - u[0]) / h
            nodes = pcc_forward(self.q, self.geom)
            jt = global_jacobian(self.q, self.geom, nodes)[3 * (self.n - 1) : 3 * (self.n - 1) + 2]
            jp = np.linalg.pinv(jt)
            null = np.eye(m) - jp @ jt
            dq = -c.lr * (null @ grad)
            big = np.max(np.abs(dq))
            if big > c.step_mm:
                dq *= c.step_mm / big
            dq += c.tip_gain * (jp @ (self.tip_target - nodes[-1, :2]))
            q_new = project_to_bounds(self.q + dq, self.bounds)
            if np.all(np.isfinite(q_new)):
                self.q = q_new
        target = pcc_forward(self.q, self.geom)[1:, :2].copy()
        target[-1] = self.tip_target
        return target
