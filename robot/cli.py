"""`robot …` — the one command-line entry point.

Each subcommand lives beside the code it drives and registers itself through a
``register(subparsers)`` function; this table is the only list of them. Modules are
imported lazily, so `robot --help` stays fast and a broken optional device does not
break unrelated commands.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# subcommand name -> module that defines register(subparsers) for it
COMMANDS: dict[str, str] = {
    # the bench (robot/bench/commands.py; each takes --bench sim)
    "find-port": "robot.bench.commands",
    "calibrate-servos": "robot.bench.commands",
    "check": "robot.bench.commands",
    "record": "robot.bench.commands",
    "bench-eval": "robot.bench.commands",
    "curate": "robot.data.cli",  # curate one session folder (robot/data/cli.py)
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="robot", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name, module in COMMANDS.items():
        mod = importlib.import_module(module)
        mod.register(sub, name)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
