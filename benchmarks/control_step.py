"""One control step of the shape controller (one thread, N from params): PHY, PURE_NN, HYBRID.

Times ShapeController.step — vision checks, J_phy, the network batch of 1 + 2N rows for
J_net (forward perturbation), fusion, latency compensation, DLS and the projection — on
states drawn from the feasible set. Models: models/<mode>/model.pt when trained, else an
untrained paper-sized SpatioCoupledNet (same cost). Also compares the fd and autodiff J_net
(max deviation and time). Targets (issue 6): HYBRID median ≤ 1.5 ms, p99 ≤ 4 ms.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from benchmarks.common import time_call
from robot.config import load_params, robot_config, workdir_root
from robot.control.config import control_config
from robot.control.controller import ShapeController
from robot.control.jnet import compare_methods
from robot.kinematics import (
    Geometry,
    RackBounds,
    local_jacobians,
    pcc_forward,
    relative_local_poses,
    sample_feasible,
)

TARGET_MEDIAN_MS = 1.5
TARGET_P99_MS = 4.0
STEP_NS = 20_000_000


def _model(mode: str, n: int, params: dict[str, Any]) -> tuple[Any, str]:
    path = workdir_root() / "models" / mode / "model.pt"
    if path.exists():
        from robot.model.io import load_model

        return load_model(path), str(path.relative_to(workdir_root()))
    from robot.model.config import model_config
    from robot.model.spatiocoupled import SpatioCoupledNet

    return SpatioCoupledNet(model_config(params), n, mode).eval(), "untrained"


def run() -> dict:
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)  # as in stages/evaluate.py
    params = load_params()
    rc, cc = robot_config(params), control_config(params)
    geom, bounds = Geometry.from_config(rc), RackBounds.from_config(rc)
    n = geom.n_segments
    rng = np.random.default_rng(0)
    states = sample_feasible(rng, bounds, 64)
    targets = pcc_forward(sample_feasible(rng, bounds, 64), geom)[:, 1:, :2]
    out: dict[str, Any] = {"n_segments": n, "threads": torch.get_num_threads(),
                           "target_median_ms": TARGET_MEDIAN_MS, "target_p99_ms": TARGET_P99_MS}
    for label, mode in (("PHY", None), ("PURE_NN", "pure_nn"), ("HYBRID", "hybrid")):
        model, src = _model(mode, n, params) if mode else (None, "none")
        ctrl = ShapeController(rc, cc, model, label)
        k = [0]

        def step(ctrl: ShapeController = ctrl, k: list[int] = k) -> None:
            i = k[0] % states.shape[0]
            if i == 0:
                ctrl.reset(states[0])
            poses = pcc_forward(ctrl.q, geom)
            poses[:, :2] += rng.normal(0, 0.3, poses[:, :2].shape)
            t = k[0] * STEP_NS
            ctrl.step(poses, t - 70_000_000, t, targets[i])
            k[0] += 1

        fig = time_call(step, repeat=2000, warmup=50)
        out[label] = {"median_ms": fig["median_ms"], "p99_ms": fig["p99_ms"], "mean_ms": fig["mean_us"] / 1e3,
                      "model": src}
        if model is not None:
            st = []
            for q in states[:8]:
                nodes = pcc_forward(q, geom)
                st.append((q, rng.normal(0, 0.5, 2 * n), relative_local_poses(nodes), local_jacobians(q, geom),
                           nodes[0]))
            try:
                out[label]["jnet_fd_vs_autodiff"] = compare_methods(model, cc.jnet, st, repeat=5)
            except Exception as e:  # noqa: BLE001 (a model torch.func cannot trace: report it)
                out[label]["jnet_fd_vs_autodiff"] = {"error": f"{type(e).__name__}: {e}"[:300]}
    h = out["HYBRID"]
    out["hybrid_meets_target"] = bool(h["median_ms"] <= TARGET_MEDIAN_MS and h["p99_ms"] <= TARGET_P99_MS)
    return out
