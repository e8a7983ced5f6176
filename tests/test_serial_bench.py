"""SerialBench on the emulator through pyserial: clamp, calibration, gaps, camera loss, e-stop, home."""

from __future__ import annotations

import dataclasses
import json
import threading
from pathlib import Path

import numpy as np
import pytest

from robot.bench.base import BenchFault, EStop
from robot.bench.factory import open_bench
from robot.bench.serial import SerialBench, bench_config
from robot.cameras.base import Camera
from robot.clock import ScaledClock
from robot.config import camera_config, robot_config
from robot.data.recording import play_schedule
from robot.motors.calibration import CalibrationError, ServoCalibration, calibrate_at_reference
from robot.motors.emulator import FirmwareConfig, FirmwareEmulator, IdealServos
from robot.motors.servo_controller import ServoController
from robot.motors.transport import SerialLink
from robot.session import SessionConfig
from tests.fixtures.emulator_rig import EmulatorRig
from tests.fixtures.manual_camera import ManualCamera
from tests.fixtures.params import fixture_params, fixture_root, section

PARAMS = fixture_params()
P = fixture_root(PARAMS)  # typed (robot.params.Params): what open_bench and the rig take
ROBOT = robot_config(PARAMS)
CFG = bench_config(PARAMS)
NR = 2 * ROBOT.n_segments


def _bench(tmp_path: Path, cam: Camera | None = None, time_scale: float = 4.0, **cfg_kw) -> SerialBench:
    clock = ScaledClock(time_scale)
    emu = FirmwareEmulator(NR, IdealServos(NR, tau_s=0.01, rate_mm_s=300.0), section(FirmwareConfig, "bench.emulator.firmware"),
                           clock=clock, seed=5).start()
    cfg = dataclasses.replace(CFG, **cfg_kw)
    link = SerialLink(cfg.serial(emu.port), clock=clock)
    link.open()
    ctrl = ServoController(link, NR)
    cal = calibrate_at_reference(ctrl, CFG.counts_per_mm, CFG.reference_mm)
    cal.save(tmp_path / "cal.json")
    if cam is not None:
        cam.clock = clock

    bench = SerialBench(ROBOT, cfg, ctrl, ServoCalibration.load(tmp_path / "cal.json", NR), cam, clock,
                        EmulatorRig(emu))
    bench.emu = emu  # type: ignore[attr-defined]
    return bench


def test_refuses_to_move_without_calibration(tmp_path: Path) -> None:
    with pytest.raises(CalibrationError, match="calibrate-servos"):
        open_bench("emulator", P, calibration=tmp_path / "missing.json", with_camera=False)
    (tmp_path / "bad.json").write_text(json.dumps({"schema": "robot-servo-calibration/1", "counts_per_mm": [1.0],
                                                   "offset_counts": [0.0], "reference_mm": 10.0}))
    with pytest.raises(CalibrationError, match="racks"):
        open_bench("emulator", P, calibration=tmp_path / "bad.json", with_camera=False)


def test_every_command_goes_through_the_shared_clamp(tmp_path: Path) -> None:
    bench = _bench(tmp_path)
    try:
        q0 = bench.last_command
        assert np.allclose(q0, CFG.reference_mm, atol=0.05)
        for wild in (np.full(NR, np.nan), np.full(NR, 1e6), np.full(NR, -1e6)):
            prev = bench.last_command
            bench.send_command(wild)
            q = bench.last_command
            assert np.all(np.isfinite(q)) and np.max(np.abs(q - prev)) <= ROBOT.rate_limit_mm + 1e-9
            assert bool(bench.bounds.is_feasible(q, tol=1e-6))
            bench.wait_next_step()
        sent_mm = (np.array(bench.emu.target_mm))
        assert np.allclose(sent_mm, bench.last_command, atol=0.03)
    finally:
        bench.close(return_home=False)


def test_pulled_port_reconnects_and_session_records_gap(tmp_path: Path) -> None:
    from robot.session import SessionWriter, session_meta

    bench = _bench(tmp_path, time_scale=2.0)
    emu = bench.emu  # type: ignore[attr-defined]
    steps = 80
    q = np.linspace(bench.last_command, bench.last_command + 20.0, steps)
    meta = session_meta(ROBOT, camera_config(PARAMS), "bench", CFG.control_hz, "test")
    folder = tmp_path / "s"
    timer = threading.Timer(0.3, lambda: emu.disconnect(0.25))
    try:
        with SessionWriter(folder, meta, section(SessionConfig, "session")) as w:
            timer.start()
            assert play_schedule(bench, w, q) == steps
    finally:
        timer.cancel()
        bench.close(return_home=False)
    events = [json.loads(line) for line in (folder / "events.jsonl").read_text().splitlines()]
    gaps = [e["details"] for e in events if e["kind"] == "gap" and e["details"].get("what") == "serial_link"]
    assert len(gaps) == 1 and gaps[0]["duration_s"] > 0.2
    import pandas as pd

    cmds = pd.read_parquet(folder / "commands.parquet")
    assert cmds["step"].tolist() == list(range(steps)), "no command lost across the outage"


def test_camera_loss_holds_then_faults(tmp_path: Path) -> None:
    cam = ManualCamera(fps=30.0)
    bench = _bench(tmp_path, cam, camera=dataclasses.replace(CFG.camera, lost_after_s=0.1, abort_after_s=0.5))
    try:
        q = bench.last_command
        for _ in range(5):
            cam.shoot()
            q = q + 1.0
            bench.send_command(q)
            bench.wait_next_step()
        moving = bench.last_command.copy()
        held = None
        with pytest.raises(BenchFault, match="camera lost"):
            for _ in range(200):  # no more frames
                bench.send_command(bench.last_command + 1.0)
                bench.wait_next_step()
                if bench.holds and held is None:
                    held = bench.last_command.copy()
        assert held is not None and np.allclose(bench.last_command, held)
        assert np.max(held - moving) <= 0.1 * CFG.control_hz * ROBOT.rate_limit_mm + 1e-9
        kinds = [(e.kind, e.details.get("what")) for e in bench.pop_events()]
        assert ("fault", "camera") in kinds
    finally:
        bench.close(return_home=False)


def test_estop_holds_then_slow_return_home(tmp_path: Path) -> None:
    bench = _bench(tmp_path, time_scale=8.0)
    emu = bench.emu  # type: ignore[attr-defined]
    try:
        bench.send_command(bench.last_command + 1.0)
        emu.press_estop()
        with pytest.raises(EStop):
            bench.send_command(bench.last_command + 1.0)
        assert any(e.kind == "estop" for e in bench.pop_events())
        bench.close()  # clears the latch, returns home at return_speed_mm_s
        assert np.allclose(emu.target_mm, bench.home, atol=0.03)
        assert not emu.estopped
    finally:
        bench.close()


def test_plant_backed_rig_truth_and_commands(tmp_path: Path) -> None:
    """The twin's plant behind the emulator: commands move it; truth is its node poses."""
    from robot.bench.emulated import EmulatedRig

    rig = EmulatedRig(P, CFG.emulator, CFG.watchdog_ms, with_camera=False, time_scale=2.0)
    try:
        link = SerialLink(CFG.serial(rig.port), clock=rig.clock)
        link.open()
        ctrl = ServoController(link, NR)
        cal = calibrate_at_reference(ctrl, CFG.counts_per_mm, CFG.reference_mm)
        bench = SerialBench(ROBOT, CFG, ctrl, cal, None, rig.clock, rig, "sim")
        p0 = bench.truth()
        for _ in range(25):
            bench.send_command(bench.last_command + 1.5)
            bench.wait_next_step()
        p1 = bench.truth()
        assert p0.shape == (ROBOT.n_segments + 1, 3)
        assert p1[-1, 1] > p0[-1, 1] + 10.0  # the straight robot grew along +y
        assert np.allclose(bench.measured_positions(), bench.last_command, atol=5.0)  # servo lag (E6)
        assert bench.session_metadata()["sim"]["emulator"] is True
        bench.close(return_home=False)
    finally:
        rig.stop()
