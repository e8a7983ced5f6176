"""`robot curate SESSION_DIR --out DIR`: curate one session folder outside DVC.

Writes DIR/poses.parquet and DIR/curation.json (SPEC §3) plus DIR/samples.parquet and
DIR/steps.parquet. Without ``--calibration`` the camera mapping is fitted from the session's
own board tags (robot.vision.calibrate_camera) and the margins use the bounds recorded in
session.json. Reader errors name the file at fault and exit with status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
from pathlib import Path
from typing import Any

from robot.config import ParamsError


def register(subparsers: Any, name: str) -> None:
    p = subparsers.add_parser(name, help="curate one session folder (poses.parquet + curation.json)",
                              description=__doc__)
    p.add_argument("session_dir", type=Path)
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--calibration", type=Path, help="folder with camera.json / bounds.json (calibrate stage)")
    p.add_argument("--workers", type=int, help="processes for decoding + detection, >= 0 (default: params curate.workers; 0: all cores)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Exit codes: 0 curated; 2 a broken session, a bad params file or option (one line naming it)."""
    from robot.session import SessionError  # the session package (pandas): loaded only when the command runs

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(message)s")
    try:
        summary = _curate(args)
    except (SessionError, ParamsError) as e:
        print(f"robot curate: {e}", file=sys.stderr)
        return 2
    brief = {k: summary[k] for k in ("session", "frames", "frames_kept", "latency_ms", "counts", "warnings")}
    print(json.dumps(brief, indent=2, default=str))
    return 0


def _curate(args: argparse.Namespace) -> dict[str, Any]:
    # the library (pandas, cv2) and the root params model (every section): loaded only when the command
    # runs, so `robot --help` stays fast (robot/cli/__init__.py imports every command module)
    from robot.data.curation import Calibration, curate_session, require_curatable
    from robot.params import load_checked
    from robot.session import SessionError, read_session
    from robot.session.meta import session_camera_config
    from robot.vision import calibrate_camera

    p = load_checked()
    cfg = p.curate
    if args.workers is not None:
        if args.workers < 0:
            raise ParamsError(f"--workers: processes, >= 0 (0: all cores), got {args.workers}")
        cfg = dataclasses.replace(cfg, workers=args.workers)
    try:
        calibration = Calibration.load(args.calibration) if args.calibration else Calibration()
    except (ValueError, OSError) as e:  # json.JSONDecodeError is a ValueError
        raise SessionError(f"--calibration {args.calibration}: {e}") from e
    if calibration.camera is None:
        sess = read_session(args.session_dir)
        require_curatable(sess)
        cam = session_camera_config(sess.meta, p.camera)
        try:
            mapping = calibrate_camera([args.session_dir], cam, p.vision)
        except ValueError as e:  # too few board tags seen: a property of the session, not a bug
            raise SessionError(f"{args.session_dir}: camera calibration from the session's own board tags "
                               f"failed ({e}); pass --calibration DIR with a camera.json") from e
        calibration.camera = mapping.to_dict()
        calibration.source["camera"] = f"fitted from {args.session_dir} (board tags)"
    return curate_session(args.session_dir, args.out, cfg, calibration, camera=p.camera, vision=p.vision,
                          difficulty=p.difficulty, progress=not args.no_progress)
