"""Peak resident memory of each test file and of each stage of a pipeline run (issue 30).

* ``python -m benchmarks memory`` runs every test file alone (``nice``, one pytest process, no
  xdist), one after the other, and records each one's peak RSS from ``os.wait4`` (the process
  and the children it waited for: a stage or ``dvc`` a test starts); ``MEMORY_TESTS`` (a space
  list of paths) narrows it. It adds the stage peaks of the last watched repro
  (``reports/bench/memory_stages.json``) when that file exists.
* ``python -m benchmarks.memory watch PID`` follows a running ``dvc repro`` (PID: the dvc
  process) until it exits and writes ``reports/bench/memory_stages.json``: per stage command,
  the peak RSS of its own process (VmHWM, polled) and of its process tree (the sum of the RSS of
  it and its workers at one poll, the largest such sum).

Peaks are reported, never asserted (a speed/size figure belongs to a benchmark).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from benchmarks.common import machine, write_record
from robot.config import workdir_root
from robot.io import write_json_atomic

_STAGE = re.compile(r"stages/(\S+)\.py((?:\s+--?\S+(?:\s+[^-\s]\S*)?)*)")
POLL_S = 0.2  # the watcher's poll period: a peak shorter than this can be missed


def _status_kb(pid: int, key: str) -> int:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return 0


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for t in Path(f"/proc/{pid}/task").iterdir()
                for c in (t / "children").read_text().split()]
    except OSError:
        return []


def _tree(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo += _children(p)
    return out


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def _stage_key(cmd: str) -> str | None:
    """``train --mode phy`` for ``python stages/train.py --mode phy --no-progress``; None for others."""
    m = _STAGE.search(cmd)
    if not m or "multiprocessing" in cmd:
        return None
    args = " ".join(a for a in m.group(2).split() if a not in ("--no-progress", "--no-mlflow"))
    return f"{m.group(1)} {args}".strip()


def watch(pid: int, poll_s: float = POLL_S, save: Any = None, save_every_s: float = 30.0) -> dict[str, Any]:
    """Follow the process tree of ``pid`` until it exits: per stage, peak own and tree RSS (MB);
    ``save(figures)`` every ``save_every_s`` (a long repro leaves its figures so far)."""
    stages: dict[str, dict[str, float]] = {}
    t0 = last = time.time()
    while Path(f"/proc/{pid}").exists():
        if save is not None and time.time() - last > save_every_s:
            save({"watched_pid": pid, "complete": False, "poll_s": poll_s, "wall_s": time.time() - t0, "stages": stages})
            last = time.time()
        for p in _tree(pid):
            key = _stage_key(_cmdline(p))
            if key is None:
                continue
            st = stages.setdefault(key, {"peak_rss_mb": 0.0, "peak_tree_rss_mb": 0.0, "first_seen_s": time.time() - t0})
            st["peak_rss_mb"] = max(st["peak_rss_mb"], _status_kb(p, "VmHWM") / 1024)
            tree = sum(_status_kb(q, "VmRSS") for q in _tree(p)) / 1024
            st["peak_tree_rss_mb"] = max(st["peak_tree_rss_mb"], tree)
        time.sleep(poll_s)
    return {"watched_pid": pid, "complete": True, "poll_s": poll_s, "wall_s": time.time() - t0, "stages": stages}


def test_file_peak(path: str, timeout_s: float) -> dict[str, Any]:
    """One test file alone (nice, no xdist): its peak RSS (MB, wait4: pytest and the children it
    waited for), wall time and exit status."""
    cmd = ["nice", "-n", "10", sys.executable, "-m", "pytest", "-q", "-p", "no:xdist", "-p", "no:cacheprovider", path]
    t0 = time.time()
    proc = subprocess.Popen(cmd, cwd=workdir_root(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = t0 + timeout_s
    while True:
        pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            break
        if time.time() > deadline:
            proc.kill()
            pid, status, usage = os.wait4(proc.pid, 0)
            return {"peak_rss_mb": usage.ru_maxrss / 1024, "wall_s": time.time() - t0, "exit": "timeout"}
        time.sleep(0.5)
    return {"peak_rss_mb": usage.ru_maxrss / 1024, "wall_s": time.time() - t0,
            "exit": os.waitstatus_to_exitcode(status)}


def _test_files() -> list[str]:
    chosen = os.environ.get("MEMORY_TESTS")
    if chosen:
        return chosen.split()
    return sorted(p.relative_to(workdir_root()).as_posix() for p in (workdir_root() / "tests").glob("test_*.py"))


def run() -> dict[str, Any]:
    timeout_s = float(os.environ.get("MEMORY_TEST_TIMEOUT_S", "3600"))
    files: dict[str, Any] = {}
    out: dict[str, Any] = {"test_files": files, "note": "peak RSS of each test file run alone (pytest + waited-for children)"}
    for f in _test_files():
        files[f] = test_file_peak(f, timeout_s) | {"loadavg": list(os.getloadavg())}
        print(f"{f}: {files[f]['peak_rss_mb']:.0f} MB, {files[f]['wall_s']:.0f} s", flush=True)
        write_record("memory", out | {"partial": True})  # a long run leaves what it measured so far
    stages = workdir_root() / "reports" / "bench" / "memory_stages.json"
    if stages.exists():
        out["stages"] = json.loads(stages.read_text())
    return out


def main(argv: list[str]) -> int:
    if len(argv) == 2 and argv[0] == "watch":
        path = workdir_root() / "reports" / "bench" / "memory_stages.json"
        cmd = _cmdline(int(argv[1]))

        def save(fig: dict[str, Any]) -> None:
            write_json_atomic(path, {"benchmark": "memory_stages", "machine": machine(), "figures": fig | {"cmd": cmd}})

        save(watch(int(argv[1]), save=save))
        print(f"-> {path}")
        return 0
    print(__doc__)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
