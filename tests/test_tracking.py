"""The MLflow helper: absolute store under the repo root (DVC_ROOT), tags, failed runs."""

from __future__ import annotations

from pathlib import Path

import pytest

from robot import tracking
from tests.fixtures.params import fixture_params, fixture_root

P = fixture_root({**fixture_params(), "tracking": {"experiment": "unit"}})  # the typed params stage_run takes
ROBOT = {"robot": P.raw["robot"]}  # what a run of sections=["robot"] hashes and logs


@pytest.fixture
def repo(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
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

    with tracking.stage_run("unit", sections=["robot"], inputs=["data/in.txt"], p=P) as run:
        import mlflow

        mlflow.log_metric("x", 1.5)
        rec = tracking.run_record(run)
    client = MlflowClient(tracking.tracking_uri())
    got = client.get_run(rec["mlflow_run_id"])
    assert got.info.status == "FINISHED"
    tags = got.data.tags
    assert tags["stage"] == "unit_stage" and tags["dvc_stage"] == "unit_stage"
    assert "git_commit" not in tags and "mlflow.source.git.commit" in tags  # MLflow's own source tag
    parent = client.get_run(tags["mlflow.parentRunId"])  # under DVC: nested in the repro's parent
    assert parent.data.tags["pipeline_parent"] == "true" and parent.data.tags["pipeline_run"] == "prun-1"
    assert parent.info.status == "FINISHED"
    assert tags["pipeline_run"] == "prun-1"
    assert tags["input.data/in.txt"] == tracking.hash_path(repo / "data" / "in.txt")
    assert tags["params_hash"] == tracking.params_hash(ROBOT)
    assert got.data.params["robot.n_segments"] == str(P.robot.n_segments)
    assert got.data.params == tracking.flatten(ROBOT)
    assert (tags["profile"], tags["data_source"], tags["evaluate_bench"]) == (P.profile, P.collect.source, P.evaluate.bench)
    assert got.data.metrics["x"] == 1.5
    assert (repo / "mlflow.db").exists()


def test_failed_stage_marks_run_failed_with_reason(repo: Path):
    from mlflow.tracking import MlflowClient

    with pytest.raises(RuntimeError):
        with tracking.stage_run("unit", p=P) as run:
            run_id = run.info.run_id
            raise RuntimeError("camera lost")
    client = MlflowClient(tracking.tracking_uri())
    got = client.get_run(run_id)
    assert got.info.status == "FAILED"
    assert "camera lost" in got.data.tags["failure_reason"]
    assert client.get_run(got.data.tags["mlflow.parentRunId"]).info.status == "FAILED"


def test_stages_of_one_pipeline_run_share_one_parent_opened_at_start(repo: Path):
    import time

    from mlflow.tracking import MlflowClient

    ids, work = [], []
    for name in ("a", "b@item"):
        with tracking.stage_run(name, sections=["robot"], p=P) as run:
            begin = int(time.time() * 1000)  # MLflow's clock: epoch ms
            ids.append(run.info.run_id)
            work.append((begin, int(time.time() * 1000)))
    client = MlflowClient(tracking.tracking_uri())
    runs = [client.get_run(i) for i in ids]
    assert len({r.data.tags["mlflow.parentRunId"] for r in runs}) == 1
    # the run is open while the work runs: its span covers the work (an ordering of timestamps, not a
    # duration bound: the old `end - start >= 300 ms` after a 0.3 s sleep was a timed assert, issue 32)
    assert all(r.info.start_time <= b and e <= r.info.end_time for r, (b, e) in zip(runs, work, strict=True))
    parent = client.get_run(runs[0].data.tags["mlflow.parentRunId"])
    assert parent.info.start_time <= runs[0].info.start_time  # opened at the start, before the first stage
    parents = client.search_runs([runs[0].info.experiment_id], "tags.pipeline_parent = 'true'")
    assert len(parents) == 1


def test_sections_for_a_dvc_stage_come_from_dvc_yaml(repo: Path, monkeypatch: pytest.MonkeyPatch):
    from mlflow.tracking import MlflowClient

    (repo / "dvc.yaml").write_text("stages:\n  unit:\n    cmd: python x.py\n    params: [robot.n_segments]\n")
    monkeypatch.setenv("DVC_STAGE", "unit@one")
    with tracking.stage_run("unit", p=P) as run:
        pass
    got = MlflowClient(tracking.tracking_uri()).get_run(run.info.run_id)
    assert got.data.params == {"robot.n_segments": str(P.robot.n_segments)}
    assert got.data.tags["stage"] == "unit" and got.data.tags["dvc_stage"] == "unit@one"
    with tracking.stage_run("unit", sections=["tracking"], p=P) as run:  # a dvc.yaml stage: dvc.yaml's list wins
        pass
    assert MlflowClient(tracking.tracking_uri()).get_run(run.info.run_id).data.params == {
        "robot.n_segments": str(P.robot.n_segments)}


def test_git_dirty_ignores_pipeline_outputs(tmp_path: Path):
    import subprocess

    git = ["git", "-c", "user.email=t@example.com", "-c", "user.name=t"]
    (tmp_path / "params.yaml").write_text("a: 1\n")
    (tmp_path / "reports").mkdir()
    (tmp_path / "reports" / "r.json").write_text("{}")
    (tmp_path / "dvc.yaml").write_text("stages:\n  s:\n    cmd: python s.py\n    metrics:\n"
                                       "      - reports/r.json: {cache: false}\n")
    subprocess.run([*git, "init", "-q"], cwd=tmp_path, check=True)
    subprocess.run([*git, "add", "-A"], cwd=tmp_path, check=True)
    subprocess.run([*git, "commit", "-qm", "x"], cwd=tmp_path, check=True)
    (tmp_path / "reports" / "r.json").write_text('{"new": 1}')  # a stage rewrote its result
    assert tracking.code_or_params_dirty(tmp_path) is False
    (tmp_path / "params.yaml").write_text("a: 2\n")
    assert tracking.code_or_params_dirty(tmp_path) is True


def test_hash_path_changes_with_content(tmp_path: Path):
    d = tmp_path / "d"
    d.mkdir()
    (d / "a").write_text("1")
    h1 = tracking.hash_path(d)
    (d / "a").write_text("2")
    assert tracking.hash_path(d) != h1
    assert tracking.hash_path(tmp_path / "none") == "missing"


def test_foreign_results_name_outputs_whose_run_is_not_in_this_store(repo: Path):
    import json
    import subprocess

    with tracking.stage_run("unit", sections=["robot"], p=P) as run:
        mine = tracking.run_record(run)
    (repo / "reports").mkdir()
    (repo / "reports" / "mine.json").write_text(json.dumps({"x": 1, **mine}))
    (repo / "reports" / "theirs.json").write_text(json.dumps({"mlflow": {"mlflow_run_id": "0" * 32}}))
    git = ["git", "-c", "user.email=t@example.com", "-c", "user.name=t"]
    subprocess.run([*git, "init", "-q"], cwd=repo, check=True)
    subprocess.run([*git, "add", "reports"], cwd=repo, check=True)
    subprocess.run([*git, "commit", "-qm", "x"], cwd=repo, check=True)
    sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=repo, capture_output=True, text=True).stdout
    got = tracking.foreign_results(["reports"], repo)
    assert list(got) == ["reports/theirs.json"]  # nested run ids count; resolvable ones do not
    assert sha.strip() in got["reports/theirs.json"]


def test_stage_run_without_a_tracking_section_is_an_error(repo: Path):
    """No silent fallback experiment name (issue 28): params without ``tracking`` do not validate (the
    missing section named), ``stage_run`` takes no params but validated ones (it never reads the
    file itself), and no run is opened."""
    from mlflow.tracking import MlflowClient

    from robot.config import ParamsError

    tree = fixture_params()
    del tree["tracking"]
    with pytest.raises(ParamsError, match=r"^tracking: missing section"):
        fixture_root(tree)
    with pytest.raises(TypeError, match="'p'"):
        with tracking.stage_run("unit", sections=["robot"]):  # type: ignore[call-arg]
            pass
    client = MlflowClient(tracking.ensure_store())
    assert [e.name for e in client.search_experiments()] == ["Default"]  # none opened, no fallback name
