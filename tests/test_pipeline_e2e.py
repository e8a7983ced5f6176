"""End to end: `dvc repro` of the whole pipeline with the tiny profile in a throwaway copy.

Checks every stage's declared outputs exist, every stage logged an MLflow run tagged with its
stage name and one shared pipeline-run id, and a second `dvc repro` reruns nothing.
"""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import pytest

from tests.conftest import VENV_BIN, make_tiny_repo, pipeline_env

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
    by_stage = {run.data.tags.get("dvc_stage") or run.data.tags.get("stage") for run in runs}  # evaluate items:
    # tag stage = "evaluate" (README's filters), dvc_stage = "evaluate@PHY-tracking"
    assert names <= by_stage, f"stages without an MLflow run: {sorted(names - by_stage)}"
    stage_runs = [run for run in runs if (run.data.tags.get("dvc_stage") or run.data.tags.get("stage")) in names]
    assert len({run.data.tags["pipeline_run"] for run in stage_runs}) == 1
    assert all(run.info.status == "FINISHED" for run in stage_runs)
    assert all(run.data.tags.get("git_commit", "unknown") != "unknown" for run in stage_runs)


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
