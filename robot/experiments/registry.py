"""The controller registry: one place maps a label to what it runs.

``evaluate.controllers`` in params.yaml is a mapping label → spec with every field explicit
(docs/experiments.md)::

    PHY:     {model: null,    jacobian: phy, kind: one_step, fusion: paper, paper: true, reference: false}
    HYBRID:  {model: hybrid,  jacobian: net, kind: one_step, fusion: paper, paper: true, reference: false}

* ``model``: a trained mode under ``models/<mode>/model.pt``, or null (no network);
* ``jacobian``: the Jacobian source, a row of :data:`JACOBIANS` (one table, saying what each source
  needs: a trained model, the twin);
* ``kind`` / ``fusion``: override ``control.jnet.kind`` / ``control.jnet.fusion`` for this controller
  (applied once, when the controller's source is built: :func:`build_controller`);
* ``paper``: one of the paper's controllers (reports list them first, claims are about them);
* ``reference``: not a deployable controller (e.g. the twin's own Jacobian), marked in reports.

A new controller is one params entry; a new Jacobian source one row here plus its source in
robot/control/sources.py (docs/extending.md). The tasks are in their own table,
:data:`robot.experiments.tasks.TASKS`.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from robot.config import ParamsError, RobotConfig, from_dict, workdir_root
from robot.control.online import Actuation
from robot.sim.config import actuation_numbers

if TYPE_CHECKING:  # robot.control imports torch: loaded when a controller is built, not to read params
    from robot.control.config import ControlConfig
    from robot.control.controller import ShapeController
    from robot.params import Params


@dataclasses.dataclass(frozen=True)
class ControllerSpec:
    """One entry of ``evaluate.controllers`` (``label`` is its key)."""

    label: str
    model: str | None
    jacobian: str
    kind: Literal["one_step", "steady"]
    fusion: Literal["paper", "output"]
    paper: bool
    reference: bool

    def validate(self, name: str) -> None:
        if self.jacobian not in JACOBIANS:
            raise ParamsError(f"{name}.jacobian: unknown Jacobian source {self.jacobian!r} "
                              f"(known: {', '.join(JACOBIANS)})")
        if JACOBIANS[self.jacobian].needs_model and self.model is None:
            raise ParamsError(f"{name}.model: jacobian {self.jacobian!r} needs a trained model (a mode under models/)")

    def model_path(self, models_dir: Path | None = None) -> Path | None:
        """``<models_dir>/<model>/model.pt`` (default: the work tree's models/), None without a model."""
        if self.model is None:
            return None
        return (workdir_root() / "models" if models_dir is None else Path(models_dir)) / self.model / "model.pt"


def parse_specs(mapping: Any, name: str = "evaluate.controllers") -> dict[str, ControllerSpec]:
    """The specs of a label → fields mapping, in its order; errors name ``<name>.<label>.<field>``."""
    if not isinstance(mapping, dict) or not mapping:
        raise ParamsError(f"{name}: expected a non-empty mapping label → spec, got {mapping!r}")
    out: dict[str, ControllerSpec] = {}
    for label, fields in mapping.items():
        key = f"{name}.{label}"
        if not isinstance(label, str) or not label:
            raise ParamsError(f"{name}: controller labels are non-empty strings, got {label!r}")
        if not isinstance(fields, dict):
            raise ParamsError(f"{key}: expected a mapping of {', '.join(_FIELDS)}, got {fields!r}")
        if "label" in fields:
            raise ParamsError(f"{key}.label: unknown key (the label is the mapping's key)")
        missing = [f for f in _FIELDS if f not in fields]
        if missing:
            raise ParamsError(f"{key}.{missing[0]}: missing key (every field is explicit: {', '.join(_FIELDS)})")
        out[label] = from_dict(ControllerSpec, {"label": label, **fields}, key)
    lower = [k.lower() for k in out]
    dup = sorted({k for k in lower if lower.count(k) > 1})
    if dup:
        raise ParamsError(f"{name}: labels differ only in case ({dup[0]}); names are case-insensitive on the CLI")
    return out


def controller_specs(p: Params) -> dict[str, ControllerSpec]:
    """``evaluate.controllers`` of the typed params ``p`` as specs, in params order."""
    return parse_specs(p.evaluate.controllers)


def spec_by_name(specs: dict[str, ControllerSpec], name: str) -> ControllerSpec:
    """The spec whose label matches ``name`` case-insensitively; KeyError naming the known labels."""
    for label, spec in specs.items():
        if label.lower() == name.lower():
            return spec
    raise KeyError(f"unknown controller {name!r} (evaluate.controllers has {', '.join(specs)})")


# --------------------------------------------------------------------------- building controllers


def _model_for(spec: ControllerSpec, model_path: Path | None) -> Any:
    """The trained network of ``spec`` (its source ``needs_model``), loaded; a missing file names the stage to run."""
    path = model_path or spec.model_path()
    assert path is not None  # validate(): a source that needs a model has one
    if not Path(path).exists():
        raise FileNotFoundError(f"{path}: no trained model for controller {spec.label} "
                                f"(run `dvc repro train@{spec.model}`)")
    from robot.model.io import load_model  # torch: loaded when a controller is built, not to read params

    return load_model(path)


@dataclasses.dataclass(frozen=True)
class JacobianEntry:
    """One row of the Jacobian-source table: what the source is and what building it needs. The source
    itself is :func:`robot.control.sources.build_source`'s of the same name (robot/control/sources.py)."""

    what: str  # one line (messages, docs)
    needs_model: bool  # a trained network: the spec's ``model`` (models/<model>/model.pt), loaded
    needs_twin: bool  # the twin's plant (the in-process bench): runs on ``evaluate.bench: twin`` only


# spec.jacobian → what it needs: the ONE table of Jacobian sources (a controller is one params entry naming one)
JACOBIANS: dict[str, JacobianEntry] = {
    "phy": JacobianEntry("the PCC model's Jacobian alone: no network, β ≡ 1", needs_model=False, needs_twin=False),
    "net": JacobianEntry("a trained network's Jacobian, fused with PCC's (``fusion``)", needs_model=True,
                         needs_twin=False),
    "oracle": JacobianEntry("the twin plant's own Jacobian", needs_model=False, needs_twin=True),  # a reference
    "model_less": JacobianEntry("an online estimate from observed motion, no training", needs_model=False,
                                needs_twin=False),
    "phy_kf": JacobianEntry("PCC plus a Kalman-filtered online correction, no training", needs_model=False,
                            needs_twin=False),
}


def twin_only(spec: ControllerSpec) -> str | None:
    """Why ``spec`` runs on the in-process twin only (``evaluate.bench: twin``), or None: its Jacobian
    source reads the twin's plant, which a hardware bench does not have (the evaluation skips it
    there and says so, robot/experiments/evaluation.py)."""
    entry = JACOBIANS.get(spec.jacobian)
    if entry is None or not entry.needs_twin:
        return None
    return f"{spec.jacobian!r} is {entry.what}"


def _build(spec: ControllerSpec, entry: JacobianEntry, robot: RobotConfig, cc: ControlConfig, hz: float,
           bench: Any, model_path: Path | None) -> ShapeController:
    """The one controller with the spec's Jacobian source; ``kind`` / ``fusion`` are applied here, once
    (passed to the source; ``control`` stays as params say)."""
    from robot.control.controller import controller_for  # torch: loaded when a controller is built

    if entry.needs_twin and getattr(bench, "oracle_jacobian", None) is None:  # what the twin bench supplies
        raise ParamsError(f"evaluate.controllers.{spec.label}.jacobian: {twin_only(spec)}; "
                          "it runs on the twin only (evaluate.bench: twin)")
    model = _model_for(spec, model_path) if entry.needs_model else None
    return controller_for(spec.jacobian, spec.label, robot, cc, hz, bench=bench, model=model,
                          kind=spec.kind, fusion=spec.fusion)


_FIELDS = tuple(f.name for f in dataclasses.fields(ControllerSpec) if f.name != "label")


def control_with_actuation(p: Params) -> ControlConfig:
    """``p.control`` with MODEL_LESS's actuation dead-band (``model_less.actuation``) derived from the robot's
    model: E6/E5 of ``sim.plant``, the frames' timing jitter and ``camera.fps``
    (:func:`robot.sim.config.actuation_numbers`). Here, where both sections are in view: robot.control reads
    nothing of sim, and params.yaml has no such key (derived, not tuned; docs/control.md)."""
    ml = p.control.model_less
    act = Actuation(**actuation_numbers(p.sim, p.camera.fps), vision_sd_mm=ml.vision_sd_mm)
    return dataclasses.replace(p.control, model_less=dataclasses.replace(ml, actuation=act))


def build_controller(spec: ControllerSpec, p: Params, bench: Any, *,
                     robot: RobotConfig | None = None, model_path: Path | None = None) -> ShapeController:
    """The controller of ``spec`` for ``bench`` from the typed params ``p`` (``control``, ``bench.control_hz``);
    ``robot`` (default ``p.robot``) carries the bounds it enforces, ``model_path`` overrides
    ``models/<model>/model.pt``."""
    import torch  # the controller's thread count and FP mode: torch is loaded when a controller is built

    entry = JACOBIANS.get(spec.jacobian)
    if entry is None:
        raise ParamsError(f"evaluate.controllers.{spec.label}.jacobian: unknown Jacobian source "
                          f"{spec.jacobian!r} (known: {', '.join(JACOBIANS)})")
    cc = control_with_actuation(p)
    torch.set_num_threads(cc.threads)
    torch.set_flush_denormal(True)  # a converged loop feeds tiny values: denormals are slow on CPU
    hz = p.bench.control_hz  # the one control rate of every bench
    return _build(spec, entry, robot or p.robot, cc, hz, bench, model_path)
