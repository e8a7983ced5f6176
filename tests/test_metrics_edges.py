"""Edge cases and exact values of robot/experiments/metrics.py that its main tests left open:
each test here kills mutants that survived them (scripts/mutation.sh; docs/mutation.md)."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from robot.experiments.metrics import (
    actuation_cost,
    aggregate,
    backbone_points,
    chattering,
    clearance,
    e_mean,
    node_error,
    obstacle_metrics,
    rise,
    run_outcome,
    summary,
    t95,
    tracking_metrics,
)

NAN = float("nan")


# --------------------------------------------------------------------------- tracking


def test_node_error_subtracts_the_target_per_frame_or_for_one_frame() -> None:
    """A target away from the origin (catches p + p*), a per-step target (T, N, 2), and a single frame
    (N, 2) giving its scalar e (catches the node mean taken over axis 1 instead of the last)."""
    p = np.array([[[4.0, 6.0], [1.0, 2.0]], [[2.0, 2.0], [7.0, 9.0]]])
    p_star = np.array([[1.0, 2.0], [1.0, 1.0]])
    # frame 0: |(3, 4)| = 5, |(0, 1)| = 1 → 3; frame 1: |(1, 0)| = 1, |(6, 8)| = 10 → 5.5
    np.testing.assert_array_equal(node_error(p, p_star), [3.0, 5.5])
    per_step = np.array([p_star, [[2.0, 5.0], [7.0, 1.0]]])  # frame 1: |(0, -3)| = 3, |(0, 8)| = 8 → 5.5
    np.testing.assert_array_equal(node_error(p, per_step), [3.0, 5.5])
    one = node_error(p[1], per_step[1])
    assert np.ndim(one) == 0 and one == 5.5


def test_node_error_reads_object_and_none_inputs_as_floats() -> None:
    """Positions and targets are cast to float64 first (catches dropping either cast): an object array
    (what pandas gives for a mixed frame) works, and a None position (an unseen node, as JSON has it)
    is NaN, left out of the node mean."""
    p = [[[4.0, 6.0], [None, None]], [[2.0, 2.0], [7.0, 9.0]]]
    p_star = np.array([[1.0, 2.0], [1.0, 1.0]], dtype=object)
    np.testing.assert_array_equal(node_error(p, p_star), [5.0, 5.5])
    np.testing.assert_array_equal(node_error(np.array(p[1:], dtype=np.float64), p_star), [5.5])


def test_e_mean_takes_the_last_window_entries() -> None:
    """Exactly the final ``window`` entries (catches slicing from index ``window`` and a minimum of 2):
    a window of 1 or 0 is the last entry alone; NaN in the tail is skipped."""
    e = [8.0, 4.0, 2.0, 1.0]
    assert e_mean(e, 3) == pytest.approx(7.0 / 3, rel=1e-15)
    assert e_mean(e, 1) == 1.0 and e_mean(e, 0) == 1.0
    assert e_mean([5.0, 3.0, NAN], 2) == 3.0


def test_e_mean_of_an_all_nan_tail_is_nan_without_a_warning() -> None:
    """Nothing seen in the window: NaN, returned without numpy's "mean of empty slice" warning (catches
    dropping the finite check) and without an error (catches a mangled NaN literal)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert math.isnan(e_mean([3.0, NAN, NAN], 2))


def test_t95_band_is_frac_of_the_first_step_distance() -> None:
    """band = frac·|e(0) − e_ss| from e(0), not e(1) nor e(0) + e_ss nor frac / …: with e(0) = 10 and
    e_ss = 1 the band is 0.45, so 1.3 (0.3 off) is inside and 1.5 (0.5 off) is not."""
    e = [10.0, 5.0, 1.5, 1.3, 1.0, 1.0]
    assert t95(e, 1.0) == 3  # band 0.45; e(0)+e_ss: 0.55 → 2; e(1): 0.2 → 4; frac/…: 0.0056 → 4
    assert t95(e, 1.0, frac=0.2) == 2  # band 1.8: 1.5 is inside


def test_t95_is_capped_at_the_last_step() -> None:
    """Outside the band at the last step: T95 is the last step index (catches the cap at len or len−2)."""
    assert t95([10.0, 5.0, 1.0, 1.0, 3.0], 1.0) == 4
    assert t95([10.0, 5.0, 1.0, 3.0, 1.0], 1.0) == 4  # last outside at index 3: from step 4 on


def test_t95_reads_none_as_an_outside_step() -> None:
    """e is cast to float64 first (catches dropping the cast): a None entry (no truth at that step) is
    NaN and counts as outside the band."""
    assert t95([10.0, None, 1.0, 1.0], 1.0) == 2


def test_chattering_needs_four_commands() -> None:
    """Four commands give one third difference (catches < 5 / <= 4); three give 0 (catches 1.0)."""
    q = np.array([[0.0, 10.0], [1.0, 10.0], [0.0, 12.0], [1.0, 10.0]])
    # Δ³ = q3 − 3 q2 + 3 q1 − q0 = (1 − 0 + 3 − 0, 10 − 36 + 30 − 10) = (4, −6)
    assert chattering(q) == pytest.approx(math.sqrt(52.0), rel=1e-15)
    assert chattering(q[:3]) == 0.0


def test_actuation_cost_counts_every_step() -> None:
    """Two commands give one step (catches > 2); one command costs 0 (catches 1.0); one rack (T, 1)
    is still summed over steps (catches testing shape[1])."""
    assert actuation_cost(np.array([[0.0, 0.0], [3.0, 4.0]])) == 5.0
    assert actuation_cost(np.array([[3.0, 4.0]])) == 0.0
    assert actuation_cost(np.array([[1.0], [4.0], [2.0]])) == 5.0


def test_float32_inputs_are_computed_in_float64() -> None:
    """A float32 log (e, commands, tip errors, values) gives the float64 figures of its values (catches
    dropping the float64 cast: the sums would round to float32, ~1e-8 off)."""
    x = np.array([0.1, 0.7, 1.3, 2.9, 0.3], dtype=np.float32)
    x64 = [float(v) for v in x]  # the exact values the float32 entries hold
    assert e_mean(x, 5) == pytest.approx(math.fsum(x64) / 5, rel=1e-14, abs=0)
    assert obstacle_metrics(x, np.ones(5))["tip_error_mean_mm"] == pytest.approx(math.fsum(x64) / 5, rel=1e-14,
                                                                                   abs=0)
    s = summary(list(x))  # numpy float32 scalars, as iterating a float32 column gives
    assert s["mean"] == pytest.approx(math.fsum(x64) / 5, rel=1e-14, abs=0)
    q = np.stack([x, x[::-1] * 3], axis=1)  # (5, 2) float32 commands
    q64 = [(float(a), float(b)) for a, b in q]
    cost = math.fsum(math.hypot(q64[i + 1][0] - q64[i][0], q64[i + 1][1] - q64[i][1]) for i in range(4))
    assert actuation_cost(q) == pytest.approx(cost, rel=1e-14, abs=0)
    d3 = [[q64[i + 3][j] - 3 * q64[i + 2][j] + 3 * q64[i + 1][j] - q64[i][j] for j in (0, 1)] for i in range(2)]
    assert chattering(q) == pytest.approx((math.hypot(*d3[0]) + math.hypot(*d3[1])) / 2, rel=1e-13, abs=0)


def test_tracking_metrics_exact_figures() -> None:
    """Every figure of one episode, by hand: e_ss over the last 4 entries, T95 with frac 0.1 around it
    (catches the e_ss or frac argument dropped), e_final the last entry (catches e[1] / e[−2]), the key
    names, and a final e exactly at fail_mm not failed (catches <)."""
    e = np.array([12.0, 7.0, 3.5, 2.75, 2.25, 1.75, 2.125, 1.875])  # e_ss = 8 / 4 = 2, band 0.1·10 = 1
    q = np.zeros((8, 2))
    q[::2, 0] = 1.0  # 1, 0, 1, 0 …: |Δq| = 1 per step, Δ³ = ±4
    m = tracking_metrics(e, q, 4, 0.1, 2.25, 1.875)
    assert m == {"e_mean_mm": 2.0, "t95_steps": 3.0, "chatter_mm": 4.0, "cost_mm": 7.0, "e_final_mm": 1.875,
                 "t_1mm_steps": 4.0, "failed": 0.0}
    assert tracking_metrics(e, q, 4, 0.1, 2.25, 1.8)["failed"] == 1.0


# --------------------------------------------------------------------------- outcome


def _outcome(e: list, lim: list | None = None, fail_mm: float = 5.0, steady_window: int = 4,
             diverged_fraction: float = 0.5, rising_window: int = 4, rising_mm: float = 1.0,
             limit_fraction: float = 0.5) -> str:
    lim = [False] * len(e) if lim is None else lim
    return run_outcome(e, lim, fail_mm, steady_window, diverged_fraction, rising_window, rising_mm,
                       limit_fraction)


def test_rise_window_and_two_finite_points() -> None:
    """A window of 2 is the last two entries (catches a minimum of 3); two finite points are enough for
    the line (catches < 3 / <= 2); None entries are NaN, skipped (catches dropping the float64 cast)."""
    assert rise([0.0, 10.0, 4.0, 7.0], 2) == pytest.approx(3.0, abs=1e-12)
    assert rise([NAN, 2.0, NAN, 5.0], 4) == pytest.approx(4.5, abs=1e-12)  # slope 1.5 over t 1..3, × 3
    assert rise([1.0, None, 3.0], 3) == pytest.approx(2.0, abs=1e-12)


def test_run_outcome_boundaries() -> None:
    """Each threshold inclusive the way the docstring says: final = fail_mm is converged (catches <),
    final = diverged_fraction·e(0) is not diverged (catches >=), a rise exactly rising_mm is diverged
    (catches >), a limit share exactly limit_fraction is stalled_at_limits (catches >)."""
    flat = [20.0, 10.0, 10.0, 10.0, 10.0, 10.0]
    assert _outcome([20.0, 8.0, 5.0], fail_mm=5.0) == "converged"
    assert _outcome(flat) == "stalled_elsewhere"  # 10 = 0.5 × 20
    assert _outcome(flat, diverged_fraction=0.49) == "diverged"
    tail = [0.0, 1.0, 2.0, 3.0, 4.0]
    at = 4 * np.polyfit(np.arange(5.0), tail, 1)[0]  # the docstring's least-squares slope × (window − 1)
    e = [100.0, 50.0, *tail]
    assert _outcome(e, fail_mm=3.0, rising_window=5, rising_mm=at) == "diverged"
    assert _outcome(e, fail_mm=3.0, rising_window=5, rising_mm=at + 1e-9) == "stalled_elsewhere"
    assert _outcome(flat, [False, False, True, False, True, False]) == "stalled_at_limits"  # 2 of 4 = 0.5
    assert _outcome(flat, [True, True, True, False, False, False]) == "stalled_elsewhere"  # 1 of 4


def test_run_outcome_start_is_the_first_entry() -> None:
    """The ratio uses e(0) (catches e(1)): 12 is not above 0.5 × 40 though it is above 0.5 × 10; an
    unknown start (None → NaN) skips the ratio."""
    assert _outcome([40.0, 10.0, 12.0, 12.0, 12.0, 12.0]) == "stalled_elsewhere"
    assert _outcome([None, 10.0, 12.0, 12.0, 12.0, 12.0]) == "stalled_elsewhere"
    assert _outcome([None, 10.0, 40.0, 40.0, 40.0, 40.0], diverged_fraction=0.1) == "stalled_elsewhere"


def test_run_outcome_limit_tail() -> None:
    """The last ``steady_window`` steps (a window of 1 is the last step alone: catches a minimum of 2),
    and a step counts once however many racks sit at a limit (catches dropping the bool cast: a count
    of 2 racks would weigh double)."""
    flat = [20.0, 10.0, 10.0, 10.0, 10.0, 10.0]
    assert _outcome(flat, [False] * 4 + [True, False], steady_window=1) == "stalled_elsewhere"
    assert _outcome(flat, [False] * 5 + [True], steady_window=1) == "stalled_at_limits"
    assert _outcome(flat, [3, 3, 0, 0, 0, 2]) == "stalled_elsewhere"  # 1 of 4 steps, not 2 / 4


def test_run_outcome_message() -> None:
    """The error names the function and the cause, word for word (catches a mangled message)."""
    with pytest.raises(ValueError, match=r"^run_outcome: the final error is not finite \(no truth at the last "
                                         r"step\)$"):
        _outcome([5.0, NAN])


# --------------------------------------------------------------------------- aggregation


def test_summary_of_one_and_of_none() -> None:
    """One value: its mean and median, std 0 (catches std taken with ddof=1 → NaN, or 1.0, and one value
    read as none); no finite value: the four keys by name, n 0, the rest NaN (catches renamed keys)."""
    assert summary([4.5, NAN, None]) == {"mean": 4.5, "std": 0.0, "n": 1, "median": 4.5}
    s = summary([NAN, None])
    assert set(s) == {"mean", "std", "n", "median"} and s["n"] == 0
    assert all(math.isnan(s[k]) for k in ("mean", "std", "median"))


def test_aggregate_rows_without_the_count_keys() -> None:
    """A row missing "failed" or "t_1mm_steps" (an episode with no vision gives {}) counts as not failed
    and not reached (catches a default of 1.0 or None), but still counts in n."""
    rows = [{"e_mean_mm": 1.0, "failed": 1.0, "t_1mm_steps": 7.0}, {}, {"e_mean_mm": 4.0, "failed": 0.0}]
    a = aggregate(rows, ["e_mean_mm"])
    assert a["never_converged"] == {"count": 1, "n": 3}
    assert a["reached_1mm"] == {"count": 1, "n": 3}
    assert a["e_mean_mm"]["n"] == 2 and a["e_mean_mm"]["mean"] == 2.5


# --------------------------------------------------------------------------- obstacle


def test_backbone_points_chords_exact() -> None:
    """Equal headings: points at s = 0, ¼, ½, ¾ along each chord from its own start node (catches the
    linspace bounds / count / slice, b + a, a − s·chord, nodes[i − 1], and a heading sum b + a instead
    of the difference), then the last node; per_segment 0: the nodes alone (catches zeros(2) and the
    linspace(0, 1, 1)[:-1] = [] of >= 0)."""
    nodes = np.array([[10.0, 20.0, 0.3], [40.0, 60.0, 0.3], [40.0, 110.0, 0.3]])
    pts, seg = backbone_points(nodes, 4)
    np.testing.assert_array_equal(pts, [[10.0, 20.0], [17.5, 30.0], [25.0, 40.0], [32.5, 50.0],
                                        [40.0, 60.0], [40.0, 72.5], [40.0, 85.0], [40.0, 97.5], [40.0, 110.0]])
    np.testing.assert_array_equal(seg, [0, 0, 0, 0, 1, 1, 1, 1, 1])
    pts0, seg0 = backbone_points(nodes, 0)
    np.testing.assert_array_equal(pts0, nodes[:, :2])
    np.testing.assert_array_equal(seg0, [0, 1, 1])


def test_backbone_points_unknown_heading_is_a_chord() -> None:
    """A NaN heading at either end makes the segment a chord (catches `or` for `and`, an always-true test,
    and a 1 rad default turn)."""
    nodes = np.array([[0.0, 0.0, NAN], [0.0, 40.0, 0.5], [30.0, 40.0, NAN]])
    pts, _ = backbone_points(nodes, 2)
    np.testing.assert_array_equal(pts, [[0.0, 0.0], [0.0, 20.0], [0.0, 40.0], [15.0, 40.0], [30.0, 40.0]])


def _arc(start: tuple[float, float, float], length: float, turn: float, u: np.ndarray) -> np.ndarray:
    """Independent arc: from pose (x, y, heading from +y toward +x) with curvature turn / length, the points
    at fraction u of the length: Δ = R (cos θ0 − cos θ, sin θ − sin θ0), in product form (no cancellation)."""
    x0, y0, th0 = start
    r = length / turn
    half = u * turn / 2
    return np.stack([x0 + 2 * r * np.sin(half) * np.sin(th0 + half), y0 + 2 * r * np.sin(half) * np.cos(th0 + half)],
                    axis=-1)


def _arc_nodes(start: tuple[float, float, float], length: float, turn: float, dtype: type = np.float64) -> np.ndarray:
    end = _arc(start, length, turn, np.array([1.0]))[0]
    return np.array([start, [end[0], end[1], start[2] + turn]], dtype=dtype)


@pytest.mark.parametrize(("start", "length", "turn"), [
    ((5.0, -3.0, 0.2), 80.0, 0.5),      # under 1 rad, chord not at 45°, not from the origin
    ((-20.0, 7.0, 1.0), 60.0, -0.8),    # turning the other way
    ((1.0, 2.0, 0.0), 0.8, 0.4),        # a chord under 1 mm
])
def test_backbone_points_arc_exact(start: tuple[float, float, float], length: float, turn: float) -> None:
    """The points lie where the arc of that length and turn puts them (catches a radius of 0, the chord
    angle from (y, y), a 1 rad straight threshold and a chord of <= 1 mm taken as a point)."""
    u = np.arange(4) / 4
    pts, seg = backbone_points(_arc_nodes(start, length, turn), 4)
    np.testing.assert_allclose(pts, np.concatenate([_arc(start, length, turn, u),
                                                    _arc(start, length, turn, np.array([1.0]))]), rtol=0, atol=1e-9)
    np.testing.assert_array_equal(seg, [0, 0, 0, 0, 0])


def test_backbone_points_turn_threshold_is_strict() -> None:
    """A turn of exactly 1e-6 rad is an arc (< 1e-6 is the straight test: catches <=); over 1000 mm it bows
    L·θ/8 = 1.25e-4 mm off the chord."""
    start = (0.0, 0.0, 0.0)
    nodes = _arc_nodes(start, 1000.0, 1e-6)
    nodes[1, 2] = 1e-6  # exactly, so b − a = 1e-6
    pts, _ = backbone_points(nodes, 2)
    np.testing.assert_allclose(pts[1], _arc(start, 1000.0, 1e-6, np.array([0.5]))[0], rtol=0, atol=1e-9)
    assert pts[1][0] == pytest.approx(1000.0 * 1e-6 / 8, rel=1e-6)


def test_backbone_points_of_a_coincident_pair() -> None:
    """Two nodes at one place with different headings: every point is that place (catches a radius of 1
    for a zero chord)."""
    pts, _ = backbone_points(np.array([[3.0, 4.0, 0.0], [3.0, 4.0, 0.7]]), 4)
    np.testing.assert_array_equal(pts, np.tile([3.0, 4.0], (5, 1)))


def test_backbone_points_float32_nodes_in_float64() -> None:
    """float32 poses are computed in float64 (catches dropping the cast: float32 trig is ~1e-5 mm off):
    the points are those of the arc through the float32 poses' exact values."""
    nodes = _arc_nodes((5.0, -3.0, 0.25), 80.0, 0.5, np.float32)
    a, b = nodes.astype(np.float64)
    turn = b[2] - a[2]
    radius = math.hypot(*(b[:2] - a[:2])) / (2 * math.sin(turn / 2))
    heading = math.atan2(*(b[:2] - a[:2])) - turn / 2  # the chord turns half as far as the arc
    pts, _ = backbone_points(nodes, 4)
    np.testing.assert_allclose(pts[:4], _arc((a[0], a[1], heading), radius * turn, turn, np.arange(4) / 4),
                               rtol=0, atol=1e-9)


def test_clearance_off_the_axis_and_unseen() -> None:
    """The distance from each point to the obstacle centre (catches x + ox, which a backbone on x = 0 hides);
    no finite point: NaN (catches a mangled NaN literal)."""
    straight = np.array([[30.0, 0.0, 0.0], [30.0, 100.0, 0.0]])
    assert clearance(straight, np.array([5.0]), (-20.0, 50.0, 10.0), 4) == 50.0 - 10.0 - 5.0
    assert math.isnan(clearance(np.full((2, 3), NAN), np.array([5.0]), (-20.0, 50.0, 10.0), 4))


def test_obstacle_metrics_touching_is_not_a_collision() -> None:
    """Only clearance < 0 collides (catches <= 0 and < 1); a None clearance (not measured) is NaN, left out
    (catches dropping the float64 cast of clear)."""
    m = obstacle_metrics(np.array([1.0, 2.0, 3.0, 4.0, 5.0]), [0.0, 0.5, -0.25, 2.0, None])
    assert m["collisions"] == 1 and m["min_clearance_mm"] == -0.25


def test_obstacle_metrics_without_clearance() -> None:
    """No clearance known (the vision rows): NaN minimum, no collision, and no numpy all-NaN warning
    (catches dropping the finite check) nor error (catches a mangled NaN literal)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m = obstacle_metrics(np.array([1.0, 3.0]), np.full(2, np.nan))
    assert math.isnan(m["min_clearance_mm"]) and m["collisions"] == 0 and m["tip_error_mean_mm"] == 2.0
