"""End to end: `dvc repro` of the whole pipeline with the tiny profile in a throwaway copy.

Checks every stage's declared outputs exist, every stage logged an MLflow run tagged with its
stage name, nested in one parent run per `dvc repro`, on a clean commit (`git_dirty` false), the
README's MLflow filters find the runs they describe, `dvc metrics show` fits a terminal, and a
second `dvc repro` reruns nothing. Then, on the same repo, one DVC experiment with
`-S collect.source=bench` (three `robot record --bench sim` sessions) and `-S evaluate.bench=emulator`
(short evaluation on the command line): every table and figure regenerates from the sessions,
every evaluate item runs through the firmware emulator on a pty and pyserial, ORACLE skipped with
its reason; `dvc exp show` and `dvc plots diff` compare it with the twin run (README's commands).
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import ROOT, VENV_BIN, make_tiny_repo, pipeline_env

pytestmark = pytest.mark.slow


def _dvc(repo: Path, *args: str, timeout: float = 900) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(VENV_BIN / "dvc"), *args], cwd=repo, env=pipeline_env(repo), capture_output=True, text=True, timeout=timeout
    )


@pytest.fixture(scope="module")
def repro(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, float]:
    repo = make_tiny_repo(tmp_path_factory.mktemp("e2e") / "repo")
    t0 = time.perf_counter()
    res = _dvc(repo, "repro")
    wall = time.perf_counter() - t0
    assert res.returncode == 0, f"dvc repro failed:\n{res.stdout[-6000:]}\n{res.stderr[-6000:]}"
    return repo, wall


def test_every_declared_output_exists(repro):
    from dvc.repo import Repo

    repo, wall = repro
    print(f"tiny dvc repro: {wall:.1f} s")
    with Repo(str(repo)) as r:
        stages = list(r.index.stages)
        assert stages, "dvc.yaml declares no stage"
        missing = [(s.addressing, str(o)) for s in stages for o in s.outs if not Path(o.fs_path).exists()]
    assert not missing, f"declared outputs missing: {missing}"


def test_every_stage_logged_one_mlflow_run_in_one_pipeline_run(repro):
    from dvc.repo import Repo
    from mlflow.tracking import MlflowClient

    repo, _ = repro
    with Repo(str(repo)) as r:
        names = {s.name for s in r.index.stages}  # "train@hybrid", as DVC_STAGE names it
    client = MlflowClient(f"sqlite:///{repo.resolve()}/mlflow.db")
    runs = [run for exp in client.search_experiments() for run in client.search_runs([exp.experiment_id])]
    by_stage = {run.data.tags.get("dvc_stage") for run in runs}
    assert names <= by_stage, f"stages without an MLflow run: {sorted(names - by_stage)}"
    stage_runs = [run for run in runs if run.data.tags.get("dvc_stage") in names]
    assert len({run.data.tags["pipeline_run"] for run in stage_runs}) == 1
    assert all(run.info.status == "FINISHED" for run in stage_runs)
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True).stdout.strip()
    assert all(run.data.tags["mlflow.source.git.commit"] == head for run in stage_runs)
    assert [r.data.tags.get("git_dirty") for r in stage_runs if r.data.tags.get("git_dirty") != "false"] == [], \
        "a clean commit reported dirty: the pipeline's own outputs must not count"
    parents = [run for run in runs if run.data.tags.get("pipeline_parent") == "true"]
    assert len(parents) == 1 and parents[0].info.status == "FINISHED"
    assert all(run.data.tags.get("mlflow.parentRunId") == parents[0].info.run_id for run in stage_runs)
    assert {r.data.tags["profile"] for r in stage_runs} == {"tiny"}
    versions = client.search_model_versions("name LIKE 'spatiocoupled-%'")
    assert {v.name for v in versions} >= {"spatiocoupled-hybrid", "spatiocoupled-pure_nn"}
    assert all(v.tags.get("git_commit") == head for v in versions)


def _readme_filters() -> list[str]:
    """Every MLflow filter the README gives (code spans with `tags.`), in order."""
    text = re.sub(r"```.*?```", "", (ROOT / "README.md").read_text(), flags=re.S)  # no fenced blocks
    double = re.findall(r"``\s*(.+?)\s*``", text)
    single = re.findall(r"`([^`]+)`", re.sub(r"``.+?``", "", text))
    return [f for f in double + single if re.match(r"tags\.", f) and "=" in f]


def _tag_conditions(flt: str) -> list[tuple[str, str]]:
    return re.findall(r"tags\.`?([\w.]+)`?\s*=\s*'([^']*)'", flt)


def test_readme_mlflow_filters_find_the_runs_they_describe(repro):
    from mlflow.tracking import MlflowClient

    repo, _ = repro
    client = MlflowClient(f"sqlite:///{repo.resolve()}/mlflow.db")
    (exp,) = [e for e in client.search_experiments() if e.name != "Default"]
    every = client.search_runs([exp.experiment_id], max_results=5000)
    stage_run = next(r for r in every if r.data.tags.get("stage") == "report")
    fills = {"<pipeline_run>": stage_run.data.tags["pipeline_run"],
             "<commit>": stage_run.data.tags["mlflow.source.git.commit"]}
    filters = _readme_filters()
    assert "tags.stage = 'evaluate' and tags.task = 'tracking'" in filters, filters
    checked = 0
    for flt in filters:
        if "<dvc_exp>" in flt:  # a plain repro has no DVC experiment: tests/test_team_queue.py checks it
            continue
        if "'bench-eval'" in flt:  # `robot bench-eval` runs, not the pipeline's: tests/test_bench_cli.py
            continue
        for k, v in fills.items():
            flt = flt.replace(k, v)
        assert "<" not in flt, f"README filter with an unknown placeholder: {flt}"
        got = client.search_runs([exp.experiment_id], flt, max_results=5000)
        assert got, f"README filter finds no run: {flt}"
        conds = _tag_conditions(flt)
        assert conds, flt
        want = [r for r in every if all(r.data.tags.get(k) == v for k, v in conds)]
        assert {r.info.run_id for r in got} == {r.info.run_id for r in want}, flt
        checked += 1
    tracking = client.search_runs([exp.experiment_id], "tags.stage = 'evaluate' and tags.task = 'tracking'")
    from dvc.repo import Repo

    with Repo(str(repo)) as r:
        items = {s.name for s in r.index.stages if s.name.startswith("evaluate@") and s.name.endswith("tracking")}
    assert {t.data.tags["dvc_stage"] for t in tracking} == items  # one run per controller
    assert checked >= 6


def test_dvc_metrics_show_fits_a_terminal_and_holds_numbers_only(repro):
    repo, _ = repro
    res = _dvc(repo, "metrics", "show")
    assert res.returncode == 0, res.stderr
    widths = [len(line) for line in res.stdout.splitlines()]
    assert widths and max(widths) <= 300, res.stdout
    head = json.loads((repo / "reports/metrics/headline.json").read_text())

    def numbers(d):
        return all(numbers(v) if isinstance(v, dict) else isinstance(v, (int, float)) and not isinstance(v, bool)
                   for v in d.values())
    assert numbers(head) and 10 <= len(json.dumps(head).split(":")) - 1 <= 60
    assert "`tiny`" in (repo / "reports/RESULTS.md").read_text()  # RESULTS.md names the profile


def test_second_repro_reruns_nothing(repro):
    repo, _ = repro
    res = _dvc(repo, "status")
    assert res.returncode == 0
    assert "changed" not in res.stdout, res.stdout
    t0 = time.perf_counter()
    res = _dvc(repo, "repro")
    assert res.returncode == 0
    assert "Running stage" not in res.stdout, res.stdout
    print(f"no-op dvc repro: {time.perf_counter() - t0:.1f} s")


# The short hardware evaluation of README "Evaluate on the bench": every item, tiny episodes.
EMULATOR_EXP = ["-S", "evaluate.bench=emulator", "-S", "evaluate.tracking.levels=[easy]",
                "-S", "evaluate.tracking.steps=15", "-S", "evaluate.tracking.steady_window=5",
                "-S", "evaluate.settle_steps=2", "-S", "bench.return_speed_mm_s=75"]


@pytest.fixture(scope="module")
def emulator_exp(repro) -> tuple[Path, float, float, list[str]]:
    """After the twin repro (test_second_repro_reruns_nothing runs first in file order): servo
    calibration of the emulated robot, three short `robot record --bench sim` sessions into
    collect.bench_dir, then ONE DVC experiment that trains on them (collect.source=bench) and runs
    the evaluate items on the emulator (both Done-whens of issue 15 for the price of one rerun)."""
    repo, _ = repro
    env = pipeline_env(repo)

    def robot(*args: str) -> None:
        res = subprocess.run([sys.executable, "-m", "robot.cli", *args], cwd=repo, env=env, capture_output=True,
                             text=True, timeout=120)
        assert res.returncode == 0, f"robot {' '.join(args)}:\n{res.stdout[-2000:]}\n{res.stderr[-3000:]}"

    t0 = time.perf_counter()
    robot("calibrate-servos", "--bench", "sim")
    for seed in ("1", "2", "3"):  # the fewest that give train/val/test splits (features refuses fewer)
        robot("record", "--bench", "sim", "--duration", "3", "--policy", "walk", "--seed", seed,
              "--time-scale", "4", "--out", "data/bench_sessions", "--no-progress")
    ids = sorted(d.name for d in (repo / "data/bench_sessions").iterdir() if (d / "session.json").exists())
    print(f"robot calibrate-servos + 3 x robot record --bench sim: {time.perf_counter() - t0:.1f} s")
    started = time.time()
    t0 = time.perf_counter()
    res = _dvc(repo, "exp", "run", "-n", "emulator", "-S", "collect.source=bench", *EMULATOR_EXP)
    wall = time.perf_counter() - t0
    assert res.returncode == 0, f"dvc exp run failed:\n{res.stdout[-6000:]}\n{res.stderr[-6000:]}"
    return repo, wall, started, ids


def test_exp_run_on_the_emulator_writes_the_same_metrics_files(emulator_exp):
    from dvc.repo import Repo

    repo, wall, _, _ = emulator_exp
    print(f"dvc exp run -S collect.source=bench -S evaluate.bench=emulator: {wall:.1f} s")
    with Repo(str(repo)) as r:
        items = [s for s in r.index.stages if s.name.startswith("evaluate@")]
        missing = [(s.addressing, str(o)) for s in r.index.stages for o in s.outs if not Path(o.fs_path).exists()]
    assert items and not missing, f"declared outputs missing: {missing}"
    ran, skipped = {}, {}
    for s in items:
        m = json.loads((Path(s.outs[0].fs_path) / "metrics.json").read_text())
        assert m["bench"] == "emulator", s.name
        if m.get("skipped"):
            skipped[m["controller"]] = m["skipped"]
        else:
            assert m["link"]["requests"] > 0, s.name  # through pyserial to the emulator's firmware
            ran[f"{m['controller']}/{m['task']}"] = m
    assert set(skipped) == {"ORACLE"}, skipped
    assert all(w.startswith("needs the twin's plant (evaluate.bench=emulator)") for w in skipped.values())
    assert len(ran) == len(items) - len(skipped) * 3 and len(ran) >= 3
    rows = [r for m in ran.values() for r in m.get("rows", [])]
    assert rows and all(math.isfinite(r["vision_e_mean_mm"]) for r in rows), rows  # the camera's measure
    print("emulator tracking e_mean / vision_e_mean (mm):", [(r.get("e_mean_mm"), r["vision_e_mean_mm"]) for r in rows])
    tracking = json.loads((repo / "reports/metrics/tracking.json").read_text())
    assert tracking["meta"]["bench"] == "emulator"
    assert set(tracking["meta"]["skipped"]) == {f"ORACLE/{t}" for t in ("tracking", "gating", "obstacle")}
    for name in ("obstacle.json", "gating.json", "headline.json"):
        assert json.loads((repo / "reports/metrics" / name).read_text()), name
    results = (repo / "reports/RESULTS.md").read_text()
    assert "`evaluate.bench: emulator`" in results and "ORACLE/tracking: needs the twin's plant" in results


def test_exp_show_and_plots_diff_compare_the_emulator_with_the_twin(emulator_exp):
    """README's comparison commands, as written there."""
    repo = emulator_exp[0]
    show = _dvc(repo, "exp", "show", "--no-pager", "--md")
    assert show.returncode == 0 and "emulator" in show.stdout and "sim" in show.stdout, show.stdout + show.stderr
    diff = _dvc(repo, "plots", "diff", "HEAD", "emulator", "-o", "dvc_plots")
    assert diff.returncode == 0, diff.stdout + diff.stderr
    assert (repo / "dvc_plots/index.html").exists()


def test_bench_sessions_regenerate_every_table_and_figure(emulator_exp):
    """collect.source=bench: collect → curate → features → train → evaluate → report from the recorded
    sessions; every report table and figure rewritten by this run; twin-only stages skip and say so."""
    repo, _, started, ids = emulator_exp
    assert len(ids) == 3
    index = json.loads((repo / "data/raw/collect.json").read_text())
    assert index["source"] == "bench" and sorted(r["session"] for r in index["sessions"]) == ids
    split = json.loads((repo / "data/features/summary.json").read_text())["split_of_session"]
    assert sorted(split) == ids and set(split.values()) == {"train", "val", "test"}
    for mode in ("hybrid", "pure_nn"):
        assert json.loads((repo / f"models/{mode}/config.json").read_text())["features"]["data_hash"]
    made = [*(repo / "reports/tables").iterdir(), *(repo / "reports/plots/report").iterdir(),
            *(repo / "reports/figures" / n for n in ("fig4_tracking.png", "fig6_gating.png", "fig7_obstacle.png",
                                                     "training_curves.png", "curation_funnel.png")),
            repo / "reports/RESULTS.md", repo / "reports/metrics/headline.json"]
    stale = [str(p.relative_to(repo)) for p in made if p.stat().st_mtime < started]
    assert made and not stale, f"not regenerated from the bench sessions: {stale}"
    results = (repo / "reports/RESULTS.md").read_text()
    assert "`collect.source: bench`: 3 bench sessions" in results and all(i in results for i in ids)
    for name in ("twin_fidelity.json", "curation.json", "jacobian_audit.json"):
        why = json.loads((repo / "reports/metrics" / name).read_text()).get("skipped")
        assert isinstance(why, str) and "bench" in why, (name, why)
