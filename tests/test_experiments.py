"""Experiments on the Bench interface: a PCC stand-in bench (camera latency, no rendering), the
waypoint trajectory, the planner, the JSON summaries, and one short run on the twin."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from robot.bench.base import Bench
from robot.config import deep_merge, robot_config
from robot.control.config import ControlConfig, LatencyConfig, PlannerConfig
from robot.control.controller import ShapeController
from robot.control.planner import ObstaclePlanner
from robot.experiments.config import EvaluateConfig, ObstacleConfig, TrackingConfig
from robot.experiments.gating import gating_targets, run_gating
from robot.experiments.obstacle import obstacle_x, run_obstacle
from robot.experiments.runner import TruthObserver
from robot.experiments.targets import TrackingTarget, gating_commands, pcc_shape
from robot.experiments.tracking import run_tracking, summarise_tracking
from robot.kinematics import Geometry, RackBounds, pcc_forward, sample_feasible
from robot.types import Event, Frame
from tests.fixtures.params import fixture_params, fixture_root, section

torch.set_num_threads(1)
RC = robot_config(fixture_params())
GEOM = Geometry.from_config(RC)
BOUNDS = RackBounds.from_config(RC)
N = GEOM.n_segments


class PccBench(Bench):
    """Stand-in bench: the robot is PCC of the last command (no lag); a 30 Hz camera whose frames
    (truth at capture, no image) become available ``latency_ms`` later."""

    def __init__(self, latency_ms: float = 70.0, fps: float = 30.0, hz: float = 50.0) -> None:
        self.n_segments = N
        self.q = np.full(2 * N, 85.0)
        self.t = 0
        self.dt = int(1e9 / hz)
        self.frame_ns = 1e9 / fps
        self.lat = int(latency_ms * 1e6)
        self.frames: list[tuple[int, int, np.ndarray]] = []  # (index, t_capture, truth)
        self.next = 0
        self.obstacle: tuple[float, float, float] | None = None
        self._capture()

    def _capture(self) -> None:
        while self.next * self.frame_ns <= self.t:
            self.frames.append((self.next, int(self.next * self.frame_ns), pcc_forward(self.q, GEOM)))
            self.next += 1

    def reset(self, q0: np.ndarray) -> None:
        self.q = np.asarray(q0, dtype=np.float64).copy()

    def now_ns(self) -> int:
        return self.t

    def send_command(self, q_cmd: np.ndarray) -> None:
        assert np.all(BOUNDS.margins(q_cmd) >= -1e-6)
        self.q = np.asarray(q_cmd, dtype=np.float64).copy()

    def wait_next_step(self) -> int:
        self.t += self.dt
        self._capture()
        return self.t

    def _available(self) -> list[tuple[int, int, np.ndarray]]:
        return [f for f in self.frames if f[1] + self.lat <= self.t]

    def latest_frame(self) -> Frame | None:
        av = self._available()
        return Frame(np.zeros((1, 1), np.uint8), av[-1][1], av[-1][0]) if av else None

    def frame_truth(self, index: int) -> np.ndarray | None:
        return next((f[2].copy() for f in self.frames if f[0] == index), None)

    def truth(self) -> np.ndarray:
        return pcc_forward(self.q, GEOM)

    def pop_events(self) -> list[Event]:
        return []

    def set_obstacle(self, x: float, y: float, r: float) -> None:
        self.obstacle = (x, y, r)

    def clear_obstacle(self) -> None:
        self.obstacle = None


# The stand-in has no servo lag: compensate the camera latency only.
CFG = dataclasses.replace(section(ControlConfig, "control"), latency=dataclasses.replace(section(LatencyConfig, "control.latency"), extra_ms=0.0))


def test_run_tracking_on_bench_converges_with_latency() -> None:
    rng = np.random.default_rng(0)
    qs = sample_feasible(rng, BOUNDS, 2)
    targets = [TrackingTarget("easy", 0, i, q, pcc_forward(q, GEOM)[1:, :2]) for i, q in enumerate(qs)]
    cfg = dataclasses.replace(section(EvaluateConfig, "evaluate"), tracking=dataclasses.replace(section(TrackingConfig, "evaluate.tracking"), steps=300), settle_steps=5)
    res = run_tracking(PccBench(), ShapeController(RC, CFG), targets, cfg, TruthObserver(N))
    assert len(res.episodes) == 2 and len(res.metrics) == 2
    for m, ep in zip(res.metrics, res.episodes, strict=True):
        assert m["e_mean_mm"] < 1.0, m
        assert m["vision_e_mean_mm"] < 1.5, m  # vision lags the truth by the camera latency
        assert ep.q_cmd.shape == (301, 2 * N) and ep.truth.shape == (301, N + 1, 3)
        np.testing.assert_array_equal(ep.q_cmd[0], 70.0)  # every target starts at q = 70
        assert np.all(np.abs(np.diff(ep.q_cmd, axis=0)) <= RC.rate_limit_mm + 1e-9)
    df = res.episodes[0].to_frame()
    for col in ("experiment", "controller", "level", "target", "seed", "step", "e_mm", "tip_error_mm", f"x_{N}",
                f"tx_{N}", "beta_x_1", "q_1L", f"q_{N}R", "vis_x_0"):
        assert col in df.columns, col
    assert df["experiment"].iloc[0] == "tracking" and len(df) == 301


def test_summarise_tracking_layout() -> None:
    rows = []
    rng = np.random.default_rng(1)
    for lv in ("easy", "extreme"):
        for t in range(6):
            for c, off in (("PHY", 2.0), ("PURE_NN", 1.0), ("HYBRID", 0.0)):
                rows.append({"level": lv, "controller": c, "key": f"{lv}-{t}", "e_mean_mm": off + rng.random(),
                             "t95_steps": 50.0 + off, "chatter_mm": 0.1, "cost_mm": 100 + off,
                             "t_1mm_steps": 20.0, "failed": 0.0, "e_final_mm": off,
                             "vision_e_mean_mm": off + 0.5})
    out = summarise_tracking(rows, ["easy", "extreme"], n_boot=200)
    assert out["easy"]["HYBRID"]["e_mean_mm"]["n"] == 6
    assert set(out["easy"]["PHY"]["e_mean_mm"]) == {"mean", "std", "n", "median"}
    assert out["extreme"]["PHY"]["vision"]["e_mean_mm"]["mean"] > 2.0
    pt = out["paired"]["easy"]["HYBRID_vs_PHY"]["e_mean_mm"]
    assert pt["n"] == 6 and pt["mean_diff"] < 0 and "p_value" in pt


def test_gating_waypoints_retroflex_and_run() -> None:
    cfg = dataclasses.replace(section(EvaluateConfig, "evaluate"), settle_steps=5)
    gc = cfg.gating
    q_traj = gating_commands(gc.waypoints, gc.steps, RC)
    assert q_traj.shape == (gc.steps + 1, 2 * N)
    assert np.all(BOUNDS.is_feasible(q_traj))
    np.testing.assert_allclose(q_traj[0], gc.start_q_mm)
    tips = pcc_forward(q_traj, GEOM)[:, -1, :2]
    assert tips[120, 0] < -50  # extended leftward
    assert tips[240, 1] < 0  # curled back past the base's y
    targets = gating_targets(q_traj[:61], pcc_shape(RC))
    res = run_gating(PccBench(), ShapeController(RC, CFG), q_traj[:61], targets, cfg, TruthObserver(N))
    assert res.summary["beta"] is None  # PHY has no gate
    assert res.episode.steps == 60


def test_gating_records_beta_per_segment() -> None:
    from robot.model.config import ModelConfig
    from robot.model.spatiocoupled import SpatioCoupledNet

    torch.manual_seed(0)
    net = SpatioCoupledNet(dataclasses.replace(section(ModelConfig, "model"), expert_hidden=8, expert_blocks=1, gru_hidden=4, head_hidden=8), N, "hybrid")
    with torch.no_grad():  # a gate that depends on the input (untrained, it is gate_prior everywhere)
        net.heads.fc2_weight[1].normal_(0.0, 0.5)
    cfg = dataclasses.replace(section(EvaluateConfig, "evaluate"), settle_steps=2)
    q_traj = gating_commands(cfg.gating.waypoints, 30, RC)
    res = run_gating(PccBench(), ShapeController(RC, CFG, net, "HYBRID"), q_traj, gating_targets(q_traj, pcc_shape(RC)),
                     cfg, TruthObserver(N))
    beta = res.summary["beta"]
    assert set(beta) == {f"segment_{i}" for i in range(1, N + 1)}
    # The summary is the recorded β of each segment and axis (a sigmoid's mean is always in [0, 1]: the
    # old check `0 <= mean <= 1` passed with beta_summary reading segment 1 or the x axis for every entry).
    rec = res.episode.beta  # (T+1, N, 3), the gate the controller reported each step
    means = {(i, a): float(np.nanmean(rec[:, i - 1, k])) for i in range(1, N + 1) for k, a in enumerate("xy")}
    assert len({round(m, 9) for m in means.values()}) == len(means)  # distinct: a swapped key shows
    for (i, a), m in means.items():
        got = beta[f"segment_{i}"][f"beta_{a}"]
        assert got["mean"] == pytest.approx(m, rel=1e-12, abs=0)
        assert (got["min"], got["max"]) == (np.nanmin(rec[:, i - 1, "xy".index(a)]),
                                           np.nanmax(rec[:, i - 1, "xy".index(a)]))


def test_planner_keeps_tip_and_clears_obstacle() -> None:
    q0 = np.full(2 * N, 100.0)
    pl = ObstaclePlanner(RC, section(PlannerConfig, "control.planner"), q0, 40.0)
    obstacle = (-40.0, 300.0)
    before = pl.clearance(q0[None], obstacle)
    for _ in range(200):
        target = pl.plan(obstacle)
    assert pl.clearance(pl.q[None], obstacle) > before + 30.0
    np.testing.assert_allclose(target[-1], pl.tip_target)
    assert np.linalg.norm(pcc_forward(pl.q, GEOM)[-1, :2] - pl.tip_target) < 1.0
    assert np.all(BOUNDS.is_feasible(pl.q))
    for _ in range(300):
        pl.plan(None)  # obstacle gone: back to straight
    np.testing.assert_allclose(pl.q, q0, atol=0.5)


def test_obstacle_path_and_run() -> None:
    oc = dataclasses.replace(section(ObstacleConfig, "evaluate.obstacle"), steps=240, t_in=[10, 140], t_out=[160, 230])
    assert obstacle_x(0, oc) == oc.x_start_mm and obstacle_x(150, oc) == oc.x_peak_mm
    assert obstacle_x(239, oc) == oc.x_start_mm
    cfg = dataclasses.replace(section(EvaluateConfig, "evaluate"), obstacle=oc, settle_steps=5)
    bench = PccBench()
    res = run_obstacle(bench, ShapeController(RC, CFG), section(PlannerConfig, "control.planner"), cfg, TruthObserver(N))
    m = res.metrics
    for k in ("tip_error_peak_mm", "tip_error_mean_mm", "tip_error_final_mm", "min_clearance_mm", "collisions"):
        assert k in m
    assert m["collisions"] == 0 and m["min_clearance_mm"] > 0
    assert m["tip_error_final_mm"] < 2.0
    assert bench.obstacle is None
    df = res.episode.to_frame()
    assert {"obs_x", "obs_y", "obs_r", "clearance_mm"} <= set(df.columns)


def _root(monkeypatch: pytest.MonkeyPatch, root: Path) -> None:
    """The evaluation's work tree (data/, models/) is ``root``."""
    import robot.experiments.evaluation as ev
    import robot.experiments.registry as reg

    monkeypatch.setattr(ev, "workdir_root", lambda: root)
    monkeypatch.setattr(reg, "workdir_root", lambda: root)


def test_stage_items_and_summary_on_the_twin(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The evaluation's items end to end on SimBench (truth observation, a few short episodes)."""
    from robot.experiments.evaluation import run_item, summarise
    from robot.experiments.metrics import OUTCOMES
    from robot.experiments.registry import controller_specs

    params = deep_merge(fixture_params(), {"evaluate": {
        "observation": "truth", "workers": 1, "settle_steps": 2,
        "tracking": {"levels": ["easy"], "seeds": [0], "targets_per_level": 1, "steps": 40, "steady_window": 10},
        "gating": {"steps": 40, "snapshots": [0, 20, 40]},
        "obstacle": {"steps": 40, "t_in": [5, 15], "t_out": [25, 35]}}})
    params["evaluate"]["controllers"] = {"PHY": params["evaluate"]["controllers"]["PHY"]}  # the matrix: PHY × 3
    p = fixture_root(params)
    _root(monkeypatch, tmp_path)
    spec = controller_specs(p)["PHY"]
    for task in ("tracking", "gating", "obstacle"):
        r = run_item(spec, task, p, tmp_path / "data/eval/PHY" / task, mlflow_on=False)
        assert (tmp_path / "data/eval/PHY" / task / "episodes.parquet").exists()
        assert r["controller"] == "PHY" and r["bench"] == "twin" and r["spec"]["model"] is None
    # the tracking item keeps the J each step used, every jacobian_audit.visited_stride steps (the audit reads it)
    from robot.experiments.audit import read_visited

    vis = read_visited(tmp_path / "data/eval/PHY/tracking/jacobians.npz")
    stride = p.jacobian_audit.visited_stride
    assert vis["step"].tolist() == list(range(stride, 41, stride)) and vis["j"].shape == (len(vis["step"]), 10, 10)
    assert not (tmp_path / "data/eval/PHY/gating/jacobians.npz").exists()
    # an earlier run's item outside today's matrix (another controller, another bench) is not mixed in
    stale = tmp_path / "data/eval/OLD/tracking"
    stale.mkdir(parents=True)
    (stale / "metrics.json").write_text(json.dumps({"controller": "OLD", "task": "tracking", "bench": "serial",
                                                    "rows": [{"level": "easy", "e_mean_mm": 99.0}]}))
    out = summarise(tmp_path / "data/eval", p, mlflow_on=False, out_dir=tmp_path / "reports/metrics")
    assert out["tracking"]["meta"]["ignored"] == ["OLD/tracking"] and "OLD" not in out["tracking"]["easy"]
    assert out["tracking"]["easy"]["PHY"]["e_mean_mm"]["n"] == 1
    runs = json.loads((tmp_path / "reports/metrics/tracking_runs.json").read_text())  # one record per run
    assert [r["controller"] for r in runs["runs"]] == ["PHY"] and runs["sources"]["PHY"]["at_limit"] in (
        "n_at_limit", "q and bounds")
    run, cell = runs["runs"][0], out["tracking"]["easy"]["PHY"]
    assert run["e_mean_mm"] == cell["e_mean_mm"]["mean"] and run["e_final_mm"] == cell["e_final_mm"]["mean"]
    assert run["outcome"] in OUTCOMES and sum(cell["outcomes"][k] for k in OUTCOMES) == 1
    assert runs["thresholds"]["rising_window"] == p.evaluate.tracking.outcome.rising_window
    assert out["tracking"]["meta"]["bench"] == "twin"
    assert "tip_error_peak_mm" in out["obstacle"]["controllers"]["PHY"]
    for f in ("tracking", "obstacle", "gating"):
        assert (tmp_path / "reports/metrics" / f"{f}.json").exists()
    (tmp_path / "data/eval/PHY/gating/metrics.json").unlink()  # an item of the matrix that did not run
    with pytest.raises(FileNotFoundError, match=r"PHY/gating/metrics.json: missing; the DVC stage evaluate@PHY writes it \(task gating\)"):
        summarise(tmp_path / "data/eval", p, mlflow_on=False, out_dir=tmp_path / "reports/metrics")


def _short_params() -> dict:
    params = deep_merge(fixture_params(), {"evaluate": {
        "observation": "truth", "workers": 1, "settle_steps": 2,
        "tracking": {"levels": ["easy"], "seeds": [0], "targets_per_level": 1, "steps": 40, "steady_window": 10},
        "gating": {"steps": 40, "snapshots": [0, 20, 40]},
        "obstacle": {"steps": 40, "t_in": [5, 15], "t_out": [25, 35]}}})
    params["evaluate"]["controllers"] = {"PHY": params["evaluate"]["controllers"]["PHY"]}
    return params


def test_an_item_runs_every_task_in_one_process_as_three_processes_would(tmp_path: Path) -> None:
    """The DVC item of a controller runs evaluate.tasks in turn in one process (issue 30: one start-up and
    one dvc.lock rewrite per controller); what each task writes is what its own process writes."""
    import os
    import subprocess
    import sys

    import pandas as pd
    import yaml

    from tests.conftest import ROOT

    params = _short_params()
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    env.pop("DVC_ROOT", None)
    env.pop("DVC_STAGE", None)

    def stage(workdir: Path, *extra: str) -> list[dict]:
        workdir.mkdir()
        (workdir / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
        res = subprocess.run([sys.executable, str(ROOT / "stages/evaluate.py"), "--controller", "PHY", "--no-mlflow",
                              *extra], cwd=workdir, env=env, capture_output=True, text=True, timeout=600)
        assert res.returncode == 0, res.stderr[-3000:]
        return [json.loads(line) for line in res.stdout.splitlines()]

    one = stage(tmp_path / "one")
    assert [r["task"] for r in one] == params["evaluate"]["tasks"]  # every task, in params order
    for task in params["evaluate"]["tasks"]:
        assert [r["task"] for r in stage(tmp_path / task, "--task", task)] == [task]
        a = json.loads((tmp_path / "one/data/eval/PHY" / task / "metrics.json").read_text())
        b = json.loads((tmp_path / task / "data/eval/PHY" / task / "metrics.json").read_text())
        assert a.get("rows") == b.get("rows") and a["summary"] == b["summary"], task
        ea, eb = (pd.read_parquet(d / "data/eval/PHY" / task / "episodes.parquet") for d in (tmp_path / "one", tmp_path / task))
        assert (ea["compute_ms"] > 0).any()  # the step's own time: the one column that may differ
        pd.testing.assert_frame_equal(ea.drop(columns="compute_ms"), eb.drop(columns="compute_ms"))


def test_stage_hybrid_item_loads_model_and_logs_beta(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A HYBRID item: models/hybrid/model.pt (untrained stand-in, saved with the model's io) is
    frozen into data/controllers/HYBRID/, loaded from there, and β is recorded per segment per step."""
    from robot.experiments.evaluation import CONTROLLERS_DIR, freeze_controllers, frozen_model, run_item
    from robot.experiments.registry import build_controller, controller_specs
    from robot.model.config import ModelConfig
    from robot.model.io import save_model
    from robot.model.spatiocoupled import SpatioCoupledNet

    torch.manual_seed(0)
    save_model(SpatioCoupledNet(dataclasses.replace(section(ModelConfig, "model"), expert_hidden=8, expert_blocks=1, gru_hidden=4, head_hidden=8), N,
                                "hybrid"), tmp_path / "models" / "hybrid")
    params = deep_merge(fixture_params(), {"evaluate": {
        "observation": "truth", "settle_steps": 2, "gating": {"steps": 30, "snapshots": [0, 15, 30]}}})
    params["evaluate"]["controllers"] = {k: v for k, v in params["evaluate"]["controllers"].items()
                                         if k in ("PHY", "HYBRID")}
    _root(monkeypatch, tmp_path)
    p = fixture_root(params)
    index = freeze_controllers(p, tmp_path / CONTROLLERS_DIR)
    assert "model_md5" in index["HYBRID"] and "model_md5" not in index["PHY"]
    assert not (tmp_path / CONTROLLERS_DIR / "PHY" / "model.pt").exists()
    spec = controller_specs(p)["HYBRID"]
    r = run_item(spec, "gating", p, tmp_path / "data/eval/HYBRID/gating", mlflow_on=False,
                 model_path=frozen_model("HYBRID", spec))
    assert r["controller"] == "HYBRID"
    assert r["inputs"]["data/controllers/HYBRID/model.pt"] == index["HYBRID"]["model_md5"]
    assert set(r["summary"]["beta"]) == {f"segment_{i}" for i in range(1, N + 1)}
    import pandas as pd

    df = pd.read_parquet(tmp_path / "data/eval/HYBRID/gating/episodes.parquet")
    assert np.isfinite(df[f"beta_x_{N}"].iloc[5:]).all()  # after the first frames arrive (latency)
    params["evaluate"]["controllers"]["PURE_NN"] = {"model": "pure_nn", "jacobian": "net", "kind": "one_step",
                                                   "fusion": "paper", "paper": True, "reference": False}
    p = fixture_root(params)
    with pytest.raises(FileNotFoundError, match="pure_nn"):
        build_controller(controller_specs(p)["PURE_NN"], p, None)


def test_summarise_tracking_pairs_every_controller_and_holm() -> None:
    """Every controller against each one before it (params order), Holm ≥ raw p, failures counted."""
    from robot.experiments.stats import holm

    rows = []
    rng = np.random.default_rng(2)
    order = ["PHY", "PURE_NN", "HYBRID", "HYBRID-SS", "MODEL_LESS"]
    for t in range(25):
        for c, off in zip(order, (3.0, 2.0, 2.0, 0.5, 1.0)):
            rows.append({"level": "extreme", "controller": c, "key": f"x-{t}", "e_mean_mm": off + rng.random(),
                         "t95_steps": 50.0, "chatter_mm": 0.1, "cost_mm": 100.0, "t_1mm_steps": 20.0,
                         "failed": float(c == "PHY" and t < 4), "e_final_mm": off})
    out = summarise_tracking(rows, ["extreme"], n_boot=100, order=order)
    assert list(out["extreme"]) == order
    cmp = out["paired"]["extreme"]
    assert len(cmp) == 10 and "HYBRID-SS_vs_PHY" in cmp and "MODEL_LESS_vs_HYBRID-SS" in cmp
    ss = cmp["HYBRID-SS_vs_PHY"]["e_mean_mm"]
    assert ss["n"] == 25 and ss["mean_diff"] < -2 and ss["p_holm"] < 0.05 and ss["p_holm"] >= ss["p_value"]
    assert out["extreme"]["PHY"]["never_converged"] == {"count": 4, "n": 25}
    assert out["extreme"]["PHY"]["e_mean_mm"]["median"] > 3.0
    np.testing.assert_allclose(holm([0.01, 0.04, float("nan"), 0.03]), [0.03, 0.06, np.nan, 0.06])
