"""Rack bounds refitted from jam/snap points (the ``calibrate`` stage; SPEC §5).

Sources of jam points, one table (:data:`POINT_COLUMNS`): the events the bench/twin logged in
``events.jsonl`` (kind ``jam``/``snap`` with ``details.segment`` and ``details.q_servo_mm`` =
[q_L, q_R] where the rack stalled; :func:`jam_points_from_sessions`), and jams that curation
detects from command vs motion (any table with ``segment``, ``q_L``, ``q_R``; concatenate).

Each point is attributed to the bound that binds there under the bounds in force (the
smallest of f_max(q_R) − q_L, q_L − f_min(q_R) and the rack limits); rack-limit points are
counted but not fitted. Per segment and side, a correction polynomial d(q_R) is fitted to
q_L − f_prior(q_R) (full ``bounds_degree`` with enough points over a wide enough q_R span,
else an offset only; no points: the prior bound stays), with one round of MAD outlier
rejection; the refitted bound is f_prior + d, in ascending coefficients (numpy.polynomial).
Jam points lie up to one servo step inside the true boundary (the servo stops at its last
position before the limit), so the fit is biased inward by about half a step.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from numpy.polynomial import polynomial as P

POINT_COLUMNS = ["session", "t_ns", "kind", "segment", "q_L", "q_R", "source"]


@dataclass(frozen=True)
class BoundsFitConfig:
    """The bounds part of the ``calibrate:`` section."""

    bounds_degree: int
    bounds_min_points: int
    bounds_min_span_mm: float
    bounds_event_kinds: list[str]
    bounds_recent_sessions: int
    bounds_outlier_mad: float
    bounds_drop_after_snap: bool  # a snap leaves a lasting servo-vs-rack offset: later points are biased


@dataclass(frozen=True, kw_only=True)
class CalibrateConfig(BoundsFitConfig):
    """``calibrate:`` section of params.yaml: where to read and write, plus the bounds fit (its own fields)."""

    raw_dir: str
    out_dir: str


def drop_after_snap(points: pd.DataFrame) -> pd.DataFrame:
    """Keep, per (session, segment), the points up to and including the first snap.

    A snap slips the rack against its servo for the rest of the session, so later servo
    readings no longer say where the rack is.
    """
    if len(points) == 0:
        return points
    pts = points.sort_values(["session", "segment", "t_ns"], kind="stable")
    snap_t = pts[pts["kind"] == "snap"].groupby(["session", "segment"])["t_ns"].min()
    first = pts.set_index(["session", "segment"]).index.map(lambda k: snap_t.get(k, np.iinfo(np.int64).max))
    return pts[pts["t_ns"].to_numpy() <= np.asarray(first, dtype=np.int64)].reset_index(drop=True)


def _q_of(details: dict[str, Any]) -> tuple[float, float] | None:
    for key in ("q_servo_mm", "q_mm", "q", "q_meas_mm", "q_cmd_mm"):
        v = details.get(key)
        if isinstance(v, (list, tuple)) and len(v) == 2:
            return float(v[0]), float(v[1])
    if "q_L" in details and "q_R" in details:
        return float(details["q_L"]), float(details["q_R"])
    return None


def jam_points_from_events(events: pd.DataFrame, session: str = "", kinds: Iterable[str] = ("jam", "snap")
                           ) -> pd.DataFrame:
    """Jam points of one session's events table (t_ns, kind, details)."""
    kinds = set(kinds)
    rows = []
    for t, kind, det in zip(events["t_ns"], events["kind"], events["details"]):
        if kind not in kinds or not isinstance(det, dict) or "segment" not in det:
            continue
        q = _q_of(det)
        if q is None:
            continue
        rows.append({"session": session, "t_ns": int(t), "kind": kind, "segment": int(det["segment"]),
                     "q_L": q[0], "q_R": q[1], "source": "events"})
    return pd.DataFrame(rows, columns=POINT_COLUMNS)


def jam_points_from_sessions(sessions: Iterable[Any], kinds: Iterable[str] = ("jam", "snap")) -> pd.DataFrame:
    """Concatenated jam points of sessions (robot.session.Session objects)."""
    parts = [jam_points_from_events(s.events, s.id, kinds) for s in sessions]
    parts = [p for p in parts if len(p)]
    return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(columns=POINT_COLUMNS)


def _coeffs(b: Any) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """(f_min, f_max) coefficient lists of a RackBounds, BoundsConfig, BoundsFit or dict."""
    if isinstance(b, Mapping):
        b = b.get("bounds", b)
        fmin, fmax = b["f_min"], b["f_max"]
    else:
        fmin, fmax = b.f_min, b.f_max
    return [np.asarray(c, float) for c in fmin], [np.asarray(c, float) for c in fmax]


def classify_points(points: pd.DataFrame, prior: Any, rack_min: float, rack_max: float) -> np.ndarray:
    """"max", "min" or "rack": which bound binds at each point under ``prior``."""
    fmin, fmax = _coeffs(prior)
    out = np.empty(len(points), dtype=object)
    for j, (seg, ql, qr) in enumerate(zip(points["segment"], points["q_L"], points["q_R"])):
        i = int(seg) - 1
        d = {
            "max": P.polyval(qr, fmax[i]) - ql,
            "min": ql - P.polyval(qr, fmin[i]),
            "rack": min(ql - rack_min, rack_max - ql, qr - rack_min, rack_max - qr),
        }
        out[j] = min(d, key=d.get)
    return out


@dataclass
class BoundsFit:
    """Refitted f_min/f_max (ascending coefficients per segment) and how each was obtained."""

    f_min: list[list[float]]
    f_max: list[list[float]]
    fits: list[dict[str, Any]]  # one per (segment, side): mode, n_points, n_outliers, residual_rms_mm, q_r_range
    rack_limit_points: int = 0
    points_used: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {"f_min": self.f_min, "f_max": self.f_max, "fits": self.fits,
                "rack_limit_points": self.rack_limit_points, "points_used": self.points_used}

    def probed_ranges(self) -> dict[tuple[int, str], tuple[float, float]]:
        """{(segment, side): (q_R lo, q_R hi)} of the refitted bounds (for :func:`bounds_rms`)."""
        return {(f["segment"], f["side"]): tuple(f["q_r_range"]) for f in self.fits if f["n_points"] > 0}


def _pad(c: np.ndarray, n: int) -> np.ndarray:
    out = np.zeros(max(n, len(c)))
    out[: len(c)] = c
    return out


def fit_bounds(points: pd.DataFrame, prior: Any, rack_min: float, rack_max: float,
               cfg: BoundsFitConfig) -> BoundsFit:
    """Refit every f_min/f_max of ``prior`` from jam points (see the module docstring)."""
    if cfg.bounds_drop_after_snap:
        points = drop_after_snap(points)
    fmin, fmax = _coeffs(prior)
    n_seg = len(fmin)
    side = classify_points(points, prior, rack_min, rack_max) if len(points) else np.array([], object)
    new = {"min": [c.copy() for c in fmin], "max": [c.copy() for c in fmax]}
    fits = []
    for i in range(n_seg):
        for s in ("min", "max"):
            sel = (points["segment"].to_numpy() == i + 1) & (side == s) if len(points) else np.array([], bool)
            qr = points["q_R"].to_numpy(float)[sel] if len(points) else np.array([])
            ql = points["q_L"].to_numpy(float)[sel] if len(points) else np.array([])
            prior_c = (fmin if s == "min" else fmax)[i]
            rec: dict[str, Any] = {"segment": i + 1, "side": s, "n_points": int(len(qr)), "n_outliers": 0}
            if len(qr) == 0:
                rec.update(mode="prior", residual_rms_mm=None, q_r_range=None)
                fits.append(rec)
                continue
            y = ql - P.polyval(qr, prior_c)
            span = float(qr.max() - qr.min())
            deg = cfg.bounds_degree if (len(qr) >= cfg.bounds_min_points and span >= cfg.bounds_min_span_mm) else 0
            keep = np.ones(len(qr), bool)
            for _ in range(2):
                corr = P.polyfit(qr[keep], y[keep], deg) if deg > 0 else np.array([np.median(y[keep])])
                res = y - P.polyval(qr, corr)
                mad = 1.4826 * np.median(np.abs(res[keep] - np.median(res[keep])))
                keep_new = np.abs(res) <= max(cfg.bounds_outlier_mad * mad, 0.25)
                if keep_new.sum() < max(deg + 1, 1) or np.array_equal(keep_new, keep):
                    break
                keep = keep_new
            corr = P.polyfit(qr[keep], y[keep], deg) if deg > 0 else np.array([np.mean(y[keep])])
            res = y[keep] - P.polyval(qr[keep], corr)
            width = max(len(prior_c), len(corr))
            new[s][i] = _pad(prior_c, width) + _pad(corr, width)
            rec.update(mode="full" if deg > 0 else "offset", degree=int(deg), n_outliers=int((~keep).sum()),
                       residual_rms_mm=float(np.sqrt(np.mean(res**2))), q_r_range=[float(qr.min()), float(qr.max())],
                       correction=[float(v) for v in corr])
            fits.append(rec)
    rack_pts = int(np.sum(side == "rack")) if len(side) else 0
    return BoundsFit([c.tolist() for c in new["min"]], [c.tolist() for c in new["max"]], fits, rack_pts,
                     int(len(points)))


def bounds_rms(
    fitted: Any,
    true_coeffs: Any,
    q_r_range: tuple[float, float] | Mapping[tuple[int, str], tuple[float, float]],
    n_grid: int = 201,
) -> float:
    """RMS (mm) of fitted − true bound over q_R, pooled over segments and sides.

    ``fitted``/``true_coeffs``: anything with f_min/f_max (BoundsFit, RackBounds, BoundsConfig,
    or a dict). ``q_r_range``: one (lo, hi) for every bound, or {(segment, side): (lo, hi)} for
    the probed ones only (e.g. :meth:`BoundsFit.probed_ranges`); bounds without a range are skipped.
    """
    fmin, fmax = _coeffs(fitted)
    tmin, tmax = _coeffs(true_coeffs)
    sq: list[np.ndarray] = []
    for i in range(len(fmin)):
        for s, f, t in (("min", fmin[i], tmin[i]), ("max", fmax[i], tmax[i])):
            if isinstance(q_r_range, Mapping):
                rng = q_r_range.get((i + 1, s))
                if rng is None:
                    continue
            else:
                rng = q_r_range
            q = np.linspace(float(rng[0]), float(rng[1]), n_grid)
            sq.append((P.polyval(q, f) - P.polyval(q, t)) ** 2)
    if not sq:
        return float("nan")
    return float(np.sqrt(np.mean(np.concatenate(sq))))


def twin_jam_boundary(meta: dict[str, Any]) -> dict[str, list[list[float]]]:
    """The twin's hidden jam boundary of one sim session (for validation only, never for fitting).

    The plant (robot/sim/plant.py, E7) jams segment i's left rack where its margin to the bounds
    in force falls below −jam_offset[2i] (``sim.session_draw.jam_offset_mm``), i.e. at
    q_L = f_max_i(q_R) + offset and q_L = f_min_i(q_R) − offset.
    """
    draw = (meta.get("sim") or {}).get("session_draw") or {}
    if "jam_offset_mm" not in draw:
        raise ValueError("session.json has no sim.session_draw.jam_offset_mm (not a twin session?)")
    off = np.asarray(draw["jam_offset_mm"], float)
    fmin, fmax = _coeffs(meta["robot"]["bounds"])

    def shifted(c: np.ndarray, d: float) -> list[float]:
        c = _pad(c, 1)
        c[0] += d
        return c.tolist()

    return {"f_min": [shifted(c, -o) for c, o in zip(fmin, off[0::2])],
            "f_max": [shifted(c, o) for c, o in zip(fmax, off[0::2])]}
