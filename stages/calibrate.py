"""DVC stage ``calibrate``: camera-to-table mapping and rack bounds refitted from jam events.

Reads every session folder under ``calibrate.raw_dir`` (the ``collect`` stage's output, or bench
sessions tracked with DVC) and writes ``<out_dir>/camera.json`` (robot.vision.TableMapping) and
``<out_dir>/bounds.json`` ({rack_min_mm, rack_max_mm, f_min, f_max, fits, ...}: what
curation reads), both with the MLflow run id. See docs/vision.md.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from robot.config import workdir_root
from robot.data.sources import session_folders
from robot.io import write_json_atomic
from robot.params import load_checked
from robot.session import read_session, recording_order
from robot.session.jams import fit_bounds, jam_points_from_sessions
from robot.tracking import run_record, stage_run
from robot.vision import calibrate_camera


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--raw", help="override calibrate.raw_dir")
    ap.add_argument("--out", help="override calibrate.out_dir")
    args = ap.parse_args(argv)
    p = load_checked()
    cfg = p.calibrate
    root = workdir_root()
    raw = Path(args.raw) if args.raw else root / cfg.raw_dir
    out = Path(args.out) if args.out else root / cfg.out_dir
    rc, cc, vc = p.robot, p.camera, p.vision
    folders = session_folders(raw)
    if not folders:
        print(f"calibrate: no sessions (*/session.json) under {raw}", file=sys.stderr)
        return 2
    with stage_run("calibrate", inputs=[cfg.raw_dir], p=p) as run:
        import mlflow  # mlflow: loaded only inside the stage's run

        mapping = calibrate_camera(folders, cc, vc)
        sessions = sorted((read_session(f) for f in folders), key=lambda s: recording_order(s.meta, s.id))
        warnings = [f"{s.id}: {w}" for s in sessions for w in s.warnings]
        used = sessions[-cfg.bounds_recent_sessions:] if cfg.bounds_recent_sessions > 0 else sessions
        points = jam_points_from_sessions(used, cfg.bounds_event_kinds)
        prior = used[-1].meta["robot"]["bounds"]  # the bounds in force while recording (latest session)
        fit = fit_bounds(points, prior, rc.rack_min_mm, rc.rack_max_mm, cfg)
        rec = run_record(run)
        rms = [f["residual_rms_mm"] for f in fit.fits if f["residual_rms_mm"] is not None]
        metrics = {
            "reprojection_error_px": mapping.reprojection_error_px,
            "board_residual_max_mm": max((float(sum(v[k] ** 2 for k in range(2)) ** 0.5)
                                          for v in mapping.board_residuals_mm.values()), default=float("nan")),
            "jam_points": float(len(points)),
            "bounds_refitted": float(sum(f["mode"] != "prior" for f in fit.fits)),
            "bounds_residual_rms_max_mm": max(rms) if rms else float("nan"),
            "sessions": float(len(sessions)),
        }
        mlflow.log_metrics(metrics)
        mapping.save(out / "camera.json", {**rec, "sessions": [s.id for s in sessions][: vc.calib_max_sessions]})
        write_json_atomic(out / "bounds.json", {
            "rack_min_mm": rc.rack_min_mm,
            "rack_max_mm": rc.rack_max_mm,
            **fit.to_dict(),
            "prior": {"f_min": prior["f_min"], "f_max": prior["f_max"]},
            "jam_points": int(len(points)),
            "sessions_used": [s.id for s in used],
            "warnings": warnings,
            **rec,
        })
        mlflow.log_dict(mapping.to_dict(), "calibration/camera.json")
        mlflow.log_dict(fit.to_dict(), "calibration/bounds.json")
    print(f"calibrate: {len(sessions)} sessions, reprojection {mapping.reprojection_error_px:.3f} px, "
          f"{len(points)} jam points, {int(metrics['bounds_refitted'])} bounds refitted -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
