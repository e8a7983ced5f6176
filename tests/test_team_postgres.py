"""A lab's shared store (docs/team.md, "MLflow server"): ``mlflow server`` on PostgreSQL with
proxied artifacts, started here on 127.0.0.1; the pipeline logs there when
``MLFLOW_TRACKING_URI`` points at it, and the runs are read back through ``MlflowClient``.

PostgreSQL comes from scripts/postgres.sh (Debian's package, installed with apt-get when
missing); psycopg2 from the ``team`` extra. Both are torn down at the end.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import shutil
import subprocess
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from robot.team import PostgresUnavailable, local_mlflow_server, local_postgres, with_driver
from tests.conftest import pipeline_env
from tests.test_team_support import DVC, load_json, make_toy_repo, run

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        importlib.util.find_spec("psycopg2") is None,
        reason="psycopg2 not installed (pip install -e '.[team]'; scripts/test.sh does)",
    ),
]

SERVER_TIMEOUT = 180  # first start runs MLflow's migrations on the empty database (≈ 15 s here)


@pytest.fixture(scope="module")
def server() -> Iterator[tuple[str, str, Path]]:
    # Not pytest's tmp_path: the database runs as the `postgres` user, which cannot enter it.
    folder = Path(tempfile.mkdtemp(prefix="robot-pg-test-", dir="/tmp"))
    folder.chmod(0o755)
    t0 = time.monotonic()
    with contextlib.ExitStack() as stack:
        stack.callback(shutil.rmtree, folder, True)
        try:
            pg = stack.enter_context(local_postgres(folder / "pg"))
        except PostgresUnavailable as e:
            pytest.skip(f"PostgreSQL cannot be had on this machine: {e}")
        artifacts = folder / "artifacts"
        artifacts.mkdir()
        url = stack.enter_context(
            local_mlflow_server(with_driver(pg), artifacts, folder / "mlflow-server.log", timeout=SERVER_TIMEOUT)
        )
        print(f"postgres + mlflow server up in {time.monotonic() - t0:.1f} s")
        yield url, pg, artifacts


def test_server_binds_loopback_only(server):
    url, _, _ = server
    assert url.startswith("http://127.0.0.1:")


def test_pipeline_logs_to_server_on_postgres(server, tmp_path):
    from mlflow.tracking import MlflowClient

    url, pg, artifacts = server
    repo = make_toy_repo(tmp_path / "toy")
    env = pipeline_env(repo)
    env["MLFLOW_TRACKING_URI"] = url
    t0 = time.monotonic()
    run([DVC, "repro"], repo, env, timeout=400)
    print(f"toy dvc repro against the server: {time.monotonic() - t0:.1f} s")
    assert not (repo / "mlflow.db").exists(), "logged to the local SQLite store instead of the server"
    assert not (repo / "mlruns").exists() and not (repo / "mlartifacts").exists()

    rec = load_json(repo / "metrics" / "train.json")
    c = MlflowClient(url)
    tr = c.get_run(rec["mlflow_run_id"])
    assert tr.info.status == "FINISHED"
    assert tr.data.tags["stage"] == "train"
    assert tr.data.metrics["loss"] == pytest.approx(rec["loss"])
    head = run(["git", "rev-parse", "HEAD"], repo, env).stdout.strip()
    assert tr.data.tags["mlflow.source.git.commit"] == head
    exp = c.get_experiment_by_name("toy")
    runs = c.search_runs([exp.experiment_id], f"tags.pipeline_run = '{rec['pipeline_run']}'")
    assert {r.data.tags["stage"] for r in runs} == {"gen", "train", "pipeline"}  # + the repro's parent

    # Artifacts go through the server (mlflow-artifacts:/) into --artifacts-destination.
    assert tr.info.artifact_uri.startswith("mlflow-artifacts:"), tr.info.artifact_uri
    local = c.download_artifacts(tr.info.run_id, "train.json", str(tmp_path))
    assert json.loads(Path(local).read_text())["mlflow_run_id"] == rec["mlflow_run_id"]
    assert list(artifacts.rglob("train.json"))

    # The runs are rows in PostgreSQL.
    import psycopg2

    with psycopg2.connect(pg, connect_timeout=10) as con, con.cursor() as cur:
        cur.execute("SELECT run_uuid FROM runs WHERE experiment_id = %s", (int(exp.experiment_id),))
        ids = {row[0] for row in cur.fetchall()}
    assert {r.info.run_id for r in runs} <= ids


def test_postgres_script_is_idempotent(server):
    _, pg, _ = server
    port = pg.rsplit(":", 1)[1].split("/")[0]
    folder = None
    for p in Path("/tmp").glob("robot-pg-test-*/pg/port"):
        if p.read_text().strip() == port:
            folder = p.parent
    assert folder is not None
    again = subprocess.run(
        ["bash", "scripts/postgres.sh", "start", str(folder)], capture_output=True, text=True, timeout=120,
        cwd=Path(__file__).resolve().parents[1],
    )
    assert again.returncode == 0, again.stderr
    assert again.stdout.strip() == pg


def test_real_collect_stage_logs_to_server(server, tmp_path):
    """The real pipeline's first stage (tiny profile) against the server: one stage, not the
    whole pipeline, which tests/test_pipeline_e2e.py already runs once."""
    from mlflow.tracking import MlflowClient

    from tests.conftest import make_tiny_repo

    url, _, _ = server
    repo = make_tiny_repo(tmp_path / "repo")
    env = pipeline_env(repo)
    env["MLFLOW_TRACKING_URI"] = url
    t0 = time.monotonic()
    run([DVC, "repro", "collect"], repo, env, timeout=400)
    print(f"real collect (tiny) against the server: {time.monotonic() - t0:.1f} s")
    assert not (repo / "mlflow.db").exists(), "logged to the local SQLite store instead of the server"
    rec = load_json(repo / "data" / "raw" / "collect.json")
    r = MlflowClient(url).get_run(rec["mlflow_run_id"])
    assert r.info.status == "FINISHED"
    assert r.data.tags["stage"] == "collect"
    assert r.data.tags["mlflow.source.git.commit"] == run(["git", "rev-parse", "HEAD"], repo, env).stdout.strip()
    assert r.data.metrics["frames"] == rec["frames"] > 0
    assert "collect.seed" in r.data.params
