"""The one shape controller (paper §III-C, SPEC §7) for PHY, PURE_NN, HYBRID and any ablation.

One step, given the newest vision node poses (with their capture time), the controller's
own current and previous commands, and the target node positions P* (N, 2):

1. vision: reject jumps, fill at most ``max_missing_nodes`` unseen nodes from PCC, hold when
   the stream is stale (:mod:`robot.control.safety`);
2. J_phy,P: the position rows of the PCC global Jacobian at q_t (or chained on the vision
   poses, ``control.jphy_at``);
3. with a model: J_net,P through the network + FK layer (:mod:`robot.control.jnet`) and the
   gate β; fusion "paper": J_fused = B_β J_phy,P + (I − B_β) J_net,P with B_β = diag of the
   translational β's; fusion "output": J_fused = ∂P(ΔX_hybrid)/∂Δq (residual ablation);
   "auto" picks "output" only for additive (residual) models. Without a model (PHY):
   J_fused = J_phy,P (β ≡ 1);
4. latency compensation P = P_vision + J_fused q̇ Δt_delay with Δt_delay = frame age + extra;
5. the step: min ‖W½(J Δq − e)‖² + λ‖Δq‖² with the Gaussian node weight W peaked at the worst
   node and λ growing as σ_min(W½J) falls below σ0, solved by the one shared solver
   (:mod:`robot.control.solver`): ``control.solver.kind: qp`` with the rack range, the linearised
   coupling bounds and the rate limit inside the step, ``dls`` the paper's closed form; the step's
   size is bounded by the trust region's radius (:mod:`robot.control.trust`: ρ = realised / predicted
   error reduction on the frames; the loop holds where its model keeps being wrong);
6. q_cmd = project_command(q_t + step, q_t): rate limit and rack bounds, always (the safety net;
   the step reports whether it changed the command, ``safety_net``, and the racks at a bound).

Faults never produce an unclamped command: the fallback is J_phy, then hold (q_cmd = q_t).
Shapes: q (2N,), poses (N+1, 3) node 0 = base, target (N, 2) nodes 1..N; mm, rad.
"""

from __future__ import annotations

import collections
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from robot.config import RobotConfig
from robot.control.config import ControlConfig
from robot.control.safety import fill_poses, jacobian_ok
from robot.control.solver import StepSolver, dls_step
from robot.control.sources import JacobianSource, JacobianState, PhySource, build_source, net_source
from robot.control.trust import TrustRegion
from robot.kinematics import (
    Geometry,
    InfeasibleCommandError,
    RackBounds,
    fk_and_jacobian,
    global_jacobian,
    local_poses,
    position_rows,
    project_with_report,
    segment_bend_length,
)
from robot.types import Event


@dataclass
class StepDiagnostics:
    """What one control step reports besides the command."""

    mode: str = "normal"  # normal | fallback_phy | hold
    beta: np.ndarray | None = None  # (N, 3) gate (None for PHY: β ≡ 1)
    cond: float = float("nan")  # cond(J_fused) actually used
    lam: float = float("nan")  # DLS damping used
    worst_node: int = -1  # 1..N, the Gaussian weight's peak
    e_vision_mm: float = float("nan")  # mean node error of the latency-compensated estimate
    frame_age_ms: float = float("nan")
    compute_ms: float = 0.0
    solver: str = ""  # dls | qp | qp_infeasible (the step fell back to the DLS step)
    safety_net: bool = False  # project_command changed the proposed command by more than solver.net_tol_mm
    net_change_mm: float = 0.0  # max |change| the safety net made to the proposal
    n_at_limit: int = 0  # racks of the sent command within solver.at_limit_mm of a bound
    trust_mm: float = float("nan")  # the trust region's radius this step bounded the proposal with (mm per step)
    rho: float = float("nan")  # realised / predicted error reduction the frame of this step gave (NaN: not evaluated)
    events: list[Event] = field(default_factory=list)
    jacobian: np.ndarray | None = None  # (2N, 2N) the position Jacobian the step used (after any fallback)


@dataclass
class ControlOutput:
    q_cmd: np.ndarray  # (2N,) the command to send (already projected)
    diag: StepDiagnostics


class ShapeController:
    """Vision-feedback shape controller around one Jacobian source (:mod:`robot.control.sources`).

    ``source`` is a :class:`~robot.control.sources.JacobianSource` (PHY, a network of a given
    kind/fusion, the twin's oracle, MODEL_LESS); for convenience a model (anything with
    ``forward(s: (B, N, 15)) -> ModelOutput``) is wrapped with ``control.jnet``'s kind/fusion,
    and None means PHY (β ≡ 1, J_phy only). ``name`` labels the results.
    """

    def __init__(
        self, robot_cfg: RobotConfig, cfg: ControlConfig, model: Any | None = None, name: str = "PHY",
        control_hz: float = 50.0, source: JacobianSource | None = None,
    ) -> None:
        self.robot_cfg, self.cfg, self.name = robot_cfg, cfg, name
        self.geom = Geometry.from_config(robot_cfg)
        self.bounds = RackBounds.from_config(robot_cfg)
        self.n = self.geom.n_segments
        self.rate = float(robot_cfg.rate_limit_mm)
        self.control_hz = float(control_hz)
        self.rows = position_rows(self.n)
        self.solver = StepSolver(cfg.solver.kind, self.bounds, self.rate)
        self.trust = TrustRegion(cfg.solver.trust, self.rate)
        if isinstance(model, JacobianSource):
            model, source = None, model
        if source is not None and model is not None:
            raise ValueError("give a model or a Jacobian source, not both")
        if source is None:
            source = net_source(model, cfg) if model is not None else PhySource()
        self.source = source
        self.model = getattr(source, "model", None)
        self.jnet = getattr(source, "jnet", None)  # the network evaluator (None without a network)
        self.fusion = source.fusion
        self.q = np.zeros(2 * self.n)
        self.q_prev = np.zeros(2 * self.n)
        self.node_gain = np.ones(self.n)  # extra per-node weight multiplying W (e.g. a held tip)
        self._last_poses: np.ndarray | None = None
        self._last_t_ns: int | None = None
        self._stale = False
        self._candidate: np.ndarray | None = None
        self._degraded = False
        self._history: collections.deque[tuple[int, np.ndarray]] = collections.deque(maxlen=64)
        self._q_start = self.q.copy()
        self._fresh = False  # this step accepted a new frame (the trust region judges the last steps on it)

    # ------------------------------------------------------------------ state

    def reset(self, q0: np.ndarray, q_prev: np.ndarray | None = None) -> None:
        """Start from command q0 (what the robot holds now); Δq_hist = q0 − q_prev (default 0)."""
        q0 = np.asarray(q0, dtype=np.float64).reshape(-1)
        if q0.shape[0] != 2 * self.n or not np.all(np.isfinite(q0)):
            raise ValueError(f"q0 must be {2 * self.n} finite values")
        self.q = q0.copy()
        self.q_prev = q0.copy() if q_prev is None else np.asarray(q_prev, dtype=np.float64).reshape(-1).copy()
        self._last_poses, self._last_t_ns, self._stale = None, None, False
        self._candidate = None
        self._degraded = False
        self._history.clear()
        self._q_start = self.q.copy()
        self._fresh = False
        self.trust.reset()
        self.source.reset(self.q)

    # ------------------------------------------------------------------ step

    def step(
        self, poses: np.ndarray | None, t_capture_ns: int | None, t_now_ns: int, target: np.ndarray,
    ) -> ControlOutput:
        """One control step. ``poses`` None (no new frame) reuses the last accepted frame."""
        t0 = time.perf_counter()
        d = StepDiagnostics()
        try:
            q_cmd = self._step(poses, t_capture_ns, t_now_ns, np.asarray(target, dtype=np.float64), d)
        except InfeasibleCommandError as e:
            q_cmd = self._hold(d, t_now_ns, "infeasible", str(e))
        except (np.linalg.LinAlgError, FloatingPointError, ValueError) as e:
            q_cmd = self._hold(d, t_now_ns, "error", f"{type(e).__name__}: {e}")
        self.q_prev, self.q = self.q, q_cmd
        self._history.append((int(t_now_ns), q_cmd.copy()))
        d.n_at_limit = int(np.count_nonzero(self.bounds.at_limit(q_cmd, self.cfg.solver.at_limit_mm)))
        d.compute_ms = (time.perf_counter() - t0) * 1e3
        return ControlOutput(q_cmd.copy(), d)

    def _hold(self, d: StepDiagnostics, t_ns: int, reason: str, detail: str = "") -> np.ndarray:
        d.mode = "hold"
        d.events.append(Event(int(t_ns), "hold", {"reason": reason, "detail": detail, "controller": self.name}))
        return self.q.copy()

    def _jumps(self, a: np.ndarray, b: np.ndarray | None) -> bool:
        """True when some node seen in both pose sets moved more than max_pose_jump_mm."""
        if b is None:
            return False
        both = np.isfinite(a[:, :2]).all(1) & np.isfinite(b[:, :2]).all(1)
        if not both.any():
            return False
        return bool(np.linalg.norm(a[both, :2] - b[both, :2], axis=1).max() > self.cfg.safety.max_pose_jump_mm)

    def _accept_frame(self, poses: np.ndarray | None, t_capture_ns: int | None, t_ns: int, d: StepDiagnostics) -> bool:
        s = self.cfg.safety
        self._fresh = False
        if poses is not None and t_capture_ns is not None:
            poses = np.asarray(poses, dtype=np.float64).reshape(self.n + 1, 3)
            jump = self._jumps(poses, self._last_poses)
            if jump and self._candidate is not None and not self._jumps(poses, self._candidate):
                jump = False  # two consecutive frames agree: the robot really is there
            if jump:
                self._candidate = poses
                d.events.append(Event(int(t_ns), "vision_jump", {"controller": self.name}))
            elif self._last_t_ns is None or t_capture_ns >= self._last_t_ns:
                fresh = self._last_t_ns is None or t_capture_ns > self._last_t_ns
                self._last_poses, self._last_t_ns, self._candidate = poses, int(t_capture_ns), None
                self._fresh = fresh
                if fresh:
                    self.source.observe(poses[1:, :2].reshape(-1), self.command_reflected(int(t_capture_ns)))
        if self._last_poses is None or self._last_t_ns is None:
            return False
        age_ms = (t_ns - self._last_t_ns) / 1e6
        d.frame_age_ms = age_ms
        if age_ms > s.stale_ms:
            if not self._stale:
                d.events.append(Event(int(t_ns), "camera_stale", {"age_ms": age_ms, "controller": self.name}))
            self._stale = True
            return False
        if self._stale:
            d.events.append(Event(int(t_ns), "camera_resumed", {"age_ms": age_ms, "controller": self.name}))
            self._stale = False
        return True

    def jphy(self, q: np.ndarray, filled: np.ndarray) -> np.ndarray:
        """J_phy,P (2N, 2N) at PCC(q) (``jphy_at: command``; the scalar one-configuration path,
        ≈ 5× faster than the batched one for N = 5 and tested equal) or on the vision poses."""
        if self.cfg.jphy_at == "command":
            return fk_and_jacobian(q, self.geom)[1][self.rows]
        return global_jacobian(q, self.geom, filled)[self.rows]

    def jacobians(self, filled: np.ndarray, d: StepDiagnostics, t_ns: int = 0) -> np.ndarray:
        """J_fused (2N, 2N) at the current command and filled vision poses (sets d.beta, d.mode)."""
        q = self.q
        j_phy = self.jphy(q, filled)
        if self.source.is_phy:
            return j_phy
        res = self.source.jacobian(JacobianState(q, self.q_prev, filled, j_phy, self.geom))
        d.beta = res.beta
        if res.fault:
            d.mode = "fallback_phy"
            d.events.append(Event(int(t_ns), "net_invalid", {"controller": self.name}))
            return j_phy
        return res.j

    def _step(
        self, poses: np.ndarray | None, t_capture_ns: int | None, t_ns: int, target: np.ndarray, d: StepDiagnostics
    ) -> np.ndarray:
        if not self._accept_frame(poses, t_capture_ns, t_ns, d):
            return self._hold(d, t_ns, "no_fresh_frame")
        filled = self._filled_poses(t_ns, d)
        if filled is None:
            return self._hold(d, t_ns, "vision_missing")
        target = target.reshape(self.n, 2)
        if not np.all(np.isfinite(target)):
            return self._hold(d, t_ns, "bad_target")
        j = self._checked_jacobian(filled, d, t_ns)
        if j is None:
            return self._hold(d, t_ns, "jacobian_nonfinite")
        e_step, worst = self._step_error(filled, target, j, t_ns, d)
        return self._solve_step(j, e_step, worst, target, t_ns, d)

    def _filled_poses(self, t_ns: int, d: StepDiagnostics) -> np.ndarray | None:
        """The accepted frame's poses with unseen nodes filled (``safety.fill``); None: too few seen (hold).
        Reports a change of the degraded state (more than ``max_missing_nodes`` unseen) as an event."""
        s = self.cfg.safety
        # arc lengths of the command the frame shows (bends are what PCC mispredicts, lengths are not)
        lengths = None
        if s.fill == "bridge":
            lengths = segment_bend_length(self.command_reflected(self._last_t_ns), self.geom)[1]
        filled, missing = fill_poses(self._last_poses, local_poses(self.q, self.geom), lengths)
        if self.n - missing < s.min_seen_nodes:
            return None
        degraded = missing > s.max_missing_nodes
        if degraded != self._degraded:
            kind = "vision_missing" if degraded else "vision_recovered"
            d.events.append(Event(int(t_ns), kind, {"missing": missing, "controller": self.name}))
            self._degraded = degraded
        return filled

    def _checked_jacobian(self, filled: np.ndarray, d: StepDiagnostics, t_ns: int) -> np.ndarray | None:
        """J_fused, falling back to J_phy where it is singular (sets d.cond, d.jacobian); None: non-finite (hold)."""
        s = self.cfg.safety
        j = self.jacobians(filled, d, t_ns)
        ok, cond = jacobian_ok(j, s)
        if not ok:
            d.events.append(Event(int(t_ns), "jacobian_singular", {"cond": cond, "controller": self.name}))
            if not self.source.is_phy and d.mode != "fallback_phy":
                d.mode = "fallback_phy"
                j = self.jphy(self.q, filled)
                ok, cond = jacobian_ok(j, s)
            if not np.all(np.isfinite(j)):
                return None
        d.cond = cond
        d.jacobian = j
        return j

    def _step_error(
        self, filled: np.ndarray, target: np.ndarray, j: np.ndarray, t_ns: int, d: StepDiagnostics
    ) -> tuple[np.ndarray, int]:
        """The error the step closes (2N,), per node clipped to ``dls.e_clip_mm``, and the worst node (0-based):
        target minus the latency-compensated vision estimate P = P_vision + J q̇ Δt (sets d.e_vision_mm, d.worst_node)."""
        cfg = self.cfg
        p = filled[1:, :2].reshape(-1)
        if cfg.latency.enabled:
            p = p + j @ self.motion_since_frame(t_ns)
        e = (target.reshape(-1) - p).reshape(self.n, 2)
        en = np.linalg.norm(e, axis=1)
        d.e_vision_mm = float(en.mean())
        k = int(np.argmax(en))
        d.worst_node = k + 1
        scale = np.minimum(1.0, cfg.dls.e_clip_mm / np.maximum(en, 1e-12))
        return (e * scale[:, None]).reshape(-1), k

    def _solve_step(
        self, j: np.ndarray, e_step: np.ndarray, k: int, target: np.ndarray, t_ns: int, d: StepDiagnostics
    ) -> np.ndarray:
        """Gain and smoothing, the weights and damping, the trust region, the solve, then the safety net."""
        cfg, c = self.cfg, self.cfg.dls
        gain = c.gain_near + (c.gain - c.gain_near) * min(1.0, d.e_vision_mm / c.e_gain_mm)
        a, b = (1.0 - c.smoothing) * gain, c.smoothing * (self.q - self.q_prev)
        w, lam = self.weights_and_damping(j, k, d)
        if self._fresh:  # step acceptance: did the frame show the reduction the model promised?
            d.rho = self.trust.observe(self._last_poses[1:, :2].reshape(-1), self.command_reflected(self._last_t_ns),
                                       j, target)
        d.trust_mm = self.trust.step_limit()
        if d.trust_mm <= 0.0:  # the trust region holds: the model was wrong even for its smallest steps
            d.solver = "trust_hold"  # back to where the rejected probe started (rate-limited, in bounds), then stay
            back = self.q if self.trust.retreat is None else self.trust.retreat
            net = project_with_report(back, self.q, self.bounds, self.rate, cfg.solver.net_tol_mm)
            return net.q
        sol = self.solver.solve(j, e_step, w, lam, self.q, a, b, d.trust_mm)
        d.solver = sol.status
        if not np.all(np.isfinite(sol.dq)):
            return self._hold(d, t_ns, "dq_nonfinite")
        net = project_with_report(self.q + a * sol.dq + b, self.q, self.bounds, self.rate, cfg.solver.net_tol_mm)
        d.safety_net, d.net_change_mm = net.changed, net.change_mm
        return net.q

    def motion_since_frame(self, t_ns: int) -> np.ndarray:
        """q̇ Δt_delay: the command motion the current frame cannot show yet (2N,)."""
        lat = self.cfg.latency
        last = t_ns if self._last_t_ns is None else self._last_t_ns  # a frame captured at t = 0 is one too
        age_ms = min(max(t_ns - last, 0) / 1e6 + lat.extra_ms, lat.max_ms)
        if lat.mode == "taylor":
            return (self.q - self.q_prev) * self.control_hz * (age_ms / 1e3)
        # a command sent at t reaches the plant over the next control period: the frame shows
        # the commands sent at least one period (plus the servo lag) before its capture
        return self.q - self._command_before(t_ns - age_ms * 1e6 - 1e9 / self.control_hz)

    def _command_before(self, t_ref: float) -> np.ndarray:
        """The newest command sent at or before ``t_ref`` (ns); the start command before any."""
        for t_sent, q_sent in reversed(self._history):
            if t_sent <= t_ref + 1.0:
                return q_sent
        return self._q_start

    def command_reflected(self, t_capture_ns: int) -> np.ndarray:
        """The command a frame captured at ``t_capture_ns`` shows (the latency model above)."""
        lat = self.cfg.latency
        return self._command_before(t_capture_ns - lat.extra_ms * 1e6 - 1e9 / self.control_hz)

    def node_weights(self, worst: int) -> np.ndarray:
        """Gaussian weight over nodes 1..N peaked at ``worst`` (0-based), with a floor: (N,)."""
        c = self.cfg.dls
        k = np.arange(self.n)
        g = np.exp(-0.5 * ((k - worst) / c.gauss_sigma_nodes) ** 2)
        return (c.weight_floor + (1.0 - c.weight_floor) * g) * self.node_gain

    def weights_and_damping(self, j: np.ndarray, worst: int, d: StepDiagnostics | None = None) -> tuple[np.ndarray, float]:
        """Row weights w (2N,) of the Gaussian node weight and the adaptive damping
        λ = λ_min + λ_max(1 − σ_min(W½J)/σ0)² when σ_min < σ0 (Nakamura-style), else λ_min."""
        c = self.cfg.dls
        w = np.repeat(self.node_weights(worst), 2)
        sw = np.sqrt(w)[:, None] * j
        smin = float(np.linalg.svd(sw, compute_uv=False)[-1])
        lam = c.lambda_min
        if smin < c.sigma0:
            lam += c.lambda_max * (1.0 - smin / c.sigma0) ** 2
        if d is not None:
            d.lam = lam
        return w, lam

    def dls(self, j: np.ndarray, e: np.ndarray, worst: int, d: StepDiagnostics | None = None) -> np.ndarray:
        """The paper's adaptive weighted DLS step, unconstrained: Δq = (JᵀWJ + λI)⁻¹ JᵀW e."""
        w, lam = self.weights_and_damping(j, worst, d)
        return dls_step(j, e, w, lam)


def controller_for(
    jacobian: str, name: str, robot_cfg: RobotConfig, cfg: ControlConfig, control_hz: float = 50.0, *,
    bench: Any | None = None, model: Any | None = None, kind: str | None = None, fusion: str | None = None,
) -> ShapeController:
    """The controller of one ``evaluate.controllers`` spec: its Jacobian source (phy | net | oracle |
    model_less, :func:`robot.control.sources.build_source`) in the one controller. ``kind`` and
    ``fusion`` override ``control.jnet``'s for a network; ``bench`` is needed by the oracle (twin)."""
    src = build_source(jacobian, cfg, Geometry.from_config(robot_cfg), model=model, kind=kind, fusion=fusion,
                       bench=bench)
    return ShapeController(robot_cfg, cfg, name=name, control_hz=control_hz, source=src)
