"""MODEL_LESS and PHY-KF on the twin's own plant (backlash, slip, servo lag, friction), not only linear ones.

The harness drives robot.sim.plant.Plant at the control rate with a slow excitation, takes a frame
of the true node poses (+ camera noise) at 30 fps and gives the source the command that frame
reflects by the controller's latency model (command sent one period plus the servo lag before),
as the controller does (robot/control/controller.py, command_reflected).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from robot.config import robot_config
from robot.control.config import ModelLessConfig
from robot.control.online import Actuation, ConfigKalman, DirectionalRls, MotionPairs, pair_noise_sd
from robot.control.sources import JacobianSource, JacobianState, ModelLessSource, PhyKalmanSource
from robot.experiments.registry import control_with_actuation
from robot.kinematics import Geometry, RackBounds, global_jacobian, position_rows, project_to_bounds
from robot.kinematics.difficulty import difficulty_config, sample_targets
from robot.sim.config import plant_config
from robot.sim.fidelity import column_cosines, oracle_jacobian
from robot.sim.plant import Plant
from tests.fixtures.params import fixture_params, fixture_root

PARAMS = fixture_params()
RC = robot_config(PARAMS)
GEOM = Geometry.from_config(RC)
BOUNDS = RackBounds.from_config(RC)
ROWS = position_rows(GEOM.n_segments)
M = 2 * GEOM.n_segments
HZ, FPS = 50.0, float(PARAMS["camera"]["fps"])
LAG_S = PARAMS["control"]["latency"]["extra_ms"] * 1e-3  # the servo lag the controller's latency model assumes
ML_CFG: ModelLessConfig = control_with_actuation(fixture_root(PARAMS)).model_less
ACT: Actuation = ML_CFG.actuation  # type: ignore[assignment]
SOURCES = {"MODEL_LESS": ModelLessSource, "PHY-KF": PhyKalmanSource}


def jphy(q: np.ndarray) -> np.ndarray:
    return global_jacobian(q, GEOM)[ROWS]


def rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def drive(src: JacobianSource, plant: Plant, qc: np.ndarray, seconds: float, amp_mm: float,
          rng: np.random.Generator, lag_s: float = LAG_S) -> np.ndarray:
    """Excite every rack around ``qc`` by a sinusoid of ``amp_mm`` (0.15–0.6 Hz, own phase); the
    source's J at ``qc`` afterwards. ``amp_mm`` 0 holds the command (the robot at rest)."""
    dt = 1.0 / HZ
    f, ph = rng.uniform(0.15, 0.6, M), rng.uniform(0.0, 2 * math.pi, M)
    plant.reset(qc)
    src.reset(qc)
    sent: list[tuple[float, np.ndarray]] = [(-1.0, qc.copy())]
    frames = 0
    prev = qc.copy()
    for k in range(int(seconds * HZ)):
        t = k * dt
        q = project_to_bounds(qc + amp_mm * np.sin(2 * math.pi * f * t + ph), BOUNDS)
        sent.append((t, q))
        plant.step(q, dt)
        src.jacobian(JacobianState(q, prev, plant.node_poses(), jphy(q), GEOM))
        prev = q
        if frames / FPS <= t + dt:  # a frame of the plant as it is after this step
            frames += 1
            p = plant.node_poses()[1:, :2].reshape(-1) + rng.normal(0.0, ACT.vision_sd_mm, M)
            t_ref = t + dt - lag_s - dt
            src.observe(p, [qq for ts, qq in sent if ts <= t_ref + 1e-9][-1])
    return src.jacobian(JacobianState(qc, qc, plant.node_poses(), jphy(qc), GEOM)).j


def worst_extreme_states(k: int) -> tuple[np.ndarray, Plant]:
    """The ``k`` Extreme states (of 40, seed 0) where J_phy's column cosine to the twin's oracle is lowest."""
    qs = sample_targets(np.random.default_rng(0), "extreme", 40, GEOM, BOUNDS, difficulty_config(PARAMS))
    plant = Plant(RC, plant_config(PARAMS), seed=0)
    cos = [column_cosines(oracle_jacobian(plant, q, 0.01)[ROWS], jphy(q)).mean() for q in qs]
    return qs[np.argsort(cos)[:k]], plant


def test_actuation_is_derived_from_sim_plant() -> None:
    """The dead-band's numbers are sim.plant's (and zero for an effect that is off)."""
    pc = plant_config(PARAMS)
    assert ACT.backlash_mm == pc.actuators.backlash_mm and ACT.slip_mm == pc.neutral_slip.translation_mm
    assert ACT.quantum_mm == pc.actuators.quantum_mm and ACT.frame_s == pytest.approx(1.0 / FPS)
    off = fixture_params()
    off["sim"]["plant"]["actuators"]["enabled"] = False
    off["sim"]["plant"]["neutral_slip"]["enabled"] = False
    act = control_with_actuation(fixture_root(off)).model_less.actuation
    assert act is not None and act.backlash_mm == 0.0 and act.slip_mm == 0.0 and act.slip_curvature_rad == 0.0


@pytest.mark.parametrize("bent", [False, True])
def test_noise_model_predicts_the_plants_frame_pair_motion_at_rest(bent: bool) -> None:
    """At a held command, the twin's nodes still move between frames (E5 slip, strongest when straight):
    the sd pair_noise_sd derives from sim.plant matches the measured one within a factor 1.6."""
    q = np.full(M, 70.0)
    if bent:
        q = q + 0.8 * np.array([10, -10, 15, -15, 20, -20, 25, -25, 30, -30.0])
    plant = Plant(RC, plant_config(PARAMS), seed=3)
    plant.reset(q)
    frames, t_next = [], 0.0
    for k in range(int(30 * HZ)):
        plant.step(q, 1.0 / HZ)
        if k / HZ >= t_next:
            frames.append(plant.node_poses()[1:, :2])
            t_next += 1.0 / FPS
    d = np.diff(np.asarray(frames)[10:], axis=0)  # (pairs, N, 2)
    measured = np.sqrt((d**2).sum(-1).mean(0))  # rms ‖Δp‖ per node
    model = math.sqrt(2.0) * pair_noise_sd(q, GEOM, dataclasses.replace(ACT, vision_sd_mm=1e-6))
    ratio = measured / model
    assert np.all((ratio > 1 / 1.6) & (ratio < 1.6)), (measured, model)


def test_motion_below_the_play_and_bad_frames_are_rejected() -> None:
    """Reversals inside the backlash move nothing; partial, repeated and gapped frames break the chain."""
    pairs = MotionPairs(GEOM, ACT, ML_CFG.deadband_z, ML_CFG.max_gap_steps, ML_CFG.max_dp_mm)
    q0 = np.full(M, 90.0) + np.linspace(-20, 20, M)
    pairs.reset(q0)
    p = np.zeros(M)
    for k in range(40):  # dither ±0.1 mm: inside the 0.3 mm play, whatever the camera shows
        assert pairs.observe(p + 0.5 * (k % 2), q0 + 0.1 * (-1) ** k) is None
    assert pairs.counts["deadband"] == 39 and pairs.counts["used"] == 0
    step = np.full(M, 2.0)  # a real move: taken up beyond the play, the rest goes through
    pair = pairs.observe(p + 5.0, q0 + step)
    assert pair is not None and np.allclose(pair.dq, step - 0.5 * ACT.backlash_mm, atol=ACT.quantum_mm)
    seen = p.copy()
    seen[3] = np.nan
    assert pairs.observe(seen, q0) is None and pairs.counts["partial"] == 1
    assert pairs.observe(p, q0) is None  # restarts the chain
    assert pairs.observe(p, q0 + 3.0) is None and pairs.counts["repeated"] == 1
    for _ in range(ML_CFG.max_gap_steps + 1):
        pairs.tick()
    assert pairs.observe(p + 5.0, q0 + 6.0) is None and pairs.counts["gap"] == 1


@pytest.mark.parametrize("name", list(SOURCES))
def test_at_rest_on_the_twin_the_estimate_stays_exactly_at_jphy(name: str) -> None:
    """Held at the straight start pose (the strongest slip) with commands dithering inside the play:
    no pair is informative, so J stays J_phy exactly. Without the dead-band (z = 0, no play model)
    the same frames are used; PHY-KF then moves (the rejection is what keeps it put), MODEL_LESS
    is still held by its evidence-scaled trust region (the dither carries almost no information)."""
    q = np.full(M, 70.0)
    plant = Plant(RC, plant_config(PARAMS), seed=4)

    def dithered(cfg: ModelLessConfig) -> tuple[np.ndarray, JacobianSource]:
        src = SOURCES[name](cfg, GEOM)
        rng = np.random.default_rng(5)
        return drive(src, plant, q, 10.0, 0.1, rng), src

    j, src = dithered(ML_CFG)
    assert src.counts["used"] == 0 and np.array_equal(j, jphy(q)), src.counts
    naive = dataclasses.replace(ML_CFG, deadband_z=0.0, actuation=dataclasses.replace(ACT, backlash_mm=0.0))
    j_naive, src_naive = dithered(naive)
    assert src_naive.counts["used"] > 100, src_naive.counts
    if name == "PHY-KF":
        assert rel(j_naive, jphy(q)) > 0.05, rel(j_naive, jphy(q))


@pytest.mark.parametrize(("name", "mean_ratio"), [("MODEL_LESS", 0.97), ("PHY-KF", 0.9)])
def test_converges_toward_the_oracle_on_a_slowly_excited_twin(name: str, mean_ratio: float) -> None:
    """Where forced bending makes J_phy wrong (the 4 worst of 40 Extreme states), 20 s of slow
    excitation (±2 mm) on the full twin bring the estimate closer to the oracle than J_phy, at no
    state farther, on average below ``mean_ratio`` × J_phy's error. MODEL_LESS's bound is looser by
    design: its trust region (0.25 of each column's norm) cannot reach an oracle ~100 % away."""
    qs, oracle_plant = worst_extreme_states(4)
    ratios = []
    for i, q in enumerate(qs):
        j_or = oracle_jacobian(oracle_plant, q, 0.01)[ROWS]
        j = drive(SOURCES[name](ML_CFG, GEOM), Plant(RC, plant_config(PARAMS), seed=0), q, 20.0, 2.0,
                  np.random.default_rng(10 + i))
        ratios.append(rel(j, j_or) / rel(jphy(q), j_or))
    assert np.mean(ratios) < mean_ratio and max(ratios) < 1.0, ratios


@pytest.mark.parametrize("name", [
    pytest.param("MODEL_LESS", marks=pytest.mark.xfail(strict=True, reason=(
        "measured: the whole-J estimate moves from J_phy nearly as much on the matched twin as on the full "
        "one (0.17 vs 0.18 at the second worst state): it learns the loop's dynamic effects (servo lag, "
        "friction, slip), not only the static error; PHY-KF's travel-relaxed prior does not (docs/control.md)"))),
    "PHY-KF",
])
def test_stays_near_jphy_on_a_twin_that_jphy_matches(name: str) -> None:
    """The same excitation on a twin whose memoryless map is PCC (no stiffening, no forced bending;
    backlash, slip, servo lag and friction on): the estimate moves from J_phy much less than on the
    full twin at the same states, and at the straight pose it stays within 15 %."""
    qs, _ = worst_extreme_states(2)
    matched = plant_config(PARAMS).only("friction", "neutral_slip", "actuators")
    for i, q in enumerate(qs):
        on_matched = drive(SOURCES[name](ML_CFG, GEOM), Plant(RC, matched, seed=0), q, 20.0, 2.0,
                           np.random.default_rng(20 + i))
        on_full = drive(SOURCES[name](ML_CFG, GEOM), Plant(RC, plant_config(PARAMS), seed=0), q, 20.0, 2.0,
                        np.random.default_rng(20 + i))
        assert rel(on_matched, jphy(q)) < 0.5 * rel(on_full, jphy(q)), (rel(on_matched, jphy(q)), rel(on_full, jphy(q)))
    straight = np.full(M, 70.0)
    j = drive(SOURCES[name](ML_CFG, GEOM), Plant(RC, matched, seed=0), straight, 20.0, 2.0, np.random.default_rng(30))
    assert rel(j, jphy(straight)) < 0.15


def test_directional_forgetting_keeps_unexcited_directions() -> None:
    """Excitation along one rack only: the information on the others never decays (no windup)."""
    rls = DirectionalRls(np.eye(M), prior_sd=0.3, forgetting=0.9)
    lam0 = rls.info.copy()
    e0 = np.zeros(M)
    e0[0] = 1.0
    for _ in range(200):
        rls.update(np.zeros(M), e0, np.full(GEOM.n_segments, 0.1))
    np.testing.assert_allclose(rls.info[:, 1:, 1:], lam0[:, 1:, 1:])
    assert np.all(rls.info[:, 0, 0] < 10 * 1 / 0.1**2 + lam0[:, 0, 0])  # bounded along the excited one
    assert np.allclose(rls.j[:, 0], 0.0, atol=1e-6) and np.allclose(rls.j[:, 1:], np.eye(M)[:, 1:])


def test_kalman_correction_relaxes_to_zero_without_evidence() -> None:
    kf = ConfigKalman(M, prior_sd=0.3, memory_mm=10.0, max_step=10.0)
    kf.update(np.ones(M), np.full(M, 1.0), np.full(GEOM.n_segments, 0.1))
    assert np.abs(kf.d).max() > 0.01
    kf.relax(0.0)  # at rest: nothing changes
    d = kf.d.copy()
    kf.relax(0.0)
    np.testing.assert_array_equal(kf.d, d)
    kf.relax(200.0)  # far away: the prior again
    assert np.abs(kf.d).max() < 1e-6 and np.allclose(kf.cov, kf.p0[None], atol=1e-8)
