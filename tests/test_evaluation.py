"""One evaluation for the stage and `robot bench-eval`; the registries; an item on the emulator."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import pytest

from robot.config import ParamsError, deep_merge, load_params
from robot.experiments.registry import ControllerSpec, build_controller, controller_specs, parse_specs
from robot.params import Params, load_root
from tests.fixtures.params import fixture_params, fixture_root

STAGES = Path(__file__).resolve().parents[1] / "stages"
SPEC = {"model": None, "jacobian": "phy", "kind": "one_step", "fusion": "paper", "paper": True, "reference": False}


def _stage() -> Any:
    sys.path.insert(0, str(STAGES))
    import evaluate  # noqa: PLC0415

    return evaluate


def test_registry_reads_the_params_mapping_in_order() -> None:
    d = fixture_params()
    d["evaluate"]["controllers"] = {"B": SPEC, "A": {**SPEC, "model": "m", "jacobian": "net"}}
    specs = controller_specs(fixture_root(d))
    assert list(specs) == ["B", "A"]
    assert specs["A"] == ControllerSpec("A", "m", "net", "one_step", "paper", True, False)
    assert specs["B"].model_path() is None and specs["A"].model_path(Path("/x")) == Path("/x/m/model.pt")


@pytest.mark.parametrize(("fields", "key"), [
    ({**SPEC, "jacobian": "magic"}, "evaluate.controllers.X.jacobian"),
    ({k: v for k, v in SPEC.items() if k != "fusion"}, "evaluate.controllers.X.fusion"),
    ({**SPEC, "kind": "sometimes"}, "evaluate.controllers.X.kind"),
    ({**SPEC, "jacobian": "net"}, "evaluate.controllers.X.model"),
    ({**SPEC, "colour": "red"}, "evaluate.controllers.X.colour"),
    ("phy", "evaluate.controllers.X"),
])
def test_registry_errors_name_the_key(fields: Any, key: str) -> None:
    with pytest.raises(ParamsError, match=key.replace(".", r"\.")):
        parse_specs({"X": fields})


def test_build_controller_dispatches_on_the_jacobian_and_names_unknown_ones() -> None:
    params = load_root(load_params())
    phy = controller_specs(params)["PHY"]
    ctrl = build_controller(phy, params, None)
    assert ctrl.name == "PHY" and ctrl.model is None
    bad = ControllerSpec("ODD", None, "magic", "one_step", "paper", False, False)  # built around validation
    with pytest.raises(ParamsError, match=r"evaluate\.controllers\.ODD\.jacobian"):
        build_controller(bad, params, None)


def test_unknown_task_in_params_names_the_key() -> None:
    from robot.experiments.config import evaluate_config

    params = deep_merge(load_params(), {"evaluate": {"tasks": ["tracking", "trackin"]}})
    with pytest.raises(ParamsError, match=r"evaluate\.tasks.*trackin"):
        evaluate_config(params)


def test_stage_and_bench_eval_call_the_same_function(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """One implementation: both front ends end in robot.experiments.evaluation.run_item."""
    import robot.experiments.evaluation as ev
    from robot.cli import main

    calls: list[tuple[str, str, str, str]] = []

    def fake_run_item(spec: ControllerSpec, task: str, p: Params, out_dir: Path, **kw: Any) -> dict[str, Any]:
        calls.append((spec.label, task, p.evaluate.bench, kw.get("stage", "evaluate")))
        return {"controller": spec.label, "bench": p.evaluate.bench, "wall_s": 0.0, "summary": {}}

    class FakeHardware:
        bench = type("Bench", (), {"home_reached": True})()

        def close(self) -> None:
            calls.append(("closed", "", "", ""))

    import robot.experiments.bench_summary as bs

    monkeypatch.setattr(ev, "run_item", fake_run_item)
    monkeypatch.setattr(ev, "open_hardware", lambda params, report=None: FakeHardware())
    # the fake items write no files: the closing table (tests/test_bench_eval_summary.py) has nothing to read
    monkeypatch.setattr(bs, "summarise_bench_eval", lambda out_dir, items: f"{len(items)} items")
    assert main(["bench-eval", "--bench", "emulator", "--tasks", "tracking,gating", "--controllers", "phy",
                 "--no-mlflow", "--no-progress", "--out", str(tmp_path / "cli")]) == 0
    stage = _stage()
    monkeypatch.setattr(stage, "workdir_root", lambda: tmp_path)
    assert stage.main(["--controller", "phy", "--task", "obstacle", "--no-mlflow"]) == 0
    assert calls == [("PHY", "tracking", "emulator", "bench-eval"), ("PHY", "gating", "emulator", "bench-eval"),
                     ("closed", "", "", ""), ("PHY", "obstacle", "twin", "evaluate")]


@pytest.mark.slow
def test_stage_item_on_the_emulator_through_the_pty(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """`evaluate.bench: emulator`: the stage's item opens the twin behind the firmware emulator on a
    pty (pyserial), runs the preflight, evaluates, logs one FINISHED MLflow run and writes the
    stage's files; the bench is closed (home) afterwards."""
    import mlflow

    import robot.experiments.evaluation as ev
    import robot.experiments.registry as reg
    from robot.cli import main

    cal = tmp_path / "servos_sim.json"
    assert main(["calibrate-servos", "--bench", "emulator", "--calibration", str(cal)]) == 0
    params = load_root(deep_merge(load_params(), {
        "bench": {"return_speed_mm_s": 75.0, "emulator": {"calibration_file": str(cal)}},
        "evaluate": {"bench": "emulator", "settle_steps": 2,
                     "tracking": {"levels": ["easy"], "seeds": [0], "targets_per_level": 1, "steps": 15,
                                  "steady_window": 5}}}))
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    for mod in (ev, reg):
        monkeypatch.setattr(mod, "workdir_root", lambda: tmp_path)
    stage = _stage()
    monkeypatch.setattr(stage, "workdir_root", lambda: tmp_path)
    monkeypatch.setattr(stage, "load_checked", lambda: params)
    closed: list[bool] = []
    real_open = ev.open_hardware

    def spy_open(p: Params, report: Any = None) -> Any:
        hw = real_open(p, report)
        real_close = hw.close
        hw.close = lambda: closed.append(True) or real_close()
        return hw

    monkeypatch.setattr(ev, "open_hardware", spy_open)
    assert stage.main(["--controller", "PHY", "--task", "tracking"]) == 0
    assert closed == [True]
    item = tmp_path / "data/eval/PHY/tracking"
    res = json.loads((item / "metrics.json").read_text())
    assert res["bench"] == "emulator" and res["rows"] and res["link"]["requests"] > 0
    assert (item / "episodes.parquet").exists() and (item / "jacobians.npz").exists()  # the hardware path too
    mlflow.set_tracking_uri(uri)
    (run,) = mlflow.search_runs(search_all_experiments=True, output_format="list",
                                filter_string="tags.stage = 'evaluate' and tags.task = 'tracking'")
    assert run.info.status == "FINISHED" and run.data.tags["bench"] == "emulator"
    assert run.data.tags["bench.firmware"].startswith("robot-emu") and run.info.run_id == res["mlflow"]["mlflow_run_id"]


def test_bench_layer_imports_nothing_above_it() -> None:
    """robot/bench holds benches only: no import of robot.experiments or the CLI (lazy ones included)."""
    import ast

    bench = Path(__file__).resolve().parents[1] / "robot" / "bench"
    bad = []
    for path in sorted(bench.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            bad += [f"{path.name}: {n}" for n in names if n.startswith(("robot.experiments", "robot.cli"))]
    assert not bad, bad


def test_typo_in_tasks_exits_2_before_loading_torch() -> None:
    """`robot bench-eval --tasks trackin`: a usage error before any bench (or torch) is loaded."""
    import os
    import subprocess

    res = subprocess.run([sys.executable, "-c", "import sys; from robot.cli import main\n"
                          "try:\n    main(['bench-eval', '--bench', 'emulator', '--tasks', 'trackin'])\n"
                          "finally:\n    print('torch' in sys.modules, file=sys.stderr)"],
                         capture_output=True, text=True, env={**os.environ}, timeout=60)
    assert res.returncode == 2 and "unknown task 'trackin'" in res.stderr
    assert res.stderr.strip().endswith("False")  # nothing heavy was imported, let alone a bench opened


def test_twin_only_controller_is_skipped_on_a_hardware_bench_and_listed(tmp_path: Path,
                                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    """ORACLE (the twin plant's Jacobian) on `evaluate.bench: emulator`: the item never opens the bench,
    writes metrics.json saying skipped and why (the DVC out exists), and the summary lists it."""
    import robot.experiments.evaluation as ev
    from robot.experiments.registry import twin_only

    def no_bench(*a: Any, **k: Any) -> Any:
        raise AssertionError("a skipped item must not open the bench")

    monkeypatch.setattr(ev, "open_hardware", no_bench)
    d = deep_merge(load_params(), {"evaluate": {"bench": "emulator", "tracking": {"levels": ["easy"]}}})
    specs = controller_specs(load_root(d))
    oracle = next(s for s in specs.values() if twin_only(s))
    assert [s.label for s in specs.values() if twin_only(s)] == [oracle.label]  # ORACLE only
    d["evaluate"]["controllers"] = {oracle.label: d["evaluate"]["controllers"][oracle.label]}
    d["evaluate"]["tasks"] = ["tracking"]  # the summary reads this matrix: ORACLE × tracking
    params = load_root(d)
    res = ev.run_item(oracle, "tracking", params, tmp_path / "eval" / oracle.label / "tracking", mlflow_on=False)
    why = "needs the twin's plant (evaluate.bench=emulator)"
    assert res["skipped"].startswith(why) and res["bench"] == "emulator"
    on_disk = json.loads((tmp_path / "eval" / oracle.label / "tracking" / "metrics.json").read_text())
    assert on_disk["skipped"] == res["skipped"] and "rows" not in on_disk
    out = ev.summarise(tmp_path / "eval", params, mlflow_on=False, out_dir=tmp_path / "metrics")
    assert out["tracking"]["meta"]["skipped"] == {f"{oracle.label}/tracking": res["skipped"]}
    assert out["tracking"]["meta"]["bench"] == "emulator"
    assert ev.skip_reason(oracle, params.with_overrides({"evaluate.bench": "twin"}).evaluate) is None
