"""DVC stage ``jacobian_audit``: every controller's Jacobian against the twin plant's oracle (twin only).

Writes ``reports/metrics/jacobian_audit.json`` — ``{level: {CONTROLLER: {cosine_mean,
rel_error_mean, scale_mean, sign_flip_cosine, ...}}}`` at fresh states at rest, ``visited:
{level: {CONTROLLER: {...}}}`` on the states the evaluation's tracking episodes visited with the
J each controller used there (``data/eval/<label>/tracking/jacobians.npz``: this stage runs after
the evaluate items), plus ``meta`` (timing, references, the MLflow run record) — and
``reports/figures/jacobian_audit.png``. On bench data
(``collect.source: bench``) there is no oracle: both outputs say "skipped" and why, exit 0.
See robot/experiments/audit.py and docs/control.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from robot.config import workdir_root
from robot.data.sources import skip_twin_only
from robot.experiments.audit import (
    VISITED_FILE,
    audit,
    audit_sources,
    audit_visited,
    figure,
    read_visited,
)
from robot.experiments.registry import controller_specs
from robot.io import write_json_atomic
from robot.kinematics.difficulty import LEVELS
from robot.params import Params, load_checked
from robot.sim.plant import Plant
from robot.tracking import flatten, optional_stage_run, run_record

METRICS = "reports/metrics/jacobian_audit.json"
FIGURE = "reports/figures/jacobian_audit.png"
SECTIONS = ["robot", "sim", "difficulty", "fidelity", "control", "evaluate", "jacobian_audit", "collect.source", "camera.fps"]
EVAL_DIR = "data/eval"


def visited_records(p: Params, root: Path) -> dict:
    """label → the visited-Jacobian record of its tracking item (every controller of evaluate.controllers;
    none when tracking is not an evaluate task). A missing file is an error naming the stage that writes it."""
    if "tracking" not in p.evaluate.tasks:  # validated by load_checked (the params root model)
        return {}
    out = {}
    for label in controller_specs(p):
        path = root / EVAL_DIR / label / "tracking" / VISITED_FILE
        if not path.exists():
            raise FileNotFoundError(f"{path}: missing; the DVC stage evaluate@{label} writes it (task tracking)")
        out[label] = read_visited(path)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", default=None, help="models directory (default: <repo>/models)")
    ap.add_argument("--no-mlflow", action="store_true")
    args = ap.parse_args(argv)
    p = load_checked()
    root = workdir_root()
    (root / FIGURE).parent.mkdir(parents=True, exist_ok=True)
    if skip_twin_only(p, "jacobian_audit", "compares each Jacobian with the twin plant's own, and the real "
                      "robot has no oracle Jacobian", root / METRICS, ("Jacobian audit", root / FIGURE)):
        return 0
    robot, cfg = p.robot, p.jacobian_audit
    models = Path(args.models) if args.models else root / "models"
    t0 = time.perf_counter()

    with optional_stage_run(not args.no_mlflow, "jacobian_audit", sections=SECTIONS,
                            inputs=[models, root / EVAL_DIR], p=p) as r:
        plant = Plant(robot, p.sim.plant, seed=cfg.seed, session_index=0)
        sources = audit_sources(p, plant, models)
        step = p.fidelity.fd_step_mm
        report, extra = audit(plant, robot, p.difficulty, cfg, step, sources)
        levels = [lv for lv in LEVELS if lv in p.evaluate.tracking.levels]
        # the twin of each tracking job: SimBench(seed) builds Plant(robot, sim.plant, seed, session 0)
        visited, vextra = audit_visited(lambda seed: Plant(robot, p.sim.plant, seed=seed, session_index=0),
                                        robot, step, visited_records(p, root), levels)
        report["visited"] = visited
        figure(report, extra, str(root / FIGURE), visited_extra=vextra)
        report["meta"] = {"elapsed_s": time.perf_counter() - t0,
                          "reference": [k for k, s in sources.items() if s.reference]}
        if r is not None:
            import mlflow  # mlflow: loaded where the stage logs to it

            report["meta"]["mlflow"] = run_record(r)
            flat = flatten({**{lv: report[lv] for lv in LEVELS}, "visited": visited})
            mlflow.log_metrics({k.replace("/", "_")[:250]: float(v) for k, v in flat.items()
                                if k.endswith(("_mean", "_cosine")) and v not in (None, "None")})
            mlflow.log_artifact(str(root / FIGURE))
    write_json_atomic(root / METRICS, report)
    for where, blocks in (("rest", {lv: report[lv] for lv in LEVELS}), ("visited", visited)):
        for lv, by in blocks.items():
            for k, b in by.items():
                flip = b["sign_flip_cosine"]
                print(f"{where:7s} {lv:8s} {k:12s} cos {b['cosine_mean']:.3f}  rel {b['rel_error_mean']:.3f}  "
                      f"scale {b['scale_mean']:.2f}  flip-cos {'-' if flip is None else f'{flip:.3f}'} "
                      f"({b['n_sign_flip']}/{b['n_states']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
