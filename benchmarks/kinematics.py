"""FK + global J_phy for one configuration (numpy, control path) and batched torch FK."""

from __future__ import annotations

import time

import numpy as np
import torch

from benchmarks.common import time_call
from robot.kinematics import (
    Geometry,
    RackBounds,
    fk_and_jacobian,
    project_command,
    sample_feasible,
    torch_pcc,
)
from robot.params import load_checked

TARGET_FK_JAC_US = 100.0


def run() -> dict:
    torch.set_num_threads(1)
    cfg = load_checked().robot
    geom, bounds = Geometry.from_config(cfg), RackBounds.from_config(cfg)
    rng = np.random.default_rng(0)
    q = sample_feasible(rng, bounds, 1)[0]

    fkj = time_call(lambda: fk_and_jacobian(q, geom), repeat=5000)
    proj = time_call(lambda: project_command(q + rng.normal(0, 3, q.shape), q, bounds, cfg.rate_limit_mm), 5000)

    qb = torch.tensor(sample_feasible(rng, bounds, 10_000))
    c = torch.tensor(geom.c_mm)
    torch_pcc.pcc_forward(qb, c, geom.length_offset_mm)
    reps = 20
    t0 = time.perf_counter()
    for _ in range(reps):
        torch_pcc.pcc_forward(qb, c, geom.length_offset_mm)
    batch_ms = (time.perf_counter() - t0) / reps * 1e3
    return {
        "n_segments": geom.n_segments,
        "fk_plus_jacobian_median_us": fkj["median_us"],
        "fk_plus_jacobian_p99_us": fkj["p99_us"],
        "fk_plus_jacobian_target_us": TARGET_FK_JAC_US,
        "project_command_median_us": proj["median_us"],
        "project_command_p99_us": proj["p99_us"],
        "torch_fk_10k_ms": batch_ms,
        "torch_fk_configs_per_s": 10_000 / (batch_ms / 1e3),
    }
