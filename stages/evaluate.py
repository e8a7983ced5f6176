"""DVC stage `evaluate` (one matrix item = one controller × task) and `evaluate_summary`.

    python stages/evaluate.py --controller hybrid --task tracking [--no-mlflow]
    python stages/evaluate.py --summary [--no-mlflow]

An item runs the experiment on the twin (``evaluate.bench: sim``), with the controller
fed by camera frames through the vision path (``evaluate.observation``), and writes
``data/eval/<controller>/<task>/``: ``episodes.parquet`` (per-step trajectories, the report's
canonical columns), ``metrics.json`` (per-target rows + this item's summary + the MLflow
run record). Each item is one MLflow run with per-step curves (mean e(t) per level, tip
error, β per segment) and summary metrics. The summary stage reads every item and writes
reports/metrics/tracking.json, obstacle.json and gating.json (+ its own MLflow run).

``--controller`` is a trained model's mode (models/<mode>/model.pt), mapped to a label by
``evaluate.controllers`` (PHY → phy, ...); PHY runs without a network (β ≡ 1) whether or
not models/phy/model.pt exists. Tracking targets run in ``evaluate.workers`` processes.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from robot.config import camera_config, load_params, robot_config, workdir_root
from robot.control.config import control_config
from robot.control.controller import ShapeController
from robot.experiments.config import EvaluateConfig, evaluate_config
from robot.experiments.tracking import PAPER_KEYS, run_tracking, summarise_tracking
from robot.io import write_json_atomic, write_parquet_atomic

CALIBRATION = Path("data/calibration/camera.json")
BOUNDS = Path("data/calibration/bounds.json")


def controller_robot_config(params: dict[str, Any], cfg: EvaluateConfig) -> Any:
    """robot: with the refitted bounds of the calibrate stage when present (``evaluate.bounds``)."""
    import dataclasses

    from robot.config import BoundsConfig

    rc = robot_config(params)
    path = workdir_root() / BOUNDS
    if cfg.bounds == "refitted" and path.exists():
        d = json.loads(path.read_text())
        b = d.get("bounds", d)
        if len(b["f_min"]) == rc.n_segments and len(b["f_max"]) == rc.n_segments:
            rc = dataclasses.replace(rc, bounds=BoundsConfig([list(map(float, c)) for c in b["f_min"]],
                                                             [list(map(float, c)) for c in b["f_max"]]))
    return rc


def label_of(mode: str, cfg: EvaluateConfig) -> str:
    for label, m in cfg.controllers.items():
        if (m or "phy") == mode:
            return label
    return mode.upper()


def model_path(mode: str) -> Path:
    return workdir_root() / "models" / mode / "model.pt"


def build_controller(mode: str, params: dict[str, Any], cfg: EvaluateConfig) -> ShapeController:
    """PHY without a network; any other mode from models/<mode>/model.pt."""
    import torch

    cc = control_config(params)
    torch.set_num_threads(cc.threads)
    torch.set_flush_denormal(True)  # a converged loop feeds tiny values: denormals are slow on CPU
    rc = controller_robot_config(params, cfg)
    label = label_of(mode, cfg)
    if mode == "phy":
        return ShapeController(rc, cc, None, label, cfg.control_hz)
    path = model_path(mode)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no trained model for controller {label} (run `dvc repro train@{mode}`)")
    from robot.model.io import load_model

    return ShapeController(rc, cc, load_model(path), label, cfg.control_hz)


def build_bench(params: dict[str, Any], seed: int, cfg: EvaluateConfig) -> Any:
    from robot.bench.sim import SimBench
    from robot.sim.config import sim_config

    return SimBench(robot_config(params), camera_config(params), sim_config(params), seed=seed,
                    control_hz=cfg.control_hz)


def build_observer(params: dict[str, Any], bench: Any, cfg: EvaluateConfig, seed: int) -> Any:
    from robot.experiments.runner import TruthObserver, VisionObserver

    n = bench.n_segments
    if cfg.observation == "truth":
        return TruthObserver(n, cfg.truth_noise_mm, seed)
    from robot.vision.calibration import TableMapping
    from robot.vision.markers import vision_config

    cam = camera_config(params)
    vcfg = vision_config(params)
    path = workdir_root() / CALIBRATION
    if path.exists():
        mapping = TableMapping.load(path)
    else:  # outside the pipeline (tests, a first look): calibrate on a few of this bench's frames
        print(f"evaluate: {path} missing, calibrating on the bench's board tags", file=sys.stderr)
        mapping = calibrate_on_bench(bench, cam, vcfg)
    return VisionObserver(mapping, cam, n, vcfg)


def calibrate_on_bench(bench: Any, cam: Any, vcfg: Any, frames: int = 6) -> Any:
    """Camera-to-table mapping from the board tags of ``frames`` fresh frames (the calibrate
    stage's method, for runs without data/calibration/camera.json)."""
    from robot.vision.calibration import calibrate_from_images

    images, last = [], -1
    q = np.asarray(bench.measured_positions(), dtype=np.float64)
    for _ in range(40 * frames):
        bench.send_command(q)
        bench.wait_next_step()
        f = bench.latest_frame()
        if f is not None and f.frame_index > last + 2:
            images.append(f.image)
            last = f.frame_index
        if len(images) >= frames:
            break
    r = bench.renderer
    return calibrate_from_images(images, cam, vcfg, r.K, r.dist)


# --------------------------------------------------------------------------- tracking jobs


def _tracking_job(job: tuple[str, str, int, list[int], dict[str, Any]]) -> tuple[list[dict], list[Any]]:
    """One worker job: (mode, level, seed, target indices, params) → (metric rows, DataFrames)."""
    mode, level, seed, indices, params = job
    from robot.experiments.targets import tracking_targets
    from robot.kinematics.difficulty import difficulty_config

    cfg = evaluate_config(params)
    bench = build_bench(params, seed, cfg)
    targets = tracking_targets(level, seed, cfg.tracking.per_seed()[seed], robot_config(params),
                               shape_fn=bench.plant.static_poses, difficulty_cfg=difficulty_config(params))
    targets = [targets[i] for i in indices]
    ctrl = build_controller(mode, params, cfg)
    res = run_tracking(bench, ctrl, targets, cfg, build_observer(params, bench, cfg, seed))
    return res.metrics, [ep.to_frame() for ep in res.episodes]


def tracking_jobs(mode: str, params: dict[str, Any], cfg: EvaluateConfig) -> list[tuple]:
    """One job per level × seed, its targets in order on one bench (a target starts from where
    the previous one left the robot, and the bench's noise streams run on): the split never
    depends on ``evaluate.workers``, so neither do the results."""
    tc = cfg.tracking
    return [(mode, level, int(seed), list(range(count)), params)
            for level in tc.levels for seed, count in tc.per_seed().items()]


def run_tracking_item(mode: str, params: dict[str, Any], cfg: EvaluateConfig) -> tuple[list[dict], Any]:
    import pandas as pd

    jobs = tracking_jobs(mode, params, cfg)
    if cfg.workers > 1 and len(jobs) > 1:
        with mp.get_context("fork").Pool(min(cfg.workers, len(jobs))) as pool:
            results = pool.map(_tracking_job, jobs, chunksize=1)
    else:
        results = [_tracking_job(j) for j in jobs]
    rows = [r for res in results for r in res[0]]
    frames = pd.concat([f for res in results for f in res[1]], ignore_index=True)
    return rows, frames


# --------------------------------------------------------------------------- items


def run_item(mode: str, task: str, params: dict[str, Any], out_dir: Path, mlflow_on: bool) -> dict[str, Any]:
    import contextlib

    from robot.tracking import stage_run

    cfg = evaluate_config(params)
    label = label_of(mode, cfg)
    inputs = [p for p in (CALIBRATION, BOUNDS, Path("models") / mode / "model.pt") if (workdir_root() / p).exists()]
    with (stage_run("evaluate", inputs=inputs, run_name=f"evaluate-{label}-{task}", params=params,
                    nested_tags={"controller": label, "task": task}) if mlflow_on
          else contextlib.nullcontext(None)) as run:  # open while the item runs: real duration, FAILED on a crash
        return _run_item(mode, task, params, out_dir, run, cfg, label)


def _run_item(mode: str, task: str, params: dict[str, Any], out_dir: Path, run: Any, cfg: EvaluateConfig,
              label: str) -> dict[str, Any]:
    t0 = time.perf_counter()
    result: dict[str, Any] = {"controller": label, "mode": mode, "task": task, "observation": cfg.observation}
    if task == "tracking":
        rows, frames = run_tracking_item(mode, params, cfg)
        summ = summarise_tracking(rows, cfg.tracking.levels, n_boot=cfg.stats.bootstrap, seed=cfg.stats.seed)
        result.update(rows=rows, summary={lv: summ[lv].get(label) for lv in cfg.tracking.levels})
    elif task == "gating":
        from robot.experiments.gating import gating_targets, run_gating
        from robot.experiments.targets import gating_commands

        gc = cfg.gating
        bench = build_bench(params, gc.seed, cfg)
        q_traj = gating_commands(gc.waypoints, gc.steps, robot_config(params))
        targets = gating_targets(q_traj, bench.plant.static_poses)
        res = run_gating(bench, build_controller(mode, params, cfg), q_traj, targets, cfg,
                         build_observer(params, bench, cfg, gc.seed))
        frames = res.episode.to_frame()
        result.update(summary=res.summary)
    elif task == "obstacle":
        from robot.experiments.obstacle import run_obstacle

        oc = cfg.obstacle
        bench = build_bench(params, oc.seed, cfg)
        res = run_obstacle(bench, build_controller(mode, params, cfg), control_config(params).planner, cfg,
                           build_observer(params, bench, cfg, oc.seed))
        frames = res.episode.to_frame()
        result.update(summary=res.metrics)
    else:
        raise ValueError(f"unknown task {task!r}")
    result["wall_s"] = time.perf_counter() - t0
    out_dir.mkdir(parents=True, exist_ok=True)
    write_parquet_atomic(out_dir / "episodes.parquet", frames)
    if run is not None:
        result["mlflow"] = log_item(run, task, result, frames)
    write_json_atomic(out_dir / "metrics.json", result)
    return result


def _curves(task: str, frames: Any) -> dict[str, np.ndarray]:
    """Per-step curves logged to MLflow: mean e(t) (per level), tip error, β per segment."""
    out: dict[str, np.ndarray] = {}
    if task == "tracking":
        for lv, g in frames.groupby("level"):
            m = g.groupby("step")[["e_mm", "e_vision_mm"]].mean()
            out[f"e_t_{lv}_mm"] = m["e_mm"].to_numpy()
            out[f"e_t_vision_{lv}_mm"] = m["e_vision_mm"].to_numpy()
    else:
        out["e_t_mm"] = frames["e_mm"].to_numpy()
        out["tip_error_mm"] = frames["tip_error_mm"].to_numpy()
        if "clearance_mm" in frames:
            out["clearance_mm"] = frames["clearance_mm"].to_numpy()
    for c in frames.columns:
        if c.startswith(("beta_x_", "beta_y_")) and task != "tracking" and np.isfinite(frames[c]).any():
            out[c] = frames[c].to_numpy()
    return out


def _flat_numbers(d: Any, prefix: str = "") -> dict[str, float]:
    out: dict[str, float] = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(_flat_numbers(v, f"{prefix}{k}."))
    elif isinstance(d, (int, float)) and not isinstance(d, bool) and np.isfinite(d):
        out[prefix.rstrip(".")] = float(d)
    return out


def log_item(run: Any, task: str, result: dict[str, Any], frames: Any) -> dict[str, str]:
    import mlflow
    from mlflow.entities import Metric

    from robot.tracking import run_record

    now = int(time.time() * 1000)
    ms = [Metric(k, float(v), now, int(i)) for k, arr in _curves(task, frames).items()
          for i, v in enumerate(arr) if np.isfinite(v)]
    summ = _flat_numbers(result.get("summary"))
    summ["wall_s"] = result["wall_s"]
    ms += [Metric(k.replace("/", "_")[:250], v, now, 0) for k, v in summ.items()]
    client = mlflow.tracking.MlflowClient()
    for k in range(0, len(ms), 900):
        client.log_batch(run.info.run_id, metrics=ms[k : k + 900])
    return run_record(run)


# --------------------------------------------------------------------------- summary


def summarise(eval_dir: Path, params: dict[str, Any], mlflow_on: bool) -> dict[str, Any]:
    """reports/metrics/{tracking,obstacle,gating}.json from every item under ``eval_dir``."""
    cfg = evaluate_config(params)
    items = [json.loads(p.read_text()) for p in sorted(eval_dir.glob("*/*/metrics.json"))]
    rows = [r for it in items if it["task"] == "tracking" for r in it.get("rows", [])]
    tracking = summarise_tracking(rows, cfg.tracking.levels, n_boot=cfg.stats.bootstrap, seed=cfg.stats.seed)
    order = list(cfg.controllers)
    obstacle = {it["controller"]: it["summary"] for it in items if it["task"] == "obstacle"}
    gating = {it["controller"]: it["summary"] for it in items if it["task"] == "gating"}
    walls = {f"{it['controller']}/{it['task']}": it.get("wall_s") for it in items}
    obstacle = {k: obstacle[k] for k in [*order, *sorted(set(obstacle) - set(order))] if k in obstacle}
    gating = {k: gating[k] for k in [*order, *sorted(set(gating) - set(order))] if k in gating}
    meta = {"observation": cfg.observation, "bench": cfg.bench, "wall_s": walls,
            "total_wall_s": float(sum(v for v in walls.values() if v))}
    tracking["meta"] = meta
    if "HYBRID" in obstacle:  # the paper's figures refer to HYBRID: keep its keys at the top level
        obstacle = {**{k: v for k, v in obstacle["HYBRID"].items() if not isinstance(v, (dict, list))},
                    "controllers": obstacle}
    else:
        obstacle = {"controllers": obstacle}
    gating = {**({"beta": gating["HYBRID"].get("beta")} if "HYBRID" in gating else {}), "controllers": gating}
    root = workdir_root()
    if mlflow_on:
        from robot.tracking import run_record, stage_run

        with stage_run("evaluate_summary", inputs=[eval_dir], params=params) as run:
            import mlflow

            flat = _flat_numbers({lv: tracking.get(lv) for lv in cfg.tracking.levels})
            mlflow.log_metrics({k.replace("/", "_")[:250]: v for k, v in flat.items()
                                if k.endswith((".mean", ".median", ".count"))})
            mlflow.log_metric("total_wall_s", meta["total_wall_s"])
            meta["mlflow"] = run_record(run)
    write_json_atomic(root / "reports/metrics/tracking.json", tracking)
    write_json_atomic(root / "reports/metrics/obstacle.json", obstacle)
    write_json_atomic(root / "reports/metrics/gating.json", gating)
    return {"tracking": tracking, "obstacle": obstacle, "gating": gating}


def print_table(tracking: dict[str, Any], levels: list[str]) -> None:
    for lv in levels:
        for c, agg in (tracking.get(lv) or {}).items():
            vals = "  ".join(f"{k}={agg[k]['mean']:.3g}±{agg[k]['std']:.2g}" for k in PAPER_KEYS if k in agg)
            nc = agg.get("never_converged", {})
            print(f"{lv:8s} {c:8s} {vals}  median_e={agg['e_mean_mm']['median']:.3g} "
                  f"failed={nc.get('count')}/{nc.get('n')}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", help="model mode: phy | pure_nn | hybrid | an ablation")
    ap.add_argument("--task", choices=["tracking", "gating", "obstacle"])
    ap.add_argument("--summary", action="store_true", help="aggregate data/eval into reports/metrics")
    ap.add_argument("--no-mlflow", action="store_true")
    args = ap.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    params = load_params()
    root = workdir_root()
    if args.summary:
        out = summarise(root / "data/eval", params, not args.no_mlflow)
        print_table(out["tracking"], evaluate_config(params).tracking.levels)
        return 0
    if not args.controller or not args.task:
        ap.error("--controller and --task (or --summary) are required")
    res = run_item(args.controller, args.task, params, root / "data/eval" / args.controller / args.task,
                   not args.no_mlflow)
    print(json.dumps({"controller": res["controller"], "task": args.task, "wall_s": round(res["wall_s"], 1)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
