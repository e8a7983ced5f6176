"""Sessions as the fit sees them: commands per control step and the observed node poses after each.

Two sources share one shape (:class:`StepSeries`): a curated session folder (the DVC path, for
bench or twin recordings; built with the same interpolation as ``features``) and the twin's plant
run directly on a command schedule (fast tests and validation, no video). The state of step k is
the pose at the next command time, X_k = P(τ_{k+1}): q_k has acted for one control period, the
convention of robot/data/features.py.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from robot.config import RobotConfig
from robot.data.babbling import generate_schedule
from robot.data.features import command_columns, interpolate_poses, node_pose_columns, read_curated
from robot.kinematics import RackBounds
from robot.sim.plant import Plant


@dataclasses.dataclass
class StepSeries:
    """One session per control step: ``q_cmd`` (T, 2N) mm, ``obs`` (T, N+1, 3) the pose after step k
    (NaN where unknown), ``valid`` (T,) usable observation, ``excluded`` (T,) steps curation kept out
    (jam / snap / beyond bounds), ``snap`` (T,) steps where a rack may have snapped (detected snaps,
    and commands beyond the bounds, where the hidden limits are), ``dt_s`` the control period,
    ``meta`` what curation measured (``latency_ms``, ``servo_lag_ms``, jam margins, ...)."""

    session: str
    t_ns: np.ndarray
    q_cmd: np.ndarray
    obs: np.ndarray
    valid: np.ndarray
    excluded: np.ndarray
    snap: np.ndarray
    dt_s: float
    meta: dict[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def n_steps(self) -> int:
        return int(self.q_cmd.shape[0])

    def first_snap(self) -> int:
        """Index of the first possible snap (T if none): after it a rack may carry a lasting slip offset."""
        idx = np.flatnonzero(self.snap)
        return int(idx[0]) if idx.size else self.n_steps


def _control_period(t_ns: np.ndarray, where: str) -> float:
    d = np.diff(t_ns.astype(np.int64))
    if d.size == 0 or np.median(d) <= 0:
        raise ValueError(f"{where}: cannot infer the control period from t_ns")
    return float(np.median(d)) / 1e9


def load_curated(folder: str | Path, n_segments: int, max_interp_gap_s: float) -> StepSeries:
    """A curated session folder (poses.parquet, steps.parquet, curation.json) as a :class:`StepSeries`."""
    folder = Path(folder)
    poses, steps = read_curated(folder)
    steps = steps.sort_values("step", kind="stable").reset_index(drop=True)
    for col in ("t_ns", "excluded", "exclude_reason", *command_columns(n_segments)):
        if col not in steps.columns:
            raise ValueError(f"{folder / 'steps.parquet'}: missing column {col!r}")
    t_step = steps["t_ns"].to_numpy(np.int64)
    q = steps[command_columns(n_segments)].to_numpy(np.float64)
    kept = poses[poses["kept"].to_numpy(bool)].sort_values("t_capture_ns", kind="stable")
    p = kept[node_pose_columns(n_segments)].to_numpy(np.float64).reshape(-1, n_segments + 1, 3)
    at, ok = interpolate_poses(kept["t_capture_ns"].to_numpy(np.int64), p, t_step,
                               int(round(max_interp_gap_s * 1e9)))
    obs = np.full_like(at, np.nan)
    obs[:-1], valid = at[1:], np.zeros(len(t_step), bool)
    valid[:-1] = ok[1:]
    reason = steps["exclude_reason"].astype(str).to_numpy()
    snap = np.isin(reason, ["snap", "beyond_bounds"])
    meta: dict[str, Any] = {}
    cj = folder / "curation.json"
    if cj.exists():
        summary = json.loads(cj.read_text())
        meta = curation_meta(summary)
        for r in summary.get("jam_records", []):
            if r.get("kind") == "snap":
                snap[int(r["start"]) : int(r["stop"]) + 1] = True
    return StepSeries(folder.name, t_step, q, obs, valid, steps["excluded"].to_numpy(bool), snap,
                      _control_period(t_step, str(folder / "steps.parquet")), meta)


def curation_meta(summary: dict[str, Any]) -> dict[str, Any]:
    """What the monitor reads from a session's curation.json: latency, servo lag, detected jams.

    ``servo_lag_ms`` is taken as written when curation reports it, else as the command-to-observation
    lag minus the camera latency (curation estimates both; SPEC §3 keeps them apart).
    """
    lat = summary.get("latency_ms")
    lag = summary.get("servo_lag_ms")
    total = summary.get("command_to_observation_lag_ms")
    if lag is None and total is not None and lat is not None:
        lag = float(total) - float(lat)
    # "rack" is the global rack index (0..2N−1, as curation_signals.detect_jams writes it)
    jams = [{"segment": int(r["segment"]), "rack": int(r["rack"]), "step": int(r["start"])}
            for r in summary.get("jam_records", []) if r.get("kind") == "jam"]
    return {
        "latency_ms": None if lat is None else float(lat),
        "servo_lag_ms": None if lag is None else float(lag),
        "jams": jams,
    }


def simulate_session(
    robot: RobotConfig,
    plant_cfg: Any,
    q_cmd: np.ndarray,
    dt_s: float,
    seed: int,
    noise_mm: float,
    session: str = "sim",
    session_index: int = 0,
    time_shift_s: float = 0.0,
    substeps: int = 1,
) -> StepSeries:
    """Run the twin's plant on commands and observe its node poses with Gaussian noise (no camera).

    For tests and validation: the observation is the plant's true pose after each step plus
    Gaussian ``noise_mm`` on x and y — a stand-in for curated camera poses (headings are left exact:
    the fit and the monitor use node positions only).

    ``time_shift_s`` is the error curation's latency estimate leaves: the observation of step k is
    the true pose at τ_{k+1} + shift (a latency over-estimated by 10 ms gives +0.01 s). The plant
    then runs ``substeps`` sub-steps per control period under each command and the pose at the
    shifted time is interpolated linearly between sub-steps.
    """
    if substeps < 1:
        raise ValueError(f"simulate_session: substeps must be >= 1, got {substeps}")
    q_cmd = np.asarray(q_cmd, dtype=np.float64)
    plant = Plant(robot, plant_cfg, seed=seed, session_index=session_index)
    plant.reset(q_cmd[0])
    t = q_cmd.shape[0]
    fine = np.empty((t * substeps + 1, robot.n_segments + 1, 3))  # pose at every sub-step, from rest
    fine[0] = plant.node_poses()
    snap = np.zeros(t, bool)
    jam = np.zeros(t, bool)
    jams: list[dict[str, int]] = []
    for k in range(t):
        for j in range(substeps):
            plant.step(q_cmd[k], dt_s / substeps)
            fine[k * substeps + j + 1] = plant.node_poses()
        for ev in plant.pop_events():
            (snap if ev.kind == "snap" else jam)[k] = True
            if ev.kind == "jam":
                seg = int(ev.details["segment"])
                m = ev.details["margin_mm"]
                jams.append({"segment": seg, "rack": 2 * (seg - 1) + int(np.argmin(m)), "step": k})
    at = (np.arange(1, t + 1) + time_shift_s / dt_s) * substeps  # fractional sub-step of each observation
    at = np.clip(at, 0.0, t * substeps)
    lo = np.minimum(np.floor(at).astype(int), t * substeps - 1)
    frac = (at - lo)[:, None, None]
    obs = (1.0 - frac) * fine[lo] + frac * fine[lo + 1]
    rng = np.random.default_rng([seed, session_index, 7])
    obs[:, 1:, :2] += rng.normal(0.0, noise_mm, obs[:, 1:, :2].shape)
    lag_ms = 1e3 * plant_cfg.actuators.tau_s if plant_cfg.actuators.enabled else 0.0
    meta = {"latency_ms": 0.0, "servo_lag_ms": lag_ms, "jams": jams}
    t_ns = np.arange(t, dtype=np.int64) * int(round(dt_s * 1e9))
    return StepSeries(session, t_ns, q_cmd, obs, np.ones(t, bool), jam | snap, snap, dt_s, meta)


def babbling_commands(robot: RobotConfig, babbling: Any, n_steps: int, q0_mm: float, seed: int) -> np.ndarray:
    """A motor-babbling command schedule (robot/data/babbling.py) for simulated sessions."""
    bounds = RackBounds.from_config(robot)
    q0 = np.full(2 * robot.n_segments, q0_mm)
    return generate_schedule(babbling, bounds, robot.rate_limit_mm, n_steps, q0,
                             np.random.default_rng(seed)).q
