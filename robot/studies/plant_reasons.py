"""Why the learned advantage fails where it fails on the plant sweep (issue 27): measured on each plant's
paired Extreme runs, not argued.

The sweep's verdict per plant (:mod:`robot.experiments.plants`) says *which* criterion failed (the
mean ratio, the Holm-adjusted p, the Easy level). This module says *why*, from the runs themselves
(the experiment's ``reports/metrics/tracking_runs.json``: one record per target and seed, its e_mean and
its outcome class): how many of PHY's runs never converge and how much of PHY's summed error they
carry, how the best learned controller does on the runs both converge, how many pairs it wins, the
raw Wilcoxon p, and the smallest Holm-adjusted p that the number of pairs can give at all (an exact
two-sided signed-rank test on n pairs cannot go below 2 / 2^n, and the Holm family of tracking.json is
every pair of controllers on the level: K controllers, K (K - 1) / 2 tests).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from robot.experiments.plants import _show as read_commit_file
from robot.experiments.stats import paired_test

RUNS_FILE = "reports/metrics/tracking_runs.json"
CONVERGED = "converged"


def paired_reason(runs: list[dict[str, Any]], best: str, phy: str, level: str, n_tests: int,
                  alpha: float) -> dict[str, Any]:
    """The measured reason of one plant: ``best`` against ``phy`` on ``level``, paired by run key.

    ``n_tests``: the size of the level's Holm family (tracking.json adjusts over every pair of controllers)."""
    by: dict[str, dict[str, dict[str, Any]]] = {}
    for r in runs:
        if r["level"] == level and r["controller"] in (best, phy):
            by.setdefault(r["controller"], {})[r["key"]] = r
    keys = sorted(set(by.get(best, {})) & set(by.get(phy, {})))
    if not keys:
        return {"pairs": 0, "text": f"no paired {level} runs of {best} and {phy}"}
    e_phy = np.array([by[phy][k]["e_mean_mm"] for k in keys], dtype=float)
    e_best = np.array([by[best][k]["e_mean_mm"] for k in keys], dtype=float)
    phy_out = [by[phy][k]["outcome"] == CONVERGED for k in keys]
    best_out = [by[best][k]["outcome"] == CONVERGED for k in keys]
    both = np.array([a and b for a, b in zip(phy_out, best_out)])
    n = len(keys)
    test = paired_test(e_best, e_phy)
    min_p_holm = min(1.0, n_tests * 2.0 / 2.0**n)
    phy_nc = int(n - sum(phy_out))
    share = float(e_phy[~np.array(phy_out)].sum() / e_phy.sum()) if phy_nc and e_phy.sum() > 0 else 0.0
    ratio_both = float(e_best[both].mean() / e_phy[both].mean()) if both.any() and e_phy[both].mean() > 0 else None
    out = {"level": level, "controller": best, "pairs": n, "wins": int(np.sum(e_best < e_phy)),
           "phy_not_converged": phy_nc, "phy_not_converged_share": share,
           "best_not_converged": int(n - sum(best_out)), "both_converged": int(both.sum()),
           "ratio_where_both_converge": ratio_both, "wins_where_both_converge": int(np.sum((e_best < e_phy) & both)),
           "median_diff_mm": test["median_diff"], "p_raw": test["p_value"], "n_tests": n_tests,
           "min_p_holm": min_p_holm, "power_limited": bool(min_p_holm >= alpha)}
    out["text"] = _text(out, best, alpha)
    return out


def _text(r: dict[str, Any], best: str, alpha: float) -> str:
    parts = []
    if r["phy_not_converged"]:
        parts.append(f"{r['phy_not_converged']} of PHY's {r['pairs']} runs never converge and carry "
                     f"{r['phy_not_converged_share']:.0%} of its summed e_mean")
    if r["ratio_where_both_converge"] is not None:
        parts.append(f"on the {r['both_converged']} runs both converge {best} is "
                     f"{r['ratio_where_both_converge']:.2f} × PHY ({r['wins_where_both_converge']} wins)")
    if r["best_not_converged"]:
        parts.append(f"{best} itself never converges on {r['best_not_converged']}")
    parts.append(f"{best} wins {r['wins']} of {r['pairs']} pairs, median difference {r['median_diff_mm']:+.2f} mm, "
                 f"raw Wilcoxon p {r['p_raw']:.3g}")
    if r["power_limited"]:
        parts.append(f"{r['pairs']} pairs cannot reach Holm p < {alpha} over {r['n_tests']} pairwise comparisons at all "
                     f"(smallest {r['min_p_holm']:.3g})")
    return "; ".join(parts)


def _runs_of(root: Path, commit: str) -> list[dict[str, Any]] | None:
    """The runs of an experiment's commit (the sweep's own reader of its files), None without the file."""
    doc = read_commit_file(root, commit, RUNS_FILE)
    return None if doc is None else doc["runs"]


def add_reasons(root: Path, summary: dict[str, Any], level: str = "extreme") -> dict[str, Any]:
    """``summary`` (the sweep's, :func:`robot.experiments.plants.summarise`) with ``why`` on every plant that
    has headroom: the measured reason its advantage fails, or what it holds on. Runs come from each
    plant's experiment commit; a plant whose commit has no runs file says so."""
    alpha = summary["criteria"]["alpha"]
    for p in summary["plants"]:
        if p.get("status") != "ok" or not p["headroom"].get("exists") or not p.get("best_learned"):
            continue
        runs = _runs_of(Path(root), p["commit"]) if p.get("commit") else None
        if runs is None:
            p["why"] = {"text": f"{RUNS_FILE} not in the experiment's commit"}
            continue
        k = len(p["controllers"])
        n_tests = k * (k - 1) // 2  # tracking.json's Holm family: every pair of the level's controllers
        p["why"] = paired_reason(runs, p["best_learned"], p["phy"], level, n_tests, alpha)
    return summary


def reason_lines(summary: dict[str, Any]) -> list[str]:
    """RESULTS.md lines: per plant with headroom, the measured reason behind its verdict."""
    rows = [p for p in summary.get("plants", []) if p.get("why")]
    if not rows:
        return []
    out = ["Why, measured on the paired Extreme runs (robot/studies/plant_reasons.py):", ""]
    out += [f"- {p['name']} ({p['verdict']}): {p['why']['text']}." for p in rows]
    return out
