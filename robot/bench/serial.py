"""The real bench: rack servos over pyserial and an overhead OpenCV camera, behind :class:`Bench`.

:class:`SerialBench` is what ``robot record`` / ``robot bench-eval`` drive at the lab, and —
with ``--bench emulator`` — against the firmware emulator on a pty, through the same pyserial
code path (:func:`robot.bench.factory.open_bench`). Safety, in this order, on every command:

0. no motion on a calibration that ``robot check`` rejects: servo readings outside the rack
   range ± ``limit_margin_mm`` at connect (another controller's calibration file, say) make every
   command a :class:`CalibrationRejected` fault before a byte of SET_TARGETS is sent;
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

from robot.bench.base import Bench, BenchFault, EStop
from robot.bench.emulated import BenchEmulatorConfig
from robot.cameras.base import Camera
from robot.cameras.opencv import CameraSourceConfig
from robot.clock import Clock, MonotonicClock
from robot.config import ParamsError, RobotConfig, load_section, repo_root, require, robot_config
from robot.kinematics import InfeasibleCommandError, RackBounds, project_command, project_to_bounds
from robot.motors import protocol as P
from robot.motors.calibration import CalibrationError, ServoCalibration
from robot.motors.servo_controller import ServoController
from robot.motors.transport import LinkError, NackError, SerialConfig
from robot.types import Event, Frame

__all__ = ["BenchConfig", "BenchFault", "CalibrationRejected", "EStop", "SerialBench", "bench_config",
           "calibration_problem"]


class CalibrationRejected(BenchFault):
    """The servo readings say the calibration does not fit this controller: nothing may move."""


def calibration_problem(q_mm: np.ndarray | None, robot: RobotConfig, margin_mm: float) -> str | None:
    """Why servo readings (mm) say the calibration is wrong, or None when they are plausible.

    Plausible: every rack inside the rack range widened by ``margin_mm`` (the controller's own
    limits). The same rule serves ``robot check``, the motion gate of :class:`SerialBench` and the
    re-check after a controller reset.
    """
    if q_mm is None:
        return "servo calibration: the controller reports no positions"
    q = np.asarray(q_mm, dtype=np.float64)
    lo, hi = robot.rack_min_mm - margin_mm, robot.rack_max_mm + margin_mm
    out = np.flatnonzero(~((q >= lo) & (q <= hi)))  # NaN-safe: a NaN reading is outside
    if not out.size:
        return None
    return (f"servo calibration: positions {np.array2string(q, precision=1, max_line_width=200)} mm — "
            f"{out.size} rack(s) outside the rack range [{lo:g}, {hi:g}] mm (first: rack {int(out[0])} at "
            f"{q[out[0]]:.1f} mm): a calibration from another controller? recalibrate (robot calibrate-servos)")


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
        if not self.port:
            raise ParamsError(f"{name}.port: a device path, a pyserial URL or 'auto'")
        require(self.baud > 0, f"{name}.baud", "must be positive", self.baud)
        require(0 < self.timeout_s <= 1.0, f"{name}.timeout_s", "per attempt, in (0, 1] s", self.timeout_s)
        require(self.retries >= 0, f"{name}.retries", "must be >= 0", self.retries)
        require(self.reconnect_timeout_s >= 0, f"{name}.reconnect_timeout_s", "must be >= 0", self.reconnect_timeout_s)
        require(self.reconnect_backoff_s > 0, f"{name}.reconnect_backoff_s", "must be > 0", self.reconnect_backoff_s)
        require(self.watchdog_ms >= P.MIN_WATCHDOG_MS, f"{name}.watchdog_ms", f"at least {P.MIN_WATCHDOG_MS}",
                self.watchdog_ms)
        require(self.control_hz > 0, f"{name}.control_hz", "a rate in Hz, must be > 0", self.control_hz)
        require(self.return_speed_mm_s > 0, f"{name}.return_speed_mm_s", "must be > 0", self.return_speed_mm_s)
        require(all(abs(c) > 0 for c in self.counts_per_mm), f"{name}.counts_per_mm", "must be non-zero",
                self.counts_per_mm)
        require(self.limit_margin_mm >= 0, f"{name}.limit_margin_mm", "must be >= 0", self.limit_margin_mm)
        require(self.reset_tolerance_mm > 0, f"{name}.reset_tolerance_mm", "must be > 0", self.reset_tolerance_mm)
        if not self.calibration_file:
            raise ParamsError(f"{name}.calibration_file: must name a file")

    def check_robot(self, robot: RobotConfig, name: str = "bench") -> None:
        """The knobs that depend on the robot: per-rack lists of one or 2N values, poses in the rack range."""
        n_racks = 2 * robot.n_segments
        lo, hi = robot.rack_min_mm, robot.rack_max_mm
        for key in ("home_mm", "counts_per_mm"):
            v = getattr(self, key)
            require(len(v) in (1, n_racks), f"{name}.{key}", f"one value or {n_racks} (2N, robot.n_segments "
                    f"{robot.n_segments}), got {len(v)} values", v)
        require(all(lo <= h <= hi for h in self.home_mm), f"{name}.home_mm",
                f"inside the rack range [{lo:g}, {hi:g}] mm (robot.rack_min_mm/rack_max_mm)", self.home_mm)
        require(lo <= self.reference_mm <= hi, f"{name}.reference_mm",
                f"inside the rack range [{lo:g}, {hi:g}] mm", self.reference_mm)

    def serial(self, port: str | None = None) -> SerialConfig:
        return SerialConfig(port or self.port, self.baud, self.timeout_s, self.retries, self.reconnect_timeout_s,
                            self.reconnect_backoff_s)

    def per_rack(self, values: list[float], n_racks: int, what: str) -> np.ndarray:
        v = np.asarray(values, dtype=np.float64)
        if v.size == 1:
            return np.full(n_racks, float(v[0]))
        if v.size != n_racks:
            raise ParamsError(f"bench.{what}: one value or {n_racks} (2N), got {v.size}")
        return v

    def calibration_path(self, sim: bool) -> Path:
        p = Path(self.emulator.calibration_file if sim else self.calibration_file)
        return p if p.is_absolute() else repo_root() / p


def bench_config(params: dict[str, Any]) -> BenchConfig:
    """``bench:`` of params, checked against ``robot:`` (per-rack lists, poses in the rack range)."""
    cfg = load_section(BenchConfig, "bench", params)
    cfg.check_robot(robot_config(params))
    return cfg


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
        self.overruns = 0  # control ticks missed (the loop fell behind): a `note overrun` event each time
        self.watchdog_holds = 0  # times the controller's watchdog held the servos: a `fault watchdog` event each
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
        # the motion gate: readings robot check rejects (another controller's calibration) move nothing
        self.calibration_rejected = calibration_problem(self._q_meas, robot, cfg.limit_margin_mm)
        self._q_sent = self._q_meas.copy()
        self._q_meas_before = self._q_meas
        # commands sent since (and including) the last feasible one: the way back from past a bound
        self._path: list[np.ndarray] = [self._q_sent.copy()] if self._feasible(self._q_sent) else []
        self._configured = True
        self._t_next = self.clock.now_ns() + self.period_ns
        if camera is not None:
            camera.start()
        self._event("start", firmware=f"{self.firmware.name} v{self.firmware.version}", port=controller.link.port)
        if self.calibration_rejected:
            self._event("fault", what="calibration", reason=f"{self.calibration_rejected}: nothing moves")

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
        if self.calibration_rejected:
            raise CalibrationRejected(f"refusing to move: {self.calibration_rejected}")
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
            self.watchdog_holds += 1
            self._event("fault", what="watchdog", watchdog_ms=self.cfg.watchdog_ms,
                        reason="the controller's watchdog held the servos: no command reached it within "
                        f"{self.cfg.watchdog_ms} ms")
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
        jump = float(np.max(np.abs(first - before)))
        outside = calibration_problem(q, self.robot, self.cfg.limit_margin_mm)
        if outside or not jump <= self.cfg.reset_tolerance_mm:  # NaN-safe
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
            missed = int((now - self._t_next) // self.period_ns)
            self.overruns += missed
            self._event("note", what="overrun", missed_steps=missed, late_ms=round((now - self._t_next) / 1e6, 2),
                        reason="the control loop fell behind its period")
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
        """The twin's true node poses with ``--bench emulator`` (metrics only, never control); NaN at the lab."""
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

    def summary(self) -> dict[str, int]:
        """What went wrong on the way, counted: for the session's end note and ``session.json`` ``summary``."""
        return {"watchdog_holds": self.watchdog_holds, "overruns": self.overruns, "camera_holds": self.holds,
                "controller_resets": self.resets}

    def abandon_return(self, reason: str) -> None:
        """The way home was cut short (a second stop signal): say so in the event log; the watchdog holds."""
        self.home_reached = False
        self._event("fault", what="return_home", reason=f"NOT home, stopped at {np.round(self._q_sent, 2).tolist()} "
                    f"mm: {reason}; the firmware watchdog holds the servos")

    def return_home(self) -> bool:
        """Clear an e-stop latch if set, then the slow return to the home pose (from anywhere).

        True when home. Otherwise the robot holds where it is, a ``fault`` event says why and
        the result is False: never a silent "complete".
        """
        if self.calibration_lost or self.calibration_rejected:
            self._event("fault", what="return_home", reason="not moving: the servo calibration is "
                        + ("lost" if self.calibration_lost else "rejected"))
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
