"""Vision: markers (tags, blobs), camera-to-table calibration, node poses. See docs/vision.md."""

from robot.vision.calibration import (
    TableMapping,
    calibrate_camera,
    calibrate_from_images,
    fit_mapping,
    nominal_mapping,
)
from robot.vision.markers import (
    TagDetection,
    VisionConfig,
    detect_blobs,
    detect_tags,
    detect_tags_multi,
    vision_config,
)
from robot.vision.poses import detect_frame, estimate_node_poses, estimate_obstacle

__all__ = [
    "TableMapping",
    "TagDetection",
    "VisionConfig",
    "calibrate_camera",
    "calibrate_from_images",
    "detect_blobs",
    "detect_frame",
    "detect_tags",
    "detect_tags_multi",
    "estimate_node_poses",
    "estimate_obstacle",
    "fit_mapping",
    "nominal_mapping",
    "vision_config",
]
