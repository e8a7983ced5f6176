"""Camera latency apart from servo lag (issue 16): a sweep on a cheap synthetic signal path.

Commands from the babbling policy pass through a first-order servo lag τ (zero-order hold, as the
twin's actuators); the camera sees the resulting PCC node positions at 30 fps, each frame stamped
``latency`` after the control tick whose state it shows, with 0.3 mm of position noise. No video
is rendered: the estimator takes pose arrays. The truth is the generator's, never the estimator's.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from robot.config import robot_config
from robot.data.babbling import BabblingConfig, ProbeConfig, generate_schedule
from robot.data.curation_signals import (
    LatencyConfig,
    estimate_latency_and_servo,
    fit_servo_lag,
    servo_filter,
)
from robot.kinematics import Geometry, RackBounds, pcc_forward
from tests.fixtures.params import fixture_params, fixture_root, section

FPS, DT = 30.0, 0.02
FRAME_MS = 1e3 / FPS


def _commands(kind: str, steps: int, seed: int) -> np.ndarray:
    robot = robot_config(fixture_params())
    n2 = 2 * robot.n_segments
    if kind == "babble":
        return generate_schedule(dataclasses.replace(section(BabblingConfig, "collect.babbling"), probe=dataclasses.replace(section(ProbeConfig, "collect.babbling.probe"), fraction=0.0)), RackBounds.from_config(robot),
                                 robot.rate_limit_mm, steps, np.full(n2, 70.0), np.random.default_rng(seed)).q
    t = np.arange(steps) * DT  # slow smooth motion: a first-order lag looks like a pure delay
    sign = np.resize([1.0, -1.0], n2)
    return 70 + 20 * np.sin(2 * np.pi * t / 12.0)[:, None] * np.linspace(0.5, 1, n2)[None] \
        + 10 * np.sin(2 * np.pi * t / 17.0)[:, None] * sign[None]


def _synth(lat_ms: float, tau_ms: float, kind: str = "babble", steps: int = 3000, seed: int = 0,
           noise_mm: float = 0.3) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    g = Geometry.from_config(robot_config(fixture_params()))
    rng = np.random.default_rng(seed)
    q = _commands(kind, steps, seed)
    t_cmd = (np.arange(len(q)) * DT * 1e9).astype(np.int64)
    y = servo_filter(q, DT, tau_ms / 1e3)  # rack positions after each control step
    t_cap = 7e6 + np.arange(int((t_cmd[-1] * 1e-9 - 0.1) * FPS)) * 1e9 / FPS
    tick = np.clip(np.ceil(t_cap / (DT * 1e9)).astype(int), 1, len(q))  # the state shown: after step tick−1
    poses = pcc_forward(y[tick - 1], g)
    poses[..., :2] += rng.normal(0, noise_mm, poses[..., :2].shape)
    t_rec = (tick * DT * 1e9 + lat_ms * 1e6).astype(np.int64)
    return t_rec, poses, t_cmd, q


def _estimate(lat_ms: float, tau_ms: float, cfg: LatencyConfig, **kw) -> dict:
    t_rec, poses, t_cmd, q = _synth(lat_ms, tau_ms, **kw)
    g = Geometry.from_config(robot_config(fixture_params()))
    return estimate_latency_and_servo(t_rec, poses, np.ones(len(t_rec), bool), t_cmd, q, g, cfg, DT, FPS)


def _check(lat_ms: float, tau_ms: float, r: dict) -> None:
    """Within one frame where the estimator says the motion separates the two; a warning where not."""
    if r["separable"]:
        assert r["warning"] is None
        assert abs(r["latency_ms"] - lat_ms) <= FRAME_MS, (lat_ms, tau_ms, r)
    else:
        assert r["warning"] and "not pinned down" in r["warning"]


FAST = dataclasses.replace(section(LatencyConfig, "curate.latency"), coarse_step_ms=8.0, fine_step_ms=1.0, servo_tau_step_ms=10.0)


@pytest.mark.parametrize("lat_ms,tau_ms", [(40.0, 100.0), (150.0, 0.0)])
def test_latency_apart_from_servo_lag(lat_ms: float, tau_ms: float) -> None:
    r = _estimate(lat_ms, tau_ms, FAST, steps=2000)
    assert r["separable"], r  # babbling has speed changes: the two are separable
    _check(lat_ms, tau_ms, r)
    assert abs(r["servo_lag_ms"] - tau_ms) <= 15.0, r


def test_slow_smooth_motion_warns() -> None:
    """A slow sinusoid trades latency against servo lag: the estimator must say so."""
    r = _estimate(70.0, 60.0, FAST, kind="sine", steps=2000)
    assert not r["separable"]
    _check(70.0, 60.0, r)


@pytest.mark.slow
def test_latency_servo_sweep() -> None:
    """Camera latency 40–150 ms × servo lag 0–100 ms: within one frame everywhere (babbling)."""
    errs = []
    for lat in (40.0, 70.0, 110.0, 150.0):
        for tau in (0.0, 30.0, 60.0, 100.0):
            r = _estimate(lat, tau, section(LatencyConfig, "curate.latency"), seed=int(lat + tau))
            assert r["separable"], (lat, tau, r)
            _check(lat, tau, r)
            errs.append(abs(r["latency_ms"] - lat))
    assert max(errs) <= FRAME_MS


def test_servo_lag_from_feedback() -> None:
    """With the servos' own reports the dead time and the first-order lag are fitted directly."""
    q = _commands("babble", 1500, 3)
    t_cmd = (np.arange(len(q)) * DT * 1e9).astype(np.int64)
    tau_ms, delay_ms = 45.0, 20.0
    y = servo_filter(q, DT, tau_ms / 1e3)  # y[k] is reached at t_k + dt; reported d later
    t_fb = t_cmd[1:] + int(delay_ms * 1e6)
    q_fb = y[:-1] + np.random.default_rng(0).normal(0, 0.02, y[:-1].shape)
    r = fit_servo_lag(t_cmd, q, t_fb, q_fb, DT, section(LatencyConfig, "curate.latency"))
    assert abs(r["servo_tau_ms"] - tau_ms) <= 5.0 and abs(r["servo_delay_ms"] - delay_ms) <= 4.0, r
    assert r["r2"] > 0.9


def test_collect_draws_servo_lag_per_session() -> None:
    from robot.config import ParamsError, load_section
    from robot.data.collect import CollectConfig, session_sim

    params = fixture_params()
    p = fixture_root(params)
    cfg = dataclasses.replace(p.collect, servo_tau_s=[0.0, 0.1])
    taus = [session_sim(p.sim, cfg, k).plant.actuators.tau_s for k in range(6)]
    assert all(0.0 <= t <= 0.1 for t in taus) and len(set(taus)) == 6
    assert p.sim.plant.actuators.tau_s not in taus  # the params are not mutated
    assert [session_sim(p.sim, cfg, k) for k in range(6)] == [session_sim(p.sim, cfg, k) for k in range(6)]
    off = dataclasses.replace(cfg, servo_tau_s=[])
    assert session_sim(p.sim, off, 3) is p.sim
    with pytest.raises(ParamsError, match="servo_tau_s"):
        load_section(CollectConfig, "collect", {"collect": {**params["collect"], "servo_tau_s": [0.1, 0.0]}})
