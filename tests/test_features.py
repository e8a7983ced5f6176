"""Feature tables from synthetic curated sessions (PCC plant, ideal camera): schema, targets, splits."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest

from robot.config import robot_config
from robot.data.babbling import BabblingConfig, generate_schedule
from robot.data.features import (
    assign_splits,
    build_feature_tables,
    command_columns,
    feature_columns,
    features_config,
    interpolate_poses,
    node_pose_columns,
)
from robot.data.schema import input_columns, local_target_columns
from robot.kinematics import Geometry, RackBounds, local_jacobians, pcc_forward, relative_local_poses
from tests.fixtures.params import fixture_params, section

FEATURES = features_config(fixture_params())


def _geom_bounds(n: int) -> tuple[Geometry, RackBounds, float]:
    cfg = robot_config(fixture_params())
    g = Geometry.from_config(cfg)
    b = RackBounds.from_config(cfg)
    if n != cfg.n_segments:
        g = Geometry(g.c_mm[:n], g.length_offset_mm)
        b = RackBounds(b.rack_min, b.rack_max, b.f_min[:n], b.f_max[:n])
    return g, b, cfg.rate_limit_mm


def synthetic_session(n: int, steps: int, seed: int, excluded_every: int = 0) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(poses, steps) as curation writes them, for a PCC robot seen by a perfect 30 Hz camera."""
    g, b, rate = _geom_bounds(n)
    s = generate_schedule(section(BabblingConfig, "collect.babbling"), b, rate, steps, np.full(2 * n, 70.0), np.random.default_rng(seed))
    dt = 20_000_000
    t_cmd = np.arange(steps, dtype=np.int64) * dt
    st = pd.DataFrame({"step": np.arange(steps), "t_ns": t_cmd})
    for j, c in enumerate(command_columns(n)):
        st[c] = s.q[:, j]
    st["margin_min_mm"] = b.margins(s.q).min(1)
    st["difficulty"] = np.where(st["margin_min_mm"] < 5, "extreme", "easy").astype(object)
    exc = np.zeros(steps, bool)
    if excluded_every:
        exc[::excluded_every] = True
    st["excluded"] = exc
    st["exclude_reason"] = np.where(exc, "jam", "")
    # the pose at time t is PCC of the command in force (piecewise constant) — exact at frame times
    t_frames = np.arange(0, t_cmd[-1], 33_333_333, dtype=np.int64)
    k = np.clip(np.searchsorted(t_cmd, t_frames, side="right") - 1, 0, steps - 1)
    poses = pcc_forward(s.q[k], g)
    po = pd.DataFrame({"frame_index": np.arange(len(t_frames)), "t_ns": t_frames + 70_000_000,
                       "t_capture_ns": t_frames})
    flat = poses.reshape(len(t_frames), -1)
    for j, c in enumerate(node_pose_columns(n)):
        po[c] = flat[:, j]
    po["kept"] = True
    po["reason"] = ""
    return po, st


@pytest.mark.parametrize("n", [5, 3])
def test_tables_schema_and_targets(n: int) -> None:
    g, _, _ = _geom_bounds(n)
    cur = {f"s{k}": synthetic_session(n, 900, k) for k in range(5)}
    tables, stats, summary = build_feature_tables(cur, g, dataclasses.replace(FEATURES, val_fraction=0.2, test_fraction=0.2))
    for name, df in tables.items():
        assert list(df.columns) == feature_columns(n), name
        assert len(df) > 0, name
        assert np.isfinite(df[input_columns(n)].to_numpy()).all()
    tr = tables["train"]
    # inputs follow the SPEC order and the definitions
    q = tr[[f"q_{s}_{i}" for i in range(1, n + 1) for s in "LR"]].to_numpy()
    jp = local_jacobians(q, g).reshape(len(tr), -1)
    np.testing.assert_allclose(tr[[f"jphy_{i}_{k}" for i in range(1, n + 1) for k in range(6)]].to_numpy(), jp)
    # X_loc(t) from the global poses at t; targets are local differences between t and t+1
    xg = tr[[f"xg_{a}_{k}" for k in range(n + 1) for a in ("x", "y", "th")]].to_numpy().reshape(-1, n + 1, 3)
    xg1 = tr[[f"xg1_{a}_{k}" for k in range(n + 1) for a in ("x", "y", "th")]].to_numpy().reshape(-1, n + 1, 3)
    xl = relative_local_poses(xg)
    np.testing.assert_allclose(tr[[f"xloc_{a}_{i}" for i in range(1, n + 1) for a in ("x", "y", "th")]]
                               .to_numpy().reshape(-1, n, 3), xl, atol=1e-9)
    d = tr[local_target_columns(n)].to_numpy().reshape(-1, n, 3)
    np.testing.assert_allclose(d, relative_local_poses(xg1) - xl, atol=1e-9)
    # splits by session, no leakage
    seen = {s: set(df["session"]) for s, df in tables.items()}
    assert not (seen["train"] & seen["val"]) and not (seen["train"] & seen["test"]) and not (seen["val"] & seen["test"])
    assert summary["transitions"] == {s: len(tables[s]) for s in tables}
    # balancing weights: mean 1 on train, boundary states up-weighted; ones elsewhere
    assert tr["weight"].mean() == pytest.approx(1.0)
    if tr["boundary"].any() and (~tr["boundary"]).any():
        assert tr.loc[tr["boundary"], "weight"].mean() != pytest.approx(tr.loc[~tr["boundary"], "weight"].mean())
    assert (tables["val"]["weight"] == 1).all()
    assert np.array(stats["inputs"]["mean"]).shape == (n, 15)
    assert np.array(stats["targets"]["std"]).shape == (n, 3)
    json.dumps(stats)


def test_excluded_steps_and_gaps_drop_transitions() -> None:
    g, _, _ = _geom_bounds(5)
    po, st = synthetic_session(5, 600, 0, excluded_every=50)
    po.loc[100:110, "kept"] = False  # a perception gap of 11 frames
    tables, _, _ = build_feature_tables({"a": (po, st), "b": synthetic_session(5, 600, 1),
                                         "c": synthetic_session(5, 600, 2)}, g,
                                        dataclasses.replace(FEATURES, val_sessions=["b"], test_sessions=["c"]))
    tr = tables["train"]
    assert set(tr["session"]) == {"a"}
    bad = set(np.flatnonzero(st["excluded"].to_numpy()))
    for k in tr["step"]:
        assert not ({k - 1, k, k + 1, k + 2} & bad)
    t_gap0, t_gap1 = po.loc[99, "t_capture_ns"], po.loc[111, "t_capture_ns"]
    t_state = tr["t_ns"] + 20_000_000  # the state of step k is the pose at t_{k+1}
    inside = (t_state > t_gap0) & (t_state < t_gap1)
    assert not inside.any()


def test_interpolation_exact_and_gap() -> None:
    t = np.array([0, 10, 20, 40], dtype=np.int64)
    p = np.arange(4, dtype=float)[:, None, None] * np.ones((4, 2, 3))
    out, ok = interpolate_poses(t, p, np.array([5, 10, 30, 50]), max_gap_ns=15)
    assert ok.tolist() == [True, True, False, False]
    np.testing.assert_allclose(out[:2, 0, 0], [0.5, 1.0])


def test_assign_splits_pins_and_fractions() -> None:
    s = [f"s{k}" for k in range(10)]
    sp = assign_splits(s, dataclasses.replace(FEATURES, val_fraction=0.2, test_fraction=0.1, test_sessions=["s3"]))
    assert sp["s3"] == "test"
    assert sum(v == "val" for v in sp.values()) == 2 and sum(v == "test" for v in sp.values()) == 1
    assert assign_splits(s, FEATURES) == assign_splits(list(reversed(s)), FEATURES)
