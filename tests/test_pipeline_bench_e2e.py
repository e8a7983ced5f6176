"""End to end at the bench: `robot record --bench emulator` sessions → one DVC experiment on a fresh clone.

A throwaway copy with the tiny profile (as tests/test_pipeline_e2e.py), servo calibration of the
emulated robot, three short `robot record --bench emulator` sessions into `collect.bench_dir`, then ONE
`dvc exp run -S collect.source=bench -S evaluate.bench=emulator` with a short evaluation on the command
line (issue 15's two Done-whens for the price of one run): every table and figure regenerates from the
sessions, every evaluate item runs through the firmware emulator on a pty and pyserial, ORACLE is
skipped with its reason, twin-only stages skip and say so; `dvc exp show` and `dvc plots diff` compare
the experiment with HEAD's committed twin results (README's commands).

The experiment runs on the clone's committed state rather than after a twin `dvc repro` of its own:
that repro is tests/test_pipeline_e2e.py's, on the other xdist worker, and the experiment reruns every
stage from collect on anyway (collect.source changes), so a baseline repro here would add ~5 min and
no check. HEAD's results (reports/, git-tracked) are the baseline `dvc plots diff` compares against.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import VENV_BIN, make_tiny_repo, pipeline_env

pytestmark = pytest.mark.slow


def _dvc(repo: Path, *args: str, timeout: float = 900) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(VENV_BIN / "dvc"), *args], cwd=repo, env=pipeline_env(repo), capture_output=True, text=True, timeout=timeout
    )


# The short hardware evaluation of README "Evaluate on the bench": every item, tiny episodes.
EMULATOR_EXP = ["-S", "evaluate.bench=emulator", "-S", "evaluate.tracking.levels=[easy]",
                "-S", "evaluate.tracking.steps=15", "-S", "evaluate.tracking.steady_window=5",
                "-S", "evaluate.settle_steps=2", "-S", "bench.return_speed_mm_s=75"]


@pytest.fixture(scope="module")
def emulator_exp(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, float, float, list[str]]:
    """A fresh tiny clone: servo calibration of the emulated robot, three short `robot record --bench emulator`
    sessions into collect.bench_dir, then ONE DVC experiment that trains on them (collect.source=bench)
    and runs the evaluate items on the emulator."""
    repo = make_tiny_repo(tmp_path_factory.mktemp("bench-e2e") / "repo")
    env = pipeline_env(repo)

    def robot(*args: str) -> None:
        res = subprocess.run([sys.executable, "-m", "robot.cli", *args], cwd=repo, env=env, capture_output=True,
                             text=True, timeout=600)
        assert res.returncode == 0, f"robot {' '.join(args)}:\n{res.stdout[-2000:]}\n{res.stderr[-3000:]}"

    t0 = time.perf_counter()
    robot("calibrate-servos", "--bench", "emulator")
    # the fewest that give train/val/test splits (features refuses fewer); real time: a slower CPU cannot
    # render the camera at 4× (docs/bench.md: most frames dropped, no train transitions left)
    for seed in ("1", "2", "3"):
        robot("record", "--bench", "emulator", "--duration", "3", "--policy", "walk", "--seed", seed,
              "--time-scale", "1", "--out", "data/bench_sessions", "--no-progress")
    ids = sorted(d.name for d in (repo / "data/bench_sessions").iterdir() if (d / "session.json").exists())
    print(f"robot calibrate-servos + 3 x robot record --bench emulator: {time.perf_counter() - t0:.1f} s")
    started = time.time()
    t0 = time.perf_counter()
    # ≈ 10 min on a quiet 2-core machine; 15 min ran out with a default `dvc repro` beside it; slower CPUs
    # of the same kind take ≈ 3× longer (2026-12-19): a generous limit against a hang, never a speed check
    res = _dvc(repo, "exp", "run", "-n", "emulator", "-S", "collect.source=bench", *EMULATOR_EXP, timeout=3600)
    wall = time.perf_counter() - t0
    assert res.returncode == 0, f"dvc exp run failed:\n{res.stdout[-6000:]}\n{res.stderr[-6000:]}"
    return repo, wall, started, ids


def test_exp_run_on_the_emulator_writes_the_same_metrics_files(emulator_exp):
    from dvc.repo import Repo

    repo, wall, _, _ = emulator_exp
    print(f"dvc exp run -S collect.source=bench -S evaluate.bench=emulator: {wall:.1f} s")
    with Repo(str(repo)) as r:
        items = [s for s in r.index.stages if s.name.startswith("evaluate@")]
        missing = [(s.addressing, str(o)) for s in r.index.stages for o in s.outs if not Path(o.fs_path).exists()]
    assert items and not missing, f"declared outputs missing: {missing}"
    ran, skipped = {}, {}
    tasks = sorted(p.name for p in Path(items[0].outs[0].fs_path).iterdir())
    assert tasks == ["gating", "obstacle", "tracking"], tasks  # an item (a controller) runs every task
    for s in items:
        for task in tasks:
            m = json.loads((Path(s.outs[0].fs_path) / task / "metrics.json").read_text())
            assert m["bench"] == "emulator" and m["task"] == task, s.name
            if m.get("skipped"):
                skipped[f"{m['controller']}/{task}"] = m["skipped"]
            else:
                assert m["link"]["requests"] > 0, s.name  # through pyserial to the emulator's firmware
                ran[f"{m['controller']}/{task}"] = m
    assert {k.split("/")[0] for k in skipped} == {"ORACLE"}, skipped
    assert all(w.startswith("needs the twin's plant (evaluate.bench=emulator)") for w in skipped.values())
    assert len(ran) == len(items) * len(tasks) - len(skipped) and len(ran) >= 3
    rows = [r for m in ran.values() for r in m.get("rows", [])]
    assert rows and all(math.isfinite(r["vision_e_mean_mm"]) for r in rows), rows  # the camera's measure
    print("emulator tracking e_mean / vision_e_mean (mm):", [(r.get("e_mean_mm"), r["vision_e_mean_mm"]) for r in rows])
    tracking = json.loads((repo / "reports/metrics/tracking.json").read_text())
    assert tracking["meta"]["bench"] == "emulator"
    assert set(tracking["meta"]["skipped"]) == {f"ORACLE/{t}" for t in ("tracking", "gating", "obstacle")}
    for name in ("obstacle.json", "gating.json", "headline.json"):
        assert json.loads((repo / "reports/metrics" / name).read_text()), name
    results = (repo / "reports/RESULTS.md").read_text()
    assert "`evaluate.bench: emulator`" in results and "ORACLE/tracking: needs the twin's plant" in results


def test_exp_show_and_plots_diff_compare_the_emulator_with_the_twin(emulator_exp):
    """README's comparison commands, as written there."""
    repo = emulator_exp[0]
    show = _dvc(repo, "exp", "show", "--no-pager", "--md")
    assert show.returncode == 0 and "emulator" in show.stdout and "twin" in show.stdout, show.stdout + show.stderr
    diff = _dvc(repo, "plots", "diff", "HEAD", "emulator", "-o", "dvc_plots")
    assert diff.returncode == 0, diff.stdout + diff.stderr
    assert (repo / "dvc_plots/index.html").exists()


def test_bench_sessions_regenerate_every_table_and_figure(emulator_exp):
    """collect.source=bench: collect → curate → features → train → evaluate → report from the recorded
    sessions; every report table and figure rewritten by this run; twin-only stages skip and say so."""
    repo, _, started, ids = emulator_exp
    assert len(ids) == 3
    index = json.loads((repo / "data/raw/collect.json").read_text())
    assert index["source"] == "bench" and sorted(r["session"] for r in index["sessions"]) == ids
    split = json.loads((repo / "data/features/summary.json").read_text())["split_of_session"]
    assert sorted(split) == ids and set(split.values()) == {"train", "val", "test"}
    for mode in ("hybrid", "pure_nn"):
        assert json.loads((repo / f"models/{mode}/config.json").read_text())["features"]["data_hash"]
    made = [*(repo / "reports/tables").iterdir(), *(repo / "reports/plots/report").iterdir(),
            *(repo / "reports/figures" / n for n in ("fig4_tracking.png", "fig6_gating.png", "fig7_obstacle.png",
                                                     "training_curves.png", "curation_funnel.png")),
            repo / "reports/RESULTS.md", repo / "reports/metrics/headline.json"]
    stale = [str(p.relative_to(repo)) for p in made if p.stat().st_mtime < started]
    assert made and not stale, f"not regenerated from the bench sessions: {stale}"
    results = (repo / "reports/RESULTS.md").read_text()
    assert "`collect.source: bench`: 3 bench sessions" in results and all(i in results for i in ids)
    for name in ("twin_fidelity.json", "curation.json", "jacobian_audit.json"):
        why = json.loads((repo / "reports/metrics" / name).read_text()).get("skipped")
        assert isinstance(why, str) and "bench" in why, (name, why)
