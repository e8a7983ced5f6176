"""robot.session: round trip, crash safety (SIGKILL), and every bad input named in issue 4."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from robot.config import camera_config, robot_config
from robot.session import SCHEMA, SessionConfig, SessionError, SessionWriter, read_session, session_meta
from robot.session.format import columns_for
from robot.types import Event, Frame
from tests.fixtures.params import fixture_params, section

SESSION_CFG = section(SessionConfig, "session")

W, H = 160, 96  # small frames keep the tests fast


def _meta(n_segments: int = 3) -> dict:
    import dataclasses

    p = fixture_params()
    rc = robot_config(p)
    rc = dataclasses.replace(rc, n_segments=n_segments, c_mm=rc.c_mm[:n_segments],
                             bounds=dataclasses.replace(rc.bounds, f_min=rc.bounds.f_min[:n_segments],
                                                        f_max=rc.bounds.f_max[:n_segments]))
    cc = dataclasses.replace(camera_config(p), width=W, height=H, node_tag_ids=list(range(n_segments + 1)))
    return session_meta(rc, cc, "sim", 50.0, {"name": "test"}, sim={"seed": 3})


def _image(k: int) -> np.ndarray:
    img = np.full((H, W), 40, np.uint8)
    cv2.putText(img, str(k), (10, 60), cv2.FONT_HERSHEY_SIMPLEX, 1.5, 230, 3)
    return img


def _record(folder: Path, steps: int = 50, n: int = 3, drop: tuple[int, ...] = (7, 8), cfg=None) -> dict:
    cfg = cfg or SESSION_CFG
    rng = np.random.default_rng(0)
    rows = {"cmd": [], "fb": [], "truth": []}
    with SessionWriter(folder, _meta(n), cfg) as w:
        w.write_event(Event(0, "start", {"policy": "test"}))
        for k in range(steps):
            t = 1_000_000_000 + k * 20_000_000
            q = rng.uniform(10, 160, 2 * n)
            w.write_command(t, k, q)
            w.write_feedback(t + 1000, q - 0.1)
            p = rng.normal(size=(n + 1, 3))
            w.write_truth(t, k, p)
            rows["cmd"].append(q)
            rows["fb"].append(q - 0.1)
            rows["truth"].append(p)
            if k % 2 == 0 and (k // 2) not in drop:
                w.write_frame(Frame(_image(k // 2), t + 5_000_000, k // 2))
            if k == 30:
                w.write_event(Event(t, "jam", {"segment": 2, "q_servo_mm": [120.0, 40.0]}))
        w.write_event(Event(t + 1, "stop", {}))
    return rows


def _hash(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


@pytest.fixture(scope="module")
def good(tmp_path_factory) -> tuple[Path, dict]:
    folder = tmp_path_factory.mktemp("sessions") / "good"
    rows = _record(folder)
    return folder, rows


def _copy(good: tuple[Path, dict], tmp_path: Path) -> Path:
    dst = tmp_path / "s"
    shutil.copytree(good[0], dst)
    return dst


# ----------------------------------------------------------------------------- round trip


def test_round_trip_exact(good):
    folder, rows = good
    before = _hash(folder)
    s = read_session(folder)
    assert s.complete and s.warnings == []
    assert sorted(p.name for p in folder.iterdir()) == sorted(
        ["session.json", "video.avi", "frames.parquet", "commands.parquet", "feedback.parquet", "truth.parquet",
         "events.jsonl"])
    assert s.meta["schema"] == SCHEMA and s.meta["complete"] is True
    assert list(s.commands.columns) == columns_for("commands", 3)
    np.testing.assert_array_equal(s.commands.iloc[:, 2:].to_numpy(), np.array(rows["cmd"]))  # exact float64
    np.testing.assert_array_equal(s.feedback.iloc[:, 1:].to_numpy(), np.array(rows["fb"]))
    np.testing.assert_array_equal(s.truth.iloc[:, 2:].to_numpy(), np.array(rows["truth"]).reshape(50, -1))
    assert s.commands["t_ns"].dtype == np.int64 and s.frames["dropped"].dtype == bool
    # frame table: 25 slots, 7 and 8 dropped, t_ns of dropped slots interpolated
    f = s.frames
    assert f["frame_index"].tolist() == list(range(25))
    assert f.loc[f.dropped, "frame_index"].tolist() == [7, 8]
    assert f["t_ns"].is_monotonic_increasing
    assert f.loc[7, "t_ns"] == f.loc[6, "t_ns"] + 40_000_000
    got = list(s.iter_video())
    assert [i for i, _ in got] == [i for i in range(25) if i not in (7, 8)]
    assert got[0][1].shape == (H, W) and got[0][1].dtype == np.uint8
    assert np.abs(got[3][1].astype(int) - _image(3)).mean() < 3  # the right picture, JPEG-close
    assert s.events["kind"].tolist() == ["start", "jam", "stop"]
    assert s.events["details"][1]["q_servo_mm"] == [120.0, 40.0]
    assert _hash(folder) == before


def test_opencv_reads_the_closed_video(good):
    cap = cv2.VideoCapture(str(good[0] / "video.avi"))
    assert cap.isOpened()
    n = 0
    while True:
        ok, img = cap.read()
        if not ok:
            break
        n += 1
    assert n == 23
    assert abs(cap.get(cv2.CAP_PROP_FPS) - 30.0) < 1e-6


def test_iter_video_slicing(good):
    s = read_session(good[0])
    idx = [i for i, _ in s.iter_video(step=5)]
    assert idx == [0, 5, 12, 17, 22]  # every 5th non-dropped row (7, 8 dropped)


def test_other_codec_round_trip(tmp_path):
    _record(tmp_path / "ffv1", steps=20, cfg=dataclasses.replace(section(SessionConfig, "session"), video_codec="FFV1"))
    s = read_session(tmp_path / "ffv1")
    frames = list(s.iter_video())
    assert len(frames) == int((~s.frames.dropped).sum()) == 10 - 2
    assert np.array_equal(frames[0][1], _image(0))  # lossless


def test_writer_rejects_bad_rows(tmp_path):
    with SessionWriter(tmp_path / "x", _meta(), SESSION_CFG) as w:
        w.write_command(10, 0, np.zeros(6))
        with pytest.raises(ValueError, match="back in time"):
            w.write_command(5, 1, np.zeros(6))
        with pytest.raises(TypeError, match="int"):
            w.write_command(float("nan"), 1, np.zeros(6))
        with pytest.raises(ValueError, match="6 rack values"):
            w.write_command(20, 1, np.zeros(4))
        w.write_frame(Frame(_image(0), 100, 0))
        w.write_frame(Frame(_image(0), 100, 0))  # duplicate slot: ignored and counted
        assert w.duplicate_frames == 1
    with pytest.raises(FileExistsError):
        SessionWriter(tmp_path / "x", _meta(), SESSION_CFG)


def test_exception_leaves_a_readable_unclosed_session(tmp_path):
    with pytest.raises(RuntimeError):
        with SessionWriter(tmp_path / "e", _meta(), SESSION_CFG) as w:
            for k in range(10):
                w.write_command(k * 20_000_000, k, np.full(6, 10.0 + k))
                w.write_frame(Frame(_image(k), k * 20_000_000 + 1, k))
            raise RuntimeError("boom")
    s = read_session(tmp_path / "e")
    assert not s.complete and s.meta["complete"] is False
    assert len(s.commands) == 10 and len(s.frames) == 10
    assert "unclosed session" in s.warnings[0]
    assert len(list(s.iter_video())) == 10


# ----------------------------------------------------------------------------- SIGKILL

_CHILD = textwrap.dedent(
    """
    import sys, numpy as np
    from pathlib import Path
    from robot.types import Event, Frame
    sys.path.insert(0, {tests!r})
    from test_session import _meta, _image, SESSION_CFG
    from robot.session import SessionWriter
    w = SessionWriter(Path({folder!r}), _meta(), SESSION_CFG)
    w.write_event(Event(0, "start", {{}}))
    k = 0
    while True:
        t = k * 20_000_000
        w.write_command(t, k, np.full(6, 10.0 + k * 0.01))
        if k % 2 == 0:
            w.write_frame(Frame(_image(k // 2), t + 1, k // 2))
        print(t, flush=True)
        k += 1
    """
)


def test_sigkill_mid_recording_loses_at_most_one_second(tmp_path):
    folder = tmp_path / "killed"
    code = _CHILD.format(tests=str(Path(__file__).parent), folder=str(folder))
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    t_last = 0
    deadline = time.monotonic() + 300  # only bounds a hung child; a starved one (nice 19 beside a repro) needs > 60 s
    try:
        for line in proc.stdout:  # recorded time runs far faster than wall time here
            t_last = int(line)
            if t_last >= 4_300_000_000 or time.monotonic() > deadline:
                break
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    assert t_last >= 4_300_000_000
    before = _hash(folder)
    s = read_session(folder)
    assert not s.complete
    assert any("unclosed session" in w for w in s.warnings)
    t_cmd = int(s.commands["t_ns"].iloc[-1])
    assert t_last - t_cmd <= 1_000_000_000 + 20_000_000  # ≤ 1 s (+ the row in flight) of recorded time
    assert t_last - int(s.frames["t_ns"].iloc[-1]) <= 1_000_000_000 + 40_000_000
    np.testing.assert_allclose(s.commands["q_cmd_1L"], 10.0 + s.commands["step"] * 0.01)  # every kept row is right
    frames = list(s.iter_video())
    assert len(frames) == len(s.frames) >= 90  # the table was cut to the frames the video holds
    assert np.abs(frames[-1][1].astype(int) - _image(frames[-1][0])).mean() < 3
    assert _hash(folder) == before  # the reader modifies nothing


# ----------------------------------------------------------------------------- bad input


def _rewrite_parquet(path: Path, df: pd.DataFrame) -> None:
    df.to_parquet(path, index=False)


def _expect(folder: Path, *fragments: str) -> SessionError:
    before = _hash(folder)
    with pytest.raises(SessionError) as e:
        read_session(folder)
    for frag in fragments:
        assert frag in str(e.value), str(e.value)
    assert _hash(folder) == before
    return e.value


def test_truncated_video(good, tmp_path):
    s = _copy(good, tmp_path)
    v = s / "video.avi"
    data = v.read_bytes()
    v.write_bytes(data[: len(data) // 2])
    _expect(s, "video.avi", "truncated")


def test_unreadable_video(good, tmp_path):
    s = _copy(good, tmp_path)
    (s / "video.avi").write_bytes(b"\x00garbage" * 1000)
    _expect(s, "video.avi", "unreadable")


def _zero_jpeg(video: Path, j: int) -> None:
    """Destroy the JPEG header of the ``j``-th frame chunk of an MJPEG AVI (a disk or recorder fault)."""
    data = bytearray(video.read_bytes())
    i = -1
    for _ in range(j + 1):
        i = data.find(b"00dc", i + 1)
    data[i + 8 : i + 208] = b"\x00" * 200
    video.write_bytes(bytes(data))


def test_corrupt_jpeg_in_video_costs_that_frame_only(good, tmp_path):
    """Issue 29 §4: one bad JPEG is one unreadable frame (a warning naming it), not a lost session."""
    s = _copy(good, tmp_path)
    _zero_jpeg(s / "video.avi", 0)
    sess = read_session(s)
    assert any("frame 0 is not a decodable JPEG" in w for w in sess.warnings)
    kept = int((~sess.frames["dropped"]).sum())
    assert len(list(sess.iter_video())) == kept - 1 and sess.unreadable_frames == {0}
    frames = list(sess.iter_video(unreadable="none"))
    assert len(frames) == kept and frames[0][1] is None and frames[1][1] is not None
    with pytest.raises(SessionError, match="frame 0 .* not a decodable JPEG"):
        list(sess.iter_video(unreadable="raise"))


def test_every_sampled_jpeg_corrupt_is_a_corrupt_video(good, tmp_path):
    s = _copy(good, tmp_path)
    n = int((~pd.read_parquet(s / "frames.parquet")["dropped"]).sum())
    for j in sorted({0, n // 2, n - 1}):
        _zero_jpeg(s / "video.avi", j)
    _expect(s, "video.avi", "corrupt video")


def test_frame_table_longer_than_video(good, tmp_path):
    s = _copy(good, tmp_path)
    f = pd.read_parquet(s / "frames.parquet")
    extra = pd.DataFrame({"frame_index": [25], "t_ns": [f.t_ns.iloc[-1] + 33_000_000], "dropped": [False]})
    _rewrite_parquet(s / "frames.parquet", pd.concat([f, extra], ignore_index=True))
    _expect(s, "frames.parquet", "longer than the video", "24 non-dropped rows vs 23 frames")


def test_frame_table_shorter_than_video(good, tmp_path):
    s = _copy(good, tmp_path)
    f = pd.read_parquet(s / "frames.parquet")
    _rewrite_parquet(s / "frames.parquet", f.iloc[:-1])
    _expect(s, "frames.parquet", "shorter than the video", "22 non-dropped rows vs 23 frames")


def test_nan_timestamp(good, tmp_path):
    s = _copy(good, tmp_path)
    f = pd.read_parquet(s / "frames.parquet")
    f["t_ns"] = f["t_ns"].astype(float)
    f.loc[4, "t_ns"] = np.nan
    _rewrite_parquet(s / "frames.parquet", f)
    _expect(s, "frames.parquet", "row 4", "'t_ns'", "NaN")


def test_out_of_order_timestamp(good, tmp_path):
    s = _copy(good, tmp_path)
    c = pd.read_parquet(s / "commands.parquet")
    c.loc[10, "t_ns"] = c.loc[9, "t_ns"] - 1
    _rewrite_parquet(s / "commands.parquet", c)
    _expect(s, "commands.parquet", "row 10", "'t_ns'", "out of order")


def test_out_of_order_event(good, tmp_path):
    s = _copy(good, tmp_path)
    lines = (s / "events.jsonl").read_text().splitlines()
    ev = json.loads(lines[1])
    ev["t_ns"] = -5
    lines[1] = json.dumps(ev)
    (s / "events.jsonl").write_text("\n".join(lines) + "\n")
    _expect(s, "events.jsonl", "line 2", "out of order")


def test_wrong_schema_version(good, tmp_path):
    s = _copy(good, tmp_path)
    meta = json.loads((s / "session.json").read_text())
    meta["schema"] = "robot-session/2"
    (s / "session.json").write_text(json.dumps(meta))
    _expect(s, "session.json", "'schema'", "robot-session/2")


@pytest.mark.parametrize("name", ["commands.parquet", "frames.parquet", "session.json", "video.avi", "events.jsonl"])
def test_missing_file(good, tmp_path, name):
    s = _copy(good, tmp_path)
    (s / name).unlink()
    _expect(s, "missing")


def test_missing_column(good, tmp_path):
    s = _copy(good, tmp_path)
    c = pd.read_parquet(s / "commands.parquet").drop(columns=["q_cmd_2R"])
    _rewrite_parquet(s / "commands.parquet", c)
    _expect(s, "commands.parquet", "q_cmd_2R")


def test_unclosed_stream_with_partial_line(tmp_path):
    folder = tmp_path / "u"
    w = SessionWriter(folder, _meta(), SESSION_CFG)
    for k in range(5):
        w.write_command(k, k, np.full(6, 11.5))
    w.flush()
    with open(folder / "commands.csv", "a") as f:
        f.write("5,5,11.5,11.5,1.")  # a crash mid-line
    s = read_session(folder)
    assert len(s.commands) == 5 and not s.complete
    assert any("partial" in m for m in s.warnings)
    w.abort()


def test_session_without_frames(tmp_path):
    with SessionWriter(tmp_path / "nf", _meta(), SESSION_CFG) as w:
        w.write_command(1, 0, np.full(6, 70.0))
    s = read_session(tmp_path / "nf")
    assert s.complete and len(s.frames) == 0 and list(s.iter_video()) == []
    cap = cv2.VideoCapture(str(tmp_path / "nf" / "video.avi"))
    assert not cap.read()[0]


# ----------------------------------------------------------------------------- issue 29: impossible values, broken clocks


def test_dropped_as_yes_no_strings_names_the_column(good, tmp_path):
    """`dropped` stored as "yes"/"no" used to read as all True (then the error blamed the table length)."""
    s = _copy(good, tmp_path)
    f = pd.read_parquet(s / "frames.parquet")
    f["dropped"] = np.where(f["dropped"], "yes", "no")
    _rewrite_parquet(s / "frames.parquet", f)
    _expect(s, "frames.parquet", "row 0 field 'dropped' = 'no' is not a boolean")


def test_dropped_as_0_1_integers_reads(good, tmp_path):
    s = _copy(good, tmp_path)
    f = pd.read_parquet(s / "frames.parquet")
    want = f["dropped"].to_numpy()
    f["dropped"] = want.astype(np.int64)
    _rewrite_parquet(s / "frames.parquet", f)
    assert np.array_equal(read_session(s).frames["dropped"].to_numpy(), want)


def test_command_outside_the_rack_range_names_row_and_column(good, tmp_path):
    """One command of 1e12 mm used to be excluded silently and to shift the latency estimate."""
    s = _copy(good, tmp_path)
    c = pd.read_parquet(s / "commands.parquet")
    c.loc[17, "q_cmd_2L"] = 1e12
    _rewrite_parquet(s / "commands.parquet", c)
    _expect(s, "commands.parquet", "row 17 field 'q_cmd_2L' = 1000000000000.0 mm is outside the rack range")


def test_commands_at_one_time_are_a_broken_clock(good, tmp_path):
    """Commands whose t_ns are all equal used to give hundreds of feature rows at one time."""
    s = _copy(good, tmp_path)
    c = pd.read_parquet(s / "commands.parquet")
    c["t_ns"] = int(c["t_ns"].iloc[0])
    _rewrite_parquet(s / "commands.parquet", c)
    _expect(s, "commands.parquet", "row 1 field 't_ns'", "repeats the previous row's time", "broken clock")


@pytest.mark.parametrize("table", ["feedback", "truth"])
def test_repeated_time_in_feedback_or_truth_is_named(good, tmp_path, table):
    s = _copy(good, tmp_path)
    d = pd.read_parquet(s / f"{table}.parquet")
    d.loc[5, "t_ns"] = d.loc[4, "t_ns"]
    _rewrite_parquet(s / f"{table}.parquet", d)
    _expect(s, f"{table}.parquet", "row 5 field 't_ns'")


def test_repeated_step_is_named(good, tmp_path):
    s = _copy(good, tmp_path)
    c = pd.read_parquet(s / "commands.parquet")
    c.loc[9, "step"] = c.loc[8, "step"]
    _rewrite_parquet(s / "commands.parquet", c)
    _expect(s, "commands.parquet", "row 9 field 'step'", "does not increase")
