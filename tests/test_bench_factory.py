"""The one bench factory (issue 28 §2): one set of names for params and the CLI, old names read with a
deprecation line (never silently), a new bench by registration only."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import robot.bench.factory as factory
import robot.bench.names as names
from robot.bench.base import Bench
from robot.config import ParamsError
from tests.fixtures.params import fixture_params, fixture_root


@pytest.fixture(autouse=True)
def _fresh_warnings(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(names, "_warned", set())  # each test sees the once-per-process line


def test_names_and_deprecated_names(capsys: pytest.CaptureFixture[str]) -> None:
    assert list(factory.BENCHES) == ["twin", "emulator", "serial"]
    assert [k for k, b in factory.BENCHES.items() if b.servo_link] == ["emulator", "serial"]
    assert factory.bench_kind("twin", "evaluate.bench") == "twin" and capsys.readouterr().err == ""
    assert factory.bench_kind("sim", "evaluate.bench") == "twin"
    assert factory.bench_kind("sim", "evaluate.bench") == "twin"  # said once per process
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("deprecated: evaluate.bench 'sim' is read as 'twin'") and "write 'twin'" in line
    assert factory.bench_kind("sim", "--bench") == "emulator"
    assert factory.bench_kind("sim", "open_bench") == "emulator"
    err = capsys.readouterr().err
    assert "--bench 'sim' is read as 'emulator'" in err and "open_bench 'sim' is read as 'emulator'" in err
    with pytest.raises(ParamsError, match="evaluate.bench: unknown bench 'simulator' .*twin, emulator, serial"):
        factory.bench_kind("simulator", "evaluate.bench")


def test_evaluate_bench_sim_is_read_as_twin_with_a_line(capsys: pytest.CaptureFixture[str]) -> None:
    from robot.experiments.config import evaluate_config

    p = fixture_params()
    assert p["evaluate"]["bench"] == "twin"
    p["evaluate"]["bench"] = "sim"
    assert evaluate_config(p).bench == "twin"
    assert "deprecated: evaluate.bench 'sim' is read as 'twin'" in capsys.readouterr().err
    p["evaluate"]["bench"] = "robot"
    with pytest.raises(ParamsError, match="evaluate.bench: unknown bench 'robot'"):
        evaluate_config(p)


def test_cli_bench_sim_is_the_emulator_with_a_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from robot.cli import main

    assert main(["check", "--bench", "sim", "--calibration", str(tmp_path / "none.json"), "--no-camera"]) == 1
    out = capsys.readouterr()
    assert "--bench 'sim' is read as 'emulator'" in out.err
    assert "checking the emulated bench" in out.out and "calibrate-servos" in out.out


def test_cli_bench_twin_has_no_servo_link(capsys: pytest.CaptureFixture[str]) -> None:
    from robot.cli import main

    with pytest.raises(SystemExit) as e:
        main(["check", "--bench", "twin"])
    assert e.value.code == 2
    assert "'twin' is the digital twin in-process and has no servo link" in capsys.readouterr().err


def test_open_bench_twin_is_the_in_process_twin() -> None:
    from robot.bench.sim import SimBench

    bench = factory.open_bench("twin", fixture_root(), seed=3)
    assert isinstance(bench, SimBench) and bench.seed == 3
    bench.send_command(bench.home)
    assert bench.wait_next_step() > 0


class _ToyBench(Bench):
    """A bench that holds still: the smallest thing `register_bench` accepts."""

    n_segments = 1

    def __init__(self) -> None:
        self.t = 0
        self.sent: list[np.ndarray] = []

    def now_ns(self) -> int:
        return self.t

    def send_command(self, q_cmd: np.ndarray) -> None:
        self.sent.append(np.asarray(q_cmd))

    def wait_next_step(self) -> int:
        self.t += 20_000_000
        return self.t

    def latest_frame(self) -> None:
        return None

    def pop_events(self) -> list:
        return []


def test_a_new_bench_is_one_registration(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(factory, "BENCHES", dict(factory.BENCHES))
    monkeypatch.setattr(names, "NAMES", dict(names.NAMES))
    factory.register_bench(factory.BenchKind("toy", "a toy bench", False, lambda params, **_: _ToyBench()))
    bench = factory.open_bench("toy", fixture_root())
    bench.send_command(np.zeros(2))
    assert isinstance(bench, _ToyBench) and bench.wait_next_step() == 20_000_000 and len(bench.sent) == 1
    with pytest.raises(ValueError, match="taken"):
        factory.register_bench(factory.BenchKind("sim", "reusing an old name", False, lambda p, **_: _ToyBench()))
