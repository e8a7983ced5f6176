"""DVC stages ``curate`` and ``curate_validate`` (``--validate``): boundary-aware curation.

``curate`` (never reads truth.parquet): every session under data/raw → data/curated/<id>/
(poses.parquet, samples.parquet, steps.parquet, curation.json), decoding and detection spread
over all cores with a progress bar; the funnel (kept and dropped per reason per session) →
reports/metrics/curation_funnel.json and reports/figures/curation_funnel_sessions.png.

``curate_validate`` (the separate step that may read the twin's truth, after ``features``):
node/heading errors, kept fraction, latency error, refitted-bounds error and transition
counts → reports/metrics/curation.json. Twin-only: on bench data (``collect.source: bench``) it
writes ``{"skipped": ...}`` with the reason instead (robot.data.sources). See docs/curation.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

from robot.config import workdir_root
from robot.data.curation import REASONS, Calibration, curate_session, n_workers
from robot.data.curation_perception import PerceptionConfig, perceive_many
from robot.data.curation_validate import aggregate, validate_session
from robot.data.funnel import fig_funnel_sessions, funnel_entry, funnel_record
from robot.data.sources import session_folders, skip_twin_only
from robot.io import write_json_atomic
from robot.params import Params, load_checked
from robot.tracking import run_record, stage_run

RAW, CURATED, CALIB = "data/raw", "data/curated", "data/calibration"
FUNNEL_JSON = "reports/metrics/curation_funnel.json"
FUNNEL_PNG = "reports/figures/curation_funnel_sessions.png"
METRICS_JSON = "reports/metrics/curation.json"


def run_curate(p: Params, progress: bool) -> int:
    root = workdir_root()
    cfg = p.curate
    folders = session_folders(root / RAW)
    if not folders:
        print(f"curate: no sessions (*/session.json) under {root / RAW}", file=sys.stderr)
        return 2
    calibration = Calibration.load(root / CALIB)
    out_root = root / CURATED
    with stage_run("curate", inputs=[RAW, CALIB], p=p) as run:
        import mlflow  # mlflow: loaded only inside the stage's run

        rec = run_record(run)
        t0 = time.perf_counter()
        perc = perceive_many(folders, calibration.camera, PerceptionConfig(p.camera, p.vision, cfg.roi_margin_px),
                             n_workers(cfg.workers), cfg.chunk_frames, progress=progress)
        funnel: dict[str, Any] = {}
        for f in folders:
            s = curate_session(f, out_root / f.name, cfg, calibration, camera=p.camera, vision=p.vision,
                               difficulty=p.difficulty, perception=perc[str(f)], progress=False)
            s.update(rec)
            write_json_atomic(out_root / f.name / "curation.json", s)
            funnel[s["session"]] = funnel_entry(s)
        record = funnel_record(funnel, REASONS, time.perf_counter() - t0, p.collect.source)
        write_json_atomic(root / FUNNEL_JSON, {**record, **rec})
        fig_funnel_sessions(funnel, REASONS, root / FUNNEL_PNG)
        write_json_atomic(out_root / "curate.json", {"sessions": sorted(funnel), **rec})
        frames, kept, wall = record["totals"]["frames"], record["totals"]["kept"], record["wall_s"]
        mlflow.log_metrics({"frames": frames, "frames_kept": kept, "wall_s": wall, "frames_per_s": record["frames_per_s"]})
        mlflow.log_artifact(str(root / FUNNEL_PNG))
    print(f"curate: {len(folders)} sessions, {frames} frames, {kept} kept, {record['frames_per_s']:.0f} frames/s")
    return 0


def run_validate(p: Params) -> int:
    root = workdir_root()
    if skip_twin_only(p, "curate_validate", "compares curation with the twin's true poses, which the pipeline "
                      "does not take from bench sessions", root / METRICS_JSON):
        return 0
    folders = session_folders(root / RAW)
    calibration = Calibration.load(root / CALIB)
    feats = root / "data/features/summary.json"
    transitions = json.loads(feats.read_text()).get("transitions") if feats.exists() else None
    with stage_run("curate_validate", inputs=[RAW, CURATED, CALIB], p=p) as run:
        import mlflow  # mlflow: loaded only inside the stage's run

        vals = [validate_session(f, root / CURATED / f.name) for f in folders
                if (root / CURATED / f.name / "poses.parquet").exists()]
        metrics = aggregate(vals, calibration.bounds, transitions)
        metrics.update(run_record(run))
        write_json_atomic(root / METRICS_JSON, metrics)
        mlflow.log_metrics({k: float(v) for k, v in metrics.items() if isinstance(v, (int, float)) and v is not None
                            and not isinstance(v, bool)})
    flat = {k: v for k, v in metrics.items() if not isinstance(v, dict)}
    print("curate_validate:", json.dumps(flat, default=str))
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--validate", action="store_true", help="the truth-reading validation step")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    p = load_checked()
    return run_validate(p) if args.validate else run_curate(p, not args.no_progress)


if __name__ == "__main__":
    sys.exit(main())
