"""The model registry as MLflow users expect it (issue 31): a `champion` alias on the models of a
clean, complete default-profile run, other profiles under their own names, `phy` not registered,
and the README's load example loading the champion."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from robot.config import deep_merge
from robot.data.features import normalisation_stats
from robot.model.synthetic import synthetic_features
from tests.fixtures.params import fixture_params, fixture_root

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "stages"))
pytestmark = pytest.mark.slow  # trains and logs three small models (≈ 30 s)

PARAMS = deep_merge(fixture_params(), {
    "tracking": {"experiment": "test-registry"},
    "model": {"expert_hidden": 8, "expert_blocks": 1, "gru_hidden": 4, "head_hidden": 8},
    "train": {"modes": ["phy", "hybrid", "pure_nn"],
              "fit": {"batch_size": 128, "max_epochs": 1, "patience": 5, "threads": 1, "device": "cpu", "precision": "float32"}},
})


def _git(cwd: Path, *args: str) -> None:
    subprocess.run(["git", "-c", "user.email=t@example.com", "-c", "user.name=t", *args], cwd=cwd, check=True,
                   capture_output=True)


def _workdir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, params: dict) -> Path:
    feats = tmp_path / "data" / "features"
    feats.mkdir(parents=True)
    tables = {"train": synthetic_features(256, 4, seed=0), "val": synthetic_features(64, 4, seed=1, split="val")}
    for name, df in tables.items():
        df.to_parquet(feats / f"{name}.parquet")
    (feats / "stats.json").write_text(json.dumps(normalisation_stats(tables["train"], 4, 1e-6)))
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    (tmp_path / ".gitignore").write_text("data/\nmodels/\nreports/\nmlflow.db*\nmlartifacts/\n")
    _git(tmp_path, "init", "-q")
    _git(tmp_path, "add", "-A")
    _git(tmp_path, "commit", "-qm", "clean")
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("DVC_ROOT", raising=False)
    monkeypatch.delenv("DVC_EXP_NAME", raising=False)
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    return tmp_path


def _train_and_report(workdir: Path, params: dict) -> dict:
    """stages/train.py for every mode, then a report run: the record the report stage passes on."""
    import train

    from robot.tracking import run_record, stage_run

    torch.set_num_threads(1)
    for mode in params["train"]["modes"]:
        assert train.main(["--mode", mode, "--no-progress"]) == 0
    with stage_run("report", sections=[], p=fixture_root(params)) as run:
        pass
    import mlflow

    return {"missing_inputs": [], **run_record(mlflow.get_run(run.info.run_id))}


def _readme_champion_uri() -> str:
    (uri,) = set(re.findall(r'load_model\("(models:/spatiocoupled-hybrid@champion)"\)', (ROOT / "README.md").read_text()))
    return uri


def test_clean_default_run_crowns_its_models_and_the_readme_example_loads_them(tmp_path, monkeypatch) -> None:
    import mlflow
    from mlflow.tracking import MlflowClient

    from robot.model.data import tensors_from_frame
    from robot.model.io import load_model
    from robot.model.run import ExportWrapper
    from robot.tracking import crown_champion

    workdir = _workdir(tmp_path, monkeypatch, PARAMS)
    record = _train_and_report(workdir, PARAMS)
    client = MlflowClient()
    names = {m.name for m in client.search_registered_models()}
    assert names == {"spatiocoupled-hybrid", "spatiocoupled-pure_nn"}, "phy has no weights: not registered"
    client.set_tag(record["mlflow_run_id"], "git_dirty", "true")  # a dirty report run: no alias
    assert "git_dirty" in crown_champion(fixture_root(PARAMS), record, workdir)
    assert not [m for m in client.search_registered_models() if m.aliases]
    client.set_tag(record["mlflow_run_id"], "git_dirty", "false")
    msg = crown_champion(fixture_root(PARAMS), record, workdir)
    assert msg.startswith("champion: ") and "spatiocoupled-hybrid v1" in msg, msg
    for mode in ("hybrid", "pure_nn"):
        v = client.get_model_version_by_alias(f"spatiocoupled-{mode}", "champion")
        trained = json.loads((workdir / "reports/metrics/train" / f"{mode}.json").read_text())
        assert v.run_id == trained["mlflow_run_id"] and v.tags["champion_report_run"] == record["mlflow_run_id"]
    # the README's example, as written, gives the trained model's outputs
    model = mlflow.pyfunc.load_model(_readme_champion_uri())
    s = tensors_from_frame(synthetic_features(4, 4, seed=5)).s.numpy().astype(np.float32)
    with torch.no_grad():
        want = ExportWrapper(load_model(workdir / "models" / "hybrid")).eval()(torch.as_tensor(s)).numpy()
    np.testing.assert_allclose(np.asarray(model.predict(s)), want, rtol=1e-5, atol=1e-6)


def test_other_profile_dvc_experiment_or_missing_inputs_set_no_champion(tmp_path, monkeypatch) -> None:
    from mlflow.tracking import MlflowClient

    from robot.tracking import crown_champion

    quick = deep_merge(PARAMS, {"profile": "quick"})
    quick_p, default_p = fixture_root(quick), fixture_root(deep_merge(quick, {"profile": "default"}))
    workdir = _workdir(tmp_path, monkeypatch, quick)
    record = _train_and_report(workdir, quick)
    client = MlflowClient()
    assert {m.name for m in client.search_registered_models()} == {"spatiocoupled-hybrid-quick",
                                                                   "spatiocoupled-pure_nn-quick"}
    assert "profile 'quick'" in crown_champion(quick_p, record, workdir)
    msg = crown_champion(default_p, record, workdir)  # the same runs read as default: not under its names
    assert msg.startswith("no champion") and "has no version of spatiocoupled-hybrid" in msg, msg
    assert "missing" in crown_champion(default_p, {**record, "missing_inputs": ["tracking"]}, workdir)
    monkeypatch.setenv("DVC_EXP_NAME", "naked-shay")
    assert "DVC experiment" in crown_champion(default_p, record, workdir)
    assert not [m for m in client.search_registered_models() if m.aliases]
