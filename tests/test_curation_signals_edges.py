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
from robot.kinematics import Geometry, pcc_forward, segment_bend_length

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
    # one chain without a frame axis, and two frame axes: the chain is the last-but-one axis
    np.testing.assert_allclose(chain_unwrap_headings(p[0])[:, 2], out[0, :, 2], atol=1e-12)
    np.testing.assert_allclose(chain_unwrap_headings(p[:, None])[:, 0, :, 2], out[..., 2], atol=1e-12)
    # integer input: a float64 copy (headings are not truncated)
    ints = chain_unwrap_headings(np.array([[0, 0, 4], [1, 1, 5]]))
    assert ints.dtype == np.float64
    np.testing.assert_allclose(ints[:, 2], [4 - tau, 5 - tau], atol=1e-12)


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
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a straight segment divides by no zero (the sine is only taken where used)
        np.testing.assert_allclose(inverse_pcc(np.array([_x_loc(0.0, 30.0), _x_loc(0.5, 20.0)]), G2),
                                   [25.0, 25.0, 15.0 + 5.0, 15.0 - 5.0], rtol=1e-13)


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
    np.testing.assert_allclose(tt, [27e6, 47e6, 67e6], rtol=1e-13)  # seconds → ns exactly (×1e9)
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
    np.testing.assert_array_equal(dilate(m, -1), m)  # a negative pad is no pad (not an erosion)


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


def test_spike_mask_ends_and_columns() -> None:
    """The running median repeats the end frame (mode 'nearest': frame 0 of 0, 6, 6, … is not a spike with a
    5-frame window) and runs per column (a steady x offset with y = 0 is no spike); the mask is boolean."""
    r = _res([0, 6, 6, 0, 0, 0, 0])
    got = spike_mask(r, np.ones(7, bool), 5, 1.0)
    assert got.dtype == bool
    np.testing.assert_array_equal(np.flatnonzero(got), [1, 2])
    assert not spike_mask(_res([10.0] * 6, [0.0] * 6), np.ones(6, bool), 3, 1.0).any()
    assert spike_mask(_res([1.0, 2.0]), np.ones(2, bool), 3, 1.0).dtype == bool


def test_spike_mask_skips_unusable_and_nan_frames() -> None:
    """Unusable and non-finite frames are neither flagged nor part of the running median: with frame 3 out,
    frame 2's 5 stands alone among its usable neighbours (0, 0) and is flagged."""
    r = _res([0, 0, 5, 5, 0, 0, 9, 0])
    u = np.ones(8, bool)
    u[3] = False
    r[6, 0, 1] = np.nan
    np.testing.assert_array_equal(np.flatnonzero(spike_mask(r, u, 3, 1.0)), [2])
    r2 = _res([0, 0, 5, 0, 5, 0, 0])
    r2[3, 0, 1] = np.nan  # usable but not finite: left out, so the two 5s are neighbours (a plateau, no spike)
    assert not spike_mask(r2, np.ones(7, bool), 3, 1.0).any()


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
    """Segment 2, commanded −0.5 mm/step (mean of two racks that differ), observed +3 mm off for one step: a snap at steps 6 and 7 (one-step
    change 3 beyond the command), the rack nearest its bound at the snap's start (R, index 3, from step 6);
    the one-step 'jam' the jump makes at step 6 is shorter than min_steps and dropped. Segment 1 jumps by
    exactly snap_mm (not a snap: strict) and is never commanded (no jam)."""
    t = 12
    i = np.arange(t, dtype=np.float64)
    q = np.zeros((t, 4))
    q[:, 0:2] = 60.0
    q[:, 2] = 80 - 0.5 * i + 0.8 * i  # segment 2 bends as it shortens: its racks differ, their mean is 80 − 0.5 i
    q[:, 3] = 80 - 0.5 * i - 0.8 * i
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


def test_detect_jams_every_run_and_segment() -> None:
    """Segment 1 of 2 (window 2, ratio 0.6): a one-step stall at step 5 (windows 5 and 6 lag: a run shorter
    than min_steps 3, dropped) and a long stall from step 11 (recorded): the runs after a dropped one are still read, and segment 1's events
    reach the masks although segment 2 has none. A two-step snap of segment 1 likewise."""
    t = 20
    i = np.arange(t, dtype=np.float64)
    q = np.zeros((t, 4))
    q[:, 0] = q[:, 1] = 50 + i
    q[:, 2:] = 70.0
    s_obs = np.array([50, 51, 52, 53, 54, 54, 55, 56, 57, 58, 59] + [59] * 9, dtype=np.float64)
    obs = q.copy()
    obs[:, 0] = obs[:, 1] = s_obs
    margins = np.tile([1.0, 1.5, 20.0, 20.0], (t, 1))
    cfg = JamConfig(window_steps=2, min_command_mm=1.0, ratio=0.6, snap_mm=2.0, near_bound_mm=3.0, pad_steps=0,
                    min_steps=3)
    jam, snap, recs = detect_jams(q, obs, np.ones(t, bool), margins, cfg)
    np.testing.assert_array_equal(np.flatnonzero(jam), np.arange(11, 20))
    assert not snap.any()
    assert [(r["kind"], r["segment"], r["rack"], r["start"], r["stop"], r["onset"]) for r in recs] == [
        ("jam", 1, 0, 11, 20, 10)]
    q2 = np.full((2, 4), 50.0)
    obs2 = q2.copy()
    obs2[1, 0:2] += 3.0
    _, snap2, recs2 = detect_jams(q2, obs2, np.ones(2, bool), np.tile([1.0, 1.5, 20.0, 20.0], (2, 1)), cfg)
    np.testing.assert_array_equal(snap2, [False, True])
    assert [(r["kind"], r["segment"]) for r in recs2] == [("snap", 1)]


def test_detect_jams_min_command_zero() -> None:
    """min_command 0 judges still windows too: a rack that is not commanded cannot lag its command (the
    observed change along sign(0) is 0, not ±∞), so a drifting observation is no jam."""
    q = np.full((6, 2), 50.0)
    obs = q - np.arange(6)[:, None] * 0.5
    cfg = dataclasses.replace(JC, window_steps=2, min_command_mm=0.0, min_steps=1)
    with np.errstate(all="ignore"):
        jam, snap, recs = detect_jams(q, obs, np.ones(6, bool), np.ones((6, 2)), cfg)
    assert not jam.any() and not snap.any() and recs == []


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


def test_pair_terms_two_nodes() -> None:
    """Two nodes (the second a copy of the first): every sum doubles, the pairs voting are the same."""
    c = _pair_case()
    pos2 = np.concatenate([c["pos"], c["pos"]], 1)
    nodes2 = np.concatenate([c["nodes"], c["nodes"]], 1)
    got = cs._pair_terms(c["t_f"], pos2, c["pair_ok"], c["t_pos"], nodes2, 3e6, 5.0, 0.1, c["block"], 3)
    want = _expected_terms(c, True)
    for g, w in zip(got[:4], want[:4]):
        np.testing.assert_allclose(g, 2 * w, rtol=1e-12, atol=1e-12)
    assert got[4] == want[4]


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


def test_pair_terms_without_any_moving_pair() -> None:
    """No pair moves (every predicted step below min_motion): zeros and a count of 0, as for nine (the bug:
    reshape(0, -1) of the empty selection raised ValueError before the count was looked at)."""
    c = _pair_case()
    got = cs._pair_terms(c["t_f"], c["pos"], c["pair_ok"], c["t_pos"], c["nodes"], 3e6, 1e9, 0.0, c["block"], 3)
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
    exact = sse.copy()
    exact[1, 2] = 0.0  # a noise-free optimum: the bound is 0 and the region is that cell (inclusive)
    assert cs._latency_uncertainty(lags, exact, bscore, 599)[3] == 0.0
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


def _servo_session(lat_ms: float, tau_ms: float, seed: int = 0, noise: float = 0.0) -> tuple[np.ndarray, ...]:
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
    if noise:
        poses[:, 1, :2] += rng.normal(0, noise, poses[:, 1, :2].shape)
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
    (in L here), servo_lag = τ; frames_used counts the voting pairs (frame 10 unusable, its pose bad: two
    fewer, and they do not vote); the
    uncertainty is the larger of the blocks' ± (2·1.4826·MAD/√n of block_latency_ms) and lr_width."""
    t_f, poses, t_cmd, q = _servo_session(37.0, 20.0)
    usable = np.ones(len(t_f), bool)
    usable[10] = False
    poses[10, 1, :2] += 25.0  # a bad pose, flagged: it must not vote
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
    assert all(b % 10.0 == 0.0 for b in bl)  # block estimates are read on the coarse lag grid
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
    and the answer says so (every field); with the commands fully static (no moving pair at all) the same
    answer (the bug: _pair_terms reshaped its empty selection to (0, -1) and raised ValueError)."""
    t_f, poses, t_cmd, q = _servo_session(37.0, 20.0)
    q = np.full_like(q, 70.0)
    q[200:, 0] = 73.0
    t_pos, q_pos = servo_response(t_cmd, q, 0.02, 20.0)
    poses[:, 1, :2] = interp_rows(t_pos, pcc_forward(q_pos, G1)[:, 1, :2], t_f - 37e6)
    r = cs.estimate_latency_and_servo(t_f, poses, np.ones(len(t_f), bool), t_cmd, q, G1, _lat_cfg(), 0.02, 30.0)
    assert r == {"latency_ns": None, "latency_ms": None, "servo_tau_ms": None, "servo_lag_ms": None, "score": None,
                 "latency_uncertainty_ms": None, "block_latency_ms": [], "separable": False,
                 "warning": "too little usable motion to estimate the latency", "frames_used": len(t_f) - 1}
    q_static = np.full_like(q, 70.0)
    t_pos, q_pos = servo_response(t_cmd, q_static, 0.02, 20.0)
    poses[:, 1, :2] = interp_rows(t_pos, pcc_forward(q_pos, G1)[:, 1, :2], t_f - 37e6)
    assert cs.estimate_latency_and_servo(t_f, poses, np.ones(len(t_f), bool), t_cmd, q_static, G1, _lat_cfg(),
                                         0.02, 30.0) == r


# --------------------------------------------------------------------------- latency against servo feedback


def test_alignment_score_exact() -> None:
    """Straight (θ = 0) segment: the node moves by exactly (0, Δq), so the moving pairs are known: 10 of 14
    (pair 3 unusable, |Δq| = 1 < 2 three times, Δq = 2 at the threshold counts). The score is the
    normalised correlation of observed and predicted steps; trim 0.1 leaves out the one outlier;
    nine moving pairs give NaN. Catches a changed lag sign, motion test, count floor, trim and formula."""
    dq = np.array([2, -3, 1, 4, 5, -2, 1, 3, -4, 2, 6, -1, 3, 2], dtype=np.float64)
    q1 = np.concatenate([[60.0], 60.0 + np.cumsum(dq), [99.0]])  # 16 reference samples
    q_ref = np.stack([q1, q1], 1)
    t_ref = np.arange(16) * 1e7
    t_frames = t_ref[:15] + 3e6
    err = np.zeros((14, 2))
    err[:, 0] = [0.5, 0, 0, 0, -0.25, 0, 0, 0.125, 0, 0, 0, 0, 0, 0]
    err[:, 1] = [0, 0.5, 0, 0, 0, 0.25, 0, 0, -0.5, 0, 0, 0, 0, 0]
    err[10] = [3.0, -4.0]  # the outlier
    pos = np.vstack([[0.0, 68.0], [0.0, 68.0] + np.cumsum(np.stack([np.zeros(14), dq], 1) + err, 0)])[:, None, :]
    ok = np.ones(14, bool)
    ok[3] = False
    use = ok & (np.abs(dq) >= 2.0)
    assert use.sum() == 10
    a = np.stack([np.zeros(14), dq], 1)[use] + err[use]
    b = np.stack([np.zeros(14), dq], 1)[use]
    want = np.sum(a * b) / np.sqrt(np.sum(a * a) * np.sum(b * b))
    got = cs._alignment_score(t_frames, pos, ok, t_ref, q_ref, G1, 3e6, 2.0)
    assert got == pytest.approx(want, rel=1e-12) and want < 0.99
    keep = use.copy()
    keep[10] = False  # the outlier: the only residual above the 0.9 quantile of the ten
    a2 = np.stack([np.zeros(14), dq], 1)[keep] + err[keep]
    b2 = np.stack([np.zeros(14), dq], 1)[keep]
    want2 = np.sum(a2 * b2) / np.sqrt(np.sum(a2 * a2) * np.sum(b2 * b2))
    assert cs._alignment_score(t_frames, pos, ok, t_ref, q_ref, G1, 3e6, 2.0, 0.1) == pytest.approx(want2, rel=1e-12)
    assert want2 > want + 0.1
    ok[0] = False
    assert np.isnan(cs._alignment_score(t_frames, pos, ok, t_ref, q_ref, G1, 3e6, 2.0))


def _feedback_session(lat_ms: float, static: bool = False) -> tuple[np.ndarray, ...]:
    """Frames showing the racks reported at t_ref, stamped lat_ms late, noise-free (exact at lat_ms)."""
    rng = np.random.default_rng(5)
    t_ref = np.arange(300, dtype=np.int64) * 10_000_000
    q = np.full((300, 2), 70.0) if static else 70 + np.cumsum(rng.normal(0, 0.7, (300, 2)), 0)
    t_f = t_ref[5:290] + int(lat_ms * 1e6)
    poses = pcc_forward(q[5:290], G1)
    return t_f, poses, t_ref, q


def test_estimate_latency_exact_and_curve() -> None:
    """The lag is found exactly (on the fine grid around the best coarse lag, also at either end of the
    coarse grid); the curve is (τ = 0, lag, score) at every coarse lag, each the alignment score there."""
    cfg = _lat_cfg(search_ms=[0.0, 40.0], trim_fraction=0.0)
    for lat in (23.0, 3.0, 38.0):
        t_f, poses, t_ref, q = _feedback_session(lat)
        r = cs.estimate_latency(t_f, poses, np.ones(len(t_f), bool), t_ref, q, G1, cfg)
        assert r["latency_ms"] == lat and r["latency_ns"] == int(lat * 1e6), (lat, r["latency_ms"])
        assert r["score"] == pytest.approx(1.0, abs=1e-12)
        assert r["frames_used"] == len(t_f) - 1
    assert [c[:2] for c in r["curve"]] == [[0.0, 0.0], [0.0, 10.0], [0.0, 20.0], [0.0, 30.0], [0.0, 40.0]]
    s = cs._strided_frames(t_f, poses, np.ones(len(t_f), bool), cfg.max_frames)
    for _, lag, sc in r["curve"]:
        assert sc == cs._alignment_score(s.t_f, s.pos, s.pair_ok, t_ref, q, G1, lag * 1e6, 0.05, 0.0)
    assert max(c[2] for c in r["curve"]) < 0.9999


def test_estimate_latency_trims_and_reports_no_motion() -> None:
    """With trim the outlier pairs do not vote (the curve shows the trimmed score); static racks: no lag,
    the curve still listed."""
    t_f, poses, t_ref, q = _feedback_session(23.0)
    cfg = _lat_cfg(search_ms=[0.0, 40.0], trim_fraction=0.2)
    r = cs.estimate_latency(t_f, poses, np.ones(len(t_f), bool), t_ref, q, G1, cfg)
    assert r["latency_ms"] == 23.0
    s = cs._strided_frames(t_f, poses, np.ones(len(t_f), bool), cfg.max_frames)
    assert r["curve"][1][2] == cs._alignment_score(s.t_f, s.pos, s.pair_ok, t_ref, q, G1, 10e6, 0.05, 0.2)
    t_f, poses, t_ref, q = _feedback_session(23.0, static=True)
    r = cs.estimate_latency(t_f, poses, np.ones(len(t_f), bool), t_ref, q, G1, cfg)
    assert {k: r[k] for k in ("latency_ns", "latency_ms", "score", "frames_used")} == {
        "latency_ns": None, "latency_ms": None, "score": None, "frames_used": len(t_f) - 1}
    assert len(r["curve"]) == 5 and all(np.isnan(c[2]) for c in r["curve"])


def _fb(delay_ms: float, tau_ms: float, n_fb: int = 245, noise: float = 0.0) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(7)
    q = 70 + np.cumsum(rng.normal(0, 0.7, (300, 2)), 0)
    t_cmd = np.arange(300, dtype=np.int64) * 20_000_000
    t_pos, q_pos = servo_response(t_cmd, q, 0.02, tau_ms)
    t_fb = t_cmd[5:5 + n_fb] + 3_000_000
    q_fb = interp_rows(t_pos, q_pos, t_fb - delay_ms * 1e6) + np.array([0.3, -0.4])
    q_fb = q_fb + rng.normal(0, noise, q_fb.shape) if noise else q_fb
    return t_cmd, q, t_fb, q_fb


FB_CFG = _lat_cfg(servo_tau_range_ms=[0.0, 30.0], servo_delay_range_ms=[0.0, 50.0])


def test_fit_servo_lag_exact() -> None:
    """Feedback = the servo model at d = 23 ms, τ = 10 ms plus a static offset (0.3, −0.4): d on the fine grid,
    τ, d + τ, r2 = 1 (differences), rms of the positions = the offset's √((0.09 + 0.16)/2)."""
    t_cmd, q, t_fb, q_fb = _fb(23.0, 10.0)
    r = cs.fit_servo_lag(t_cmd, q, t_fb, q_fb, 0.02, FB_CFG)
    assert (r["servo_delay_ms"], r["servo_tau_ms"], r["servo_lag_ms"]) == (23.0, 10.0, 33.0)
    assert r["r2"] == pytest.approx(1.0, abs=1e-12)
    assert r["rms_mm"] == pytest.approx(np.sqrt(0.125), rel=1e-9)
    t_cmd, q, t_fb, q_fb = _fb(7.0, 30.0)  # near the range's start: the fine grid is clipped at 0
    r = cs.fit_servo_lag(t_cmd, q, t_fb, q_fb, 0.02, FB_CFG)
    assert (r["servo_delay_ms"], r["servo_tau_ms"]) == (7.0, 30.0)
    t_cmd, q, t_fb, q_fb = _fb(48.0, 0.0)
    r = cs.fit_servo_lag(t_cmd, q, t_fb, q_fb, 0.02, FB_CFG)
    assert (r["servo_delay_ms"], r["servo_tau_ms"]) == (48.0, 0.0)


def test_fit_servo_lag_r2_with_noise() -> None:
    """r2 = 1 − SSE/SST of the feedback's first differences at the fitted (d, τ) (SST about their mean)."""
    t_cmd, q, t_fb, q_fb = _fb(23.0, 10.0, noise=0.002)
    r = cs.fit_servo_lag(t_cmd, q, t_fb, q_fb, 0.02, FB_CFG)
    assert (r["servo_delay_ms"], r["servo_tau_ms"]) == (23.0, 10.0)
    t_pos, q_pos = servo_response(t_cmd, q, 0.02, 10.0)
    pred = interp_rows(t_pos, q_pos, t_fb - 23e6)
    d_obs = np.diff(q_fb, axis=0)
    want = 1 - np.sum((np.diff(pred, axis=0) - d_obs) ** 2) / np.sum((d_obs - d_obs.mean(0)) ** 2)
    assert r["r2"] == pytest.approx(want, rel=1e-12) and want < 1 - 1e-9
    assert r["rms_mm"] == pytest.approx(np.sqrt(np.mean((pred - q_fb) ** 2)), rel=1e-12)


def test_fit_servo_lag_static_feedback_and_too_few() -> None:
    """Feedback that never moves: SST 0 is read as 1, so r2 = 1 − SSE. Ten finite reports and ten commands
    are enough, nine (or a NaN row among ten) are not."""
    t_cmd, q, t_fb, q_fb = _fb(23.0, 10.0)
    still = np.full_like(q_fb, 50.0)
    r = cs.fit_servo_lag(t_cmd, q, t_fb, still, 0.02, FB_CFG)
    t_pos, q_pos = servo_response(t_cmd, q, 0.02, r["servo_tau_ms"])
    sse = np.sum(np.diff(interp_rows(t_pos, q_pos, t_fb - r["servo_delay_ms"] * 1e6), axis=0) ** 2)
    assert r["r2"] == pytest.approx(1.0 - sse, rel=1e-12) and sse > 1.0
    none = {"servo_delay_ms": None, "servo_tau_ms": None, "servo_lag_ms": None, "r2": None, "rms_mm": None}
    assert cs.fit_servo_lag(t_cmd, q, t_fb[:10], q_fb[:10], 0.02, FB_CFG)["servo_delay_ms"] is not None
    assert cs.fit_servo_lag(t_cmd, q, t_fb[:9], q_fb[:9], 0.02, FB_CFG) == none
    nan = q_fb[:10].copy()
    nan[4, 1] = np.nan
    assert cs.fit_servo_lag(t_cmd, q, t_fb[:10], nan, 0.02, FB_CFG) == none
    assert cs.fit_servo_lag(t_cmd[:10], q[:10], t_fb[:10], q_fb[:10], 0.02, FB_CFG)["r2"] is not None
    assert cs.fit_servo_lag(t_cmd[:9], q[:9], t_fb[:10], q_fb[:10], 0.02, FB_CFG) == none


# --------------------------------------------------------------------------- partial frames

G3 = Geometry(np.array([12.0, 20.0, 16.0]), 5.0)
UNIT = Geometry(np.array([1.0, 1.0]), 0.0)  # θ = qL − qR, L = (qL + qR)/2: a chain of given bends and lengths


def _chain_xy(bends: list[float], lengths: list[float]) -> np.ndarray:
    """End of a PCC chain of the given bends and arc lengths, by the kinematics module (not curation)."""
    q = np.concatenate([[ln + b / 2, ln - b / 2] for b, ln in zip(bends, lengths)])
    return pcc_forward(q, Geometry(np.ones(len(bends)), 0.0))[-1, :2]


def test_seg_xy_and_two_segment_xy_exact() -> None:
    """One arc's end L·((1 − cos b)/b, sin b/b) (straight: (0, L)); two arcs with bends b1 and φ − b1."""
    b, length = np.array([0.6, 0.0, -1.2]), np.array([50.0, 40.0, 30.0])
    want = np.stack([length * (1 - np.cos(b)) / np.where(b == 0, 1, b), length * np.sinc(b / np.pi)], -1)
    np.testing.assert_allclose(cs._seg_xy(b, length), want, rtol=1e-12, atol=1e-12)
    grid = cs._seg_xy(np.stack([b, -b]), np.stack([length, length + 1]))  # (2, 3) in: xy on the last axis
    assert grid.shape == (2, 3, 2)
    np.testing.assert_allclose(grid[0], want, rtol=1e-12, atol=1e-12)
    p = np.array([[0.4, 50.0, 60.0], [-0.3, 45.0, 35.0]])
    phi = np.array([1.0, 0.5])
    got = cs._two_segment_xy(p, phi)
    np.testing.assert_allclose(got[0], _chain_xy([0.4, 0.6], [50.0, 60.0]), rtol=1e-12)
    np.testing.assert_allclose(got[1], _chain_xy([-0.3, 0.8], [45.0, 35.0]), rtol=1e-12)


def test_infer_resid_jac_exact() -> None:
    """Residuals (xy − rel, L1 − L1c, L2 − L2c), each column weighted, and their Jacobian in (b1, L1, L2)."""
    p = np.array([[0.4, 50.0, 60.0]])
    phi = np.array([1.0])
    rel = np.array([[3.0, 100.0]])
    w = np.array([[2.0, 3.0, 0.5, 0.25]])
    r, jac = cs._infer_resid_jac(p, phi, rel, np.array([48.0]), np.array([61.0]), w)
    xy = _chain_xy([0.4, 0.6], [50.0, 60.0])
    np.testing.assert_allclose(r[0], [(xy[0] - 3.0) * 2.0, (xy[1] - 100.0) * 3.0, 2.0 * 0.5, -1.0 * 0.25],
                               rtol=1e-12)

    def xy_of(b1: float, l1: float, l2: float) -> np.ndarray:
        return _chain_xy([b1, 1.0 - b1], [l1, l2])

    h = 1e-6
    num = np.stack([(xy_of(0.4 + h, 50, 60) - xy_of(0.4 - h, 50, 60)) / (2 * h),
                    (xy_of(0.4, 50 + h, 60) - xy_of(0.4, 50 - h, 60)) / (2 * h),
                    (xy_of(0.4, 50, 60 + h) - xy_of(0.4, 50, 60 - h)) / (2 * h)], -1) * np.array([[2.0], [3.0]])
    np.testing.assert_allclose(jac[0, :2], num, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(jac[0, 2:], [[0.0, 0.5, 0.0], [0.0, 0.0, 0.25]], atol=1e-9)


def test_gauss_newton_middle_converges() -> None:
    """From the proportional start, the fit reaches the exact (b1, L1, L2) of consistent data per frame, at
    any weight scale (the damping is negligible: a node 1000 mm-sd fit converges as well)."""
    truth = np.array([[0.45, 52.0, 58.0], [-0.2, 40.0, 47.0]])
    phi = np.array([1.1, 0.3])
    rel = np.stack([_chain_xy([b, f - b], [la, lb]) for (b, la, lb), f in zip(truth, phi)])
    l1c, l2c = truth[:, 1].copy(), truth[:, 2].copy()
    p0 = np.stack([phi * l1c / (l1c + l2c), l1c, l2c], -1)
    for sd in (0.3, 1000.0):
        w = np.tile([1 / sd, 1 / sd, 1.0 / sd, 1.0 / sd], (2, 1))
        p, r, jac = cs._gauss_newton_middle(p0.copy(), (phi, rel, l1c, l2c, w))
        np.testing.assert_allclose(p, truth, atol=1e-8)
        assert np.abs(r).max() < 1e-8 and jac.shape == (2, 4, 3)


def test_gauss_newton_middle_stops_after_twelve_steps(monkeypatch: pytest.MonkeyPatch) -> None:
    """A fit that never converges (NaN start) takes 12 Gauss–Newton steps and one final evaluation: 13
    residual/Jacobian evaluations, not more."""
    calls = []
    real = cs._infer_resid_jac

    def counting(*a):
        calls.append(1)
        return real(*a)

    monkeypatch.setattr(cs, "_infer_resid_jac", counting)
    phi, rel = np.array([1.0]), np.array([[30.0, 90.0]])
    l1c, l2c = np.array([50.0]), np.array([60.0])
    w = np.ones((1, 4))
    with np.errstate(all="ignore"):
        p, _, _ = cs._gauss_newton_middle(np.full((1, 3), np.nan), (phi, rel, l1c, l2c, w))
    assert len(calls) == 13 and np.isnan(p).all()


def test_middle_node_sd_exact() -> None:
    """The node's local xy and √(largest eigenvalue) of G C Gᵀ, C = (JᵀJ)⁻¹ (first two parameters),
    G the analytic ∂(arc end)/∂(b1, L1)."""
    p = np.array([[0.5, 40.0, 55.0]])
    jac = np.array([[[2.0, 0.3, 0.1], [0.4, 1.5, -0.2], [0.0, 3.0, 0.0], [0.1, 0.0, 2.5]]])
    xy, sd = cs._middle_node_sd(p, jac)
    b, length = 0.5, 40.0
    np.testing.assert_allclose(xy[0], [length * (1 - np.cos(b)) / b, length * np.sin(b) / b], rtol=1e-12)
    da = (b * np.sin(b) - (1 - np.cos(b))) / b**2
    db = (b * np.cos(b) - np.sin(b)) / b**2
    g = np.array([[length * da, (1 - np.cos(b)) / b], [length * db, np.sin(b) / b]])
    c = np.linalg.inv(jac[0].T @ jac[0])[:2, :2]
    cn = g @ c @ g.T
    lam = np.trace(cn) / 2 + np.sqrt(np.trace(cn) ** 2 / 4 - np.linalg.det(cn))
    assert sd[0] == pytest.approx(np.sqrt(lam), rel=1e-5)
    _, sd20 = cs._middle_node_sd(p, 20 * jac)  # 20× the information: 1/20 the s.d. (below 1 mm, not floored)
    assert sd20[0] == pytest.approx(np.sqrt(lam) / 20, rel=1e-5) and sd20[0] < 1.0
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a diverged fit (infinite bend) gives NaN quietly: it is rejected later
        _, sd_inf = cs._middle_node_sd(np.array([[np.inf, 40.0, 55.0]]), jac)
    assert np.isnan(sd_inf[0])


def _partial_case() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Eight frames of a 3-segment chain (bends below 1.3 rad); frame 0: node 2 unseen (middle); 1: the base;
    2: the tip; 3: nodes 1 and 2 (two in a row); 4: node 1 but not a candidate; 5: node 1 'found' but NaN;
    6, 7 full. Frames 2, 3, 4, 6, 7 have their base moved (no inference there uses it): its median shows.
    Returns (seen, found, candidates, truth, true arc lengths)."""
    rng = np.random.default_rng(11)
    mean = rng.uniform(50, 100, (8, 3, 1))
    half = rng.uniform(-7, 7, (8, 3, 1))
    q = np.concatenate([mean + half, mean - half], -1).reshape(8, 6)
    truth = pcc_forward(q, G3)
    for f in (2, 3, 4, 6, 7):
        truth[f, 0] = [0.1 * f, -0.2 * f, 0.01 * f]
    found = np.ones((8, 4), bool)
    for f, k in ((0, 2), (1, 0), (2, 3), (3, 1), (3, 2), (4, 1)):
        found[f, k] = False
    seen = truth.copy()
    seen[~found] = np.nan
    seen[5, 1] = np.nan
    cand = np.ones(8, bool)
    cand[4] = False
    return seen, found, cand, truth, segment_bend_length(q, G3)[1]


INF = InferConfig(enabled=True, position_sd_mm=0.3, length_sd_mm=1.0, max_node_sd_mm=100.0, max_residual_mm=100.0,
                  min_base_frames=7, min_length_frames=5)


def test_infer_missing_nodes_exact_counts() -> None:
    """Consistent lengths: the middle node comes back exactly (θ too); the base is the median of the seen
    bases (7 seen = min_base_frames: enough); a tip and two in a row are not posed; a non-candidate is not
    touched; a 'found' node that is NaN is treated as missing."""
    seen, found, cand, truth, lengths = _partial_case()
    out, inf, counts = cs.infer_missing_nodes(seen, found, lengths, cand, INF)
    np.testing.assert_array_equal(np.argwhere(inf), [[0, 2], [1, 0], [5, 1]])
    np.testing.assert_allclose(out[0, 2], truth[0, 2], atol=1e-6)
    np.testing.assert_allclose(out[5, 1], truth[5, 1], atol=1e-6)
    np.testing.assert_allclose(out[1, 0], np.median(truth[[0, 2, 3, 4, 5, 6, 7], 0], axis=0))
    assert counts == {"base": 1, "middle": 2, "rejected_sd": 0, "rejected_residual": 0, "not_posed": 2}
    assert np.isnan(out[2, 3]).all() and np.isnan(out[3, 1:3]).all() and np.isnan(out[4, 1]).all()
    assert np.isnan(seen[0, 2]).all()  # the input is not written
    _, inf6, c6 = cs.infer_missing_nodes(seen, found, lengths, cand, dataclasses.replace(INF, min_base_frames=8))
    assert c6["base"] == 0 and not inf6[:, 0].any() and c6["not_posed"] == 3


def test_infer_missing_nodes_rejects_and_disabled() -> None:
    """A node s.d. above max_node_sd or a residual above max_residual is not inferred (counted apart); a
    disabled config or no candidate returns an untouched copy and zero counts."""
    seen, found, cand, truth, lengths = _partial_case()
    _, inf, c = cs.infer_missing_nodes(seen, found, lengths, cand, dataclasses.replace(INF, max_node_sd_mm=1e-6))
    assert c["middle"] == 0 and c["rejected_sd"] == 2 and c["rejected_residual"] == 0 and not inf[:, 1:].any()
    off = lengths + 3.0  # the commanded lengths disagree with the neighbours: a residual
    _, inf, c = cs.infer_missing_nodes(seen, found, off, cand, dataclasses.replace(INF, max_residual_mm=1e-3))
    assert c["middle"] == 0 and c["rejected_residual"] == 2 and c["rejected_sd"] == 0
    _, inf, c = cs.infer_missing_nodes(seen, found, off, cand, INF)
    assert c["middle"] == 2
    zero = {"base": 0, "middle": 0, "rejected_sd": 0, "rejected_residual": 0, "not_posed": 0}
    for cfg, cnd in ((dataclasses.replace(INF, enabled=False), cand), (INF, np.zeros(8, bool))):
        out, inf, c = cs.infer_missing_nodes(seen, found, lengths, cnd, cfg)
        assert c == zero and not inf.any() and out is not seen
        np.testing.assert_array_equal(out, seen)


def test_infer_missing_nodes_weighted_fit() -> None:
    """Commanded lengths off by (+2, −1.5) with per-segment s.d. (0.5, 2.0, 2.5): the node is the weighted
    least-squares answer of positions (s.d. 0.3) and both lengths, solved here by scipy for comparison."""
    from scipy.optimize import least_squares

    seen, found, cand, truth, lengths = _partial_case()
    lengths[0, 1] += 2.0
    lengths[0, 2] -= 1.5
    sd = np.array([0.5, 2.0, 2.5])
    out, inf, c = cs.infer_missing_nodes(seen, found, lengths, cand, INF, sd)
    pa, pb = truth[0, 1], truth[0, 3]
    ca, sa = np.cos(pa[2]), np.sin(pa[2])
    d = pb[:2] - pa[:2]
    rel = np.array([ca * d[0] - sa * d[1], sa * d[0] + ca * d[1]])  # pb in pa's frame (R(θ)ᵀ of pcc's R)
    phi = pb[2] - pa[2]

    def f(x: np.ndarray) -> np.ndarray:
        xy = _chain_xy([x[0], phi - x[0]], [x[1], x[2]])
        return np.concatenate([(xy - rel) / 0.3, [(x[1] - lengths[0, 1]) / 2.0, (x[2] - lengths[0, 2]) / 2.5]])

    sol = least_squares(f, [phi / 2, lengths[0, 1], lengths[0, 2]], xtol=1e-14, ftol=1e-14, gtol=1e-14).x
    loc = _chain_xy([sol[0]], [sol[1]])
    world = pa[:2] + np.array([ca * loc[0] + sa * loc[1], -sa * loc[0] + ca * loc[1]])
    np.testing.assert_allclose(out[0, 2, :2], world, atol=1e-6)
    assert out[0, 2, 2] == pytest.approx(pa[2] + sol[0], abs=1e-8)
    assert np.linalg.norm(out[0, 2, :2] - truth[0, 2, :2]) > 0.05  # the lengths pulled it off the truth
    # the residual gate reads the position misfit alone, in mm, and is inclusive: at exactly that misfit
    # (and at exactly the node's s.d.) the node is kept, just below it is rejected as a residual
    res = float(np.linalg.norm(_chain_xy([sol[0], phi - sol[0]], [sol[1], sol[2]]) - rel))
    assert res > 1e-3
    _, inf_ok, c_ok = cs.infer_missing_nodes(seen, found, lengths, cand, dataclasses.replace(INF, max_residual_mm=res * 1.001), sd)
    assert inf_ok[0, 2] and c_ok["rejected_residual"] == 0
    _, inf_no, c_no = cs.infer_missing_nodes(seen, found, lengths, cand, dataclasses.replace(INF, max_residual_mm=res * 0.999), sd)
    assert not inf_no[0, 2] and c_no["rejected_residual"] == 1 and c_no["rejected_sd"] == 0


def test_infer_missing_nodes_gates_are_inclusive() -> None:
    """At exactly the node's s.d. and exactly its residual the node is kept; a hair below either, it is
    rejected and counted under that gate. The gate values are those of the fit's own steps on this frame."""
    from robot.kinematics import rotation

    seen, found, cand, truth, lengths = _partial_case()
    lengths[0, 1] += 2.0
    sdl = np.array([0.5, 2.0, 2.5])
    pa, pb = seen[[0], 1], seen[[0], 3]
    rel = np.einsum("fji,fj->fi", rotation(pa[:, 2]), pb[:, :2] - pa[:, :2])
    phi = pb[:, 2] - pa[:, 2]
    l1c, l2c = lengths[[0], 1], lengths[[0], 2]
    p0 = np.stack([phi * l1c / np.maximum(l1c + l2c, 1e-9), l1c, l2c], -1)
    w = np.concatenate([np.full((1, 2), 1 / 0.3), np.full((1, 1), 1 / sdl[1]), np.full((1, 1), 1 / sdl[2])], 1)
    p, r, jac = cs._gauss_newton_middle(p0, (phi, rel, l1c, l2c, w))
    sd = float(cs._middle_node_sd(p, jac)[1][0])
    res = float(np.linalg.norm(r[:, :2], axis=1)[0] * 0.3)
    at = dataclasses.replace(INF, max_node_sd_mm=sd, max_residual_mm=res)
    _, inf, c = cs.infer_missing_nodes(seen, found, lengths, cand, at, sdl)
    assert inf[0, 2] and c["rejected_sd"] == 0 and c["rejected_residual"] == 0
    below_res = dataclasses.replace(at, max_residual_mm=float(np.nextafter(res, -np.inf)))
    _, inf, c = cs.infer_missing_nodes(seen, found, lengths, cand, below_res, sdl)
    assert not inf[0, 2] and c["rejected_residual"] == 1 and c["rejected_sd"] == 0
    below_sd = dataclasses.replace(at, max_node_sd_mm=float(np.nextafter(sd, -np.inf)))
    _, inf, c = cs.infer_missing_nodes(seen, found, lengths, cand, below_sd, sdl)
    assert not inf[0, 2] and c["rejected_sd"] >= 1 and c["rejected_residual"] == 0


def test_infer_missing_nodes_two_frames_one_node() -> None:
    """Two frames miss node 2 (and no frame node 1): both are fitted, each on its own residual (frame 6's
    lengths disagree: rejected at 1e-3 mm, frame 0 kept); float32 poses come back as float64."""
    seen, found, cand, truth, lengths = _partial_case()
    found = np.ones_like(found)
    found[[0, 6], 2] = False
    seen = truth.copy()
    seen[~found] = np.nan
    out, inf, c = cs.infer_missing_nodes(seen, found, lengths, np.ones(8, bool), INF)
    np.testing.assert_array_equal(np.argwhere(inf), [[0, 2], [6, 2]])
    np.testing.assert_allclose(out[[0, 6], 2], truth[[0, 6], 2], atol=1e-6)
    off = lengths.copy()
    off[6, 1:] += 3.0
    _, inf, c = cs.infer_missing_nodes(seen, found, off, np.ones(8, bool), dataclasses.replace(INF, max_residual_mm=1e-3))
    np.testing.assert_array_equal(np.argwhere(inf), [[0, 2]])
    assert c["rejected_residual"] == 1
    out32, _, _ = cs.infer_missing_nodes(seen.astype(np.float32), found, lengths, np.ones(8, bool), INF)
    assert out32.dtype == np.float64


def test_length_prior_exact() -> None:
    """Bias = median of observed − commanded arc length over the full frames only; s.d. = max(floor,
    1.4826·MAD); too few full frames: no bias, the floor; the record rounded to 3 decimals."""
    rng = np.random.default_rng(2)
    q = 70 + rng.uniform(-8, 8, (6, 6))
    poses = pcc_forward(q, G3)
    true_len = segment_bend_length(q, G3)[1]
    d = np.array([[1, -1, 0.5], [2, -1, 0.0], [4, -1, 0.12345], [3, -1, 2.0], [100, 100, 100], [10, -1, -3.0]])
    full = np.array([True, True, True, True, False, True])
    bias, sd, rec = cs.length_prior(poses, full, true_len - d, G3, INF)
    np.testing.assert_allclose(bias, [3.0, -1.0, 0.12345], atol=1e-9)
    np.testing.assert_allclose(sd, [1.4826, 1.0, 1.0], atol=1e-9)
    assert rec == {"length_bias_mm": [3.0, -1.0, 0.123], "length_sd_mm": [1.483, 1.0, 1.0], "frames": 5}
    bias, sd, rec = cs.length_prior(poses, full, true_len - d, G3, dataclasses.replace(INF, min_length_frames=6))
    np.testing.assert_array_equal(bias, np.zeros(3))
    np.testing.assert_array_equal(sd, np.ones(3))
    assert rec == {"length_bias_mm": [0.0, 0.0, 0.0], "length_sd_mm": [1.0, 1.0, 1.0], "frames": 5}


def test_alignment_score_motion_is_the_xy_norm() -> None:
    """At θ = π/2 the node moves by ΔL·(2/π)(1, 1): |step| = 0.90 for ΔL = ±1 but each component 0.64, so with
    min_motion 0.8 all 12 pairs move (score 1 on exact observations). Catches the norm taken over the wrong
    axis (a component, or the node axis)."""
    dl = np.array([1, -1, 1, 1, -1, 1, 1, 1, -1, -1, 1, 1], dtype=np.float64)
    m = np.concatenate([[60.0], 60.0 + np.cumsum(dl), [90.0]])
    half = 15.0 * np.pi / 4  # θ = (qL − qR)/c = π/2
    q_ref = np.stack([m + half, m - half], 1)
    t_ref = np.arange(14) * 1e7
    pred = pcc_forward(q_ref[:13], G1)[:, 1:, :2]
    assert np.allclose(np.abs(np.diff(pred, axis=0)), 2 / np.pi * 1.0)
    ok = np.ones(12, bool)
    got = cs._alignment_score(t_ref[:13] + 3e6, pred, ok, t_ref, q_ref, G1, 3e6, 0.8)
    assert got == pytest.approx(1.0, abs=1e-12)


def test_coarse_grid_exact_cells() -> None:
    """Per (τ, L) cell: correlation, residual sum and per-block correlation of the voting pairs (an empty
    block is NaN, without a warning); a lag where fewer than ten pairs move is NaN and the next lag is still
    scored; ten pairs left after the trim are enough; `used` is the most pairs any cell used."""
    import warnings

    c = _pair_case()
    obs = cs._Strided(c["t_f"], c["pos"], c["pair_ok"], c["block"], 4)

    def nodes_for(tau: float) -> tuple[np.ndarray, np.ndarray]:
        return c["t_pos"], c["nodes"]

    cfg = _lat_cfg(min_motion_mm=5.0, trim_fraction=0.1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        score, sse, bscore, used = cs._coarse_grid(obs, nodes_for, np.array([0.0]), np.array([103.0, 3.0]), cfg)
    ab, aa, bb, rr, m = _expected_terms(c, True)
    assert m == 10 and used == 10
    assert np.isnan(score[0, 0]) and np.isnan(sse[0, 0]) and np.isnan(bscore[0, 0]).all()
    assert score[0, 1] == pytest.approx(ab.sum() / np.sqrt(aa.sum() * bb.sum()), rel=1e-12)
    assert sse[0, 1] == pytest.approx(rr.sum(), rel=1e-12)
    np.testing.assert_allclose(bscore[0, 1, :3], ab / np.sqrt(aa * bb), rtol=1e-12)
    assert np.isnan(bscore[0, 1, 3])
    few = _pair_case()
    few["pair_ok"][:6] = False  # six moving pairs: nothing votes, nothing used
    obs_few = cs._Strided(few["t_f"], few["pos"], few["pair_ok"], few["block"], 4)
    score, _, _, used = cs._coarse_grid(obs_few, nodes_for, np.array([0.0]), np.array([3.0]), cfg)
    assert np.isnan(score).all() and used == 0


def test_fine_search_exact_cell_and_ties() -> None:
    """A fine cell with exactly ten voting pairs counts and replaces a worse best; one that only ties the
    best does not (the coarse optimum stands)."""
    c = _pair_case()
    obs = cs._Strided(c["t_f"], c["pos"], c["pair_ok"], c["block"], 3)

    def nodes_for(tau: float) -> tuple[np.ndarray, np.ndarray]:
        return c["t_pos"], c["nodes"]

    cfg = _lat_cfg(search_ms=[3.0, 3.0], servo_tau_range_ms=[0.0, 0.0], min_motion_mm=5.0, trim_fraction=0.1)
    ab, aa, bb, _, m = _expected_terms(c, True)
    want = ab.sum() / np.sqrt(aa.sum() * bb.sum())
    assert m == 10
    got = cs._fine_search(obs, nodes_for, (-1.0, 9.0, 7.0), 3.0, cfg)
    assert got[1:] == (3.0, 0.0) and got[0] == pytest.approx(want, rel=1e-12)
    tie = (float(got[0]), 9.0, 7.0)
    assert cs._fine_search(obs, nodes_for, tie, 3.0, cfg) == tie


def test_latency_and_servo_fine_step_below_one_ms() -> None:
    """The fine lag step is the configured one (0.5 ms here, not 1): 36.5 ms is found exactly."""
    t_f, poses, t_cmd, q = _servo_session(36.5, 20.0)
    r = cs.estimate_latency_and_servo(t_f, poses, np.ones(len(t_f), bool), t_cmd, q, G1,
                                      _lat_cfg(fine_step_ms=0.5), 0.02, 30.0)
    assert r["latency_ms"] == 36.5 and r["servo_tau_ms"] == 20.0


def test_latency_and_servo_separable_threshold_in_frames() -> None:
    """Separable when the uncertainty is at most max_uncertainty_frames × the frame period (8 ms at 125 fps),
    inclusive: exactly at it yes, a hair below no (noisy frames: the blocks scatter, the uncertainty is > 0)."""
    t_f, poses, t_cmd, q = _servo_session(37.0, 20.0, seed=4, noise=3.0)
    ok = np.ones(len(t_f), bool)
    r = cs.estimate_latency_and_servo(t_f, poses, ok, t_cmd, q, G1, _lat_cfg(), 0.02, 125.0)
    unc = r["latency_uncertainty_ms"]
    assert 0.0 < unc < np.inf
    at = _lat_cfg(max_uncertainty_frames=unc / 8.0)
    assert cs.estimate_latency_and_servo(t_f, poses, ok, t_cmd, q, G1, at, 0.02, 125.0)["separable"] is True
    below = _lat_cfg(max_uncertainty_frames=float(np.nextafter(unc / 8.0, -np.inf)))
    assert cs.estimate_latency_and_servo(t_f, poses, ok, t_cmd, q, G1, below, 0.02, 125.0)["separable"] is False


def test_estimate_latency_grid_ends_steps_and_votes() -> None:
    """Feedback reference: a truth at the top of the range (the fine grid includes its end), beyond it
    (clamped), on a 0.5 ms fine step; a 1 ms coarse step lists each lag once; unusable frames with a bad
    pose do not vote; trim drops an outlier so the best score is exact; anti-correlated motion still gives
    its best (negative) score."""
    cfg = _lat_cfg(search_ms=[0.0, 40.0], trim_fraction=0.0)
    ok = None
    for lat, want, c in ((40.0, 40.0, cfg), (41.0, 40.0, cfg), (22.5, 22.5, dataclasses.replace(cfg, fine_step_ms=0.5))):
        t_f, poses, t_ref, q = _feedback_session(lat)
        ok = np.ones(len(t_f), bool)
        assert cs.estimate_latency(t_f, poses, ok, t_ref, q, G1, c)["latency_ms"] == want, lat
    t_f, poses, t_ref, q = _feedback_session(3.0)
    r = cs.estimate_latency(t_f, poses, ok, t_ref, q, G1, dataclasses.replace(cfg, search_ms=[0.0, 5.0],
                                                                               coarse_step_ms=1.0))
    assert [c[1] for c in r["curve"]] == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0] and r["latency_ms"] == 3.0
    bad = poses.copy()
    bad[[50, 120], 1, :2] += 40.0  # two bad poses, flagged unusable
    ok = np.ones(len(t_f), bool)
    ok[[50, 120]] = False
    r = cs.estimate_latency(t_f, bad, ok, t_ref, q, G1, cfg)
    assert r["latency_ms"] == 3.0 and r["score"] == pytest.approx(1.0, abs=1e-12)
    assert r["frames_used"] == len(t_f) - 1 - 4
    s = cs._strided_frames(t_f, bad, ok, cfg.max_frames)  # the coarse curve too leaves them out
    assert r["curve"][2][2] == cs._alignment_score(s.t_f, s.pos, s.pair_ok, t_ref, q, G1, 20e6, 0.05, 0.0)
    r = cs.estimate_latency(t_f, bad, np.ones(len(t_f), bool), t_ref, q, G1, dataclasses.replace(cfg, trim_fraction=0.05))
    assert r["latency_ms"] == 3.0 and r["score"] == pytest.approx(1.0, abs=1e-12)
    mirrored = poses.copy()
    mirrored[:, 1, :2] = -mirrored[:, 1, :2]
    near = dataclasses.replace(cfg, search_ms=[0.0, 10.0], coarse_step_ms=5.0)  # every lag anti-correlated
    r = cs.estimate_latency(t_f, mirrored, np.ones(len(t_f), bool), t_ref, q, G1, near)
    assert r["latency_ms"] is not None and r["score"] < 0
    assert max(c[2] for c in r["curve"]) <= r["score"]


def test_fit_servo_lag_fine_step_and_ties() -> None:
    """The delay's fine step is the configured one (23.5 ms on a 0.5 ms step); with nothing moving every
    (d, τ) ties and the first grid point stands (d and τ at their ranges' starts)."""
    t_cmd, q, t_fb, q_fb = _fb(23.5, 10.0)
    r = cs.fit_servo_lag(t_cmd, q, t_fb, q_fb, 0.02, dataclasses.replace(FB_CFG, fine_step_ms=0.5))
    assert (r["servo_delay_ms"], r["servo_tau_ms"]) == (23.5, 10.0)
    still = cs.fit_servo_lag(t_cmd, np.full_like(q, 60.0), t_fb, np.full_like(q_fb, 60.0), 0.02,
                             dataclasses.replace(FB_CFG, servo_delay_range_ms=[5.0, 50.0], servo_tau_range_ms=[3.0, 30.0]))
    assert (still["servo_delay_ms"], still["servo_tau_ms"], still["r2"]) == (5.0, 3.0, 1.0)


def test_infer_missing_nodes_strong_bend_start() -> None:
    """A first segment bent 2.8 rad and a second 0.2: from the bend split in proportion to the lengths the
    fit reaches the true node (a start near b1 = 0 converges to a wrong, folded answer)."""
    g = Geometry(np.array([10.0, 10.0, 10.0]), 0.0)
    q = np.array([[30 + 14.0, 30 - 14.0, 90 + 1.0, 90 - 1.0, 50.0, 50.0]])  # bends 2.8, 0.2, 0
    truth = pcc_forward(q, g)
    found = np.ones((1, 4), bool)
    found[0, 2] = False
    seen = truth.copy()
    seen[0, 2] = np.nan
    lengths = segment_bend_length(q, g)[1]
    out, inf, c = cs.infer_missing_nodes(seen, found, lengths, np.ones(1, bool), INF)
    assert inf[0, 2] and c["middle"] == 1
    np.testing.assert_allclose(out[0, 2], truth[0, 2], atol=1e-6)


def test_estimate_latency_fine_search_stays_beside_the_coarse_best() -> None:
    """Frames stamped at two lags (the first share at l1, the rest at l2): the coarse best is 30 ms (exact
    for its share) and the fine search looks only between its coarse neighbours, so the other share's
    higher fine peak two coarse steps away (12 ms below, 48 ms above) is not taken."""
    from robot.data.curation_signals import estimate_latency

    rng = np.random.default_rng(5)
    t_ref = np.arange(300, dtype=np.int64) * 10_000_000
    q = 70 + np.cumsum(rng.normal(0, 0.7, (300, 2)), 0)
    cfg = _lat_cfg(search_ms=[0.0, 60.0], trim_fraction=0.0)
    for l1, l2, frac in ((12.0, 30.0, 0.6), (30.0, 48.0, 0.5)):
        n = 285
        lat = np.where(np.arange(n) < int(frac * n), l1, l2) * 1e6
        t_f = (t_ref[5:290] + lat).astype(np.int64)
        poses = pcc_forward(interp_rows(t_ref, q, t_f - lat), G1)
        r = estimate_latency(t_f, poses, np.ones(n, bool), t_ref, q, G1, cfg)
        assert r["latency_ms"] == 30.0, (l1, l2, r["latency_ms"])
