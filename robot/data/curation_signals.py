"""Signal-level pieces of curation, pure numpy (no video, no files): heading unwrapping,
inverse PCC, latency estimation against the command stream, jam/snap detection, spike gates.

Kept apart from :mod:`robot.data.curation` so they can be tested on synthetic signals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robot.kinematics import Geometry, pcc_forward, relative_local_poses, rotation
from robot.kinematics.pcc import arc_terms


@dataclass(frozen=True)
class LatencyConfig:
    """Camera latency estimation: the lag that best aligns observed with PCC-predicted motion."""

    search_ms: list[float]  # [lo, hi] lag range searched
    coarse_step_ms: float
    fine_step_ms: float
    reference: str  # "auto" (feedback if recorded, else commands), "feedback", "commands"
    # servo model: first-order lag τ of the zero-order-held commands plus a dead time d (SPEC §3:
    # reported as servo_lag_ms = d + τ, apart from the camera's latency)
    servo_tau_range_ms: list[float]  # [lo, hi] τ searched
    servo_tau_step_ms: float
    servo_delay_range_ms: list[float]  # d searched (feedback fit)
    blocks: int  # the session is cut into this many blocks to measure how well the latency is pinned down
    max_uncertainty_frames: float  # latency uncertain beyond this (frames): a warning says so
    max_frames: int  # frames used (evenly strided) for the estimate
    min_motion_mm: float  # frame pairs whose predicted motion is smaller do not vote
    trim_fraction: float  # at each lag, the pairs with the largest residual do not vote (outliers)


def chain_unwrap_headings(poses: np.ndarray) -> np.ndarray:
    """Make node headings continuous along the backbone: θ_k = θ_{k−1} + wrap(θ_k − θ_{k−1}).

    A segment bends by less than π, so this picks the right branch per frame (no temporal
    state). poses (..., K, 3) → a copy with θ rewritten; NaN stays NaN (and does not chain).
    """
    out = np.array(poses, dtype=np.float64, copy=True)
    th = out[..., 2]
    th[..., 0] = (th[..., 0] + np.pi) % (2 * np.pi) - np.pi
    for k in range(1, th.shape[-1]):
        prev = th[..., k - 1]
        d = (th[..., k] - prev + np.pi) % (2 * np.pi) - np.pi
        th[..., k] = np.where(np.isfinite(prev), prev + d, th[..., k])
    return out


def inverse_pcc(x_loc: np.ndarray, geom: Geometry) -> np.ndarray:
    """Rack positions that PCC maps to the observed local poses: (..., N, 3) → (..., 2N) mm.

    θ_i = (q_L − q_R)/c_i and arc length L_i = chord · (θ/2)/sin(θ/2) = l0 + (q_L + q_R)/2.
    """
    th = x_loc[..., 2]
    chord = np.hypot(x_loc[..., 0], x_loc[..., 1])
    h = 0.5 * th
    small = np.abs(h) < 1e-4
    ratio = np.where(small, 1.0 + h * h / 6.0, h / np.where(small, 1.0, np.sin(h)))
    arc = chord * ratio
    mean = arc - geom.length_offset_mm
    diff = geom.c_mm * th
    q = np.stack([mean + 0.5 * diff, mean - 0.5 * diff], -1)
    return q.reshape(*q.shape[:-2], -1)


def interp_rows(t_src: np.ndarray, values: np.ndarray, t_query: np.ndarray) -> np.ndarray:
    """Column-wise linear interpolation of (T, D) values at t_query (clamped at the ends)."""
    t_src = np.asarray(t_src, dtype=np.float64)
    tq = np.asarray(t_query, dtype=np.float64)
    idx = np.clip(np.searchsorted(t_src, tq, side="right") - 1, 0, len(t_src) - 2)
    ta, tb = t_src[idx], t_src[idx + 1]
    w = np.clip((tq - ta) / np.maximum(tb - ta, 1.0), 0.0, 1.0)
    return values[idx] + w[:, None] * (values[idx + 1] - values[idx])


def servo_filter(q: np.ndarray, dt_s: float, tau_s: float) -> np.ndarray:
    """First-order lag of a (T, D) command stream sampled every dt_s (tau 0: unchanged)."""
    if tau_s <= 0:
        return q
    from scipy.signal import lfilter  # here, not at the top: every stage's params check imports this module

    a = np.exp(-dt_s / tau_s)
    return lfilter([1 - a], [1, -a], q - q[0], axis=0) + q[0]


def _alignment_score(
    t_frames: np.ndarray,
    pos_obs: np.ndarray,
    pair_ok: np.ndarray,
    t_ref: np.ndarray,
    q_ref: np.ndarray,
    geom: Geometry,
    lag_ns: float,
    min_motion: float,
    trim: float = 0.0,
) -> float:
    """Normalised correlation of observed vs predicted frame-to-frame node displacements.

    The ``trim`` fraction of frame pairs with the largest |observed − predicted| displacement is
    left out, so slips, unmodelled jumps and the odd bad pose do not pull the peak.
    """
    q = interp_rows(t_ref, q_ref, t_frames - lag_ns)
    pred = pcc_forward(q, geom)[:, 1:, :2]  # (F, N, 2)
    d_pred = np.diff(pred, axis=0)[pair_ok]
    d_obs = np.diff(pos_obs, axis=0)[pair_ok]
    moving = np.linalg.norm(d_pred, axis=-1).max(-1) >= min_motion
    if moving.sum() < 10:
        return float("nan")
    a = d_obs[moving].reshape(int(moving.sum()), -1)
    b = d_pred[moving].reshape(a.shape)
    if trim > 0:
        r = np.linalg.norm(a - b, axis=1)
        keep = r <= np.quantile(r, 1.0 - trim)
        a, b = a[keep], b[keep]
    return float(np.sum(a * b) / np.sqrt(np.sum(a * a) * np.sum(b * b)))


def estimate_latency(
    t_frames: np.ndarray,
    poses: np.ndarray,
    usable: np.ndarray,
    t_ref: np.ndarray,
    q_ref: np.ndarray,
    geom: Geometry,
    cfg: LatencyConfig,
) -> dict:
    """Lag (ns) between a position reference (servo feedback) and the camera's timestamps, by grid search.

    ``t_frames`` are the recorded frame times, ``poses`` (F, N+1, 3) the observed node poses,
    ``usable`` the frames that passed the perception gates; ``q_ref`` are rack positions at
    ``t_ref`` (the servos' reports), so the lag found is the camera's alone. Against the command
    stream use :func:`estimate_latency_and_servo`, which models the servo lag.
    Returns {"latency_ns", "latency_ms", "score", "frames_used", "curve"}.
    """
    obs = _strided_frames(t_frames, poses, usable, cfg.max_frames)
    t_f, pos, pair_ok = obs.t_f, obs.pos, obs.pair_ok
    lo, hi = cfg.search_ms
    taus = [0.0]
    best = (-np.inf, 0.0, 0.0)
    curve: list[list[float]] = []
    for tau in taus:
        qf = q_ref
        coarse = np.arange(lo, hi + 1e-9, cfg.coarse_step_ms)
        sc = np.array([_alignment_score(t_f, pos, pair_ok, t_ref, qf, geom, lag * 1e6, cfg.min_motion_mm,
                                   cfg.trim_fraction)
                       for lag in coarse])
        curve += [[float(tau), float(c), float(s)] for c, s in zip(coarse, sc)]
        if not np.isfinite(sc).any():
            continue
        j = int(np.nanargmax(sc))
        fine = np.arange(coarse[max(j - 1, 0)], coarse[min(j + 1, len(coarse) - 1)] + 1e-9, cfg.fine_step_ms)
        sf = np.array([_alignment_score(t_f, pos, pair_ok, t_ref, qf, geom, lag * 1e6, cfg.min_motion_mm,
                                   cfg.trim_fraction)
                       for lag in fine])
        k = int(np.nanargmax(sf))
        if sf[k] > best[0]:
            best = (float(sf[k]), float(fine[k]), float(tau))
    if not np.isfinite(best[0]):
        return {"latency_ns": None, "latency_ms": None, "score": None,
                "frames_used": int(pair_ok.sum()), "curve": curve}
    score, lag_ms, _ = best
    return {
        "latency_ns": int(round(lag_ms * 1e6)),
        "latency_ms": lag_ms,
        "score": score,
        "frames_used": int(pair_ok.sum()),
        "curve": curve,
    }


def spike_mask(residual: np.ndarray, usable: np.ndarray, window: int, threshold_mm: float) -> np.ndarray:
    """Frames whose residual (F, N, 2) departs from its running median by more than the threshold.

    The residual is observed minus PCC-predicted node position; plant mismatch makes it drift
    slowly, a perception outlier makes it spike for a frame or two.
    """
    r = np.where(usable[:, None, None], residual, np.nan)
    f = r.shape[0]
    flat = r.reshape(f, -1)
    idx = np.flatnonzero(usable & np.all(np.isfinite(flat), axis=1))
    out = np.zeros(f, bool)
    if idx.size < 3:
        return out
    from scipy.ndimage import median_filter  # lazily, as lfilter in servo_filter

    med = median_filter(flat[idx], size=(max(3, window | 1), 1), mode="nearest")
    dev = np.linalg.norm((flat[idx] - med).reshape(idx.size, -1, 2), axis=-1).max(-1)
    out[idx] = dev > threshold_mm
    return out


@dataclass(frozen=True)
class JamConfig:
    """Jam/snap detection from commanded vs observed segment length (inverse PCC of the vision).

    A segment's arc length is l0 + (q_L + q_R)/2 whatever bends it (forced bending, friction and
    the other non-PCC couplings change θ, not the rack lengths), so a rack that stops or slips
    shows in the observed arc length. Only segments with a rack near its bound are judged:
    jams and snaps happen at the limits.
    """

    window_steps: int  # motion compared over this many control steps
    min_command_mm: float  # commanded change of (q_L + q_R)/2 needed to judge a window
    ratio: float  # observed/commanded length change below this is a jam
    snap_mm: float  # an unexplained one-step length change above this is a snap
    near_bound_mm: float  # only segments with a rack margin below this are judged
    pad_steps: int  # steps excluded around each detected jam/snap
    min_steps: int  # a jam must last this many steps


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index runs where mask is True."""
    m = np.concatenate([[False], mask.astype(bool), [False]])
    d = np.diff(m.astype(np.int8))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def dilate(mask: np.ndarray, pad: int) -> np.ndarray:
    if pad <= 0 or not mask.any():
        return mask.copy()
    c = np.concatenate([[0], np.cumsum(mask.astype(np.int64))])
    n = mask.size
    i = np.arange(n)
    return (c[np.minimum(i + pad + 1, n)] - c[np.maximum(i - pad, 0)]) > 0


def detect_jams(
    q_cmd: np.ndarray, q_obs: np.ndarray, obs_ok: np.ndarray, margins: np.ndarray, cfg: JamConfig
) -> tuple[np.ndarray, np.ndarray, list[dict]]:
    """Per control step: (jam (T,), snap (T,), records) from commanded vs observed segment length.

    ``q_cmd`` (T, 2N) commands; ``q_obs`` (T, 2N) racks rebuilt from the vision at the step times
    (aligned by the command-to-observation lag), ``obs_ok`` (T,) where known; ``margins`` (T, 2N)
    rack margins to the bounds. Jam: over the last ``window_steps`` a segment near a bound was
    commanded to change length by ≥ ``min_command_mm`` and moved less than ``ratio`` of it.
    Snap: a one-step observed length change ``snap_mm`` beyond the commanded one, near a bound.
    Records: kind, segment (1-based), rack (0-based index of the rack nearest its bound), step
    range and the command at the onset (for a bounds refit).
    """
    t, d = q_cmd.shape
    n = d // 2
    w = cfg.window_steps
    s_cmd = 0.5 * (q_cmd[:, 0::2] + q_cmd[:, 1::2])  # (T, N)
    s_obs = 0.5 * (q_obs[:, 0::2] + q_obs[:, 1::2])
    m2 = margins.reshape(t, n, 2)
    near = m2.min(-1) < cfg.near_bound_mm  # (T, N)
    worst_rack = 2 * np.arange(n)[None, :] + np.argmin(m2, -1)  # (T, N)
    jam_s = np.zeros((t, n), bool)
    snap_s = np.zeros((t, n), bool)
    if t > w:
        dc = s_cmd[w:] - s_cmd[:-w]
        do = s_obs[w:] - s_obs[:-w]
        ok = obs_ok[w:] & obs_ok[:-w]
        along = do * np.sign(dc)
        jam_s[w:] = ok[:, None] & near[w:] & (np.abs(dc) >= cfg.min_command_mm) & (along < cfg.ratio * np.abs(dc))
    if t > 1:
        slip = np.diff(s_obs, axis=0) - np.diff(s_cmd, axis=0)
        ok1 = obs_ok[1:] & obs_ok[:-1]
        snap_s[1:] = ok1[:, None] & near[1:] & (np.abs(slip) > cfg.snap_mm)
    recs: list[dict] = []
    jam = np.zeros(t, bool)
    snap = np.zeros(t, bool)
    for i in range(n):
        for a, b in runs(jam_s[:, i]):
            if b - a < cfg.min_steps:
                jam_s[a:b, i] = False
                continue
            onset = max(a - w // 2, 0)
            recs.append({"kind": "jam", "segment": i + 1, "rack": int(worst_rack[a, i]), "start": int(a),
                         "stop": int(b), "onset": int(onset), "q_onset": q_cmd[onset].tolist()})
        for a, b in runs(snap_s[:, i]):
            recs.append({"kind": "snap", "segment": i + 1, "rack": int(worst_rack[a, i]), "start": int(a),
                         "stop": int(b), "onset": int(a), "q_onset": q_cmd[a].tolist()})
        jam |= jam_s[:, i]
        snap |= snap_s[:, i]
    return dilate(jam, cfg.pad_steps), dilate(snap, cfg.pad_steps), recs


def observed_racks(poses_at_steps: np.ndarray, geom: Geometry) -> np.ndarray:
    """Inverse PCC of observed node poses (T, N+1, 3) → rack positions (T, 2N)."""
    return inverse_pcc(relative_local_poses(poses_at_steps), geom)


# --------------------------------------------------------------------------- latency vs servo lag


def servo_response(t_cmd: np.ndarray, q_cmd: np.ndarray, dt_s: float, tau_ms: float,
                   delay_ms: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(times, positions) of a servo following zero-order-held commands with lag τ and dead time d.

    Command k is held over [t_k, t_k + dt]; a first-order lag then reaches the exact discrete
    value ``servo_filter`` gives at t_k + dt (no approximation for piecewise-constant input), so the
    samples are placed at t_k + dt + d. With τ = 0 the servo is at q_k one period after it was sent.
    """
    q = servo_filter(q_cmd, dt_s, tau_ms / 1e3)
    return np.asarray(t_cmd, np.float64) + (dt_s + delay_ms / 1e3) * 1e9, q


def _grid(lo: float, hi: float, step: float) -> np.ndarray:
    return np.arange(lo, hi + 1e-9, step) if hi > lo else np.array([lo])


def fit_servo_lag(t_cmd: np.ndarray, q_cmd: np.ndarray, t_fb: np.ndarray, q_fb: np.ndarray, dt_s: float,
                  cfg: LatencyConfig) -> dict:
    """Servo dead time d and first-order lag τ from commands vs the servos' own position reports.

    Least squares over a (d, τ) grid of the feedback's motion (first differences, so a static
    offset such as backlash does not count) against :func:`servo_response`. No camera is
    involved, so this is the servos' lag alone. Returns servo_delay_ms, servo_tau_ms,
    servo_lag_ms (= d + τ), and the fit quality r2 (of the differences) and rms_mm (of positions).
    """
    ok = np.all(np.isfinite(q_fb), axis=1)
    t_fb, q_fb = np.asarray(t_fb, np.float64)[ok], q_fb[ok]
    if len(t_fb) < 10 or len(t_cmd) < 10:
        return {"servo_delay_ms": None, "servo_tau_ms": None, "servo_lag_ms": None, "r2": None, "rms_mm": None}
    d_obs = np.diff(q_fb, axis=0)
    sst = float(np.sum((d_obs - d_obs.mean(0)) ** 2)) or 1.0
    best = (np.inf, 0.0, 0.0)
    taus = _grid(*cfg.servo_tau_range_ms, cfg.servo_tau_step_ms)
    delays = _grid(*cfg.servo_delay_range_ms, cfg.coarse_step_ms)
    for tau in taus:
        t_pos, q_pos = servo_response(t_cmd, q_cmd, dt_s, float(tau))
        for d in delays:
            pred = interp_rows(t_pos, q_pos, t_fb - d * 1e6)
            sse = float(np.sum((np.diff(pred, axis=0) - d_obs) ** 2))
            if sse < best[0]:
                best = (sse, float(d), float(tau))
    sse, d, tau = best
    # refine d on a fine grid at the best τ
    t_pos, q_pos = servo_response(t_cmd, q_cmd, dt_s, tau)
    for dd in _grid(max(d - cfg.coarse_step_ms, cfg.servo_delay_range_ms[0]), d + cfg.coarse_step_ms,
                    cfg.fine_step_ms):
        pred = interp_rows(t_pos, q_pos, t_fb - dd * 1e6)
        e = float(np.sum((np.diff(pred, axis=0) - d_obs) ** 2))
        if e < sse:
            sse, d = e, float(dd)
    pred = interp_rows(t_pos, q_pos, t_fb - d * 1e6)
    return {"servo_delay_ms": d, "servo_tau_ms": tau, "servo_lag_ms": d + tau, "r2": 1.0 - sse / sst,
            "rms_mm": float(np.sqrt(np.mean((pred - q_fb) ** 2)))}


def _pair_terms(t_f: np.ndarray, pos: np.ndarray, pair_ok: np.ndarray, t_pos: np.ndarray, nodes: np.ndarray,
                lag_ns: float, min_motion: float, trim: float, block: np.ndarray, n_blocks: int
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """Per-block sums (a·b, a·a, b·b, |a−b|²) of observed (a) vs predicted (b) frame displacements."""
    pred = interp_rows(t_pos, nodes, t_f - lag_ns).reshape(len(t_f), -1, 2)
    d_pred = np.diff(pred, axis=0)[pair_ok]
    d_obs = np.diff(pos, axis=0)[pair_ok]
    blk = block[pair_ok]
    moving = np.linalg.norm(d_pred, axis=-1).max(-1) >= min_motion
    if int(moving.sum()) < 10:  # before the reshape: none moving (a static command) cannot reshape to (0, -1)
        z = np.zeros(n_blocks)
        return z, z, z, z, 0
    a = d_obs[moving].reshape(int(moving.sum()), -1)
    b = d_pred[moving].reshape(a.shape)
    blk = blk[moving]
    r = np.sum((a - b) ** 2, axis=1)
    if trim > 0:
        keep = r <= np.quantile(r, 1.0 - trim)
        a, b, r, blk = a[keep], b[keep], r[keep], blk[keep]

    def by(x: np.ndarray) -> np.ndarray:
        return np.bincount(blk, weights=x, minlength=n_blocks)

    return by(np.sum(a * b, 1)), by(np.sum(a * a, 1)), by(np.sum(b * b, 1)), by(r), int(a.shape[0])


@dataclass
class _Strided:
    """The evenly strided frames a latency search scores, cut into ``n_blocks`` consecutive blocks."""

    t_f: np.ndarray  # frame times (ns, float)
    pos: np.ndarray  # observed node positions (F, N, 2), NaN → 0 (such frames do not vote)
    pair_ok: np.ndarray  # frame pairs that vote: both usable and consecutive in the strided sample
    block: np.ndarray  # block index of each pair
    n_blocks: int

    def terms(self, t_pos: np.ndarray, nodes: np.ndarray, lag_ms: float,
              cfg: LatencyConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
        """:func:`_pair_terms` of these frames against predicted nodes ``lag_ms`` earlier."""
        return _pair_terms(self.t_f, self.pos, self.pair_ok, t_pos, nodes, lag_ms * 1e6, cfg.min_motion_mm,
                           cfg.trim_fraction, self.block, self.n_blocks)


def _strided_frames(t_frames: np.ndarray, poses: np.ndarray, usable: np.ndarray, max_frames: int,
                    n_blocks: int = 1) -> _Strided:
    """At most about ``max_frames`` frames, evenly strided, with the pairs that may vote (both searches use it)."""
    n_all = len(t_frames)
    stride = max(1, n_all // max(max_frames, 2))
    sel = np.arange(0, n_all, stride)
    t_f = t_frames[sel].astype(np.float64)
    pos = poses[sel, 1:, :2]
    ok = usable[sel] & np.all(np.isfinite(pos), axis=(1, 2))
    # a pair counts when both frames are usable and consecutive in the strided sample
    pair_ok = ok[1:] & ok[:-1]
    pos = np.where(np.isfinite(pos), pos, 0.0)
    block = np.minimum((np.arange(len(t_f) - 1) * n_blocks) // max(len(t_f) - 1, 1), n_blocks - 1)
    return _Strided(t_f, pos, pair_ok, block, n_blocks)


class _ServoNodes:
    """PCC node positions of the servo response to the commands, per τ (cached: the fine search revisits τ)."""

    def __init__(self, t_cmd: np.ndarray, q_cmd: np.ndarray, control_dt_s: float, geom: Geometry) -> None:
        self._args = (t_cmd, q_cmd, control_dt_s)
        self._geom = geom
        self._cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}

    def __call__(self, tau: float) -> tuple[np.ndarray, np.ndarray]:
        if tau not in self._cache:
            t_cmd, q_cmd, dt = self._args
            t_pos, q_pos = servo_response(t_cmd, q_cmd, dt, tau)
            self._cache[tau] = (t_pos, pcc_forward(q_pos, self._geom)[:, 1:, :2].reshape(len(t_pos), -1))
        return self._cache[tau]


def _coarse_grid(obs: _Strided, nodes_for: _ServoNodes, taus: np.ndarray, lags: np.ndarray,
                 cfg: LatencyConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Score (correlation), residual and per-block score over the (τ, L) grid; and the most pairs used."""
    nb = obs.n_blocks
    score = np.full((len(taus), len(lags)), np.nan)
    sse = np.full_like(score, np.nan)
    bscore = np.full((len(taus), len(lags), nb), np.nan)
    used = 0
    for i, tau in enumerate(taus):
        t_pos, nodes = nodes_for(float(tau))
        for j, lag in enumerate(lags):
            ab, aa, bb, rr, m = obs.terms(t_pos, nodes, lag, cfg)
            if m < 10:
                continue
            used = max(used, m)
            score[i, j] = ab.sum() / np.sqrt(aa.sum() * bb.sum())
            sse[i, j] = rr.sum()
            with np.errstate(invalid="ignore", divide="ignore"):
                bscore[i, j] = ab / np.sqrt(aa * bb)
    return score, sse, bscore, used


def _fine_search(obs: _Strided, nodes_for: _ServoNodes, best: tuple[float, float, float], lag0: float,
                 cfg: LatencyConfig) -> tuple[float, float, float]:
    """Refine (score, L, τ) near the coarse optimum ``best`` (found at lag ``lag0``): L on the fine step, τ around."""
    tau_best = best[2]
    fine_taus = _grid(max(tau_best - cfg.servo_tau_step_ms, cfg.servo_tau_range_ms[0]),
                      min(tau_best + cfg.servo_tau_step_ms, cfg.servo_tau_range_ms[1]),
                      max(cfg.servo_tau_step_ms / 5, cfg.fine_step_ms))
    for tau in fine_taus:
        t_pos, nodes = nodes_for(float(tau))
        for lag in _grid(max(lag0 - cfg.coarse_step_ms, cfg.search_ms[0]),
                         min(lag0 + cfg.coarse_step_ms, cfg.search_ms[1]), cfg.fine_step_ms):
            ab, aa, bb, _, m = obs.terms(t_pos, nodes, lag, cfg)
            if m >= 10:
                sc = float(ab.sum() / np.sqrt(aa.sum() * bb.sum()))
                if sc > best[0]:
                    best = (sc, float(lag), float(tau))
    return best


def _latency_uncertainty(lags: np.ndarray, sse: np.ndarray, bscore: np.ndarray,
                         used: int) -> tuple[list[float], float, float, float]:
    """How well L is pinned down: best L per block, their spread, the blocks' ±, the likelihood-ratio width."""
    blk_lat = []
    for b in range(bscore.shape[-1]):
        sb = bscore[..., b]
        if np.isfinite(sb).any():
            blk_lat.append(float(lags[np.unravel_index(int(np.nanargmax(sb)), sb.shape)[1]]))
    spread = (max(blk_lat) - min(blk_lat)) if len(blk_lat) >= 2 else float("inf")
    # the whole-session estimate's uncertainty from the blocks' scatter (robust s.d. / √blocks, ×2 ≈ 95 %)
    if len(blk_lat) >= 3:
        bl = np.asarray(blk_lat)
        block_unc = float(2.0 * 1.4826 * np.median(np.abs(bl - np.median(bl))) / np.sqrt(bl.size))
    else:
        block_unc = float("inf")
    dof = max(used * 2, 1)  # x and y of each pair: roughly independent residuals
    lr_bound = np.nanmin(sse) * (1.0 + 5.99 / dof)  # χ²₂(0.95) = 5.99: two parameters (L, τ)
    region = np.isfinite(sse) & (sse <= lr_bound)
    lr_width = float(lags[region.any(0)].max() - lags[region.any(0)].min()) if region.any() else float("inf")
    return blk_lat, spread, block_unc, lr_width


def estimate_latency_and_servo(
    t_frames: np.ndarray,
    poses: np.ndarray,
    usable: np.ndarray,
    t_cmd: np.ndarray,
    q_cmd: np.ndarray,
    geom: Geometry,
    cfg: LatencyConfig,
    control_dt_s: float,
    fps: float,
) -> dict:
    """Camera latency L and servo lag τ together, from commands vs observed motion (no feedback).

    Observed node positions at t_frame − L are compared with PCC of :func:`servo_response`
    (first-order lag τ of the zero-order-held commands) over an (L, τ) grid; the score is the
    correlation of frame-to-frame displacements. A pure servo dead time cannot be told from camera
    latency without feedback, so it is counted in L here (documented in docs/curation.md).
    How well L is pinned down is measured two ways: the spread of the best L over ``cfg.blocks``
    consecutive blocks of the session, and the width in L of the region whose residual is within
    a 95 % likelihood-ratio bound of the best. Beyond ``max_uncertainty_frames`` a warning says
    the motion does not separate latency from servo lag.
    Returns latency_ns/latency_ms, servo_tau_ms, servo_lag_ms, score, latency_uncertainty_ms,
    block_latency_ms, separable, warning (None or text), frames_used.
    """
    nb = max(1, int(cfg.blocks))
    obs = _strided_frames(t_frames, poses, usable, cfg.max_frames, nb)
    lags = _grid(*cfg.search_ms, cfg.coarse_step_ms)
    taus = _grid(*cfg.servo_tau_range_ms, cfg.servo_tau_step_ms)
    nodes_for = _ServoNodes(t_cmd, q_cmd, control_dt_s, geom)
    score, sse, bscore, used = _coarse_grid(obs, nodes_for, taus, lags, cfg)
    if not np.isfinite(score).any():
        return {"latency_ns": None, "latency_ms": None, "servo_tau_ms": None, "servo_lag_ms": None, "score": None,
                "latency_uncertainty_ms": None, "block_latency_ms": [], "separable": False,
                "warning": "too little usable motion to estimate the latency", "frames_used": int(obs.pair_ok.sum())}
    i, j = np.unravel_index(int(np.nanargmax(score)), score.shape)
    # fine search of L (and τ around the best) near the coarse optimum
    sc, lag_ms, tau_ms = _fine_search(obs, nodes_for, (float(score[i, j]), float(lags[j]), float(taus[i])),
                                      lags[j], cfg)
    blk_lat, spread, block_unc, lr_width = _latency_uncertainty(lags, sse, bscore, used)
    unc = max(block_unc, lr_width)
    separable = unc <= cfg.max_uncertainty_frames * (1e3 / fps)
    warning = None
    if not separable:
        warning = (f"latency not pinned down to {cfg.max_uncertainty_frames:g} frame by this session's motion: "
                   f"estimates across {nb} blocks span {spread:.0f} ms (±{block_unc:.0f} ms on the whole) and the "
                   f"residual allows {lr_width:.0f} ms "
                   f"of latency traded against servo lag (best {lag_ms:.1f} ms latency + {tau_ms:.0f} ms servo "
                   f"lag); record feedback.parquet or motion with speed changes to separate them")
    return {"latency_ns": int(round(lag_ms * 1e6)), "latency_ms": lag_ms, "servo_tau_ms": tau_ms,
            "servo_delay_ms": 0.0, "servo_lag_ms": tau_ms, "score": sc, "latency_uncertainty_ms": unc,
            "block_latency_ms": blk_lat, "lr_width_ms": lr_width, "separable": bool(separable), "warning": warning,
            "frames_used": int(obs.pair_ok.sum())}


# --------------------------------------------------------------------------- partial frames


@dataclass(frozen=True)
class InferConfig:
    """Inference of a node whose marker was not seen, from its neighbours and PCC geometry.

    A middle node k (both neighbours seen, with headings): the two segments between them have
    bends b_k + b_{k+1} = Δθ (measured) and arc lengths L_k, L_{k+1}; the neighbours' relative
    position gives two more equations, and the commanded lengths (servo model at the frame's
    capture time, which PCC ties to the racks whatever bends them) a prior of ``length_sd_mm``.
    Accepted only where the answer is pinned down: position s.d. of the inferred node below
    ``max_node_sd_mm`` and a fit residual below ``max_residual_mm``. The base (fixed) is the
    session's median observed base pose. A tip node, or two missing nodes in a row, stay NaN.
    """

    enabled: bool
    position_sd_mm: float  # node position noise of the vision
    length_sd_mm: float  # how far a segment's arc length may be from the commanded one
    max_node_sd_mm: float
    max_residual_mm: float
    min_base_frames: int  # frames with the base seen needed to infer a missing base
    min_length_frames: int  # fully seen frames needed to measure the length prior's bias and s.d.


def _seg_xy(b: np.ndarray, length: np.ndarray) -> np.ndarray:
    a, bb, _, _ = arc_terms(b)
    return np.stack([length * a, length * bb], -1)


def _two_segment_xy(p: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Position of node k+1 in node k−1's frame for parameters p = (b1, L1, L2), bends b1 + b2 = φ."""
    b1, l1, l2 = p[:, 0], p[:, 1], p[:, 2]
    first = _seg_xy(b1, l1)
    second = _seg_xy(phi - b1, l2)
    return first + np.einsum("fij,fj->fi", rotation(b1), second)


def _infer_resid_jac(p: np.ndarray, phi: np.ndarray, rel: np.ndarray, l1c: np.ndarray, l2c: np.ndarray,
                     w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted residuals (F, 4) of the two-segment fit and their numerical Jacobian (F, 4, 3)."""

    def resid(pp: np.ndarray) -> np.ndarray:
        xy = _two_segment_xy(pp, phi) - rel
        return np.concatenate([xy, (pp[:, 1:2] - l1c[:, None]), (pp[:, 2:3] - l2c[:, None])], 1) * w

    r0 = resid(p)
    jac = np.empty((p.shape[0], 4, 3))
    for j, h in enumerate((1e-6, 1e-4, 1e-4)):
        dp = np.zeros(3)
        dp[j] = h
        jac[:, :, j] = (resid(p + dp) - r0) / h
    return r0, jac


def length_prior(poses: np.ndarray, full: np.ndarray, lengths_cmd: np.ndarray, geom: Geometry, cfg: InferConfig
                 ) -> tuple[np.ndarray, np.ndarray, dict]:
    """Per-segment bias and s.d. of the observed arc length against the commanded one.

    Measured on the session's own fully seen frames (inverse PCC of the observed local poses):
    a segment the plant makes systematically shorter or longer than PCC's l0 + (q_L + q_R)/2
    gets its prior shifted, and one whose length scatters gets a wider prior (so its nodes are
    only inferred where the neighbours pin them down). Returns (bias (N,), sd (N,), record).
    """
    n = lengths_cmd.shape[1]
    bias, sd = np.zeros(n), np.full(n, cfg.length_sd_mm)
    if full.sum() >= cfg.min_length_frames:
        qo = inverse_pcc(relative_local_poses(poses[full]), geom)
        obs = geom.length_offset_mm + 0.5 * (qo[:, 0::2] + qo[:, 1::2])
        d = obs - lengths_cmd[full]
        bias = np.nanmedian(d, axis=0)
        sd = np.maximum(cfg.length_sd_mm, 1.4826 * np.nanmedian(np.abs(d - bias), axis=0))
    return bias, sd, {"length_bias_mm": np.round(bias, 3).tolist(), "length_sd_mm": np.round(sd, 3).tolist(),
                      "frames": int(full.sum())}


def _gauss_newton_middle(p: np.ndarray, args: tuple[np.ndarray, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Solve (b1, L1, L2) of a middle node per frame: Gauss–Newton, numerical Jacobian; (p, residual, jac)."""
    for _ in range(12):  # Gauss–Newton, numerical Jacobian (3 unknowns)
        r0, jac = _infer_resid_jac(p, *args)
        jtj = np.einsum("fri,frj->fij", jac, jac) + 1e-12 * np.eye(3)
        step = np.linalg.solve(jtj, -np.einsum("fri,fr->fi", jac, r0)[..., None])[..., 0]
        p = p + step
        if np.abs(step).max() < 1e-9:
            break
    r, jac = _infer_resid_jac(p, *args)
    return p, r, jac


def _middle_node_sd(p: np.ndarray, jac: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The inferred node's local xy and its position s.d. (largest axis), propagated from the fit's covariance."""
    with np.errstate(invalid="ignore"):
        cov = np.linalg.pinv(np.einsum("fri,frj->fij", jac, jac))
        g = np.empty((p.shape[0], 2, 2))  # ∂(node k local xy)/∂(b1, L1)
        base_xy = _seg_xy(p[:, 0], p[:, 1])
        g[:, :, 0] = (_seg_xy(p[:, 0] + 1e-6, p[:, 1]) - base_xy) / 1e-6
        g[:, :, 1] = (_seg_xy(p[:, 0], p[:, 1] + 1e-4) - base_xy) / 1e-4
        cn = np.einsum("fij,fjk,flk->fil", g, cov[:, :2, :2], g)
        sd = np.sqrt(np.maximum(np.linalg.eigvalsh(cn)[:, -1], 0.0))
    return base_xy, sd


def infer_missing_nodes(poses: np.ndarray, found: np.ndarray, lengths_cmd: np.ndarray, candidates: np.ndarray,
                        cfg: InferConfig, length_sd: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, dict]:
    """Fill missing nodes where well-posed: (poses (F, N+1, 3) copy, inferred (F, N+1) bool, counts).

    ``found`` (F, N+1) marks the nodes seen; ``lengths_cmd`` (F, N) the expected arc lengths at
    each frame's capture time (commanded, bias-corrected by :func:`length_prior`), ``length_sd``
    (N,) their s.d. (default ``cfg.length_sd_mm``); only ``candidates`` (F,) frames are touched.
    """
    out = np.array(poses, dtype=np.float64, copy=True)
    f, k1 = found.shape
    n = k1 - 1
    inferred = np.zeros_like(found)
    counts = {"base": 0, "middle": 0, "rejected_sd": 0, "rejected_residual": 0, "not_posed": 0}
    if not cfg.enabled or not candidates.any():
        return out, inferred, counts
    known = found & np.all(np.isfinite(out), axis=-1)
    # base: fixed on the table
    if known[:, 0].sum() >= cfg.min_base_frames:
        base = np.median(out[known[:, 0], 0], axis=0)
        sel = candidates & ~known[:, 0]
        out[sel, 0] = base
        inferred[sel, 0] = True
        known[sel, 0] = True
        counts["base"] = int(sel.sum())
    for k in range(1, n):
        sel = candidates & ~known[:, k] & known[:, k - 1] & known[:, k + 1]
        idx = np.flatnonzero(sel)
        if idx.size == 0:
            continue
        pa, pb = out[idx, k - 1], out[idx, k + 1]
        rel = np.einsum("fji,fj->fi", rotation(pa[:, 2]), pb[:, :2] - pa[:, :2])  # R(θa)ᵀ (pb − pa)
        phi = pb[:, 2] - pa[:, 2]
        l1c, l2c = lengths_cmd[idx, k - 1], lengths_cmd[idx, k]
        p = np.stack([phi * l1c / np.maximum(l1c + l2c, 1e-9), l1c, l2c], -1)
        sd_l = np.full(n, cfg.length_sd_mm) if length_sd is None else np.asarray(length_sd, np.float64)
        w = np.concatenate([np.full((idx.size, 2), 1 / cfg.position_sd_mm),
                            np.full((idx.size, 1), 1 / sd_l[k - 1]), np.full((idx.size, 1), 1 / sd_l[k])], 1)

        p, r, jac = _gauss_newton_middle(p, (phi, rel, l1c, l2c, w))
        base_xy, sd = _middle_node_sd(p, jac)
        res_mm = np.linalg.norm(r[:, :2], axis=1) * cfg.position_sd_mm
        good = np.isfinite(sd) & (sd <= cfg.max_node_sd_mm) & (res_mm <= cfg.max_residual_mm)
        counts["rejected_sd"] += int((~(np.isfinite(sd) & (sd <= cfg.max_node_sd_mm))).sum())
        counts["rejected_residual"] += int((np.isfinite(sd) & (sd <= cfg.max_node_sd_mm)
                                            & (res_mm > cfg.max_residual_mm)).sum())
        gi = idx[good]
        xy_world = pa[good, :2] + np.einsum("fij,fj->fi", rotation(pa[good, 2]), base_xy[good])
        out[gi, k, :2] = xy_world
        out[gi, k, 2] = pa[good, 2] + p[good, 0]
        inferred[gi, k] = True
        known[gi, k] = True
        counts["middle"] += int(good.sum())
    still = candidates & ~known.all(1)
    counts["not_posed"] = int(still.sum())
    return out, inferred, counts
