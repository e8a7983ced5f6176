"""``control.model_less.actuation``: derived from ``sim.plant``, ``sim.capture`` and ``camera.fps`` where a
controller is built (robot.experiments.registry.control_with_actuation, issue 28: robot.control imports
nothing from robot.sim; params.yaml has no such key, so ``p.control`` leaves it empty). The numbers are the ones
the control loader derived before the move, on the live params.yaml, to the bit (float.hex)."""

from __future__ import annotations

import dataclasses

from robot.config import repo_root
from robot.control.online import Actuation
from robot.experiments.registry import control_with_actuation
from robot.params import load_checked

# what robot.control.config.control_config(params).model_less.actuation gave before issue 28 moved it
LIVE = {"backlash_mm": "0x1.3333333333333p-2", "quantum_mm": "0x1.999999999999ap-5", "slip_mm": "0x1.3333333333333p-1",
        "slip_curvature_rad": "0x1.47ae147ae147bp-6", "slip_width_rad": "0x1.eb851eb851eb8p-4",
        "slip_correlation_s": "0x1.3333333333333p-2", "frame_s": "0x1.1111111111111p-5",
        "timing_rel": "0x1.70a3d70a3d70ap-4", "vision_sd_mm": "0x1.47ae147ae147bp-6"}
# the same with E6 and E5 off, camera.fps 24, sim.capture.latency_jitter_ms 1.7 (an effect that is off adds nothing)
OFF = {"backlash_mm": "0x0.0p+0", "quantum_mm": "0x0.0p+0", "slip_mm": "0x0.0p+0", "slip_curvature_rad": "0x0.0p+0",
       "slip_width_rad": "0x1.eb851eb851eb8p-4", "slip_correlation_s": "0x1.3333333333333p-2",
       "frame_s": "0x1.5555555555555p-5", "timing_rel": "0x1.4e3bcd35a8587p-5", "vision_sd_mm": "0x1.47ae147ae147bp-6"}


def _hex(a: Actuation | None) -> dict[str, str]:
    assert isinstance(a, Actuation)
    return {k: float(v).hex() for k, v in dataclasses.asdict(a).items()}


def test_actuation_of_the_live_params_is_unchanged() -> None:
    p = load_checked(repo_root() / "params.yaml")
    assert p.control.model_less.actuation is None, "not a params key: derived where a controller is built"
    assert _hex(control_with_actuation(p).model_less.actuation) == LIVE


def test_actuation_with_effects_off_is_unchanged() -> None:
    p = load_checked(repo_root() / "params.yaml")
    off = p.with_overrides({"sim.plant.actuators.enabled": False, "sim.plant.neutral_slip.enabled": False,
                             "camera.fps": 24, "sim.capture.latency_jitter_ms": 1.7})
    assert _hex(control_with_actuation(off).model_less.actuation) == OFF
