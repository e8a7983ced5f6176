"""docs/extending.md, run: a new controller (one params entry), a new task (one `register_task` call and its
function) and a new bench (one `register_bench` call) go through the registries only and run through
`run_item` like the built-in ones. The registrations are undone afterwards, so other tests see the normal tables."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from robot.bench import names
from robot.bench.factory import BENCHES, BenchKind, register_bench
from robot.bench.sim import SimBench
from robot.experiments.evaluation import Item, TaskOutput, episodes_of, run_item, task_steps
from robot.experiments.registry import controller_specs
from robot.experiments.runner import run_episode
from robot.experiments.tasks import TASKS, Task, register_task
from robot.params import Params
from tests.fixtures.params import fixture_params, fixture_root

# a new controller: one entry of evaluate.controllers, built from a Jacobian source the table has
TOY_CONTROLLER = {"model": None, "jacobian": "phy_kf", "kind": "one_step", "fusion": "paper", "paper": False,
                  "reference": False}


class CountingBench(SimBench):
    """A new in-process bench: the twin, counting the commands it is sent."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.commands = 0

    def send_command(self, q: np.ndarray) -> None:
        self.commands += 1
        super().send_command(q)


OPENED: list[CountingBench] = []


def open_counting(p: Params, *, seed: int = 0, **_: Any) -> CountingBench:
    """How the new bench opens (``open_bench`` passes its options; this one needs only the seed)."""
    bench = CountingBench(p.robot, p.camera, p.sim, seed=seed, control_hz=p.bench.control_hz)
    OPENED.append(bench)
    return bench


def run_hold(item: Item) -> TaskOutput:
    """A new task: hold the start shape (every rack at ``evaluate.gating.start_q_mm``) for
    ``evaluate.gating.steps`` steps; its summary is the final node error."""
    gc = item.cfg.gating
    bench = item.bench(gc.seed)
    controller = item.controller(bench)
    q0 = np.full(2 * controller.n, gc.start_q_mm)
    target = np.asarray(item.shape_fn(bench)(q0))[1:, :2]
    ep = run_episode(bench, controller, lambda k, st: target, gc.steps, q0, item.observer(bench, gc.seed),
                     settle_steps=item.cfg.settle_steps, meta={"task": "hold", "seed": gc.seed},
                     progress=item.progress)
    frames = ep.to_frame()
    return TaskOutput(frames, {"e_final_mm": float(frames["e_mm"].iloc[-1]), "steps": ep.steps},
                      events=list(ep.events))


@pytest.fixture
def registered() -> Iterator[None]:
    """The toy task and bench in the tables for one test, then gone again."""
    tasks, benches, bench_names = dict(TASKS), dict(BENCHES), dict(names.NAMES)
    register_task(Task("hold", "holding the start shape: the node error of standing still", run_hold, "gating"))
    register_bench(BenchKind("counting_twin", "the twin, counting its commands (tests/test_extending.py)", False,
                             open_counting))
    try:
        yield
    finally:
        for table, before in ((TASKS, tasks), (BENCHES, benches), (names.NAMES, bench_names)):
            table.clear()
            table.update(before)
        OPENED.clear()


def _toy_params() -> Params:
    """The test params, tiny: the toy controller on the toy bench, the toy task and tracking, truth observed."""
    d = fixture_params()
    ev = d["evaluate"]
    ev["controllers"] = {"TOY": TOY_CONTROLLER}
    ev["tasks"] = ["tracking", "hold"]  # params may name a registered task
    ev.update(bench="counting_twin", observation="truth", workers=1, settle_steps=2)
    ev["tracking"].update(levels=["easy"], seeds=[0], targets_per_level=1, steps=20, steady_window=5)
    ev["gating"].update(steps=20)
    return fixture_root(d)


def test_a_toy_controller_task_and_bench_run_through_run_item(registered: None, tmp_path: Path) -> None:
    p = _toy_params()
    assert p.evaluate.bench == "counting_twin" and p.evaluate.tasks == ["tracking", "hold"]
    assert (task_steps(p.evaluate, "hold"), episodes_of(p.evaluate, "hold")) == (20, 1)  # from its config section
    spec = controller_specs(p)["TOY"]
    for task in p.evaluate.tasks:
        res = run_item(spec, task, p, tmp_path / "TOY" / task, mlflow_on=False)
        on_disk = json.loads((tmp_path / "TOY" / task / "metrics.json").read_text())
        assert res["controller"] == on_disk["controller"] == "TOY" and on_disk["bench"] == "counting_twin"
        assert (tmp_path / "TOY" / task / "episodes.parquet").exists()
    hold = json.loads((tmp_path / "TOY/hold/metrics.json").read_text())["summary"]
    assert hold["steps"] == 20 and np.isfinite(hold["e_final_mm"])
    assert len(OPENED) == 2 and all(b.commands > 20 for b in OPENED)  # each item ran on the toy bench


def test_registrations_are_refused_twice_and_undone(registered: None) -> None:
    with pytest.raises(ValueError, match="task name 'hold' is taken"):
        register_task(Task("hold", "again", run_hold, "gating"))
    with pytest.raises(ValueError, match="'counting_twin' is taken"):
        register_bench(BenchKind("counting_twin", "again", False, open_counting))


def test_the_tables_hold_only_the_built_in_entries_outside_the_fixture() -> None:
    assert list(TASKS) == ["tracking", "gating", "obstacle"]
    assert "counting_twin" not in BENCHES and "counting_twin" not in names.NAMES
