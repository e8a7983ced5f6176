"""What the ``system_id`` and ``monitor`` stages run: curated folder in, reports out."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from robot.config import ParamsError, load_section
from robot.sysid.data import StepSeries, load_curated
from robot.sysid.drift import MonitorConfig, judge, metric_names, session_metrics
from robot.sysid.fit import FitResult, SysIdConfig, fit_plant, get_param, session_windows, split_sessions

if TYPE_CHECKING:
    from robot.params import Params


def sysid_config(params: dict[str, Any]) -> SysIdConfig:
    return load_section(SysIdConfig, "system_id", params)


def monitor_config(params: dict[str, Any]) -> MonitorConfig:
    return load_section(MonitorConfig, "monitor", params)


def read_sessions(curated: str | Path, p: Params) -> dict[str, StepSeries]:
    """Every curated session folder (one with steps.parquet) under ``curated``, by id.

    The steps are interpolated with the features stage's gap (``p.features.max_interp_gap_s``): system_id
    and monitor see the steps the models were trained on.
    """
    n = p.robot.n_segments
    folders = sorted(f.parent for f in Path(curated).glob("*/steps.parquet"))
    if not folders:
        raise FileNotFoundError(f"{curated}: no curated sessions (*/steps.parquet)")
    gap = p.features.max_interp_gap_s
    return {f.name: load_curated(f, n, gap) for f in folders}


def run_system_id(p: Params, curated: str | Path, progress: Any = None) -> tuple[FitResult, dict]:
    """Fit the plant to the curated sessions (the prior: ``p.sim.plant``); returns the result and the
    ``plant.yaml`` mapping."""
    cfg = p.system_id
    robot, prior = p.robot, p.sim.plant
    series = read_sessions(curated, p)
    usable = [s for s, ser in series.items() if session_windows(ser, cfg)]
    skipped = sorted(set(series) - set(usable))
    if not usable:
        raise ValueError(f"system_id: no session in {curated} has a usable replay window "
                         f"(system_id.window_steps, before_first_snap)")
    fit_ids, hold_ids, warnings = split_sessions(usable, cfg)
    result = fit_plant(robot, prior, series, cfg, fit_ids, hold_ids, progress)
    result.details["warnings"] = warnings
    result.details["sessions_without_window"] = skipped
    result.details["derived"] = derived_knobs(result, prior, [series[s] for s in fit_ids + hold_ids], cfg)
    plant_yaml = {"sim": {"plant": dataclasses.asdict(result.plant)}}
    return result, plant_yaml


def derived_knobs(result: FitResult, prior: Any, series: list[StepSeries], cfg: SysIdConfig) -> dict[str, Any]:
    """Knobs of the pipeline that follow from this robot's identified actuators (docs/plants.md).

    Values, not applied: the servo lag the controller's latency model adds (``control.latency.extra_ms``,
    30 ms = the default twin's τ; system_id's τ where well determined, else curation's median
    per-session servo lag, else the prior), the shortest babbling dwell that lets the servos settle (5 τ, 99 %),
    the smallest finite-difference step that is not inside the gear's dead band (2 × backlash), and
    whether the replay's burn-in covers the servo and friction memory (5 × max(τ, relax)).
    """
    def value(name: str) -> tuple[float, str]:
        f = result.fitted.get(name)
        if f is not None and f.get("well_determined"):
            return float(f["value"]), "system_id"
        return get_param(prior, name), "prior (not identified)"

    dt = float(np.median([s.dt_s for s in series])) if series else float("nan")
    tau, tau_from = value("actuators.tau_s")
    lags = [s.meta["servo_lag_ms"] for s in series if s.meta.get("servo_lag_ms") is not None]
    if tau_from != "system_id" and lags:  # curation's per-session lag (servo feedback when recorded)
        tau, tau_from = 1e-3 * float(np.median(lags)), "curation servo_lag_ms (median over sessions)"
    backlash, backlash_from = value("actuators.backlash_mm")
    relax, _ = value("friction.relax_s")
    settle = int(np.ceil(5.0 * tau / dt))
    return {
        "servo_lag_ms": {"value": 1e3 * tau, "from": tau_from,
                         "curation_median_ms": float(np.median(lags)) if lags else None,
                         "for": "control.latency.extra_ms"},
        "settle_steps": {"value": settle, "from": tau_from, "for": "collect.babbling.walk.dwell_steps (shortest)"},
        "fd_step_min_mm": {"value": 2.0 * backlash, "from": backlash_from,
                           "for": "control.jnet.eps_mm / steady_eps_mm (smallest)"},
        "burn_in_ok": bool(cfg.burn_in_steps >= np.ceil(5.0 * max(tau, relax) / dt)),
    }


def plant_yaml_text(plant_yaml: dict, result: FitResult) -> str:
    """plant.yaml with a header that says what it is and how to use it."""
    head = [
        "# sim.plant identified by the system_id stage (docs/system_id.md). Verdict: " + result.verdict,
        "# Fitted: " + (", ".join(f"{k}={v['value']:.6g} ± {v['sd']:.2g}" for k, v in result.fitted.items())
                        or "nothing"),
        "# Not identifiable (kept at the prior): " + (", ".join(result.not_identifiable) or "none"),
        "# Use: dvc exp run $(cat data/system_id/dvc_exp_args.txt)   (or copy this block into params.yaml)",
    ]
    return "\n".join(head) + "\n" + yaml.safe_dump(plant_yaml, sort_keys=False)


def exp_args(result: FitResult) -> str:
    """``-S sim.plant.<block>.<field>=<value>`` for every identified parameter (for ``dvc exp run``)."""
    return " ".join(f"-S sim.plant.{k}={v['value']:.8g}" for k, v in result.fitted.items()) + "\n"


def train_sessions(summary_path: str | Path) -> list[str]:
    """Sessions of the training split from data/features/summary.json (``split_of_session``)."""
    data = json.loads(Path(summary_path).read_text())
    if "split_of_session" not in data:
        raise ValueError(f"{summary_path}: missing key 'split_of_session'")
    return sorted(s for s, sp in data["split_of_session"].items() if sp == "train")


def run_monitor(p: Params, series: dict[str, StepSeries], train: list[str],
                progress: Any = None) -> dict[str, Any]:
    """Per-session drift metrics and verdicts against the reference: the training split ``train``,
    or ``monitor.reference_sessions`` when it lists ids (the plant: ``p.sim.plant``)."""
    cfg, scfg = p.monitor, p.system_id
    reference = train
    if cfg.reference_sessions:
        missing = [s for s in cfg.reference_sessions if s not in series]
        if missing:
            raise ParamsError(f"monitor.reference_sessions: {missing} are not curated sessions")
        reference = list(cfg.reference_sessions)
    robot, prior = p.robot, p.sim.plant
    log = progress or (lambda *_: None)
    metrics = {}
    order = sorted(series)
    for sid in order:
        metrics[sid] = session_metrics(robot, prior, series[sid], scfg, cfg)
        log(f"monitor: {sid} " + " ".join(f"{k}={v:.4g}" for k, v in metrics[sid].items() if v is not None))
    out = judge(metrics, order, reference, cfg)
    out["order"] = "session id"
    out["reference_from"] = "monitor.reference_sessions" if cfg.reference_sessions else "train split"
    out["metrics"] = metric_names(cfg)
    return out
