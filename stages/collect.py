"""DVC stage ``collect``: the pipeline's raw sessions in data/raw/<session_id>/ (SPEC §5).

``collect.source: twin`` babbles on the twin (counts, lengths, seeds, degraded sessions, policy in
``collect``; the twin's effects in ``sim``). ``collect.source: bench`` validates the sessions that
``robot record`` wrote into ``collect.bench_dir`` and mirrors them (robot.data.sources). Either way
``data/raw/collect.json`` holds the source, the per-session records and the MLflow run id. See
docs/curation.md.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time

from robot.config import workdir_root
from robot.data.collect import collect
from robot.data.sources import SourceError, import_bench_sessions
from robot.io import write_json_atomic
from robot.params import load_checked
from robot.tracking import run_record, stage_run


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="data/raw", help="output folder (default data/raw)")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    p = load_checked()
    cfg = p.collect
    root = workdir_root()
    out = root / args.out
    if out.exists():  # a DVC output is rebuilt from scratch: no stale sessions of an older profile
        shutil.rmtree(out)
    inputs = [cfg.bench_dir] if cfg.source == "bench" else []
    with stage_run("collect", inputs=inputs,
                   p=p) as run:
        import mlflow  # mlflow: loaded only inside the stage's run

        t0 = time.perf_counter()
        if cfg.source == "bench":
            try:
                results = import_bench_sessions(root / cfg.bench_dir, out)
            except SourceError as e:  # the run ends FAILED with the reason; the exit status is 1
                raise SystemExit(f"collect: {e}") from None
        else:
            results = collect(p, out, progress=not args.no_progress)
        wall = time.perf_counter() - t0
        frames = sum(r["counts"]["frames"] for r in results)
        steps = sum(r["counts"]["commands"] for r in results)
        mlflow.log_metrics({"collect_wall_s": wall, "frames": frames, "steps": steps, "sessions": len(results)}
                           | ({} if cfg.source == "bench" else
                              {"beyond_bounds_steps": sum(r["beyond_bounds_steps"] for r in results)}))
        mlflow.set_tags({"data_source": cfg.source, "sessions": ",".join(r["session"] for r in results)[:5000]})
        write_json_atomic(out / "collect.json", {"source": cfg.source, "wall_s": wall, "frames": frames,
                                                  "steps": steps, "sessions": results, **run_record(run)})
    print(f"collect ({cfg.source}): {len(results)} sessions, {steps} steps, {frames} frames in {wall:.0f} s -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
