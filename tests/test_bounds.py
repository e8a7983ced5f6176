"""The projection every command goes through: feasible, finite, rate-limited, idempotent."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robot.config import robot_config
from robot.kinematics import (
    InfeasibleCommandError,
    RackBounds,
    project_command,
    project_to_bounds,
    sample_feasible,
)
from tests.fixtures.params import fixture_params

CFG = robot_config(fixture_params())
BOUNDS = RackBounds.from_config(CFG)
N2 = 2 * CFG.n_segments
RATE = CFG.rate_limit_mm
FEASIBLE = sample_feasible(np.random.default_rng(0), BOUNDS, 500)

wild = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-1e300, 1e300),
    st.floats(-500, 500),
)


@settings(max_examples=400, deadline=None)
@given(st.integers(0, len(FEASIBLE) - 1), st.lists(wild, min_size=N2, max_size=N2))
def test_any_proposal_gives_feasible_rate_limited_finite_command(i, proposal):
    prev = FEASIBLE[i]
    out = project_command(np.array(proposal), prev, BOUNDS, RATE)
    assert np.all(np.isfinite(out))
    assert BOUNDS.is_feasible(out, tol=1e-9)
    assert np.all(np.abs(out - prev) <= RATE + 1e-9)


@settings(max_examples=300, deadline=None)
@given(st.integers(0, len(FEASIBLE) - 1), st.lists(st.floats(-1.0, 1.0), min_size=N2, max_size=N2))
def test_idempotent_on_feasible_rate_limited_input(i, step):
    prev = FEASIBLE[i]
    once = project_command(prev + RATE * np.array(step), prev, BOUNDS, RATE)
    assert np.allclose(project_command(once, prev, BOUNDS, RATE), once, atol=1e-12)
    # a proposal that is already feasible and within the rate box is returned unchanged
    inside = prev + 0.5 * RATE * np.array(step)
    if BOUNDS.is_feasible(inside, tol=0):
        assert np.array_equal(project_command(inside, prev, BOUNDS, RATE), inside)


def test_nan_proposal_holds_previous_command():
    prev = FEASIBLE[0]
    assert np.array_equal(project_command(np.full(N2, np.nan), prev, BOUNDS, RATE), prev)


def test_bounds_are_really_enforced_at_the_coupling_limit():
    # push q_L far beyond f_max for a fixed q_R: the result sits on the bound, not beyond
    q = np.full(N2, 70.0)
    for _ in range(200):
        q = project_command(q + np.tile([RATE, 0.0], CFG.n_segments), q, BOUNDS, RATE)
    lo, hi = BOUNDS.left_interval(q[1::2])
    assert np.allclose(q[0::2], hi, atol=1e-9)
    assert np.all(BOUNDS.margins(q) >= -1e-9)


def test_previous_command_far_outside_raises_clear_error():
    prev = np.full(N2, 70.0)
    prev[1] = 1000.0
    with pytest.raises(InfeasibleCommandError, match="segment 1"):
        project_command(prev, prev, BOUNDS, RATE)


def test_wrong_length_and_nonfinite_previous_are_errors():
    with pytest.raises(ValueError, match="racks"):
        project_command(np.zeros(3), np.full(N2, 70.0), BOUNDS, RATE)
    with pytest.raises(ValueError, match="finite"):
        project_command(np.zeros(N2), np.full(N2, np.nan), BOUNDS, RATE)


def test_project_to_bounds_and_sampling_are_feasible():
    q = project_to_bounds(np.array([1e6, -1e6] * CFG.n_segments), BOUNDS)
    assert BOUNDS.is_feasible(q)
    assert BOUNDS.is_feasible(FEASIBLE).all()


def test_bounds_from_mapping_round_trip_and_errors_name_the_source():
    rb = RackBounds.from_mapping(
        {"bounds": {"f_min": [[-50.0, 0.6]], "f_max": [[50.0, 1.4]]}, "rack_min_mm": 10, "rack_max_mm": 160},
        "bounds.json", n_segments=1,
    )
    assert rb.rack_min == 10.0 and rb.rack_max == 160.0 and rb.n_segments == 1
    cfg = rb.to_config()
    assert cfg.f_min == [[-50.0, 0.6]] and cfg.f_max == [[50.0, 1.4]]
    with pytest.raises(ValueError, match=r"bounds\.json: missing bounds key 'f_max'"):
        RackBounds.from_mapping({"f_min": [[1.0]], "rack_min_mm": 10, "rack_max_mm": 160}, "bounds.json")
    with pytest.raises(ValueError, match="has 1 segments, expected 2"):
        RackBounds.from_mapping({"f_min": [[1.0]], "f_max": [[2.0]], "rack_min_mm": 1, "rack_max_mm": 2}, "b", 2)
    with pytest.raises(ValueError, match="non-finite"):
        RackBounds.from_mapping({"f_min": [[float("nan")]], "f_max": [[2.0]], "rack_min_mm": 1, "rack_max_mm": 2}, "b")
    with pytest.raises(ValueError, match="missing 'rack_min_mm'"):
        RackBounds.from_mapping({"f_min": [[1.0]], "f_max": [[2.0]]}, "b")
    given = RackBounds.from_mapping({"f_min": [[1.0]], "f_max": [[2.0]]}, "b", rack_min=5.0, rack_max=6.0)
    assert (given.rack_min, given.rack_max) == (5.0, 6.0)
