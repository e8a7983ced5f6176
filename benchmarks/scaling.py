"""How cost grows (issue 30): the control step vs N, curation vs sessions and workers, training vs data.

Each series is fitted as cost ∝ x^k by least squares on log–log (``fit``: k, the constant, the
points), so a lab with a longer robot or more data can read what it will cost:

* **control step vs N** (SEGMENTS): PHY and HYBRID-SS steps (the params' controllers, built as
  the evaluation builds them, untrained models of the params' sizes: the cost does not depend on
  the weights) on robots of N segments whose widths and bounds follow the params' robot (widths
  interpolated over its range, the default bound polynomials' form); plus the FD batch's network
  alone. Thread CPU time, one thread.
* **curation vs sessions and workers**: ``curate_session`` of SESSIONS twin sessions of
  CURATE_STEPS steps each with 1 and 2 workers; wall time and frames/s.
* **training vs dataset size**: one training epoch's time (a few optimiser steps, scaled to the
  epoch) on synthetic tables of DATASET_ROWS rows, default batch; samples per CPU second.
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from threadpoolctl import threadpool_limits

from benchmarks.control_step import STEP_NS, _controller, _controllers, _net_jacobian
from benchmarks.training import _train_throughput
from robot.data.babbling import generate_schedule
from robot.data.collect import make_sim_bench, record_session
from robot.data.curation import Calibration, curate_session
from robot.experiments.registry import control_with_actuation
from robot.kinematics import Geometry, RackBounds, pcc_forward, sample_feasible
from robot.model.data import normalisation_from_frame, tensors_from_frame
from robot.model.precision import autocast_dtype
from robot.model.synthetic import synthetic_features
from robot.model.train import build_model
from robot.params import Params, load_checked
from robot.session import session_meta
from robot.vision import calibrate_camera

SEGMENTS = (3, 5, 8, 12)
STEPS = 400  # timed control steps per controller and N (after WARMUP)
WARMUP = 30
CONTROLLERS = ("PHY", "HYBRID-SS")
SESSIONS = (1, 2, 3)
WORKERS = (1, 2)
CURATE_STEPS = 1500  # per session: 30 s of robot time
DATASET_ROWS = (4096, 16384, 65536)
TRAIN_STEPS = 3  # optimiser steps timed per size


def fit(x: list[float], y: list[float]) -> dict[str, Any]:
    """cost ≈ c·x^k by least squares on log–log; the residual's max factor says how well it fits."""
    lx, ly = np.log(np.asarray(x, float)), np.log(np.asarray(y, float))
    k, logc = np.polyfit(lx, ly, 1)
    resid = ly - (k * lx + logc)
    return {"k": float(k), "c": float(np.exp(logc)), "max_factor_off": float(np.exp(np.abs(resid).max())),
            "x": [float(v) for v in x], "y": [float(v) for v in y]}


def robot_params(p: Params, n: int) -> Params:
    """``p`` with an N-segment robot (``Params.with_overrides``: validated again): widths over the params' range,
    bounds of the default form (|q_L − q_R| ≤ a·c_i + …, the constant term scaled with the width as in
    params.yaml)."""
    r = p.raw["robot"]  # the -S style overrides are of the tree as read
    c0 = np.asarray(r["c_mm"], float)
    c = np.interp(np.linspace(0, 1, n), np.linspace(0, 1, len(c0)), c0)
    ratio_min = r["bounds"]["f_min"][0][0] / c0[0]  # constant term per mm of width
    ratio_max = r["bounds"]["f_max"][0][0] / c0[0]
    return p.with_overrides({
        "robot.n_segments": n, "robot.c_mm": [float(v) for v in c],
        "robot.bounds.f_min": [[float(ratio_min * ci), *r["bounds"]["f_min"][0][1:]] for ci in c],
        "robot.bounds.f_max": [[float(ratio_max * ci), *r["bounds"]["f_max"][0][1:]] for ci in c]})


def _control_vs_n(p: Params) -> dict[str, Any]:
    specs = _controllers(p)
    out: dict[str, Any] = {}
    for n in SEGMENTS:
        pn = robot_params(p, n)
        rc, cc = pn.robot, control_with_actuation(pn)
        geom, bounds = Geometry.from_config(rc), RackBounds.from_config(rc)
        rng = np.random.default_rng(n)
        states = sample_feasible(rng, bounds, 32)
        targets = pcc_forward(sample_feasible(rng, bounds, 32), geom)[:, 1:, :2]
        row: dict[str, Any] = {}
        for label in CONTROLLERS:
            ctrl = _controller(specs[label], rc, cc, pn.model, n)[0]
            t = np.empty(STEPS)
            for k in range(WARMUP + STEPS):
                i = k % states.shape[0]
                if i == 0:
                    ctrl.reset(states[0])
                poses = pcc_forward(ctrl.q, geom)
                poses[:, :2] += rng.normal(0, 0.3, poses[:, :2].shape)
                c0 = time.thread_time_ns()
                ctrl.step(poses, k * STEP_NS - 70_000_000, k * STEP_NS, targets[i])
                if k >= WARMUP:
                    t[k - WARMUP] = time.thread_time_ns() - c0
            row[label] = {"cpu_median_ms": float(np.median(t) / 1e6), "cpu_p99_ms": float(np.percentile(t, 99) / 1e6)}
            nj = _net_jacobian(ctrl)
            if nj is not None:
                row[label]["network_backend"] = nj.backend
        out[str(n)] = row
        print(f"N={n}: " + ", ".join(f"{k} {v['cpu_median_ms']:.2f} ms" for k, v in row.items()), flush=True)
    fits = {label: fit(list(SEGMENTS), [out[str(n)][label]["cpu_median_ms"] for n in SEGMENTS]) for label in CONTROLLERS}
    return {"per_n": out, "fit": fits, "unit": "ms CPU per step (median)"}


def _curation(p: Params) -> dict[str, Any]:
    robot, camera = p.robot, p.camera
    base_cfg = p.curate
    res: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        folders = []
        for k in range(max(SESSIONS)):  # recorded once, not timed
            folder = Path(tmp) / f"sim-{k}"
            sched = generate_schedule(p.collect.babbling, RackBounds.from_config(robot),
                                      robot.rate_limit_mm, CURATE_STEPS, np.full(2 * robot.n_segments, 70.0),
                                      np.random.default_rng(k))
            bench = make_sim_bench(p, k, k, False, 50.0)
            meta = session_meta(robot, camera, "sim", 50.0, {"name": "babbling"}, sim=bench.session_metadata()["sim"],
                                session_id=folder.name)
            record_session(bench, folder, sched.q, meta, p.session)
            folders.append(folder)
        cal = Calibration(camera=calibrate_camera(folders, camera, p.vision).to_dict())
        for w in WORKERS:
            cfg = dataclasses.replace(base_cfg, workers=w)
            for s in SESSIONS:
                t0, frames = time.perf_counter(), 0
                for f in folders[:s]:
                    frames += curate_session(f, Path(tmp) / f"out-{w}-{s}" / f.name, cfg, cal, camera=p.camera,
                                             vision=p.vision, difficulty=p.difficulty, progress=False)["frames"]
                wall = time.perf_counter() - t0
                res[f"workers={w},sessions={s}"] = {"wall_s": wall, "frames": frames, "frames_per_s": frames / wall,
                                                    "loadavg": list(os.getloadavg())}
                print(f"curation workers={w} sessions={s}: {wall:.1f} s", flush=True)
    fits = {f"workers={w}": fit(list(SESSIONS), [res[f"workers={w},sessions={s}"]["wall_s"] for s in SESSIONS])
            for w in WORKERS}
    fits["workers (sessions=max)"] = fit(list(WORKERS), [res[f"workers={w},sessions={max(SESSIONS)}"]["wall_s"]
                                                        for w in WORKERS])
    return {"runs": res, "fit": fits, "unit": "s wall to curate the sessions", "steps_per_session": CURATE_STEPS}


def _training(p: Params) -> dict[str, Any]:
    """Training throughput against the dataset's size, with the configured precision and kernels
    (``train.fit.precision`` / ``kernels``, as the train stage trains)."""
    mcfg, tcfg = p.model, p.train
    amp = autocast_dtype(tcfg.fit.precision, torch.device("cpu")) is not None
    n = p.robot.n_segments
    res: dict[str, Any] = {}
    for rows in DATASET_ROWS:
        df = synthetic_features(rows, n, seed=0)
        data, norm = tensors_from_frame(df), normalisation_from_frame(df)
        tp = _train_throughput(build_model(mcfg, n, "hybrid", norm).train(), data, tcfg.fit.batch_size, TRAIN_STEPS,
                               amp, tcfg.loss, tcfg.fit.kernels)
        res[str(rows)] = tp | {"epoch_cpu_s": rows / tp["samples_per_cpu_s"]}
        print(f"training rows={rows}: {tp['samples_per_cpu_s']:.0f} samples/CPU-s", flush=True)
    return {"runs": res, "amp_bf16": amp, "precision": tcfg.fit.precision, "kernels": tcfg.fit.kernels,
            "batch": tcfg.fit.batch_size,
            "fit": {"epoch_cpu_s": fit(list(DATASET_ROWS), [res[str(r)]["epoch_cpu_s"] for r in DATASET_ROWS])},
            "unit": "CPU s per epoch (from samples per CPU second)"}


def run() -> dict[str, Any]:
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    threadpool_limits(limits=1, user_api="blas")
    p = load_checked()
    out: dict[str, Any] = {"loadavg_before": list(os.getloadavg()), "niceness": os.nice(0)}
    out["control_step_vs_n"] = _control_vs_n(p)
    out["curation"] = _curation(p)
    out["training_vs_rows"] = _training(p)
    out["loadavg_after"] = list(os.getloadavg())
    return out


def markdown(fig: dict[str, Any]) -> str:
    """The README's growth table: one row per series with its fitted exponent."""
    rows = ["| what grows | cost | fitted growth | measured |", "|---|---|---|---|"]
    cs = fig["control_step_vs_n"]
    for label, f in cs["fit"].items():
        pts = ", ".join(f"N={int(x)}: {y:.2f}" for x, y in zip(f["x"], f["y"], strict=True))
        rows.append(f"| segments N | {label} control step (ms CPU, median) | ∝ N^{f['k']:.2f} | {pts} |")
    for label, f in fig["curation"]["fit"].items():
        var = "workers" if label.startswith("workers (") else "sessions"
        pts = ", ".join(f"{int(x)}: {y:.0f} s" for x, y in zip(f["x"], f["y"], strict=True))
        rows.append(f"| {var} ({label}) | curation wall time ({fig['curation']['steps_per_session']}-step sessions) | "
                    f"∝ {var}^{f['k']:.2f} | {pts} |")
    f = fig["training_vs_rows"]["fit"]["epoch_cpu_s"]
    pts = ", ".join(f"{int(x)}: {y:.1f} s" for x, y in zip(f["x"], f["y"], strict=True))
    rows.append(f"| dataset rows | training epoch (CPU s) | ∝ rows^{f['k']:.2f} | {pts} |")
    load = fig.get("loadavg_before", [None])[0]
    rows.append(f"\nLoad average at the start: {load:.1f} on {os.cpu_count()} cores (the JSON records it per run)."
                if load is not None else "")
    return "\n".join(rows).rstrip()
