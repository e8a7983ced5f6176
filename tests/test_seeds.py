"""The training-seed study (robot/studies): its statistics, its summary, its RESULTS.md section, and
the recipe itself on the tiny profile (slow)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from robot.seed_report import TITLE, render_seeds_section, seeds_section
from robot.studies import summary as S
from robot.studies.seeds import StudyPlan, plan_study
from tests.conftest import make_tiny_repo, pipeline_env
from tests.fixtures.params import fixture_params, fixture_root


def test_two_way_bootstrap_counts_the_seed_variance():
    """A learned controller whose seeds disagree: targets alone say 'significant', seeds × targets not."""
    rng = np.random.default_rng(1)
    targets = rng.normal(0.0, 0.3, 20)
    seed_effect = np.array([-3.0, -2.5, 2.0])  # two good seeds, one bad: the mean is about -1.2
    d = seed_effect[:, None] + targets[None, :] + rng.normal(0.0, 0.1, (3, 20))
    two_way = S.crossed_bootstrap(d, 2000, 0, 0.95)
    one_seed = S.crossed_bootstrap(d[:1], 2000, 0, 0.95)  # what a single-seed run sees
    assert one_seed["p_value"] < 0.01 and one_seed["ci_high"] < 0
    assert two_way["ci_low"] < 0 < two_way["ci_high"] and two_way["p_value"] > 0.05
    assert two_way["mean_diff"] == pytest.approx(d.mean())
    constant = S.crossed_bootstrap(np.full((3, 5), -1.0), 500, 0, 0.95)
    assert (constant["ci_low"], constant["ci_high"], constant["p_value"]) == (-1.0, -1.0, 0.0)


def _rows(seed_shift: dict[int, float], n: int = 4) -> dict[int, list[dict]]:
    """Per seed: PHY (the same every seed) and HYBRID (PHY + shift) on n targets of one level."""
    out = {}
    for s, shift in seed_shift.items():
        phy = [{"key": f"t{i}", "level": "extreme", "controller": "PHY", "e_mean_mm": 5.0 + i} for i in range(n)]
        hyb = [{**r, "controller": "HYBRID", "e_mean_mm": r["e_mean_mm"] + shift + 0.1 * i} for i, r in enumerate(phy)]
        out[s] = phy + hyb
    return out


def test_cells_and_pairs_on_the_same_targets():
    rows = _rows({0: -1.0, 1: -2.0, 2: 0.5})
    rows[2].append({"key": "t9", "level": "extreme", "controller": "HYBRID", "e_mean_mm": 99.0})  # no PHY pair
    c = S.cells(rows, ["extreme"], ["HYBRID"], ["PHY"])["extreme"]
    assert c["PHY"]["seed_dependent"] is False and c["PHY"]["n_seeds"] == 1 and c["PHY"]["mean"] == 6.5
    assert list(c["HYBRID"]["per_seed_mean"]) == ["0", "1", "2"] and c["HYBRID"]["n_seeds"] == 3
    d = S.diff_matrix(rows, "extreme", "HYBRID", "PHY")
    assert d.shape == (3, 4)  # t9 has no PHY partner: left out
    np.testing.assert_allclose(d.mean(axis=1), [-1.0 + 0.15, -2.0 + 0.15, 0.5 + 0.15])
    t = S.tests(rows, ["extreme"], [("HYBRID", "PHY")], 500, 0, 0.95)["extreme"]["HYBRID_vs_PHY"]
    assert t["n_seeds"] == 3 and t["n_targets"] == 4 and "p_holm" in t
    assert S.comparisons(["PURE_NN", "HYBRID"], ["PHY", "MODEL_LESS", "ORACLE"], ["ORACLE"]) == [
        ("PURE_NN", "PHY"), ("PURE_NN", "MODEL_LESS"), ("HYBRID", "PHY"), ("HYBRID", "MODEL_LESS"),
        ("HYBRID", "PURE_NN")]


def _seed_summary(verdict: str, hyb: float, phy: float, p: float) -> dict:
    return {"claims": {"C1": {"verdict": verdict, "statement": "HYBRID lowest", "twin": ""}},
            "tracking": {"extreme": {"PHY": {"e_mean_mm": {"mean": phy}}, "HYBRID": {"e_mean_mm": {"mean": hyb}},
                                     "ORACLE": {"e_mean_mm": {"mean": 0.1}}},
                         "paired": {"extreme": {"HYBRID_vs_PHY": {"e_mean_mm": {
                             "mean_diff": hyb - phy, "median_diff": hyb - phy, "p_holm": p}}}}}}


def test_claims_and_best_learned_hold_or_name_the_seeds_where_they_do_not():
    per_seed = {0: _seed_summary("partly", 4.0, 6.0, 0.01), 1: _seed_summary("partly", 5.0, 6.0, 0.2),
                2: _seed_summary("not reproduced", 7.0, 6.0, 0.5)}
    claims = S.claims_by_seed(per_seed, reference_seed=0)["C1"]
    assert claims["reference"] == "partly" and claims["differs_at"] == [2] and not claims["holds_for_every_seed"]
    best = S.best_learned_vs_phy(per_seed, ["HYBRID", "ORACLE"], ["ORACLE"], 0.05, reference_seed=0)
    assert [r["verdict"] for r in best["per_seed"].values()] == [S.BETTER_SIG, S.BETTER_NS, S.NOT_BETTER]
    assert best["per_seed"]["0"]["controller"] == "HYBRID"  # the reference ORACLE is never "best learned"
    assert best["differs_at"] == [1, 2]
    same = S.claims_by_seed({s: _seed_summary("partly", 4.0, 6.0, 0.01) for s in (3, 4, 5)}, reference_seed=0)
    assert same["C1"]["holds_for_every_seed"] and same["C1"]["reference_seed"] is None  # modal verdict


def _summary() -> dict:
    rows = _rows({0: -1.0, 1: -2.0, 2: 0.5})
    per_seed = {s: _seed_summary("partly", 5.0, 6.0, 0.01 if s < 2 else 0.3) for s in rows}
    plan = StudyPlan([0, 1, 2], ["hybrid"], ["HYBRID"], ["PHY"], ["tracking"], 0)
    cfg = type("C", (), {"bootstrap": 300, "seed": 0, "level": 0.95})()
    tree = fixture_params()
    tree["evaluate"]["tracking"]["levels"] = ["extreme"]
    tree["evaluate"]["controllers"] = {k: tree["evaluate"]["controllers"][k] for k in ("PHY", "HYBRID")}
    tree["report"]["claims"]["alpha"] = 0.05
    tree["profile"] = "test"
    params = fixture_root(tree)
    trainings = {s: {"hybrid": {"epochs": 3, "best_epoch": 2, "stop_reason": "max_epochs", "train_time_s": 1.0,
                                "val": {"node_err_mm": 0.5}, "compute": {"precision": "float32"}}} for s in rows}
    out = S.study_summary(plan, cfg, params, rows, per_seed, trainings)
    out["meta"].update(wall_s=120.0, features_md5="abc", estimate={"seconds": 100.0})
    return out


def test_results_section_renders_every_part(tmp_path: Path):
    summ = _summary()
    json.loads(json.dumps(summ))  # plain JSON
    text = "\n".join(render_seeds_section(summ))
    assert text.startswith(f"{TITLE} (K = 3")
    assert "| extreme | HYBRID |" in text and "(seed-independent)" in text
    assert "HYBRID vs PHY" in text and "| C1 | partly |" in text
    assert "holds for every seed: **no: differs at seed 2**" in text
    summ["tests"]["extreme"]["HYBRID_vs_PHY"].update(p_value=0.0, p_holm=0.0)  # no resample crossed zero
    row = next(ln for ln in render_seeds_section(summ) if ln.startswith("| extreme | HYBRID vs PHY |"))
    assert row.count(" < 0.0033 ") == 2  # 300 resamples: p below 1/300, not "0"
    path = tmp_path / "seeds.json"
    assert "Not run" in "\n".join(seeds_section(path))
    path.write_text(json.dumps(summ))
    assert seeds_section(path, features_md5="abc") == render_seeds_section(summ)
    assert "**Stale:**" in "\n".join(seeds_section(path, features_md5="other"))


def test_plan_trains_each_used_mode_and_evaluates_untrained_controllers_once():
    plan = plan_study(fixture_root())
    assert plan.modes == ["pure_nn", "hybrid"] and len(plan.seeds) >= 3
    assert plan.learned == ["PURE_NN", "HYBRID", "PURE_NN-SS", "HYBRID-SS"]
    assert plan.fixed == ["PHY", "MODEL_LESS", "PHY-KF", "ORACLE"]
    assert plan.units()["trainings"] == 2 * len(plan.seeds)


def test_seeds_params_are_checked():
    from robot.config import ParamsError
    from robot.studies.config import seeds_config

    p = fixture_params()
    p["seeds"]["train_seeds"] = [0, 1]
    with pytest.raises(ParamsError, match=r"^seeds\.train_seeds: at least 3"):
        seeds_config(p)
    p = fixture_params()
    p["seeds"]["train_workers"] = -1
    with pytest.raises(ParamsError, match=r"^seeds\.train_workers: 0 \(all cores\) or a positive count, got -1"):
        seeds_config(p)
    p = fixture_params()
    p["seeds"]["tasks"] = ["tracking", "juggling"]
    with pytest.raises(ParamsError, match=r"^seeds\.tasks: 'juggling' is not in evaluate\.tasks"):
        plan_study(fixture_root(p))


# --------------------------------------------------------------------------- the recipe, tiny


@pytest.mark.slow
def test_seeds_recipe_on_the_tiny_profile(tmp_path_factory: pytest.TempPathFactory):
    """`python -m robot.profiles seeds --run` after a tiny pipeline: K = 3 seeds, a summary, seed 0's
    models equal to the pipeline's (training is deterministic), and a rerun that retrains nothing."""
    paper = {k: v for k, v in fixture_params()["evaluate"]["controllers"].items() if k in ("PHY", "PURE_NN", "HYBRID")}
    extra = {"evaluate": {"tracking": {"targets_per_level": 2}}, "seeds": {"tasks": ["tracking"], "bootstrap": 200}}
    repo = make_tiny_repo(tmp_path_factory.mktemp("seeds") / "repo", extra_params=extra)
    params = yaml.safe_load((repo / "params.yaml").read_text())
    params["evaluate"]["controllers"] = paper  # the paper's three: 6 trainings, 7 items (CI time)
    (repo / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    env = pipeline_env(repo)
    res = subprocess.run([str(Path(sys.executable).parent / "dvc"), "repro", "train@hybrid", "train@pure_nn"],
                         cwd=repo, env=env, capture_output=True, text=True, timeout=3600)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    cmd = [sys.executable, "-m", "robot.profiles", "seeds", "--run"]
    res = subprocess.run(cmd, cwd=repo, env=env, capture_output=True, text=True, timeout=3600)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    summ = json.loads((repo / "reports/metrics/seeds.json").read_text())
    assert summ["meta"]["seeds"] == [0, 1, 2] and summ["meta"]["fixed"] == ["PHY"]
    assert summ["meta"]["learned"] == ["PURE_NN", "HYBRID"]
    for lv in ("easy", "medium", "extreme"):
        assert summ["cells"][lv]["HYBRID"]["n_seeds"] == 3 and summ["cells"][lv]["PHY"]["n_seeds"] == 1
        assert summ["tests"][lv]["HYBRID_vs_PHY"]["n_targets"] == 2
    assert set(summ["claims"]["C1"]["per_seed"]) == {"0", "1", "2"}
    assert summ["claims"]["C12"]["per_seed"]["0"] == "not evaluated"  # obstacle is not among seeds.tasks
    assert summ["claims"]["C1"]["per_seed"]["0"] != "not evaluated"
    assert set(summ["best_learned_vs_phy"]["per_seed"]) == {"0", "1", "2"}
    out = repo / "data/seeds"
    assert (out / "seed-0/models/hybrid/model.pt").read_bytes() == (repo / "models/hybrid/model.pt").read_bytes()
    assert (out / "seed-1/models/hybrid/model.pt").read_bytes() != (repo / "models/hybrid/model.pt").read_bytes()
    assert (out / "seed-2/eval/PHY").resolve() == (out / "fixed/eval/PHY").resolve()
    assert summ["meta"]["compute"]["1"]["hybrid"]["precision"] == "float32"
    markers = sorted(out.rglob("study_unit.json"))
    stamps = [p.stat().st_mtime_ns for p in markers]
    rerun = [sys.executable, "-m", "robot.studies.seeds", "--run", "--no-mlflow"]  # the module itself
    res = subprocess.run(rerun, cwd=repo, env=env, capture_output=True, text=True, timeout=1200)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "seeds: train@" not in res.stderr and "seeds: evaluate" not in res.stderr  # every unit was done
    assert [p.stat().st_mtime_ns for p in markers] == stamps


def test_power_and_plan_commands_of_the_docs(tmp_path: Path):
    """docs/experiments.md: `python -m robot.studies.power <tracking.json>` and `python -m robot.profiles seeds`."""
    from robot.studies.power import runs_needed

    assert runs_needed(12.4, -4.47, 0.05, 0.8) == pytest.approx(60.4, rel=0.01)
    tracking = {"paired": {"extreme": {"A_vs_PHY": {"e_mean_mm": {"n": 20, "mean_diff": -2.0, "median_diff": -1.0,
                                                                  "ci_low": -4.0, "ci_high": 0.0}}}}}
    path = tmp_path / "tracking.json"
    path.write_text(json.dumps(tracking))
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-m", "robot.studies.power", str(path)], cwd=root, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "A_vs_PHY" in out.stdout and " 20 " in out.stdout
    plan = subprocess.run([sys.executable, "-m", "robot.profiles", "seeds"], cwd=root, capture_output=True,
                          text=True, timeout=300)
    assert plan.returncode == 0, plan.stderr
    assert "trains per seed: pure_nn, hybrid" in plan.stdout and "estimate:" in plan.stdout


def test_feature_tables_md5_ignores_the_run_records(tmp_path: Path):
    from robot.seed_report import feature_tables_md5

    (tmp_path / "train.parquet").write_bytes(b"table")
    (tmp_path / "stats.json").write_text('{"mlflow_run_id": "a"}')
    h = feature_tables_md5(tmp_path)
    (tmp_path / "stats.json").write_text('{"mlflow_run_id": "b"}')
    assert feature_tables_md5(tmp_path) == h
    (tmp_path / "train.parquet").write_bytes(b"other")
    assert feature_tables_md5(tmp_path) != h


# --------------------------------------------------------------------------- a rerun of one commit


def _tracking(values: dict[tuple[str, str], float]) -> dict:
    out: dict = {"paired": {"easy": {}}, "meta": {"wall_s": {}}}
    for (lv, label), v in values.items():
        out.setdefault(lv, {})[label] = {"e_mean_mm": {"mean": v, "median": v - 0.1, "n": 20}}
    return out


def test_rerun_agrees_within_one_percent_or_five_hundredths_of_a_mm():
    from robot.studies.rerun import compare_tracking, render

    first = _tracking({("easy", "PHY"): 1.04, ("easy", "HYBRID"): 1.18, ("extreme", "PHY"): 10.19,
                       ("extreme", "HYBRID"): 5.76})
    # easy PHY identical; easy HYBRID +0.049 mm (over 1 % of 1.18, under 0.05 mm); extreme PHY +0.10 mm
    # (under 1 % of 10.19); extreme HYBRID +0.07 mm (over both): only the last disagrees
    second = _tracking({("easy", "PHY"): 1.04, ("easy", "HYBRID"): 1.229, ("extreme", "PHY"): 10.29,
                        ("extreme", "HYBRID"): 5.83})
    res = compare_tracking(first, second, rel=0.01, abs_mm=0.05)
    by = {(r["level"], r["controller"]): r for r in res["rows"]}
    assert {k: r["within"] for k, r in by.items()} == {("easy", "PHY"): True, ("easy", "HYBRID"): True,
                                                     ("extreme", "PHY"): True, ("extreme", "HYBRID"): False}
    assert by[("easy", "PHY")]["identical"] and not by[("extreme", "PHY")]["identical"]
    assert res["n_cells"] == 4 and res["n_within"] == 3 and res["n_identical"] == 1 and not res["within"]
    assert res["max_abs_diff_mm"] == pytest.approx(0.10)
    assert "| extreme | HYBRID | 5.7600 | 5.8300 | +0.0700 | **no** |" in render(res)
    only = compare_tracking(first, second, rel=0.01, abs_mm=0.05, controllers=["PHY"])
    assert only["within"] and only["n_cells"] == 2


def test_rerun_missing_cell_disagrees_and_bad_tolerance_is_an_error():
    from robot.studies.rerun import compare_tracking

    first = _tracking({("easy", "PHY"): 1.0, ("easy", "ORACLE"): 0.9})
    res = compare_tracking(first, _tracking({("easy", "PHY"): 1.0}), rel=0.01, abs_mm=0.05)
    assert [(r["controller"], r["within"]) for r in res["rows"]] == [("ORACLE", False), ("PHY", True)]
    with pytest.raises(ValueError, match="tolerances must be >= 0"):
        compare_tracking(first, first, rel=-0.01, abs_mm=0.05)


def test_rerun_command_exits_1_on_a_disagreement(tmp_path: Path):
    """The command docs/model.md gives for comparing a rerun with the committed metrics."""
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps(_tracking({("extreme", "HYBRID"): 5.76})))
    b.write_text(json.dumps(_tracking({("extreme", "HYBRID"): 5.76})))
    cmd = [sys.executable, "-m", "robot.studies.rerun", str(a), str(b), "--rel", "0.01", "--abs-mm", "0.05"]
    same = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert same.returncode == 0 and "1 of 1 cells within (1 identical)" in same.stdout
    b.write_text(json.dumps(_tracking({("extreme", "HYBRID"): 6.0})))
    off = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert off.returncode == 1 and "**no**" in off.stdout
    missing = subprocess.run([*cmd[:3], str(tmp_path / "absent.json"), str(b)], capture_output=True, text=True,
                             timeout=120)
    assert missing.returncode == 2 and "absent.json: no such file" in missing.stderr


def test_seeds_section_states_the_default_seed_rerun():
    from robot.studies.rerun import compare_tracking

    summ = _summary()
    first = _tracking({("extreme", "PHY"): 6.0, ("extreme", "HYBRID"): 5.0})
    summ["default_seed_rerun"] = {"committed": "reports/metrics/tracking.json", "seed": 0,
                                  **compare_tracking(first, _tracking({("extreme", "PHY"): 6.0,
                                                                       ("extreme", "HYBRID"): 5.5}), 0.01, 0.05)}
    text = "\n".join(render_seeds_section(summ))
    assert "Rerun of the default seed (0) against the committed `reports/metrics/tracking.json`" in text
    assert "1 of 2 cells of e_mean_mm.mean within 1% or 0.05 mm, 1 identical" in text
    assert "outside: extreme HYBRID 5.00 → 5.50." in text


def test_a_resummarised_study_keeps_the_time_its_units_took(tmp_path: Path):
    """A rerun of the recipe that finds every unit done takes seconds; the summary still states the
    hours the units took (the earlier summary's total on the same feature tables), not those seconds."""
    from robot.studies.seeds import _earlier_wall_s

    path = tmp_path / "seeds.json"
    assert _earlier_wall_s(path, "abc") == 0.0
    path.write_text(json.dumps({"meta": {"features_md5": "abc", "wall_s": 4141.0}}))
    assert _earlier_wall_s(path, "abc") == 4141.0  # a summary from before wall_s_total existed
    path.write_text(json.dumps({"meta": {"features_md5": "abc", "wall_s": 32.0, "wall_s_total": 4173.0}}))
    assert _earlier_wall_s(path, "abc") == 4173.0
    assert _earlier_wall_s(path, "other tables") == 0.0  # made on other features: its time is not this study's
    summ = _summary()
    summ["meta"].update(wall_s=36.0, wall_s_total=7200.0)
    assert "Wall time 2.0 h" in "\n".join(render_seeds_section(summ))
