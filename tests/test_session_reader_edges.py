"""Edge cases and exact values of robot/session/reader.py that its main tests left open:
each test here kills mutants that survived them (scripts/mutation.sh; docs/mutation.md).

Sessions here are written by hand (session.json, Parquet or CSV streams, events.jsonl, an MJPEG AVI
of flat gray frames whose levels tell the frames apart), one segment, a few rows: exact expected
values, messages and warnings, and fast.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from robot.session import SessionError, read_session
from robot.session import reader as R
from robot.session.avi import MjpegAviWriter
from robot.session.format import columns_for
from tests.test_session import _meta

W, H = 160, 96  # the frame size of tests.test_session._meta
CMD = columns_for("commands", 1)  # t_ns, step, q_cmd_1L, q_cmd_1R
FB = columns_for("feedback", 1)
TRUTH = columns_for("truth", 1)
FRAMES = columns_for("frames", 1)


def _level(j: int) -> int:
    return 20 + 30 * j  # gray level of the j-th video frame: 20, 50, 80, 110, ...


def _avi(path: Path, n: int, close: bool = True) -> Path:
    w = MjpegAviWriter(path, W, H, 30.0)
    for j in range(n):
        w.write(np.full((H, W), _level(j), np.uint8))
    if close:
        w.close()
    else:
        w.flush()
        w.abandon()
    return path


def _cv_video(path: Path, n: int) -> Path:
    """A lossless FFV1 .mkv (read through OpenCV, not the AVI scanner)."""
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 30.0, (W, H), True)
    assert w.isOpened()
    for j in range(n):
        w.write(np.full((H, W, 3), _level(j), np.uint8))
    w.release()
    return path


def _tables() -> dict[str, pd.DataFrame]:
    return {
        "frames": pd.DataFrame({"frame_index": [0, 1, 2, 3], "t_ns": [1000, 1100, 1200, 1300],
                                "dropped": [False, True, False, False]}),
        "commands": pd.DataFrame({"t_ns": [100, 200, 300], "step": [0, 1, 2], "q_cmd_1L": [20.5, 40.0, 60.0],
                                  "q_cmd_1R": [30.25, 50.0, 70.0]}),
        "feedback": pd.DataFrame({"t_ns": [110, 210], "q_meas_1L": [20.0, 39.5], "q_meas_1R": [30.0, 49.5]}),
        "truth": pd.DataFrame({"t_ns": [100, 200], "step": [0, 1], **{c: [1.0 + k, 2.0 + k] for k, c in
                                                                       enumerate(TRUTH[2:])}}),
    }


def _session(folder: Path, complete: bool = True, source: str = "sim", skip: tuple[str, ...] = (),
             n_video: int | None = 3, tables: dict | None = None, events: bytes | None = None) -> Path:
    """A session folder: Parquet tables when ``complete``, CSV streams when not (tables in ``skip`` left out)."""
    folder.mkdir(parents=True)
    meta = _meta(1)
    meta["complete"], meta["source"] = complete, source
    (folder / "session.json").write_text(json.dumps(meta))
    for name, df in (tables or _tables()).items():
        if name in skip:
            continue
        if complete:
            df.to_parquet(folder / f"{name}.parquet", index=False)
        else:
            (folder / f"{name}.csv").write_text(df.to_csv(index=False, lineterminator="\n"))
    ev = b'{"t_ns": 5, "kind": "start", "details": {"policy": "p"}}\n{"t_ns": 400, "kind": "stop"}\n'
    (folder / "events.jsonl").write_bytes(ev if events is None else events)
    if n_video is not None:
        _avi(folder / "video.avi", n_video, close=complete)
    return folder


def _err(fn, *args) -> str:
    with pytest.raises(SessionError) as e:
        fn(*args)
    return str(e.value)


# ----------------------------------------------------------------------------- session.json


def test_load_meta_names_each_problem(tmp_path: Path) -> None:
    """Each session.json failure has its own exact message (catches every lost message, inverted test,
    the wrong key read for the schema)."""
    assert _err(R._load_meta, tmp_path / "nope") == f"{tmp_path / 'nope'}: session folder not found"
    d = tmp_path / "d"
    d.mkdir()
    p = d / "session.json"
    assert _err(R._load_meta, d) == f"{p}: missing file (every session has session.json)"
    p.write_text("{\n bad")
    assert _err(R._load_meta, d) == (f"{p}: not valid JSON (line 2: Expecting property name enclosed in "
                                     f"double quotes)")
    p.write_text("[1, 2]")
    assert _err(R._load_meta, d) == f"{p}: top level must be an object"
    meta = _meta(1)
    meta["schema"] = "robot-session/0"
    p.write_text(json.dumps(meta))
    assert _err(R._load_meta, d) == f"{p}: field 'schema' is 'robot-session/0', this reader knows 'robot-session/1'"
    del meta["schema"]
    p.write_text(json.dumps(meta))
    assert _err(R._load_meta, d) == f"{p}: field 'schema' is None, this reader knows 'robot-session/1'"
    meta = _meta(1)
    meta["camera"]["fps"] = 0  # validate_meta's own errors name this file too
    p.write_text(json.dumps(meta))
    assert _err(R._load_meta, d).startswith(f"{p}: ")
    meta = _meta(1)
    p.write_text(json.dumps(meta))
    got = R._load_meta(d)
    assert got["camera"]["board_family"] == "APRILTAG_16h5" and got["camera"]["obstacle_family"] == "APRILTAG_25h9"
    assert got["camera"]["board"] == {"0": [-800.0, -100.0], "1": [800.0, -100.0], "2": [-800.0, 800.0],
                                      "3": [800.0, 800.0]}


@pytest.mark.parametrize("key", ["tag_family", "board_family", "obstacle_family"])
def test_load_meta_unknown_tag_family_is_named(tmp_path: Path, key: str) -> None:
    """A family cv2.aruco lacks is an error for each of the three keys while tags are used (apriltag
    markers, or a board); blob markers with no board never look at the families."""
    d = tmp_path / "d"
    d.mkdir()
    meta = _meta(1)
    meta["camera"][key] = "5X5_77"
    (d / "session.json").write_text(json.dumps(meta))
    assert _err(R._load_meta, d) == (f"{d / 'session.json'}: field 'camera.{key}' = '5X5_77' is not a tag family "
                                     f"OpenCV knows (e.g. 36h11, tag16h5, APRILTAG_25h9, 4X4_50)")
    meta["camera"]["marker"] = "blob"  # blob markers, but a board of tags: still checked
    (d / "session.json").write_text(json.dumps(meta))
    assert "is not a tag family OpenCV knows" in _err(R._load_meta, d)
    meta["camera"]["board"] = {}
    (d / "session.json").write_text(json.dumps(meta))
    assert R._load_meta(d)["camera"][key] == "5X5_77"


# ----------------------------------------------------------------------------- CSV streams


def test_read_stream_keeps_good_rows_and_names_the_bad_lines(tmp_path: Path) -> None:
    """Well-formed rows read exactly (ints, floats, spaces stripped); a line with the wrong field count or a
    field that does not parse is skipped, not the rest; the warning names both (file line = index + 2) and the
    partial tail's size (catches wrong slices of the lines, break for continue, the counts, the cut size)."""
    p = tmp_path / "commands.csv"
    p.write_bytes(b"t_ns,step,q_cmd_1L,q_cmd_1R\n10,0,11.5,12.25\n20,1,13,14\ngarbage,not,a,row\n30,2,15.5\n"
                  b"40,3, 16.5 ,17\n50,4,1e3,-2\n60,5,1.")
    warnings: list[str] = []
    df = R._read_stream(p, CMD, warnings)
    assert list(df.columns) == CMD
    assert df["t_ns"].tolist() == [10, 20, 40, 50] and df["step"].tolist() == [0, 1, 3, 4]
    assert df["q_cmd_1L"].tolist() == [11.5, 13.0, 16.5, 1000.0] and df["q_cmd_1R"].tolist() == [12.25, 14.0, 17.0, -2.0]
    assert [str(df[c].dtype) for c in CMD] == ["int64", "int64", "float64", "float64"]
    assert warnings == ["commands.csv: skipped 2 malformed line(s) of 6 (file lines 4, 5) and 7 bytes of a partial "
                        "trailing line"]


def test_read_stream_warning_lists_five_lines_then_an_ellipsis(tmp_path: Path) -> None:
    """Up to five bad lines are listed, a sixth adds " …"; bad lines alone or a partial tail alone each warn
    (catches ``and`` for ``or``, [:6], ``>= 5``, ``> 6``)."""
    head = b"t_ns,q_meas_1L,q_meas_1R\n"
    p = tmp_path / "feedback.csv"
    p.write_bytes(head + b"1,2,3\n" + b"x\n" * 6 + b"9,8,7\n")
    w: list[str] = []
    assert R._read_stream(p, FB, w)["t_ns"].tolist() == [1, 9]
    assert w == ["feedback.csv: skipped 6 malformed line(s) of 8 (file lines 3, 4, 5, 6, 7 …)"]
    p.write_bytes(head + b"1,2,3\n" + b"x\n" * 5)
    w = []
    R._read_stream(p, FB, w)
    assert w == ["feedback.csv: skipped 5 malformed line(s) of 6 (file lines 3, 4, 5, 6, 7)"]
    p.write_bytes(head + b"1,2,3\n4,5")
    w = []
    assert R._read_stream(p, FB, w)["q_meas_1R"].tolist() == [3.0]
    assert w == ["feedback.csv: skipped 0 malformed line(s) of 1 and 3 bytes of a partial trailing line"]
    p.write_bytes(head + b"1,2,3\n")
    w = []
    R._read_stream(p, FB, w)
    assert w == []


def test_read_stream_bool_spellings(tmp_path: Path) -> None:
    """true/false/1/0 in any case and with spaces are booleans; anything else ("yes") is a bad line (catches
    upper() for lower(), each spelling dropped from either list, the dtype of the bool column)."""
    p = tmp_path / "frames.csv"
    p.write_bytes(b"frame_index,t_ns,dropped\n0,10,true\n1,20,FALSE\n2,30,1\n3,40,0\n4,50, True \n5,60,yes\n"
                  b"6,70,False\n")
    w: list[str] = []
    df = R._read_stream(p, FRAMES, w)
    assert df["frame_index"].tolist() == [0, 1, 2, 3, 4, 6]
    assert df["dropped"].tolist() == [True, False, True, False, True, False]
    assert df["dropped"].dtype == bool and df["t_ns"].dtype == np.int64
    assert w == ["frames.csv: skipped 1 malformed line(s) of 7 (file lines 7)"]


def test_read_stream_header_errors(tmp_path: Path) -> None:
    """No newline at all, an empty first line, a header that is not UTF-8 (read with U+FFFD), the wrong order,
    a motor column beyond n_segments: each its own message (catches ``<= 0``/``< 1`` for ``< 0``, a strict
    decode, a lost message)."""
    p = tmp_path / "commands.csv"
    p.write_bytes(b"t_ns,step,q_cmd_1L,q_cmd_1R")
    assert _err(R._read_stream, p, CMD, []) == f"{p}: no complete header line"
    p.write_bytes(b"\n1,2,3,4")  # the only newline at byte 0: an empty header line (catches ``<= 0``, ``< 1``)
    assert _err(R._read_stream, p, CMD, []) == (f"{p}: header [''] does not match the expected columns "
                                                f"['t_ns', 'step', 'q_cmd_1L', 'q_cmd_1R']")
    p.write_bytes(b"t_ns,st\xffep,q_cmd_1L,q_cmd_1R\n")
    assert _err(R._read_stream, p, CMD, []) == (f"{p}: header ['t_ns', 'st\ufffdep', 'q_cmd_1L', 'q_cmd_1R'] does "
                                                f"not match the expected columns ['t_ns', 'step', 'q_cmd_1L', "
                                                f"'q_cmd_1R']")
    p.write_bytes(b"step,t_ns,q_cmd_1L,q_cmd_1R\n")
    assert "header ['step', 't_ns', 'q_cmd_1L', 'q_cmd_1R'] does not match" in _err(R._read_stream, p, CMD, [])
    p.write_bytes(b"t_ns,step,q_cmd_1L,q_cmd_1R,q_cmd_2L\n")
    assert _err(R._read_stream, p, CMD, []).startswith(f"{p}: column 'q_cmd_2L' is beyond robot.n_segments")


def test_check_columns_message(tmp_path: Path) -> None:
    """The first extra motor/pose column, the expected count and (beyond three) the first three names with "…",
    the extra count; names that are expected, not motor/pose or lower-case pass (catches ``or`` for ``and``,
    ``in`` for ``not in``, extra[1], [:4], ``>= 3``, ``> 4``, a changed pattern)."""
    p = tmp_path / "t.parquet"
    with pytest.raises(SessionError) as e:
        R._check_columns(["t_ns", "q_meas_1L", "q_meas_1R", "q_meas_2L", "th_3", "q_meas_2R"], FB, p)
    assert str(e.value) == (f"{p}: column 'q_meas_2L' is beyond robot.n_segments (expected 3 columns "
                            f"['t_ns', 'q_meas_1L', 'q_meas_1R']; 3 extra motor/pose column(s): n_segments in "
                            f"session.json too small?)")
    with pytest.raises(SessionError) as e:
        R._check_columns(["y_2", *CMD], CMD, p)
    assert str(e.value) == (f"{p}: column 'y_2' is beyond robot.n_segments (expected 4 columns "
                            f"['t_ns', 'step', 'q_cmd_1L', '…']; 1 extra motor/pose column(s): n_segments in "
                            f"session.json too small?)")
    R._check_columns([*CMD, "note", "q_cmd_2l", "x_a", "q_cmd_2LR"], CMD, p)  # none of them motor/pose columns


def test_unreadable_parquet_names_the_error(tmp_path: Path) -> None:
    """A Parquet file pyarrow cannot read: the message names the file and the error's type."""
    p = tmp_path / "commands.parquet"
    p.write_bytes(b"PAR1 not really")
    assert _err(R._read_parquet, p).startswith(f"{p}: unreadable Parquet (ArrowInvalid: ")


# ----------------------------------------------------------------------------- table validation


def test_validate_table_orders_columns_and_casts(tmp_path: Path) -> None:
    """The expected columns in order, extra non-motor columns dropped, ints as int64 (integral floats too),
    floats as float64, strings that read as numbers or as nan/none/empty accepted (catches a lost cast,
    the wrong dtype test, each accepted spelling dropped, upper() for lower())."""
    df = pd.DataFrame({"note": ["a", "b", "c", "d"], "q_cmd_1R": ["1.5", "nan", " None ", ""],
                       "step": [0.0, 1.0, 2.0, 3.0], "t_ns": [10, 20, 30, 40], "q_cmd_1L": [1, 2, 3, 4]})
    out = R._validate_table(df, CMD, tmp_path / "c.parquet", strict_time=True)
    assert list(out.columns) == CMD
    assert [str(out[c].dtype) for c in CMD] == ["int64", "int64", "float64", "float64"]
    assert out["step"].tolist() == [0, 1, 2, 3] and out["q_cmd_1L"].tolist() == [1.0, 2.0, 3.0, 4.0]
    assert out["q_cmd_1R"].iloc[0] == 1.5 and out["q_cmd_1R"].iloc[1:].isna().all()
    assert list(df.columns) == ["note", "q_cmd_1R", "step", "t_ns", "q_cmd_1L"]  # the input is left alone
    b = pd.DataFrame({"frame_index": [0, 1, 2], "t_ns": [1, 2, 3], "dropped": ["True", "0", "1.0"]})
    assert R._validate_table(b, FRAMES, tmp_path / "f.parquet", True)["dropped"].tolist() == [True, False, True]


def test_validate_table_names_the_first_bad_row(tmp_path: Path) -> None:
    """Missing columns, text that is no number, NaN or fractional ints: the message names the first such row,
    its value and the count (catches missing[1], bad[1], badi[1], v[badi[1]], each lost message)."""
    p = tmp_path / "c.parquet"
    base = {"t_ns": [10, 20, 30, 40, 50, 60, 70], "step": [0, 1, 2, 3, 4, 5, 6],
            "q_cmd_1L": [1.0] * 7, "q_cmd_1R": [2.0] * 7}
    v = R._validate_table
    assert _err(v, pd.DataFrame({"t_ns": [1], "q_cmd_1L": [1.0]}), CMD, p, True) == (
        f"{p}: missing column 'step' (expected ['t_ns', 'step', 'q_cmd_1L', 'q_cmd_1R'])")
    df = pd.DataFrame({**base, "q_cmd_1L": ["1", "2", "seventy", "4", "abc", "nan", "7"]})
    assert _err(v, df, CMD, p, True) == f"{p}: row 2 field 'q_cmd_1L' = 'seventy' is not a number (2 such rows)"
    df = pd.DataFrame({**base, "t_ns": [10.0, 20.0, 30.0, 40.0, np.nan, 60.0, np.inf]})
    assert _err(v, df, CMD, p, True) == f"{p}: row 4 field 't_ns' is NaN/null/inf (2 such rows)"
    df = pd.DataFrame({**base, "step": [0.0, 1.0, 2.0, 3.5, 4.0, 5.25, 6.0]})
    # the value is shown by numpy 2's repr (np.float64(3.5)): what the code writes today
    assert _err(v, df, CMD, p, True) == f"{p}: row 3 field 'step' = {np.float64(3.5)!r} is not an integer"


def test_validate_table_names_a_null_of_a_nullable_dtype(tmp_path: Path) -> None:
    """pandas' nullable dtypes (Int64, Float64, boolean) keep through Parquet: a null there is named like a
    NaN, as SessionError (the bug: ``astype(np.int64)`` raised a bare "cannot convert NA to integer")."""
    p = tmp_path / "c.parquet"
    df = pd.DataFrame({"t_ns": pd.array([10, 20, None, 40], dtype="Int64"), "step": [0, 1, 2, 3],
                       "q_cmd_1L": [1.0] * 4, "q_cmd_1R": [2.0] * 4})
    df.to_parquet(p, index=False)
    back = R._read_parquet(p)
    assert str(back["t_ns"].dtype) == "Int64"  # what a session written from nullable columns reads back as
    assert _err(R._validate_table, back, CMD, p, True) == f"{p}: row 2 field 't_ns' is NaN/null/inf (1 such rows)"
    df = df.assign(t_ns=[10, 20, 30, 40], step=pd.array([0.0, None, None, 3.0], dtype="Float64"))
    assert _err(R._validate_table, df, CMD, p, True) == f"{p}: row 1 field 'step' is NaN/null/inf (2 such rows)"
    ok = df.assign(step=pd.array([0, 1, 2, 3], dtype="Int64"), q_cmd_1L=pd.array([1.0, None, 2.0, 3.0], dtype="Float64"))
    out = R._validate_table(ok, CMD, p, True)
    assert [str(out[c].dtype) for c in CMD] == ["int64", "int64", "float64", "float64"]
    assert out["q_cmd_1L"].isna().tolist() == [False, True, False, False]  # a float column may hold NaN
    f = pd.DataFrame({"frame_index": [0, 1, 2], "t_ns": [1, 2, 3],
                      "dropped": pd.array([True, None, False], dtype="boolean")})
    assert "row 1 field 'dropped' = <NA> is not a boolean" in _err(R._validate_table, f, FRAMES, p, True)
    f["dropped"] = pd.array([True, False, False], dtype="boolean")
    assert R._validate_table(f, FRAMES, p, True)["dropped"].tolist() == [True, False, False]


def test_validate_table_clock_and_counters(tmp_path: Path) -> None:
    """t_ns going back or (strict) repeating, frame_index or step not increasing: the row, its value and the
    previous one (catches t[r + 1], t[r - 2], the repeat test inverted, strict lost; fi/st the same)."""
    p = tmp_path / "c.parquet"

    def cmd(t, step):
        return pd.DataFrame({"t_ns": t, "step": step, "q_cmd_1L": [1.0] * 4, "q_cmd_1R": [2.0] * 4})

    v = R._validate_table
    assert _err(v, cmd([10, 30, 5, 40], [0, 1, 2, 3]), CMD, p, True) == (
        f"{p}: row 2 field 't_ns' = 5 is out of order (previous row 30): a broken clock (every row is one moment "
        f"of the one host clock)")
    assert _err(v, cmd([10, 20, 20, 30], [0, 1, 2, 3]), CMD, p, True) == (
        f"{p}: row 2 field 't_ns' = 20 repeats the previous row's time (previous row 20): a broken clock (every row "
        f"is one moment of the one host clock)")
    assert v(cmd([10, 20, 20, 30], [0, 1, 2, 3]), CMD, p, False)["t_ns"].tolist() == [10, 20, 20, 30]
    assert _err(v, cmd([10, 20, 30, 40], [0, 4, 4, 7]), CMD, p, True) == (
        f"{p}: row 2 field 'step' = 4 does not increase (previous 4)")
    assert _err(v, cmd([10, 20, 30, 40], [0, 4, 3, 7]), CMD, p, True) == (
        f"{p}: row 2 field 'step' = 3 does not increase (previous 4)")
    f = pd.DataFrame({"frame_index": [3, 5, 5, 9], "t_ns": [1, 2, 3, 4], "dropped": [False] * 4})
    assert _err(v, f, FRAMES, p, True) == f"{p}: row 2 field 'frame_index' = 5 does not increase (previous 5)"


def test_bool_column(tmp_path: Path) -> None:
    """Booleans pass; true/false/1/0/1.0/0.0 in any case and with spaces map to True/False; the first other
    value (or a null) is named with the count (catches each spelling dropped, upper(), ``|`` for ``&``,
    the wrong row, the count of the good rows)."""
    p = tmp_path / "f.parquet"
    kept = R._bool_column(pd.Series([True, False]), "dropped", p)
    assert kept.dtype == bool and kept.tolist() == [True, False]
    s = pd.Series(["True", " false ", "1", "0", "1.0", "0.0", "TRUE", "FALSE"])
    assert R._bool_column(s, "dropped", p).tolist() == [True, False, True, False, True, False, True, False]
    assert R._bool_column(pd.Series([1.0, 0.0, 1.0]), "dropped", p).tolist() == [True, False, True]
    s = pd.Series(["true", "yes", None, "no", "false"])
    assert _err(R._bool_column, s, "dropped", p) == (f"{p}: row 1 field 'dropped' = 'yes' is not a boolean "
                                                     f"(true/false or 1/0; 3 such rows)")
    assert "row 0 field 'dropped' = None is" in _err(R._bool_column, pd.Series([None, "1"], dtype=object), "dropped", p)


def test_command_range_edges_and_message(tmp_path: Path) -> None:
    """A command exactly RANGE_TOL_MM outside the rack range still passes, half of it too; beyond, the first
    bad cell (row-major) is named with the count of bad rows; NaN/inf and non-command columns are not range
    checked (catches ``<=``/``>=``, the tolerance's sign, ``|`` for ``&``, v[1], axis changes)."""
    meta = _meta(1)  # rack range [10, 160] mm
    p = tmp_path / "c.parquet"
    tol = R.RANGE_TOL_MM
    ok = pd.DataFrame({"t_ns": [10**12, 2 * 10**12, 3 * 10**12, 4 * 10**12], "step": [500, 501, 502, 503],
                       "q_cmd_1L": [10 - tol, 10 - tol / 2, np.nan, -np.inf],
                       "q_cmd_1R": [160 + tol, 160 + tol / 2, np.inf, 90.0]})
    R._check_command_range(ok, meta, p)
    bad = pd.DataFrame({"t_ns": [1, 2, 3, 4], "step": [0, 1, 2, 3], "q_cmd_1L": [20.0, 30.0, 40.0, 5.0],
                        "q_cmd_1R": [20.0, 30.0, 170.5, 200.0]})
    assert _err(R._check_command_range, bad, meta, p) == (
        f"{p}: row 2 field 'q_cmd_1R' = 170.5 mm is outside the rack range [10, 160] mm of session.json "
        f"robot.rack_min_mm/rack_max_mm: an impossible command (2 such rows)")
    meta["robot"]["rack_min_mm"], meta["robot"]["rack_max_mm"] = 25.0, 35.5
    assert "row 0 field 'q_cmd_1L' = 20.0 mm is outside the rack range [25, 35.5] mm" in _err(
        R._check_command_range, bad, meta, p)


def test_first_out_of_order() -> None:
    """The first row below (strict: not above) the previous one, else None (catches ``<`` for ``<=``, ``<= 1``,
    ``<= 0`` in the lax case, bad[1], ``- 1``, ``+ 2``)."""
    f = R._first_out_of_order
    assert f(np.array([1, 2, 2, 3]), strict=True) == 2 and f(np.array([1, 2, 2, 3]), strict=False) is None
    assert f(np.array([1, 3, 2, 0]), strict=False) == 2 and f(np.array([1, 3, 2, 0]), strict=True) == 2
    assert f(np.array([1, 2, 4, 5]), strict=True) is None and f(np.array([5, 3]), strict=True) == 1
    assert f(np.array([7]), strict=True) is None and f(np.array([0, 1, 1]), strict=False) is None


# ----------------------------------------------------------------------------- events


def test_read_events_exact(tmp_path: Path) -> None:
    """Blank lines are skipped (not the end), details default to {}, kinds become strings, equal times are fine
    (catches break for continue, ``and`` for ``or`` on details, each column name, strict order)."""
    p = tmp_path / "events.jsonl"
    p.write_bytes(b'{"t_ns": 5, "kind": "start", "details": {"a": 1}}\n\n  \n{"t_ns": 5, "kind": 3}\n'
                  b'{"t_ns": 9, "kind": "x", "details": null}\n')
    w: list[str] = []
    df = R._read_events(p, True, w)
    assert list(df.columns) == ["t_ns", "kind", "details"] and df["t_ns"].dtype == np.int64
    assert df["t_ns"].tolist() == [5, 5, 9] and df["kind"].tolist() == ["start", "3", "x"]
    assert df["details"].tolist() == [{"a": 1}, {}, {}] and w == []
    missing = tmp_path / "none.jsonl"
    assert _err(R._read_events, missing, True, []) == f"{missing}: missing file"
    empty = R._read_events(missing, False, w)
    assert list(empty.columns) == ["t_ns", "kind", "details"] and len(empty) == 0 and w == []
    assert empty["t_ns"].dtype == np.int64  # an empty table keeps the int column type


def test_read_events_bad_lines(tmp_path: Path) -> None:
    """Each bad line is named by its 1-based number; an unclosed session drops a partial or malformed last
    line with a warning and keeps the rows before it (catches the line number off by one or two, ``or`` for
    ``and`` on the tail rule, return for break, each lost message)."""
    p = tmp_path / "events.jsonl"
    good = b'{"t_ns": 1, "kind": "a"}\n{"t_ns": 2, "kind": "b"}\n'
    r = R._read_events
    p.write_bytes(good + b'{"t_ns": 3, "ki')
    assert _err(r, p, True, []) == f"{p}: line 3 is not terminated (file truncated?)"
    w: list[str] = []
    assert r(p, False, w)["kind"].tolist() == ["a", "b"] and w == ["events.jsonl: dropped a partial trailing line"]
    p.write_bytes(good + b"not json\n")
    assert _err(r, p, True, []) == f"{p}: line 3 is not valid JSON (Expecting value)"
    w = []
    assert r(p, False, w)["t_ns"].tolist() == [1, 2] and w == ["events.jsonl: dropped a malformed last line"]
    p.write_bytes(b'{"t_ns": 1, "kind": "a"}\nnot json\n{"t_ns": 2, "kind": "b"}\n')
    assert _err(r, p, False, []) == f"{p}: line 2 is not valid JSON (Expecting value)"
    for bad in (b'{"t_ns": 5}', b'{"kind": "x"}', b"[1, 2]"):
        p.write_bytes(good + bad + b"\n")
        assert _err(r, p, True, []) == f"{p}: line 3 needs fields 't_ns' and 'kind'"
    for bad, shown in ((b"5.0", "5.0"), (b"true", "True"), (b'"7"', "'7'")):
        p.write_bytes(good + b'{"t_ns": ' + bad + b', "kind": "x"}\n')
        assert _err(r, p, True, []) == f"{p}: line 3 field 't_ns' = {shown} is not an integer (NaN?)"
    p.write_bytes(b'{"t_ns": 10, "kind": "a"}\n{"t_ns": 30, "kind": "b"}\n{"t_ns": 20, "kind": "c"}\n'
                  b'{"t_ns": 40, "kind": "d"}\n')
    assert _err(r, p, True, []) == f"{p}: line 3 field 't_ns' = 20 is out of order (previous 30)"


# ----------------------------------------------------------------------------- video


def test_find_video_prefers_the_named_file_then_the_standard_names(tmp_path: Path) -> None:
    """session.json's video.file when it exists, else video.avi, .mkv, .mp4 in that order, else None
    (catches ``or`` for ``and``, ``and {}`` for ``or {}``)."""
    f = R._find_video
    assert f(tmp_path, {}) is None
    (tmp_path / "video.mp4").write_bytes(b"")
    (tmp_path / "video.mkv").write_bytes(b"")
    assert f(tmp_path, {"video": None}) == tmp_path / "video.mkv"
    (tmp_path / "video.avi").write_bytes(b"")
    assert f(tmp_path, {"video": {"file": "clip.avi"}}) == tmp_path / "video.avi"  # named but absent
    (tmp_path / "clip.avi").write_bytes(b"")
    assert f(tmp_path, {"video": {"file": "clip.avi"}}) == tmp_path / "clip.avi"
    assert f(tmp_path, {"video": {"file": ""}}) == tmp_path / "video.avi"


def test_count_cv_frames(tmp_path: Path) -> None:
    """OpenCV's frame count of a container it opens; one it cannot open is an error, or (unclosed, with a
    warnings list) no frames and a warning (catches n from 1, ``-=``, ``+= 2``, the unclosed rule inverted)."""
    v = _cv_video(tmp_path / "video.mkv", 4)
    assert R._count_cv_frames(v) == 4
    junk = tmp_path / "video.mp4"
    junk.write_bytes(b"\x00garbage" * 100)
    assert _err(R._count_cv_frames, junk) == f"{junk}: unreadable video (OpenCV cannot open it)"
    assert _err(R._count_cv_frames, junk, False) == f"{junk}: unreadable video (OpenCV cannot open it)"
    assert _err(R._count_cv_frames, junk, True, []) == f"{junk}: unreadable video (OpenCV cannot open it)"
    w: list[str] = []
    assert R._count_cv_frames(junk, False, w) == 0
    assert w == ["video.mp4: unclosed .mp4 video is unreadable (only MJPG .avi survives a crash); no frames"]


def test_scan_video_paths(tmp_path: Path) -> None:
    """An MJPEG AVI gives its frame offsets; another container is counted by OpenCV; a closed session's
    unfinalised AVI is truncated; an empty one has no frames (catches the suffix test, complete lost)."""
    w: list[str] = []
    n, off, size = R._scan_video(_avi(tmp_path / "a.avi", 3), True, w)
    assert n == 3 and len(off) == 3 and len(size) == 3 and w == []
    assert R._scan_video(_cv_video(tmp_path / "b.mkv", 4), True, w) == (4, None, None)
    assert R._scan_video(_cv_video(tmp_path / "c.avi", 2), True, w) == (2, None, None)  # an AVI, not MJPEG
    u = _avi(tmp_path / "u.avi", 2, close=False)
    assert _err(R._scan_video, u, True, w) == f"{u}: truncated video (readable frames: 2, finalised: False)"
    n, off, size = R._scan_video(u, False, w)
    assert n == 2 and len(off) == 2 and w == []
    e = _avi(tmp_path / "e.avi", 0)
    n, off, size = R._scan_video(e, True, w)
    assert n == 0 and len(off) == 0 and w == []
    j = tmp_path / "junk.avi"
    j.write_bytes(b"RIFF\x00")
    assert _err(R._scan_video, j, True, w).startswith(f"{j}: unreadable video (")


def _zero_frame(video: Path, j: int) -> None:
    """Destroy the JPEG header of the j-th frame chunk of an MJPEG AVI."""
    data = bytearray(video.read_bytes())
    i = -1
    for _ in range(j + 1):
        i = data.find(b"00dc", i + 1)
    data[i + 8: i + 208] = b"\x00" * 200
    video.write_bytes(bytes(data))


def test_scan_video_samples_first_middle_last(tmp_path: Path) -> None:
    """Frames 0, n // 2 and n - 1 are test-decoded: a bad one among them is one warning; all three bad is a
    corrupt video; an unclosed session's bad last frame is dropped (catches each sample index changed, the
    decode test inverted, the drop rule's index or direction)."""
    for bad, want in (((0,), [0]), ((3,), [3]), ((6,), [6]), ((2,), []), ((0, 6), [0, 6])):
        v = _avi(tmp_path / f"v{bad}.avi", 7)
        for j in bad:
            _zero_frame(v, j)
        w: list[str] = []
        n, off, _ = R._scan_video(v, True, w)
        assert n == 7 and len(off) == 7
        assert w == [f"v{bad}.avi: frame {j} is not a decodable JPEG: that frame is unreadable" for j in want]
    v = _avi(tmp_path / "all.avi", 7)
    for j in (0, 3, 6):
        _zero_frame(v, j)
    assert _err(R._scan_video, v, True, []) == f"{v}: frames [0, 3, 6] are not decodable JPEGs (corrupt video)"
    v = _avi(tmp_path / "torn.avi", 5, close=False)
    _zero_frame(v, 4)
    w = []
    n, off, _ = R._scan_video(v, False, w)
    assert n == 4 and len(off) == 5 and w == ["torn.avi: last frame undecodable, dropped"]
    v = _avi(tmp_path / "mid.avi", 5, close=False)
    _zero_frame(v, 2)
    w = []
    assert R._scan_video(v, False, w)[0] == 5
    assert w == ["mid.avi: frame 2 is not a decodable JPEG: that frame is unreadable"]
    v = _avi(tmp_path / "two.avi", 2)
    _zero_frame(v, 1)
    w = []
    assert R._scan_video(v, True, w)[0] == 2 and w == ["two.avi: frame 1 is not a decodable JPEG: that frame is "
                                                          "unreadable"]


def test_match_frames_to_video(tmp_path: Path) -> None:
    """Equal counts pass; a closed session's mismatch names both counts and the video; an unclosed one's table
    is cut after the last frame the video holds (rows lost counted, index reset), or the extra video frames
    ignored (offsets cut) (catches ``>=``, the dropped mask inverted, pos index, ``+`` for ``-``, drop=False)."""
    frames = pd.DataFrame({"frame_index": [0, 1, 2, 3, 4, 5], "t_ns": [10, 20, 30, 40, 50, 60],
                           "dropped": [False, True, False, False, True, False]})  # 4 received
    v = tmp_path / "video.avi"
    off, size = np.array([100, 200, 300, 400, 500]), np.array([7, 8, 9, 10, 11])
    m = R._match_frames_to_video
    w: list[str] = []
    out = m(tmp_path, frames, v, 4, True, off, size, w)
    assert out[0] is frames and out[1] is off and out[2] is size and w == []
    fp = tmp_path / "frames.parquet"
    assert _err(m, tmp_path, frames, v, 3, True, off, size, w) == (
        f"{fp}: frame table is longer than the video: 4 non-dropped rows vs 3 frames in video.avi")
    assert _err(m, tmp_path, frames, None, 5, True, None, None, w) == (
        f"{fp}: frame table is shorter than the video: 4 non-dropped rows vs 5 frames in video")
    f2, o2, s2 = m(tmp_path, frames, v, 2, False, off, size, w)
    assert f2["frame_index"].tolist() == [0, 1, 2] and list(f2.index) == [0, 1, 2] and list(f2.columns) == FRAMES
    assert o2 is off and s2 is size
    assert w == ["frames: cut the frame table to the 2 frames the video holds (3 rows lost)"]
    w = []
    f3 = m(tmp_path, frames.iloc[1:].reset_index(drop=True), v, 0, False, None, None, w)[0]
    assert len(f3) == 1 and f3["frame_index"].tolist() == [1]  # only the dropped row before the first frame
    assert w == ["frames: cut the frame table to the 0 frames the video holds (4 rows lost)"]
    w = []
    f4, o4, s4 = m(tmp_path, frames, v, 5, False, off, size, w)
    assert f4 is frames and o4.tolist() == [100, 200, 300, 400] and s4.tolist() == [7, 8, 9, 10]
    assert w == ["video.avi: 1 frames beyond the frame table ignored"]
    w = []
    assert m(tmp_path, frames, None, 7, False, None, None, w)[1:] == (None, None)
    assert w == ["video: 3 frames beyond the frame table ignored"]


def test_unclosed_summary_exact() -> None:
    """What was read, the last time over all tables, the last frame's time, and the warnings that lost rows
    (catches iloc[-2]/[+1], an empty table not skipped, ``and``/``not in`` in the loss filter)."""
    frames = pd.DataFrame({"frame_index": [0, 1], "t_ns": [300, 500], "dropped": [False, False]})
    tables = {"frames": frames,
              "commands": pd.DataFrame({"t_ns": [100, 200, 700], "step": [0, 1, 2]}),
              "feedback": None,
              "truth": pd.DataFrame({"t_ns": pd.Series([], dtype=np.int64)})}
    w = ["commands.csv: skipped 1 malformed line(s) of 3 (file lines 3)", "something else",
         "video.avi: 2 frames beyond the frame table ignored", "frames: cut ... (4 rows lost)"]
    assert R._unclosed_summary(frames, tables, w) == (
        "unclosed session: read 2 frame rows and 3 command rows (last t_ns 700, last frame t_ns 500); whatever the "
        "recorder had not flushed before it stopped is missing; rows skipped or cut: commands.csv: skipped 1 "
        "malformed line(s) of 3 (file lines 3); video.avi: 2 frames beyond the frame table ignored; frames: cut "
        "... (4 rows lost)")
    empty = frames.iloc[:0]
    tables = {"frames": empty, "commands": pd.DataFrame({"t_ns": [5, 9]}), "feedback": None, "truth": None}
    assert R._unclosed_summary(empty, tables, ["nothing lost"]) == (
        "unclosed session: read 0 frame rows and 2 command rows (last t_ns 9, last frame t_ns None); whatever the "
        "recorder had not flushed before it stopped is missing")
    tables = {"frames": empty, "commands": pd.DataFrame({"t_ns": pd.Series([], dtype=np.int64)}), "feedback": None,
              "truth": None}
    assert R._unclosed_summary(empty, tables, []) == (
        "unclosed session: read 0 frame rows and 0 command rows (last t_ns None, last frame t_ns None); whatever the "
        "recorder had not flushed before it stopped is missing")


def test_nonfinite_rows_masks_and_warnings() -> None:
    """Per table with float columns, the rows holding NaN/inf in any of them, five listed then "…"; int/bool
    columns and absent tables skipped (catches the mask inverted, axis=None, the column filter, break for
    continue, [:6], ``>= 5``)."""
    nan, inf = np.nan, np.inf
    tables = {
        "frames": pd.DataFrame({"frame_index": [0, 1], "t_ns": [1, 2], "dropped": [True, False]}),
        "feedback": None,
        "commands": pd.DataFrame({"t_ns": list(range(8)), "step": list(range(8)),
                                  "q_cmd_1L": [1.0, nan, 1.0, inf, 1.0, -inf, 1.0, 1.0],
                                  "q_cmd_1R": [1.0, 1.0, nan, 1.0, 1.0, 1.0, nan, nan]}),
        "truth": pd.DataFrame({"t_ns": [1, 2, 3, 4, 5, 6], "x_0": [nan, 1.0, nan, nan, nan, nan]}),
        "other": pd.DataFrame({"t_ns": [1.0, np.nan], "y_0": [1.0, 2.0]}),  # t_ns is an int column: not looked at
    }
    w: list[str] = []
    got = R._nonfinite_rows(tables, w)
    assert sorted(got) == ["commands", "truth"]
    assert got["commands"].tolist() == [False, True, True, True, False, True, True, True]
    assert got["truth"].tolist() == [True, False, True, True, True, True]
    assert w == ["commands: 6 row(s) hold NaN/inf values (rows 1, 2, 3, 5, 6 …): never used as data (reason "
                 "nonfinite)",
                 "truth: 5 row(s) hold NaN/inf values (rows 0, 2, 3, 4, 5): never used as data (reason nonfinite)"]


# ----------------------------------------------------------------------------- whole sessions


def test_read_tables_missing_files(tmp_path: Path) -> None:
    """Closed: a missing frames/commands Parquet is an error, feedback/truth may be absent (the tables after an
    absent one are still read); unclosed: the same for the CSV streams, with its own message."""
    d = _session(tmp_path / "c", skip=("feedback",))
    s = read_session(d)
    assert s.feedback is None and s.truth is not None and s.truth["x_1"].tolist() == [4.0, 5.0]
    d = _session(tmp_path / "c2", skip=("commands",))
    assert _err(read_session, d) == f"{d / 'commands.parquet'}: missing file"
    d = _session(tmp_path / "u", complete=False, skip=("feedback", "commands"))
    assert _err(read_session, d) == (f"{d / 'commands.csv'}: missing file (unclosed session without its commands "
                                     f"stream)")
    d = _session(tmp_path / "u2", complete=False, skip=("feedback",))
    s = read_session(d)
    assert s.feedback is None and s.truth["step"].tolist() == [0, 1] and s.commands["q_cmd_1R"].tolist() == [
        30.25, 50.0, 70.0]


def test_unclosed_streams_are_validated_as_streams(tmp_path: Path) -> None:
    """A stream's rows get the same checks as Parquet, the message naming the stream; commands only are range
    checked (catches the stream's path lost, strict time off, the range check on the wrong table)."""
    t = _tables()
    t["feedback"].loc[1, "t_ns"] = 110
    d = _session(tmp_path / "u", complete=False, tables=t)
    assert _err(read_session, d) == (f"{d / 'feedback.csv'}: row 1 field 't_ns' = 110 repeats the previous row's "
                                     f"time (previous row 110): a broken clock (every row is one moment of the "
                                     f"one host clock)")
    t = _tables()
    t["commands"].loc[2, "q_cmd_1L"] = 400.0
    t["feedback"].loc[0, "q_meas_1L"] = 900.0  # measured values are not range checked
    d = _session(tmp_path / "u2", complete=False, tables=t)
    assert _err(read_session, d).startswith(f"{d / 'commands.csv'}: row 2 field 'q_cmd_1L' = 400.0 mm is outside")
    t = _tables()
    t["feedback"].loc[0, "q_meas_1L"] = 900.0
    d = _session(tmp_path / "c", tables=t)
    assert read_session(d).feedback["q_meas_1L"].tolist() == [900.0, 39.5]


def test_read_session_closed_exact(tmp_path: Path) -> None:
    """Every Session field of a closed session: tables, events, video path and frame offsets, no warnings
    (catches any argument of Session dropped or swapped, frames/commands/... mixed up)."""
    d = _session(tmp_path / "s")
    s = read_session(d)
    t = _tables()
    assert s.folder == d and s.complete is True and s.warnings == [] and s.meta["id"] == json.loads(
        (d / "session.json").read_text())["id"]
    assert s.video_path == d / "video.avi" and len(s._offsets) == 3 and len(s._sizes) == 3
    for name, got in (("frames", s.frames), ("commands", s.commands), ("feedback", s.feedback), ("truth", s.truth)):
        pd.testing.assert_frame_equal(got, t[name], check_dtype=False)
    assert s.events["kind"].tolist() == ["start", "stop"] and s.events["details"].tolist() == [{"policy": "p"}, {}]
    assert s.nonfinite == {} and s.unreadable_frames == set()


def test_sim_session_without_truth_warns_only_when_closed_and_sim(tmp_path: Path) -> None:
    """The one warning of a closed sim session without truth.parquet (catches ``or`` for ``and``, ``!=``
    "sim", the truth test inverted)."""
    assert read_session(_session(tmp_path / "a", skip=("truth",))).warnings == ["sim session without truth.parquet"]
    assert read_session(_session(tmp_path / "b", skip=("truth",), source="bench")).warnings == []
    assert read_session(_session(tmp_path / "c", source="bench")).warnings == []
    u = read_session(_session(tmp_path / "d", skip=("truth",), complete=False))
    assert not any("truth" in w for w in u.warnings)


def test_missing_video_needs_no_received_frame(tmp_path: Path) -> None:
    """No video file is an error naming the candidates and the count of received rows, even for one row; a
    table of dropped rows only needs none (catches ``>= 0``, ``> 1``, n_video from 1)."""
    d = _session(tmp_path / "a", n_video=None)
    assert _err(read_session, d) == f"{d}: missing video file (one of video.avi, video.mkv, video.mp4) for 3 frame rows"
    t = _tables()
    t["frames"]["dropped"] = [True, True, False, True]
    d = _session(tmp_path / "b", n_video=None, tables=t)
    assert _err(read_session, d) == f"{d}: missing video file (one of video.avi, video.mkv, video.mp4) for 1 frame rows"
    t["frames"]["dropped"] = [True, True, True, True]
    s = read_session(_session(tmp_path / "c", n_video=None, tables=t))
    assert s.video_path is None and s._offsets is None and len(s.frames) == 4 and s.warnings == []
    assert list(s.iter_video()) == []


def test_unclosed_session_summary_comes_first(tmp_path: Path) -> None:
    """An unclosed session's warnings start with the summary, then the others in order; a closed one has none
    (catches insert at 1, the summary given the wrong tables, complete inverted)."""
    d = _session(tmp_path / "u", complete=False, n_video=2)
    with open(d / "commands.csv", "ab") as f:
        f.write(b"400,3,1")
    s = read_session(d)
    assert not s.complete and len(s.frames) == 3 and s.frames["frame_index"].tolist() == [0, 1, 2]
    assert s.warnings == [
        "unclosed session: read 3 frame rows and 3 command rows (last t_ns 1300, last frame t_ns 1200); whatever "
        "the recorder had not flushed before it stopped is missing; rows skipped or cut: commands.csv: skipped 0 "
        "malformed line(s) of 3 and 7 bytes of a partial trailing line; frames: cut the frame table to the 2 "
        "frames the video holds (1 rows lost)",
        "commands.csv: skipped 0 malformed line(s) of 3 and 7 bytes of a partial trailing line",
        "frames: cut the frame table to the 2 frames the video holds (1 rows lost)"]
    assert [i for i, _ in s.iter_video()] == [0, 2]


# ----------------------------------------------------------------------------- iter_video


def _mean_levels(items) -> list[tuple[int, int]]:
    return [(i, int(round(float(img.mean())))) for i, img in items]


def test_iter_video_mjpeg_defaults_slices_and_color(tmp_path: Path) -> None:
    """Gray by default, BGR with color=True; start/stop/step slice the received rows; defaults start 0, step 1
    (catches each default changed, the dropped mask inverted, the color flag lost)."""
    t = _tables()
    t["frames"] = pd.DataFrame({"frame_index": [0, 1, 2, 3, 4, 5], "t_ns": [10, 20, 30, 40, 50, 60],
                                "dropped": [False, True, False, False, False, True]})
    s = read_session(_session(tmp_path / "s", n_video=4, tables=t))
    got = list(s.iter_video())
    assert [img.shape for _, img in got] == [(H, W)] * 4
    assert [(i, abs(m - _level(j)) <= 2) for j, (i, m) in enumerate(_mean_levels(got))] == [
        (0, True), (2, True), (3, True), (4, True)]
    assert [i for i, _ in s.iter_video(start=1, stop=4, step=2)] == [2, 4]
    assert [i for i, _ in s.iter_video(stop=2)] == [0, 2]
    col = list(s.iter_video(color=True, start=2))
    assert [i for i, _ in col] == [3, 4] and col[0][1].shape == (H, W, 3)
    assert abs(float(col[1][1].mean()) - _level(3)) <= 2


def test_iter_video_unreadable_modes(tmp_path: Path) -> None:
    """A frame that does not decode: skipped by default, None with "none", an error naming both its position and
    its frame_index with "raise"; every mode records it (catches the default mode, break for continue, the
    message, the frame_index recorded)."""
    t = _tables()  # received rows: frame_index 0, 2, 3
    d = _session(tmp_path / "s", n_video=3, tables=t)
    _zero_frame(d / "video.avi", 1)
    s = read_session(d)
    assert s.warnings == ["video.avi: frame 1 is not a decodable JPEG: that frame is unreadable"]
    assert [i for i, _ in s.iter_video()] == [0, 3] and s.unreadable_frames == {2}
    got = list(s.iter_video(unreadable="none"))
    assert [i for i, _ in got] == [0, 2, 3] and got[1][1] is None and got[2][1] is not None
    with pytest.raises(SessionError) as e:
        list(s.iter_video(unreadable="raise"))
    assert str(e.value) == f"{d / 'video.avi'}: frame 1 (frame_index 2) is not a decodable JPEG"


def test_iter_video_opencv_path(tmp_path: Path) -> None:
    """A non-AVI video is read through OpenCV: gray unless color, only the selected frames yielded, the reading
    stops after the last one; a video shorter than the table is an error naming where it ended (catches
    sel[-2]/[+1], ``last - 1``/``+ 2``, the grab path yielding, gray conversion lost or inverted)."""
    t = _tables()  # received rows: frame_index 0, 2, 3
    d = _session(tmp_path / "s", n_video=None, tables=t)
    _cv_video(d / "video.mkv", 3)
    s = read_session(d)
    assert s._offsets is None and s.video_path == d / "video.mkv"
    got = list(s.iter_video())
    assert [i for i, _ in got] == [0, 2, 3] and [img.shape for _, img in got] == [(H, W)] * 3
    assert [abs(m - _level(j)) <= 2 for j, (_, m) in enumerate(_mean_levels(got))] == [True] * 3
    sl = list(s.iter_video(start=1, step=5))
    assert [i for i, _ in sl] == [2] and abs(float(sl[0][1].mean()) - _level(1)) <= 2
    assert [i for i, _ in s.iter_video(start=1)] == [2, 3]
    assert [i for i, _ in s.iter_video(stop=1)] == [0]
    col = list(s.iter_video(color=True, start=2))
    assert [i for i, _ in col] == [3] and col[0][1].shape == (H, W, 3)
    longer = pd.DataFrame({"frame_index": [0, 1, 2, 3, 4], "t_ns": [1, 2, 3, 4, 5], "dropped": [False] * 5})
    s2 = R.Session(d, s.meta, longer, s.commands, None, s.events, None, True, [], d / "video.mkv")
    assert [i for i, _ in s2.iter_video(stop=3)] == [0, 1, 2]
    with pytest.raises(SessionError) as e:
        list(s2.iter_video(start=3))
    assert str(e.value) == f"{d / 'video.mkv'}: video ends at frame 3, frame table has 5"


def test_iter_video_opencv_empty_selection_reads_nothing(tmp_path: Path) -> None:
    """An empty slice reads no frame at all, so a one-frame video is enough (catches the empty case's ``-1``
    turned ``+1``, and a last index taken from an empty selection)."""
    one = _cv_video(tmp_path / "one.mkv", 1)
    frames = pd.DataFrame({"frame_index": [0, 1, 2], "t_ns": [1, 2, 3], "dropped": [False] * 3})
    s = R.Session(tmp_path, {}, frames, frames, None, frames, None, True, [], one)
    assert list(s.iter_video(start=5)) == []
    assert [i for i, _ in s.iter_video(stop=1)] == [0]


# ----------------------------------------------------------------------------- what the first edge tests left open


def test_scan_video_passes_complete_and_warnings_to_opencv_counting(tmp_path: Path) -> None:
    """A video OpenCV cannot open, not an MJPEG AVI (another container, or an AVI of another codec): a closed
    session's is an error, an unclosed one's is no frames and a warning (catches complete or warnings
    not passed on, or passed as None)."""
    junk = tmp_path / "video.mp4"
    junk.write_bytes(b"\x00garbage" * 100)
    other = tmp_path / "other.avi"  # an MJPEG AVI relabelled as codec ZZZZ: scanned, then handed to OpenCV
    other.write_bytes(_avi(tmp_path / "src.avi", 2).read_bytes().replace(b"MJPG", b"ZZZZ"))
    for v in (junk, other):
        assert _err(R._scan_video, v, True, []) == f"{v}: unreadable video (OpenCV cannot open it)"
        w: list[str] = []
        assert R._scan_video(v, False, w) == (0, None, None)
        assert w == [f"{v.name}: unclosed {v.suffix} video is unreadable (only MJPG .avi survives a crash); "
                     f"no frames"]


def test_load_meta_checks_families_for_apriltag_markers_without_a_board(tmp_path: Path) -> None:
    """AprilTag markers alone (empty board) still need known families (catches the marker test changed)."""
    d = tmp_path / "d"
    d.mkdir()
    meta = _meta(1)
    meta["camera"]["board"], meta["camera"]["tag_family"] = {}, "5X5_77"
    (d / "session.json").write_text(json.dumps(meta))
    assert "field 'camera.tag_family' = '5X5_77' is not a tag family OpenCV knows" in _err(R._load_meta, d)


def test_validate_table_passes_path_column_and_order_on(tmp_path: Path) -> None:
    """The messages of the column and boolean checks name this table's file and field; a bool column that
    comes before others does not stop their casts; a float32 column's fractional int is shown as float64
    (catches the path or field passed as None, the column names lost, break for continue, the float64
    conversion of the int check dropped)."""
    p = tmp_path / "frames.parquet"
    v = R._validate_table
    df = pd.DataFrame({"frame_index": [0, 1], "t_ns": [1, 2], "dropped": [False, True], "x_1": [0.5, 0.5]})
    assert _err(v, df, FRAMES, p, True).startswith(f"{p}: column 'x_1' is beyond robot.n_segments")
    df = pd.DataFrame({"frame_index": [0, 1], "t_ns": [1, 2], "dropped": ["no", "yes"]})
    assert _err(v, df, FRAMES, p, True) == (f"{p}: row 0 field 'dropped' = 'no' is not a boolean (true/false or "
                                            f"1/0; 2 such rows)")
    df = pd.DataFrame({"dropped": [True, False], "t_ns": [1.0, 2.0]})
    out = v(df, ["dropped", "t_ns"], p, True)
    assert out["t_ns"].dtype == np.int64 and out["dropped"].tolist() == [True, False]
    df = pd.DataFrame({"t_ns": [1, 2, 3], "step": np.array([0.0, 1.0, 2.5], np.float32),
                       "q_cmd_1L": [1.0] * 3, "q_cmd_1R": [2.0] * 3})
    assert _err(v, df, CMD, p, True) == f"{p}: row 2 field 'step' = {np.float64(2.5)!r} is not an integer"


def test_read_session_passes_complete_and_warnings_on(tmp_path: Path) -> None:
    """read_session hands complete and its warnings list to each reader: a closed session's truncated events
    or unfinalised video is an error, an unclosed one's partial event line and NaN rows are warnings
    (catches complete or warnings passed as None)."""
    d = _session(tmp_path / "ev", events=b'{"t_ns": 5, "kind": "start"}\n{"t_ns": 7, "ki')
    assert _err(read_session, d) == f"{d / 'events.jsonl'}: line 2 is not terminated (file truncated?)"
    d = _session(tmp_path / "vid", n_video=None)
    _avi(d / "video.avi", 3, close=False)
    assert _err(read_session, d) == f"{d / 'video.avi'}: truncated video (readable frames: 3, finalised: False)"
    t = _tables()
    t["commands"].loc[1, "q_cmd_1R"] = np.inf  # the CSV says inf (a NaN would be an empty, malformed field)
    d = _session(tmp_path / "u", complete=False, tables=t, events=b'{"t_ns": 5, "kind": "start"}\n{"t_')
    s = read_session(d)
    assert s.warnings[1:] == ["commands: 1 row(s) hold NaN/inf values (rows 1): never used as data (reason nonfinite)",
                              "events.jsonl: dropped a partial trailing line"]
    assert s.nonfinite["commands"].tolist() == [False, True, False] and s.events["kind"].tolist() == ["start"]


def test_read_session_frame_table_against_the_video(tmp_path: Path) -> None:
    """A closed session whose table has more received rows than the video is an error naming frames.parquet and
    the video; an unclosed one is cut with a warning (catches folder, video or complete passed as None)."""
    d = _session(tmp_path / "c", n_video=2)
    assert _err(read_session, d) == (f"{d / 'frames.parquet'}: frame table is longer than the video: 3 non-dropped "
                                     f"rows vs 2 frames in video.avi")
    d = _session(tmp_path / "u", n_video=4, complete=False)
    s = read_session(d)
    assert "video.avi: 1 frames beyond the frame table ignored" in s.warnings and len(s._offsets) == 3
