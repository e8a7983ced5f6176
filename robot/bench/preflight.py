"""Checks of an open :class:`~robot.bench.serial.SerialBench` before anything moves, and the live
camera-to-table mapping: what ``robot check`` prints, and what every command that moves the robot
runs first (``robot record``, ``robot bench-eval``, every ``evaluate`` item on ``evaluate.bench:
emulator | serial``; through :func:`robot.bench.factory.open_checked`)."""

from __future__ import annotations

import dataclasses
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from robot.bench.serial import calibration_problem
from robot.config import CameraConfig
from robot.motors.protocol import PROTOCOL_VERSION, Status
from robot.motors.transport import LinkError
from robot.session.meta import camera_matrix
from robot.vision.calibration import calibrate_from_images
from robot.vision.markers import VisionConfig, detect_blobs, detect_tags

if TYPE_CHECKING:
    from robot.params import Params


@dataclasses.dataclass(frozen=True)
class Check:
    ok: bool
    message: str
    required: bool = True  # False: informational (reported, never a reason to refuse)


class PreflightError(RuntimeError):
    """A required check failed: nothing was moved."""


def check_frame(image: np.ndarray, cam: CameraConfig, vcfg: VisionConfig) -> list[Check]:
    """Does the camera see every node marker and the board (``camera`` and ``vision`` of params)?"""
    out: list[Check] = []
    if image.shape[1] != cam.width or image.shape[0] != cam.height:
        out.append(Check(False, f"frame is {image.shape[1]}x{image.shape[0]}, params say {cam.width}x{cam.height}"))
    board = detect_tags(image, cam.board_family, vcfg)
    missing = sorted(set(cam.board) - set(board))
    out.append(Check(not missing, f"board tags ({cam.board_family}) seen {sorted(set(cam.board) & set(board))}"
                     + (f", missing {missing}" if missing else "")))
    if cam.marker == "apriltag":
        nodes = detect_tags(image, cam.tag_family, vcfg)
        missing = [i for i in cam.node_tag_ids if i not in nodes]
        out.append(Check(not missing, f"node tags ({cam.tag_family}) seen {len(cam.node_tag_ids) - len(missing)}/"
                         f"{len(cam.node_tag_ids)}" + (f", missing ids {missing}" if missing else "")))
    else:
        blobs = detect_blobs(image, vcfg)
        n = len(cam.node_tag_ids)
        out.append(Check(len(blobs) >= n, f"colour blobs seen {len(blobs)}, nodes {n}"))
    return out


def preflight(bench: Any, p: Params, camera_wait_s: float = 5.0) -> list[Check]:
    """The ``robot check`` list on an open bench: controller, protocol, calibration, status, camera,
    markers (``p.camera``, ``p.vision``). Only holds (no motion). A link failure is a failed check, not an
    exception."""
    r = bench.robot
    out: list[Check] = []
    try:
        fw = bench.firmware
        rtts = [bench.ctrl.ping() for _ in range(20)]
        out.append(Check(True, f"controller {fw.name} v{fw.version} on {bench.ctrl.link.port}: {fw.n_racks} racks, "
                         f"ping median {np.median(rtts) * 1e3:.2f} ms"))
        out.append(Check(fw.version == PROTOCOL_VERSION,
                         f"protocol version {fw.version} (host speaks {PROTOCOL_VERSION})"))
        q = bench.measured_positions()
        problem = calibration_problem(q, r, bench.cfg.limit_margin_mm)
        out.append(Check(problem is None, problem or "servo calibration: positions " + np.array2string(
            np.asarray(q), precision=1, max_line_width=200) + " mm"))
        feas = q is not None and bool(bench.bounds.is_feasible(q, tol=0.5))
        out.append(Check(feas, "current pose inside the controller's bounds" if feas else
                         "current pose outside the bounds: the first command will step it back inside",
                         required=False))
        flags = Status(bench.ctrl.read_state().status)
        out.append(Check(not (flags & (Status.ESTOP | Status.FAULT)), f"controller status {flags!r}"))
        if bench.camera is not None:
            t0 = time.monotonic()
            frame = None
            while time.monotonic() - t0 < camera_wait_s and frame is None:
                bench.hold()
                bench.wait_next_step()
                frame = bench.latest_frame()
            if frame is None:
                out.append(Check(False, f"camera: no frame within {camera_wait_s} s"))
            else:
                out.append(Check(True, f"camera: frame {frame.image.shape[1]}x{frame.image.shape[0]}"))
                out.extend(check_frame(frame.image, p.camera, p.vision))
    except LinkError as e:
        out.append(Check(False, f"servo link: {e}"))
    return out


def failed(checks: list[Check]) -> list[Check]:
    return [c for c in checks if c.required and not c.ok]


def live_mapping(bench: Any, p: Params, n_frames: int = 8, timeout_s: float = 5.0) -> Any:
    """Camera-to-table mapping from the board tags in a few live frames (the robot holds meanwhile);
    ``p.camera`` and ``p.vision`` of the typed params."""
    cam = p.camera
    images, last = [], -1
    t_end = time.monotonic() + timeout_s
    while len(images) < n_frames and time.monotonic() < t_end:
        bench.hold()
        bench.wait_next_step()
        f = bench.latest_frame()
        if f is not None and f.frame_index > last:
            images.append(f.image)
            last = f.frame_index
    if not images:
        raise RuntimeError(f"camera: no frame within {timeout_s} s")
    return calibrate_from_images(images, cam, p.vision, camera_matrix(cam),
                                 np.asarray(cam.dist, dtype=np.float64))
