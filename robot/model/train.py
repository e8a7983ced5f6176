"""Training loop: seeded, deterministic on CPU, early stopping on validation, checkpoint/resume.

:func:`fit` trains one model on in-memory :class:`~robot.model.data.FeatureTensors`; the DVC
stage (stages/train.py) wraps it with files and MLflow. Determinism: the initial weights come
from ``torch.manual_seed(seed)`` (:func:`build_model`), epoch e shuffles with a generator
seeded by (seed, e), the learning rate is a pure function of the epoch, and a checkpoint holds
everything else (weights, optimiser, best state, history), so a resumed run ends bit-identical
to an uninterrupted one on CPU. Training stops by epochs or early stopping only: the wall-clock
guard ``warn_train_s`` warns once but never changes the result.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pandas as pd
import torch
from tqdm.auto import tqdm

from robot.model.config import FitConfig, LossConfig, ModelConfig, TrainConfig, mode_spec
from robot.model.data import FeatureTensors
from robot.model.io import save_torch
from robot.model.loss import predict_global, total_loss
from robot.model.precision import autocast_dtype, compute_record, training_kernels
from robot.model.spatiocoupled import X_LOC, SpatioCoupledNet

EpochCallback = Callable[[dict[str, Any]], None]


def resolve_device(fit_cfg: FitConfig) -> torch.device:
    """``auto``: CUDA when present, else CPU."""
    if fit_cfg.device == "cuda" or (fit_cfg.device == "auto" and torch.cuda.is_available()):
        return torch.device("cuda")
    return torch.device("cpu")


def build_model(
    cfg: ModelConfig,
    n_segments: int,
    mode: str,
    normalisation: tuple[Any, Any, Any] | None,
    seed: int = 0,
) -> SpatioCoupledNet:
    """A freshly initialised model (seeded) with its normalisation buffers set."""
    torch.manual_seed(seed)
    model = SpatioCoupledNet(cfg, n_segments, mode)
    if normalisation is not None:
        model.set_normalisation(*normalisation)
    return model


def learning_rate(fit_cfg: FitConfig, epoch: int) -> float:
    """Cosine decay from lr to lr/20 over max_epochs (a function of the epoch: resume-safe)."""
    frac = min(1.0, epoch / max(1, fit_cfg.max_epochs))
    return fit_cfg.lr * (0.05 + 0.95 * 0.5 * (1.0 + math.cos(math.pi * frac)))


@torch.no_grad()
def evaluate(
    model: SpatioCoupledNet, data: FeatureTensors, loss_cfg: LossConfig, batch_size: int = 8192
) -> dict[str, Any]:
    """Weighted loss terms, mean node-position error at t+1 (mm) and gate statistics on ``data``."""
    was_training = model.training
    model.eval()
    fk = model.spec.fk_loss
    sums = {"total": 0.0, "local": 0.0, "global": 0.0, "node_err_mm": 0.0}
    wsum = 0.0
    beta_sum = torch.zeros(data.n_segments, 3, dtype=torch.float64)
    beta_sq = torch.zeros_like(beta_sum)
    for a in range(0, len(data), batch_size):
        sl = slice(a, a + batch_size)
        s, w = data.s[sl], data.weight[sl]
        out = model(s)
        terms = total_loss(out.dx_hybrid, s[..., X_LOC], data.dx_gt[sl], data.base[sl], data.nodes1[sl],
                           loss_cfg, w, fk_loss=fk)
        nodes = predict_global(s[..., X_LOC], out.dx_hybrid, data.base[sl])
        err = (nodes[:, 1:, :2] - data.nodes1[sl][:, 1:, :2]).norm(dim=-1).mean(-1)  # (b,) mm
        ws = float(w.sum())
        for k, v in (("total", terms.total), ("local", terms.local), ("global", terms.global_)):
            sums[k] += float(v) * ws
        sums["node_err_mm"] += float((err * w).sum())
        wsum += ws
        b = out.beta.double().cpu()
        beta_sum += b.sum(0)
        beta_sq += (b * b).sum(0)
    model.train(was_training)
    n = max(1, len(data))
    beta_mean = beta_sum / n
    beta_std = (beta_sq / n - beta_mean**2).clamp_min(0).sqrt()
    res: dict[str, Any] = {k: v / max(wsum, 1e-12) for k, v in sums.items()}
    res["beta_mean"] = beta_mean.mean(0).tolist()  # (3,) x, y, θ
    res["beta_std"] = beta_std.mean(0).tolist()
    res["beta_per_segment"] = beta_mean.tolist()  # (N, 3)
    return res


@dataclasses.dataclass
class FitResult:
    """What :func:`fit` returns: the best model (already loaded into ``model``) and its history."""

    model: SpatioCoupledNet
    history: list[dict[str, Any]]  # one row per epoch (train and val terms, β, lr, timings)
    best_epoch: int
    best_val: dict[str, Any]
    stop_reason: str  # converged_patience | max_epochs | diverged | no_training (phy)
    train_time_s: float
    samples_per_s: float
    resumed_from_epoch: int  # 0 when started fresh
    checkpoint: dict[str, Any]  # the final training state (also written to checkpoint_path)
    compute: dict[str, Any]  # precision, torch, threads, CPU kernel flags (robot.model.precision.compute_record)


@dataclasses.dataclass
class LoopState:
    """Everything of a training run besides the model and optimiser: what a checkpoint resumes."""

    best_state: dict[str, torch.Tensor]
    best_score: float = math.inf
    best_epoch: int = 0
    bad_epochs: int = 0  # epochs since the last improvement
    best_val: dict[str, Any] = dataclasses.field(default_factory=dict)
    history: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    epoch: int = 0  # epochs done
    elapsed_s: float = 0.0
    stop_reason: str = "max_epochs"
    done: bool = False


def _rng_states() -> dict[str, Any]:
    return {"torch": torch.get_rng_state()}


def _untrained(model: SpatioCoupledNet, train_d: FeatureTensors, val_d: FeatureTensors, loss_cfg: LossConfig,
               on_epoch: EpochCallback | None, compute: dict[str, Any]) -> FitResult:
    """phy: PCC exactly, nothing to learn; one evaluation row."""
    ev, ev_train = evaluate(model, val_d, loss_cfg), evaluate(model, train_d, loss_cfg)
    row = {"epoch": 0, "lr": 0.0, "train_total": ev_train["total"], "train_local": ev_train["local"],
           "train_global": ev_train["global"], **_flat("val", ev), "epoch_s": 0.0, "samples_per_s": 0.0}
    if on_epoch:
        on_epoch(row)
    model.cpu().eval()
    return FitResult(model, [row], 0, ev, "no_training", 0.0, 0.0, 0, {"done": True, "history": [row]}, compute)


def _resume(path: Path | None, fingerprint: str, model: SpatioCoupledNet, opt: torch.optim.Optimizer,
            device: torch.device, max_epochs: int) -> LoopState:
    """The state to continue from: the checkpoint at ``path`` when its fingerprint matches, else fresh."""
    fresh = LoopState({k: v.detach().clone() for k, v in model.state_dict().items()})
    if path is None or not path.exists():
        return fresh
    ck = torch.load(path, map_location=device, weights_only=True)
    if ck.get("fingerprint") != fingerprint:
        return fresh
    model.load_state_dict(ck["model"])
    opt.load_state_dict(ck["optimizer"])
    torch.set_rng_state(ck["rng"]["torch"])
    st = LoopState({k: v.to(device) for k, v in ck["best_state"].items()}, float(ck["best_score"]),
                   int(ck["best_epoch"]), int(ck["bad_epochs"]), dict(ck["best_val"]), list(ck["history"]),
                   int(ck["epoch"]), float(ck["elapsed_s"]), str(ck.get("stop_reason", "max_epochs")))
    if ck.get("done"):
        st.epoch = max_epochs  # finished run: only re-export
    return st


def _train_epoch(model: SpatioCoupledNet, opt: torch.optim.Optimizer, train_d: FeatureTensors, cfg: TrainConfig,
                 epoch: int, dtype: torch.dtype | None) -> tuple[list[float], int]:
    """One pass over a seeded permutation (seed, epoch) in full batches: (mean loss terms, samples)."""
    fit_cfg, spec = cfg.fit, mode_spec(model.mode)
    device = train_d.s.device
    params = [p for p in model.parameters() if p.requires_grad]
    m = len(train_d)
    bs = min(fit_cfg.batch_size, m)
    n_batches = max(1, m // bs)  # drop the ragged last batch (stable step sizes, fixed shapes)
    gen = torch.Generator().manual_seed(fit_cfg.seed * 1_000_003 + epoch)
    perm = torch.randperm(m, generator=gen).to(device)
    model.train()
    acc = torch.zeros(3, dtype=torch.float64, device=device)
    for k in range(n_batches):
        idx = perm[k * bs : (k + 1) * bs]
        s = train_d.s[idx]
        with torch.autocast(device.type, dtype=dtype or torch.bfloat16, enabled=dtype is not None):
            out = model(s)
        terms = total_loss(out.dx_hybrid.float(), s[..., X_LOC], train_d.dx_gt[idx], train_d.base[idx],
                           train_d.nodes1[idx], cfg.loss, train_d.weight[idx], fk_loss=spec.fk_loss)
        opt.zero_grad(set_to_none=True)
        terms.total.backward()
        if fit_cfg.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(params, fit_cfg.grad_clip)
        opt.step()
        acc += torch.stack([terms.total.detach(), terms.local.detach(), terms.global_.detach()]).double()
    return (acc / n_batches).tolist(), n_batches * bs


def _record_epoch(st: LoopState, model: SpatioCoupledNet, fit_cfg: FitConfig, ev: dict[str, Any],
                  acc: list[float]) -> None:
    """Early stopping bookkeeping after one epoch: best weights, patience, stop reason."""
    score = ev["total"]
    improved = score < st.best_score * (1.0 - fit_cfg.min_delta) if math.isfinite(st.best_score) else True
    if improved:
        st.best_score, st.best_epoch, st.best_val, st.bad_epochs = score, st.epoch, ev, 0
        st.best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    else:
        st.bad_epochs += 1
    if not math.isfinite(acc[0]):
        st.stop_reason = "diverged"
    elif st.bad_epochs >= fit_cfg.patience:
        st.stop_reason = "converged_patience"
    else:
        st.stop_reason = "max_epochs"
    st.done = st.stop_reason != "max_epochs" or st.epoch >= fit_cfg.max_epochs


def _warn_clock(fit_cfg: FitConfig, mode: str, st: LoopState, epoch_s: float) -> None:
    """The wall-clock guard: warns once when this epoch crossed ``warn_train_s``; never stops."""
    if fit_cfg.warn_train_s > 0 and st.elapsed_s >= fit_cfg.warn_train_s > st.elapsed_s - epoch_s:
        warnings.warn(f"train@{mode}: {st.elapsed_s:.0f} s of training passed train.fit.warn_train_s "
                      f"({fit_cfg.warn_train_s:.0f} s) at epoch {st.epoch}; it goes on (epochs and early "
                      "stopping decide)", RuntimeWarning, stacklevel=3)


def fit(
    model: SpatioCoupledNet,
    train: FeatureTensors,
    val: FeatureTensors,
    cfg: TrainConfig,
    checkpoint_path: str | Path | None = None,
    fingerprint: str = "",
    on_epoch: EpochCallback | None = None,
    progress: bool = True,
) -> FitResult:
    """Train ``model`` (its mode says what is learned and whether L_global is used).

    Resumes from ``checkpoint_path`` when it exists with the same ``fingerprint`` (hash of
    params and data); writes it after every epoch. ``on_epoch`` receives each history row
    (MLflow logging). The best-on-validation weights are loaded into ``model`` at the end.
    The precision is ``train.fit.precision`` (bf16 an error where it is not native).
    """
    fit_cfg, loss_cfg = cfg.fit, cfg.loss
    device = resolve_device(fit_cfg)
    dtype = autocast_dtype(fit_cfg.precision, device)
    torch.set_num_threads(fit_cfg.threads)
    with training_kernels(fit_cfg.kernels):
        compute = compute_record(fit_cfg.precision, device, fit_cfg.kernels)
        model.to(device)
        train_d, val_d = train.to(device), val.to(device)
        if not mode_spec(model.mode).trainable:
            return _untrained(model, train_d, val_d, loss_cfg, on_epoch, compute)
        return _fit_loop(model, train_d, val_d, cfg, dtype, compute, checkpoint_path, fingerprint, on_epoch, progress)


def _fit_loop(model: SpatioCoupledNet, train_d: FeatureTensors, val_d: FeatureTensors, cfg: TrainConfig,
              dtype: torch.dtype | None, compute: dict[str, Any], checkpoint_path: str | Path | None,
              fingerprint: str, on_epoch: EpochCallback | None, progress: bool) -> FitResult:
    """The epochs of :func:`fit` (stopping, checkpoints, best weights)."""
    fit_cfg, loss_cfg = cfg.fit, cfg.loss
    device = train_d.s.device
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=fit_cfg.lr, weight_decay=fit_cfg.weight_decay)
    ckpt_path = Path(checkpoint_path) if checkpoint_path else None
    st = _resume(ckpt_path, fingerprint, model, opt, device, fit_cfg.max_epochs)
    resumed_from, trained_samples = st.epoch, 0
    bar = _progress(range(st.epoch, fit_cfg.max_epochs), progress, f"train@{model.mode}")
    t_start = time.perf_counter()
    for epoch in bar:
        t0 = time.perf_counter()
        lr = learning_rate(fit_cfg, epoch)
        for g in opt.param_groups:
            g["lr"] = lr
        acc, n_samples = _train_epoch(model, opt, train_d, cfg, epoch, dtype)
        train_s = time.perf_counter() - t0
        trained_samples += n_samples
        ev = evaluate(model, val_d, loss_cfg)
        st.epoch = epoch + 1
        _record_epoch(st, model, fit_cfg, ev, acc)
        epoch_s = time.perf_counter() - t0
        st.elapsed_s += epoch_s
        row = {"epoch": st.epoch, "lr": lr, "train_total": acc[0], "train_local": acc[1], "train_global": acc[2],
               **_flat("val", ev), "epoch_s": epoch_s, "samples_per_s": n_samples / max(train_s, 1e-9)}
        _warn_clock(fit_cfg, model.mode, st, epoch_s)
        st.history.append(row)
        if hasattr(bar, "set_postfix"):
            bar.set_postfix(train=f"{acc[0]:.4g}", val=f"{ev['total']:.4g}", node_mm=f"{ev['node_err_mm']:.3f}")
        if ckpt_path is not None:
            _save_checkpoint(ckpt_path, model, opt, st, fingerprint)
        if on_epoch:
            on_epoch(row)
        if st.done:
            break
    if hasattr(bar, "close"):
        bar.close()
    wall = time.perf_counter() - t_start
    model.load_state_dict(st.best_state)
    model.cpu().eval()
    st.epoch, st.done = len(st.history), True
    ck = _checkpoint_dict(model, opt, st, fingerprint)
    sps = trained_samples / wall if trained_samples else 0.0
    return FitResult(model, st.history, st.best_epoch, st.best_val, st.stop_reason, st.elapsed_s, sps, resumed_from,
                     ck, compute)


def _flat(prefix: str, ev: dict[str, Any]) -> dict[str, Any]:
    """Evaluation dict → flat history columns (β per axis; per-segment β as beta_<axis>_<i>)."""
    row: dict[str, Any] = {f"{prefix}_{k}": ev[k] for k in ("total", "local", "global", "node_err_mm")}
    for j, ax in enumerate(("x", "y", "th")):
        row[f"{prefix}_beta_{ax}"] = ev["beta_mean"][j]
        row[f"{prefix}_beta_std_{ax}"] = ev["beta_std"][j]
        for i, seg in enumerate(ev["beta_per_segment"], start=1):
            row[f"{prefix}_beta_{ax}_{i}"] = seg[j]
    return row


def _checkpoint_dict(model: SpatioCoupledNet, opt: torch.optim.Optimizer, st: LoopState,
                     fingerprint: str) -> dict[str, Any]:
    cpu = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    return {
        "fingerprint": fingerprint, "epoch": st.epoch, "elapsed_s": st.elapsed_s, "done": st.done,
        "stop_reason": st.stop_reason, "model": cpu, "optimizer": opt.state_dict(),
        "best_state": {k: v.detach().cpu() for k, v in st.best_state.items()}, "best_score": st.best_score,
        "best_epoch": st.best_epoch, "bad_epochs": st.bad_epochs, "best_val": st.best_val, "history": st.history,
        "rng": _rng_states(),
    }


def _save_checkpoint(path: Path, model: SpatioCoupledNet, opt: torch.optim.Optimizer, st: LoopState,
                     fingerprint: str) -> None:
    save_torch(_checkpoint_dict(model, opt, st, fingerprint), path)


def _progress(it: range, enabled: bool, desc: str) -> Any:
    if not enabled:
        return it
    return tqdm(it, desc=desc, unit="epoch", dynamic_ncols=True, mininterval=2.0)


def history_table(history: list[dict[str, Any]]) -> Any:
    """History rows → a pandas DataFrame (the DVC plot CSV)."""
    return pd.DataFrame(history)
