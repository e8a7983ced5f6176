"""DVC stage ``features``: curated sessions → data/features/{train,val,test}.parquet + stats.json.

One row per control-step transition, columns of robot/data/schema.py, split by session,
boundary-balancing weights on the training split, normalisation statistics of the training
split. Too few sessions for a train/val/test split is an error naming the numbers
(robot.data.sources.require_splits), never an empty split. See docs/features.md.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from robot.config import workdir_root
from robot.data.features import SPLITS, build_feature_tables, read_curated
from robot.data.sources import SourceError, require_splits
from robot.io import write_json_atomic, write_parquet_atomic
from robot.kinematics import Geometry
from robot.params import load_checked
from robot.tracking import run_record, stage_run

CURATED, OUT = "data/curated", "data/features"


def main(argv: list[str] | None = None) -> int:
    p = load_checked()
    cfg = p.features
    root = workdir_root()
    folders = sorted(p.parent for p in (root / CURATED).glob("*/steps.parquet"))
    if not folders:
        print(f"features: no curated sessions under {root / CURATED}", file=sys.stderr)
        return 2
    geom = Geometry.from_config(p.robot)
    with stage_run("features", inputs=[CURATED], p=p) as run:
        import mlflow  # mlflow: loaded only inside the stage's run

        t0 = time.perf_counter()
        curated = {f.name: read_curated(f) for f in folders}
        tables, stats, summary = build_feature_tables(curated, geom, cfg)
        try:
            require_splits(summary, SPLITS)
        except SourceError as e:  # the run ends FAILED with the reason; nothing is written
            raise SystemExit(str(e)) from None
        wall = time.perf_counter() - t0
        rec = run_record(run)
        out = root / OUT
        for s in SPLITS:
            write_parquet_atomic(out / f"{s}.parquet", tables[s])
        write_json_atomic(out / "stats.json", {**stats, **rec})
        write_json_atomic(out / "summary.json", {**summary, "wall_s": wall, **rec})
        mlflow.log_metrics({f"transitions_{s}": summary["transitions"][s] for s in SPLITS} | {"wall_s": wall})
    print("features:", summary["transitions"], f"in {wall:.1f} s -> {Path(OUT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
