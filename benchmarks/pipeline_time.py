"""The pipeline's own time: the stage runs of the last ``dvc repro``, read from MLflow (issue 30).

Every stage (and matrix item) opens one MLflow run under the ``pipeline`` parent run of its
``dvc repro`` (robot/tracking.py ``stage_run``): the parent's span is the repro's, each child's
start → end the stage's own work. This benchmark reads the latest parent of the store
(``MLFLOW_TRACKING_URI``, else the checkout's mlflow.db) and writes, per DVC stage, the items'
durations and their sum, plus each item's **gap**: the time between the previous run's end and
its start, which is what a stage costs outside its run (DVC's bookkeeping: hashing outputs,
rewriting dvc.lock; the process start, imports and MLflow setup before the run opens). Nothing
is timed here; the README's stage-time table is generated from the JSON (benchmarks/readme.py).
"""

from __future__ import annotations

import os
from typing import Any

from robot.pipeline import load_dvc_yaml
from robot.tracking import tracking_uri

PROFILE = "default"  # the README's table is the default repro's; quick/plant experiments log parents too
EARLIER = 20  # parents searched for the last run of a stage the latest repro skipped (unchanged)


def _parents(client: Any) -> list[Any]:
    """The default profile's pipeline parent runs, newest first."""
    exps = [e.experiment_id for e in client.search_experiments()]
    parents = client.search_runs(exps, f"tags.pipeline_parent = 'true' and tags.profile = '{PROFILE}'",
                                 max_results=EARLIER, order_by=["attributes.start_time DESC"])
    if not parents:
        raise RuntimeError(f"no {PROFILE} pipeline parent run in {tracking_uri()}: run `dvc repro` first")
    return list(parents)


def _children(client: Any, parent: Any) -> list[Any]:
    """A parent's stage runs in start order."""
    return list(client.search_runs([parent.info.experiment_id], f"tags.mlflow.parentRunId = '{parent.info.run_id}'",
                                   max_results=5000, order_by=["attributes.start_time ASC"]))


def _stage_of(run: Any) -> str:
    item = run.data.tags.get("dvc_stage") or run.info.run_name
    return run.data.tags.get("stage") or item.split("@", 1)[0]


def skipped_stages(stages: list[str], latest: dict[str, Any], earlier: list[tuple[Any, list[Any]]]
                   ) -> dict[str, Any]:
    """Stages of dvc.yaml the latest repro did not run (DVC skipped them: unchanged), each from the
    newest earlier parent where all its runs FINISHED, tagged with that parent's ``pipeline_run``."""
    out: dict[str, Any] = {}
    for name in (s for s in stages if s not in latest):
        for parent, children in earlier:
            runs = [r for r in children if _stage_of(r) == name]
            if runs and all(r.info.status == "FINISHED" for r in runs):
                st = summarise(parent, runs)["stages"][name]
                for it in st["items"].values():
                    it["gap_before_s"] = None  # gaps belong to that repro's order, not this one's
                st["gap_sum_s"] = None
                out[name] = st | {"from_pipeline_run": parent.data.tags.get("pipeline_run")}
                break
    return out


def _seconds(ms: int | None) -> float | None:
    return None if ms is None else ms / 1e3


def summarise(parent: Any, children: list[Any]) -> dict[str, Any]:
    """Per-stage durations and gaps of one repro's runs (plain dicts, for the JSON)."""
    stages: dict[str, dict[str, Any]] = {}
    prev_end = parent.info.start_time
    for r in children:
        tags, info = r.data.tags, r.info
        item = tags.get("dvc_stage") or r.info.run_name
        stage = tags.get("stage") or item.split("@", 1)[0]
        dur = None if info.end_time is None else (info.end_time - info.start_time) / 1e3
        gap = None if prev_end is None else (info.start_time - prev_end) / 1e3
        prev_end = info.end_time if info.end_time is not None else prev_end
        st = stages.setdefault(stage, {"items": {}, "sum_s": 0.0, "gap_sum_s": 0.0, "status": "FINISHED"})
        # one DVC item may hold several runs (an evaluate item: one run per task): their times add up
        it = st["items"].setdefault(item, {"duration_s": 0.0, "gap_before_s": 0.0, "runs": 0, "status": "FINISHED"})
        it["duration_s"] = None if dur is None or it["duration_s"] is None else it["duration_s"] + dur
        it["gap_before_s"] += gap or 0.0
        it["runs"] += 1
        if info.status != "FINISHED":
            it["status"] = info.status
        st["sum_s"] += dur or 0.0
        st["gap_sum_s"] += gap or 0.0
        if info.status != "FINISHED":
            st["status"] = info.status
    span = None if parent.info.end_time is None else (parent.info.end_time - parent.info.start_time) / 1e3
    runs_sum = sum(s["sum_s"] for s in stages.values())
    return {
        "pipeline_run": parent.data.tags.get("pipeline_run"), "parent_run_id": parent.info.run_id,
        "parent_status": parent.info.status, "profile": parent.data.tags.get("profile"),
        "commit": parent.data.tags.get("mlflow.source.git.commit"),
        "start_s": _seconds(parent.info.start_time), "end_s": _seconds(parent.info.end_time),
        "span_s": span, "stage_runs_sum_s": runs_sum,
        "outside_runs_s": None if span is None else span - runs_sum,
        "complete": parent.info.status == "FINISHED" and all(s["status"] == "FINISHED" for s in stages.values()),
        "stages": stages,
    }


def run() -> dict[str, Any]:
    from mlflow.tracking import MlflowClient  # mlflow: heavy, only when this benchmark runs

    uri = tracking_uri()
    client = MlflowClient(uri)
    parents = _parents(client)
    out = summarise(parents[0], _children(client, parents[0]))
    stages = list(load_dvc_yaml().get("stages") or {})
    earlier = [(p, _children(client, p)) for p in parents[1:]] if set(stages) - set(out["stages"]) else []
    out["skipped_stages"] = skipped_stages(stages, out["stages"], earlier)
    out["stage_work_with_skipped_s"] = out["stage_runs_sum_s"] + sum(s["sum_s"] for s in out["skipped_stages"].values())
    return {"store": uri if os.environ.get("MLFLOW_TRACKING_URI") else "the checkout's mlflow.db",
            "note": "stage durations of the latest default `dvc repro` (its MLflow parent run); stages it skipped "
                    "(unchanged) from the earlier repro that last ran them; nothing timed here"} | out


def _fmt(s: float | None) -> str:
    if s is None:
        return "—"
    return f"{s / 60:.1f} min" if s >= 120 else f"{s:.0f} s"


def markdown(fig: dict[str, Any]) -> str:
    """The README's stage-time table of the last repro (one row per DVC stage, in run order)."""
    rows = ["| stage | items | time in its runs | outside its runs (DVC, start-up) |", "|---|---|---|---|"]
    for name, st in fig["stages"].items():
        n = len(st["items"])
        med = ""
        durs = sorted(v["duration_s"] for v in st["items"].values() if v["duration_s"] is not None)
        if len(durs) > 1:
            med = f" (median item {_fmt(durs[len(durs) // 2])})"
        flag = "" if st["status"] == "FINISHED" else f" ({st['status']})"
        rows.append(f"| `{name}`{flag} | {n} | {_fmt(st['sum_s'])}{med} | {_fmt(st['gap_sum_s'])} |")
    for name, st in (fig.get("skipped_stages") or {}).items():
        rows.append(f"| `{name}` (skipped, unchanged: its run in pipeline run `{st['from_pipeline_run']}`) | "
                    f"{len(st['items'])} | {_fmt(st['sum_s'])} | — |")
    done = "" if fig["complete"] else " — **incomplete**: the repro was still running or failed"
    rows.append(f"| **total** (profile `{fig.get('profile') or '?'}`, commit `{(fig.get('commit') or '?')[:7]}`){done} | "
                f"{sum(len(s['items']) for s in fig['stages'].values())} | {_fmt(fig['stage_runs_sum_s'])} | "
                f"{_fmt(fig['outside_runs_s'])} (span {_fmt(fig['span_s'])}) |")
    if fig.get("skipped_stages"):
        rows.append(f"| **with the skipped stages' last runs** | "
                    f"{sum(len(s['items']) for s in [*fig['stages'].values(), *fig['skipped_stages'].values()])} | "
                    f"{_fmt(fig['stage_work_with_skipped_s'])} | — |")
    return "\n".join(rows)
