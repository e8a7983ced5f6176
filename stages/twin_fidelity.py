"""DVC stage ``twin_fidelity``: how far the twin is from PCC per difficulty, and the headroom it leaves.

Writes ``reports/metrics/twin_fidelity.json`` — per level ``node_error_mean_mm``,
``node_error_p95_mm``, ``jacobian_cosine_mean`` (PCC vs the plant's memoryless map), the
``headroom`` block (the DLS loop with J_phy vs the finite-difference oracle; SPEC §4) and the
MLflow run record — and ``reports/figures/twin_fidelity.png``. Twin-only: on bench data
(``collect.source: bench``) both say "skipped: bench data" instead. See docs/twin.md.
"""

from __future__ import annotations

import argparse
import sys
import time

from robot.config import workdir_root
from robot.data.sources import skip_twin_only
from robot.io import write_json_atomic
from robot.kinematics.difficulty import LEVELS
from robot.params import load_checked
from robot.sim.fidelity import evaluate, figure
from robot.sim.plant import Plant
from robot.tracking import flatten, run_record, stage_run

METRICS = "reports/metrics/twin_fidelity.json"
FIGURE = "reports/figures/twin_fidelity.png"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.parse_args(argv)
    p = load_checked()
    root = workdir_root()
    if skip_twin_only(p, "twin_fidelity", "measures the twin against PCC, and the twin is not what the data "
                      "came from", root / METRICS, ("Twin fidelity", root / FIGURE)):
        return 0
    with stage_run("twin_fidelity", p=p) as run:
        import mlflow  # mlflow: loaded only inside the stage's run (robot.tracking starts it)

        t0 = time.perf_counter()
        plant = Plant(p.robot, p.sim.plant, seed=p.fidelity.seed, session_index=0)
        report, extra = evaluate(plant, p.robot, p.difficulty, p.fidelity)
        report["elapsed_s"] = time.perf_counter() - t0
        report["mlflow"] = run_record(run)
        (root / FIGURE).parent.mkdir(parents=True, exist_ok=True)
        figure(report, extra, str(root / FIGURE))
        write_json_atomic(root / METRICS, report)
        numeric = {k: float(v) for k, v in flatten({lv: report[lv] for lv in LEVELS}).items() if _is_num(v)}
        numeric.update(
            {k: float(v) for k, v in flatten({"headroom": report["headroom"]}).items() if _is_num(v)}
        )
        mlflow.log_metrics({k.replace("/", "_"): v for k, v in numeric.items()})
        mlflow.log_artifact(str(root / FIGURE))
        mlflow.log_artifact(str(root / METRICS))
    for lv in LEVELS:
        r, h = report[lv], report["headroom"][lv]
        print(
            f"{lv:8s} node error mean {r['node_error_mean_mm']:6.2f} mm  p95 {r['node_error_p95_mm']:6.2f} mm  "
            f"J cos {r['jacobian_cosine_mean']:.3f}  neg-eig {h['negative_eig_fraction']:.2f}  "
            f"DLS e_mean phy {h['phy']['e_mean_mm']:.2f} / oracle {h['oracle']['e_mean_mm']:.2f} mm  "
            f"failed {h['phy']['failed']}/{h['oracle']['failed']}"
        )
    return 0


def _is_num(v: str) -> bool:
    try:
        float(v)
    except (TypeError, ValueError):
        return False
    return v not in ("None", "nan")


if __name__ == "__main__":
    sys.exit(main())
