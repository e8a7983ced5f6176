"""Sessions from other recorders and broken sessions (issues 16, 17): real files in tmp dirs.

Every bad session gives a clear error naming the file, key or row (exit 2 from ``robot curate``,
never a traceback); optional session.json keys default from the session itself; non-finite
values never become data; the unclosed-session reader skips a bad line and counts it.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from robot.config import camera_config
from robot.data.babbling import BabblingConfig, ProbeConfig, generate_schedule
from robot.data.collect import make_sim_bench, record_session
from robot.data.curation import Calibration, CurateConfig, curate_session
from robot.data.features import features_config, session_transitions
from robot.kinematics import Geometry, RackBounds
from robot.session import SessionConfig, SessionError, read_session, session_meta
from robot.session.meta import canonical_family
from tests.fixtures.params import fixture_params, fixture_root, section


def _params_same_family() -> dict:
    """The default params with the board drawn in the node family (ids clear of the node ids), no obstacle."""
    p = copy.deepcopy(fixture_params())
    cam = p["camera"]
    ids = list(cam["node_tag_ids"])
    first = max(ids) + 10
    cam["board"] = {first + j: xy for j, xy in enumerate(cam["board"].values())}
    cam["board_family"] = cam["tag_family"]
    cam["obstacle_family"] = cam["tag_family"]
    cam["obstacle_tag_id"] = None
    return p


def _sections() -> dict:
    """The params sections curation reads besides ``curate`` (the test tree)."""
    p = fixture_root()
    return {"camera": p.camera, "vision": p.vision, "difficulty": p.difficulty}


def _record(folder: Path, params: dict, steps: int, seed: int, stop_after: int | None = None) -> Path:
    p = fixture_root(params)
    robot, camera = p.robot, p.camera
    bounds = RackBounds.from_config(robot)
    sched = generate_schedule(dataclasses.replace(section(BabblingConfig, "collect.babbling"), probe=dataclasses.replace(section(ProbeConfig, "collect.babbling.probe"), fraction=0.0)), bounds, robot.rate_limit_mm, steps,
                              np.full(2 * robot.n_segments, 70.0), np.random.default_rng(seed))
    bench = make_sim_bench(p, 0, seed, False, 50.0)
    meta = session_meta(robot, camera, "sim", 50.0, {"name": "babbling"},
                        sim=bench.session_metadata()["sim"], session_id=folder.name)
    record_session(bench, folder, sched.q, meta, section(SessionConfig, "session"), stop_after=stop_after)
    return folder


REQUIRED_ROBOT = ("n_segments", "c_mm", "length_offset_mm", "rack_min_mm", "rack_max_mm", "bounds")
REQUIRED_CAMERA = ("fps", "width", "height", "K", "dist", "marker", "tag_family", "tag_size_mm", "node_tag_ids",
                   "board", "obstacle_tag_id")


def _minimal_meta(meta: dict) -> dict:
    """session.json as another lab's recorder might write it: SPEC §3's required keys only."""
    return {
        "schema": meta["schema"], "id": meta["id"], "created": meta["created"], "source": meta["source"],
        "robot": {k: meta["robot"][k] for k in REQUIRED_ROBOT},
        "camera": {**{k: meta["camera"][k] for k in REQUIRED_CAMERA},
                   "tag_family": meta["camera"]["tag_family"].replace("APRILTAG_", ""), "obstacle_tag_id": None},
        "control_hz": meta["control_hz"], "policy": "hand-written", "sim": {"seed": 0},
        "software": {"version": "other-lab-recorder 0.1", "commit": None}, "complete": meta["complete"],
    }


@pytest.fixture(scope="module")
def foreign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A closed twin session whose session.json is rewritten with the required keys only."""
    folder = _record(tmp_path_factory.mktemp("raw") / "lab-a", _params_same_family(), 150, 11)
    meta = json.loads((folder / "session.json").read_text())
    (folder / "session.json").write_text(json.dumps(_minimal_meta(meta)))
    return folder


def _write_meta(folder: Path, edit) -> None:
    meta = json.loads((folder / "session.json").read_text())
    edit(meta)
    (folder / "session.json").write_text(json.dumps(meta))


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def test_family_aliases() -> None:
    for name in ("36h11", "tag36h11", "APRILTAG_36h11", "DICT_APRILTAG_36h11"):
        assert canonical_family(name) == "APRILTAG_36h11"
    assert canonical_family("tag16h5") == "APRILTAG_16h5"
    assert canonical_family("DICT_4X4_50") == "4X4_50"
    with pytest.raises(ValueError, match="tag_family"):
        canonical_family("")


def test_required_keys_only_session_curates(foreign: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """SPEC §3 required keys only: families default to tag_family, no obstacle, '36h11' spelling."""
    from robot.cli import main

    sess = read_session(foreign)
    cam = sess.meta["camera"]
    assert cam["tag_family"] == cam["board_family"] == cam["obstacle_family"] == "APRILTAG_36h11"
    assert cam["board_tag_size_mm"] == cam["tag_size_mm"] and cam["obstacle_tag_id"] is None
    rc = main(["curate", str(foreign), "--out", str(tmp_path / "o"), "--workers", "1", "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 0, err
    po = pd.read_parquet(tmp_path / "o" / "poses.parquet")
    assert po["kept"].mean() > 0.5, po["reason"].value_counts()
    cj = json.loads((tmp_path / "o" / "curation.json").read_text())
    assert cj["latency_ms"] is not None


def test_each_required_key_is_named(foreign: Path, tmp_path: Path) -> None:
    for sect, keys in (("robot", REQUIRED_ROBOT), ("camera", REQUIRED_CAMERA)):
        for k in keys:
            d = _copy(foreign, tmp_path / f"{sect}-{k}")
            _write_meta(d, lambda m, s=sect, k=k: m[s].pop(k))
            with pytest.raises(SessionError, match=rf"missing required field '{sect}\.{k}'"):
                read_session(d)
    d = _copy(foreign, tmp_path / "control_hz")
    _write_meta(d, lambda m: m.pop("control_hz"))
    with pytest.raises(SessionError, match="'control_hz'"):
        read_session(d)


def _bad_sessions(src: Path, root: Path) -> dict[str, tuple[Path, str]]:
    """The bad sessions of issue 17 item 7 and issue 29 §5/§8: name → (folder, what the message must name)."""
    out: dict[str, tuple[Path, str]] = {}

    def make(name: str, match: str, edit_meta=None, edit_files=None) -> None:
        d = _copy(src, root / name)
        if edit_meta:
            _write_meta(d, edit_meta)
        if edit_files:
            edit_files(d)
        out[name] = (d, match)

    def fewer_segments(m: dict) -> None:
        r = m["robot"]
        r["n_segments"] -= 1
        r["c_mm"] = r["c_mm"][:-1]
        r["bounds"] = {k: v[:-1] for k, v in r["bounds"].items()}
        m["camera"]["node_tag_ids"] = m["camera"]["node_tag_ids"][:-1]

    def non_numeric_q(d: Path) -> None:
        c = pd.read_parquet(d / "commands.parquet")
        c["q_cmd_1L"] = c["q_cmd_1L"].astype(str)
        c.loc[7, "q_cmd_1L"] = "seventy"
        c.to_parquet(d / "commands.parquet")

    def empty(table: str):
        def f(d: Path) -> None:
            t = pd.read_parquet(d / table)
            t.iloc[:0].to_parquet(d / table)
        return f

    def edit_parquet(table: str, edit):
        def f(d: Path) -> None:
            t = pd.read_parquet(d / table)
            edit(t)
            t.to_parquet(d / table)
        return f

    def no_frames(d: Path) -> None:
        empty("frames.parquet")(d)
        (d / "video.avi").unlink()

    def all_empty(d: Path) -> None:
        no_frames(d)
        for t in ("commands.parquet", "feedback.parquet", "truth.parquet"):
            if (d / t).exists():
                empty(t)(d)

    make("n_segments_small", "beyond robot.n_segments", fewer_segments)
    make("short_c_mm", "robot.c_mm", lambda m: m["robot"].update(c_mm=m["robot"]["c_mm"][:-1]))
    make("no_bounds", "robot.bounds", lambda m: m["robot"].pop("bounds"))
    make("fps_zero", "camera.fps", lambda m: m["camera"].update(fps=0))
    make("control_hz_text", "control_hz", lambda m: m.update(control_hz="fifty"))
    make("q_cmd_text", "row 7 field 'q_cmd_1L'", edit_files=non_numeric_q)
    make("empty_commands", "commands.parquet: no command rows", edit_files=empty("commands.parquet"))
    make("empty_frames_video", "frames.parquet: no received frame", edit_files=no_frames)
    make("all_empty", "frames.parquet: no received frame", edit_files=all_empty)
    # issue 29 §5, §8: impossible commands, a broken clock, booleans as words
    make("command_1e12", "row 17 field 'q_cmd_2L' = 1000000000000.0 mm is outside the rack range",
         edit_files=edit_parquet("commands.parquet", lambda t: t.__setitem__("q_cmd_2L", t["q_cmd_2L"].where(
             t.index != 17, 1e12))))
    make("commands_one_time", "row 1 field 't_ns'", edit_files=edit_parquet(
        "commands.parquet", lambda t: t.__setitem__("t_ns", int(t["t_ns"].iloc[0]))))
    make("dropped_yes_no", "field 'dropped' = 'no' is not a boolean", edit_files=edit_parquet(
        "frames.parquet", lambda t: t.__setitem__("dropped", np.where(t["dropped"], "yes", "no"))))
    return out


def test_bad_sessions_exit_2_with_a_clear_message(foreign: Path, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture) -> None:
    from robot.cli import main

    for name, (folder, match) in _bad_sessions(foreign, tmp_path).items():
        rc = main(["curate", str(folder), "--out", str(tmp_path / f"out-{name}"), "--workers", "1",
                   "--no-progress"])
        err = capsys.readouterr().err
        assert rc == 2, (name, err)
        assert match in err, (name, err)
        assert "Traceback" not in err, (name, err)


def test_one_corrupt_frame_costs_one_frame(foreign: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """Issue 29 §4: a zeroed JPEG mid-video used to make `robot curate` exit 2 (the whole session lost)."""
    from robot.cli import main

    d = _copy(foreign, tmp_path / "bad-frame")
    data = bytearray((d / "video.avi").read_bytes())
    n = int((~pd.read_parquet(d / "frames.parquet")["dropped"]).sum())
    i = -1
    for _ in range(n // 3 + 1):  # the chunk of the frame a third of the way in
        i = data.find(b"00dc", i + 1)
    data[i + 8: i + 208] = b"\x00" * 200
    (d / "video.avi").write_bytes(bytes(data))
    rc = main(["curate", str(d), "--out", str(tmp_path / "o"), "--workers", "1", "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 0, err
    po = pd.read_parquet(tmp_path / "o" / "poses.parquet")
    assert int((po["reason"] == "unreadable").sum()) == 1
    received = po.loc[~pd.read_parquet(d / "frames.parquet")["dropped"].to_numpy()].reset_index(drop=True)
    assert received.loc[n // 3, "reason"] == "unreadable" and not received.loc[n // 3, "kept"]
    cj = json.loads((tmp_path / "o" / "curation.json").read_text())
    assert cj["counts"]["unreadable"] == 1, cj["counts"]
    assert po["kept"].mean() > 0.5


def test_nonfinite_commands_are_excluded_never_data(foreign: Path, tmp_path: Path) -> None:
    d = _copy(foreign, tmp_path / "nan")
    c = pd.read_parquet(d / "commands.parquet")
    bad_rows = [40, 41, 90]
    c.loc[40, "q_cmd_2L"] = np.nan
    c.loc[41, "q_cmd_3R"] = np.inf
    c.loc[90, "q_cmd_1L"] = -np.inf
    c.to_parquet(d / "commands.parquet")
    from robot.vision import calibrate_camera

    sess = read_session(d)
    assert np.flatnonzero(sess.nonfinite["commands"]).tolist() == bad_rows
    cal = Calibration(camera=calibrate_camera([d], camera_config(_params_same_family()), fixture_root().vision).to_dict())
    out = tmp_path / "cur"
    s = curate_session(d, out, dataclasses.replace(section(CurateConfig, "curate"), workers=1), cal, **_sections(), progress=False)
    steps = pd.read_parquet(out / "steps.parquet")
    assert steps.loc[bad_rows, "exclude_reason"].eq("nonfinite").all()
    assert s["steps_excluded"]["nonfinite"] == len(bad_rows)
    assert int((steps["exclude_reason"] == "nonfinite").sum()) == len(bad_rows)
    poses = pd.read_parquet(out / "poses.parquet")
    geom = Geometry(np.asarray(sess.meta["robot"]["c_mm"]), sess.meta["robot"]["length_offset_mm"])
    feats = session_transitions(poses, steps, geom, features_config(fixture_params()), "nan")
    num = feats.select_dtypes("number").to_numpy(np.float64)
    assert len(feats) > 0 and np.isfinite(num).all()
    assert not set(feats["step"]) & set(steps.loc[bad_rows, "step"])
    # a column that is NaN throughout is no session to curate
    c["q_cmd_4L"] = np.nan
    c.to_parquet(d / "commands.parquet")
    with pytest.raises(SessionError, match="every commands row"):
        curate_session(d, tmp_path / "cur2", dataclasses.replace(section(CurateConfig, "curate"), workers=1), cal, **_sections(), progress=False)


def test_nonfinite_session_json_value_is_an_error(foreign: Path, tmp_path: Path) -> None:
    d = _copy(foreign, tmp_path / "nan-meta")
    _write_meta(d, lambda m: m["robot"]["c_mm"].__setitem__(2, float("nan")))
    with pytest.raises(SessionError, match=r"robot\.c_mm\[2\].*not finite"):
        read_session(d)


def test_unclosed_reader_skips_a_bad_line_and_counts_it(tmp_path: Path) -> None:
    raw = _record(tmp_path / "killed", fixture_params(), 200, 12, stop_after=150)
    stream = raw / "commands.csv"
    lines = stream.read_bytes().split(b"\n")
    total = len([ln for ln in lines[1:] if ln])
    lines[30] = b"garbage,not,a,row"  # a mid-file corruption, not a crash tail
    stream.write_bytes(b"\n".join(lines))
    sess = read_session(raw)
    assert len(sess.commands) == total - 1
    w = " | ".join(sess.warnings)
    assert "skipped 1 malformed line" in w and "file lines 31" in w
    assert "lost ≤ 1 s" not in w
