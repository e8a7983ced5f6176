"""DVC stage ``loop_ladder``: from the headroom loop to the evaluation loop, one difference per rung.

Runs the twin_fidelity headroom loop and the evaluation's tracking loop on the same targets (the
evaluation's, ``fidelity.ladder``) and restores the evaluation's settings one group at a time
(robot/experiments/ladder.py). Writes ``reports/metrics/loop_ladder.json`` (per level, rung and
controller: e_mean mean / median, never converged, worst run, runs ending at a bound, plus each
target's e_mean) and the MLflow run record. Twin-only: on bench data (``collect.source: bench``) it
says "skipped: bench data" instead. See docs/control.md, "Where the loop loses".
"""

from __future__ import annotations

import argparse
import sys
import time

from robot.config import workdir_root
from robot.data.sources import skip_twin_only
from robot.experiments.ladder import run_ladder, summarise, table
from robot.io import write_json_atomic
from robot.params import load_checked
from robot.tracking import run_record, stage_run

METRICS = "reports/metrics/loop_ladder.json"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    p = load_checked()
    lc = p.fidelity.ladder
    root = workdir_root()
    if skip_twin_only(p, "loop_ladder", "runs the twin's loops, and the twin is not what the data came from",
                      root / METRICS):
        return 0
    with stage_run("loop_ladder", p=p) as run:
        import mlflow  # mlflow: loaded where the stage logs to it

        t0 = time.perf_counter()

        def progress(done: int, total: int) -> None:
            if not args.no_progress:
                print(f"\rloop_ladder: {done}/{total} jobs", end="" if done < total else "\n", file=sys.stderr)

        rows = run_ladder(p, lc.levels, lc.controllers, lc.targets_per_level, p.evaluate.workers, progress)
        report = summarise(rows, p, p.control.solver.at_limit_mm)
        report["meta"] = {"levels": lc.levels, "controllers": lc.controllers,
                          "targets_per_level": lc.targets_per_level, "elapsed_s": time.perf_counter() - t0,
                          "mlflow": run_record(run)}
        write_json_atomic(root / METRICS, report)
        for lv in lc.levels:
            for rung, cell in report[lv].items():
                for c in lc.controllers:
                    mlflow.log_metric(f"{lv}_{rung}_{c}_e_mean_mm", cell[c]["e_mean_mm"])
                    mlflow.log_metric(f"{lv}_{rung}_{c}_never_converged", cell[c]["never_converged"])
        mlflow.log_artifact(str(root / METRICS))
    for lv in lc.levels:
        print(f"{lv}:\n{table(report, lv, lc.controllers)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
