"""`robot …` — the one command-line entry point (the top layer: nothing in robot/ imports it).

One module per command group registers its subcommands through ``register(subparsers, name)``;
this table is the only list of them. Modules are imported lazily, so `robot --help` stays fast
and a broken optional device does not break unrelated commands.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# subcommand name -> module that defines register(subparsers, name) for it
COMMANDS: dict[str, str] = {
    # the bench (robot/cli/bench.py; each takes --bench sim)
    "find-port": "robot.cli.bench",
    "calibrate-servos": "robot.cli.bench",
    "check": "robot.cli.bench",
    "record": "robot.cli.bench",
    "bench-eval": "robot.cli.bench",
    "curate": "robot.cli.curate",  # curate one session folder
}


def version() -> str:
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("robot")
    except PackageNotFoundError:  # a source checkout that was never installed
        import tomllib
        from pathlib import Path

        return tomllib.loads((Path(__file__).resolve().parents[2] / "pyproject.toml").read_text())["project"]["version"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="robot", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"robot {version()}")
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
