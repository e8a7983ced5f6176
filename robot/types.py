"""Value types every layer shares: a camera frame as the host received it, and a bench event.

They sit at the bottom of the house (they import nothing of the project) so that cameras, the
session writer, the twin, the controller and the benches can all speak of frames and events
without importing one another. The shared clock is :mod:`robot.clock`, beside it at the bottom.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class Frame:
    """One camera frame as the host received it."""

    image: np.ndarray  # (H, W) uint8 grayscale or (H, W, 3) BGR
    t_capture_ns: int  # host timestamp of capture (what the session records as t_ns)
    frame_index: int  # the expected capture slot (gaps = dropped frames)


@dataclass
class Event:
    """One entry of the event log (``events.jsonl``)."""

    t_ns: int
    kind: str  # start, stop, estop, jam, snap, fault, gap, note, ...
    details: dict[str, Any] = field(default_factory=dict)
