"""Edge cases and exact values of robot/reports/tables.py and robot/reports/results.py that its main tests left open:
each test here kills mutants that survived them (scripts/mutation.sh; docs/mutation.md)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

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
    parts = [Part("a", REPRODUCED), Part("b", PARTLY), Part("c", PARTLY)]
    assert _combine(parts) == (PARTLY, "direction holds everywhere; not significant (or short of the margin) in b, c")
    assert _combine([*parts, Part("d", NOT_REPRODUCED), Part("e", NOT_REPRODUCED)]) == \
        (NOT_REPRODUCED, "fails in d, e")


def test_cell_text_escapes_pipes_and_newlines() -> None:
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


def test_evaluate_claims_fills_every_field_of_a_verdict() -> None:
    """A claim that is evaluated gets verdict, twin numbers, criterion and where, in that order."""
    c = {x.id: x for x in evaluate_claims(_inp(obstacle={"tip_error_final_mm": 6.0, "tip_error_mean_mm": 10.0}), RCFG)}
    assert (c["C13"].verdict, c["C13"].twin, c["C13"].detail, c["C13"].where) == (
        NOT_REPRODUCED, "final 6.00 mm (mean 10.00 mm)", "final ≤ 5.0 mm and below the mean", "final 6.0 mm")


def test_summary_counts_each_verdict_without_the_premise() -> None:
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
              Claim("C2", "Sec. IV", "Second", "75.5 %", verdict=NOT_EVALUATED, detail="missing input: x"),
              Claim("P1", "SPEC §4", "Premise", "—", twin="PHY 2.00", verdict=REPRODUCED, detail="margin")]
    figures = [Artifact("fig4", "Fig. 4", "figures/fig4.png", caption="Tracking."),
               Artifact("anim", "Animation", "figures/a.gif"),
               Artifact("csv", "Table link", "tables/x.csv", caption="CSV."),
               Artifact("fig7", "Fig. 7", None, reason="no obstacle run")]
    md = render_results_md(claims, figures, {"t1": ("Table I", "| a |\n|---|\n\n")},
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
        "## Tables", "", "### Table I", "", "| a |", "|---|",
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
