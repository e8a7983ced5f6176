"""One-step prediction error of every trained mode on the test split, per difficulty level.

For each mode in ``train.modes`` (PHY included) the model predicts ΔX_hybrid for every test
transition; the FK layer composes X_loc(t) + ΔX_hybrid from the ground-truth base pose at t,
and the error of a transition is the mean over nodes 1..N of ‖P_k,pred(t+1) − P_k,GT(t+1)‖ (mm).
Levels: every level of :data:`robot.kinematics.difficulty.LEVELS` (null where the test split has
no rows of a level). What ``stages/one_step.py`` calls.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from robot.data import schema
from robot.model.config import ModelConfig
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
