"""DVC stage `report`: every paper table and figure, our own, RESULTS.md, one MLflow run.

All of it is :func:`robot.reports.build.build_report` (tables, figures, claims, provenance, the
MLflow run); see docs/reports.md. A missing required input, or an input that does not match
params (e.g. data/raw/collect.json of another collect.source), exits 2 naming the file.

    python stages/report.py [--root DIR] [--no-mlflow]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from robot.config import workdir_root
from robot.params import load_checked
from robot.reports.build import build_report
from robot.reports.inputs import MissingInputError
from robot.studies.sections import study_sections
from robot.tracking import crown_champion


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, default=None, help="repository root (default: the working root)")
    ap.add_argument("--no-mlflow", action="store_true", help="do not log an MLflow run")
    args = ap.parse_args(argv)
    root = args.root or workdir_root()
    try:
        p = load_checked(root / "params.yaml")
        rec = build_report(root, p, log_mlflow=False if args.no_mlflow else None,
                           sections=lambda: study_sections(root))
    except (MissingInputError, ValueError, FileNotFoundError) as e:  # a missing required input, an unreadable or stale one
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"report: {rec['claims_reproduced']} claims reproduced, {rec['claims_partly']} partly, "
          f"{rec['claims_not_reproduced']} not, {rec['claims_not_evaluated']} not evaluated; "
          f"MLflow run {rec.get('mlflow_run_id')}")
    print(f"report: {crown_champion(p, rec, root)}")  # the registry alias of a clean default-profile run
    return 0


if __name__ == "__main__":
    sys.exit(main())
