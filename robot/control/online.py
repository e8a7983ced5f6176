"""Online Jacobian estimation from observed motion: which frame pairs carry information, and two estimators.

Both no-training baselines (docs/control.md → MODEL_LESS, PHY-KF) learn from pairs of accepted
camera frames: Δp (node positions) against Δq (the commands those frames reflect, by the
controller's latency model). Most pairs a tracking loop produces carry little: the robot moves
less than its actuation's play, or less than the camera noise and the near-neutral slip move
the nodes anyway. :class:`MotionPairs` keeps only the informative ones:

* **partial or stale frames**: a frame with an unseen node, or one identical to the previous
  (a repeated frame), breaks the chain; so does a gap of more than ``max_gap_steps`` control
  steps since the last frame (a stalled camera: the pair would span unknown drift);
* **actuation dead-band**: Δq is taken through a play (backlash) operator of width
  ``backlash_mm`` on the quantised command, so a rack reversing inside its play moves nothing;
* **measurement dead-band**: a pair is used only where the motion PCC predicts for it exceeds
  ``deadband_z`` × the noise of a frame-pair displacement at some node. That noise is derived
  from the actuation model, not set by eye: camera noise ``vision_sd_mm`` in both frames plus
  the change over one frame period of the near-neutral slip (E5: translation and curvature
  slip, gated by exp(−(θ/width)²), AR(1) with its correlation time), accumulated along the chain;
  a used pair's weight also counts the frames' timing jitter (relative to the frame period) times
  its motion, so a fast pair is not trusted beyond what its timing supports;
* **glitches**: a node moving more than ``max_dp_mm`` within one pair.

The actuation numbers come from ``sim.plant`` (the robot's model, which ``system_id`` identifies
from the robot's own data), resolved where a controller is built (:func:`robot.experiments.registry.control_with_actuation`).

Estimators (each a few 10×10 operations per informative pair):

* :class:`DirectionalRls` (MODEL_LESS) — the whole J, recursive least squares weighted by the
  per-node noise, with *directional* forgetting: only the information along the direction a
  pair excites is discounted, so the forgetting follows the excitation (no covariance windup
  while the loop rests; unexcited directions keep their estimate);
* :class:`ConfigKalman` (PHY-KF) — a Kalman filter on the correction D of J = J_phy(q) + D with a
  zero-mean prior whose memory decays with the distance travelled in rack space (an error learnt
  at one configuration says less about far ones), and a bound on each update's size.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from robot.kinematics import Geometry, pcc_forward
from robot.kinematics.pcc import segment_bend_length


@dataclasses.dataclass(frozen=True)
class Actuation:
    """What hides a small motion: the robot's play, quantisation and near-neutral slip (``sim.plant``),
    the camera's frame period and the per-axis noise of one vision node position."""

    backlash_mm: float  # sim.plant.actuators.backlash_mm (0 where the actuators are off)
    quantum_mm: float  # sim.plant.actuators.quantum_mm
    slip_mm: float  # sim.plant.neutral_slip.translation_mm (0 where E5 is off)
    slip_curvature_rad: float  # sim.plant.neutral_slip.curvature_rad
    slip_width_rad: float  # sim.plant.neutral_slip.width_rad
    slip_correlation_s: float  # sim.plant.neutral_slip.correlation_s
    frame_s: float  # 1 / camera.fps
    timing_rel: float  # sim.capture.latency_jitter_ms / frame period: relative uncertainty of a pair's span
    vision_sd_mm: float  # control.model_less.vision_sd_mm (measured; docs/control.md)


@dataclasses.dataclass
class Pair:
    """One informative frame pair."""

    dp: np.ndarray  # (2N,) observed node displacement
    dq: np.ndarray  # (2N,) rack displacement after quantisation and play
    dp_pcc: np.ndarray  # (2N,) PCC's prediction of dp (finite difference, not linearised)
    sd: np.ndarray  # (N,) sd of dp per node and axis (mm): noise, and the timing jitter × the motion


def pair_noise_sd(q: np.ndarray, geom: Geometry, act: Actuation) -> np.ndarray:
    """Per node and axis, the sd (mm) of a frame-pair displacement the robot did not command (N,).

    Vision: two independent frames, 2σ_v². Slip: each segment i shifts laterally by
    slack_i·(t ξ₀ + L_i κ ξ₁ / 2) (slack_i = exp(−(θ_i/w)²), ξ AR(1) of unit variance), which
    every distal node shares; over one frame period an AR(1) state changes with variance
    2(1 − ρ), ρ = exp(−Δt/τ). The lateral shift splits over two axes: half of it per axis."""
    theta, length = segment_bend_length(np.asarray(q, dtype=np.float64), geom)
    var = np.full(geom.n_segments, 2.0 * act.vision_sd_mm**2)
    if act.slip_mm > 0 or act.slip_curvature_rad > 0:
        slack = np.exp(-((theta / act.slip_width_rad) ** 2))
        seg = slack**2 * (act.slip_mm**2 + (0.5 * length * act.slip_curvature_rad) ** 2)
        rho = math.exp(-act.frame_s / act.slip_correlation_s) if act.slip_correlation_s > 0 else 0.0
        var = var + 0.5 * 2.0 * (1.0 - rho) * np.cumsum(seg)
    return np.sqrt(var)


class MotionPairs:
    """Turns accepted frames into informative pairs (:class:`Pair`); ``counts`` says why others were not."""

    def __init__(self, geom: Geometry, act: Actuation, deadband_z: float, max_gap_steps: int,
                 max_dp_mm: float) -> None:
        self.geom, self.act = geom, act
        self.z, self.max_gap, self.max_dp = float(deadband_z), int(max_gap_steps), float(max_dp_mm)
        self.counts: dict[str, int] = {}
        self.reset(None)

    def reset(self, q0: np.ndarray | None) -> None:
        self._play = None if q0 is None else self._quantise(np.asarray(q0, dtype=np.float64))
        self._last: tuple[np.ndarray, np.ndarray] | None = None  # (positions, play state)
        self._steps_since = 0
        self.counts = {k: 0 for k in ("used", "partial", "repeated", "gap", "deadband", "jump")}

    def tick(self) -> None:
        """One control step passed (the controller asked for J)."""
        self._steps_since += 1

    def _quantise(self, q: np.ndarray) -> np.ndarray:
        a = self.act.quantum_mm
        return np.round(q / a) * a if a > 0 else q.copy()

    def _through_play(self, q: np.ndarray) -> np.ndarray:
        """Rack position after the play: it follows the command only once the play is taken up."""
        qq = self._quantise(q)
        if self._play is None:
            self._play = qq.copy()
        half = 0.5 * self.act.backlash_mm
        self._play = np.clip(self._play, qq - half, qq + half)
        return self._play.copy()

    def observe(self, positions: np.ndarray, q_ref: np.ndarray) -> Pair | None:
        """An accepted frame's node positions (2N,) (NaN where unseen) and the command it reflects."""
        p = np.asarray(positions, dtype=np.float64).reshape(-1)
        q = np.asarray(q_ref, dtype=np.float64).reshape(-1)
        gap, self._steps_since = self._steps_since, 0
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
            self.counts["partial"] += 1
            self._last = None  # a gap: the next pair would span unknown motion
            return None
        r = self._through_play(q)
        last, self._last = self._last, (p, r)
        if last is None:
            return None
        if np.array_equal(p, last[0]):
            self.counts["repeated"] += 1
            self._last = last
            return None
        if gap > self.max_gap:
            self.counts["gap"] += 1
            return None
        dp, dq = p - last[0], r - last[1]
        if np.max(np.linalg.norm(dp.reshape(-1, 2), axis=1)) > self.max_dp:
            self.counts["jump"] += 1
            return None
        dp_pcc = self._pcc(r) - self._pcc(last[1])
        sd = pair_noise_sd(q, self.geom, self.act)
        moved = np.linalg.norm(dp_pcc.reshape(-1, 2), axis=1)
        if not np.any(moved >= self.z * math.sqrt(2.0) * sd):
            self.counts["deadband"] += 1
            return None
        self.counts["used"] += 1
        # the frames' timing jitter makes the motion a pair spans uncertain in proportion to it
        return Pair(dp, dq, dp_pcc, np.sqrt(sd**2 + 0.5 * (self.act.timing_rel * moved) ** 2))

    def _pcc(self, q: np.ndarray) -> np.ndarray:
        return pcc_forward(q, self.geom)[1:, :2].reshape(-1)


def _row_weights(sd: np.ndarray) -> np.ndarray:
    """(N,) per-node sd → (2N,) inverse variances of the rows x_1, y_1, ..., x_N, y_N."""
    return np.repeat(1.0 / sd**2, 2)


class DirectionalRls:
    """Weighted RLS of a (2N, 2N) matrix from (Δp, Δq) pairs with directional forgetting.

    Information form, one information matrix Λ_k per node (its two rows share a noise sd):
    forgetting removes the fraction 1 − λ of the information along the pair's direction only,
    Λ ← Λ − (1 − λ) Λφφᵀ Λ / φᵀΛφ (Kulhavý's directional forgetting), then Λ ← Λ + φφᵀ/σ_k²
    and J_k ← J_k + (Δp_k − J_k φ) (Λ⁻¹φ/σ_k²)ᵀ. Λ starts at I/prior_sd² (the initial estimate
    counts as that much evidence); ``evidence`` (2N,) is the information gained per column
    in units of that prior."""

    def __init__(self, j0: np.ndarray, prior_sd: float, forgetting: float) -> None:
        m = j0.shape[1]
        self.n = j0.shape[0] // 2
        self.j = np.asarray(j0, dtype=np.float64).copy()
        self.lam0 = np.eye(m) / prior_sd**2
        self.info = np.repeat(self.lam0[None], self.n, axis=0)
        self.forgetting = float(forgetting)

    def update(self, dp: np.ndarray, dq: np.ndarray, sd: np.ndarray) -> None:
        w = 1.0 / sd**2
        for k in range(self.n):
            lam = self.info[k]
            lphi = lam @ dq
            mu = float(dq @ lphi)
            if mu > 0 and self.forgetting < 1.0:
                lam = lam - (1.0 - self.forgetting) * np.outer(lphi, lphi) / mu
            lam = lam + w[k] * np.outer(dq, dq)
            self.info[k] = 0.5 * (lam + lam.T)
            gain = np.linalg.solve(self.info[k], dq) * w[k]
            rows = slice(2 * k, 2 * k + 2)
            self.j[rows] += np.outer(dp[rows] - self.j[rows] @ dq, gain)

    def evidence(self) -> np.ndarray:
        """Per column: information gained beyond the prior, in prior units (mean over nodes) (2N,)."""
        d = np.diagonal(self.info, axis1=1, axis2=2) - np.diag(self.lam0)[None]
        return np.maximum(d.mean(0), 0.0) / np.diag(self.lam0)


class ConfigKalman:
    """Kalman filter on D (2N, 2N) in Δp − Δp_PCC = D Δq + noise, prior D ~ N(0, prior_sd² I).

    With rack travel (:meth:`relax`, every frame) the state relaxes toward the prior:
    a = exp(−‖Δq‖/memory_mm), D ← a D, P ← a² P + (1 − a²) P₀ (an Ornstein–Uhlenbeck prior in
    configuration space: no drift at rest, no windup, and without evidence D returns to 0).
    Each node's rows share one covariance P_k and its noise sd; an update larger than
    ``max_step`` (Frobenius, mm/mm) is scaled down to it (consecutive estimates stay close)."""

    def __init__(self, m: int, prior_sd: float, memory_mm: float, max_step: float) -> None:
        self.n = m // 2
        self.d = np.zeros((m, m))
        self.p0 = np.eye(m) * prior_sd**2
        self.cov = np.repeat(self.p0[None], self.n, axis=0)
        self.memory_mm, self.max_step = float(memory_mm), float(max_step)

    def relax(self, travel_mm: float) -> None:
        """The racks travelled ``travel_mm`` (every frame, informative or not): relax toward the prior."""
        a = math.exp(-travel_mm / self.memory_mm)
        self.d *= a
        self.cov = a * a * self.cov + (1.0 - a * a) * self.p0[None]

    def update(self, y: np.ndarray, dq: np.ndarray, sd: np.ndarray) -> None:
        """One informative pair: y = Δp − Δp_PCC against the rack motion Δq, noise sd per node (N,)."""
        step = np.zeros_like(self.d)
        for k in range(self.n):
            pk = self.cov[k]
            pphi = pk @ dq
            gain = pphi / (float(dq @ pphi) + sd[k] ** 2)
            rows = slice(2 * k, 2 * k + 2)
            step[rows] = np.outer(y[rows] - self.d[rows] @ dq, gain)
            pk = pk - np.outer(gain, pphi)
            self.cov[k] = 0.5 * (pk + pk.T)
        norm = float(np.linalg.norm(step))
        if norm > self.max_step:
            step *= self.max_step / norm
        self.d += step
