"""An evaluate item's fixed cost, part by part (issue 30): what a DVC matrix item pays before and
after its evaluation, whatever the controller and task.

Each part is timed in fresh processes (child CPU time from ``wait4`` and wall time, median of
REPEAT), each a superset of the previous, so the differences are the parts:

* ``python``: the interpreter alone;
* ``stage_module``: + ``stages/evaluate.py``'s module-level imports;
* ``params``: + ``load_checked()`` (the root validation imports every section's module);
* ``torch``: + ``import torch`` (every controller is built through it);
* ``mlflow_run``: + the item's MLflow run on a copy-free fresh store made beforehand (import,
  ``ensure_store``, experiment, ``stage_run`` with the evaluate stage's dvc.yaml params);
* ``dvc_lock``: DVC's bookkeeping after a stage, alone: parsing dvc.lock for update and dumping
  it back (DVC's own YAML, ruamel), which ``dvc repro`` does after every stage and item.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from typing import Any

import numpy as np

from robot.config import workdir_root
from robot.params import load_checked

REPEAT = 3

_PARTS = {
    "python": "pass",
    "stage_module": "import sys; sys.path.insert(0, 'stages'); import evaluate",
    "params": "import sys; sys.path.insert(0, 'stages'); import evaluate; evaluate.load_checked()",
    "torch": "import sys; sys.path.insert(0, 'stages'); import evaluate; evaluate.load_checked(); import torch",
    "mlflow_run": ("import sys; sys.path.insert(0, 'stages'); import evaluate; p = evaluate.load_checked(); import torch\n"
                   "from robot.tracking import stage_run\n"
                   "with stage_run('evaluate', p=p, run_name='overhead'): pass"),
    "dvc_lock": ("from dvc.utils.serialize import parse_yaml_for_update, dump_yaml\n"
                 "import tempfile, os\n"
                 "d = parse_yaml_for_update(open('dvc.lock').read(), 'dvc.lock')\n"
                 "dump_yaml(os.path.join(tempfile.mkdtemp(), 'dvc.lock'), d)"),
}


def _child(code: str, env: dict[str, str]) -> tuple[float, float]:
    """(CPU s, wall s) of ``python -c code`` in the checkout."""
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=workdir_root(), env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(f"{code!r} failed: {proc.stderr.read().decode()[-2000:] if proc.stderr else ''}")
    return usage.ru_utime + usage.ru_stime, wall


def run() -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "MLFLOW_TRACKING_URI": f"sqlite:///{tmp}/mlflow.db", "MLFLOW_DISABLE_TELEMETRY": "true"}
        _child(_PARTS["mlflow_run"], env)  # creates the store once: its migrations are not an item's cost
        parts: dict[str, Any] = {}
        for name, code in _PARTS.items():
            runs = [_child(code, env) for _ in range(REPEAT)]
            cpu, wall = np.median([r[0] for r in runs]), np.median([r[1] for r in runs])
            parts[name] = {"cpu_s": float(cpu), "wall_s": float(wall), "loadavg": list(os.getloadavg())}
            print(f"{name}: {cpu:.2f} CPU s, {wall:.2f} s wall", flush=True)
    order = [k for k in _PARTS if k != "dvc_lock"]
    delta = {order[0]: parts[order[0]]["cpu_s"]} | {
        b: parts[b]["cpu_s"] - parts[a]["cpu_s"] for a, b in zip(order, order[1:], strict=False)}
    total = parts["mlflow_run"]["cpu_s"] + parts["dvc_lock"]["cpu_s"]
    # an evaluate item is one controller running every task in one process; each task adds its own
    # MLflow run (the store, the run and its params: the mlflow_run part less its imports, not measured apart)
    tasks = len(load_checked().evaluate.tasks)
    return {"parts": parts, "cpu_s_of_each_part": delta | {"dvc_lock": parts["dvc_lock"]["cpu_s"]},
            "fixed_cpu_s": total, "target_s": 3.0, "meets_target": bool(total <= 3.0),
            "tasks_per_item": tasks, "fixed_cpu_s_shared_per_task": total / tasks,
            "per_task_note": "the item's start-up, imports and dvc.lock rewrite shared by its tasks; each task's own "
                             "MLflow run (store, run, params) comes on top of the share",
            "dvc_lock_bytes": (workdir_root() / "dvc.lock").stat().st_size,
            "note": "CPU seconds are the comparable figure on a shared machine; wall beside them"}
