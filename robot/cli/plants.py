"""The plant sweep's command (``python -m robot.profiles plants [--run | --queue | --summarise SWEEP]``).

The library is :mod:`robot.experiments.plants`; params are validated here, above it (docs/plants.md).
"""

from __future__ import annotations

import argparse
import datetime as dt
import sys

from robot.config import workdir_root
from robot.experiments.plants import (
    FIGURE,
    SUMMARY,
    collect_sweep,
    draw_plants,
    plant_overrides,
    run_sweep,
    sweep_names,
    write_summary,
)
from robot.params import load_checked
from robot.studies.plant_reasons import add_reasons


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="the plant sweep (robot.experiments.plants)")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--run", action="store_true", help="dvc exp run --temp every plant, then summarise")
    mode.add_argument("--queue", action="store_true", help="dvc exp run --queue every plant (run: dvc queue start)")
    mode.add_argument("--summarise", metavar="SWEEP", help="summarise the experiments of an earlier sweep")
    ap.add_argument("--sweep", help="sweep id for --run/--queue (default: the time)")
    args = ap.parse_args(argv)
    root = workdir_root()
    p = load_checked()
    cfg = p.plants
    sweep = args.summarise or args.sweep or dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    if not (args.run or args.queue or args.summarise):
        # the plants are drawn around sim.plant as read (the -S overrides are of the raw tree)
        for name, values in zip(sweep_names(cfg, sweep), draw_plants(cfg, p.raw["sim"]["plant"])):
            print(name, " ".join(f"-S {o}" for o in plant_overrides(values, cfg, root)))
        return 0
    records = None
    if args.run or args.queue:
        records = run_sweep(root, p, sweep, queue=args.queue)
        if args.queue:
            print(f"queued; run them with `dvc queue start -j N`, then "
                  f"`python -m robot.cli.plants --summarise {sweep}`")
            return 0
    summary = add_reasons(root, collect_sweep(root, cfg, sweep, records))  # the measured why per plant
    write_summary(summary, root)
    print(f"plants: {SUMMARY}, {FIGURE}: headroom on {summary['counts']['with_headroom']} of "
          f"{summary['counts']['evaluated']} plants, advantage on {summary['counts']['advantage_where_headroom']}")
    return 0 if records is None or all(r["returncode"] == 0 for r in records) else 1


if __name__ == "__main__":
    sys.exit(main())
