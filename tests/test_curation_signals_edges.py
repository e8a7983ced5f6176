"""Edge cases and exact values of robot/data/curation_signals.py that its main tests left open:
each test here kills mutants that survived them (scripts/mutation.sh; docs/mutation.md)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from robot.data import curation_signals as cs
from robot.data.curation_signals import (
    InferConfig,
    JamConfig,
    LatencyConfig,
    chain_unwrap_headings,
    detect_jams,
    dilate,
    interp_rows,
    inverse_pcc,
    observed_racks,
    runs,
    servo_filter,
    servo_response,
    spike_mask,
)
from robot.kinematics import Geometry, pcc_forward

# two segments of distinct widths and a non-zero length offset: a swapped index or a dropped l0 shows
G2 = Geometry(np.array([12.0, 20.0]), 5.0)


def _x_loc(theta: float, length: float) -> list[float]:
    """A PCC segment's local end pose, written from the arc (not from the library)."""
    if theta == 0.0:
        return [0.0, length, 0.0]
    return [length * 2.0 * np.sin(theta / 2) ** 2 / theta, length * np.sin(theta) / theta, theta]


# --------------------------------------------------------------------------- headings, inverse PCC, interpolation


def test_chain_unwrap_wraps_the_first_heading_and_keeps_xy() -> None:
    """The base heading is wrapped into [−π, π) and the chain follows it; x, y and the input untouched.
    Catches a changed wrap (offset, period, sign), a chain that starts at node 2, writing into the input."""
    p = np.zeros((2, 3, 3))
    p[..., 0] = [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]
    p[..., 1] = [[-1.0, -2.0, -3.0], [-4.0, -5.0, -6.0]]
    p[0, :, 2] = [4.0, 4.5, -1.5]
    p[1, :, 2] = [-3.5, 0.2 - 2 * np.pi, 0.9]
    before = p.copy()
    out = chain_unwrap_headings(p)
    np.testing.assert_array_equal(p, before)
    np.testing.assert_array_equal(out[..., :2], before[..., :2])
    tau = 2 * np.pi
    np.testing.assert_allclose(out[0, :, 2], [4.0 - tau, 4.5 - tau, -1.5], atol=1e-12)
    np.testing.assert_allclose(out[1, :, 2], [-3.5 + tau, 0.2, 0.9], atol=1e-12)


def test_chain_unwrap_half_turn_and_nan() -> None:
    """A step of exactly π goes to −π (the wrap is half-open); a NaN heading stays NaN and the next node,
    having no finite predecessor, keeps its raw value (not wrapped), the one after chains on it again."""
    p = np.zeros((1, 5, 3))
    p[0, :, 2] = [0.0, np.pi, np.nan, 2.0 + 2 * np.pi, 2.5 + 4 * np.pi]
    out = chain_unwrap_headings(p)[0, :, 2]
    np.testing.assert_array_equal(out[:2], [0.0, -np.pi])
    assert np.isnan(out[2])
    np.testing.assert_allclose(out[3:], [2.0 + 2 * np.pi, 2.5 + 2 * np.pi], atol=1e-12)


def test_inverse_pcc_exact_racks() -> None:
    """Rack positions from hand-made local poses: θ·c for the difference, L − l0 for the mean, per segment
    (distinct widths), over a leading frame axis; the small-angle series exact to 1e-13 (catches a changed
    series term or threshold branch); negative and near-π bends through the chord formula."""
    x = np.array([[_x_loc(0.8, 100.0), _x_loc(-0.5, 60.0)],
                  [_x_loc(1e-4, 80.0), _x_loc(0.0, 70.0)],
                  [_x_loc(-1.5e-4, 90.0), _x_loc(3.0, 40.0)]])
    q = inverse_pcc(x, G2)
    expect = np.array([[95 + 6 * 0.8, 95 - 6 * 0.8, 55 - 10 * 0.5, 55 + 10 * 0.5],
                       [75 + 6e-4, 75 - 6e-4, 65.0, 65.0],
                       [85 - 9e-4, 85 + 9e-4, 35 + 30.0, 35 - 30.0]])
    assert q.shape == (3, 4)
    np.testing.assert_allclose(q, expect, rtol=1e-13, atol=1e-11)


def test_observed_racks_from_node_poses() -> None:
    """Racks rebuilt from world node poses (a PCC chain) are the commanded ones (observed_racks had no test)."""
    q = np.array([[99.8, 90.2, 50.0, 60.0], [40.0, 47.0, 81.0, 73.0]])
    np.testing.assert_allclose(observed_racks(pcc_forward(q, G2), G2), q, atol=1e-9)


def test_interp_rows_exact_and_clamped() -> None:
    """Linear per column inside, the end values outside (w clamped to [0, 1]), a sample time gives its
    own row: catches a changed clamp, side of searchsorted, index bound or weight."""
    t = np.array([0, 10, 30], dtype=np.int64)
    v = np.array([[1.0, 100.0], [3.0, 80.0], [7.0, 20.0]])
    got = interp_rows(t, v, np.array([-5, 0, 5, 10, 20, 30, 40]))
    np.testing.assert_allclose(got, [[1, 100], [1, 100], [2, 90], [3, 80], [5, 50], [7, 20], [7, 20]])


def test_interp_rows_repeated_time_and_tiny_gap() -> None:
    """At a repeated time the later row rules (searchsorted side='right'); a gap below 1 ns is floored
    to 1 (so w = Δt/1 there, not Δt/gap)."""
    t = np.array([0.0, 10.0, 10.0, 20.0])
    v = np.array([[0.0], [1.0], [5.0], [6.0]])
    np.testing.assert_allclose(interp_rows(t, v, np.array([5.0, 10.0, 15.0]))[:, 0], [0.5, 5.0, 5.5])
    t2 = np.array([0.0, 0.5, 4.5])
    v2 = np.array([[0.0], [2.0], [10.0]])
    np.testing.assert_allclose(interp_rows(t2, v2, np.array([0.25, 2.5]))[:, 0], [0.5, 6.0])


def test_servo_filter_step_response() -> None:
    """First-order lag of a step: q0 + (x − q0)(1 − aᵏ), a = exp(−dt/τ), per column; τ ≤ 0 returns the input.
    Catches a changed pole, gain, the q[0] offset and the τ ≤ 0 test."""
    q = np.array([[5.0, -2.0]] + [[15.0, 4.0]] * 4)
    a = np.exp(-0.02 / 0.05)
    k = np.arange(5)[:, None]
    expect = q[0] + (q[1] - q[0]) * (1 - a ** k)
    np.testing.assert_allclose(servo_filter(q, 0.02, 0.05), expect, rtol=1e-12)
    a2 = np.exp(-0.02 / 1.5)  # a lag beyond 1 s is still filtered
    np.testing.assert_allclose(servo_filter(q, 0.02, 1.5), q[0] + (q[1] - q[0]) * (1 - a2 ** k), rtol=1e-12)
    assert servo_filter(q, 0.02, 0.0) is q and servo_filter(q, 0.02, -1.0) is q


def test_servo_response_times_and_positions() -> None:
    """Samples at t_k + dt + d (ns, float) of the filtered commands; the dead time defaults to 0."""
    t = np.array([0, 20_000_000, 40_000_000], dtype=np.int64)
    q = np.array([[1.0], [3.0], [3.0]])
    tt, qq = servo_response(t, q, 0.02, 50.0, 7.0)
    assert tt.dtype == np.float64
    np.testing.assert_allclose(tt, [27e6, 47e6, 67e6])
    a = np.exp(-0.4)
    np.testing.assert_allclose(qq[:, 0], [1.0, 1 + 2 * (1 - a), 1 + 2 * (1 - a * a)], rtol=1e-12)
    tt0, qq0 = servo_response(t, q, 0.02, 0.0)
    np.testing.assert_allclose(tt0, [20e6, 40e6, 60e6])
    np.testing.assert_array_equal(qq0, q)


def test_grid_includes_hi_and_collapses() -> None:
    """[lo, hi] inclusive on the step; a single point where hi ≤ lo (even with step 0: no τ search)."""
    np.testing.assert_allclose(cs._grid(0.0, 10.0, 2.5), [0.0, 2.5, 5.0, 7.5, 10.0])
    np.testing.assert_array_equal(cs._grid(5.0, 2.0, 1.0), [5.0])
    np.testing.assert_array_equal(cs._grid(3.0, 3.0, 0.0), [3.0])


# --------------------------------------------------------------------------- runs, dilate, spikes


def test_runs_exact() -> None:
    assert runs(np.array([1, 1, 0, 1, 0, 0, 1], bool)) == [(0, 2), (3, 4), (6, 7)]
    assert runs(np.zeros(4, bool)) == []
    assert runs(np.array([0, 1, 1, 1], bool)) == [(1, 4)]


def test_dilate_exact() -> None:
    """±pad around each True, clipped at both ends; pad 0 and an empty mask give a copy (not the input)."""
    m = np.zeros(10, bool)
    m[[3, 9]] = True
    np.testing.assert_array_equal(dilate(m, 2), [0, 1, 1, 1, 1, 1, 0, 1, 1, 1])
    one = np.zeros(8, bool)
    one[0] = True
    np.testing.assert_array_equal(dilate(one, 1), [1, 1, 0, 0, 0, 0, 0, 0])
    same = dilate(m, 0)
    np.testing.assert_array_equal(same, m)
    assert same is not m
    empty = np.zeros(5, bool)
    e = dilate(empty, 3)
    assert not e.any() and e is not empty


def _res(x: list[float], y: list[float] | None = None) -> np.ndarray:
    r = np.zeros((len(x), 1, 2))
    r[:, 0, 0] = x
    if y is not None:
        r[:, 0, 1] = y
    return r


def test_spike_mask_threshold_is_strict_on_the_xy_norm() -> None:
    """A 3-4-5 spike: deviation 5 (the x-y norm, not a component); flagged above 4.9, not at 5.0."""
    r = _res([0, 0, 0, 3, 0, 0, 0, 0], [0, 0, 0, 4, 0, 0, 0, 0])
    u = np.ones(8, bool)
    np.testing.assert_array_equal(np.flatnonzero(spike_mask(r, u, 3, 4.9)), [3])
    assert not spike_mask(r, u, 3, 5.0).any()


def test_spike_mask_window_is_made_odd() -> None:
    """Window 4 → 5 frames: a two-frame spike departs from its median; window 2 → 3 (and 1 → the floor 3):
    it is its own median. Catches a changed `| 1` and floor."""
    r = _res([0, 0, 0, 6, 6, 0, 0, 0])
    u = np.ones(8, bool)
    np.testing.assert_array_equal(np.flatnonzero(spike_mask(r, u, 4, 1.0)), [3, 4])
    np.testing.assert_array_equal(np.flatnonzero(spike_mask(r, u, 5, 1.0)), [3, 4])
    assert not spike_mask(r, u, 2, 1.0).any() and not spike_mask(r, u, 1, 1.0).any()
    r3 = _res([0, 0, 0, 6, 6, 6, 0, 0, 0, 0])  # three in a row: a 7-frame median (window 6) still flags them
    np.testing.assert_array_equal(np.flatnonzero(spike_mask(r3, np.ones(10, bool), 6, 1.0)), [3, 4, 5])


def test_spike_mask_skips_unusable_and_nan_frames() -> None:
    """Unusable and non-finite frames are neither flagged nor part of the running median: with frame 3 out,
    frame 2's 5 stands alone among its usable neighbours (0, 0) and is flagged."""
    r = _res([0, 0, 5, 5, 0, 0, 9, 0])
    u = np.ones(8, bool)
    u[3] = False
    r[6, 0, 1] = np.nan
    np.testing.assert_array_equal(np.flatnonzero(spike_mask(r, u, 3, 1.0)), [2])


def test_spike_mask_needs_three_frames_and_takes_the_worst_node() -> None:
    """Three usable frames are enough, two are not; the worst node decides."""
    r = np.zeros((5, 2, 2))
    r[2, 0, 0] = 2.0  # node 1: below the threshold
    r[2, 1, 1] = 6.0  # node 2: above
    u = np.array([False, True, True, True, False])
    np.testing.assert_array_equal(spike_mask(r, u, 3, 3.0), [0, 0, 1, 0, 0])
    u2 = np.array([False, False, True, True, False])
    assert not spike_mask(r, u2, 3, 3.0).any()


# --------------------------------------------------------------------------- jams and snaps

JC = JamConfig(window_steps=4, min_command_mm=4.0, ratio=0.5, snap_mm=2.0, near_bound_mm=3.0, pad_steps=0,
               min_steps=2)


def _stall() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One segment commanded +1 mm/step (both racks), observed stalling at step 5; rack R 2.5 mm from a bound."""
    i = np.arange(12, dtype=np.float64)
    q = np.stack([50 + i, 50 + i], 1)
    obs = np.stack([50 + np.minimum(i, 5), 50 + np.minimum(i, 5)], 1)
    margins = np.tile([10.0, 2.5], (12, 1))
    return q, obs, margins


def test_detect_jams_exact_record() -> None:
    """Window 4, command 4 ≥ min_command (inclusive): the observed change 1, 0, 0, 0 at steps 8..11 is below
    ratio·4 = 2 (2 at step 7 is not: strict); onset half a window before; the rack nearest its bound (R = 1)."""
    q, obs, margins = _stall()
    jam, snap, recs = detect_jams(q, obs, np.ones(12, bool), margins, JC)
    np.testing.assert_array_equal(np.flatnonzero(jam), [8, 9, 10, 11])
    assert not snap.any()
    assert recs == [{"kind": "jam", "segment": 1, "rack": 1, "start": 8, "stop": 12, "onset": 6,
                     "q_onset": [56.0, 56.0]}]
    jam2, snap2, _ = detect_jams(q, obs, np.ones(12, bool), margins, dataclasses.replace(JC, pad_steps=2))
    np.testing.assert_array_equal(np.flatnonzero(jam2), [6, 7, 8, 9, 10, 11])
    assert not snap2.any()


def test_detect_jams_near_bound_strict_and_obs_ok() -> None:
    """A margin equal to near_bound is not near (strict); a window whose start step is not observed is not
    judged (step 8 needs step 4)."""
    q, obs, margins = _stall()
    margins[:10, 1] = 3.0
    _, _, recs = detect_jams(q, obs, np.ones(12, bool), margins, JC)
    assert [(r["start"], r["stop"], r["onset"]) for r in recs] == [(10, 12, 8)]
    q, obs, margins = _stall()
    ok = np.ones(12, bool)
    ok[4] = False
    jam, _, recs = detect_jams(q, obs, ok, margins, JC)
    np.testing.assert_array_equal(np.flatnonzero(jam), [9, 10, 11])
    assert recs[0]["onset"] == 7 and recs[0]["q_onset"] == [57.0, 57.0]


def test_detect_jams_short_run_dropped_and_snap_record() -> None:
    """Segment 2, commanded −0.5 mm/step, observed +3 mm off for one step: a snap at steps 6 and 7 (one-step
    change 3 beyond the command), the rack nearest its bound at the snap's start (R, index 3, from step 6);
    the one-step 'jam' the jump makes at step 6 is shorter than min_steps and dropped. Segment 1 jumps by
    exactly snap_mm (not a snap: strict) and is never commanded (no jam)."""
    t = 12
    i = np.arange(t, dtype=np.float64)
    q = np.zeros((t, 4))
    q[:, 0:2] = 60.0
    q[:, 2] = q[:, 3] = 80 - 0.5 * i
    obs = q.copy()
    obs[6, 2:] += 3.0
    obs[9:, 0:2] += 2.0
    margins = np.zeros((t, 4))
    margins[:, 0:2] = 1.0
    margins[:, 2] = 1.0
    margins[:, 3] = np.where(i < 6, 4.0, 0.5)
    cfg = dataclasses.replace(JC, min_command_mm=1.0)
    jam, snap, recs = detect_jams(q, obs, np.ones(t, bool), margins, cfg)
    assert not jam.any()
    np.testing.assert_array_equal(np.flatnonzero(snap), [6, 7])
    assert recs == [{"kind": "snap", "segment": 2, "rack": 3, "start": 6, "stop": 8, "onset": 6,
                     "q_onset": q[6].tolist()}]
    jam1, snap1, recs1 = detect_jams(q, obs, np.ones(t, bool), margins, dataclasses.replace(cfg, min_steps=1))
    np.testing.assert_array_equal(np.flatnonzero(jam1), [6])
    assert [r["kind"] for r in recs1] == ["jam", "snap"] and recs1[0]["onset"] == 4
    np.testing.assert_array_equal(snap1, snap)
    ok = np.ones(t, bool)
    ok[6] = False  # the snap's frame not observed: neither step 6 nor 7 can be judged
    _, snap_ok, recs_ok = detect_jams(q, obs, ok, margins, cfg)
    assert not snap_ok.any() and recs_ok == []
    _, snap_pad, _ = detect_jams(q, obs, np.ones(t, bool), margins, dataclasses.replace(cfg, pad_steps=1))
    np.testing.assert_array_equal(np.flatnonzero(snap_pad), [5, 6, 7, 8])


def test_detect_jams_shortest_sessions() -> None:
    """Two steps suffice for a snap; window + 1 steps for a jam at the last step."""
    q = np.array([[50.0, 50.0], [50.0, 50.0]])
    obs = q.copy()
    obs[1] += 3.0
    _, snap, recs = detect_jams(q, obs, np.ones(2, bool), np.ones((2, 2)), JC)
    np.testing.assert_array_equal(snap, [False, True])
    assert recs[0]["rack"] == 0
    i = np.arange(5, dtype=np.float64)
    q5 = np.stack([50 + i, 50 + i], 1)
    jam, _, recs5 = detect_jams(q5, np.full((5, 2), 50.0), np.ones(5, bool), np.ones((5, 2)),
                                dataclasses.replace(JC, min_steps=1))
    np.testing.assert_array_equal(jam, [0, 0, 0, 0, 1])
    assert recs5[0]["onset"] == 2


# --------------------------------------------------------------------------- latency: the pieces

G1 = Geometry(np.array([15.0]), 8.0)  # one segment: cheap PCC for the latency searches


def test_strided_frames_exact() -> None:
    """Stride n // max(max_frames, 2) (at least 1), pairs only between usable finite frames, NaN → 0,
    pairs cut into consecutive blocks."""
    t = np.arange(10, dtype=np.int64) * 100
    poses = np.zeros((10, 3, 3))
    poses[:, :, 0] = np.arange(10)[:, None] + 0.1 * np.arange(3)[None]
    poses[:, :, 1] = -np.arange(10)[:, None] - 0.01 * np.arange(3)[None]
    poses[8, 1, 1] = np.nan
    usable = np.ones(10, bool)
    usable[6] = False
    s = cs._strided_frames(t, poses, usable, 4, 3)
    assert s.t_f.dtype == np.float64
    np.testing.assert_array_equal(s.t_f, [0, 200, 400, 600, 800])
    assert s.pos.shape == (5, 2, 2)
    np.testing.assert_array_equal(s.pos[1], [[2.1, -2.01], [2.2, -2.02]])
    np.testing.assert_array_equal(s.pos[4], [[8.1, 0.0], [8.2, -8.02]])
    np.testing.assert_array_equal(s.pair_ok, [True, True, False, False])
    np.testing.assert_array_equal(s.block, [0, 0, 1, 2])
    assert s.n_blocks == 3
    np.testing.assert_array_equal(cs._strided_frames(t, poses, usable, 1).t_f, [0, 500])
    few = cs._strided_frames(t, poses, usable, 100)
    np.testing.assert_array_equal(few.t_f, t)
    np.testing.assert_array_equal(few.block, np.zeros(9))


def _pair_case() -> dict:
    """13 frame pairs of a one-node track: pair 4 not usable, pair 7 below min_motion (|(1, 1)|), pair 2
    exactly at it (|(3, 4)| = 5: moves); observed steps = predicted + distinct errors; 3 blocks."""
    steps = np.array([[6, 1], [0, 7], [3, 4], [-8, 2], [5, 5], [9, -1], [-2, -6], [1, 1], [7, 3], [0, -9],
                      [-6, 4], [8, 8], [-5, -5]], dtype=np.float64)
    err = np.array([[0.5, 0], [0, -1], [1, 1], [0.25, 0], [3, 3], [0, 0.5], [-1, 0], [0, 0], [2, -2],
                    [0.75, 0], [0, 0.125], [-3, 4], [1.5, 0]])
    nodes = np.vstack([[10.0, 20.0], [10.0, 20.0] + np.cumsum(steps, 0)])  # (14, 2)
    pos = np.vstack([[11.0, 19.0], [11.0, 19.0] + np.cumsum(steps + err, 0)])[:, None, :]
    pair_ok = np.ones(13, bool)
    pair_ok[4] = False
    block = np.array([0] * 5 + [1] * 5 + [2] * 3)
    t_f = np.arange(14) * 1e7
    return {"t_f": t_f, "pos": pos, "pair_ok": pair_ok, "t_pos": t_f - 3e6, "nodes": nodes, "block": block,
            "steps": steps, "err": err}


def _expected_terms(c: dict, drop_largest: bool) -> tuple[np.ndarray, ...]:
    use = [j for j in range(13) if c["pair_ok"][j] and np.hypot(*c["steps"][j]) >= 5.0]
    r = {j: float(np.sum(c["err"][j] ** 2)) for j in use}
    if drop_largest:
        use.remove(max(use, key=r.get))
    out = np.zeros((4, 3))
    for j in use:
        a, b = c["steps"][j] + c["err"][j], c["steps"][j]
        out[:, c["block"][j]] += [a @ b, a @ a, b @ b, r[j]]
    return out[0], out[1], out[2], out[3], len(use)


def test_pair_terms_exact_sums_per_block() -> None:
    """Sums of a·b, a·a, b·b, |a − b|² per block over the usable moving pairs, the predicted track read
    lag_ns earlier; with trim 0.1 of 11 pairs the largest residual is left out. Catches a changed motion
    test (≥), lag sign, block binning, trim quantile and any swapped sum."""
    c = _pair_case()
    args = (c["t_f"], c["pos"], c["pair_ok"], c["t_pos"], c["nodes"], 3e6, 5.0)
    for trim, drop in ((0.0, False), (0.1, True)):
        got = cs._pair_terms(*args, trim, c["block"], 3)
        want = _expected_terms(c, drop)
        for g, w in zip(got[:4], want[:4]):
            np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-12)
        assert got[4] == want[4]
    cfg = _lat_cfg(min_motion_mm=5.0, trim_fraction=0.1)
    s = cs._Strided(c["t_f"], c["pos"], c["pair_ok"], c["block"], 3)
    got = s.terms(c["t_pos"], c["nodes"], 3.0, cfg)
    np.testing.assert_allclose(got[0], _expected_terms(c, True)[0], rtol=1e-12)
    assert got[4] == 10


def test_pair_terms_needs_ten_moving_pairs() -> None:
    """Ten moving pairs vote; nine give zeros and a count of 0."""
    c = _pair_case()
    ok = c["pair_ok"].copy()
    ok[0] = False  # 10 moving pairs left
    got = cs._pair_terms(c["t_f"], c["pos"], ok, c["t_pos"], c["nodes"], 3e6, 5.0, 0.0, c["block"], 3)
    assert got[4] == 10 and got[1].sum() > 0
    ok[1] = False  # 9
    got = cs._pair_terms(c["t_f"], c["pos"], ok, c["t_pos"], c["nodes"], 3e6, 5.0, 0.0, c["block"], 3)
    assert got[4] == 0
    for z in got[:4]:
        np.testing.assert_array_equal(z, np.zeros(3))


def test_latency_uncertainty_exact() -> None:
    """Best lag per block (an all-NaN block skipped), their spread, 2·1.4826·MAD/√n, and the lag width of
    the residual region within (1 + 5.99/(2·used)) of the best: 40 → bound 40.2 with used = 599, so 40.19
    is in, 40.22 and 40.3 out. Catches a changed χ² value, degrees of freedom, MAD scale, comparison."""
    lags = np.array([0.0, 10.0, 20.0, 30.0, 40.0])
    sse = np.array([[40.3, 40.1, 45.0, 80.0, np.nan], [90.0, 41.0, 40.0, 40.19, 40.22]])
    bscore = np.full((2, 5, 5), np.nan)
    bscore[0, 1, 0] = 0.9  # block 0 → 10
    bscore[1, 2, 1], bscore[0, 2, 1] = 0.8, 0.7  # block 1 → 20
    bscore[1, 1, 2], bscore[1, 4, 2] = 0.95, 0.5  # block 2 → 10
    bscore[0, 3, 3] = 0.6  # block 3 → 30; block 4 all NaN
    blk, spread, unc, width = cs._latency_uncertainty(lags, sse, bscore, 599)
    assert blk == [10.0, 20.0, 10.0, 30.0]
    assert spread == 20.0
    assert unc == pytest.approx(2 * 1.4826 * 5.0 / 2.0, rel=1e-12)
    assert width == 20.0
    one = cs._latency_uncertainty(lags, sse, bscore[..., :1], 599)
    assert one[0] == [10.0] and one[1] == float("inf") and one[2] == float("inf")
    two = cs._latency_uncertainty(lags, sse, bscore[..., :2], 599)
    assert two[1] == 10.0 and two[2] == float("inf")
    three = cs._latency_uncertainty(lags, sse, bscore[..., :3], 599)
    assert three[2] == pytest.approx(2 * 1.4826 * 0.0, abs=1e-15) and three[1] == 10.0
    with np.errstate(all="ignore"), pytest.warns(RuntimeWarning):
        none = cs._latency_uncertainty(lags, np.full_like(sse, np.nan), bscore, 0)
    assert none[3] == float("inf")


def _lat_cfg(**kw) -> LatencyConfig:
    base = dict(search_ms=[0.0, 60.0], coarse_step_ms=10.0, fine_step_ms=1.0, reference="commands",
                servo_tau_range_ms=[0.0, 40.0], servo_tau_step_ms=10.0, servo_delay_range_ms=[0.0, 50.0], blocks=4,
                max_uncertainty_frames=100.0, max_frames=1000, min_motion_mm=0.05, trim_fraction=0.1)
    return LatencyConfig(**{**base, **kw})


def _servo_session(lat_ms: float, tau_ms: float, seed: int = 0) -> tuple[np.ndarray, ...]:
    """Frames showing the servo response (τ) to random-walk commands, stamped lat_ms late, noise-free:
    the estimator's own model reproduces them exactly at (lat_ms, τ), so the optimum is exact."""
    rng = np.random.default_rng(seed)
    q = 70 + np.cumsum(rng.normal(0, 0.8, (400, 2)), 0)
    t_cmd = np.arange(400, dtype=np.int64) * 20_000_000
    t_pos, q_pos = servo_response(t_cmd, q, 0.02, tau_ms)
    nodes = pcc_forward(q_pos, G1)[:, 1:, :2].reshape(400, -1)
    t_f = np.arange(3e8, 7.5e9, 1e9 / 30).astype(np.int64)
    poses = np.zeros((len(t_f), 2, 3))
    poses[:, 1, :2] = interp_rows(t_pos, nodes, t_f - lat_ms * 1e6)
    return t_f, poses, t_cmd, q


def test_servo_nodes_cached_per_tau() -> None:
    """PCC nodes of the servo response, flattened per time; the same τ is served from the cache."""
    _, _, t_cmd, q = _servo_session(30.0, 10.0)
    nodes_for = cs._ServoNodes(t_cmd, q, 0.02, G1)
    t_pos, nodes = nodes_for(20.0)
    tt, qq = servo_response(t_cmd, q, 0.02, 20.0)
    np.testing.assert_array_equal(t_pos, tt)
    np.testing.assert_allclose(nodes, pcc_forward(qq, G1)[:, 1, :2], rtol=1e-14)
    again = nodes_for(20.0)
    assert again[0] is t_pos and again[1] is nodes
    assert nodes_for(10.0)[1] is not nodes


def test_latency_and_servo_exact_optimum() -> None:
    """Noise-free frames 37 ms late behind a 20 ms servo lag: exactly (37, 20), score 1; servo dead time 0
    (in L here), servo_lag = τ; frames_used counts the voting pairs (frame 10 unusable: two fewer); the
    uncertainty is the larger of the blocks' ± (2·1.4826·MAD/√n of block_latency_ms) and lr_width."""
    t_f, poses, t_cmd, q = _servo_session(37.0, 20.0)
    usable = np.ones(len(t_f), bool)
    usable[10] = False
    r = cs.estimate_latency_and_servo(t_f, poses, usable, t_cmd, q, G1, _lat_cfg(), 0.02, 1000.0)
    assert r["latency_ms"] == 37.0 and r["latency_ns"] == 37_000_000
    assert r["servo_tau_ms"] == 20.0 and r["servo_lag_ms"] == 20.0 and r["servo_delay_ms"] == 0.0
    assert r["score"] == pytest.approx(1.0, abs=1e-12)
    assert r["frames_used"] == len(t_f) - 3
    bl = np.asarray(r["block_latency_ms"])
    assert len(bl) == 4
    block_unc = 2 * 1.4826 * np.median(np.abs(bl - np.median(bl))) / 2.0
    assert r["latency_uncertainty_ms"] == pytest.approx(max(block_unc, r["lr_width_ms"]), rel=1e-12)
    assert r["separable"] is True and r["warning"] is None
    # separable when the uncertainty is at most max_uncertainty_frames frames (here 1 ms each), inclusive
    unc = r["latency_uncertainty_ms"]
    assert np.isfinite(unc)
    at = cs.estimate_latency_and_servo(t_f, poses, usable, t_cmd, q, G1, _lat_cfg(max_uncertainty_frames=unc),
                                       0.02, 1000.0)
    assert at["separable"] is True
    below = _lat_cfg(max_uncertainty_frames=float(np.nextafter(unc, -np.inf)))
    assert cs.estimate_latency_and_servo(t_f, poses, usable, t_cmd, q, G1, below, 0.02, 1000.0)["separable"] is False


def test_latency_and_servo_one_block_warns_exactly() -> None:
    """One block: no scatter to measure, so the uncertainty is infinite and the warning says what it saw."""
    t_f, poses, t_cmd, q = _servo_session(37.0, 20.0)
    r = cs.estimate_latency_and_servo(t_f, poses, np.ones(len(t_f), bool), t_cmd, q, G1, _lat_cfg(blocks=1),
                                      0.02, 30.0)
    assert r["latency_ms"] == 37.0 and r["servo_tau_ms"] == 20.0
    assert r["separable"] is False and r["latency_uncertainty_ms"] == float("inf")
    assert len(r["block_latency_ms"]) == 1
    assert r["warning"] == (
        "latency not pinned down to 100 frame by this session's motion: estimates across 1 blocks span inf ms "
        f"(±inf ms on the whole) and the residual allows {r['lr_width_ms']:.0f} ms of latency traded against "
        "servo lag (best 37.0 ms latency + 20 ms servo lag); record feedback.parquet or motion with speed "
        "changes to separate them")
    r0 = cs.estimate_latency_and_servo(t_f, poses, np.ones(len(t_f), bool), t_cmd, q, G1, _lat_cfg(blocks=0),
                                       0.02, 30.0)
    assert r0["latency_ms"] == 37.0 and len(r0["block_latency_ms"]) == 1  # blocks 0 is read as 1


def test_latency_and_servo_zero_lag_and_ranges_kept() -> None:
    """τ = 0 is found as 0 (the fine τ grid does not go below the range: τ < 0 filters like 0 and would
    tie); a truth beyond the searched ranges is clamped into them, not found outside."""
    t_f, poses, t_cmd, q = _servo_session(12.0, 0.0, seed=1)
    r = cs.estimate_latency_and_servo(t_f, poses, np.ones(len(t_f), bool), t_cmd, q, G1, _lat_cfg(), 0.02, 30.0)
    assert r["latency_ms"] == 12.0 and r["servo_tau_ms"] == 0.0
    t_f, poses, t_cmd, q = _servo_session(66.0, 47.0, seed=2)
    r = cs.estimate_latency_and_servo(t_f, poses, np.ones(len(t_f), bool), t_cmd, q, G1, _lat_cfg(), 0.02, 30.0)
    assert 0.0 <= r["latency_ms"] <= 60.0 and 0.0 <= r["servo_tau_ms"] <= 40.0
    t_f, poses, t_cmd, q = _servo_session(-5.0, 0.0, seed=3)
    r = cs.estimate_latency_and_servo(t_f, poses, np.ones(len(t_f), bool), t_cmd, q, G1, _lat_cfg(), 0.02, 30.0)
    assert r["latency_ms"] >= 0.0


def test_latency_and_servo_without_motion() -> None:
    """Commands static but for one 3 mm step: fewer than ten frame pairs move at any (L, τ), nothing votes,
    and the answer says so (every field). (With no moving pair at all _pair_terms raises instead: reported.)"""
    t_f, poses, t_cmd, q = _servo_session(37.0, 20.0)
    q = np.full_like(q, 70.0)
    q[200:, 0] = 73.0
    t_pos, q_pos = servo_response(t_cmd, q, 0.02, 20.0)
    poses[:, 1, :2] = interp_rows(t_pos, pcc_forward(q_pos, G1)[:, 1, :2], t_f - 37e6)
    r = cs.estimate_latency_and_servo(t_f, poses, np.ones(len(t_f), bool), t_cmd, q, G1, _lat_cfg(), 0.02, 30.0)
    assert r == {"latency_ns": None, "latency_ms": None, "servo_tau_ms": None, "servo_lag_ms": None, "score": None,
                 "latency_uncertainty_ms": None, "block_latency_ms": [], "separable": False,
                 "warning": "too little usable motion to estimate the latency", "frames_used": len(t_f) - 1}
