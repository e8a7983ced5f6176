"""Drift monitor: is each session's robot still the one the current models were trained on?

Per session, a handful of health numbers, each compared with its distribution over the sessions
of the training split (robust centre = median, spread = 1.4826·MAD, floored by an absolute and a
relative floor from params so that a tight reference does not flag noise):

* ``pcc_residual_mm`` — mean node error of the observed poses against PCC of the commands, over
  the steps whose PCC bends all stay within ``pcc_max_bend_rad`` (beyond the forced-bending
  clearance the residual depends mostly on which bends the session happened to visit): a stiffer
  or softer mechanism, or a slipped rack, moves it;
* ``fit.<block.field>`` — a cheap per-session refit (the system_id replay, a few windows) of the
  parameters that wear changes (stiffening, friction): the direct signature of E8-like drift;
* ``latency_ms`` and ``servo_lag_ms`` from curation (camera pipeline and servos);
* ``jam_onset_margin_mm`` — median margin to the controller's bounds of the commands when curation
  detected a jam: where the hidden rack limits sit now (they creep inward as racks wear).

Verdict per session: the largest |z| over the metrics it has; ≥ ``retrain_z`` → "retrain",
≥ ``drifting_z`` → "drifting", else "ok". A metric a session lacks (no jams, no latency estimate) is
not judged and is listed as missing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from robot.config import ParamsError, RobotConfig
from robot.kinematics import Geometry, RackBounds, pcc_forward, segment_bend_length
from robot.sim.config import PlantConfig
from robot.sysid.data import StepSeries
from robot.sysid.fit import Problem, SysIdConfig, get_param, model_config, session_windows

VERDICTS = ("ok", "drifting", "retrain")


@dataclass(frozen=True)
class MonitorConfig:
    """The ``monitor`` section of params.yaml (docs/system_id.md)."""

    pcc_max_bend_rad: float  # PCC residual over steps with every |θ_i| below this
    refit_parameters: list[str]  # sim.plant "block.field" refitted per session (system_id replay)
    max_steps_per_session: int  # replayed steps per session for the refit (cost knob)
    max_nfev: int
    abs_floor: dict[str, float]  # per metric: spread floor in the metric's unit
    rel_floor: float  # spread floor relative to |reference median|
    drifting_z: float
    retrain_z: float
    min_reference: int  # reference (train) sessions needed for a verdict
    reference_sessions: list[str]  # [] = the training split; else these ids (e.g. a known-healthy robot)

    def validate(self, name: str = "monitor") -> None:
        if not 0 < self.drifting_z < self.retrain_z:
            raise ParamsError(f"{name}.drifting_z/retrain_z: need 0 < drifting_z < retrain_z")
        if self.min_reference < 2:
            raise ParamsError(f"{name}.min_reference: needs at least 2 sessions")
        if self.rel_floor < 0 or any(v < 0 for v in self.abs_floor.values()):
            raise ParamsError(f"{name}.abs_floor/rel_floor: floors must be >= 0")


def metric_names(cfg: MonitorConfig) -> list[str]:
    return ["pcc_residual_mm", *(f"fit.{p}" for p in cfg.refit_parameters), "latency_ms", "servo_lag_ms",
            "jam_onset_margin_mm"]


def pcc_residual(s: StepSeries, geom: Geometry, max_bend_rad: float) -> float | None:
    """Mean node error (mm) of the observations against PCC of the commands, at moderate bends."""
    theta, _ = segment_bend_length(s.q_cmd, geom)
    ok = s.valid & ~s.excluded & np.all(np.isfinite(s.obs[:, 1:, :2]), axis=(1, 2))
    ok &= np.abs(theta).max(-1) <= max_bend_rad
    if not ok.any():
        return None
    pred = pcc_forward(s.q_cmd[ok], geom)
    return float(np.linalg.norm(pred[:, 1:, :2] - s.obs[ok, 1:, :2], axis=-1).mean())


def jam_onset_margin(s: StepSeries, bounds: RackBounds) -> float | None:
    """Median margin (mm, to the controller's bounds) of the jammed rack's command when a jam was seen."""
    vals = []
    for j in s.meta.get("jams", []):
        k = int(j["step"])
        if 0 <= k < s.n_steps:
            vals.append(float(bounds.margins(s.q_cmd[k])[int(j["rack"])]))  # rack: global index 0..2N−1
    return float(np.median(vals)) if vals else None


def refit_session(robot: RobotConfig, prior: PlantConfig, s: StepSeries, sysid: SysIdConfig, cfg: MonitorConfig
                  ) -> dict[str, float | None]:
    """Per-session values of ``cfg.refit_parameters`` (the system_id replay on a few windows of it)."""
    out: dict[str, float | None] = {p: None for p in cfg.refit_parameters}
    model = model_config(prior, sysid.model_effects)
    names = [p for p in cfg.refit_parameters if getattr(model, p.split(".")[0]).enabled]
    windows = session_windows(s, sysid, cfg.max_steps_per_session)
    if not names or not windows:
        return out
    prob = Problem(robot, model, names, {s.session: s}, windows, sysid.seed)
    lo, hi = prob.bounds_for(sysid.bounds)
    res = prob.solve(np.zeros(prob.size), lo, hi, sysid.diff_step, cfg.max_nfev, sysid.max_offset_mm)
    out.update(prob.values(res.x))
    return out


def session_metrics(robot: RobotConfig, prior: PlantConfig, s: StepSeries, sysid: SysIdConfig,
                    cfg: MonitorConfig) -> dict[str, float | None]:
    """Every monitored number of one session (None where the session does not have it)."""
    geom = Geometry.from_config(robot)
    bounds = RackBounds.from_config(robot)
    for p in cfg.refit_parameters:
        get_param(prior, p)
    m: dict[str, float | None] = {"pcc_residual_mm": pcc_residual(s, geom, cfg.pcc_max_bend_rad)}
    m.update({f"fit.{k}": v for k, v in refit_session(robot, prior, s, sysid, cfg).items()})
    m["latency_ms"] = s.meta.get("latency_ms")
    m["servo_lag_ms"] = s.meta.get("servo_lag_ms")
    m["jam_onset_margin_mm"] = jam_onset_margin(s, bounds)
    return m


def judge(metrics: dict[str, dict[str, float | None]], order: list[str], reference: list[str], cfg: MonitorConfig
          ) -> dict[str, Any]:
    """Verdicts per session against the reference sessions' distribution of every metric."""
    ref = [s for s in reference if s in metrics]
    names = metric_names(cfg)
    stats: dict[str, dict[str, float | None]] = {}
    for name in names:
        vals = np.array([v for s in ref if (v := metrics[s].get(name)) is not None], float)
        if vals.size < cfg.min_reference:
            stats[name] = {"median": None, "spread": None, "n": int(vals.size)}
            continue
        med = float(np.median(vals))
        mad = 1.4826 * float(np.median(np.abs(vals - med)))
        floor = max(cfg.abs_floor.get(name, 0.0), cfg.rel_floor * abs(med))
        stats[name] = {"median": med, "spread": max(mad, floor), "mad": mad, "n": int(vals.size)}
    sessions: dict[str, Any] = {}
    for sid in order:
        z: dict[str, float] = {}
        missing = []
        for name in names:
            v, st = metrics[sid].get(name), stats[name]
            if v is None or st["median"] is None:
                missing.append(name)
                continue
            z[name] = (float(v) - st["median"]) / st["spread"]
        worst = max(z, key=lambda k: abs(z[k])) if z else None
        zmax = abs(z[worst]) if worst else 0.0
        verdict = "retrain" if zmax >= cfg.retrain_z else "drifting" if zmax >= cfg.drifting_z else "ok"
        if len(ref) < cfg.min_reference:
            verdict = "unknown"
        sessions[sid] = {"verdict": verdict, "in_reference": sid in ref, "worst_metric": worst, "max_abs_z": zmax,
                         "metrics": metrics[sid], "z": z, "missing": missing}
    counts = {v: sum(1 for s in sessions.values() if s["verdict"] == v) for v in (*VERDICTS, "unknown")}
    return {"reference_sessions": ref, "reference": stats, "sessions": sessions, "counts": counts,
            "thresholds": {"drifting_z": cfg.drifting_z, "retrain_z": cfg.retrain_z}}
