"""dvc.yaml tells the truth about the code each stage runs (robot/pipeline.py).

The checker derives a stage's code from its script's imports; the DVC test proves the
consequence with DVC itself: after every output exists and is committed, appending a comment
to the twin's plant makes `dvc status` list every stage that runs it.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

from robot.config import ParamsError
from robot.pipeline import code_files, missing_code_deps, select_sections, stage_sections
from tests.conftest import ROOT, VENV_BIN, _tracked_files, pipeline_env


def test_dvc_yaml_covers_every_module_each_stage_imports():
    assert missing_code_deps(ROOT) == {}


def _fake_root(tmp_path: Path, script: str, deps: list[str]) -> Path:
    (tmp_path / "robot").symlink_to(ROOT / "robot", target_is_directory=True)
    (tmp_path / "stages").mkdir()
    (tmp_path / "stages" / "x.py").write_text(script)
    dvc = {"stages": {"x": {"cmd": "python stages/x.py --flag", "deps": ["stages/x.py", *deps]}}}
    (tmp_path / "dvc.yaml").write_text(yaml.safe_dump(dvc))
    return tmp_path


def test_checker_finds_a_lazy_import_inside_a_function(tmp_path):
    script = "def main():\n    from robot.sim.plant import Plant\n    return Plant\n"
    root = _fake_root(tmp_path, script, ["robot/config.py"])
    miss = missing_code_deps(root)["x"]
    assert "robot/sim/plant.py" in miss  # the lazy import itself
    assert "robot/kinematics/pcc.py" in miss  # and what plant.py imports in turn
    assert "robot/config.py" not in miss


def test_checker_accepts_a_folder_dep_and_resolves_relative_imports(tmp_path):
    root = _fake_root(tmp_path, "import robot.sim.plant\n", ["robot"])
    assert missing_code_deps(root) == {}
    files = code_files("stages/x.py", root)
    # robot/sim/plant.py imports siblings; robot/__init__.py (docstring + version) is not code
    assert "robot/sim/config.py" in files and "robot/__init__.py" not in files


def test_params_sections_come_from_dvc_yaml():
    dvc = yaml.safe_load((ROOT / "dvc.yaml").read_text())
    assert stage_sections("train@hybrid", ROOT) == dvc["stages"]["train"]["params"]
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    for name in dvc["stages"]:  # every declared section exists
        select_sections(params, stage_sections(name, ROOT))
    with pytest.raises(ParamsError, match="no stage 'nope'"):
        stage_sections("nope", ROOT)
    with pytest.raises(ParamsError, match="sim.nope"):
        select_sections(params, ["sim.nope"])


def _placeholder_outputs(repo: Path) -> None:
    """Every declared output (and dep inside one) as a tiny file (a path with a suffix) or a folder
    holding one."""
    from dvc.repo import Repo

    with Repo(str(repo)) as r:
        outs = [Path(o.fs_path) for s in r.index.stages for o in s.outs]
        outs += [Path(d.fs_path) for s in r.index.stages for d in s.deps]
    for p in outs:
        if p.exists():
            continue
        if p.suffix:
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text("{}" if p.suffix == ".json" else "x")
        else:
            p.mkdir(parents=True, exist_ok=True)
            (p / "placeholder.txt").write_text("x")


@pytest.mark.slow
def test_editing_the_plant_makes_dvc_status_list_every_stage_that_runs_it(tmp_path):
    repo = tmp_path / "repo"
    for rel in _tracked_files(ROOT):
        if rel.startswith((".dvc/", "reports/", "data/")) or rel == "dvc.lock":
            continue
        (repo / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / rel, repo / rel)
    env = pipeline_env(repo)
    dvc = str(VENV_BIN / "dvc")
    subprocess.run(["git", "init", "-q"], cwd=repo, check=True, env=env)
    subprocess.run([dvc, "init", "-q"], cwd=repo, check=True, env=env)
    _placeholder_outputs(repo)
    res = subprocess.run([dvc, "commit", "-f"], cwd=repo, env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr
    status = subprocess.run([dvc, "status", "--json"], cwd=repo, env=env, capture_output=True, text=True)
    assert json.loads(status.stdout or "{}") == {}, status.stdout  # all committed: nothing to rerun

    with open(repo / "robot/sim/plant.py", "a") as f:
        f.write("# a comment\n")
    status = subprocess.run([dvc, "status", "--json"], cwd=repo, env=env, capture_output=True, text=True)
    changed = set(json.loads(status.stdout))
    from dvc.repo import Repo

    with Repo(str(repo)) as r:
        names = [s.name for s in r.index.stages]
    evaluate_items = {n for n in names if n.startswith("evaluate@")}
    assert evaluate_items, names
    expected = evaluate_items | {"twin_fidelity", "collect", "report"}
    assert expected <= changed, f"not listed as changed: {sorted(expected - changed)}"
    assert "train@hybrid" not in changed and "features" not in changed  # they never run the plant


def _prune_lock_script():
    import importlib.util

    spec = importlib.util.spec_from_file_location("prune_lock", ROOT / "scripts" / "prune_lock.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_committed_dvc_lock_holds_no_entry_of_a_stage_dvc_yaml_lost():
    """Renamed matrix items once left 9 dead evaluate entries (82 KB) that every stage re-parsed."""
    assert _prune_lock_script().stale_entries(ROOT) == []


def test_prune_lock_drops_only_the_stale_entries(tmp_path):
    subprocess.run([str(VENV_BIN / "dvc"), "init", "--no-scm", "-q"], cwd=tmp_path, check=True)
    dvc = {"stages": {"a": {"cmd": "echo a"}, "m": {"matrix": {"x": [1, 2]}, "cmd": "echo ${item.x}"}}}
    (tmp_path / "dvc.yaml").write_text(yaml.safe_dump(dvc))
    lock = ("schema: '2.0'\nstages:\n  a:\n    cmd: echo a\n  old:\n    cmd: echo old\n"
            "  m@1:\n    cmd: echo 1\n  m@3:\n    cmd: echo 3\n  m@2:\n    cmd: echo 2\n")
    (tmp_path / "dvc.lock").write_text(lock)
    mod = _prune_lock_script()
    assert mod.stale_entries(tmp_path) == ["old", "m@3"]
    assert mod.main(["--check", "--root", str(tmp_path)]) == 1
    assert (tmp_path / "dvc.lock").read_text() == lock  # --check changes nothing
    assert mod.prune(tmp_path) == ["old", "m@3"]
    kept = (tmp_path / "dvc.lock").read_text()
    assert kept == "schema: '2.0'\nstages:\n  a:\n    cmd: echo a\n  m@1:\n    cmd: echo 1\n  m@2:\n    cmd: echo 2\n"
    assert mod.main(["--check", "--root", str(tmp_path)]) == 0
