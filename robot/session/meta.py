"""``session.json`` contents (SPEC §3) built from the typed configs."""

from __future__ import annotations

import copy
import dataclasses
import datetime as _dt
import math
import re
import uuid
from importlib.metadata import version
from typing import Any

import numpy as np

from robot.config import CameraConfig, RobotConfig, from_dict, git_commit
from robot.session.format import SCHEMA


def camera_matrix(camera: CameraConfig) -> np.ndarray:
    """Nominal pinhole K (3×3) from the horizontal field of view; square pixels, centred.

    fx = fy = (width / 2) / tan(hfov / 2); (cx, cy) = ((width − 1) / 2, (height − 1) / 2), the
    centre of the pixel grid in OpenCV's convention (pixel centres at integer coordinates).
    """
    f = 0.5 * camera.width / math.tan(math.radians(camera.hfov_deg) / 2)
    return np.array([[f, 0.0, (camera.width - 1) / 2], [0.0, f, (camera.height - 1) / 2], [0.0, 0.0, 1.0]])


def software_version() -> str:
    try:
        return version("robot")
    except Exception:  # not installed
        return "unknown"


def session_meta(
    robot_cfg: RobotConfig,
    camera_cfg: CameraConfig,
    source: str,
    control_hz: float,
    policy: Any,
    sim: dict[str, Any] | None = None,
    K: np.ndarray | None = None,
    dist: list[float] | None = None,
    session_id: str | None = None,
) -> dict[str, Any]:
    """Every field of SPEC §3's session.json (``complete`` false until the writer closes).

    ``K``/``dist`` default to the nominal camera model (:func:`camera_matrix`, ``camera.dist``);
    pass a calibration's values where one exists. ``policy`` is a name or a dict describing it.
    """
    if source not in ("bench", "sim"):
        raise ValueError(f"source must be 'bench' or 'sim', got {source!r}")
    if source == "sim" and sim is None:
        raise ValueError("a sim session needs sim={plant params, seed}")
    sha, dirty = git_commit()
    created = _dt.datetime.now(_dt.UTC)
    K = camera_matrix(camera_cfg) if K is None else np.asarray(K, dtype=float)
    meta: dict[str, Any] = {
        "schema": SCHEMA,
        "id": session_id or f"{created.strftime('%Y%m%dT%H%M%SZ')}-{uuid.uuid4().hex[:8]}",
        "created": created.isoformat().replace("+00:00", "Z"),
        "source": source,
        "robot": _robot_block(robot_cfg),
        "camera": _camera_block(camera_cfg, K, dist),
        "control_hz": float(control_hz),
        "policy": policy,
        "software": {"version": software_version(), "commit": sha, "dirty": dirty},
        "complete": False,
    }
    if sim is not None:
        meta["sim"] = sim
    return meta


def _robot_block(robot_cfg: RobotConfig) -> dict[str, Any]:
    """session.json's ``robot``: the geometry and the bounds in force."""
    return {
        "n_segments": robot_cfg.n_segments,
        "c_mm": list(robot_cfg.c_mm),
        "length_offset_mm": robot_cfg.length_offset_mm,
        "rack_min_mm": robot_cfg.rack_min_mm,
        "rack_max_mm": robot_cfg.rack_max_mm,
        "rate_limit_mm": robot_cfg.rate_limit_mm,
        "bounds": dataclasses.asdict(robot_cfg.bounds),
    }


def _camera_block(camera_cfg: CameraConfig, K: np.ndarray, dist: list[float] | None) -> dict[str, Any]:
    """session.json's ``camera``: the camera model (``K``, ``dist``: ``camera.dist`` when None) and the markers."""
    return {
        "fps": camera_cfg.fps,
        "width": camera_cfg.width,
        "height": camera_cfg.height,
        "K": K.tolist(),
        "dist": list(camera_cfg.dist if dist is None else dist),
        "marker": camera_cfg.marker,
        "tag_family": camera_cfg.tag_family,
        "tag_size_mm": camera_cfg.tag_size_mm,
        "node_tag_ids": list(camera_cfg.node_tag_ids),
        "board_family": camera_cfg.board_family,
        "board_tag_size_mm": camera_cfg.board_tag_size_mm,
        "board": {str(k): list(v) for k, v in camera_cfg.board.items()},
        "obstacle_family": camera_cfg.obstacle_family,
        "obstacle_tag_id": camera_cfg.obstacle_tag_id,
        "latency_ms": camera_cfg.latency_ms,
    }


def recording_order(meta: dict[str, Any], session_id: str) -> tuple[int, Any, str]:
    """Sort key: sessions in the order they were recorded, decided by data, not by the clock of a run.

    A twin session's order is its index in the collect run (``sim.session_index``): its ``created``
    is the moment a worker process started it, which two parallel workers swap from one run to the
    next (16 ms apart in a default collect), so it must not decide anything downstream. A bench
    session's order is its ``created`` time: the history of a robot that degrades.
    """
    sim = meta.get("sim")
    if isinstance(sim, dict) and isinstance(sim.get("session_index"), int):
        return (0, int(sim["session_index"]), session_id)
    return (1, str(meta.get("created", "")), session_id)


def camera_config_from_meta(meta: dict[str, Any]) -> dict[str, Any]:
    """The camera block of a session.json with board keys back as ints (readers' convenience)."""
    cam = dict(meta["camera"])
    cam["board"] = {int(k): v for k, v in cam.get("board", {}).items()}
    return cam


# --------------------------------------------------------------------------- reading side (SPEC §3)

_FAMILY_PREFIXES = ("DICT_APRILTAG_", "APRILTAG_", "DICT_", "TAG")


def canonical_family(name: Any, key: str = "tag_family") -> str:
    """One spelling for a tag family: ``36h11``, ``tag36h11``, ``APRILTAG_36h11`` → ``APRILTAG_36h11``.

    AprilTag families (``NNhMM``) take the ``APRILTAG_`` prefix cv2.aruco uses; other cv2.aruco
    dictionaries (``4X4_50``, ``DICT_6X6_250``, ``ARUCO_ORIGINAL``) lose ``DICT_``. Sessions come
    from other labs' recorders, which spell families differently (SPEC §3).
    """
    if not isinstance(name, str) or not name.strip():
        raise ValueError(f"{key}: expected a tag family name, got {name!r}")
    s = name.strip()
    up = s.upper()
    core = s
    for p in _FAMILY_PREFIXES:
        if up.startswith(p):
            core = s[len(p):]
            break
    m = re.fullmatch(r"(\d+)[hH](\d+)", core)
    if m:
        return f"APRILTAG_{m.group(1)}h{m.group(2)}"
    return core.upper() if not up.startswith("DICT_") else s[len("DICT_"):].upper()


def _num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


class _Checker:
    """Field checks of session.json whose errors name the file and the dotted key."""

    def __init__(self, path: Any, error: type[Exception]) -> None:
        self.path, self.error = path, error

    def fail(self, key: str, msg: str) -> Exception:
        return self.error(f"{self.path}: field {key!r} {msg}")

    def get(self, d: dict[str, Any], key: str, prefix: str = "") -> Any:
        full = f"{prefix}{key}"
        if not isinstance(d, dict) or key not in d:
            raise self.error(f"{self.path}: missing required field {full!r} (SPEC §3)")
        return d[key]

    def number(self, v: Any, key: str, positive: bool = False, nonneg: bool = False) -> float:
        if not _num(v):
            raise self.fail(key, f"= {v!r} is not a number")
        if not math.isfinite(v):
            raise self.fail(key, f"= {v!r} is not finite")
        if positive and v <= 0:
            raise self.fail(key, f"= {v!r} must be > 0")
        if nonneg and v < 0:
            raise self.fail(key, f"= {v!r} must be >= 0")
        return float(v)

    def integer(self, v: Any, key: str, minimum: int | None = None) -> int:
        if isinstance(v, bool) or not (isinstance(v, int) or (isinstance(v, float) and v.is_integer())):
            raise self.fail(key, f"= {v!r} is not an integer")
        if minimum is not None and v < minimum:
            raise self.fail(key, f"= {v!r} must be >= {minimum}")
        return int(v)

    def numbers(self, v: Any, key: str, length: int | None = None, positive: bool = False) -> list[float]:
        if not isinstance(v, list):
            raise self.fail(key, f"= {v!r} is not a list")
        if length is not None and len(v) != length:
            raise self.fail(key, f"has {len(v)} entries, needs {length}")
        return [self.number(x, f"{key}[{i}]", positive=positive) for i, x in enumerate(v)]


def _check_top(m: dict[str, Any], ck: _Checker) -> None:
    """The top-level fields: schema, id, source, complete, software, control_hz."""
    for k in ("schema", "id", "created", "source", "robot", "camera", "control_hz", "policy", "software",
              "complete"):
        ck.get(m, k)
    if m["source"] not in ("bench", "sim"):
        raise ck.fail("source", f"= {m['source']!r} must be 'bench' or 'sim'")
    if not isinstance(m["id"], str) or not m["id"]:
        raise ck.fail("id", f"= {m['id']!r} must be a non-empty string")
    if not isinstance(m["complete"], bool):
        raise ck.fail("complete", f"= {m['complete']!r} must be true or false")
    if m["source"] == "sim":
        ck.get(m, "sim")
    sw = m["software"]
    if not isinstance(sw, dict):
        raise ck.fail("software", "must be an object {version, commit}")
    for k in ("version", "commit"):
        ck.get(sw, k, "software.")
    m["control_hz"] = ck.number(m["control_hz"], "control_hz", positive=True)


def _check_robot(m: dict[str, Any], ck: _Checker) -> int:
    """The robot block (geometry, rack range, bounds per segment); returns n_segments."""
    r = m["robot"]
    if not isinstance(r, dict):
        raise ck.fail("robot", "must be an object")
    for k in ("n_segments", "c_mm", "length_offset_mm", "rack_min_mm", "rack_max_mm", "bounds"):
        ck.get(r, k, "robot.")
    n = r["n_segments"] = ck.integer(r["n_segments"], "robot.n_segments", minimum=1)
    r["c_mm"] = ck.numbers(r["c_mm"], "robot.c_mm", n, positive=True)
    r["length_offset_mm"] = ck.number(r["length_offset_mm"], "robot.length_offset_mm", nonneg=True)
    r["rack_min_mm"] = ck.number(r["rack_min_mm"], "robot.rack_min_mm")
    r["rack_max_mm"] = ck.number(r["rack_max_mm"], "robot.rack_max_mm")
    if r["rack_max_mm"] <= r["rack_min_mm"]:
        raise ck.fail("robot.rack_max_mm", f"= {r['rack_max_mm']} must exceed robot.rack_min_mm = {r['rack_min_mm']}")
    if "rate_limit_mm" in r:
        r["rate_limit_mm"] = ck.number(r["rate_limit_mm"], "robot.rate_limit_mm", positive=True)
    b = r["bounds"]
    if not isinstance(b, dict):
        raise ck.fail("robot.bounds", "must be an object {f_min, f_max} (polynomial coefficients per segment)")
    for side in ("f_min", "f_max"):
        coeffs = ck.get(b, side, "robot.bounds.")
        if not isinstance(coeffs, list) or len(coeffs) != n:
            got = len(coeffs) if isinstance(coeffs, list) else type(coeffs).__name__
            raise ck.fail(f"robot.bounds.{side}", f"needs {n} coefficient lists (n_segments), got {got}")
        b[side] = [ck.numbers(c, f"robot.bounds.{side}[{i}]") for i, c in enumerate(coeffs)]
        for i, c in enumerate(b[side]):
            if not c:
                raise ck.fail(f"robot.bounds.{side}[{i}]", "is empty (needs at least the constant term)")
    return n


def _check_camera_optics(m: dict[str, Any], ck: _Checker) -> None:
    """The camera block: an object with every required key; frame size, rate, intrinsics, distortion."""
    c = m["camera"]
    if not isinstance(c, dict):
        raise ck.fail("camera", "must be an object")
    for k in ("fps", "width", "height", "K", "dist", "marker", "tag_family", "tag_size_mm", "node_tag_ids", "board",
              "obstacle_tag_id"):
        ck.get(c, k, "camera.")
    c["fps"] = ck.number(c["fps"], "camera.fps", positive=True)
    c["width"] = ck.integer(c["width"], "camera.width", minimum=1)
    c["height"] = ck.integer(c["height"], "camera.height", minimum=1)
    K = c["K"]
    if not isinstance(K, list) or len(K) != 3:
        raise ck.fail("camera.K", "must be a 3×3 matrix (list of 3 rows)")
    c["K"] = [ck.numbers(row, f"camera.K[{i}]", 3) for i, row in enumerate(K)]
    if c["K"][0][0] <= 0 or c["K"][1][1] <= 0:
        raise ck.fail("camera.K", "focal lengths K[0][0], K[1][1] must be > 0")
    c["dist"] = ck.numbers(c["dist"], "camera.dist")
    if len(c["dist"]) not in (4, 5, 8, 12, 14):
        raise ck.fail("camera.dist", f"has {len(c['dist'])} coefficients (OpenCV takes 4, 5, 8, 12 or 14)")


def _check_camera_tags(c: dict[str, Any], ck: _Checker, n: int, path: Any, error: type[Exception]) -> None:
    """The camera block's markers: tag families and sizes, node ids (one per node), board, obstacle, latency."""
    if c["marker"] not in ("apriltag", "blob"):
        raise ck.fail("camera.marker", f"= {c['marker']!r} must be 'apriltag' or 'blob'")
    try:
        c["tag_family"] = canonical_family(c["tag_family"], "camera.tag_family")
        for k in ("board_family", "obstacle_family"):
            c[k] = canonical_family(c[k], f"camera.{k}") if c.get(k) is not None else c["tag_family"]
    except ValueError as e:
        raise error(f"{path}: {e}") from e
    c["tag_size_mm"] = ck.number(c["tag_size_mm"], "camera.tag_size_mm", positive=True)
    if c.get("board_tag_size_mm") is None:
        c["board_tag_size_mm"] = c["tag_size_mm"]
    c["board_tag_size_mm"] = ck.number(c["board_tag_size_mm"], "camera.board_tag_size_mm", positive=True)
    ids = c["node_tag_ids"]
    if not isinstance(ids, list) or len(ids) != n + 1:
        got = len(ids) if isinstance(ids, list) else type(ids).__name__
        raise ck.fail("camera.node_tag_ids", f"needs n_segments + 1 = {n + 1} ids (base first), got {got}")
    c["node_tag_ids"] = [ck.integer(v, f"camera.node_tag_ids[{i}]", minimum=0) for i, v in enumerate(ids)]
    if len(set(c["node_tag_ids"])) != len(ids):
        raise ck.fail("camera.node_tag_ids", f"= {ids} repeats an id")
    board = c["board"]
    if not isinstance(board, dict):
        raise ck.fail("camera.board", "must be an object {tag_id: [x_mm, y_mm]}")
    out_board: dict[str, list[float]] = {}
    for k, v in board.items():
        try:
            tid = int(k)
        except (TypeError, ValueError):
            raise ck.fail("camera.board", f"key {k!r} is not a tag id") from None
        out_board[str(tid)] = ck.numbers(v, f"camera.board.{k}", 2)
    c["board"] = out_board
    if c["obstacle_tag_id"] is not None:
        c["obstacle_tag_id"] = ck.integer(c["obstacle_tag_id"], "camera.obstacle_tag_id", minimum=0)
    if c.get("latency_ms") is not None:
        c["latency_ms"] = ck.number(c["latency_ms"], "camera.latency_ms", nonneg=True)


def validate_meta(meta: dict[str, Any], path: Any, error: type[Exception] = ValueError) -> dict[str, Any]:
    """Check every required session.json field (SPEC §3) and fill the optional ones from the session.

    Returns a normalised copy (the file is never rewritten): tag families in one spelling
    (:func:`canonical_family`), ``camera.board_family``/``obstacle_family`` defaulting to
    ``camera.tag_family``, ``camera.board_tag_size_mm`` to ``camera.tag_size_mm``,
    ``camera.obstacle_tag_id`` null when there is no obstacle, board keys as strings. Any
    missing, non-numeric, non-finite or inconsistent field raises ``error`` naming the file and
    the dotted key. Never reads this project's params.yaml: sessions come from other recorders.
    """
    ck = _Checker(path, error)
    m = copy.deepcopy(meta)
    _check_top(m, ck)
    n = _check_robot(m, ck)
    _check_camera_optics(m, ck)
    _check_camera_tags(m["camera"], ck, n, path, error)
    return m


SESSION_CAMERA_KEYS = ("fps", "width", "height", "dist", "marker", "tag_family", "tag_size_mm", "node_tag_ids",
                       "board_family", "board_tag_size_mm", "board", "obstacle_family", "obstacle_tag_id")


def session_camera_config(meta: dict[str, Any], base: CameraConfig) -> CameraConfig:
    """``base`` (params' camera section) with every marker/tag/board field taken from the session.

    What a session recorded wins: another lab's board family, tag size or ids must never be
    replaced by this project's params.yaml. Only fields a session does not carry (the twin's
    rendering geometry: hfov, height, tilt, nominal latency) come from ``base``. ``meta`` is a
    reader-validated session.json (optional keys already filled from the session).
    """
    d = dataclasses.asdict(base)
    cam = camera_config_from_meta(meta)
    for k in SESSION_CAMERA_KEYS:
        if k in cam:
            d[k] = cam[k]
    return from_dict(CameraConfig, d, "camera")
