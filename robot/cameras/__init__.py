"""Cameras: the Camera contract and OpenCV capture (device, file, URL) with host timestamps."""

from robot.cameras.base import Camera, CameraStats
from robot.cameras.opencv import CameraSourceConfig, OpenCVCamera, VideoFileCamera, parse_source

__all__ = ["Camera", "CameraSourceConfig", "CameraStats", "OpenCVCamera", "VideoFileCamera", "parse_source"]
