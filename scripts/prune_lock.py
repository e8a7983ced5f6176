"""Drop dvc.lock entries of stages dvc.yaml no longer defines (issue 30: DVC's per-stage overhead).

DVC keeps a lock entry for every stage it ever ran: when a matrix item is renamed (a controller label
changes) the old item's entry stays, and every later stage pays for it, because DVC loads and rewrites
the whole dvc.lock after each stage (docs/architecture.md, "DVC's per-stage cost"). Nothing reads a
stale entry: `dvc status` and `dvc repro` look up the stages dvc.yaml defines. This script deletes them
through DVC's own round-trip YAML (the rest of the file is left byte for byte as DVC wrote it);
scripts/repro.sh runs it after each `dvc repro`, and tests/test_pipeline_deps.py checks the committed
lock has none.

    python scripts/prune_lock.py            # prune, print what went
    python scripts/prune_lock.py --check    # exit 1 and list them, change nothing
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def defined_stages(root: Path) -> set[str]:
    """Names (``stage`` or ``stage@item``) of every stage dvc.yaml defines, matrix items expanded."""
    from dvc.repo import Repo

    with Repo(str(root)) as repo:
        return {s.addressing.split(":")[-1] for s in repo.index.stages if s.path.endswith("dvc.yaml")}


def stale_entries(root: Path) -> list[str]:
    """Lock entries with no stage in dvc.yaml, in the lock's order."""
    import yaml

    lock = root / "dvc.lock"
    if not lock.exists():
        return []
    stages = (yaml.safe_load(lock.read_text()) or {}).get("stages") or {}
    defined = defined_stages(root)
    return [name for name in stages if name not in defined]


def prune(root: Path) -> list[str]:
    """Remove the stale entries from dvc.lock with DVC's round-trip loader; returns their names."""
    from dvc.utils.serialize import modify_yaml

    stale = stale_entries(root)
    if stale:
        with modify_yaml(str(root / "dvc.lock")) as data:
            for name in stale:
                del data["stages"][name]
    return stale


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="list stale entries and exit 1 if any; change nothing")
    ap.add_argument("--root", type=Path, default=ROOT, help="the repository (default: this checkout)")
    args = ap.parse_args(argv)
    if not (args.root / "dvc.yaml").is_file():
        ap.error(f"{args.root}: no dvc.yaml")
    names = stale_entries(args.root) if args.check else prune(args.root)
    verb = "stale" if args.check else "removed"
    print(f"dvc.lock: {len(names)} {verb}" + (": " + ", ".join(names) if names else ""))
    return 1 if (args.check and names) else 0


if __name__ == "__main__":
    sys.exit(main())
