"""The one step solver every controller shares (SPEC §7): the limits inside the step.

Given the position Jacobian J (2N, 2N) of whatever source, the (clipped) task error e, the row
weights w and the damping λ, the step Δq minimises

    ‖W½(J Δq − e)‖² + λ‖Δq‖²

and the command the controller proposes is q + a·Δq + b (a = (1 − smoothing)·gain, b = smoothing ·
the last step; :class:`robot.control.controller.ShapeController`). ``kind``:

* ``dls`` — the paper's closed form Δq = (JᵀWJ + λI)⁻¹ JᵀW e with no constraints; the clamp
  (``project_command``) then cuts what the racks cannot take, and the other racks were solved as
  if they had taken it (a saturated rack keeps receiving steps it cannot take: measured to park
  runs at 10 / 160 mm with the error rising, docs/control.md "Where the loop loses");
* ``qp`` — the same objective subject to the absolute rack range, the rate limit (simple bounds on
  the proposed step) and the coupling bounds q_L ∈ [f_min(q_R), f_max(q_R)] linearised at the
  current command (:meth:`robot.kinematics.RackBounds.linear_coupling`, conservative within the
  rate box), solved by DAQP (a dual active-set solver for small dense QPs; ≈ 20–40 µs for N = 5).
  With no constraint active it returns the DLS step (same KKT system). If the QP has no solution
  (the current command itself outside the bounds) the step falls back to the DLS step and the
  safety net decides (``status`` says so).

``project_command`` stays the last safety net in both cases (robot/control/controller.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import daqp
import numpy as np

from robot.kinematics import RackBounds

_INF = 1.0e30  # DAQP's "no bound"
_DAQP_OPTIMAL = (1, 2)  # exit flags: optimal, optimal (soft constraints violated)


@dataclass
class StepSolution:
    dq: np.ndarray  # (2N,) the step Δq (before gain and smoothing)
    status: str  # "dls" | "qp" | "qp_infeasible" (fell back to the DLS step)
    n_active: int  # constraints active at the solution (0 for dls)


def dls_step(j: np.ndarray, e: np.ndarray, w: np.ndarray, lam: float) -> np.ndarray:
    """The unconstrained weighted DLS step (JᵀWJ + λI)⁻¹ JᵀW e."""
    jtw = j.T * w
    return np.linalg.solve(jtw @ j + lam * np.eye(j.shape[1]), jtw @ e)


class StepSolver:
    """The constrained (``qp``) or unconstrained (``dls``) step for one robot's bounds and rate limit.

    The QP's arrays are allocated once and refilled in place each step (the constraint matrix's
    pattern never changes; only the coupling slopes, the bounds and the Hessian do)."""

    def __init__(self, kind: Literal["qp", "dls"], bounds: RackBounds, rate_mm: float) -> None:
        if kind not in ("qp", "dls"):
            raise ValueError(f"unknown step solver {kind!r} (qp | dls)")
        self.kind, self.bounds, self.rate = kind, bounds, float(rate_mm)
        n = bounds.n_segments
        self._sense = np.zeros(4 * n, dtype=np.int32)
        self._rows = np.zeros((2 * n, 2 * n))  # two coupling rows per segment: f_min (even), f_max (odd)
        idx = np.arange(n)
        self._lo_rows, self._hi_rows, self._left, self._right = 2 * idx, 2 * idx + 1, 2 * idx, 2 * idx + 1
        self._upper, self._lower = np.empty(4 * n), np.empty(4 * n)  # simple bounds, then the one-sided rows
        self._lower[2 * n + 1 :: 2] = -_INF  # f_max rows: upper bound only
        self._upper[2 * n :: 2] = _INF  # f_min rows: lower bound only
        self._diag = np.arange(2 * n) * (2 * n + 1)  # flat indices of the Hessian's diagonal
        self._flat_lo_right = self._lo_rows * (2 * n) + self._right  # flat indices of the q_R entries
        self._flat_hi_right = self._hi_rows * (2 * n) + self._right
        self._a = float("nan")  # the step scale the rows were filled for

    def solve(self, j: np.ndarray, e: np.ndarray, w: np.ndarray, lam: float, q: np.ndarray,
              a: float = 1.0, b: np.ndarray | None = None, limit: float | None = None) -> StepSolution:
        """Δq for the proposal q + a·Δq + b (a > 0); ``w`` (2N,) row weights, ``lam`` the damping,
        ``limit`` the bound on each rack's proposed step (mm, ≤ the rate limit; default the rate limit:
        the trust region's radius, :mod:`robot.control.trust`). ``dls`` scales its step to the limit."""
        lim = self.rate if limit is None else min(float(limit), self.rate)
        if self.kind == "dls":
            dq = dls_step(j, e, w, lam)
            big = float(np.max(np.abs(dq))) * a
            return StepSolution(dq * (lim / big) if lim < self.rate and big > lim else dq, "dls", 0)
        return self._qp(j, e, w, lam, np.asarray(q, dtype=np.float64), float(a),
                        np.zeros_like(q, dtype=np.float64) if b is None else np.asarray(b, dtype=np.float64), lim)

    def constraints(self, q: np.ndarray, a: float, b: np.ndarray, limit: float | None = None) -> tuple[np.ndarray, ...]:
        """(lo, hi, rows, row_lo, row_hi) on Δq: lo ≤ Δq ≤ hi and row_lo ≤ rows Δq ≤ row_hi, such that the
        proposal q + aΔq + b lies in the rack range, the step box |aΔq + b| ≤ ``limit`` (default the rate
        limit) and the linearised coupling bounds. Views of arrays the solver refills each step: copy to
        keep. (Rows that no step in the box can reach are left in: DAQP's active set never picks them,
        and masking them cost more than DAQP's whole solve, ≈ 7 µs; docs/control.md.)"""
        if not a > 0:
            raise ValueError(f"the step scale a = (1 − smoothing)·gain must be positive, got {a}")
        bd, r = self.bounds, (self.rate if limit is None else float(limit))
        n2 = 2 * bd.n_segments
        up, low = self._upper, self._lower
        np.subtract(bd.rack_min, q, out=low[:n2])
        np.maximum(low[:n2], -r, out=low[:n2])
        low[:n2] -= b
        low[:n2] /= a
        np.subtract(bd.rack_max, q, out=up[:n2])
        np.minimum(up[:n2], r, out=up[:n2])
        up[:n2] -= b
        up[:n2] /= a
        s_lo, r_lo, s_hi, r_hi = bd.linear_coupling(q, r)
        bl, br = b[0::2], b[1::2]
        rows = self._rows
        if a != self._a:  # the q_L entries are a; the pattern never changes
            rows[self._lo_rows, self._left] = a
            rows[self._hi_rows, self._left] = a
            self._a = a
        rows.flat[self._flat_lo_right] = -a * s_lo
        rows.flat[self._flat_hi_right] = -a * s_hi
        low[n2::2] = r_lo - bl + s_lo * br
        up[n2 + 1 :: 2] = r_hi - bl + s_hi * br
        return low[:n2], up[:n2], rows, low[n2:], up[n2:]

    def _qp(self, j: np.ndarray, e: np.ndarray, w: np.ndarray, lam: float, q: np.ndarray, a: float,
            b: np.ndarray, limit: float) -> StepSolution:
        jtw = j.T * w
        h = jtw @ j
        h.flat[self._diag] += lam
        f = jtw @ e
        np.negative(f, out=f)
        lo, hi, rows, _, _ = self.constraints(q, a, b, limit)
        if (lo > hi).any():  # the command is more than a step outside the rack range: no QP step
            return StepSolution(dls_step(j, e, w, lam), "qp_infeasible", 0)
        self._sense[:] = 0  # DAQP may leave its working-set marks in ``sense``
        x, _fval, flag, info = daqp.solve(h, f, rows, self._upper, self._lower, self._sense)
        if flag not in _DAQP_OPTIMAL or not np.isfinite(x).all():
            return StepSolution(dls_step(j, e, w, lam), "qp_infeasible", 0)
        lam_dual = np.asarray(info.get("lam", np.zeros(0)))
        return StepSolution(np.asarray(x, dtype=np.float64), "qp", int(np.count_nonzero(np.abs(lam_dual) > 0)))
