"""Harder images (issue 16): curation's node-tag detection never sees fewer tags than plain cv2.aruco."""

from __future__ import annotations

import pytest

from benchmarks.detection_hard import compare, hard_frames
from robot.params import load_checked


@pytest.mark.slow  # ~10 s: renders and detects 12 hard frames

def test_detection_never_below_plain_cv2_aruco() -> None:
    p = load_checked()  # the live params, as the benchmark reads them
    frames, ids = hard_frames(p, 12, seed=5)
    r = compare(p, frames, ids)
    assert r["frames_ours_sees_fewer"] == 0, r
    assert r["tags_plain_sees_ours_misses"] == 0, r
    assert r["node_rate_ours"] >= r["node_rate_plain_cv2_aruco"], r
    assert r["node_rate_plain_cv2_aruco"] < 1.0, "the hard settings must actually be hard"
