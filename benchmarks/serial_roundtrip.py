"""Command → ack round trip through pyserial over the firmware emulator's pty (SET_TARGETS, 2N racks).

Also the evidence for the link timeout (params ``bench.timeout_s``, docs/bench.md): 10,000 clean
requests at the configured timeout must give zero timeouts and zero retries, and the tail of
the measured round trips (max, p99.9, how many exceed the old 20 ms) says how much margin it has.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from robot.motors.emulator import FirmwareEmulator, IdealServos
from robot.motors.servo_controller import ServoController
from robot.motors.transport import SerialLink
from robot.params import load_checked

TARGET_P99_MS = 2.0  # a 50 Hz loop budgets 20 ms per step; the link should take a small slice
N_REQUESTS = 10_000
OLD_TIMEOUT_MS = 20.0  # the timeout before issue 17


def _busy(stop: threading.Event) -> None:
    """Pure-Python work holding the GIL in turns, as the twin's camera renderer does during `record --bench sim`."""
    x = 0
    while not stop.is_set():
        for k in range(20_000):
            x = (x + k * k) % 1_000_003


def _requests(cfg: object, n_racks: int, loaded: bool) -> tuple[np.ndarray, np.ndarray, dict]:
    stop = threading.Event()
    busy = threading.Thread(target=_busy, args=(stop,), daemon=True)
    with FirmwareEmulator(n_racks, IdealServos(n_racks), cfg.emulator.firmware) as emu:  # type: ignore[attr-defined]
        link = SerialLink(cfg.serial(emu.port))  # type: ignore[attr-defined]
        link.open()
        ctrl = ServoController(link, n_racks)
        rng = np.random.default_rng(0)
        base = emu.true_offsets + emu.true_scale * cfg.reference_mm  # type: ignore[attr-defined]
        for _ in range(50):
            ctrl.set_targets(base)
        if loaded:
            busy.start()
        t = np.empty(N_REQUESTS)
        try:
            for k in range(N_REQUESTS):
                t0 = time.perf_counter_ns()
                ctrl.set_targets(base + rng.integers(-40, 40, n_racks))
                t[k] = (time.perf_counter_ns() - t0) / 1e6
            ping = np.array([ctrl.ping() for _ in range(1000)]) * 1e3
        finally:
            stop.set()
        stats = link.stats.as_dict()
        link.close()
    return t, ping, stats


def run() -> dict:
    p = load_checked()
    n_racks = 2 * p.robot.n_segments
    cfg = p.bench
    t, ping, stats = _requests(cfg, n_racks, loaded=False)
    tl, _, stats_l = _requests(cfg, n_racks, loaded=True)
    return {
        "n_racks": n_racks,
        "requests": N_REQUESTS,
        "timeout_ms": cfg.timeout_s * 1e3,
        "set_targets_ack_median_ms": float(np.median(t)),
        "set_targets_ack_p99_ms": float(np.percentile(t, 99)),
        "set_targets_ack_p999_ms": float(np.percentile(t, 99.9)),
        "set_targets_ack_max_ms": float(t.max()),
        "set_targets_ack_mean_ms": float(t.mean()),
        f"over_{OLD_TIMEOUT_MS:g}ms": int((t > OLD_TIMEOUT_MS).sum()),
        "ping_median_ms": float(np.median(ping)),
        "ping_p99_ms": float(np.percentile(ping, 99)),
        "target_p99_ms": TARGET_P99_MS,
        "retries": stats["retries"],
        "timeouts": stats["timeouts"],
        "loaded_set_targets_ack_median_ms": float(np.median(tl)),
        "loaded_set_targets_ack_p999_ms": float(np.percentile(tl, 99.9)),
        "loaded_set_targets_ack_max_ms": float(tl.max()),
        f"loaded_over_{OLD_TIMEOUT_MS:g}ms": int((tl > OLD_TIMEOUT_MS).sum()),
        "loaded_retries": stats_l["retries"],
        "loaded_timeouts": stats_l["timeouts"],
        "load": "one Python thread busy in the same process (GIL contention, as the sim camera renderer)",
        "transport": "pty (os.openpty, raw) + pyserial, emulator thread in-process",
    }
