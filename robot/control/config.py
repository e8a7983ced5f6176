"""Typed params of the controller (``control:``), SPEC §7 / paper §III-C.

Every knob of the one controller lives here with its unit; :func:`control_config` reads it
from params.yaml through :mod:`robot.config`. See docs/control.md.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

from robot.config import ParamsError, load_section
from robot.control.online import Actuation


@dataclasses.dataclass(frozen=True)
class JnetConfig:
    """How J_net is extracted from the network (through the FK layer); docs/control.md.

    ``kind`` one_step (the paper's ∂P(ΔX)/∂Δq_cmd) or steady (Δq_cmd and Δq_hist of the
    perturbed rack moved together: the displacement per unit command in steady motion);
    ``fusion`` paper (B_β J_phy + (I − B_β) J_net), output (the Jacobian of the fused output
    ΔX_hybrid, ∂β/∂Δq included) or auto (output for additive models only). A controller of
    the evaluate registry overrides kind and fusion; scheme/ε are per kind. ``backend``
    (no code default: params.yaml) runs the FD batch's network through the torch module
    (``torch``, the reference; ``jit`` applies) or through the same network in numpy on
    weights exported at controller build (``numpy_float32`` / ``numpy_float64``,
    :mod:`robot.model.numpy_net`; only for SpatioCoupledNet models, else an error).
    """

    backend: Literal["torch", "numpy_float32", "numpy_float64"]
    method: Literal["fd", "autodiff"]  # forward perturbation (paper) | torch.func.jacfwd
    kind: Literal["one_step", "steady"]
    fusion: Literal["auto", "paper", "output"]
    eps_mm: float  # one_step: perturbation of one Δq_cmd entry (mm)
    scheme: Literal["forward", "central"]  # one_step: 1 + 2N or 1 + 4N network rows
    steady_eps_mm: float  # steady: perturbation of one rack's Δq_cmd and Δq_hist (mm)
    steady_scheme: Literal["forward", "central"]
    base: Literal["zero", "last"]  # Δq_cmd the linearisation is taken at: 0 or Δq_hist
    jit: bool  # fd: run a torch.jit trace of the model for the fixed FD batch (checked, else eager)

    def validate(self, name: str = "control.jnet") -> None:
        if not self.eps_mm > 0 or not self.steady_eps_mm > 0:
            raise ParamsError(f"{name}.eps_mm / steady_eps_mm: must be positive")


@dataclasses.dataclass(frozen=True)
class KalmanConfig:
    """PHY-KF: J = J_phy(q) + D, D by a Kalman filter (robot.control.online.ConfigKalman)."""

    prior_sd: float  # sd of each entry of D under the zero-mean prior (mm/mm)
    memory_mm: float  # rack travel over which the correction relaxes toward the prior by 1/e (mm)
    max_step: float  # largest change of D per update (Frobenius norm, mm/mm)

    def validate(self, name: str = "control.model_less.kalman") -> None:
        if self.prior_sd <= 0 or self.memory_mm <= 0 or self.max_step <= 0:
            raise ParamsError(f"{name}: prior_sd, memory_mm and max_step must be positive")


@dataclasses.dataclass(frozen=True)
class ModelLessConfig:
    """The two no-training baselines: MODEL_LESS and PHY-KF (docs/control.md, robot/control/online.py).

    Both learn from informative frame pairs only: partial, repeated and gapped frames break the
    chain; Δq passes the actuation's play; a pair counts where PCC's predicted motion exceeds
    ``deadband_z`` × the frame-pair noise that vision and near-neutral slip make. The actuation
    numbers are not knobs here: the experiments layer derives them from ``sim.plant`` (the robot's
    identified model) into ``actuation`` (:func:`robot.experiments.registry.control_with_actuation`). MODEL_LESS: the
    whole J by RLS with directional forgetting ``forgetting``, started at J_phy(q0) worth
    ``prior_sd``, kept within ``trust_radius`` (relative, per column) of J_phy(q) in proportion to
    its evidence.
    PHY-KF: ``kalman``."""

    prior_sd: float  # MODEL_LESS: sd of each entry of the initial estimate J_phy(q0) (mm/mm)
    forgetting: float  # MODEL_LESS: directional forgetting λ in (0, 1] (along the excited direction only)
    trust_radius: float  # MODEL_LESS: max ‖Ĵ_j − J_phy,j(q)‖ / ‖J_phy,j(q)‖ once the evidence is large
    deadband_z: float  # a pair is informative where PCC's motion exceeds z × its noise sd at some node
    vision_sd_mm: float  # per-axis sd of one vision node position (measured, docs/control.md)
    max_gap_steps: int  # a pair of frames more control steps apart breaks the chain (stalled camera)
    max_dp_mm: float  # a node moving more than this within one frame pair is a vision glitch: skipped
    kalman: KalmanConfig
    actuation: Actuation | None = None  # from sim.plant by the registry's control_with_actuation (never in params.yaml)

    def validate(self, name: str = "control.model_less") -> None:
        if self.prior_sd <= 0 or not 0 < self.forgetting <= 1 or self.trust_radius < 0:
            raise ParamsError(f"{name}: prior_sd > 0, forgetting in (0, 1], trust_radius >= 0")
        if self.deadband_z < 0 or self.vision_sd_mm <= 0 or self.max_gap_steps < 1 or self.max_dp_mm <= 0:
            raise ParamsError(f"{name}: deadband_z >= 0, vision_sd_mm > 0, max_gap_steps >= 1, max_dp_mm > 0")
        if self.actuation is not None and not isinstance(self.actuation, Actuation):
            raise ParamsError(f"{name}.actuation: derived from sim.plant, not a params key")


@dataclasses.dataclass(frozen=True)
class DlsConfig:
    """Adaptive damped least squares with the Gaussian node weight (paper eq. 12)."""

    lambda_min: float  # damping when J is well conditioned (mm²-scaled)
    lambda_max: float  # extra damping added as σ_min(W½J) → 0
    sigma0: float  # σ_min below which damping ramps up (Nakamura-style)
    gauss_sigma_nodes: float  # width of the Gaussian weight over node index
    weight_floor: float  # W_k = floor + (1 − floor)·exp(−(k − k*)²/2σ²)
    gain: float  # Δq = gain · DLS(e_step) far from the target
    gain_near: float  # gain when the mean node error is 0 (linear up to gain at e_gain_mm)
    e_gain_mm: float  # mean node error from which the full gain applies
    smoothing: float  # Δq = (1 − s)·Δq_DLS + s·Δq_{t−1} (first-order command smoothing, 0: off)
    e_clip_mm: float  # per-node error fed to DLS is clipped to this norm (a task-space speed limit)

    def validate(self, name: str = "control.dls") -> None:
        if self.lambda_min < 0 or self.lambda_max < 0 or self.sigma0 <= 0:
            raise ParamsError(f"{name}: lambda_min, lambda_max >= 0 and sigma0 > 0")
        if self.gauss_sigma_nodes <= 0 or not 0 <= self.weight_floor <= 1:
            raise ParamsError(f"{name}: gauss_sigma_nodes > 0 and weight_floor in [0, 1]")
        if self.gain <= 0 or self.e_clip_mm <= 0:
            raise ParamsError(f"{name}: gain and e_clip_mm must be positive")


@dataclasses.dataclass(frozen=True)
class TrustConfig:
    """Step acceptance in the loop (:mod:`robot.control.trust`): ρ = realised / predicted reduction of
    the mean node error summed over the frame pairs of a window; the per-step radius (mm, ≤ the rate
    limit) shrinks where ρ < ``rho_shrink`` and grows back where ρ > ``rho_grow``."""

    enabled: bool
    window_frames: int  # ρ over frames this many apart (longer than camera latency + servo lag)
    min_pred_mm: float  # predicted reduction below this: ρ is noise, not evaluated (the window grows)
    max_window_frames: int  # the window grows up to this while too little is promised, then slides
    min_judged_nodes: int  # ρ only over nodes seen in both frames, and only when at least this many are
    min_error_mm: float  # a window starting below this error is not judged (converged: noise, stick-slip)
    rho_shrink: float  # ρ below: radius × shrink
    rho_grow: float  # ρ above: radius × grow (up to the rate limit)
    shrink: float  # in (0, 1)
    grow: float  # > 1
    min_radius_mm: float  # the radius never falls below this (mm per step; ρ stays measurable)
    hold_frames: int  # a failed window at min_radius_mm: hold this many frames (doubled per failed probe)

    def validate(self, name: str = "control.solver.trust") -> None:
        if self.min_judged_nodes < 1 or self.min_error_mm < 0:
            raise ParamsError(f"{name}: min_judged_nodes >= 1 and min_error_mm >= 0")
        if self.max_window_frames < self.window_frames:
            raise ParamsError(f"{name}: max_window_frames must be >= window_frames")
        if self.window_frames < 1 or self.min_pred_mm <= 0 or self.min_radius_mm <= 0 or self.hold_frames < 1:
            raise ParamsError(f"{name}: window_frames, hold_frames >= 1, min_pred_mm > 0 and min_radius_mm > 0")
        if not 0 < self.shrink < 1 or not self.grow > 1 or not self.rho_shrink < self.rho_grow:
            raise ParamsError(f"{name}: shrink in (0, 1), grow > 1 and rho_shrink < rho_grow")


@dataclasses.dataclass(frozen=True)
class SolverConfig:
    """The per-step solve shared by every controller (:mod:`robot.control.solver`, SPEC §7).

    ``qp``: min ‖W½(J Δq − e)‖² + λ‖Δq‖² subject to the absolute rack range, the coupling bounds
    linearised at the current command and the rate limit (one small QP, daqp); ``dls``: the paper's
    unconstrained DLS, clamped afterwards by ``project_command``. Either way the command passes
    ``project_command`` last (the safety net); a change of more than ``net_tol_mm`` is reported
    per step (``safety_net``), and so is the number of racks within ``at_limit_mm`` of a bound."""

    kind: Literal["qp", "dls"]
    at_limit_mm: float  # a rack this close to a bound is "at its limit" (n_at_limit)
    net_tol_mm: float  # the safety net changed the command by more than this (safety_net)
    trust: TrustConfig  # the trust region on the step (ρ = actual / predicted reduction)

    def validate(self, name: str = "control.solver") -> None:
        if not self.at_limit_mm >= 0 or not self.net_tol_mm >= 0:
            raise ParamsError(f"{name}: at_limit_mm and net_tol_mm must be >= 0")


@dataclasses.dataclass(frozen=True)
class LatencyConfig:
    """P_current = P_vision + J_fused q̇ Δt_delay (paper eq. 11).

    ``taylor`` is the paper's first-order form with q̇ = (q_t − q_{t−1})·f_control and
    Δt = frame age + extra_ms. ``history`` integrates the same term exactly over the
    commands sent since the frame: q̇Δt = q_t − q_cmd(t_capture − extra_ms), which does not
    turn a reversal of q̇ into a wrong-signed prediction (docs/control.md)."""

    enabled: bool
    mode: Literal["history", "taylor"]  # q̇Δt as the commands sent since capture | q̇ = Δq_hist·f
    extra_ms: float  # servo lag: the robot at capture held the command sent this long before
    max_ms: float  # Δt_delay is capped here (a stale frame is a safety matter)

    def validate(self, name: str = "control.latency") -> None:
        if self.max_ms < 0:
            raise ParamsError(f"{name}.max_ms: must be >= 0")


@dataclasses.dataclass(frozen=True)
class SafetyConfig:
    """What the controller treats as a fault, and how it reacts (hold / fall back to J_phy)."""

    max_net_dx_mm: float  # |ΔX_net| (mm or rad·100) above this is "huge": fall back to J_phy
    max_jnet_abs: float  # |J_net| entries above this (mm/mm): fall back to J_phy
    cond_max: float  # cond(J_fused) above this: fall back to J_phy (then hold)
    stale_ms: float  # newest frame older than this: hold (camera stream stopped)
    max_missing_nodes: int  # unseen nodes filled from PCC quietly; more: event vision_missing
    min_seen_nodes: int  # fewer of nodes 1..N seen: hold (nothing to close the loop on)
    max_pose_jump_mm: float  # a node moving more than this between frames: reject frame
    fill: Literal["pcc", "bridge"]  # unseen nodes: PCC chain | bridged between seen neighbours (safety.fill_poses)

    def validate(self, name: str = "control.safety") -> None:
        if self.stale_ms <= 0 or self.cond_max <= 1 or self.max_missing_nodes < 0 or self.min_seen_nodes < 0:
            raise ParamsError(f"{name}: stale_ms > 0, cond_max > 1, max_missing_nodes, min_seen_nodes >= 0")


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """APF + envelope obstacle planner (paper §IV-C): target shapes with the tip held fixed."""

    d0_mm: float  # repulsion acts where envelope clearance < d0
    w_repulse: float  # weight of the repulsive potential Σ (1/d − 1/d0)² (mm²·…)
    w_restore: float  # weight of ½‖q − q_nominal‖² (restoring toward the straight pose)
    iters: int  # projected-gradient iterations per control step (warm started)
    step_mm: float  # max |Δq| per planner iteration (mm); iters × step_mm ≤ rate limit
    lr: float  # gradient step (per unit of potential gradient), clipped to step_mm
    tip_gain: float  # fraction of the tip drift corrected per iteration
    samples_per_segment: int  # envelope points per segment for the clearance
    min_clearance_mm: float  # distances are floored here inside the potential

    def validate(self, name: str = "control.planner") -> None:
        if self.d0_mm <= 0 or self.iters < 1 or self.step_mm <= 0 or self.samples_per_segment < 1:
            raise ParamsError(f"{name}: d0_mm, step_mm > 0 and iters, samples_per_segment >= 1")


@dataclasses.dataclass(frozen=True)
class ControlConfig:
    """``control:`` — the one controller (PHY, PURE_NN, HYBRID and ablations)."""

    jnet: JnetConfig
    dls: DlsConfig
    solver: SolverConfig
    latency: LatencyConfig
    safety: SafetyConfig
    planner: PlannerConfig
    model_less: ModelLessConfig
    oracle_step_mm: float  # ORACLE (twin reference): central-difference step of the plant's Jacobian
    jphy_at: Literal["command", "vision"]  # J_phy,P at PCC(q_t) or chained on vision poses
    threads: int  # torch threads in the loop


def control_config(params: dict[str, Any]) -> ControlConfig:
    """The ``control:`` section of params.yaml as written: ``model_less.actuation`` is left None (it is derived
    from ``sim.plant``, ``sim.capture`` and ``camera.fps``, sections robot.control does not read: the
    evaluation fills it in, :func:`robot.experiments.registry.control_with_actuation`)."""
    cc = load_section(ControlConfig, "control", params)
    if cc.model_less.actuation is not None:
        raise ParamsError("control.model_less.actuation: derived from sim.plant, not a params key")
    return cc
