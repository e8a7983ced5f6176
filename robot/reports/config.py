"""The ``report:`` section of params.yaml (figure sizes, inputs, claim thresholds, animation)."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from robot.config import ParamsError, load_section

PAPER_LEVELS = ("easy", "medium", "extreme")  # the paper's three configurations (its Table I)
PAPER_CONTROLLERS = ("PHY", "PURE_NN", "HYBRID")  # the paper's three (its Table I), claims are about these
PAPER_GATED = "HYBRID"  # the paper's learned-gate controller: its claims, Fig. 6 and Fig. 7 are about it
FOLDED = {"controllers": "evaluate.controllers", "levels": "evaluate.tracking.levels",
          "gating_snapshots": "evaluate.gating.snapshots"}

INPUT_KEYS = ("tracking", "obstacle", "gating", "twin_fidelity", "curation", "funnel", "one_step", "train_metrics",
              "train_curves", "eval_dir", "collect", "features", "jacobian_audit",
              "tracking_runs")  # report.inputs must name each
# what a controller is, for "best trained vs best model-less" (controller_roles)
TRAINED, MODEL_LESS, ANALYTICAL, REFERENCE = "trained", "model-less", "analytical", "reference"


@dataclasses.dataclass(frozen=True)
class AnimationConfig:
    """Which tracking run is animated from the twin's camera, and how."""

    experiment: str
    controller: str
    level: str
    target: int  # index among that level's targets (sorted ids)
    seed: int | None  # None: the first seed found
    stride: int  # every k-th control step becomes a frame
    max_frames: int
    fps: float
    clean: bool  # render without sensor noise and lighting flicker (the GIF stays small)
    width_px: int  # width of the animation after cropping the camera frame to the robot
    format: str  # "gif" (PIL) or "mp4" (OpenCV)


@dataclasses.dataclass(frozen=True)
class ClaimsConfig:
    """Thresholds that turn the twin's numbers into a verdict on each claim of the paper."""

    alpha: float  # paired-test significance
    magnitude_fraction: float  # "up to X %" claims: reproduced at >= this fraction of X
    gate_high: float  # "β near 1"
    gate_low: float  # "β < 0.5"
    predominant_fraction: float  # "for the majority of the task"
    neutral_window: list[int]  # steps near T=120
    smooth_window: list[int]
    beta_rise_min: float  # "a widespread increase in β": at least this much on average
    obstacle_tolerance: float  # twin may exceed the paper's tip errors by this fraction
    final_tip_error_mm: float  # "converges to an exceptionally low value"
    headroom_margin_mm: float  # oracle must beat PHY on Extreme by this much (SPEC §4)


@dataclasses.dataclass(frozen=True)
class ReportConfig:
    """Everything the report stage reads from params.yaml (section ``report``)."""

    dpi: int
    column_width_in: float  # one IEEE column
    text_width_in: float  # a figure* spanning both columns (the paper's Fig. 4)
    font_size_pt: float
    obstacle_snapshots: int  # evenly spaced snapshots in Fig. 7(a)
    tracking_example_target: int  # which target per level Fig. 4 draws in its left column
    required: list[str]
    inputs: dict[str, str]  # every key of INPUT_KEYS
    animation: AnimationConfig
    claims: ClaimsConfig
    log_mlflow: bool
    # Not params keys of ``report`` (folded, :func:`report_config` fills them from ``evaluate``): the
    # controllers in ``evaluate.controllers`` order with the paper's first, the references among them,
    # ``evaluate.tracking.levels`` and ``evaluate.gating.snapshots``. The defaults are the paper's own
    # controllers and configurations (its Table I), for a config built without ``evaluate``.
    controllers: list[str] = dataclasses.field(default_factory=lambda: list(PAPER_CONTROLLERS))
    references: list[str] = dataclasses.field(default_factory=list)
    levels: list[str] = dataclasses.field(default_factory=lambda: list(PAPER_LEVELS))
    gating_snapshots: list[int] = dataclasses.field(default_factory=list)
    roles: dict[str, str] = dataclasses.field(default_factory=dict)  # label -> TRAINED | MODEL_LESS | ...

    def validate(self, name: str = "report") -> None:
        if self.dpi < 200:
            raise ParamsError(f"{name}.dpi: at least 200 for print, got {self.dpi}")
        absent = [k for k in INPUT_KEYS if k not in self.inputs]
        if absent:
            raise ParamsError(f"{name}.inputs.{absent[0]}: missing key (the report reads {', '.join(INPUT_KEYS)})")
        unknown = sorted(set(self.required) - set(self.input_paths()))
        if unknown:
            raise ParamsError(f"{name}.required: {unknown[0]!r} is not a key of {name}.inputs")
        if self.animation.format not in ("gif", "mp4"):
            raise ParamsError(f"{name}.animation.format: 'gif' or 'mp4', got {self.animation.format!r}")

    def input_paths(self) -> dict[str, str]:
        """``report.inputs``: input key -> path below the root."""
        return dict(self.inputs)


def controller_order(node: Mapping[str, Any] | None) -> tuple[list[str], list[str]]:
    """(labels, references) of ``evaluate.controllers`` (``node``; ``p.evaluate.controllers``): the
    paper's (spec ``paper: true``) first, each group in params order; the paper's three when None.
    Accepts the registry's mapping label → spec and the flat label → mode."""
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


def controller_roles(node: Mapping[str, Any] | None) -> dict[str, str]:
    """label -> role, from each spec of ``evaluate.controllers`` (``node``; ``p.evaluate.controllers``):
    ``reference`` (never a competitor), else ``trained`` (a model), else ``model-less`` (no model, a
    Jacobian other than J_phy: e.g. online estimation), else ``analytical`` (PHY). A flat label -> mode
    entry: ``phy`` analytical, else trained."""
    out = {}
    for label, spec in (node or {}).items():
        if not isinstance(spec, dict):
            out[str(label)] = ANALYTICAL if str(spec or "phy").lower() == "phy" else TRAINED
        elif spec.get("reference"):
            out[str(label)] = REFERENCE
        elif spec.get("model") is not None:
            out[str(label)] = TRAINED
        else:
            out[str(label)] = ANALYTICAL if str(spec.get("jacobian", "phy")) == "phy" else MODEL_LESS
    return out


def report_config(params: dict[str, Any]) -> ReportConfig:
    """Load ``report:`` (every key required) and fill the folded fields from ``evaluate``: the section's
    loader (robot.params.LOADERS); the library reads ``p.report``."""
    for key, where in FOLDED.items():
        if key in (params.get("report") or {}):
            raise ParamsError(f"report.{key}: not a report key any more, the report reads {where}")
    cfg = load_section(ReportConfig, "report", params)
    ev = params.get("evaluate") or {}
    node = ev.get("controllers")
    controllers, refs = controller_order(node)
    levels = (ev.get("tracking") or {}).get("levels", cfg.levels)
    snaps = (ev.get("gating") or {}).get("snapshots", cfg.gating_snapshots)
    return dataclasses.replace(cfg, controllers=controllers, references=refs, levels=[str(x) for x in levels],
                               gating_snapshots=[int(x) for x in snaps], roles=controller_roles(node))
