"""DVC stage ``collect``: babbling sessions recorded on the twin into data/raw/<session_id>/.

Every knob is in params.yaml ``collect`` (counts, lengths, seeds, degraded sessions, babbling
policy); the twin's own effects are in ``sim``. Writes ``data/raw/collect.json`` (per-session
counts, wall time and the MLflow run id). See docs/curation.md.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time

from robot.config import load_params, workdir_root
from robot.data.collect import collect
from robot.io import write_json_atomic
from robot.tracking import run_record, stage_run


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="data/raw", help="output folder (default data/raw)")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    params = load_params()
    out = workdir_root() / args.out
    if out.exists():  # a DVC output is rebuilt from scratch: no stale sessions of an older profile
        shutil.rmtree(out)
    with stage_run("collect", params=params) as run:
        import mlflow

        t0 = time.perf_counter()
        results = collect(params, out, progress=not args.no_progress)
        wall = time.perf_counter() - t0
        frames = sum(r["counts"]["frames"] for r in results)
        steps = sum(r["counts"]["commands"] for r in results)
        mlflow.log_metrics({"collect_wall_s": wall, "frames": frames, "steps": steps, "sessions": len(results),
                            "beyond_bounds_steps": sum(r["beyond_bounds_steps"] for r in results)})
        write_json_atomic(out / "collect.json", {"wall_s": wall, "frames": frames, "steps": steps,
                                                  "sessions": results, **run_record(run)})
    print(f"collect: {len(results)} sessions, {steps} steps, {frames} frames in {wall:.0f} s -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
