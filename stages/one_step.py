"""DVC stage `one_step`: one-step prediction error of every mode on the held-out test sessions.

    python stages/one_step.py [--no-mlflow]

:func:`robot.model.one_step.evaluate_modes` for each mode in ``train.modes`` (paper modes first).
Writes reports/metrics/one_step.json as {"PHY"|"PURE_NN"|"HYBRID"|<ABLATION>: {"easy", "medium",
"extreme"}} (mean mm; null where a level has no test rows) and reports/metrics/one_step_detail.json
(median, p95, tip error, row counts, the MLflow run id); MLflow: the same table via
``mlflow.log_table`` (one_step.json).
"""

from __future__ import annotations

import argparse
import sys

import pandas as pd
import torch

from robot.config import workdir_root
from robot.io import write_json_atomic
from robot.kinematics.difficulty import LEVELS
from robot.model.config import MODES
from robot.model.one_step import TEST, evaluate_modes
from robot.params import load_checked
from robot.tracking import optional_stage_run, run_record


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-mlflow", action="store_true")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    root = workdir_root()
    p = load_checked()
    cfg, tcfg, mcfg = p.one_step, p.train, p.model
    modes = [m for m in MODES if m in tcfg.modes]  # paper modes first, then ablations
    test = pd.read_parquet(root / TEST)
    with optional_stage_run(not args.no_mlflow, "one_step", inputs=[TEST, "models"], p=p) as run:
        summary, rows = evaluate_modes(test, modes, list(LEVELS), root, mcfg, cfg.batch_size)
        record: dict[str, str] = {}
        if run is not None:
            import mlflow  # mlflow: loaded only when the stage logs to it

            record = run_record(run)
            mlflow.log_table(data=pd.DataFrame(rows), artifact_file="one_step.json")
            for r in rows:
                if r["mean_mm"] is not None:
                    mlflow.log_metric(f"{r['controller']}_{r['difficulty']}_mm", r["mean_mm"])
    write_json_atomic(root / "reports" / "metrics" / "one_step.json", summary)
    write_json_atomic(root / "reports" / "metrics" / "one_step_detail.json",
                      {"rows": rows, "test_rows": len(test), **record})
    for label, levels in summary.items():
        cells = ", ".join(f"{k} {v:.3f}" if v is not None else f"{k} -" for k, v in levels.items())
        print(f"one_step {label}: {cells} mm", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
