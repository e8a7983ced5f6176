"""Typed params: the one reader of ``params.yaml``.

Every stage reads its own section, so an unrelated edit does not rerun it. Each
subsystem declares its config as a small dataclass beside its code and builds it
with :func:`from_dict`, which fails with the dotted name of a missing, unknown or
ill-typed key. Sections shared by several subsystems (the robot's geometry and
bounds, the camera) are declared here.
"""

from __future__ import annotations

import dataclasses
import difflib
import os
import subprocess
import types
import typing
from collections.abc import Iterable
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar("T")



def did_you_mean(word: str, choices: Iterable[str]) -> str:
    """``"; did you mean 'x'?"`` for the closest of ``choices`` (case-insensitive), else ``""``: the one
    suggestion of every "unknown name" message (CLI options, bench names, profiles)."""
    options = [str(c) for c in choices]
    lowered = {o.lower(): o for o in options}
    close = difflib.get_close_matches(str(word).lower(), list(lowered), n=1, cutoff=0.6)
    return f"; did you mean {lowered[close[0]]!r}?" if close else ""


class ParamsError(ValueError):
    """A params file or section does not match its dataclass; the message names the key."""


def require(ok: bool, key: str, rule: str, value: Any) -> None:
    """A range check of one knob: ``ParamsError("<key>: <rule>, got <value>")`` unless ``ok``.

    Write ``ok`` as the rule itself (``x > 0``, not ``not x <= 0``): a NaN fails every comparison,
    so it is rejected by the same line that rejects a value out of range.
    """
    if not ok:
        raise ParamsError(f"{key}: {rule}, got {value!r}")


# --------------------------------------------------------------------------- paths


def repo_root() -> Path:
    """The project root: ``DVC_ROOT`` when DVC sets it, else the nearest folder with params.yaml."""
    if os.environ.get("DVC_ROOT"):
        return Path(os.environ["DVC_ROOT"]).resolve()
    here = Path.cwd().resolve()
    for d in (here, *here.parents):
        if (d / "params.yaml").exists() or (d / ".git").exists():
            return d
    return here


def workdir_root() -> Path:
    """The folder the pipeline runs in (a DVC temp copy for queued experiments): where outs go."""
    here = Path.cwd().resolve()
    for d in (here, *here.parents):
        if (d / "params.yaml").exists():
            return d
    return here


def git_commit(root: Path | None = None) -> tuple[str, bool]:
    """(commit sha, dirty flag) of the checkout, or ("unknown", False) outside git."""
    root = root or workdir_root()
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = bool(
            subprocess.run(
                ["git", "status", "--porcelain", "--untracked-files=no"],
                cwd=root,
                capture_output=True,
                text=True,
                check=True,
            ).stdout.strip()
        )
        return sha, dirty
    except (OSError, subprocess.CalledProcessError):
        return "unknown", False


# --------------------------------------------------------------------------- loading


def load_params(path: str | Path | None = None) -> dict[str, Any]:
    """Read params.yaml (default: the working root's) as a plain dict."""
    path = Path(path) if path else workdir_root() / "params.yaml"
    try:
        with open(path) as f:
            data = yaml.safe_load(f)
    except FileNotFoundError as e:
        raise ParamsError(f"{path}: params file not found") from e
    except yaml.YAMLError as e:
        raise ParamsError(f"{path}: not valid YAML: {e}") from e
    if not isinstance(data, dict):
        raise ParamsError(f"{path}: top level must be a mapping of sections")
    return data


def deep_merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """Return base with override merged in recursively (profiles such as the tiny test profile)."""
    out = dict(base)
    for k, v in override.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = v
    return out


def _check_type(tp: Any, value: Any, name: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _check_type(a, value, name)
            except ParamsError as e:
                errors.append(str(e))
        raise ParamsError(f"{name}: {value!r} matches none of {tp}")
    if origin is typing.Literal:
        if value not in args:
            raise ParamsError(f"{name}: {value!r} is not one of {list(args)}")
        return value
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, name)
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ParamsError(f"{name}: expected a list, got {type(value).__name__} {value!r}")
        item_t = args[0] if args else Any
        return [_check_type(item_t, v, f"{name}[{i}]") for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise ParamsError(f"{name}: expected a mapping, got {type(value).__name__}")
        kt, vt = args if args else (Any, Any)
        return {
            _check_type(kt, k, f"{name}.<key>"): _check_type(vt, v, f"{name}.{k}") for k, v in value.items()
        }
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParamsError(f"{name}: expected a number, got {type(value).__name__} {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParamsError(f"{name}: expected an integer, got {type(value).__name__} {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ParamsError(f"{name}: expected true/false, got {type(value).__name__} {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ParamsError(f"{name}: expected a string, got {type(value).__name__} {value!r}")
        return value
    if isinstance(tp, type) and not isinstance(value, tp):
        raise ParamsError(f"{name}: expected {tp.__name__}, got {type(value).__name__} {value!r}")
    return value


def from_dict(cls: type[T], data: Any, name: str) -> T:
    """Build dataclass ``cls`` from a mapping; errors name the dotted key (e.g. ``sim.plant.e2.k``)."""
    if not isinstance(data, dict):
        raise ParamsError(f"{name}: expected a mapping, got {type(data).__name__} {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ParamsError(f"{name}.{unknown[0]}: unknown key (known: {', '.join(sorted(fields))})")
    kwargs = {}
    for fname, f in fields.items():
        dotted = f"{name}.{fname}"
        if fname not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ParamsError(f"{dotted}: missing key")
            continue
        kwargs[fname] = _check_type(hints[fname], data[fname], dotted)
    obj = cls(**kwargs)
    check = getattr(obj, "validate", None)
    if callable(check):
        check(name)
    return obj


def load_section(cls: type[T], section: str, params: dict[str, Any]) -> T:
    """Load one dotted section (e.g. ``"robot"`` or ``"sim.plant"``) of params into ``cls``."""
    node: Any = params
    for part in section.split("."):
        if not isinstance(node, dict) or part not in node:
            raise ParamsError(f"{section}: missing section (at {part!r})")
        node = node[part]
    return from_dict(cls, node, section)


# --------------------------------------------------------------------------- shared sections


@dataclasses.dataclass(frozen=True)
class BoundsConfig:
    """Coupling bounds q_L in [f_min(q_R), f_max(q_R)] per segment.

    Coefficients are ascending powers of q_R (numpy.polynomial convention):
    f(q_R) = a0 + a1 q_R + a2 q_R^2 + ... One list per segment, base to tip.
    """

    f_min: list[list[float]]
    f_max: list[list[float]]


@dataclasses.dataclass(frozen=True)
class RobotConfig:
    """Geometry and the bounds the controller enforces (SPEC §2)."""

    n_segments: int
    c_mm: list[float]
    length_offset_mm: float
    rack_min_mm: float
    rack_max_mm: float
    rate_limit_mm: float  # max |Δq| per rack per control step
    bounds: BoundsConfig

    def validate(self, name: str = "robot") -> None:
        n = self.n_segments
        if n < 1:
            raise ParamsError(f"{name}.n_segments: must be >= 1, got {n}")
        for key, val in (("c_mm", self.c_mm), ("bounds.f_min", self.bounds.f_min), ("bounds.f_max", self.bounds.f_max)):
            if len(val) != n:
                raise ParamsError(f"{name}.{key}: needs {n} entries (n_segments), got {len(val)}")
        require(all(c > 0 for c in self.c_mm), f"{name}.c_mm", "widths must be positive", self.c_mm)
        if not self.rack_min_mm < self.rack_max_mm:
            raise ParamsError(f"{name}.rack_min_mm: must be below rack_max_mm")
        require(self.rate_limit_mm > 0, f"{name}.rate_limit_mm", "must be positive", self.rate_limit_mm)


def robot_config(params: dict[str, Any]) -> RobotConfig:
    return load_section(RobotConfig, "robot", params)


@dataclasses.dataclass(frozen=True)
class CameraConfig:
    """The overhead camera, shared by the twin's renderer, the bench capture and curation.

    ``marker`` is "apriltag" (one tag per node, oriented with the node frame) or "blob"
    (colour blobs, headings rebuilt from the chords). The board maps tag id -> [x_mm, y_mm]
    of the tag centre in the robot frame. The camera looks down from ``height_mm`` above
    ``look_at_mm`` with a small tilt; K is built from the field of view.
    """

    fps: float
    width: int
    height: int
    hfov_deg: float
    dist: list[float]  # k1, k2, p1, p2, k3 (OpenCV order)
    height_mm: float
    look_at_mm: list[float]  # [x, y] on the table the optical axis passes through
    tilt_deg: list[float]  # [about x, about y] small tilts of the view
    marker: typing.Literal["apriltag", "blob"]
    tag_family: str  # node tags, cv2.aruco dictionary name without DICT_ (e.g. APRILTAG_36h11)
    tag_size_mm: float
    node_tag_ids: list[int]  # base first, N + 1 entries
    board_family: str
    board_tag_size_mm: float
    board: dict[int, list[float]]
    obstacle_family: str
    obstacle_tag_id: int | None  # None: no obstacle tag (SPEC §3 allows null)
    latency_ms: float  # nominal capture-to-availability latency (the twin's true value in sim)

    def validate(self, name: str = "camera") -> None:
        if len(self.dist) != 5:
            raise ParamsError(f"{name}.dist: needs 5 coefficients (k1 k2 p1 p2 k3)")
        if len(self.board) < 4:
            raise ParamsError(f"{name}.board: needs at least 4 reference tags, got {len(self.board)}")
        require(self.fps > 0, f"{name}.fps", "must be positive", self.fps)
        for key in ("width", "height"):
            require(getattr(self, key) > 0, f"{name}.{key}", "pixels, must be positive", getattr(self, key))
        require(0 < self.hfov_deg < 180, f"{name}.hfov_deg", "must be in (0, 180)", self.hfov_deg)
        for key in ("height_mm", "tag_size_mm", "board_tag_size_mm"):
            require(getattr(self, key) > 0, f"{name}.{key}", "must be positive", getattr(self, key))
        require(self.latency_ms >= 0, f"{name}.latency_ms", "must be >= 0", self.latency_ms)
        require(len(self.look_at_mm) == 2, f"{name}.look_at_mm", "needs [x, y]", self.look_at_mm)
        require(len(self.tilt_deg) == 2, f"{name}.tilt_deg", "needs [about x, about y]", self.tilt_deg)
        require(len(set(self.node_tag_ids)) == len(self.node_tag_ids), f"{name}.node_tag_ids",
                "ids must be distinct", self.node_tag_ids)


def camera_config(params: dict[str, Any]) -> CameraConfig:
    return load_section(CameraConfig, "camera", params)


def control_hz(params: dict[str, Any]) -> float:
    """The control rate of the benches (``bench.control_hz``): ``robot record``, the robot's loop and the
    twin's babbling (``collect``) read this one knob."""
    node = params.get("bench")
    if not isinstance(node, dict) or "control_hz" not in node:
        raise ParamsError("bench.control_hz: missing key")
    hz = node["control_hz"]
    if isinstance(hz, bool) or not isinstance(hz, (int, float)) or hz <= 0:
        raise ParamsError(f"bench.control_hz: a positive rate in Hz, got {hz!r}")
    return float(hz)
