"""Motor-babbling policies for data collection: whole command schedules, generated up front.

Two episode kinds alternate at random (shares and lengths in ``params.yaml`` → ``collect.babbling``):

* **walk** — random walks in q inside the controller's bounds: legs toward a random goal
  (uniform over the feasible set, a local perturbation of the current command, an Easy
  configuration, or the current one with a segment's bend reversed) at a speed drawn per leg
  (varied step sizes), each followed by a dwell of random length; an optional per-step dither
  decorrelates consecutive steps (Δq_cmd vs Δq_hist) so a model can identify both effects.
  Every command goes through :func:`robot.kinematics.project_command` (bounds + rate limit).
* **probe** — boundary probing: one segment at a time, at a q_R drawn over the rack range,
  the left rack is driven slowly to its coupling bound (f_max or f_min) and then **past it** by
  up to ``probe.overshoot_mm``, held, and brought back inside. The commands beyond the
  controller's bound deliberately bypass ``project_command`` — they are the only ones that
  do — but they stay inside the absolute rack range [rack_min, rack_max] and inside the rate
  limit, and every such step is flagged (``beyond_bounds``) in the schedule and the session's
  policy metadata. This is what makes the twin's hidden jam/snap limits (E7) show up, so the
  calibrate stage can refit the bounds from the resulting jam events.

The schedule is a pure function of the seed and the params (no plant feedback), so a session
can be regenerated and audited from its ``policy`` block.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.polynomial import polynomial as P

from robot.config import ParamsError
from robot.kinematics import RackBounds, project_command, project_to_bounds, sample_feasible

WALK, DWELL, PROBE = 0, 1, 2  # per-step phase codes in the schedule
PHASE_NAMES = {WALK: "walk", DWELL: "dwell", PROBE: "probe"}


@dataclass(frozen=True)
class WalkConfig:
    """Random-walk legs inside the bounds."""

    speed_mm: list[float]  # per-step speed range, per leg
    dwell_steps: list[int]  # dwell after each leg
    local_fraction: float  # share of legs to a nearby goal (rest: uniform over the feasible set)
    local_radius_mm: float  # goal perturbation scale of a local leg
    max_leg_steps: int  # a leg that has not arrived by then ends anyway
    # goals with a segment shorter than this mean rack extension are redrawn (walks may still pass
    # through such states): with 40 mm node tags, shorter segments make neighbouring tags overlap
    min_segment_mean_mm: float
    # Data that identify the Jacobian (issue 12): a per-step dither decorrelates Δq_cmd from Δq_hist
    # (on smooth legs they are almost equal, so a model cannot tell their effects apart), and two
    # leg kinds put more states where the controller needs the model.
    dither_mm: float  # uniform ±dither per rack added to every walk step (then rate-limited, bounded)
    easy_fraction: float  # share of legs to an Easy goal: every |θ_i| ≤ easy_bend_rad
    easy_bend_rad: float  # (params.yaml: the value of difficulty.easy_max_bend_rad)
    flip_fraction: float  # share of legs that reverse the most bent proximal segment's bend (swap
    # its q_L, q_R): they cross θ_i = 0, the sign flip of the forced bending segment i imposes on i + 1


@dataclass(frozen=True)
class ProbeConfig:
    """Boundary-probing episodes (the only commands allowed past the controller's bounds)."""

    fraction: float  # share of episodes that probe
    overshoot_mm: list[float]  # past f_min/f_max, per probe
    speed_mm: float  # per-step approach speed near the bound
    hold_steps: list[int]  # hold at the deepest point
    q_right_margin_mm: float  # q_R drawn in [rack_min + m, rack_max - m]
    approach_inside_mm: float  # start the slow push this far inside the bound


@dataclass(frozen=True)
class BabblingConfig:
    episode_steps: list[int]  # walk episode length range
    walk: WalkConfig
    probe: ProbeConfig

    def validate(self, name: str = "collect.babbling") -> None:
        if not 0.0 <= self.probe.fraction <= 1.0:
            raise ParamsError(f"{name}.probe.fraction: must lie in [0, 1]")
        w = self.walk
        if w.dither_mm < 0 or w.easy_bend_rad <= 0:
            raise ParamsError(f"{name}.walk: dither_mm >= 0 and easy_bend_rad > 0")
        if not (0 <= w.easy_fraction and 0 <= w.flip_fraction and w.easy_fraction + w.flip_fraction <= 1):
            raise ParamsError(f"{name}.walk: easy_fraction, flip_fraction >= 0 with a sum <= 1")
        for key, rng in (
            ("episode_steps", self.episode_steps),
            ("walk.speed_mm", self.walk.speed_mm),
            ("walk.dwell_steps", self.walk.dwell_steps),
            ("probe.overshoot_mm", self.probe.overshoot_mm),
            ("probe.hold_steps", self.probe.hold_steps),
        ):
            if len(rng) != 2 or rng[0] > rng[1] or rng[0] < 0:
                raise ParamsError(f"{name}.{key}: needs [low, high] with 0 <= low <= high")


@dataclass
class Schedule:
    """A session's commands: q (T, 2N) mm, phase (T,) codes, beyond_bounds (T,), episode (T,)."""

    q: np.ndarray
    phase: np.ndarray
    beyond_bounds: np.ndarray
    episode: np.ndarray
    probes: list[dict] = field(default_factory=list)  # one record per probe (segment, side, q_R, ...)

    def summary(self) -> dict:
        """What the session's ``policy`` block records about this schedule."""
        counts = {PHASE_NAMES[k]: int((self.phase == k).sum()) for k in PHASE_NAMES}
        return {
            "steps": int(self.q.shape[0]),
            "phase_steps": counts,
            "beyond_bounds_steps": int(self.beyond_bounds.sum()),
            "episodes": int(self.episode.max() + 1) if self.episode.size else 0,
            "probes": self.probes,
        }


class _Builder:
    """Appends rate-limited commands to a growing schedule."""

    def __init__(self, q0: np.ndarray, bounds: RackBounds, rate: float, n_steps: int) -> None:
        self.bounds, self.rate, self.n = bounds, rate, n_steps
        self.dither: tuple[np.random.Generator, float] | None = None  # set for walk legs
        self.q = np.empty((n_steps, q0.size))
        self.phase = np.empty(n_steps, np.int8)
        self.beyond = np.zeros(n_steps, bool)
        self.episode = np.empty(n_steps, np.int32)
        self.k = 0
        self.prev = q0.astype(np.float64).copy()
        self.ep = 0

    @property
    def full(self) -> bool:
        return self.k >= self.n

    def push(self, q: np.ndarray, phase: int, beyond: bool = False) -> None:
        if self.full:
            return
        self.q[self.k] = q
        self.phase[self.k] = phase
        self.beyond[self.k] = beyond
        self.episode[self.k] = self.ep
        self.prev = q
        self.k += 1

    def safe_step(self, goal: np.ndarray, speed: float, phase: int) -> float:
        """One projected step toward ``goal`` at ``speed`` mm/step; returns the remaining distance."""
        d = goal - self.prev
        step = np.clip(d, -speed, speed)
        limit = min(self.rate, max(speed, 1e-6))
        if self.dither is not None and self.dither[1] > 0:
            rng, amp = self.dither
            step = step + rng.uniform(-amp, amp, step.shape)
            limit = self.rate
        q = project_command(self.prev + step, self.prev, self.bounds, limit)
        self.push(q, phase)
        return float(np.max(np.abs(goal - q)))


def _uniform(rng: np.random.Generator, lo_hi: list[float] | list[int], integer: bool = False) -> float:
    lo, hi = lo_hi
    return int(rng.integers(int(lo), int(hi) + 1)) if integer else float(rng.uniform(lo, hi))


def _walk_episode(b: _Builder, rng: np.random.Generator, cfg: BabblingConfig, length: int,
                  c_mm: np.ndarray | None = None) -> None:
    end = min(b.n, b.k + length)
    w = cfg.walk
    b.dither = (rng, w.dither_mm) if w.dither_mm > 0 else None
    while b.k < end:
        kind = rng.random()
        if c_mm is not None and kind < w.easy_fraction:
            # an Easy goal: q_R uniform, q_L = q_R + c_i θ_i with |θ_i| ≤ easy_bend_rad (then projected)
            qr = rng.uniform(b.bounds.rack_min, b.bounds.rack_max, c_mm.shape)
            qr = np.maximum(qr, w.min_segment_mean_mm)
            ql = qr + c_mm * rng.uniform(-w.easy_bend_rad, w.easy_bend_rad, c_mm.shape)
            goal = np.clip(np.stack([ql, qr], -1).reshape(-1), b.bounds.rack_min, b.bounds.rack_max)
        elif kind < w.easy_fraction + w.flip_fraction:
            # reverse the most bent of the proximal segments (it forces the bend of the next one)
            goal = b.prev.copy()
            d = np.abs(goal[0::2] - goal[1::2])[:-1]
            i = int(np.argmax(d)) if d.size else 0
            goal[2 * i], goal[2 * i + 1] = b.prev[2 * i + 1], b.prev[2 * i]  # θ_i → −θ_i, same length
        elif rng.random() < w.local_fraction:
            goal = b.prev + rng.normal(0.0, w.local_radius_mm, b.prev.shape)
            goal = np.clip(goal, b.bounds.rack_min, b.bounds.rack_max)
            short = 0.5 * (goal[0::2] + goal[1::2]) < w.min_segment_mean_mm
            goal.reshape(-1, 2)[short] += (w.min_segment_mean_mm - 0.5 * goal.reshape(-1, 2)[short].sum(-1))[:, None]
        else:
            cand = sample_feasible(rng, b.bounds, 64)
            mean = 0.5 * (cand[:, 0::2] + cand[:, 1::2]).min(-1)
            good = cand[mean >= w.min_segment_mean_mm]
            goal = good[0] if len(good) else cand[int(np.argmax(mean))]
        speed = _uniform(rng, w.speed_mm)
        for _ in range(w.max_leg_steps):
            before = b.prev
            if b.k >= end or b.safe_step(goal, speed, WALK) < 1e-6:
                break
            if np.max(np.abs(b.prev - before)) < 1e-4:  # stalled against a bound
                break
        for _ in range(_uniform(rng, w.dwell_steps, integer=True)):
            if b.k >= end:
                break
            b.push(b.prev.copy(), DWELL)
    b.dither = None


def _probe_site(rng: np.random.Generator, bounds: RackBounds, p: ProbeConfig,
                overshoot: float) -> tuple[int, str, float, np.ndarray, float] | None:
    """Pick (segment index, side, sign, bound polynomial, q_R) where the coupling bound is active: bound ±
    overshoot inside the rack range (64 draws, else None)."""
    n = bounds.n_segments
    for _ in range(64):
        i = int(rng.integers(n))
        side = "max" if rng.random() < 0.5 else "min"
        sign = 1.0 if side == "max" else -1.0
        f = bounds.f_max[i] if side == "max" else bounds.f_min[i]
        grid = np.linspace(bounds.rack_min + p.q_right_margin_mm, bounds.rack_max - p.q_right_margin_mm, 256)
        edges = P.polyval(grid, f)
        ok = (edges + sign * overshoot <= bounds.rack_max) & (edges + sign * overshoot >= bounds.rack_min)
        ok &= (edges - sign * p.approach_inside_mm <= bounds.rack_max) & (
            edges - sign * p.approach_inside_mm >= bounds.rack_min)
        if ok.any():
            lo_r, hi_r = grid[ok].min(), grid[ok].max()
            return i, side, sign, f, float(rng.uniform(lo_r, hi_r))
    return None


def _probe_episode(b: _Builder, rng: np.random.Generator, cfg: BabblingConfig, geom_rate: float) -> dict:
    """Drive one segment's left rack past a coupling bound and back; other racks hold."""
    p = cfg.probe
    bounds = b.bounds
    n = bounds.n_segments
    overshoot = _uniform(rng, p.overshoot_mm)
    site = _probe_site(rng, bounds, p, overshoot)
    if site is None:
        return {"segment": None, "skipped": "no q_R where a coupling bound is active"}
    i, side, sign, f, qr = site
    edge = float(P.polyval(qr, f))
    deep = float(np.clip(edge + sign * overshoot, bounds.rack_min, bounds.rack_max))
    inside = edge - sign * p.approach_inside_mm
    lo, hi = bounds.left_interval(np.full(n, qr))
    inside = float(np.clip(inside, lo[i], hi[i]))
    # 1) safe approach to a point just inside the bound (all racks of segment i via the projection)
    goal = b.prev.copy()
    goal[2 * i + 1] = qr
    goal[2 * i] = inside
    for _ in range(4 * int((bounds.rack_max - bounds.rack_min) / max(geom_rate, 1e-6)) + 10):
        if b.full or b.safe_step(goal, geom_rate, PROBE) < 1e-6:
            break
    start_step = b.k
    # 2) slow push of the left rack across the bound (rate-limited, bounded by the rack range only)
    ql = b.prev[2 * i]
    while not b.full and sign * (deep - ql) > 1e-9:
        ql = ql + sign * min(p.speed_mm, abs(deep - ql))
        q = b.prev.copy()
        q[2 * i] = ql
        beyond = sign * (ql - edge) > 0
        b.push(q, PROBE, beyond=beyond)
    for _ in range(_uniform(rng, p.hold_steps, integer=True)):
        b.push(b.prev.copy(), PROBE, beyond=sign * (b.prev[2 * i] - edge) > 0)
    # 3) slow retreat to the inside point (beyond-flag until back inside the controller's bounds)
    while not b.full and sign * (ql - inside) > 1e-9:
        ql = ql - sign * min(p.speed_mm, abs(ql - inside))
        q = b.prev.copy()
        q[2 * i] = ql
        b.push(q, PROBE, beyond=sign * (ql - edge) > 0)
    return {
        "segment": i + 1,
        "side": side,
        "q_right_mm": qr,
        "bound_mm": edge,
        "deepest_mm": deep,
        "start_step": int(start_step),
    }


def generate_schedule(
    cfg: BabblingConfig,
    bounds: RackBounds,
    rate_limit_mm: float,
    n_steps: int,
    q0: np.ndarray,
    rng: np.random.Generator,
    c_mm: np.ndarray | None = None,
) -> Schedule:
    """A whole session's command schedule of ``n_steps`` control steps starting from ``q0``.

    ``q0`` is projected into the bounds first (the bench starts at a home pose inside them).
    ``c_mm`` (segment widths) enables the Easy legs (``walk.easy_fraction``); without it they
    are not drawn.
    """
    q0 = project_to_bounds(np.asarray(q0, dtype=np.float64), bounds)
    b = _Builder(q0, bounds, rate_limit_mm, n_steps)
    probes: list[dict] = []
    while not b.full:
        if rng.random() < cfg.probe.fraction:
            rec = _probe_episode(b, rng, cfg, min(rate_limit_mm, max(cfg.walk.speed_mm)))
            rec["episode"] = b.ep
            probes.append(rec)
        else:
            _walk_episode(b, rng, cfg, _uniform(rng, cfg.episode_steps, integer=True),
                          None if c_mm is None else np.asarray(c_mm, dtype=np.float64))
        b.ep += 1
    return Schedule(b.q, b.phase, b.beyond, b.episode, probes)


def check_schedule(s: Schedule, bounds: RackBounds, rate_limit_mm: float, tol: float = 1e-6) -> None:
    """Raise AssertionError unless: within rack range, rate-limited, and every step outside the
    controller's bounds is flagged ``beyond_bounds`` (a probe). Used by tests and by collect."""
    q = s.q
    if not (np.all(q >= bounds.rack_min - tol) and np.all(q <= bounds.rack_max + tol)):
        raise AssertionError("schedule leaves the absolute rack range")
    if q.shape[0] > 1 and np.max(np.abs(np.diff(q, axis=0))) > rate_limit_mm + tol:
        raise AssertionError("schedule exceeds the rate limit")
    outside = ~bounds.is_feasible(q, tol=1e-6)
    if np.any(outside & ~s.beyond_bounds):
        raise AssertionError(f"{int((outside & ~s.beyond_bounds).sum())} unflagged steps outside the bounds")
