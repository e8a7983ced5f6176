"""Typed params of the evaluation (``evaluate:``): controllers × tasks on a bench (SPEC §6).

Counts and lengths are chosen so that the whole default evaluation fits in ~10 minutes on a
2-core machine (docs/experiments.md gives the measured time).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

from robot.bench.names import bench_kind
from robot.config import ParamsError, load_section
from robot.experiments.registry import parse_specs
from robot.experiments.tasks import check_tasks


@dataclasses.dataclass(frozen=True)
class OutcomeConfig:
    """How a tracking run's outcome class is decided (robot.experiments.metrics.run_outcome, SPEC §6):
    converged (final e <= ``fail_mm``), else diverged, else stalled at limits or elsewhere."""

    diverged_fraction: float  # final e above this fraction of e(0): diverged
    rising_window: int  # the last steps over which a rising e means diverged (the whole run if shorter)
    rising_mm: float  # rise of e across that window (least-squares line) that counts as rising
    limit_tol_mm: float  # a rack within this of a bound (rack range or coupling) is at a limit
    limit_fraction: float  # stalled at limits: a rack at a limit on at least this fraction of the steady window

    def validate(self, name: str = "evaluate.tracking.outcome") -> None:
        for key in ("diverged_fraction", "limit_fraction"):
            if not 0 < getattr(self, key) <= 1:
                raise ParamsError(f"{name}.{key}: must lie in (0, 1]")
        if self.rising_window < 2:
            raise ParamsError(f"{name}.rising_window: at least 2 steps")
        if self.rising_mm <= 0 or self.limit_tol_mm < 0:
            raise ParamsError(f"{name}: rising_mm > 0 and limit_tol_mm >= 0")


@dataclasses.dataclass(frozen=True)
class TrackingConfig:
    start_q_mm: float
    levels: list[str]
    seeds: list[int]
    targets_per_level: int  # per level, spread over the seeds (4, 3, 3 for 10 over 3 seeds)
    steps: int
    steady_window: int  # e_mean = mean e over the final window
    t95_frac: float
    converge_mm: float  # "time to 1 mm"
    fail_mm: float  # final e above this: never converged
    outcome: OutcomeConfig  # the outcome class of each run (tracking_runs)

    def per_seed(self) -> dict[int, int]:
        """Targets per seed for one level: targets_per_level spread as evenly as possible."""
        k, r = divmod(self.targets_per_level, len(self.seeds))
        return {int(s): k + (1 if i < r else 0) for i, s in enumerate(self.seeds)}

    def validate(self, name: str = "evaluate.tracking") -> None:
        if self.steps < 1 or self.targets_per_level < 1 or not self.seeds or not self.levels:
            raise ParamsError(f"{name}: steps, targets_per_level >= 1; seeds and levels non-empty")
        if not 0 < self.steady_window <= self.steps:
            raise ParamsError(f"{name}.steady_window: must lie in (0, steps]")


@dataclasses.dataclass(frozen=True)
class Waypoint:
    """One shape of the gating trajectory: every rack at ``mean_mm`` ± c_i θ_i / 2 with
    θ_i = bend_deg·w_i (w linear in the segment index with slope ``taper``, Σw = 1) plus an
    alternating ±``alt_deg`` (the small alternating curvatures of a near-neutral posture)."""

    step: int
    mean_mm: float
    bend_deg: float  # total bend of the robot, negative = toward −x (leftward)
    taper: float = 0.0  # > 0: more bend distally, < 0: more proximally
    alt_deg: float = 0.0


def _default_waypoints() -> list[Waypoint]:
    return [
        Waypoint(0, 10.0, 0.0),
        Waypoint(120, 90.0, -70.0, 0.0, 6.0),
        Waypoint(240, 100.0, -250.0),
        Waypoint(310, 110.0, -150.0, 0.0),
        Waypoint(400, 120.0, -60.0, -0.5),
    ]


@dataclasses.dataclass(frozen=True)
class GatingConfig:
    start_q_mm: float
    steps: int
    seed: int
    waypoints: list[Waypoint]
    snapshots: list[int]
    hold_steps: int  # the targets move from waypoint to waypoint (0) or step at them


@dataclasses.dataclass(frozen=True)
class ObstacleConfig:
    start_q_mm: float
    steps: int
    seed: int
    radius_mm: float
    y_mm: float  # obstacle centre height along the straight robot
    x_start_mm: float  # where it enters (left) and recedes to
    x_peak_mm: float  # deepest intrusion (the straight envelope is at |x| ≤ c_i/2)
    t_in: list[int]  # moving in
    t_out: list[int]  # receding
    samples_per_segment: int  # envelope points per segment for the metric's clearance
    tip_weight: float  # the tip's DLS weight is multiplied by this during the task (the held tip)


@dataclasses.dataclass(frozen=True)
class StatsConfig:
    bootstrap: int
    seed: int
    level: float


@dataclasses.dataclass(frozen=True)
class EvaluateConfig:
    """``evaluate:`` — which controllers, on which bench, observed how."""

    # label → spec (robot.experiments.registry); loading params requires a non-empty mapping (validate)
    controllers: dict[str, Any]
    tasks: list[str]
    bench: str  # twin (in-process) | emulator (the twin behind the firmware emulator on a pty, pyserial) |
    # serial (the robot): robot.bench.factory.BENCHES; the old "sim" is read as twin, with a deprecation line
    observation: Literal["vision", "truth"]  # camera frames through the vision path, or the
    # twin's truth at capture time (a fast diagnostic: same latency, no detection)
    truth_noise_mm: float  # noise added to positions in "truth" observation
    bounds: Literal["refitted", "params"]  # the controller enforces data/calibration/bounds.json
    # (the calibrate stage's refit from jam events) when present, else robot.bounds
    settle_steps: int  # after ramping to the start pose, hold it this many steps
    workers: int  # processes over tracking targets
    tracking: TrackingConfig
    gating: GatingConfig
    obstacle: ObstacleConfig
    stats: StatsConfig

    def validate(self, name: str = "evaluate") -> None:
        object.__setattr__(self, "bench", bench_kind(self.bench, f"{name}.bench"))  # frozen: today's name
        parse_specs(self.controllers, f"{name}.controllers")
        check_tasks(self.tasks, f"{name}.tasks")  # the task table (robot/experiments/tasks.py)
        if self.workers < 1:
            raise ParamsError(f"{name}.workers: at least 1")


def evaluate_config(params: dict[str, Any]) -> EvaluateConfig:
    """The ``evaluate:`` section of params.yaml."""
    return load_section(EvaluateConfig, "evaluate", params)
