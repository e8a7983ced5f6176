"""Two runs of one commit compared (issue 25): every tracking cell within a stated tolerance.

    python -m robot.studies.rerun reports/metrics/tracking.json OTHER/reports/metrics/tracking.json
    python -m robot.studies.rerun A B --rel 0.01 --abs-mm 0.05   # the tolerances (default: seeds.rerun_*)

A cell (level × controller) agrees when its mean e_mean differs by at most ``rel`` of the first
run's value or by ``abs_mm`` (the larger): "within 1 % (or 0.05 mm)". A cell in one run only is a
disagreement. The seeds study runs the same comparison between the committed tracking.json and its
own run of the default seed (``seeds.json`` ``default_seed_rerun``): on one machine, that is a rerun
of training and evaluation from the same feature tables. Exit status 1 when a cell disagrees.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from robot.config import load_params
from robot.studies.config import seeds_config

METRIC, STAT = "e_mean_mm", "mean"
NOT_LEVELS = ("paired", "trend", "meta")  # tracking.json's keys that are not levels


def _cells(tracking: dict[str, Any]) -> dict[tuple[str, str], float]:
    return {(lv, label): float(c[METRIC][STAT]) for lv, by in tracking.items() if lv not in NOT_LEVELS
            for label, c in by.items() if isinstance(c, dict) and METRIC in c}


def compare_tracking(first: dict[str, Any], second: dict[str, Any], rel: float, abs_mm: float,
                     controllers: list[str] | None = None) -> dict[str, Any]:
    """Cell by cell, ``second`` against ``first`` (tracking.json dicts); ``controllers``: only these."""
    if rel < 0 or abs_mm < 0:
        raise ValueError(f"tolerances must be >= 0, got rel {rel}, abs_mm {abs_mm}")
    a, b = _cells(first), _cells(second)
    keys = sorted(set(a) | set(b))
    if controllers is not None:
        keys = [k for k in keys if k[1] in controllers]
    rows = []
    for lv, label in keys:
        va, vb = a.get((lv, label), math.nan), b.get((lv, label), math.nan)
        diff = vb - va
        ok = math.isfinite(diff) and abs(diff) <= max(rel * abs(va), abs_mm)
        rows.append({"level": lv, "controller": label, "first": va, "second": vb, "diff": diff,
                     "identical": va == vb, "within": ok})
    finite = [abs(r["diff"]) for r in rows if math.isfinite(r["diff"])]
    return {"metric": f"{METRIC}.{STAT}", "rel": rel, "abs_mm": abs_mm, "n_cells": len(rows),
            "n_within": sum(r["within"] for r in rows), "n_identical": sum(r["identical"] for r in rows),
            "max_abs_diff_mm": max(finite) if finite else math.nan, "within": bool(rows) and all(r["within"] for r in rows),
            "rows": rows}


def render(res: dict[str, Any]) -> str:
    lines = [f"| level | controller | first | second | diff (mm) | within {res['rel']:.0%} or {res['abs_mm']} mm |",
             "|---|---|---|---|---|---|"]
    for r in res["rows"]:
        mark = "identical" if r["identical"] else ("yes" if r["within"] else "**no**")
        lines.append(f"| {r['level']} | {r['controller']} | {r['first']:.4f} | {r['second']:.4f} | "
                     f"{r['diff']:+.4f} | {mark} |")
    lines.append(f"\n{res['n_within']} of {res['n_cells']} cells within ({res['n_identical']} identical); "
                 f"largest |diff| {res['max_abs_diff_mm']:.4g} mm")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m robot.studies.rerun", description=__doc__.splitlines()[0])
    ap.add_argument("first", type=Path, help="a tracking.json (e.g. the committed reports/metrics/tracking.json)")
    ap.add_argument("second", type=Path, help="the rerun's tracking.json")
    ap.add_argument("--rel", type=float, default=None, help="relative tolerance (default: seeds.rerun_rel)")
    ap.add_argument("--abs-mm", type=float, default=None, help="absolute tolerance in mm (default: seeds.rerun_abs_mm)")
    args = ap.parse_args(argv)
    for p in (args.first, args.second):
        if not p.is_file():
            ap.error(f"{p}: no such file")
    cfg = seeds_config(load_params()) if args.rel is None or args.abs_mm is None else None
    rel = args.rel if args.rel is not None else cfg.rerun_rel
    abs_mm = args.abs_mm if args.abs_mm is not None else cfg.rerun_abs_mm
    res = compare_tracking(json.loads(args.first.read_text()), json.loads(args.second.read_text()), rel, abs_mm)
    print(render(res))
    return 0 if res["within"] else 1


if __name__ == "__main__":
    sys.exit(main())
