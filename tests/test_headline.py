"""reports/metrics/headline.json: the few numbers `dvc metrics show` prints (robot/reports/headline.py)."""

from __future__ import annotations

import json

from robot.reports.headline import headline, paper_controllers

CONTROLLERS = ("PHY", "PURE_NN", "HYBRID", "ORACLE")
LEVELS = ("easy", "medium", "extreme")


def _e(lv: str, c: str) -> float:
    """A distinct e_mean per level × controller (issue 32: one value for every cell hid a headline that
    read the last controller, or the last level, for every column)."""
    return 1.23456789 + 10 * LEVELS.index(lv) + CONTROLLERS.index(c)


def _tracking() -> dict:
    levels = {lv: {c: {"e_mean_mm": {"mean": _e(lv, c), "std": 0.5, "n": 10, "median": 1.0}, "failed": {"count": 0}}
                   for c in CONTROLLERS} for lv in LEVELS}
    return {**levels, "paired": {"easy": {}}, "meta": {"mlflow": {"mlflow_run_id": "abc"}}}


def test_headline_holds_numbers_only_for_the_paper_controllers():
    """Each column holds its own controller's and level's e_mean (a headline reading the last controller
    for every column gave PHY HYBRID's value; the fixture's distinct cells make that fail), no ORACLE."""
    counts = {"reproduced": 4, "partly": 7, "not reproduced": 3}
    h = headline(_tracking(), ["PHY", "PURE_NN", "HYBRID"], list(LEVELS), counts)
    for lv in LEVELS:
        assert h[lv] == {c: round(_e(lv, c), 4) for c in ("PHY", "PURE_NN", "HYBRID")}  # no ORACLE column
    assert h["easy"]["PHY"] == 1.2346 and h["extreme"]["HYBRID"] == 23.2346
    assert h["claims"] == {"reproduced": 4, "partly": 7, "not_reproduced": 3, "not_evaluated": 0}
    leaves = [v for d in h.values() for v in d.values()]
    assert len(leaves) == 13 and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in leaves)
    assert "abc" not in json.dumps(h)


def test_headline_leaves_out_a_level_that_did_not_run():
    h = headline({"easy": {"PHY": {"e_mean_mm": {"mean": float("nan")}}}}, ["PHY"], ["easy", "medium"], {})
    assert set(h) == {"claims"}


def test_paper_controllers_from_the_registry_specs_and_flat_labels():
    specs = {"PHY": {"paper": True}, "ORACLE": {"paper": False, "reference": True}, "HYBRID": {"paper": True}}
    assert paper_controllers(specs) == ["PHY", "HYBRID"]
    assert paper_controllers({"PHY": "phy", "X": "x"}) == ["PHY"]


def test_paper_controllers_read_the_spec_flag_not_the_name_and_fall_back_to_the_paper_three():
    """A spec's ``paper`` flag decides, whatever its label (mutant: the label decides for specs too), and
    params without any paper controller give the paper's three (mutant: the fallback lost; issue 32)."""
    specs = {"PURE_NN": {"paper": False}, "MINE": {"paper": True}, "HYBRID": {"paper": True}}
    assert paper_controllers(specs) == ["MINE", "HYBRID"]
    assert paper_controllers({}) == paper_controllers(None) == ["PHY", "PURE_NN", "HYBRID"]
    assert paper_controllers({"X": {"paper": False}}) == ["PHY", "PURE_NN", "HYBRID"]
