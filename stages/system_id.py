"""DVC stage ``system_id``: fit the twin's plant (sim.plant) to the curated sessions.

Reads ``data/curated`` (twin or bench sessions alike, whichever ``collect.source`` produced),
writes ``data/system_id/plant.yaml`` (a ``sim.plant`` block the pipeline can run with),
``data/system_id/dvc_exp_args.txt`` (the same as ``-S`` overrides for ``dvc exp run``),
``reports/metrics/system_id.json`` and ``reports/figures/system_id_holdout.png``. docs/system_id.md.
"""

from __future__ import annotations

import argparse
import sys

from robot.config import workdir_root
from robot.io import atomic_path, write_json_atomic
from robot.params import load_checked
from robot.sysid.figures import holdout_paths_figure
from robot.sysid.pipeline import exp_args, plant_yaml_text, run_system_id
from robot.tracking import run_record, stage_run

CURATED = "data/curated"
OUT_DIR = "data/system_id"
METRICS = "reports/metrics/system_id.json"
FIGURE = "reports/figures/system_id_holdout.png"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.parse_args(argv)
    p = load_checked()
    root = workdir_root()
    with stage_run("system_id", sections=["system_id", "sim", "robot", "features"], inputs=[CURATED],
                   p=p) as run:
        import mlflow  # mlflow: loaded only inside the stage's run

        result, plant_yaml = run_system_id(p, root / CURATED, progress=print)
        report = {**result.summary(), "mlflow": run_record(run)}
        with atomic_path(root / OUT_DIR / "plant.yaml") as tmp:
            tmp.write_text(plant_yaml_text(plant_yaml, result))
        with atomic_path(root / OUT_DIR / "dvc_exp_args.txt") as tmp:
            tmp.write_text(exp_args(result))
        holdout_paths_figure(result, root / FIGURE)
        write_json_atomic(root / METRICS, report)
        m = {f"fitted.{k}": v["value"] for k, v in result.fitted.items()}
        m.update({f"rel_sd.{k}": v["rel_sd"] for k, v in result.fitted.items()})
        for which in ("prior", "fitted"):
            if which in result.holdout:
                m[f"holdout_{which}_node_error_mm"] = result.holdout[which]["node_error_mean_mm"]
        if result.noise_floor_mm is not None:
            m["noise_floor_mm"] = result.noise_floor_mm
        m["wall_s"] = result.details["wall_s"]
        mlflow.log_metrics(m)
        mlflow.set_tag("system_id.verdict", result.verdict)
        mlflow.log_artifact(str(root / FIGURE))
        mlflow.log_artifact(str(root / OUT_DIR / "plant.yaml"))
    h = result.holdout
    if "prior" in h:
        print(f"system_id: held-out node error {h['prior']['node_error_mean_mm']:.2f} -> "
              f"{h['fitted']['node_error_mean_mm']:.2f} mm; noise floor {result.noise_floor_mm}; {result.verdict}")
    print(f"system_id: not identifiable: {sorted(result.not_identifiable) or 'none'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
