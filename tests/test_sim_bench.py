"""SimBench: simulated clock, camera slots, latency, drops, events, determinism."""

from __future__ import annotations

import dataclasses
import json
import time
from types import SimpleNamespace

import numpy as np
import pytest

from robot.bench.base import Bench
from robot.bench.sim import SimBench
from robot.config import camera_config, robot_config
from robot.control.sources import OracleSource, build_source
from robot.kinematics import Geometry, RackBounds, position_rows
from robot.sim.config import sim_config
from robot.sim.fidelity import oracle_jacobian
from tests.fixtures.params import fixture_params, fixture_root


@pytest.fixture(scope="module")
def cfgs():
    return robot_config(fixture_params()), camera_config(fixture_params()), sim_config(fixture_params())


def make(cfgs, seed=0, drop=None, **kw) -> SimBench:
    robot, camera, sim = cfgs
    if drop is not None:
        sim = dataclasses.replace(sim, capture=dataclasses.replace(sim.capture, drop_probability=drop))
    return SimBench(robot, camera, sim, seed=seed, **kw)


def test_clock_frames_latency(cfgs):
    robot, camera, sim = cfgs
    b = make(cfgs, drop=0.0)
    assert isinstance(b, Bench) and b.n_segments == robot.n_segments
    assert b.now_ns() == 0
    assert b.wait_next_step() == 20_000_000  # 50 Hz
    seen, avail_at = [], {}
    last = -1
    for _ in range(100):  # 2 s
        t = b.wait_next_step()
        for f in b.frames_since(last):
            seen.append(f)
            avail_at[f.frame_index] = t
            last = f.frame_index
    idx = [f.frame_index for f in seen]
    assert idx == list(range(len(idx)))  # no drops requested: no gaps
    assert len(idx) == pytest.approx(2.02 * camera.fps - camera.latency_ms * 1e-3 * camera.fps, abs=2)
    for f in seen:
        assert f.t_capture_ns == round(f.frame_index * 1e9 / camera.fps)
        lat = (avail_at[f.frame_index] - f.t_capture_ns) * 1e-6
        assert camera.latency_ms - 4 * sim.capture.latency_jitter_ms <= lat
        assert lat <= camera.latency_ms + 4 * sim.capture.latency_jitter_ms + 20.0  # + one control period
        assert f.image.shape == (camera.height, camera.width)
    assert b.latest_frame().frame_index == idx[-1]


def test_dropped_frames_leave_gaps(cfgs):
    b = make(cfgs, drop=0.3)
    last, idx = -1, []
    for _ in range(150):
        b.wait_next_step()
        for f in b.frames_since(last):
            idx.append(f.frame_index)
            last = f.frame_index
    assert idx == sorted(idx) and len(set(idx)) == len(idx)
    gaps = set(range(idx[-1] + 1)) - set(idx)
    assert 0.15 < len(gaps) / (idx[-1] + 1) < 0.45


def test_commands_move_the_twin_and_events_are_logged(cfgs):
    robot, _, _ = cfgs
    b = make(cfgs)
    n = robot.n_segments
    q0 = np.full(2 * n, 60.0)
    b.reset(q0)
    start = b.truth().copy()
    cmd = q0.copy()
    cmd[0] += 20.0
    for _ in range(50):
        b.send_command(cmd)
        b.wait_next_step()
    assert np.abs(b.measured_positions()[0] - cmd[0]) < 0.5
    assert np.linalg.norm(b.truth()[-1, :2] - start[-1, :2]) > 10.0
    # past the hidden limit: the plant jams and the bench logs it on its clock
    bounds = RackBounds.from_config(robot)
    _, hi = bounds.left_interval(cmd[1::2])
    for _ in range(200):
        cmd[0] = min(hi[0] + 10.0, cmd[0] + 0.5)
        b.send_command(cmd)
        b.wait_next_step()
    ev = b.pop_events()
    assert any(e.kind == "jam" for e in ev)
    assert all(0 < e.t_ns <= b.now_ns() for e in ev)
    assert b.pop_events() == []
    with pytest.raises(ValueError):
        b.send_command(np.full(2 * n - 1, 50.0))


def test_deterministic_obstacle_metadata(cfgs):
    robot, camera, _ = cfgs
    runs = []
    for seed in (3, 3, 4):
        b = make(cfgs, seed=seed)
        b.set_obstacle(-150.0, 300.0, 50.0)
        rng = np.random.default_rng(0)
        q = np.full(2 * robot.n_segments, 80.0)
        for _ in range(40):
            q = q + rng.uniform(-1, 1, q.shape)
            b.send_command(q)
            b.wait_next_step()
        f = b.latest_frame()
        runs.append((b.truth(), f.image, f.frame_index))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    assert not np.array_equal(runs[0][1], runs[2][1])
    meta = b.session_metadata()
    assert meta["source"] == "sim" and meta["sim"]["seed"] == 4
    json.dumps(meta)
    b.clear_obstacle()
    assert b.obstacle is None


def test_unpaced_never_sleeps_and_renders_lazily(cfgs, monkeypatch):
    """Faster than real time by construction: without ``realtime`` a step never sleeps, and no frame is
    rendered until one is read (speed itself is benchmarks/twin_plant.py's, never a unit test's: this
    replaces a CPU-time bound, issue 32)."""
    import robot.bench.sim as sim_mod

    def no_sleep(s):  # noqa: ANN001, ANN202
        raise AssertionError(f"an unpaced bench slept {s} s")

    monkeypatch.setattr(sim_mod, "time", SimpleNamespace(monotonic=time.monotonic, sleep=no_sleep))
    b = make(cfgs)
    for _ in range(100):  # 2 s simulated, frames not read
        b.wait_next_step()
    assert b._renderer is None, "frames rendered before any was read"
    assert b.latest_frame().image is not None and b._renderer is not None


class _FakeWall:
    """time.monotonic/time.sleep of robot.bench.sim: a wall clock that moves only by sleeping, or by
    ``work_s`` per call of monotonic() (the time a step's own work takes)."""

    def __init__(self, work_s: float = 0.0) -> None:
        self.t, self.work_s, self.slept = 100.0, work_s, []

    def monotonic(self) -> float:
        self.t += self.work_s
        return self.t

    def sleep(self, s: float) -> None:
        self.slept.append(s)
        self.t += s


def test_realtime_paces_each_step_to_the_wall_clock(cfgs, monkeypatch):
    """``realtime=True``: each step ends one control period (of wall time) after the previous one; a step
    whose work already took longer does not sleep. A fake wall clock instead of a timed assert (issue 32)."""
    import robot.bench.sim as sim_mod

    fast = _FakeWall()
    monkeypatch.setattr(sim_mod, "time", fast)
    rt = make(cfgs, realtime=True)
    for _ in range(10):
        rt.wait_next_step()
    assert fast.slept == pytest.approx([0.02] * 9)  # 50 Hz; the first step starts the clock
    slow = _FakeWall(work_s=0.05)  # work of 2 × 0.05 s per step (two monotonic() calls): past the period
    monkeypatch.setattr(sim_mod, "time", slow)
    rt = make(cfgs, realtime=True)
    for _ in range(10):
        rt.wait_next_step()
    assert slow.slept == []


def test_the_twin_supplies_the_oracle_jacobian(cfgs):
    """The ORACLE source asks the twin bench for its plant's Jacobian (robot.control imports nothing of
    robot.sim): the same numbers as robot.sim.fidelity.oracle_jacobian on the bench's plant, to the bit."""
    robot = cfgs[0]
    b = make(cfgs, seed=3)
    q = np.linspace(robot.rack_min_mm, robot.rack_max_mm, 2 * robot.n_segments)
    assert np.array_equal(b.oracle_jacobian(q, 0.01), oracle_jacobian(b.plant, q, 0.01))
    cc = fixture_root().control
    src = build_source("oracle", cc, Geometry.from_config(robot), bench=b)
    assert isinstance(src, OracleSource) and src.step_mm == cc.oracle_step_mm
    st = SimpleNamespace(q=q, poses=np.zeros((robot.n_segments + 1, 3)))
    want = oracle_jacobian(b.plant, q, cc.oracle_step_mm)[position_rows(robot.n_segments)]
    assert np.array_equal(src.jacobian(st).j, want)
