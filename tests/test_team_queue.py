"""Queued experiments and the shared SQLite store (docs/team.md, "Queued experiments").

- ``dvc exp run --queue`` over gate modes × seeds, ``dvc queue start -j 2``: every run lands
  in the parent repo's store and artifact folder, none inside DVC's temporary executor copies;
- a fresh SQLite store survives first use by several processes at once (robot.tracking's lock),
  and an existing one survives concurrent writers (the queue's two workers).
"""

from __future__ import annotations

import sqlite3
import subprocess
import time
from pathlib import Path

import pytest

from tests.conftest import pipeline_env
from tests.test_team_support import DVC, PY, TOY_P, ensure_store, make_toy_repo, run, sqlite_uri, wait_until

QUEUE_TIMEOUT = 540  # 4 toy experiments take ≈ 75 s with 2 workers on a loaded 2-core machine


def _integrity(db: Path) -> str:
    with sqlite3.connect(db) as con:
        return con.execute("PRAGMA integrity_check").fetchone()[0]


WORKER = """
import os, sys, time
from pathlib import Path
import mlflow  # the slow import before the barrier, so the store's first use overlaps
from robot.tracking import run_record, stage_run
""" + TOY_P + """
go = Path(sys.argv[1])
Path(f"{go}.ready{sys.argv[2]}").touch()
while not go.exists():
    time.sleep(0.01)
with stage_run("concurrent", sections=["toy"], p=p) as run:
    mlflow.log_metric("worker", int(sys.argv[2]))
print(run_record(run)["mlflow_run_id"])
"""


@pytest.mark.slow
def test_fresh_sqlite_store_survives_concurrent_first_use(tmp_path):
    root = tmp_path / "repo"
    root.mkdir()
    (root / "params.yaml").write_text("tracking: {experiment: conc}\ntoy: {seed: 0}\n")
    env = pipeline_env(root)
    env["DVC_ROOT"] = str(root)
    go = tmp_path / "go"
    procs = [
        subprocess.Popen(
            [PY, "-c", WORKER, str(go), str(i)], cwd=root, env=env,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        for i in range(4)
    ]
    try:
        wait_until(lambda: len(list(tmp_path.glob("go.ready*"))) == 4, 180, 0.1, "workers imported mlflow")
        go.touch()  # all four open the fresh store at once
        outs = [p.communicate(timeout=180) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    for p, (_out, err) in zip(procs, outs):
        assert p.returncode == 0, err[-3000:]
    from mlflow.tracking import MlflowClient

    c = MlflowClient(sqlite_uri(root))
    exp = c.get_experiment_by_name("conc")
    runs = c.search_runs([exp.experiment_id])
    assert sorted(r.data.metrics["worker"] for r in runs) == [0, 1, 2, 3]
    assert _integrity(root / "mlflow.db") == "ok"


def test_queued_copy_logs_to_parent_store_and_artifacts(tmp_path):
    """What a queued run sees: cwd = a temp copy with its own params.yaml, DVC_ROOT = the parent.

    Regression: mlflow.set_tracking_uri sets MLFLOW_TRACKING_URI, and robot.tracking used to
    take that for a team server and leave the experiment's artifact location to MLflow's
    default, ./mlruns in the cwd: inside the temp copy that DVC deletes afterwards.
    """
    parent = tmp_path / "parent"
    copy = parent / ".dvc" / "tmp" / "exps" / "tmpabc"
    copy.mkdir(parents=True)
    for d in (parent, copy):
        (d / "params.yaml").write_text("tracking: {experiment: q}\ntoy: {seed: 0}\n")
    (copy / "out.txt").write_text("artifact")
    env = pipeline_env(parent)
    env["DVC_ROOT"] = str(parent)
    code = (
        "import mlflow\n"
        "from robot.tracking import stage_run\n"
        + TOY_P +
        "with stage_run('s', sections=['toy'], p=p) as r:\n"
        "    mlflow.log_artifact('out.txt')\n"
        "print(r.info.artifact_uri)\n"
    )
    out = run([PY, "-c", code], copy, env, timeout=180)
    assert out.stdout.strip().splitlines()[-1].startswith((parent / "mlartifacts" / "q").as_uri())
    assert list((parent / "mlartifacts" / "q").rglob("out.txt"))
    assert (parent / "mlflow.db").exists()
    left = sorted(p.name for p in copy.iterdir())
    assert left == ["out.txt", "params.yaml"], f"written inside the temp copy: {left}"


def _queue_status(repo: Path, env: dict[str, str]) -> str:
    return run([DVC, "queue", "status"], repo, env, timeout=120).stdout


@pytest.mark.slow
def test_queue_modes_by_seeds_two_workers_land_in_parent_store(tmp_path):
    repo = make_toy_repo(tmp_path / "toy")
    env = pipeline_env(repo)
    ensure_store(repo, env)  # created once, serially, before the workers share it
    out = run(
        [DVC, "exp", "run", "--queue", "-S", "toy.mode=learned,beta0", "-S", "toy.seed=1,2"],
        repo, env, timeout=180,
    )
    names = set()
    for line in out.stdout.splitlines():
        if line.startswith("Queued experiment"):
            names.add(line.split("'")[1])
    assert len(names) == 4, out.stdout

    t0 = time.monotonic()
    # The workers are daemons that inherit stdout: give them a file, not a pipe we would wait on.
    with open(tmp_path / "queue-start.log", "wb") as log:
        start = subprocess.run(
            [DVC, "queue", "start", "-j", "2"], cwd=repo, env=env, stdout=log, stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL, timeout=120,
        )
    assert start.returncode == 0, (tmp_path / "queue-start.log").read_text()
    try:
        status = wait_until(
            lambda: (s := _queue_status(repo, env)) and ("Queued" not in s and "Running" not in s) and s,
            QUEUE_TIMEOUT, interval=2, what="queued experiments finished",
        )
    except TimeoutError:
        subprocess.run([DVC, "queue", "kill", *names], cwd=repo, env=env, capture_output=True, timeout=60)
        subprocess.run([DVC, "queue", "stop", "--kill"], cwd=repo, env=env, capture_output=True, timeout=60)
        raise
    queue_s = time.monotonic() - t0
    print(f"queue of 4 toy experiments, -j 2: {queue_s:.1f} s")
    assert status.count("Success") == 4, status + "\n" + _logs(repo, env, names)

    from mlflow.tracking import MlflowClient

    c = MlflowClient(sqlite_uri(repo))
    exp = c.get_experiment_by_name("toy")
    runs = c.search_runs([exp.experiment_id], max_results=1000)
    train = [r for r in runs if r.data.tags["stage"] == "train"]
    gen = [r for r in runs if r.data.tags["stage"] == "gen"]
    assert {r.data.tags["dvc_exp"] for r in train} == names
    for name in names:  # the README / docs/team.md filter for one queued experiment
        found = c.search_runs([exp.experiment_id], f"tags.dvc_exp = '{name}'")
        assert {r.data.tags["stage"] for r in found} >= {"pipeline", "train"}
    assert sorted((r.data.params["toy.mode"], r.data.params["toy.seed"]) for r in train) == [
        ("beta0", "1"), ("beta0", "2"), ("learned", "1"), ("learned", "2"),
    ]
    # gen depends on the seed only: DVC's run cache may restore it (no MLflow run) for a mode.
    assert 2 <= len(gen) <= 4 and {r.data.params["toy.seed"] for r in gen} == {"1", "2"}
    assert all(r.info.status == "FINISHED" for r in runs)
    head = run(["git", "rev-parse", "HEAD"], repo, env).stdout.strip()
    assert {r.data.tags["mlflow.source.git.commit"] for r in runs} == {head}  # the queue's baseline commit
    exps_dir = (repo / ".dvc" / "tmp" / "exps").resolve()
    artifacts = (repo.resolve() / "mlartifacts").as_uri()
    for r in train:
        assert Path(r.data.tags["toy.cwd"]).resolve().is_relative_to(exps_dir), "ran in a temp copy"
        assert r.info.artifact_uri.startswith(artifacts), r.info.artifact_uri
        assert "train.json" in [a.path for a in c.list_artifacts(r.info.run_id)]
    assert _integrity(repo / "mlflow.db") == "ok"
    stray = [p for p in exps_dir.rglob("*") if p.name in ("mlflow.db", "mlruns", "mlartifacts")]
    assert not stray, stray
    assert not (repo / "mlruns").exists()

    # Each experiment's metrics file holds its run id (dvc exp show ↔ MLflow).
    shown = run([DVC, "exp", "show", "--json"], repo, env, timeout=120).stdout
    for r in train:
        assert r.info.run_id in shown


def _logs(repo: Path, env: dict[str, str], names: set[str]) -> str:
    out = []
    for n in names:
        res = subprocess.run([DVC, "queue", "logs", n], cwd=repo, env=env, capture_output=True, text=True,
                             timeout=60)
        out.append(f"--- {n}\n{res.stdout[-2000:]}{res.stderr[-1000:]}")
    return "\n".join(out)

