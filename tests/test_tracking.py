"""The MLflow helper: absolute store under the repo root (DVC_ROOT), tags, failed runs."""

from __future__ import annotations

from pathlib import Path

import pytest

from robot import tracking


@pytest.fixture
def repo(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    (tmp_path / "params.yaml").write_text("robot: {n_segments: 2}\ntracking: {experiment: unit}\n")
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "in.txt").write_text("hello")
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.setenv("DVC_ROOT", str(tmp_path))
    monkeypatch.setenv("DVC_STAGE", "unit_stage")
    monkeypatch.setenv("ROBOT_PIPELINE_RUN", "prun-1")
    return tmp_path


def test_uri_is_absolute_sqlite_under_dvc_root(repo: Path, monkeypatch: pytest.MonkeyPatch):
    sub = repo / "work"
    sub.mkdir()
    monkeypatch.chdir(sub)  # e.g. a queued experiment's temp copy: the store stays at DVC_ROOT
    assert tracking.tracking_uri() == f"sqlite:///{repo.resolve()}/mlflow.db"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://127.0.0.1:5999")
    assert tracking.tracking_uri() == "http://127.0.0.1:5999"


def test_stage_run_tags_and_record(repo: Path):
    from mlflow.tracking import MlflowClient

    with tracking.stage_run("unit", sections=["robot"], inputs=["data/in.txt"]) as run:
        import mlflow

        mlflow.log_metric("x", 1.5)
        rec = tracking.run_record(run)
    client = MlflowClient(tracking.tracking_uri())
    got = client.get_run(rec["mlflow_run_id"])
    assert got.info.status == "FINISHED"
    tags = got.data.tags
    assert tags["stage"] == "unit_stage"
    assert tags["pipeline_run"] == "prun-1"
    assert tags["input.data/in.txt"] == tracking.hash_path(repo / "data" / "in.txt")
    assert tags["params_hash"] == tracking.params_hash({"robot": {"n_segments": 2}})
    assert got.data.params["robot.n_segments"] == "2"
    assert got.data.metrics["x"] == 1.5
    assert (repo / "mlflow.db").exists()


def test_failed_stage_marks_run_failed_with_reason(repo: Path):
    from mlflow.tracking import MlflowClient

    with pytest.raises(RuntimeError):
        with tracking.stage_run("unit") as run:
            run_id = run.info.run_id
            raise RuntimeError("camera lost")
    got = MlflowClient(tracking.tracking_uri()).get_run(run_id)
    assert got.info.status == "FAILED"
    assert "camera lost" in got.data.tags["failure_reason"]


def test_hash_path_changes_with_content(tmp_path: Path):
    d = tmp_path / "d"
    d.mkdir()
    (d / "a").write_text("1")
    h1 = tracking.hash_path(d)
    (d / "a").write_text("2")
    assert tracking.hash_path(d) != h1
    assert tracking.hash_path(tmp_path / "none") == "missing"
