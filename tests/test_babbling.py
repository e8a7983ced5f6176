"""Babbling schedules: rack range, rate limit, every command outside the bounds flagged, seeds."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from robot.config import robot_config
from robot.data.babbling import PROBE, BabblingConfig, ProbeConfig, check_schedule, generate_schedule
from robot.kinematics import RackBounds
from tests.fixtures.params import fixture_params, section


def _bounds(n: int) -> tuple[RackBounds, float]:
    cfg = robot_config(fixture_params())
    if n != cfg.n_segments:
        b = RackBounds.from_config(cfg)
        return RackBounds(b.rack_min, b.rack_max, b.f_min[:n], b.f_max[:n]), cfg.rate_limit_mm
    return RackBounds.from_config(cfg), cfg.rate_limit_mm


@pytest.mark.parametrize("n", [5, 3])
def test_schedule_is_safe_and_flags_probes(n: int) -> None:
    bounds, rate = _bounds(n)
    cfg = dataclasses.replace(section(BabblingConfig, "collect.babbling"), probe=dataclasses.replace(section(ProbeConfig, "collect.babbling.probe"), fraction=0.6))
    s = generate_schedule(cfg, bounds, rate, 3000, np.full(2 * n, 70.0), np.random.default_rng(1))
    assert s.q.shape == (3000, 2 * n)
    check_schedule(s, bounds, rate)  # rack range, rate limit, unflagged outside-bounds steps
    assert s.beyond_bounds.any(), "probes must go past the controller's bounds"
    assert np.all(s.phase[s.beyond_bounds] == PROBE)
    outside = ~bounds.is_feasible(s.q)
    assert np.all(s.beyond_bounds[outside])
    # within the absolute rack range even when past the coupling bounds
    assert s.q.min() >= bounds.rack_min - 1e-9 and s.q.max() <= bounds.rack_max + 1e-9
    assert any(p.get("segment") for p in s.probes)


def test_schedule_varied_steps_and_dwell() -> None:
    bounds, rate = _bounds(5)
    s = generate_schedule(section(BabblingConfig, "collect.babbling"), bounds, rate, 4000, np.full(10, 70.0), np.random.default_rng(2))
    step = np.abs(np.diff(s.q, axis=0)).max(1)
    assert (step < 1e-9).mean() > 0.02  # dwell
    moving = step[step > 1e-9]
    assert np.percentile(moving, 90) > 2 * np.percentile(moving, 10)  # varied step sizes


def test_schedule_deterministic() -> None:
    bounds, rate = _bounds(5)
    a = generate_schedule(section(BabblingConfig, "collect.babbling"), bounds, rate, 500, np.full(10, 70.0), np.random.default_rng(7))
    b = generate_schedule(section(BabblingConfig, "collect.babbling"), bounds, rate, 500, np.full(10, 70.0), np.random.default_rng(7))
    np.testing.assert_array_equal(a.q, b.q)


def test_check_schedule_rejects_unflagged() -> None:
    bounds, rate = _bounds(5)
    s = generate_schedule(dataclasses.replace(section(BabblingConfig, "collect.babbling"), probe=dataclasses.replace(section(ProbeConfig, "collect.babbling.probe"), fraction=1.0)), bounds, rate, 1500,
                          np.full(10, 70.0), np.random.default_rng(3))
    assert s.beyond_bounds.any()
    s.beyond_bounds[:] = False
    with pytest.raises(AssertionError, match="unflagged"):
        check_schedule(s, bounds, rate)


def test_dither_and_leg_kinds_identify_the_jacobian() -> None:
    """Dither decorrelates Δq_cmd from Δq_hist; Easy legs add Easy states; flip legs reverse bends. Still safe."""
    from robot.kinematics import Geometry
    from robot.kinematics.difficulty import classify, difficulty_config
    from robot.kinematics.pcc import segment_bend_length

    bounds, rate = _bounds(5)
    geom = Geometry.from_config(robot_config(fixture_params()))
    bab = section(BabblingConfig, "collect.babbling")
    # base: plain random walks (no dither, no Easy or flip legs, no node-overlap floor), no probing
    plain = dataclasses.replace(bab.walk, dither_mm=0.0, easy_fraction=0.0, flip_fraction=0.0, min_segment_mean_mm=0.0)
    base = dataclasses.replace(bab, walk=plain, probe=dataclasses.replace(bab.probe, fraction=0.0))
    new = dataclasses.replace(base, walk=dataclasses.replace(plain, dither_mm=0.4, easy_fraction=0.3, flip_fraction=0.2))
    flip = dataclasses.replace(base, walk=dataclasses.replace(plain, flip_fraction=0.6))
    out = {}
    for name, cfg in (("base", base), ("new", new), ("flip", flip)):
        s = generate_schedule(cfg, bounds, rate, 4000, np.full(10, 70.0), np.random.default_rng(4), geom.c_mm)
        check_schedule(s, bounds, rate)
        dq = np.diff(s.q, axis=0)
        c, h = dq[1:], dq[:-1]
        mv = (np.linalg.norm(c, axis=1) > 1e-9) & (np.linalg.norm(h, axis=1) > 1e-9)
        cos = (c[mv] * h[mv]).sum(1) / np.linalg.norm(c[mv], axis=1) / np.linalg.norm(h[mv], axis=1)
        theta, _ = segment_bend_length(s.q, geom)
        # reversals across the forced-bending onset: from θ_i > θ0 to θ_i < −θ0 or back (θ0 = 0.3 rad)
        rev = 0
        for th in theta.T:
            big = np.sign(th[np.abs(th) > 0.3])
            rev += int(np.sum(np.diff(big) != 0))
        out[name] = {"collinear": float(np.mean(cos > 0.99)),
                     "easy": float(np.mean(classify(s.q, geom, bounds, difficulty_config(fixture_params())) == "easy")),
                     "reversals": rev}
    assert out["new"]["collinear"] < 0.5 * out["base"]["collinear"], out
    assert out["new"]["easy"] > 2 * out["base"]["easy"], out
    assert out["flip"]["reversals"] > 1.5 * out["base"]["reversals"], out
