"""One training run of one gate mode with its files and MLflow run: what ``stages/train.py`` calls.

Reads data/features/{train,val}.parquet and stats.json; writes models/<mode>/{model.pt,
config.json, checkpoint.pt}, reports/metrics/train/<mode>.json and reports/plots/train/<mode>.csv.
The fit itself (stopping rule, resume) is :func:`robot.model.train.fit`; this module holds the
file layout, the resume folder, the export wrapper MLflow stores, and the fallback validation split
for hand-made feature tables (the features stage never writes an empty split:
robot.data.sources.require_splits).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import shutil
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
import torch

from robot.data import schema
from robot.io import atomic_path, write_json_atomic
from robot.model.config import ModelConfig, TrainConfig
from robot.model.data import normalisation_from_stats, tensors_from_frame
from robot.model.io import save_model, save_torch
from robot.model.spatiocoupled import SpatioCoupledNet
from robot.model.train import FitResult, build_model, fit, history_table
from robot.tracking import hash_path, log_feature_inputs, params_hash, register_model, run_record, stage_run

if TYPE_CHECKING:
    from robot.params import Params

FEATURES = Path("data/features")


def read_features(root: Path) -> tuple[pd.DataFrame, pd.DataFrame, dict[str, Any]]:
    """(train, val, stats) from data/features; an empty val split falls back to 10 % of train."""
    feats = root / FEATURES
    train = pd.read_parquet(feats / "train.parquet")
    val = pd.read_parquet(feats / "val.parquet") if (feats / "val.parquet").exists() else train.iloc[:0]
    stats_path = feats / "stats.json"
    stats = json.loads(stats_path.read_text()) if stats_path.exists() else {}
    if len(train) == 0:
        raise SystemExit(f"{feats / 'train.parquet'}: no training rows")
    if len(val) == 0:
        print("train: val split is empty; holding out every 10th training row for early stopping", file=sys.stderr)
        hold = np.arange(len(train)) % 10 == 9
        train, val = train[~hold].reset_index(drop=True), train[hold].reset_index(drop=True)
    return train, val, stats


def fingerprint(mode: str, mcfg: ModelConfig, tcfg: TrainConfig, data_hash: str) -> str:
    """What a checkpoint must match to be resumed: the mode, model/loss/fit params and the data."""
    return params_hash({"mode": mode, "model": dataclasses.asdict(mcfg), "loss": dataclasses.asdict(tcfg.loss),
                        "fit": dataclasses.asdict(tcfg.fit), "data": data_hash})


class ExportWrapper(torch.nn.Module):
    """What MLflow stores: s (B, N, 15) float32 → [ΔX_hybrid, ΔX_net, ΔX_nom, β] concatenated (B, N, 12)."""

    def __init__(self, model: SpatioCoupledNet) -> None:
        super().__init__()
        self.model = model

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        return torch.cat(tuple(self.model(s)), -1)


def log_model_to_mlflow(model: SpatioCoupledNet, example: np.ndarray) -> Any:
    import mlflow  # mlflow: loaded only when a run logs to it
    from mlflow.models import infer_signature

    wrapper = ExportWrapper(model).eval()
    with torch.no_grad():
        out = wrapper(torch.as_tensor(example)).numpy()
    return mlflow.pytorch.log_model(wrapper, name="model", input_example=example,
                                    signature=infer_signature(example, out))


def write_outputs(out_root: Path, mode: str, res: FitResult, model_dir: Path, meta: dict[str, Any],
                  record: dict[str, str]) -> dict[str, Any]:
    """The item's files below ``out_root``; returns what went into reports/metrics/train/<mode>.json."""
    save_model(res.model, model_dir)
    save_torch(res.checkpoint, model_dir / "checkpoint.pt")
    write_json_atomic(model_dir / "config.json", meta)
    plot_path = out_root / "reports" / "plots" / "train" / f"{mode}.csv"
    with atomic_path(plot_path) as tmp:
        history_table(res.history).to_csv(tmp, index=False)
    bv = res.best_val
    metrics = {
        "mode": mode,
        "n_segments": res.model.n_segments,
        "n_parameters": res.model.n_parameters(),
        "epochs": len(res.history) if res.stop_reason != "no_training" else 0,
        "best_epoch": res.best_epoch,
        "stop_reason": res.stop_reason,
        "resumed_from_epoch": res.resumed_from_epoch,
        "train_time_s": round(res.train_time_s, 3),
        "samples_per_s": round(res.samples_per_s, 1),
        "val": {k: bv[k] for k in ("total", "local", "global", "node_err_mm")},
        "val_beta_mean": dict(zip(("x", "y", "theta"), bv["beta_mean"])),
        "rows": meta["rows"],
        "seed": meta["train"]["fit"]["seed"],
        "compute": res.compute,
        **record,
    }
    write_json_atomic(out_root / "reports" / "metrics" / "train" / f"{mode}.json", metrics)
    return metrics


def _item_meta(mode: str, n: int, mcfg: ModelConfig, tcfg: TrainConfig, fp: str, data_hash: str,
               stats: dict[str, Any], rows: dict[str, int]) -> dict[str, Any]:
    """models/<mode>/config.json: sizes, params, the features' hash and the resume fingerprint."""
    return {
        "mode": mode,
        "n_segments": n,
        "model": dataclasses.asdict(mcfg),
        "train": {"loss": dataclasses.asdict(tcfg.loss), "fit": dataclasses.asdict(tcfg.fit)},
        "fingerprint": fp,
        "features": {"data_hash": data_hash, "stats": stats.get("inputs") is not None},
        "rows": rows,
        "input": "s (B, N, 15) raw features, SPEC §2 order (robot.data.schema.segment_input_columns)",
        "output": "ModelOutput(dx_hybrid, dx_net, dx_nom, beta), each (B, N, 3) local increments t→t+1",
    }


def _run_context(log_mlflow: bool, p: Params, mode: str, features: Path,
                 tags: dict[str, str] | None) -> Any:
    """The item's MLflow run (``robot.tracking.stage_run``), or a null context."""
    if not log_mlflow:
        return contextlib.nullcontext(None)
    return stage_run("train", inputs=[features], run_name=f"train@{mode}", p=p,
                     nested_tags={"mode": mode, **(tags or {})})


def _log_compute(compute: dict[str, Any]) -> None:
    """The arithmetic of the run as MLflow params (``compute.*``) and ``compute.json``."""
    import mlflow  # mlflow: loaded only when a run logs to it

    mlflow.log_params({f"compute.{k}": " ".join(v) if isinstance(v, list) else v for k, v in compute.items()})
    mlflow.log_dict(compute, "compute.json")


def _log_result(run: Any, res: FitResult, metrics: dict[str, Any], meta: dict[str, Any], example: np.ndarray,
                mode: str) -> None:
    import mlflow  # mlflow: loaded only when a run logs to it

    mlflow.log_metrics({"best_val_total": metrics["val"]["total"],
                        "best_val_node_err_mm": metrics["val"]["node_err_mm"],
                        "best_epoch": res.best_epoch, "train_time_s": res.train_time_s,
                        "train_samples_per_s": res.samples_per_s})
    mlflow.set_tags({"stop_reason": res.stop_reason, "precision": res.compute["precision"]})
    _log_compute(res.compute)
    mlflow.log_dict(meta, "config.json")
    logged = log_model_to_mlflow(res.model, example)
    if res.stop_reason != "no_training":  # phy has no weights: logged, not registered as a trained model
        register_model(logged.model_uri, mode, mlflow.get_run(run.info.run_id))


def _epoch_logger(run: Any) -> Any:
    if run is None:
        return None
    import mlflow  # mlflow: loaded only when a run logs to it

    def on_epoch(row: dict[str, Any]) -> None:
        mlflow.log_metrics({k: float(v) for k, v in row.items() if k != "epoch"}, step=int(row["epoch"]))

    return on_epoch


def train_mode(root: Path, p: Params, mode: str, *, log_mlflow: bool = True, resume: bool = True,
               progress: bool = True, out_root: Path | None = None, tags: dict[str, str] | None = None) -> dict[str, Any]:
    """Train (or, for phy, write) one mode on ``root``/data/features; returns its metrics JSON.

    Outputs go below ``out_root`` (default ``root``: models/<mode>/, reports/metrics/train/,
    reports/plots/train/); the seeds recipe (robot.studies.seeds) trains into its own folder.
    ``tags`` are added to the MLflow run. ``p``: the params (``p.model``, ``p.train``; the run logs the
    stage's sections).
    """
    t_stage = time.perf_counter()
    torch.use_deterministic_algorithms(True, warn_only=True)  # bit-reproducible CPU runs
    out_root = root if out_root is None else out_root
    mcfg, tcfg = p.model, p.train
    train_df, val_df, stats = read_features(root)
    n = schema.n_segments_of(list(train_df.columns))
    norm = normalisation_from_stats(stats, n, fallback=train_df)
    train_t, val_t = tensors_from_frame(train_df), tensors_from_frame(val_df)
    data_hash = hash_path(root / FEATURES)
    fp = fingerprint(mode, mcfg, tcfg, data_hash)
    model = build_model(mcfg, n, mode, norm, seed=tcfg.fit.seed)
    model_dir = out_root / "models" / mode
    resume_path = out_root / "models" / ".resume" / mode / "checkpoint.pt"
    if not resume and resume_path.exists():
        resume_path.unlink()
    meta = _item_meta(mode, n, mcfg, tcfg, fp, data_hash, stats, {"train": len(train_t), "val": len(val_t)})
    with _run_context(log_mlflow, p, mode, FEATURES, tags) as run:
        if run is not None:
            import mlflow  # mlflow: loaded only when a run logs to it

            log_feature_inputs({"train": (train_df, FEATURES / "train.parquet"),
                                "val": (val_df, FEATURES / "val.parquet")})
            mlflow.log_params({"mode": mode, "n_segments": n, "n_parameters": model.n_parameters(),
                               "rows_train": len(train_t), "rows_val": len(val_t)})
        res = fit(model, train_t, val_t, tcfg, resume_path, fp, on_epoch=_epoch_logger(run), progress=progress)
        metrics = write_outputs(out_root, mode, res, model_dir, meta, {} if run is None else run_record(run))
        if run is not None:
            _log_result(run, res, metrics, meta, val_t.s[:2].numpy().astype(np.float32), mode)
    _drop_resume(resume_path)
    v = metrics["val"]
    print(f"train@{mode}: {metrics['epochs']} epochs ({res.stop_reason}), best {res.best_epoch}, "
          f"val node error {v['node_err_mm']:.3f} mm, {res.samples_per_s:.0f} samples/s, {res.compute['precision']}, "
          f"stage {time.perf_counter() - t_stage:.1f} s", file=sys.stderr)
    return metrics


def _drop_resume(resume_path: Path) -> None:
    """The resume folder is removed once the outputs are written."""
    if resume_path.parent.exists():
        shutil.rmtree(resume_path.parent, ignore_errors=True)
        with contextlib.suppress(OSError):
            resume_path.parent.parent.rmdir()  # models/.resume, when no other mode is mid-training

