"""The training-seed study's command (``python -m robot.profiles seeds [--run] [--no-mlflow]``).

The library is :mod:`robot.studies.seeds`; params are validated here, above it (docs/experiments.md "Seeds").
"""

from __future__ import annotations

import argparse
import os
import sys

from robot.config import workdir_root
from robot.params import load_checked
from robot.studies.seeds import describe, run_study


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="the training-seed study (robot.studies.seeds)")
    ap.add_argument("--run", action="store_true", help="train, evaluate and summarise (else: print the plan)")
    ap.add_argument("--no-mlflow", action="store_true", help="no MLflow runs")
    args = ap.parse_args(argv)
    root, p = workdir_root(), load_checked()
    print(describe(root, p))
    if not args.run:
        return 0
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    summary = run_study(root, p, mlflow_on=not args.no_mlflow)
    print(f"seeds: wrote {p.seeds.summary} ({summary['meta']['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
