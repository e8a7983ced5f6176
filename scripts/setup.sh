#!/usr/bin/env bash
# Create ./.venv and install the project (idempotent: reinstalls only when pyproject.toml changes).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
stamp=.venv/.robot-installed
want=$(sha256sum pyproject.toml | cut -d' ' -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  .venv/bin/python -m pip install -q --upgrade pip
  # torch pinned to the CPU build on disk; a looser spec would pull a multi-GB CUDA build.
  .venv/bin/python -m pip install -q "torch==2.13.0"
  .venv/bin/python -m pip install -q -e ".[dev]"
  echo "$want" > "$stamp"
fi
# Telemetry of both tools off; DVC repo initialised once (committed .dvc/ on a clone).
export MLFLOW_DISABLE_TELEMETRY=true DO_NOT_TRACK=true
if [ ! -d .dvc ]; then .venv/bin/dvc init -q; fi
.venv/bin/dvc config core.analytics false
