"""Bench subcommands: ``robot find-port``, ``calibrate-servos``, ``check``, ``record``, ``bench-eval``.

Each takes ``--bench serial`` (default: the robot on a serial port) or ``--bench emulator`` (the
twin behind the firmware emulator on a pseudo-terminal, through the same pyserial code): the names
of :mod:`robot.bench.factory`, the same as ``evaluate.bench``; the old ``--bench sim`` is read as
``emulator`` with a deprecation line. Every command that moves the robot runs the ``robot check``
list first (:func:`robot.bench.factory.open_checked`) and goes through
:class:`robot.bench.serial.SerialBench` (shared clamp, calibration required, hold on camera loss,
slow return home on exit/Ctrl-C). ``bench-eval`` is a front end over
:mod:`robot.experiments.evaluation` (the evaluate stage's code). See docs/bench.md.

Exit codes: 0 done; 1 a check failed or the bench refused (nothing moved); 2 a bad params file or
command line, a bench fault, or the robot not home; 128 + signum for a stop signal (SIGINT 130).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from robot.bench import factory  # the module (factory.open_bench ...): tests stand in for its functions
from robot.bench.base import BenchFault
from robot.bench.emulated import EmulatedRig
from robot.bench.preflight import PreflightError, preflight
from robot.bench.serial import BenchConfig
from robot.bench.signals import OperatorStop, stops_on_signals
from robot.cli.exits import EXIT_FAIL, EXIT_FAULT, EXIT_OK, EXIT_USAGE, stop_code
from robot.cli.hints import with_flags
from robot.cli.progress import StepBar
from robot.config import ParamsError, did_you_mean, repo_root
from robot.data.babbling import generate_schedule
from robot.data.recording import record_on_bench
from robot.experiments import bench_summary as eval_summary  # modules: tests stand in for run_item,
from robot.experiments import evaluation  # open_hardware and summarise_bench_eval
from robot.experiments.registry import controller_specs, spec_by_name
from robot.experiments.targets import LEVELS
from robot.io import to_jsonable, write_json_atomic
from robot.kinematics import RackBounds
from robot.motors.calibration import CalibrationError, ServoCalibration, calibrate_at_reference
from robot.motors.ports import find_ports
from robot.motors.servo_controller import ServoController
from robot.motors.transport import LinkError, SerialLink
from robot.params import Params, load_checked
from robot.session import session_meta
from robot.tracking import ensure_store


class _Help(argparse.HelpFormatter):
    """Help that shows every default: argparse's own where an option has one, else the help says it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        d = action.default
        if "default" not in text and action.option_strings and not (d is None or d is False or d == argparse.SUPPRESS):
            text += " (default: %(default)s)"
        return text


def _bench_arg(text: str) -> str:
    """argparse type of ``--bench``: a servo bench of :mod:`robot.bench.factory` (old names read with a
    deprecation line; ``twin`` has no servo link: a usage error saying so)."""
    try:
        return factory.servo_bench_kind(text, "--bench")
    except ParamsError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--bench", type=_bench_arg, default="serial", metavar="{serial,emulator}",
                   help="serial: the robot (default); emulator: the twin behind the firmware emulator on a pty "
                   "(the old name 'sim' still works, with a deprecation line)")
    p.add_argument("--port", help="serial port (default: params bench.port; 'auto' probes)")
    p.add_argument("--calibration", help="servo calibration JSON (default: params bench.calibration_file; "
                   "with --bench emulator bench.emulator.calibration_file)")
    p.add_argument("--params", help="params.yaml to read (default: the project's)")
    p.add_argument("--time-scale", type=float,
                   help="--bench emulator: simulated seconds per wall second (default: params "
                   "bench.emulator.time_scale)")


def _params(args: argparse.Namespace) -> Params:
    """The whole params tree, validated and typed (a bad knob: :class:`ParamsError` naming its dotted key)."""
    p = load_checked(args.params) if getattr(args, "params", None) else load_checked()
    ts = getattr(args, "time_scale", None)
    if ts is not None and not (np.isfinite(ts) and ts > 0):
        raise ParamsError(f"--time-scale: simulated s per wall s, must be > 0, got {ts!r}")
    if ts is not None and args.bench != "emulator":
        raise ParamsError(f"--time-scale: only for --bench emulator (the {args.bench} bench runs in real time)")
    return p


def _params_error(e: ParamsError) -> int:
    print(f"params error: {e}", file=sys.stderr)
    return EXIT_USAGE


def _rig(args: argparse.Namespace, p: Params, cfg: BenchConfig) -> EmulatedRig | None:
    """The emulated rig (no camera) for ``--bench emulator``, else None (the robot)."""
    if args.bench != "emulator":
        return None
    return EmulatedRig(p, cfg.emulator, cfg.watchdog_ms, with_camera=False, time_scale=args.time_scale)


def _say(ok: bool, what: str) -> None:
    print(f"  [{'ok' if ok else 'FAIL'}] {what}", flush=True)


# --------------------------------------------------------------------------- find-port


def _servo_params(args: argparse.Namespace) -> tuple[Params, BenchConfig, int]:
    """(params, the serial bench's config, rack count) for the commands that talk to the servo controller."""
    p = _params(args)
    return p, p.bench, 2 * p.robot.n_segments


def cmd_find_port(args: argparse.Namespace) -> int:
    try:
        p, cfg, n_racks = _servo_params(args)
    except ParamsError as e:
        return _params_error(e)
    rig = _rig(args, p, cfg)
    try:
        cands = [rig.port] if rig else None
        print("probing serial ports for the servo controller:" if rig is None else f"emulator on {rig.port}:")
        found = find_ports(cfg.serial(), n_racks, cands)
    finally:
        if rig:
            rig.stop()
    if not found:
        print("no servo controller found: check the USB cable and power, and that your user may open the "
              "port (group dialout)")
        return EXIT_FAIL
    if rig:
        print(f"found: {found[0]} (the emulator's pty: it exists only while this command runs; every "
              "command with --bench emulator starts its own emulator, so no --port is needed)")
    else:
        print(f"found: {found[0]}\nset it in params.yaml (bench.port) or pass --port {found[0]}")
    return EXIT_OK


# --------------------------------------------------------------------------- calibrate-servos


def cmd_calibrate(args: argparse.Namespace) -> int:
    try:
        p, cfg, n_racks = _servo_params(args)
    except ParamsError as e:
        return _params_error(e)
    path = Path(args.calibration) if args.calibration else cfg.calibration_path(args.bench == "emulator")
    rig = _rig(args, p, cfg)
    try:
        cal = _read_calibration(args, cfg, rig, n_racks)
    finally:
        if rig:
            rig.stop()
    if cal is None:
        return EXIT_FAIL
    cal.save(path)
    print(f"wrote {path}: offsets {np.round(cal.offset_counts).astype(int).tolist()} counts, "
          f"{cal.counts_per_mm[0]:g} counts/mm")
    return EXIT_OK


def _read_calibration(args: argparse.Namespace, cfg: BenchConfig, rig: EmulatedRig | None,
                      n_racks: int) -> ServoCalibration | None:
    """Read the servos in the reference pose (nothing moves); None (said why) when no controller answers."""
    port = rig.port if rig else (args.port or cfg.port)
    if port == "auto":
        found = find_ports(cfg.serial(), n_racks)
        if not found:
            print("no servo controller found (robot find-port)")
            return None
        port = found[0]
    link = SerialLink(cfg.serial(port), clock=rig.clock if rig else None)
    try:
        link.open()
        ctrl = ServoController(link, n_racks)
        print(f"calibrating {n_racks} racks on {port}: the robot must be in its reference pose, every "
              f"rack at {cfg.reference_mm} mm (servos are read, nothing moves)")
        return calibrate_at_reference(ctrl, cfg.per_rack(cfg.counts_per_mm, n_racks, "counts_per_mm").tolist(),
                                      cfg.reference_mm, port)
    except LinkError as e:
        print(f"servo controller: {e}", file=sys.stderr)
        return None
    finally:
        link.close()


# --------------------------------------------------------------------------- check


def cmd_check(args: argparse.Namespace) -> int:
    try:
        p = _params(args)
        robot = p.robot
    except ParamsError as e:
        return _params_error(e)
    print(f"checking the {'emulated ' if args.bench == 'emulator' else ''}bench ({robot.n_segments} segments, "
          f"{2 * robot.n_segments} racks):")
    try:
        bench = factory.open_bench(args.bench, p, args.port, args.calibration, with_camera=not args.no_camera,
                           camera_source=args.camera, time_scale=args.time_scale)
    except CalibrationError as e:
        _say(False, with_flags(f"servo calibration: {e}", args))
        return EXIT_FAIL
    except (LinkError, OSError) as e:
        _say(False, f"servo controller: {e}")
        return EXIT_FAIL
    try:
        checks = preflight(bench, p, args.camera_wait_s)
    finally:
        bench.close(return_home=False)
    for c in checks:
        _say(c.ok, with_flags(c.message, args))
    problems = sum(1 for c in checks if c.required and not c.ok)
    print("all checks passed" if not problems else f"{problems} problem(s)")
    return EXIT_OK if not problems else EXIT_FAIL


# --------------------------------------------------------------------------- record


def _positive_float(text: str) -> float:
    """argparse type: a number > 0 (``--duration 0`` is a usage error, not an empty session)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not v > 0 or not np.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text}")
    return v


def _open_moving_bench(args: argparse.Namespace, p: Params) -> Any:
    """Open the bench for a command that moves the robot after the ``robot check`` list passed, or say
    why not (None, nothing moved): no or a rejected servo calibration, a controller that does not
    answer (by port), a camera that shows no board or markers."""
    print("checks before anything moves (robot check):", flush=True)
    try:
        return factory.open_checked(args.bench, p, report=lambda c: _say(c.ok, c.message), port=args.port,
                            calibration=args.calibration, camera_source=args.camera, time_scale=args.time_scale)
    except CalibrationError as e:
        print(with_flags(f"refusing to move: {e}", args), file=sys.stderr)
    except PreflightError as e:
        print(with_flags(f"refusing to move: {e}", args), file=sys.stderr)
    except (LinkError, OSError) as e:
        print(f"servo controller: {e}", file=sys.stderr)
    return None


@stops_on_signals  # a stop during the checks, before anything moved: the bench is closed, exit 128 + signum
def cmd_record(args: argparse.Namespace) -> int:
    """``robot record``: a babbling schedule on the bench through the one recording loop
    (:func:`robot.data.recording.record_on_bench`): complete only after a clean stop."""
    try:
        plan = _record_plan(args)
    except ParamsError as e:
        return _params_error(e)
    try:
        bench = _open_moving_bench(args, plan["params"])
    except KeyboardInterrupt as e:
        print(f"interrupted ({e.name if isinstance(e, OperatorStop) else 'SIGINT'}) before anything moved",
              file=sys.stderr)
        return stop_code(e)
    if bench is None:
        return EXIT_FAIL
    return _record(args, plan, bench)


def _record_plan(args: argparse.Namespace) -> dict[str, Any]:
    """Everything ``robot record`` needs before it opens the bench: params, the schedule, the folder
    (``collect.bench_dir``, the DVC-tracked folder ``collect.source: bench`` reads, unless ``--out``)."""
    p = _params(args)
    robot, cfg, bab = p.robot, p.bench, p.collect.babbling
    plan = {"params": p, "robot": robot, "cfg": cfg, "scfg": p.session, "cam": p.camera,
            "out_root": Path(args.out) if args.out else repo_root() / p.collect.bench_dir}
    fraction = {"walk": 0.0, "probe": 1.0}.get(args.policy)
    if fraction is not None:
        bab = dataclasses.replace(bab, probe=dataclasses.replace(bab.probe, fraction=fraction))
    steps = int(round(args.duration * cfg.control_hz))
    if steps < 1:
        raise ParamsError(f"--duration {args.duration:g} s is less than one control step at {cfg.control_hz:g} Hz "
                          "(bench.control_hz)")
    home = cfg.per_rack(cfg.home_mm, 2 * robot.n_segments, "home_mm")
    plan.update(bab=bab, steps=steps, sched=generate_schedule(bab, RackBounds.from_config(robot), robot.rate_limit_mm,
                                                              steps, home, np.random.default_rng(args.seed)))
    return plan


def _record(args: argparse.Namespace, plan: dict[str, Any], bench: Any) -> int:
    """Play the schedule on the checked bench into a new session folder; print how it ended."""
    sched, steps = plan["sched"], plan["steps"]
    meta_extra = bench.session_metadata()
    source = meta_extra["source"]
    policy = {"name": f"babbling/{args.policy}", "seed": args.seed, "params": to_jsonable(plan["bab"]),
              **sched.summary()}
    meta = session_meta(plan["robot"], plan["cam"], source, plan["cfg"].control_hz, policy, sim=meta_extra.get("sim"))
    meta["bench"] = meta_extra["bench"]
    folder = plan["out_root"] / meta["id"]
    print(f"recording {steps} steps ({args.duration:g} s, policy {args.policy}) into {folder}", flush=True)
    with StepBar(steps, "recording", enabled=not args.no_progress) as bar:
        res = record_on_bench(bar.counting(bench), folder, meta, plan["scfg"], sched.q, sched.beyond_bounds,
                              truth=source == "sim", policy_name=policy["name"], exit_fault=EXIT_FAULT)
    if res.ended != "done":
        print(f"{'interrupted' if res.ended == 'signal' else res.ended}: {res.reason}", file=sys.stderr)
    if res.home_reached is False:
        print("NOT HOME: the robot could not return home and holds where it is (see the fault events in "
              f"{folder / 'events.jsonl'}); move it by hand before the next run", file=sys.stderr)
    print(f"session {folder} ({'complete' if res.complete else 'incomplete: ' + res.ended}, "
          f"{res.steps}/{res.of} steps, exit {res.exit_code})")
    print(bench_summary(bench.summary()))
    if res.complete:  # the counts are written when a session completes
        print(camera_summary(folder))
    return res.exit_code


def bench_summary(summary: dict[str, int]) -> str:
    """One line: what the bench had to absorb (also in the session's end event and ``session.json`` summary)."""
    return (f"bench: {summary['watchdog_holds']} watchdog hold(s), {summary['overruns']} control-loop overrun "
            f"step(s), {summary['camera_holds']} camera hold(s), {summary['controller_resets']} controller reset(s)")


def camera_summary(folder: Path) -> str:
    """The camera's share of a complete session: frames kept, dropped, camera gaps; with a hint when
    frames were dropped faster than real time (a machine that cannot render the emulated camera at
    ``--time-scale`` drops them and curation keeps little: docs/bench.md). The time scale is the
    session's own ``sim.time_scale``; a session without ``sim`` is the robot, in real time."""
    meta = json.loads((folder / "session.json").read_text())
    counts = meta["counts"]
    time_scale = float(meta["sim"]["time_scale"]) if "sim" in meta else 1.0
    events = [json.loads(x) for x in (folder / "events.jsonl").read_text().splitlines() if x.strip()]
    gaps = sum(1 for e in events if e["kind"] == "gap" and e["details"].get("what") == "camera")
    line = f"camera: {counts['frames']} frames, {counts['dropped']} dropped, {gaps} gap(s)"
    if counts["dropped"] and time_scale > 1:
        line += (f"; frames were dropped at --time-scale {time_scale:g}: this machine may not keep up "
                 "faster than real time (record at --time-scale 1)")
    return line



# --------------------------------------------------------------------------- bench-eval


def _comma(text: str) -> list[str]:
    return [x.strip() for x in text.split(",") if x.strip()]


def bench_eval_params(args: argparse.Namespace, p: Params) -> Params:
    """``p`` with the command line applied (:meth:`robot.params.Params.with_overrides`, validated again): what runs
    is what the MLflow runs log."""
    over: dict[str, Any] = {}
    if args.steps is not None:
        over.update({"evaluate.tracking.steps": args.steps,
                     "evaluate.tracking.steady_window": min(int(p.evaluate.tracking.steady_window), args.steps),
                     "evaluate.gating.steps": args.steps, "evaluate.obstacle.steps": args.steps})
    if args.targets is not None:
        over["evaluate.tracking.targets_per_level"] = args.targets
    if args.levels:
        over["evaluate.tracking.levels"] = _comma(args.levels)
    if args.seeds:
        over["evaluate.tracking.seeds"] = [int(x) for x in _comma(args.seeds)]
    over["evaluate.bench"] = args.bench
    if args.port:
        over["bench.port"] = args.port
    if args.calibration:
        over["bench.emulator.calibration_file" if args.bench == "emulator" else "bench.calibration_file"] = \
            args.calibration
    if args.time_scale is not None:
        over["bench.emulator.time_scale"] = args.time_scale
    if args.camera:
        over["bench.camera.source"] = args.camera
    return p.with_overrides(over)


def _bench_eval_plan(args: argparse.Namespace, usage: Any) -> tuple[Params, list, list[str], dict]:
    """Parse and check everything that does not need the bench; a bad name is a usage error (exit 2)."""
    tasks = _comma(args.tasks)
    known = evaluation.TASKS
    bad = [t for t in tasks if t not in known]
    if bad or not tasks:
        usage(f"--tasks: unknown task {bad[0] if bad else '(none)'!r} (choose from {', '.join(known)})"
              + (did_you_mean(bad[0], known) if bad else ""))
    bad = [lv for lv in _comma(args.levels or "") if lv not in LEVELS]
    if bad:
        usage(f"--levels: unknown level {bad[0]!r} (choose from {', '.join(LEVELS)}){did_you_mean(bad[0], LEVELS)}")
    try:
        p = bench_eval_params(args, _params(args))  # validated again: a bad value names its key
        specs = controller_specs(p)
        chosen = [spec_by_name(specs, c) for c in _comma(args.controllers)]
    except KeyError as e:
        bad = [c for c in _comma(args.controllers) if c.lower() not in {k.lower() for k in specs}]
        usage(f"--controllers: {e.args[0]}" + (did_you_mean(bad[0], specs) if bad else ""))
    except (ParamsError, ValueError) as e:
        usage(str(e))
    if not chosen:
        usage("--controllers: name at least one controller")
    models = Path(args.models) if args.models else None
    paths = {s.label: s.model_path(models) for s in chosen}
    return p, chosen, tasks, paths


def _checked_hardware(p: Params, args: argparse.Namespace) -> Any:
    """``evaluate.bench`` opened after the ``robot check`` list passed, or the exit code saying why not
    (nothing moved): 1 a check or the calibration failed, 2 bad params, 128 + signum a stop signal."""
    try:
        return evaluation.open_hardware(p, report=lambda c: _say(c.ok, with_flags(c.message, args)))
    except CalibrationError as e:
        print(with_flags(f"refusing to move: {e}", args), file=sys.stderr)
    except (LinkError, OSError, PreflightError) as e:
        print(f"{e}", file=sys.stderr)
    except ParamsError as e:
        return _params_error(e)
    except KeyboardInterrupt as e:  # during the checks: the bench is closed, nothing moved
        print(f"interrupted ({e.name if isinstance(e, OperatorStop) else 'SIGINT'}) before anything moved",
              file=sys.stderr)
        return stop_code(e)
    return EXIT_FAIL


BENCH_EVAL_HELP = ("The evaluate stage's items (controller x task) on the bench, one at a time, through the same "
                   "code as `dvc exp run -S evaluate.bench=serial` (robot/experiments/evaluation.py). Each item is "
                   "one MLflow run (tag stage=bench-eval) with the settings that ran, and writes "
                   "<out>/<LABEL>/<task>/{episodes.parquet,metrics.json}.")


@stops_on_signals  # SIGTERM / SIGHUP like Ctrl-C: hold, slow return home
def cmd_bench_eval(args: argparse.Namespace) -> int:
    """The evaluate stage's items on the bench, one at a time: :func:`robot.experiments.evaluation.run_item`.

    Each item is one MLflow run (``stage=bench-eval``, run name ``bench-eval-<LABEL>-<task>``, tags
    controller/task/bench, params as they ran) and writes ``<out>/<LABEL>/<task>/`` in the stage's
    layout. A fault fails the running item's run with the reason and stops the evaluation.
    """
    p, specs, tasks, paths = _bench_eval_plan(args, args.usage_error)
    for label, path in paths.items():
        if path is not None and not path.exists():
            print(f"{label}: no trained model at {path} (run `dvc repro` first, or pass --models)", file=sys.stderr)
            return EXIT_FAIL
    cfg = p.evaluate
    print(f"bench-eval on the {cfg.bench} bench: {', '.join(s.label for s in specs)} × {', '.join(tasks)}; "
          "preflight:", flush=True)
    hw = _checked_hardware(p, args)
    if isinstance(hw, int):
        return hw
    if not args.no_mlflow:
        ensure_store()  # before any progress bar: a fresh store's INFO lines would land inside one
    out_dir = Path(args.out) if args.out else repo_root() / "reports" / "bench_eval" / cfg.bench
    index: dict[str, Any] = {"bench": cfg.bench, "items": []}
    rc = EXIT_OK
    try:
        for spec in specs:
            for task in tasks:
                with StepBar(evaluation.episodes_of(cfg, task) * evaluation.task_steps(cfg, task),
                             f"{spec.label} {task}", enabled=not args.no_progress) as bar:
                    res = evaluation.run_item(spec, task, p, out_dir / spec.label / task, mlflow_on=not args.no_mlflow,
                                   stage="bench-eval", hardware=hw, model_path=paths[spec.label],
                                   progress=bar.episode_step)
                index["items"].append({"controller": spec.label, "task": task, "summary": res.get("summary"),
                                       **({"skipped": res["skipped"]} if res.get("skipped") else {}),
                                       **res.get("mlflow", {})})
        write_json_atomic(out_dir / "bench_eval.json", index)
    except KeyboardInterrupt as e:
        hw.bench.hold()
        print("interrupted: holding, returning home slowly (the MLflow run is marked FAILED)", file=sys.stderr)
        rc = stop_code(e)
    except (BenchFault, RuntimeError, ValueError) as e:
        print(f"fault: {e} (the MLflow run is marked FAILED with the reason)", file=sys.stderr)
        rc = EXIT_FAULT
    finally:
        hw.close()
    if hw.bench.home_reached is False:
        print("NOT HOME: the robot could not return home and holds where it is", file=sys.stderr)
        rc = EXIT_FAULT
    if rc == EXIT_OK:
        print(f"wrote {out_dir / 'bench_eval.json'}\n{eval_summary.summarise_bench_eval(out_dir, index['items'])}")
    return rc


# --------------------------------------------------------------------------- registration


def register(sub: Any, name: str) -> None:
    """Add subcommand ``name`` (one of the bench commands) to the ``robot`` parser."""
    if name == "find-port":
        p = sub.add_parser(name, help="find the serial port of the servo controller", formatter_class=_Help)
        _common(p)
        p.set_defaults(func=cmd_find_port)
    elif name == "calibrate-servos":
        p = sub.add_parser(name, help="read the servos in the reference pose and write the calibration JSON", formatter_class=_Help)
        _common(p)
        p.set_defaults(func=cmd_calibrate)
    elif name == "check":
        p = sub.add_parser(name, help="ping the controller, check calibration, camera, markers and board", formatter_class=_Help)
        _common(p)
        p.add_argument("--camera", help="camera source (index, file, URL; default params bench.camera.source)")
        p.add_argument("--no-camera", action="store_true", help="check the servo link only")
        p.add_argument("--camera-wait-s", type=float, default=5.0, help="wait this long for a camera frame")
        p.set_defaults(func=cmd_check)
    elif name == "record":
        p = sub.add_parser(name, help="record a raw session at the bench (babbling / boundary probing)", formatter_class=_Help)
        _common(p)
        p.add_argument("--camera", help="camera source (default params bench.camera.source)")
        p.add_argument("--policy", choices=["babble", "walk", "probe"], default="babble",
                       help="babble: collect.babbling as in params (walks + probes); walk / probe only")
        p.add_argument("--duration", type=_positive_float, default=60.0, help="seconds of recording (> 0)")
        p.add_argument("--seed", type=int, default=0, help="seed of the babbling schedule")
        p.add_argument("--out", help="folder for session folders (default: params collect.bench_dir)")
        p.add_argument("--no-progress", action="store_true", help="no progress bar")
        p.set_defaults(func=cmd_record)
    elif name == "bench-eval":
        p = sub.add_parser(name, help="run the evaluation items on the bench (the evaluate stage's code)",
                           description=BENCH_EVAL_HELP, formatter_class=_Help)
        _common(p)
        p.add_argument("--camera", help="camera source (default: params bench.camera.source)")
        p.add_argument("--tasks", default="tracking", help="comma list of tracking, gating, obstacle")
        p.add_argument("--controllers", default="PHY",
                       help="comma list of evaluate.controllers labels, case-insensitive (e.g. PHY,PURE_NN,HYBRID)")
        p.add_argument("--targets", type=int,
                       help="tracking targets per level, spread over the seeds (default: params evaluate.tracking)")
        p.add_argument("--steps", type=int, help="control steps per episode of EVERY task (tracking, gating, "
                       "obstacle; default: params evaluate.<task>.steps). Gating waypoints and obstacle timings "
                       "are in steps and are not rescaled")
        p.add_argument("--levels", help="comma list (default: params evaluate.tracking.levels)")
        p.add_argument("--seeds", help="comma list of target seeds (default: params evaluate.tracking.seeds)")
        p.add_argument("--models", help="folder with <mode>/model.pt (default: the work tree's models/)")
        p.add_argument("--out", help="results folder (default: reports/bench_eval/<emulator|serial>)")
        p.add_argument("--no-progress", action="store_true", help="no progress bar")
        p.add_argument("--no-mlflow", action="store_true", help="do not log MLflow runs")
        p.set_defaults(func=cmd_bench_eval, usage_error=p.error)
    else:
        raise ValueError(f"robot.cli.bench has no subcommand {name!r}")
