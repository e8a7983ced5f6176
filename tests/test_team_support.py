"""Support for the team-scale tests (tests/test_team_*.py): a toy DVC pipeline and bounded helpers.

The toy pipeline has the shape of the real one where it matters to the team machinery: a
data stage and a train stage per gate mode, each opening its MLflow run with
``robot.tracking.stage_run`` (so it logs to the store ``MLFLOW_TRACKING_URI`` or the parent
repo's SQLite file names), logging a metric, and writing its run id into its outputs with
``run_record``. It runs in seconds, so the queue, remote, server and repro tests do not wait
for the real pipeline; tests/test_team_tiny.py runs the real tiny pipeline.
"""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

import yaml

from robot.team import free_port, mlflow_server_command, with_driver
from tests.conftest import VENV_BIN, pipeline_env

DVC = str(VENV_BIN / "dvc")
PY = str(VENV_BIN / "python")
GIT = ["git", "-c", "user.email=t@example.com", "-c", "user.name=test"]

# What a toy script passes to ``stage_run`` as its params (``p``): the toy tree is not the project's
# params (robot.params.Params would reject it), so a stand-in with the fields stage_run reads.
TOY_P = """\
from types import SimpleNamespace

from robot.config import load_params
from robot.tracking import MlflowConfig

raw = load_params()
p = SimpleNamespace(raw=raw, tracking=MlflowConfig(raw["tracking"]["experiment"]), profile="",
                    collect=SimpleNamespace(source=""), evaluate=SimpleNamespace(bench=""))
"""

TOY_STAGE = '''\
"""Toy stage for the team tests: deterministic from params, tracked like a real stage."""
import json
import random
import sys
from pathlib import Path

import mlflow

from robot.tracking import run_record, stage_run, write_json_atomic
''' + TOY_P + '''
toy = raw["toy"]
which = sys.argv[1]
if which == "gen":
    with stage_run("gen", inputs=["toy/stage.py"], p=p) as run:
        rng = random.Random(toy["seed"])
        xs = [rng.gauss(0.0, 1.0) for _ in range(toy["n"])]
        Path("data").mkdir(exist_ok=True)
        Path("data/gen.json").write_text(json.dumps({"seed": toy["seed"], "xs": xs}))
        mlflow.log_metric("n", len(xs))
else:
    mode = toy["mode"]
    with stage_run("train", inputs=["data/gen.json"], run_name=f"train_{mode}", p=p) as run:
        xs = json.loads(Path("data/gen.json").read_text())["xs"]
        w = {"learned": 0.5, "beta0": 0.0, "phy": 1.0}[mode]
        loss = sum((x - w) ** 2 for x in xs) / len(xs)
        mlflow.log_metric("loss", loss)
        mlflow.set_tag("toy.cwd", str(Path.cwd()))  # a queued run's temp copy, for the queue test
        Path("models").mkdir(exist_ok=True)
        Path("models/model.json").write_text(json.dumps({"mode": mode, "w": w, "seed": toy["seed"]}))
        Path("metrics").mkdir(exist_ok=True)
        write_json_atomic("metrics/train.json", {"loss": loss, "mode": mode, "seed": toy["seed"],
                                                 **run_record(run)})
        mlflow.log_artifact("metrics/train.json")
'''

TOY_DVC = {
    "stages": {
        "gen": {
            "cmd": "python toy/stage.py gen",
            "deps": ["toy/stage.py"],
            "params": ["toy.seed", "toy.n"],
            "outs": ["data/gen.json"],
        },
        "train": {
            "cmd": "python toy/stage.py train",
            "deps": ["toy/stage.py", "data/gen.json"],
            "params": ["toy.mode", "toy.seed"],
            "outs": ["models/model.json"],
            "metrics": [{"metrics/train.json": {"cache": False}}],
        },
    }
}

TOY_PARAMS = {"tracking": {"experiment": "toy"}, "toy": {"seed": 0, "n": 2000, "mode": "learned"}}


def run(cmd: list[str], cwd: Path, env: dict[str, str], timeout: float = 300, check: bool = True):
    """subprocess.run, bounded, with the output in the assertion message when it fails."""
    out = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    if check and out.returncode != 0:
        raise AssertionError(f"{cmd} failed ({out.returncode}):\n{out.stdout[-3000:]}\n{out.stderr[-3000:]}")
    return out


def make_toy_repo(dest: Path) -> Path:
    """A fresh git + DVC repo holding the toy pipeline, committed."""
    dest.mkdir(parents=True, exist_ok=True)
    (dest / "toy").mkdir(exist_ok=True)
    (dest / "toy" / "stage.py").write_text(TOY_STAGE)
    (dest / "dvc.yaml").write_text(yaml.safe_dump(TOY_DVC, sort_keys=False))
    (dest / "params.yaml").write_text(yaml.safe_dump(TOY_PARAMS, sort_keys=False))
    (dest / ".gitignore").write_text("mlflow.db\nmlflow.db.lock\nmlartifacts/\n")
    env = pipeline_env(dest)
    run([*GIT, "init", "-q"], dest, env)
    run([DVC, "init", "-q"], dest, env)
    run([DVC, "config", "core.analytics", "false"], dest, env)
    run([*GIT, "add", "-A"], dest, env)
    run([*GIT, "commit", "-qm", "toy pipeline"], dest, env)
    return dest


def sqlite_uri(repo: Path) -> str:
    return f"sqlite:///{repo.resolve() / 'mlflow.db'}"


def ensure_store(repo: Path, env: dict[str, str]) -> None:
    """Create the repo's MLflow store once, serially (what scripts/repro.sh does)."""
    run([PY, "-c", "from robot.tracking import ensure_store; ensure_store()"], repo, env, timeout=120)


def load_json(path: Path) -> dict:
    return json.loads(Path(path).read_text())


def dvc_lock_md5(repo: Path, stage: str, dep: str) -> str:
    lock = yaml.safe_load((repo / "dvc.lock").read_text())
    for d in lock["stages"][stage]["deps"]:
        if d["path"] == dep:
            return d["md5"]
    raise KeyError(f"{dep} not a dep of {stage} in dvc.lock")


def wait_until(pred, timeout: float, interval: float = 1.0, what: str = "condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        time.sleep(interval)
    raise TimeoutError(f"{what} not reached within {timeout:.0f} s")


# ---------------------------------------------------------------- fast unit tests of robot.team


def test_server_command_binds_loopback_by_default_and_passes_allowed_hosts():
    cmd = mlflow_server_command("postgresql+psycopg2://u@db:5432/mlflow", "s3://bucket/mlflow", port=5001)
    assert cmd[1] == "server"
    assert cmd[cmd.index("--host") + 1] == "127.0.0.1"
    assert cmd[cmd.index("--port") + 1] == "5001"
    assert cmd[cmd.index("--artifacts-destination") + 1] == "s3://bucket/mlflow"
    assert "--allowed-hosts" not in cmd
    lab = mlflow_server_command("postgresql+psycopg2://u@db/mlflow", "/srv/a", host="0.0.0.0",
                                allowed_hosts=["mlflow.lab.example", "mlflow.lab.example:5000"])
    assert lab[lab.index("--allowed-hosts") + 1] == "mlflow.lab.example,mlflow.lab.example:5000"


def test_with_driver_names_psycopg2_only_for_postgres():
    assert with_driver("postgresql://postgres@127.0.0.1:5432/mlflow") == (
        "postgresql+psycopg2://postgres@127.0.0.1:5432/mlflow"
    )
    assert with_driver("sqlite:////x/mlflow.db") == "sqlite:////x/mlflow.db"


def test_free_port_is_bindable_on_loopback():
    import socket

    port = free_port()
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))
