"""The emulated rig behind ``--bench emulator``: the twin's plant inside a firmware emulator on a pty,
and the twin's camera renderer as the overhead camera.

The host side is exactly the lab's: :class:`robot.bench.serial.SerialBench` over pyserial on the
emulator's pseudo-terminal, so every safety rule and fault is exercised through real protocol
bytes. Its config (``bench.emulator`` in params.yaml) sits beside it.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

from robot.cameras.base import Camera
from robot.cameras.sim import SimCamera
from robot.clock import ScaledClock
from robot.config import ParamsError, require
from robot.motors.emulator import FirmwareConfig, FirmwareEmulator, PlantServos
from robot.sim.camera import CameraRenderer
from robot.sim.plant import Plant

if TYPE_CHECKING:
    from robot.params import Params


@dataclasses.dataclass(frozen=True)
class BenchEmulatorConfig:
    """``bench.emulator``: the emulated rig behind ``--bench emulator``."""

    time_scale: float  # simulated seconds per wall second
    seed: int
    session_index: int  # the twin's degradation index (E8)
    calibration_file: str
    firmware: FirmwareConfig

    def validate(self, name: str = "bench.emulator") -> None:
        require(self.time_scale > 0, f"{name}.time_scale", "simulated s per wall s, must be > 0", self.time_scale)
        require(self.session_index >= 0, f"{name}.session_index", "must be >= 0", self.session_index)
        if not self.calibration_file:
            raise ParamsError(f"{name}.calibration_file: must name a file")


class EmulatedRig:
    """Plant + firmware emulator on a pty + simulated camera: what ``--bench emulator`` plugs into.

    ``p``: the typed params (its ``robot``, ``sim`` and ``camera``); ``cfg`` is ``bench.emulator`` and
    ``watchdog_ms`` ``bench.watchdog_ms`` (given apart: the bench opens the rig with its own)."""

    def __init__(self, p: Params, cfg: BenchEmulatorConfig, watchdog_ms: int,
                 with_camera: bool = True, time_scale: float | None = None) -> None:
        if time_scale is not None:
            require(time_scale > 0, "--time-scale", "simulated s per wall s, must be > 0", time_scale)
        self.robot = p.robot
        self.sim = p.sim
        self.clock = ScaledClock(cfg.time_scale if time_scale is None else time_scale)
        self.plant = Plant(self.robot, self.sim.plant, cfg.seed, cfg.session_index)
        n_racks = 2 * self.robot.n_segments
        fw = dataclasses.replace(cfg.firmware, watchdog_ms=watchdog_ms)
        self.emulator = FirmwareEmulator(n_racks, PlantServos(self.plant, n_racks), fw, self.clock, seed=cfg.seed)
        self.camera: Camera | None = None
        if with_camera:
            cam = p.camera
            renderer = CameraRenderer(cam, self.sim.camera, self.robot.n_segments, cfg.seed)
            self.camera = SimCamera(self.emulator, renderer, cam.fps, cam.latency_ms, self.clock,
                                    self.sim.capture.drop_probability, self.sim.capture.latency_jitter_ms, cfg.seed)
        self.emulator.start()
        self.seed = cfg.seed

    @property
    def port(self) -> str:
        return self.emulator.port

    def sim_metadata(self) -> dict[str, Any]:
        return {**self.plant.params_dict(), "emulator": True, "time_scale": self.clock.time_scale}

    def stop(self) -> None:
        self.emulator.stop()
