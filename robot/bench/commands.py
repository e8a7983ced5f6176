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


def find_ports(cfg: Any, n_racks: int, candidates: list[str] | None = None) -> list[str]:
    """Serial ports whose device answers PING and GET_INFO with ``n_racks`` racks."""
    import dataclasses

    from serial.tools import list_ports

    from robot.motors.servo_controller import ServoController
    from robot.motors.transport import LinkError, SerialLink

    if candidates is None:
        candidates = [p.device for p in list_ports.comports()]
    found = []
    for dev in candidates:
        scfg = dataclasses.replace(cfg.serial(dev), retries=1, reconnect_timeout_s=0.0, timeout_s=0.1)
        link = SerialLink(scfg)
        try:
            link.open()
            ctrl = ServoController(link, n_racks)
            ctrl.ping()
            info = ctrl.info()
            print(f"  {dev}: {info.name} v{info.version}, {info.n_racks} racks", flush=True)
            if info.n_racks == n_racks:
                found.append(dev)
        except (LinkError, OSError, ValueError) as e:
            print(f"  {dev}: no controller ({type(e).__name__}: {e})", flush=True)
        except Exception as e:  # noqa: BLE001  (pyserial raises many kinds on odd ports)
            print(f"  {dev}: not usable ({type(e).__name__}: {e})", flush=True)
        finally:
            link.close()
    return found


def cmd_find_port(args: argparse.Namespace) -> int:
    from robot.bench.serial import SimRig, bench_config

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
    from robot.bench.serial import SimRig, bench_config
    from robot.motors.calibration import calibrate_at_reference
    from robot.motors.servo_controller import ServoController
    from robot.motors.transport import SerialLink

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
        link.open()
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
    from robot.config import camera_config
    from robot.vision.markers import detect_blobs, detect_tags

    cam = camera_config(params)
    out: list[tuple[bool, str]] = []
    if image.shape[1] != cam.width or image.shape[0] != cam.height:
        out.append((False, f"frame is {image.shape[1]}x{image.shape[0]}, params say {cam.width}x{cam.height}"))
    board = detect_tags(image, cam.board_family)
    missing = sorted(set(cam.board) - set(board))
    out.append((not missing, f"board tags ({cam.board_family}) seen {sorted(set(cam.board) & set(board))}"
                + (f", missing {missing}" if missing else "")))
    if cam.marker == "apriltag":
        nodes = detect_tags(image, cam.tag_family)
        missing = [i for i in cam.node_tag_ids if i not in nodes]
        out.append((not missing, f"node tags ({cam.tag_family}) seen {len(cam.node_tag_ids) - len(missing)}/"
                    f"{len(cam.node_tag_ids)}" + (f", missing ids {missing}" if missing else "")))
    else:
        blobs = detect_blobs(image)
        n = len(cam.node_tag_ids)
        out.append((len(blobs) >= n, f"colour blobs seen {len(blobs)}, nodes {n}"))
    return out


def cmd_check(args: argparse.Namespace) -> int:
    from robot.bench.serial import open_bench
    from robot.motors.calibration import CalibrationError
    from robot.motors.transport import LinkError

    params = _params(args)
    robot = robot_config(params)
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


def record_session(bench: Any, writer: Any, q_sched: np.ndarray, beyond: np.ndarray | None = None,
                   write_truth: bool = False) -> dict[str, Any]:
    """Play a command schedule on the bench into an open SessionWriter; returns counts.

    Every command as sent (after the bench's clamp), every servo reading, every camera frame
    (gaps become dropped rows), every bench event. KeyboardInterrupt and bench faults
    propagate (the caller records them and closes the bench).
    """
    from robot.bench.base import Event

    last_idx = -1
    n = q_sched.shape[0]
    k = -1
    try:
        for k in range(n):
            bench.send_command(q_sched[k], beyond_bounds=bool(beyond[k]) if beyond is not None else False)
            t = bench.now_ns()
            writer.write_command(t, k, bench.last_command)
            meas = bench.measured_positions()
            if meas is not None:
                writer.write_feedback(t, meas)
            if write_truth:
                writer.write_truth(t, k, bench.truth())
            for f in bench.frames_since(last_idx):
                writer.write_frame(f)
                last_idx = f.frame_index
            for e in bench.pop_events():
                writer.write_event(e)
            bench.wait_next_step()
    finally:
        for e in bench.pop_events():
            writer.write_event(e)
        writer.write_event(Event(bench.now_ns(), "note", {"what": "steps_done", "steps": k + 1, "of": n}))
    return {"steps": k + 1}


def cmd_record(args: argparse.Namespace) -> int:
    from robot.bench.base import Event
    from robot.bench.serial import BenchFault, bench_config, open_bench
    from robot.config import camera_config, load_section
    from robot.data.babbling import BabblingConfig, generate_schedule
    from robot.kinematics import RackBounds
    from robot.motors.calibration import CalibrationError
    from robot.session import SessionConfig, SessionWriter, session_meta

    params = _params(args)
    robot = robot_config(params)
    cfg = bench_config(params)
    bab = load_section(BabblingConfig, "collect.babbling", params)
    if args.policy == "walk":
        import dataclasses

        bab = dataclasses.replace(bab, probe=dataclasses.replace(bab.probe, fraction=0.0))
    elif args.policy == "probe":
        import dataclasses

        bab = dataclasses.replace(bab, probe=dataclasses.replace(bab.probe, fraction=1.0))
    try:
        scfg = load_section(SessionConfig, "session", params)
    except ParamsError:
        scfg = SessionConfig()
    bounds = RackBounds.from_config(robot)
    steps = int(round(args.duration * cfg.control_hz))
    rng = np.random.default_rng(args.seed)
    home = cfg.per_rack(cfg.home_mm, 2 * robot.n_segments, "home_mm")
    sched = generate_schedule(bab, bounds, robot.rate_limit_mm, steps, home, rng)
    try:
        bench = open_bench(args.bench, params, args.port, args.calibration, camera_source=args.camera,
                           time_scale=args.time_scale)
    except CalibrationError as e:
        print(f"refusing to move: {e}", file=sys.stderr)
        return EXIT_FAIL
    meta_extra = bench.session_metadata()
    source = meta_extra["source"]
    policy = {"name": f"babbling/{args.policy}", "seed": args.seed, "params": _asdict(bab), **sched.summary()}
    meta = session_meta(robot, camera_config(params), source, cfg.control_hz, policy,
                        sim=meta_extra.get("sim"))
    meta["bench"] = meta_extra["bench"]
    out_root = Path(args.out) if args.out else repo_root() / "data" / "bench_sessions"
    folder = out_root / meta["id"]
    rc = EXIT_OK
    writer = SessionWriter(folder, meta, scfg)
    print(f"recording {steps} steps ({args.duration:g} s, policy {args.policy}) into {folder}", flush=True)
    try:
        ok = bench.move_to(sched.q[0])
        writer.write_event(Event(bench.now_ns(), "start", {"policy": policy["name"], "at_start_pose": ok}))
        record_session(bench, writer, sched.q, sched.beyond_bounds, write_truth=source == "sim")
    except KeyboardInterrupt:
        bench.hold()
        writer.write_event(Event(bench.now_ns(), "estop", {"reason": "Ctrl-C: hold, slow return home"}))
        print("interrupted: holding, returning home slowly", file=sys.stderr)
    except BenchFault as e:
        writer.write_event(Event(bench.now_ns(), "fault", {"reason": str(e)}))
        print(f"fault: {e}", file=sys.stderr)
        rc = EXIT_FAULT
    finally:
        try:
            bench.close()
        except KeyboardInterrupt:
            print("second Ctrl-C: stopping at once (the firmware watchdog holds the servos)", file=sys.stderr)
        for e in bench.pop_events():
            writer.write_event(e)
        writer.write_event(Event(bench.now_ns(), "stop", {"exit": rc}))
        if rc == EXIT_OK:
            writer.close()
        else:
            writer.abort()
    print(f"session {folder} ({'complete' if rc == EXIT_OK else 'incomplete: ' + str(rc)})")
    return rc


def _asdict(obj: Any) -> Any:
    import dataclasses

    return dataclasses.asdict(obj) if dataclasses.is_dataclass(obj) else obj


# --------------------------------------------------------------------------- bench-eval


def cmd_bench_eval(args: argparse.Namespace) -> int:
    from robot.bench.evaluate import bench_evaluate

    return bench_evaluate(args, _params(args))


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
        p.add_argument("--duration", type=float, default=60.0, help="seconds of recording")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--out", help="folder for session folders (default data/bench_sessions)")
        p.set_defaults(func=cmd_record)
    elif name == "bench-eval":
        p = sub.add_parser(name, help="run the evaluation tasks on the bench (same code as the evaluate stage)")
        _common(p)
        p.add_argument("--camera", help="camera source (default params bench.camera.source)")
        p.add_argument("--tasks", default="tracking", help="comma list of tracking,gating,obstacle")
        p.add_argument("--controllers", default="PHY", help="comma list (PHY, PURE_NN, HYBRID)")
        p.add_argument("--targets", type=int, help="tracking targets per level (default: params)")
        p.add_argument("--steps", type=int, help="steps per episode (default: params)")
        p.add_argument("--levels", default="easy,medium,extreme")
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

__all__ = ["find_ports", "record_session", "register", "check_frame", "json"]
