"""Edge cases and exact values of robot/control/solver.py and robot/control/controller.py that its main tests left open:
each test here kills mutants that survived them (scripts/mutation.sh; docs/mutation.md)."""

from __future__ import annotations

import numpy as np
import pytest

from robot.control.solver import _INF, StepSolver, dls_step
from robot.kinematics import RackBounds

# ---------------------------------------------------------------- the step solver

RATE_E = 1.5  # the rate limit of the solver tests (mm per step)
# Two segments with distinct couplings: segment 1 linear (no linearisation margin), segment 2 quadratic
# (f_min'' = 0.002, f_max'' = −0.004: margins ½·r²·0.002 and ½·r²·0.004). Hand values below use these.
B2 = RackBounds(10.0, 160.0, (np.array([-30.0, 0.8]), np.array([-20.0, 0.7, 0.001])),
                (np.array([30.0, 1.2]), np.array([25.0, 1.3, -0.002])))


def f_min2(x: float) -> float:
    return -20.0 + 0.7 * x + 0.001 * x * x


def f_max2(x: float) -> float:
    return 25.0 + 1.3 * x - 0.002 * x * x


def test_unknown_solver_kind_is_refused_by_name() -> None:
    """A typo in control.solver.kind is an error naming it (not a silent default, not a bare ValueError)."""
    with pytest.raises(ValueError, match=r"unknown step solver 'lm' \(qp \| dls\)"):
        StepSolver("lm", B2, RATE_E)  # type: ignore[arg-type]


def test_dls_step_exact_2x2() -> None:
    """(JᵀWJ + λI)⁻¹JᵀWe by hand for a non-symmetric J, distinct weights: catches a weight applied to
    the wrong side (JW for JᵀW), a dropped or negated damping, a transposed J."""
    j = np.array([[2.0, 1.0], [0.0, 3.0]])
    w, lam, e = np.array([0.5, 2.0]), 0.25, np.array([1.0, -2.0])
    # JᵀW = [[1, 0], [0.5, 6]]; JᵀWJ + λI = [[2.25, 1], [1, 18.75]]; JᵀWe = [1, −11.5]
    det = 2.25 * 18.75 - 1.0
    want = np.array([18.75 * 1.0 - 1.0 * -11.5, 2.25 * -11.5 - 1.0 * 1.0]) / det
    np.testing.assert_allclose(dls_step(j, e, w, lam), want, rtol=1e-13)


def _dls_solver() -> tuple[StepSolver, np.ndarray, np.ndarray, np.ndarray]:
    # J = diag(2, 4), W = I, λ = 0: the DLS step is exactly (e₀/2, e₁/4)
    return StepSolver("dls", RackBounds(10.0, 160.0, (np.array([-1e3]),), (np.array([1e3]),)), RATE_E), \
        np.diag([2.0, 4.0]), np.ones(2), np.array([70.0, 70.0])


def test_dls_step_is_scaled_to_the_trust_limit_only_below_the_rate_limit() -> None:
    """``dls``: the step is scaled by limit / max|a·Δq| when the trust limit is below the rate limit and
    the step (times a) exceeds it; never otherwise. Catches the scale inverted or multiplied, a·Δq read
    as Δq/a, min for max, ``<`` for ``<=``, ``and`` for ``or``, the limit ignored, the labels."""
    s, j, w, q = _dls_solver()
    e = np.array([3.0, 2.0])  # Δq = (1.5, 0.5)
    sol = s.solve(j, e, w, 0.0, q, 0.5, None, 0.6)  # max|aΔq| = 0.75 > 0.6: scaled by 0.8
    np.testing.assert_allclose(sol.dq, [1.2, 0.4], rtol=1e-14)
    assert (sol.status, sol.n_active) == ("dls", 0)
    np.testing.assert_allclose(s.solve(j, e, w, 0.0, q, 2.0, None, 0.6).dq, [0.3, 0.1], rtol=1e-14)  # 3.0 > 0.6
    np.testing.assert_array_equal(s.solve(j, e, w, 0.0, q, 0.5, None, 0.8).dq, [1.5, 0.5])  # 0.75 ≤ 0.8
    e = np.array([6.0, 2.0])  # Δq = (3, 0.5): beyond the rate limit, which the clamp (not the DLS) enforces
    for limit in (None, RATE_E, 5.0):  # no trust limit below the rate: the unscaled step
        np.testing.assert_array_equal(s.solve(j, e, w, 0.0, q, 1.0, None, limit).dq, [3.0, 0.5])
    np.testing.assert_array_equal(s.solve(j, e, w, 0.0, q).dq, [3.0, 0.5])  # defaults: a = 1, no limit
    np.testing.assert_allclose(s.solve(j, e, w, 0.0, q, 1.0, None, 1.2).dq, [1.2, 0.2], rtol=1e-14)


def test_dls_zero_trust_limit_gives_a_zero_step_not_nan() -> None:
    """A zero trust radius: the DLS step is scaled to zero; with a zero error (Δq = 0) it stays 0 rather
    than 0·(0/0) = NaN (catches ``big >= lim`` for ``big > lim``)."""
    s, j, w, q = _dls_solver()
    np.testing.assert_array_equal(s.solve(j, np.array([3.0, 2.0]), w, 0.0, q, 1.0, None, 0.0).dq, [0.0, 0.0])
    np.testing.assert_array_equal(s.solve(j, np.zeros(2), w, 0.0, q, 1.0, None, 0.0).dq, [0.0, 0.0])


def test_constraints_exact_values() -> None:
    """Every number of the QP's constraints by hand (two segments, a ≠ 1, b ≠ 0, a trust limit): the
    simple bounds ((max(rack_min − q, −r) − b)/a, (min(rack_max − q, r) − b)/a), the coupling rows
    (a, −a·s) per segment with f_min rows even and f_max rows odd, their one-sided bounds
    r − b_L + s·b_R (and ±1e30 on the open side). Then a second scale a and the default limit: the
    rows follow the new a (the cache of a is refreshed), r is the rate limit."""
    s = StepSolver("qp", B2, RATE_E)
    q = np.array([42.0, 10.8, 117.0, 159.2])  # rack 2 near rack_min, rack 4 near rack_max
    a, b, r = 0.8, np.array([0.1, -0.2, 0.3, -0.05]), 1.2
    lo, hi, rows, row_lo, row_hi = (x.copy() for x in s.constraints(q, a, b, r))
    np.testing.assert_allclose(lo, (np.array([-r, 10.0 - 10.8, -r, -r]) - b) / a, rtol=1e-12)
    np.testing.assert_allclose(hi, (np.array([r, r, r, 160.0 - 159.2]) - b) / a, rtol=1e-12)
    s_lo = [0.8, 0.7 + 0.002 * 159.2]  # f_min'(q_R)
    s_hi = [1.2, 1.3 - 0.004 * 159.2]  # f_max'(q_R)
    want_rows = np.zeros((4, 4))
    want_rows[0, :2] = [a, -a * s_lo[0]]
    want_rows[1, :2] = [a, -a * s_hi[0]]
    want_rows[2, 2:] = [a, -a * s_lo[1]]
    want_rows[3, 2:] = [a, -a * s_hi[1]]
    np.testing.assert_allclose(rows, want_rows, rtol=1e-12)
    r_lo = [(-30.0 + 0.8 * 10.8) - 42.0, f_min2(159.2) - 117.0 + 0.5 * r * r * 0.002]
    r_hi = [(30.0 + 1.2 * 10.8) - 42.0, f_max2(159.2) - 117.0 - 0.5 * r * r * 0.004]
    np.testing.assert_allclose(row_lo, [r_lo[0] - 0.1 + s_lo[0] * -0.2, -_INF, r_lo[1] - 0.3 + s_lo[1] * -0.05, -_INF],
                               rtol=1e-12)
    np.testing.assert_allclose(row_hi, [_INF, r_hi[0] - 0.1 + s_hi[0] * -0.2, _INF, r_hi[1] - 0.3 + s_hi[1] * -0.05],
                               rtol=1e-12)
    assert _INF == 1e30 and -row_lo[1] == row_hi[0] == 1e30  # DAQP's "no bound", on the open side of each row

    a2 = 0.5  # a new scale, no b, the default limit (the rate limit)
    lo, hi, rows, row_lo, row_hi = (x.copy() for x in s.constraints(q, a2, np.zeros(4)))
    np.testing.assert_allclose(lo, np.array([-RATE_E, 10.0 - 10.8, -RATE_E, -RATE_E]) / a2, rtol=1e-12)
    np.testing.assert_allclose(hi, np.array([RATE_E, RATE_E, RATE_E, 160.0 - 159.2]) / a2, rtol=1e-12)
    want_rows[[0, 1], 0] = want_rows[[2, 3], 2] = a2
    want_rows[0, 1], want_rows[1, 1] = -a2 * s_lo[0], -a2 * s_hi[0]
    want_rows[2, 3], want_rows[3, 3] = -a2 * s_lo[1], -a2 * s_hi[1]
    np.testing.assert_allclose(rows, want_rows, rtol=1e-12)
    np.testing.assert_allclose(row_lo[2], f_min2(159.2) - 117.0 + 0.5 * RATE_E**2 * 0.002, rtol=1e-12)
    np.testing.assert_allclose(row_hi[3], f_max2(159.2) - 117.0 - 0.5 * RATE_E**2 * 0.004, rtol=1e-12)


@pytest.mark.parametrize("a", [0.0, -0.5, float("nan")])
def test_constraints_refuse_a_non_positive_step_scale(a: float) -> None:
    """a = (1 − smoothing)·gain must be > 0 (the bounds are divided by it): 0, negative and NaN are errors."""
    with pytest.raises(ValueError, match="must be positive"):
        StepSolver("qp", B2, RATE_E).constraints(np.full(4, 70.0), a, np.zeros(4))


# The QP problem below: J = I, W = I, λ = 0.25 (so the unconstrained step is e / 1.25), segment 1's
# q_L 0.5 mm under f_max(q_R) = 126 (its f_max row active with the box), segment 2's q_L 0.5 mm above
# f_min(50) = 17.5 (its f_min row active).
Q_QP = np.array([125.5, 80.0, 18.0, 50.0])
E_QP = np.array([10.0, 0.0, -4.0, 0.2])


def _row_projection(xu: np.ndarray, row: np.ndarray, c: float) -> np.ndarray:
    """The nearest point to xu on row·x = c (the step when exactly that one row is active, H ∝ I)."""
    return xu + (c - row @ xu) / (row @ row) * row


def test_qp_exact_steps_with_box_and_coupling_rows_active() -> None:
    """The QP's step by hand on the problem above: the rate box, the f_max row of segment 1 and the f_min
    row of segment 2 active, with the counts of active constraints; then a trust limit of 1 mm (box,
    margins and rows at r = 1), then a = 0.5 with b ≠ 0. Catches the bound arrays swapped or shifted,
    the limit not passed to the QP, the default a, the dual count (lam key, its threshold)."""
    s = StepSolver("qp", B2, RATE_E)
    j, w, lam = np.eye(4), np.ones(4), 0.25
    xu = E_QP / 1.25
    sol = s.solve(j, E_QP, w, lam, Q_QP)  # a = 1, b = 0, r = the rate limit
    c2 = 17.5 - 18.0 + 0.5 * RATE_E**2 * 0.002  # f_min row of segment 2: x₂ − 0.8 x₃ ≥ c2
    want = np.r_[1.5, (1.5 - 0.5) / 1.2, _row_projection(xu[2:], np.array([1.0, -0.8]), c2)]
    assert sol.status == "qp" and sol.n_active == 3, sol
    np.testing.assert_allclose(sol.dq, want, rtol=1e-9, atol=1e-12)

    sol = s.solve(j, E_QP, w, lam, Q_QP, 1.0, None, 1.0)  # the box at 1 mm: segment 2 now box + row
    c2 = 17.5 - 18.0 + 0.5 * 1.0**2 * 0.002
    assert sol.status == "qp" and sol.n_active == 4, sol
    np.testing.assert_allclose(sol.dq, [1.0, 0.5 / 1.2, -1.0, (-1.0 - c2) / 0.8], rtol=1e-9, atol=1e-12)

    a, b = 0.5, np.array([0.2, 0.1, -0.3, 0.05])
    sol = s.solve(j, E_QP, w, lam, Q_QP, a, b)
    # segment 1: rack 1 at its rate bound (a·x₀ + b₀ = 1.5), then 0.5 x₀ − 0.6 x₁ ≤ 0.5 − 0.2 + 1.2·0.1
    x0 = (1.5 - 0.2) / a
    c2 = 17.5 - 18.0 + 0.5 * RATE_E**2 * 0.002 - (-0.3) + 0.8 * 0.05
    want = np.r_[x0, (a * x0 - (0.5 - 0.2 + 1.2 * 0.1)) / (a * 1.2),
                 _row_projection(xu[2:], np.array([a, -a * 0.8]), c2)]
    assert sol.status == "qp" and sol.n_active == 3, sol
    np.testing.assert_allclose(sol.dq, want, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose((Q_QP + a * sol.dq + b)[:2], [127.0, (127.0 - 30.0) / 1.2], rtol=1e-12)
    # the proposal: rack 1 one rate step up, on segment 1's (linear) f_max exactly


def test_qp_unconstrained_counts_no_active_constraint() -> None:
    """Far from every bound the QP step is e/(1 + λ) with no active constraint (a count of all the duals,
    ``>= 0`` for ``> 0``, shows here)."""
    s = StepSolver("qp", B2, RATE_E)
    e = np.array([0.3, -0.2, 0.1, 0.4])
    sol = s.solve(np.eye(4), e, np.ones(4), 0.25, np.array([100.0, 80.0, 60.0, 50.0]))
    assert (sol.status, sol.n_active) == ("qp", 0)
    np.testing.assert_allclose(sol.dq, e / 1.25, rtol=1e-12)


def test_qp_falls_back_to_dls_when_no_step_is_feasible() -> None:
    """No QP step: (1) a rack more than a step outside its range (lo > hi), (2) q_L 5 mm beyond f_max,
    which no step in the box can undo (DAQP reports infeasible). Both return the DLS step, status
    qp_infeasible, no active constraint. A rack exactly one step outside (lo = hi) is still a QP."""
    s = StepSolver("qp", B2, RATE_E)
    j = np.array([[1.0, 0.2, 0.0, 0.0], [0.1, 1.0, 0.0, 0.3], [0.0, 0.0, 1.5, 0.1], [0.2, 0.0, 0.0, 0.8]])
    w, lam = np.array([0.4, 0.6, 0.8, 1.0]), 0.05
    ref = dls_step(j, E_QP, w, lam)
    for q in (np.array([100.0, 80.0, 60.0, 162.0]), np.array([131.0, 80.0, 60.0, 50.0])):
        sol = s.solve(j, E_QP, w, lam, q)
        assert (sol.status, sol.n_active) == ("qp_infeasible", 0)
        np.testing.assert_array_equal(sol.dq, ref)
    sol = s.solve(np.eye(4), np.array([0.3, -0.2, 0.1, 0.4]), np.ones(4), 0.25, np.array([100.0, 80.0, 140.0, 161.5]))
    assert sol.status == "qp"
    np.testing.assert_allclose(sol.dq[3], -1.5, rtol=1e-12)  # the one step that brings rack 4 back to 160


def test_qp_reads_a_float32_command_as_float64() -> None:
    """q is converted to float64 before the rack range is subtracted: with a rack_max that float32 cannot
    hold (159.9), a float32 command gives the very step of its float64 value (catches the dtype dropped)."""
    bounds = RackBounds(10.0, 159.9, B2.f_min, B2.f_max)
    q32 = np.array([100.0, 80.0, 140.0, 159.0], dtype=np.float32)  # every entry exact in float32
    e = np.array([0.3, -0.2, 0.1, 2.0])  # rack 4 pushed onto rack_max: its step is 159.9 − 159
    got = StepSolver("qp", bounds, RATE_E).solve(np.eye(4), e, np.ones(4), 0.25, q32).dq
    want = StepSolver("qp", bounds, RATE_E).solve(np.eye(4), e, np.ones(4), 0.25, q32.astype(np.float64)).dq
    np.testing.assert_array_equal(got, want)
    assert got[3] == 159.9 - 159.0
