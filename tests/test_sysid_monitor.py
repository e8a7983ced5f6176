"""Drift monitor (robot/sysid/drift.py): step changes in stiffness or friction are flagged, unchanged sessions pass."""

from __future__ import annotations

import copy
import functools

import pytest

from robot.config import ParamsError, from_dict, robot_config
from robot.data.babbling import BabblingConfig
from robot.sim.config import plant_config
from robot.sysid.data import babbling_commands, simulate_session
from robot.sysid.drift import MonitorConfig, judge, metric_names, session_metrics
from robot.sysid.fit import SysIdConfig
from tests.fixtures.params import fixture_params, fixture_root

PARAMS = fixture_params()
ROBOT = robot_config(PARAMS)
PRIOR = plant_config(PARAMS)
BABBLING = from_dict(BabblingConfig, PARAMS["collect"]["babbling"], "collect.babbling")
DT = 1.0 / PARAMS["bench"]["control_hz"]


def monitor_cfg(**over) -> MonitorConfig:
    d = copy.deepcopy(PARAMS["monitor"])
    d.update(over)
    return from_dict(MonitorConfig, d, "monitor")


@functools.lru_cache(maxsize=1)
def _step_change_judgement() -> dict:
    """Five reference sessions, an unchanged one, a softer and a rougher robot, judged by the monitor."""
    sysid = from_dict(SysIdConfig, PARAMS["system_id"], "system_id")
    mon = monitor_cfg()  # the stage's defaults
    # healthy robot: the twin's own per-session jitter (E8 session_sd), no drift
    healthy = PRIOR.only("stiffening", "forced_bending", "friction", "actuators", "neutral_slip",
                         "degradation").with_(degradation={"stiffness_drift_per_session": 0.0,
                                                           "friction_drift_per_session": 0.0,
                                                           "limit_drift_mm_per_session": 0.0})
    k_step = 8  # session index of the changed robot; E8 drift per session gives the step size
    cases = {f"ref{k}": (healthy, k) for k in range(5)}
    cases["unchanged"] = (healthy, 6)
    cases["softer"] = (healthy.with_(degradation={"stiffness_drift_per_session": -0.3 / k_step}), k_step)
    cases["rougher"] = (healthy.with_(degradation={"friction_drift_per_session": 1.0 / k_step}), k_step)
    metrics = {}
    for i, (sid, (cfg, k)) in enumerate(cases.items()):
        q = babbling_commands(ROBOT, BABBLING, 450, PARAMS["collect"]["q0_mm"], 300 + i)
        s = simulate_session(ROBOT, cfg, q, DT, seed=50 + i, noise_mm=0.2, session=sid, session_index=k)
        metrics[sid] = session_metrics(ROBOT, PRIOR, s, sysid, mon)
    return judge(metrics, list(cases), [f"ref{k}" for k in range(5)], mon)


@pytest.mark.slow
def test_step_change_in_stiffness_or_friction_is_flagged_unchanged_passes():
    out = _step_change_judgement()
    v = {sid: rec["verdict"] for sid, rec in out["sessions"].items()}
    assert v["unchanged"] == "ok", out["sessions"]["unchanged"]
    assert v["softer"] in ("drifting", "retrain"), out["sessions"]["softer"]
    assert v["rougher"] in ("drifting", "retrain"), out["sessions"]["rougher"]


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="known weakness: on the current babbling commands the rougher robot is "
                   "flagged through its PCC residual, not through the refitted friction (attribution is not reliable)")
def test_rougher_robot_is_attributed_to_friction():
    out = _step_change_judgement()
    assert out["sessions"]["rougher"]["worst_metric"] == "fit.friction.compliance_rad_per_mm"


def test_judge_thresholds_floors_and_missing_metrics():
    mon = monitor_cfg(refit_parameters=[], abs_floor={"latency_ms": 2.0}, rel_floor=0.0, drifting_z=3.0,
                      retrain_z=6.0, min_reference=3)
    names = metric_names(mon)
    base = dict.fromkeys(names)
    ref = {f"r{i}": {**base, "latency_ms": 80.0 + d} for i, d in enumerate([-1.0, 0.0, 0.5, 1.0])}
    # median 80.25, MAD spread ≈ 0.74 → floored at 2 ms
    new = {"same": {**base, "latency_ms": 81.0}, "late": {**base, "latency_ms": 88.0},
           "very_late": {**base, "latency_ms": 100.0}, "no_data": base}
    out = judge({**ref, **new}, [*ref, *new], list(ref), mon)
    s = out["sessions"]
    assert out["reference"]["latency_ms"]["spread"] == pytest.approx(2.0)
    assert s["same"]["verdict"] == "ok" and s["late"]["verdict"] == "drifting"
    assert s["very_late"]["verdict"] == "retrain" and s["very_late"]["worst_metric"] == "latency_ms"
    assert s["no_data"]["verdict"] == "ok" and "latency_ms" in s["no_data"]["missing"]
    few = judge({**ref, **new}, list(new), ["r0", "r1"], mon)
    assert all(r["verdict"] == "unknown" for r in few["sessions"].values())


def test_monitor_config_errors_name_the_key():
    with pytest.raises(ParamsError, match="monitor.drifting_z"):
        monitor_cfg(drifting_z=7.0, retrain_z=6.0)
    with pytest.raises(ParamsError, match="monitor.min_reference"):
        monitor_cfg(min_reference=1)


def _write_curated(folder, s, latency_ms: float) -> None:
    """A curated session folder (poses, steps, curation.json) holding a simulated StepSeries."""
    import json

    import numpy as np
    import pandas as pd

    from robot.data.features import command_columns, node_pose_columns

    n = ROBOT.n_segments
    folder.mkdir(parents=True)
    prev = np.concatenate([np.full_like(s.obs[:1], np.nan), s.obs[:-1]])  # the pose at τ_k
    poses = pd.DataFrame(prev.reshape(s.n_steps, -1), columns=node_pose_columns(n))
    poses.insert(0, "t_capture_ns", s.t_ns)
    poses["kept"] = np.isfinite(prev).all(axis=(1, 2))
    steps = pd.DataFrame({"step": np.arange(s.n_steps), "t_ns": s.t_ns})
    for j, c in enumerate(command_columns(n)):
        steps[c] = s.q_cmd[:, j]
    steps["excluded"] = s.excluded
    steps["exclude_reason"] = np.where(s.snap, "snap", np.where(s.excluded, "jam", ""))
    poses.to_parquet(folder / "poses.parquet")
    steps.to_parquet(folder / "steps.parquet")
    recs = [{"kind": "jam", "segment": j["segment"], "rack": j["rack"], "start": j["step"], "stop": j["step"]}
            for j in s.meta["jams"]]
    (folder / "curation.json").write_text(json.dumps({"latency_ms": latency_ms,
                                                      "command_to_observation_lag_ms": latency_ms + 30.0,
                                                      "jam_records": recs}))


@pytest.mark.slow
def test_pipeline_functions_run_on_curated_folders(tmp_path):
    """system_id and monitor from curated folders with the tiny profile's settings (what dvc runs)."""
    import yaml

    from robot.config import deep_merge
    from robot.sysid.pipeline import exp_args, plant_yaml_text, read_sessions, run_monitor, run_system_id

    tiny = yaml.safe_load((__import__("pathlib").Path(__file__).parents[1] / "profiles" / "tiny.yaml").read_text())
    p = fixture_root(deep_merge(PARAMS, {k: tiny[k] for k in ("system_id", "monitor")}))
    truth = PRIOR.only("stiffening", "forced_bending", "friction", "actuators", "limits")
    for k in range(3):
        q = babbling_commands(ROBOT, BABBLING, 300, PARAMS["collect"]["q0_mm"], 70 + k)
        s = simulate_session(ROBOT, truth, q, DT, seed=80 + k, noise_mm=0.2, session=f"s{k}")
        _write_curated(tmp_path / f"s{k}", s, latency_ms=80.0 + k)
    result, plant_yaml = run_system_id(p, tmp_path)
    assert result.details["fit_sessions"] == ["s0", "s1"] and result.holdout["sessions"] == ["s2"]
    assert result.details["warnings"]  # holdout_sessions [] → the last one, said so
    text = plant_yaml_text(plant_yaml, result)
    back = yaml.safe_load(text)["sim"]["plant"]
    assert from_dict(type(PRIOR), back, "sim.plant").stiffening.gain == pytest.approx(
        result.fitted["stiffening.gain"]["value"])
    assert exp_args(result).startswith("-S sim.plant.stiffening.gain=")
    drift = run_monitor(p, read_sessions(tmp_path, p), ["s0", "s1"])
    assert set(drift["sessions"]) == {"s0", "s1", "s2"}
    assert drift["sessions"]["s2"]["metrics"]["latency_ms"] == pytest.approx(82.0)
    assert drift["sessions"]["s2"]["metrics"]["servo_lag_ms"] == pytest.approx(30.0)
