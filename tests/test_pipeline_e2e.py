"""End to end: `dvc repro` of the whole pipeline with the tiny profile in a throwaway copy.

Checks every stage's declared outputs exist, every stage logged an MLflow run tagged with its
stage name, nested in one parent run per `dvc repro`, on a clean commit (`git_dirty` false), the
README's MLflow filters find the runs they describe, `dvc metrics show` fits a terminal, and a
second `dvc repro` reruns nothing. The bench half (recorded sessions, the emulator) is
tests/test_pipeline_bench_e2e.py: a file of its own, so the two long runs take one xdist worker each.
"""

from __future__ import annotations

import json
import re
import subprocess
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
    # ≈ 5 min on the 2-core machine of 2026-12-15; > 15 min on the slower AMD EPYC one of 2026-12-19
    # beside the other xdist worker: a generous limit (a hang still ends), never a speed check
    res = _dvc(repo, "repro", timeout=3600)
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
    # the tiny profile registers under its own names (robot.tracking.model_name); phy has no weights
    assert {v.name for v in versions} == {"spatiocoupled-hybrid-tiny", "spatiocoupled-pure_nn-tiny"}
    assert not [m for m in client.search_registered_models() if m.aliases], "a champion is the default profile's only"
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
        items = {s.name for s in r.index.stages if s.name.startswith("evaluate@")}  # one item per controller
    assert sorted(t.data.tags["dvc_stage"] for t in tracking) == sorted(items)  # one tracking run per item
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
