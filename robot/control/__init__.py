"""Closed-loop shape control (paper §III-C): J_net, fusion, latency compensation, DLS, planner.

The controller's names load on first use (PEP 562): ``robot.control.config`` alone, which the params
validation of every stage imports (robot/params.py), must not pull in torch.
"""

from typing import Any

from robot.control.config import ControlConfig, control_config

__all__ = ["ControlConfig", "ControlOutput", "ShapeController", "StepDiagnostics", "control_config"]
_CONTROLLER_NAMES = ("ControlOutput", "ShapeController", "StepDiagnostics")


def __getattr__(name: str) -> Any:
    if name in _CONTROLLER_NAMES:
        from robot.control import controller  # torch: loaded on first use of a controller name (PEP 562)

        return getattr(controller, name)
    raise AttributeError(f"module 'robot.control' has no attribute {name!r}")
