"""How far the twin is from PCC, and whether that gap matters in closed loop (SPEC §4).

Static fidelity, per difficulty level: node position error of PCC against the plant's
memoryless map, and the column cosine of J_phy against the plant's finite-difference Jacobian.
Headroom: the same DLS loop run twice per target on the memoryless plant — once with J_phy, once
with the finite-difference "oracle" Jacobian — so a learned Jacobian's possible gain is visible:
where J_true·J_phy⁺ has an eigenvalue with negative real part the PCC loop is pushed the wrong
way, and only a better Jacobian helps. Used by ``stages/twin_fidelity.py``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from robot.config import ParamsError, RobotConfig, load_section
from robot.kinematics.bounds import RackBounds, project_command
from robot.kinematics.difficulty import LEVELS, DifficultyConfig, sample_targets
from robot.kinematics.pcc import Geometry, global_jacobian, pcc_forward, position_rows
from robot.sim.plant import Plant


@dataclass(frozen=True)
class HeadroomConfig:
    """The DLS probe (``fidelity.headroom``)."""

    n_targets: int  # per level
    steps: int
    start_q_mm: float  # every rack, as in the tracking experiment
    damping: float  # λ of (JᵀJ + λI)⁻¹Jᵀ e (mm² per mm²; small, large λ floors every model)
    steady_window: int  # final steps averaged into e_mean
    fail_threshold_mm: float  # a target whose e(t) never gets below this counts as failed

    def validate(self, name: str = "fidelity.headroom") -> None:
        if self.n_targets < 1 or self.steps < 1:
            raise ParamsError(f"{name}: n_targets and steps must be >= 1, got {self.n_targets}, {self.steps}")
        if not 1 <= self.steady_window <= self.steps:
            raise ParamsError(f"{name}.steady_window: must be in 1..steps ({self.steps}), got {self.steady_window}")
        if not self.damping > 0 or not self.fail_threshold_mm > 0:
            raise ParamsError(f"{name}: damping and fail_threshold_mm must be > 0, got {self.damping}, "
                              f"{self.fail_threshold_mm}")


@dataclass(frozen=True)
class LadderConfig:
    """The loop ladder (``fidelity.ladder``; robot/experiments/ladder.py, stages/loop_ladder.py)."""

    levels: list[str]
    controllers: list[str]  # labels of evaluate.controllers (jacobian phy or oracle: the headroom rung has only these)
    targets_per_level: int  # the evaluation's first n targets of each level

    def validate(self, name: str = "fidelity.ladder") -> None:
        bad = [lv for lv in self.levels if lv not in LEVELS]
        if bad or not self.levels:
            raise ParamsError(f"{name}.levels: non-empty, each one of {', '.join(LEVELS)} (got {self.levels})")
        if not self.controllers or any(c.upper() not in ("PHY", "ORACLE") for c in self.controllers):
            raise ParamsError(f"{name}.controllers: PHY and/or ORACLE (the headroom loop has only J_phy and the "
                              f"oracle), got {self.controllers}")
        if self.targets_per_level < 1:
            raise ParamsError(f"{name}.targets_per_level: must be >= 1, got {self.targets_per_level}")


@dataclass(frozen=True)
class FidelityConfig:
    """``fidelity`` in params.yaml."""

    seed: int
    n_configs: int  # per level, for node error and Jacobian agreement
    fd_step_mm: float  # central-difference step of the oracle Jacobian
    headroom: HeadroomConfig
    ladder: LadderConfig

    def validate(self, name: str = "fidelity") -> None:
        if self.n_configs < 1:
            raise ParamsError(f"{name}.n_configs: must be >= 1, got {self.n_configs}")
        if not self.fd_step_mm > 0:
            raise ParamsError(f"{name}.fd_step_mm: must be > 0 (a central-difference step), got {self.fd_step_mm}")


def fidelity_config(params: dict[str, Any]) -> FidelityConfig:
    return load_section(FidelityConfig, "fidelity", params)


def oracle_jacobian(plant: Plant, q: np.ndarray, step_mm: float) -> np.ndarray:
    """Central-difference Jacobian of the plant's memoryless map: (2N,) → (3N, 2N) over nodes 1..N."""
    q = np.asarray(q, dtype=np.float64)
    n2 = q.shape[-1]
    pert = np.eye(n2) * step_mm
    batch = np.concatenate([q + pert, q - pert])  # (2·2N, 2N)
    poses = plant.static_poses(batch)[:, 1:, :].reshape(2 * n2, -1)  # (2·2N, 3N)
    return ((poses[:n2] - poses[n2:]) / (2 * step_mm)).T


def node_errors(plant: Plant, geom: Geometry, qs: np.ndarray) -> np.ndarray:
    """Mean over nodes 1..N of ‖p_PCC − p_plant‖ (mm) per configuration: (M, 2N) → (M,)."""
    d = pcc_forward(qs, geom)[..., 1:, :2] - plant.static_poses(qs)[..., 1:, :2]
    return np.linalg.norm(d, axis=-1).mean(-1)


def column_cosines(j_true: np.ndarray, j_phy: np.ndarray) -> np.ndarray:
    """Cosine between matching columns of two position Jacobians (2N, 2N) → (2N,)."""
    num = (j_true * j_phy).sum(0)
    den = np.linalg.norm(j_true, axis=0) * np.linalg.norm(j_phy, axis=0)
    return num / np.maximum(den, 1e-12)


def has_negative_eig(j_true: np.ndarray, j_phy: np.ndarray) -> bool:
    """True where J_true·J_phy⁺ has an eigenvalue with negative real part (the loop is misled)."""
    return bool(np.any(np.linalg.eigvals(j_true @ np.linalg.pinv(j_phy)).real < 0))


def dls_run(
    plant: Plant,
    geom: Geometry,
    bounds: RackBounds,
    robot: RobotConfig,
    target_p: np.ndarray,
    jacobian: str,
    cfg: FidelityConfig,
    return_q: bool = False,
) -> Any:
    """e(t) (steps+1,) of the DLS loop on the memoryless plant with J_phy ("phy") or the oracle;
    with ``return_q`` also the final command (2N,) (the loop ladder reads where the racks ended)."""
    h = cfg.headroom
    rows = position_rows(geom.n_segments)
    q = np.full(2 * geom.n_segments, h.start_q_mm)
    err = np.empty(h.steps + 1)
    eye = np.eye(q.shape[0])
    for k in range(h.steps + 1):
        p = plant.static_poses(q)[1:, :2].reshape(-1)
        e = target_p - p
        err[k] = np.linalg.norm(e.reshape(-1, 2), axis=-1).mean()
        if k == h.steps:
            break
        if jacobian == "phy":
            j = global_jacobian(q, geom)[rows]
        else:
            j = oracle_jacobian(plant, q, cfg.fd_step_mm)[rows]
        dq = np.linalg.solve(j.T @ j + h.damping * eye, j.T @ e)
        q = project_command(q + dq, q, bounds, robot.rate_limit_mm)
    return (err, q) if return_q else err


def _loop_summary(curves: np.ndarray, cfg: FidelityConfig) -> dict[str, Any]:
    h = cfg.headroom
    e_mean = curves[:, -h.steady_window :].mean(1)
    below = curves < 1.0
    t1 = [int(np.argmax(b)) for b in below if b.any()]
    return {
        "e_mean_mm": float(e_mean.mean()),
        "e_median_mm": float(np.median(e_mean)),
        "t_1mm_steps": float(np.median(t1)) if t1 else None,
        "reached_1mm": int(len(t1)),
        "failed": int(np.sum(~np.any(curves < h.fail_threshold_mm, axis=1))),
        "n_targets": int(curves.shape[0]),
    }


def evaluate(
    plant: Plant, robot: RobotConfig, dcfg: DifficultyConfig, cfg: FidelityConfig
) -> tuple[dict[str, Any], dict[str, Any]]:
    """(report dict, curves for figures) over all difficulty levels."""
    geom, bounds = Geometry.from_config(robot), RackBounds.from_config(robot)
    rng = np.random.default_rng(cfg.seed)
    rows = position_rows(geom.n_segments)
    report: dict[str, Any] = {}
    headroom: dict[str, Any] = {}
    extra: dict[str, Any] = {"node_errors": {}, "curves": {}}
    for level in LEVELS:
        qs = sample_targets(rng, level, cfg.n_configs, geom, bounds, dcfg)
        errs = node_errors(plant, geom, qs)
        cos, neg = [], []
        for q in qs:
            jt = oracle_jacobian(plant, q, cfg.fd_step_mm)[rows]
            jp = global_jacobian(q, geom)[rows]
            cos.append(column_cosines(jt, jp))
            neg.append(has_negative_eig(jt, jp))
        cos_a = np.asarray(cos)
        report[level] = {
            "node_error_mean_mm": float(errs.mean()),
            "node_error_median_mm": float(np.median(errs)),
            "node_error_p95_mm": float(np.percentile(errs, 95)),
            "jacobian_cosine_mean": float(cos_a.mean()),
            "jacobian_cosine_min_column_mean": float(cos_a.min(1).mean()),
            "n_configs": int(len(qs)),
        }
        extra["node_errors"][level] = errs
        targets = qs[: cfg.headroom.n_targets]
        curves = {}
        for kind in ("phy", "oracle"):
            curves[kind] = np.stack(
                [
                    dls_run(plant, geom, bounds, robot, plant.static_poses(t)[1:, :2].reshape(-1), kind, cfg)
                    for t in targets
                ]
            )
        extra["curves"][level] = curves
        headroom[level] = {
            "phy": _loop_summary(curves["phy"], cfg),
            "oracle": _loop_summary(curves["oracle"], cfg),
            "negative_eig_fraction": float(np.mean(neg)),
            "jacobian_cosine_mean": float(cos_a.mean()),
        }
    report["headroom"] = headroom
    return report, extra


def figure(report: dict[str, Any], extra: dict[str, Any], path: str) -> None:
    """Node-error distributions per level and the two DLS loops' median e(t) (PNG)."""
    import matplotlib  # matplotlib: loaded only when the figure is drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after use("Agg")

    fig, axes = plt.subplots(1, 1 + len(LEVELS), figsize=(4.2 * (1 + len(LEVELS)), 3.6))
    ax = axes[0]
    data = [extra["node_errors"][lv] for lv in LEVELS]
    ax.boxplot(data, showfliers=False)
    ax.set_xticks(range(1, len(LEVELS) + 1), LEVELS)
    ax.set_xlabel("difficulty level")
    ax.set_ylabel("PCC vs plant mean node error [mm]")
    ax.set_title("static fidelity")
    for ax, lv in zip(axes[1:], LEVELS):
        for kind, colour in (("phy", "tab:red"), ("oracle", "tab:blue")):
            c = extra["curves"][lv][kind]
            steps = np.arange(c.shape[1])
            ax.semilogy(steps, np.maximum(np.median(c, 0), 1e-3), color=colour, label=f"J_{kind} median")
            ax.fill_between(
                steps, np.maximum(np.percentile(c, 10, 0), 1e-3), np.maximum(np.percentile(c, 90, 0), 1e-3),
                color=colour, alpha=0.15,
            )
        ax.set_xlabel("control step")
        ax.set_ylabel("mean node error e(t) [mm]")
        ax.set_title(f"DLS headroom: {lv}")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
