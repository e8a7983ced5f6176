"""Servo motors: the framed serial protocol, the pyserial link, the controller client, calibration."""

from robot.motors.calibration import CalibrationError, ServoCalibration, calibrate_at_reference
from robot.motors.servo_controller import ServoController
from robot.motors.transport import LinkDown, LinkError, NackError, SerialConfig, SerialLink

__all__ = [
    "CalibrationError",
    "LinkDown",
    "LinkError",
    "NackError",
    "SerialConfig",
    "SerialLink",
    "ServoCalibration",
    "ServoController",
    "calibrate_at_reference",
]
