"""Edge cases and exact values of robot/reports/tables.py and robot/reports/results.py that its main tests left open:
each test here kills mutants that survived them (scripts/mutation.sh; docs/mutation.md)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from robot.reports import tables as T
from robot.reports.inputs import ReportInputs, empty_trajectories
from robot.reports.results import (
    NOT_EVALUATED,
    NOT_REPRODUCED,
    PARTLY,
    REPRODUCED,
    Artifact,
    Claim,
    ClaimChecker,
    Part,
    _cell_text,
    _combine,
    _g,
    _lower,
    _Missing,
    _p,
    _paper,
    claims_frame,
    evaluate_claims,
    render_results_md,
    summary,
)
from robot.reports.tables import PAPER_OBSTACLE_REAL_ROBOT
from tests.test_reports import CFG

# Thresholds of their own (not the params' values), each distinct, so a threshold read from the wrong field shows.
CLAIMS = dataclasses.replace(CFG.claims, alpha=0.05, magnitude_fraction=0.6, gate_high=0.75, gate_low=0.4,
                             predominant_fraction=0.6, neutral_window=[10, 20], smooth_window=[40, 60],
                             beta_rise_min=0.25, obstacle_tolerance=0.2, final_tip_error_mm=5.0,
                             headroom_margin_mm=1.5)
RCFG = dataclasses.replace(CFG, claims=CLAIMS)
ROOT = Path("/r")


def _inp(**metrics: object) -> ReportInputs:
    """Report inputs held in memory: ``metrics`` as the parsed JSON files, no trajectories."""
    return ReportInputs(ROOT, dict(metrics), {}, {}, empty_trajectories(), {},
                        {k: ROOT / v for k, v in RCFG.input_paths().items()})


def _check(**metrics: object) -> ClaimChecker:
    return ClaimChecker(_inp(**metrics), RCFG)


def _missing(fn) -> str:
    """The message of the _Missing a claim method raises."""
    with pytest.raises(_Missing) as e:
        fn()
    return str(e.value)


def _lv(**ctrls: dict[str, float | None]) -> dict:
    """One tracking.json level: controller -> {metric: {"mean": v}}; e_mean_mm defaults to 1 (is_level needs it)."""
    return {c: {"e_mean_mm": {"mean": 1.0}, **{m: {"mean": v} for m, v in ms.items()}} for c, ms in ctrls.items()}


def _ph(p: float) -> dict[str, float]:
    """A paired test record whose raw p differs from its Holm p (the claims must quote the Holm one)."""
    return {"p_value": p / 4, "p_holm": p}


# --------------------------------------------------------------------------- results: the small helpers


@pytest.mark.parametrize(("h", "b", "p", "want"), [
    (1.0, 2.0, 0.049, REPRODUCED),
    (2.0, 2.0, 0.001, NOT_REPRODUCED),  # a tie is not lower (>= not >)
    (3.0, 2.0, 0.001, NOT_REPRODUCED),
    (math.nan, 2.0, 0.001, NOT_REPRODUCED),  # NaN compares false: only the finiteness test rejects it
    (1.0, math.nan, 0.001, NOT_REPRODUCED),
    (1.0, math.inf, 0.001, NOT_REPRODUCED),
    (1.0, 2.0, 0.05, PARTLY),  # p == α is not significant
    (1.0, 2.0, 0.2, PARTLY),
    (1.0, 2.0, math.nan, PARTLY),  # no paired test
])
def test_lower_is_better_verdict_at_its_boundaries(h: float, b: float, p: float, want: str) -> None:
    """_lower: ties, NaN/inf values, p at α and a missing p (a flipped comparison or a dropped check)."""
    assert _lower(h, b, p, 0.05) == want


def test_prose_numbers_and_p_values() -> None:
    """_g: whole numbers from 100 up (|x|, so negatives too), else 3 significant digits; _p: Holm p or n/a."""
    assert [_g(x) for x in (100.0, 99.94, -150.4, 1234.6, 0.012345, 6.0, math.nan)] == \
        ["100", "99.9", "-150", "1235", "0.0123", "6", "nan"]
    assert _p(0.012345) == "Holm p=0.0123" and _p(math.nan) == "p n/a"


def test_combine_names_where_exactly() -> None:
    """The full `where` text of each outcome (its main test only checks the end of it)."""
    assert _combine([]) == (NOT_EVALUATED, "")
    parts = [Part("a", REPRODUCED), Part("b", PARTLY), Part("c", PARTLY)]
    assert _combine(parts) == (PARTLY, "direction holds everywhere; not significant (or short of the margin) in b, c")
    assert _combine([*parts, Part("d", NOT_REPRODUCED), Part("e", NOT_REPRODUCED)]) == \
        (NOT_REPRODUCED, "fails in d, e")


def test_cell_text_escapes_pipes_and_newlines() -> None:
    """A pipe would split a Markdown cell, a newline end the row."""
    assert _cell_text("a | b\nc") == "a \\| b c" and _cell_text(3) == "3"


# --------------------------------------------------------------------------- results: Table I claims

C1_TRACKING = {
    "easy": _lv(PHY={"e_mean_mm": 2.5}, PURE_NN={"e_mean_mm": 1.5}, HYBRID={"e_mean_mm": 0.75}),
    "medium": _lv(PHY={"e_mean_mm": 8.0}, PURE_NN={"e_mean_mm": 6.5}, HYBRID={"e_mean_mm": 6.0}),
    "extreme": _lv(PHY={"e_mean_mm": 250.0}, PURE_NN={"e_mean_mm": 7.25}, HYBRID={"e_mean_mm": 6.5}),
    "paired": {"easy": {"HYBRID_vs_PHY": {"e_mean_mm": _ph(0.001)}, "HYBRID_vs_PURE_NN": {"e_mean_mm": _ph(0.03)}},
               "medium": {"HYBRID_vs_PHY": {"e_mean_mm": _ph(0.02)}, "PURE_NN_vs_HYBRID": {"e_mean_mm": _ph(0.2)}},
               "extreme": {"HYBRID_vs_PHY": {"e_mean_mm": _ph(0.0004)}}},
}


def test_lowest_error_quotes_each_pair_and_names_the_weak_ones() -> None:
    """C1 in full: every level × baseline in order, each with its own Holm p (a p not found or the raw p, a
    level name upper-cased before the paired lookup, or a swapped baseline all change the text)."""
    v, twin, crit, where = _check(tracking=C1_TRACKING).lowest_error()
    assert twin == ("easy: HYBRID 0.75 vs PHY 2.5 (Holm p=0.001); medium: HYBRID 6 vs PHY 8 (Holm p=0.02); "
                    "extreme: HYBRID 6.5 vs PHY 250 (Holm p=0.0004); easy: HYBRID 0.75 vs PURE_NN 1.5 (Holm p=0.03); "
                    "medium: HYBRID 6 vs PURE_NN 6.5 (Holm p=0.2); extreme: HYBRID 6.5 vs PURE_NN 7.25 (p n/a)")
    assert (v, crit, where) == (PARTLY, "HYBRID lower than each baseline at each level, Holm p < α",
                                "direction holds everywhere; not significant (or short of the margin) in "
                                "medium (HYBRID vs PURE_NN), extreme (HYBRID vs PURE_NN)")


def test_claims_skip_absent_levels_and_name_what_is_missing() -> None:
    """A level not in tracking.json is skipped; none of them, no tracking.json, a controller or metric absent,
    or a controller entry that is not a mapping: each a _Missing naming it (not a crash, not a verdict)."""
    tr = {k: v for k, v in C1_TRACKING.items() if k != "medium"}
    assert _check(tracking=tr).lowest_error()[1].startswith(
        "easy: HYBRID 0.75 vs PHY 2.5 (Holm p=0.001); extreme: HYBRID 6.5 vs PHY 250 (Holm p=0.0004); easy:")
    assert _missing(_check(tracking={"hard": C1_TRACKING["easy"]}).lowest_error) == \
        "`tracking.json` has none of the levels ['easy', 'medium', 'extreme']"
    assert _missing(_check().lowest_error) == "`reports/metrics/tracking.json` not found"
    no_hybrid = {"easy": _lv(PHY={"e_mean_mm": 2.0}, PURE_NN={"e_mean_mm": 1.0})}
    assert _missing(_check(tracking=no_hybrid).lowest_error) == "`tracking.json` has no easy/HYBRID/e_mean_mm"
    not_a_cell = {"medium": {**_lv(PHY={"e_mean_mm": 2.0}), "HYBRID": [1.0]}}  # list["e_mean_mm"]: a TypeError
    assert _missing(_check(tracking=not_a_cell).lowest_error) == "`tracking.json` has no medium/HYBRID/e_mean_mm"
    no_t95 = {"medium": _lv(PHY={}, PURE_NN={}, HYBRID={"t95_steps": 3.0})}
    assert _missing(_check(tracking=no_t95).faster_than_pure_nn) == "`tracking.json` has no medium/PURE_NN/t95_steps"


def _up_to_tracking(hybrid: tuple[float, float, float], phy: tuple[float, float, float],
                    p: tuple[float, float, float]) -> dict:
    levels = ("easy", "medium", "extreme")
    tr: dict = {lv: _lv(PHY={"e_mean_mm": b}, HYBRID={"e_mean_mm": h}) for lv, h, b in zip(levels, hybrid, phy)}
    tr["paired"] = {lv: {"HYBRID_vs_PHY": {"e_mean_mm": _ph(x)}} for lv, x in zip(levels, p) if np.isfinite(x)}
    return tr


CRIT_C2 = "reproduced when the best reduction ≥ 45.3 % (= 0.6 × paper) and significant (Holm p < α)"


def test_up_to_claim_is_about_the_best_level() -> None:
    """C2 (up to 75.5 %, magnitude 0.6 → 45.3 %): the best reduction (Medium 50 %, not the last level) decides;
    significant there → reproduced (another level's p does not matter); not significant there → partly."""
    tr = _up_to_tracking((1.4, 4.0, 12.0), (2.0, 8.0, 20.0), (0.002, 0.01, 0.3))
    assert _check(tracking=tr).error_reduction_vs_phy() == (
        REPRODUCED, "up to 50.0 % (medium); easy: 30.0 % (Holm p=0.002); medium: 50.0 % (Holm p=0.01); "
        "extreme: 40.0 % (Holm p=0.3)", CRIT_C2, "")
    tr = _up_to_tracking((1.4, 4.0, 12.0), (2.0, 8.0, 20.0), (0.002, 0.07, 0.001))
    v, twin, _, where = _check(tracking=tr).error_reduction_vs_phy()
    assert (v, where) == (PARTLY, "medium: 50.0 %, not significant") and twin.startswith("up to 50.0 % (medium); ")


def test_up_to_claim_short_of_the_margin_keeps_the_first_of_tied_levels() -> None:
    """Easy and Extreme both reduce by exactly 40 % (< 45.3 %): the first keeps the best (a >= would pick
    Extreme, significant there); short of the margin → partly, naming it."""
    tr = _up_to_tracking((1.5, 5.0, 12.0), (2.5, 8.0, 20.0), (0.3, 0.01, 0.004))
    assert _check(tracking=tr).error_reduction_vs_phy() == (
        PARTLY, "up to 40.0 % (easy); easy: 40.0 % (Holm p=0.3); medium: 37.5 % (Holm p=0.01); "
        "extreme: 40.0 % (Holm p=0.004)", CRIT_C2, "easy: 40.0 % < the margin")


def test_up_to_claim_without_any_reduction() -> None:
    """No reduction anywhere: a 0 % best (a tie) is none; a zero baseline gives no ratio (not a division error);
    all baselines unusable → best -inf."""
    tr = _up_to_tracking((2.0, 1.0, 5.0), (2.0, 0.0, 4.0), (math.nan,) * 3)
    assert _check(tracking=tr).error_reduction_vs_phy() == (
        NOT_REPRODUCED, "up to 0.0 % (easy); easy: 0.0 % (p n/a); medium: nan % (p n/a); extreme: -25.0 % (p n/a)",
        CRIT_C2, "no level with a reduction")
    tr = _up_to_tracking((2.0, 1.0, 5.0), (0.0, 0.0, -4.0), (math.nan,) * 3)
    assert _check(tracking=tr).error_reduction_vs_phy()[::3] == (NOT_REPRODUCED, "no level with a reduction")
    assert _check(tracking=tr).error_reduction_vs_phy()[1] == \
        "up to -inf % (); easy: nan % (p n/a); medium: nan % (p n/a); extreme: nan % (p n/a)"


def test_up_to_claim_boundaries() -> None:
    """A baseline below 1 still gives a ratio (b > 0, not b > 1); a 0.5 % best is a reduction (best > 0, not > 1);
    a best reduction exactly at the margin (75.5 % with magnitude 1) is enough: reproduced when significant,
    "not significant" (not "< the margin") when not."""
    tr = {"easy": _lv(PHY={"e_mean_mm": 0.8}, HYBRID={"e_mean_mm": 0.4}),
          "paired": {"easy": {"HYBRID_vs_PHY": {"e_mean_mm": _ph(0.01)}}}}
    assert _check(tracking=tr).error_reduction_vs_phy()[:2] == (REPRODUCED, "up to 50.0 % (easy); easy: 50.0 % (Holm p=0.01)")
    tr = {"easy": _lv(PHY={"e_mean_mm": 2.0}, HYBRID={"e_mean_mm": 1.99})}
    assert _check(tracking=tr).error_reduction_vs_phy()[::3] == (PARTLY, "easy: 0.5 % < the margin")
    whole = dataclasses.replace(RCFG, claims=dataclasses.replace(CLAIMS, magnitude_fraction=1.0))
    for p, want in ((0.01, (REPRODUCED, "")), (0.2, (PARTLY, "extreme: 75.5 %, not significant"))):
        tr = {"extreme": _lv(PHY={"e_mean_mm": 100.0}, HYBRID={"e_mean_mm": 24.5}),
              "paired": {"extreme": {"HYBRID_vs_PHY": {"e_mean_mm": _ph(p)}}}}
        assert ClaimChecker(_inp(tracking=tr), whole).error_reduction_vs_phy()[::3] == want


def test_convergence_claim_reads_t95_against_pure_nn() -> None:
    """C3: T95 against PURE_NN with the paper's 20.5 % (→ 12.3 %); the pair is looked up on t95_steps."""
    levels = ("easy", "medium", "extreme")
    tr: dict = {lv: _lv(PURE_NN={"t95_steps": b}, HYBRID={"t95_steps": h}, PHY={"t95_steps": 1.0})
                for lv, h, b in zip(levels, (45.0, 100.0, 180.0), (50.0, 125.0, 200.0))}
    tr["paired"] = {"medium": {"HYBRID_vs_PURE_NN": {"t95_steps": _ph(0.01), "e_mean_mm": _ph(0.9)},
                               "HYBRID_vs_PHY": {"t95_steps": _ph(0.8)}}}
    assert _check(tracking=tr).convergence_vs_pure_nn() == (
        REPRODUCED, "up to 20.0 % (medium); easy: 10.0 % (p n/a); medium: 20.0 % (Holm p=0.01); extreme: 10.0 % (p n/a)",
        "reproduced when the best reduction ≥ 12.3 % (= 0.6 × paper) and significant (Holm p < α)", "")


def test_faster_and_cheaper_are_judged_on_medium_and_extreme_only() -> None:
    """C4 and C5: Easy (where HYBRID is worse) is not part of them; each its own metric and pair."""
    tr = {"easy": _lv(PURE_NN={"t95_steps": 47.0, "cost_mm": 400.0}, HYBRID={"t95_steps": 60.0, "cost_mm": 500.0}),
          "medium": _lv(PURE_NN={"t95_steps": 127.0, "cost_mm": 1749.0}, HYBRID={"t95_steps": 101.0, "cost_mm": 1558.6}),
          "extreme": _lv(PURE_NN={"t95_steps": 230.0, "cost_mm": 3831.1}, HYBRID={"t95_steps": 222.0, "cost_mm": 3900.0}),
          "paired": {"medium": {"HYBRID_vs_PURE_NN": {"t95_steps": _ph(0.01), "cost_mm": _ph(0.003)}},
                     "extreme": {"HYBRID_vs_PURE_NN": {"t95_steps": _ph(0.04)}}}}
    c = _check(tracking=tr)
    assert c.faster_than_pure_nn() == (
        REPRODUCED, "medium: HYBRID 101 vs PURE_NN 127 (Holm p=0.01); extreme: HYBRID 222 vs PURE_NN 230 (Holm p=0.04)",
        "T95 HYBRID < PURE_NN in Medium and Extreme, Holm p < α", "")
    assert c.cheaper_than_pure_nn() == (
        NOT_REPRODUCED, "medium: HYBRID 1559 vs PURE_NN 1749 (Holm p=0.003); extreme: HYBRID 3900 vs PURE_NN 3831 (p n/a)",
        "Cost HYBRID < PURE_NN in Medium and Extreme, Holm p < α", "fails in extreme (HYBRID vs PURE_NN)")


def test_phy_degrades_per_step_and_metric() -> None:
    """C6: every step of both metrics, each with its trend p (Holm); p == α is not significant."""
    tr = {"easy": _lv(PHY={"e_mean_mm": 2.0, "t95_steps": 23.0}),
          "medium": _lv(PHY={"e_mean_mm": 7.5, "t95_steps": 106.0}),
          "extreme": _lv(PHY={"e_mean_mm": 27.0, "t95_steps": 311.0}),
          "trend": {"PHY": {"medium_vs_easy": {"e_mean_mm": {"p_holm": 0.001}, "t95_steps": {"p_holm": 0.002}},
                            "extreme_vs_medium": {"e_mean_mm": {"p_holm": 0.05}, "t95_steps": {"p_holm": 0.01}}},
                    "PURE_NN": {"medium_vs_easy": {"e_mean_mm": {"p_holm": 0.9}}}}}
    assert _check(tracking=tr).phy_degrades() == (
        PARTLY, "PHY e_mean 2 → 7.5 → 27; PHY T95 23 → 106 → 311",
        "e_mean and T95 increase at each step easy → medium → extreme (Mann–Whitney U between levels, Holm over the "
        "steps, p < α)",
        "direction holds everywhere; not significant (or short of the margin) in e_mean medium→extreme (7.5 → 27, "
        "Holm p=0.05)")


def test_phy_degrades_ties_falls_and_gaps() -> None:
    """C6 on two levels (the step skips the absent one): a tie and a fall fail; a NaN mean fails; no trend
    record (or none for PHY) → no p → partly; a single level → not evaluated."""
    tr = {"easy": _lv(PHY={"e_mean_mm": 3.0, "t95_steps": 40.0}), "extreme": _lv(PHY={"e_mean_mm": 3.0, "t95_steps": 30.0})}
    assert _check(tracking=tr).phy_degrades() == (
        NOT_REPRODUCED, "PHY e_mean 3 → 3; PHY T95 40 → 30",
        "e_mean and T95 increase at each step easy → extreme (Mann–Whitney U between levels, Holm over the steps, "
        "p < α)", "fails in e_mean easy→extreme (3 → 3, p n/a), T95 easy→extreme (40 → 30, p n/a)")
    tr = {"easy": _lv(PHY={"e_mean_mm": None, "t95_steps": 10.0}), "medium": _lv(PHY={"e_mean_mm": 5.0, "t95_steps": 20.0}),
          "trend": {"PHY": {"medium_vs_easy": {"t95_steps": {"p_holm": 0.2}}}}}
    v, _, _, where = _check(tracking=tr).phy_degrades()
    assert (v, where) == (NOT_REPRODUCED, "fails in e_mean easy→medium (nan → 5, p n/a)")
    tr = {"easy": _lv(PHY={"e_mean_mm": 1.0, "t95_steps": 10.0}), "medium": _lv(PHY={"e_mean_mm": 5.0, "t95_steps": 20.0}),
          "trend": {"PURE_NN": {"medium_vs_easy": {"e_mean_mm": {"p_holm": 0.001}, "t95_steps": {"p_holm": 0.001}}}}}
    assert _check(tracking=tr).phy_degrades()[::3] == (
        PARTLY, "direction holds everywhere; not significant (or short of the margin) in e_mean easy→medium (1 → 5, "
        "p n/a), T95 easy→medium (10 → 20, p n/a)")
    assert _missing(_check(tracking={"medium": tr["medium"]}).phy_degrades) == "needs at least two tracking levels"


def test_phy_smoothest_per_level_among_the_paper_controllers() -> None:
    """C7: the paper's controllers present at each level, in the paper's order (ORACLE is not one); each pair's
    own chatter p whichever way it was stored; one pair above → not reproduced naming it."""
    tr = {"easy": {**_lv(PHY={"chatter_mm": 0.01}, PURE_NN={"chatter_mm": 0.5}, HYBRID={"chatter_mm": 0.25}),
                   **_lv(ORACLE={"chatter_mm": 0.001})},
          "medium": _lv(HYBRID={"chatter_mm": 0.3}, PHY={"chatter_mm": 0.02}),
          "extreme": _lv(PHY={"chatter_mm": 0.4}, PURE_NN={"chatter_mm": 0.35}, HYBRID={"chatter_mm": 0.6}),
          "paired": {"easy": {"PURE_NN_vs_PHY": {"chatter_mm": _ph(0.001)}, "HYBRID_vs_PHY": {"chatter_mm": _ph(0.02)}},
                     "medium": {"PHY_vs_HYBRID": {"chatter_mm": _ph(0.004)}},
                     "extreme": {"PURE_NN_vs_PHY": {"chatter_mm": _ph(0.01)}, "HYBRID_vs_PHY": {"chatter_mm": _ph(0.3)}}}}
    assert _check(tracking=tr).phy_smoothest() == (
        NOT_REPRODUCED, "easy: PHY 0.010, PURE_NN 0.500, HYBRID 0.250; medium: PHY 0.020, HYBRID 0.300; "
        "extreme: PHY 0.400, PURE_NN 0.350, HYBRID 0.600",
        "PHY chattering lower than each of the paper's other controllers at every level (mm), Holm p < α",
        "fails in extreme (PHY vs PURE_NN, Holm p=0.01)")
    tr["extreme"]["PHY"]["chatter_mm"]["mean"] = 0.3
    assert _check(tracking=tr).phy_smoothest()[::3] == (
        PARTLY, "direction holds everywhere; not significant (or short of the margin) in extreme (PHY vs HYBRID, "
        "Holm p=0.3)")
    only_phy = {"easy": {**_lv(PHY={"chatter_mm": 0.01}), **_lv(ORACLE={"chatter_mm": 0.5})}}
    assert _missing(_check(tracking=only_phy).phy_smoothest) == \
        "`tracking.json` easy needs PHY and another of the paper's controllers"
    no_phy = {"easy": _lv(PURE_NN={"chatter_mm": 0.5}, HYBRID={"chatter_mm": 0.25})}
    assert _missing(_check(tracking=no_phy).phy_smoothest) == \
        "`tracking.json` easy needs PHY and another of the paper's controllers"


def test_phy_fastest_easy_tie_is_partly() -> None:
    """C8: PHY against each other paper controller on Easy T95: a tie → partly, lower and p < α → reproduced,
    p == α → partly, higher → not reproduced; Easy absent, PHY absent or alone → not evaluated."""
    def tr(phy: float, pure: float, hyb: float, p_pure: float, p_hyb: float) -> dict:
        return {"easy": _lv(PHY={"t95_steps": phy}, PURE_NN={"t95_steps": pure}, HYBRID={"t95_steps": hyb}),
                "medium": _lv(PHY={"t95_steps": 999.0}, PURE_NN={"t95_steps": 1.0}),
                "paired": {"easy": {"PURE_NN_vs_PHY": {"t95_steps": _ph(p_pure)},
                                    "HYBRID_vs_PHY": {"t95_steps": _ph(p_hyb), "e_mean_mm": _ph(0.9)}}}}

    crit = "PHY T95 lowest in Easy among the paper's controllers (a tie: partly), Holm p < α"
    assert _check(tracking=tr(23.4, 47.0, 23.4, 0.01, 0.02)).phy_fastest_easy() == (
        PARTLY, "easy T95: PHY 23, PURE_NN 47, HYBRID 23", crit,
        "direction holds everywhere; not significant (or short of the margin) in easy (PHY vs HYBRID, Holm p=0.02)")
    assert _check(tracking=tr(20.0, 47.0, 30.0, 0.05, 0.049)).phy_fastest_easy()[::3] == (
        PARTLY, "direction holds everywhere; not significant (or short of the margin) in easy (PHY vs PURE_NN, "
        "Holm p=0.05)")
    assert _check(tracking=tr(20.0, 47.0, 30.0, 0.01, 0.049)).phy_fastest_easy()[::3] == (REPRODUCED, "")
    assert _check(tracking=tr(50.0, 47.0, 60.0, 0.01, 0.01)).phy_fastest_easy()[::3] == (
        NOT_REPRODUCED, "fails in easy (PHY vs PURE_NN, Holm p=0.01)")
    two = tr(20.0, 47.0, 30.0, 0.01, 0.01)
    del two["easy"]["PURE_NN"]  # PHY and one other are enough
    assert _check(tracking=two).phy_fastest_easy()[:2] == (REPRODUCED, "easy T95: PHY 20, HYBRID 30")
    assert _missing(_check(tracking={"medium": tr(1, 2, 3, 0.1, 0.1)["medium"]}).phy_fastest_easy) == \
        "`tracking.json` has none of the levels ['easy']"
    msg = "`tracking.json` easy needs PHY and another of the paper's controllers"
    assert _missing(_check(tracking={"easy": _lv(PHY={"t95_steps": 1.0})}).phy_fastest_easy) == msg
    assert _missing(_check(tracking={"easy": _lv(PURE_NN={"t95_steps": 1.0}, HYBRID={})}).phy_fastest_easy) == msg


# --------------------------------------------------------------------------- results: gating claims


def _gating(bx: list, by: list, steps: list | None = None) -> dict:
    g: dict = {"hybrid": {"beta_x": bx, "beta_y": by}}
    if steps is not None:
        g["hybrid"]["steps"] = steps
    return g


def test_base_trusts_physics_thresholds() -> None:
    """C9: segment 1's mean β_y (NaN skipped) ≥ gate_high → reproduced, at gate_high itself too; ≥ 0.5 → partly
    (0.5 included); below → not reproduced; only segment 1 counts."""
    crit = "mean β_y of segment 1 ≥ 0.75 (partly: ≥ 0.5)"
    seg2 = [0.0, 0.0, 0.0]

    def run(by0: list) -> tuple:
        return _check(gating=_gating([[0.25, 0.35, math.nan], seg2], [by0, seg2])).base_trusts_physics()

    assert run([0.5, 1.0, math.nan]) == (REPRODUCED, "segment 1 mean β_y = 0.75 (β_x 0.30)", crit, "")
    assert run([0.25, 0.75, math.nan]) == (PARTLY, "segment 1 mean β_y = 0.50 (β_x 0.30)", crit, "segment 1 β_y 0.50")
    assert run([0.25, 0.5, 0.375]) == (NOT_REPRODUCED, "segment 1 mean β_y = 0.38 (β_x 0.30)", crit,
                                       "segment 1 β_y 0.38")
    assert _missing(_check().base_trusts_physics) == \
        "no β per segment per step (gating trajectory under `data/eval` or β arrays in gating.json)"


def test_distal_segments_trust_the_network() -> None:
    """C10: per distal segment, the share of its β_x and β_y steps strictly below gate_low (NaN is not below),
    reproduced only strictly above predominant_fraction; two segments are enough, one is not."""
    bx = [[0.9] * 5, [0.1, 0.2, 0.3, 0.4, 0.9], [0.1, 0.1, 0.1, 0.5, 0.5]]
    by = [[0.9] * 5, [0.1, 0.1, 0.1, 0.39, math.nan], [0.1, 0.1, 0.1, 0.5, 0.5]]
    assert _check(gating=_gating(bx, by)).distal_trusts_network() == (
        NOT_REPRODUCED, "fraction of steps with β < 0.4: seg 2 0.70, seg 3 0.60",
        "each distal segment has β < 0.4 on > 60% of steps", "fails in segment 3 (0.60)")
    assert _check(gating=_gating(bx[:2], by[:2])).distal_trusts_network() == (
        REPRODUCED, "fraction of steps with β < 0.4: seg 2 0.70", "each distal segment has β < 0.4 on > 60% of steps", "")
    assert _missing(_check(gating=_gating(bx[:1], by[:1])).distal_trusts_network) == "gating run has a single segment"


STEPS = [0, 10, 15, 20, 30, 40, 50, 60, 70]  # neutral window 10–20, smooth 40–60, both ends included


def _windows(smooth: list[float]) -> dict:
    """β over STEPS: the neutral window 0.0/0.25/0.5 (mean 0.25, another without either end), ``smooth`` in the
    smooth window, 0.9 outside both."""
    row = [0.9, 0.0, 0.25, 0.5, 0.9, *smooth, 0.9]
    return _gating([row], [row], STEPS)


def test_smooth_raises_beta_windows_and_margin() -> None:
    """C11: the windows include their ends (a neutral mean of 0.25 only then, smooth 0.75); a rise of exactly
    beta_rise_min is reproduced, less is partly, none or a fall not reproduced."""
    crit = "mean β in the smooth window ≥ 0.25 above the near-neutral window (partly: above by less)"
    assert _check(gating=_windows([0.5, 0.75, 1.0])).smooth_raises_beta() == (
        REPRODUCED, "mean β steps 10–20: 0.25; steps 40–60: 0.75", crit, "")
    assert _check(gating=_windows([0.25, 0.5, 0.75])).smooth_raises_beta()[::3] == (REPRODUCED, "")
    assert _check(gating=_windows([0.3, 0.3, 0.3])).smooth_raises_beta()[::3] == (PARTLY, "rise +0.05")
    assert _check(gating=_windows([0.25, 0.25, 0.25])).smooth_raises_beta()[::3] == (NOT_REPRODUCED, "rise +0.00")
    assert _check(gating=_windows([0.1, 0.1, 0.1])).smooth_raises_beta()[::3] == (NOT_REPRODUCED, "rise -0.15")
    msg = "gating run too short for windows [10, 20] and [40, 60]"
    assert _missing(_check(gating=_gating([[0.1] * 5], [[0.1] * 5], STEPS[:5])).smooth_raises_beta) == msg
    assert _missing(_check(gating=_gating([[0.1] * 3], [[0.1] * 3], STEPS[5:8])).smooth_raises_beta) == msg


# --------------------------------------------------------------------------- results: obstacle and premise

TIP_CRIT = "mean ≤ 12.56 mm and peak ≤ 48.02 mm (paper × 1.2)"


def test_obstacle_tip_layouts_and_bounds() -> None:
    """C12 (tolerance 0.2): HYBRID's record in each layout of obstacle.json; mean and peak each at most the
    paper's × 1.2 (equal passes); a missing peak passes, a missing mean or HYBRID run is not evaluated."""
    phy = {"tip_error_mean_mm": 1.0, "tip_error_peak_mm": 2.0}  # PHY's record never answers for HYBRID
    c = _check(obstacle={"controllers": {"PHY": phy, "HYBRID": {"tip_error_mean_mm": 12.5, "tip_error_peak_mm": 48.5}}})
    assert c.obstacle_tip() == (NOT_REPRODUCED, "mean 12.50 mm, peak 48.50 mm", TIP_CRIT, "fails in peak (48.5 mm)")
    c = _check(obstacle={"PHY": phy, "HYBRID": {"tip_error_mean_mm": {"mean": 13.0}, "tip_error_peak_mm": {"mean": 30.0}}})
    assert c.obstacle_tip() == (NOT_REPRODUCED, "mean 13.00 mm, peak 30.00 mm", TIP_CRIT, "fails in mean (13.0 mm)")
    assert _check(obstacle={"tip_error_mean_mm": 10.0}).obstacle_tip() == \
        (REPRODUCED, "mean 10.00 mm, peak nan mm", TIP_CRIT, "")
    edge = {"tip_error_mean_mm": PAPER_OBSTACLE_REAL_ROBOT["tip_error_mean_mm"] * 1.2,
            "tip_error_peak_mm": PAPER_OBSTACLE_REAL_ROBOT["tip_error_peak_mm"] * 1.2}
    assert _check(obstacle=edge).obstacle_tip()[0] == REPRODUCED
    for ob in ({"controllers": {"PHY": phy}}, {"controllers": {"HYBRID": 3.0}}):
        assert _missing(_check(obstacle=ob).obstacle_tip) == \
            "`obstacle.json` has no HYBRID run (the paper's claims are about HYBRID)"
    assert _missing(_check(obstacle={"HYBRID": phy | {"tip_error_mean_mm": None}}).obstacle_tip) == \
        "`obstacle.json` has no tip_error_mean_mm"
    assert _missing(_check(obstacle={"PHY": phy}).obstacle_tip) == "`obstacle.json` has no tip_error_mean_mm"
    assert _missing(_check().obstacle_tip) == "`reports/metrics/obstacle.json` not found"


def test_obstacle_final_and_collisions() -> None:
    """C13: final ≤ the bound (equal passes) and strictly below the mean (when known). C14: no collision and a
    clearance strictly above 0, either may be absent, not both."""
    crit = "final ≤ 5.0 mm and below the mean"

    def final(**ob: float) -> tuple:
        return _check(obstacle=ob).obstacle_final()

    assert final(tip_error_final_mm=5.0, tip_error_mean_mm=10.0) == (REPRODUCED, "final 5.00 mm (mean 10.00 mm)", crit, "")
    assert final(tip_error_final_mm=4.0, tip_error_mean_mm=4.0) == (
        NOT_REPRODUCED, "final 4.00 mm (mean 4.00 mm)", crit, "final 4.0 mm")
    assert final(tip_error_final_mm=3.0) == (REPRODUCED, "final 3.00 mm (mean nan mm)", crit, "")
    assert final(tip_error_final_mm=6.0, tip_error_mean_mm=10.0)[::3] == (NOT_REPRODUCED, "final 6.0 mm")
    assert _missing(_check(obstacle={"tip_error_mean_mm": 1.0}).obstacle_final) == \
        "`obstacle.json` has no tip_error_final_mm"

    crit = "no collision and positive clearance"

    def col(**ob: float) -> tuple:
        return _check(obstacle=ob).obstacle_no_collision()

    assert col(collisions=0, min_clearance_mm=2.5) == (REPRODUCED, "collisions 0, min clearance 2.5 mm", crit, "")
    assert col(collisions=3, min_clearance_mm=2.5) == (
        NOT_REPRODUCED, "collisions 3, min clearance 2.5 mm", crit, "3 collision steps")
    assert col(collisions=0, min_clearance_mm=0.0)[::3] == (NOT_REPRODUCED, "0 collision steps")
    assert col(min_clearance_mm=1.0) == (REPRODUCED, "collisions nan, min clearance 1.0 mm", crit, "")
    assert col(collisions=0)[::3] == (REPRODUCED, "")
    assert _missing(_check(obstacle={"tip_error_mean_mm": 1.0}).obstacle_no_collision) == \
        "`obstacle.json` has neither collisions nor min_clearance_mm"


def _headroom(**lv: tuple[float, float]) -> dict:
    return {"headroom": {k: {"phy": {"e_mean_mm": ph}, "oracle": {"e_mean_mm": orc}} for k, (ph, orc) in lv.items()}}


def test_twin_headroom_extreme_margin_and_easy_match() -> None:
    """P1 (margin 1.5): Extreme PHY − oracle ≥ margin (equal passes), Easy |PHY − oracle| < margin (equal
    fails; an oracle worse by 2 is no match either); Medium only shown; a level absent keeps its default."""
    crit = "oracle beats PHY by ≥ 1.5 mm on Extreme, matches on Easy"
    assert _check(twin_fidelity=_headroom(easy=(2.0, 1.0), medium=(5.0, 4.25), extreme=(9.5, 8.0))).twin_headroom() == (
        REPRODUCED, "easy: PHY 2.00 vs oracle 1.00 mm; medium: PHY 5.00 vs oracle 4.25 mm; extreme: PHY 9.50 vs "
        "oracle 8.00 mm", crit, "")
    assert _check(twin_fidelity=_headroom(easy=(1.0, 3.0), extreme=(9.0, 8.0))).twin_headroom()[::3] == \
        (NOT_REPRODUCED, "extreme, easy")
    assert _check(twin_fidelity=_headroom(easy=(2.5, 1.0), extreme=(10.0, 8.0))).twin_headroom()[::3] == \
        (PARTLY, "easy")
    assert _check(twin_fidelity=_headroom(extreme=(10.0, 8.0))).twin_headroom()[::3] == (REPRODUCED, "")
    assert _check(twin_fidelity=_headroom(easy=(1.0, 1.0))).twin_headroom()[::3] == (NOT_REPRODUCED, "extreme")
    for fid in (_headroom(hard=(9.0, 1.0)), {"easy": {"node_error_mean_mm": 1.0}}):
        assert _missing(_check(twin_fidelity=fid).twin_headroom) == "`twin_fidelity.json` has no headroom"
    assert _missing(_check().twin_headroom) == "`reports/metrics/twin_fidelity.json` not found"


# --------------------------------------------------------------------------- results: evaluation and the page


def test_evaluate_claims_without_inputs_names_each_missing_file() -> None:
    """Every claim and the premise, in order, not evaluated with the missing input named; the summary counts
    the paper's 14 (not the premise); claims_frame has one row per claim with every field."""
    claims = evaluate_claims(_inp(), RCFG)
    tr, ob = "`reports/metrics/tracking.json` not found", "`reports/metrics/obstacle.json` not found"
    beta = "no β per segment per step (gating trajectory under `data/eval` or β arrays in gating.json)"
    want = [*[(f"C{i}", tr) for i in range(1, 9)], *[(f"C{i}", beta) for i in (9, 10, 11)],
            *[(f"C{i}", ob) for i in (12, 13, 14)], ("P1", "`reports/metrics/twin_fidelity.json` not found")]
    assert [(c.id, c.detail) for c in claims] == [(i, f"missing input: {d}") for i, d in want]
    assert {(c.verdict, c.twin, c.where) for c in claims} == {(NOT_EVALUATED, "", "")}
    assert summary(claims) == {REPRODUCED: 0, PARTLY: 0, NOT_REPRODUCED: 0, NOT_EVALUATED: 14}
    df = claims_frame(claims)
    assert list(df.columns) == ["id", "source", "statement", "paper", "twin", "verdict", "detail", "where"]
    assert list(df.id) == [i for i, _ in want] and df.loc[13, "source"] == "Sec. IV-C"
    assert (df.loc[7, "statement"], df.loc[7, "paper"]) == ("In Easy configurations PHY converges fastest.",
                                                            "T95 PHY 23 vs 47, 47")
    assert df.loc[3, "paper"] == "medium HYBRID 101; medium PURE_NN 127; extreme HYBRID 222; extreme PURE_NN 230"


def test_paper_numbers_quoted_from_table_i() -> None:
    """_paper: the paper's value of each (level, controller, metric) as printed, joined by '; '."""
    assert _paper([("medium", "HYBRID", "t95_steps"), ("extreme", "PURE_NN", "cost_mm"), ("easy", "PHY", "chatter_mm")]) \
        == "medium HYBRID 101; extreme PURE_NN 3831.1; easy PHY 0.095"


def test_evaluate_claims_fills_every_field_of_a_verdict() -> None:
    """A claim that is evaluated gets verdict, twin numbers, criterion and where, in that order."""
    c = {x.id: x for x in evaluate_claims(_inp(obstacle={"tip_error_final_mm": 6.0, "tip_error_mean_mm": 10.0}), RCFG)}
    assert (c["C13"].verdict, c["C13"].twin, c["C13"].detail, c["C13"].where) == (
        NOT_REPRODUCED, "final 6.00 mm (mean 10.00 mm)", "final ≤ 5.0 mm and below the mean", "final 6.0 mm")


def test_summary_counts_each_verdict_without_the_premise() -> None:
    """Each verdict its own count (a swapped key shows); the premise (id P…) counts for none."""
    claims = [Claim("C1", "s", "t", "p", verdict=REPRODUCED), Claim("C2", "s", "t", "p", verdict=PARTLY),
              Claim("C3", "s", "t", "p", verdict=NOT_REPRODUCED), Claim("C4", "s", "t", "p", verdict=NOT_REPRODUCED),
              Claim("P1", "s", "t", "p", verdict=REPRODUCED)]
    assert summary(claims) == {REPRODUCED: 1, PARTLY: 1, NOT_REPRODUCED: 2, NOT_EVALUATED: 0}


BANNER_TAIL = (" The paper's numbers (its Table I, Sec. IV) were measured on the authors' real 5-segment robot; they are "
               "quoted beside ours only for comparison. Every number and verdict on this page is computed by "
               "`stages/report.py` from the pipeline's outputs — nothing here is written by hand. Regenerate with "
               "`dvc repro report`.")


def _verdicts_line(where: str) -> str:
    return (f"Verdicts (SPEC §6): *reproduced* — the claim holds {where}, significantly, in every configuration it is "
            "made for, by the criterion shown (thresholds in `params.yaml` → `report.claims`); *partly* — its "
            "direction holds everywhere but somewhere not significantly or not by the claimed margin (named); *not "
            "reproduced* — it fails in some configuration (named); *not evaluated* — an input is missing (named). "
            "Every p is the Holm-adjusted p of the pair named beside it (family: every controller pair of that level "
            "and metric).")


def test_results_page_in_full() -> None:
    """RESULTS.md line by line: banner, provenance (pipes escaped), claims with badges and where, the premise
    apart, findings, sections, missing inputs, notes, each kind of figure (image, link, not generated; with and
    without caption) and the tables. Any dropped, reordered or altered line shows."""
    claims = [Claim("C1", "Abstract", "HYBRID | best", "0.74 mm", twin="easy: 0.5\nmm", verdict=PARTLY, detail="crit",
                    where="medium (HYBRID vs PHY)"),
              Claim("P1", "SPEC §4", "Premise", "—", twin="PHY 2.00", verdict=REPRODUCED, detail="margin"),
              Claim("C2", "Sec. IV", "Second", "75.5 %", verdict=NOT_EVALUATED, detail="missing input: x"),
              Claim("P2", "SPEC §4", "Second premise", "—", detail="missing input: y")]  # premises anywhere
    figures = [Artifact("fig4", "Fig. 4", "figures/fig4.png", caption="Tracking."),
               Artifact("anim", "Animation", "figures/a.gif"),
               Artifact("csv", "Table link", "tables/x.csv", caption="CSV."),
               Artifact("fig7", "Fig. 7", None, reason="no obstacle run")]
    md = render_results_md(claims, figures, {"t1": ("Table I", "| a |\n|---|\n\n"), "t2": ("Paired", "x\n")},
                           {"obstacle": "reports/metrics/obstacle.json"}, {"Data": "twin | seed 0", "Commit": "abc"},
                           extra_notes=["Note one."], findings={"Beyond the paper": ["HYBRID-SS | 0.25"]},
                           sections=["## Studies", "", "text", ""])
    want = [
        "# Results on the digital twin", "",
        "> **These are results of the built-in digital twin, not of the paper's robot.**" + BANNER_TAIL, "",
        "| | |", "|---|---|", "| Data | twin \\| seed 0 |", "| Commit | abc |",
        "", "## Claims of the paper", "",
        "Of 2 claims: **0 reproduced**, 1 partly, 0 not reproduced, 1 not evaluated.", "",
        "| # | Claim (source) | Paper (real robot) | Twin | Verdict | Criterion |", "|---|---|---|---|---|---|",
        "| C1 | HYBRID \\| best (Abstract) | 0.74 mm | easy: 0.5 mm | 🟡 partly — medium (HYBRID vs PHY) | crit |",
        "| C2 | Second (Sec. IV) | 75.5 % | — | ⚪ not evaluated | missing input: x |",
        "", "### Premise of the twin (not a claim of the paper)", "",
        "| # | Statement | Twin | Verdict | Criterion |", "|---|---|---|---|---|",
        "| P1 | Premise (SPEC §4) | PHY 2.00 | ✅ reproduced | margin |",
        "| P2 | Second premise (SPEC §4) | — | ⚪ not evaluated | missing input: y |",
        "", _verdicts_line("on the twin"), "",
        "## Beyond the paper", "", "- HYBRID-SS \\| 0.25", "",
        "## Studies", "", "text", "",
        "## Inputs not found or skipped", "",
        "These optional inputs were absent (or their twin-only stage skipped on bench data), so what depends on them "
        "is marked *not evaluated* or left out:", "",
        "- `obstacle`: `reports/metrics/obstacle.json`", "",
        "> Note one.", "",
        "## Figures", "",
        "### Fig. 4", "", "![Fig. 4](figures/fig4.png)", "", "Tracking.", "",
        "### Animation", "", "![Animation](figures/a.gif)", "",
        "### Table link", "", "[Table link](tables/x.csv)", "", "CSV.", "",
        "### Fig. 7", "", "*Not generated:* no obstacle run", "",
        "## Tables", "", "### Table I", "", "| a |", "|---|", "", "### Paired", "", "x",
    ]
    assert md == "\n".join(want) + "\n"


def test_results_page_off_the_twin() -> None:
    """setting: its title, the column name and on_twin "false" change the banner and the verdict prose; no
    premise, findings, missing inputs, notes or tables → none of their sections (a not-reproduced badge too)."""
    claims = [Claim("C3", "Abstract", "Third", "20.5 %", twin="up to 1 %", verdict=NOT_REPRODUCED, detail="d")]
    md = render_results_md(claims, [], {}, {}, {"Source": "bench"},
                           setting={"title": "Results: bench", "column": "This run", "on_twin": "false"})
    want = [
        "# Results: bench", "",
        "> **This run is not the twin reproduction: see the data source and evaluation rows below. Its verdicts say "
        "how the paper's claims fare on this run's numbers; twin-only inputs are skipped (named below).**"
        + BANNER_TAIL, "",
        "| | |", "|---|---|", "| Source | bench |",
        "", "## Claims of the paper", "",
        "Of 1 claims: **0 reproduced**, 0 partly, 1 not reproduced, 0 not evaluated.", "",
        "| # | Claim (source) | Paper (real robot) | This run | Verdict | Criterion |", "|---|---|---|---|---|---|",
        "| C3 | Third (Abstract) | 20.5 % | up to 1 % | ❌ not reproduced | d |",
        "", _verdicts_line("on this run"), "",
        "## Figures", "", "## Tables",
    ]
    assert md == "\n".join(want) + "\n"
    twin = render_results_md(claims, [], {}, {}, {}, setting={"on_twin": "true", "column": "Twin"})
    assert twin.startswith("# Results on the digital twin\n\n> **These are results of the built-in digital twin")


# --------------------------------------------------------------------------- tables: cells and formatting


def _rec(df: pd.DataFrame) -> list[dict]:
    """A frame's rows as dicts, NaN as None (so two NaNs compare equal)."""
    return [{k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()}
            for r in df.to_dict("records")]


def test_numbers_and_cells() -> None:
    """_num: anything float() rejects is NaN; stat: a cell's (mean, std, n), a bare number its mean only."""
    assert T._num("2.5") == 2.5 and T._num(3) == 3.0
    assert all(math.isnan(T._num(x)) for x in (None, "abc", [1.0]))  # TypeError and ValueError both
    assert T.stat({"mean": "1", "std": 2, "n": 3}) == (1.0, 2.0, 3.0)
    m, s, n = T.stat(4)
    assert m == 4.0 and math.isnan(s) and math.isnan(n)
    assert all(math.isnan(x) for x in T.stat({}))


def test_fmt_digits_and_paper_values() -> None:
    """fmt: whole numbers from |100| up when at most 2 digits were asked (more are kept), the std with the
    mean's digits, '—' for NaN/inf; fmt_paper prints as the paper does; _digits per metric."""
    assert [T.fmt(math.nan), T.fmt(math.inf), T.fmt(1.2345), T.fmt(1.2345, 0.5), T.fmt(100.0, 2.4),
            T.fmt(-100.4), T.fmt(99.99), T.fmt(150.0, math.nan, 3), T.fmt(12.3456, 1.0, 3), T.fmt(5.0, 1.0, 0),
            T.fmt(1.0, math.inf)] == \
        ["—", "—", "1.23", "1.23 ± 0.50", "100 ± 2", "-100", "99.99", "150.000", "12.346 ± 1.000", "5 ± 1", "1.00"]
    assert [T.fmt_paper(x) for x in (26.76, 311, 0.095, 2078.0, math.nan)] == ["26.76", "311", "0.095", "2078", "—"]
    assert [T._digits(m) for m in ("chatter_mm", "t95_steps", "e_mean_mm", "cost_mm")] == [3, 0, 2, 2]


def test_levels_and_names() -> None:
    """is_level needs a controller mapping with e_mean_mm; tracking_levels: the wanted order first, other
    levels sorted after, never "paired"/"meta"; references marked; split_pair only for one clean A_vs_B."""
    assert T.is_level({"PHY": 3, "H": {"e_mean_mm": {}}}) and not T.is_level({"PHY": {"t95_steps": 1}})
    assert not any(T.is_level(x) for x in ([], None, {}, {"e_mean_mm": 1}))
    lv = {"PHY": {"e_mean_mm": 1.0}}
    tr = {"paired": {"x": 1}, "zeta": lv, "alpha": lv, "medium": lv, "meta": {}, "easy": lv}
    assert T.tracking_levels(tr, ["easy", "medium", "extreme"]) == ["easy", "medium", "alpha", "zeta"]
    assert T.mark_reference("ORACLE", ["ORACLE"]) == "ORACLE (reference)" and T.mark_reference("PHY", ("O",)) == "PHY"
    assert T.split_pair("HYBRID-SS_vs_PHY") == ("HYBRID-SS", "PHY")
    assert [T.split_pair(s) for s in ("A_vs_B_vs_C", "_vs_B", "A_vs_", "x/A_vs_B", "AB")] == [("", "")] * 5
    assert T._tex_escape("a_b 5%") == "a\\_b 5\\%"


def test_best_keeps_ties_and_skips_nan() -> None:
    """_best: every tied lowest (all bold), NaN never; best_of: the lowest finite mean of the metric asked, None
    when no label has one or the level is absent."""
    assert T._best({"a": 1.0, "b": 1.0, "c": 2.0, "d": math.nan}) == {"a", "b"}
    assert T._best({"a": math.nan}) == set() and T._best({}) == set()
    tr = {"easy": {"A": {"e_mean_mm": 2.0, "cost_mm": 1.0}, "B": {"e_mean_mm": {"mean": 1.0}, "cost_mm": 5.0},
                   "C": {"e_mean_mm": {"mean": None}}}}
    assert T.best_of(tr, "easy", ["A", "B", "C"]) == "B" and T.best_of(tr, "easy", ["A", "B"], "cost_mm") == "A"
    assert T.best_of(tr, "easy", ["C"]) is None and T.best_of(tr, "medium", ["A"]) is None


def test_outcome_text() -> None:
    """Each outcome count under its own label in order; any count missing → '—' (not a partial text)."""
    r = {"outcome_converged": 14.0, "outcome_stalled_at_limits": 2.0, "outcome_stalled_elsewhere": 1.0,
         "outcome_diverged": 3.0}
    assert T.outcome_text(r) == "conv. 14 / at limits 2 / stalled 1 / div. 3"
    assert T.outcome_text({**r, "outcome_diverged": math.nan}) == "—" and T.outcome_text({}) == "—"


# --------------------------------------------------------------------------- tables: Table I

T1_TRACKING = {
    "extreme": {"PHY": {"e_mean_mm": {"mean": 26.0, "std": 2.5, "n": 12, "median": 25.0},
                        "t95_steps": {"mean": 300.0, "std": 10.0, "n": 11}, "chatter_mm": 0.02,
                        "outcomes": {"converged": 9, "stalled_at_limits": 1, "stalled_elsewhere": 0, "diverged": 2,
                                     "n": 12}},
                "ORACLE_J": {"e_mean_mm": {"mean": 1.5, "std": 0.5, "n": 10}}},
    "easy": {"HYBRID": {"e_mean_mm": {"mean": 0.5, "std": 0.1, "n": 12},
                        "cost_mm": {"mean": 380.0, "std": 20.0, "n": 12, "median": "x"}}},
    "paired": {"extreme": {"HYBRID_vs_PHY": {"e_mean_mm": {"p_value": 0.1}}}},
}
T1_CTRLS = ["HYBRID", "PHY", "ORACLE_J", "PURE_NN"]


def _t1_row(level: str, ctrl: str, cells: dict, paper: tuple, outcomes: tuple = (None,) * 5) -> dict:
    row: dict = {"level": level, "controller": ctrl}
    for m, pv in zip(T.TABLE_I_METRICS, paper):
        mean, std, n, med = cells.get(m, (None, None, None, None))
        row.update({f"{m}_mean": mean, f"{m}_std": std, f"{m}_n": n, f"{m}_median": med, f"paper_{m}": pv})
    row.update(dict(zip([f"outcome_{k}" for k in (*T.OUTCOME_LABELS, "n")], outcomes)))
    return row


def test_table1_rows_exact() -> None:
    """Table I: levels in order, the given controllers that ran (in that order), each metric's mean/std/n/median
    (a bare number is a mean only, a median that is not a number NaN) beside the paper's value of that level and
    controller (none for a reference or a level the paper lacks), the outcome counts; references marked."""
    df = T.table1(T1_TRACKING, T1_CTRLS, ["easy", "medium", "extreme"], ["ORACLE_J"])
    assert _rec(df) == [
        _t1_row("easy", "HYBRID", {"e_mean_mm": (0.5, 0.1, 12.0, None), "cost_mm": (380.0, 20.0, 12.0, None)},
                (0.74, 47, 0.154, 371.6)),
        _t1_row("extreme", "PHY", {"e_mean_mm": (26.0, 2.5, 12.0, 25.0), "t95_steps": (300.0, 10.0, 11.0, None),
                                   "chatter_mm": (0.02, None, None, None)},
                (26.76, 311, 0.017, 3285.1), (9.0, 1.0, 0.0, 2.0, 12.0)),
        _t1_row("extreme", "ORACLE_J (reference)", {"e_mean_mm": (1.5, 0.5, 10.0, None)}, (None,) * 4),
    ]
    assert list(df.columns)[2:7] == ["e_mean_mm_mean", "e_mean_mm_std", "e_mean_mm_n", "e_mean_mm_median",
                                     "paper_e_mean_mm"]
    assert list(df.columns)[-5:] == ["outcome_converged", "outcome_stalled_at_limits", "outcome_stalled_elsewhere",
                                     "outcome_diverged", "outcome_n"]
    hard = T.table1({"hard": {"PHY": {"e_mean_mm": 3.0}}}, ["PHY"], ["easy"])
    assert hard.level.tolist() == ["hard"] and math.isnan(hard.paper_e_mean_mm[0])


T1_MD = [
    "| Config. | Controller | e_mean (mm) twin | e_mean paper | T95 (steps) twin | T95 paper | Chatter. (mm) twin | "
    "Chatter. paper | Cost (mm) twin | Cost paper | e_mean median (mm) | outcomes of the runs |",
    "|---|---|---|---|---|---|---|---|---|---|---|---|",
    "| Easy | HYBRID | **0.50 ± 0.10** | **0.74** | — | **47** | — | **0.154** | **380 ± 20** | **371.6** | — | — |",
    "| Extreme | PHY | 26.00 ± 2.50 | **26.76** | **300 ± 10** | **311** | **0.020** | **0.017** | — | **3285.1** | 25.00 | "
    "conv. 9 / at limits 1 / stalled 0 / div. 2 |",
    "| Extreme | ORACLE_J (reference) | **1.50 ± 0.50** | — | — | — | — | — | — | — | — | — |",
    "",
    "Twin: mean ± std over targets × seeds (n = 10, 12 runs per cell). Paper: Song et al., Table I "
    "(tab:tracking_metrics), Sec. IV-A — real robot, single values. Bold: lowest in its configuration, within each "
    "source. Outcomes: runs converged / stalled at rack limits / stalled elsewhere / diverged "
    "(evaluate.tracking.outcome; one row per run in tracking_runs.csv).",
]


def test_table1_markdown_exact() -> None:
    """Every cell: digits per metric (T95 whole, chatter 3, ≥ 100 whole), bold per level and source (the
    lowest twin value, the lowest paper value, none for NaN), median, outcomes, the n of the cells."""
    df = T.table1(T1_TRACKING, T1_CTRLS, ["easy", "medium", "extreme"], ["ORACLE_J"])
    assert T.table1_markdown(df) == "\n".join(T1_MD) + "\n"
    bare = T.table1_markdown(T.table1({"easy": {"PHY": {"e_mean_mm": 2.0}}}, ["PHY"], ["easy"]))
    assert "(n = ? runs per cell)" in bare
    # levels stay in the order given (not sorted), a frame without the median and outcome columns shows '—'
    rev = T.table1(T1_TRACKING, T1_CTRLS, ["extreme", "easy"], ["ORACLE_J"])
    assert T.table1_markdown(rev).splitlines()[2:5] == [T1_MD[3], T1_MD[4], T1_MD[2]]
    old = rev.drop(columns=["e_mean_mm_median", *[c for c in rev.columns if c.startswith("outcome_")]])
    assert T.table1_markdown(old).splitlines()[2].endswith(" | **3285.1** | — | — |")
    assert T.table1_markdown(pd.DataFrame()) == \
        "No tracking results in `tracking.json` (no level has a controller with e_mean_mm).\n"


def test_table1_latex_exact() -> None:
    """The booktabs table line by line: header per metric, one multirow per level, bold as in Markdown, a
    midrule between levels and a bottomrule after the last, escaped names."""
    df = T.table1(T1_TRACKING, T1_CTRLS, ["easy", "medium", "extreme"], ["ORACLE_J"])
    want = [
        r"\begin{table*}[htbp]", r"\centering",
        r"\caption{Tracking performance on the digital twin (mean $\pm$ std over targets and seeds) beside the paper's "
        r"Table~I (real robot). Bold: lowest per configuration within each source.}",
        r"\label{tab:twin_tracking}", r"\setlength{\tabcolsep}{4pt}", r"\begin{tabular}{@{}llcccccccc@{}}", r"\toprule",
        r"\textbf{Config.} & \textbf{Controller} & \multicolumn{2}{c}{\textbf{e\_mean} (mm) $\downarrow$} & "
        r"\multicolumn{2}{c}{\textbf{T95} (steps) $\downarrow$} & \multicolumn{2}{c}{\textbf{Chatter.} (mm) "
        r"$\downarrow$} & \multicolumn{2}{c}{\textbf{Cost} (mm) $\downarrow$} \\",
        r" & & twin & paper & twin & paper & twin & paper & twin & paper \\ \midrule",
        r"\multirow{1}{*}{\textbf{Easy}} & HYBRID & \textbf{0.50 $\pm$ 0.10} & \textbf{0.74} & — & \textbf{47} & — & "
        r"\textbf{0.154} & \textbf{380 $\pm$ 20} & \textbf{371.6} \\",
        r"\midrule",
        r"\multirow{2}{*}{\textbf{Extreme}} & PHY & 26.00 $\pm$ 2.50 & \textbf{26.76} & \textbf{300 $\pm$ 10} & "
        r"\textbf{311} & \textbf{0.020} & \textbf{0.017} & — & \textbf{3285.1} \\",
        r" & ORACLE\_J (reference) & \textbf{1.50 $\pm$ 0.50} & — & — & — & — & — & — & — \\",
        r"\bottomrule", r"\end{tabular}", r"\end{table*}",
    ]
    assert T.table1_latex(df) == "\n".join(want) + "\n"
    rev = T.table1_latex(T.table1(T1_TRACKING, T1_CTRLS, ["extreme", "easy"], ["ORACLE_J"])).splitlines()
    assert rev[9:14] == [want[11], want[12], want[10], want[9], r"\bottomrule"]  # levels in the order given
    assert T.table1_latex(pd.DataFrame()) == "% no tracking results\n"


# --------------------------------------------------------------------------- tables: paired tests

PAIRED = {
    "Easy": {"HYBRID_vs_PHY": {"e_mean_mm": {"p_value": 0.0123, "p_holm": 0.0456, "mean_diff": -1.23456,
                                             "ci_low": -2.0, "ci_high": -0.5, "a_better_frac": 0.75, "n": 12,
                                             "test": "Wilcoxon", "alternative": "two-sided", "significant": True,
                                             "ci": {"lo": 1.0}}}},
    "medium": {"t95_steps": {"PURE_NN_vs_PHY": {"p": 0.2, "method": "t-test"}},
               "HYBRID_vs_PURE_NN": {"cost_mm": {"p": {"holm": 0.5}, "pvalue": 0.04, "p_val": 0.9}}},
    "extreme": {"block1": {"HYBRID_vs_PHY": {"angle_deg": {"p_val": 0.7}}}, "PHY_vs_HYBRID": {"failed": {"p": 0.3}},
                "note": "not a record"},
    "HYBRID_vs_PURE_NN": {"p": 0.6},  # neither level nor metric in its path
}


def test_paired_table_reads_any_nesting() -> None:
    """Level (any case), metric (Table I keys, *_mm/_steps/_deg, failed) and comparison from the path in any order;
    the p key by priority, never a mapping; numeric fields (not booleans) kept; test or method named (no other
    text field); a
    comparison with a path in it names no pair; no Holm p anywhere → a NaN column; not a mapping → empty."""
    pt = T.paired_table(PAIRED, ["easy", "medium", "extreme"], ["PHY", "PURE_NN", "HYBRID"])
    base = {"p_holm": None, "mean_diff": None, "ci_low": None, "ci_high": None, "a_better_frac": None, "n": None,
            "test": None, "p_val": None}
    assert _rec(pt) == [
        {**base, "level": "easy", "comparison": "HYBRID_vs_PHY", "metric": "e_mean_mm", "a": "HYBRID", "b": "PHY",
         "p_value": 0.0123, "p_holm": 0.0456, "mean_diff": -1.23456, "ci_low": -2.0, "ci_high": -0.5,
         "a_better_frac": 0.75, "n": 12.0, "test": "Wilcoxon"},
        {**base, "level": "medium", "comparison": "PURE_NN_vs_PHY", "metric": "t95_steps", "a": "PURE_NN", "b": "PHY",
         "p_value": 0.2, "test": "t-test"},
        {**base, "level": "medium", "comparison": "HYBRID_vs_PURE_NN", "metric": "cost_mm", "a": "HYBRID",
         "b": "PURE_NN", "p_value": 0.04, "p_val": 0.9},
        {**base, "level": "extreme", "comparison": "block1/HYBRID_vs_PHY", "metric": "angle_deg", "a": "", "b": "",
         "p_value": 0.7},
        {**base, "level": "extreme", "comparison": "PHY_vs_HYBRID", "metric": "failed", "a": "PHY", "b": "HYBRID",
         "p_value": 0.3},
        {**base, "level": "", "comparison": "HYBRID_vs_PURE_NN", "metric": "", "a": "HYBRID", "b": "PURE_NN",
         "p_value": 0.6},
    ]
    assert list(pt.columns[:6]) == ["level", "comparison", "metric", "a", "b", "p_value"]
    no_holm = T.paired_table({"easy": {"A_vs_B": {"e_mean_mm": {"p": 0.1}}}}, ["easy"], [])
    assert "p_holm" in no_holm and math.isnan(no_holm.p_holm[0])
    for empty in (None, [1, 2], {"easy": {"A_vs_B": 3}}):
        e = T.paired_table(empty, ["easy"], [])
        assert e.empty and list(e.columns) == ["level", "comparison", "a", "b", "metric", "p_value", "p_holm"]


def test_paired_record_orients_and_refuses_duplicates() -> None:
    """Stored B_vs_A: differences flip sign, A's share of wins is unknown (NaN), p and n as stored; the same pair
    twice (Easy and easy) is an error naming it; an empty table gives NaNs."""
    rec = {"p_value": 0.01, "p_holm": 0.02, "mean_diff": 2.0, "median_diff": 0.5, "a_better_frac": 0.75, "n": 10}
    pt = T.paired_table({"easy": {"PHY_vs_HYBRID": {"cost_mm": rec}}}, ["easy"], [])
    got = T.paired_record(pt, "easy", "HYBRID", "PHY", "cost_mm")
    assert _rec(pd.DataFrame([got])) == [{"p_holm": 0.02, "p_value": 0.01, "mean_diff": -2.0, "median_diff": -0.5,
                                          "a_better_frac": None, "n": 10.0}]
    assert math.isnan(got["a_better_frac"])  # NaN, not None
    assert T.paired_record(pt, "easy", "PHY", "HYBRID", "cost_mm") == {
        "p_holm": 0.02, "p_value": 0.01, "mean_diff": 2.0, "median_diff": 0.5, "a_better_frac": 0.75, "n": 10.0}
    assert math.isnan(T.paired_lookup(pt, "easy", "PHY", "HYBRID", "e_mean_mm"))
    dup = T.paired_table({"easy": {"PHY_vs_HYBRID": {"cost_mm": rec}}, "Easy": {"PHY_vs_HYBRID": {"cost_mm": rec}}},
                         ["easy"], [])
    with pytest.raises(ValueError, match="^paired tests: 2 records for HYBRID vs PHY, cost_mm, easy$"):
        T.paired_record(dup, "easy", "HYBRID", "PHY", "cost_mm")
    empty = T.paired_record(T.paired_table(None, [], []), "easy", "A", "B", "cost_mm")
    assert list(empty) == ["p_holm", "p_value", "mean_diff", "median_diff", "a_better_frac", "n"]
    assert all(math.isnan(v) for v in empty.values())


PT_SMALL = {"easy": {"HYBRID_vs_PHY": {"e_mean_mm": {"p_value": 0.0123, "p_holm": 0.0456, "mean_diff": -1.23456,
                                                     "ci_low": -2.0, "ci_high": -0.5, "a_better_frac": 0.75, "n": 12,
                                                     "test": "Wilcoxon"}}},
            "medium": {"PURE_NN_vs_PHY": {"cost_mm": {"p_value": 0.5}}}}


def test_paired_markdown_and_latex_exact() -> None:
    """Each cell of the paired table (Δ with its CI, A's wins in %, raw and Holm p, '—' where unknown) and the
    note naming the test; the LaTeX twin with escapes and '--'."""
    pt = T.paired_table(PT_SMALL, ["easy", "medium"], [])
    md = [
        "| level | comparison | metric | n | Δ mean (95 % CI) | A better | p | p (Holm) |",
        "|---|---|---|---|---|---|---|---|",
        "| easy | HYBRID_vs_PHY | e_mean_mm | 12 | -1.23 [-2, -0.5] | 75 % | 0.0123 | 0.0456 |",
        "| medium | PURE_NN_vs_PHY | cost_mm | — | — | — | 0.5 | — |",
        "\nComparison A_vs_B: Δ = A − B on the same targets (negative: A lower); CI: bootstrap; p: two-sided Wilcoxon "
        "signed-rank test; p (Holm): adjusted within its family, every pair of controllers at that level on that "
        "metric (the p the claims and verdicts use).",
    ]
    assert T.paired_markdown(pt) == "\n".join(md) + "\n"
    tex = [
        r"\begin{table}[htbp]", r"\centering",
        r"\caption{Paired tests of every controller pair A\_vs\_B on the twin ($\Delta$ = A $-$ B; p Holm-adjusted over "
        r"the pairs of a level and metric).}",
        r"\label{tab:twin_paired}", r"\begin{tabular}{@{}lllrrrrr@{}}", r"\toprule",
        r"level & comparison & metric & n & $\Delta$ mean (95 \% CI) & A better & p & p (Holm) \\ \midrule",
        r"easy & HYBRID\_vs\_PHY & e\_mean\_mm & 12 & -1.23 [-2, -0.5] & 75 \% & 0.0123 & 0.0456 \\",
        r"medium & PURE\_NN\_vs\_PHY & cost\_mm & -- & -- & -- & 0.5 & -- \\",
        r"\bottomrule", r"\end{tabular}", r"\end{table}",
    ]
    assert T.paired_latex(pt) == "\n".join(tex) + "\n"
    untyped = T.paired_table({"easy": {"A_vs_B": {"e_mean_mm": {"p": 0.1}}}}, ["easy"], [])
    assert "p: two-sided paired signed-rank test;" in T.paired_markdown(untyped)
    assert T.paired_latex(untyped).splitlines()[6:8] == [tex[6], r"easy & A\_vs\_B & e\_mean\_mm & -- & -- & -- & 0.1 & -- \\"]
    assert "| easy | A_vs_B | e_mean_mm | — | — | — | 0.1 | — |" in T.paired_markdown(untyped)
    no_ci = T.paired_table({"easy": {"A_vs_B": {"e_mean_mm": {"p": 0.1, "mean_diff": 0.25, "ci_low": -1.0}}}},
                           ["easy"], [])
    assert "| easy | A_vs_B | e_mean_mm | — | +0.25 | — | 0.1 | — |" in T.paired_markdown(no_ci)  # half a CI: none
    bare = pd.DataFrame([{"n": 3}])  # a table of another origin: only n; every other cell unknown
    assert T.paired_markdown(bare).splitlines()[2] == "|  |  |  | 3 | — | — | — | — |"
    assert "p: two-sided paired signed-rank test;" in T.paired_markdown(bare)
    empty = T.paired_table(None, [], [])
    assert T.paired_markdown(empty) == "No paired tests found in `tracking.json` (`paired`).\n"
    assert T.paired_latex(empty) == "% no paired tests\n"


# --------------------------------------------------------------------------- tables: beyond Table I

EXTRA_TRACKING = {
    "easy": {
        "PHY": {"e_mean_mm": {"mean": 2.0, "std": 0.5, "n": 12, "median": 1.75}, "t95_steps": {"mean": 20.0, "n": 12},
                "t_1mm_steps": {"mean": 40.0, "std": 4.0, "n": 10}, "never_converged": {"count": 3, "n": 12},
                "reached_1mm": {"mean": 2.0, "count": 6, "n": 12}, "outcomes": {"converged": 9, "n": 12},
                "vision": {"e_mean_mm": {"mean": 2.5, "std": 0.25, "n": 12}, "failed": {"count": 1, "n": 12},
                           "inner": {"x_mm": 1.0}},
                "note": "x", "failed": 0.25},
        "ZETA": {"jerk": 1.5, "cost_mm": {"mean": 5.0, "median": "bad"}},
        "ALPHA": {"e_mean_mm": {"mean": 1.0, "median": 0.9}},
        "HYBRID": 5.0,
    },
    "paired": {"easy": {}},
}


def _x(ctrl: str, metric: str, mean: float, std: float | None = None, n: float | None = None) -> dict:
    return {"level": "easy", "controller": ctrl, "metric": metric, "mean": mean, "std": std, "n": n}


def test_extra_tracking_metrics_flattens_every_cell() -> None:
    """Beyond Table I: the given controllers first then the others sorted (references marked, non-mappings
    skipped); Table I metrics only as their median; count records as means (a cell with a mean is no count
    record); nested groups prefixed; outcomes
    and non-numbers left out."""
    ex = T.extra_tracking_metrics(EXTRA_TRACKING, ["HYBRID", "PHY"], ["easy", "medium"], ["ALPHA"])
    assert _rec(ex) == [
        _x("PHY", "e_mean_mm median", 1.75, None, 12.0), _x("PHY", "t_1mm_steps", 40.0, 4.0, 10.0),
        _x("PHY", "never_converged", 3.0, None, 12.0), _x("PHY", "reached_1mm", 2.0, None, 12.0),
        _x("PHY", "vision.e_mean_mm", 2.5, 0.25, 12.0), _x("PHY", "vision.failed", 1.0, None, 12.0),
        _x("PHY", "vision.inner.x_mm", 1.0), _x("PHY", "failed", 0.25),
        _x("ALPHA (reference)", "e_mean_mm median", 0.9), _x("ZETA", "jerk", 1.5),
    ]
    empty = T.extra_tracking_metrics({}, ["PHY"], ["easy"])
    assert empty.empty and list(empty.columns) == ["level", "controller", "metric", "mean", "std", "n"]


def test_extra_markdown_exact() -> None:
    """Pivoted per (level, controller) in order, vision.* left out, counts and *_steps whole, '—' where a
    controller lacks the metric."""
    ex = T.extra_tracking_metrics(EXTRA_TRACKING, ["HYBRID", "PHY"], ["easy", "medium"], ["ALPHA"])
    want = [
        "| Config. | Controller | e_mean_mm median | t_1mm_steps | never_converged | reached_1mm | failed | jerk |",
        "|---|---|---|---|---|---|---|---|",
        "| Easy | PHY | 1.75 | 40 ± 4 | 3 | 2 | 0.25 | — |",
        "| Easy | ALPHA (reference) | 0.90 | — | — | — | — | — |",
        "| Easy | ZETA | — | — | — | — | — | 1.50 |",
        "\nmean ± std over targets × seeds; `never_converged`/`reached_1mm`: counts; `… median`: median over targets. "
        "Metrics from the controller's own vision estimate are in `tracking_extra.csv` (`vision.*`).",
    ]
    assert T.extra_markdown(ex) == "\n".join(want) + "\n"
    assert T.extra_markdown(T.extra_tracking_metrics({}, [], [])) == "No further tracking metrics.\n"


def test_variants_table_baseline_row_and_zero_baseline() -> None:
    """The baseline's own row has no Δ, ratio or p (even with a record named after it); a zero baseline mean gives
    no ratio (not a division error), one below 1 does; no never_converged → '—'; the audit of that level and
    controller, NaN without; the paper's learned ones out."""
    tr = {"easy": {"PHY": {"e_mean_mm": {"mean": 0.0, "median": 0.0}},
                   "HYBRID-SS": {"e_mean_mm": {"mean": 2.0, "median": 1.0}, "never_converged": {"count": 2, "n": 10}}},
          "medium": {"PHY": {"e_mean_mm": {"mean": 4.0, "median": 3.0}, "never_converged": {"count": 1, "n": 10}},
                     "HYBRID-SS": {"e_mean_mm": {"mean": 3.0}}, "PURE_NN": {"e_mean_mm": {"mean": 1.0}}},
          "paired": {"medium": {"HYBRID-SS_vs_PHY": {"e_mean_mm": {"mean_diff": -1.0, "p_holm": 0.04}},
                                "PHY_vs_PHY": {"e_mean_mm": {"mean_diff": 9.0, "p_holm": 0.9}}}},
          "extreme": {"PHY": {"e_mean_mm": {"mean": 0.5}}, "HYBRID-SS": {"e_mean_mm": {"mean": 0.25}}}}
    audit = {"medium": {"HYBRID-SS": {"cosine_mean": 0.9, "scale_mean": 1.1}},
             "easy": {"PHY": {"cosine_mean": 0.5, "scale_mean": 0.25}}}
    vt = T.variants_table(tr, audit, ["PHY", "PURE_NN", "HYBRID-SS"], ["easy", "medium", "extreme"],
                          ("PHY", "PURE_NN", "HYBRID"))

    def row(lv: str, c: str, mean: float, med: float | None, nc: str, d: float | None = None,
            ratio: float | None = None, p: float | None = None, cos: float | None = None,
            scale: float | None = None) -> dict:
        return {"level": lv, "controller": c, "e_mean mean (mm)": mean, "e_mean median (mm)": med, "never converged": nc,
                "Δ vs PHY (mm)": d, "ratio to PHY": ratio, "p (Holm)": p, "J cosine vs oracle": cos,
                "J scale vs oracle": scale}

    assert _rec(vt) == [row("easy", "PHY", 0.0, 0.0, "—", cos=0.5, scale=0.25), row("easy", "HYBRID-SS", 2.0, 1.0, "2/10"),
                        row("medium", "PHY", 4.0, 3.0, "1/10"),
                        row("medium", "HYBRID-SS", 3.0, None, "—", -1.0, 0.75, 0.04, 0.9, 1.1),
                        row("extreme", "PHY", 0.5, None, "—"), row("extreme", "HYBRID-SS", 0.25, None, "—", ratio=0.5)]


def test_trained_vs_model_less_lines_exact() -> None:
    """Each level's sentence in full; a tie does not beat; p == α is not significant; no paired record → 'no paired
    test'; a level without one of the groups is not compared, naming which."""
    roles = {"NN": "trained", "ML": "model-less", "PHY": "analytical"}

    def cell(m: float) -> dict:
        return {"e_mean_mm": {"mean": m, "median": m / 2}}

    tr = {"easy": {"NN": cell(1.0), "ML": cell(2.0), "PHY": cell(9.0)},
          "medium": {"NN": cell(3.0), "ML": cell(3.0)},
          "extreme": {"NN": cell(1.0), "ML": cell(1.5)},
          "hard": {"ML": cell(1.0), "PHY": cell(2.0)},
          "huge": {"NN": cell(1.0)}}
    tr["paired"] = {"easy": {"ML_vs_NN": {"e_mean_mm": {"p_value": 0.01, "p_holm": 0.05, "mean_diff": 1.0, "n": 20}}},
                    "medium": {"NN_vs_ML": {"e_mean_mm": {"p_value": 0.001, "p_holm": 0.002, "mean_diff": 0.0, "n": 20}}}}
    levels = ["easy", "medium", "extreme", "hard", "huge"]
    pt = T.paired_table(tr["paired"], levels, list(roles))
    vs = T.trained_vs_model_less(tr, pt, roles, levels, 0.05)
    assert list(vs.line) == [
        "Easy: the best trained controller, NN (1.00 mm, median 0.50), is lower than (not significantly) the best "
        "model-less one, ML (2.00 mm, median 1.00): paired Δ -1.00 mm over 20 targets, Holm p = 0.05 (α = 0.05).",
        "Medium: the best trained controller, NN (3.00 mm, median 1.50), does not beat the best model-less one, ML "
        "(3.00 mm, median 1.50): paired Δ +0.00 mm over 20 targets, Holm p = 0.002 (α = 0.05).",
        "Extreme: the best trained controller, NN (1.00 mm, median 0.50), is lower than (not significantly) the best "
        "model-less one, ML (1.50 mm, median 0.75): paired Δ +nan mm over nan targets, no paired test (α = 0.05).",
        "Hard: no trained controller ran.", "Huge: no model-less controller ran.",
    ]
    assert list(vs.verdict) == ["lower, not significantly", "does not beat", "lower, not significantly",
                                "not compared", "not compared"]
    assert list(vs.level) == levels
    assert list(vs.trained) == ["NN", "NN", "NN", "", "NN"] and list(vs.model_less) == ["ML", "ML", "ML", "ML", ""]
    e = vs.iloc[0]
    assert (e.trained_mean, e.trained_median, e.model_less_mean, e.model_less_median, e.mean_diff, e.n, e.p_holm) == \
        (1.0, 0.5, 2.0, 1.0, -1.0, 20.0, 0.05)
    beats = T.trained_vs_model_less(tr, pt, roles, ["easy"], 0.06)
    assert beats.verdict[0] == "beats" and " beats the best model-less one" in beats.line[0]


def test_ablation_table_and_markdown_exact() -> None:
    """Modes from one_step then from each tracking level (mappings only, never "paired"); one-step per level
    (cell or number), closed-loop mean and std; the Markdown with 3 digits for one-step, '—' where not run."""
    one = {"HYBRID": {"easy": 0.3, "medium": {"mean": 0.9}}, "NO_GRU": 5.0, "paired": {"easy": 1.0}}
    tr = {"easy": {"HYBRID": {"e_mean_mm": {"mean": 1.0, "std": 0.2}}, "PHY": {"e_mean_mm": {"mean": 2.0, "std": 0.4}},
                   "NOTE": "text"},
          "paired": {"easy": {"HYBRID_vs_PHY": {"e_mean_mm": {"p": 0.1}}}}, "meta": {"observation": "vision"}}
    df = T.ablation_table(one, tr, ["easy", "medium"])

    def row(mode: str, os_e: float | None, cl_e: float | None, sd_e: float | None, os_m: float | None) -> dict:
        return {"mode": mode, "one_step_easy_mm": os_e, "closed_loop_easy_e_mean_mm": cl_e,
                "closed_loop_easy_e_mean_std": sd_e, "one_step_medium_mm": os_m, "closed_loop_medium_e_mean_mm": None,
                "closed_loop_medium_e_mean_std": None}

    assert _rec(df) == [row("HYBRID", 0.3, 1.0, 0.2, 0.9), row("NO_GRU", None, None, None, None),
                        row("PHY", None, 2.0, 0.4, None)]
    want = ["| Mode | one-step easy (mm) | one-step medium (mm) | closed-loop e_mean easy (mm) | "
            "closed-loop e_mean medium (mm) |", "|---|---|---|---|---|",
            "| HYBRID | 0.300 | 0.900 | 1.00 ± 0.20 | — |", "| NO_GRU | — | — | — | — |", "| PHY | — | — | 2.00 ± 0.40 | — |",
            "\n— : not run (that mode was not trained or not evaluated closed-loop)."]
    assert T.ablation_markdown(df, ["easy", "medium"]) == "\n".join(want) + "\n"
    assert list(T.ablation_table(None, tr, ["easy"])["mode"]) == ["HYBRID", "PHY"]
    assert list(T.ablation_table(one, None, ["easy"])["mode"]) == ["HYBRID", "NO_GRU"]
    assert T.ablation_markdown(pd.DataFrame(), ["easy"]) == "No ablation data.\n"


def test_generic_tables_exact() -> None:
    """Floats with 3 significant digits ('—'/'--' for NaN), other values as text, LaTeX escapes, one right-aligned
    column per value column; the empty messages."""
    df = pd.DataFrame({"metric": ["a_b", "c%"], "value": [1.23456, math.nan], "count": [3, 4]})
    assert T.generic_markdown(df) == "| metric | value | count |\n|---|---|---|\n| a_b | 1.23 | 3 |\n| c% | — | 4 |\n"
    want = [r"\begin{table}[htbp]", r"\centering", r"\caption{Cap}", r"\label{tab:x}", r"\begin{tabular}{@{}lrr@{}}",
            r"\toprule", r"metric & value & count \\ \midrule", r"a\_b & 1.23 & 3 \\", r"c\% & -- & 4 \\",
            r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    assert T.generic_latex(df, "Cap", "tab:x") == "\n".join(want) + "\n"
    assert T.generic_latex(pd.DataFrame(), "Cap", "tab:x") == "% tab:x: no data\n"
    assert T.generic_markdown(pd.DataFrame()) == "No data.\n"


def test_twin_fidelity_and_curation_tables_exact() -> None:
    """Twin fidelity: each field from its own place (static per level, headroom per level and controller), NaN
    where absent, whatever is missing; curation: numbers only (not booleans or text), one level of nesting."""
    fid = {"easy": {"node_error_mean_mm": 1.5, "node_error_p95_mm": 3.0, "jacobian_cosine_mean": 0.95},
           "headroom": {"easy": {"phy": {"e_mean_mm": 2.0, "failed": 0.1}, "oracle": {"e_mean_mm": 1.0, "failed": 0.0},
                                 "negative_eig_fraction": 0.05},
                        "extreme": {"phy": None, "oracle": {"e_mean_mm": 4.0}}}}
    keys = ["node_error_mean_mm", "node_error_p95_mm", "jacobian_cosine_mean", "phy_e_mean_mm", "oracle_e_mean_mm",
            "phy_failed", "oracle_failed", "negative_eig_fraction"]
    assert _rec(T.twin_fidelity_table(fid, ["easy", "extreme"])) == [
        {"level": "easy", **dict(zip(keys, (1.5, 3.0, 0.95, 2.0, 1.0, 0.1, 0.0, 0.05)))},
        {"level": "extreme", **dict(zip(keys, (None, None, None, None, 4.0, None, None, None)))}]
    assert _rec(T.twin_fidelity_table(None, ["medium"])) == [{"level": "medium", **dict.fromkeys(keys)}]
    static = T.twin_fidelity_table({"easy": {"node_error_mean_mm": 2.0}}, ["easy"])  # no headroom at all
    assert _rec(static) == [{"level": "easy", **dict.fromkeys(keys), "node_error_mean_mm": 2.0}]
    cur = {"kept": 90, "flag": True, "name": "x", "splits": {"train": 10, "val": 2.5, "ok": False, "s": "y"}, "ratio": 0.5}
    assert _rec(T.curation_table(cur)) == [{"metric": "kept", "value": 90.0}, {"metric": "splits.train", "value": 10.0},
                                           {"metric": "splits.val", "value": 2.5}, {"metric": "ratio", "value": 0.5}]
    empty = T.curation_table(None)
    assert empty.empty and list(empty.columns) == ["metric", "value"]


def test_write_table_writes_each_file(tmp_path: Path) -> None:
    """CSV without the index, Markdown and LaTeX as given, in that order; either text None → no such file (the
    other still written)."""
    df = pd.DataFrame({"a": [1, 2]})
    assert T.write_table(df, "md text", "tex text", tmp_path / "t") == [tmp_path / f"t.{s}" for s in ("csv", "md", "tex")]
    assert (tmp_path / "t.csv").read_text() == "a\n1\n2\n" and (tmp_path / "t.md").read_text() == "md text"
    assert (tmp_path / "t.tex").read_text() == "tex text"
    assert T.write_table(df, "md", None, tmp_path / "u") == [tmp_path / "u.csv", tmp_path / "u.md"]
    assert not (tmp_path / "u.tex").exists()
    assert T.write_table(df, None, "tex", tmp_path / "v") == [tmp_path / "v.csv", tmp_path / "v.tex"]
