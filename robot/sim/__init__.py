"""The digital twin: plant (E1–E8), overhead camera renderer (E9); SimBench lives in robot.bench.sim."""

from robot.sim.config import (
    PlantConfig,
    SimCameraConfig,
    SimCaptureConfig,
    SimConfig,
    plant_config,
    sim_config,
)

__all__ = ["PlantConfig", "SimCameraConfig", "SimCaptureConfig", "SimConfig", "plant_config", "sim_config"]
