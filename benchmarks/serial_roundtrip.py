"""Command → ack round trip through pyserial over the firmware emulator's pty (SET_TARGETS, 2N racks)."""

from __future__ import annotations

import numpy as np

from benchmarks.common import time_call
from robot.config import robot_config
from robot.motors.servo_controller import ServoController
from robot.motors.transport import SerialConfig, SerialLink
from robot.sim.firmware import FirmwareEmulator, IdealServos

TARGET_P99_MS = 2.0  # a 50 Hz loop budgets 20 ms per step; the link should take a small slice


def run() -> dict:
    n_racks = 2 * robot_config().n_segments
    with FirmwareEmulator(n_racks, IdealServos(n_racks)) as emu:
        link = SerialLink(SerialConfig(port=emu.port, timeout_s=0.1, retries=3))
        link.open()
        ctrl = ServoController(link, n_racks)
        rng = np.random.default_rng(0)
        base = emu.true_offsets + emu.true_scale * 70.0

        def command() -> None:
            ctrl.set_targets(base + rng.integers(-40, 40, n_racks))

        cmd = time_call(command, repeat=3000, warmup=50)
        ping = time_call(ctrl.ping, repeat=1000, warmup=20)
        stats = link.stats.as_dict()
        link.close()
    return {
        "n_racks": n_racks,
        "set_targets_ack_median_ms": cmd["median_ms"],
        "set_targets_ack_p99_ms": cmd["p99_ms"],
        "set_targets_ack_mean_ms": cmd["mean_us"] / 1e3,
        "ping_median_ms": ping["median_ms"],
        "ping_p99_ms": ping["p99_ms"],
        "target_p99_ms": TARGET_P99_MS,
        "retries": stats["retries"],
        "timeouts": stats["timeouts"],
        "transport": "pty (os.openpty, raw) + pyserial, emulator thread in-process",
    }
