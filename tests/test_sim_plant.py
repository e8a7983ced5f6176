"""The twin's plant: each effect E1–E8 shows its signature, and only when it is switched on."""

from __future__ import annotations

import json

import numpy as np
import pytest

from robot.config import robot_config
from robot.kinematics import Geometry, RackBounds, pcc_forward, relative_local_poses, sample_feasible
from robot.sim.config import plant_config
from robot.sim.plant import Plant
from tests.fixtures.params import fixture_params

DT = 0.02


@pytest.fixture(scope="module")
def robot():
    return robot_config(fixture_params())


@pytest.fixture(scope="module")
def pcfg():
    return plant_config(fixture_params())


def local_theta(plant: Plant) -> np.ndarray:
    return relative_local_poses(plant.node_poses())[:, 2]


def run(plant: Plant, cmds: np.ndarray) -> np.ndarray:
    """Step through commands (T, 2N); node poses after each step (T, N+1, 3)."""
    out = []
    for q in cmds:
        plant.step(q, DT)
        out.append(plant.node_poses())
    return np.asarray(out)


def loop_area(x: np.ndarray, y: np.ndarray) -> float:
    return float(0.5 * abs(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)))


# ----------------------------------------------------------------------------- E1


def test_e1_ideal_plant_equals_pcc(robot, pcfg):
    geom, bounds = Geometry.from_config(robot), RackBounds.from_config(robot)
    qs = sample_feasible(np.random.default_rng(0), bounds, 50)
    plant = Plant(robot, pcfg.ideal(), seed=1)
    np.testing.assert_allclose(plant.static_poses(qs), pcc_forward(qs, geom), atol=1e-9)
    plant.reset(np.full(2 * robot.n_segments, 70.0))
    for q in qs:
        plant.step(q, DT)
        assert np.abs(plant.node_poses() - pcc_forward(q, geom)).max() < 1e-6
        np.testing.assert_allclose(plant.q_actual, q, atol=1e-12)
    assert plant.pop_events() == []


def test_default_plant_is_not_pcc(robot, pcfg):
    """The defaults really are richer than PCC (so the E1 test above can fail)."""
    geom = Geometry.from_config(robot)
    q = np.tile([110.0, 40.0], robot.n_segments)
    plant = Plant(robot, pcfg, seed=1)
    assert np.abs(plant.static_poses(q) - pcc_forward(q, geom)).max() > 5.0


# ----------------------------------------------------------------------------- E2


def test_e2_proximal_bend_depends_on_distal_extension(robot, pcfg):
    plant = Plant(robot, pcfg.only("stiffening"), seed=0)
    n = robot.n_segments
    bends = []
    for distal in (20.0, 80.0, 150.0):
        q = np.full(2 * n, distal)
        q[0:2] = [100.0, 60.0]  # segment 1 bent, the same in every case
        bends.append(relative_local_poses(plant.static_poses(q))[0, 2])
    geometric = 40.0 / robot.c_mm[0]
    assert bends[0] < bends[1] < bends[2] < geometric + 1e-12  # more stored rack → stiffer → less bend
    assert bends[2] - bends[0] > 0.01
    off = Plant(robot, pcfg.ideal(), seed=0)
    q[2:] = 20.0
    assert abs(relative_local_poses(off.static_poses(q))[0, 2] - geometric) < 1e-12


# ----------------------------------------------------------------------------- E3


def test_e3_forced_bending_grows_past_clearance_and_is_asymmetric(robot, pcfg):
    fb = pcfg.forced_bending
    plant = Plant(robot, pcfg.only("forced_bending"), seed=0)
    n, c = robot.n_segments, robot.c_mm

    def distal_bend(theta1: float) -> float:
        q = np.full(2 * n, 80.0)
        q[0], q[1] = 80.0 + 0.5 * theta1 * c[0], 80.0 - 0.5 * theta1 * c[0]
        return float(relative_local_poses(plant.static_poses(q))[1, 2])  # segment 2 racks are equal

    assert abs(distal_bend(0.8 * fb.theta0_rad)) < 1e-12  # inside the channel clearance: nothing
    small, large = distal_bend(fb.theta0_rad + 0.1), distal_bend(fb.theta0_rad + 0.4)
    assert 0 < small < large and large > 5 * small  # grows strongly with the proximal bend
    neg = distal_bend(-(fb.theta0_rad + 0.4))
    assert neg < 0 and abs(abs(neg) - large) > 0.1 * large  # direction-dependent
    off = Plant(robot, pcfg.ideal(), seed=0)
    q = np.full(2 * n, 80.0)
    q[0] += 40
    assert abs(relative_local_poses(off.static_poses(q))[1, 2]) < 1e-12


def test_e3_reverses_the_distal_rack_authority_on_extreme_bends(robot, pcfg):
    """Past the clearance, extending the obstructed distal rack relaxes the forced bend (PCC's sign flips)."""
    plant = Plant(robot, pcfg.only("forced_bending"), seed=0)
    n, c = robot.n_segments, robot.c_mm
    q = np.full(2 * n, 80.0)
    q[0], q[1] = 80.0 + 0.45 * c[0], 80.0 - 0.45 * c[0]  # θ1 = 0.9 rad

    def theta2(dql: float) -> float:
        qq = q.copy()
        qq[2] += dql
        return float(relative_local_poses(plant.static_poses(qq))[1, 2])

    slope = (theta2(0.5) - theta2(-0.5)) / 1.0
    assert np.sign(slope) != np.sign(1.0 / c[1])


# ----------------------------------------------------------------------------- E4


def test_e4_locked_segment_deforms_when_a_distal_one_moves(robot, pcfg):
    n = robot.n_segments
    plant = Plant(robot, pcfg.only("friction"), seed=0)
    q = np.full(2 * n, 90.0)
    plant.reset(q)
    before = local_theta(plant)[0]
    cmds = np.repeat(q[None], 60, 0)
    cmds[:, 2 * (n - 1)] += np.linspace(0, 40, 60)  # only the tip segment's left rack moves
    run(plant, cmds)
    moved = local_theta(plant)[0] - before
    assert abs(moved) > 1e-3  # segment 1's servos never moved
    ideal = Plant(robot, pcfg.ideal(), seed=0)
    ideal.reset(q)
    run(ideal, cmds)
    assert abs(local_theta(ideal)[0] - before) < 1e-12


def _triangle_loop(robot, cfg) -> float:
    n = robot.n_segments
    plant = Plant(robot, cfg, seed=0)
    q0 = np.full(2 * n, 90.0)
    plant.reset(q0)
    period = 100
    wave = 20.0 * (1 - 2 * np.abs(np.linspace(-1, 1, period, endpoint=False)))
    cmds = np.repeat(q0[None], 3 * period, 0)
    cmds[:, 2] += np.tile(wave, 3)  # segment 2's left rack, triangle wave
    poses = run(plant, cmds)[-period:]
    return loop_area(cmds[-period:, 2], poses[:, -1, 0])  # command vs tip x


def test_e4_reversals_trace_a_hysteresis_loop(robot, pcfg):
    assert _triangle_loop(robot, pcfg.only("friction")) > 1.0  # mm·mm
    assert _triangle_loop(robot, pcfg.ideal()) < 1e-6


# ----------------------------------------------------------------------------- E5


def test_e5_slip_is_larger_near_neutral_than_bent(robot, pcfg):
    n = robot.n_segments
    spread = {}
    for name, bend in (("neutral", 0.0), ("bent", 0.5)):
        plant = Plant(robot, pcfg.only("neutral_slip"), seed=3)
        q = np.zeros(2 * n)
        q[0::2] = 90.0 + 0.5 * bend * np.asarray(robot.c_mm)
        q[1::2] = 90.0 - 0.5 * bend * np.asarray(robot.c_mm)
        plant.reset(q)
        poses = run(plant, np.repeat(q[None], 400, 0))
        spread[name] = float(relative_local_poses(poses)[:, :, 0].std(0).mean())  # local x jitter
    assert spread["neutral"] > 5 * spread["bent"]
    assert spread["neutral"] > 0.1
    plant = Plant(robot, pcfg.ideal(), seed=3)
    plant.reset(q)
    assert np.ptp(run(plant, np.repeat(q[None], 50, 0)), axis=0).max() < 1e-12


# ----------------------------------------------------------------------------- E6


def test_e6_servo_lag_rate_limit_backlash_quantisation(robot, pcfg):
    a = pcfg.actuators
    n = robot.n_segments
    plant = Plant(robot, pcfg.only("actuators"), seed=0)
    q0 = np.full(2 * n, 80.0)
    plant.reset(q0)
    target = q0.copy()
    target[0] += 0.5  # a small step: lag-dominated
    plant.step(target, DT)
    got = plant.q_actual[0] - 80.0
    expect = 0.5 * (1 - np.exp(-DT / a.tau_s))
    assert abs(got - expect) <= a.quantum_mm  # first-order lag, within one quantum
    for _ in range(int(10 * a.tau_s / DT) + 2):
        plant.step(target, DT)
    assert abs(plant.q_actual[0] - 80.5) <= a.quantum_mm
    # rate limit: a big step moves at most rate·dt per step
    plant.reset(q0)
    far = q0.copy()
    far[1] += 60.0
    prev = 80.0
    for _ in range(5):
        plant.step(far, DT)
        assert plant.q_actual[1] - prev <= a.rate_mm_s * DT + a.quantum_mm
        prev = plant.q_actual[1]
    # quantisation of readings
    assert np.allclose(np.round(plant.q_actual / a.quantum_mm) * a.quantum_mm, plant.q_actual)
    # backlash: after a reversal the rack lags the servo by the play
    plant.reset(q0)
    up = q0.copy()
    up[2] += 5.0
    for _ in range(40):
        plant.step(up, DT)
    down = up.copy()
    down[2] -= 0.5 * a.backlash_mm
    for _ in range(40):
        plant.step(down, DT)
    assert abs(plant.q_rack[2] - (up[2] - 0.5 * a.backlash_mm)) < 0.05 * a.backlash_mm + a.quantum_mm  # rack held


# ----------------------------------------------------------------------------- E7


def test_e7_jam_then_snap_past_the_hidden_limit(robot, pcfg):
    lim = pcfg.limits
    n = robot.n_segments
    plant = Plant(robot, pcfg.only("limits"), seed=0)
    bounds = RackBounds.from_config(robot)
    q = np.full(2 * n, 60.0)
    plant.reset(q)
    _, hi = bounds.left_interval(q[1::2])
    jam_at = hi[0] + plant.draw.jam_offset_mm[0]
    cmd = q.copy()
    kinds = []
    reading = []
    for k in range(1, 400):  # push segment 1's left rack outward, 0.25 mm per step
        cmd[0] = 60.0 + 0.25 * k
        plant.step(cmd, DT)
        kinds += [e.kind for e in plant.pop_events()]
        reading.append(plant.q_actual[0])
        if "snap" in kinds:
            break
    assert "jam" in kinds and "snap" in kinds and kinds.index("jam") < kinds.index("snap")
    assert max(reading) <= jam_at + 0.26 + lim.snap_excess_mm  # it stalled at the hidden limit
    stalled = np.asarray(reading[-int(lim.snap_excess_mm / 0.25) : -1])
    assert np.ptp(stalled) < 1e-9  # the servo did not advance while jammed
    assert abs(plant.q_rack[0] - plant.q_actual[0]) > 0.5 * lim.slip_mm  # the rack slipped against the servo
    ideal = Plant(robot, pcfg.ideal(), seed=0)
    ideal.reset(q)
    ideal.step(cmd, DT)
    assert ideal.pop_events() == []


# ----------------------------------------------------------------------------- E8, determinism


def test_e8_sessions_drift(robot, pcfg):
    draws = [Plant(robot, pcfg, seed=5, session_index=k).draw for k in range(0, 30, 10)]
    d = pcfg.degradation
    stiff = [x.stiffness_factor for x in draws]
    fric = [x.friction_factor for x in draws]
    assert np.sign(stiff[2] - stiff[0]) == np.sign(d.stiffness_drift_per_session)
    assert np.sign(fric[2] - fric[0]) == np.sign(d.friction_drift_per_session)
    assert np.mean(draws[2].jam_offset_mm) - np.mean(draws[0].jam_offset_mm) == pytest.approx(
        20 * d.limit_drift_mm_per_session, abs=3 * pcfg.limits.jam_offset_sd_mm
    )
    off = [Plant(robot, pcfg.only("stiffening"), seed=5, session_index=k).draw for k in (0, 20)]
    assert off[0].stiffness_factor == off[1].stiffness_factor == 1.0


def test_deterministic_for_a_seed_and_serialisable(robot, pcfg):
    n = robot.n_segments
    cmds = 80.0 + 15.0 * np.sin(np.linspace(0, 6, 120))[:, None] * np.ones(2 * n) * np.tile([1, -1], n)
    a, b, c = (Plant(robot, pcfg, seed=s) for s in (11, 11, 12))
    for p in (a, b, c):
        p.reset(np.full(2 * n, 80.0))
    pa, pb, pc = run(a, cmds), run(b, cmds), run(c, cmds)
    np.testing.assert_array_equal(pa, pb)
    assert np.abs(pa - pc).max() > 1e-6
    json.dumps(a.params_dict())


def test_e3_cascade_stays_bounded_over_the_feasible_set(robot, pcfg):
    """The forced-bending cascade saturates: no feasible command curls the tip by absurd angles."""
    plant = Plant(robot, pcfg, seed=0)
    q = sample_feasible(np.random.default_rng(7), RackBounds.from_config(robot), 3000)
    plant_heading = np.abs(plant.static_poses(q)[..., -1, 2]).max()
    pcc_heading = np.abs(pcc_forward(q, Geometry.from_config(robot))[..., -1, 2]).max()
    assert plant_heading < 3.0 * pcc_heading  # uncapped, this reached ~1e6 rad
