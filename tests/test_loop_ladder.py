"""The loop ladder (robot/experiments/ladder.py), the bridged fill of unseen nodes and the per-step
diagnostic columns of the episode frame."""

from __future__ import annotations

import numpy as np

from robot.config import robot_config
from robot.control.safety import fill_poses
from robot.experiments.ladder import (
    GROUPS,
    _job,
    get_key,
    headroom_params,
    ladder_jobs,
    rung_params,
    summarise,
)
from robot.kinematics import Geometry, local_poses, project_to_bounds, segment_bend_length
from robot.params import Params
from robot.sim.config import plant_config
from robot.sim.plant import Plant
from tests.fixtures.params import fixture_params, fixture_root


def small_tree(steps: int = 40) -> dict:
    p = fixture_params()
    tc = p["evaluate"]["tracking"]
    tc.update(steps=steps, steady_window=10, seeds=[0], targets_per_level=1)
    p["evaluate"]["settle_steps"] = 2
    return p


def small_params(steps: int = 40) -> Params:
    return fixture_root(small_tree(steps))


def test_rungs_are_cumulative_and_the_last_is_the_live_loop() -> None:
    p = small_params()
    rungs = rung_params(p)
    assert [r[0] for r in rungs] == ["eval_as_headroom", *[g[0] for g in GROUPS]]
    keys = [k for _n, _c, ks in GROUPS for k in ks]
    for k in keys:  # the last rung has every ladder key at the live value
        assert get_key(rungs[-1][2], k) == get_key(p, k), k
    h = headroom_params(p)
    assert get_key(h, "sim.plant.actuators.enabled") is False and get_key(h, "evaluate.observation") == "truth"
    for i, (_name, _change, ks) in enumerate(GROUPS):  # rung i+1 differs from rung i only in its own keys
        before, after = rungs[i][2], rungs[i + 1][2]
        assert all(get_key(before, k) == get_key(after, k) for k in keys if k not in ks)


def test_evaluation_loop_with_headroom_settings_reproduces_the_headroom_loop() -> None:
    """The ladder's first two rungs run different code (robot.sim.fidelity.dls_run vs the evaluation's
    runner + controller on the twin): with the headroom's settings they must give the same e(t)."""
    p = small_params()
    jobs, _aliases = ladder_jobs(p, ["extreme"], ["PHY", "ORACLE"], 1)
    for label in ("PHY", "ORACLE"):
        a = [r for j in jobs if j[0] == "headroom" and j[1] == label for r in _job(j)]
        b = [r for j in jobs if j[0] == "eval_as_headroom" and j[1] == label for r in _job(j)]
        assert len(a) == len(b) == 1 and a[0]["key"] == b[0]["key"]
        np.testing.assert_allclose(b[0]["e"], a[0]["e"], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(b[0]["q_final"], a[0]["q_final"], atol=1e-9)
    rows = [r for j in jobs if j[0] in ("headroom", "eval_as_headroom") for r in _job(j)]
    s = summarise(rows, p, 0.05)["extreme"]
    assert s["headroom"]["ORACLE"]["e_mean_mm"] == s["eval_as_headroom"]["ORACLE"]["e_mean_mm"]


def test_identical_rungs_are_aliased_not_rerun() -> None:
    d = small_tree()
    d["control"]["dls"]["gain"] = d["control"]["dls"]["gain_near"] = 1.0  # the headroom's: no difference
    jobs, aliases = ladder_jobs(fixture_root(d), ["extreme"], ["PHY"], 1)
    assert aliases["gain"] == "weights_damping" and not any(j[0] == "gain" for j in jobs)


def test_bridged_fill_recovers_unseen_nodes_where_the_pcc_chain_does_not() -> None:
    p = fixture_params()
    rc = robot_config(p)
    geom = Geometry.from_config(rc)
    plant = Plant(rc, plant_config(p), seed=0)
    from robot.kinematics import RackBounds

    q = project_to_bounds(np.array([31.6, 36.7, 41.9, 133.8, 10.0, 79.1, 146.5, 53.2, 10.0, 10.0])[: 2 * geom.n_segments],
                          RackBounds.from_config(rc))
    true = plant.static_poses(q)
    hidden = [k for k in range(1, geom.n_segments) if k % 2 == 0]  # interior nodes, neighbours seen
    vis = true.copy()
    vis[hidden] = np.nan
    lengths = segment_bend_length(q, geom)[1]
    pcc, m0 = fill_poses(vis, local_poses(q, geom))
    bridged, m1 = fill_poses(vis, local_poses(q, geom), lengths)
    assert m0 == m1 == len(hidden)
    err_pcc = np.linalg.norm(pcc[hidden, :2] - true[hidden, :2], axis=1)
    err_bridge = np.linalg.norm(bridged[hidden, :2] - true[hidden, :2], axis=1)
    assert err_bridge.max() < 0.01 and err_pcc.max() > 10.0, (err_pcc, err_bridge)
    # seen nodes and an unseen tip (no seen neighbour after it) keep the PCC chain's behaviour
    vis_tip = true.copy()
    vis_tip[-1] = np.nan
    a, _ = fill_poses(vis_tip, local_poses(q, geom), lengths)
    b, _ = fill_poses(vis_tip, local_poses(q, geom))
    np.testing.assert_array_equal(a, b)


def test_episode_frame_records_safety_net_and_racks_at_limit() -> None:
    from robot.bench.sim import SimBench
    from robot.config import camera_config
    from robot.control.config import control_config
    from robot.control.controller import ShapeController
    from robot.experiments.runner import TruthObserver, run_episode
    from robot.sim.config import sim_config

    p = fixture_params()
    rc = robot_config(p)
    n = rc.n_segments
    bench = SimBench(rc, camera_config(p), sim_config(p), seed=0)
    ctrl = ShapeController(rc, control_config(p))
    q0 = np.full(2 * n, 70.0)
    q0[0] = rc.rack_min_mm  # one rack starts on its bound
    target = bench.plant.static_poses(np.full(2 * n, 90.0))[1:, :2]
    ep = run_episode(bench, ctrl, lambda k, st: target, 6, q0, TruthObserver(n))
    f = ep.to_frame()
    assert f["safety_net"].dtype == bool and f["n_at_limit"].dtype == np.int64
    assert len(f) == 7 and f["n_at_limit"].iloc[0] >= 1
