"""Timing helpers and the JSON record shared by all benchmarks."""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from robot.config import git_commit, workdir_root
from robot.io import write_json_atomic


def time_call(fn: Callable[[], Any], repeat: int, warmup: int = 10) -> dict[str, float]:
    """Per-call wall time of ``fn`` over ``repeat`` calls: median, p99, mean (µs and ms)."""
    for _ in range(warmup):
        fn()
    t = np.empty(repeat)
    for k in range(repeat):
        t0 = time.perf_counter_ns()
        fn()
        t[k] = time.perf_counter_ns() - t0
    return {
        "median_us": float(np.median(t) / 1e3),
        "p99_us": float(np.percentile(t, 99) / 1e3),
        "mean_us": float(t.mean() / 1e3),
        "median_ms": float(np.median(t) / 1e6),
        "p99_ms": float(np.percentile(t, 99) / 1e6),
        "calls": int(repeat),
    }


def machine() -> dict[str, Any]:
    # torch (robot.model.precision too): heavy, loaded only when a record is written
    import torch

    from robot.model.precision import bf16_native, cpu_kernel_flags, cpu_model, cpuinfo

    bf16 = bf16_native(torch.device("cpu"))  # training's own rule: could train.fit.precision be bf16 here
    return {
        "host": platform.node(),
        "cpu": platform.processor() or platform.machine(),
        "cpu_model": cpu_model(),
        "cpu_mhz": float(mhz) if (mhz := cpuinfo("cpu MHz")) else None,
        "cpu_flags": cpu_kernel_flags(),
        "bf16_native": bf16,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
    }


def write_record(name: str, figures: dict[str, Any]) -> Path:
    sha, dirty = git_commit()
    rec = {"benchmark": name, "commit": sha, "dirty": dirty, "machine": machine(), "figures": figures}
    path = workdir_root() / "reports" / "bench" / f"{name}.json"
    write_json_atomic(path, rec)
    return path
