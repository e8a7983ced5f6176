"""The root params model: the whole of ``params.yaml`` as one typed, validated object.

:func:`load_root` builds every section's dataclass (the same loaders the stages use, so the
cross-section rules hold: ``features.balance`` takes ``curate.boundary_margin_mm``, ``report`` folds
``evaluate``), rejects an unknown top-level section, and fails with the dotted key of the first bad
knob anywhere. Stages still read only their own sections (DVC granularity); they validate the whole
tree first through :func:`robot.config.load_checked`, the CLI through :func:`load_root`.

This module imports every section's dataclass, so it sits just below ``robot.cli`` in the layers
(.importlinter); ``robot.config`` reaches it by name only (docs/architecture.md, "Params").
"""

from __future__ import annotations

import copy
import dataclasses
import math
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from robot.bench.serial import BenchConfig, bench_config
from robot.config import (
    CameraConfig,
    ParamsError,
    RobotConfig,
    camera_config,
    load_params,
    load_section,
    robot_config,
)
from robot.control.config import ControlConfig, control_config
from robot.data.collect import CollectConfig
from robot.data.curation import CurateConfig, curation_config
from robot.data.features import FeaturesConfig, features_config
from robot.experiments.audit import AuditConfig, audit_config
from robot.experiments.config import EvaluateConfig, evaluate_config
from robot.experiments.plants import PlantsConfig, plants_config
from robot.kinematics.difficulty import DifficultyConfig, difficulty_config
from robot.model.config import (
    ModelConfig,
    OneStepConfig,
    TrainConfig,
    model_config,
    one_step_config,
    train_config,
)
from robot.reports.config import ReportConfig, report_config
from robot.session.jams import CalibrateConfig
from robot.session.writer import SessionConfig, session_config
from robot.sim.config import SimConfig, sim_config
from robot.sim.fidelity import FidelityConfig, fidelity_config
from robot.studies.config import SeedsConfig, seeds_config
from robot.sysid.drift import MonitorConfig
from robot.sysid.fit import SysIdConfig
from robot.sysid.pipeline import monitor_config, sysid_config
from robot.tracking import MlflowConfig, mlflow_config
from robot.vision.markers import VisionConfig, vision_config


@dataclasses.dataclass(frozen=True)
class Params:
    """Every top-level section of params.yaml, in the file's order (shared concepts, benches, stages).

    The library reads typed sections from it (``p.evaluate.tracking.steps``, ``p.bench``).
    ``raw`` is the validated tree as read (the MLflow params of a stage run log it; a variant of the
    params, e.g. a ladder rung, is :meth:`with_overrides`, validated again).
    """

    robot: RobotConfig
    camera: CameraConfig
    vision: VisionConfig
    difficulty: DifficultyConfig
    tracking: MlflowConfig
    profile: str
    sim: SimConfig
    bench: BenchConfig
    fidelity: FidelityConfig
    collect: CollectConfig
    session: SessionConfig
    calibrate: CalibrateConfig
    curate: CurateConfig
    features: FeaturesConfig
    model: ModelConfig
    train: TrainConfig
    one_step: OneStepConfig
    control: ControlConfig
    jacobian_audit: AuditConfig
    evaluate: EvaluateConfig
    report: ReportConfig
    system_id: SysIdConfig
    monitor: MonitorConfig
    plants: PlantsConfig
    seeds: SeedsConfig
    raw: Mapping[str, Any] = dataclasses.field(repr=False, compare=False, kw_only=True)

    def with_overrides(self, values: Mapping[str, Any]) -> Params:
        """These params with dotted keys set (``{"evaluate.bench": "emulator"}``), validated again: how a
        variant is made (a ladder rung, a seed of the seed study, a bench command's evaluation). A method,
        so the layers below this module make variants without importing it."""
        raw = copy.deepcopy(dict(self.raw))
        for dotted, value in values.items():
            node = raw
            *path, leaf = dotted.split(".")
            for part in path:
                if not isinstance(node.get(part), dict):
                    raise ParamsError(f"{dotted}: no section {part!r} to set it in")
                node = node[part]
            if leaf not in node:
                raise ParamsError(f"{dotted}: unknown key")
            node[leaf] = copy.deepcopy(value)
        return load_root(raw)


# section -> its loader (the one each stage calls: cross-section rules included)
LOADERS: dict[str, typing.Callable[[dict[str, Any]], Any]] = {
    "robot": robot_config,
    "camera": camera_config,
    "vision": vision_config,
    "difficulty": difficulty_config,
    "tracking": mlflow_config,
    "sim": sim_config,
    "bench": bench_config,
    "fidelity": fidelity_config,
    "collect": lambda p: load_section(CollectConfig, "collect", p),
    "session": session_config,
    "calibrate": lambda p: load_section(CalibrateConfig, "calibrate", p),
    "curate": curation_config,
    "features": features_config,
    "model": model_config,
    "train": train_config,
    "one_step": one_step_config,
    "control": control_config,
    "jacobian_audit": audit_config,
    "evaluate": evaluate_config,
    "report": report_config,
    "system_id": sysid_config,
    "monitor": monitor_config,
    "plants": plants_config,
    "seeds": seeds_config,
}


def load_root(params: Mapping[str, Any] | str | Path) -> Params:
    """Validate the whole params tree (a dict or a params file) at once; errors name the dotted key."""
    if isinstance(params, Params):
        return params
    data = dict(params) if isinstance(params, Mapping) else load_params(params)
    names = [f.name for f in dataclasses.fields(Params) if f.name != "raw"]
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise ParamsError(f"{unknown[0]}: unknown section (known: {', '.join(names)})")
    missing = [n for n in names if n not in data]
    if missing:
        raise ParamsError(f"{missing[0]}: missing section")
    reject_nonfinite(data)
    if not isinstance(data["profile"], str):
        raise ParamsError(f"profile: expected a string, got {data['profile']!r}")
    root = Params(profile=data["profile"], **{name: load(data) for name, load in LOADERS.items()},
                  raw=copy.deepcopy(data))
    _check_across_sections(root)
    return root


def load_checked(path: str | Path | None = None) -> Params:
    """Read params.yaml (default: the working root's) and validate the whole tree: what every stage,
    the CLI and the recipes start from. A bad knob anywhere fails with its dotted name."""
    return load_root(load_params(path))


def reject_nonfinite(node: Any, key: str = "") -> None:
    """Every number of params is finite: a NaN or inf anywhere is an error naming its dotted key.

    One rule for every section's dataclass, run before any of them is built: a NaN passes every
    ``x <= 0`` check (it compares false), so a range check alone would let it through.
    """
    if isinstance(node, dict):
        for k, v in node.items():
            reject_nonfinite(v, f"{key}.{k}" if key else str(k))
    elif isinstance(node, (list, tuple)):
        for i, v in enumerate(node):
            reject_nonfinite(v, f"{key}[{i}]")
    elif isinstance(node, float) and not math.isfinite(node):
        raise ParamsError(f"{key}: must be a finite number, got {node!r}")


def _check_across_sections(p: Params) -> None:
    """Rules between sections that no one section's loader can see."""
    _check_plant_ranges(p)
    easy = p.collect.babbling.walk.easy_bend_rad
    if easy > p.difficulty.easy_max_bend_rad:
        raise ParamsError(f"collect.babbling.walk.easy_bend_rad: {easy} is above difficulty.easy_max_bend_rad "
                          f"({p.difficulty.easy_max_bend_rad}): the babbling's Easy legs would leave the Easy level")


def _check_plant_ranges(p: Params) -> None:
    """The plant sweep draws only plants system_id could identify: each range inside its search bounds."""
    for key, (lo, hi) in p.plants.ranges.items():
        bound = p.system_id.bounds.get(key)
        if bound is not None and not (bound[0] <= lo and hi <= bound[1]):
            raise ParamsError(f"plants.ranges.{key}: [{lo}, {hi}] leaves system_id.bounds.{key} {bound}")
