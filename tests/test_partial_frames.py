"""Frames with missing markers (issue 16): seen nodes kept, a middle node inferred where well-posed."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from robot.config import robot_config
from robot.data.curation import Calibration, CurateConfig, curate_session
from robot.data.curation_perception import PerceptionConfig, perceive_session
from robot.data.curation_signals import InferConfig, infer_missing_nodes
from robot.data.features import node_pose_columns
from robot.kinematics import Geometry, pcc_forward, segment_bend_length
from tests.fixtures.params import fixture_params, fixture_root, section
from tests.test_curation import _record, _sections


def test_infer_missing_nodes_synthetic() -> None:
    g = Geometry.from_config(robot_config(fixture_params()))
    n = g.n_segments
    rng = np.random.default_rng(0)
    q = rng.uniform(30, 150, (300, 2 * n))
    truth = pcc_forward(q, g)
    _, lengths = segment_bend_length(q, g)
    found = np.ones((300, n + 1), bool)
    miss = rng.integers(0, n + 1, 300)
    found[np.arange(300), miss] = False
    found[:20, n - 1] = False  # two adjacent nodes missing in frames 0..19 (with node `miss`, or the tip too)
    found[:20, n] = False
    seen = truth.copy()
    seen[..., :2] += rng.normal(0, 0.3, seen[..., :2].shape)
    seen[~found] = np.nan
    out, inf, counts = infer_missing_nodes(seen, found, lengths + rng.normal(0, 1.0, lengths.shape),
                                           np.ones(300, bool), section(InferConfig, "curate.infer"))
    assert not (inf & found).any()
    assert not inf[:, n].any(), "a tip node is never inferred (one neighbour: not posed)"
    assert not inf[:20, n - 1].any()
    err = np.linalg.norm(out[inf][:, :2] - truth[inf][:, :2], axis=-1)
    assert inf.sum() > 150 and np.percentile(err, 99) < 2.5, (inf.sum(), np.percentile(err, 99))
    assert counts["not_posed"] >= 20 + int((miss[20:] == n).sum())
    assert np.isnan(out[~found & ~inf]).all()


@pytest.fixture(scope="module")
def perceived(tmp_path_factory: pytest.TempPathFactory):
    raw = _record(tmp_path_factory.mktemp("raw") / "sim-p", 150, 7)
    from robot.vision import calibrate_camera

    p = fixture_root()
    cal = Calibration(camera=calibrate_camera([raw], p.camera, p.vision).to_dict())
    perc = perceive_session(raw, cal.camera, PerceptionConfig(p.camera, p.vision, p.curate.roi_margin_px), 1, 500,
                            progress=False)
    return raw, cal, perc


def test_partial_frames_kept_or_inferred(perceived, tmp_path: Path) -> None:
    raw, cal, perc = perceived
    n = robot_config(fixture_params()).n_segments
    perc = dataclasses.replace(perc, poses=perc.poses.copy(), found=perc.found.copy())
    full = np.flatnonzero(perc.found.all(1))
    mid, tip = full[10:20], full[30:40]
    perc.found[mid, 2] = False  # a middle node: both neighbours seen
    perc.poses[mid, 2] = np.nan
    perc.found[tip, n] = False  # the tip: only one neighbour
    perc.poses[tip, n] = np.nan
    out = tmp_path / "cur"
    s = curate_session(raw, out, dataclasses.replace(section(CurateConfig, "curate"), workers=1), cal, **_sections(), perception=perc, progress=False)
    po = pd.read_parquet(out / "poses.parquet")
    sm = pd.read_parquet(out / "samples.parquet")
    rows = np.flatnonzero(~pd.read_parquet(raw / "frames.parquet")["dropped"].to_numpy())
    m_rows, t_rows = rows[mid], rows[tip]
    # tip missing: not lost, the seen nodes stay; reason partial; not kept
    assert (po.loc[t_rows, "reason"] == "partial").all() and not po.loc[t_rows, "kept"].any()
    xy = po[node_pose_columns(n)].to_numpy().reshape(-1, n + 1, 3)
    assert np.isfinite(xy[t_rows, :n]).all() and np.isnan(xy[t_rows, n]).all()
    # middle node missing: inferred (bit 2 of inferred_mask) and kept unless another gate applies
    inferred = (sm.loc[m_rows, "inferred_mask"].to_numpy() >> 2) & 1
    assert inferred.sum() >= 8
    ok = m_rows[inferred.astype(bool)]
    assert po.loc[ok, "reason"].isin(["", "jam", "snap", "beyond_bounds", "jump"]).all()
    from robot.data.curation_validate import validate_session

    v = validate_session(raw, out)
    assert np.median(v["err_xy"]) < 1.0
    cj = json.loads((out / "curation.json").read_text())
    assert cj["nodes"]["seen"] == int(perc.found.sum()) and cj["nodes"]["inferred"] >= 8
    assert cj["counts"]["partial"] >= len(tip)
    assert s["frames_partial_inferred"] >= 8
