"""The benchmarks of issue 30 that only read or fit (no timing asserted) and the README tables
generated from their JSON: the README says what the committed records say."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from benchmarks import pipeline_time, readme, scaling
from benchmarks.memory import _stage_key


def test_readme_tables_are_the_committed_json() -> None:
    assert readme.update(check=True) == [], "run `python -m benchmarks.readme`"


def _run(stage: str, start: int, end: int | None, status: str = "FINISHED") -> SimpleNamespace:
    return SimpleNamespace(info=SimpleNamespace(start_time=start, end_time=end, status=status, run_name=stage,
                                                run_id=stage, experiment_id="1"),
                           data=SimpleNamespace(tags={"dvc_stage": stage, "stage": stage.split("@")[0]}))


def test_pipeline_time_sums_items_and_gaps() -> None:
    parent = SimpleNamespace(info=SimpleNamespace(start_time=0, end_time=100_000, status="FINISHED", run_id="p"),
                             data=SimpleNamespace(tags={"pipeline_run": "x", "profile": "tiny"}))
    runs = [_run("collect", 1_000, 21_000), _run("evaluate@a-t", 25_000, 45_000), _run("evaluate@b-t", 50_000, 90_000)]
    f = pipeline_time.summarise(parent, runs)
    assert f["stages"]["collect"]["sum_s"] == 20.0 and f["stages"]["collect"]["gap_sum_s"] == 1.0
    ev = f["stages"]["evaluate"]
    assert ev["sum_s"] == 60.0 and ev["gap_sum_s"] == 4.0 + 5.0
    assert list(ev["items"]) == ["evaluate@a-t", "evaluate@b-t"]
    assert f["span_s"] == 100.0 and f["outside_runs_s"] == 20.0 and f["complete"]
    f2 = pipeline_time.summarise(parent, [*runs, _run("report", 95_000, None, "RUNNING")])
    assert not f2["complete"] and f2["stages"]["report"]["status"] == "RUNNING"
    assert "incomplete" in pipeline_time.markdown(f2) and "`evaluate` | 2 |" in pipeline_time.markdown(f)
    # an evaluate item runs every task in one process: its runs (one per task) add up under the one item
    per_task = [_run("evaluate@a", 25_000, 30_000), _run("evaluate@a", 31_000, 45_000), _run("evaluate@b", 50_000, 90_000)]
    ev = pipeline_time.summarise(parent, per_task)["stages"]["evaluate"]
    assert ev["items"]["evaluate@a"] == {"duration_s": 19.0, "gap_before_s": 25.0 + 1.0, "runs": 2, "status": "FINISHED"}
    assert ev["items"]["evaluate@b"]["runs"] == 1 and ev["sum_s"] == 59.0


def test_pipeline_time_takes_a_skipped_stage_from_the_repro_that_last_ran_it() -> None:
    """DVC skips unchanged stages: their time comes from the newest earlier repro where every run of the
    stage finished (a killed run there does not count), named by its pipeline_run, without gaps."""
    def parent(tag: str) -> SimpleNamespace:
        return SimpleNamespace(info=SimpleNamespace(start_time=0, end_time=100_000, status="FINISHED", run_id=tag),
                               data=SimpleNamespace(tags={"pipeline_run": tag, "profile": "default"}))

    latest = pipeline_time.summarise(parent("new"), [_run("report", 1_000, 5_000)])["stages"]
    older = [(parent("b"), [_run("collect", 0, 9_000, "KILLED"), _run("train@x", 0, 7_000)]),
             (parent("a"), [_run("collect", 2_000, 32_000), _run("train@x", 0, 1_000)])]
    got = pipeline_time.skipped_stages(["collect", "train", "report", "never"], latest, older)
    assert list(got) == ["collect", "train"]  # report ran in the latest; "never" ran nowhere
    assert got["collect"]["from_pipeline_run"] == "a" and got["collect"]["sum_s"] == 30.0  # b's was KILLED
    assert got["train"]["from_pipeline_run"] == "b" and got["train"]["sum_s"] == 7.0
    assert got["collect"]["gap_sum_s"] is None and got["collect"]["items"]["collect"]["gap_before_s"] is None
    f = pipeline_time.summarise(parent("new"), [_run("report", 1_000, 5_000)])
    f |= {"skipped_stages": got, "stage_work_with_skipped_s": 4.0 + 37.0}
    md = pipeline_time.markdown(f)
    assert "| `collect` (skipped, unchanged: its run in pipeline run `a`) | 1 | 30 s | — |" in md
    assert "| **with the skipped stages' last runs** | 3 | 41 s | — |" in md


def test_profile_quick_table_sums_matrix_items_per_stage() -> None:
    from benchmarks import profile_quick

    st = {"collect": {"wall_s": 10.0, "cpu_s": 18.0, "idle_estimate_s": 9.0},
          "evaluate@A": {"wall_s": 5.0, "cpu_s": 6.0, "idle_estimate_s": 6.0},
          "evaluate@B": {"wall_s": 7.0, "cpu_s": 8.0, "idle_estimate_s": 8.0}}
    md = profile_quick.markdown({"stages": st, "wall_s": 120.0, "cpu_s": 600.0, "idle_estimate_s": 23.0})
    assert "| `evaluate` | 2 | 12 s | 14 s | 14 s |" in md and "| `collect` | 1 | 10 s | 18 s | 9 s |" in md
    assert md.endswith("| all | 3 | 2.0 min | 10.0 min | **0.4 min** |")


def test_scaling_fit_recovers_a_power_law() -> None:
    x = [3, 5, 8, 12]
    f = scaling.fit(x, [0.2 * v**1.7 for v in x])
    assert f["k"] == pytest.approx(1.7) and f["c"] == pytest.approx(0.2) and f["max_factor_off"] == pytest.approx(1.0)


def test_scaling_robot_of_the_params_size_is_the_params_robot() -> None:
    from tests.fixtures.params import fixture_root

    p = fixture_root()
    n = p.robot.n_segments
    same = scaling.robot_params(p, n).robot
    np.testing.assert_allclose(same.c_mm, p.robot.c_mm)  # the params' widths at the params' N
    assert same.bounds.f_min[0] == p.robot.bounds.f_min[0]
    longer = scaling.robot_params(p, 12).robot  # validated again (with_overrides)
    assert longer.n_segments == len(longer.c_mm) == len(longer.bounds.f_min) == 12
    assert np.all(np.diff(longer.c_mm) >= 0) == bool(np.all(np.diff(p.robot.c_mm) >= 0))


def test_memory_names_stages_by_command() -> None:
    assert _stage_key("python stages/train.py --mode phy --no-progress") == "train --mode phy"
    assert _stage_key("python stages/evaluate.py --controller HYBRID --task tracking") == \
        "evaluate --controller HYBRID --task tracking"
    assert _stage_key("/usr/bin/python -c from multiprocessing.spawn import spawn_main stages/x.py") is None
    assert _stage_key("dvc repro") is None
