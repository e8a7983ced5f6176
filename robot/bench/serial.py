"""The real bench: rack servos over pyserial and an overhead OpenCV camera, behind :class:`Bench`.

:class:`SerialBench` is what ``robot record`` / ``robot bench-eval`` drive at the lab, and —
with ``--bench sim`` — against the firmware emulator on a pty, through the same pyserial
code path (:func:`open_bench`). Safety, in this order, on every command:

1. the shared clamp :func:`robot.kinematics.project_command` (bounds + rate limit from the
   previous command actually sent); boundary probes (``beyond_bounds=True``, recording only)
   are instead boxed to the absolute rack range and the rate limit;
2. no servo calibration, no motion (:class:`~robot.motors.calibration.CalibrationError`);
3. camera lost (no frame for ``camera.lost_after_s``) → hold (the last command is repeated,
   which also keeps the firmware watchdog fed), a ``fault`` event; lost for
   ``camera.abort_after_s`` → :class:`BenchFault`;
4. e-stop (the controller's button or :meth:`SerialBench.estop`) → :class:`EStop` after an
   ``estop`` event; the link failing for good → :class:`BenchFault`. The firmware watchdog
   holds the servos whenever commands stop;
5. :meth:`SerialBench.close` returns slowly (``return_speed_mm_s``) to the home pose, also
   after an e-stop (the latch is cleared first), Ctrl-C, SIGTERM or SIGHUP. From past a coupling
   bound (a boundary probe) it first retraces the commands sent since the last feasible one back
   into the feasible set, then goes home; if it cannot, it holds, logs a ``fault`` event and
   :attr:`SerialBench.home_reached` is False (the CLI says so and exits non-zero);
6. a controller reset (the ``BOOTED`` status flag after connect) is an event; limits and the
   watchdog are sent again and the calibration is re-checked before the next move.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from robot.bench.base import Bench
from robot.cameras.base import Camera
from robot.cameras.opencv import CameraSourceConfig, OpenCVCamera
from robot.clock import Clock, MonotonicClock, ScaledClock
from robot.config import RobotConfig, camera_config, load_section, repo_root, robot_config
from robot.kinematics import InfeasibleCommandError, RackBounds, project_command, project_to_bounds
from robot.motors import protocol as P
from robot.motors.calibration import CalibrationError, ServoCalibration
from robot.motors.emulator import FirmwareConfig
from robot.motors.servo_controller import ServoController
from robot.motors.transport import LinkError, NackError, SerialConfig, SerialLink
from robot.types import Event, Frame


class BenchFault(RuntimeError):
    """The bench cannot go on (link lost, camera lost too long, infeasible command)."""


class EStop(BenchFault):
    """The e-stop is latched."""


@dataclasses.dataclass(frozen=True)
class BenchEmulatorConfig:
    """``bench.emulator``: the emulated rig behind ``--bench sim``."""

    time_scale: float  # simulated seconds per wall second
    seed: int
    session_index: int  # the twin's degradation index (E8)
    calibration_file: str
    firmware: FirmwareConfig

    def validate(self, name: str = "bench.emulator") -> None:
        from robot.config import ParamsError

        if not self.time_scale > 0 or self.session_index < 0:
            raise ParamsError(f"{name}: time_scale > 0 and session_index >= 0 required, got "
                              f"{self.time_scale}, {self.session_index}")


@dataclasses.dataclass(frozen=True)
class BenchConfig:
    """``bench`` in params.yaml: the serial link, the servos, the camera, safety."""

    port: str
    baud: int
    timeout_s: float  # per attempt; measured round trips in docs/bench.md
    retries: int
    reconnect_timeout_s: float
    reconnect_backoff_s: float  # first wait between reopen attempts of a dropped port (doubles, <= 0.5 s)
    watchdog_ms: int
    control_hz: float
    home_mm: list[float]  # one value or 2N
    return_speed_mm_s: float
    calibration_file: str
    counts_per_mm: list[float]  # one value or 2N
    reference_mm: float  # rack extension at the calibration reference pose
    limit_margin_mm: float  # the controller's own limits: rack range widened by this
    reset_tolerance_mm: float  # after a controller reset: largest jump of a servo reading
    camera: CameraSourceConfig
    emulator: BenchEmulatorConfig

    def validate(self, name: str = "bench") -> None:
        from robot.config import ParamsError

        if self.control_hz <= 0 or self.return_speed_mm_s <= 0:
            raise ParamsError(f"{name}: control_hz and return_speed_mm_s must be positive")
        if self.watchdog_ms < P.MIN_WATCHDOG_MS:
            raise ParamsError(f"{name}.watchdog_ms: at least {P.MIN_WATCHDOG_MS}")
        if not 0 < self.timeout_s <= 1.0 or self.retries < 0:
            raise ParamsError(f"{name}: timeout_s in (0, 1] s and retries >= 0 required, got "
                              f"{self.timeout_s}, {self.retries}")
        if self.limit_margin_mm < 0 or self.reset_tolerance_mm <= 0:
            raise ParamsError(f"{name}: limit_margin_mm >= 0 and reset_tolerance_mm > 0 required")

    def serial(self, port: str | None = None) -> SerialConfig:
        return SerialConfig(port or self.port, self.baud, self.timeout_s, self.retries, self.reconnect_timeout_s,
                            self.reconnect_backoff_s)

    def per_rack(self, values: list[float], n_racks: int, what: str) -> np.ndarray:
        v = np.asarray(values, dtype=np.float64)
        if v.size == 1:
            return np.full(n_racks, float(v[0]))
        if v.size != n_racks:
            raise ValueError(f"bench.{what}: one value or {n_racks} (2N), got {v.size}")
        return v

    def calibration_path(self, sim: bool) -> Path:
        p = Path(self.emulator.calibration_file if sim else self.calibration_file)
        return p if p.is_absolute() else repo_root() / p


def bench_config(params: dict[str, Any] | None = None) -> BenchConfig:
    return load_section(BenchConfig, "bench", params)


class SerialBench(Bench):
    """The robot over a serial link plus a camera; see the module doc for the safety rules."""

    MAX_WAY_BACK = 20_000  # points kept of the way back into the bounds (400 s at 50 Hz; then thinned)

    def __init__(
        self,
        robot: RobotConfig,
        cfg: BenchConfig,
        controller: ServoController,
        calibration: ServoCalibration,
        camera: Camera | None,
        clock: Clock | None = None,
        rig: Any = None,
        source: str = "bench",
    ) -> None:
        self.robot, self.cfg, self.ctrl, self.cal, self.camera = robot, cfg, controller, calibration, camera
        self.n_segments = robot.n_segments
        self.n_racks = 2 * robot.n_segments
        if calibration.n_racks != self.n_racks:
            raise CalibrationError(f"calibration is for {calibration.n_racks} racks, the robot has {self.n_racks}")
        self.clock = clock or MonotonicClock()
        self.rig, self.source = rig, source
        self.bounds = RackBounds.from_config(robot)
        self.rate = float(robot.rate_limit_mm)
        self.period_ns = int(round(1e9 / cfg.control_hz))
        self.home = project_to_bounds(cfg.per_rack(cfg.home_mm, self.n_racks, "home_mm"), self.bounds)
        self._events: list[Event] = []
        self._status = P.Status.OK
        self._camera_lost_since: int | None = None
        self.estopped = False
        self.closed = False
        self.overruns = 0
        self.holds = 0
        self.resets = 0
        self.calibration_lost = False
        self.home_reached: bool | None = None  # set by close(): False = the robot is NOT home
        self._configured = False
        controller.link.on_event = lambda kind, d: self._event(kind, **d)
        self.firmware = controller.check_racks()
        self._configure_controller()
        st = controller.read_state()
        self._status = P.Status(st.status)
        if st.status & P.Status.ESTOP:
            self.estopped = True
        self._q_meas = calibration.to_mm(st.positions)
        self._q_sent = self._q_meas.copy()
        self._q_meas_before = self._q_meas
        # commands sent since (and including) the last feasible one: the way back from past a bound
        self._path: list[np.ndarray] = [self._q_sent.copy()] if self._feasible(self._q_sent) else []
        self._configured = True
        self._t_next = self.clock.now_ns() + self.period_ns
        if camera is not None:
            camera.start()
        self._event("start", firmware=f"{self.firmware.name} v{self.firmware.version}", port=controller.link.port)

    # ---------------------------------------------------------------- Bench API

    def now_ns(self) -> int:
        return self.clock.now_ns()

    def _configure_controller(self) -> None:
        """Watchdog and the controller's own limits (rack range ± ``limit_margin_mm``): at connect and after a reset."""
        r, m = self.robot, self.cfg.limit_margin_mm
        lo = self.cal.to_counts(np.full(self.n_racks, r.rack_min_mm - m))
        hi = self.cal.to_counts(np.full(self.n_racks, r.rack_max_mm + m))
        self.ctrl.set_watchdog(self.cfg.watchdog_ms)  # also clears the controller's BOOTED flag
        self.ctrl.set_limits(np.minimum(lo, hi), np.maximum(lo, hi))

    def _feasible(self, q: np.ndarray) -> bool:
        return bool(self.bounds.is_feasible(q, tol=1e-6))

    def _event(self, kind: str, **details: Any) -> None:
        self._events.append(Event(self.clock.now_ns(), kind, dict(details)))

    def _safe(self, q_cmd: np.ndarray, beyond_bounds: bool, rate: float | None = None) -> np.ndarray:
        rate = self.rate if rate is None else rate
        if beyond_bounds:
            q = np.asarray(q_cmd, dtype=np.float64).reshape(-1)
            q = np.where(np.isfinite(q), q, self._q_sent)
            q = np.clip(q, self._q_sent - rate, self._q_sent + rate)
            return np.clip(q, self.robot.rack_min_mm, self.robot.rack_max_mm)
        return project_command(q_cmd, self._q_sent, self.bounds, rate)

    def _camera_ok(self) -> bool:
        cam = self.camera
        if cam is None:
            return True
        for e in cam.pop_events():
            self._events.append(e)
        lost = cam.is_lost(self.cfg.camera.lost_after_s)
        now = self.clock.now_ns()
        if lost and self._camera_lost_since is None:
            self._camera_lost_since = now
            self._event("fault", what="camera", reason=f"no frame for {self.cfg.camera.lost_after_s} s: holding")
        elif not lost and self._camera_lost_since is not None:
            self._event("gap", what="camera", t_lost_ns=self._camera_lost_since, t_restored_ns=now,
                        duration_s=(now - self._camera_lost_since) / 1e9)
            self._camera_lost_since = None
        if lost and (now - self._camera_lost_since) / 1e9 > self.cfg.camera.abort_after_s:  # type: ignore[operator]
            raise BenchFault(f"camera lost for more than {self.cfg.camera.abort_after_s} s")
        return not lost

    def send_command(self, q_cmd: np.ndarray, beyond_bounds: bool = False) -> None:
        """Clamp, then command every rack; holds instead while the camera is lost."""
        if self.closed:
            raise BenchFault("bench is closed")
        if self.estopped:
            raise EStop("e-stop latched: the bench holds until it is closed (slow return home)")
        if self.calibration_lost:
            raise BenchFault("servo calibration lost (controller reset): the bench holds; robot calibrate-servos")
        if not self._camera_ok():
            self.holds += 1
            self._transmit(self._q_sent)
            return
        try:
            q = self._safe(q_cmd, beyond_bounds)
        except InfeasibleCommandError as e:
            self._event("fault", what="clamp", reason=str(e))
            self._transmit(self._q_sent)
            raise BenchFault(f"no safe command: {e}") from e
        self._transmit(q)

    def _transmit(self, q: np.ndarray) -> None:
        try:
            st = self.ctrl.set_targets(self.cal.to_counts(q))
        except NackError as e:
            if e.err == P.Err.ESTOPPED:
                self.estopped = True
                self._event("estop", source="controller")
                raise EStop("the controller's e-stop is latched") from e
            self._event("fault", what="serial_link", reason=str(e))
            raise BenchFault(str(e)) from e
        except LinkError as e:
            self._event("fault", what="serial_link", reason=str(e))
            raise BenchFault(f"servo link failed: {e}") from e
        self._q_sent = np.asarray(q, dtype=np.float64).copy()
        self._q_meas_before = self._q_meas
        self._q_meas = self.cal.to_mm(st.positions)
        if self._feasible(self._q_sent):
            self._path = [self._q_sent.copy()]
        else:
            self._path.append(self._q_sent.copy())
            if len(self._path) > self.MAX_WAY_BACK:  # a long stay outside: keep every other point (memory)
                self._path = self._path[:-1:2] + self._path[-1:]
        self._on_status(P.Status(st.status))

    def _on_status(self, status: P.Status) -> None:
        if status & P.Status.BOOTED and self._configured:
            self._on_controller_reset()
            return
        rising = status & ~self._status
        self._status = status
        if rising & P.Status.WATCHDOG_HOLD:
            self._event("note", what="watchdog", reason="the controller held: no command within the watchdog")
        if rising & P.Status.FAULT:
            self._event("jam", source="servo_status")
        if rising & P.Status.LIMITED:
            self._event("note", what="limits", reason="target clamped by the controller's limits")

    def _on_controller_reset(self) -> None:
        """The controller restarted (BOOTED): log it, re-send watchdog and limits, re-check the calibration.

        A reset controller runs with its default watchdog and no limits, and a servo whose
        reading jumped by more than ``reset_tolerance_mm`` (or lies outside the limits) means
        the calibration no longer holds: :class:`BenchFault`, nothing more moves.
        """
        self.resets += 1
        before = self._q_meas_before.copy()  # the last reading before the reset
        first = self._q_meas.copy()  # the reply that carried BOOTED: read before this command moved anything
        self._event("fault", what="controller_reset",
                    reason="BOOTED flag: the controller restarted; re-sending watchdog and limits")
        try:
            self._configure_controller()
            st = self.ctrl.read_state()
        except LinkError as e:
            self._event("fault", what="serial_link", reason=f"reconfiguring after a reset: {e}")
            raise BenchFault(f"controller reset and reconfiguration failed: {e}") from e
        self._status = P.Status(st.status)
        q = self.cal.to_mm(st.positions)
        self._q_meas = q
        r, m = self.robot, self.cfg.limit_margin_mm
        jump = float(np.max(np.abs(first - before)))
        inside = bool(np.all(q >= r.rack_min_mm - m) and np.all(q <= r.rack_max_mm + m))
        if not inside or jump > self.cfg.reset_tolerance_mm:
            self.calibration_lost = True  # nothing more moves, not even the return home
            self._event("fault", what="calibration", reason=f"after a controller reset the servos read "
                        f"{np.round(first, 2).tolist()} mm (jump {jump:.2f} mm): recalibrate (robot calibrate-servos)")
            raise BenchFault(f"calibration no longer valid after a controller reset (servo jump {jump:.2f} mm, "
                             f"tolerance {self.cfg.reset_tolerance_mm} mm): robot calibrate-servos")
        self._q_sent = q.copy()  # the reset controller holds where it is; go on rate-limited from there
        if self._feasible(q):
            self._path = [q.copy()]
        else:
            self._path.append(q.copy())
        self._event("note", what="controller_reset", reason="watchdog and limits re-sent, calibration "
                    f"plausible (servo jump {jump:.2f} mm)", watchdog_ms=self.cfg.watchdog_ms)

    def wait_next_step(self) -> int:
        now = self.clock.now_ns()
        if now > self._t_next + self.period_ns:  # fell behind: do not burst to catch up
            self.overruns += int((now - self._t_next) // self.period_ns)
            self._t_next = now
        self.clock.sleep_until(self._t_next)
        self._t_next += self.period_ns
        return self.clock.now_ns()

    def latest_frame(self) -> Frame | None:
        return None if self.camera is None else self.camera.latest()

    def frames_since(self, frame_index: int) -> list[Frame]:
        return [] if self.camera is None else self.camera.frames_since(frame_index)

    def measured_positions(self) -> np.ndarray | None:
        return self._q_meas.copy()

    @property
    def last_command(self) -> np.ndarray:
        return self._q_sent.copy()

    def pop_events(self) -> list[Event]:
        ev, self._events = self._events, []
        return sorted(ev, key=lambda e: e.t_ns)

    def truth(self) -> np.ndarray:
        """The twin's true node poses with ``--bench sim`` (metrics only, never control); NaN at the lab."""
        poses = self.rig.emulator.node_poses() if self.rig is not None else None
        if poses is None:
            return np.full((self.n_segments + 1, 3), np.nan)
        return np.asarray(poses, dtype=np.float64)

    def set_obstacle(self, x_mm: float, y_mm: float, r_mm: float) -> None:
        """Where the (simulated) obstacle is: drawn by the sim camera; at the lab the obstacle is moved by hand."""
        if self.camera is not None and hasattr(self.camera, "obstacle"):
            self.camera.obstacle = (float(x_mm), float(y_mm), float(r_mm))

    def clear_obstacle(self) -> None:
        if self.camera is not None and hasattr(self.camera, "obstacle"):
            self.camera.obstacle = None

    def session_metadata(self) -> dict[str, Any]:
        meta: dict[str, Any] = {
            "source": self.source,
            "bench": {
                "port": self.ctrl.link.port,
                "firmware": f"{self.firmware.name} v{self.firmware.version}",
                "calibration": self.cal.to_json(),
                "watchdog_ms": self.cfg.watchdog_ms,
                "link": self.ctrl.link.stats.as_dict(),
            },
        }
        if self.rig is not None:
            meta["sim"] = self.rig.sim_metadata()
        return meta

    def hold(self) -> None:
        """Keep the last command (feeds the watchdog); no-op once closed or e-stopped."""
        if self.closed or self.estopped:
            return
        try:
            self._transmit(self._q_sent)
        except BenchFault:
            pass

    def estop(self, reason: str = "host") -> None:
        """Latch the controller's e-stop (it freezes the servos at once)."""
        self.estopped = True
        self._event("estop", source=reason)
        try:
            self.ctrl.estop()
        except LinkError as e:
            self._event("fault", what="serial_link", reason=f"e-stop not acknowledged: {e}")

    def move_to(self, q_target: np.ndarray, speed_mm_s: float | None = None, timeout_s: float = 120.0) -> bool:
        """Slow, clamped move to ``q_target`` from anywhere; True when reached, False on timeout.

        From outside the feasible set (past a coupling bound after a boundary probe, or a
        pose the robot was left in) it first gets back inside (:meth:`_back_inside`), because
        the shared clamp finds no safe step from there. Camera loss does not stop it.
        Raises :class:`BenchFault` when there is no safe way (the caller holds).
        """
        speed = self.cfg.return_speed_mm_s if speed_mm_s is None else speed_mm_s
        step = min(self.rate, speed / self.cfg.control_hz)
        goal = project_to_bounds(np.asarray(q_target, dtype=np.float64), self.bounds)
        t_end = self.clock.now_ns() + int(timeout_s * 1e9)
        if not self._back_inside(step, t_end):
            return False
        while self.clock.now_ns() < t_end:
            try:
                q = project_command(goal, self._q_sent, self.bounds, step)
            except InfeasibleCommandError as e:
                raise BenchFault(f"no safe step towards {np.round(goal, 2).tolist()}: {e}") from e
            self._transmit(q)
            self.wait_next_step()
            if np.max(np.abs(self._q_sent - goal)) < 1e-6:
                return True
        return False

    def _back_inside(self, step: float, t_end: int) -> bool:
        """Into the feasible set along the way the robot came: the commands sent since the last
        feasible one, in reverse, at ≤ ``step`` mm per tick inside the rack range; where there is
        no recorded way (started outside, after a reset), the straight line to the nearest
        feasible pose. True once inside, False on timeout; :class:`BenchFault` if still outside."""
        if self._feasible(self._q_sent):
            return True
        start = self._q_sent.copy()
        way = list(reversed(self._path))
        via = "retrace" if way and self._feasible(way[-1]) else "nearest"
        if via == "nearest":
            way.append(project_to_bounds(start, self.bounds))
        self._event("note", what="back_inside", via=via, from_mm=np.round(start, 3).tolist(), waypoints=len(way))
        for w in way:
            if not self._walk_to(w, step, t_end):
                return False
            if self._feasible(self._q_sent):
                self._event("note", what="inside", mm_travelled=float(np.max(np.abs(self._q_sent - start))))
                return True
        raise BenchFault(f"could not get back inside the bounds from {np.round(start, 2).tolist()} mm")

    def _walk_to(self, w: np.ndarray, step: float, t_end: int) -> bool:
        """Straight to ``w`` at ≤ ``step`` mm per rack per tick, boxed to the rack range."""
        lo, hi = self.robot.rack_min_mm, self.robot.rack_max_mm
        w = np.clip(np.asarray(w, dtype=np.float64), lo, hi)
        while self.clock.now_ns() < t_end:
            d = w - self._q_sent
            n = float(np.max(np.abs(d)))
            if n < 1e-9:
                return True
            self._transmit(np.clip(self._q_sent + d * min(1.0, step / n), lo, hi))
            self.wait_next_step()
            if self._feasible(self._q_sent):
                return True
        return False

    def return_home(self) -> bool:
        """Clear an e-stop latch if set, then the slow return to the home pose (from anywhere).

        True when home. Otherwise the robot holds where it is, a ``fault`` event says why and
        the result is False: never a silent "complete".
        """
        if self.calibration_lost:
            self._event("fault", what="return_home", reason="not moving: the servo calibration is lost")
            return False
        try:
            if self.estopped:
                self.ctrl.clear_estop()
                self.estopped = False
                st = self.ctrl.read_state()
                self._q_meas = self.cal.to_mm(st.positions)
                self._q_sent = self._q_meas.copy()
                if not self._feasible(self._q_sent):
                    self._path.append(self._q_sent.copy())
                self._event("note", what="estop", reason="latch cleared for the slow return home")
            self._event("note", what="return_home", home_mm=self.home.tolist())
            ok = self.move_to(self.home)
            why = "" if ok else "timed out before reaching home"
        except (BenchFault, LinkError, InfeasibleCommandError) as e:
            ok, why = False, str(e)
        if ok:
            self._event("note", what="home")
            return True
        self.hold()
        self._event("fault", what="return_home", reason=f"NOT home, holding at {np.round(self._q_sent, 2).tolist()} "
                    f"mm: {why}")
        return False

    def close(self, return_home: bool = True) -> None:
        """Slow return home (unless told not to), then release the link, the camera and the rig.

        :attr:`home_reached` says how it ended: True home, False not (a ``fault`` event says
        why; the servos hold on the watchdog), None when not asked to go home.
        """
        if self.closed:
            return
        try:
            if return_home:
                self.home_reached = False
                self.home_reached = self.return_home()
            self._event("stop", link=self.ctrl.link.stats.as_dict(), home_reached=self.home_reached)
        finally:
            self.closed = True
            if self.camera is not None:
                self.camera.stop()
            self.ctrl.link.close()
            if self.rig is not None:
                self.rig.stop()


# --------------------------------------------------------------------------- the emulated rig


class SimRig:
    """Plant + firmware emulator on a pty + simulated camera: what ``--bench sim`` plugs into."""

    def __init__(self, params: dict[str, Any], cfg: BenchConfig, with_camera: bool = True,
                 time_scale: float | None = None) -> None:
        from robot.motors.emulator import FirmwareEmulator, PlantServos
        from robot.sim.config import sim_config
        from robot.sim.plant import Plant

        self.robot = robot_config(params)
        self.sim = sim_config(params)
        s = cfg.emulator
        self.clock = ScaledClock(s.time_scale if time_scale is None else time_scale)
        self.plant = Plant(self.robot, self.sim.plant, s.seed, s.session_index)
        n_racks = 2 * self.robot.n_segments
        fw = dataclasses.replace(s.firmware, watchdog_ms=cfg.watchdog_ms)
        self.emulator = FirmwareEmulator(n_racks, PlantServos(self.plant, n_racks), fw, self.clock, seed=s.seed)
        self.emulator.start()
        self.camera: Camera | None = None
        if with_camera:
            from robot.cameras.sim import SimCamera
            from robot.sim.camera import CameraRenderer

            cam = camera_config(params)
            renderer = CameraRenderer(cam, self.sim.camera, self.robot.n_segments, s.seed)
            self.camera = SimCamera(self.emulator, renderer, cam.fps, cam.latency_ms, self.clock,
                                    self.sim.capture.drop_probability, self.sim.capture.latency_jitter_ms, s.seed)
        self.seed = s.seed

    @property
    def port(self) -> str:
        return self.emulator.port

    def sim_metadata(self) -> dict[str, Any]:
        return {**self.plant.params_dict(), "emulator": True, "time_scale": self.clock.time_scale}

    def stop(self) -> None:
        self.emulator.stop()


def open_bench(
    kind: str,
    params: dict[str, Any],
    port: str | None = None,
    calibration: str | Path | None = None,
    with_camera: bool = True,
    camera_source: str | None = None,
    time_scale: float | None = None,
) -> SerialBench:
    """Connect a :class:`SerialBench`: ``kind`` "serial" (the lab) or "sim" (emulator on a pty).

    Raises :class:`CalibrationError` before anything moves if the servo calibration is missing.
    """
    cfg = bench_config(params)
    robot = robot_config(params)
    n_racks = 2 * robot.n_segments
    sim = kind == "sim"
    cal_path = Path(calibration) if calibration else cfg.calibration_path(sim)
    cal = ServoCalibration.load(cal_path, n_racks)
    rig = SimRig(params, cfg, with_camera, time_scale) if sim else None
    try:
        clock: Clock = rig.clock if rig else MonotonicClock()
        the_port = rig.port if rig else (port or cfg.port)
        if the_port == "auto":
            found = find_ports(cfg, n_racks)
            if not found:
                raise LinkError("no servo controller answered on any serial port (robot find-port)")
            the_port = found[0]
        link = SerialLink(cfg.serial(the_port), clock=clock)
        link.open()
        ctrl = ServoController(link, n_racks)
        camera: Camera | None = None
        if with_camera:
            if rig is not None:
                camera = rig.camera
            else:
                cam = camera_config(params)
                c = cfg.camera
                camera = OpenCVCamera(camera_source or c.source, cam.fps, clock, cam.width, cam.height,
                                      c.grayscale, c.reconnect_backoff_s, c.buffer_s, loop=c.loop_file)
        return SerialBench(robot, cfg, ctrl, cal, camera, clock, rig, "sim" if sim else "bench")
    except BaseException:
        if rig is not None:
            rig.stop()
        raise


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
