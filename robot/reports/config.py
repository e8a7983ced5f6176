"""The ``report:`` section of params.yaml (figure sizes, inputs, claim thresholds, animation)."""

from __future__ import annotations

import dataclasses
from typing import Any

from robot.config import ParamsError, load_section

PAPER_LEVELS = ("easy", "medium", "extreme")  # the paper's three configurations (its Table I)
PAPER_CONTROLLERS = ("PHY", "PURE_NN", "HYBRID")  # the paper's three (its Table I), claims are about these
PAPER_GATED = "HYBRID"  # the paper's learned-gate controller: its claims, Fig. 6 and Fig. 7 are about it
FOLDED = {"controllers": "evaluate.controllers", "levels": "evaluate.tracking.levels",
          "gating_snapshots": "evaluate.gating.snapshots"}

DEFAULT_INPUTS: dict[str, str] = {
    "tracking": "reports/metrics/tracking.json",
    "obstacle": "reports/metrics/obstacle.json",
    "gating": "reports/metrics/gating.json",
    "twin_fidelity": "reports/metrics/twin_fidelity.json",
    "curation": "reports/metrics/curation.json",
    "funnel": "reports/metrics/curation_funnel.json",
    "one_step": "reports/metrics/one_step.json",
    "train_metrics": "reports/metrics/train",
    "train_curves": "reports/plots/train",
    "eval_dir": "data/eval",
    "collect": "data/raw/collect.json",
    "features": "data/features/summary.json",
}


@dataclasses.dataclass(frozen=True)
class AnimationConfig:
    """Which tracking run is animated from the twin's camera, and how."""

    experiment: str = "tracking"
    controller: str = "HYBRID"
    level: str = "extreme"
    target: int = 0  # index among that level's targets (sorted ids)
    seed: int | None = None  # None: the first seed found
    stride: int = 4  # every k-th control step becomes a frame
    max_frames: int = 90
    fps: float = 12.0
    clean: bool = True  # render without sensor noise and lighting flicker (the GIF stays small)
    width_px: int = 480  # width of the animation after cropping the camera frame to the robot
    format: str = "gif"  # "gif" (PIL) or "mp4" (OpenCV)


@dataclasses.dataclass(frozen=True)
class ClaimsConfig:
    """Thresholds that turn the twin's numbers into a verdict on each claim of the paper."""

    alpha: float = 0.05  # paired-test significance
    magnitude_fraction: float = 0.5  # "up to X %" claims: reproduced at >= this fraction of X
    gate_high: float = 0.8  # "β near 1"
    gate_low: float = 0.5  # "β < 0.5"
    predominant_fraction: float = 0.5  # "for the majority of the task"
    neutral_window: list[int] = dataclasses.field(default_factory=lambda: [90, 150])  # steps near T=120
    smooth_window: list[int] = dataclasses.field(default_factory=lambda: [240, 400])
    beta_rise_min: float = 0.05  # "a widespread increase in β": at least this much on average
    obstacle_tolerance: float = 0.25  # twin may exceed the paper's tip errors by this fraction
    final_tip_error_mm: float = 5.0  # "converges to an exceptionally low value"
    headroom_margin_mm: float = 1.0  # oracle must beat PHY on Extreme by this much (SPEC §4)


@dataclasses.dataclass(frozen=True)
class ReportConfig:
    """Everything the report stage reads from params.yaml (section ``report``)."""

    dpi: int = 300
    column_width_in: float = 3.5  # one IEEE column
    text_width_in: float = 7.16  # a figure* spanning both columns (the paper's Fig. 4)
    font_size_pt: float = 7.0
    # Not params keys of ``report`` (folded, :func:`report_config` fills them from ``evaluate``): the
    # controllers in ``evaluate.controllers`` order with the paper's first, the references among them,
    # ``evaluate.tracking.levels`` and ``evaluate.gating.snapshots``. The defaults are the paper's own
    # controllers and configurations (its Table I), for inputs built without params.
    controllers: list[str] = dataclasses.field(default_factory=lambda: list(PAPER_CONTROLLERS))
    references: list[str] = dataclasses.field(default_factory=list)
    levels: list[str] = dataclasses.field(default_factory=lambda: list(PAPER_LEVELS))
    gating_snapshots: list[int] = dataclasses.field(default_factory=list)
    obstacle_snapshots: int = 5  # evenly spaced snapshots in Fig. 7(a)
    tracking_example_target: int = 0  # which target per level Fig. 4 draws in its left column
    required: list[str] = dataclasses.field(default_factory=lambda: ["tracking"])
    inputs: dict[str, str] = dataclasses.field(default_factory=lambda: dict(DEFAULT_INPUTS))
    animation: AnimationConfig = dataclasses.field(default_factory=AnimationConfig)
    claims: ClaimsConfig = dataclasses.field(default_factory=ClaimsConfig)
    log_mlflow: bool = True

    def validate(self, name: str = "report") -> None:
        if self.dpi < 200:
            raise ParamsError(f"{name}.dpi: at least 200 for print, got {self.dpi}")
        unknown = sorted(set(self.required) - set(self.input_paths()))
        if unknown:
            raise ParamsError(f"{name}.required: {unknown[0]!r} is not a key of {name}.inputs")
        if self.animation.format not in ("gif", "mp4"):
            raise ParamsError(f"{name}.animation.format: 'gif' or 'mp4', got {self.animation.format!r}")

    def input_paths(self) -> dict[str, str]:
        """Default input paths overridden by ``report.inputs``."""
        return {**DEFAULT_INPUTS, **self.inputs}


def controller_order(params: dict[str, Any]) -> tuple[list[str], list[str]]:
    """(labels, references) of ``evaluate.controllers``: the paper's (spec ``paper: true``) first, each
    group in params order. Accepts the registry's mapping label → spec and the flat label → mode."""
    node = (params.get("evaluate") or {}).get("controllers")
    if node is None:
        return list(PAPER_CONTROLLERS), []
    if not isinstance(node, dict):
        raise ParamsError(f"evaluate.controllers: a mapping label -> spec, got {type(node).__name__}")
    paper, rest, refs = [], [], []
    for label, spec in node.items():
        flags = spec if isinstance(spec, dict) else {"paper": str(label) in PAPER_CONTROLLERS}
        (paper if flags.get("paper") else rest).append(str(label))
        if flags.get("reference"):
            refs.append(str(label))
    return paper + rest, refs


def report_config(params: dict[str, Any] | None = None) -> ReportConfig:
    """Load ``report:`` and fill the folded fields from ``evaluate``; an absent section gives the defaults."""
    if params is not None and "report" not in params:
        return ReportConfig()
    from robot.config import load_params

    params = load_params() if params is None else params
    for key, where in FOLDED.items():
        if key in (params.get("report") or {}):
            raise ParamsError(f"report.{key}: not a report key any more, the report reads {where}")
    cfg = load_section(ReportConfig, "report", params)
    ev = params.get("evaluate") or {}
    controllers, refs = controller_order(params)
    levels = (ev.get("tracking") or {}).get("levels", cfg.levels)
    snaps = (ev.get("gating") or {}).get("snapshots", cfg.gating_snapshots)
    return dataclasses.replace(cfg, controllers=controllers, references=refs, levels=[str(x) for x in levels],
                               gating_snapshots=[int(x) for x in snaps])
