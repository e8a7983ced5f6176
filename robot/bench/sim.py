"""SimBench: the digital twin behind the Bench interface (the default bench of every stage).

A simulated int64-ns clock drives everything: each ``wait_next_step`` steps the plant one
control period under the last command; camera capture slots fall every 1/fps on the same
clock (slot k at ``first_capture + k / fps``); a slot is dropped with a probability from params
(a gap in ``frame_index``), otherwise its frame becomes available ``camera.latency_ms`` (± a
jitter) after capture. Frames are rendered lazily from the true poses recorded at capture,
with per-frame seeds, so the output is deterministic for a seed whether or not frames are read.
Faster than real time by default; ``realtime=True`` paces steps against the wall clock.
"""

from __future__ import annotations

import collections
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from robot.bench.base import Bench
from robot.config import CameraConfig, RobotConfig
from robot.sim.camera import CameraRenderer
from robot.sim.config import SimConfig
from robot.sim.fidelity import oracle_jacobian
from robot.sim.plant import Plant
from robot.types import Event, Frame


@dataclass
class _Slot:
    frame_index: int
    t_capture_ns: int
    t_available_ns: int
    poses: np.ndarray
    obstacle: tuple[float, float, float] | None
    image: np.ndarray | None = None


class SimBench(Bench):
    """The twin: plant + servo model + camera renderer on one simulated clock."""

    def __init__(
        self,
        robot: RobotConfig,
        camera: CameraConfig,
        sim: SimConfig,
        seed: int,
        session_index: int = 0,
        control_hz: float = 50.0,
        realtime: bool = False,
    ) -> None:
        if control_hz <= 0:
            raise ValueError(f"control_hz must be positive, got {control_hz}")
        self.robot, self.camera_cfg, self.sim = robot, camera, sim
        self.seed, self.session_index = int(seed), int(session_index)
        self.n_segments = int(robot.n_segments)
        self.control_hz, self.realtime = float(control_hz), bool(realtime)
        self.plant = Plant(robot, sim.plant, seed=self.seed, session_index=self.session_index)
        self._renderer: CameraRenderer | None = None  # built on first frame (maps take ~1 s)
        self._rng = np.random.default_rng([self.seed, self.session_index, 3])
        self._dt_ns = int(round(1e9 / self.control_hz))
        self._frame_ns = 1e9 / float(camera.fps)
        self._first_ns = int(round(sim.capture.first_capture_ms * 1e6))
        self._latency_ns = camera.latency_ms * 1e6
        self._jitter_ns = sim.capture.latency_jitter_ms * 1e6
        self._keep_ns = int(sim.capture.keep_frames_s * 1e9)
        self._t_ns = 0
        self._next_slot = 0
        self._pending: collections.deque[_Slot] = collections.deque()  # captured, not yet available
        self._available: collections.deque[_Slot] = collections.deque()
        self._events: list[Event] = []
        self._obstacle: tuple[float, float, float] | None = None
        self._wall0: float | None = None
        self.home = np.full(2 * self.n_segments, 0.5 * (robot.rack_min_mm + robot.rack_max_mm))
        self.plant.reset(self.home)
        self.plant.t_ns = 0
        self._q_cmd = self.home.copy()
        self._capture_due()

    # ------------------------------------------------------------------ control

    def reset(self, q0: np.ndarray) -> None:
        """Put the robot at rest at ``q0`` (mm) without advancing the clock (experiment starts)."""
        t = self.plant.t_ns
        self.plant.reset(np.asarray(q0, dtype=np.float64))
        self.plant.t_ns = t
        self._q_cmd = np.asarray(q0, dtype=np.float64).reshape(-1).copy()

    def now_ns(self) -> int:
        return self._t_ns

    def send_command(self, q_cmd: np.ndarray) -> None:
        q = np.asarray(q_cmd, dtype=np.float64).reshape(-1)
        if q.shape[0] != 2 * self.n_segments:
            raise ValueError(f"command has {q.shape[0]} entries, the robot has {2 * self.n_segments} racks")
        if not np.all(np.isfinite(q)):
            raise ValueError("command must be finite (the caller clamps it with project_command)")
        self._q_cmd = q.copy()

    def wait_next_step(self) -> int:
        """Advance one control period: plant step, camera captures, frame availability."""
        self.plant.step(self._q_cmd, self._dt_ns * 1e-9)
        self._t_ns += self._dt_ns
        self.plant.t_ns = self._t_ns
        self._events.extend(self.plant.pop_events())
        self._capture_due()
        if self.realtime:
            if self._wall0 is None:
                self._wall0 = time.monotonic() - self._t_ns * 1e-9
            lag = self._wall0 + self._t_ns * 1e-9 - time.monotonic()
            if lag > 0:
                time.sleep(lag)
        return self._t_ns

    def _capture_due(self) -> None:
        while self._first_ns + self._next_slot * self._frame_ns <= self._t_ns:
            k = self._next_slot
            self._next_slot += 1
            t_cap = int(round(self._first_ns + k * self._frame_ns))
            if self._rng.random() < self.sim.capture.drop_probability:
                continue
            lat = max(0.0, self._latency_ns + self._jitter_ns * self._rng.standard_normal())
            self._pending.append(
                _Slot(k, t_cap, int(t_cap + lat), self.plant.node_poses(), self._obstacle)
            )
        # availability is in capture order (a USB camera delivers frames in sequence)
        while self._pending and self._pending[0].t_available_ns <= self._t_ns:
            self._available.append(self._pending.popleft())
        while self._available and self._available[0].t_capture_ns < self._t_ns - self._keep_ns:
            if len(self._available) == 1:
                break
            self._available.popleft()

    # ------------------------------------------------------------------ camera

    @property
    def renderer(self) -> CameraRenderer:
        if self._renderer is None:
            self._renderer = CameraRenderer(self.camera_cfg, self.sim.camera, self.n_segments, self.seed)
        return self._renderer

    def _frame(self, slot: _Slot) -> Frame:
        if slot.image is None:
            slot.image = self.renderer.render(slot.poses, slot.obstacle, slot.t_capture_ns)
        return Frame(slot.image, slot.t_capture_ns, slot.frame_index)

    def latest_frame(self) -> Frame | None:
        return self._frame(self._available[-1]) if self._available else None

    def frames_since(self, frame_index: int) -> list[Frame]:
        return [self._frame(s) for s in self._available if s.frame_index > frame_index]

    def frame_truth(self, frame_index: int) -> np.ndarray | None:
        """The true node poses at a still-retained frame's capture (for validation only)."""
        for s in self._available:
            if s.frame_index == frame_index:
                return s.poses.copy()
        return None

    # ------------------------------------------------------------------ the rest of the contract

    def measured_positions(self) -> np.ndarray:
        return self.plant.q_actual

    def pop_events(self) -> list[Event]:
        ev, self._events = self._events, []
        return ev

    def truth(self) -> np.ndarray:
        """Current true node poses (N+1, 3): validation and truth.parquet only."""
        return self.plant.node_poses()

    def oracle_jacobian(self, q: np.ndarray, step_mm: float) -> np.ndarray:
        """The plant's own central-difference Jacobian of its memoryless map at ``q`` (3N, 2N): what the
        ORACLE Jacobian source (:class:`robot.control.sources.OracleSource`) asks the twin for; a reference
        no real bench has (:func:`robot.sim.fidelity.oracle_jacobian`)."""
        return oracle_jacobian(self.plant, q, step_mm)

    def set_obstacle(self, x_mm: float, y_mm: float, r_mm: float) -> None:
        self._obstacle = (float(x_mm), float(y_mm), float(r_mm))

    def clear_obstacle(self) -> None:
        self._obstacle = None

    @property
    def obstacle(self) -> tuple[float, float, float] | None:
        return self._obstacle

    def session_metadata(self) -> dict[str, Any]:
        r = self.renderer
        return {
            "source": "sim",
            "control_hz": self.control_hz,
            "sim": {
                **self.plant.params_dict(),
                "camera": {k: getattr(self.sim.camera, k) for k in self.sim.camera.__dataclass_fields__},
                "capture": {k: getattr(self.sim.capture, k) for k in self.sim.capture.__dataclass_fields__},
                "K": r.K.tolist(),
                "dist": r.dist.tolist(),
            },
        }

    def hold(self) -> None:
        """Keep the last command (the servos hold it)."""

    def close(self) -> None:
        self._pending.clear()
