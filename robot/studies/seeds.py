"""The training seed as a measured factor (issue 25, SPEC §6): K seeds per trained mode, each evaluated.

    python -m robot.profiles seeds              # the plan and its estimated cost
    python -m robot.profiles seeds --run        # train, evaluate, summarise (finished units are kept)
    python -m robot.cli.seeds [--run]            # the same

It runs after the default pipeline (it reads data/features and data/calibration, and the default
run's stage times for the estimate). Below ``seeds.out_dir`` (git- and DVC-ignored):

* ``seed-<s>/models/<mode>/``, ``seed-<s>/reports/…/train/<mode>.*``: every trainable mode a
  controller of ``evaluate.controllers`` uses, trained with ``train.fit.seed = s``;
* ``seed-<s>/eval/<LABEL>/<task>/``: each controller with a trained model, on ``seeds.tasks``;
* ``fixed/eval/<LABEL>/<task>/``: the controllers without one (PHY, MODEL_LESS, ORACLE) do not
  depend on the training seed: evaluated once, linked into every ``seed-<s>/eval/``;
* ``seed-<s>/metrics/{tracking,gating,obstacle}.json``: the pipeline's own summary of seed s
  (``robot.experiments.evaluation.summarise``), and its claim verdicts (``robot.reports.results``).

Then one summary, ``seeds.summary`` (reports/metrics/seeds.json; :mod:`robot.studies.summary`), that
:func:`robot.seed_report.render_seeds_section` turns into RESULTS.md's "Training seeds" section.
A unit (one training, one item) whose inputs and params have not changed since it finished is
not rerun: a killed study resumes.

The study takes the validated params (``robot.params.Params``) and makes its variants of them (a
seed's ``train.fit.seed``, a seed's summary inputs) with ``p.with_overrides``, validated again.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing as mp
import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from robot.config import ParamsError
from robot.experiments.evaluation import item_inputs, run_item, summarise
from robot.experiments.registry import ControllerSpec, controller_specs
from robot.io import write_json_atomic
from robot.model.config import mode_spec
from robot.model.run import FEATURES, fingerprint, train_mode
from robot.reports.inputs import load_inputs
from robot.reports.results import evaluate_claims
from robot.seed_report import feature_tables_md5
from robot.studies.config import SeedsConfig
from robot.studies.rerun import compare_tracking
from robot.studies.summary import study_summary
from robot.tracking import hash_path, params_hash

if TYPE_CHECKING:
    from robot.params import Params

# what an evaluate item depends on (dvc.yaml's evaluate params): a unit reruns when one changes
ITEM_SECTIONS = ("robot", "camera", "sim", "difficulty", "vision", "control", "evaluate", "bench")


@dataclasses.dataclass(frozen=True)
class StudyPlan:
    """What the study runs: the seeds, the modes it trains, the controllers per seed and once."""

    seeds: list[int]
    modes: list[str]  # trainable modes a controller uses
    learned: list[str]  # labels with a trained model: one item per seed and task
    fixed: list[str]  # labels without one (or with an untrained mode): one item per task
    tasks: list[str]
    default_seed: int  # train.fit.seed: the default pipeline's seed

    def units(self) -> dict[str, int]:
        return {"trainings": len(self.seeds) * len(self.modes),
                "items": len(self.tasks) * (len(self.seeds) * len(self.learned) + len(self.fixed))}


def plan_study(p: Params) -> StudyPlan:
    """The study of ``p``: ``p.seeds`` × the trainable modes of ``evaluate.controllers``."""
    cfg = p.seeds
    specs = controller_specs(p)
    ev_tasks = p.evaluate.tasks
    bad = [t for t in cfg.tasks if t not in ev_tasks]
    if bad:
        raise ParamsError(f"seeds.tasks: {bad[0]!r} is not in evaluate.tasks ({', '.join(ev_tasks)})")
    trained = [label for label, s in specs.items() if s.model is not None and mode_spec(s.model).trainable]
    modes = list(dict.fromkeys(specs[label].model for label in trained))
    return StudyPlan(list(cfg.train_seeds), [m for m in modes if m is not None], trained,
                     [label for label in specs if label not in trained], list(cfg.tasks),
                     int(p.train.fit.seed))


def seed_params(p: Params, seed: int) -> Params:
    """``p`` with ``train.fit.seed = seed`` (nothing else changes)."""
    return p.with_overrides({"train.fit.seed": int(seed)})


def seed_dir(out: Path, seed: int) -> Path:
    return out / f"seed-{seed}"


def _trained_already(root: Path, p: Params, mode: str, dest: Path) -> bool:
    """Whether ``dest`` holds this mode trained on today's features with today's params (``p``)."""
    cfg_path = dest / "models" / mode / "config.json"
    metrics = dest / "reports" / "metrics" / "train" / f"{mode}.json"
    if not (cfg_path.exists() and metrics.exists() and (dest / "models" / mode / "model.pt").exists()):
        return False
    fp = fingerprint(mode, p.model, p.train, hash_path(root / FEATURES))
    return json.loads(cfg_path.read_text()).get("fingerprint") == fp


def training_metrics(plan: StudyPlan, seed: int, out: Path) -> dict[str, Any]:
    """Mode → the training metrics of ``seed`` (every mode of the plan must have been trained)."""
    dest = seed_dir(out, seed)
    return {mode: json.loads((dest / "reports" / "metrics" / "train" / f"{mode}.json").read_text())
            for mode in plan.modes}


def train_study(root: Path, p: Params, plan: StudyPlan, out: Path, mlflow_on: bool,
                workers: int) -> dict[int, dict[str, Any]]:
    """Every (seed, mode) of the plan not yet trained, ``workers`` at a time, each in its own spawned
    process (so the results do not depend on ``workers``); returns seed → mode → training metrics."""
    units = [(root, seed_params(p, s), mode, seed_dir(out, s), mlflow_on, s) for s in plan.seeds
             for mode in plan.modes]
    todo = [u for u in units if not _trained_already(u[0], u[1], u[2], u[3])]
    for unit in todo:
        print(f"seeds: train@{unit[2]}, seed {unit[5]}", file=sys.stderr, flush=True)
    if todo:
        with mp.get_context("spawn").Pool(min(workers, len(todo)), maxtasksperchild=1) as pool:
            pool.map(_train_unit, todo, chunksize=1)
    return {s: training_metrics(plan, s, out) for s in plan.seeds}


def _train_unit(args: tuple[Path, Params, str, Path, bool, int]) -> None:
    root, p, mode, dest, mlflow_on, seed = args
    train_mode(root, p, mode, log_mlflow=mlflow_on, resume=True, progress=False, out_root=dest,
               tags={"study": "seeds", "train_seed": str(seed)})


def _item_fingerprint(p: Params, spec: ControllerSpec, task: str, model_path: Path | None) -> str:
    """The hash of what an item depends on: its sections of the params as read (``p.raw``), its
    controller's spec, its task and its input files."""
    inputs = {Path(x).as_posix(): hash_path(Path(x)) for x in item_inputs(spec, model_path) if Path(x).exists()}
    return params_hash({"sections": {k: p.raw.get(k) for k in ITEM_SECTIONS}, "spec": dataclasses.asdict(spec),
                        "task": task, "inputs": inputs})


def evaluate_unit(p: Params, spec: ControllerSpec, task: str, dest: Path, model_path: Path | None,
                  mlflow_on: bool) -> None:
    """One item (``run_item``) into ``dest``, unless it finished there with the same inputs and params."""
    fp = _item_fingerprint(p, spec, task, model_path)
    marker = dest / "study_unit.json"
    if marker.exists() and (dest / "metrics.json").exists() and json.loads(marker.read_text()).get("fingerprint") == fp:
        return
    print(f"seeds: evaluate {spec.label} × {task} -> {dest}", file=sys.stderr, flush=True)
    run_item(spec, task, p, dest, mlflow_on=mlflow_on, stage="seeds", model_path=model_path)
    write_json_atomic(marker, {"fingerprint": fp})


def _link_fixed(out: Path, seed: int, plan: StudyPlan) -> Path:
    """seed-<s>/eval/<fixed label> → ../../fixed/eval/<fixed label> (one evaluation, every seed's view)."""
    eval_dir = seed_dir(out, seed) / "eval"
    eval_dir.mkdir(parents=True, exist_ok=True)
    for label in plan.fixed:
        link = eval_dir / label
        if link.is_symlink() or link.exists():
            if link.is_symlink():
                link.unlink()
            else:
                raise FileExistsError(f"{link}: expected a link to fixed/eval/{label}, found a folder")
        link.symlink_to(Path("..") / ".." / "fixed" / "eval" / label, target_is_directory=True)
    return eval_dir


def evaluate_study(p: Params, plan: StudyPlan, out: Path, mlflow_on: bool) -> None:
    """The fixed controllers once, then every learned controller with each seed's models."""
    specs = controller_specs(p)
    for label in plan.fixed:
        for task in plan.tasks:
            evaluate_unit(p, specs[label], task, out / "fixed" / "eval" / label / task,
                          specs[label].model_path(), mlflow_on)
    for seed in plan.seeds:
        models = seed_dir(out, seed) / "models"
        for label in plan.learned:
            for task in plan.tasks:
                evaluate_unit(p, specs[label], task, seed_dir(out, seed) / "eval" / label / task,
                              specs[label].model_path(models), mlflow_on)
        _link_fixed(out, seed, plan)


def summarise_seed(root: Path, p: Params, plan: StudyPlan, out: Path, seed: int) -> dict[str, Any]:
    """Seed s as the pipeline would report it: its tracking/gating/obstacle JSON and claim verdicts
    (variants of ``p`` for the study's tasks and the seed's report inputs)."""
    # matplotlib (robot.reports.figures, imported by build): only once a seed is summarised
    from robot.reports.build import folder_labels, with_present_controllers

    d = seed_dir(out, seed)
    ev = p.with_overrides({"evaluate.tasks": list(plan.tasks)})
    metrics = summarise(d / "eval", ev, mlflow_on=False, out_dir=d / "metrics")
    rel = d.relative_to(root).as_posix() if d.is_relative_to(root) else d.as_posix()
    rp = ev.with_overrides({f"report.inputs.{key}": path for key, path in {
        "tracking": f"{rel}/metrics/tracking.json", "gating": f"{rel}/metrics/gating.json",
        "obstacle": f"{rel}/metrics/obstacle.json", "train_metrics": f"{rel}/reports/metrics/train",
        "train_curves": f"{rel}/reports/plots/train", "eval_dir": f"{rel}/eval"}.items()})
    cfg = rp.report
    inp = load_inputs(root, cfg, folder_labels(rp.evaluate.controllers))
    claims = evaluate_claims(inp, with_present_controllers(cfg, inp))
    verdicts = {c.id: {"verdict": c.verdict, "twin": c.twin, "statement": c.statement} for c in claims}
    write_json_atomic(d / "metrics" / "claims.json", verdicts)
    return {"tracking": metrics["tracking"], "claims": verdicts}


def run_study(root: Path, p: Params, mlflow_on: bool = True) -> dict[str, Any]:
    """The whole recipe of ``p``; writes ``seeds.summary`` and
    returns it."""
    cfg: SeedsConfig = p.seeds
    plan = plan_study(p)
    out = root / cfg.out_dir
    t0 = time.perf_counter()
    trainings = train_study(root, p, plan, out, mlflow_on, cfg.train_workers or os.cpu_count() or 1)
    evaluate_study(p, plan, out, mlflow_on)
    per_seed = {s: summarise_seed(root, p, plan, out, s) for s in plan.seeds}
    rows = {s: _tracking_rows(seed_dir(out, s) / "eval", plan) for s in plan.seeds}
    summary = study_summary(plan, cfg, p, rows, per_seed, trainings)
    md5, wall = feature_tables_md5(root / FEATURES), round(time.perf_counter() - t0, 1)
    summary["meta"].update(wall_s=wall, wall_s_total=round(wall + _earlier_wall_s(root / cfg.summary, md5), 1),
                           features_md5=md5, estimate=estimate_cost(root, plan))
    summary["default_seed_rerun"] = default_seed_rerun(root, p, plan, per_seed)
    write_json_atomic(root / cfg.summary, summary)
    return summary


def _earlier_wall_s(path: Path, features_md5: str) -> float:
    """The wall time the study's earlier sessions on the same feature tables spent (a resumed or
    re-summarised study keeps the time its units took): the last summary's ``wall_s_total``."""
    if not path.is_file():
        return 0.0
    meta = json.loads(path.read_text()).get("meta", {})
    if meta.get("features_md5") != features_md5:
        return 0.0
    return float(meta.get("wall_s_total", meta.get("wall_s", 0.0)))


def default_seed_rerun(root: Path, p: Params, plan: StudyPlan,
                       per_seed: dict[int, dict[str, Any]]) -> dict[str, Any] | None:
    """The study's run of ``train.fit.seed`` against the committed tracking.json (``report.inputs``):
    training and evaluation rerun from the same feature tables, so on one machine every cell should
    agree (issue 25), within ``seeds.rerun_rel`` / ``seeds.rerun_abs_mm``. None when the default seed
    is not among the study's seeds."""
    cfg = p.seeds
    committed = root / p.report.inputs["tracking"]
    if plan.default_seed not in per_seed or not committed.is_file():
        return None
    res = compare_tracking(json.loads(committed.read_text()), per_seed[plan.default_seed]["tracking"],
                           cfg.rerun_rel, cfg.rerun_abs_mm)
    return {"committed": committed.relative_to(root).as_posix(), "seed": plan.default_seed, **res}


def _tracking_rows(eval_dir: Path, plan: StudyPlan) -> list[dict[str, Any]]:
    """The per-target tracking rows of every controller of one seed (learned and linked fixed)."""
    out: list[dict[str, Any]] = []
    for label in [*plan.fixed, *plan.learned]:
        item = json.loads((eval_dir / label / "tracking" / "metrics.json").read_text())
        out += item.get("rows", [])
    return out


def estimate_cost(root: Path, plan: StudyPlan) -> dict[str, Any]:
    """The study's CPU-time estimate from the default run's own times (reports/metrics): each training's
    ``train_time_s`` and each evaluate item's wall time (tracking.json ``meta.wall_s``)."""
    train_s: dict[str, float] = {}
    for mode in plan.modes:
        path = root / "reports" / "metrics" / "train" / f"{mode}.json"
        if path.exists():
            train_s[mode] = float(json.loads(path.read_text()).get("train_time_s") or 0.0)
    tr = root / "reports" / "metrics" / "tracking.json"
    walls = json.loads(tr.read_text()).get("meta", {}).get("wall_s", {}) if tr.exists() else {}
    item_s = {f"{label}/{task}": float(walls.get(f"{label}/{task}") or 0.0)
              for label in [*plan.learned, *plan.fixed] for task in plan.tasks}
    missing = [k for k, v in {**train_s, **item_s}.items() if v == 0.0]
    k = len(plan.seeds)
    total = (k * sum(train_s.values()) + k * sum(v for key, v in item_s.items() if key.split("/")[0] in plan.learned)
             + sum(v for key, v in item_s.items() if key.split("/")[0] in plan.fixed))
    return {"seconds": round(total, 1), "train_s": train_s, "item_s": item_s, "missing": missing,
            "basis": "default run's reports/metrics/train/<mode>.json train_time_s and tracking.json meta.wall_s"}


def describe(root: Path, p: Params) -> str:
    """The plan in words, with its cost estimate."""
    plan, cfg = plan_study(p), p.seeds
    est = estimate_cost(root, plan)
    lines = [f"seeds: {plan.seeds} (train.fit.seed of the default run: {plan.default_seed})",
             f"trains per seed: {', '.join(plan.modes)}; evaluates per seed: {', '.join(plan.learned)}; "
             f"once: {', '.join(plan.fixed)}; tasks: {', '.join(plan.tasks)}",
             f"units: {plan.units()}; outputs under {cfg.out_dir}/, summary {cfg.summary}",
             f"estimate: {est['seconds'] / 3600:.1f} h of the default run's stage times"
             + (f" (no time recorded for {', '.join(est['missing'])})" if est["missing"] else "")]
    return "\n".join(lines)
