"""DVC remotes (docs/team.md, "DVC remotes"): push the pipeline's outputs, pull them into a
fresh clone, which then reports ``dvc status`` clean and whose ``dvc repro`` reruns nothing.

Two remotes: a local folder (what a lab's NAS mount looks like to DVC) and an S3-compatible
server on 127.0.0.1 (moto's server mode, from the ``team`` extra) through ``dvc-s3``.
"""

from __future__ import annotations

import importlib.util
import time
from pathlib import Path

import pytest

from tests.conftest import pipeline_env
from tests.test_team_support import DVC, GIT, ensure_store, make_toy_repo, run

OUTS = ("data/gen.json", "models/model.json")


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, str]]:
    """The toy pipeline run and committed once; each test adds its own remote."""
    repo = make_toy_repo(tmp_path_factory.mktemp("remote") / "toy")
    env = pipeline_env(repo)
    ensure_store(repo, env)
    run([DVC, "repro"], repo, env, timeout=300)
    run([*GIT, "add", "dvc.lock", "data/.gitignore", "models/.gitignore", "metrics"], repo, env)
    run([*GIT, "commit", "-qm", "pipeline outputs"], repo, env)
    return repo, env


def _push_clone_pull(repo: Path, env: dict[str, str], clone: Path, remote: str) -> float:
    t0 = time.monotonic()
    out = run([DVC, "push", "-r", remote], repo, env, timeout=180)
    push_s = time.monotonic() - t0
    assert "pushed" in out.stdout.lower() or "up to date" in out.stdout.lower(), out.stdout
    cloud = run([DVC, "status", "-c", "-r", remote], repo, env, timeout=120)
    assert "in sync" in cloud.stdout.lower(), cloud.stdout

    run(["git", "clone", "-q", str(repo), str(clone)], clone.parent, env, timeout=120)
    cenv = pipeline_env(clone)
    cenv.update({k: v for k, v in env.items() if k.startswith("AWS_")})
    assert not any((clone / o).exists() for o in OUTS)
    run([DVC, "pull", "-r", remote], clone, cenv, timeout=180)
    for o in OUTS:
        assert (clone / o).read_bytes() == (repo / o).read_bytes()
    st = run([DVC, "status"], clone, cenv, timeout=120)
    assert "Data and pipelines are up to date" in st.stdout, st.stdout
    rep = run([DVC, "repro"], clone, cenv, timeout=120)
    assert "Running stage" not in rep.stdout, rep.stdout
    assert not (clone / "mlflow.db").exists(), "nothing reran, so nothing was logged"
    return push_s


@pytest.mark.slow
def test_local_remote_push_pull_into_fresh_clone(tmp_path, built):
    repo, env = built[0], dict(built[1])
    store = tmp_path / "dvc-remote"
    run([DVC, "remote", "add", "-d", "lab", str(store)], repo, env)
    run([*GIT, "add", ".dvc/config"], repo, env)
    run([*GIT, "commit", "-qm", "remote"], repo, env)
    push_s = _push_clone_pull(repo, env, tmp_path / "clone", "lab")
    print(f"dvc push to a local remote: {push_s:.2f} s")
    assert any(store.rglob("*")), "the remote holds the pushed objects"


def _s3_missing() -> str | None:
    for mod, pkg in (("moto", "moto[server]"), ("dvc_s3", "dvc-s3"), ("boto3", "boto3")):
        if importlib.util.find_spec(mod) is None:
            return f"{pkg} not installed (pip install -e '.[team]'; scripts/test.sh does)"
    return None


@pytest.mark.slow
@pytest.mark.skipif(_s3_missing() is not None, reason=_s3_missing() or "")
def test_s3_remote_on_localhost_push_pull_into_fresh_clone(tmp_path, built):
    import boto3
    from moto.server import ThreadedMotoServer

    from robot.team import free_port

    port = free_port()
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    server.start()
    try:
        endpoint = f"http://127.0.0.1:{port}"
        creds = {"AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing",
                 "AWS_DEFAULT_REGION": "us-east-1"}
        s3 = boto3.client("s3", endpoint_url=endpoint, aws_access_key_id="testing",
                          aws_secret_access_key="testing", region_name="us-east-1")
        s3.create_bucket(Bucket="lab-dvc")
        repo, env = built[0], dict(built[1])
        env.update(creds)  # credentials come from the environment, never from git
        run([DVC, "remote", "add", "-d", "s3lab", "s3://lab-dvc/robot"], repo, env)
        run([DVC, "remote", "modify", "s3lab", "endpointurl", endpoint], repo, env)
        run([*GIT, "add", ".dvc/config"], repo, env)
        run([*GIT, "commit", "-qm", "s3 remote"], repo, env)
        push_s = _push_clone_pull(repo, env, tmp_path / "clone", "s3lab")
        print(f"dvc push to S3 (moto on localhost): {push_s:.2f} s")
        keys = [o["Key"] for o in s3.list_objects_v2(Bucket="lab-dvc").get("Contents", [])]
        assert keys and all(k.startswith("robot/") for k in keys), keys
    finally:
        server.stop()
