"""RESULTS.md's sections of the studies that run after `dvc repro`: training seeds and the plant sweep.

Both studies write a summary the report reads (``reports/metrics/seeds.json``, ``plants.json``, git
tracked, deps of the report stage): until a study has run, its file is a placeholder
``{"status": "not_run", "recipe": ...}`` and the section says how to run it. After a study, `dvc repro
report` (its dep changed) regenerates RESULTS.md with the section.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from robot.experiments.plants import results_section
from robot.seed_report import feature_tables_md5, seeds_section
from robot.studies.plant_reasons import reason_lines

SEEDS_JSON = Path("reports/metrics/seeds.json")
PLANTS_JSON = Path("reports/metrics/plants.json")
FEATURES = Path("data/features")
NOT_RUN = "not_run"


def placeholder(recipe: str) -> dict[str, Any]:
    """The summary file of a study that has not run yet."""
    return {"status": NOT_RUN, "recipe": recipe}


def _read(path: Path) -> dict[str, Any]:
    """A study's summary; a missing file is an error naming it (the report stage declares it as a dep)."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: missing (a study summary, or its placeholder {placeholder('...')})")
    return json.loads(path.read_text())


def plants_lines(path: Path) -> list[str]:
    summary = _read(path)
    if summary.get("status") == NOT_RUN:
        return ["## Plant sweep", "", f"Not run: `{summary['recipe']}` runs the pipeline on K plants drawn "
                "around the default twin (docs/plants.md)."]
    why = reason_lines(summary)
    lines = results_section(summary).rstrip().splitlines() + (["", *why] if why else [])
    return lines[:2] + partial_line(summary) + lines[2:]


def partial_line(summary: dict[str, Any]) -> list[str]:
    """A sweep that has not run all of its ``k`` drawn plants yet says so first (it resumes under its id)."""
    planned = summary["k"] + (1 if summary.get("include_default") else 0)
    ran = summary["counts"]["plants"]
    if ran >= planned:
        return []
    return [f"**Partial sweep: {ran} of its {planned} plants ran**; the verdicts below are theirs alone. "
            f"`python -m robot.profiles plants --run --sweep {summary['sweep']}` runs the rest (docs/plants.md).", ""]


def seeds_lines(path: Path, features_dir: Path) -> list[str]:
    summary = _read(path)
    if summary.get("status") == NOT_RUN:
        return ["## Training seeds", "", f"Not run: `{summary['recipe']}` trains and evaluates K training "
                "seeds (docs/experiments.md)."]
    md5 = feature_tables_md5(features_dir) if features_dir.is_dir() else None
    return seeds_section(path, md5)


def study_sections(root: Path) -> list[str]:
    """Markdown lines of both studies' sections, for RESULTS.md (after the claims and findings)."""
    root = Path(root)
    return [*seeds_lines(root / SEEDS_JSON, root / FEATURES), "", *plants_lines(root / PLANTS_JSON), ""]
