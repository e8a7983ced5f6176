"""The firmware emulator on its own: real tty, NACKs, duplicate cache, limits, plant backend."""

from __future__ import annotations

import dataclasses
import os
import termios
import time

import numpy as np
import pytest
import serial

from robot.bench.serial import BenchConfig
from robot.motors import protocol as P
from robot.motors.emulator import FirmwareConfig, FirmwareEmulator, IdealServos
from robot.motors.servo_controller import ServoController
from robot.motors.transport import NackError, SerialLink
from tests.fixtures.params import fixture_root, section

LINK = section(BenchConfig, "bench").serial()  # the link settings of the test params

NR = 4


@pytest.fixture
def emu():
    with FirmwareEmulator(NR, IdealServos(NR), section(FirmwareConfig, "bench.emulator.firmware"), seed=2) as e:
        yield e


def _raw(emu: FirmwareEmulator) -> serial.Serial:
    return serial.Serial(emu.port, 1_000_000, timeout=0.2)


def _exchange(ser: serial.Serial, frame: bytes) -> list[P.Packet | P.BadFrame]:
    ser.write(frame)
    parser, out, t_end = P.FrameParser(), [], time.monotonic() + 0.5
    while not out and time.monotonic() < t_end:
        out += parser.feed(ser.read(max(1, ser.in_waiting)))
    return out


def test_port_is_a_raw_tty(emu: FirmwareEmulator) -> None:
    fd = os.open(emu.port, os.O_RDWR | os.O_NOCTTY)
    try:
        assert os.isatty(fd)
        lflag = termios.tcgetattr(fd)[3]
        assert not lflag & (termios.ECHO | termios.ICANON)
    finally:
        os.close(fd)


def test_nacks(emu: FirmwareEmulator) -> None:
    with _raw(emu) as ser:
        (r,) = _exchange(ser, P.encode(1, P.Cmd.SET_TARGETS, b"\x00" * 3))
        assert r.is_nack and r.nack_info() == (P.Cmd.SET_TARGETS, P.Err.BAD_LENGTH)
        (r,) = _exchange(ser, P.encode(2, 0x42))
        assert r.nack_info() == (0x42, P.Err.UNKNOWN_CMD)
        (r,) = _exchange(ser, P.encode(3, P.Cmd.SET_WATCHDOG, (5).to_bytes(2, "little")))
        assert r.nack_info() == (P.Cmd.SET_WATCHDOG, P.Err.BAD_VALUE)
        bad = bytearray(P.encode(4, P.Cmd.PING, b"x"))
        bad[-1] ^= 0xFF
        (r,) = _exchange(ser, bytes(bad))
        assert r.seq == 4 and r.nack_info()[1] == P.Err.BAD_CRC


def test_duplicate_frame_answered_from_cache_not_executed_twice(emu: FirmwareEmulator) -> None:
    frame = P.encode(9, P.Cmd.SET_TARGETS, P.pack_counts(emu.true_offsets + 1000))
    with _raw(emu) as ser:
        (a,) = _exchange(ser, frame)
        (b,) = _exchange(ser, frame)
    assert a.cmd == b.cmd == (P.Cmd.SET_TARGETS | P.ACK_BIT) and a.payload == b.payload
    assert emu.stats.set_targets == 1 and emu.stats.duplicates == 1


def test_limits_clamp_and_flag(emu: FirmwareEmulator) -> None:
    link = SerialLink(dataclasses.replace(LINK, port=emu.port, timeout_s=0.05))
    link.open()
    ctrl = ServoController(link, NR)
    lo = emu.true_offsets + emu.true_scale * 20.0
    hi = emu.true_offsets + emu.true_scale * 100.0
    ctrl.set_limits(lo, hi)
    ctrl.set_targets(emu.true_offsets + emu.true_scale * 150.0)
    assert np.allclose(emu.target_mm, 100.0, atol=0.03)
    assert ctrl.read_state().status & P.Status.LIMITED
    with pytest.raises(NackError, match="BAD_VALUE"):
        ctrl.set_limits(hi, lo)
    link.close()


def test_plant_backend_moves_the_twin() -> None:
    from robot.bench.emulated import EmulatedRig

    p = fixture_root()
    cfg = p.bench
    rig = EmulatedRig(p, cfg.emulator, cfg.watchdog_ms, with_camera=False)
    try:
        emu = rig.emulator
        n = emu.n_racks
        link = SerialLink(dataclasses.replace(LINK, port=emu.port, timeout_s=0.05), clock=rig.clock)
        link.open()
        ctrl = ServoController(link, n)
        p0 = emu.node_poses()
        q = np.full(n, emu.cfg.power_up_mm)
        q[0::2] += 3.0  # left racks longer: every segment bends the same way
        for _ in range(20):
            ctrl.set_targets(np.rint(emu.true_offsets + emu.true_scale * q))
            time.sleep(0.02)
        p1 = emu.node_poses()
        assert p0.shape == (n // 2 + 1, 3) and abs(p1[-1, 2] - p0[-1, 2]) > 0.05
        link.close()
    finally:
        rig.stop()
