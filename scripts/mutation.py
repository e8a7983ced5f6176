"""Mutation testing of the core with mutmut (issue 32; docs/mutation.md). Not part of CI: minutes per module.

Each module runs on its own: a copy of the work tree (tracked + untracked, not ignored) under
``--work`` gets a ``[tool.mutmut]`` section that mutates that one file and runs only the fast tests
that cover it (:data:`MODULES`), then ``mutmut run``. mutmut runs, for each mutant, only the tests
that reached the mutated function in a clean run. The outcome per module (killed / survived /
timeout / no tests, and each survivor's diff) is merged into ``reports/bench/mutation.json``.

    python scripts/mutation.py [NAME ...]          # default: every module, in MODULES order
    python scripts/mutation.py --list
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REPORT = ROOT / "reports" / "bench" / "mutation.json"
# per module, the survivors read as equivalent: {"<mutant key>": "why it cannot change behaviour"}
EQUIVALENT = ROOT / "scripts" / "mutation_equivalent"

# name → (file mutated, fast tests that cover it). The controller and its solver last (issue 32).
MODULES: dict[str, tuple[str, list[str]]] = {
    "headline": ("robot/reports/headline.py", ["tests/test_headline.py"]),
    "stats": ("robot/experiments/stats.py", ["tests/test_stats.py", "tests/test_metrics.py", "tests/test_outcomes.py"]),
    "metrics": ("robot/experiments/metrics.py", ["tests/test_metrics.py", "tests/test_outcomes.py",
                                                 "tests/test_metrics_edges.py"]),
    "pcc": ("robot/kinematics/pcc.py", ["tests/test_kinematics.py", "tests/test_kinematics_edges.py"]),
    "bounds": ("robot/kinematics/bounds.py", ["tests/test_bounds.py", "tests/test_kinematics.py",
                                              "tests/test_bounds_edges.py"]),
    "protocol": ("robot/motors/protocol.py", ["tests/test_protocol.py", "tests/test_firmware.py",
                                              "tests/test_protocol_edges.py"]),
    "tables": ("robot/reports/tables.py", ["tests/test_reports.py", "tests/test_bench_tables.py",
                                          "tests/test_reports_edges.py"]),
    "results": ("robot/reports/results.py", ["tests/test_reports.py", "tests/test_reports_edges.py"]),
    "curation_signals": ("robot/data/curation_signals.py",  # the pure-function tests (no recorded session)
                         [*(f"tests/test_curation.py::{t}" for t in (
                             "test_inverse_pcc_roundtrip", "test_chain_unwrap_headings",
                             "test_estimate_latency_recovers_lag", "test_detect_jams_synthetic",
                             "test_true_frame_times_read_the_capture_phase_under_either_key")),
                          "tests/test_partial_frames.py::test_infer_missing_nodes_synthetic",
                          "tests/test_latency_servo.py", "tests/test_curation_signals_edges.py", "-m", "not slow"]),
    "reader": ("robot/session/reader.py", ["tests/test_session.py", "tests/test_session_input.py",
                                          "tests/test_session_reader_edges.py"]),
    "solver": ("robot/control/solver.py", ["tests/test_solver.py", "tests/test_control_edges.py"]),
    "controller": ("robot/control/controller.py", ["tests/test_control.py", "tests/test_solver.py",
                                                  "tests/test_control_edges.py"]),
}
# what the tests read besides robot/ and tests/ (mutmut copies those two)
ALSO_COPY = ["params.yaml", "dvc.yaml", "profiles", "stages", "benchmarks", "README.md", "docs", ".importlinter",
             "reports/bench"]  # test_bench_tables reads the benchmark records
STATUS = {1: "killed", 3: "killed", 0: "survived", 5: "no_tests", 33: "no_tests", 36: "timeout",
          -24: "timeout", 24: "timeout", 152: "timeout", 255: "timeout", 37: "killed", -11: "crashed",
          -9: "crashed", None: "not_checked"}


def _copy_tree(dest: Path) -> None:
    out = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT, capture_output=True,
                         text=True, check=True).stdout
    for rel in out.splitlines():
        src = ROOT / rel
        if src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)


def _config(path: str, tests: list[str], timeout_multiplier: float) -> str:
    def arr(xs: list[str]) -> str:
        return "[" + ", ".join(json.dumps(x) for x in xs) + "]"

    return (f"\n[tool.mutmut]\nsource_paths = [\"robot\"]\nonly_mutate = [{json.dumps(path)}]\n"
            f"also_copy = {arr(ALSO_COPY)}\npytest_add_cli_args_test_selection = {arr(tests)}\n"
            f"pytest_add_cli_args = [\"-p\", \"no:xdist\", \"-p\", \"no:cacheprovider\", \"-x\", \"-q\"]\n"
            f"timeout_multiplier = {timeout_multiplier}\nprocess_isolation = \"forkserver\"\n"
            f"use_git_change_detection = false\n")


_DIFFS = """import json, sys
from mutmut.mutation.diff_apply import get_diff_for_mutant
print(json.dumps({k: get_diff_for_mutant(k, path=sys.argv[2]) for k in json.loads(sys.argv[1])}))
"""


def _outcome(work: Path, path: str) -> dict:
    """Counts per status and each survivor's changed lines (one process for all the diffs)."""
    meta = json.loads((work / "mutants" / f"{path}.meta").read_text())
    counts: dict[str, int] = {}
    for code in meta["exit_code_by_key"].values():
        status = STATUS.get(code, "suspicious")
        counts[status] = counts.get(status, 0) + 1
    alive = sorted(k for k, code in meta["exit_code_by_key"].items() if STATUS.get(code) == "survived")
    diffs = json.loads(subprocess.run([sys.executable, "-c", _DIFFS, json.dumps(alive), path], cwd=work,
                                      capture_output=True, text=True, check=True).stdout) if alive else {}
    survivors = [{"mutant": k, "diff": [ln for ln in diffs[k].splitlines()
                                        if ln[:1] in "+-" and not ln.startswith(("+++", "---"))]}
                 for k in alive]
    return {"counts": counts, "total": sum(counts.values()), "survivors": survivors}


def classify(name: str, rec: dict) -> dict:
    """``rec`` with its survivors split by ``scripts/mutation_equivalent/<name>.json`` into equivalent
    (each with its reason) and not, and the share of the non-equivalent mutants that were killed.
    A listed key that is no longer a survivor is an error: the list must follow the code."""
    path = EQUIVALENT / f"{name}.json"
    why = json.loads(path.read_text()) if path.exists() else {}
    alive = {s["mutant"] for s in rec["survivors"]}
    stale = sorted(set(why) - alive)
    if stale:
        raise ValueError(f"{path}: {len(stale)} listed mutant(s) did not survive the last run "
                         f"(e.g. {stale[0]}): remove them or rerun the module")
    for s in rec["survivors"]:
        s["equivalent"] = why.get(s["mutant"])
    counts = rec["counts"]
    caught = counts.get("killed", 0) + counts.get("timeout", 0)  # a mutant that hangs the tests is caught
    open_ = sum(1 for s in rec["survivors"] if s["equivalent"] is None)
    unreached = counts.get("no_tests", 0)  # no listed test calls the function: not killed, not equivalent
    rec["equivalent"] = len(alive) - open_
    rec["survived_not_equivalent"] = open_
    rec["non_equivalent_killed_pct"] = round(100.0 * caught / max(caught + open_ + unreached, 1), 1)
    return rec


def table(report: dict) -> str:
    """Markdown: per module in MODULES order, the last run's counts, equivalents and kill share."""
    rows = ["| module | mutants | killed (+ timeout) | survived | of which equivalent | no test reaches | "
            "non-equivalent killed | run time |", "|---|---|---|---|---|---|---|---|"]
    for name in [n for n in MODULES if n in report["modules"]]:
        rec = classify(name, dict(report["modules"][name]))
        c = rec["counts"]
        rows.append(f"| `{rec['module']}` | {rec['total']} | {c.get('killed', 0)} (+ {c.get('timeout', 0)}) | "
                    f"{c.get('survived', 0)} | {rec['equivalent']} | {c.get('no_tests', 0)} | "
                    f"{rec['non_equivalent_killed_pct']} % | {rec['wall_s'] / 60:.0f} min |")
    rows += [f"| `{MODULES[n][0]}` | not run to the end yet | | | | | | |" for n in MODULES if n not in report["modules"]]
    return "\n".join(rows)


def run_module(name: str, work_root: Path, children: int, timeout_multiplier: float) -> dict:
    path, tests = MODULES[name]
    work = work_root / name
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    _copy_tree(work)
    with (work / "pyproject.toml").open("a") as f:
        f.write(_config(path, tests, timeout_multiplier))
    env = {**os.environ, "MLFLOW_DISABLE_TELEMETRY": "true", "DO_NOT_TRACK": "true"}
    env.pop("DVC_ROOT", None)
    t0 = time.monotonic()
    with (work / "mutmut.log").open("w") as log:  # progress: tail -f it
        res = subprocess.run([str(Path(sys.executable).parent / "mutmut"), "run", "--max-children", str(children)],
                             cwd=work, env=env, stdout=log, stderr=subprocess.STDOUT)
    if not (work / "mutants" / f"{path}.meta").exists():
        raise RuntimeError(f"{name}: mutmut produced no results (rc {res.returncode}); see {work / 'mutmut.log'}")
    return classified_or_kept(name, {"module": path, "tests": tests, "wall_s": round(time.monotonic() - t0, 1),
                                     **_outcome(work, path)})


def classified_or_kept(name: str, raw: dict) -> dict:
    """The run's record classified; when the equivalents list no longer fits the run (a code change
    renumbered mutants) the raw record, kept with the reason, so an hour's run is not lost: fix the
    list, then ``--classify NAME`` reads it from reports/bench/mutation.json."""
    try:
        rec = classify(name, dict(raw))
    except ValueError as e:
        print(f"{name}: {e}; the run's results are kept unclassified: fix the list, then "
              f"`python scripts/mutation.py --classify {name}`", flush=True)
        return raw | {"classify_error": str(e)}
    rec.pop("classify_error", None)
    print(f"{name}: {rec['counts']} in {rec['wall_s']:.0f} s; {rec['survived_not_equivalent']} survivors "
          f"not read as equivalent; {rec['non_equivalent_killed_pct']} % of the rest killed", flush=True)
    return rec


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="scripts/mutation.py", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("names", nargs="*", help=f"modules (default: all of {', '.join(MODULES)})")
    ap.add_argument("--work", type=Path, default=Path(os.environ.get("TMPDIR", "/tmp")) / "robot-mutation")
    ap.add_argument("--children", type=int, default=2, help="mutants tested in parallel")
    ap.add_argument("--timeout-multiplier", type=float, default=30.0, help="mutmut's: a mutant's CPU limit "
                    "is (clean tests' time + 1 s) × this × 2, its wall limit half that. 30, not mutmut's 10: on a "
                    "loaded machine (or at nice 19 beside other work) 10 turned two thirds of the mutants into "
                    "spurious timeouts, which count as caught")
    ap.add_argument("--list", action="store_true")
    ap.add_argument("--table", action="store_true", help="no run: the summary as docs/mutation.md's Markdown table")
    ap.add_argument("--classify", action="store_true", help="no run: reclassify the last run's survivors "
                    "of the named modules (default: all in the summary) against scripts/mutation_equivalent/")
    args = ap.parse_args(argv)
    if args.list:
        for name, (path, tests) in MODULES.items():
            print(f"{name:18s} {path:36s} {' '.join(tests)}")
        return 0
    unknown = [n for n in args.names if n not in MODULES]
    if unknown:
        ap.error(f"unknown module(s) {unknown}; known: {', '.join(MODULES)}")
    report = json.loads(REPORT.read_text()) if REPORT.exists() else {"tool": "mutmut", "modules": {}}
    if args.table:
        print(table(report))
        return 0
    if args.classify:
        for name in args.names or list(report["modules"]):
            rec = classify(name, report["modules"][name])
            rec.pop("classify_error", None)
            print(f"{name}: {rec['equivalent']} equivalent, {rec['survived_not_equivalent']} open, "
                  f"{rec['counts'].get('no_tests', 0)} unreached; "
                  f"{rec['non_equivalent_killed_pct']} % of the non-equivalent killed")
        REPORT.write_text(json.dumps(report, indent=2) + "\n")
        return 0
    for name in args.names or list(MODULES):
        rec = run_module(name, args.work, args.children, args.timeout_multiplier)
        # read again before writing: modules run side by side each add their own entry
        report = json.loads(REPORT.read_text()) if REPORT.exists() else {"tool": "mutmut", "modules": {}}
        report["modules"][name] = rec
        REPORT.parent.mkdir(parents=True, exist_ok=True)
        REPORT.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
