"""The evaluation: one item = one controller (spec) × one task on the bench of ``evaluate.bench``.

The evaluate stage (``stages/evaluate.py``) and ``robot bench-eval`` both call :func:`run_item`
and :func:`summarise`; there is no second copy of the experiment loop. Benches (SPEC §5):

* ``twin``: the twin in-process (:class:`robot.bench.sim.SimBench`); tracking targets run in
  ``evaluate.workers`` processes, each building its own bench from the job's seed; the camera
  mapping is the calibrate stage's ``data/calibration/camera.json``;
* ``emulator``: the twin behind the firmware emulator on a pty, through the real pyserial code
  (:func:`robot.bench.factory.open_bench`, the one bench factory); ``serial``: the robot. Both run the
  ``robot check`` list before anything moves (:func:`robot.bench.factory.open_checked`), one item at a
  time on the one bench, the camera mapping from the board tags of live frames; metrics come
  from vision where the bench has no truth. A fault fails the item's MLflow run with its reason;
  whoever opened the bench closes it (slow return home).

An item writes ``<out>/episodes.parquet`` (per-step rows, the report's canonical columns) and
``<out>/metrics.json`` (per-target rows, the item's summary, its bench, spec and input md5s,
the MLflow run record), atomically; its MLflow run holds the per-step curves and the summary.

Every function takes the typed params (``p``: :class:`robot.params.Params`). The tasks are the rows of
:data:`robot.experiments.tasks.TASKS`; the built-in three (tracking, gating, obstacle) are registered
here, beside their runners (a new one: docs/extending.md).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import multiprocessing as mp
import os
import shutil
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from robot.bench.base import BenchFault
from robot.bench.factory import BENCHES, open_bench, open_checked, servo_bench_kind
from robot.bench.preflight import live_mapping
from robot.config import ParamsError, RobotConfig, workdir_root
from robot.data.recording import close_bench
from robot.experiments.audit import VISITED_FILE, merge_visited, visited_record, write_visited
from robot.experiments.config import EvaluateConfig
from robot.experiments.registry import ControllerSpec, build_controller, controller_specs, twin_only
from robot.experiments.targets import gating_commands, pcc_shape, tracking_targets
from robot.experiments.tasks import TASKS, Task, register_task
from robot.io import atomic_path, to_jsonable, write_json_atomic, write_parquet_atomic
from robot.kinematics import RackBounds
from robot.tracking import hash_path, run_record, stage_run
from robot.types import Event

if TYPE_CHECKING:  # the episode loop imports robot.control (torch): loaded when an item runs
    from robot.experiments.runner import Progress
    from robot.params import Params

CALIBRATION = Path("data/calibration/camera.json")
BOUNDS = Path("data/calibration/bounds.json")
SECTIONS = ["robot", "camera", "sim", "difficulty", "vision", "control", "evaluate",
            "jacobian_audit.visited_stride"]  # what an item reads
SUMMARY_CONTROLLER = "HYBRID"  # the paper's figures show this controller: its keys sit at the top level


# --------------------------------------------------------------------------- what an item runs on


def hardware_bench(name: str) -> bool:
    """Whether bench ``name`` has a servo link (emulator, serial; any registered later too): an item opens
    it once, after the preflight, and runs its episodes on it in turn (robot.bench.factory.BENCHES)."""
    kind = BENCHES.get(name)
    return kind is not None and kind.servo_link


def controller_robot(rc: RobotConfig, cfg: EvaluateConfig) -> RobotConfig:
    """``rc`` (params' ``robot``) with the calibrate stage's refitted bounds when present
    (``cfg.bounds: refitted``, ``cfg`` = params' ``evaluate``)."""
    path = workdir_root() / BOUNDS
    if cfg.bounds != "refitted" or not path.exists():
        return rc
    try:
        fit = RackBounds.from_mapping(json.loads(path.read_text()), str(path), n_segments=rc.n_segments,
                                      rack_min=rc.rack_min_mm, rack_max=rc.rack_max_mm)
    except ValueError as e:
        raise ParamsError(str(e)) from e
    return dataclasses.replace(rc, bounds=fit.to_config())


class Hardware:
    """An open emulator / serial bench shared by consecutive items: preflight passed, and the
    camera mapping from live frames, fitted once (the robot holds meanwhile)."""

    def __init__(self, kind: str, bench: Any, p: Params) -> None:
        self.kind, self.bench, self.p = kind, bench, p
        self._observer: Any = None

    def observer(self) -> Any:
        from robot.experiments.runner import VisionObserver  # robot.control (torch): loaded when an item runs

        if self._observer is None:
            mapping = live_mapping(self.bench, self.p, timeout_s=self.bench.cfg.camera.abort_after_s)
            self._observer = VisionObserver(mapping, self.p.camera, self.bench.n_segments, self.p.vision)
        return self._observer

    def tags(self) -> dict[str, str]:
        b = self.bench
        return {"bench.port": str(b.ctrl.link.port), "bench.firmware": f"{b.firmware.name} v{b.firmware.version}"}

    def close(self) -> None:
        """Slow return home; a second stop signal stops at once (the firmware watchdog holds the servos)."""
        close_bench(self.bench)


def open_hardware(p: Params, report: Callable[[Any], None] | None = None) -> Hardware:
    """Open ``p.evaluate.bench`` (emulator | serial) from ``p.bench`` and run the preflight (the
    ``robot check`` list, :func:`robot.bench.factory.open_checked`);
    :class:`~robot.bench.preflight.PreflightError` (nothing moved, bench closed) if a check fails."""
    kind = servo_bench_kind(p.evaluate.bench, "evaluate.bench")
    return Hardware(kind, open_checked(kind, p, report=report), p)


def sim_bench(p: Params, seed: int) -> Any:
    """The in-process bench of an item (``evaluate.bench``: the twin, or another registered bench
    without a servo link), seeded by the job."""
    return open_bench(p.evaluate.bench, p, seed=seed)


def sim_observer(p: Params, bench: Any, seed: int) -> Any:
    """The in-process twin's observer (``p.evaluate.observation``): vision through
    data/calibration/camera.json, or truth."""
    # robot.control (torch): loaded when an item runs
    from robot.experiments.runner import TruthObserver, VisionObserver

    cfg = p.evaluate
    if cfg.observation == "truth":
        return TruthObserver(bench.n_segments, cfg.truth_noise_mm, seed)
    from robot.vision.calibration import TableMapping  # cv2: only where the camera mapping is read

    cam, vcfg = p.camera, p.vision
    path = workdir_root() / CALIBRATION
    if path.exists():
        mapping = TableMapping.load(path)
    else:  # outside the pipeline (tests, a first look): calibrate on a few of this bench's frames
        print(f"evaluate: {path} missing, calibrating on the bench's board tags", file=sys.stderr)
        mapping = calibrate_on_bench(bench, cam, vcfg)
    return VisionObserver(mapping, cam, bench.n_segments, vcfg)


def calibrate_on_bench(bench: Any, cam: Any, vcfg: Any, frames: int = 6) -> Any:
    """Camera-to-table mapping from the board tags of ``frames`` fresh frames of the twin (the
    calibrate stage's method, for runs without data/calibration/camera.json)."""
    from robot.vision.calibration import calibrate_from_images  # cv2: only where the camera mapping is fitted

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


@dataclasses.dataclass
class Item:
    """Everything one task runner needs: the controller's spec, the typed params, the model to load,
    the open hardware bench (None: the in-process twin, one per job) and a progress callback."""

    spec: ControllerSpec
    p: Params
    model_path: Path | None
    hardware: Hardware | None = None
    progress: Progress | None = None

    @property
    def cfg(self) -> EvaluateConfig:
        """``evaluate`` of the item's params."""
        return self.p.evaluate

    @property
    def robot(self) -> RobotConfig:
        return controller_robot(self.p.robot, self.cfg)

    def controller(self, bench: Any) -> Any:
        """The item's controller for ``bench`` (the registry's, with the bounds of :attr:`robot`)."""
        return build_controller(self.spec, self.p, bench, robot=self.robot, model_path=self.model_path)

    def bench(self, seed: int) -> Any:
        """The bench an episode runs on: the open hardware, else a fresh in-process bench of ``seed``."""
        return self.hardware.bench if self.hardware is not None else sim_bench(self.p, seed)

    def observer(self, bench: Any, seed: int) -> Any:
        """The observer of ``bench``: the hardware's (its live camera mapping), else the twin's."""
        return self.hardware.observer() if self.hardware is not None else sim_observer(self.p, bench, seed)

    def shape_fn(self, bench: Any) -> Any:
        """Target shapes: the twin's own static map where there is a twin, PCC at the robot."""
        if hasattr(bench, "plant"):
            return bench.plant.static_poses
        rig = getattr(bench, "rig", None)
        return rig.plant.static_poses if rig is not None else pcc_shape(self.p.robot)


@dataclasses.dataclass
class TaskOutput:
    frames: Any  # pandas DataFrame, one row per step (canonical columns)
    summary: Any
    rows: list[dict[str, Any]] | None = None  # per-target metric rows (tracking)
    events: list[Any] = dataclasses.field(default_factory=list)
    jacobians: dict[str, Any] | None = None  # tracking: the J used every jacobian_audit.visited_stride steps


# --------------------------------------------------------------------------- tasks


def _tracking_job(job: tuple[ControllerSpec, str, int, list[int], Params, Path | None]) -> tuple[list, list, dict]:
    """One worker job on the in-process twin: (spec, level, seed, target indices, params, model) →
    (metric rows, DataFrames, the visited Jacobians)."""
    from robot.experiments.tracking import run_tracking  # the episode loop (torch): loaded when an item runs

    spec, level, seed, indices, p, model_path = job
    cfg = p.evaluate
    bench = sim_bench(p, seed)
    targets = tracking_targets(level, seed, cfg.tracking.per_seed()[seed], p.robot,
                               shape_fn=bench.plant.static_poses, difficulty_cfg=p.difficulty)
    targets = [targets[i] for i in indices]
    item = Item(spec, p, model_path)
    res = run_tracking(bench, item.controller(bench), targets, cfg, sim_observer(p, bench, seed))
    visited = visited_record(res.episodes, p.jacobian_audit.visited_stride)
    return res.metrics, [ep.to_frame() for ep in res.episodes], visited


def tracking_jobs(item: Item) -> list[tuple]:
    """One job per level × seed, its targets in order on one bench (a target starts from where
    the previous one left the robot, and the bench's noise streams run on): the split never
    depends on ``evaluate.workers``, so neither do the results."""
    tc = item.cfg.tracking
    return [(item.spec, level, int(seed), list(range(count)), item.p, item.model_path)
            for level in tc.levels for seed, count in tc.per_seed().items()]


def run_tracking_task(item: Item) -> TaskOutput:
    """Tracking: every level's targets (evaluate.tracking), in jobs on the twin or in turn on the hardware."""
    import pandas as pd  # heavy: loaded when an item runs

    from robot.experiments.tracking import run_tracking, summarise_tracking  # the episode loop (torch)

    tc = item.cfg.tracking
    if item.hardware is None:
        jobs = tracking_jobs(item)
        if item.cfg.workers > 1 and len(jobs) > 1:
            with mp.get_context("fork").Pool(min(item.cfg.workers, len(jobs))) as pool:
                results = pool.map(_tracking_job, jobs, chunksize=1)
        else:
            results = [_tracking_job(j) for j in jobs]
        rows = [r for res in results for r in res[0]]
        frames = pd.concat([f for res in results for f in res[1]], ignore_index=True)
        visited = merge_visited([res[2] for res in results])
        events: list[Any] = []
    else:  # one bench, every target in turn
        bench = item.hardware.bench
        shape_fn, dcfg = item.shape_fn(bench), item.p.difficulty
        targets = [t for lv in tc.levels for s, k in tc.per_seed().items() if k > 0
                   for t in tracking_targets(lv, s, k, item.p.robot, shape_fn=shape_fn,
                                             difficulty_cfg=dcfg)]
        res = run_tracking(bench, item.controller(bench), targets, item.cfg, item.hardware.observer(),
                           progress=item.progress)
        rows = res.metrics
        frames = pd.concat([ep.to_frame() for ep in res.episodes], ignore_index=True)
        visited = visited_record(res.episodes, item.p.jacobian_audit.visited_stride)
        events = [e for ep in res.episodes for e in ep.events]
    summ = summarise_tracking(rows, tc.levels, n_boot=item.cfg.stats.bootstrap, seed=item.cfg.stats.seed)
    return TaskOutput(frames, {lv: summ[lv].get(item.spec.label) for lv in tc.levels}, rows, events, visited)


def run_gating_task(item: Item) -> TaskOutput:
    """Gating: one episode along the waypoints of evaluate.gating; β per segment per step."""
    from robot.experiments.gating import gating_targets, run_gating  # the episode loop (torch)

    gc = item.cfg.gating
    bench = item.bench(gc.seed)
    q_traj = gating_commands(gc.waypoints, gc.steps, item.p.robot)
    targets = gating_targets(q_traj, item.shape_fn(bench))
    res = run_gating(bench, item.controller(bench), q_traj, targets, item.cfg, item.observer(bench, gc.seed),
                     progress=item.progress)
    return TaskOutput(res.episode.to_frame(), res.summary, events=list(res.episode.events))


def run_obstacle_task(item: Item) -> TaskOutput:
    """Obstacle: one episode holding the tip while a circle moves in and out (evaluate.obstacle)."""
    from robot.experiments.obstacle import run_obstacle  # the episode loop (torch)

    oc = item.cfg.obstacle
    bench = item.bench(oc.seed)
    res = run_obstacle(bench, item.controller(bench), item.p.control.planner, item.cfg,
                       item.observer(bench, oc.seed), progress=item.progress)
    return TaskOutput(res.episode.to_frame(), res.metrics, events=list(res.episode.events))


def tracking_episodes(cfg: EvaluateConfig) -> int:
    """Episodes of one tracking item: every target of every level."""
    return len(cfg.tracking.levels) * cfg.tracking.targets_per_level


# the built-in tasks (robot/experiments/tasks.py: the one task table; evaluate.tasks, the DVC matrix, bench-eval)
for _task in (
    Task("tracking", "reaching static target shapes, Easy / Medium / Extreme: e_mean, T95, chattering, cost",
         run_tracking_task, "tracking", episodes=tracking_episodes),
    Task("gating", "following a moving shape through a retroflexion: node error and the gate β per segment",
         run_gating_task, "gating"),
    Task("obstacle", "holding the tip while an obstacle moves into the body: tip error, clearance, collisions",
         run_obstacle_task, "obstacle"),
):
    register_task(_task)


def task_steps(cfg: EvaluateConfig, task: str) -> int:
    """Control steps of one episode of ``task`` (a progress bar's unit): ``evaluate.<its config>.steps``."""
    return getattr(cfg, TASKS[task].config).steps


def episodes_of(cfg: EvaluateConfig, task: str) -> int:
    """Episodes of one item of ``task`` (a progress bar's total is this × :func:`task_steps`)."""
    return TASKS[task].episodes(cfg)


# --------------------------------------------------------------------------- one item


def episode_curves(task: str, frames: Any) -> dict[str, np.ndarray]:
    """Per-step curves logged to MLflow: mean e(t) per level (truth and vision) for tracking;
    e(t), tip error, clearance (truth and vision where present) and β per segment otherwise."""
    out: dict[str, np.ndarray] = {}
    if task == "tracking":
        for lv, g in frames.groupby("level"):
            m = g.groupby("step")[["e_mm", "e_vision_mm"]].mean()
            out[f"e_t_{lv}_mm"] = m["e_mm"].to_numpy()
            out[f"e_t_vision_{lv}_mm"] = m["e_vision_mm"].to_numpy()
        return out
    for c in ("e_mm", "e_vision_mm", "tip_error_mm", "tip_error_vision_mm", "clearance_mm"):
        if c in frames:
            out["e_t_mm" if c == "e_mm" else c] = frames[c].to_numpy()
    for c in frames.columns:
        if c.startswith(("beta_x_", "beta_y_")) and np.isfinite(frames[c]).any():
            out[c] = frames[c].to_numpy()
    return out


def flat_numbers(d: Any, prefix: str = "") -> dict[str, float]:
    """Finite numbers of a nested dict as {"a.b.c": value}."""
    out: dict[str, float] = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(flat_numbers(v, f"{prefix}{k}."))
    elif isinstance(d, (int, float)) and not isinstance(d, bool) and np.isfinite(d):
        out[prefix.rstrip(".")] = float(d)
    return out


def _event_dict(e: Any) -> dict[str, Any]:
    """An Event as plain JSON."""
    return json.loads(json.dumps({"t_ns": int(e.t_ns), "kind": e.kind, "details": e.details}, default=to_jsonable))


def item_inputs(spec: ControllerSpec, model_path: Path | None) -> list[Path]:
    """The files an item reads besides params (hashed into its MLflow tags and metrics.json)."""
    root = workdir_root()
    paths = [CALIBRATION, BOUNDS]
    if model_path is not None:
        mp_ = Path(model_path)
        paths.append(mp_.relative_to(root) if mp_.is_absolute() and mp_.is_relative_to(root) else mp_)
    return [p for p in paths if (p if p.is_absolute() else root / p).exists()]


def _md5(path: Path) -> str:
    return hash_path(path if path.is_absolute() else workdir_root() / path)


def item_tags(spec: ControllerSpec, task: str, cfg: EvaluateConfig, stage: str, model_path: Path | None,
              hardware: Hardware | None) -> dict[str, str]:
    """MLflow tags of an item: plain ``stage`` and ``task`` (README's filters), bench, controller, model md5."""
    tags = {"stage": stage, "dvc_stage": os.environ.get("DVC_STAGE", ""), "controller": spec.label, "task": task,
            "bench": cfg.bench, "observation": cfg.observation, "paper": str(spec.paper).lower(),
            "reference": str(spec.reference).lower(), "jacobian": spec.jacobian, "model": spec.model or "none"}
    if model_path is not None:
        tags["model_md5"] = _md5(model_path)
        frozen = Path(model_path).parent / "spec.json"  # data/controllers/<label>/: the model's provenance
        if frozen.exists():
            feat = json.loads(frozen.read_text()).get("model_features_md5")
            if feat:
                tags["model_features_md5"] = str(feat)
    if hardware is not None:
        tags.update(hardware.tags())
    return tags


@contextlib.contextmanager
def _item_run(on: bool, stage: str, sections: list[str], inputs: list[Path], run_name: str,
              p: Params, tags: dict[str, str]) -> Iterator[Any]:
    if not on:
        yield None
        return
    with stage_run(stage, sections, inputs, run_name=run_name, p=p, nested_tags=tags) as run:
        yield run


def _log_item(run: Any, task: str, frames: Any, summary: Any, wall_s: float) -> None:
    from mlflow.entities import Metric  # mlflow: loaded where an item logs to it
    from mlflow.tracking import MlflowClient

    now = int(time.time() * 1000)
    ms = [Metric(k, float(v), now, int(i)) for k, arr in episode_curves(task, frames).items()
          for i, v in enumerate(arr) if np.isfinite(v)]
    flat = flat_numbers(summary)
    flat["wall_s"] = wall_s
    ms += [Metric(k.replace("/", "_").replace(" ", "_")[:250], v, now, 0) for k, v in flat.items()]
    client = MlflowClient()
    for k in range(0, len(ms), 900):
        client.log_batch(run.info.run_id, metrics=ms[k : k + 900])


def skip_reason(spec: ControllerSpec, cfg: EvaluateConfig) -> str | None:
    """Why ``spec`` cannot run on ``evaluate.bench`` (a twin-only controller on a hardware bench), or None."""
    why = twin_only(spec)
    if why is None or not hardware_bench(cfg.bench):
        return None
    return f"needs the twin's plant (evaluate.bench={cfg.bench}): {why}"


def skip_item(spec: ControllerSpec, task: str, p: Params, out_dir: Path, why: str, *,
              mlflow_on: bool, stage: str) -> dict[str, Any]:
    """An item that cannot run here: ``out_dir/metrics.json`` says ``skipped`` and why (the DVC out
    exists, the summary and RESULTS.md list it), no episodes; its MLflow run is tagged ``skipped``."""
    cfg = p.evaluate
    result: dict[str, Any] = {"controller": spec.label, "spec": dataclasses.asdict(spec), "mode": spec.model,
                              "task": task, "bench": cfg.bench, "observation": cfg.observation,
                              "skipped": why, "wall_s": 0.0}
    tags = {**item_tags(spec, task, cfg, stage, None, None), "skipped": why}
    with _item_run(mlflow_on, stage, SECTIONS, [], f"{stage}-{spec.label}-{task}", p, tags) as run:
        if run is not None:
            result["mlflow"] = run_record(run)
    print(f"evaluate: {spec.label} × {task} skipped: {why}", file=sys.stderr)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "episodes.parquet").unlink(missing_ok=True)  # a rerun on another bench: no stale episodes
    (out_dir / "jacobians.npz").unlink(missing_ok=True)
    write_json_atomic(out_dir / "metrics.json", result)
    return result


def run_item(spec: ControllerSpec, task: str, p: Params, out_dir: Path, *, mlflow_on: bool = True,
             stage: str = "evaluate", hardware: Hardware | None = None, model_path: Path | None = None,
             progress: Progress | None = None) -> dict[str, Any]:
    """Run ``spec`` × ``task`` on ``p.evaluate.bench``; write ``out_dir/{episodes.parquet, metrics.json}``.

    The MLflow run (``mlflow_on``) is opened first, so a failure anywhere (preflight included) leaves
    it FAILED with the reason. On a hardware bench without ``hardware`` the item opens (preflight)
    and closes (slow return home) its own. ``model_path`` overrides ``models/<model>/model.pt``.
    """
    cfg = p.evaluate
    if task not in TASKS:
        raise KeyError(f"unknown task {task!r} (known: {', '.join(TASKS)})")
    if hardware_bench(cfg.bench) and cfg.observation != "vision":
        raise ParamsError(f"evaluate.observation: {cfg.observation!r} needs the in-process twin "
                          f"(evaluate.bench: twin); a hardware bench is observed by its camera")
    why = skip_reason(spec, cfg)
    if why is not None:
        return skip_item(spec, task, p, out_dir, why, mlflow_on=mlflow_on, stage=stage)
    model_path = spec.model_path() if model_path is None else model_path
    inputs = item_inputs(spec, model_path)
    sections = SECTIONS + (["bench"] if hardware_bench(cfg.bench) else [])
    own = None
    with _item_run(mlflow_on, stage, sections, inputs, f"{stage}-{spec.label}-{task}", p,
                   item_tags(spec, task, cfg, stage, model_path, hardware)) as run:
        t0 = time.perf_counter()
        try:
            if hardware_bench(cfg.bench) and hardware is None:
                hardware = own = open_hardware(p, report=_print_check)
                _tag_hardware(run, hardware)
            out = _run_task(task, Item(spec, p, model_path, hardware, progress), run)
            result = _item_result(spec, task, cfg, inputs, out, hardware, run, t0)
            _write_item(Path(out_dir), out, result)
        finally:
            if own is not None:
                own.close()
        if own is not None and own.bench.home_reached is False:
            raise BenchFault("NOT HOME: the robot could not return home and holds where it is (see bench_events)")
    return result


def _print_check(c: Any) -> None:
    """One preflight check on stderr (an item that opens its own hardware bench)."""
    print(f"  [{'ok' if c.ok else 'FAIL'}] {c.message}", file=sys.stderr, flush=True)


def _tag_hardware(run: Any, hardware: Hardware) -> None:
    """The item's MLflow run gets the bench's port and firmware once it is open."""
    if run is not None:
        import mlflow  # mlflow: loaded where an item logs to it

        mlflow.set_tags(hardware.tags())


def _run_task(task: str, item: Item, run: Any) -> TaskOutput:
    """The task's runner on ``item``; a failure on the hardware logs the bench's events and the fault to
    the item's MLflow run (``bench_events.json``) before it propagates."""
    try:
        return TASKS[task].run(item)
    except BaseException as e:
        if item.hardware is not None and run is not None:
            import mlflow  # mlflow: loaded where an item logs to it

            bench = item.hardware.bench
            ev = bench.pop_events() + [Event(bench.now_ns(), "fault", {"reason": f"{type(e).__name__}: {e}"})]
            mlflow.log_dict([_event_dict(x) for x in ev], "bench_events.json")
        raise


def _item_result(spec: ControllerSpec, task: str, cfg: EvaluateConfig, inputs: list[Path], out: TaskOutput,
                 hardware: Hardware | None, run: Any, t0: float) -> dict[str, Any]:
    """metrics.json of an item that ran (its keys in this order); on the hardware the link's statistics and
    the bench's events (to MLflow); with MLflow the per-step curves, the summary and the run record."""
    result: dict[str, Any] = {
        "controller": spec.label, "spec": dataclasses.asdict(spec), "mode": spec.model, "task": task,
        "bench": cfg.bench, "observation": cfg.observation,
        "inputs": {Path(p).as_posix(): _md5(Path(p)) for p in inputs},
    }
    if out.rows is not None:
        result["rows"] = out.rows
    result["summary"] = out.summary
    if hardware is not None:
        events = out.events + hardware.bench.pop_events()
        result["link"] = hardware.bench.ctrl.link.stats.as_dict()
        if run is not None:
            import mlflow  # mlflow: loaded where an item logs to it

            mlflow.log_dict([_event_dict(x) for x in events], "bench_events.json")
    result["wall_s"] = time.perf_counter() - t0
    if run is not None:
        _log_item(run, task, out.frames, out.summary, result["wall_s"])
        result["mlflow"] = run_record(run)
    return result


def _write_item(out_dir: Path, out: TaskOutput, result: dict[str, Any]) -> None:
    """The item's files, each atomically: episodes.parquet, the visited Jacobians (tracking), metrics.json."""
    out_dir.mkdir(parents=True, exist_ok=True)
    write_parquet_atomic(out_dir / "episodes.parquet", out.frames)
    if out.jacobians:
        write_visited(out_dir / VISITED_FILE, out.jacobians)
    write_json_atomic(out_dir / "metrics.json", result)


# --------------------------------------------------------------------------- the controllers' inputs

CONTROLLERS_DIR = Path("data/controllers")


def freeze_controllers(p: Params, out_dir: Path, models_dir: Path | None = None,
                       mlflow_on: bool = False) -> dict[str, Any]:
    """``out_dir/<label>/spec.json`` for every controller of ``p.evaluate.controllers``, plus a copy of its
    trained model (``model.pt``) where it has one. An evaluate item depends on its own folder only, so DVC
    re-runs exactly the items whose model changed (a controller without a model never)."""
    out_dir = Path(out_dir)
    if out_dir.exists():
        shutil.rmtree(out_dir)
    index: dict[str, Any] = {}
    for label, spec in controller_specs(p).items():
        d = out_dir / label
        d.mkdir(parents=True, exist_ok=True)
        rec: dict[str, Any] = {"spec": dataclasses.asdict(spec)}
        src = spec.model_path(models_dir)
        if src is not None:
            if not src.exists():
                raise FileNotFoundError(f"{src}: no trained model for controller {label} "
                                        f"(evaluate.controllers.{label}.model: {spec.model})")
            with atomic_path(d / "model.pt") as tmp:
                shutil.copyfile(src, tmp)
            rec.update(model_source=src.relative_to(workdir_root()).as_posix()
                       if src.is_relative_to(workdir_root()) else str(src), model_md5=hash_path(src))
            cfg_path = src.parent / "config.json"  # the trained model's record: which feature tables made it
            if cfg_path.exists():
                mc = json.loads(cfg_path.read_text())
                rec["model_features_md5"] = (mc.get("features") or {}).get("data_hash")
                rec["model_rows"] = mc.get("rows")
        write_json_atomic(d / "spec.json", rec)
        index[label] = rec
    if mlflow_on:
        with stage_run("controllers", [], [], p=p, log_params=False,
                       nested_tags={f"model_md5.{k}": v["model_md5"] for k, v in index.items() if "model_md5" in v}):
            pass
    return index


def frozen_model(label: str, spec: ControllerSpec) -> Path | None:
    """The model an evaluate item of the pipeline loads: its frozen copy under data/controllers/."""
    if spec.model is None:
        return None
    path = workdir_root() / CONTROLLERS_DIR / label / "model.pt"
    if not path.exists():
        raise FileNotFoundError(f"{path}: missing; the DVC stage `controllers` writes it "
                                f"(python stages/evaluate.py --freeze) from models/{spec.model}/model.pt")
    return path


# --------------------------------------------------------------------------- the summary


def _matrix_items(eval_dir: Path, labels: list[str], tasks: list[str]) -> tuple[list[dict[str, Any]], list[str]]:
    """The items' metrics.json of ``labels`` × ``tasks`` under ``eval_dir``, and the other item folders there."""
    want = {(label, task) for label in labels for task in tasks}
    items = []
    for label in labels:
        for task in tasks:
            path = eval_dir / label / task / "metrics.json"
            if not path.exists():
                raise FileNotFoundError(f"{path}: missing; the DVC stage evaluate@{label} writes it (task {task})")
            items.append(json.loads(path.read_text()))
    ignored = sorted(f"{p.parent.parent.name}/{p.parent.name}" for p in eval_dir.glob("*/*/metrics.json")
                     if (p.parent.parent.name, p.parent.name) not in want)
    if ignored:
        print(f"evaluate_summary: not in the current matrix, ignored: {', '.join(ignored)}")
    return items, ignored


RUNS_FILE = "tracking_runs.json"  # beside tracking.json: one record per tracking run (SPEC §6, outcome per run)


def tracking_runs(eval_dir: Path, items: list[dict[str, Any]], robot: RobotConfig,
                  cfg: EvaluateConfig) -> dict[str, Any]:
    """Every tracking item's rows with what its episodes.parquet says per run (robot.experiments.tracking
    .run_outcomes): the rows ``summarise_tracking`` aggregates, so the per-run table and tracking.json
    hold the same numbers. Racks at a limit: the episode's ``n_at_limit`` where the loop logged it, else
    the commands against the bounds the controllers enforced (:func:`controller_robot` of params' ``robot``
    and ``evaluate``)."""
    import pyarrow.parquet as pq  # heavy: loaded where the summary reads the episodes

    from robot.experiments.tracking import RUN_ID, run_outcomes  # imports the episode loop (torch)

    rc = controller_robot(robot, cfg)
    bounds = RackBounds.from_config(rc)
    rows, sources = [], {}
    for it in items:
        if it["task"] != "tracking":
            continue
        path = Path(eval_dir) / it["controller"] / "tracking" / "episodes.parquet"
        if not path.exists():
            raise FileNotFoundError(f"{path}: missing beside its metrics.json; the DVC stage "
                                    f"evaluate@{it['controller']} writes it (task tracking)")
        have = set(pq.read_schema(path).names)
        want = [*RUN_ID, "step", "e_mm", "safety_net", "n_at_limit",
                *(f"q_{i + 1}{s}" for i in range(rc.n_segments) for s in "LR")]
        ep = pq.read_table(path, columns=[c for c in want if c in have]).to_pandas()
        rows += run_outcomes(it.get("rows", []), ep, bounds, cfg.tracking, str(path))
        sources[it["controller"]] = {"at_limit": "n_at_limit" if "n_at_limit" in have else "q and bounds",
                                     "safety_net": "safety_net" if "safety_net" in have else "not recorded"}
    oc = cfg.tracking.outcome
    thresholds = {**dataclasses.asdict(oc), "fail_mm": cfg.tracking.fail_mm,
                  "steady_window": cfg.tracking.steady_window}
    bounds_src = BOUNDS.as_posix() if cfg.bounds == "refitted" and (workdir_root() / BOUNDS).exists() else \
        "params robot.bounds"
    return {"thresholds": thresholds, "bounds": bounds_src, "sources": sources, "runs": rows}


def summarise(eval_dir: Path, p: Params, mlflow_on: bool, out_dir: Path | None = None,
              stage: str = "evaluate_summary") -> dict[str, Any]:
    """tracking / obstacle / gating JSON (``out_dir``, default reports/metrics) from the items of the
    current matrix (``p.evaluate.controllers`` × ``p.evaluate.tasks``) under ``eval_dir``
    (``<label>/<task>/metrics.json``), controllers in params order.

    Only the matrix is read: folders an earlier run left there (another controller set or task list, another
    bench) are listed in ``meta.ignored``, never mixed in; a missing item is an error naming its file."""
    from robot.experiments.tracking import summarise_tracking  # imports the episode loop (torch)

    cfg = p.evaluate
    every, ignored = _matrix_items(Path(eval_dir), list(controller_specs(p)), cfg.tasks)
    items = [it for it in every if not it.get("skipped")]
    skipped = {f"{it['controller']}/{it['task']}": it["skipped"] for it in every if it.get("skipped")}
    runs = tracking_runs(Path(eval_dir), items, p.robot, cfg)
    rows = runs["runs"]
    specs = controller_specs(p)
    order = list(specs)
    tracking = summarise_tracking(rows, cfg.tracking.levels, n_boot=cfg.stats.bootstrap, seed=cfg.stats.seed,
                                  order=order)
    runs["runs"] = run_table(rows, order, cfg.tracking.levels)
    obstacle = {it["controller"]: it["summary"] for it in items if it["task"] == "obstacle"}
    gating = {it["controller"]: it["summary"] for it in items if it["task"] == "gating"}
    walls = {f"{it['controller']}/{it['task']}": it.get("wall_s") for it in items}
    obstacle = {k: obstacle[k] for k in [*order, *sorted(set(obstacle) - set(order))] if k in obstacle}
    gating = {k: gating[k] for k in [*order, *sorted(set(gating) - set(order))] if k in gating}
    benches = sorted({str(it.get("bench", cfg.bench)) for it in every})
    meta = {"observation": cfg.observation, "bench": benches[0] if len(benches) == 1 else benches,
            "wall_s": walls, "total_wall_s": float(sum(v for v in walls.values() if v)), "skipped": skipped,
            "ignored": ignored,
            "models": {it["controller"]: md5 for it in items for p, md5 in (it.get("inputs") or {}).items()
                       if p.endswith("model.pt")}}
    tracking["meta"] = meta
    top = SUMMARY_CONTROLLER
    if top in obstacle:
        obstacle = {**{k: v for k, v in obstacle[top].items() if not isinstance(v, (dict, list))},
                    "controllers": obstacle}
    else:
        obstacle = {"controllers": obstacle}
    gating = {**({"beta": gating[top].get("beta")} if top in gating else {}), "controllers": gating}
    out_dir = workdir_root() / "reports/metrics" if out_dir is None else Path(out_dir)
    if mlflow_on:
        import mlflow  # mlflow: loaded where the summary logs to it

        with stage_run(stage, ["evaluate"], [eval_dir], p=p,
                       nested_tags={"stage": stage, "bench": ",".join(benches)}) as run:
            flat = flat_numbers({lv: tracking.get(lv) for lv in cfg.tracking.levels})
            mlflow.log_metrics({k.replace("/", "_")[:250]: v for k, v in flat.items()
                                if k.endswith((".mean", ".median", ".count"))})
            mlflow.log_metric("total_wall_s", meta["total_wall_s"])
            meta["mlflow"] = run_record(run)
    write_json_atomic(out_dir / "tracking.json", tracking)
    write_json_atomic(out_dir / RUNS_FILE, runs)
    write_json_atomic(out_dir / "obstacle.json", obstacle)
    write_json_atomic(out_dir / "gating.json", gating)
    return {"tracking": tracking, "obstacle": obstacle, "gating": gating, "tracking_runs": runs}


def run_table(rows: list[dict[str, Any]], order: list[str], levels: list[str]) -> list[dict[str, Any]]:
    """The per-run records in RUN_COLUMNS, controllers in params order, then level, seed, target."""
    from robot.experiments.tracking import RUN_COLUMNS  # imports the episode loop (torch)

    rank = {c: i for i, c in enumerate(order)}
    lv_rank = {lv: i for i, lv in enumerate(levels)}
    key = lambda r: (rank.get(r["controller"], len(rank)), lv_rank.get(r["level"], len(lv_rank)),  # noqa: E731
                     int(r["seed"]), int(r["target"]))
    return [{c: r.get(c, float("nan")) for c in RUN_COLUMNS} for r in sorted(rows, key=key)]


def print_table(tracking: dict[str, Any], levels: list[str]) -> None:
    """One line per level × controller: the paper's metrics (mean ± std), median e, failures."""
    from robot.experiments.tracking import PAPER_KEYS  # imports the episode loop (torch)

    for lv in levels:
        for c, agg in (tracking.get(lv) or {}).items():
            if not agg:
                continue
            vals = "  ".join(f"{k}={agg[k]['mean']:.3g}±{agg[k]['std']:.2g}" for k in PAPER_KEYS if k in agg)
            nc = agg.get("never_converged", {})
            print(f"{lv:8s} {c:8s} {vals}  median_e={agg['e_mean_mm']['median']:.3g} "
                  f"failed={nc.get('count')}/{nc.get('n')}")
