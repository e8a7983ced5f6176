"""Curation of twin sessions: SPEC outputs, bad input, raw files untouched; signal pieces."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from robot.config import camera_config, robot_config
from robot.data.babbling import BabblingConfig, ProbeConfig, generate_schedule
from robot.data.collect import make_sim_bench, record_session
from robot.data.curation import Calibration, CurateConfig, curate_session
from robot.data.curation_signals import (
    JamConfig,
    LatencyConfig,
    chain_unwrap_headings,
    detect_jams,
    estimate_latency,
    inverse_pcc,
)
from robot.data.features import node_pose_columns
from robot.kinematics import Geometry, RackBounds, local_poses, pcc_forward
from robot.session import SessionConfig, SessionError, session_meta
from tests.fixtures.params import fixture_params, fixture_root, section


def _sections() -> dict[str, Any]:
    """The params sections curation reads besides ``curate`` (the test tree)."""
    p = fixture_root()
    return {"camera": p.camera, "vision": p.vision, "difficulty": p.difficulty}


def _record(folder: Path, steps: int, seed: int, stop_after: int | None = None) -> Path:
    p = fixture_root()
    robot, camera = p.robot, p.camera
    bounds = RackBounds.from_config(robot)
    sched = generate_schedule(dataclasses.replace(section(BabblingConfig, "collect.babbling"), probe=dataclasses.replace(section(ProbeConfig, "collect.babbling.probe"), fraction=0.0)), bounds, robot.rate_limit_mm, steps,
                              np.full(10, 70.0), np.random.default_rng(seed))
    bench = make_sim_bench(p, 0, seed, False, 50.0)
    meta = session_meta(robot, camera, "sim", 50.0, {"name": "babbling"},
                        sim=bench.session_metadata()["sim"], session_id=folder.name)
    record_session(bench, folder, sched.q, meta, section(SessionConfig, "session"), stop_after=stop_after)
    return folder


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _record(tmp_path_factory.mktemp("raw") / "sim-t00", 150, 5)


@pytest.fixture(scope="module")
def calibration(session: Path) -> Calibration:
    from robot.vision import calibrate_camera

    p = fixture_root()
    return Calibration(camera=calibrate_camera([session], p.camera, p.vision).to_dict())


def _hashes(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.md5(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir()) if p.is_file()}


def test_curate_session_outputs(session: Path, calibration: Calibration, tmp_path: Path) -> None:
    before = _hashes(session)
    out = tmp_path / "cur"
    s = curate_session(session, out, dataclasses.replace(section(CurateConfig, "curate"), workers=1), calibration, **_sections(), progress=False)
    assert _hashes(session) == before, "raw files must never be modified"
    po = pd.read_parquet(out / "poses.parquet")
    frames = pd.read_parquet(session / "frames.parquet")
    n = robot_config(fixture_params()).n_segments
    assert list(po.columns) == ["frame_index", "t_ns", "t_capture_ns", *node_pose_columns(n), "kept", "reason"]
    assert len(po) == len(frames)
    np.testing.assert_array_equal(po["frame_index"], frames["frame_index"])
    assert po["t_ns"].dtype == np.int64 and po["t_capture_ns"].dtype == np.int64
    assert (po.loc[po["kept"], "reason"] == "").all() and (po.loc[~po["kept"], "reason"] != "").all()
    assert po.loc[frames["dropped"].to_numpy(), "reason"].isin(["dropped", "gap"]).all()
    cj = json.loads((out / "curation.json").read_text())
    # The twin's camera latency, found to within one frame (as test_latency_servo holds the estimator to);
    # the old bound 0-250 ms is the search range: it passed with the lag's sign flipped in the alignment.
    camera = camera_config(fixture_params())
    assert cj["latency_ms"] is not None and abs(cj["latency_ms"] - camera.latency_ms) <= 1e3 / camera.fps
    assert sum(cj["counts"].values()) == int((~po["kept"]).sum())
    assert s["frames"] == len(po)
    # perception on the twin: kept poses close to the truth shown in each frame
    from robot.data.curation_validate import validate_session

    v = validate_session(session, out)
    assert np.median(v["err_xy"]) < 1.0
    steps = pd.read_parquet(out / "steps.parquet")
    assert {"margin_min_mm", "difficulty", "excluded", "exclude_reason"} <= set(steps.columns)
    assert set(steps["difficulty"]) <= {"easy", "medium", "extreme"}


def test_killed_session_curated_up_to_last_good_row(tmp_path: Path, calibration: Calibration) -> None:
    raw = _record(tmp_path / "sim-kill", 200, 6, stop_after=120)
    assert not json.loads((raw / "session.json").read_text())["complete"]
    before = _hashes(raw)
    s = curate_session(raw, tmp_path / "cur", dataclasses.replace(section(CurateConfig, "curate"), workers=1), calibration, **_sections(), progress=False)
    assert _hashes(raw) == before
    assert not s["complete"]
    assert any("unclosed" in w for w in s["warnings"])
    po = pd.read_parquet(tmp_path / "cur" / "poses.parquet")
    assert 0 < len(po) <= 120 * 30 / 50 + 2


def test_reader_errors_name_the_file(session: Path, tmp_path: Path) -> None:
    bad = tmp_path / "sim-bad"
    shutil.copytree(session, bad)
    (bad / "commands.parquet").write_bytes(b"not parquet")
    with pytest.raises(SessionError, match="commands.parquet"):
        curate_session(bad, tmp_path / "out", dataclasses.replace(section(CurateConfig, "curate"), workers=1), Calibration(), **_sections(), progress=False)
    missing = tmp_path / "sim-missing"
    shutil.copytree(session, missing)
    (missing / "video.avi").unlink()
    with pytest.raises(SessionError, match="video"):
        curate_session(missing, tmp_path / "out2", dataclasses.replace(section(CurateConfig, "curate"), workers=1), Calibration(), **_sections(),
                       progress=False)
    assert not (tmp_path / "out" / "poses.parquet").exists()


def test_cli_curate(session: Path, tmp_path: Path) -> None:
    from robot.cli import main

    assert main(["curate", str(session), "--out", str(tmp_path / "o"), "--workers", "1", "--no-progress"]) == 0
    assert (tmp_path / "o" / "poses.parquet").exists() and (tmp_path / "o" / "curation.json").exists()
    assert main(["curate", str(tmp_path / "nope"), "--out", str(tmp_path / "o2"), "--no-progress"]) == 2


# --------------------------------------------------------------------------- signals


def test_inverse_pcc_roundtrip() -> None:
    g = Geometry.from_config(robot_config(fixture_params()))
    q = np.random.default_rng(0).uniform(20, 150, (50, 10))
    q[0, 0] = q[0, 1]  # θ = 0 exactly
    np.testing.assert_allclose(inverse_pcc(local_poses(q, g), g), q, atol=1e-6)


def test_chain_unwrap_headings() -> None:
    p = np.zeros((1, 4, 3))
    p[0, :, 2] = [0.0, 3.0, 3.0 + 2.0 - 2 * np.pi, 3.0 + 4.0 - 2 * np.pi]
    out = chain_unwrap_headings(p)
    np.testing.assert_allclose(out[0, :, 2], [0.0, 3.0, 5.0, 7.0])


def test_estimate_latency_recovers_lag() -> None:
    g = Geometry.from_config(robot_config(fixture_params()))
    rng = np.random.default_rng(1)
    t_ref = np.arange(3000, dtype=np.int64) * 20_000_000
    q = 70 + np.cumsum(rng.normal(0, 0.5, (3000, 10)), 0).clip(-50, 50)
    lag = 83_000_000
    t_f = np.arange(200_000_000, t_ref[-1], 33_333_333, dtype=np.int64)
    from robot.data.curation_signals import interp_rows

    poses = pcc_forward(interp_rows(t_ref, q, t_f - lag), g) + rng.normal(0, 0.1, (len(t_f), 6, 3))
    r = estimate_latency(t_f, poses, np.ones(len(t_f), bool), t_ref, q, g, section(LatencyConfig, "curate.latency"))
    assert abs(r["latency_ms"] - 83.0) < 3.0


def test_detect_jams_synthetic() -> None:
    t = 200
    q = np.full((t, 2), 80.0)
    q[:, 0] = 80 + 0.3 * np.arange(t)  # left rack pushed steadily
    obs = q.copy()
    obs[100:, 0] = obs[100, 0]  # ...but it stops moving at step 100 (jammed)
    margins = np.full((t, 2), 20.0)
    margins[90:, 0] = 2.0  # near its bound from step 90
    jam, snap, recs = detect_jams(q, obs, np.ones(t, bool), margins, dataclasses.replace(section(JamConfig, "curate.jams"), pad_steps=0))
    assert jam[125:].all() and not jam[:100].any()  # within one window of the stall
    assert recs and recs[0]["kind"] == "jam" and recs[0]["segment"] == 1
    # the same stall far from any bound is not a jam
    jam2, _, _ = detect_jams(q, obs, np.ones(t, bool), np.full((t, 2), 20.0), dataclasses.replace(section(JamConfig, "curate.jams"), pad_steps=0))
    assert not jam2.any()


def test_true_frame_times_read_the_capture_phase_under_either_key():
    """session.json keeps SimBench's capture effects under sim.capture (sim.bench before issue 13's rename)."""
    from robot.data.curation_validate import true_frame_pose_times

    meta = {"camera": {"fps": 30.0}, "control_hz": 50.0}
    idx = np.arange(4)
    new = true_frame_pose_times({**meta, "sim": {"capture": {"first_capture_ms": 7.0}}}, idx)
    old = true_frame_pose_times({**meta, "sim": {"bench": {"first_capture_ms": 7.0}}}, idx)
    zero = true_frame_pose_times({**meta, "sim": {"capture": {"first_capture_ms": 0.0}}}, idx)
    np.testing.assert_array_equal(new, old)
    assert new[0] == 20_000_000 and zero[0] == 0  # 7 ms phase: the first frame's pose is the 20 ms tick's
