"""DVC stage ``monitor``: per-session drift of the robot against the sessions the models were trained on.

Reads ``data/curated`` and the training split from ``data/features/summary.json``; writes
``reports/metrics/drift.json`` (metrics, z-scores and a verdict ok / drifting / retrain per session)
and ``reports/figures/drift.png``; logs every metric per session to MLflow (step = session order).
docs/system_id.md.
"""

from __future__ import annotations

import argparse
import sys

from robot.config import workdir_root
from robot.io import write_json_atomic
from robot.params import load_checked
from robot.sysid.figures import drift_figure
from robot.sysid.pipeline import read_sessions, run_monitor, train_sessions
from robot.tracking import run_record, stage_run

CURATED = "data/curated"
SUMMARY = "data/features/summary.json"
METRICS = "reports/metrics/drift.json"
FIGURE = "reports/figures/drift.png"
VERDICT_CODE = {"ok": 0, "drifting": 1, "retrain": 2, "unknown": -1}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.parse_args(argv)
    p = load_checked()
    root = workdir_root()
    with stage_run("monitor", sections=["monitor", "system_id", "sim", "robot", "features"],
                   inputs=[CURATED, SUMMARY], p=p) as run:
        import mlflow  # mlflow: loaded only inside the stage's run

        series = read_sessions(root / CURATED, p)
        drift = run_monitor(p, series, train_sessions(root / SUMMARY), progress=print)
        drift["mlflow"] = run_record(run)
        write_json_atomic(root / METRICS, drift)
        drift_figure(drift, root / FIGURE)
        for i, (sid, rec) in enumerate(drift["sessions"].items()):
            m = {f"drift.{k}": float(v) for k, v in rec["metrics"].items() if v is not None}
            m.update({f"drift_z.{k}": float(v) for k, v in rec["z"].items()})
            m["drift.max_abs_z"] = rec["max_abs_z"]
            m["drift.verdict_code"] = VERDICT_CODE[rec["verdict"]]
            mlflow.log_metrics(m, step=i)
            mlflow.set_tag(f"session.{i:03d}", f"{sid}: {rec['verdict']}")
        mlflow.log_metrics({f"sessions_{k}": float(v) for k, v in drift["counts"].items()})
        mlflow.log_artifact(str(root / FIGURE))
    for sid, rec in drift["sessions"].items():
        print(f"monitor: {sid} {rec['verdict']:8s} max|z| {rec['max_abs_z']:.1f} ({rec['worst_metric']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
