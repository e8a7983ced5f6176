"""DVC stages ``curate`` and ``curate_validate`` (``--validate``): boundary-aware curation.

``curate`` (never reads truth.parquet): every session under data/raw → data/curated/<id>/
(poses.parquet, samples.parquet, steps.parquet, curation.json), decoding and detection spread
over all cores with a progress bar; the funnel (kept and dropped per reason per session) →
reports/metrics/curation_funnel.json and reports/figures/curation_funnel_sessions.png.

``curate_validate`` (the separate step that may read the twin's truth, after ``features``):
node/heading errors, kept fraction, latency error, refitted-bounds error and transition
counts → reports/metrics/curation.json. See docs/curation.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from robot.config import load_params, workdir_root
from robot.data.curation import REASONS, Calibration, curate_session, curation_config, n_workers
from robot.data.curation_perception import perceive_many
from robot.io import atomic_path, write_json_atomic
from robot.tracking import run_record, stage_run

RAW, CURATED, CALIB = "data/raw", "data/curated", "data/calibration"
FUNNEL_JSON = "reports/metrics/curation_funnel.json"
FUNNEL_PNG = "reports/figures/curation_funnel_sessions.png"
METRICS_JSON = "reports/metrics/curation.json"


def session_folders(raw: Path) -> list[Path]:
    return sorted(p.parent for p in raw.glob("*/session.json"))


def funnel_figure(funnel: dict[str, Any], path: Path) -> None:
    """Stacked bars per session: kept and each drop reason."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    sess = list(funnel)
    fig, ax = plt.subplots(figsize=(max(6, 0.6 * len(sess) + 3), 4))
    bottom = np.zeros(len(sess))
    kept = np.array([funnel[s]["kept"] for s in sess], dtype=float)
    ax.bar(sess, kept, bottom=bottom, label="kept", color="tab:green")
    bottom += kept
    cmap = plt.get_cmap("tab10")
    for k, r in enumerate(REASONS):
        v = np.array([funnel[s]["dropped"].get(r, 0) for s in sess], dtype=float)
        if v.sum() == 0:
            continue
        ax.bar(sess, v, bottom=bottom, label=r, color=cmap(k % 10))
        bottom += v
    ax.set_ylabel("frames")
    ax.set_title("curation funnel per session")
    ax.tick_params(axis="x", rotation=60)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def run_curate(params: dict[str, Any], progress: bool) -> int:
    root = workdir_root()
    cfg = curation_config(params)
    folders = session_folders(root / RAW)
    if not folders:
        print(f"curate: no sessions (*/session.json) under {root / RAW}", file=sys.stderr)
        return 2
    calibration = Calibration.load(root / CALIB)
    out_root = root / CURATED
    with stage_run("curate", inputs=[RAW, CALIB], params=params) as run:
        import mlflow

        rec = run_record(run)
        t0 = time.perf_counter()
        perc = perceive_many(folders, calibration.camera, params, n_workers(cfg.workers), cfg.chunk_frames,
                             progress=progress)
        funnel: dict[str, Any] = {}
        frames = 0
        for f in folders:
            s = curate_session(f, out_root / f.name, cfg, calibration, params, perception=perc[str(f)],
                               progress=False)
            s.update(rec)
            write_json_atomic(out_root / f.name / "curation.json", s)
            frames += s["frames"]
            funnel[s["session"]] = {"total": s["frames"], "kept": s["frames_kept"],
                                    "dropped": {r: c for r, c in s["counts"].items() if c},
                                    "latency_ms": s["latency_ms"], "warnings": s["warnings"]}
        wall = time.perf_counter() - t0
        totals = {r: sum(v["dropped"].get(r, 0) for v in funnel.values()) for r in REASONS}
        kept = sum(v["kept"] for v in funnel.values())
        write_json_atomic(root / FUNNEL_JSON, {"sessions": funnel, "totals": {"frames": frames, "kept": kept,
                                                                              "dropped": totals},
                                               "wall_s": wall, "frames_per_s": frames / max(wall, 1e-9), **rec})
        funnel_figure(funnel, root / FUNNEL_PNG)
        write_json_atomic(out_root / "curate.json", {"sessions": sorted(funnel), **rec})
        mlflow.log_metrics({"frames": frames, "frames_kept": kept, "wall_s": wall,
                            "frames_per_s": frames / max(wall, 1e-9)})
        mlflow.log_artifact(str(root / FUNNEL_PNG))
    print(f"curate: {len(folders)} sessions, {frames} frames, {kept} kept, {frames / max(wall, 1e-9):.0f} frames/s")
    return 0


def run_validate(params: dict[str, Any]) -> int:
    from robot.data.curation_validate import aggregate, validate_session

    root = workdir_root()
    folders = session_folders(root / RAW)
    calibration = Calibration.load(root / CALIB)
    feats = root / "data/features/summary.json"
    transitions = json.loads(feats.read_text()).get("transitions") if feats.exists() else None
    with stage_run("curate_validate", inputs=[RAW, CURATED, CALIB], params=params) as run:
        import mlflow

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
    params = load_params()
    return run_validate(params) if args.validate else run_curate(params, not args.no_progress)


if __name__ == "__main__":
    sys.exit(main())
