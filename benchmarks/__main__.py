"""Run registered benchmarks: python -m benchmarks [NAME ...]."""

from __future__ import annotations

import argparse
import importlib
import json
import sys

from benchmarks import BENCHMARKS
from benchmarks.common import write_record


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__)
    ap.add_argument("names", nargs="*", help=f"benchmarks to run (default: all of {BENCHMARKS})")
    args = ap.parse_args(argv)
    names = args.names or BENCHMARKS
    unknown = [n for n in names if n not in BENCHMARKS]
    if unknown:
        ap.error(f"unknown benchmark(s) {unknown}; known: {BENCHMARKS}")
    for name in names:
        print(f"== {name}", flush=True)
        figures = importlib.import_module(f"benchmarks.{name}").run()
        path = write_record(name, figures)
        print(json.dumps(figures, indent=2))
        print(f"-> {path}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
