#!/usr/bin/env bash
# Set everything up and run the main job: `dvc repro` on the digital twin (the default bench).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export MLFLOW_DISABLE_TELEMETRY=true DO_NOT_TRACK=true
# stages call `python`: the venv's, as after `source .venv/bin/activate`
export PATH="$PWD/.venv/bin:$PATH" VIRTUAL_ENV="$PWD/.venv"
# Create the MLflow store once, serially, before stages may open it in parallel.
.venv/bin/python -c "from robot.tracking import ensure_store; ensure_store()"
.venv/bin/dvc repro "$@"
# DVC keeps lock entries of stages dvc.yaml lost (a renamed matrix item); each later stage re-parses them
.venv/bin/python scripts/prune_lock.py
