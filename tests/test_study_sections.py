"""RESULTS.md's sections of the studies (robot/studies/sections.py): placeholder, missing file, a real summary."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from robot.studies.sections import (
    PLANTS_JSON,
    SEEDS_JSON,
    placeholder,
    plants_lines,
    seeds_lines,
    study_sections,
)


def test_placeholders_say_how_to_run_each_study(tmp_path: Path) -> None:
    (tmp_path / SEEDS_JSON).parent.mkdir(parents=True)
    (tmp_path / SEEDS_JSON).write_text(json.dumps(placeholder("python -m robot.profiles seeds --run")))
    (tmp_path / PLANTS_JSON).write_text(json.dumps(placeholder("python -m robot.profiles plants --run")))
    text = "\n".join(study_sections(tmp_path))
    assert "## Training seeds" in text and "Not run: `python -m robot.profiles seeds --run`" in text
    assert "## Plant sweep" in text and "Not run: `python -m robot.profiles plants --run`" in text


def test_a_missing_summary_is_an_error_naming_it(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="plants.json"):
        plants_lines(tmp_path / "plants.json")


def test_committed_files_are_read(tmp_path: Path) -> None:
    """The committed summaries (or placeholders) render: the report stage reads exactly these files."""
    root = Path(__file__).resolve().parents[1]
    seeds = "\n".join(seeds_lines(root / SEEDS_JSON, tmp_path / "no-features"))
    plants = "\n".join(plants_lines(root / PLANTS_JSON))
    assert seeds.startswith("## Training seeds") and plants.startswith("## Plant sweep")


def test_a_partial_sweep_says_so_first() -> None:
    from robot.studies.sections import partial_line

    summary = {"sweep": "s16", "k": 5, "include_default": False, "counts": {"plants": 2}}
    line = partial_line(summary)[0]
    assert line.startswith("**Partial sweep: 2 of its 5 plants ran**") and "--sweep s16" in line
    assert partial_line({**summary, "counts": {"plants": 5}}) == []
    assert partial_line({**summary, "include_default": True, "counts": {"plants": 5}})[0].startswith(
        "**Partial sweep: 5 of its 6 plants")
