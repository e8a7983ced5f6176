"""The twin's plant: N rack-driven planar segments, deliberately richer than PCC (SPEC §4).

Quasi-static and cheap (vectorised numpy, one short loop over segments): each control step
moves the servos (E6), checks the hidden rack limits (E7), maps rack extensions through the
memoryless elastic map (E2 stiffening, E3 forced bending) and adds the history-dependent
parts (E4 friction stick–slip deflections, E5 near-neutral slip noise). E8 draws per-session
drifts of the constants. With every effect off (``PlantConfig.ideal()``) the plant is PCC
exactly (E1). Conventions (units, θ sign, node order) are those of
:mod:`robot.kinematics.pcc`. The model and its constants are described in docs/twin.md.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from robot.config import RobotConfig
from robot.kinematics.bounds import RackBounds
from robot.kinematics.pcc import _SERIES_EPS, Geometry, segment_bend_length
from robot.sim.config import PlantConfig
from robot.types import Event


def _arc_ab(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(1 − cos θ)/θ and sin θ/θ, series near 0 (the value half of pcc.arc_terms, cheaper)."""
    small = np.abs(theta) < _SERIES_EPS
    t = np.where(small, 1.0, theta)
    t2 = theta * theta
    a = np.where(small, theta * (0.5 - t2 / 24 + t2 * t2 / 720), (1 - np.cos(t)) / t)
    b = np.where(small, 1 - t2 / 6 + t2 * t2 / 120, np.sin(t) / t)
    return a, b


@dataclasses.dataclass(frozen=True)
class SessionDraw:
    """Constants of one session after E8 drift and jitter (logged in session.json ``sim``)."""

    stiffness_factor: float  # multiplies E2 stiffening, divides E3 forced bending
    friction_factor: float  # multiplies E4 compliance
    jam_offset_mm: np.ndarray  # (2N,) hidden jam limit beyond (−: inside) each rack's bound

    def as_dict(self) -> dict[str, Any]:
        return {
            "stiffness_factor": float(self.stiffness_factor),
            "friction_factor": float(self.friction_factor),
            "jam_offset_mm": [float(v) for v in self.jam_offset_mm],
        }


class Plant:
    """The simulated robot body and its servos.

    ``step`` advances actuators then backbone; ``node_poses`` are the true poses (what a perfect
    camera would see); ``q_actual`` is what the servos report; ``static_poses`` is the memoryless
    part of the map (the oracle behind the fidelity report's finite-difference Jacobian).
    """

    def __init__(self, robot: RobotConfig, cfg: PlantConfig, seed: int, session_index: int = 0) -> None:
        self.robot = robot
        self.cfg = cfg
        self.seed = int(seed)
        self.session_index = int(session_index)
        self.geom = Geometry.from_config(robot)
        self.bounds = RackBounds.from_config(robot)
        self.n = self.geom.n_segments
        c = self.geom.c_mm
        self._c_ratio = c[:-1] / c[1:]  # c_{i-1}/c_i for segments 2..N
        self._span = float(robot.rack_max_mm - robot.rack_min_mm)
        deg = max(len(c) for c in (*self.bounds.f_min, *self.bounds.f_max))
        pad = lambda cs: np.array([np.pad(np.asarray(c, float), (0, deg - len(c))) for c in cs])  # noqa: E731
        self._fmin, self._fmax = pad(self.bounds.f_min), pad(self.bounds.f_max)  # (N, D) ascending
        self._pow = np.arange(deg)
        self._distal = np.triu(np.ones((self.n, self.n)))  # [i, k] = 1 where node k is distal of segment i
        self._stiff = np.ones(self.n)  # E2 stiffness of the last single-configuration map
        self._m_last: np.ndarray | None = None
        self.draw = self._draw_session(np.random.default_rng([self.seed, self.session_index, 1]))
        self._rng = np.random.default_rng([self.seed, self.session_index, 2])
        self._events: list[Event] = []
        self.t_ns = 0
        self.reset(np.full(2 * self.n, 0.5 * (robot.rack_min_mm + robot.rack_max_mm)))

    # ------------------------------------------------------------------ session (E8, E7 draw)

    def _draw_session(self, rng: np.random.Generator) -> SessionDraw:
        d, lim = self.cfg.degradation, self.cfg.limits
        k = self.session_index
        jitter = rng.normal(0.0, 1.0, 2)
        jam = lim.jam_offset_mm + lim.jam_offset_sd_mm * rng.normal(0.0, 1.0, 2 * self.n)
        if not d.enabled:
            return SessionDraw(1.0, 1.0, jam)
        stiff = (1.0 + d.stiffness_drift_per_session * k) * (1.0 + d.session_sd * jitter[0])
        fric = (1.0 + d.friction_drift_per_session * k) * (1.0 + d.session_sd * jitter[1])
        return SessionDraw(max(stiff, 1e-3), max(fric, 0.0), jam + d.limit_drift_mm_per_session * k)

    # ------------------------------------------------------------------ state

    def reset(self, q0: np.ndarray) -> None:
        """Place the robot at rest at rack extensions ``q0`` (mm): no jam, no offsets, no deflection."""
        q0 = np.asarray(q0, dtype=np.float64).reshape(2 * self.n).copy()
        self._servo = q0.copy()  # servo output shaft position (mm of rack travel)
        self._rack = q0.copy()  # rack position after the gear backlash
        self._offset = np.zeros(2 * self.n)  # lasting rack-vs-servo slip after snaps (E7)
        self._jammed = np.zeros(self.n, dtype=bool)
        self._m_last = None
        self._deflect = np.zeros(self.n)  # E4 friction deflection per segment (rad)
        self._slip = np.zeros((2, self.n))  # E5 AR(1) states: translation, curvature
        self._q_cmd = q0.copy()
        theta, length = self._static_bend(self._rack + self._offset)
        self._theta_static, self._length = theta, length
        self._static_nodes = self._compose(theta, theta, length, None)
        self._nodes = self._static_nodes.copy()

    @property
    def q_actual(self) -> np.ndarray:
        """Rack positions as the servos report them (mm, quantised when E6 is on)."""
        a = self.cfg.actuators
        if a.enabled and a.quantum_mm > 0:
            return np.round(self._servo / a.quantum_mm) * a.quantum_mm
        return self._servo.copy()

    @property
    def q_rack(self) -> np.ndarray:
        """True rack extensions (mm) after backlash and snap offsets (hidden from controllers)."""
        return self._rack + self._offset

    def node_poses(self) -> np.ndarray:
        """True node poses (N+1, 3) in the robot frame (mm, rad), base first."""
        return self._nodes.copy()

    def pop_events(self) -> list[Event]:
        """Jam / snap events since the last call (t_ns on the plant clock, which SimBench shares)."""
        ev, self._events = self._events, []
        return ev

    def params_dict(self) -> dict[str, Any]:
        """Plant params, seed and this session's drawn constants (session.json ``sim``)."""
        return {
            "plant": dataclasses.asdict(self.cfg),
            "seed": self.seed,
            "session_index": self.session_index,
            "session_draw": self.draw.as_dict(),
        }

    # ------------------------------------------------------------------ memoryless map (E1–E3)

    def _static_bend(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Realised bend θ_i and arc length L_i of the memoryless map: (..., 2N) → (..., N) twice."""
        q = np.asarray(q, dtype=np.float64)
        theta, length = segment_bend_length(q, self.geom)
        st, fb = self.cfg.stiffening, self.cfg.forced_bending
        if not (st.enabled or fb.enabled):
            return theta, length
        qs = q.reshape(*q.shape[:-1], self.n, 2)
        stored = np.clip((self.robot.rack_max_mm - qs) / self._span, 0.0, 1.0)  # (..., N, 2)
        stiff = np.ones_like(theta)
        if st.enabled:
            seg_stored = stored.mean(-1)  # (..., N)
            distal = np.cumsum(seg_stored[..., ::-1], -1)[..., ::-1] - seg_stored  # Σ_{j>i}
            stiff = 1.0 + st.gain * self.draw.stiffness_factor * distal
            theta = theta / stiff
            if theta.ndim == 1:
                self._stiff = stiff
        if fb.enabled and self.n > 1:
            if not fb.cascade:  # coupling from the uncoupled proximal bends only
                return self._forced_from(theta, stored, stiff), length
            soft = 1.0 / (stiff * self.draw.stiffness_factor)
            if theta.ndim == 1:  # the control-rate path: plain floats are ~10x cheaper than 0-d arrays
                return self._cascade_scalar(theta, stored, soft), length
            theta = theta.copy()
            for i in range(1, self.n):  # base to tip: the realised proximal bend drives the next
                prox = theta[..., i - 1]
                excess = np.maximum(np.abs(prox) - fb.theta0_rad, 0.0) ** fb.power
                gain = np.where(prox > 0, fb.gain_pos, fb.gain_neg)
                s_obs = self._obstructed(prox, stored[..., i, :])
                share = (1.0 - fb.rack_share) + fb.rack_share * 2.0 * s_obs
                excess = fb.excess_cap * np.tanh(excess / fb.excess_cap)
                theta[..., i] += gain * self._c_ratio[i - 1] * np.sign(prox) * excess * share * soft[..., i]
        return theta, length

    def _cascade_scalar(self, theta: np.ndarray, stored: np.ndarray, soft: np.ndarray) -> np.ndarray:
        """Same as the batched cascade of :meth:`_static_bend`, for one configuration."""
        fb = self.cfg.forced_bending
        th = theta.tolist()
        st = stored.tolist()
        sf = np.broadcast_to(soft, theta.shape).tolist()
        ratio = self._c_ratio.tolist()
        inner = fb.obstructed == "inner"
        keep, share_k = 1.0 - fb.rack_share, 2.0 * fb.rack_share
        cap = fb.excess_cap
        for i in range(1, self.n):
            prox = th[i - 1]
            excess = abs(prox) - fb.theta0_rad
            if excess <= 0.0:
                continue
            pos = prox > 0
            s_obs = st[i][1] if pos == inner else st[i][0]
            gain = fb.gain_pos if pos else fb.gain_neg
            sign = 1.0 if pos else -1.0
            pushed = cap * math.tanh(excess**fb.power / cap)
            th[i] += gain * ratio[i - 1] * sign * pushed * (keep + share_k * s_obs) * sf[i]
        return np.asarray(th)

    def _forced_from(self, theta0: np.ndarray, stored: np.ndarray, stiff: np.ndarray) -> np.ndarray:
        fb = self.cfg.forced_bending
        prox = theta0[..., :-1]
        excess = np.maximum(np.abs(prox) - fb.theta0_rad, 0.0) ** fb.power
        gain = np.where(prox > 0, fb.gain_pos, fb.gain_neg)
        s_obs = self._obstructed(prox, stored[..., 1:, :])
        share = (1.0 - fb.rack_share) + fb.rack_share * 2.0 * s_obs
        soft = 1.0 / (stiff[..., 1:] * self.draw.stiffness_factor)
        out = theta0.copy()
        excess = fb.excess_cap * np.tanh(excess / fb.excess_cap)
        out[..., 1:] += gain * self._c_ratio * np.sign(prox) * excess * share * soft
        return out

    def _obstructed(self, prox: np.ndarray, stored: np.ndarray) -> np.ndarray:
        """Stored fraction of the distal rack whose path the proximal bend obstructs.

        A bend toward +x (θ > 0) puts the right rack (+x side) on the inside and the left rack on
        the outside of the channel; ``obstructed`` picks which one is forced to bend.
        """
        inner = self.cfg.forced_bending.obstructed == "inner"
        right = (prox > 0) == inner
        return np.where(right, stored[..., 1], stored[..., 0])

    @staticmethod
    def _compose(
        theta_heading: np.ndarray, theta_path: np.ndarray, length: np.ndarray, shift_x: np.ndarray | None
    ) -> np.ndarray:
        """Node poses from per-segment heading change, the bend the path follows, length, x shift.

        Planar SE(2) chaining in closed form (headings add; each local step is rotated by the
        previous node's heading), vectorised over segments and any leading batch dimensions.
        """
        a, b = _arc_ab(theta_path)
        lx = length * a if shift_x is None else length * a + shift_x
        ly = length * b
        phi = np.cumsum(theta_heading, -1)
        prev = np.concatenate([np.zeros_like(phi[..., :1]), phi[..., :-1]], -1)
        c, s = np.cos(prev), np.sin(prev)
        out = np.zeros((*phi.shape[:-1], phi.shape[-1] + 1, 3))
        out[..., 1:, 0] = np.cumsum(c * lx + s * ly, -1)
        out[..., 1:, 1] = np.cumsum(-s * lx + c * ly, -1)
        out[..., 1:, 2] = phi
        return out

    def static_poses(self, q: np.ndarray) -> np.ndarray:
        """Memoryless plant map: rack extensions (..., 2N) → node poses (..., N+1, 3) (E1–E3 only)."""
        theta, length = self._static_bend(q)
        return self._compose(theta, theta, length, None)

    # ------------------------------------------------------------------ dynamics

    def step(self, q_cmd: np.ndarray, dt: float) -> None:
        """Advance ``dt`` seconds under command ``q_cmd`` (mm): actuators, limits, then backbone."""
        q_cmd = np.asarray(q_cmd, dtype=np.float64).reshape(2 * self.n)
        self._q_cmd = q_cmd.copy()
        self.t_ns += int(round(dt * 1e9))
        servo_prev, rack_prev = self._servo, self._rack
        servo, rack = self._actuate(q_cmd, dt)
        if self.cfg.limits.enabled:
            servo, rack = self._limits(q_cmd, servo_prev, rack_prev, servo, rack)
        self._servo, self._rack = servo, rack
        q_eff = rack + self._offset
        theta, length = self._static_bend(q_eff)
        static_nodes = self._compose(theta, theta, length, None)
        if self.cfg.friction.enabled:
            self._friction(static_nodes, dt)
        self._static_nodes = static_nodes
        self._theta_static, self._length = theta, length
        heading = theta + self._deflect
        path, shift = heading, None
        ns = self.cfg.neutral_slip
        if ns.enabled:
            rho = float(np.exp(-dt / ns.correlation_s)) if ns.correlation_s > 0 else 0.0
            self._slip = rho * self._slip + np.sqrt(1.0 - rho * rho) * self._rng.standard_normal((2, self.n))
            slack = np.exp(-((heading / ns.width_rad) ** 2))
            shift = ns.translation_mm * slack * self._slip[0]
            path = heading + ns.curvature_rad * slack * self._slip[1]
        if self.cfg.friction.enabled or ns.enabled:
            self._nodes = self._compose(heading, path, length, shift)
        else:
            self._nodes = static_nodes

    def _actuate(self, q_cmd: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """E6: quantised target, first-order lag, rate limit, then backlash between servo and rack."""
        a = self.cfg.actuators
        if not a.enabled:
            return q_cmd.copy(), q_cmd.copy()
        target = np.round(q_cmd / a.quantum_mm) * a.quantum_mm if a.quantum_mm > 0 else q_cmd
        alpha = 1.0 - math.exp(-dt / a.tau_s) if a.tau_s > 0 else 1.0
        move = np.clip(alpha * (target - self._servo), -a.rate_mm_s * dt, a.rate_mm_s * dt)
        servo = self._servo + move
        half = 0.5 * a.backlash_mm
        rack = np.clip(self._rack, servo - half, servo + half)
        return servo, rack

    def _limits(
        self,
        q_cmd: np.ndarray,
        servo_prev: np.ndarray,
        rack_prev: np.ndarray,
        servo: np.ndarray,
        rack: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """E7: a segment pushed past its hidden limit stalls (jam); pushed further it snaps."""
        lim = self.cfg.limits
        n = self.n
        m_new = self._margins(rack + self._offset)
        m_old = self._m_last if self._m_last is not None else self._margins(rack_prev + self._offset)
        thr = -self.draw.jam_offset_mm.reshape(n, 2)
        beyond = (m_new < thr).any(-1) & (m_new.min(-1) < m_old.min(-1) - 1e-12)
        still = self._jammed & (m_new < thr + 1e-9).any(-1)
        stall = beyond | (still & (m_new.min(-1) <= m_old.min(-1) + 1e-12))
        if not stall.any():
            self._jammed[:] = False
            self._m_last = m_new
            return servo, rack
        servo, rack = servo.copy(), rack.copy()
        s2 = np.repeat(stall, 2)
        servo[s2], rack[s2] = servo_prev[s2], rack_prev[s2]
        push = np.abs(q_cmd - servo).reshape(n, 2).max(-1)
        for i in np.flatnonzero(stall):
            sl = slice(2 * i, 2 * i + 2)
            details = {
                "segment": int(i + 1),
                "q_cmd_mm": [float(v) for v in q_cmd[sl]],
                "q_servo_mm": [float(v) for v in servo[sl]],
                "margin_mm": [float(v) for v in m_new[i]],
            }
            if push[i] > lim.snap_excess_mm:
                direction = np.sign(q_cmd[sl] - servo[sl])
                self._offset[sl] -= lim.slip_mm * direction
                servo[sl] = servo_prev[sl] + np.clip(q_cmd[sl] - servo_prev[sl], -lim.slip_mm, lim.slip_mm)
                rack[sl] = servo[sl]
                self._jammed[i] = False
                self._events.append(Event(self.t_ns, "snap", {**details, "slip_mm": lim.slip_mm}))
            elif not self._jammed[i]:
                self._jammed[i] = True
                self._events.append(Event(self.t_ns, "jam", details))
        self._jammed &= stall
        self._m_last = None  # stalled or slipped: recompute from the final positions next step
        return servo, rack

    def _margins(self, q: np.ndarray) -> np.ndarray:
        """Same as RackBounds.margins for one configuration, as (N, 2), without per-segment calls."""
        qs = q.reshape(self.n, 2)
        powers = qs[:, 1:2] ** self._pow  # (N, D)
        lo = np.maximum((self._fmin * powers).sum(-1), self.bounds.rack_min)
        hi = np.minimum((self._fmax * powers).sum(-1), self.bounds.rack_max)
        m_left = np.minimum(qs[:, 0] - lo, hi - qs[:, 0])
        m_right = np.minimum(qs[:, 1] - self.bounds.rack_min, self.bounds.rack_max - qs[:, 1])
        return np.stack([m_left, m_right], -1)

    def _friction(self, nodes: np.ndarray, dt: float) -> None:
        """E4: Coulomb friction on moving nodes → moments about every proximal node; stick–slip."""
        fr = self.cfg.friction
        p = nodes[1:, :2]  # nodes 1..N (the base does not move)
        v = (p - self._static_nodes[1:, :2]) * (1.0 / dt)
        speed = np.sqrt((v * v).sum(-1))
        moving = speed > fr.stick_speed_mm_s
        force = v * np.where(moving, -1.0 / np.maximum(speed, 1e-12), 0.0)[:, None]  # unit Coulomb
        rel = p[None, :, :] - nodes[:-1, None, :2]  # (i, k, 2): p_k − p_{i−1}
        cross = rel[..., 0] * force[None, :, 1] - rel[..., 1] * force[None, :, 0]
        moment = (cross * self._distal).sum(-1)  # Σ_{k≥i}
        # counter-clockwise moment (positive z) bends toward −x, i.e. negative θ in our convention
        target = (-fr.compliance_rad_per_mm * self.draw.friction_factor) * moment / self._stiff
        active = (self._distal @ moving) > 0  # some node distal of segment i's base moves
        alpha = 1.0 - math.exp(-dt / fr.relax_s) if fr.relax_s > 0 else 1.0
        self._deflect = np.where(active, self._deflect + alpha * (target - self._deflect), self._deflect)
