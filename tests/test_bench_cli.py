"""`robot calibrate-servos / check / record / bench-eval --bench emulator` end to end (emulator + pyserial)."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import pandas as pd
import pytest

from robot.cli import main


@pytest.fixture(scope="module")
def params(tmp_path_factory: pytest.TempPathFactory) -> str:
    """The project's params with a quick return home (tests only)."""
    import yaml

    from robot.config import load_params

    p = load_params()
    p["bench"]["return_speed_mm_s"] = 75.0
    path = tmp_path_factory.mktemp("params") / "params.yaml"
    path.write_text(yaml.safe_dump(p, sort_keys=False))
    return str(path)


@pytest.fixture(scope="module")
def mlflow_uri(tmp_path_factory: pytest.TempPathFactory) -> str:
    """One throwaway MLflow store for this module (creating a SQLite store costs seconds)."""
    return f"sqlite:///{tmp_path_factory.mktemp('mlflow') / 'mlflow.db'}"


@pytest.fixture(scope="module")
def cal(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("cal") / "servos_sim.json"
    assert main(["calibrate-servos", "--bench", "emulator", "--calibration", str(path)]) == 0
    d = json.loads(path.read_text())
    assert d["schema"] == "robot-servo-calibration/1" and len(d["offset_counts"]) == len(d["counts_per_mm"])
    return path


def test_find_port_sim(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["find-port", "--bench", "emulator"]) == 0
    assert "robot-emu" in capsys.readouterr().out


def test_check_sim(cal: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", "--bench", "emulator", "--calibration", str(cal)]) == 0
    out = capsys.readouterr().out
    assert "all checks passed" in out and "node tags" in out and "board tags" in out


def test_check_without_calibration_says_so(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", "--bench", "emulator", "--calibration", str(tmp_path / "none.json")]) == 1
    assert "calibrate-servos" in capsys.readouterr().out


def test_record_sim(cal: Path, params: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from robot.session import read_session

    # the params' camera size: `robot record` runs the `robot check` list first, every node tag must be seen
    rc = main(["record", "--bench", "emulator", "--calibration", str(cal), "--duration", "1.5", "--policy", "walk",
               "--time-scale", "1", "--out", str(tmp_path / "sessions"), "--params", params])
    assert rc == 0
    out = capsys.readouterr().out
    assert "all checks passed" not in out and "[ok] node tags" in out  # the checks ran before the recording
    assert "camera: " in out and "watchdog hold(s)" in out  # the summary lines after the session line
    (folder,) = [d for d in (tmp_path / "sessions").iterdir() if d.is_dir()]
    s = read_session(folder)
    assert s.meta["complete"] and s.meta["source"] == "sim" and s.meta["bench"]["firmware"].startswith("robot-emu")
    cmds = s.commands if hasattr(s, "commands") else pd.read_parquet(folder / "commands.parquet")
    assert len(cmds) == 75
    frames = pd.read_parquet(folder / "frames.parquet")
    assert (~frames["dropped"]).sum() >= 10
    kinds = [json.loads(x)["kind"] for x in (folder / "events.jsonl").read_text().splitlines()]
    assert kinds[0] == "start" and "stop" in kinds


def test_camera_summary_names_drops_and_hints_only_above_real_time(tmp_path: Path) -> None:
    from robot.cli.bench import camera_summary

    def write(counts: dict, sim: dict | None) -> None:
        meta = {"counts": counts} | ({"sim": sim} if sim is not None else {})
        (tmp_path / "session.json").write_text(json.dumps(meta))

    gap = {"kind": "gap", "details": {"what": "camera", "duration_s": 1.2}}
    other = {"kind": "gap", "details": {"what": "feedback"}}
    (tmp_path / "events.jsonl").write_text("\n".join(json.dumps(e) for e in (gap, gap, other)) + "\n")
    write({"frames": 749, "dropped": 2537}, {"emulator": True, "time_scale": 4.0})
    fast = camera_summary(tmp_path)
    assert fast.startswith("camera: 749 frames, 2537 dropped, 2 gap(s)") and "--time-scale 4" in fast
    write({"frames": 749, "dropped": 2537}, {"emulator": True, "time_scale": 1.0})
    assert "time-scale" not in camera_summary(tmp_path)  # real time: the counts, no hint
    write({"frames": 749, "dropped": 2537}, None)  # the robot (no sim section): real time
    assert "time-scale" not in camera_summary(tmp_path)
    write({"frames": 90, "dropped": 0}, {"emulator": True, "time_scale": 4.0})
    assert camera_summary(tmp_path) == "camera: 90 frames, 0 dropped, 2 gap(s)"


def test_bench_eval_sim(cal: Path, params: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                        mlflow_uri: str) -> None:
    monkeypatch.setenv("MLFLOW_TRACKING_URI", mlflow_uri)
    out = tmp_path / "eval"
    rc = main(["bench-eval", "--bench", "emulator", "--calibration", str(cal), "--tasks", "tracking",
               "--controllers", "phy", "--levels", "easy", "--seeds", "0", "--targets", "1", "--steps", "20",
               "--time-scale", "1", "--out", str(out), "--params", params])
    assert rc == 0
    index = json.loads((out / "bench_eval.json").read_text())
    (item,) = index["items"]
    assert index["bench"] == "emulator" and item["controller"] == "PHY" and item["task"] == "tracking"
    res = json.loads((out / "PHY" / "tracking" / "metrics.json").read_text())
    assert res["rows"] and "e_mean_mm" in res["summary"]["easy"]
    frames = pd.read_parquet(out / "PHY" / "tracking" / "episodes.parquet")
    assert {"e_mm", "e_vision_mm", "step", "level"} <= set(frames.columns)
    import mlflow

    run = mlflow.get_run(item["mlflow_run_id"])
    assert run.info.status == "FINISHED" and run.data.tags["stage"] == "bench-eval"
    assert run.data.tags["controller"] == "PHY" and run.data.tags["bench"] == "emulator"
    assert run.data.tags["task"] == "tracking"
    # the settings that ran, not params.yaml's: --steps applies to every task
    for task in ("tracking", "gating", "obstacle"):
        assert run.data.params[f"evaluate.{task}.steps"] == "20"
    assert run.data.params["evaluate.bench"] == "emulator"
    assert "e_t_easy_mm" in run.data.metrics and "e_t_vision_easy_mm" in run.data.metrics


def test_bench_eval_fault_is_a_failed_run_with_reason(cal: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                      mlflow_uri: str) -> None:
    """The camera dies after the preflight: bench-eval stops, its MLflow run is FAILED with the reason,
    and the bench returns home."""
    import mlflow
    import yaml

    import robot.experiments.evaluation as ev
    from robot.config import load_params

    p = load_params()
    p["bench"]["camera"]["abort_after_s"] = 0.5
    p["bench"]["return_speed_mm_s"] = 75.0
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(p, sort_keys=False))
    homes: list[bool] = []
    tracking = ev.TASKS["tracking"]

    def camera_dies(item: ev.Item) -> ev.TaskOutput:
        bench = item.hardware.bench
        item.hardware.observer()  # the live mapping works, then every frame is lost
        bench.camera.drop_probability = 1.0
        real_home = bench.return_home
        bench.return_home = lambda: homes.append(real_home()) or homes[-1]
        return tracking.run(item)

    monkeypatch.setitem(ev.TASKS, "tracking", dataclasses.replace(tracking, run=camera_dies))
    monkeypatch.setenv("MLFLOW_TRACKING_URI", mlflow_uri)
    rc = main(["bench-eval", "--bench", "emulator", "--calibration", str(cal), "--tasks", "tracking", "--controllers",
               "PHY", "--levels", "easy", "--seeds", "0", "--targets", "1", "--steps", "50", "--no-progress",
               "--out", str(tmp_path / "eval"), "--params", str(params)])
    assert rc == 3  # a fault while running (robot/cli/exits.py)
    assert homes == [True]
    mlflow.set_tracking_uri(mlflow_uri)
    (run,) = mlflow.search_runs(search_all_experiments=True, filter_string="attributes.status = 'FAILED'",
                                output_format="list")
    assert run.info.status == "FAILED" and "camera" in run.data.tags["failure_reason"]
    assert run.data.tags["bench"] == "emulator" and run.data.tags["task"] == "tracking"
    arts = [a.path for a in mlflow.MlflowClient().list_artifacts(run.info.run_id)]
    assert "bench_events.json" in arts


def test_bench_eval_preflight_refuses_before_anything_moves(cal: Path, tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    """No camera frame: the preflight (the `robot check` list) fails and nothing runs."""
    import yaml

    from robot.config import load_params

    p = load_params()
    p["sim"]["capture"]["drop_probability"] = 0.999999
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(p, sort_keys=False))
    rc = main(["bench-eval", "--bench", "emulator", "--calibration", str(cal), "--no-mlflow", "--out",
               str(tmp_path / "eval"), "--params", str(params)])
    assert rc == 1
    cap = capsys.readouterr()
    assert "[FAIL] camera: no frame" in cap.out and "preflight failed" in cap.err
    assert not (tmp_path / "eval").exists()


def test_bench_eval_typo_is_a_usage_error_before_any_bench(monkeypatch: pytest.MonkeyPatch,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    import robot.bench.factory as factory
    import robot.experiments.evaluation as ev

    def no_bench(*a: object, **k: object) -> None:
        raise AssertionError("a bench was opened")

    monkeypatch.setattr(factory, "open_bench", no_bench)
    monkeypatch.setattr(ev, "open_hardware", no_bench)
    for argv, what in ((["--tasks", "trackin"], "trackin"), (["--controllers", "PHY,hybridd"], "hybridd"),
                       (["--levels", "eazy"], "--levels")):
        with pytest.raises(SystemExit) as e:
            main(["bench-eval", "--bench", "emulator", *argv])
        assert e.value.code == 2
        assert what in capsys.readouterr().err


def test_version_and_help_show_defaults(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.startswith("robot ")
    with pytest.raises(SystemExit):
        main(["bench-eval", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "(default: tracking)" in out and "(default: PHY)" in out and "EVERY task" in out


@pytest.mark.slow
@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM", "SIGHUP"])
def test_record_stop_signal_holds_then_returns_home(sig: str, cal: Path, params: str, tmp_path: Path) -> None:
    """Ctrl-C, SIGTERM or SIGHUP during `robot record --bench emulator`: hold, slow return home, the reason
    in events.jsonl, exit 128 + signum, and a readable session that is not marked complete."""
    import os
    import signal
    import subprocess
    import sys
    import time

    pfile = params  # the params' camera size: the `robot check` list runs first, every node tag must be seen
    out = tmp_path / "sessions"
    proc = subprocess.Popen(
        [sys.executable, "-m", "robot.cli", "record", "--bench", "emulator", "--calibration", str(cal), "--duration", "60",
         "--policy", "walk", "--out", str(out), "--params", str(pfile)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        t_end = time.monotonic() + 60
        while time.monotonic() < t_end:  # wait until commands are being recorded
            streams = list(out.glob("*/commands*"))
            if streams and any(s.stat().st_size > 2000 for s in streams):
                break
            time.sleep(0.2)
        proc.send_signal(getattr(signal, sig))
        stdout, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + getattr(signal, sig), stdout
    assert not re.search(r"^camera: \d+ frames", stdout, re.M)  # no counts until a session completes
    assert "[ok] servo calibration" in stdout  # the `robot check` list ran before anything moved
    (folder,) = [d for d in out.iterdir() if d.is_dir()]
    events = [json.loads(x) for x in (folder / "events.jsonl").read_text().splitlines()]
    kinds = [(e["kind"], e["details"].get("what")) for e in events]
    i_stop = kinds.index(("estop", None))
    assert events[i_stop]["details"]["signal"] == sig and sig in events[i_stop]["details"]["reason"]
    assert ("note", "return_home") in kinds[i_stop:] and ("note", "home") in kinds[i_stop:]
    end = events[kinds.index(("note", "end"))]["details"]
    assert end["ended"] == "signal" and end["home_reached"] is True and end["complete"] is False
    assert json.loads((folder / "session.json").read_text())["complete"] is False
    from robot.session import read_session

    assert len(read_session(folder).commands) == end["steps"] > 0
