"""Fit the twin's plant parameters to recorded sessions: replay the plant on the recorded commands.

The fit is a nonlinear least squares (``scipy.optimize.least_squares``, trust-region reflective,
finite-difference Jacobian) over the node positions (x, y of nodes 1..N, mm) that the plant
predicts when it replays the recorded commands, window by window, against the observed ones.
Each window starts at rest at its first command and skips ``burn_in_steps`` before it is scored,
so the unknown servo and friction states at the cut die out. A replay, not a static fit: the
servo lag (E6) and the friction deflections (E4) exist only in motion, and the stiffening (E2) and
forced bending (E3) of the memoryless map are identified by the same residual.

Modelled effects are ``model_effects``; the others are switched off in the replay: the
near-neutral slip (E5) is a random process no replay can reproduce, the hidden jam limits (E7)
are drawn per session, and E8 is what the fit absorbs (it recovers the session's effective
values). Windows stop before the first snap of a session (a snapped rack keeps a slip offset the
model does not know) and steps curation excluded (jams, snaps, beyond bounds) are not scored.

Identifiability: parameters are fitted in relative units x_j = (p_j − p0_j)/|p0_j|. At the prior,
the predicted relative standard deviation sd_j = σ·sqrt((JᵀJ)⁻¹_jj), σ the recording's noise
floor, says what the data can pin down; parameters above ``max_rel_sd`` are dropped one by one
(the worst first, since collinear parameters inflate each other) and stay at the prior. After
the fit the Gauss-Newton covariance s²(JᵀJ)⁻¹ gives each parameter's uncertainty (s² from the
residual). Residuals are correlated in time, so that covariance is optimistic; docs say so.

Adequacy: a model inside the plant's family fits down to the noise floor (node scatter while the
robot rests, from the same data); a residual well above it (``adequacy_ratio``) is reported as
"model inadequate", with the fitted values, instead of being presented as the lab's robot.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from robot.config import ParamsError, RobotConfig
from robot.sim.config import PlantConfig
from robot.sim.plant import Plant
from robot.sysid.data import StepSeries


@dataclass(frozen=True)
class SysIdConfig:
    """The ``system_id`` section of params.yaml (docs/system_id.md)."""

    parameters: list[str]  # candidate "block.field" names of sim.plant to fit
    bounds: dict[str, list[float]]  # absolute [low, high] per candidate
    model_effects: list[str]  # sim.plant blocks the replay models (others switched off)
    sessions: list[str]  # curated sessions to use ([] = all)
    holdout_sessions: list[str]  # held out for the before/after check (ids that exist)
    holdout_count: int  # when none of holdout_sessions exists: the last this many sessions
    max_sessions: int  # fit sessions used (evenly spread over the list)
    max_steps_per_session: int  # scored+burn-in steps taken per session (cost knob)
    window_steps: int  # replay window length (steps); each starts at rest
    burn_in_steps: int  # steps replayed before a window is scored
    after_snap: Literal["offsets", "skip"]  # windows after a possible snap: fit rack offsets, or drop them
    snap_guard_steps: int  # steps around a possible snap that no window covers
    max_offset_mm: float  # bound of each fitted rack offset (a few slips' worth)
    max_time_shift_ms: float  # bound of each session's fitted observation time shift (0: none; curation's latency error)
    min_window_valid: int  # a window with fewer scored steps is skipped
    diff_step: float  # relative finite-difference step of the Jacobian (the plant is not smooth)
    max_nfev: int
    max_rel_sd: float  # predicted relative sd above this at the prior: not identifiable
    settle_steps: int  # command unchanged this long: the robot rests (noise floor)
    min_settled: int  # settled steps needed for a noise floor
    adequacy_ratio: float  # holdout residual RMS / noise floor above this: model inadequate
    seed: int  # plant seed of the replay (its random effects are off)
    # refitted on each held-out session alone (the rest of the plant at the fit): their disagreement
    # with the fit widens the reported sd (sessions that disagree, e.g. on the servo lag, say so)
    consistency_parameters: list[str]

    def validate(self, name: str = "system_id") -> None:
        for p in self.parameters:
            if p.count(".") != 1:
                raise ParamsError(f"{name}.parameters: {p!r} must be 'block.field' of sim.plant")
            if p not in self.bounds or len(self.bounds[p]) != 2 or not self.bounds[p][0] < self.bounds[p][1]:
                raise ParamsError(f"{name}.bounds.{p}: needs [low, high] with low < high")
        if self.window_steps <= self.burn_in_steps:
            raise ParamsError(f"{name}.window_steps: must exceed burn_in_steps")
        if not 0 < self.diff_step < 1:
            raise ParamsError(f"{name}.diff_step: must lie in (0, 1)")
        if self.max_time_shift_ms < 0:
            raise ParamsError(f"{name}.max_time_shift_ms: must be >= 0 (0: no time-shift nuisance)")
        for key in ("max_sessions", "max_steps_per_session", "holdout_count", "max_nfev"):
            if getattr(self, key) < 1:
                raise ParamsError(f"{name}.{key}: must be >= 1")


# --------------------------------------------------------------------------- parameters


def get_param(cfg: PlantConfig, name: str) -> float:
    block, field = name.split(".")
    try:
        return float(getattr(getattr(cfg, block), field))
    except AttributeError as e:
        raise ParamsError(f"system_id.parameters: {name!r} is not a field of sim.plant") from e


def set_params(cfg: PlantConfig, values: dict[str, float]) -> PlantConfig:
    """A copy of ``cfg`` with ``{"block.field": value}`` replaced."""
    blocks: dict[str, dict[str, float]] = {}
    for name, v in values.items():
        get_param(cfg, name)
        block, field = name.split(".")
        blocks.setdefault(block, {})[field] = float(v)
    return cfg.with_(**blocks)


def model_config(prior: PlantConfig, effects: list[str]) -> PlantConfig:
    """The replay's plant: the prior with only ``effects`` switched on (each as the prior has it).

    The servo quantisation (E6) is set to 0: it is far below the noise floor and would make the
    replay piecewise constant in the parameters (finite differences would see steps, not slopes).
    """
    on = [e for e in effects if getattr(prior, e).enabled]
    return prior.only(*on).with_(actuators={"quantum_mm": 0.0})


# --------------------------------------------------------------------------- windows and replay


@dataclass
class Window:
    """A replayed stretch of one session: steps [start, stop), scored where ``score``.

    ``offset`` indexes the window's rack-offset block (2N nuisance parameters, mm added to the
    commands: what a snapped rack's slip does) or is None before the session's first possible snap.
    """

    session: str
    start: int
    stop: int
    score: np.ndarray  # (stop − start,) bool
    offset: int | None = None


def session_windows(s: StepSeries, cfg: SysIdConfig, max_steps: int | None = None) -> list[Window]:
    """Evenly spaced replay windows between possible snaps (cost: ``max_steps`` replayed steps).

    No window covers a possible snap (± ``snap_guard_steps``): the slip happens inside the hidden
    limits the replay does not model. Windows after the first one get a rack-offset block
    (``after_snap: offsets``) or are dropped (``skip``).
    """
    w, t = cfg.window_steps, s.n_steps
    budget = (max_steps if max_steps is not None else cfg.max_steps_per_session) // w
    if budget == 0:
        return []
    event = np.convolve(s.snap.astype(float), np.ones(2 * cfg.snap_guard_steps + 1), "same") > 0
    first = int(np.flatnonzero(s.snap)[0]) if s.snap.any() else t
    cand: list[int] = []
    k = 0
    while k + w <= t:
        hit = np.flatnonzero(event[k : k + w])
        if hit.size:
            k += int(hit[-1]) + 1
            continue
        if cfg.after_snap == "offsets" or k + w <= first:
            cand.append(k)
        k += w
    if not cand:
        return []
    pick = np.unique(np.linspace(0, len(cand) - 1, min(len(cand), budget)).round().astype(int))
    usable = s.valid & ~s.excluded & np.all(np.isfinite(s.obs[:, 1:, :2]), axis=(1, 2))
    out = []
    for a in (cand[i] for i in pick):
        score = usable[a : a + w].copy()
        score[: cfg.burn_in_steps] = False
        if score.sum() >= cfg.min_window_valid:
            out.append(Window(s.session, int(a), int(a + w), score, None if a + w <= first else -1))
    return out


def number_offsets(windows: list[Window]) -> int:
    """Give every window that needs a rack-offset block its own index; returns how many."""
    n = 0
    for w in windows:
        if w.offset is not None:
            w.offset = n
            n += 1
    return n


def replay(robot: RobotConfig, plant_cfg: PlantConfig, q_cmd: np.ndarray, dt_s: float, seed: int) -> np.ndarray:
    """Node poses (W, N+1, 3) after each command of ``q_cmd`` (W, 2N), the plant starting at rest."""
    plant = Plant(robot, plant_cfg, seed=seed)
    plant.reset(q_cmd[0])
    out = np.empty((q_cmd.shape[0], robot.n_segments + 1, 3))
    for k in range(q_cmd.shape[0]):
        plant.step(q_cmd[k], dt_s)
        out[k] = plant.node_poses()
    return out


class Problem:
    """Residual of the replay against the observations.

    x = [plant parameters in relative units (p − p0)/|p0|, then 2N rack offsets (mm) per window
    that has an offset block, then one time shift (ms) per session when ``max_shift_ms`` > 0].
    The offsets and shifts are nuisance parameters: fitted, never reported as plant.

    A session's time shift δ is what curation's latency estimate got wrong: the observation of
    step k is the pose at τ_{k+1} + δ, so the prediction is the replay interpolated at step k + δ/dt.
    It trades off against the servo lag τ (both delay the observed motion); fitting it jointly makes
    the reported sd of τ carry that trade-off instead of hiding it. A replay depends on the plant
    parameters and the window's offsets only, so replays are cached and a change of δ alone costs none.
    """

    CACHE_SIZE = 512

    def __init__(self, robot: RobotConfig, base: PlantConfig, names: list[str], series: dict[str, StepSeries],
                 windows: list[Window], seed: int, max_shift_ms: float = 0.0) -> None:
        self.robot, self.base, self.names, self.series, self.seed = robot, base, list(names), series, seed
        self.windows = [dataclasses.replace(w) for w in windows]
        self.n_offsets = number_offsets(self.windows)
        self.n_racks = 2 * robot.n_segments
        self.max_shift_ms = float(max_shift_ms)
        self.shift_sessions = sorted({w.session for w in self.windows}) if self.max_shift_ms > 0 else []
        self.p0 = np.array([get_param(base, n) for n in names])
        self.scale = np.where(np.abs(self.p0) > 0, np.abs(self.p0), 1.0)
        self.evaluations = 0
        self._cache: dict[tuple[int, bytes], np.ndarray] = {}

    @property
    def n_global(self) -> int:
        return len(self.names)

    @property
    def n_shifts(self) -> int:
        return len(self.shift_sessions)

    @property
    def size(self) -> int:
        return self.n_global + self.n_racks * self.n_offsets + self.n_shifts

    def values(self, x: np.ndarray) -> dict[str, float]:
        g = np.asarray(x)[: self.n_global]
        return {n: float(v) for n, v in zip(self.names, self.p0 + self.scale * g)}

    def shifts_ms(self, x: np.ndarray) -> dict[str, float]:
        """Each session's fitted time shift (ms) in ``x`` ({} without the shift nuisance)."""
        tail = np.asarray(x, dtype=np.float64)[self.size - self.n_shifts :]
        return {sid: float(v) for sid, v in zip(self.shift_sessions, tail)}

    def _replay_window(self, i: int, cfg: PlantConfig, key: bytes, q: np.ndarray, dt_s: float) -> np.ndarray:
        hit = self._cache.get((i, key))
        if hit is not None:
            return hit
        out = replay(self.robot, cfg, q, dt_s, self.seed)
        if len(self._cache) >= self.CACHE_SIZE:
            self._cache.pop(next(iter(self._cache)))
        self._cache[(i, key)] = out
        return out

    def predict(self, x: np.ndarray) -> list[np.ndarray]:
        """Predicted poses (stop − start, N+1, 3) per window, at the observations' (shifted) times."""
        x = np.asarray(x, dtype=np.float64)
        g = x[: self.n_global]
        cfg = set_params(self.base, self.values(x))
        off = x[self.n_global : self.n_global + self.n_racks * self.n_offsets].reshape(self.n_offsets, self.n_racks)
        shift = self.shifts_ms(x)
        self.evaluations += 1
        out = []
        for i, w in enumerate(self.windows):
            s = self.series[w.session]
            extra = self._extra_steps(s, w)
            q = s.q_cmd[w.start : w.stop + extra]
            block = off[w.offset] if w.offset is not None else np.zeros(0)
            if w.offset is not None:
                q = q + block
            pred = self._replay_window(i, cfg, g.tobytes() + block.tobytes(), q, s.dt_s)
            out.append(_shifted(pred, w.stop - w.start, 1e-3 * shift.get(w.session, 0.0) / s.dt_s))
        return out

    def _extra_steps(self, s: StepSeries, w: Window) -> int:
        """Steps replayed past the window so a positive shift can be interpolated (those the session has)."""
        if not self.n_shifts:
            return 0
        want = int(np.ceil(1e-3 * self.max_shift_ms / s.dt_s)) + 1
        return max(0, min(want, s.n_steps - w.stop))

    def residual(self, x: np.ndarray) -> np.ndarray:
        parts = []
        for w, pred in zip(self.windows, self.predict(x)):
            obs = self.series[w.session].obs[w.start : w.stop]
            parts.append((pred[w.score, 1:, :2] - obs[w.score, 1:, :2]).ravel())
        return np.concatenate(parts) if parts else np.zeros(0)

    def sparsity(self) -> np.ndarray:
        """Which residual rows each unknown touches: plant parameters all, an offset block its window,
        a session's shift that session's windows."""
        rows = [int(w.score.sum()) * 2 * self.robot.n_segments for w in self.windows]
        sp = np.zeros((sum(rows), self.size), dtype=np.int8)
        sp[:, : self.n_global] = 1
        first_shift = self.size - self.n_shifts
        r = 0
        for w, m in zip(self.windows, rows):
            if w.offset is not None:
                c = self.n_global + self.n_racks * w.offset
                sp[r : r + m, c : c + self.n_racks] = 1
            if self.n_shifts:
                sp[r : r + m, first_shift + self.shift_sessions.index(w.session)] = 1
            r += m
        return sp

    def jacobian(self, x: np.ndarray, diff_step: float, r0: np.ndarray | None = None) -> np.ndarray:
        """Forward differences, ``diff_step`` per unknown; offset coordinates of all windows at once,
        and the shifts of all sessions at once (they touch disjoint rows)."""
        x = np.asarray(x, dtype=np.float64)
        r0 = self.residual(x) if r0 is None else r0
        jac = np.zeros((r0.size, self.size))
        sp = self.sparsity().astype(bool)
        for j in range(self.n_global):
            xp = x.copy()
            xp[j] += diff_step
            jac[:, j] = (self.residual(xp) - r0) / diff_step
        groups = [self.n_global + self.n_racks * np.arange(self.n_offsets) + i for i in range(self.n_racks)]
        if self.n_shifts:
            groups.append(np.arange(self.size - self.n_shifts, self.size))
        for cols in groups if self.n_offsets or self.n_shifts else []:
            if cols.size == 0:
                continue
            xp = x.copy()
            xp[cols] += diff_step
            d = (self.residual(xp) - r0) / diff_step
            for c in cols:
                jac[sp[:, c], c] = d[sp[:, c]]
        return jac

    def solve(self, x0: np.ndarray, lo: np.ndarray, hi: np.ndarray, diff_step: float, max_nfev: int,
              max_offset_mm: float) -> Any:
        """scipy least_squares over every unknown (offsets within ±max_offset_mm, shifts within
        ±max_shift_ms), sparse differences when there are rack-offset blocks."""
        from scipy.optimize import least_squares  # scipy: loaded only when a fit runs

        n_off = self.n_racks * self.n_offsets
        nuis = np.concatenate([np.full(n_off, max_offset_mm), np.full(self.n_shifts, self.max_shift_ms)])
        lo_all = np.concatenate([lo, -nuis])
        hi_all = np.concatenate([hi, nuis])
        start = np.clip(x0, lo_all + 1e-9, hi_all - 1e-9)
        kw: dict[str, Any] = {}
        if self.n_offsets:  # shifts alone stay dense: their differences replay nothing (cache)
            kw = {"jac_sparsity": self.sparsity(), "tr_solver": "lsmr"}
        return least_squares(self.residual, start, bounds=(lo_all, hi_all), method="trf", diff_step=diff_step,
                             x_scale=1.0, max_nfev=max_nfev, **kw)

    def bounds_for(self, bounds: dict[str, list[float]]) -> tuple[np.ndarray, np.ndarray]:
        lo = np.array([(bounds[n][0] - p) / s for n, p, s in zip(self.names, self.p0, self.scale)])
        hi = np.array([(bounds[n][1] - p) / s for n, p, s in zip(self.names, self.p0, self.scale)])
        return lo, hi


def _shifted(pred: np.ndarray, length: int, shift_steps: float) -> np.ndarray:
    """``pred`` (≥ length steps) read at step k + shift_steps for k < length, linearly between steps
    (clamped to the replayed range at either end)."""
    if shift_steps == 0.0:
        return pred[:length]
    at = np.clip(np.arange(length) + shift_steps, 0.0, pred.shape[0] - 1.0)
    lo = np.minimum(np.floor(at).astype(int), pred.shape[0] - 2)
    frac = (at - lo)[:, None, None]
    return (1.0 - frac) * pred[lo] + frac * pred[lo + 1]


def fit_offsets(problem: Problem, x_global: np.ndarray, cfg: SysIdConfig) -> np.ndarray:
    """The nuisance unknowns of ``problem`` (its windows' rack offsets and its sessions' time shifts)
    with the plant parameters held at ``x_global``; returns the full x."""
    if not problem.n_offsets and not problem.n_shifts:
        return np.asarray(x_global, dtype=np.float64)
    frozen = set_params(problem.base, problem.values(np.concatenate([x_global, np.zeros(problem.size - problem.n_global)])))
    sub = Problem(problem.robot, frozen, [], problem.series, problem.windows, problem.seed, problem.max_shift_ms)
    res = sub.solve(np.zeros(sub.size), np.zeros(0), np.zeros(0), cfg.diff_step, cfg.max_nfev, cfg.max_offset_mm)
    return np.concatenate([x_global, res.x])


# --------------------------------------------------------------------------- metrics


def noise_floor(series: list[StepSeries], settle_steps: int, min_settled: int) -> float | None:
    """RMS scatter (mm, per coordinate) of observed node positions while the commands rest.

    A step is settled when the command has not changed for ``settle_steps`` steps; each run of
    settled steps is centred on its own mean (the robot's static error is not noise). What is left
    is camera noise plus whatever the robot does at rest (the twin's E5 slip): the floor a
    model of the commanded motion can reach.
    """
    sq, count = 0.0, 0
    for s in series:
        dq = np.abs(np.diff(s.q_cmd, axis=0)).max(-1) < 1e-9
        still = np.zeros(s.n_steps, bool)
        run = 0
        for k in range(1, s.n_steps):
            run = run + 1 if dq[k - 1] else 0
            still[k] = run >= settle_steps
        ok = still & s.valid & ~s.excluded & np.all(np.isfinite(s.obs[:, 1:, :2]), axis=(1, 2))
        idx = np.flatnonzero(ok)
        if idx.size < 2:
            continue
        groups = np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)
        for g in groups:
            if g.size < 3:
                continue
            p = s.obs[g, 1:, :2]
            d = p - p.mean(0)
            sq += float((d * d).sum()) * g.size / (g.size - 1)
            count += d.size
    if count < 2 * min_settled:
        return None
    return float(np.sqrt(sq / count))


def prediction_error(problem: Problem, x: np.ndarray) -> dict[str, float]:
    """Node error of a replay against the observations: mean Euclidean (nodes 1..N) and RMS per coordinate."""
    errs, sq, n = [], 0.0, 0
    for w, pred in zip(problem.windows, problem.predict(x)):
        obs = problem.series[w.session].obs[w.start : w.stop]
        d = pred[w.score, 1:, :2] - obs[w.score, 1:, :2]
        errs.append(np.linalg.norm(d, axis=-1).ravel())
        sq += float((d * d).sum())
        n += d.size
    if n == 0:
        return {"node_error_mean_mm": float("nan"), "node_error_p95_mm": float("nan"), "rms_mm": float("nan"),
                "scored_steps": 0}
    e = np.concatenate(errs)
    return {"node_error_mean_mm": float(e.mean()), "node_error_p95_mm": float(np.percentile(e, 95)),
            "rms_mm": float(np.sqrt(sq / n)), "scored_steps": int(sum(int(w.score.sum()) for w in problem.windows))}


def correlation_time(problem: Problem, residual: np.ndarray) -> float:
    """Integrated autocorrelation time (steps) of the residual along each window, ≥ 1.

    The Gauss-Newton covariance assumes independent residuals; slip noise, friction hysteresis and
    lag errors make neighbouring steps agree, so there are fewer independent samples than rows.
    The reported sd is the Gauss-Newton one times sqrt(this time) (the usual effective-sample-size
    correction, summed over the initial positive autocorrelations); both are written out.
    """
    max_lag = max((int(w.score.sum()) for w in problem.windows), default=1)
    num, den, off = np.zeros(max_lag + 1), 0.0, 0
    for w in problem.windows:
        k = int(w.score.sum())
        r = residual[off : off + 2 * problem.robot.n_segments * k].reshape(k, -1)
        off += r.size
        r = r - r.mean(0)
        den += float((r * r).sum())
        for lag in range(min(max_lag, k - 1) + 1):
            num[lag] += float((r[lag:] * r[: k - lag]).sum())
    if den <= 0:
        return 1.0
    rho = num / den
    cut = np.flatnonzero(rho <= 0.0)  # initial positive sequence: sum until the first non-positive lag
    last = int(cut[0]) if cut.size else rho.size
    return float(max(1.0, 1.0 + 2.0 * rho[1:last].sum()))


def predicted_rel_sd(jac: np.ndarray, sigma: float, n_global: int) -> np.ndarray:
    """sd of each plant parameter (relative units) for noise σ, the other columns marginalised.

    σ / ‖(I − P_others) J_j‖ — the square root of diag((JᵀJ)⁻¹) computed column by column, so a
    column the data cannot see (or one another column explains) gets inf without making the
    others' singular too.
    """
    out = np.full(n_global, np.inf)
    tiny = np.finfo(float).eps * max(float(np.abs(jac).max(initial=0.0)), 1.0) * np.sqrt(jac.shape[0])
    for j in range(n_global):
        col = jac[:, j]
        others = np.delete(jac, j, axis=1)
        if others.shape[1]:
            coef, *_ = np.linalg.lstsq(others, col, rcond=None)
            col = col - others @ coef
        norm = float(np.linalg.norm(col))
        if norm > tiny:
            out[j] = sigma / norm
    return out


def select_identifiable(jac: np.ndarray, names: list[str], sigma: float, max_rel_sd: float
                        ) -> tuple[list[int], dict[str, dict[str, float]]]:
    """Drop, worst first, plant parameters whose predicted relative sd exceeds ``max_rel_sd``.

    ``jac`` has the plant parameters first (one per name) and then the nuisance offsets.
    """
    keep = list(range(len(names)))
    nuisance = list(range(len(names), jac.shape[1]))
    dropped: dict[str, dict[str, float]] = {}
    while keep:
        sd = predicted_rel_sd(jac[:, keep + nuisance], sigma, len(keep))
        worst = int(np.argmax(sd))
        if sd[worst] <= max_rel_sd:
            break
        j = keep.pop(worst)
        dropped[names[j]] = {"predicted_rel_sd": float(sd[worst]),
                             "sensitivity_mm": float(np.linalg.norm(jac[:, j]) / np.sqrt(max(jac.shape[0], 1)))}
    return keep, dropped


# --------------------------------------------------------------------------- the fit


@dataclass
class FitResult:
    """What system_id reports; ``plant`` is the prior with the identified values put in."""

    plant: PlantConfig
    fitted: dict[str, dict[str, float]]
    not_identifiable: dict[str, dict[str, Any]]
    holdout: dict[str, Any]
    train: dict[str, Any]
    noise_floor_mm: float | None
    adequate: bool | None
    verdict: str
    details: dict[str, Any]
    problems: dict[str, Problem] = dataclasses.field(repr=False, default_factory=dict)
    x_hat: np.ndarray = dataclasses.field(repr=False, default_factory=lambda: np.zeros(0))
    x_holdout: np.ndarray = dataclasses.field(repr=False, default_factory=lambda: np.zeros(0))

    def summary(self) -> dict[str, Any]:
        return {
            "verdict": self.verdict,
            "adequate": self.adequate,
            "noise_floor_mm": self.noise_floor_mm,
            "fitted": self.fitted,
            "not_identifiable": self.not_identifiable,
            "holdout": {k: v for k, v in self.holdout.items() if k != "x_prior"},
            "train": self.train,
            **self.details,
        }


def split_sessions(ids: list[str], cfg: SysIdConfig) -> tuple[list[str], list[str], list[str]]:
    """(fit, holdout, warnings): pinned holdout ids that exist, else the last ``holdout_count``."""
    warnings: list[str] = []
    ids = sorted(ids)
    if cfg.sessions:
        missing = [s for s in cfg.sessions if s not in ids]
        if missing:
            raise ParamsError(f"system_id.sessions: {missing} not among the usable sessions {ids}")
        ids = [s for s in ids if s in cfg.sessions]
    hold = [s for s in ids if s in cfg.holdout_sessions]
    if not hold and len(ids) > 1:
        hold = ids[-min(cfg.holdout_count, len(ids) - 1) :]
        warnings.append(f"system_id.holdout_sessions: none usable; holding out the last {len(hold)}: {hold}")
    if not hold:
        warnings.append("system_id: a single usable session: no held-out check")
    fit = [s for s in ids if s not in hold]
    if len(fit) > cfg.max_sessions:
        fit = [fit[i] for i in np.linspace(0, len(fit) - 1, cfg.max_sessions).round().astype(int)]
    return fit, hold, warnings


def _fit_names(cfg: SysIdConfig, model: PlantConfig) -> tuple[list[str], dict[str, dict[str, Any]]]:
    """The parameters to fit, and those skipped because their block is disabled in the prior."""
    names = []
    skipped: dict[str, dict[str, Any]] = {}
    for n in cfg.parameters:
        block = n.split(".")[0]
        if block not in cfg.model_effects:
            raise ParamsError(f"system_id.parameters: {n!r} belongs to block {block!r}, not in model_effects")
        if not getattr(model, block).enabled:
            skipped[n] = {"reason": f"sim.plant.{block} is disabled in the prior"}
            continue
        names.append(n)
    return names, skipped


def _solve(prob: Problem, x_prior: np.ndarray, kept: list[str], cfg: SysIdConfig,
           log: Any) -> tuple[np.ndarray, dict[str, dict[str, float]], dict[str, Any]]:
    """Least squares from the prior: the estimate, each parameter's value and sd, and the optimizer's record.

    The Gauss-Newton sd is inflated by the residual's correlation time (neighbouring samples are
    not independent); a parameter is well determined when its relative sd is small and it is not at a bound.
    """
    lo, hi = prob.bounds_for(cfg.bounds)
    res = prob.solve(x_prior, lo, hi, cfg.diff_step, cfg.max_nfev, cfg.max_offset_mm)
    x_hat = res.x
    opt: dict[str, Any] = {"nfev": int(res.nfev), "status": int(res.status), "message": str(res.message)}
    jac = res.jac.toarray() if hasattr(res.jac, "toarray") else np.asarray(res.jac)
    m, p = res.fun.size, prob.size
    s2 = 2.0 * float(res.cost) / max(m - p, 1)
    try:
        full_cov = s2 * np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        full_cov = np.full((p, p), np.inf)
    cov = full_cov[: len(kept), : len(kept)]
    inflate = correlation_time(prob, res.fun)
    sd_gn = np.sqrt(np.abs(np.diag(cov))) * prob.scale
    sd_abs = sd_gn * np.sqrt(inflate)
    opt["correlation_time_steps"] = inflate
    vals = prob.values(x_hat)
    corr = cov / np.sqrt(np.outer(np.diag(cov), np.diag(cov)) + 1e-300)
    fitted: dict[str, dict[str, float]] = {}
    for j, n in enumerate(kept):
        at_bound = bool(np.isclose(x_hat[j], lo[j], atol=1e-6) or np.isclose(x_hat[j], hi[j], atol=1e-6))
        fitted[n] = {"value": vals[n], "prior": float(prob.p0[j]), "sd": float(sd_abs[j]),
                     "sd_gn": float(sd_gn[j]), "rel_sd": float(sd_abs[j] / max(abs(vals[n]), 1e-300)),
                     "at_bound": at_bound}
        # the prior's prediction can be optimistic: say so when the solution's sd is not small
        fitted[n]["well_determined"] = bool(fitted[n]["rel_sd"] <= cfg.max_rel_sd and not at_bound)
    opt["correlation"] = {n: {k: float(corr[a, b]) for b, k in enumerate(kept)} for a, n in enumerate(kept)}
    if prob.n_offsets:
        off = x_hat[len(kept) : len(kept) + prob.n_racks * prob.n_offsets]
        opt["rack_offsets_mm"] = {"windows": prob.n_offsets, "rms": float(np.sqrt(np.mean(off**2))),
                                  "max_abs": float(np.abs(off).max())}
    if prob.n_shifts:  # what curation's latency got wrong per session, fitted with the plant (same sd inflation)
        sd_shift = np.sqrt(np.abs(np.diag(full_cov)[p - prob.n_shifts :]) * inflate)
        opt["time_shift_ms"] = {sid: {"value": v, "sd": float(sd)}
                                for (sid, v), sd in zip(prob.shifts_ms(x_hat).items(), sd_shift)}
    log(f"system_id: fitted {', '.join(f'{n}={v:.4g}' for n, v in vals.items())} ({res.nfev} evaluations)")
    return x_hat, fitted, opt


def _holdout_check(hprob: Problem, holdout_ids: list[str], n_windows: int, x_hat: np.ndarray, n_kept: int,
                   cfg: SysIdConfig) -> tuple[dict[str, Any], np.ndarray]:
    """Prior vs fitted prediction error on the held-out windows (their rack offsets re-estimated for each)."""
    hold: dict[str, Any] = {"sessions": holdout_ids, "windows": n_windows}
    x_hold = np.zeros(0)
    if n_windows:
        # the held-out windows' own rack offsets are session state: re-estimated for either plant
        hx_prior = fit_offsets(hprob, np.zeros(n_kept), cfg)
        x_hold = fit_offsets(hprob, x_hat[:n_kept], cfg)
        hold["windows_with_offsets"] = hprob.n_offsets
        hold["prior"] = prediction_error(hprob, hx_prior)
        hold["fitted"] = prediction_error(hprob, x_hold)
        hold["error_ratio"] = hold["fitted"]["node_error_mean_mm"] / max(hold["prior"]["node_error_mean_mm"], 1e-12)
        hold["x_prior"] = hx_prior
    return hold, x_hold


def _consistency(robot: RobotConfig, model: PlantConfig, fitted: dict[str, dict[str, Any]], series: dict[str, StepSeries],
                 hold_w: list[Window], cfg: SysIdConfig) -> dict[str, Any]:
    """Each ``consistency_parameters`` entry refitted on every held-out session alone, and the sd widened.

    The fit's sd covers noise given the model; it cannot see a value that differs from session to
    session (the twin draws the servo lag per session) or a bias that the fit sessions share with
    their latency errors. A held-out session that disagrees says so: the reported sd becomes
    sqrt(sd_fit² + mean over held-out sessions of (value_session − value_fit)²).
    """
    names = [n for n in cfg.consistency_parameters if n in fitted]
    if not names or not hold_w:
        return {}
    base = set_params(model, {n: d["value"] for n, d in fitted.items()})
    out: dict[str, Any] = {}
    for sid in sorted({w.session for w in hold_w}):
        prob = Problem(robot, base, names, series, [w for w in hold_w if w.session == sid], cfg.seed,
                       cfg.max_time_shift_ms)
        lo, hi = prob.bounds_for(cfg.bounds)
        x0 = fit_offsets(prob, np.zeros(len(names)), cfg)
        res = prob.solve(x0, lo, hi, cfg.diff_step, cfg.max_nfev, cfg.max_offset_mm)
        out[sid] = prob.values(res.x)
    for n in names:
        f = fitted[n]
        gap = np.array([v[n] - f["value"] for v in out.values()])
        f["sd_fit"] = f["sd"]
        f["holdout_values"] = {sid: v[n] for sid, v in out.items()}
        f["sd"] = float(np.sqrt(f["sd_fit"] ** 2 + np.mean(gap**2)))
        f["rel_sd"] = float(f["sd"] / max(abs(f["value"]), 1e-300))
        f["well_determined"] = bool(f["rel_sd"] <= cfg.max_rel_sd and not f["at_bound"])
    return out


def _identifiability(jac0: np.ndarray, names: list[str], sigma: float) -> dict[str, Any]:
    """The identifiability record at the prior: noise level, singular values, sensitivities, predicted sds."""
    return {
        "sigma_mm": sigma,
        "singular_values_plant": ([float(v) for v in np.linalg.svd(jac0[:, : len(names)], compute_uv=False)]
                                  if names else []),
        "sensitivity_mm": {n: float(np.linalg.norm(jac0[:, j]) / np.sqrt(max(jac0.shape[0], 1)))
                           for j, n in enumerate(names)},
        "predicted_rel_sd": dict(zip(names, map(float, predicted_rel_sd(jac0, sigma, len(names))))),
    }


def fit_plant(robot: RobotConfig, prior: PlantConfig, series: dict[str, StepSeries], cfg: SysIdConfig,
              fit_ids: list[str], holdout_ids: list[str], progress: Any = None) -> FitResult:
    """Identify ``cfg.parameters`` of ``prior`` from the fit sessions; check them on the held-out ones."""
    t0 = time.perf_counter()
    log = progress or (lambda *_: None)
    model = model_config(prior, cfg.model_effects)
    names, skipped = _fit_names(cfg, model)
    fit_w = [w for s in fit_ids for w in session_windows(series[s], cfg)]
    hold_w = [w for s in holdout_ids for w in session_windows(series[s], cfg)]
    if not fit_w:
        raise ValueError(f"system_id: no usable replay window in the fit sessions {fit_ids}")
    floor = noise_floor([series[s] for s in fit_ids + holdout_ids], cfg.settle_steps, cfg.min_settled)
    full = Problem(robot, model, names, series, fit_w, cfg.seed, cfg.max_time_shift_ms)
    # rack offsets at the prior first: the identifiability check is about the plant, not the slips
    x0 = fit_offsets(full, np.zeros(len(names)), cfg)
    r0 = full.residual(x0)
    sigma = floor if floor is not None else float(np.sqrt(np.mean(r0 * r0)))
    log(f"system_id: {len(fit_w)} windows ({full.n_offsets} with rack offsets), {r0.size // 2} node samples; "
        f"prior RMS {np.sqrt(np.mean(r0**2)):.2f} mm")
    jac0 = full.jacobian(x0, cfg.diff_step, r0)
    keep, dropped = select_identifiable(jac0, names, sigma, cfg.max_rel_sd)
    not_ident: dict[str, dict[str, Any]] = {**skipped, **{k: {"reason": "predicted sd too large at the prior", **v}
                                                          for k, v in dropped.items()}}
    kept = [names[j] for j in keep]
    prob = Problem(robot, model, kept, series, fit_w, cfg.seed, cfg.max_time_shift_ms)
    x_prior = np.concatenate([np.zeros(len(kept)), x0[len(names) :]])
    fitted: dict[str, dict[str, float]] = {}
    x_hat = x_prior
    opt: dict[str, Any] = {"nfev": 0, "status": None, "message": "nothing identifiable"}
    if kept:
        x_hat, fitted, opt = _solve(prob, x_prior, kept, cfg, log)
    values = {n: d["value"] for n, d in fitted.items()}
    plant = set_params(prior, values)
    train_err = {"prior": prediction_error(prob, x_prior), "fitted": prediction_error(prob, x_hat)}
    hprob = Problem(robot, model, kept, series, hold_w, cfg.seed, cfg.max_time_shift_ms)
    hold, x_hold = _holdout_check(hprob, holdout_ids, len(hold_w), x_hat, len(kept), cfg)
    hold["consistency"] = _consistency(robot, model, fitted, series, hold_w, cfg)
    ref = hold.get("fitted", train_err["fitted"])
    adequate: bool | None = None
    if floor is not None and np.isfinite(ref["rms_mm"]):
        adequate = bool(ref["rms_mm"] <= cfg.adequacy_ratio * floor)
    verdict = ("model inadequate" if adequate is False else "identified" if adequate else "identified (no noise floor)")
    if not kept:
        verdict = "nothing identifiable"
    details = {
        "residual_to_floor": None if floor is None else float(ref["rms_mm"] / floor),
        "adequacy_ratio": cfg.adequacy_ratio,
        "fit_sessions": fit_ids,
        "fit_windows": len(fit_w),
        "fit_samples": int(r0.size // 2),
        "model_effects": [e for e in cfg.model_effects if getattr(model, e).enabled],
        "identifiability": _identifiability(jac0, names, sigma),
        "optimizer": opt,
        "wall_s": time.perf_counter() - t0,
    }
    return FitResult(plant, fitted, not_ident, hold, train_err, floor, adequate, verdict, details,
                     {"fit": prob, "holdout": hprob}, x_hat, x_hold)
