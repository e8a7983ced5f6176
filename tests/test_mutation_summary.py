"""scripts/mutation.py's summary: survivors split by the equivalents list, and the kill share it reports
(issue 32's "≥ 90 % of the non-equivalent mutants killed" is read from it)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _mutation(monkeypatch: pytest.MonkeyPatch, equivalent_dir: Path):
    spec = importlib.util.spec_from_file_location("mutation_script", ROOT / "scripts" / "mutation.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    monkeypatch.setattr(mod, "EQUIVALENT", equivalent_dir)
    return mod


def _rec() -> dict:
    return {"counts": {"killed": 80, "survived": 3, "timeout": 2, "no_tests": 5},
            "survivors": [{"mutant": "m.x_f__mutmut_1", "diff": []}, {"mutant": "m.x_f__mutmut_2", "diff": []},
                          {"mutant": "m.x_g__mutmut_7", "diff": []}]}


def test_equivalent_survivors_leave_the_denominator_unreached_ones_do_not(tmp_path, monkeypatch):
    mod = _mutation(monkeypatch, tmp_path)
    (tmp_path / "toy.json").write_text(json.dumps({"m.x_f__mutmut_1": "same NaN", "m.x_g__mutmut_7": "default"}))
    rec = mod.classify("toy", _rec())
    assert rec["equivalent"] == 2 and rec["survived_not_equivalent"] == 1
    # (80 killed + 2 timeouts) / (82 + 1 open survivor + 5 that no test reaches)
    assert rec["non_equivalent_killed_pct"] == round(100 * 82 / 88, 1)
    assert [s["equivalent"] for s in rec["survivors"]] == ["same NaN", None, "default"]


def test_no_list_means_every_survivor_counts_against_the_tests(tmp_path, monkeypatch):
    rec = _mutation(monkeypatch, tmp_path).classify("absent", _rec())
    assert rec["equivalent"] == 0 and rec["non_equivalent_killed_pct"] == round(100 * 82 / 90, 1)


def test_a_listed_mutant_that_no_longer_survives_is_an_error(tmp_path, monkeypatch):
    mod = _mutation(monkeypatch, tmp_path)
    (tmp_path / "toy.json").write_text(json.dumps({"m.x_h__mutmut_9": "was equivalent once"}))
    with pytest.raises(ValueError, match=r"toy\.json: 1 listed mutant\(s\) did not survive.*m\.x_h__mutmut_9"):
        mod.classify("toy", _rec())


def test_a_run_whose_list_went_stale_is_kept_unclassified_then_classified(tmp_path, monkeypatch):
    """A code change renumbers mutants: the run's record is kept with the reason (not lost after the run),
    and once the list is fixed the same record classifies and loses the reason."""
    mod = _mutation(monkeypatch, tmp_path)
    (tmp_path / "toy.json").write_text(json.dumps({"m.x_h__mutmut_9": "was equivalent once"}))
    kept = mod.classified_or_kept("toy", _rec() | {"wall_s": 60.0})
    assert "did not survive" in kept["classify_error"] and kept["counts"] == _rec()["counts"]
    assert "non_equivalent_killed_pct" not in kept
    (tmp_path / "toy.json").write_text(json.dumps({"m.x_f__mutmut_1": "same NaN"}))
    rec = mod.classified_or_kept("toy", kept)
    assert "classify_error" not in rec and rec["equivalent"] == 1 and rec["survived_not_equivalent"] == 2


def test_the_committed_lists_match_the_committed_summary(monkeypatch):
    """Every key in scripts/mutation_equivalent/ is a survivor of reports/bench/mutation.json (a list
    written before its module's first complete run waits for that run: it cannot be checked yet)."""
    mod = _mutation(monkeypatch, ROOT / "scripts" / "mutation_equivalent")
    report = json.loads((ROOT / "reports" / "bench" / "mutation.json").read_text())
    lists = sorted((ROOT / "scripts" / "mutation_equivalent").glob("*.json"))
    assert lists and any(p.stem in report["modules"] for p in lists)
    for path in lists:
        if path.stem in report["modules"]:
            mod.classify(path.stem, report["modules"][path.stem])


def test_table_rows_per_module_and_the_modules_not_run(tmp_path, monkeypatch):
    mod = _mutation(monkeypatch, tmp_path)
    monkeypatch.setattr(mod, "MODULES", {"toy": ("robot/toy.py", []), "later": ("robot/later.py", [])})
    (tmp_path / "toy.json").write_text(json.dumps({"m.x_f__mutmut_1": "same NaN"}))
    rec = {**_rec(), "module": "robot/toy.py", "total": 90, "wall_s": 600.0}
    lines = mod.table({"modules": {"toy": rec}}).splitlines()
    assert lines[2] == f"| `robot/toy.py` | 90 | 80 (+ 2) | 3 | 1 | 5 | {round(100 * 82 / 89, 1)} % | 10 min |"
    assert lines[3].startswith("| `robot/later.py` | not run to the end yet |")
