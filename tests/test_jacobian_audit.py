"""The Jacobian audit: exact on a plant equal to PCC, and it tells a wrong Jacobian apart."""

from __future__ import annotations

from functools import partial
from types import SimpleNamespace

import numpy as np
import pytest

from robot.config import robot_config
from robot.control.sources import (
    JacobianResult,
    JacobianSource,
    ModelLessSource,
    OracleSource,
    PhyKalmanSource,
    PhySource,
)
from robot.experiments.audit import (
    AuditConfig,
    audit,
    audit_visited,
    controller_entries,
    merge_visited,
    read_visited,
    visited_record,
    write_visited,
)
from robot.experiments.registry import control_with_actuation
from robot.kinematics import Geometry, RackBounds, global_jacobian, position_rows
from robot.kinematics.difficulty import LEVELS, difficulty_config, sample_targets
from robot.sim.config import plant_config
from robot.sim.fidelity import oracle_jacobian
from robot.sim.plant import Plant
from tests.fixtures.params import fixture_params, fixture_root

PARAMS = fixture_params()
RC = robot_config(PARAMS)
CFG = AuditConfig(seed=0, n_states=6, hist_mm=0.0, visited_stride=10)
CC = control_with_actuation(fixture_root(PARAMS))  # with control.model_less.actuation derived from sim.plant


class Halved(JacobianSource):
    """A deliberately wrong source: half of J_phy (right direction, wrong magnitude)."""

    kind = "test"
    is_phy = False

    def jacobian(self, st):  # noqa: ANN001, ANN201
        return JacobianResult(0.5 * st.j_phy)


def test_audit_on_a_pcc_plant_gives_cosine_one_for_phy() -> None:
    plant = Plant(RC, plant_config(PARAMS).ideal(), seed=0)
    geom = Geometry.from_config(RC)
    sources = {"PHY": PhySource(), "ORACLE": OracleSource(partial(oracle_jacobian, plant), 1e-3), "HALF": Halved(),
               "MODEL_LESS": ModelLessSource(CC.model_less, geom), "PHY-KF": PhyKalmanSource(CC.model_less, geom)}
    report, extra = audit(plant, RC, difficulty_config(PARAMS), CFG, 1e-3, sources)
    for lv in LEVELS:
        phy = report[lv]["PHY"]
        assert abs(phy["cosine_mean"] - 1.0) < 1e-6 and abs(phy["scale_mean"] - 1.0) < 1e-5, phy
        assert phy["rel_error_mean"] < 1e-5 and phy["n_sign_flip"] == 0 and phy["sign_flip_cosine"] is None
        assert abs(report[lv]["ORACLE"]["cosine_mean"] - 1.0) < 1e-9
        half = report[lv]["HALF"]
        assert abs(half["cosine_mean"] - 1.0) < 1e-6 and abs(half["scale_mean"] - 0.5) < 1e-5
        assert abs(half["rel_error_mean"] - 0.5) < 1e-5
        assert len(phy["per_segment"]["cosine"]) == RC.n_segments
        for online in ("MODEL_LESS", "PHY-KF"):  # at rest, before any motion: exactly J_phy (no clean excitation)
            assert report[lv][online]["rel_error_mean"] < 1e-5, report[lv][online]
        assert extra[lv]["PHY"].shape == (CFG.n_states,)


def test_audit_on_the_twin_finds_phy_wrong_on_extreme() -> None:
    """The default twin: J_phy's cosine falls from Easy to Extreme; the oracle stays at 1."""
    plant = Plant(RC, plant_config(PARAMS), seed=0)
    report, _ = audit(plant, RC, difficulty_config(PARAMS), CFG, 0.01,
                      {"PHY": PhySource(), "ORACLE": OracleSource(partial(oracle_jacobian, plant), 0.01)})
    assert report["extreme"]["PHY"]["cosine_mean"] < report["easy"]["PHY"]["cosine_mean"]
    assert abs(report["extreme"]["ORACLE"]["cosine_mean"] - 1.0) < 1e-9


def test_controller_entries_are_the_registry_specs_in_params_order() -> None:
    """Each label's own model, Jacobian, kind, fusion and reference flag, in params order; the old
    shorthand (label: mode) is refused naming the key. Every field differs between the two entries, so
    an entry reading another field or another label's spec shows. (The test this replaces, "reads both
    forms", had a dead branch: the shorthand has been refused since the registry landed.)"""
    from robot.config import ParamsError

    node = {"ORACLE": {"model": None, "jacobian": "oracle", "kind": "one_step", "fusion": "paper",
                       "paper": False, "reference": True},
            "HYBRID": {"model": "hybrid", "jacobian": "net", "kind": "steady", "fusion": "output",
                       "paper": True, "reference": False}}
    d = fixture_params()
    d["evaluate"]["controllers"] = node
    e = controller_entries(fixture_root(d))
    assert list(e) == ["ORACLE", "HYBRID"]
    for label, spec in node.items():
        assert e[label] == {k: spec[k] for k in ("model", "jacobian", "kind", "fusion", "reference")}, label
    d["evaluate"]["controllers"] = {"PHY": "phy"}
    with pytest.raises(ParamsError, match="evaluate.controllers.PHY"):  # refused where params are read
        controller_entries(fixture_root(d))


def test_stage_skips_on_bench_data(tmp_path, monkeypatch) -> None:  # noqa: ANN001
    """collect.source: bench → both outputs exist and say why; nothing is computed."""
    import copy
    import json

    import stages.jacobian_audit as stage

    params = copy.deepcopy(PARAMS)
    params["collect"]["source"] = "bench"
    p = fixture_root(params)
    monkeypatch.setattr(stage, "load_checked", lambda: p)
    monkeypatch.setattr(stage, "workdir_root", lambda: tmp_path)
    assert stage.main([]) == 0
    rec = json.loads((tmp_path / stage.METRICS).read_text())
    assert "bench" in rec["skipped"] and "oracle" in rec["skipped"]
    assert (tmp_path / stage.FIGURE).stat().st_size > 0


def test_audited_states_do_not_depend_on_the_controllers() -> None:
    """Adding MODEL_LESS leaves PHY's numbers unchanged."""
    plant = Plant(RC, plant_config(PARAMS), seed=0)
    geom = Geometry.from_config(RC)
    a, _ = audit(plant, RC, difficulty_config(PARAMS), CFG, 0.01, {"PHY": PhySource()})
    b, _ = audit(plant, RC, difficulty_config(PARAMS), CFG, 0.01,
                 {"MODEL_LESS": ModelLessSource(CC.model_less, geom), "PHY": PhySource()})
    for lv in LEVELS:
        assert a[lv]["PHY"] == b[lv]["PHY"]


def _episode(q_rows: np.ndarray, jac: np.ndarray, seed: int, key: str) -> SimpleNamespace:
    return SimpleNamespace(q_cmd=q_rows, jacobian=jac, meta={"key": key, "level": "extreme", "seed": seed, "target": 0})


def _jphy_rows(qs: np.ndarray, geom: Geometry) -> np.ndarray:
    rows = position_rows(geom.n_segments)
    out = np.full((len(qs), len(rows), qs.shape[1]), np.nan)
    out[1:] = [global_jacobian(q, geom)[rows] for q in qs[:-1]]
    return out


def test_stage_names_the_missing_visited_file(tmp_path) -> None:  # noqa: ANN001
    """The stage runs after the evaluate items: a missing jacobians.npz names the item that writes it."""
    import pytest

    import stages.jacobian_audit as stage

    with pytest.raises(FileNotFoundError, match=r"evaluate@PHY writes it \(task tracking\)"):
        stage.visited_records(fixture_root(PARAMS), tmp_path)


def test_visited_audit_reads_the_j_each_step_used(tmp_path) -> None:  # noqa: ANN001
    """Recorded every stride steps (holds skipped), written and read back as .npz; on the twin of the
    episode's seed the oracle's own J scores cosine 1 / scale 1, half of it scale 0.5, J_phy less."""
    geom = Geometry.from_config(RC)
    rows = position_rows(geom.n_segments)
    qs = sample_targets(np.random.default_rng(3), "extreme", 31, geom, RackBounds.from_config(RC),
                        difficulty_config(PARAMS))
    plant = Plant(RC, plant_config(PARAMS), seed=7, session_index=0)
    oracle = np.stack([oracle_jacobian(plant, q, 0.01)[rows] for q in qs])
    jac = np.full_like(oracle, np.nan)
    jac[1:] = oracle[:-1]  # row r: the step computed at q_cmd[r − 1]
    jac[20] = np.nan  # a hold: no J
    recs = {"ORACLE": visited_record([_episode(qs, jac, 7, "extreme-s7-000")], 10),
            "HALF": visited_record([_episode(qs, 0.5 * jac, 7, "extreme-s7-000")], 10),
            "PHY": merge_visited([visited_record([_episode(qs, _jphy_rows(qs, geom), 7, "extreme-s7-000")], 10), {}])}
    assert recs["ORACLE"]["step"].tolist() == [10, 30] and recs["ORACLE"]["q"].shape == (2, 2 * RC.n_segments)
    write_visited(tmp_path / "jacobians.npz", recs["ORACLE"])
    back = read_visited(tmp_path / "jacobians.npz")
    assert back["key"].tolist() == ["extreme-s7-000"] * 2 and np.array_equal(back["j"], recs["ORACLE"]["j"])
    report, extra = audit_visited(lambda s: Plant(RC, plant_config(PARAMS), seed=s, session_index=0), RC, 0.01,
                                  recs, ["easy", "extreme"])
    assert report["easy"] == {} and extra["extreme"]["ORACLE"].shape == (2,)
    assert abs(report["extreme"]["ORACLE"]["cosine_mean"] - 1.0) < 1e-9 and report["extreme"]["ORACLE"]["n_episodes"] == 1
    assert abs(report["extreme"]["HALF"]["scale_mean"] - 0.5) < 1e-9
    assert report["extreme"]["PHY"]["cosine_mean"] < 0.99
    wrong_seed, _ = audit_visited(lambda s: Plant(RC, plant_config(PARAMS), seed=s + 1, session_index=0), RC, 0.01,
                                  {"ORACLE": recs["ORACLE"]}, ["extreme"])
    assert wrong_seed["extreme"]["ORACLE"]["rel_error_mean"] > 1e-6  # the audit uses the episode's own twin


def test_visited_record_refuses_an_episode_without_its_target_fields() -> None:
    """An episode whose meta lacks key/level/seed/target is an error naming the fields (the bug: ``.get``
    defaults recorded it as key "", level "", seed 0, target 0, which the audit would pair with a real target)."""
    qs = np.zeros((21, 4))
    jac = np.ones((21, 4, 4))
    ep = SimpleNamespace(q_cmd=qs, jacobian=jac, meta={"key": "extreme-s7-000", "level": "extreme"})
    with pytest.raises(ValueError, match=r"lacks \['seed', 'target'\].*meta has \['key', 'level'\]"):
        visited_record([ep], 10)
    rec = visited_record([_episode(qs, jac, 7, "extreme-s7-000")], 10)
    assert rec["seed"].tolist() == [7, 7] and rec["step"].tolist() == [10, 20]
