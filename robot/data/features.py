"""Feature tables: one row per control-step transition t → t+1, columns of robot/data/schema.py.

Input per session: the curated folder written by :mod:`robot.data.curation` —
``poses.parquet`` (latency-corrected node poses per camera frame, ``kept`` flag) and
``steps.parquet`` (one row per control step: ``step``, ``t_ns``, the commands ``q_cmd_*``,
``excluded`` and ``exclude_reason`` (jam, snap, beyond_bounds, ...), ``margin_min_mm``,
``difficulty``).

Transitions live on **control steps** (50 Hz), not camera frames: the controller queries the
model once per control step with Δq_cmd of one step, so training on camera-frame transitions
(≈ 1.7 steps of motion each) would teach it the wrong step size. The kept camera poses are
interpolated linearly (x, y and the unwrapped θ) at the command times, in the latency-corrected
capture clock; a step whose two bracketing kept frames are farther apart than
``max_interp_gap_s`` has no pose. With q_k the command sent at τ_k, the state of step k is the
pose at τ_{k+1} (q_k has acted for one period): X_k = P(τ_{k+1}). Transition k then has
q_t = q_k, Δq_hist = q_k − q_{k−1}, X_loc from X_k, Δq_cmd = q_{k+1} − q_k, targets
ΔX_loc = X_loc(X_{k+1}) − X_loc(X_k), X_GT = X_k and X_{k+1} (global).

A transition is dropped if any of steps k−1..k+2 is excluded by curation (jam, snap, commands
beyond the controller's bounds, perception gaps) or lacks a pose. Everything is vectorised
over rows (numpy); only sessions and segments are Python loops.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from robot.config import ParamsError, from_dict
from robot.data.schema import (
    INPUT_WIDTH,
    META_COLUMNS,
    build_segment_inputs,
    global_columns,
    input_columns,
    local_target_columns,
)
from robot.kinematics import Geometry, local_jacobians, relative_local_poses

SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class BalanceConfig:
    """Boundary balancing: weight ∝ count(stratum)^−power, strata = difficulty × boundary."""

    boundary_margin_mm: float  # a state with min rack margin below this is a boundary state
    power: float  # 1: every stratum weighs the same in total; 0: uniform weights
    max_weight: float  # clip before renormalising to mean 1


@dataclass(frozen=True)
class FeaturesConfig:
    """The ``features`` section of params.yaml."""

    max_interp_gap_s: float  # bracketing kept frames farther apart than this: no pose
    val_fraction: float
    test_fraction: float
    split_seed: int
    test_sessions: list[str]  # pin sessions to test (ids)
    val_sessions: list[str]  # pin sessions to val (ids)
    std_floor: float  # normalisation std floor (constant columns, e.g. an unused rack)
    balance: BalanceConfig

    def validate(self, name: str = "features") -> None:
        if not (0 <= self.val_fraction < 1 and 0 <= self.test_fraction < 1):
            raise ParamsError(f"{name}.val_fraction/test_fraction: must lie in [0, 1)")
        if self.val_fraction + self.test_fraction >= 1:
            raise ParamsError(f"{name}: val_fraction + test_fraction must stay below 1")
        if self.max_interp_gap_s <= 0:
            raise ParamsError(f"{name}.max_interp_gap_s: must be positive")


# --------------------------------------------------------------------------- interpolation


def node_pose_columns(n_segments: int) -> list[str]:
    """poses.parquet pose columns, node-major: x_0, y_0, th_0, ..., x_N, y_N, th_N."""
    return [f"{a}_{k}" for k in range(n_segments + 1) for a in ("x", "y", "th")]


def command_columns(n_segments: int, prefix: str = "q_cmd") -> list[str]:
    return [f"{prefix}_{i}{s}" for i in range(1, n_segments + 1) for s in ("L", "R")]


def interpolate_poses(
    t_frames: np.ndarray, poses: np.ndarray, t_query: np.ndarray, max_gap_ns: int
) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation of node poses (F, K, 3) at sorted times ``t_frames`` onto ``t_query``.

    Returns (Q, K, 3) poses and a (Q,) validity mask: both bracketing frames exist and lie at
    most ``max_gap_ns`` apart. Headings must be unwrapped already (curation does it).
    """
    t_frames = np.asarray(t_frames, dtype=np.int64)
    t_query = np.asarray(t_query, dtype=np.int64)
    out = np.full((t_query.size, *poses.shape[1:]), np.nan)
    if t_frames.size < 2:
        return out, np.zeros(t_query.size, bool)
    hi = np.searchsorted(t_frames, t_query, side="left")
    exact = (hi < t_frames.size) & (t_frames[np.minimum(hi, t_frames.size - 1)] == t_query)
    hi = np.where(exact, np.minimum(hi + 1, t_frames.size - 1), hi)
    lo = hi - 1
    ok = (lo >= 0) & (hi < t_frames.size)
    lo_c, hi_c = np.clip(lo, 0, t_frames.size - 1), np.clip(hi, 0, t_frames.size - 1)
    ta, tb = t_frames[lo_c], t_frames[hi_c]
    ok &= (tb - ta) <= max_gap_ns
    ok &= (ta <= t_query) & (t_query <= tb)
    w = np.where(tb > ta, (t_query - ta) / np.maximum(tb - ta, 1), 0.0)
    out = poses[lo_c] + w[:, None, None] * (poses[hi_c] - poses[lo_c])
    ok &= np.all(np.isfinite(out), axis=(1, 2))
    out[~ok] = np.nan
    return out, ok


# --------------------------------------------------------------------------- one session


def session_transitions(
    poses: pd.DataFrame, steps: pd.DataFrame, geom: Geometry, cfg: FeaturesConfig, session: str
) -> pd.DataFrame:
    """All valid transitions of one curated session, as a schema-ordered frame (no split/weight)."""
    n = geom.n_segments
    steps = steps.sort_values("step", kind="stable").reset_index(drop=True)
    q = steps[command_columns(n)].to_numpy(np.float64)  # (T, 2N)
    t_step = steps["t_ns"].to_numpy(np.int64)
    excluded = steps["excluded"].to_numpy(bool)
    kept = poses[poses["kept"].to_numpy(bool)].sort_values("t_capture_ns", kind="stable")
    t_cap = kept["t_capture_ns"].to_numpy(np.int64)
    p = kept[node_pose_columns(n)].to_numpy(np.float64).reshape(-1, n + 1, 3)
    big_t = q.shape[0]
    if big_t < 4:
        return _empty_table(n)
    # pose at each step time τ_j; the state of step k is P(τ_{k+1})
    P_at, ok_at = interpolate_poses(t_cap, p, t_step, int(round(cfg.max_interp_gap_s * 1e9)))
    k = np.arange(1, big_t - 2)  # needs k−1 and k+2
    valid = ok_at[k + 1] & ok_at[k + 2]
    valid &= ~(excluded[k - 1] | excluded[k] | excluded[k + 1] | excluded[k + 2])
    k = k[valid]
    if k.size == 0:
        return _empty_table(n)
    q_t, q_prev, q_next = q[k], q[k - 1], q[k + 1]
    x_t, x_t1 = P_at[k + 1], P_at[k + 2]  # (B, N+1, 3) global
    xl_all = relative_local_poses(P_at)  # local poses at every step time, computed once
    xl_t, xl_t1 = xl_all[k + 1], xl_all[k + 2]
    jphy = local_jacobians(q_t, geom)  # (B, N, 3, 2)
    inputs = build_segment_inputs(q_t, q_t - q_prev, xl_t, q_next - q_t, jphy)  # (B, N, 15)
    b = k.size
    meta = pd.DataFrame({
        "session": pd.Series(np.full(b, session, dtype=object)),
        "step": steps["step"].to_numpy(np.int64)[k],
        "t_ns": t_step[k],
        "split": pd.Series(np.full(b, "", dtype=object)),
        "difficulty": pd.Series(steps["difficulty"].to_numpy(object)[k]),
        "margin_min_mm": steps["margin_min_mm"].to_numpy(np.float64)[k],
        "boundary": np.zeros(b, bool),
        "weight": np.ones(b),
    })
    # one float block (inputs, local targets, globals at t and t+1) → a single pandas block
    block = np.concatenate([inputs.reshape(b, n * INPUT_WIDTH), (xl_t1 - xl_t).reshape(b, 3 * n),
                            x_t.reshape(b, 3 * (n + 1)), x_t1.reshape(b, 3 * (n + 1))], axis=1)
    # SPEC §3: a non-finite value is never data. Curation excludes nonfinite steps already; this
    # guard makes sure no row of any feature table holds NaN/inf whatever reached it.
    fin = np.isfinite(block).all(axis=1)
    if not fin.all():
        block, meta = block[fin], meta.loc[fin].reset_index(drop=True)
    num = pd.DataFrame(block, columns=feature_columns(n)[len(META_COLUMNS):], copy=False)
    out = pd.concat([meta, num], axis=1)
    out.attrs["nonfinite_dropped"] = int((~fin).sum())
    return out


def feature_columns(n_segments: int) -> list[str]:
    """Every column of a feature table, in order: meta, inputs, local targets, globals t, t+1."""
    return (
        META_COLUMNS
        + input_columns(n_segments)
        + local_target_columns(n_segments)
        + global_columns(n_segments, False)
        + global_columns(n_segments, True)
    )


def _empty_table(n: int) -> pd.DataFrame:
    df = pd.DataFrame({c: pd.Series(dtype=np.float64) for c in feature_columns(n)})
    return df.astype({"session": object, "split": object, "difficulty": object, "step": np.int64,
                      "t_ns": np.int64, "boundary": bool})


# --------------------------------------------------------------------------- split, balance, stats


def assign_splits(sessions: list[str], cfg: FeaturesConfig) -> dict[str, str]:
    """Session → split. Pinned ids first, then a seeded shuffle by fractions (≥ 1 each if possible)."""
    sessions = sorted(set(sessions))
    out = {s: "test" for s in cfg.test_sessions if s in sessions}
    out.update({s: "val" for s in cfg.val_sessions if s in sessions and s not in out})
    free = [s for s in sessions if s not in out]
    rng = np.random.default_rng(cfg.split_seed)
    free = [free[i] for i in rng.permutation(len(free))]
    n = len(sessions)
    n_test = max(0, round(cfg.test_fraction * n) - sum(v == "test" for v in out.values()))
    n_val = max(0, round(cfg.val_fraction * n) - sum(v == "val" for v in out.values()))
    if n >= 3:  # keep every split non-empty when there are enough sessions
        n_test = max(n_test, 0 if "test" in out.values() else 1 if cfg.test_fraction > 0 else 0)
        n_val = max(n_val, 0 if "val" in out.values() else 1 if cfg.val_fraction > 0 else 0)
    n_test = min(n_test, max(0, len(free) - 1))
    n_val = min(n_val, max(0, len(free) - 1 - n_test))
    for j, s in enumerate(free):
        out[s] = "test" if j < n_test else "val" if j < n_test + n_val else "train"
    return out


def balance_weights(difficulty: np.ndarray, boundary: np.ndarray, cfg: BalanceConfig) -> np.ndarray:
    """Per-row weights ∝ count(stratum)^−power over strata difficulty × boundary, mean 1."""
    if difficulty.size == 0:
        return np.ones(0)
    dcode, uniq = pd.factorize(difficulty)
    codes = 2 * dcode + boundary.astype(np.int64)
    counts = np.bincount(codes, minlength=2 * len(uniq)).astype(np.float64)
    w = counts[codes] ** (-cfg.power)
    w = w / w.mean()
    w = np.minimum(w, cfg.max_weight)
    return w / w.mean()


def normalisation_stats(train: pd.DataFrame, n_segments: int, std_floor: float) -> dict[str, Any]:
    """Mean/std per segment of the 15 inputs and the 3 local targets over the training split."""
    x = train[input_columns(n_segments)].to_numpy(np.float64).reshape(-1, n_segments, INPUT_WIDTH)
    y = train[local_target_columns(n_segments)].to_numpy(np.float64).reshape(-1, n_segments, 3)

    def ms(a: np.ndarray) -> tuple[list, list]:
        if a.shape[0] == 0:
            return np.zeros(a.shape[1:]).tolist(), np.ones(a.shape[1:]).tolist()
        return a.mean(0).tolist(), np.maximum(a.std(0), std_floor).tolist()

    xm, xs = ms(x)
    ym, ys = ms(y)
    return {
        "n_segments": n_segments,
        "rows": int(x.shape[0]),
        "input_names": [c.replace("_1", "", 1) for c in input_columns(n_segments)[:INPUT_WIDTH]],
        "target_names": ["dxloc_x", "dxloc_y", "dxloc_th"],
        "inputs": {"mean": xm, "std": xs},  # (N, 15), segment-major
        "targets": {"mean": ym, "std": ys},  # (N, 3)
    }


def build_feature_tables(
    curated: dict[str, tuple[pd.DataFrame, pd.DataFrame]], geom: Geometry, cfg: FeaturesConfig
) -> tuple[dict[str, pd.DataFrame], dict[str, Any], dict[str, Any]]:
    """Sessions {id: (poses, steps)} → ({split: table}, stats, summary)."""
    n = geom.n_segments
    splits = assign_splits(list(curated), cfg)
    parts: dict[str, list[pd.DataFrame]] = {s: [] for s in SPLITS}
    per_session: dict[str, Any] = {}
    for sid in sorted(curated):
        poses, steps = curated[sid]
        df = session_transitions(poses, steps, geom, cfg, sid)
        df["split"] = splits[sid]
        df["boundary"] = df["margin_min_mm"].to_numpy(np.float64) < cfg.balance.boundary_margin_mm
        per_session[sid] = {"split": splits[sid], "steps": int(len(steps)), "transitions": int(len(df)),
                            "nonfinite_dropped": int(df.attrs.get("nonfinite_dropped", 0))}
        parts[splits[sid]].append(df)
    tables = {s: (pd.concat(v, ignore_index=True) if v else _empty_table(n)) for s, v in parts.items()}
    for s, df in tables.items():
        w = balance_weights(df["difficulty"].to_numpy(), df["boundary"].to_numpy(), cfg.balance)
        df["weight"] = w if s == "train" else np.ones(len(df))
    stats = normalisation_stats(tables["train"], n, cfg.std_floor)
    summary = {
        "transitions": {s: int(len(tables[s])) for s in SPLITS},
        "sessions": per_session,
        "split_of_session": splits,
        "difficulty_counts": {
            s: {str(k): int(v) for k, v in tables[s]["difficulty"].value_counts().items()} for s in SPLITS
        },
        "boundary_fraction": {
            s: float(tables[s]["boundary"].mean()) if len(tables[s]) else 0.0 for s in SPLITS
        },
    }
    return tables, stats, summary


def read_curated(folder: str | Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(poses, steps) of one curated session folder."""
    folder = Path(folder)
    return pd.read_parquet(folder / "poses.parquet"), pd.read_parquet(folder / "steps.parquet")


def features_config(params: dict[str, Any]) -> FeaturesConfig:
    """``features:`` with the boundary threshold taken from ``curate.boundary_margin_mm``: the states
    curation labels "boundary" are the ones balanced (one knob, not two that can disagree)."""
    node = params.get("features")
    if not isinstance(node, dict):
        raise ParamsError("features: missing section")
    balance = node.get("balance") or {}
    if "boundary_margin_mm" in balance:
        raise ParamsError("features.balance.boundary_margin_mm: not a features key any more, balancing uses "
                          "curate.boundary_margin_mm")
    margin = (params.get("curate") or {}).get("boundary_margin_mm")
    if margin is None:
        raise ParamsError("curate.boundary_margin_mm: missing key (the boundary threshold features balances on)")
    return from_dict(FeaturesConfig, {**node, "balance": {**balance, "boundary_margin_mm": margin}}, "features")
