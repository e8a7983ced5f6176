"""Bench safety under faults (issue 17), through the firmware emulator on a pty and real session files.

Every test drives real protocol bytes: pyserial → pty → :class:`FirmwareEmulator`, and the
recording goes through the one recording loop (:func:`robot.data.recording.record_on_bench`)
into a real session folder. The fault matrix at the end fixes, for every way a recording can
end, what the session says, where the robot ends up and the exit code.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import signal
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.polynomial import polynomial as npoly

from robot.bench.base import BenchFault
from robot.bench.serial import BenchConfig, SerialBench, bench_config
from robot.cameras.base import Camera
from robot.clock import ScaledClock
from robot.config import ParamsError, camera_config, robot_config
from robot.data.recording import record_on_bench
from robot.motors.calibration import ServoCalibration, calibrate_at_reference
from robot.motors.emulator import FirmwareConfig, FirmwareEmulator, IdealServos
from robot.motors.servo_controller import ServoController
from robot.motors.transport import LinkError, SerialLink
from robot.session import SessionConfig
from tests.fixtures.emulator_rig import EmulatorRig
from tests.fixtures.manual_camera import ManualCamera
from tests.fixtures.params import fixture_params, fixture_root, section

LINK = section(BenchConfig, "bench").serial()  # the link settings of the test params

PARAMS = fixture_params()
ROBOT = robot_config(PARAMS)
CFG = bench_config(PARAMS)
NR = 2 * ROBOT.n_segments
CAM = camera_config(PARAMS)  # the manual camera's frames are of the params' size
PAST_MM = 9.0  # how far a boundary probe may sit past a coupling bound (issue 17, finding 1)


def _bench(tmp_path: Path, time_scale: float = 8.0, fw: FirmwareConfig | None = None,
           cam: Camera | None = None, offset_shift_mm: float = 0.0, **cfg_kw: Any) -> SerialBench:
    """A SerialBench on an emulator (ideal servos) over pyserial, calibrated in the reference pose
    (``offset_shift_mm``: a calibration whose offsets are that far off, as another controller's file)."""
    clock = ScaledClock(time_scale)
    if cam is not None:
        cam.clock = clock
    emu = FirmwareEmulator(NR, IdealServos(NR, tau_s=0.01, rate_mm_s=300.0),
                           fw or section(FirmwareConfig, "bench.emulator.firmware"), clock=clock, seed=5).start()
    cfg = dataclasses.replace(CFG, **{"return_speed_mm_s": 40.0, **cfg_kw})
    link = SerialLink(cfg.serial(emu.port), clock=clock)
    link.open()
    ctrl = ServoController(link, NR)
    cal = calibrate_at_reference(ctrl, CFG.counts_per_mm, CFG.reference_mm)
    shift = np.asarray(cal.counts_per_mm) * offset_shift_mm
    cal = dataclasses.replace(cal, offset_counts=(np.asarray(cal.offset_counts) + shift).tolist())
    cal.save(tmp_path / "cal.json")

    bench = SerialBench(ROBOT, cfg, ctrl, ServoCalibration.load(tmp_path / "cal.json", NR), cam, clock,
                        EmulatorRig(emu))
    bench.emu = emu  # type: ignore[attr-defined]
    return bench


def _probe_schedule(home: np.ndarray, hold_out: int = 30) -> tuple[np.ndarray, np.ndarray, int]:
    """Home for 5 steps, then segment 1's left rack out to PAST_MM past f_max at the rate limit, then hold.

    Returns (q, beyond_bounds flags, first step past the bound)."""
    from robot.kinematics import RackBounds

    b = RackBounds.from_config(ROBOT)
    target = home.copy()
    target[0] = npoly.polyval(home[1], b.f_max[0]) + PAST_MM
    assert ROBOT.rack_min_mm < target[0] < ROBOT.rack_max_mm, "the probe must stay inside the rack range"
    n_ramp = int(np.ceil(np.max(np.abs(target - home)) / ROBOT.rate_limit_mm))
    ramp = home + (target - home) * np.linspace(0, 1, n_ramp + 1)[1:, None]
    q = np.vstack([np.repeat(home[None], 5, 0), ramp, np.repeat(target[None], hold_out, 0)])
    beyond = np.r_[np.zeros(5, bool), np.ones(n_ramp + hold_out, bool)]
    first_out = 5 + int(np.argmax(~b.is_feasible(ramp)))
    return q, beyond, first_out


def _drive_past_the_bound(bench: SerialBench) -> None:
    """Play :func:`_probe_schedule` from home: the robot ends PAST_MM past segment 1's f_max."""
    q, beyond, _ = _probe_schedule(bench.home)
    for qk, bk in zip(q, beyond):
        bench.send_command(qk, beyond_bounds=bool(bk))
        bench.wait_next_step()


def _events(folder: Path) -> list[dict]:
    return [json.loads(x) for x in (folder / "events.jsonl").read_text().splitlines()]


# --------------------------------------------------------------------------- finding 1: the way home


def test_stop_past_a_coupling_bound_goes_back_inside_then_home(tmp_path: Path) -> None:
    """A boundary probe leaves the robot past f_max; close() must retrace into the bounds and get home."""
    bench = _bench(tmp_path)
    emu = bench.emu  # type: ignore[attr-defined]
    sent: list[np.ndarray] = []
    transmit = bench._transmit
    bench._transmit = lambda q: (sent.append(np.array(q)), transmit(q))[1]  # type: ignore[method-assign]
    try:
        _drive_past_the_bound(bench)
        out = bench.last_command
        assert not bench.bounds.is_feasible(out), "the probe did not get past the bound"
        assert -bench.bounds.margins(out).min() > PAST_MM - 0.5
        n_out = len(sent)
        bench.close()
        assert np.allclose(emu.target_mm, bench.home, atol=0.05), "the robot is not home"
        assert bench.home_reached is True
        back = np.array(sent[n_out:])
        assert np.all(back >= ROBOT.rack_min_mm) and np.all(back <= ROBOT.rack_max_mm)
        steps = np.abs(np.diff(np.vstack([out, back]), axis=0)).max(1)
        assert steps.max() <= ROBOT.rate_limit_mm + 1e-9
        violation = np.maximum(0.0, -bench.bounds.margins(back).min(1))
        assert np.all(np.diff(violation) <= 1e-6), "the way back went further past the bound"
        kinds = [(e.kind, e.details.get("what"), e.details.get("via")) for e in bench.pop_events()]
        assert ("note", "back_inside", "retrace") in kinds and ("note", "home", None) in kinds
    finally:
        bench.close(return_home=False)


def test_start_outside_the_bounds_takes_the_nearest_way_in(tmp_path: Path) -> None:
    """No recorded way back (the robot was left past a bound before connect): nearest feasible pose, then home."""
    bench = _bench(tmp_path)
    emu = bench.emu  # type: ignore[attr-defined]
    try:
        _drive_past_the_bound(bench)
        bench._path = []  # as after a reconnect: no history  # noqa: SLF001
        bench.close()
        assert np.allclose(emu.target_mm, bench.home, atol=0.05) and bench.home_reached is True
        assert ("note", "back_inside", "nearest") in [(e.kind, e.details.get("what"), e.details.get("via"))
                                                       for e in bench.pop_events()]
    finally:
        bench.close(return_home=False)


def test_no_way_home_holds_logs_a_fault_and_says_so(tmp_path: Path) -> None:
    """The link dies for good while past the bound: no "complete", home_reached False, a fault event."""
    bench = _bench(tmp_path, reconnect_timeout_s=0.3)
    emu = bench.emu  # type: ignore[attr-defined]
    try:
        _drive_past_the_bound(bench)
        emu.disconnect(30.0)
        bench.close()
        assert bench.home_reached is False
        faults = [e.details for e in bench.pop_events() if e.kind == "fault" and e.details.get("what") == "return_home"]
        assert faults and "NOT home" in faults[-1]["reason"]
    finally:
        bench.close(return_home=False)


# --------------------------------------------------------------------------- finding 4: controller reset


def test_controller_reset_is_logged_and_the_setup_re_sent(tmp_path: Path) -> None:
    fw = dataclasses.replace(section(FirmwareConfig, "bench.emulator.firmware"), watchdog_ms=1000)  # the reset controller's default differs from the host's
    bench = _bench(tmp_path, fw=fw)
    emu = bench.emu  # type: ignore[attr-defined]
    try:
        assert emu.watchdog_ms == CFG.watchdog_ms
        lo0 = emu.limits_lo.copy()
        for _ in range(5):
            bench.send_command(bench.last_command + 1.0)
            bench.wait_next_step()
        emu.power_cycle()
        assert emu.watchdog_ms == 1000 and not np.all(np.isfinite(emu.limits_lo) & (emu.limits_lo == lo0))
        bench.send_command(bench.last_command + 1.0)
        assert emu.watchdog_ms == CFG.watchdog_ms and np.array_equal(emu.limits_lo, lo0) and not emu.booted
        whats = [(e.kind, e.details.get("what")) for e in bench.pop_events()]
        assert ("fault", "controller_reset") in whats and ("note", "controller_reset") in whats
        assert bench.resets == 1
        before = bench.last_command
        bench.send_command(before + 1.0)  # moving again, rate-limited from where the reset left it
        assert np.max(np.abs(bench.last_command - before)) <= ROBOT.rate_limit_mm + 1e-9
    finally:
        bench.close(return_home=False)


def test_controller_reset_with_lost_calibration_stops_everything(tmp_path: Path) -> None:
    bench = _bench(tmp_path)
    emu = bench.emu  # type: ignore[attr-defined]
    try:
        bench.send_command(bench.last_command + 1.0)
        emu.power_cycle()
        emu.true_offsets = emu.true_offsets + 500.0  # the encoders came back with other offsets (~12 mm)
        with pytest.raises(BenchFault, match="calibration"):
            bench.send_command(bench.last_command + 1.0)
        with pytest.raises(BenchFault, match="calibration"):
            bench.send_command(bench.last_command)
        n = emu.stats.set_targets
        bench.close()
        assert bench.home_reached is False and emu.stats.set_targets == n, "moved on a lost calibration"
    finally:
        bench.close(return_home=False)


# --------------------------------------------------------------------------- finding 5: the link timeout


def test_link_timeout_is_the_measured_one() -> None:
    """The live params.yaml's bench.timeout_s is the value measured in docs/bench.md (20 ms gave spurious
    timeouts), and the link uses it."""
    from robot.config import load_params, repo_root

    live = bench_config(load_params(repo_root() / "params.yaml"))
    assert live.timeout_s >= 0.1 and live.serial().timeout_s == live.timeout_s


@pytest.mark.slow
def test_ten_thousand_clean_requests_no_spurious_fault() -> None:
    n = 10_000
    with FirmwareEmulator(NR, IdealServos(NR), section(FirmwareConfig, "bench.emulator.firmware")) as emu:
        link = SerialLink(CFG.serial(emu.port))
        link.open()
        ctrl = ServoController(link, NR)
        base = emu.true_offsets + emu.true_scale * CFG.reference_mm
        rng = np.random.default_rng(0)
        try:
            for _ in range(n):
                ctrl.set_targets(base + rng.integers(-40, 40, NR))
        finally:
            link.close()
        # zero faults: every request answered (a LinkError would have ended the loop), each executed once
        assert link.stats.requests == n and emu.stats.set_targets == n
        # a timeout is retried, never a fault; at 20 ms 0.7-4.5 % of requests timed out (FACTS.md) —
        # at the measured timeout a rare scheduling stall of this shared machine may still cost a retry
        assert link.stats.timeouts <= link.stats.retries and link.stats.timeouts < 0.007 * n, link.stats.as_dict()


# --------------------------------------------------------------------------- finding 7: port URL, params ranges


def test_unknown_port_url_is_a_clear_link_error() -> None:
    link = SerialLink(dataclasses.replace(LINK, port="foo://nowhere"))
    with pytest.raises(LinkError, match="foo://nowhere"):
        link.open()


def test_robot_check_with_a_foo_port_says_so(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from robot.cli import main

    bench = _bench(tmp_path)
    bench.close(return_home=False)
    assert main(["check", "--bench", "serial", "--port", "foo://x", "--calibration", str(tmp_path / "cal.json"),
                 "--no-camera"]) == 1
    out = capsys.readouterr().out
    assert "foo://x" in out and "Traceback" not in out


@pytest.mark.parametrize("key,value,match", [
    ("fidelity.n_configs", -5, "fidelity.n_configs"),
    ("fidelity.n_configs", 0, "fidelity.n_configs"),
    ("fidelity.fd_step_mm", 0.0, "fidelity.fd_step_mm"),
    ("fidelity.headroom.n_targets", -3, "fidelity.headroom"),
    ("fidelity.headroom.steady_window", 0, "fidelity.headroom.steady_window"),
    ("bench.timeout_s", 0.0, "bench.timeout_s: "),
    ("bench.reset_tolerance_mm", 0.0, "bench.reset_tolerance_mm: must be > 0"),
    ("bench.emulator.time_scale", -1.0, "bench.emulator.time_scale: "),
    ("bench.camera.lost_after_s", 0.0, "bench.camera.lost_after_s: "),
    ("bench.emulator.firmware.physics_hz", 0.0, "bench.emulator.firmware.physics_hz: "),
    ("bench.emulator.firmware.faults.drop_rx", 1.5, "bench.emulator.firmware.faults.drop_rx"),
])
def test_params_out_of_range_name_the_key(key: str, value: Any, match: str) -> None:
    import copy

    from robot.sim.fidelity import fidelity_config

    p = copy.deepcopy(PARAMS)
    node = p
    *path, last = key.split(".")
    for k in path:
        node = node.setdefault(k, {})
    node[last] = value
    loader = fidelity_config if key.startswith("fidelity") else bench_config
    with pytest.raises(ParamsError, match=re.escape(match)):
        loader(p)


# --------------------------------------------------------------------------- finding 3: record's inputs


def _params_file(tmp_path: Path, edit: Any) -> str:
    import copy

    import yaml

    p = copy.deepcopy(PARAMS)
    edit(p)
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(p, sort_keys=False))
    return str(path)


def test_record_refuses_a_bad_session_section(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`session.video_codec: H264` used to record MJPG and exit 0."""
    from robot.cli import main

    params = _params_file(tmp_path, lambda p: p["session"].update(video_codec="H264"))
    rc = main(["record", "--bench", "emulator", "--duration", "1", "--params", params, "--out", str(tmp_path / "s")])
    assert rc == 2 and "session.video_codec" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


def test_check_refuses_a_bad_vision_section(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from robot.cli import main

    params = _params_file(tmp_path, lambda p: p["vision"].update(no_such_knob=1))
    assert main(["check", "--bench", "emulator", "--params", params]) == 2
    assert "vision.no_such_knob" in capsys.readouterr().err


@pytest.mark.parametrize("duration", ["0", "-1", "nan"])
def test_record_duration_must_be_positive(duration: str, capsys: pytest.CaptureFixture[str]) -> None:
    from robot.cli import main

    with pytest.raises(SystemExit) as ex:
        main(["record", "--bench", "emulator", "--duration", duration])
    assert ex.value.code == 2 and "--duration" in capsys.readouterr().err


# --------------------------------------------------------------------------- the fault matrix


class _Inject:
    """The bench, with one fault injected at one step of the schedule (everything else passes through)."""

    def __init__(self, bench: SerialBench, at_step: int, fault: str) -> None:
        self._b, self._at, self._fault, self._k = bench, at_step, fault, 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self._b, name)

    def send_command(self, q: np.ndarray, beyond_bounds: bool = False) -> None:
        k, self._k = self._k, self._k + 1
        cam = self._b.camera
        if isinstance(cam, ManualCamera) and not (self._fault == "camera_lost" and k >= self._at):
            cam.shoot()
        if k == self._at:
            emu = self._b.emu  # type: ignore[attr-defined]
            f = self._fault
            if f.startswith("SIG"):
                os.kill(os.getpid(), getattr(signal, f))  # a real signal, handled in this (main) thread
            elif f == "exception":
                raise RuntimeError("injected bug in the recording loop")
            elif f == "estop":
                emu.press_estop()
            elif f == "link_lost":
                emu.disconnect(30.0)
            elif f == "controller_reset":
                emu.power_cycle()
            elif f == "calibration_lost":
                emu.power_cycle()
                emu.true_offsets = emu.true_offsets + 500.0
        self._b.send_command(q, beyond_bounds=beyond_bounds)


# fault -> (ended, complete, home reached, exit code)
MATRIX = {
    "none": ("done", True, True, 0),
    "SIGINT": ("signal", False, True, 128 + signal.SIGINT),
    "SIGTERM": ("signal", False, True, 128 + signal.SIGTERM),
    "SIGHUP": ("signal", False, True, 128 + signal.SIGHUP),
    "exception": ("error", False, True, 2),
    "estop": ("fault", False, True, 2),
    "controller_reset": ("done", True, True, 0),
    "calibration_lost": ("fault", False, False, 2),
    "link_lost": ("fault", False, False, 2),
    "camera_lost": ("fault", False, True, 2),
}


@pytest.mark.parametrize("fault", list(MATRIX))
def test_fault_matrix(fault: str, tmp_path: Path) -> None:
    """Each fault hits while a boundary probe has the robot past a coupling bound."""
    from robot.session import read_session, session_meta

    ended, complete, home, code = MATRIX[fault]
    lost = dataclasses.replace(CFG.camera, lost_after_s=0.1, abort_after_s=0.3)
    bench = _bench(tmp_path, reconnect_timeout_s=0.3, cam=ManualCamera(CFG.control_hz, shape=(CAM.height, CAM.width)), camera=lost)
    emu = bench.emu  # type: ignore[attr-defined]
    q, beyond, first_out = _probe_schedule(bench.home)
    meta = session_meta(ROBOT, camera_config(PARAMS), "bench", CFG.control_hz, "fault-matrix")
    folder = tmp_path / "session"
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    try:
        res = record_on_bench(_Inject(bench, first_out + 3, fault), folder, meta, section(SessionConfig, "session"), q, beyond)
    finally:
        bench.close(return_home=False)
    assert {s: signal.getsignal(s) for s in old} == old, "signal handlers not restored"
    assert (res.ended, res.complete, res.home_reached, res.exit_code) == (ended, complete, home, code), res
    if home:
        assert np.allclose(emu.target_mm, bench.home, atol=0.05), "the robot is not home"
    session = json.loads((folder / "session.json").read_text())
    assert session["complete"] is complete
    events = _events(folder)
    (end,) = [e["details"] for e in events if e["kind"] == "note" and e["details"].get("what") == "end"]
    assert end["ended"] == ended and end["complete"] is complete and end["reason"] and end["exit"] == code
    kinds = [(e["kind"], e["details"].get("what")) for e in events]
    if fault.startswith("SIG"):
        (stop,) = [e["details"] for e in events if e["kind"] == "estop"]
        assert stop["signal"] == fault
    if ended != "done" and home:
        assert ("note", "back_inside") in kinds and ("note", "home") in kinds
    if not home:
        assert ("fault", "return_home") in kinds
    if fault.startswith("controller_reset") or fault == "calibration_lost":
        assert ("fault", "controller_reset") in kinds
    if fault == "camera_lost":
        assert ("fault", "camera") in kinds and "camera lost" in end["reason"]
    s = read_session(folder)  # the session is readable however it ended
    assert len(s.commands) == end["steps"] and end["steps"] >= first_out + (fault != "exception" and 3)


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_second_signal_on_the_way_home_stops_at_once(sig: str, tmp_path: Path) -> None:
    """A stop signal ends the recording; a second one during the way home (mid-retrace, past the bound)
    stops that too: the servos hold (watchdog), the session says "not home" with a `fault return_home`
    event naming the second stop (issue 29 §7: there was none), nothing hangs."""
    from robot.session import read_session, session_meta

    bench = _bench(tmp_path, time_scale=2.0, return_speed_mm_s=5.0)
    q, beyond, first_out = _probe_schedule(bench.home)
    wait = bench.wait_next_step
    state = {"stopped": False, "ticks": 0}

    def wait_then_second_signal() -> int:
        if state["stopped"]:
            state["ticks"] += 1
            if state["ticks"] == 5:
                os.kill(os.getpid(), getattr(signal, sig))
        return wait()

    bench.wait_next_step = wait_then_second_signal  # type: ignore[method-assign]
    hold = bench.hold
    bench.hold = lambda: (state.update(stopped=True), hold())[1]  # type: ignore[method-assign]
    meta = session_meta(ROBOT, camera_config(PARAMS), "bench", CFG.control_hz, "second-signal")
    try:
        res = record_on_bench(_Inject(bench, first_out + 3, sig), tmp_path / "s", meta, section(SessionConfig, "session"), q, beyond)
    finally:
        bench.close(return_home=False)
    assert (res.ended, res.home_reached, res.complete, res.exit_code) == ("signal", False, False, 2)
    assert not bench.bounds.is_feasible(bench.last_command), "it should have stopped on the way back"
    events = _events(tmp_path / "s")
    end = [e["details"] for e in events if e["details"].get("what") == "end"]
    assert end and end[0]["home_reached"] is False
    (cut,) = [e["details"] for e in events if e["kind"] == "fault" and e["details"].get("what") == "return_home"]
    assert cut["reason"].startswith("NOT home") and f"second stop ({sig})" in cut["reason"]
    assert len(read_session(tmp_path / "s").commands) == res.steps


def test_calibrate_servos_with_a_foo_port_says_so(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from robot.cli import main

    assert main(["calibrate-servos", "--port", "foo://x", "--calibration", str(tmp_path / "c.json")]) == 1
    assert "foo://x" in capsys.readouterr().err and not (tmp_path / "c.json").exists()


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM", "SIGHUP"])
def test_stop_signals_become_operator_stop(sig: str) -> None:
    """What `robot bench-eval` runs under: each stop signal is an OperatorStop (a KeyboardInterrupt)."""
    from robot.bench.signals import OperatorStop, stops_on_signals

    before = signal.getsignal(getattr(signal, sig))

    @stops_on_signals
    def command() -> int:
        os.kill(os.getpid(), getattr(signal, sig))
        return 0

    with pytest.raises(KeyboardInterrupt) as ex:
        command()
    assert isinstance(ex.value, OperatorStop) and ex.value.name == sig
    assert ex.value.exit_code == 128 + getattr(signal, sig)
    assert signal.getsignal(getattr(signal, sig)) == before


# --------------------------------------------------------------------------- issue 29: the third pass


def test_rejected_calibration_moves_nothing(tmp_path: Path) -> None:
    """§1: with another controller's calibration (readings at -0.2 mm) `robot check` failed, yet `robot record`
    ran a whole session with jams. The bench itself now refuses: not one SET_TARGETS reaches the controller."""
    from robot.bench.preflight import failed, preflight
    from robot.bench.serial import CalibrationRejected
    from robot.session import session_meta

    bench = _bench(tmp_path, offset_shift_mm=70.2)
    emu = bench.emu  # type: ignore[attr-defined]
    try:
        assert bench.calibration_rejected and "-0.2" in bench.calibration_rejected
        (bad,) = failed(preflight(bench, fixture_root(PARAMS)))  # robot check: the same rule, the same words
        assert bad.message == bench.calibration_rejected and "outside the rack range" in bad.message
        with pytest.raises(CalibrationRejected, match="refusing to move"):
            bench.send_command(bench.home)
        q, beyond, _ = _probe_schedule(bench.home)
        meta = session_meta(ROBOT, camera_config(PARAMS), "bench", CFG.control_hz, "rejected")
        res = record_on_bench(bench, tmp_path / "s", meta, section(SessionConfig, "session"), q, beyond)
    finally:
        bench.close(return_home=False)
    assert (res.ended, res.complete, res.steps, res.exit_code) == ("fault", False, 0, 2)
    assert "refusing to move" in res.reason
    assert emu.stats.set_targets == 0, "a command reached the controller"
    kinds = [(e["kind"], e["details"].get("what")) for e in _events(tmp_path / "s")]
    assert ("fault", "calibration") in kinds and ("fault", "return_home") in kinds


def _cli_params(tmp_path: Path) -> str:
    """The fixture params with a quick return home, as a file for `--params`."""
    return _params_file(tmp_path, lambda p: p["bench"].update(return_speed_mm_s=75.0))


class _RigSpy:
    """Counts the SET_TARGETS every emulated rig of a CLI call executed (read when the rig stops)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        from robot.bench.emulated import EmulatedRig

        self.set_targets: list[int] = []
        stop = EmulatedRig.stop

        def spy(rig: EmulatedRig) -> None:
            self.set_targets.append(rig.emulator.stats.set_targets)
            stop(rig)

        monkeypatch.setattr(EmulatedRig, "stop", spy)


def test_record_runs_the_checks_first_and_moves_nothing_on_a_rejected_calibration(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """§1 through the CLI: `robot record` runs the `robot check` list before anything moves (exit 1)."""
    from robot.cli import main

    params, cal = _cli_params(tmp_path), tmp_path / "cal.json"
    assert main(["calibrate-servos", "--bench", "emulator", "--params", params, "--calibration", str(cal)]) == 0
    d = json.loads(cal.read_text())
    d["offset_counts"] = [o + k * 70.2 for o, k in zip(d["offset_counts"], d["counts_per_mm"])]
    cal.write_text(json.dumps(d))  # a calibration from another controller: readings at -0.2 mm
    capsys.readouterr()
    spy = _RigSpy(monkeypatch)
    assert main(["check", "--bench", "emulator", "--params", params, "--calibration", str(cal), "--no-camera"]) == 1
    assert "[FAIL] servo calibration" in capsys.readouterr().out
    rc = main(["record", "--bench", "emulator", "--params", params, "--calibration", str(cal), "--duration", "1",
               "--out", str(tmp_path / "sessions"), "--no-progress"])
    captured = capsys.readouterr()
    assert rc == 1, captured
    assert "[FAIL] servo calibration" in captured.out and "refusing to move" in captured.err
    assert "outside the rack range" in captured.err and "Traceback" not in captured.err
    assert not (tmp_path / "sessions").exists(), "no session for a recording that never started"
    assert spy.set_targets == [0, 0], "a command reached the controller"


def test_stop_during_the_checks_moves_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    """A stop signal while `robot record` runs the checks: the bench closes, exit 128 + signum, no session."""
    import robot.bench.preflight as pf
    from robot.cli import main

    params, cal = _cli_params(tmp_path), tmp_path / "cal.json"
    assert main(["calibrate-servos", "--bench", "emulator", "--params", params, "--calibration", str(cal)]) == 0
    checks = pf.preflight

    def stopped(*a: Any, **k: Any) -> Any:
        os.kill(os.getpid(), signal.SIGTERM)
        return checks(*a, **k)

    monkeypatch.setattr(pf, "preflight", stopped)
    spy = _RigSpy(monkeypatch)
    rc = main(["record", "--bench", "emulator", "--params", params, "--calibration", str(cal), "--duration", "1",
               "--out", str(tmp_path / "sessions"), "--no-progress"])
    assert rc == 128 + signal.SIGTERM and "before anything moved" in capsys.readouterr().err
    assert not (tmp_path / "sessions").exists() and spy.set_targets == [0]


def test_stop_on_the_way_to_the_start_pose(tmp_path: Path) -> None:
    """A stop signal before the schedule starts (the move to its first pose): hold, home, not complete."""
    from robot.session import read_session, session_meta

    bench = _bench(tmp_path)
    q, beyond, _ = _probe_schedule(bench.home)
    start = q.copy()
    start[:, 2] += 20.0  # the first pose is 20 mm away: the move to it takes several ticks
    wait, state = bench.wait_next_step, {"ticks": 0}

    def wait_then_signal() -> int:
        state["ticks"] += 1
        if state["ticks"] == 3:
            os.kill(os.getpid(), signal.SIGINT)
        return wait()

    bench.wait_next_step = wait_then_signal  # type: ignore[method-assign]
    meta = session_meta(ROBOT, camera_config(PARAMS), "bench", CFG.control_hz, "start-stop")
    try:
        res = record_on_bench(bench, tmp_path / "s", meta, section(SessionConfig, "session"), start, beyond)
    finally:
        bench.close(return_home=False)
    assert (res.ended, res.complete, res.home_reached, res.steps) == ("signal", False, True, 0)
    assert res.exit_code == 128 + signal.SIGINT
    assert np.allclose(bench.emu.target_mm, bench.home, atol=0.05)  # type: ignore[attr-defined]
    assert len(read_session(tmp_path / "s").commands) == 0


class _Stall(_Inject):
    """The host stalls once (a loaded machine, a GC pause) for longer than the firmware watchdog."""

    def __init__(self, bench: SerialBench, at_step: int, wall_s: float) -> None:
        super().__init__(bench, at_step, "none")
        self._wall_s = wall_s

    def send_command(self, q: np.ndarray, beyond_bounds: bool = False) -> None:
        import time

        if self._k == self._at:
            time.sleep(self._wall_s)
        super().send_command(q, beyond_bounds)


def test_watchdog_holds_and_overruns_are_events_and_in_the_summary(tmp_path: Path) -> None:
    """§6: the firmware cleared WATCHDOG_HOLD before answering the next SET_TARGETS, so no recording ever
    showed a watchdog trip; control-loop overruns were no events either. Both are now, with counts in the
    end event and in session.json's summary."""
    from robot.session import read_session, session_meta

    bench = _bench(tmp_path, time_scale=1.0)
    emu = bench.emu  # type: ignore[attr-defined]
    q, beyond, _ = _probe_schedule(bench.home)
    meta = session_meta(ROBOT, camera_config(PARAMS), "bench", CFG.control_hz, "stall")
    try:
        res = record_on_bench(_Stall(bench, 8, wall_s=3 * CFG.watchdog_ms / 1000), tmp_path / "s", meta,
                              section(SessionConfig, "session"), q, beyond)
    finally:
        bench.close(return_home=False)
    assert res.complete and emu.stats.watchdog_trips >= 1
    events = _events(tmp_path / "s")
    trips = [e["details"] for e in events if e["kind"] == "fault" and e["details"].get("what") == "watchdog"]
    overruns = [e["details"] for e in events if e["kind"] == "note" and e["details"].get("what") == "overrun"]
    assert trips and all(f"{CFG.watchdog_ms} ms" in t["reason"] for t in trips)
    assert overruns and all(o["missed_steps"] >= 1 for o in overruns)
    (end,) = [e["details"] for e in events if e["details"].get("what") == "end"]
    assert end["watchdog_holds"] == len(trips) and end["overruns"] == sum(o["missed_steps"] for o in overruns)
    summary = read_session(tmp_path / "s").meta["summary"]
    assert summary["watchdog_holds"] == len(trips) and summary["overruns"] == end["overruns"]


def test_a_killed_recorders_emulator_folder_is_removed(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """§8: a recorder killed with SIGKILL left its /tmp/robot-emu-* folder behind; the next emulator removes
    the folders of emulators whose process is gone (and only those)."""
    import subprocess
    import sys
    import tempfile

    monkeypatch.setenv("TMPDIR", str(tmp_path))
    monkeypatch.setattr(tempfile, "tempdir", None)  # re-read TMPDIR
    code = ("from robot.motors.emulator import FirmwareEmulator, IdealServos\n"
            "from tests.fixtures.params import section\nfrom robot.motors.emulator import FirmwareConfig\n"
            "import time\ne = FirmwareEmulator(10, IdealServos(10), section(FirmwareConfig, 'bench.emulator.firmware'))"
            ".start()\nprint(e.port, flush=True)\ntime.sleep(60)\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                            cwd=Path(__file__).resolve().parents[1])
    try:
        port = Path(proc.stdout.readline().strip())  # type: ignore[union-attr]
    finally:
        proc.kill()
        proc.wait()
    assert port.parent.is_dir() and port.parent.parent == tmp_path, "the killed emulator left its folder"
    alive = tmp_path / f"robot-emu-{os.getpid()}-keep"
    alive.mkdir()
    emu = FirmwareEmulator(NR, IdealServos(NR), section(FirmwareConfig, "bench.emulator.firmware"))
    try:
        assert not port.parent.exists(), "the dead emulator's folder is still there"
        assert alive.is_dir(), "a running process's folder was removed"
    finally:
        emu.stop()
