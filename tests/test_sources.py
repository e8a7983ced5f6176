"""``collect.source: twin | bench`` (SPEC §5): bench sessions feed calibrate/curate/features; twin-only
stages skip; too few sessions is an error naming the numbers."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import pytest
import yaml

from robot.config import ParamsError
from robot.data.sources import (
    SKIPPED_PREFIX,
    SourceError,
    check_source,
    import_bench_sessions,
    require_splits,
    skipped_reason,
    skipped_record,
    twin_only_skip,
)
from tests.fixtures.params import fixture_params, fixture_root


def test_check_source_names_the_key() -> None:
    assert check_source("bench") == "bench"
    with pytest.raises(ParamsError, match=r"collect\.source: one of twin \| bench, got 'lab'"):
        check_source("lab")
    no_source = fixture_params()
    del no_source["collect"]["source"]
    with pytest.raises(ParamsError, match="collect.source: missing key"):
        fixture_root(no_source)
    lab = fixture_params()
    lab["collect"]["source"] = "lab"
    with pytest.raises(ParamsError, match=r"collect\.source: one of twin \| bench, got 'lab'"):
        fixture_root(lab)


def test_twin_only_skip() -> None:
    cfg = fixture_root().collect
    assert twin_only_skip(dataclasses.replace(cfg, source="twin"), "twin_fidelity", "needs the twin") is None
    msg = twin_only_skip(dataclasses.replace(cfg, source="bench"), "twin_fidelity", "needs the twin")
    assert msg is not None and msg.startswith(SKIPPED_PREFIX) and "twin_fidelity needs the twin" in msg
    assert skipped_reason(skipped_record(msg)) == msg
    assert skipped_reason({"node_error_mean_mm": 1.0}) is None


def test_require_splits_names_the_numbers() -> None:
    ok = {"transitions": {"train": 10, "val": 3, "test": 2}, "split_of_session": {"a": "train", "b": "val",
                                                                                   "c": "test"}}
    require_splits(ok, ("train", "val", "test"))
    one = {"transitions": {"train": 1386, "val": 0, "test": 0}, "split_of_session": {"s1": "train"}}
    with pytest.raises(SourceError) as e:
        require_splits(one, ("train", "val", "test"))
    text = str(e.value)
    assert "1 session(s)" in text and "val/test" in text and "train 1386, val 0, test 0" in text
    assert "train 1, val 0, test 0" in text and "at least 3 sessions" in text


def test_import_bench_sessions_refuses_an_empty_folder(tmp_path: Path) -> None:
    (tmp_path / "bench").mkdir()
    (tmp_path / "bench" / "README.md").write_text("not a session")
    with pytest.raises(SourceError, match="holds no session"):
        import_bench_sessions(tmp_path / "bench", tmp_path / "raw")


def test_import_bench_sessions_names_a_broken_session(tmp_path: Path) -> None:
    bad = tmp_path / "bench" / "s1"
    bad.mkdir(parents=True)
    (bad / "session.json").write_text("{}")
    with pytest.raises(SourceError, match=r"s1: not a readable robot-session/1 session"):
        import_bench_sessions(tmp_path / "bench", tmp_path / "raw")


def _root(tmp_path: Path, name: str) -> Path:

    p = fixture_params()
    p["collect"]["source"] = "bench"
    root = tmp_path / name
    root.mkdir()
    (root / "params.yaml").write_text(yaml.safe_dump(p, sort_keys=False))
    return root


@pytest.mark.slow
def test_bench_source_pipeline(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """3 sessions of `robot record --bench emulator` → collect/calibrate/curate/features with source=bench; with
    1 session features refuses with the numbers; twin-only stages write their skip reason."""
    from robot.cli import main as cli
    from stages import calibrate, collect, curate, features, twin_fidelity

    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    root = _root(tmp_path, "lab")
    cal = tmp_path / "servos.json"
    assert cli(["calibrate-servos", "--bench", "emulator", "--calibration", str(cal)]) == 0
    bench = root / "data" / "bench_sessions"
    for seed in (1, 2, 3):
        assert cli(["record", "--bench", "emulator", "--calibration", str(cal), "--duration", "3", "--policy", "walk",
                    "--seed", str(seed), "--time-scale", "1", "--out", str(bench),
                    "--params", str(root / "params.yaml")]) == 0
    (bench / "README.md").write_text("the git-tracked note: not a session")
    before = {p: p.stat().st_mtime_ns for p in bench.rglob("*") if p.is_file()}
    monkeypatch.chdir(root)

    assert collect.main(["--no-progress"]) == 0
    index = json.loads((root / "data/raw/collect.json").read_text())
    ids = sorted(d.name for d in bench.iterdir() if d.is_dir())
    assert index["source"] == "bench" and sorted(r["session"] for r in index["sessions"]) == ids
    assert all(r["recorded_on"] == "sim" and r["complete"] for r in index["sessions"])
    assert sorted(d.name for d in (root / "data/raw").iterdir() if d.is_dir()) == ids
    from mlflow.tracking import MlflowClient

    tags = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}").get_run(index["mlflow_run_id"]).data.tags
    assert tags["data_source"] == "bench" and sorted(tags["sessions"].split(",")) == ids
    assert calibrate.main([]) == 0
    assert curate.main(["--no-progress"]) == 0
    assert json.loads((root / "reports/metrics/curation_funnel.json").read_text())["source"] == "bench"
    assert features.main([]) == 0
    summary = json.loads((root / "data/features/summary.json").read_text())
    assert set(summary["split_of_session"].values()) == {"train", "val", "test"}
    assert all(v > 0 for v in summary["transitions"].values())
    assert {p: p.stat().st_mtime_ns for p in bench.rglob("*") if p.is_file()} == before  # recordings untouched

    assert curate.main(["--validate"]) == 0
    assert json.loads((root / "reports/metrics/curation.json").read_text())["skipped"].startswith(SKIPPED_PREFIX)
    assert twin_fidelity.main([]) == 0
    assert json.loads((root / "reports/metrics/twin_fidelity.json").read_text())["skipped"].startswith(SKIPPED_PREFIX)
    assert (root / "reports/figures/twin_fidelity.png").stat().st_size > 0

    # one session: the pipeline refuses at the split, naming the numbers
    one = _root(tmp_path, "one")
    shutil.copytree(bench / ids[0], one / "data" / "bench_sessions" / ids[0])
    monkeypatch.chdir(one)
    assert collect.main(["--no-progress"]) == 0
    shutil.copytree(root / "data/calibration", one / "data/calibration")
    assert curate.main(["--no-progress"]) == 0
    with pytest.raises(SystemExit) as e:
        features.main([])
    assert "1 session(s) give an empty val/test split" in str(e.value)
    assert "sessions per split: train 1, val 0, test 0" in str(e.value)
    assert not (one / "data/features/train.parquet").exists()
