"""The plant sweep (robot/experiments/plants.py): the plan, the summary's criteria, the RESULTS.md section.

The end-to-end run of the sweep on the tiny profile is tests/test_plants_e2e.py (slow).
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from robot.config import ParamsError
from robot.experiments.plants import (
    PlantsConfig,
    draw_plants,
    plant_overrides,
    plants_config,
    results_section,
    summarise,
    summarise_plant,
    sweep_names,
)
from robot.params import load_root
from tests.conftest import ROOT
from tests.fixtures.params import fixture_params


def cfg_with(**over) -> PlantsConfig:
    p = fixture_params()
    p["plants"].update(over)
    return plants_config(p)


def test_draws_are_seeded_inside_the_ranges_and_stratified():
    cfg = cfg_with(k=5, include_default=False)
    default = fixture_params()["sim"]["plant"]
    a, b = draw_plants(cfg, default), draw_plants(cfg, default)
    assert a == b and len(a) == 5
    assert draw_plants(cfg_with(k=5, include_default=False, seed=cfg.seed + 1), default) != a
    for key, (lo, hi) in cfg.ranges.items():
        v = np.array([d[key] for d in a])
        assert np.all((v >= lo) & (v <= hi)), key
        # a Latin hypercube: one plant in each fifth of every range (rounding may touch a stratum edge)
        strata = np.floor((v - lo) / (hi - lo) * 5 - 1e-9).clip(0, 4)
        assert sorted(strata.astype(int)) == [0, 1, 2, 3, 4], (key, v)


def test_default_plant_comes_first_when_included():
    cfg = cfg_with(k=2, include_default=True)
    default = fixture_params()["sim"]["plant"]
    d = draw_plants(cfg, default)
    assert len(d) == 3 and len(sweep_names(cfg, "s")) == 3
    assert d[0] == {k: float(default[k.split(".")[0]][k.split(".")[1]]) for k in cfg.ranges}
    assert sweep_names(cfg, "s")[0] == f"{cfg.name_prefix}-s-p0"


def test_overrides_carry_the_sizes_the_plant_and_the_servo_lag():
    cfg = cfg_with(k=1, include_default=False, profile="quick", fixed_servo_lag=True)
    values = {"actuators.tau_s": 0.0412, "stiffening.gain": 0.0555}
    ov = plant_overrides(values, cfg, ROOT)
    assert ov[0] == "profile=plants-quick"
    assert "collect.n_sessions=6" in ov  # from profiles/quick.yaml
    assert "sim.plant.actuators.tau_s=0.0412" in ov and "sim.plant.stiffening.gain=0.0555" in ov
    assert ov[-1] == "collect.servo_tau_s=[]"
    assert "collect.servo_tau_s=[]" not in plant_overrides(values, cfg_with(fixed_servo_lag=False), ROOT)


def test_config_errors_name_the_key():
    with pytest.raises(ParamsError, match=r"plants\.ranges\.actuators\.nope"):
        cfg_with(ranges={"actuators.nope": [0.0, 1.0]})
    with pytest.raises(ParamsError, match=r"plants\.ranges\.stiffening\.gain"):
        cfg_with(ranges={"stiffening.gain": [0.08, 0.02]})
    with pytest.raises(ParamsError, match=r"plants\.headroom_ratio"):
        cfg_with(headroom_ratio=1.5)
    p = fixture_params()
    p["plants"]["ranges"]["actuators.tau_s"] = [0.0005, 0.06]  # below system_id.bounds (0.001)
    with pytest.raises(ParamsError, match=r"plants\.ranges\.actuators\.tau_s.*system_id\.bounds"):
        load_root(p)


# --------------------------------------------------------------------------- the summary's logic

CONTROLLERS = {
    "PHY": {"model": None, "jacobian": "phy", "reference": False},
    "HYB": {"model": "hybrid", "jacobian": "net", "reference": False},
    "PNN": {"model": "pure_nn", "jacobian": "net", "reference": False},
    "ML": {"model": None, "jacobian": "model_less", "reference": False},
    "ORA": {"model": None, "jacobian": "oracle", "reference": True},
}


def _entry(mean: float, median: float, never: int, n: int = 20) -> dict:
    return {"e_mean_mm": {"mean": mean, "median": median, "n": n, "std": 1.0},
            "never_converged": {"count": never, "n": n}, "reached_1mm": {"count": n - never - 1, "n": n},
            "failed": {"mean": never / n, "n": n, "std": 0.0, "median": 0.0}}


def _results(extreme: dict[str, float], easy: dict[str, float], p_holm: dict[str, float]) -> dict:
    """Tracking results with a distinct value per controller, level and metric (a swapped key shows)."""
    tracking = {"extreme": {c: _entry(m, m / 2 + 0.01 * i, i) for i, (c, m) in enumerate(extreme.items())},
                "easy": {c: _entry(m, m * 0.9, 0) for c, m in easy.items()},
                "paired": {lv: {f"{c}_vs_PHY": {"e_mean_mm": {"p_holm": p + (0.001 if lv == "easy" else 0.0),
                                                              "median_diff": -1.0 - i}}
                                for i, (c, p) in enumerate(p_holm.items())} for lv in ("extreme", "easy")}}
    params = {"evaluate": {"controllers": copy.deepcopy(CONTROLLERS)}}
    fid = {"headroom": {"easy": {"phy": {"e_mean_mm": 0.011}, "oracle": {"e_mean_mm": 0.012}},
                       "extreme": {"phy": {"e_mean_mm": 14.0}, "oracle": {"e_mean_mm": 2.8}}}}
    sysid = {"verdict": "identified", "fitted": {"actuators.tau_s": {"value": 0.046, "sd": 0.003}},
             "not_identifiable": {"stiffening.gain": {"reason": "predicted sd too large at the prior"}}}
    audit = {"extreme": {"PHY": {"cosine_mean": 0.69, "scale_mean": 1.03, "n_sign_flip": 7, "n_states": 200},
                         "HYB": {"cosine_mean": 0.91, "scale_mean": 0.47, "n_sign_flip": 2, "n_states": 200}},
             "meta": {"note": "not a level"}}
    one_step = {"PHY": {"easy": 0.54, "extreme": 0.76}, "HYBRID": {"easy": 0.50, "extreme": 0.64}}
    train = {"hybrid": {"epochs": 12, "best_epoch": 9, "stop_reason": "max_epochs", "mode": "hybrid"}}
    return {"tracking": tracking, "params": params, "fidelity": fid, "system_id": sysid,
            "jacobian_audit": audit, "one_step": one_step, "train": train}


VALUES = {"actuators.tau_s": 0.05, "stiffening.gain": 0.06, "actuators.backlash_mm": 0.4}


def test_plant_line_picks_the_best_and_judges_headroom_and_advantage():
    cfg = cfg_with()
    res = _results({"PHY": 20.0, "HYB": 9.0, "PNN": 11.0, "ML": 15.0, "ORA": 4.0},
                   {"PHY": 1.0, "HYB": 1.2, "PNN": 1.5, "ML": 1.7, "ORA": 0.9},
                   {"HYB": 0.004, "PNN": 0.03, "ML": 0.2})
    line = summarise_plant("p1", VALUES, res, cfg)
    assert line["status"] == "ok" and line["phy"] == "PHY"
    assert line["best_learned"] == "HYB" and line["best_model_less"] == "ML"
    assert line["headroom"]["exists"] and line["headroom"]["ratio"] == pytest.approx(0.2)
    a = line["advantage"]
    assert a["holds"] and a["ratio_to_phy"] == pytest.approx(0.45) and a["p_holm"] == pytest.approx(0.004)
    assert a["easy_diff_mm"] == pytest.approx(0.2)
    assert line["verdict"] == "advantage holds"
    assert line["controllers"]["PNN"]["extreme"]["counts"] == {"never_converged": 2, "reached_1mm": 17, "failed": 2}
    assert line["fidelity_headroom"]["extreme"] == {"phy": 14.0, "oracle": 2.8}
    tau = line["system_id"]["parameters"]["actuators.tau_s"]
    assert tau["fitted"] and tau["covered_2sd"] and tau["rel_error"] == pytest.approx(-0.08)
    d = line["diagnostics"]
    assert d["jacobian_audit"]["extreme"]["HYB"]["cosine_mean"] == 0.91 and "meta" not in d["jacobian_audit"]
    assert d["one_step_node_error_mm"]["HYBRID"]["extreme"] == 0.64
    assert d["train"] == {"hybrid": {"epochs": 12, "best_epoch": 9, "stop_reason": "max_epochs"}}
    assert line["system_id"]["parameters"]["stiffening.gain"] == {
        "truth": 0.06, "fitted": False, "reason": "predicted sd too large at the prior"}
    assert line["system_id"]["parameters"]["actuators.backlash_mm"]["reason"] == "not among system_id.parameters"


@pytest.mark.parametrize("extreme,easy,p,fails", [
    ({"PHY": 20.0, "HYB": 13.0, "ORA": 4.0}, {"PHY": 1.0, "HYB": 1.1, "ORA": 0.9}, 0.01, "Extreme mean 0.65"),
    ({"PHY": 20.0, "HYB": 9.0, "ORA": 4.0}, {"PHY": 1.0, "HYB": 1.1, "ORA": 0.9}, 0.2, "Holm p 0.2"),
    ({"PHY": 20.0, "HYB": 9.0, "ORA": 4.0}, {"PHY": 1.0, "HYB": 1.4, "ORA": 0.9}, 0.01, "Easy +0.40"),
])
def test_each_criterion_can_fail_the_advantage(extreme, easy, p, fails):
    res = _results(extreme, easy, {"HYB": p})
    res["params"]["evaluate"]["controllers"] = {c: CONTROLLERS[c] for c in extreme}
    line = summarise_plant("p2", VALUES, res, cfg_with())
    assert line["verdict"] == "advantage fails" and len(line["advantage"]["failed"]) == 1
    assert line["advantage"]["failed"][0].startswith(fails), line["advantage"]["failed"]


def test_no_headroom_and_a_missing_experiment_are_said_so():
    cfg = cfg_with()
    flat = summarise_plant("p3", VALUES, _results({"PHY": 5.0, "HYB": 4.5, "ORA": 4.0},
                                                  {"PHY": 1.0, "HYB": 1.1, "ORA": 0.9}, {"HYB": 0.3}), cfg)
    assert flat["headroom"]["exists"] is False and flat["verdict"] == "no headroom"
    missing = summarise_plant("p4", VALUES, {"tracking": None, "params": None}, cfg)
    assert missing["status"] == "missing"
    good = summarise_plant("p5", VALUES, _results({"PHY": 20.0, "HYB": 9.0, "ORA": 4.0},
                                                  {"PHY": 1.0, "HYB": 1.1, "ORA": 0.9}, {"HYB": 0.01}), cfg)
    bad = summarise_plant("p6", VALUES, _results({"PHY": 20.0, "HYB": 19.0, "ORA": 4.0},
                                                 {"PHY": 1.0, "HYB": 1.1, "ORA": 0.9}, {"HYB": 0.6}), cfg)
    s = summarise([flat, missing, good, bad], cfg, "t")
    assert s["counts"] == {"plants": 4, "evaluated": 3, "with_headroom": 2, "advantage_where_headroom": 1}
    assert s["not_holding"] == ["p6"] and s["advantage_holds_wherever_headroom"] is False
    md = results_section(s)
    for name in ("p3", "p4", "p5", "p6"):
        assert f"| {name} |" in md
    assert "- p6: HYB — Extreme mean 0.95 x PHY > 0.6; Holm p 0.6 not < 0.05" in md
    assert "headroom on 2 of 3 evaluated plants; the learned advantage holds on 1 of them" in md
    assert "9.00 (4.51)" in md  # p5's HYBRID Extreme mean (median) in the per-plant table
    assert "| p5 | 0.69 | HYB 0.91 | PHY 0.76, HYBRID 0.64 | hybrid 12 (max_epochs) |" in md


def test_collect_sweep_reads_each_experiment_commit(tmp_path):
    """Experiments are git refs (refs/exps/…/<name>): the summary reads each commit's own files, the
    plant's values from that commit's params, and says which plant has no experiment."""
    import json
    import subprocess

    import yaml

    from robot.experiments.plants import collect_sweep

    def git(*args: str) -> str:
        return subprocess.run(["git", "-c", "user.email=t@e", "-c", "user.name=t", *args], cwd=tmp_path,
                              capture_output=True, text=True, check=True).stdout.strip()

    git("init", "-q")
    cfg = cfg_with(k=2, include_default=False)
    for i, tau in enumerate((0.041, 0.057)):
        res = _results({"PHY": 20.0 + i, "HYB": 9.0, "ORA": 4.0}, {"PHY": 1.0, "HYB": 1.1, "ORA": 0.9}, {"HYB": 0.01})
        params = fixture_params()
        params["sim"]["plant"]["actuators"]["tau_s"] = tau
        params["evaluate"]["controllers"] = {c: CONTROLLERS[c] for c in ("PHY", "HYB", "ORA")}
        params["train"]["modes"] = ["hybrid"]
        (tmp_path / "reports/metrics/train").mkdir(parents=True, exist_ok=True)
        (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
        for key, path in (("tracking", "tracking.json"), ("fidelity", "twin_fidelity.json"),
                          ("system_id", "system_id.json"), ("jacobian_audit", "jacobian_audit.json")):
            (tmp_path / "reports/metrics" / path).write_text(json.dumps(res[key]))
        (tmp_path / "reports/metrics/train/hybrid.json").write_text(json.dumps(res["train"]["hybrid"]))
        git("add", "-A")
        git("commit", "-qm", f"exp {i}")
        git("update-ref", f"refs/exps/ab/cd{i}/plants-s-p{i}", git("rev-parse", "HEAD"))
    s = collect_sweep(tmp_path, cfg, "s", [{"name": "plants-s-p2", "values": {}, "returncode": 1, "wall_s": 5.0}])
    assert [p["name"] for p in s["plants"]] == ["plants-s-p0", "plants-s-p1", "plants-s-p2"]
    p0, p1, p2 = s["plants"]
    assert p0["values"]["actuators.tau_s"] == 0.041 and p1["values"]["actuators.tau_s"] == 0.057
    assert p0["controllers"]["PHY"]["extreme"]["mean"] == 20.0 and p1["controllers"]["PHY"]["extreme"]["mean"] == 21.0
    assert p1["diagnostics"]["train"]["hybrid"]["stop_reason"] == "max_epochs"
    assert p1["diagnostics"]["one_step_node_error_mm"] is None  # that experiment wrote no one_step.json
    assert p2["status"] == "missing" and p2["missing"] == ["experiment"] and p2["returncode"] == 1
    assert s["cost"]["wall_s_per_plant"] == [5.0]


def test_a_sweep_run_again_keeps_the_plants_that_ran(monkeypatch):
    """An interrupted sweep resumes under its id: a plant whose experiment exists is kept (not rerun, its
    record says so); the others run as `dvc exp run --temp -n <name>`."""
    import subprocess

    from robot.experiments import plants

    ran: list[list[str]] = []
    monkeypatch.setattr(plants, "experiment_commit",
                        lambda root, name: "0123456789abcdef" if name.endswith("-p0") else None)
    monkeypatch.setattr(plants.subprocess, "run",
                        lambda cmd, cwd: ran.append(cmd) or subprocess.CompletedProcess(cmd, 0))
    d = fixture_params()
    d["plants"].update(k=2, include_default=False)
    records = plants.run_sweep(ROOT, load_root(d), "s", progress=lambda msg: None)  # (dvc itself is faked)
    assert [r["name"] for r in records] == ["plants-s-p0", "plants-s-p1"]
    assert records[0]["resumed"] is True and records[0]["wall_s"] is None and records[0]["returncode"] == 0
    assert "resumed" not in records[1] and records[1]["returncode"] == 0
    assert len(ran) == 1 and ran[0][ran[0].index("-n") + 1] == "plants-s-p1" and "--temp" in ran[0]
