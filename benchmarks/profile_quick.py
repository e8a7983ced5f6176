"""The quick profile timed stage by stage: is `python -m robot.profiles quick --run` quick (≤ 10 min)?

Runs the whole pipeline with profiles/quick.yaml in a throwaway copy of the work tree (tracked and
untracked files, as the tests' copies), one ``dvc repro --single-item <stage>`` per stage in DVC's
order under ``/usr/bin/time``: wall and CPU (user + sys of the stage and its children) per stage.
On a shared machine the wall times are inflated by the other jobs; the CPU times much less, so
the record also gives ``idle_estimate_s``: per stage CPU ÷ the processes it runs at once (the
stage's own ``workers``, capped by the cores) — what an idle machine of this size would take —
and the load average seen during the run. About 10–30 min of wall time.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from robot.params import load_checked
from robot.profiles import apply_profile

ROOT = Path(__file__).resolve().parents[1]
PROFILE = "quick"
LIMIT_S = 600.0  # the profile's promise (README): ≤ 10 min on the 2-core machine
# stages that run several processes at once (docs: collect one session per process, curate's
# decode/detect workers): divide their CPU by the cores they use. An evaluate item (one controller,
# every task) counts as one process: only its tracking task spreads over evaluate.workers.
PARALLEL = {"collect": "all", "curate": "all"}


def _copy_tree(dest: Path) -> None:
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT, capture_output=True, text=True,
                           check=True).stdout.splitlines()
    for rel in files:
        if (ROOT / rel).is_file() and not (rel.startswith(".dvc/") and not rel.endswith(("config", ".gitignore"))):
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / rel, dest / rel)


def _env(repo: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("DVC_ROOT", "MLFLOW_TRACKING_URI")}
    env.update(PATH=f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}", MLFLOW_DISABLE_TELEMETRY="true",
               DO_NOT_TRACK="true", GIT_AUTHOR_NAME="bench", GIT_COMMITTER_NAME="bench",
               GIT_AUTHOR_EMAIL="b@example.com", GIT_COMMITTER_EMAIL="b@example.com")
    return env


def _prepare(repo: Path) -> list[str]:
    """The copy as a fresh git + DVC repo on the profile's params; DVC's stage order."""
    from dvc.repo import Repo  # dvc: heavy, only to read the copy's stage graph

    _copy_tree(repo)
    apply_profile(repo / "params.yaml", PROFILE, ROOT)
    (repo / "dvc.lock").unlink(missing_ok=True)
    env, dvc = _env(repo), str(Path(sys.executable).parent / "dvc")
    for cmd in (["git", "init", "-q"], [dvc, "config", "core.analytics", "false"], ["git", "add", "-A"],
                ["git", "commit", "-qm", f"{PROFILE} profile"],
                [sys.executable, "-c", "from robot.tracking import ensure_store; ensure_store()"]):
        subprocess.run(cmd, cwd=repo, env=env, check=True, capture_output=True)
    with Repo(str(repo)) as r:
        import networkx as nx  # DVC's graph library: loaded with it, here

        graph = r.index.graph  # edges stage -> its dependency
        return [s.name for s in reversed(list(nx.topological_sort(graph)))]  # "train@hybrid": one dvc.yaml


def _parallel(stage: str) -> int:
    """Processes ``stage`` runs at once (PARALLEL)."""
    return (os.cpu_count() or 1) if PARALLEL.get(stage.split("@", 1)[0]) == "all" else 1


def _timed(repo: Path, stage: str) -> tuple[float, float]:
    """(wall s, CPU s) of ``dvc repro --single-item <stage>``."""
    dvc = str(Path(sys.executable).parent / "dvc")
    res = subprocess.run(["/usr/bin/time", "-f", "TIME %e %U %S", dvc, "repro", "--single-item", stage], cwd=repo,
                         env=_env(repo), capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"{stage} failed:\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}")
    wall, user, sys_s = (float(x) for x in res.stderr.strip().splitlines()[-1].split()[1:4])
    return wall, user + sys_s


def _du_mb(path: Path) -> float:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file() and not p.is_symlink()) / 1e6


def run() -> dict[str, Any]:
    stages: dict[str, dict[str, float]] = {}
    loads: list[float] = []
    with tempfile.TemporaryDirectory(prefix=f"profile-{PROFILE}-") as tmp:
        repo = Path(tmp) / "repo"
        order = _prepare(repo)
        load_checked(repo / "params.yaml")  # the profile's params validate before anything runs
        t0 = time.perf_counter()
        for stage in order:
            loads.append(os.getloadavg()[0])
            wall, cpu = _timed(repo, stage)
            par = _parallel(stage)
            stages[stage] = {"wall_s": round(wall, 1), "cpu_s": round(cpu, 1), "processes": par,
                             "idle_estimate_s": round(cpu / par, 1)}
            print(f"  {stage}: wall {wall:.1f} s, cpu {cpu:.1f} s", flush=True)
        wall_total = time.perf_counter() - t0
        disk = {"repo_mb": round(_du_mb(repo), 1), "dvc_cache_mb": round(_du_mb(repo / ".dvc" / "cache"), 1)}
    idle = sum(s["idle_estimate_s"] for s in stages.values())
    return {"profile": PROFILE, "stages": stages, "wall_s": round(wall_total, 1),
            "cpu_s": round(sum(s["cpu_s"] for s in stages.values()), 1), "idle_estimate_s": round(idle, 1),
            "limit_s": LIMIT_S, "within_limit_estimate": idle <= LIMIT_S,
            "load_average_1min": {"min": min(loads), "max": max(loads), "mean": round(sum(loads) / len(loads), 1)},
            "disk": disk}


def stage_table(figures: dict[str, Any]) -> str:
    """Markdown: per stage (matrix items summed: ``train`` = every ``train@*``), wall, CPU, idle estimate."""
    groups: dict[str, dict[str, float]] = {}
    for name, st in figures["stages"].items():
        g = groups.setdefault(name.split("@", 1)[0], {"items": 0, "wall_s": 0.0, "cpu_s": 0.0, "idle_estimate_s": 0.0})
        g["items"] += 1
        for k in ("wall_s", "cpu_s", "idle_estimate_s"):
            g[k] += st[k]
    rows = ["| stage | items | wall (this run) | CPU | idle estimate |", "|---|---|---|---|---|"]
    rows += [f"| `{n}` | {int(g['items'])} | {g['wall_s']:.0f} s | {g['cpu_s']:.0f} s | {g['idle_estimate_s']:.0f} s |"
             for n, g in groups.items()]
    rows.append(f"| all | {len(figures['stages'])} | {figures['wall_s'] / 60:.1f} min | {figures['cpu_s'] / 60:.1f} min "
                f"| **{figures['idle_estimate_s'] / 60:.1f} min** |")
    return "\n".join(rows)


markdown = stage_table  # the README block (benchmarks/readme.py)


if __name__ == "__main__":  # the table of a record: python -m benchmarks.profile_quick reports/bench/profile_quick.json
    import json

    print(stage_table(json.loads(Path(sys.argv[1]).read_text())["figures"]))
