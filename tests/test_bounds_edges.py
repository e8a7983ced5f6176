"""Edge cases and exact values of robot/kinematics/bounds.py that its main tests left open:
each test here kills mutants that survived them (scripts/mutation.sh; docs/mutation.md).

The bounds here are small hand-made ones (linear or low-degree bands, binary-exact numbers) so
that every expected value is worked out by hand in the comments. The per-segment fallback of
:func:`project_command` is only reached when the proposal's q_R leaves no room for q_L; its first
branch (``lo <= hi`` at the clipped q_R) is unreachable from :func:`project_command` (the
vectorised path answers those cases with the same arithmetic), so ``_project_segment`` is also
called directly, as tests/test_step_vectorised.py does; ``_project_all`` and ``_polyval_rows``
likewise: a mutant there that only sends segments to the fallback changes no output, only the
speed (#18), and is caught by checking the fast path's own answer.
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

from robot.config import BoundsConfig, robot_config
from robot.kinematics import (
    InfeasibleCommandError,
    RackBounds,
    project_command,
    project_to_bounds,
    project_with_report,
    sample_feasible,
)
from robot.kinematics.bounds import _polyval_rows, _project_all, _project_segment
from tests.fixtures.params import fixture_params


def rb(rack_min: float, rack_max: float, f_min: list[list[float]], f_max: list[list[float]]) -> RackBounds:
    return RackBounds(rack_min, rack_max, tuple(np.array(c, dtype=np.float64) for c in f_min),
                      tuple(np.array(c, dtype=np.float64) for c in f_max))


# segment 1: q_R − 5 ≤ q_L ≤ q_R + 5; segment 2: 2 q_R − 10 ≤ q_L ≤ 2 q_R + 10; racks in [0, 100]
BANDS = rb(0.0, 100.0, [[-5.0, 1.0], [-10.0, 2.0]], [[5.0, 1.0], [10.0, 2.0]])
# segment 1 falls (70 − 2 q_R ≤ q_L ≤ 90 − 2 q_R), segment 2 rises as in BANDS
SLOPES = rb(0.0, 100.0, [[70.0, -2.0], [-10.0, 2.0]], [[90.0, -2.0], [10.0, 2.0]])
WIDE = rb(10.0, 160.0, [[-1000.0]], [[1000.0]])  # the coupling never binds: only racks and rate
LINE = rb(0.0, 100.0, [[0.0, 1.0]], [[0.0, 1.0]])  # degenerate band: q_L = q_R exactly
LD_THIRD = np.longdouble(1) / np.longdouble(3)  # more digits than float64 holds (x86 long double)

# The scan grid of the fallback: from q_R − 1 to q_R + 1 (rate 1) in 256 steps of 1/128 = 0.0078125.
# Segment 2 of BANDS, previous (30, 20) on f_min, proposal (30, 21): at q_R = 21 the q_L interval is
# [max(32, 29), min(52, 31)] = empty. On the grid c, q_L = 30 fits for c ≤ 20 and q_L = 2c − 10 for
# 20 < c ≤ 20.5; with t = c − 20 the squared distance to (30, 21) is 4t² + (t − 1)² = 5t² − 2t + 1,
# least at t = 0.2: of the grid's t = 25/128 (d = 0.80010986) and 26/128 (d = 0.80004883) the
# second wins: c = 20.203125, q_L = 30.40625.


def test_fallback_scan_returns_the_nearest_grid_point_to_the_proposal():
    """Kills the distance formula's mutants (sign, index, power, ``+`` for ``−``), the grid's
    (other ends, 50 points), the fallback's rate box (``prev ± rate`` swapped, ``prev[1]`` for
    ``prev[0]``), its clip of q_L (lower and upper end) and ``out[0::3]``/slices of segment 2."""
    prev = np.array([41.0, 40.0, 30.0, 20.0])
    # segment 1 in the vectorised path: q_R = 40.5, q_L in [max(35.5, 40), min(45.5, 42)] → 42
    out = project_command(np.array([47.0, 40.5, 30.0, 21.0]), prev, BANDS, 1.0)
    np.testing.assert_array_equal(out, [42.0, 40.5, 30.40625, 20.203125])
    # mirror: previous (50, 20) on f_max, proposal (50, 19): q_L = 2c + 10 for 19.5 ≤ c < 20,
    # the same 5t² − 2t + 1 with t = 20 − c → c = 19.796875, q_L = 49.59375 (q_L clipped from above)
    prev = np.array([41.0, 40.0, 50.0, 20.0])
    out = project_command(np.array([41.0, 40.0, 50.0, 19.0]), prev, BANDS, 1.0)
    np.testing.assert_array_equal(out, [41.0, 40.0, 49.59375, 19.796875])


def test_fallback_of_a_middle_segment_writes_only_its_own_two_entries():
    """Three segments, the middle one (BANDS' segment 2, the case above) in the fallback: its
    result goes to entries 2 and 3 only (kills ``out[2 * i : 3 * i + 2]``, invisible with two
    segments, where the slice ends at the array's end anyway)."""
    three = rb(0.0, 100.0, [[-5.0, 1.0], [-10.0, 2.0], [-5.0, 1.0]], [[5.0, 1.0], [10.0, 2.0], [5.0, 1.0]])
    prev = np.array([41.0, 40.0, 30.0, 20.0, 61.0, 60.0])
    out = project_command(np.array([47.0, 40.5, 30.0, 21.0, 61.0, 60.0]), prev, three, 1.0)
    np.testing.assert_array_equal(out, [42.0, 40.5, 30.40625, 20.203125, 61.0, 60.0])


def test_fallback_scan_keeps_a_candidate_whose_q_l_interval_is_a_single_point():
    """Proposal (40, 21) from (30, 20): q_L is clipped to 31 on every feasible candidate, so the
    nearest is the largest feasible c = 20.5, where [2c − 10, 31] is the single point 31
    (kills ``ok = lo < hi``)."""
    out = project_command(np.array([41.0, 40.0, 40.0, 21.0]), np.array([41.0, 40.0, 30.0, 20.0]), BANDS, 1.0)
    np.testing.assert_array_equal(out, [41.0, 40.0, 31.0, 20.5])


def test_huge_proposals_are_clipped_so_the_scan_distances_stay_finite():
    """±1e300 (clipped to ±1e12) drives q_L to its extreme: segment 1 (falling band, previous
    (30, 20), proposal (−1e300, 19)) has q_L = max(70 − 2c, 29), least (29) from c = 20.5 on;
    segment 2 (rising, previous (50, 20), proposal (1e300, 19)) has q_L = min(2c + 10, 51), largest
    (51) from c = 20.5 on; the (c − 19)² terms vanish beside 1e24, so the first such c wins. Without
    the clip the distances overflow to inf and the first feasible candidate (c = 19.5) would win
    (kills each half of ``np.clip(prop, −_HUGE, _HUGE)``)."""
    out = project_command(np.array([-1e300, 19.0, 1e300, 19.0]), np.array([30.0, 20.0, 50.0, 20.0]), SLOPES, 1.0)
    np.testing.assert_array_equal(out, [29.0, 20.5, 51.0, 20.5])


def test_no_feasible_candidate_names_the_segment_and_the_previous_command():
    """Segment 2 from (5, 20): q_L ≤ 6 within the rate, the band needs q_L ≥ 2c − 10 ≥ 28
    (kills the message's mutants: segment number, the two previous values, no message)."""
    with pytest.raises(InfeasibleCommandError, match=re.escape(
            "segment 2: no command within 1.0 mm of the previous (5.000, 20.000) mm satisfies the coupling bounds")):
        project_command(np.array([41.0, 40.0, 5.0, 20.0]), np.array([41.0, 40.0, 5.0, 20.0]), BANDS, 1.0)


def test_a_previous_q_r_one_rate_step_beyond_the_rack_still_reaches_it():
    """q_R − rate at most ``_TOL`` = 1e-9 beyond rack_max still reaches rack_max (equal counts), a
    little more raises: the fast path, the per-segment path and project_command agree (kills ``>``
    → ``>=`` and ``+ _TOL`` → ``− _TOL`` in both paths, ``<=`` → ``<`` in the fast one)."""
    edge = 160.0 + 1e-9
    assert (edge + 1.5) - 1.5 == edge  # the float case below sits exactly on the tolerance
    prop = np.array([80.75, 150.0])
    for prev_r in (161.5, edge + 1.5):
        prev = np.array([80.0, prev_r])
        want = [80.75, 160.0]  # q_R clipped to the (empty-by-1e-9) rate box's upper end
        np.testing.assert_array_equal(_project_all(prop, prev, 1.5, WIDE), want)
        np.testing.assert_array_equal(_project_segment(prop, prev, 1.5, WIDE, 0), want)
        np.testing.assert_array_equal(project_command(prop, prev, WIDE, 1.5), want)
    with pytest.raises(InfeasibleCommandError, match="previous q_R = 161.500 mm"):
        project_command(prop, np.array([80.0, 161.5 + 1e-6]), WIDE, 1.5)


def test_project_segment_first_branch_clips_q_r_then_q_l():
    """Segment 2 of BANDS from (40, 20), rate 1, where q_L's interval at the clipped q_R is not
    empty: inside → unchanged; q_R above the box → 21, q_L up to max(32, 39) = 39; q_R below →
    19, q_L down to min(48, 41) = 41 (kills every mutant of that branch's clips and return)."""
    prev = np.array([40.0, 20.0])
    np.testing.assert_array_equal(_project_segment(np.array([40.25, 20.5]), prev, 1.0, BANDS, 1), [40.25, 20.5])
    np.testing.assert_array_equal(_project_segment(np.array([10.0, 25.0]), prev, 1.0, BANDS, 1), [39.0, 21.0])
    np.testing.assert_array_equal(_project_segment(np.array([70.0, 15.0]), prev, 1.0, BANDS, 1), [41.0, 19.0])


def test_a_single_point_interval_is_taken_directly_not_scanned():
    """On q_L = q_R, proposal (20.5, 20.25) from (20, 20): q_R = 20.25 and q_L's interval is the
    point 20.25. A scan would instead give the nearest grid point on the line, c = 20.375
    (kills ``lo < hi`` in both paths)."""
    prop, prev = np.array([20.5, 20.25]), np.array([20.0, 20.0])
    for got in (_project_segment(prop, prev, 1.0, LINE, 0), _project_all(prop, prev, 1.0, LINE),
                project_command(prop, prev, LINE, 1.0)):
        np.testing.assert_array_equal(got, [20.25, 20.25])


def test_fast_path_answers_the_common_case_and_marks_only_the_fallback():
    """_project_all: NaN q_L only for a segment whose q_L interval is empty (kills the mutant that
    sends every segment to the slow path)."""
    prev = np.array([41.0, 40.0, 30.0, 20.0])
    got = _project_all(np.array([47.0, 40.5, 30.0, 21.0]), prev, 1.0, BANDS)
    np.testing.assert_array_equal(got, [42.0, 40.5, np.nan, 21.0])


def test_polyval_rows_is_each_rows_polynomial_at_its_own_x():
    """Row 0: 1 + 2·2 + 3·4 + 4·8 = 49; row 1 (zero-padded): 5 + 3 + 0.5·9 = 12.5; row 2, a
    constant: 7 (kills the Horner loop's range/step/sign mutants and the ``x * 0`` start)."""
    coef = np.array([[1.0, 2.0, 3.0, 4.0], [5.0, -1.0, 0.5, 0.0], [7.0, 0.0, 0.0, 0.0]])
    np.testing.assert_array_equal(_polyval_rows(np.array([2.0, -3.0, 11.0]), coef), [49.0, 12.5, 7.0])


def test_project_command_flattens_inputs_and_computes_in_float64():
    """(N, 2) inputs are flattened; a float32 previous command is taken at its exact value, not in
    float32 arithmetic (q_R = f32(20.1) − 1.3 in float64); an extended-precision proposal comes back
    as float64 (kills the mutants of both conversions)."""
    prev = np.array([41.0, 40.0, 30.0, 20.0])
    out = project_command(np.array([[47.0, 40.5], [30.0, 21.0]]), prev.reshape(2, 2), BANDS, 1.0)
    np.testing.assert_array_equal(out, [42.0, 40.5, 30.40625, 20.203125])
    prev32 = np.array([80.25, 20.1], dtype=np.float32)
    out = project_command(np.array([80.3, 0.0]), prev32, WIDE, 1.3)
    assert out.dtype == np.float64
    np.testing.assert_array_equal(out, [80.3, np.float64(np.float32(20.1)) - 1.3])
    prop = np.array([41.0, 40.0, 40.0, 20.0], dtype=np.longdouble) + LD_THIRD  # feasible, within the box
    out = project_command(prop, np.array([41.0, 40.0, 40.0, 20.0]), BANDS, 1.0)
    assert out.dtype == np.float64
    np.testing.assert_array_equal(out, prop.astype(np.float64))


def test_q_prev_length_and_rate_limit_are_checked():
    """The q_prev length message, and rate_limit ≤ 0, inf or NaN refused with its message; a rate
    below 1 is fine (kills ``or``, ``>= 0``, ``> 1`` and the messages' mutants)."""
    with pytest.raises(ValueError, match=re.escape("q_prev has 3 entries, the robot has 4 racks")):
        project_command(np.zeros(4), np.zeros(3), BANDS, 1.0)
    for bad in (0.0, -1.0, np.inf, np.nan):
        with pytest.raises(ValueError, match=re.escape(f"rate_limit must be positive and finite, got {bad}")):
            project_command(np.array([41.0, 40.0, 40.0, 20.0]), np.array([41.0, 40.0, 40.0, 20.0]), BANDS, bad)
    # rate 0.5: q_R 42 → 40.5, q_L in [max(35.5, 40.5), min(45.5, 41.5)] → 41.5
    out = project_command(np.array([47.0, 42.0, 40.0, 20.0]), np.array([41.0, 40.0, 40.0, 20.0]), BANDS, 0.5)
    np.testing.assert_array_equal(out, [41.5, 40.5, 40.0, 20.0])


# margins: segment 1 q_R − 20 ≤ q_L ≤ q_R + 30, segment 2 5 + q_R/2 ≤ q_L ≤ 60 + q_R/2, racks in [10, 160]
MB = rb(10.0, 160.0, [[-20.0, 1.0], [5.0, 0.5]], [[30.0, 1.0], [60.0, 0.5]])


def test_margins_are_signed_distances_to_the_nearest_bound_per_rack():
    """Row 1: q_L1 = 70 in [60, 110] → 10; q_R1 = 80 → min(70, 80) = 70; q_L2 = 40 in [55, 110]
    → −15; q_R2 = 100 → min(90, 60) = 60. Row 2 (q_L near the upper ends): 105 in [60, 110] → 5;
    100 in [55, 110] → 10. A batch keeps rows and the (left, right) order per segment."""
    q = np.array([[70.0, 80.0, 40.0, 100.0], [105.0, 80.0, 100.0, 100.0]])
    np.testing.assert_array_equal(MB.margins(q), [[10.0, 70.0, -15.0, 60.0], [5.0, 70.0, 10.0, 60.0]])
    np.testing.assert_array_equal(MB.margins(q[0]), [10.0, 70.0, -15.0, 60.0])
    # within tol counts as at the limit, the equal case included (10 ≤ 10)
    np.testing.assert_array_equal(MB.at_limit(q, 10.0), [[True, False, True, False], [True, False, True, False]])
    np.testing.assert_array_equal(MB.is_feasible(q), [False, True])  # per row, not one answer for all


def test_is_feasible_default_tolerance_and_the_bound_itself():
    """On the bound (margin 0) is feasible even with tol 0; 1e-7 outside passes the default
    1e-6, 1e-3 outside does not."""
    assert MB.is_feasible(np.array([60.0, 80.0, 55.0, 100.0]), tol=0.0)
    assert MB.is_feasible(np.array([60.0 - 1e-7, 80.0, 55.0, 100.0]))
    assert not MB.is_feasible(np.array([60.0 - 1e-3, 80.0, 55.0, 100.0]))


def test_margins_and_intervals_are_computed_in_float64():
    """A float32 q_R is measured from rack_min = 0.1 in float64 (not f32 arithmetic); long double
    q_R gives float64 intervals equal to those of its float64 value."""
    b = rb(0.1, 160.3, [[-20.0, 1.0], [5.0, 0.5]], [[30.0, 1.0], [60.0, 0.5]])
    q32 = np.array([70.0, 20.1, 40.0, 150.7], dtype=np.float32)
    m = b.margins(q32)
    r1, r2 = np.float64(np.float32(20.1)), np.float64(np.float32(150.7))
    assert m[1] == r1 - 0.1 and m[3] == 160.3 - r2
    q_ld = np.array([80.0, 100.0], dtype=np.longdouble) + LD_THIRD
    lo, hi = b.left_interval(q_ld)
    x = q_ld.astype(np.float64)
    assert lo.dtype == np.float64 and hi.dtype == np.float64
    np.testing.assert_array_equal(lo, [-20.0 + x[0], 5.0 + 0.5 * x[1]])
    np.testing.assert_array_equal(hi, [30.0 + x[0], 60.0 + 0.5 * x[1]])


# f_min quadratic, f_max cubic (different widths: the zero-padding of the coupling polynomials)
LC = rb(10.0, 160.0, [[-20.0, 1.0, 1 / 64], [5.0, 0.5, -1 / 32]],
        [[30.0, 1.25, -1 / 128, 1 / 4096], [60.0, 0.75, 1 / 256, 0.0]])


def test_linear_coupling_exact_values():
    """|f''| maxima over [10, 160]: f_min 2/64 and 2/32; f_max1'' = −1/64 + 6x/4096 is largest at
    160: 0.21875; f_max2'' = 1/128. Margin ½·rate²·that with rate 2 → ×2. At q = (50, 40, 30, 20):
    f_min1(40) = 45, f_min1' = 2.25; f_max1(40) = 83.125, f_max1' = 1.796875; f_min2(20) = 2.5,
    f_min2' = −0.75; f_max2(20) = 76.5625, f_max2' = 0.90625. r_lo = f_min − q_L + m_lo,
    r_hi = f_max − q_L − m_hi."""
    np.testing.assert_array_equal(LC.coupling_curvature, [[1 / 32, 1 / 16], [0.21875, 1 / 128]])
    q = np.array([50.0, 40.0, 30.0, 20.0])
    s_lo, r_lo, s_hi, r_hi = LC.linear_coupling(q, 2.0)
    np.testing.assert_array_equal(s_lo, [2.25, -0.75])
    np.testing.assert_array_equal(r_lo, [45.0 - 50.0 + 0.0625, 2.5 - 30.0 + 0.125])
    np.testing.assert_array_equal(s_hi, [1.796875, 0.90625])
    np.testing.assert_array_equal(r_hi, [83.125 - 50.0 - 0.4375, 76.5625 - 30.0 - 0.015625])
    for got in LC.linear_coupling(q.astype(np.longdouble), 2.0):  # float64 whatever comes in
        assert got.dtype == np.float64
    for got, want in zip(LC.linear_coupling(q, 2.0), (s_lo, r_lo, s_hi, r_hi)):
        assert got.dtype == np.float64
        np.testing.assert_array_equal(got, want)


def test_coefficient_matrix_zero_pads_shorter_polynomials():
    b = rb(0.0, 1.0, [[1.0, 2.0], [3.0, 4.0, 5.0]], [[6.0], [7.0, 8.0]])
    np.testing.assert_array_equal(b.f_min_matrix, [[1.0, 2.0, 0.0], [3.0, 4.0, 5.0]])
    np.testing.assert_array_equal(b.f_max_matrix, [[6.0, 0.0], [7.0, 8.0]])


def test_from_mapping_reads_rack_limits_under_bounds_and_stores_float64():
    """rack_*_mm may sit inside the "bounds" block; integer coefficients are stored as float64; a
    bare number per segment is a constant bound."""
    got = RackBounds.from_mapping({"bounds": {"f_min": [[-50, 1]], "f_max": [[50, 2]], "rack_min_mm": 12,
                                              "rack_max_mm": 150}}, "robot")
    assert (got.rack_min, got.rack_max) == (12.0, 150.0)
    assert got.f_min[0].dtype == np.float64 and got.f_max[0].dtype == np.float64
    np.testing.assert_array_equal(got.f_min[0], [-50.0, 1.0])
    got = RackBounds.from_mapping({"f_min": [-1000.0, 3.0], "f_max": [1000.0, 4.0], "rack_min_mm": 1,
                                   "rack_max_mm": 2}, "b")
    assert [c.tolist() for c in got.f_min] == [[-1000.0], [3.0]]
    assert [c.tolist() for c in got.f_max] == [[1000.0], [4.0]]


def test_from_mapping_error_messages_name_the_source():
    with pytest.raises(ValueError, match=re.escape("b: 'bounds' must be a mapping with f_min and f_max")):
        RackBounds.from_mapping({"bounds": [1, 2]}, "b")
    with pytest.raises(ValueError, match=re.escape("b: bounds.f_min must be lists of numbers (")):
        RackBounds.from_mapping({"f_min": [["x"]], "f_max": [[2.0]], "rack_min_mm": 1, "rack_max_mm": 2}, "b")
    with pytest.raises(ValueError, match=re.escape("b: bounds.f_min and bounds.f_max differ in segment count")):
        RackBounds.from_mapping({"f_min": [[1.0]], "f_max": [[2.0], [3.0]], "rack_min_mm": 1, "rack_max_mm": 2}, "b")


def test_from_config_stores_float64_coefficients():
    """A RobotConfig built in code may hold integer coefficient lists: still float64 arrays."""
    cfg = dataclasses.replace(robot_config(fixture_params()), bounds=BoundsConfig([[-50, 1], [-40, 2]],
                                                                                 [[50, 3], [40, 4]]))
    got = RackBounds.from_config(cfg)
    assert all(c.dtype == np.float64 for c in (*got.f_min, *got.f_max))
    assert [c.tolist() for c in got.f_min] == [[-50.0, 1.0], [-40.0, 2.0]]
    assert [c.tolist() for c in got.f_max] == [[50.0, 3.0], [40.0, 4.0]]


# racks in [−40.1, 60.3] (centre 10.1, not a float32 number); segment 1 free, segment 2 |q_L − q_R| ≤ 10
TB = rb(-40.1, 60.3, [[-1000.0], [-10.0, 1.0]], [[1000.0], [10.0, 1.0]])


def test_project_to_bounds_has_no_rate_limit_and_holds_nan_at_the_centre():
    """Far proposals reach the rack ends (a rate box too small, or one built from max + min
    instead of the span, would stop short); segment 2: q_R = 40 stays, q_L 5 → 30. Non-finite
    entries become the centre ½(min + max), in float64 even for a float32 input."""
    np.testing.assert_array_equal(project_to_bounds(np.array([500.0, -500.0, 5.0, 40.0]), TB),
                                  [60.3, -40.1, 30.0, 40.0])
    c = 0.5 * (-40.1 + 60.3)
    got = project_to_bounds(np.array([np.nan, 55.0, np.nan, np.inf], dtype=np.float32), TB)
    np.testing.assert_array_equal(got, [c, 55.0, c, c])


def test_project_to_bounds_of_an_empty_feasible_set_raises_from_the_centre():
    """q_L ≥ 20 > rack_max = 10: no command; the message names the centre (5, 5) and the rate box
    of twice the span (20 mm)."""
    with pytest.raises(InfeasibleCommandError, match=re.escape(
            "segment 1: no command within 20.0 mm of the previous (5.000, 5.000) mm satisfies the coupling bounds")):
        project_to_bounds(np.array([1.0, 2.0]), rb(0.0, 10.0, [[20.0]], [[30.0]]))


def test_project_with_report_measures_the_change():
    """Proposal (47, 40.5, 30, 21) → (42, 40.5, 30.40625, 20.203125): change max(5, 0, 0.40625,
    0.796875) = 5, "changed" only strictly above the tolerance; the same for an (N, 2) proposal; a
    NaN proposal holds and reports inf; an extended-precision feasible proposal is unchanged (its
    float64 value is the command)."""
    prev = np.array([41.0, 40.0, 30.0, 20.0])
    prop = np.array([47.0, 40.5, 30.0, 21.0])
    for p in (prop, prop.reshape(2, 2)):
        net = project_with_report(p, prev, BANDS, 1.0, 5.0)
        np.testing.assert_array_equal(net.q, [42.0, 40.5, 30.40625, 20.203125])
        assert net.change_mm == 5.0 and net.changed is False
    assert project_with_report(prop, prev, BANDS, 1.0, 4.75).changed is True
    net = project_with_report(np.array([np.nan, 40.0, 30.0, 20.0]), prev, BANDS, 1.0, 1e9)
    np.testing.assert_array_equal(net.q, prev)
    assert net.change_mm == np.inf and net.changed is True
    prev = np.array([41.0, 40.0, 40.0, 20.0])
    net = project_with_report(prev.astype(np.longdouble) + LD_THIRD, prev, BANDS, 1.0, 0.0)
    assert net.change_mm == 0.0 and net.changed is False


# sampling: segment 1 |q_L − q_R| ≤ 10, segment 2 −20 ≤ q_L − q_R ≤ 5, racks in [0, 100]
SB = rb(0.0, 100.0, [[-10.0, 1.0], [-20.0, 1.0]], [[10.0, 1.0], [5.0, 1.0]])


def _reference_sample(seed: int, n: int) -> np.ndarray:
    """The documented draw order: per segment, rounds of max(64, 2·missing) uniform q_R, then as
    many q_L, keeping (in order) the pairs with f_min(q_R) ≤ q_L ≤ f_max(q_R) until n are kept."""
    rng = np.random.default_rng(seed)
    out = np.empty((n, 4))
    for i, (a, b) in enumerate(((-10.0, 10.0), (-20.0, 5.0))):
        rows: list[tuple[float, float]] = []
        while len(rows) < n:
            m = max(64, 2 * (n - len(rows)))
            qr, ql = rng.uniform(0.0, 100.0, m), rng.uniform(0.0, 100.0, m)
            rows += [(l, r) for l, r in zip(ql, qr) if a + r <= l <= b + r][: n - len(rows)]
        out[:, 2 * i : 2 * i + 2] = rows
    return out


def test_sample_feasible_follows_the_documented_draws():
    """Acceptance ~19 % and ~22 %: several rounds per segment, so the batch size, the count kept
    per round and the column of each segment all show (a seeded stream the pipeline relies on)."""
    got = sample_feasible(np.random.default_rng(7), SB, 40)
    np.testing.assert_array_equal(got, _reference_sample(7, 40))
    assert SB.is_feasible(got, tol=0.0).all()


def test_sample_feasible_keeps_draws_exactly_on_a_bound():
    """A rack range of 4 float steps (1 + k·2⁻⁵², k = 0..4) makes q_L = q_R draws common: with
    q_L ≥ q_R (segment 1) and q_L ≤ q_R (segment 2) the equal ones are feasible and kept."""
    tie = rb(1.0, 1.0 + 2.0**-50, [[0.0, 1.0], [-10.0]], [[10.0], [0.0, 1.0]])
    got = sample_feasible(np.random.default_rng(3), tie, 200)
    assert np.all(got[:, 0] >= got[:, 1]) and np.all(got[:, 2] <= got[:, 3])
    assert np.any(got[:, 0] == got[:, 1]) and np.any(got[:, 2] == got[:, 3])
