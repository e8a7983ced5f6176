"""Typed params of the digital twin (``sim`` in params.yaml): one named block per effect.

Every effect E2–E9 has its own block with an ``enabled`` switch, so a test (or a user) can
isolate one effect, and E1 — the ideal plant that equals PCC — is simply every switch off
(:meth:`PlantConfig.ideal`). The physics behind each block is described in docs/twin.md.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

from robot.config import ParamsError, load_params, load_section


@dataclass(frozen=True)
class StiffeningConfig:
    """E2: the stored (unextended) part of distal racks stiffens the proximal segments.

    Segment i realises θ_i / (1 + gain · σ_i) of its geometric bend, σ_i = Σ_{j>i} stored
    fraction of segment j's racks, and its compliance to external loads drops by the same factor.
    """

    enabled: bool
    gain: float


@dataclass(frozen=True)
class ForcedBendingConfig:
    """E3: a proximal bend beyond the channel clearance forces the distal rack to bend.

    Δθ_i = g± (c_{i−1}/c_i) sign(θ_{i−1}) max(0, |θ_{i−1}| − θ₀)^power · r_i, g+ for θ_{i−1} > 0,
    g− otherwise (direction-dependent); r_i = (1 − rack_share) + rack_share · 2 s_i where s_i is
    the stored fraction of the obstructed rack of segment i (``obstructed``: the one on the outside
    or inside of the proximal bend). With ``outer``, extending that rack relaxes the forced bend, so
    past the clearance its authority flips sign against PCC's: this is what misleads J_phy.
    The excess term saturates smoothly, e^power → excess_cap·tanh(e^power / excess_cap): a channel
    can only bend a rack so far. The share r_i stays linear, so the authority reversal survives,
    but without the cap the cascade from base to tip diverges (a 1 rad proximal bend forced
    several rad on the next segment and 10⁶ rad at the tip of feasible configurations).
    """

    enabled: bool
    theta0_rad: float
    excess_cap: float
    gain_pos: float
    gain_neg: float
    power: float
    rack_share: float
    obstructed: Literal["inner", "outer"]  # which distal rack the proximal bend obstructs
    cascade: bool  # use the realised (coupled) proximal bend, so the effect compounds


@dataclass(frozen=True)
class FrictionConfig:
    """E4: Coulomb table friction on moving nodes → moments along the backbone, stick–slip.

    Deflection target of segment i: δ*_i = −compliance · M_i / stiffness_i with M_i the moment
    about node i−1 of the friction forces on nodes k ≥ i; while its distal part moves, δ_i relaxes
    toward δ*_i with time constant ``relax_s``; when nothing moves it sticks (hysteresis).
    """

    enabled: bool
    compliance_rad_per_mm: float  # rad of bend per mm of lever arm of a unit node force
    relax_s: float
    stick_speed_mm_s: float  # below this node speed friction is static (no new moment)


@dataclass(frozen=True)
class NeutralSlipConfig:
    """E5: near θ = 0 (little tension) parasitic translation and non-uniform curvature.

    Both are AR(1) noises per segment (correlation ``correlation_s``) scaled by
    exp(−(θ_i / width_rad)²), so bent, tensioned segments are steadier.
    """

    enabled: bool
    width_rad: float
    translation_mm: float
    curvature_rad: float
    correlation_s: float


@dataclass(frozen=True)
class ActuatorConfig:
    """E6: servo first-order lag, rate limit, gear backlash, position quantisation."""

    enabled: bool
    tau_s: float
    rate_mm_s: float
    backlash_mm: float
    quantum_mm: float


@dataclass(frozen=True)
class LimitsConfig:
    """E7: hidden jam/snap limits near (not on) the controller's bounds.

    A rack jams where its bound margin falls below −jam_offset (per rack, drawn per session
    around ``jam_offset_mm`` with ``jam_offset_sd_mm``; negative means inside the bounds). A
    jammed servo that is pushed ``snap_excess_mm`` further snaps: the rack slips ``slip_mm`` back
    (a lasting offset between servo reading and rack) and the jam releases.
    """

    enabled: bool
    jam_offset_mm: float
    jam_offset_sd_mm: float
    snap_excess_mm: float
    slip_mm: float


@dataclass(frozen=True)
class DegradationConfig:
    """E8: per-session drift (wear) of stiffness, friction and the hidden limits, plus jitter."""

    enabled: bool
    stiffness_drift_per_session: float  # relative change of E2/E3 stiffness per session
    friction_drift_per_session: float  # relative change of E4 compliance per session
    limit_drift_mm_per_session: float  # hidden limits creep inward as racks wear
    session_sd: float  # relative random jitter of every drifted value per session


@dataclass(frozen=True)
class PlantConfig:
    """The plant: ``sim.plant`` (E2–E8; all off = E1, the ideal PCC plant)."""

    stiffening: StiffeningConfig
    forced_bending: ForcedBendingConfig
    friction: FrictionConfig
    neutral_slip: NeutralSlipConfig
    actuators: ActuatorConfig
    limits: LimitsConfig
    degradation: DegradationConfig

    def ideal(self) -> PlantConfig:
        """The same params with every effect switched off (E1)."""
        return self.only()

    def only(self, *names: str) -> PlantConfig:
        """Keep only the named effect blocks enabled (tests isolate one signature at a time)."""
        kw: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            block = getattr(self, f.name)
            kw[f.name] = dataclasses.replace(block, enabled=f.name in names)
        unknown = set(names) - set(kw)
        if unknown:
            raise ParamsError(f"sim.plant: unknown effect block(s) {sorted(unknown)}")
        return PlantConfig(**kw)

    def with_(self, **blocks: dict[str, Any]) -> PlantConfig:
        """A copy with some fields of some blocks replaced: ``cfg.with_(friction={"relax_s": 0.1})``."""
        kw = {name: dataclasses.replace(getattr(self, name), **vals) for name, vals in blocks.items()}
        return dataclasses.replace(self, **kw)


@dataclass(frozen=True)
class SimCameraConfig:
    """E9: what the rendered image adds to the true camera geometry (``sim.camera``)."""

    distortion: bool  # render with camera.dist (off: an ideal pinhole)
    tilt: bool  # render with camera.tilt_deg (off: looking straight down)
    table_level: int  # grey level of the table
    robot_level: int  # grey level of the backbone drawn under the markers
    robot_width_mm: float
    blob_level: int  # yellow blobs appear bright in grayscale
    blob_diameter_mm: float
    quiet_zone_cells: float  # white margin around each tag, in tag cells
    obstacle_level: int  # the obstacle disc (it occludes what lies under it)
    obstacle_tag_size_mm: float
    noise: bool
    noise_sigma: float  # grey levels
    noise_bank: int  # precomputed noise images (cheap per frame, deterministic)
    blur: bool
    blur_sigma_px: float
    brightness: bool
    brightness_amplitude: float  # relative gain swing (lighting drift)
    brightness_period_s: float
    brightness_offset_sd: float  # grey levels of per-frame flicker
    occlusion: bool  # the obstacle hides markers beneath it


@dataclass(frozen=True)
class SimCaptureConfig:
    """What SimBench adds between the plant, the renderer and the host (``sim.capture``)."""

    drop_probability: float  # a frame that never arrives (a gap in frame_index)
    latency_jitter_ms: float  # sd of capture-to-availability latency around camera.latency_ms
    keep_frames_s: float  # how long available frames stay retrievable by frames_since
    first_capture_ms: float  # phase of the camera clock against the control clock


@dataclass(frozen=True)
class SimConfig:
    """The whole ``sim`` section."""

    plant: PlantConfig
    camera: SimCameraConfig
    capture: SimCaptureConfig

    def validate(self, name: str = "sim") -> None:
        b = self.capture
        if not 0.0 <= b.drop_probability < 1.0:
            raise ParamsError(f"{name}.capture.drop_probability: must be in [0, 1)")
        if self.plant.actuators.tau_s < 0 or self.plant.actuators.rate_mm_s <= 0:
            raise ParamsError(f"{name}.plant.actuators: tau_s >= 0 and rate_mm_s > 0 required")


def sim_config(params: dict[str, Any]) -> SimConfig:
    """``sim`` from params.yaml."""
    return load_section(SimConfig, "sim", params)


def plant_config(params: dict[str, Any]) -> PlantConfig:
    """``sim.plant`` from params.yaml."""
    return load_section(PlantConfig, "sim.plant", params)


def actuation_numbers(sim: SimConfig, fps: float) -> dict[str, float]:
    """The numbers of the controller's actuation dead-band (``control.model_less.actuation``, the fields of
    :class:`robot.control.online.Actuation` but ``vision_sd_mm``) that the twin's model gives: E6 actuators and
    E5 neutral slip of ``sim.plant`` (an effect that is off contributes nothing), the frames' timing jitter
    (``sim.capture``) and the frame period ``1 / camera.fps``. Derived, not tuned (docs/control.md); the
    experiments layer (robot.experiments.registry.control_with_actuation) puts them into the control section,
    so robot.control reads nothing of sim."""
    a, s = sim.plant.actuators, sim.plant.neutral_slip
    if not isinstance(fps, (int, float)) or not fps > 0:
        raise ParamsError("camera.fps: must be positive (the frame period sets the slip noise of a frame pair)")
    return {
        "backlash_mm": a.backlash_mm if a.enabled else 0.0, "quantum_mm": a.quantum_mm if a.enabled else 0.0,
        "slip_mm": s.translation_mm if s.enabled else 0.0, "slip_curvature_rad": s.curvature_rad if s.enabled else 0.0,
        "slip_width_rad": s.width_rad, "slip_correlation_s": s.correlation_s, "frame_s": 1.0 / float(fps),
        "timing_rel": float(sim.capture.latency_jitter_ms) * 1e-3 * float(fps),
    }


__all__ = [
    "ActuatorConfig",
    "DegradationConfig",
    "ForcedBendingConfig",
    "FrictionConfig",
    "LimitsConfig",
    "NeutralSlipConfig",
    "PlantConfig",
    "SimCaptureConfig",
    "SimCameraConfig",
    "SimConfig",
    "StiffeningConfig",
    "actuation_numbers",
    "load_params",
    "plant_config",
    "sim_config",
]
