"""DVC stage `train@<mode>` (matrix over ``train.modes``): one SpatioCoupledNet per gate mode.

    python stages/train.py --mode hybrid [--no-mlflow] [--no-resume] [--no-progress]

Reads data/features/{train,val}.parquet and stats.json (the features stage); writes
models/<mode>/{model.pt, config.json, checkpoint.pt}, reports/metrics/train/<mode>.json and
reports/plots/train/<mode>.csv (per-epoch losses, each term, and gate statistics). The phy
mode is PCC exactly and is written without training, so every mode has a model file. All of it
is :func:`robot.model.run.train_mode`.

Resume: while training, the checkpoint of every epoch lives in models/.resume/<mode>/ (git-
ignored, outside DVC's outputs, so DVC does not delete it before rerunning a killed stage); a
rerun with the same params and data continues from it, bit-identically on CPU. The finished
state is models/<mode>/checkpoint.pt. MLflow: params of ``model`` and ``train``, per-epoch
metrics, gate statistics, the model with an input example and signature; the run id goes into
the metrics JSON.
"""

from __future__ import annotations

import argparse
import sys

from robot.config import workdir_root
from robot.model.run import train_mode
from robot.params import load_checked


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mode", required=True)
    ap.add_argument("--no-mlflow", action="store_true", help="train without an MLflow run")
    ap.add_argument("--no-resume", action="store_true", help="ignore a resumable checkpoint")
    ap.add_argument("--no-progress", action="store_true", help="no tqdm bar")
    args = ap.parse_args(argv)
    train_mode(workdir_root(), load_checked(), args.mode, log_mlflow=not args.no_mlflow, resume=not args.no_resume,
               progress=not args.no_progress)
    return 0


if __name__ == "__main__":
    sys.exit(main())
