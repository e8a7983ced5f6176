"""DVC stage `one_step`: one-step prediction error of every mode on the held-out test sessions.

    python stages/one_step.py [--no-mlflow]

For each mode in ``train.modes`` (PHY included) the model predicts ΔX_hybrid for every test
transition; the FK layer composes X_loc(t) + ΔX_hybrid from the ground-truth base pose at t,
and the error of a transition is the mean over nodes 1..N of ‖P_k,pred(t+1) − P_k,GT(t+1)‖ (mm).
Writes reports/metrics/one_step.json as {"PHY"|"PURE_NN"|"HYBRID"|<ABLATION>: {"easy",
"medium", "extreme"}} (mean mm; null where a level has no test rows) and
reports/metrics/one_step_detail.json (median, p95, tip error, row counts, the MLflow run id);
MLflow: the same table via ``mlflow.log_table`` (one_step.json).
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from robot.config import load_params, workdir_root
from robot.data import schema
from robot.io import write_json_atomic
from robot.model.config import MODES, ModelConfig, model_config, one_step_config, train_config
from robot.model.data import FeatureTensors, tensors_from_frame
from robot.model.io import load_model
from robot.model.loss import predict_global
from robot.model.spatiocoupled import X_LOC, SpatioCoupledNet

TEST = Path("data/features/test.parquet")


def label_of(mode: str) -> str:
    return mode.upper()


@torch.no_grad()
def node_errors(model: SpatioCoupledNet, data: FeatureTensors, batch_size: int) -> tuple[np.ndarray, np.ndarray]:
    """Per transition: mean node-position error at t+1 over nodes 1..N, and the tip's error (mm)."""
    mean_err, tip_err = [], []
    for a in range(0, len(data), batch_size):
        sl = slice(a, a + batch_size)
        s = data.s[sl]
        nodes = predict_global(s[..., X_LOC].double(), model(s).dx_hybrid.double(), data.base[sl].double())
        e = (nodes[:, 1:, :2] - data.nodes1[sl][:, 1:, :2].double()).norm(dim=-1)  # (b, N)
        mean_err.append(e.mean(-1).numpy())
        tip_err.append(e[:, -1].numpy())
    if not mean_err:
        return np.zeros(0), np.zeros(0)
    return np.concatenate(mean_err), np.concatenate(tip_err)


def model_for(mode: str, root: Path, n_segments: int, mcfg: ModelConfig) -> SpatioCoupledNet:
    path = root / "models" / mode / "model.pt"
    if path.exists():
        return load_model(path)
    if mode == "phy":  # PCC needs no weights
        return SpatioCoupledNet(mcfg, n_segments, "phy").eval()
    raise FileNotFoundError(f"{path}: no trained model (run `dvc repro train@{mode}`)")


def evaluate_modes(test: pd.DataFrame, modes: list[str], levels: list[str], root: Path, mcfg: ModelConfig,
                   batch_size: int) -> tuple[dict[str, dict[str, float | None]], list[dict[str, Any]]]:
    n = schema.n_segments_of(list(test.columns))
    data = tensors_from_frame(test)
    summary: dict[str, dict[str, float | None]] = {}
    rows: list[dict[str, Any]] = []
    for mode in modes:
        model = model_for(mode, root, n, mcfg)
        err, tip = node_errors(model, data, batch_size)
        label = label_of(mode)
        summary[label] = {}
        for level in levels:
            sel = data.difficulty == level
            mean = float(err[sel].mean()) if sel.any() else None
            summary[label][level] = mean
            rows.append({
                "controller": label, "mode": mode, "difficulty": level, "n": int(sel.sum()),
                "mean_mm": mean,
                "median_mm": float(np.median(err[sel])) if sel.any() else None,
                "p95_mm": float(np.percentile(err[sel], 95)) if sel.any() else None,
                "tip_mean_mm": float(tip[sel].mean()) if sel.any() else None,
            })
    return summary, rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-mlflow", action="store_true")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    root = workdir_root()
    params = load_params()
    cfg, tcfg, mcfg = one_step_config(params), train_config(params), model_config(params)
    modes = [m for m in MODES if m in tcfg.modes]  # paper modes first, then ablations
    test = pd.read_parquet(root / TEST)

    if args.no_mlflow:
        ctx: Any = contextlib.nullcontext(None)
    else:
        from robot.tracking import stage_run

        ctx = stage_run("one_step", inputs=[TEST, "models"], params=params)
    with ctx as run:
        summary, rows = evaluate_modes(test, modes, cfg.difficulties, root, mcfg, cfg.batch_size)
        record: dict[str, str] = {}
        if run is not None:
            import mlflow

            from robot.tracking import run_record

            record = run_record(run)
            mlflow.log_table(data=pd.DataFrame(rows), artifact_file="one_step.json")
            for r in rows:
                if r["mean_mm"] is not None:
                    mlflow.log_metric(f"{r['controller']}_{r['difficulty']}_mm", r["mean_mm"])
    write_json_atomic(root / "reports" / "metrics" / "one_step.json", summary)
    write_json_atomic(root / "reports" / "metrics" / "one_step_detail.json",
                      {"rows": rows, "test_rows": len(test), **record})
    for label, levels in summary.items():
        cells = ", ".join(f"{k} {v:.3f}" if v is not None else f"{k} -" for k, v in levels.items())
        print(f"one_step {label}: {cells} mm", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
