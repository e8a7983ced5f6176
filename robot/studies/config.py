"""``seeds:`` of params.yaml: the training-seed study (``python -m robot.profiles seeds --run``)."""

from __future__ import annotations

import dataclasses
from typing import Any

from robot.config import ParamsError, load_section


@dataclasses.dataclass(frozen=True)
class SeedsConfig:
    """K training seeds per trained mode, each evaluated; one summary (docs/experiments.md, "Seeds")."""

    train_seeds: list[int]  # train.fit.seed values; K >= 3 (the default dvc repro trains train.fit.seed only)
    tasks: list[str]  # evaluate tasks run per seed (a subset of evaluate.tasks; tracking is required)
    out_dir: str  # models, items and per-seed summaries of the study (git- and DVC-ignored)
    summary: str  # the summary JSON (reports/metrics/seeds.json)
    train_workers: int  # trainings run at once, each one thread in its own process (0: all cores)
    rerun_rel: float  # a rerun's e_mean mean agrees within this share of the committed value ...
    rerun_abs_mm: float  # ... or within this many mm (robot/studies/rerun.py)
    bootstrap: int  # resamples of the two-way (seeds × targets) bootstrap
    seed: int  # its random stream
    level: float  # two-sided confidence level of its intervals

    def validate(self, name: str = "seeds") -> None:
        if len(self.train_seeds) < 3 or len(set(self.train_seeds)) != len(self.train_seeds):
            raise ParamsError(f"{name}.train_seeds: at least 3 distinct seeds, got {self.train_seeds}")
        if "tracking" not in self.tasks:
            raise ParamsError(f"{name}.tasks: must include tracking (the summary's cells), got {self.tasks}")
        if self.train_workers < 0:
            raise ParamsError(f"{name}.train_workers: 0 (all cores) or a positive count, got {self.train_workers}")
        if self.rerun_rel < 0 or self.rerun_abs_mm < 0:
            raise ParamsError(f"{name}.rerun_rel / {name}.rerun_abs_mm: >= 0, got {self.rerun_rel}, {self.rerun_abs_mm}")
        if self.bootstrap < 100:
            raise ParamsError(f"{name}.bootstrap: at least 100 resamples, got {self.bootstrap}")
        if not 0.5 < self.level < 1.0:
            raise ParamsError(f"{name}.level: in (0.5, 1), got {self.level}")
        if not self.out_dir or not self.summary:
            raise ParamsError(f"{name}.out_dir / {name}.summary: non-empty paths")


def seeds_config(params: dict[str, Any]) -> SeedsConfig:
    return load_section(SeedsConfig, "seeds", params)
