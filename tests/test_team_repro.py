"""Reproducibility and traceability on the toy pipeline (docs/team.md, "Reproducibility").

- a forced rerun with the same params and seed gives bitwise-identical data and the same metrics;
- ``dvc repro`` with nothing changed reruns nothing, logs no MLflow run, and takes seconds;
- every MLflow run leads back to its git commit and its dvc.lock entry, and the stage output
  holds the run id.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from robot.tracking import params_hash
from tests.conftest import pipeline_env
from tests.test_team_support import (
    DVC,
    GIT,
    dvc_lock_md5,
    ensure_store,
    load_json,
    make_toy_repo,
    run,
    sqlite_uri,
)

NOOP_SECONDS = 15.0  # measured ≈ 1–2 s on a quiet 2-core machine; generous for a shared CI box


def _client(repo: Path):
    from mlflow.tracking import MlflowClient

    return MlflowClient(sqlite_uri(repo))


def _runs(repo: Path):
    c = _client(repo)
    exp = c.get_experiment_by_name("toy")
    return [] if exp is None else c.search_runs([exp.experiment_id], max_results=1000)


@pytest.mark.slow
def test_rerun_identical_noop_repro_fast_and_runs_traceable(tmp_path):
    repo = make_toy_repo(tmp_path / "toy")
    env = pipeline_env(repo)
    ensure_store(repo, env)
    run([DVC, "repro"], repo, env, timeout=300)
    run([*GIT, "add", "dvc.lock", "data/.gitignore", "models/.gitignore", "metrics"], repo, env)
    run([*GIT, "commit", "-qm", "lock"], repo, env)
    head = run(["git", "rev-parse", "HEAD"], repo, env).stdout.strip()
    first_data = (repo / "data" / "gen.json").read_bytes()
    first_model = (repo / "models" / "model.json").read_bytes()
    first = load_json(repo / "metrics" / "train.json")
    first_lock = _out_md5s(repo)
    runs_before = _runs(repo)
    assert sorted(r.data.tags["stage"] for r in runs_before) == ["gen", "pipeline", "train"]
    assert all(r.data.tags["git_dirty"] == "false" for r in runs_before), "clean checkout, first run"
    parent = next(r for r in runs_before if r.data.tags["stage"] == "pipeline")
    assert all(r.data.tags.get("mlflow.parentRunId") == parent.info.run_id for r in runs_before if r is not parent)
    assert parent.info.status == "FINISHED" and parent.info.end_time >= max(r.info.end_time for r in runs_before)

    # Nothing changed: nothing reruns, no MLflow run is logged, and it is quick.
    t0 = time.monotonic()
    out = run([DVC, "repro"], repo, env, timeout=120)
    noop_s = time.monotonic() - t0
    print(f"no-op dvc repro: {noop_s:.2f} s")
    assert "Running stage" not in out.stdout, out.stdout
    assert "up to date" in out.stdout.lower(), out.stdout
    assert noop_s < NOOP_SECONDS, f"no-op dvc repro took {noop_s:.1f} s"
    assert len(_runs(repo)) == len(runs_before)
    st = run([DVC, "status"], repo, env, timeout=120)
    assert "up to date" in st.stdout.lower(), st.stdout

    # Forced rerun, same params and seed: identical outputs and metrics, new run ids.
    run([DVC, "repro", "--force"], repo, env, timeout=300)
    assert (repo / "data" / "gen.json").read_bytes() == first_data
    assert (repo / "models" / "model.json").read_bytes() == first_model
    second = load_json(repo / "metrics" / "train.json")
    assert second["loss"] == first["loss"]
    assert second["mlflow_run_id"] != first["mlflow_run_id"]
    assert _out_md5s(repo) == first_lock  # dvc.lock: same data and model hashes

    # Traceability: output → run id → tags → git commit and dvc.lock entry.
    c = _client(repo)
    tr = c.get_run(second["mlflow_run_id"])
    assert tr.data.tags["stage"] == "train"
    assert tr.data.tags["mlflow.source.git.commit"] == head
    # DVC deleted the stage's git-tracked metrics file before rerunning it: an output, not code
    # or params, so the checkout still counts as clean.
    assert tr.data.tags["git_dirty"] == "false"
    assert tr.data.tags["input.data/gen.json"] == dvc_lock_md5(repo, "train", "data/gen.json")
    params = load_json_yaml(repo / "params.yaml")
    # the sections dvc.yaml lists for the stage (toy.mode, toy.seed), nothing else
    assert tr.data.tags["params_hash"] == params_hash({"toy.mode": params["toy"]["mode"],
                                                       "toy.seed": params["toy"]["seed"]})
    assert "toy.n" not in tr.data.params
    assert tr.data.params["toy.seed"] == str(params["toy"]["seed"])
    assert tr.data.metrics["loss"] == pytest.approx(second["loss"])
    assert tr.data.tags["pipeline_run"] == second["pipeline_run"]
    gen_runs = c.search_runs(
        [tr.info.experiment_id], f"tags.pipeline_run = '{second['pipeline_run']}' and tags.stage = 'gen'"
    )
    assert len(gen_runs) == 1, "the stages of one dvc repro share a pipeline_run tag"
    assert "train.json" in [a.path for a in c.list_artifacts(tr.info.run_id)]
    # Artifacts beside the SQLite store (repo/mlartifacts), never in a cwd-relative ./mlruns.
    assert tr.info.artifact_uri.startswith((repo.resolve() / "mlartifacts").as_uri()), tr.info.artifact_uri
    assert not (repo / "mlruns").exists()


def _out_md5s(repo: Path) -> dict[str, str]:
    import yaml

    lock = yaml.safe_load((repo / "dvc.lock").read_text())
    return {
        o["path"]: o["md5"]
        for st in lock["stages"].values()
        for o in st.get("outs", [])
        if not o["path"].startswith("metrics/")
    }


def load_json_yaml(path: Path) -> dict:
    import yaml

    return yaml.safe_load(path.read_text())
