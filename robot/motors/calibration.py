"""Servo calibration: counts ↔ mm per rack and homing offsets, in a JSON file the CLI writes.

``counts = offset_counts[k] + counts_per_mm[k] · q_mm`` for rack k (order [q1L, q1R, ...]).
``counts_per_mm`` comes from the drive train (encoder counts per revolution over the pinion's
travel per revolution; params ``bench.counts_per_mm``); the offsets are read at the
reference pose: every rack at ``reference_mm`` (the straight, retracted pose the robot is
assembled in). The bench refuses to move without a file whose rack count matches the robot.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
from pathlib import Path
from typing import Any

import numpy as np

from robot.io import write_json_atomic
from robot.motors.servo_controller import ServoController

SCHEMA = "robot-servo-calibration/1"


class CalibrationError(RuntimeError):
    """No usable servo calibration: the bench must not move."""


@dataclasses.dataclass(frozen=True)
class ServoCalibration:
    counts_per_mm: list[float]
    offset_counts: list[float]
    reference_mm: float
    created: str = ""
    firmware: str = ""
    port: str = ""

    @property
    def n_racks(self) -> int:
        return len(self.offset_counts)

    def to_counts(self, q_mm: np.ndarray) -> np.ndarray:
        q = np.asarray(q_mm, dtype=np.float64)
        return np.rint(np.asarray(self.offset_counts) + np.asarray(self.counts_per_mm) * q).astype(np.int64)

    def to_mm(self, counts: np.ndarray) -> np.ndarray:
        c = np.asarray(counts, dtype=np.float64)
        return (c - np.asarray(self.offset_counts)) / np.asarray(self.counts_per_mm)

    def to_json(self) -> dict[str, Any]:
        return {"schema": SCHEMA, **dataclasses.asdict(self)}

    def save(self, path: str | Path) -> None:
        write_json_atomic(path, self.to_json())

    @classmethod
    def load(cls, path: str | Path, n_racks: int) -> ServoCalibration:
        """Read and check a calibration file; :class:`CalibrationError` says what is wrong."""
        path = Path(path)
        if not path.exists():
            raise CalibrationError(
                f"no servo calibration at {path}: run `robot calibrate-servos` with the robot in its "
                "reference pose before moving it"
            )
        try:
            d = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise CalibrationError(f"{path}: unreadable calibration: {e}") from e
        if not isinstance(d, dict) or d.get("schema") != SCHEMA:
            raise CalibrationError(f"{path}: not a {SCHEMA} file")
        try:
            cal = cls(
                counts_per_mm=[float(v) for v in d["counts_per_mm"]],
                offset_counts=[float(v) for v in d["offset_counts"]],
                reference_mm=float(d["reference_mm"]),
                created=str(d.get("created", "")),
                firmware=str(d.get("firmware", "")),
                port=str(d.get("port", "")),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise CalibrationError(f"{path}: malformed calibration: {e}") from e
        if cal.n_racks != n_racks or len(cal.counts_per_mm) != n_racks:
            raise CalibrationError(f"{path}: calibrated for {cal.n_racks} racks, the robot has {n_racks} (2N)")
        if not all(np.isfinite(cal.counts_per_mm)) or any(abs(v) < 1e-9 for v in cal.counts_per_mm):
            raise CalibrationError(f"{path}: counts_per_mm must be finite and non-zero")
        if not all(np.isfinite(cal.offset_counts)):
            raise CalibrationError(f"{path}: offsets must be finite")
        return cal


def calibrate_at_reference(
    ctrl: ServoController, counts_per_mm: float | list[float], reference_mm: float, port: str = ""
) -> ServoCalibration:
    """Read every servo with the robot held in its reference pose and derive the offsets."""
    info = ctrl.check_racks()
    n = ctrl.n_racks
    scale = np.broadcast_to(np.asarray(counts_per_mm, dtype=np.float64), (n,)).copy()
    reads = np.stack([ctrl.read_state().positions for _ in range(5)]).astype(np.float64)
    if np.ptp(reads, axis=0).max() > max(2.0, 0.05 * np.abs(scale).max()):
        raise CalibrationError("servo readings are not steady: is the robot still moving?")
    pos = np.median(reads, axis=0)
    offsets = pos - scale * reference_mm
    return ServoCalibration(
        counts_per_mm=scale.tolist(),
        offset_counts=offsets.tolist(),
        reference_mm=float(reference_mm),
        created=_dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        firmware=f"{info.name} v{info.version}",
        port=port,
    )
