"""Closed-loop shape control (paper §III-C): J_net, fusion, latency compensation, DLS, planner."""

from robot.control.config import ControlConfig, control_config
from robot.control.controller import ControlOutput, ShapeController, StepDiagnostics

__all__ = ["ControlConfig", "ControlOutput", "ShapeController", "StepDiagnostics", "control_config"]
