"""The Jacobian audit: exact on a plant equal to PCC, and it tells a wrong Jacobian apart."""

from __future__ import annotations

from robot.config import robot_config
from robot.control.config import ControlConfig
from robot.control.sources import JacobianResult, JacobianSource, ModelLessSource, OracleSource, PhySource
from robot.experiments.audit import AuditConfig, audit, controller_entries
from robot.kinematics import Geometry
from robot.kinematics.difficulty import LEVELS, difficulty_config
from robot.sim.config import plant_config
from robot.sim.plant import Plant
from tests.fixtures.params import fixture_params, section

PARAMS = fixture_params()
RC = robot_config(PARAMS)
CFG = AuditConfig(seed=0, n_states=6, hist_mm=0.0, model_less_steps=30, model_less_step_mm=0.5)


class Halved(JacobianSource):
    """A deliberately wrong source: half of J_phy (right direction, wrong magnitude)."""

    kind = "test"
    is_phy = False

    def jacobian(self, st):  # noqa: ANN001, ANN201
        return JacobianResult(0.5 * st.j_phy)


def test_audit_on_a_pcc_plant_gives_cosine_one_for_phy() -> None:
    plant = Plant(RC, plant_config(PARAMS).ideal(), seed=0)
    cc = section(ControlConfig, "control")
    sources = {"PHY": PhySource(), "ORACLE": OracleSource(plant, 1e-3), "HALF": Halved(),
               "MODEL_LESS": ModelLessSource(cc.model_less, Geometry.from_config(RC))}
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
        assert abs(report[lv]["MODEL_LESS"]["cosine_mean"] - 1.0) < 1e-3  # PCC has no error to learn
        assert extra[lv]["PHY"].shape == (CFG.n_states,)


def test_audit_on_the_twin_finds_phy_wrong_on_extreme() -> None:
    """The default twin: J_phy's cosine falls from Easy to Extreme; the oracle stays at 1."""
    plant = Plant(RC, plant_config(PARAMS), seed=0)
    report, _ = audit(plant, RC, difficulty_config(PARAMS), CFG, 0.01,
                      {"PHY": PhySource(), "ORACLE": OracleSource(plant, 0.01)})
    assert report["extreme"]["PHY"]["cosine_mean"] < report["easy"]["PHY"]["cosine_mean"]
    assert abs(report["extreme"]["ORACLE"]["cosine_mean"] - 1.0) < 1e-9


def test_controller_entries_reads_both_forms() -> None:
    old = {"evaluate": {"controllers": {"PHY": "phy", "HYBRID": "hybrid"}}}
    new = {"evaluate": {"controllers": {"ORACLE": {"model": None, "jacobian": "oracle", "kind": "one_step",
                                                  "fusion": "paper", "paper": False, "reference": True}}}}
    try:
        import robot.experiments.registry  # noqa: F401

        has_registry = True
    except ImportError:
        has_registry = False
    if not has_registry:
        e = controller_entries(old)
        assert e["PHY"]["jacobian"] == "phy" and e["HYBRID"] == {"model": "hybrid", "jacobian": "net", "kind": None,
                                                                 "fusion": None, "reference": False}
    e = controller_entries(new)
    assert e["ORACLE"]["jacobian"] == "oracle" and e["ORACLE"]["reference"] is True


def test_stage_skips_on_bench_data(tmp_path, monkeypatch) -> None:  # noqa: ANN001
    """collect.source: bench → both outputs exist and say why; nothing is computed."""
    import copy
    import json

    import stages.jacobian_audit as stage

    params = copy.deepcopy(PARAMS)
    params["collect"]["source"] = "bench"
    monkeypatch.setattr(stage, "load_checked", lambda: params)
    monkeypatch.setattr(stage, "workdir_root", lambda: tmp_path)
    assert stage.main([]) == 0
    rec = json.loads((tmp_path / stage.METRICS).read_text())
    assert "bench" in rec["skipped"] and "oracle" in rec["skipped"]
    assert (tmp_path / stage.FIGURE).stat().st_size > 0


def test_audited_states_do_not_depend_on_the_controllers() -> None:
    """Adding MODEL_LESS (which draws its own random moves) leaves PHY's numbers unchanged."""
    plant = Plant(RC, plant_config(PARAMS), seed=0)
    geom = Geometry.from_config(RC)
    a, _ = audit(plant, RC, difficulty_config(PARAMS), CFG, 0.01, {"PHY": PhySource()})
    b, _ = audit(plant, RC, difficulty_config(PARAMS), CFG, 0.01,
                 {"MODEL_LESS": ModelLessSource(section(ControlConfig, "control").model_less, geom), "PHY": PhySource()})
    for lv in LEVELS:
        assert a[lv]["PHY"] == b[lv]["PHY"]
