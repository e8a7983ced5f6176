"""Run profiles: a named set of params overrides (``profiles/<name>.yaml``) applied the DVC way.

A profile is a partial params.yaml. It becomes DVC ``-S key=value`` overrides
(:func:`overrides`), so the one mechanism is DVC's own: ``dvc exp run --temp -S ...`` runs the
whole pipeline on the overridden params in a temporary copy, and the committed results in the
workspace stay as they are (the experiment's outputs live in its git ref: ``dvc exp show``,
``dvc exp apply``). The tiny test profile goes through the same function
(:func:`apply_profile`, DVC's ``apply_overrides`` on a params file) instead of a hand merge.
Every profile sets ``profile: <name>``, which the report prints in RESULTS.md.

    python -m robot.profiles quick            # print the -S overrides, one per line
    python -m robot.profiles quick --run      # dvc exp run --temp -n quick-<time> -S ...
    python -m robot.profiles plants --run     # the plant sweep: one experiment per drawn plant (docs/plants.md)
    python -m robot.profiles seeds [--run]    # a recipe, not a profile: the training-seed study
"""

from __future__ import annotations

import argparse
import datetime as dt
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import yaml

from robot.config import ParamsError, did_you_mean, workdir_root

PROFILE_DIR = "profiles"
_PLAIN = re.compile(r"^[A-Za-z_][A-Za-z0-9_.\-]*$")


def profile_path(name: str, root: Path | None = None) -> Path:
    path = (root or workdir_root()) / PROFILE_DIR / f"{name}.yaml"
    if not path.is_file():
        have = sorted(p.stem for p in path.parent.glob("*.yaml"))
        hint = did_you_mean(name, [*have, *RECIPES])
        raise ParamsError(f"{path}: no profile {name!r} (profiles: {', '.join(have) or 'none'}; recipes: "
                          f"{', '.join(RECIPES)}){hint}")
    return path


def _value(v: Any) -> str:
    """A Hydra override value: numbers/bools/null as YAML, strings quoted, lists/dicts in flow style."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if v is None:
        return "null"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return v if _PLAIN.match(v) and v.lower() not in ("true", "false", "null") else "'" + v.replace("'", "\\'") + "'"
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ",".join(f"{k}:{_value(x)}" for k, x in v.items()) + "}"
    raise ParamsError(f"profile value {v!r}: not a YAML scalar, list or mapping")


def _leaves(d: dict[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    out: list[tuple[str, Any]] = []
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out += _leaves(v, f"{prefix}{k}.")
        else:
            out.append((f"{prefix}{k}", v))
    return out


def overrides(name: str, root: Path | None = None) -> list[str]:
    """The profile as DVC ``-S`` values (``key.sub=value``), ``profile=<name>`` first."""
    data = yaml.safe_load(profile_path(name, root).read_text()) or {}
    if not isinstance(data, dict):
        raise ParamsError(f"{profile_path(name, root)}: top level must be a mapping of params sections")
    data.pop("profile", None)
    return [f"profile={name}", *(f"{k}={_value(v)}" for k, v in _leaves(data))]


def apply_profile(params_file: Path, name: str, root: Path | None = None) -> None:
    """Rewrite ``params_file`` with the profile, exactly as ``dvc exp run -S`` would."""
    from dvc.utils.hydra import apply_overrides  # dvc (and hydra): heavy, only where a profile is applied

    try:
        apply_overrides(params_file, overrides(name, root))
    except Exception as e:  # DVC's InvalidArgumentError chains Hydra's reason
        raise ParamsError(f"profiles/{name}.yaml: {e}: {e.__cause__}") from e


# Recipes: names that run a study instead of one set of overrides, each in its own process (the study
# sits in a higher layer than this module): ``python -m robot.profiles NAME [ARGS]`` runs ``python -m
# <module> [ARGS]`` (without --run: the plan).
RECIPES = {
    "seeds": "robot.cli.seeds",  # the training-seed study (docs/experiments.md "Seeds")
    "plants": "robot.cli.plants",  # the plant sweep: --run | --queue | --summarise SWEEP (docs/plants.md)
}


def run_recipe(name: str, argv: list[str]) -> int:
    """Recipe ``name`` with the arguments given after it, passed on as they are."""
    cmd = [sys.executable, "-m", RECIPES[name], *argv]
    print("+ " + " ".join(cmd), file=sys.stderr)
    return subprocess.call(cmd, cwd=workdir_root())


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] and argv[0] in RECIPES:
        return run_recipe(argv[0], argv[1:])
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("name", help="profiles/<name>.yaml")
    ap.add_argument("--run", action="store_true", help="dvc exp run --temp with the overrides")
    ap.add_argument("dvc_args", nargs="*", help="extra arguments for dvc exp run (after --)")
    args = ap.parse_args(argv)
    try:
        ov = overrides(args.name)
    except ParamsError as e:  # a typo in the name or in the profile: the reason, not a traceback
        print(f"{ap.prog}: error: {e}", file=sys.stderr)
        return 2
    if not args.run:
        print("\n".join(ov))
        return 0
    name = f"{args.name}-{dt.datetime.now().strftime('%Y%m%d-%H%M%S')}"
    cmd = ["dvc", "exp", "run", "--temp", "-n", name, *[a for o in ov for a in ("-S", o)], *args.dvc_args]
    print("+ " + " ".join(cmd), file=sys.stderr)
    return subprocess.call(cmd, cwd=workdir_root())


if __name__ == "__main__":
    sys.exit(main())
