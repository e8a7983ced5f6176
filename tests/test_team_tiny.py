"""Queued experiments on the real pipeline (tiny profile): two seeds of the `collect` stage on
two workers. The toy pipeline (tests/test_team_queue.py) checks the machinery in depth; this
checks that the real stages behave in DVC's temporary copies: their runs land in the parent
repo's MLflow store, their outputs in the experiment (not in the parent's workspace).

Only the first stage is queued: the whole tiny pipeline takes minutes and the lead's
tests/test_pipeline_e2e.py already runs it once.
"""

from __future__ import annotations

import json
import subprocess
import time

import pytest

from tests.conftest import make_tiny_repo, pipeline_env
from tests.test_team_support import DVC, ensure_store, run, sqlite_uri, wait_until

pytestmark = pytest.mark.slow

QUEUE_TIMEOUT = 540
SEEDS = ("1001", "1002")


def test_real_collect_queued_two_seeds_two_workers(tmp_path):
    repo = make_tiny_repo(tmp_path / "repo")
    env = pipeline_env(repo)
    ensure_store(repo, env)
    out = run([DVC, "exp", "run", "--queue", "collect", "-S", f"collect.seed={','.join(SEEDS)}"], repo, env,
              timeout=180)
    names = {line.split("'")[1] for line in out.stdout.splitlines() if line.startswith("Queued experiment")}
    assert len(names) == 2, out.stdout

    t0 = time.monotonic()
    with open(tmp_path / "queue-start.log", "wb") as log:  # not a pipe: the daemon workers inherit it
        start = subprocess.run([DVC, "queue", "start", "-j", "2"], cwd=repo, env=env, stdout=log,
                               stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, timeout=120)
    assert start.returncode == 0, (tmp_path / "queue-start.log").read_text()

    def done():
        s = run([DVC, "queue", "status"], repo, env, timeout=120).stdout
        return s if ("Queued" not in s and "Running" not in s) else ""

    try:
        status = wait_until(done, QUEUE_TIMEOUT, interval=2, what="queued collect experiments finished")
    except TimeoutError:
        subprocess.run([DVC, "queue", "kill", *names], cwd=repo, env=env, capture_output=True, timeout=60)
        subprocess.run([DVC, "queue", "stop", "--kill"], cwd=repo, env=env, capture_output=True, timeout=60)
        raise
    print(f"queue of 2 real collect experiments (tiny), -j 2: {time.monotonic() - t0:.1f} s")
    if status.count("Success") != 2:
        logs = "\n".join(
            subprocess.run([DVC, "queue", "logs", n], cwd=repo, env=env, capture_output=True, text=True,
                           timeout=60).stdout[-3000:]
            for n in names
        )
        pytest.fail(f"{status}\n{logs}")

    from mlflow.tracking import MlflowClient

    c = MlflowClient(sqlite_uri(repo))
    runs = [r for e in c.search_experiments() for r in c.search_runs([e.experiment_id])]
    collect = [r for r in runs if r.data.tags.get("stage") == "collect"]
    assert {r.data.tags["dvc_exp"] for r in collect} == names
    assert sorted(r.data.params["collect.seed"] for r in collect) == list(SEEDS)
    head = run(["git", "rev-parse", "HEAD"], repo, env).stdout.strip()
    assert all(r.info.status == "FINISHED" and r.data.tags["mlflow.source.git.commit"] == head for r in collect)
    assert all(r.data.metrics.get("frames", 0) > 0 for r in collect)
    # Outputs went into the experiments, not into the parent's workspace.
    assert not (repo / "data" / "raw").exists()
    stray = [p for p in (repo / ".dvc" / "tmp" / "exps").rglob("*") if p.name in ("mlflow.db", "mlruns")]
    assert not stray and not (repo / "mlruns").exists(), stray
    shown = json.loads(run([DVC, "exp", "show", "--json"], repo, env, timeout=120).stdout)
    raw_hashes = {
        exp["name"]: exp["revs"][0]["data"]["outs"]["data/raw"]["hash"]
        for baseline in shown
        for exp in (baseline.get("experiments") or [])
        if exp.get("name") in names
    }
    assert set(raw_hashes) == names and len(set(raw_hashes.values())) == 2, raw_hashes  # seeds differ
