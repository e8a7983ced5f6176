"""`robot …` — the one command-line entry point (the top layer: nothing in robot/ imports it).

One module per command group registers its subcommands through ``register(subparsers, name)``;
this table is the only list of them. Modules are imported lazily, so `robot --help` stays fast
and a broken optional device does not break unrelated commands. Mistyped subcommands, options
and choice values get a "did you mean"; an unknown option is reported with the subcommand's own
usage. Exit codes: :mod:`robot.cli.exits` (docs/cli.md).
"""

from __future__ import annotations

import argparse
import difflib
import importlib
import sys
import tomllib
from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as dist_version
from pathlib import Path
from typing import Any

from robot.config import did_you_mean  # re-exported: the one suggestion of every unknown name

# subcommand name -> module that defines register(subparsers, name) for it
COMMANDS: dict[str, str] = {
    # the bench (robot/cli/bench.py; each takes --bench serial | emulator)
    "find-port": "robot.cli.bench",
    "calibrate-servos": "robot.cli.bench",
    "check": "robot.cli.bench",
    "record": "robot.cli.bench",
    "bench-eval": "robot.cli.bench",
    "curate": "robot.cli.curate",  # curate one session folder
    "view": "robot.cli.view",  # a session (raw or curated) as a Rerun recording
}




class RobotParser(argparse.ArgumentParser):
    """argparse with suggestions (Python 3.11's has none): invalid choices and subcommands."""

    def _check_value(self, action: argparse.Action, value: Any) -> None:
        if action.choices is not None and value not in action.choices:
            choices = ", ".join(map(repr, action.choices))
            raise argparse.ArgumentError(
                action, f"invalid choice: {value!r} (choose from {choices}){did_you_mean(str(value), action.choices)}")

    def option_strings(self) -> list[str]:
        return [s for a in self._actions for s in a.option_strings]


def unknown_options(parser: RobotParser, extra: list[str]) -> str:
    """The message for options ``parser`` does not know, with the closest known one for each."""
    known = parser.option_strings()
    hints = [f"{close[0]} (for {x.split('=', 1)[0]})" for x in extra if x.startswith("-")
             for close in [difflib.get_close_matches(x.split("=", 1)[0], known, n=1, cutoff=0.6)] if close]
    return f"unrecognized arguments: {' '.join(extra)}" + (f" (did you mean {', '.join(hints)}?)" if hints else "")


def version() -> str:
    try:
        return dist_version("robot")
    except PackageNotFoundError:  # a source checkout that was never installed
        return tomllib.loads((Path(__file__).resolve().parents[2] / "pyproject.toml").read_text())["project"]["version"]


def build_parser() -> RobotParser:
    parser = RobotParser(prog="robot", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"robot {version()}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=RobotParser)
    for name, module in COMMANDS.items():
        mod = importlib.import_module(module)
        mod.register(sub, name)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:  # the subcommand's own usage, not the top level's
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        command = sub.choices[args.command]
        command.error(unknown_options(command, extra))
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
