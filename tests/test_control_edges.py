"""Edge cases and exact values of robot/control/solver.py and robot/control/controller.py that its main tests left open:
each test here kills mutants that survived them (scripts/mutation.sh; docs/mutation.md)."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from robot.config import robot_config
from robot.control.config import ControlConfig
from robot.control.controller import ShapeController, StepDiagnostics, controller_for
from robot.control.safety import fill_poses
from robot.control.solver import _INF, StepSolver, dls_step
from robot.control.sources import JacobianResult, JacobianSource, JacobianState, PhySource
from robot.experiments.registry import control_with_actuation
from robot.kinematics import (
    Geometry,
    RackBounds,
    fk_and_jacobian,
    local_poses,
    pcc_forward,
    position_rows,
    project_command,
    segment_bend_length,
)
from robot.types import Event
from tests.fixtures.params import fixture_params, fixture_root, section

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
    with pytest.raises(ValueError, match=r"^unknown step solver 'lm' \(qp \| dls\)$"):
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
    with pytest.raises(ValueError, match=r"^the step scale a = \(1 − smoothing\)·gain must be positive, got "):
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


# ---------------------------------------------------------------- the controller

RC = robot_config(fixture_params())
GEOM = Geometry.from_config(RC)
BOUNDS = RackBounds.from_config(RC)
N = GEOM.n_segments
RATE = float(RC.rate_limit_mm)
MS = 1_000_000  # ns per ms
CC = section(ControlConfig, "control")
# a feasible, bent command (the five segments bent by different amounts) and a previous one 0.4 mm per rack away
Q0 = np.array([60.0, 50.0, 75.0, 70.0, 40.0, 44.0, 90.0, 96.0, 55.0, 52.0])
Q_PREV = Q0 - np.array([0.4, -0.3, 0.2, 0.1, -0.4, 0.3, 0.25, -0.15, 0.35, -0.2])
# target offsets per node (mm): node 3 the worst (norm 5), nodes 1 and 4 above the 3 mm clip, the mean under 5
OFFSETS = np.array([[3.2, -2.4], [0.5, 0.7], [-3.0, 4.0], [1.2, -3.1], [-0.6, -0.2]])


def cfg_with(cfg: ControlConfig = CC, *, kind: str = "dls", trust: bool = False, latency: bool = False,
             **dls: float) -> ControlConfig:
    """The fixture's control config with the solver kind, the trust region, latency and DLS knobs set."""
    return dataclasses.replace(
        cfg, solver=dataclasses.replace(cfg.solver, kind=kind, trust=dataclasses.replace(cfg.solver.trust, enabled=trust)),
        latency=dataclasses.replace(cfg.latency, enabled=latency), dls=dataclasses.replace(cfg.dls, **dls))


class Recorder(JacobianSource):
    """A source that records what the controller tells it and returns a fixed J (or J_phy when None)."""

    def __init__(self, j: np.ndarray | None = None, *, phy: bool = False, fault: bool = False,
                 beta: np.ndarray | None = None) -> None:
        self.j, self.is_phy, self.fault, self.beta = j, phy, fault, beta
        self.observed: list[tuple[np.ndarray, np.ndarray]] = []
        self.resets: list[np.ndarray] = []
        self.states: list[JacobianState] = []

    def reset(self, q0: np.ndarray) -> None:
        self.resets.append(np.array(q0))

    def observe(self, positions: np.ndarray, q_ref: np.ndarray) -> None:
        self.observed.append((np.array(positions), np.array(q_ref)))

    def jacobian(self, st: JacobianState) -> JacobianResult:
        self.states.append(st)
        return JacobianResult(st.j_phy if self.j is None else self.j, self.beta, self.fault)


def by_hand_step(cfg: ControlConfig, q: np.ndarray, q_prev: np.ndarray, p: np.ndarray, target: np.ndarray,
                 j: np.ndarray) -> dict:
    """One step of paper §III-C written out: the clipped error, the gain ramp, the smoothing, the Gaussian
    node weight, the adaptive damping and the closed-form DLS step (what ``dls`` proposes)."""
    c = cfg.dls
    e = target - p.reshape(N, 2)
    en = np.hypot(e[:, 0], e[:, 1])
    k = int(np.argmax(en))
    e_step = (e * np.minimum(1.0, c.e_clip_mm / en)[:, None]).reshape(-1)
    gain = c.gain_near + (c.gain - c.gain_near) * min(1.0, en.mean() / c.e_gain_mm)
    a, b = (1.0 - c.smoothing) * gain, c.smoothing * (q - q_prev)
    g = np.exp(-0.5 * ((np.arange(N) - k) / c.gauss_sigma_nodes) ** 2)
    w = np.repeat(c.weight_floor + (1.0 - c.weight_floor) * g, 2)
    smin = np.linalg.svd(np.sqrt(w)[:, None] * j, compute_uv=False).min()
    lam = c.lambda_min + (c.lambda_max * (1.0 - smin / c.sigma0) ** 2 if smin < c.sigma0 else 0.0)
    jtw = j.T * w
    dq = np.linalg.solve(jtw @ j + lam * np.eye(2 * N), jtw @ e_step)
    sv = np.linalg.svd(j, compute_uv=False)
    return {"e": e, "en": en, "k": k, "e_step": e_step, "a": a, "b": b, "w": w, "lam": lam, "dq": dq,
            "cond": sv.max() / sv.min(), "prop": q + a * dq + b}


def frame(q: np.ndarray) -> np.ndarray:
    """The vision poses (N+1, 3) of an ideal PCC robot at q (node 0 the base)."""
    return pcc_forward(q, GEOM)


def j_phy(q: np.ndarray) -> np.ndarray:
    return fk_and_jacobian(q, GEOM)[1][position_rows(N)]


@pytest.mark.parametrize("kind", ["dls", "qp"])
def test_one_phy_step_by_hand(kind: str) -> None:
    """One PHY step, every number by hand (by_hand_step): the error clipped per node at e_clip_mm, the
    gain ramp gain_near → gain over e_gain_mm (here 0.4 + 0.6·ē/5), a = (1 − s)·gain, b = s·(q − q_prev),
    the Gaussian weight peaked at the worst node with its floor, λ = λ_min + λ_max(1 − σ_min/σ0)² (σ_min
    < σ0 here), and the diagnostics (cond of J, λ, worst node 1-based, mean error, frame age, solver, trust
    radius = the rate with the trust region off, no events). Catches nearly any slip in ``_step``'s
    arithmetic or in ``node_weights`` / ``weights_and_damping``; the QP (nothing active) gives the same."""
    cfg = cfg_with(kind=kind, gain_near=0.4)
    p = frame(Q0)
    target = p[1:, :2] + OFFSETS
    h = by_hand_step(cfg, Q0, Q_PREV, p[1:, :2].reshape(-1), target, j_phy(Q0))
    assert h["k"] == 2 and 1 < h["en"].mean() < 5 and h["lam"] > cfg.dls.lambda_min  # the regimes this test means
    ctrl = ShapeController(RC, cfg)
    ctrl.reset(Q0, Q_PREV)
    out = ctrl.step(p, 10 * MS, 14 * MS, target)
    np.testing.assert_allclose(out.q_cmd, h["prop"], rtol=0, atol=1e-9)
    d = out.diag
    assert (d.mode, d.worst_node, d.solver, d.safety_net, d.n_at_limit, d.events) == ("normal", 3, kind, False, 0, [])
    assert d.frame_age_ms == 4.0 and d.trust_mm == RATE and np.isnan(d.rho) and d.beta is None
    assert d.net_change_mm < 1e-9
    np.testing.assert_allclose([d.lam, d.cond, d.e_vision_mm], [h["lam"], h["cond"], h["en"].mean()], rtol=1e-9)
    np.testing.assert_array_equal(d.jacobian, j_phy(Q0))
    np.testing.assert_array_equal(ctrl.q, out.q_cmd)  # the state moves on: q ← q_cmd, q_prev ← q
    np.testing.assert_array_equal(ctrl.q_prev, Q0)
    out.q_cmd[0] += 1.0  # the output is a copy: the controller's state is not the caller's array
    assert ctrl.q[0] != out.q_cmd[0]


def test_gain_is_full_beyond_e_gain_and_damping_minimal_when_well_conditioned() -> None:
    """Far from the target (ē > e_gain_mm) the gain is ``gain`` itself, not more (the ramp is capped at 1);
    with a well-conditioned J (σ_min(W½J) ≥ σ0) λ = λ_min exactly. A fixed J from a source (not J_phy) is
    the one used."""
    jf = np.diag(np.linspace(1.0, 2.0, 2 * N)) + 0.1 * np.eye(2 * N, k=1)
    cfg = cfg_with(gain_near=0.4, gain=0.9, e_gain_mm=2.0)
    p = frame(Q0)
    target = p[1:, :2] + OFFSETS
    h = by_hand_step(cfg, Q0, Q_PREV, p[1:, :2].reshape(-1), target, jf)
    assert h["en"].mean() > 2.0 and h["lam"] == cfg.dls.lambda_min
    assert h["a"] == 0.5 * 0.9
    ctrl = ShapeController(RC, cfg, source=Recorder(jf))
    ctrl.reset(Q0, Q_PREV)
    out = ctrl.step(p, 0, 0, target)
    np.testing.assert_allclose(out.q_cmd, h["prop"], rtol=0, atol=1e-9)
    assert out.diag.lam == cfg.dls.lambda_min
    np.testing.assert_array_equal(out.diag.jacobian, jf)


def test_node_weights_and_damping_exact() -> None:
    """The Gaussian node weight (floor 0.25, σ = 1 node) at two peaks, times ``node_gain``; the damping at
    σ_min above and below σ0 = 0.1 (J = diag, so σ_min is read off); ``dls`` is their DLS step."""
    ctrl = ShapeController(RC, CC)
    g = np.exp(-0.5 * (np.arange(N) - 1.0) ** 2)
    np.testing.assert_allclose(ctrl.node_weights(1), 0.25 + 0.75 * g, rtol=1e-14)
    np.testing.assert_allclose(ctrl.node_weights(4), 0.25 + 0.75 * np.exp(-0.5 * (np.arange(N) - 4.0) ** 2), rtol=1e-14)
    ctrl.node_gain = np.array([1.0, 2.0, 1.0, 0.5, 3.0])
    np.testing.assert_allclose(ctrl.node_weights(1), (0.25 + 0.75 * g) * ctrl.node_gain, rtol=1e-14)
    ctrl.node_gain = np.ones(N)
    # J = diag(σ): σ_min(W½J) = min √w_i σ_i; node 1's rows the worst-weighted at peak 4: w = 0.25 + 0.75e⁻⁸
    sig = np.array([0.09, 0.5, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    d = StepDiagnostics()
    w, lam = ctrl.weights_and_damping(np.diag(sig), 4, d)
    smin = np.sqrt(0.25 + 0.75 * np.exp(-8.0)) * 0.09
    np.testing.assert_allclose(w, np.repeat(ctrl.node_weights(4), 2), rtol=1e-14)
    np.testing.assert_allclose(lam, 0.01 + 0.5 * (1.0 - smin / 0.1) ** 2, rtol=1e-12)
    assert d.lam == lam
    w, lam = ctrl.weights_and_damping(np.diag(sig * 10.0), 4)  # σ_min > σ0: λ_min
    assert lam == 0.01
    e = np.linspace(-1.0, 1.0, 2 * N)
    w, lam = ctrl.weights_and_damping(np.diag(sig), 4)
    want = np.linalg.solve(np.diag(w * sig * sig + lam), w * sig * e)
    d2 = StepDiagnostics()
    np.testing.assert_allclose(ctrl.dls(np.diag(sig), e, 4, d2), want, rtol=1e-12)
    assert d2.lam == lam  # dls reports its damping too
    wide = ShapeController(RC, dataclasses.replace(CC, dls=dataclasses.replace(CC.dls, gauss_sigma_nodes=1.5,
                                                                                weight_floor=0.1)))
    np.testing.assert_allclose(wide.node_weights(3), 0.1 + 0.9 * np.exp(-0.5 * ((np.arange(N) - 3.0) / 1.5) ** 2),
                               rtol=1e-14)


def test_a_hold_step_reports_the_defaults() -> None:
    """No frame yet: hold, q_cmd = q, and every diagnostic the step did not reach at its default
    (NaN cond / λ / error / age / trust / ρ, worst node −1, no solver, no net, no J) — what the runner
    records on a hold step; n_at_limit counts the held command (rack 2 at 10 mm: at rack_min)."""
    ctrl = ShapeController(RC, CC, name="H")
    q0 = Q0.copy()
    q0[1] = 10.0
    ctrl.reset(q0)
    out = ctrl.step(None, None, 7 * MS, frame(Q0)[1:, :2])
    d = out.diag
    np.testing.assert_array_equal(out.q_cmd, q0)
    assert (d.mode, d.worst_node, d.solver, d.safety_net, d.net_change_mm, d.n_at_limit) == ("hold", -1, "", False, 0.0, 1)
    assert all(np.isnan([d.cond, d.lam, d.e_vision_mm, d.frame_age_ms, d.trust_mm, d.rho]))
    assert d.beta is None and d.jacobian is None
    assert d.events == [Event(7 * MS, "hold", {"reason": "no_fresh_frame", "detail": "", "controller": "H"})]
    assert StepDiagnostics().compute_ms == 0.0 and StepDiagnostics().events == []


def test_compute_ms_is_the_step_time_in_ms(monkeypatch: pytest.MonkeyPatch) -> None:
    """compute_ms = (end − start of the step) in ms, read from perf_counter (stubbed: no wall clock)."""
    ticks = iter([100.0])
    monkeypatch.setattr(time, "perf_counter", lambda: next(ticks, 100.25))
    ctrl = ShapeController(RC, CC)
    ctrl.reset(Q0)
    assert ctrl.step(None, None, 0, frame(Q0)[1:, :2]).diag.compute_ms == 250.0


def test_step_errors_hold_with_the_reason() -> None:
    """An exception inside the step never escapes: a command more than a step outside the rack range
    (the safety net cannot reach the range: InfeasibleCommandError) holds with reason ``infeasible``; a
    target of the wrong size (a ValueError) with reason ``error`` and the exception named."""
    ctrl = ShapeController(RC, cfg_with(kind="qp"), name="E")
    q_out = Q0.copy()
    q_out[3] = 170.0  # rack 4 10 mm above rack_max
    ctrl.reset(q_out)
    out = ctrl.step(frame(Q0), 0, 0, frame(Q0)[1:, :2])
    np.testing.assert_array_equal(out.q_cmd, q_out)
    (ev,) = out.diag.events
    assert (out.diag.mode, ev.t_ns, ev.kind, ev.details["reason"], ev.details["controller"]) == ("hold", 0, "hold", "infeasible", "E")
    assert ev.details["detail"].startswith("segment 2: previous q_R = 170.000 mm")
    ctrl.reset(Q0)
    out = ctrl.step(frame(Q0), 0, 3 * MS, np.zeros(2 * N + 1))
    (ev,) = out.diag.events
    assert (out.diag.mode, ev.t_ns, ev.details["reason"]) == ("hold", 3 * MS, "error")
    assert ev.details["detail"].startswith("ValueError: cannot reshape")
    np.testing.assert_array_equal(out.q_cmd, Q0)


def test_bad_target_and_too_few_seen_nodes_hold() -> None:
    """A non-finite target holds (``bad_target``); fewer than min_seen_nodes seen holds (``vision_missing``),
    exactly min_seen_nodes seen does not."""
    cfg = dataclasses.replace(CC, safety=dataclasses.replace(CC.safety, min_seen_nodes=3))
    ctrl = ShapeController(RC, cfg, name="M")
    ctrl.reset(Q0)
    target = frame(Q0)[1:, :2] + 1.0
    bad = target.copy()
    bad[2, 1] = np.nan
    out = ctrl.step(frame(Q0), 0, 0, bad)
    assert out.diag.mode == "hold" and out.diag.events[-1].details["reason"] == "bad_target"
    p = frame(Q0)
    p[[1, 2], :] = np.nan  # 3 of 5 seen: enough
    assert ctrl.step(p, MS, MS, target).diag.mode == "normal"
    p[3, :] = np.nan  # 2 of 5 seen
    out = ctrl.step(p, 2 * MS, 2 * MS, target)
    assert out.diag.mode == "hold" and out.diag.events[-1] == Event(2 * MS, "hold", {"reason": "vision_missing",
                                                                                  "detail": "", "controller": "M"})


def hand_poses(dx: float = 0.0) -> np.ndarray:
    """Hand-made node poses (N+1, 3) on an integer grid (so that a shift of 120 mm is exact), node 3
    shifted by dx in x."""
    p = np.array([[0.0, 0.0, 0.0], [0.0, 100.0, 0.0], [8.0, 200.0, 0.1], [24.0, 296.0, 0.2], [48.0, 390.0, 0.3],
                  [80.0, 480.0, 0.4]])
    p[3, 0] += dx
    return p


def test_vision_jump_threshold_and_candidate() -> None:
    """A node moving exactly max_pose_jump_mm (120) is accepted, more is rejected (event vision_jump, the
    last good frame kept); a second frame agreeing with the rejected one is believed, one that jumps from
    it too is rejected again. Jumps are judged on the nodes seen in both frames only."""
    src = Recorder(phy=True)
    ctrl = ShapeController(RC, CC, name="J", source=src)
    ctrl.reset(Q0)
    tgt = hand_poses()[1:, :2]
    ctrl.step(hand_poses(), 0, 0, tgt)
    out = ctrl.step(hand_poses(120.0), 20 * MS, 20 * MS, tgt)  # exactly the limit: accepted
    assert [e.kind for e in out.diag.events] == [] and len(src.observed) == 2
    out = ctrl.step(hand_poses(240.5), 40 * MS, 40 * MS, tgt)  # 120.5 from the last accepted: rejected
    assert out.diag.events[0] == Event(40 * MS, "vision_jump", {"controller": "J"}) and len(src.observed) == 2
    assert out.diag.frame_age_ms == 20.0  # the last accepted frame (t = 20 ms) is still the one used
    out = ctrl.step(hand_poses(0.0), 60 * MS, 60 * MS, tgt)  # 120 from the last good one, 240.5 from the candidate
    assert out.diag.events == []  # accepted: it does not jump from the last accepted frame
    out = ctrl.step(hand_poses(200.0), 80 * MS, 80 * MS, tgt)
    assert out.diag.events[0].kind == "vision_jump"
    out = ctrl.step(hand_poses(330.0), 100 * MS, 100 * MS, tgt)  # 130 from the candidate (200): rejected again
    assert out.diag.events[0].kind == "vision_jump" and out.diag.frame_age_ms == 40.0
    out = ctrl.step(hand_poses(330.0), 120 * MS, 120 * MS, tgt)  # agrees with the candidate (330): believed
    assert "vision_jump" not in [e.kind for e in out.diag.events] and out.diag.frame_age_ms == 0.0
    p = hand_poses(1000.0)
    p[3, :2] = np.nan  # the jumping node unseen in the new frame: no common node moved
    out = ctrl.step(p, 140 * MS, 140 * MS, tgt)
    assert "vision_jump" not in [e.kind for e in out.diag.events]
    blind = np.full((N + 1, 3), np.nan)
    out = ctrl.step(blind, 160 * MS, 160 * MS, tgt)  # nothing seen in common at all: not a jump (accepted, then a hold)
    assert [(e.kind, e.details["reason"]) for e in out.diag.events] == [("hold", "vision_missing")]
    assert ctrl.step(hand_poses(), 180 * MS, 180 * MS, tgt).diag.events == []


def test_frame_order_freshness_and_what_the_source_observes() -> None:
    """A frame older than the last accepted is ignored; one with the same capture time replaces the poses
    but is not fresh (the source does not observe it again); a newer one is observed with its positions
    (nodes 1..N, x, y) and the command it reflects (latency model). reset tells the source q0."""
    src = Recorder(phy=True)
    ctrl = ShapeController(RC, cfg_with(CC, latency=False), source=src, control_hz=50.0)  # P = P_vision
    ctrl.reset(Q0, Q_PREV)
    np.testing.assert_array_equal(src.resets[-1], Q0)
    tgt = frame(Q0)[1:, :2]
    p0 = frame(Q0)
    out = ctrl.step(p0, 100 * MS, 110 * MS, tgt)
    assert out.diag.frame_age_ms == 10.0 and len(src.observed) == 1
    np.testing.assert_array_equal(src.observed[0][0], p0[1:, :2].reshape(-1))
    np.testing.assert_array_equal(src.observed[0][1], Q0)  # before any command: the start command
    out = ctrl.step(frame(Q0 + 0.1), 90 * MS, 130 * MS, tgt)  # older: ignored, age from t = 100 ms
    assert out.diag.frame_age_ms == 30.0 and len(src.observed) == 1
    out = ctrl.step(frame(Q0 + 0.2), 100 * MS, 140 * MS, tgt)  # same capture time: used, not observed
    assert out.diag.frame_age_ms == 40.0 and len(src.observed) == 1
    np.testing.assert_allclose(out.diag.e_vision_mm, np.linalg.norm(frame(Q0 + 0.2)[1:, :2] - tgt, axis=1).mean(),
                               rtol=1e-12)
    out = ctrl.step(frame(Q0 + 0.3), None, 150 * MS, tgt)  # poses without a capture time: ignored
    assert out.diag.frame_age_ms == 50.0 and len(src.observed) == 1
    out = ctrl.step(None, 160 * MS, 160 * MS, tgt)  # a capture time without poses: ignored
    assert out.diag.frame_age_ms == 60.0 and len(src.observed) == 1
    out = ctrl.step(frame(Q0), 165 * MS, 170 * MS, tgt)  # newer: observed; it shows the command of t ≤ 165 − 30 − 20
    assert len(src.observed) == 2
    (t1, q1), (t2, q2) = list(ctrl._history)[:2]
    assert (t1, t2) == (110 * MS, 130 * MS) and not np.array_equal(q1, q2)
    np.testing.assert_array_equal(src.observed[1][1], q1)  # the one sent at 110 ms
    ctrl.step(frame(Q0).astype(np.float32), 180 * MS, 180 * MS, tgt)  # a float32 camera: the source learns float64
    assert src.observed[2][0].dtype == np.float64
    np.testing.assert_array_equal(src.observed[2][0], frame(Q0).astype(np.float32)[1:, :2].reshape(-1))


def test_stale_camera_threshold_and_events() -> None:
    """A frame exactly stale_ms (300) old is still used; older holds, with camera_stale once (its age),
    and camera_resumed (its age) when a fresh frame comes."""
    ctrl = ShapeController(RC, CC, name="S")
    ctrl.reset(Q0)
    tgt = frame(Q0)[1:, :2]
    ctrl.step(frame(Q0), 0, 0, tgt)
    out = ctrl.step(None, None, 300 * MS, tgt)
    assert out.diag.mode == "normal" and out.diag.frame_age_ms == 300.0
    out = ctrl.step(None, None, 301 * MS, tgt)
    assert out.diag.events == [Event(301 * MS, "camera_stale", {"age_ms": 301.0, "controller": "S"}),
                               Event(301 * MS, "hold", {"reason": "no_fresh_frame", "detail": "", "controller": "S"})]
    out = ctrl.step(frame(ctrl.q), 320 * MS, 325 * MS, tgt)
    assert out.diag.events == [Event(325 * MS, "camera_resumed", {"age_ms": 5.0, "controller": "S"})]
    assert out.diag.mode == "normal"
    assert ctrl.step(frame(ctrl.q), 340 * MS, 345 * MS, tgt).diag.events == []  # resumed once
    out = ctrl.step(None, None, 700 * MS, tgt)  # stale again: logged again (once per outage)
    assert [e.kind for e in out.diag.events] == ["camera_stale", "hold"]
    assert [e.kind for e in ctrl.step(None, None, 720 * MS, tgt).diag.events] == ["hold"]


def test_missing_node_events_and_bridge_fill() -> None:
    """More than max_missing_nodes (1) unseen: event vision_missing (with the count) once, and
    vision_recovered (count 0) when back; exactly one unseen is quiet. The unseen node is filled by
    the bridge between its seen neighbours with the arc lengths of the command the frame reflects
    (``fill: bridge``), or by the PCC chain at the current command (``fill: pcc``)."""
    ctrl = ShapeController(RC, CC, name="V")
    ctrl.reset(Q0)
    tgt = frame(Q0)[1:, :2] + 0.5
    p = frame(Q0)
    p[2] = np.nan
    assert ctrl.step(p, 0, 0, tgt).diag.events == []
    p[4] = np.nan
    assert ctrl.step(p, MS, MS, tgt).diag.events == [Event(MS, "vision_missing", {"missing": 2, "controller": "V"})]
    assert ctrl.step(p, 2 * MS, 2 * MS, tgt).diag.events == []
    out = ctrl.step(frame(Q0), 3 * MS, 3 * MS, tgt)
    assert out.diag.events == [Event(3 * MS, "vision_recovered", {"missing": 0, "controller": "V"})]

    shown = Q0 + np.tile([3.0, -3.0], N)  # the robot bends more than the command says
    p = frame(shown)
    p[2] = np.nan
    for fill in ("bridge", "pcc"):
        cfg = dataclasses.replace(CC, safety=dataclasses.replace(CC.safety, fill=fill))
        ctrl = ShapeController(RC, cfg)
        ctrl.reset(Q0)
        lengths = segment_bend_length(Q0, GEOM)[1] if fill == "bridge" else None
        filled, missing = fill_poses(p, local_poses(Q0, GEOM), lengths)
        assert missing == 1
        out = ctrl.step(p, 0, 0, tgt)
        np.testing.assert_allclose(out.diag.e_vision_mm, np.linalg.norm(filled[1:, :2] - tgt, axis=1).mean(), rtol=1e-12)
    assert np.abs(fill_poses(p, local_poses(Q0, GEOM), segment_bend_length(Q0, GEOM)[1])[0][2, :2]
                  - fill_poses(p, local_poses(Q0, GEOM))[0][2, :2]).max() > 0.1  # the two fills differ here


def lat_cfg(mode: str, max_ms: float = 250.0) -> ControlConfig:
    return dataclasses.replace(cfg_with(CC, latency=True), latency=dataclasses.replace(
        CC.latency, mode=mode, extra_ms=30.0, max_ms=max_ms))


@pytest.mark.parametrize(("max_ms", "factor"), [(250.0, 3.5), (50.0, 2.5)])
def test_taylor_latency_compensation_exact(max_ms: float, factor: float) -> None:
    """``taylor``: P = P_vision + J (q − q_prev)·f·Δt with Δt = frame age (40 ms) + extra (30 ms), capped
    at max_ms: f·Δt = 50 Hz × 70 ms = 3.5, or 2.5 under a 50 ms cap."""
    ctrl = ShapeController(RC, lat_cfg("taylor", max_ms), control_hz=50.0)
    ctrl.reset(Q0, Q_PREV)
    p = frame(Q0)
    target = p[1:, :2] + OFFSETS
    out = ctrl.step(p, 100 * MS, 140 * MS, target)
    p_comp = p[1:, :2].reshape(-1) + j_phy(Q0) @ ((Q0 - Q_PREV) * factor)
    want = np.linalg.norm(target - p_comp.reshape(N, 2), axis=1).mean()
    np.testing.assert_allclose(out.diag.e_vision_mm, want, rtol=1e-12)


def test_taylor_latency_of_a_frame_from_the_future_is_the_extra_only() -> None:
    """A capture time after the step time (clock skew): the frame age counts as 0, not negative."""
    ctrl = ShapeController(RC, lat_cfg("taylor"), control_hz=25.0)
    ctrl.reset(Q0, Q_PREV)
    p = frame(Q0)
    target = p[1:, :2] + OFFSETS
    out = ctrl.step(p, 110 * MS, 100 * MS, target)
    p_comp = p[1:, :2].reshape(-1) + j_phy(Q0) @ ((Q0 - Q_PREV) * 25.0 * 0.030)
    np.testing.assert_allclose(out.diag.e_vision_mm, np.linalg.norm(target - p_comp.reshape(N, 2), axis=1).mean(),
                               rtol=1e-12)


def test_a_frame_captured_at_time_zero_ages_like_any_other() -> None:
    """The twin's clock starts each episode at 0, so its first frame is captured at t = 0 ns: 40 ms later the
    frame is 40 ms old (+ 30 extra). The bug: ``self._last_t_ns or t_ns`` read the 0 as "no frame" and gave
    age 0 + extra, so the first steps of every episode under-compensated the latency."""
    ctrl = ShapeController(RC, lat_cfg("taylor"), control_hz=50.0)
    ctrl.reset(Q0, Q_PREV)
    p = frame(Q0)
    ctrl.step(p, 0, 0, p[1:, :2] + OFFSETS)
    np.testing.assert_allclose(ctrl.motion_since_frame(40 * MS), (ctrl.q - ctrl.q_prev) * 50.0 * 0.070, rtol=1e-12)
    fresh = ShapeController(RC, lat_cfg("taylor"), control_hz=50.0)
    fresh.reset(Q0, Q_PREV)  # no frame yet: the age is the extra latency alone
    np.testing.assert_allclose(fresh.motion_since_frame(40 * MS), (Q0 - Q_PREV) * 50.0 * 0.030, rtol=1e-12)


def moving_history(ctrl: ShapeController, steps: int) -> list[np.ndarray]:
    """Steps at t = 0, 20, 40, … ms with a far target (every command moves); returns the commands sent."""
    ctrl.reset(Q0, Q_PREV)
    target = frame(Q0 + np.tile([20.0, -20.0], N))[1:, :2]
    sent = []
    for k in range(steps):
        sent.append(ctrl.step(frame(ctrl.q), k * 20 * MS, k * 20 * MS, target).q_cmd)
    assert all(np.abs(x - y).max() > 0.01 for x, y in zip(sent, sent[1:], strict=False))
    return sent


def test_command_history_boundaries() -> None:
    """command_reflected(t) = the newest command sent at or before t − extra − 1/f (+1 ns of rounding
    slack), the start command before any; motion_since_frame (history mode) = q − that command at the
    frame's age + extra, capped at max_ms; a second reset starts a new history at its own q0."""
    ctrl = ShapeController(RC, lat_cfg("history", max_ms=60.0), control_hz=50.0)
    c = moving_history(ctrl, 5)  # sent at 0, 20, 40, 60, 80 ms
    np.testing.assert_array_equal(ctrl.command_reflected(90 * MS), c[2])  # t_ref = 40 ms: the one sent at 40
    np.testing.assert_array_equal(ctrl.command_reflected(90 * MS - 1), c[2])  # 1 ns early: still (slack)
    np.testing.assert_array_equal(ctrl.command_reflected(90 * MS - 2), c[1])
    np.testing.assert_array_equal(ctrl.command_reflected(50 * MS), c[0])
    np.testing.assert_array_equal(ctrl.command_reflected(50 * MS - 2), Q0)  # before every command: the start
    # the last frame was captured at 80 ms; at 100 ms its age is 20 + 30 = 50 ms: t_ref = 100 − 50 − 20 = 30 ms
    np.testing.assert_array_equal(ctrl.motion_since_frame(100 * MS), c[4] - c[1])
    # at 130 ms the age 50 + 30 = 80 ms is capped at 60: t_ref = 130 − 60 − 20 = 50 ms
    np.testing.assert_array_equal(ctrl.motion_since_frame(130 * MS), c[4] - c[2])
    # at 120 ms − 1 ns (capped): t_ref = 40 ms − 1 ns, the command of 40 ms by the 1 ns slack; 2 ns: the one before
    np.testing.assert_array_equal(ctrl.motion_since_frame(120 * MS - 1), c[4] - c[2])
    np.testing.assert_array_equal(ctrl.motion_since_frame(120 * MS - 2), c[4] - c[1])
    q1 = Q0 + 0.5
    ctrl.reset(q1)
    np.testing.assert_array_equal(ctrl.command_reflected(10**12), q1)  # history cleared, the new start
    np.testing.assert_array_equal(ctrl.q_prev, q1)  # no q_prev given: Δq_hist = 0


def test_command_history_keeps_the_last_64_commands() -> None:
    """The history holds 64 commands (1.28 s at 50 Hz, beyond any latency cap): after 70 steps a time
    before the 7th command reads the start command; the 7th is still there."""
    ctrl = ShapeController(RC, lat_cfg("history"), control_hz=50.0)
    c = moving_history(ctrl, 70)
    np.testing.assert_array_equal(ctrl.command_reflected(6 * 20 * MS + 50 * MS), c[6])
    np.testing.assert_array_equal(ctrl.command_reflected(5 * 20 * MS + 50 * MS), Q0)


def test_history_latency_in_the_step() -> None:
    """In the step, history mode compensates by J (q − command reflected at capture − extra): the mean
    error equals the hand value with the frame 20 ms old (t_ref = 100 − 50 − 20 = 30 ms: the command of 20 ms)."""
    ctrl = ShapeController(RC, lat_cfg("history"), control_hz=50.0)
    c = moving_history(ctrl, 5)
    p = frame(Q0)
    target = p[1:, :2] + OFFSETS
    out = ctrl.step(p, 80 * MS, 100 * MS, target)
    p_comp = p[1:, :2].reshape(-1) + j_phy(c[4]) @ (c[4] - c[1])
    np.testing.assert_allclose(out.diag.e_vision_mm, np.linalg.norm(target - p_comp.reshape(N, 2), axis=1).mean(),
                               rtol=1e-12)


def test_reset_validates_and_clears_the_episode() -> None:
    """reset refuses a wrong-sized or non-finite q0 (naming the count); it forgets the last frame (the next
    step without one holds), the missing-node state (no vision_recovered on a clean first frame) and the
    source's state (reset(q0) on the source)."""
    src = Recorder(phy=True)
    ctrl = ShapeController(RC, CC, source=src, name="R")
    for bad in (np.zeros(2 * N - 1), np.r_[np.zeros(2 * N - 1), np.inf]):
        with pytest.raises(ValueError, match=r"^q0 must be 10 finite values$"):
            ctrl.reset(bad)
    ctrl.reset(list(Q0), list(Q_PREV))  # lists are taken
    np.testing.assert_array_equal(ctrl.q_prev, Q_PREV)
    p = frame(Q0)
    p[[2, 4]] = np.nan
    tgt = frame(Q0)[1:, :2]
    assert [e.kind for e in ctrl.step(p, 0, 0, tgt).diag.events] == ["vision_missing"]
    ctrl.reset(Q0)
    assert len(src.resets) == 2
    assert ctrl.step(None, None, MS, tgt).diag.events[0].details["reason"] == "no_fresh_frame"
    assert ctrl.step(frame(Q0), 2 * MS, 2 * MS, tgt).diag.events == []  # not "vision_recovered": a new episode


def test_net_fault_and_singular_jacobian_fall_back_to_jphy() -> None:
    """A non-PHY source: its J is used as is (and it is given q, q_prev, the filled poses, J_phy, the
    geometry); a fault → J_phy with mode fallback_phy and event net_invalid (β still reported); a singular
    J (cond = ∞ > cond_max) → event jacobian_singular with its cond, then J_phy (cond of J_phy reported)."""
    p = frame(Q0)
    target = p[1:, :2] + OFFSETS
    cfg = cfg_with(gain_near=0.4)
    jf = j_phy(Q0) + 0.05 * np.eye(2 * N)
    beta = np.full((N, 3), 0.3)
    for src, j_used, mode, kinds in (
        (Recorder(jf, beta=beta), jf, "normal", []),
        (Recorder(jf, fault=True, beta=beta), j_phy(Q0), "fallback_phy", ["net_invalid"]),
        (Recorder(np.zeros((2 * N, 2 * N))), j_phy(Q0), "fallback_phy", ["jacobian_singular"]),
        (Recorder(np.full((2 * N, 2 * N), np.nan)), j_phy(Q0), "fallback_phy", ["jacobian_singular"]),
    ):
        ctrl = ShapeController(RC, cfg, name="F", source=src)
        ctrl.reset(Q0, Q_PREV)
        out = ctrl.step(p, 5 * MS, 5 * MS, target)
        d = out.diag
        assert (d.mode, [e.kind for e in d.events]) == (mode, kinds)
        np.testing.assert_array_equal(d.jacobian, j_used)
        h = by_hand_step(cfg, Q0, Q_PREV, p[1:, :2].reshape(-1), target, j_used)
        np.testing.assert_allclose(out.q_cmd, h["prop"], rtol=0, atol=1e-9)
        np.testing.assert_allclose(d.cond, h["cond"], rtol=1e-9)
        st = src.states[0]
        np.testing.assert_array_equal(st.q, Q0)
        np.testing.assert_array_equal(st.q_prev, Q_PREV)
        np.testing.assert_array_equal(st.poses, p)
        np.testing.assert_array_equal(st.j_phy, j_phy(Q0))
        assert st.geom is ctrl.geom
        if kinds == ["net_invalid"]:
            assert d.events[0] == Event(5 * MS, "net_invalid", {"controller": "F"}) and d.beta is beta
        if kinds == ["jacobian_singular"]:
            assert d.events[0] == Event(5 * MS, "jacobian_singular", {"cond": float("inf"), "controller": "F"})


def test_a_non_finite_step_holds() -> None:
    """A finite, well-conditioned but huge J (1e200·(I + ½·1): JᵀWJ overflows to ∞ − ∞) gives a non-finite
    step: hold (dq_nonfinite), q kept."""
    ctrl = ShapeController(RC, cfg_with(), name="X", source=Recorder(1e200 * (np.eye(2 * N) + 0.5)))
    ctrl.reset(Q0)
    with np.errstate(all="ignore"):
        out = ctrl.step(frame(Q0), 0, 0, frame(Q0)[1:, :2] + 1.0)
    np.testing.assert_array_equal(out.q_cmd, Q0)
    assert out.diag.events == [Event(0, "hold", {"reason": "dq_nonfinite", "detail": "", "controller": "X"})]
    assert out.diag.solver == "dls"


class FakeTrust:
    """Stands in for the trust region: records what it is shown, returns a fixed ρ and radius."""

    def __init__(self, radius: float, retreat: np.ndarray | None = None) -> None:
        self.radius, self.retreat, self.seen = radius, retreat, []

    def reset(self) -> None:
        self.seen.append("reset")

    def observe(self, p: np.ndarray, q_ref: np.ndarray, j: np.ndarray, target: np.ndarray) -> float:
        self.seen.append((np.array(p), np.array(q_ref), np.array(j), np.array(target)))
        return 0.42

    def step_limit(self) -> float:
        return self.radius


@pytest.mark.parametrize("kind", ["dls", "qp"])
def test_trust_radius_bounds_the_step_and_sees_each_fresh_frame(kind: str) -> None:
    """The trust region is shown each fresh frame once (its node positions, the command it reflects, the
    step's J, the target) and its ρ is reported; its radius (0.2 mm) is the limit the solver gets."""
    cfg = cfg_with(kind=kind, gain_near=0.4)
    ctrl = ShapeController(RC, cfg)
    ctrl.trust = FakeTrust(0.2)
    ctrl.reset(Q0, Q_PREV)
    p = frame(Q0)
    target = p[1:, :2] + OFFSETS
    out = ctrl.step(p, 0, 0, target)
    assert out.diag.rho == 0.42 and out.diag.trust_mm == 0.2 and out.diag.solver == kind
    assert ctrl.trust.seen[0] == "reset"
    pos, q_ref, j, tgt = ctrl.trust.seen[1]
    np.testing.assert_array_equal(pos, p[1:, :2].reshape(-1))
    np.testing.assert_array_equal(q_ref, Q0)
    np.testing.assert_array_equal(j, j_phy(Q0))
    np.testing.assert_array_equal(tgt, target)
    h = by_hand_step(cfg, Q0, Q_PREV, p[1:, :2].reshape(-1), target, j_phy(Q0))
    want = StepSolver(kind, BOUNDS, RATE).solve(j_phy(Q0), h["e_step"], h["w"], h["lam"], Q0, h["a"], h["b"], 0.2)
    np.testing.assert_allclose(out.q_cmd, project_command(Q0 + h["a"] * want.dq + h["b"], Q0, BOUNDS, RATE),
                               rtol=0, atol=1e-9)
    if kind == "qp":  # the QP bounds the whole proposed step a·Δq + b; the DLS scales a·Δq to the radius
        assert np.abs(out.q_cmd - Q0).max() <= 0.2 + 1e-9
    else:
        np.testing.assert_allclose(np.abs(out.q_cmd - Q0 - h["b"]).max(), 0.2, rtol=1e-12)
    out = ctrl.step(p, 0, 20 * MS, target)  # the same frame again: not fresh, not shown, ρ not evaluated
    assert len(ctrl.trust.seen) == 2 and np.isnan(out.diag.rho)
    out = ctrl.step(None, None, 40 * MS, target)  # no frame at all: not shown either
    assert len(ctrl.trust.seen) == 2 and np.isnan(out.diag.rho)


def test_trust_hold_returns_to_the_retreat_rate_limited() -> None:
    """Radius 0 (the trust region holds): no solve (solver ``trust_hold``); the command goes back toward
    ``retreat`` at most a rate step per rack, or stays where it is when there is none."""
    ctrl = ShapeController(RC, cfg_with(kind="qp"))
    ctrl.reset(Q0, Q_PREV)
    ctrl.trust = FakeTrust(0.0)
    p = frame(Q0)
    target = p[1:, :2] + OFFSETS
    out = ctrl.step(p, 0, 0, target)
    assert (out.diag.solver, out.diag.trust_mm, out.diag.mode) == ("trust_hold", 0.0, "normal")
    np.testing.assert_array_equal(out.q_cmd, Q0)
    back = Q0 + np.array([0.5, 0.4, 3.0, 2.5, -0.5, -0.4, 0.3, 0.2, -4.0, -3.0])
    ctrl.trust.retreat = back
    out = ctrl.step(frame(ctrl.q), 20 * MS, 20 * MS, target)
    np.testing.assert_allclose(out.q_cmd, project_command(back, Q0, BOUNDS, RATE), rtol=0, atol=1e-12)
    np.testing.assert_allclose(out.q_cmd[[0, 1, 4, 5]], back[[0, 1, 4, 5]], rtol=0, atol=1e-12)  # within a step
    assert np.abs(out.q_cmd - Q0).max() <= RATE + 1e-12 and out.q_cmd[2] == Q0[2] + RATE


def test_construction_of_model_and_source() -> None:
    """A JacobianSource passed as the model is taken as the source; a model and a source together are an
    error; nothing is PHY (paper fusion, no network); the rate limit and control rate are read."""
    src = Recorder()
    ctrl = ShapeController(RC, CC, src, name="S", control_hz=25.0)
    assert ctrl.source is src and ctrl.model is None and ctrl.jnet is None and ctrl.name == "S"
    assert ctrl.control_hz == 25.0 and ctrl.rate == RATE and ctrl.n == N
    with pytest.raises(ValueError, match=r"^give a model or a Jacobian source, not both$"):
        ShapeController(RC, CC, object(), source=src)
    phy = ShapeController(RC, CC)
    assert isinstance(phy.source, PhySource) and phy.fusion == "paper" and phy.model is None
    assert phy.name == "PHY" and phy.control_hz == 50.0  # the defaults
    np.testing.assert_array_equal(phy.q, np.zeros(2 * N))  # before any reset: the zero command
    np.testing.assert_array_equal(phy.q_prev, np.zeros(2 * N))
    assert phy.solver.kind == "qp" and phy.solver.rate == RATE and phy.trust.rate == RATE
    np.testing.assert_array_equal(phy.node_gain, np.ones(N))
    model = FakeModel("additive")
    net = ShapeController(RC, CC, model)
    assert net.model is model and net.jnet is not None and net.fusion == "output" and net.source.jkind == "one_step"


class FakeModel:
    """Enough of a model for a NetSource to be built (its gate decides the fusion)."""

    def __init__(self, gate: str) -> None:
        self.spec = type("Spec", (), {"gate": gate})()


class FakeBench:
    plant = type("Plant", (), {"static_poses": staticmethod(lambda *a: None)})()
    oracle_jacobian = staticmethod(lambda q, step_mm: None)  # the twin bench supplies the oracle Jacobian


def test_controller_for_passes_every_spec_field() -> None:
    """controller_for: the source of the spec (phy, a network with kind/fusion overrides, the oracle with
    the bench's oracle Jacobian), the name and the control rate."""
    c = controller_for("phy", "P", RC, CC, 25.0)
    assert isinstance(c.source, PhySource) and c.name == "P" and c.control_hz == 25.0
    model = FakeModel("additive")
    c = controller_for("net", "N", RC, CC, model=model, kind="steady", fusion="paper")
    assert (c.source.jkind, c.fusion, c.model, c.name, c.control_hz) == ("steady", "paper", model, "N", 50.0)
    c = controller_for("net", "N2", RC, CC, model=model)
    assert (c.source.jkind, c.fusion) == ("one_step", "output")
    c = controller_for("model_less", "M", RC, control_with_actuation(fixture_root()))
    assert c.source.geom.n_segments == N and c.source.m == 2 * N  # the robot's geometry reaches the source
    c = controller_for("oracle", "O", RC, CC, bench=FakeBench())
    assert c.source.oracle is FakeBench.oracle_jacobian and c.source.step_mm == CC.oracle_step_mm
    with pytest.raises(ValueError, match="needs the twin bench"):
        controller_for("oracle", "O", RC, CC)


def test_jphy_on_the_vision_poses() -> None:
    """``jphy_at: vision``: J_phy chained on the (filled) vision poses, not PCC's own poses at q."""
    from robot.kinematics import global_jacobian

    cfg = dataclasses.replace(cfg_with(), jphy_at="vision")
    shown = frame(Q0 + np.tile([2.0, -2.0], N))  # the robot bent more than the command
    ctrl = ShapeController(RC, cfg)
    ctrl.reset(Q0)
    out = ctrl.step(shown, 0, 0, shown[1:, :2] + 1.0)
    want = global_jacobian(Q0, GEOM, shown)[position_rows(N)]
    np.testing.assert_array_equal(out.diag.jacobian, want)
    assert np.abs(want - j_phy(Q0)).max() > 0.01
    np.testing.assert_allclose(ctrl.jphy(Q0, frame(Q0)), j_phy(Q0), rtol=0, atol=1e-12)  # on PCC's poses: equal


def test_qp_cold_starts_daqp_every_step() -> None:
    """Each solve starts DAQP from an empty working set (``sense`` zeroed: DAQP's warm-start marks): the
    step is DAQP's cold-start solution of this step's QP bit for bit, whatever was solved before (a warm
    start from another set ends at the same optimum only to ~1e-11)."""
    import daqp

    s = StepSolver("qp", B2, RATE_E)
    j = np.array([[1.0, 0.2, 0.0, 0.0], [0.1, 1.0, 0.0, 0.3], [0.0, 0.0, 1.5, 0.1], [0.2, 0.0, 0.0, 0.8]])
    w, lam, a, b = np.array([0.4, 0.6, 0.8, 1.0]), 0.05, 0.7, np.array([0.1, -0.2, 0.05, 0.3])
    s.solve(np.eye(4), -E_QP, np.ones(4), 0.25, Q_QP)  # another problem first
    for e in (E_QP, np.array([-6.0, 8.0, 5.0, -3.0])):
        sol = s.solve(j, e, w, lam, Q_QP, a, b)
        lo, hi, rows, row_lo, row_hi = (x.copy() for x in StepSolver("qp", B2, RATE_E).constraints(Q_QP, a, b))
        jtw = j.T * w
        x, _, flag, info = daqp.solve(jtw @ j + lam * np.eye(4), -(jtw @ e), rows, np.r_[hi, row_hi], np.r_[lo, row_lo],
                                      np.zeros(8, dtype=np.int32))
        assert flag == 1 and sol.status == "qp" and sol.n_active == np.count_nonzero(info["lam"]) >= 2
        np.testing.assert_array_equal(sol.dq, x)


def test_a_controller_used_before_any_reset() -> None:
    """Without reset the controller starts at the zero command with no frame, no stale camera and no
    missing nodes: its first frame raises no camera_resumed / vision_recovered, the start command is 0;
    (q = 0 is out of the rack range: the step holds, ``infeasible``)."""
    ctrl = ShapeController(RC, CC, name="U")
    np.testing.assert_array_equal(ctrl.command_reflected(0), np.zeros(2 * N))
    out = ctrl.step(frame(Q0), 0, 0, frame(Q0)[1:, :2])
    assert [(e.kind, e.details.get("reason")) for e in out.diag.events] == [("hold", "infeasible")]
    np.testing.assert_array_equal(out.q_cmd, np.zeros(2 * N))


def test_reset_flattens_and_converts_to_float64() -> None:
    """reset takes q0 / q_prev of any shape with 2N entries (flattened) and stores float64 (an int
    command does not make an int state)."""
    ctrl = ShapeController(RC, CC)
    ctrl.reset(Q0.reshape(N, 2), Q_PREV.reshape(N, 2))
    np.testing.assert_array_equal(ctrl.q, Q0)
    np.testing.assert_array_equal(ctrl.q_prev, Q_PREV)
    ctrl.reset([60, 50, 75, 70, 40, 44, 90, 96, 55, 52], [60, 50, 75, 70, 40, 44, 90, 96, 55, 51])
    assert ctrl.q.dtype == np.float64 and ctrl.q_prev.dtype == np.float64
    np.testing.assert_array_equal(ctrl.q_prev - ctrl.q, [0.0] * 9 + [-1.0])


def test_jumps_are_judged_on_positions_seen_in_both_frames() -> None:
    """Node 4 jumps 130 mm while another node is unseen in the new or the last frame: still a jump (the
    unseen node neither hides it nor counts); node 4's own heading unseen: still judged on its position.
    Two nodes moving 100 mm each: not a jump (the limit is per node, not on the whole frame)."""
    tgt = hand_poses()[1:, :2]

    def second_frame(last: np.ndarray, new: np.ndarray) -> list[str]:
        ctrl = ShapeController(RC, CC)
        ctrl.reset(Q0)
        ctrl.step(last, 0, 0, tgt)
        return [e.kind for e in ctrl.step(new, 20 * MS, 20 * MS, tgt).diag.events]

    jumped = hand_poses()
    jumped[4, 0] += 130.0
    for node, col in ((2, slice(0, 3)), (4, slice(2, 3))):  # node 2 unseen, or node 4 without its heading
        for which in ("new", "last"):
            last, new = hand_poses(), jumped.copy()
            (new if which == "new" else last)[node, col] = np.nan
            assert "vision_jump" in second_frame(last, new), (node, which)
    both = hand_poses()
    both[[2, 4], 0] += 100.0
    assert "vision_jump" not in second_frame(hand_poses(), both)


def test_jacobians_default_event_time_and_phy_singular_and_nonfinite() -> None:
    """``jacobians`` called on its own stamps net_invalid at t = 0. A PHY controller whose J_phy fails the
    condition test (cond_max 1.5 here) logs jacobian_singular and goes on with J_phy (there is nothing
    to fall back to); a non-finite J_phy (vision poses at ±1e308: the chain overflows) holds."""
    ctrl = ShapeController(RC, CC, name="D", source=Recorder(fault=True))
    ctrl.reset(Q0)
    d = StepDiagnostics()
    ctrl.jacobians(frame(Q0), d)
    assert d.events == [Event(0, "net_invalid", {"controller": "D"})] and d.mode == "fallback_phy"

    cfg = dataclasses.replace(cfg_with(gain_near=0.4), safety=dataclasses.replace(CC.safety, cond_max=1.5))
    ctrl = ShapeController(RC, cfg, name="P")
    ctrl.reset(Q0, Q_PREV)
    p = frame(Q0)
    target = p[1:, :2] + OFFSETS
    out = ctrl.step(p, 0, 0, target)
    h = by_hand_step(cfg, Q0, Q_PREV, p[1:, :2].reshape(-1), target, j_phy(Q0))
    assert out.diag.mode == "normal"
    assert out.diag.events == [Event(0, "jacobian_singular", {"cond": out.diag.cond, "controller": "P"})]
    np.testing.assert_allclose(out.diag.cond, h["cond"], rtol=1e-9)
    np.testing.assert_allclose(out.q_cmd, h["prop"], rtol=0, atol=1e-9)

    cfg = dataclasses.replace(CC, jphy_at="vision")
    ctrl = ShapeController(RC, cfg, name="P")
    ctrl.reset(Q0)
    huge = frame(Q0)
    huge[1:, 0] = [1e308, -1e308, 1e308, -1e308, 1e308]
    with np.errstate(all="ignore"):
        out = ctrl.step(huge, 0, 0, frame(Q0)[1:, :2])
    assert [e.kind for e in out.diag.events] == ["jacobian_singular", "hold"]
    assert out.diag.events[1] == Event(0, "hold", {"reason": "jacobian_nonfinite", "detail": "", "controller": "P"})
    np.testing.assert_array_equal(out.q_cmd, Q0)


def test_singular_net_jacobian_falls_back_to_jphy_on_the_vision_poses() -> None:
    """With ``jphy_at: vision`` the fallback J_phy is chained on the (filled) vision poses too."""
    from robot.kinematics import global_jacobian

    shown = frame(Q0 + np.tile([2.0, -2.0], N))
    ctrl = ShapeController(RC, dataclasses.replace(cfg_with(), jphy_at="vision"), source=Recorder(np.zeros((2 * N, 2 * N))))
    ctrl.reset(Q0)
    out = ctrl.step(shown, 0, 0, shown[1:, :2] + 1.0)
    assert out.diag.mode == "fallback_phy"
    np.testing.assert_array_equal(out.diag.jacobian, global_jacobian(Q0, GEOM, shown)[position_rows(N)])


def test_error_clip_below_one_mm() -> None:
    """e_clip_mm = 0.5: every node's error is cut to 0.5 mm, those under 1 mm too (the 1e-12 floor of the
    norm only guards a zero error)."""
    cfg = cfg_with(gain_near=0.4, e_clip_mm=0.5)
    p = frame(Q0)
    target = p[1:, :2] + OFFSETS
    h = by_hand_step(cfg, Q0, Q_PREV, p[1:, :2].reshape(-1), target, j_phy(Q0))
    assert h["en"].min() < 1.0
    ctrl = ShapeController(RC, cfg)
    ctrl.reset(Q0, Q_PREV)
    np.testing.assert_allclose(ctrl.step(p, 0, 0, target).q_cmd, h["prop"], rtol=0, atol=1e-9)
