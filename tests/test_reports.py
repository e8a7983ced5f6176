"""Report: tables, claims (reproduced and not), figures, RESULTS.md, and the stage end to end."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from robot.config import ParamsError, deep_merge
from robot.reports import figures as F
from robot.reports import tables as T
from robot.reports.config import report_config
from robot.reports.inputs import MissingInputError, load_inputs
from robot.reports.results import (
    NOT_EVALUATED,
    NOT_REPRODUCED,
    PARTLY,
    REPRODUCED,
    Part,
    _combine,
    evaluate_claims,
    summary,
)
from tests.fixtures.params import fixture_params, fixture_root
from tests.fixtures.report_inputs import tracking_metrics, tracking_runs, write_synthetic

# The test's own report params (the values of the checked-in params.yaml; the tests do not read it).
REPORT: dict = {
    "dpi": 300, "column_width_in": 3.5, "text_width_in": 7.16, "font_size_pt": 7.0, "obstacle_snapshots": 5,
    "tracking_example_target": 0, "required": ["tracking"],
    "inputs": {"tracking": "reports/metrics/tracking.json", "obstacle": "reports/metrics/obstacle.json",
               "gating": "reports/metrics/gating.json", "twin_fidelity": "reports/metrics/twin_fidelity.json",
               "curation": "reports/metrics/curation.json", "funnel": "reports/metrics/curation_funnel.json",
               "one_step": "reports/metrics/one_step.json", "train_metrics": "reports/metrics/train",
               "train_curves": "reports/plots/train", "eval_dir": "data/eval", "collect": "data/raw/collect.json",
               "features": "data/features/summary.json",
               "jacobian_audit": "reports/metrics/jacobian_audit.json",
               "tracking_runs": "reports/metrics/tracking_runs.json"},
    "animation": {"experiment": "tracking", "controller": "HYBRID", "level": "extreme", "target": 0, "seed": None,
                  "stride": 4, "max_frames": 90, "fps": 12.0, "clean": True, "width_px": 480, "format": "gif"},
    "claims": {"alpha": 0.05, "magnitude_fraction": 0.5, "gate_high": 0.8, "gate_low": 0.5,
               "predominant_fraction": 0.5, "neutral_window": [90, 150], "smooth_window": [240, 400],
               "beta_rise_min": 0.05, "obstacle_tolerance": 0.25, "final_tip_error_mm": 5.0,
               "headroom_margin_mm": 1.0},
    "log_mlflow": True,
}
EVALUATE = {"tracking": {"levels": ["easy", "medium", "extreme"]}, "gating": {"snapshots": [0, 120, 240, 310, 400]}}
PARAMS = {"report": REPORT, "evaluate": EVALUATE}


def params(**override: dict) -> dict:
    """PARAMS with sections merged over it (e.g. report={"animation": {"max_frames": 4}})."""
    return deep_merge(PARAMS, override)


def typed(tree: dict) -> Any:
    """``tree``'s sections over the test params (tests/fixtures/params.yaml), as the typed root the report
    takes; ``evaluate.controllers``: the paper's three (the report's default) unless ``tree`` names its own
    (each over the test params' spec of that label)."""
    base = fixture_params()
    specs = base["evaluate"]["controllers"]
    own = (tree.get("evaluate") or {}).get("controllers")
    merged = deep_merge(base, tree)
    merged["evaluate"]["controllers"] = ({k: {**specs[k], **v} for k, v in own.items()} if own
                                         else {k: specs[k] for k in ("PHY", "PURE_NN", "HYBRID")})
    return fixture_root(merged)


CFG = report_config(PARAMS)


@pytest.fixture(scope="module")
def good(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_synthetic(tmp_path_factory.mktemp("good"), reproduce=True)


@pytest.fixture(scope="module")
def bad(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_synthetic(tmp_path_factory.mktemp("bad"), reproduce=False, n_segments=4)


def _claims(root: Path) -> dict[str, str]:
    return {c.id: c.verdict for c in evaluate_claims(load_inputs(root, CFG), CFG)}


def _claim_objs(root: Path) -> dict:
    return {c.id: c for c in evaluate_claims(load_inputs(root, CFG), CFG)}


def _edit_tracking(tmp_path: Path, edit) -> Path:
    """Synthetic inputs (reproducing flavour) with ``edit(tracking)`` applied to tracking.json."""
    root = write_synthetic(tmp_path, reproduce=True, trajectories=False)
    path = root / "reports/metrics/tracking.json"
    tr = json.loads(path.read_text())
    edit(tr)
    path.write_text(json.dumps(tr))
    return root


# --------------------------------------------------------------------------- tables


def test_table1_has_twin_and_paper_values() -> None:
    df = T.table1(tracking_metrics(True), CFG.controllers, CFG.levels)
    assert len(df) == 9
    r = df[(df.level == "extreme") & (df.controller == "PHY")].iloc[0]
    cell = tracking_metrics(True)["extreme"]["PHY"]["e_mean_mm"]
    assert r.paper_e_mean_mm == 26.76 and r.paper_t95_steps == 311
    assert r.e_mean_mm_mean == pytest.approx(26.0) and r.e_mean_mm_n == 12
    md = T.table1_markdown(df)
    assert f"26.00 ± {cell['std']:.2f}" in md and "| 26.76 |" in md and "3285.1" in md
    assert "real robot" in md  # the paper's numbers are labelled as such
    tex = T.table1_latex(df)
    assert r"\multirow{3}{*}{\textbf{Extreme}}" in tex and r"$\pm$" in tex and "PURE\\_NN" in tex


def test_table1_bold_marks_the_best_per_level() -> None:
    md = T.table1_markdown(T.table1(tracking_metrics(True), CFG.controllers, CFG.levels))
    extreme_hybrid = next(line for line in md.splitlines() if line.startswith("| Extreme | HYBRID"))
    std = tracking_metrics(True)["extreme"]["HYBRID"]["e_mean_mm"]["std"]
    assert f"**6.00 ± {std:.2f}**" in extreme_hybrid  # lowest twin e_mean in Extreme


def test_paired_lookup_returns_the_named_pair_and_metric() -> None:
    """Issue 24/32 bugs this catches: the lookup returned the first comparison *containing* the baseline
    (HYBRID vs PHY quoted PURE_NN_vs_PHY's p), ignored the metric (a cost_mm lookup gave e_mean's p), and
    quoted the raw p instead of the Holm-adjusted one. The fixture gives each level × pair × metric its own p."""
    tr = tracking_metrics(True)
    pt = T.paired_table(tr["paired"], CFG.levels, CFG.controllers)
    for lv in CFG.levels:
        for name, rec in tr["paired"][lv].items():
            a, b = name.split("_vs_")
            for m, r in rec.items():
                assert T.paired_lookup(pt, lv, a, b, m) == r["p_holm"], (lv, name, m)
                assert T.paired_lookup(pt, lv, b, a, m) == r["p_holm"]  # either way round
                got = T.paired_record(pt, lv, b, a, m)
                assert got["mean_diff"] == -r["mean_diff"] and got["p_value"] == r["p_value"]
    hp, pp = tr["paired"]["easy"]["HYBRID_vs_PHY"], tr["paired"]["easy"]["PURE_NN_vs_PHY"]
    assert hp["e_mean_mm"]["p_holm"] != pp["e_mean_mm"]["p_holm"] != hp["cost_mm"]["p_holm"]  # distinct
    assert np.isnan(T.paired_lookup(pt, "easy", "HYBRID", "ORACLE", "e_mean_mm"))  # not tested: no p
    # a record whose comparison does not name a pair (another layout) is never returned for a pair
    alt = {"medium": {"PHY": {"cost_mm": {"p": 0.01, "p_holm": 0.02}}}}
    assert np.isnan(T.paired_lookup(T.paired_table(alt, CFG.levels, CFG.controllers), "medium", "HYBRID", "PHY",
                                    "cost_mm"))


def test_ablation_table_marks_modes_not_run() -> None:
    one = {"HYBRID": {"easy": 0.3, "medium": 0.9, "extreme": 2.0}, "NO_GRU": {"easy": 0.5}}
    df = T.ablation_table(one, tracking_metrics(True), CFG.levels)
    no_gru = df[df["mode"] == "NO_GRU"].iloc[0]
    assert no_gru.one_step_easy_mm == 0.5 and np.isnan(no_gru.one_step_medium_mm)
    assert np.isnan(no_gru.closed_loop_extreme_e_mean_mm)
    assert "—" in T.ablation_markdown(df, CFG.levels)


# --------------------------------------------------------------------------- claims


def test_claims_reproduced(good: Path) -> None:
    v = _claims(good)
    assert all(v[c] == REPRODUCED for c in v), v


def test_claims_not_reproduced(bad: Path) -> None:
    v = _claims(bad)
    for cid in ("C1", "C2", "C3", "C4", "C5", "C7", "C9", "C10", "C11", "C12", "C13", "C14"):
        assert v[cid] == NOT_REPRODUCED, (cid, v[cid])


def test_claim_partly_when_one_named_pair_is_not_significant(tmp_path: Path) -> None:
    """Only HYBRID_vs_PHY on medium e_mean is not significant after Holm (its raw p is): C1 is partly and
    names it. Bugs this catches: a lookup of the first pair containing PHY (PURE_NN_vs_PHY, significant),
    one ignoring the metric, or one quoting the raw p would all say *reproduced*."""
    def edit(tr: dict) -> None:
        rec = tr["paired"]["medium"]["HYBRID_vs_PHY"]["e_mean_mm"]
        rec["p_value"], rec["p_holm"] = 0.01, 0.3

    c = _claim_objs(_edit_tracking(tmp_path, edit))
    assert c["C1"].verdict == PARTLY and "medium (HYBRID vs PHY)" in c["C1"].where
    assert "Holm p=0.3" in c["C1"].twin
    assert c["C4"].verdict == REPRODUCED and c["C5"].verdict == REPRODUCED  # other metrics untouched


def test_claim_made_everywhere_that_fails_in_one_level_is_not_reproduced(tmp_path: Path) -> None:
    """SPEC §6: HYBRID lower than both baselines everywhere (significant) except above PURE_NN on Extreme →
    *not reproduced*, naming Extreme. The bug this catches: `_combine` turned any mix into partly."""
    def edit(tr: dict) -> None:
        tr["extreme"]["HYBRID"]["e_mean_mm"]["mean"] = 7.5  # PURE_NN 7.1, PHY 26.0
        tr["medium"]["HYBRID"]["cost_mm"]["mean"] = 1800.0  # PURE_NN 1749: C5 fails on Medium only

    c = _claim_objs(_edit_tracking(tmp_path, edit))
    assert c["C1"].verdict == NOT_REPRODUCED and c["C1"].where == "fails in extreme (HYBRID vs PURE_NN)"
    assert c["C5"].verdict == NOT_REPRODUCED and c["C5"].where == "fails in medium (HYBRID vs PURE_NN)"
    assert c["C4"].verdict == REPRODUCED


@pytest.mark.parametrize(("verdicts", "want", "where"), [
    ([REPRODUCED, REPRODUCED], REPRODUCED, ""),
    ([REPRODUCED, PARTLY], PARTLY, "b"),
    ([PARTLY, NOT_REPRODUCED, REPRODUCED], NOT_REPRODUCED, "fails in b"),
    ([NOT_REPRODUCED, NOT_REPRODUCED], NOT_REPRODUCED, "fails in a, b"),
    ([], NOT_EVALUATED, ""),
])
def test_combine_follows_the_spec_rule(verdicts: list, want: str, where: str) -> None:
    """Every branch of SPEC §6's rule; a mix with a failure is not partly (the bug of issue 24)."""
    v, w = _combine([Part(name, x) for name, x in zip("abc", verdicts)])
    assert v == want and w.endswith(where)


def test_phy_degrades_needs_every_step_to_rise_significantly(tmp_path: Path) -> None:
    """C6 on each level step and metric: all rising and significant → reproduced; one step not significant →
    partly (named); T95 falling from Medium to Extreme → not reproduced, naming that step (was partly)."""
    assert _claim_objs(_edit_tracking(tmp_path / "a", lambda tr: None))["C6"].verdict == REPRODUCED

    def weak(tr: dict) -> None:
        tr["trend"]["PHY"]["extreme_vs_medium"]["e_mean_mm"]["p_holm"] = 0.2

    c = _claim_objs(_edit_tracking(tmp_path / "b", weak))["C6"]
    assert c.verdict == PARTLY and "e_mean medium→extreme" in c.where and "T95" not in c.where

    def falls(tr: dict) -> None:
        tr["extreme"]["PHY"]["t95_steps"]["mean"] = 90.0  # medium 106

    c = _claim_objs(_edit_tracking(tmp_path / "c", falls))["C6"]
    assert c.verdict == NOT_REPRODUCED and c.where.startswith("fails in T95 medium→extreme (106 → 90")


def test_phy_smoothest_judged_per_level_and_pair_among_the_paper_controllers(tmp_path: Path) -> None:
    """C7: PHY above HYBRID on Medium only → not reproduced naming medium (was partly); one pair not
    significant → partly naming it; a reference (ORACLE) smoother than PHY is not a competitor."""
    def rougher(tr: dict) -> None:
        tr["medium"]["PHY"]["chatter_mm"]["mean"] = 0.63  # HYBRID 0.62, PURE_NN 0.64
        for lv in ("easy", "medium", "extreme"):
            tr[lv]["ORACLE"] = {**tr[lv]["PHY"], "chatter_mm": {"mean": 0.001, "std": 0.0, "n": 12}}

    c = _claim_objs(_edit_tracking(tmp_path / "a", rougher))["C7"]
    assert c.verdict == NOT_REPRODUCED and c.where.startswith("fails in medium (PHY vs HYBRID") and "ORACLE" not in c.twin

    def weak(tr: dict) -> None:
        tr["paired"]["extreme"]["PURE_NN_vs_PHY"]["chatter_mm"]["p_holm"] = 0.07

    c = _claim_objs(_edit_tracking(tmp_path / "b", weak))["C7"]
    assert c.verdict == PARTLY and c.where.endswith("extreme (PHY vs PURE_NN, Holm p=0.07)")


def test_claims_not_evaluated_when_optional_inputs_missing(tmp_path: Path) -> None:
    root = write_synthetic(tmp_path, optional=False)
    inp = load_inputs(root, CFG)
    assert {"obstacle", "gating", "one_step", "eval_dir", "train_curves"} <= set(inp.missing)
    claims = evaluate_claims(inp, CFG)
    v = {c.id: c for c in claims}
    assert v["C1"].verdict == REPRODUCED  # tracking.json alone is enough for Table I claims
    assert v["C12"].verdict == NOT_EVALUATED and "obstacle.json" in v["C12"].detail
    assert v["C9"].verdict == NOT_EVALUATED and "missing input" in v["C9"].detail
    assert summary(claims)[NOT_EVALUATED] >= 6


def test_missing_required_input_names_the_file(tmp_path: Path) -> None:
    with pytest.raises(MissingInputError, match="tracking.json"):
        load_inputs(tmp_path, CFG)


def test_report_config_validation() -> None:
    with pytest.raises(ParamsError, match="report: missing section"):
        report_config({})
    with pytest.raises(ParamsError, match="report.claims.alpha: missing key"):
        report_config({"report": {**REPORT, "claims": {k: v for k, v in REPORT["claims"].items() if k != "alpha"}}})
    with pytest.raises(ParamsError, match="report.inputs.features: missing key"):
        report_config({"report": {**REPORT, "inputs": {k: v for k, v in REPORT["inputs"].items() if k != "features"}}})
    cfg = report_config(params(report={"dpi": 250, "inputs": {"funnel": "x/y.json"}}))
    assert cfg.dpi == 250 and cfg.input_paths()["funnel"] == "x/y.json"
    assert cfg.levels == EVALUATE["tracking"]["levels"] and cfg.gating_snapshots == EVALUATE["gating"]["snapshots"]

    with pytest.raises(ParamsError, match="report.dpi"):
        report_config(params(report={"dpi": 72}))


# --------------------------------------------------------------------------- figures


@pytest.mark.parametrize("name", ["fig4_tracking", "fig6_gating", "fig7_obstacle", "fig_twin_fidelity",
                                  "fig_curation_funnel", "fig_training_curves"])
def test_figures_are_non_empty_at_print_resolution(bad: Path, tmp_path: Path, name: str) -> None:
    inp = load_inputs(bad, CFG)  # N = 4 segments: nothing may assume 5
    with F.paper_style(CFG):
        fig = getattr(F, name)(inp, CFG)
        assert all(ax.has_data() or not ax.axison for ax in fig.axes)
        path = F.save(fig, tmp_path / f"{name}.png", CFG.dpi)
    img = Image.open(path)
    assert img.width >= 0.9 * CFG.column_width_in * CFG.dpi
    assert np.asarray(img.convert("L")).std() > 5  # not blank


def test_figure_unavailable_without_data(tmp_path: Path) -> None:
    inp = load_inputs(write_synthetic(tmp_path, optional=False), CFG)
    for fn in (F.fig4_tracking, F.fig6_gating, F.fig7_obstacle, F.fig_curation_funnel):
        with pytest.raises(F.FigureUnavailable):
            fn(inp, CFG)


def test_funnel_counts_accepts_several_layouts() -> None:
    a = F.funnel_counts({"s1": {"kept": 90, "dropped": {"jam": 4, "tag_missing": 6}, "total": 100}})
    b = F.funnel_counts([{"session": "s1", "kept": 90, "jam": 4, "tag_missing": 6}])
    c = F.funnel_counts({"sessions": {"s1": {"total": 100, "kept": 90, "dropped": {"jam": 4, "tag_missing": 6},
                                             "latency_ms": 70.0, "warnings": []}}, "totals": {"frames": 100}})
    for df in (a, b, c):
        assert df.iloc[0].kept == 90 and df.iloc[0].jam == 4 and "total" not in df
    assert "latency_ms" not in c and list(c.session) == ["s1"]


def test_tracking_curves_per_level(good: Path) -> None:
    curves = F.tracking_curves(load_inputs(good, CFG), CFG)
    assert set(curves) == set(CFG.levels)
    assert list(curves["extreme"].columns) == ["step", *CFG.controllers]


# --------------------------------------------------------------------------- stage


def test_stage_end_to_end_without_mlflow(good: Path, tmp_path: Path) -> None:
    import shutil

    from robot.reports.build import build_report

    root = tmp_path / "r"
    shutil.copytree(good, root)
    rec = build_report(root, typed(params(report={"animation": {"max_frames": 6}})), log_mlflow=False)
    rep = root / "reports"
    for p in ("tables/table1.csv", "tables/table1.md", "tables/table1.tex", "tables/table1_paired.csv",
              "tables/ablation.csv", "figures/fig4_tracking.png", "figures/fig6_gating.png",
              "figures/fig7_obstacle.png", "figures/twin_headroom.png", "figures/curation_funnel.png",
              "figures/training_curves.png", "figures/ablation.png", "RESULTS.md", "metrics/report.json",
              "plots/report/tracking_e_t_extreme.csv"):
        assert (rep / p).is_file() and (rep / p).stat().st_size > 0, p
    anim = [p for p in (rep / "figures").iterdir() if p.suffix in (".gif", ".mp4")]
    assert anim and Image.open(anim[0]).n_frames >= 6
    md = (rep / "RESULTS.md").read_text()
    assert "not of the paper's robot" in md and "figures/fig4_tracking.png" in md
    assert "| C1 |" in md and "✅ reproduced" in md
    assert rec["claims_reproduced"] == 14
    assert pd.read_csv(rep / "tables/table1.csv").shape[0] == 9


def test_stage_tolerates_missing_optional_inputs(tmp_path: Path) -> None:
    from robot.reports.build import build_report, own_figures

    root = write_synthetic(tmp_path, optional=False)
    foreign = root / "reports/figures/twin_fidelity.png"  # another stage's output in the shared folder
    foreign.parent.mkdir(parents=True, exist_ok=True)
    foreign.write_bytes(b"not ours")
    rec = build_report(root, typed(PARAMS), log_mlflow=False)
    assert foreign.read_bytes() == b"not ours"
    for name in own_figures(CFG):  # declared DVC outs exist even when their data does not (placeholders)
        assert (root / "reports/figures" / name).stat().st_size > 0, name
    md = (root / "reports/RESULTS.md").read_text()
    assert "## Inputs not found" in md and "obstacle.json" in md and "*Not generated:*" in md
    assert rec["claims_not_evaluated"] >= 6 and (root / "reports/tables/table1.md").exists()


def test_stage_logs_one_mlflow_run(good: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import shutil

    import mlflow

    from robot.reports.build import build_report

    root = tmp_path / "r"
    shutil.copytree(good, root)
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    monkeypatch.setenv("ROBOT_PIPELINE_RUN", "test")
    monkeypatch.chdir(root)
    rec = build_report(root, typed(params(tracking={"experiment": "report-test"}, report={"animation": {"max_frames": 4}})))
    run = mlflow.get_run(rec["mlflow_run_id"])
    assert run.info.status == "FINISHED" and run.data.tags["stage"] == "report"
    assert run.data.metrics["claims_reproduced"] == 14
    client = mlflow.MlflowClient()
    top = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert {"figures", "tables", "RESULTS.md"} <= top
    figs = {Path(a.path).name for a in client.list_artifacts(run.info.run_id, "figures")}
    assert {"fig4_tracking.png", "fig6_gating.png", "fig7_obstacle.png"} <= figs
    tables = {Path(a.path).name for a in client.list_artifacts(run.info.run_id, "tables")}
    assert {"table1.json", "table1.csv", "table1.tex", "claims.json", "tracking_runs.json", "tracking_runs.csv"} <= tables
    mlflow.set_experiment(experiment_id=run.info.experiment_id)
    t1 = mlflow.load_table("tables/table1.json", run_ids=[run.info.run_id])
    assert len(t1) == 9 and "paper_e_mean_mm" in t1.columns
    runs = mlflow.load_table("tables/tracking_runs.json", run_ids=[run.info.run_id])  # the per-run table, in MLflow
    assert len(runs) == 3 * 3 * 12 and {"outcome", "steps_at_limit", "safety_net_steps"} <= set(runs.columns)
    assert json.loads((root / "reports/metrics/report.json").read_text())["mlflow_run_id"] == run.info.run_id


# --------------------------------------------------------------------------- contracts with the producers


def test_table1_and_claims_from_the_evaluation_summary(tmp_path: Path) -> None:
    """tracking.json as robot.experiments.tracking.summarise_tracking writes it (vision, meta, counts)."""
    from robot.experiments.tracking import summarise_tracking

    rng = np.random.default_rng(0)
    base = {"PHY": 10.0, "PURE_NN": 4.0, "HYBRID": 2.0}
    rows = []
    for lv, f in (("easy", 0.2), ("medium", 0.5), ("extreme", 1.0)):
        for c, e in base.items():
            for k in range(8):
                m = {"e_mean_mm": e * f + rng.normal(0, 0.05), "t95_steps": 100 * f + (30 if c == "PURE_NN" else 0)
                     + k, "chatter_mm": 0.01 if c == "PHY" else 0.5 + 0.01 * k, "cost_mm": 1000 * f
                     + (200 if c == "PURE_NN" else 0) + k, "e_final_mm": e * f, "t_1mm_steps": 50.0,
                     "failed": float(c == "PHY")}
                rows.append({"level": lv, "controller": c, "key": f"{lv}-{k}", **m,
                             **{f"vision_{a}": v for a, v in m.items()}})
    tr = summarise_tracking(rows, ["easy", "medium", "extreme"], n_boot=50)
    tr["meta"] = {"observation": "vision", "wall_s": {"HYBRID/tracking": 1.0}}
    m = tmp_path / "reports" / "metrics"
    m.mkdir(parents=True)
    (m / "tracking.json").write_text(json.dumps(tr))
    t1 = T.table1(tr, CFG.controllers, CFG.levels)
    assert list(t1.level.unique()) == CFG.levels  # "paired"/"meta" are not levels
    ex = T.extra_tracking_metrics(tr, CFG.controllers, CFG.levels)
    assert {"vision.e_mean_mm", "never_converged", "t_1mm_steps"} <= set(ex.metric)
    ab = T.ablation_table(None, tr, CFG.levels)
    assert set(ab["mode"]) == set(CFG.controllers)
    v = _claims(tmp_path)
    assert v["C1"] == REPRODUCED and v["C4"] == REPRODUCED and v["C7"] == REPRODUCED


def test_trajectory_labels_from_the_evaluation_layout(tmp_path: Path) -> None:
    from robot.reports.inputs import load_trajectories

    for mode in ("pure_nn", "no_gru"):
        p = tmp_path / mode / "tracking" / "episodes.parquet"
        p.parent.mkdir(parents=True)
        pd.DataFrame({"experiment": "tracking", "level": "easy", "target": 0, "seed": 0, "step": [0, 1],
                      "e_mm": [1.0, 0.5], "x_0": 0.0, "y_0": 0.0}).to_parquet(p)
    df = load_trajectories(tmp_path, {"pure_nn": "PURE_NN"})
    assert set(df.controller) == {"PURE_NN", "NO_GRU"} and set(df.experiment) == {"tracking"}


def test_no_tracking_results_yet_is_not_evaluated(tmp_path: Path) -> None:
    """evaluate_summary with only gating/obstacle items: empty levels, PHY-only obstacle."""
    from robot.reports.build import build_report

    m = tmp_path / "reports" / "metrics"
    m.mkdir(parents=True)
    (m / "tracking.json").write_text(json.dumps({"easy": {}, "medium": {}, "extreme": {}, "paired": {},
                                                 "meta": {"observation": "vision"}}))
    (m / "obstacle.json").write_text(json.dumps({"controllers": {"PHY": {"tip_error_mean_mm": 30.0}}}))
    rec = build_report(tmp_path, typed(PARAMS), log_mlflow=False)
    assert rec["claims_not_evaluated"] == 14
    md = (tmp_path / "reports/RESULTS.md").read_text()
    assert "no HYBRID run" in md and "No tracking results" in md


def test_cli_exits_with_the_missing_file_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import yaml

    from stages.report import main

    (tmp_path / "params.yaml").write_text(yaml.safe_dump(deep_merge(fixture_params(), PARAMS)))
    assert main(["--root", str(tmp_path), "--no-mlflow"]) == 2
    assert "reports/metrics/tracking.json" in capsys.readouterr().err
    # a params error names the key, same exit
    (tmp_path / "params.yaml").write_text(yaml.safe_dump({**fixture_params(), "report": {}}))
    assert main(["--root", str(tmp_path), "--no-mlflow"]) == 2
    assert "report.dpi: missing key" in capsys.readouterr().err


def _bench_root(tmp_path: Path, source_in_index: str = "bench") -> Path:
    root = write_synthetic(tmp_path / "bench", reproduce=True)
    m = root / "reports/metrics"
    skip = "skipped: bench data (collect.source: bench): twin_fidelity measures the twin"
    (m / "twin_fidelity.json").write_text(json.dumps({"skipped": skip}))
    (root / "reports/figures").mkdir(parents=True, exist_ok=True)
    (root / "reports/figures/twin_fidelity.png").write_bytes(b"the skipped stage's placeholder")
    tr = json.loads((m / "tracking.json").read_text())
    for lv in ("easy", "medium", "extreme"):
        tr[lv] = {"ORACLE": tr[lv]["HYBRID"], **tr[lv]}  # a reference that ran, listed first in the file
    (m / "tracking.json").write_text(json.dumps(tr))
    raw = root / "data/raw"
    raw.mkdir(parents=True, exist_ok=True)
    (raw / "collect.json").write_text(json.dumps({"source": source_in_index, "sessions": [
        {"session": f"lab-{k}", "recorded_on": "serial"} for k in range(3)]}))
    (root / "data/features").mkdir(parents=True, exist_ok=True)
    (root / "data/features/summary.json").write_text(json.dumps({"split_of_session": {
        "lab-0": "train", "lab-1": "val", "lab-2": "test"}}))
    return root


BENCH_PARAMS = {
    "report": {**REPORT, "animation": {**REPORT["animation"], "max_frames": 2}},
    "collect": {"source": "bench", "bench_dir": "data/bench_sessions"},
    "evaluate": {"bench": "twin", "controllers": {
        "PHY": {"model": None, "paper": True, "reference": False},
        "ORACLE": {"model": None, "paper": False, "reference": True},
        "PURE_NN": {"model": "pure_nn", "paper": True, "reference": False},
        "HYBRID": {"model": "hybrid", "paper": True, "reference": False}}},
}


def test_report_on_bench_data_says_so(tmp_path: Path) -> None:
    """Bench data: provenance names source, sessions, splits and bench; the page is not framed as the twin;
    a skipped twin-only input is named with its reason; controllers in params order, paper first, the
    reference marked."""
    from robot.reports.build import build_report

    root = _bench_root(tmp_path)
    rec = build_report(root, typed(BENCH_PARAMS), log_mlflow=False)
    md = (root / "reports/RESULTS.md").read_text()
    assert md.startswith("# Results: data from the bench, evaluated on `twin`")
    assert "not of the paper's robot" not in md and "| This run | Verdict |" in md
    assert "3 bench sessions" in md and "recorded on serial" in md and "lab-0, lab-1, lab-2" in md
    assert "train: lab-0; val: lab-1; test: lab-2" in md and "`evaluate.bench: twin`" in md
    assert "## Inputs not found or skipped" in md and "skipped: bench data" in md
    assert "figures/twin_fidelity.png" not in md  # the skipped stage's placeholder is not shown as a result
    claims = json.loads((root / "reports/metrics/report.json").read_text())["claims"]
    assert claims["P1"] == NOT_EVALUATED and rec["data_source"] == "bench" and rec["evaluate_bench"] == "twin"
    t1 = pd.read_csv(root / "reports/tables/table1.csv")
    assert list(dict.fromkeys(t1.controller)) == ["PHY", "PURE_NN", "HYBRID", "ORACLE (reference)"]


def test_report_refuses_a_stale_collect_index(tmp_path: Path) -> None:
    from robot.reports.build import build_report

    root = _bench_root(tmp_path, source_in_index="twin")
    with pytest.raises(ValueError, match="collect.json: source 'twin' but collect.source is 'bench'"):
        build_report(root, typed(BENCH_PARAMS), log_mlflow=False)


def test_folded_report_keys_are_an_error() -> None:
    with pytest.raises(ParamsError, match="report.levels: not a report key any more, the report reads "
                                          "evaluate.tracking.levels"):
        report_config(params(report={"levels": ["easy"]}))


def test_variants_table_compares_our_controllers_with_phy_and_the_oracle():
    """Beyond the paper: each of our controllers against PHY (paired difference, Holm p) and its Jacobian audit.
    HYBRID, HYBRID-SS and ORACLE each have their own cell and pair (issue 32: one shared cell hid a row
    reading another controller's numbers)."""
    def cell(mean: float, med: float, nc: int) -> dict:
        return {"e_mean_mm": {"mean": mean, "median": med}, "never_converged": {"count": nc, "n": 20}}

    tracking = {"extreme": {"PHY": cell(8.0, 3.0, 6), "HYBRID": cell(7.0, 2.5, 5), "HYBRID-SS": cell(2.0, 1.5, 1),
                            "ORACLE": cell(1.0, 0.9, 0)},
                "paired": {"extreme": {"HYBRID_vs_PHY": {"e_mean_mm": {"mean_diff": -1.0, "p_holm": 0.5}},
                                       "HYBRID-SS_vs_PHY": {"e_mean_mm": {"mean_diff": -6.0, "p_holm": 0.01}},
                                       "ORACLE_vs_PHY": {"e_mean_mm": {"mean_diff": -7.0, "p_holm": 0.002}}}}}
    audit = {"extreme": {"HYBRID-SS": {"cosine_mean": 0.93, "scale_mean": 0.95},
                         "HYBRID": {"cosine_mean": 0.5, "scale_mean": 0.4}}}
    from robot.reports.tables import variants_table

    vt = variants_table(tracking, audit, ["PHY", "HYBRID", "HYBRID-SS", "ORACLE"], ["extreme"],
                        ("PHY", "PURE_NN", "HYBRID"), ["ORACLE"])
    assert list(vt["controller"]) == ["PHY", "HYBRID-SS", "ORACLE (reference)"]  # the paper's learned ones left out
    ss = vt.iloc[1]
    assert ss["ratio to PHY"] == pytest.approx(0.25) and ss["Δ vs PHY (mm)"] == -6.0 and ss["p (Holm)"] == 0.01
    assert ss["J cosine vs oracle"] == 0.93 and np.isnan(vt.iloc[2]["J cosine vs oracle"])
    assert ss["e_mean median (mm)"] == 1.5 and ss["never converged"] == "1/20"
    orc = vt.iloc[2]
    assert orc["ratio to PHY"] == pytest.approx(0.125) and orc["p (Holm)"] == 0.002 and orc["never converged"] == "0/20"


# --------------------------------------------------------------------------- runs behind the means (issue 24)


def test_tracking_runs_table_means_equal_tracking_json(good: Path, tmp_path: Path) -> None:
    """tables/tracking_runs.csv: one row per run, its means are tracking.json's; Table I carries the median
    and the outcome counts of each cell (distinct per cell); RESULTS.md says what drives each mean. A runs
    file that disagrees with tracking.json (stale, edited) stops the report naming it."""
    import shutil

    from robot.reports.build import build_report

    root = tmp_path / "r"
    shutil.copytree(good, root)
    build_report(root, typed(params(report={"animation": {"max_frames": 2}})), log_mlflow=False)
    runs = pd.read_csv(root / "reports/tables/tracking_runs.csv")
    tr = json.loads((root / "reports/metrics/tracking.json").read_text())
    assert len(runs) == 3 * 3 * 12
    for (lv, c), g in runs.groupby(["level", "controller"]):
        for m in ("e_mean_mm", "e_final_mm", "t_1mm_steps"):
            assert g[m].mean() == pytest.approx(tr[lv][c][m]["mean"], rel=1e-12), (lv, c, m)
        assert (g.outcome == "diverged").sum() == tr[lv][c]["outcomes"]["diverged"]
    t1 = pd.read_csv(root / "reports/tables/table1.csv")
    r = t1[(t1.level == "extreme") & (t1.controller == "HYBRID")].iloc[0]  # level 2, controller 2: 0 diverged, 2 at limits
    assert (r.outcome_diverged, r.outcome_stalled_at_limits, r.outcome_converged) == (0, 2, 10)
    assert r.e_mean_mm_median == pytest.approx(tr["extreme"]["HYBRID"]["e_mean_mm"]["median"])
    md = (root / "reports/RESULTS.md").read_text()
    assert "## What drives each mean" in md and "conv. 10 / at limits 2 / stalled 0 / div. 0" in md
    assert "- PHY (extreme): mean 26.00 mm" in md and "2 diverged runs make" in md

    path = root / "reports/metrics/tracking_runs.json"
    bad = json.loads(path.read_text())
    bad["runs"][0]["e_mean_mm"] += 1.0
    path.write_text(json.dumps(bad))
    with pytest.raises(ValueError, match=r"tracking_runs.json: easy/PHY e_mean_mm"):
        build_report(root, typed(params(report={"animation": {"max_frames": 2}})), log_mlflow=False)


def test_drivers_say_which_runs_make_the_mean() -> None:
    """PHY extreme in the fixture: 2 diverged runs (the worst two) and 0 at limits; the shares are their
    e_mean sums over the total, the converged mean is the other ten's."""
    from robot.reports.runs import drivers, runs_frame

    df = runs_frame(tracking_runs(True))
    dv = drivers(df, CFG.levels, CFG.controllers)
    r = dv[(dv.level == "extreme") & (dv.controller == "PHY")].iloc[0]
    e = df[(df.level == "extreme") & (df.controller == "PHY")].e_mean_mm.to_numpy()
    assert r.diverged_runs == 2 and r.diverged_share == pytest.approx(e[-2:].sum() / e.sum())
    assert r.converged_mean == pytest.approx(e[:10].mean()) and r.worst_key == "extreme-s2-003"
    assert f"2 diverged runs make {100 * e[-2:].sum() / e.sum():.0f} % of the mean" in r.line
    easy_phy = dv[(dv.level == "easy") & (dv.controller == "PHY")].iloc[0]
    assert "every run converged" in easy_phy.line  # level 0, controller 0: nothing else


def test_best_trained_vs_best_model_less_quotes_that_pair() -> None:
    """Roles from the specs (model → trained; no model and J ≠ phy → model-less; reference never competes).
    The best of each group by mean, with that pair's own Holm p whichever way it was stored; each verdict."""
    from robot.reports.config import controller_roles

    specs = {"PHY": {"model": None, "jacobian": "phy", "reference": False},
             "PURE_NN-SS": {"model": "pure_nn", "jacobian": "net", "reference": False},
             "HYBRID": {"model": "hybrid", "jacobian": "net", "reference": False},
             "MODEL_LESS": {"model": None, "jacobian": "model_less", "reference": False},
             "ORACLE": {"model": None, "jacobian": "oracle", "reference": True}}
    roles = controller_roles(specs)
    assert roles == {"PHY": "analytical", "PURE_NN-SS": "trained", "HYBRID": "trained",
                     "MODEL_LESS": "model-less", "ORACLE": "reference"}

    def cell(m: float) -> dict:
        return {"e_mean_mm": {"mean": m, "median": m / 2, "n": 20}}

    tr = {lv: {"PHY": cell(5.0 + i), "PURE_NN-SS": cell(s), "HYBRID": cell(h), "MODEL_LESS": cell(ml),
               "ORACLE": cell(0.5)}
          for i, (lv, s, h, ml) in enumerate((("easy", 1.0, 1.1, 1.4), ("medium", 2.2, 2.0, 2.1),
                                               ("extreme", 3.0, 3.5, 2.9)))}
    pair = lambda p, d: {"e_mean_mm": {"p_value": p / 3, "p_holm": p, "mean_diff": d, "n": 20}}  # noqa: E731
    tr["paired"] = {"easy": {"MODEL_LESS_vs_PURE_NN-SS": pair(0.004, 0.4), "MODEL_LESS_vs_HYBRID": pair(0.9, 0.3),
                             "ORACLE_vs_MODEL_LESS": pair(0.001, -0.9)},
                    "medium": {"MODEL_LESS_vs_HYBRID": pair(0.2, 0.1), "MODEL_LESS_vs_PURE_NN-SS": pair(0.01, -0.1)},
                    "extreme": {"MODEL_LESS_vs_PURE_NN-SS": pair(0.03, -0.1)}}
    pt = T.paired_table(tr["paired"], CFG.levels, list(specs))
    vs = T.trained_vs_model_less(tr, pt, roles, CFG.levels, 0.05).set_index("level")
    assert vs.loc["easy", "trained"] == "PURE_NN-SS" and vs.loc["easy", "model_less"] == "MODEL_LESS"
    assert vs.loc["easy", "p_holm"] == 0.004 and vs.loc["easy", "mean_diff"] == -0.4  # oriented trained − model-less
    assert vs.loc["easy", "verdict"] == "beats" and "Holm p = 0.004" in vs.loc["easy", "line"]
    assert vs.loc["medium", "trained"] == "HYBRID" and vs.loc["medium", "p_holm"] == 0.2
    assert vs.loc["medium", "verdict"] == "lower, not significantly"
    assert vs.loc["extreme", "verdict"] == "does not beat" and vs.loc["extreme", "trained"] == "PURE_NN-SS"
