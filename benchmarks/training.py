"""SpatioCoupledNet: forward latency for the controller's batch (1 + 2N rows) and training
throughput (samples/s) with the default params, one thread, on synthetic feature tables.

Throughput is reported per wall second and per CPU second of this process: on a shared
machine the wall figure falls with the load, the CPU figure does not.
"""

from __future__ import annotations

import time

import torch

from benchmarks.common import time_call
from robot.model.data import normalisation_from_frame, tensors_from_frame
from robot.model.loss import total_loss
from robot.model.precision import bf16_native, training_kernels
from robot.model.spatiocoupled import X_LOC
from robot.model.synthetic import synthetic_features
from robot.model.train import build_model
from robot.params import load_checked

TARGET_SAMPLES_PER_S = 5000.0
TARGET_FORWARD_MS = 1.0


def _train_throughput(model, data, batch: int, steps: int, amp: bool, loss_cfg,  # noqa: ANN001
                      kernels: str) -> dict[str, float]:
    with training_kernels(kernels):
        return _timed_steps(model, data, batch, steps, amp, loss_cfg)


def _timed_steps(model, data, batch: int, steps: int, amp: bool, loss_cfg) -> dict[str, float]:  # noqa: ANN001
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    m = len(data)

    def step(k: int) -> None:
        idx = torch.arange(k * batch, (k + 1) * batch) % m
        s = data.s[idx]
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=amp):
            out = model(s)
        terms = total_loss(out.dx_hybrid.float(), s[..., X_LOC], data.dx_gt[idx], data.base[idx],
                           data.nodes1[idx], loss_cfg, data.weight[idx])
        opt.zero_grad(set_to_none=True)
        terms.total.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()

    step(0)
    w0, c0 = time.perf_counter(), time.process_time()
    for k in range(steps):
        step(k + 1)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    return {"samples_per_s": steps * batch / wall, "samples_per_cpu_s": steps * batch / cpu}


def run() -> dict:
    torch.set_num_threads(1)
    p = load_checked()
    mcfg, tcfg = p.model, p.train
    n = 5  # the paper's robot; the model takes N from the data
    df = synthetic_features(16384, n, seed=0)
    data = tensors_from_frame(df)
    norm = normalisation_from_frame(df)

    model = build_model(mcfg, n, "hybrid", norm).eval()
    s = data.s[: 1 + 2 * n]
    with torch.inference_mode():
        fwd = time_call(lambda: model(s), repeat=2000, warmup=100)
        c0 = time.process_time()
        for _ in range(1000):
            model(s)
        fwd_cpu_ms = (time.process_time() - c0)  # 1000 calls: seconds == ms per call
    with torch.no_grad():
        fwd_grad_mode = time_call(lambda: model(s), repeat=500, warmup=20)

    batch = tcfg.fit.batch_size
    fit = tcfg.fit
    figs = {
        "n_segments": n,
        "n_parameters": model.n_parameters(),
        "forward_batch": 1 + 2 * n,
        "forward_median_ms": fwd["median_ms"],
        "forward_p99_ms": fwd["p99_ms"],
        "forward_cpu_ms_per_call": fwd_cpu_ms,
        "forward_no_grad_median_ms": fwd_grad_mode["median_ms"],
        "forward_target_ms": TARGET_FORWARD_MS,
        "train_batch": batch,
        "train_precision": fit.precision,  # train_*: what train.fit trains with
        "train_kernels": fit.kernels,
    }
    # the configured training, then the other choices beside it (bf16 only where it is native)
    runs = {"train": (fit.precision == "bf16", fit.kernels), "train_fp32_native": (False, "native"),
            "train_fp32_portable": (False, "portable")}
    if bf16_native(torch.device("cpu")):
        runs["train_bf16_native"] = (True, "native")
    for prefix, (amp, kernels) in runs.items():
        model = build_model(mcfg, n, "hybrid", norm).train()
        tp = _train_throughput(model, data, batch, 4 if prefix == "train" else 3, amp, tcfg.loss, kernels)
        figs.update({f"{prefix}_{k}": v for k, v in tp.items()})
    figs["train_target_samples_per_s"] = TARGET_SAMPLES_PER_S
    return figs
