"""Validating reader of ``robot-session/1`` folders, closed or not (never modifies them)."""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import pandas as pd
import pyarrow.parquet as pq

from robot.session.avi import AviError, read_jpeg_frame, scan_avi
from robot.session.format import (
    BOOL_COLUMNS,
    EVENTS,
    INT_COLUMNS,
    PARQUET,
    SCHEMA,
    SESSION_JSON,
    STREAMS,
    VIDEO_NAMES,
    SessionError,
    columns_for,
)
from robot.session.meta import validate_meta

RANGE_TOL_MM = 1e-6  # commands are clamped to the rack range exactly; this only absorbs float round-off


@dataclass
class Session:
    """One recorded session: metadata, tables (pandas) and lazy access to the video."""

    folder: Path
    meta: dict[str, Any]
    frames: pd.DataFrame
    commands: pd.DataFrame
    feedback: pd.DataFrame | None
    events: pd.DataFrame
    truth: pd.DataFrame | None
    complete: bool
    warnings: list[str] = field(default_factory=list)
    video_path: Path | None = None
    _offsets: np.ndarray | None = None  # MJPEG AVI frame offsets/sizes (own reader)
    _sizes: np.ndarray | None = None
    # per table, rows holding a NaN/inf value (SPEC §3: never data; curation excludes them, reason nonfinite)
    nonfinite: dict[str, np.ndarray] = field(default_factory=dict)
    unreadable_frames: set[int] = field(default_factory=set)  # frame_index of frames whose JPEG did not decode

    @property
    def n_segments(self) -> int:
        return int(self.meta["robot"]["n_segments"])

    @property
    def id(self) -> str:
        return str(self.meta["id"])

    def iter_video(self, color: bool = False, start: int = 0, stop: int | None = None, step: int = 1,
                   unreadable: Literal["skip", "none", "raise"] = "skip") -> Iterator[tuple[int, Any]]:
        """(frame_index, image) for the non-dropped rows in order; gray unless ``color``.

        ``start/stop/step`` slice the non-dropped rows (e.g. a sample for calibration). A frame whose
        JPEG does not decode costs that frame only: ``unreadable`` "skip" leaves it out, "none" yields
        ``(frame_index, None)`` (curation's per-frame gate, reason ``unreadable``), "raise" stops with a
        :class:`SessionError`; either way its frame_index is added to :attr:`unreadable_frames`.
        """
        kept = self.frames.loc[~self.frames["dropped"].to_numpy(), "frame_index"].to_numpy()
        sel = np.arange(len(kept))[start:stop:step]
        if self._offsets is not None:
            assert self.video_path is not None
            with open(self.video_path, "rb") as f:
                for j in sel:
                    img = read_jpeg_frame(f, int(self._offsets[j]), int(self._sizes[j]), color)
                    if img is None:
                        self.unreadable_frames.add(int(kept[j]))
                        if unreadable == "raise":
                            raise SessionError(f"{self.video_path}: frame {j} (frame_index {kept[j]}) is not a "
                                               f"decodable JPEG")
                        if unreadable == "skip":
                            continue
                    yield int(kept[j]), img
            return
        cap = cv2.VideoCapture(str(self.video_path))
        try:
            want = set(sel.tolist())
            last = int(sel[-1]) if len(sel) else -1
            for j in range(last + 1):
                if j in want:
                    ok, img = cap.read()
                else:
                    ok = cap.grab()
                    img = None
                if not ok:
                    raise SessionError(f"{self.video_path}: video ends at frame {j}, frame table has {len(kept)}")
                if img is not None:
                    if not color and img.ndim == 3:
                        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
                    yield int(kept[j]), img
        finally:
            cap.release()


def _fail(msg: str) -> SessionError:
    return SessionError(msg)


def _load_meta(folder: Path) -> dict[str, Any]:
    path = folder / SESSION_JSON
    if not folder.is_dir():
        raise _fail(f"{folder}: session folder not found")
    if not path.exists():
        raise _fail(f"{path}: missing file (every session has session.json)")
    try:
        meta = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise _fail(f"{path}: not valid JSON (line {e.lineno}: {e.msg})") from e
    if not isinstance(meta, dict):
        raise _fail(f"{path}: top level must be an object")
    if meta.get("schema") != SCHEMA:
        raise _fail(f"{path}: field 'schema' is {meta.get('schema')!r}, this reader knows {SCHEMA!r}")
    meta = validate_meta(meta, path, SessionError)
    cam = meta["camera"]
    if cam["marker"] == "apriltag" or cam["board"]:
        for k in ("tag_family", "board_family", "obstacle_family"):
            if not hasattr(cv2.aruco, f"DICT_{cam[k]}"):
                raise _fail(f"{path}: field 'camera.{k}' = {cam[k]!r} is not a tag family OpenCV knows "
                            f"(e.g. 36h11, tag16h5, APRILTAG_25h9, 4X4_50)")
    return meta


def _read_stream(path: Path, columns: list[str], warnings: list[str]) -> pd.DataFrame:
    """Rows of an append-only CSV stream: every well-formed line, malformed ones skipped and counted.

    A crash normally leaves at most a partial *last* line, but a disk or recorder fault can
    garble one in the middle: that line is skipped (not everything after it), and the warning
    says how many rows were lost and where, so the loss reported is the real one.
    """
    raw = path.read_bytes()
    end = raw.rfind(b"\n")
    if end < 0:
        raise _fail(f"{path}: no complete header line")
    cut = len(raw) - (end + 1)
    body = raw[: end + 1]
    header = body[: body.find(b"\n")].decode(errors="replace").split(",")
    _check_columns(header, columns, path)
    if header != columns:
        raise _fail(f"{path}: header {header} does not match the expected columns {columns}")
    lines = body.split(b"\n")[1:-1]
    ncol = len(columns)
    ints = [c in INT_COLUMNS for c in columns]
    bools = [c in BOOL_COLUMNS for c in columns]
    rows: list[list[Any]] = []
    bad: list[int] = []
    for k, ln in enumerate(lines):
        parts = ln.split(b",")
        if len(parts) != ncol:
            bad.append(k)
            continue
        try:
            row: list[Any] = []
            for v, is_int, is_bool in zip(parts, ints, bools):
                t = v.strip()
                if is_bool:
                    if t.lower() not in (b"true", b"false", b"1", b"0"):
                        raise ValueError(t)
                    row.append(t.lower() in (b"true", b"1"))
                elif is_int:
                    row.append(int(t))
                else:
                    row.append(float(t))
        except ValueError:
            bad.append(k)
            continue
        rows.append(row)
    df = pd.DataFrame(rows, columns=columns)
    for c, is_int, is_bool in zip(columns, ints, bools):
        df[c] = df[c].astype(bool if is_bool else np.int64 if is_int else np.float64)
    if bad or cut:
        where = ", ".join(str(b + 2) for b in bad[:5]) + (" …" if len(bad) > 5 else "")
        msg = f"{path.name}: skipped {len(bad)} malformed line(s) of {len(lines)}"
        if bad:
            msg += f" (file lines {where})"
        if cut:
            msg += f" and {cut} bytes of a partial trailing line"
        warnings.append(msg)
    return df


def _check_columns(cols: list[str], expected: list[str], path: Path) -> None:
    """Motor/pose columns beyond robot.n_segments mean the session.json and the table disagree."""
    exp = set(expected)
    pat = re.compile(r"^(q_cmd_|q_meas_)\d+[LR]$|^(x|y|th)_\d+$")
    extra = [c for c in cols if c not in exp and pat.match(str(c))]
    if extra:
        raise _fail(f"{path}: column {extra[0]!r} is beyond robot.n_segments (expected {len(expected)} columns "
                    f"{expected[:3] + ['…'] if len(expected) > 3 else expected}; {len(extra)} extra motor/pose "
                    f"column(s): n_segments in session.json too small?)")


def _read_parquet(path: Path) -> pd.DataFrame:
    try:
        return pq.read_table(path).to_pandas()
    except Exception as e:
        raise _fail(f"{path}: unreadable Parquet ({type(e).__name__}: {e})") from e


def _validate_table(df: pd.DataFrame, columns: list[str], path: Path, strict_time: bool) -> pd.DataFrame:
    _check_columns([str(c) for c in df.columns], columns, path)
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise _fail(f"{path}: missing column {missing[0]!r} (expected {columns})")
    df = df[columns].copy()
    for c in columns:
        s = df[c]
        if c in BOOL_COLUMNS:
            df[c] = _bool_column(s, c, path)
            continue
        if not pd.api.types.is_numeric_dtype(s) or pd.api.types.is_bool_dtype(s):
            num = pd.to_numeric(s, errors="coerce")
            bad = np.flatnonzero(num.isna().to_numpy() & s.notna().to_numpy()
                                 & ~s.astype(str).str.strip().str.lower().isin(["nan", "none", ""]).to_numpy())
            if bad.size:
                r = int(bad[0])
                raise _fail(f"{path}: row {r} field {c!r} = {s.iloc[r]!r} is not a number "
                            f"({bad.size} such rows)")
            s = num
        if c in INT_COLUMNS:
            # pandas' nullable dtypes (Int64, Float64, boolean: what pyarrow gives a column with nulls) hold pd.NA
            if pd.api.types.is_integer_dtype(s):
                badi = np.flatnonzero(s.isna().to_numpy())
                v = None
            else:
                v = s.to_numpy(dtype=np.float64, na_value=np.nan)
                badi = np.flatnonzero(~np.isfinite(v))
            if badi.size:
                raise _fail(f"{path}: row {int(badi[0])} field {c!r} is NaN/null/inf ({badi.size} such rows)")
            if v is not None:
                badi = np.flatnonzero(v != np.round(v))
                if badi.size:
                    raise _fail(f"{path}: row {int(badi[0])} field {c!r} = {v[badi[0]]!r} is not an integer")
            df[c] = s.astype(np.int64)
        else:
            df[c] = s.astype(np.float64)
    t = df["t_ns"].to_numpy()
    r = _first_out_of_order(t, strict_time)
    if r is not None:
        what = "repeats the previous row's time" if t[r] == t[r - 1] else "is out of order"
        raise _fail(f"{path}: row {r} field 't_ns' = {t[r]} {what} (previous row {t[r - 1]}): a broken clock "
                    "(every row is one moment of the one host clock)")
    if "frame_index" in df:
        fi = df["frame_index"].to_numpy()
        r = _first_out_of_order(fi, strict=True)
        if r is not None:
            raise _fail(f"{path}: row {r} field 'frame_index' = {fi[r]} does not increase (previous {fi[r - 1]})")
    if "step" in df:
        st = df["step"].to_numpy()
        r = _first_out_of_order(st, strict=True)
        if r is not None:
            raise _fail(f"{path}: row {r} field 'step' = {st[r]} does not increase (previous {st[r - 1]})")
    return df


def _bool_column(s: pd.Series, c: str, path: Path) -> pd.Series:
    """A bool column: booleans, 0/1 or the strings true/false; anything else ("yes", null) names its row."""
    if pd.api.types.is_bool_dtype(s) and not s.isna().any():  # a nullable boolean's NA is named below
        return s.astype(bool)
    text = s.astype(str).str.strip().str.lower()
    ok = text.isin(["true", "false", "1", "0", "1.0", "0.0"]).to_numpy() & s.notna().to_numpy()
    if not ok.all():
        r = int(np.flatnonzero(~ok)[0])
        raise _fail(f"{path}: row {r} field {c!r} = {s.iloc[r]!r} is not a boolean (true/false or 1/0; "
                    f"{int((~ok).sum())} such rows)")
    return text.isin(["true", "1", "1.0"])


def _check_command_range(df: pd.DataFrame, meta: dict[str, Any], path: Path) -> None:
    """Commands as sent lie in the rack range of session.json (every bench clamps to it): a command
    outside is impossible, an error naming the first such row and column (NaN/inf: ``nonfinite``)."""
    lo, hi = float(meta["robot"]["rack_min_mm"]), float(meta["robot"]["rack_max_mm"])
    cols = [c for c in df.columns if str(c).startswith("q_cmd_")]
    q = df[cols].to_numpy(np.float64)
    bad = np.isfinite(q) & ((q < lo - RANGE_TOL_MM) | (q > hi + RANGE_TOL_MM))
    if bad.any():
        r, k = (int(v[0]) for v in np.nonzero(bad))
        raise _fail(f"{path}: row {r} field {cols[k]!r} = {float(q[r, k])!r} mm is outside the rack range [{lo:g}, {hi:g}] "
                    f"mm of session.json robot.rack_min_mm/rack_max_mm: an impossible command "
                    f"({int(bad.any(axis=1).sum())} such rows)")


def _first_out_of_order(v: np.ndarray, strict: bool) -> int | None:
    """The first row whose value is below (``strict``: not above) the previous row's, else None."""
    d = np.diff(v)
    bad = np.flatnonzero(d <= 0 if strict else d < 0)
    return int(bad[0]) + 1 if bad.size else None


def _read_events(path: Path, complete: bool, warnings: list[str]) -> pd.DataFrame:
    rows: list[dict[str, Any]] = []
    if path.exists():
        raw = path.read_bytes()
        lines = raw.split(b"\n")
        tail = lines.pop()  # bytes after the last newline (empty when the file ends cleanly)
        if tail.strip():
            if complete:
                raise _fail(f"{path}: line {len(lines) + 1} is not terminated (file truncated?)")
            warnings.append(f"{path.name}: dropped a partial trailing line")
        for k, ln in enumerate(lines):
            if not ln.strip():
                continue
            try:
                obj = json.loads(ln)
            except json.JSONDecodeError as e:
                if not complete and k == len(lines) - 1:
                    warnings.append(f"{path.name}: dropped a malformed last line")
                    break
                raise _fail(f"{path}: line {k + 1} is not valid JSON ({e.msg})") from e
            if not isinstance(obj, dict) or "t_ns" not in obj or "kind" not in obj:
                raise _fail(f"{path}: line {k + 1} needs fields 't_ns' and 'kind'")
            t = obj["t_ns"]
            if isinstance(t, bool) or not isinstance(t, int):
                raise _fail(f"{path}: line {k + 1} field 't_ns' = {t!r} is not an integer (NaN?)")
            rows.append({"t_ns": t, "kind": str(obj["kind"]), "details": obj.get("details") or {}})
    elif complete:
        raise _fail(f"{path}: missing file")
    df = pd.DataFrame(rows, columns=["t_ns", "kind", "details"])
    df["t_ns"] = df["t_ns"].astype(np.int64)
    t = df["t_ns"].to_numpy()
    r = _first_out_of_order(t, strict=False)
    if r is not None:
        raise _fail(f"{path}: line {r + 1} field 't_ns' = {t[r]} is out of order (previous {t[r - 1]})")
    return df


def _find_video(folder: Path, meta: dict[str, Any]) -> Path | None:
    name = (meta.get("video") or {}).get("file")
    if name and (folder / name).exists():
        return folder / name
    for n in VIDEO_NAMES:
        if (folder / n).exists():
            return folder / n
    return None


def _count_cv_frames(path: Path, complete: bool = True, warnings: list[str] | None = None) -> int:
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        if not complete and warnings is not None:  # OpenCV-written containers are finalised only at close
            warnings.append(f"{path.name}: unclosed {path.suffix} video is unreadable (only MJPG .avi survives a "
                            f"crash); no frames")
            return 0
        raise _fail(f"{path}: unreadable video (OpenCV cannot open it)")
    n = 0
    while cap.grab():
        n += 1
    cap.release()
    return n


def _read_tables(folder: Path, meta: dict[str, Any], complete: bool,
                 warnings: list[str]) -> dict[str, pd.DataFrame | None]:
    """The four tables, validated: Parquet of a closed session, the JSONL streams of an unclosed one.

    feedback and truth may be absent (None); frames and commands may not.
    """
    n = int(meta["robot"]["n_segments"])
    tables: dict[str, pd.DataFrame | None] = {}
    for table in ("frames", "commands", "feedback", "truth"):
        cols = columns_for(table, n)
        pth = folder / PARQUET[table]
        stream = folder / STREAMS[table]
        if complete:
            if pth.exists():
                df = _read_parquet(pth)
            elif table in ("feedback", "truth"):
                tables[table] = None
                continue
            else:
                raise _fail(f"{pth}: missing file")
        else:
            if stream.exists():
                df = _read_stream(stream, cols, warnings)
                pth = stream
            elif table in ("feedback", "truth"):
                tables[table] = None
                continue
            else:
                raise _fail(f"{stream}: missing file (unclosed session without its {table} stream)")
        tables[table] = _validate_table(df, cols, pth, strict_time=True)
        if table == "commands":
            _check_command_range(tables[table], meta, pth)
    return tables


def _nonfinite_rows(tables: dict[str, pd.DataFrame | None], warnings: list[str]) -> dict[str, np.ndarray]:
    """Per table, the rows holding a NaN/inf float (SPEC §3: never data), each table with one warning."""
    nonfinite: dict[str, np.ndarray] = {}
    for table, df in tables.items():
        if df is None:
            continue
        fcols = [c for c in df.columns if c not in INT_COLUMNS | BOOL_COLUMNS]
        if not fcols:
            continue
        bad = ~np.isfinite(df[fcols].to_numpy(np.float64)).all(axis=1)
        if bad.any():
            nonfinite[table] = bad
            rows = np.flatnonzero(bad)
            where = ", ".join(str(r) for r in rows[:5]) + (" …" if rows.size > 5 else "")
            warnings.append(f"{table}: {rows.size} row(s) hold NaN/inf values (rows {where}): never used as data "
                            f"(reason nonfinite)")
    return nonfinite


def _scan_video(video: Path, complete: bool,
                warnings: list[str]) -> tuple[int, np.ndarray | None, np.ndarray | None]:
    """Frames in the video, and (MJPEG AVI) each frame's offset and size for random access."""
    if video.suffix != ".avi":
        return _count_cv_frames(video, complete, warnings), None, None
    try:
        scan = scan_avi(video)
    except AviError as e:
        raise _fail(f"{video}: unreadable video ({e})") from e
    if scan.handler.upper() != "MJPG":
        return _count_cv_frames(video, complete, warnings), None, None
    offsets, sizes = scan.offsets, scan.sizes
    n_video = len(offsets)
    if complete and (scan.truncated or not scan.finalised):
        raise _fail(f"{video}: truncated video (readable frames: {n_video}, finalised: {scan.finalised})")
    if not n_video:
        return n_video, offsets, sizes
    with open(video, "rb") as f:  # garbage in place of JPEGs, early: first, middle and last frame
        sample = sorted({0, n_video // 2, n_video - 1})
        bad = [j for j in sample if read_jpeg_frame(f, int(offsets[j]), int(sizes[j])) is None]
    if len(bad) == len(sample):
        raise _fail(f"{video}: frames {bad} are not decodable JPEGs (corrupt video)")
    if not complete and n_video - 1 in bad:  # the frame a crash was writing: torn, not part of the session
        n_video -= 1
        bad.remove(n_video)
        warnings.append(f"{video.name}: last frame undecodable, dropped")
    for j in bad:  # one bad frame costs one frame (curation: reason unreadable)
        warnings.append(f"{video.name}: frame {j} is not a decodable JPEG: that frame is unreadable")
    return n_video, offsets, sizes


def _match_frames_to_video(folder: Path, frames: pd.DataFrame, video: Path | None, n_video: int, complete: bool,
                           offsets: np.ndarray | None, sizes: np.ndarray | None, warnings: list[str]
                           ) -> tuple[pd.DataFrame, np.ndarray | None, np.ndarray | None]:
    """A closed session's frame table must match its video; an unclosed one's is cut to the shorter."""
    n_rows = int((~frames["dropped"]).sum())
    if n_video == n_rows:
        return frames, offsets, sizes
    if complete:
        longer = "longer" if n_rows > n_video else "shorter"
        raise _fail(f"{folder / PARQUET['frames']}: frame table is {longer} than the video: {n_rows} "
                    f"non-dropped rows vs {n_video} frames in {video.name if video else 'video'}")
    if n_video < n_rows:
        pos = np.flatnonzero(~frames["dropped"].to_numpy())
        cut_at = int(pos[n_video]) if n_video < len(pos) else len(frames)
        warnings.append(f"frames: cut the frame table to the {n_video} frames the video holds "
                        f"({len(frames) - cut_at} rows lost)")
        return frames.iloc[:cut_at].reset_index(drop=True), offsets, sizes
    warnings.append(f"{video.name if video else 'video'}: {n_video - n_rows} frames beyond the frame table "
                    f"ignored")
    if offsets is not None:
        offsets, sizes = offsets[:n_rows], sizes[:n_rows]
    return frames, offsets, sizes


def _unclosed_summary(frames: pd.DataFrame, tables: dict[str, pd.DataFrame | None], warnings: list[str]) -> str:
    """The first warning of an unclosed session: what was read, up to when, and which rows were lost."""
    tcut = int(frames["t_ns"].iloc[-1]) if len(frames) else None
    last = max((int(df["t_ns"].iloc[-1]) for df in tables.values() if df is not None and len(df)), default=None)
    skipped = [w for w in warnings if "malformed line" in w or "frames beyond" in w or "rows lost" in w]
    loss = ("; rows skipped or cut: " + "; ".join(skipped)) if skipped else ""
    return (f"unclosed session: read {len(frames)} frame rows and "
            f"{len(tables['commands'])} command rows (last t_ns {last}, last frame t_ns {tcut}); "
            f"whatever the recorder had not flushed before it stopped is missing{loss}")


def read_session(folder: str | Path) -> Session:
    """Read and validate one session folder; raise :class:`SessionError` naming file, row and field.

    A closed session (``complete: true``) must be exactly consistent. An unclosed one (a crash,
    or a recording in progress) is read from its streams up to the last good row; the frame
    table is cut to the frames the video actually holds, and ``warnings`` says what was lost.
    """
    folder = Path(folder)
    meta = _load_meta(folder)
    complete = bool(meta["complete"])
    warnings: list[str] = []
    tables = _read_tables(folder, meta, complete, warnings)
    nonfinite = _nonfinite_rows(tables, warnings)
    if meta.get("source") == "sim" and complete and tables["truth"] is None:
        warnings.append("sim session without truth.parquet")
    events = _read_events(folder / EVENTS, complete, warnings)
    frames = tables["frames"]
    assert frames is not None
    n_rows = int((~frames["dropped"]).sum())
    video = _find_video(folder, meta)
    offsets = sizes = None
    if video is None:
        if n_rows > 0:
            raise _fail(f"{folder}: missing video file (one of {', '.join(VIDEO_NAMES)}) for {n_rows} frame rows")
        n_video = 0
    else:
        n_video, offsets, sizes = _scan_video(video, complete, warnings)
    frames, offsets, sizes = _match_frames_to_video(folder, frames, video, n_video, complete, offsets, sizes,
                                                    warnings)
    if not complete:
        warnings.insert(0, _unclosed_summary(frames, tables, warnings))
    if "frames" in nonfinite:  # frames has no float column today; keep the mask aligned if one appears
        nonfinite["frames"] = nonfinite["frames"][: len(frames)]
    return Session(folder, meta, frames, tables["commands"], tables["feedback"], events,
                   tables["truth"], complete, warnings, video, offsets, sizes, nonfinite)
