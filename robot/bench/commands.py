"""Bench subcommands: ``robot find-port``, ``calibrate-servos``, ``check``, ``record``, ``bench-eval``.

Each takes ``--bench serial`` (default: the robot on a serial port) or ``--bench sim`` (the
twin behind the firmware emulator on a pseudo-terminal, through the same pyserial code).
Every command that moves the robot goes through :class:`robot.bench.serial.SerialBench`
(shared clamp, calibration required, hold on camera loss, slow return home on exit/Ctrl-C).
See docs/bench.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from robot.bench.signals import stops_on_signals
from robot.config import ParamsError, load_params, repo_root, robot_config

EXIT_OK, EXIT_FAIL, EXIT_FAULT = 0, 1, 2


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--bench", choices=["serial", "sim"], default="serial",
                   help="serial: the robot (default); sim: the twin behind the firmware emulator on a pty")
    p.add_argument("--port", help="serial port (default: params bench.port; 'auto' probes)")
    p.add_argument("--calibration", help="servo calibration JSON (default: params bench.calibration_file)")
    p.add_argument("--params", help="params.yaml to read (default: the project's)")
    p.add_argument("--time-scale", type=float, help="--bench sim: simulated seconds per wall second")


def _params(args: argparse.Namespace) -> dict[str, Any]:
    return load_params(args.params) if getattr(args, "params", None) else load_params()


def _say(ok: bool, what: str) -> None:
    print(f"  [{'ok' if ok else 'FAIL'}] {what}", flush=True)


# --------------------------------------------------------------------------- find-port


def cmd_find_port(args: argparse.Namespace) -> int:
    from robot.bench.serial import SimRig, bench_config, find_ports

    params = _params(args)
    cfg = bench_config(params)
    n_racks = 2 * robot_config(params).n_segments
    rig = SimRig(params, cfg, with_camera=False) if args.bench == "sim" else None
    try:
        cands = [rig.port] if rig else None
        print("probing serial ports for the servo controller:" if rig is None else f"emulator on {rig.port}:")
        found = find_ports(cfg, n_racks, cands)
    finally:
        if rig:
            rig.stop()
    if not found:
        print("no servo controller found: check the USB cable and power, and that your user may open the "
              "port (group dialout)")
        return EXIT_FAIL
    print(f"found: {found[0]}\nset it in params.yaml (bench.port) or pass --port {found[0]}")
    return EXIT_OK


# --------------------------------------------------------------------------- calibrate-servos


def cmd_calibrate(args: argparse.Namespace) -> int:
    from robot.bench.serial import SimRig, bench_config, find_ports
    from robot.motors.calibration import calibrate_at_reference
    from robot.motors.servo_controller import ServoController
    from robot.motors.transport import LinkError, SerialLink

    params = _params(args)
    cfg = bench_config(params)
    n_racks = 2 * robot_config(params).n_segments
    sim = args.bench == "sim"
    path = Path(args.calibration) if args.calibration else cfg.calibration_path(sim)
    rig = SimRig(params, cfg, with_camera=False) if sim else None
    try:
        port = rig.port if rig else (args.port or cfg.port)
        if port == "auto":
            found = find_ports(cfg, n_racks)
            if not found:
                print("no servo controller found (robot find-port)")
                return EXIT_FAIL
            port = found[0]
        link = SerialLink(cfg.serial(port), clock=rig.clock if rig else None)
        try:
            link.open()
        except LinkError as e:
            print(f"servo controller: {e}", file=sys.stderr)
            return EXIT_FAIL
        try:
            ctrl = ServoController(link, n_racks)
            print(f"calibrating {n_racks} racks on {port}: the robot must be in its reference pose, every "
                  f"rack at {cfg.reference_mm} mm (servos are read, nothing moves)")
            cal = calibrate_at_reference(ctrl, cfg.per_rack(cfg.counts_per_mm, n_racks, "counts_per_mm").tolist(),
                                         cfg.reference_mm, port)
        finally:
            link.close()
    finally:
        if rig:
            rig.stop()
    cal.save(path)
    print(f"wrote {path}: offsets {np.round(cal.offset_counts).astype(int).tolist()} counts, "
          f"{cal.counts_per_mm[0]:g} counts/mm")
    return EXIT_OK


# --------------------------------------------------------------------------- check


def check_frame(image: np.ndarray, params: dict[str, Any]) -> list[tuple[bool, str]]:
    """Does the camera see every node marker and the board? [(ok, message)]."""
    from robot.config import camera_config, load_section
    from robot.vision.markers import VisionConfig, detect_blobs, detect_tags

    cam = camera_config(params)
    vcfg = _section_or_default(lambda p: load_section(VisionConfig, "vision", p), VisionConfig, params)
    out: list[tuple[bool, str]] = []
    if image.shape[1] != cam.width or image.shape[0] != cam.height:
        out.append((False, f"frame is {image.shape[1]}x{image.shape[0]}, params say {cam.width}x{cam.height}"))
    board = detect_tags(image, cam.board_family, vcfg)
    missing = sorted(set(cam.board) - set(board))
    out.append((not missing, f"board tags ({cam.board_family}) seen {sorted(set(cam.board) & set(board))}"
                + (f", missing {missing}" if missing else "")))
    if cam.marker == "apriltag":
        nodes = detect_tags(image, cam.tag_family, vcfg)
        missing = [i for i in cam.node_tag_ids if i not in nodes]
        out.append((not missing, f"node tags ({cam.tag_family}) seen {len(cam.node_tag_ids) - len(missing)}/"
                    f"{len(cam.node_tag_ids)}" + (f", missing ids {missing}" if missing else "")))
    else:
        blobs = detect_blobs(image, vcfg)
        n = len(cam.node_tag_ids)
        out.append((len(blobs) >= n, f"colour blobs seen {len(blobs)}, nodes {n}"))
    return out


def cmd_check(args: argparse.Namespace) -> int:
    from robot.bench.serial import open_bench
    from robot.config import load_section
    from robot.motors.calibration import CalibrationError
    from robot.motors.transport import LinkError
    from robot.vision.markers import VisionConfig

    try:
        params = _params(args)
        robot = robot_config(params)
        _section_or_default(lambda p: load_section(VisionConfig, "vision", p), VisionConfig, params)
    except ParamsError as e:
        print(f"params error: {e}", file=sys.stderr)
        return EXIT_FAULT
    problems = 0
    print(f"checking the {'emulated ' if args.bench == 'sim' else ''}bench ({robot.n_segments} segments, "
          f"{2 * robot.n_segments} racks):")
    try:
        bench = open_bench(args.bench, params, args.port, args.calibration, with_camera=not args.no_camera,
                           camera_source=args.camera, time_scale=args.time_scale)
    except CalibrationError as e:
        _say(False, f"servo calibration: {e}")
        return EXIT_FAIL
    except (LinkError, OSError) as e:
        _say(False, f"servo controller: {e}")
        return EXIT_FAIL
    try:
        fw = bench.firmware
        rtts = [bench.ctrl.ping() for _ in range(20)]
        _say(True, f"controller {fw.name} v{fw.version} on {bench.ctrl.link.port}: {fw.n_racks} racks, "
             f"ping median {np.median(rtts) * 1e3:.2f} ms")
        ok_ver = fw.version == _protocol_version()
        problems += not ok_ver
        _say(ok_ver, f"protocol version {fw.version} (host speaks {_protocol_version()})")
        q = bench.measured_positions()
        assert q is not None
        r = robot
        inside = bool(np.all(q > r.rack_min_mm - 5.0) and np.all(q < r.rack_max_mm + 5.0))
        problems += not inside
        _say(inside, "servo calibration: positions " + np.array2string(q, precision=1, max_line_width=200)
             + " mm" + ("" if inside else " — outside the rack range: recalibrate (robot calibrate-servos)"))
        feas = bool(bench.bounds.is_feasible(q, tol=0.5))
        _say(feas, "current pose inside the controller's bounds" if feas else
             "current pose outside the bounds: the first command will step it back inside")
        st = bench.ctrl.read_state()
        from robot.motors.protocol import Status

        flags = Status(st.status)
        ok_flags = not (flags & (Status.ESTOP | Status.FAULT))
        problems += not ok_flags
        _say(ok_flags, f"controller status {flags!r}")
        if bench.camera is not None:
            t0 = time.monotonic()
            frame = None
            while time.monotonic() - t0 < args.camera_wait_s and frame is None:
                bench.hold()
                bench.wait_next_step()
                frame = bench.latest_frame()
            if frame is None:
                problems += 1
                _say(False, f"camera: no frame within {args.camera_wait_s} s")
            else:
                _say(True, f"camera: frame {frame.image.shape[1]}x{frame.image.shape[0]}")
                for ok, msg in check_frame(frame.image, params):
                    problems += not ok
                    _say(ok, msg)
    except LinkError as e:
        problems += 1
        _say(False, f"servo link: {e}")
    finally:
        bench.close(return_home=False)
    print("all checks passed" if not problems else f"{problems} problem(s)")
    return EXIT_OK if not problems else EXIT_FAIL


def _protocol_version() -> int:
    from robot.motors.protocol import PROTOCOL_VERSION

    return PROTOCOL_VERSION


# --------------------------------------------------------------------------- record


def _close_bench(bench: Any) -> None:
    """Close the bench (slow return home); a second stop signal stops at once and the watchdog holds."""
    from robot.data.recording import close_bench

    close_bench(bench)


def _open_moving_bench(args: argparse.Namespace, params: dict[str, Any]) -> Any:
    """Open the bench for a command that moves the robot, or say why not (None): no servo
    calibration means no motion, and a controller that does not answer is reported by port."""
    from robot.bench.serial import open_bench
    from robot.motors.calibration import CalibrationError
    from robot.motors.transport import LinkError

    try:
        return open_bench(args.bench, params, args.port, args.calibration, camera_source=args.camera,
                          time_scale=args.time_scale)
    except CalibrationError as e:
        print(f"refusing to move: {e}", file=sys.stderr)
    except (LinkError, OSError) as e:
        print(f"servo controller: {e}", file=sys.stderr)
    return None


def _positive_float(text: str) -> float:
    """argparse type: a number > 0 (``--duration 0`` is a usage error, not an empty session)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not v > 0 or not np.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text}")
    return v


def cmd_record(args: argparse.Namespace) -> int:
    """``robot record``: a babbling schedule on the bench through the one recording loop
    (:func:`robot.data.recording.record_on_bench`): complete only after a clean stop."""
    from robot.bench.serial import bench_config
    from robot.config import camera_config, load_section
    from robot.data.babbling import BabblingConfig, generate_schedule
    from robot.data.recording import record_on_bench
    from robot.kinematics import RackBounds
    from robot.session import SessionConfig, session_meta

    try:
        params = _params(args)
        robot = robot_config(params)
        cfg = bench_config(params)
        bab = _section_or_default(lambda p: load_section(BabblingConfig, "collect.babbling", p), BabblingConfig,
                                  params)
        scfg = _section_or_default(lambda p: load_section(SessionConfig, "session", p), SessionConfig, params)
        cam = camera_config(params)
    except ParamsError as e:
        print(f"params error: {e}", file=sys.stderr)
        return EXIT_FAULT
    if args.policy == "walk":
        import dataclasses

        bab = dataclasses.replace(bab, probe=dataclasses.replace(bab.probe, fraction=0.0))
    elif args.policy == "probe":
        import dataclasses

        bab = dataclasses.replace(bab, probe=dataclasses.replace(bab.probe, fraction=1.0))
    bounds = RackBounds.from_config(robot)
    steps = int(round(args.duration * cfg.control_hz))
    if steps < 1:
        print(f"--duration {args.duration:g} s is less than one control step at {cfg.control_hz:g} Hz",
              file=sys.stderr)
        return EXIT_FAULT
    rng = np.random.default_rng(args.seed)
    home = cfg.per_rack(cfg.home_mm, 2 * robot.n_segments, "home_mm")
    sched = generate_schedule(bab, bounds, robot.rate_limit_mm, steps, home, rng)
    bench = _open_moving_bench(args, params)
    if bench is None:
        return EXIT_FAIL
    meta_extra = bench.session_metadata()
    source = meta_extra["source"]
    policy = {"name": f"babbling/{args.policy}", "seed": args.seed, "params": _asdict(bab), **sched.summary()}
    meta = session_meta(robot, cam, source, cfg.control_hz, policy, sim=meta_extra.get("sim"))
    meta["bench"] = meta_extra["bench"]
    out_root = Path(args.out) if args.out else repo_root() / "data" / "bench_sessions"
    folder = out_root / meta["id"]
    print(f"recording {steps} steps ({args.duration:g} s, policy {args.policy}) into {folder}", flush=True)
    res = record_on_bench(bench, folder, meta, scfg, sched.q, sched.beyond_bounds, truth=source == "sim",
                          policy_name=policy["name"], exit_fault=EXIT_FAULT)
    if res.ended != "done":
        print(f"{'interrupted' if res.ended == 'signal' else res.ended}: {res.reason}", file=sys.stderr)
    if res.home_reached is False:
        print("NOT HOME: the robot could not return home and holds where it is (see the fault events in "
              f"{folder / 'events.jsonl'}); move it by hand before the next run", file=sys.stderr)
    print(f"session {folder} ({'complete' if res.complete else 'incomplete: ' + res.ended}, "
          f"{res.steps}/{res.of} steps, exit {res.exit_code})")
    return res.exit_code


def _asdict(obj: Any) -> Any:
    import dataclasses

    return dataclasses.asdict(obj) if dataclasses.is_dataclass(obj) else obj


# --------------------------------------------------------------------------- bench-eval


def live_mapping(bench: Any, params: dict[str, Any], n_frames: int = 8, timeout_s: float = 5.0) -> Any:
    """Camera-to-table mapping from the board tags in a few live frames (the robot holds meanwhile)."""
    from robot.config import camera_config, load_section
    from robot.session.meta import camera_matrix
    from robot.vision.calibration import calibrate_from_images
    from robot.vision.markers import VisionConfig

    cam = camera_config(params)
    vcfg = _section_or_default(lambda p: load_section(VisionConfig, "vision", p), VisionConfig, params)
    images, last = [], -1
    t_end = time.monotonic() + timeout_s
    while len(images) < n_frames and time.monotonic() < t_end:
        bench.hold()
        bench.wait_next_step()
        f = bench.latest_frame()
        if f is not None and f.frame_index > last:
            images.append(f.image)
            last = f.frame_index
    if not images:
        raise RuntimeError(f"camera: no frame within {timeout_s} s")
    return calibrate_from_images(images, cam, vcfg, camera_matrix(cam), np.asarray(cam.dist, dtype=np.float64))


EVAL_SECTIONS = ["robot", "camera", "bench", "vision", "control", "evaluate"]


def episode_curves(task: str, frames: Any) -> dict[str, np.ndarray]:
    """Per-step curves, named as the evaluate stage names them: mean e(t) per level (truth and
    vision) for tracking; e(t), tip error, clearance and β per segment for gating / obstacle."""
    out: dict[str, np.ndarray] = {}
    if task == "tracking":
        for lv, g in frames.groupby("level"):
            m = g.groupby("step")[["e_mm", "e_vision_mm"]].mean()
            out[f"e_t_{lv}_mm"] = m["e_mm"].to_numpy()
            out[f"e_t_vision_{lv}_mm"] = m["e_vision_mm"].to_numpy()
    else:
        for c in ("e_mm", "e_vision_mm", "tip_error_mm", "tip_error_vision_mm", "clearance_mm"):
            if c in frames:
                out["e_t_mm" if c == "e_mm" else c] = frames[c].to_numpy()
        for c in frames.columns:
            if c.startswith(("beta_x_", "beta_y_")) and np.isfinite(frames[c]).any():
                out[c] = frames[c].to_numpy()
    return out


def _log_item(run: Any, task: str, frames: Any, summary: Any, wall_s: float) -> None:
    """Curves and flattened summary numbers into the item's run, in the evaluate stage's layout."""
    from mlflow.entities import Metric
    from mlflow.tracking import MlflowClient

    now = int(time.time() * 1000)
    ms = [Metric(k, float(v), now, int(i)) for k, arr in episode_curves(task, frames).items()
          for i, v in enumerate(arr) if np.isfinite(v)]
    flat: dict[str, float] = {}
    _flat_metrics("", summary, flat)
    flat["wall_s"] = wall_s
    ms += [Metric(k.replace("/", "_")[:250], v, now, 0) for k, v in flat.items()]
    client = MlflowClient()
    for k in range(0, len(ms), 900):
        client.log_batch(run.info.run_id, metrics=ms[k : k + 900])


def _flat_metrics(prefix: str, d: Any, out: dict[str, float]) -> None:
    if isinstance(d, dict):
        for k, v in d.items():
            _flat_metrics(f"{prefix}.{k}" if prefix else str(k), v, out)
    elif isinstance(d, (int, float)) and not isinstance(d, bool) and np.isfinite(d):
        out[prefix.replace(" ", "_")] = float(d)


def _section_or_default(loader: Any, cls: type, params: dict[str, Any]) -> Any:
    """A params section, or the dataclass defaults where params has no such section."""
    try:
        return loader(params)
    except ParamsError as e:
        if "missing section" not in str(e):
            raise
        return cls()


def _event_dict(e: Any) -> dict[str, Any]:
    """An Event as plain JSON (numpy values become numbers or strings)."""
    return json.loads(json.dumps({"t_ns": int(e.t_ns), "kind": e.kind, "details": e.details},
                                 default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)))


def run_bench_task(bench: Any, params: dict[str, Any], ecfg: Any, ccfg: Any, label: str,
                   model_path: Path | None, task: str, observer: Any) -> tuple[Any, dict[str, Any], list[Any]]:
    """One controller × task on the bench with robot.experiments' runner: (frames, result, events).

    Targets as in the evaluate stage: tracking targets are shapes of the plant's memoryless map
    with ``--bench sim`` and PCC shapes at the lab (the only model there is).
    """
    import pandas as pd

    from robot.control.controller import make_controller
    from robot.experiments.targets import pcc_shape, tracking_targets

    robot = robot_config(params)
    shape_fn = bench.rig.plant.static_poses if bench.rig is not None else pcc_shape(robot)
    ctrl = make_controller(label, robot, ccfg, model_path, control_hz=ecfg.control_hz)
    result: dict[str, Any] = {"controller": label, "task": task, "bench": bench.source}
    if task == "tracking":
        from robot.experiments.tracking import run_tracking, summarise_tracking

        try:
            from robot.kinematics.difficulty import difficulty_config

            dcfg = difficulty_config(params)
        except (ImportError, ParamsError):
            dcfg = None
        tc = ecfg.tracking
        targets = [t for lv in tc.levels for s, k in tc.per_seed().items() if k > 0
                   for t in tracking_targets(lv, s, k, robot, shape_fn=shape_fn, difficulty_cfg=dcfg)]
        res = run_tracking(bench, ctrl, targets, ecfg, observer)
        summ = summarise_tracking(res.metrics, tc.levels, n_boot=ecfg.stats.bootstrap, seed=ecfg.stats.seed)
        result.update(rows=res.metrics, summary={lv: summ[lv].get(label) for lv in tc.levels})
        episodes = res.episodes
        for r in res.metrics:
            e = r.get("e_mean_mm", np.nan)
            e = r.get("vision_e_mean_mm", np.nan) if not np.isfinite(e) else e
            print(f"  {label} tracking {r['level']} seed {r['seed']} #{r['target']}: e_mean {e:.2f} mm", flush=True)
    elif task == "gating":
        from robot.experiments.gating import gating_targets, run_gating
        from robot.experiments.targets import gating_commands

        gc = ecfg.gating
        q_traj = gating_commands(gc.waypoints, gc.steps, robot)
        g = run_gating(bench, ctrl, q_traj, gating_targets(q_traj, shape_fn), ecfg, observer)
        result.update(summary=g.summary)
        episodes = [g.episode]
    elif task == "obstacle":
        from robot.experiments.obstacle import run_obstacle

        o = run_obstacle(bench, ctrl, ccfg.planner, ecfg, observer)
        result.update(summary=o.metrics)
        episodes = [o.episode]
    else:
        raise ValueError(f"unknown task {task!r}")
    frames = pd.concat([ep.to_frame() for ep in episodes], ignore_index=True)
    return frames, result, [e for ep in episodes for e in ep.events]


@stops_on_signals  # SIGTERM / SIGHUP like Ctrl-C: hold, slow return home
def cmd_bench_eval(args: argparse.Namespace) -> int:
    """The evaluation tasks on the bench, item by item (controller × task), like the evaluate stage.

    Each item is one MLflow run (``stage=bench-eval``, run name ``bench-eval-<CONTROLLER>-<task>``,
    tags controller/task/bench) with the evaluate stage's curves and summary metrics, and writes
    ``<out>/<CONTROLLER>/<task>/{episodes.parquet,metrics.json}`` (the evaluate stage's layout).
    A fault fails the running item's run with the reason and stops the evaluation.
    """
    import dataclasses

    from robot.bench.serial import BenchFault
    from robot.config import camera_config
    from robot.control.config import ControlConfig, control_config
    from robot.experiments.config import EvaluateConfig, evaluate_config
    from robot.experiments.runner import VisionObserver
    from robot.io import write_json_atomic, write_parquet_atomic
    from robot.tracking import run_record, stage_run
    from robot.types import Event

    params = _params(args)
    robot = robot_config(params)
    ecfg = _section_or_default(evaluate_config, EvaluateConfig, params)
    ccfg = _section_or_default(control_config, ControlConfig, params)
    tc = ecfg.tracking
    if args.steps:
        tc = dataclasses.replace(tc, steps=args.steps, steady_window=min(tc.steady_window, args.steps))
    if args.targets:
        tc = dataclasses.replace(tc, targets_per_level=args.targets)
    if args.levels:
        tc = dataclasses.replace(tc, levels=[lv for lv in args.levels.split(",") if lv])
    if args.seeds:
        tc = dataclasses.replace(tc, seeds=[int(x) for x in args.seeds.split(",") if x])
    ecfg = dataclasses.replace(ecfg, tracking=tc)
    tasks = [t for t in args.tasks.split(",") if t]
    names = [c for c in args.controllers.split(",") if c]
    models_dir = Path(args.models) if args.models else repo_root() / "models"
    model_paths: dict[str, Path | None] = {}
    for c in names:
        if c not in ecfg.controllers:
            print(f"unknown controller {c!r}; params evaluate.controllers has {sorted(ecfg.controllers)}",
                  file=sys.stderr)
            return EXIT_FAIL
        mode = ecfg.controllers[c]
        path = None if mode in (None, "phy") else models_dir / str(mode) / "model.pt"  # PHY: no network
        if path is not None and not path.exists():
            print(f"{c}: no trained model at {path} (run `dvc repro` first, or pass --models)", file=sys.stderr)
            return EXIT_FAIL
        model_paths[c] = path
    bench = _open_moving_bench(args, params)
    if bench is None:
        return EXIT_FAIL
    source = bench.source
    out_dir = Path(args.out) if args.out else repo_root() / "reports" / "bench_eval" / source
    rc = EXIT_OK
    observer = None
    index: dict[str, Any] = {"source": source, "items": []}
    try:
        for label in names:
            for task in tasks:
                print(f"bench-eval {label} {task} on the {source} bench", flush=True)
                tags = {"controller": label, "task": task, "bench": source, "bench.port": bench.ctrl.link.port,
                        "bench.firmware": f"{bench.firmware.name} v{bench.firmware.version}"}
                inputs = [p for p in [model_paths[label]] if p is not None]
                with stage_run("bench-eval", EVAL_SECTIONS, inputs, run_name=f"bench-eval-{label}-{task}",
                               params=params, nested_tags=tags) as run:
                    import mlflow

                    events: list[Any] = []
                    t0 = time.perf_counter()
                    try:
                        if observer is None:
                            mapping = live_mapping(bench, params, timeout_s=bench.cfg.camera.abort_after_s)
                            observer = VisionObserver(mapping, camera_config(params), robot.n_segments)
                        frames, result, events = run_bench_task(bench, params, ecfg, ccfg, label,
                                                                model_paths[label], task, observer)
                    except BaseException as e:
                        events += bench.pop_events()
                        events.append(Event(bench.now_ns(), "fault", {"reason": f"{type(e).__name__}: {e}"}))
                        mlflow.log_dict([_event_dict(x) for x in events], "bench_events.json")
                        raise
                    events += bench.pop_events()
                    mlflow.log_dict([_event_dict(x) for x in events], "bench_events.json")
                    result["wall_s"] = time.perf_counter() - t0
                    result["link"] = bench.ctrl.link.stats.as_dict()
                    _log_item(run, task, frames, result.get("summary"), result["wall_s"])
                    result["mlflow"] = run_record(run)
                    item = out_dir / label / task
                    write_parquet_atomic(item / "episodes.parquet", frames)
                    write_json_atomic(item / "metrics.json", result)
                    index["items"].append({"controller": label, "task": task, "summary": result.get("summary"),
                                           **result["mlflow"]})
        write_json_atomic(out_dir / "bench_eval.json", index)
    except KeyboardInterrupt:
        bench.hold()
        print("interrupted: holding, returning home slowly (the MLflow run is marked FAILED)", file=sys.stderr)
        rc = EXIT_FAULT
    except (BenchFault, RuntimeError, ValueError) as e:
        print(f"fault: {e} (the MLflow run is marked FAILED with the reason)", file=sys.stderr)
        rc = EXIT_FAULT
    finally:
        _close_bench(bench)
    if bench.home_reached is False:
        print("NOT HOME: the robot could not return home and holds where it is", file=sys.stderr)
        rc = EXIT_FAULT
    if rc == EXIT_OK:
        print(f"wrote {out_dir / 'bench_eval.json'}")
    return rc


# --------------------------------------------------------------------------- registration


def register(sub: Any, name: str) -> None:
    """Add subcommand ``name`` (one of the bench commands) to the ``robot`` parser."""
    if name == "find-port":
        p = sub.add_parser(name, help="find the serial port of the servo controller")
        _common(p)
        p.set_defaults(func=cmd_find_port)
    elif name == "calibrate-servos":
        p = sub.add_parser(name, help="read the servos in the reference pose and write the calibration JSON")
        _common(p)
        p.set_defaults(func=cmd_calibrate)
    elif name == "check":
        p = sub.add_parser(name, help="ping the controller, check calibration, camera, markers and board")
        _common(p)
        p.add_argument("--camera", help="camera source (index, file, URL; default params bench.camera.source)")
        p.add_argument("--no-camera", action="store_true", help="check the servo link only")
        p.add_argument("--camera-wait-s", type=float, default=5.0)
        p.set_defaults(func=cmd_check)
    elif name == "record":
        p = sub.add_parser(name, help="record a raw session at the bench (babbling / boundary probing)")
        _common(p)
        p.add_argument("--camera", help="camera source (default params bench.camera.source)")
        p.add_argument("--policy", choices=["babble", "walk", "probe"], default="babble",
                       help="babble: collect.babbling as in params (walks + probes); walk / probe only")
        p.add_argument("--duration", type=_positive_float, default=60.0, help="seconds of recording (> 0)")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--out", help="folder for session folders (default data/bench_sessions)")
        p.set_defaults(func=cmd_record)
    elif name == "bench-eval":
        p = sub.add_parser(name, help="run the evaluation tasks on the bench (same code as the evaluate stage)")
        _common(p)
        p.add_argument("--camera", help="camera source (default params bench.camera.source)")
        p.add_argument("--tasks", default="tracking", help="comma list of tracking,gating,obstacle")
        p.add_argument("--controllers", default="PHY", help="comma list (PHY, PURE_NN, HYBRID)")
        p.add_argument("--targets", type=int, help="tracking targets per level, spread over the seeds (default: params)")
        p.add_argument("--steps", type=int, help="steps per episode (default: params)")
        p.add_argument("--levels", help="comma list (default: params evaluate.tracking.levels)")
        p.add_argument("--seeds", help="comma list of target seeds (default: params evaluate.tracking.seeds)")
        p.add_argument("--models", help="folder with the trained models (default: the evaluate stage's)")
        p.add_argument("--out", help="results folder (default reports/bench_eval)")
        p.set_defaults(func=cmd_bench_eval)
    else:
        raise ValueError(f"robot.bench.commands has no subcommand {name!r}")


def main(argv: list[str] | None = None) -> int:  # pragma: no cover - convenience
    from robot.cli import main as cli_main

    return cli_main(argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

__all__ = ["check_frame", "live_mapping", "register"]
