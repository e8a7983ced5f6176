"""The one bench factory: every bench under one name, the same for params and the command line.

| name | what it is | class | servo link |
|---|---|---|---|
| ``twin`` | the digital twin in-process (the pipeline's default, ``evaluate.bench: twin``) | :class:`~robot.bench.sim.SimBench` | no |
| ``emulator`` | the twin behind the servo firmware emulator on a pty, through pyserial | :class:`~robot.bench.serial.SerialBench` + :class:`~robot.bench.emulated.EmulatedRig` | yes |
| ``serial`` | the robot on its serial port, with the overhead OpenCV camera | :class:`~robot.bench.serial.SerialBench` | yes |

``evaluate.bench`` in params.yaml and ``--bench`` of the bench commands take these names, and
:func:`open_bench` opens them. ``sim`` used to mean two things: the twin in ``evaluate.bench``, the
emulator on the command line and in ``open_bench``. It is still read, each where it was, with a
one-line deprecation message on stderr (once per process), never silently
(:func:`robot.bench.names.bench_kind`).
A new bench is one module plus one :func:`register_bench` call (docs/bench.md).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from robot.bench import names
from robot.bench import preflight as pf  # the module: tests stand in for pf.preflight
from robot.bench.base import Bench
from robot.bench.emulated import EmulatedRig
from robot.bench.names import DEPRECATED_NAMES, bench_kind, servo_bench_kind
from robot.bench.serial import BenchConfig, SerialBench
from robot.bench.sim import SimBench
from robot.cameras.opencv import OpenCVCamera
from robot.clock import MonotonicClock
from robot.config import RobotConfig
from robot.motors.calibration import ServoCalibration
from robot.motors.ports import find_ports
from robot.motors.servo_controller import ServoController
from robot.motors.transport import LinkError, SerialLink

if TYPE_CHECKING:
    from robot.params import Params

__all__ = ["BENCHES", "DEPRECATED_NAMES", "BenchKind", "bench_kind", "open_bench", "open_checked", "register_bench",
           "servo_bench_kind"]


@dataclasses.dataclass(frozen=True)
class BenchKind:
    """One entry of the bench table: a name (:mod:`robot.bench.names`) and how it opens."""

    name: str
    what: str  # one line, for help texts and messages
    servo_link: bool  # speaks the servo protocol: calibrate-servos, check, record, bench-eval, hardware evaluate
    open: Callable[..., Bench]  # (p: Params, **options) -> an open bench


BENCHES: dict[str, BenchKind] = {}


def register_bench(kind: BenchKind) -> BenchKind:
    """Add a bench to the table and its name to the names (a name already taken is an error)."""
    if kind.name in BENCHES:
        raise ValueError(f"bench name {kind.name!r} is taken")
    if kind.name not in names.NAMES:
        names.add_name(names.BenchName(kind.name, kind.what, kind.servo_link))
    BENCHES[kind.name] = kind
    return kind


def open_bench(kind: str, p: Params, port: str | None = None, calibration: str | Path | None = None,
               with_camera: bool = True, camera_source: str | None = None, time_scale: float | None = None,
               *, seed: int = 0, where: str = "open_bench") -> Bench:
    """Open bench ``kind`` (``twin | emulator | serial``) from the typed params ``p``.

    ``port``, ``calibration``, ``camera_source`` and ``time_scale`` (emulator) override
    ``p.bench``; ``seed`` seeds the twin. A servo bench refuses before anything moves if the
    calibration is missing (:class:`~robot.motors.calibration.CalibrationError`); a calibration that
    ``robot check`` rejects lets it open but not move (:func:`open_checked` runs those checks).
    """
    name = bench_kind(kind, where)
    return BENCHES[name].open(p, port=port, calibration=calibration, with_camera=with_camera,
                              camera_source=camera_source, time_scale=time_scale, seed=seed)


def open_checked(kind: str, p: Params, report: Callable[[Any], None] | None = None,
                 camera_wait_s: float = 5.0, **options: Any) -> Bench:
    """Open a servo bench for a command that moves the robot, and run the ``robot check`` list first.

    :class:`~robot.bench.preflight.PreflightError` (the bench closed, nothing moved) if a required
    check fails; ``report`` sees every check. A stop signal during the checks closes the bench too.
    """
    bench = open_bench(servo_bench_kind(kind, options.pop("where", "open_bench")), p, **options)
    try:
        checks = pf.preflight(bench, p, camera_wait_s)
        for c in checks:
            if report is not None:
                report(c)
        bad = pf.failed(checks)
        if bad:
            raise pf.PreflightError("preflight failed, nothing moved: " + "; ".join(c.message for c in bad))
    except BaseException:
        bench.close(return_home=False)  # type: ignore[call-arg]  (nothing moved)
        raise
    return bench


# --------------------------------------------------------------------------- the three benches


def _open_twin(p: Params, *, seed: int = 0, **_: Any) -> Bench:
    return SimBench(p.robot, p.camera, p.sim, seed=seed, control_hz=p.bench.control_hz)


def _open_emulator(p: Params, **options: Any) -> Bench:
    cfg = p.bench
    cal = _calibration(p.robot, cfg, options["calibration"], emulated=True)  # none: no rig is even started
    rig = EmulatedRig(p, cfg.emulator, cfg.watchdog_ms, options["with_camera"], options["time_scale"])
    try:
        return _connect(p, cfg, cal, rig.port, rig, options)
    except BaseException:
        rig.stop()
        raise


def _open_serial(p: Params, **options: Any) -> Bench:
    cfg = p.bench
    cal = _calibration(p.robot, cfg, options["calibration"], emulated=False)
    port = options["port"] or cfg.port
    if port == "auto":
        found = find_ports(cfg.serial(), 2 * p.robot.n_segments)
        if not found:
            raise LinkError("no servo controller answered on any serial port (robot find-port)")
        port = found[0]
    return _connect(p, cfg, cal, port, None, options)


def _calibration(robot: RobotConfig, cfg: BenchConfig, path: str | Path | None, emulated: bool) -> ServoCalibration:
    """The servo calibration (``bench.calibration_file``, ``bench.emulator.calibration_file``): none, no motion."""
    return ServoCalibration.load(Path(path) if path else cfg.calibration_path(emulated), 2 * robot.n_segments)


def _connect(p: Params, cfg: BenchConfig, cal: ServoCalibration, port: str, rig: EmulatedRig | None,
             options: dict[str, Any]) -> Bench:
    """The servo link, the camera, then a :class:`~robot.bench.serial.SerialBench` (the link closed on failure)."""
    robot = p.robot
    clock = rig.clock if rig is not None else MonotonicClock()
    link = SerialLink(cfg.serial(port), clock=clock)
    link.open()
    try:
        camera = None
        if options["with_camera"]:
            if rig is not None:
                camera = rig.camera
            else:
                cam, c = p.camera, cfg.camera
                camera = OpenCVCamera(options["camera_source"] or c.source, cam.fps, clock, cam.width, cam.height,
                                      c.grayscale, c.reconnect_backoff_s, c.buffer_s, loop=c.loop_file)
        return SerialBench(robot, cfg, ServoController(link, 2 * robot.n_segments), cal, camera, clock, rig,
                           "sim" if rig is not None else "bench")
    except BaseException:
        link.close()
        raise


for _name, _open in (("twin", _open_twin), ("emulator", _open_emulator), ("serial", _open_serial)):
    register_bench(BenchKind(_name, names.NAMES[_name].what, names.NAMES[_name].servo_link, _open))
