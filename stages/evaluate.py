"""DVC stages `controllers`, `evaluate` (one matrix item = one controller, every task in turn) and `evaluate_summary`.

    python stages/evaluate.py --freeze                       # data/controllers/<label>/
    python stages/evaluate.py --controller HYBRID [--task tracking] [--no-mlflow]
    python stages/evaluate.py --summary [--no-mlflow]

``--controller`` is a label of ``evaluate.controllers`` (robot/experiments/registry.py); the DVC item
of a controller runs every task of ``evaluate.tasks`` in turn in this one process (one start-up,
one dvc.lock rewrite for all of them); ``--task`` runs one. Each task runs on ``evaluate.bench``
(twin | emulator | serial) and writes ``data/eval/<label>/<task>/`` (episodes.parquet, metrics.json)
plus its own MLflow run; the summary writes
reports/metrics/{tracking,obstacle,gating}.json. All of it is robot/experiments/evaluation.py,
which ``robot bench-eval`` calls too (docs/experiments.md).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from robot.config import workdir_root
from robot.experiments import evaluation as ev
from robot.experiments.registry import controller_specs, spec_by_name
from robot.params import load_checked


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", help="a label of evaluate.controllers (case-insensitive)")
    ap.add_argument("--task", choices=list(ev.TASKS))
    ap.add_argument("--freeze", action="store_true", help="write data/controllers/<label>/ (spec + model copy)")
    ap.add_argument("--summary", action="store_true", help="aggregate data/eval into reports/metrics")
    ap.add_argument("--no-mlflow", action="store_true")
    args = ap.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    p = load_checked()
    root = workdir_root()
    if args.freeze:
        index = ev.freeze_controllers(p, root / ev.CONTROLLERS_DIR, mlflow_on=not args.no_mlflow)
        print(json.dumps({k: v.get("model_md5") for k, v in index.items()}))
        return 0
    if args.summary:
        out = ev.summarise(root / "data/eval", p, not args.no_mlflow)
        ev.print_table(out["tracking"], p.evaluate.tracking.levels)
        return 0
    if not args.controller:
        ap.error("--controller (or --freeze / --summary) is required")
    try:
        spec = spec_by_name(controller_specs(p), args.controller)
    except KeyError as e:
        ap.error(str(e))
    tasks = [args.task] if args.task else p.evaluate.tasks
    for task in tasks:
        res = ev.run_item(spec, task, p, root / "data/eval" / spec.label / task,
                          mlflow_on=not args.no_mlflow, model_path=ev.frozen_model(spec.label, spec))
        print(json.dumps({"controller": res["controller"], "task": task, "bench": res["bench"],
                          "wall_s": round(res["wall_s"], 1)}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
