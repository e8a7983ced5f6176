"""The seeds summary (reports/metrics/seeds.json): spread over training seeds, a test over seeds and
targets, and whether each claim holds for every seed.

Cells: per level and controller, the mean e_mean of each seed (its mean over the targets), and
the mean, SD, min and max of those per-seed means; a controller without a trained model has one
value (it does not depend on the training seed). Tests: the difference A − B on the same targets,
``d[k, t]`` for training seed k and target t, tested with a two-way (crossed) bootstrap that
resamples seeds and targets independently (Owen 2007, "The pigeonhole bootstrap"; Brennan's
two-facet generalisability design): both the target-to-target and the seed-to-seed variation
enter its interval. p is the two-sided bootstrap percentile p (twice the smaller tail beyond
zero), Holm-adjusted over the comparisons of a level. With K = 3 seeds the seed factor has few
distinct resamples and the interval is optimistic by about (K − 1)/K in the seed variance
component; docs/experiments.md ("Seeds") says so.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from robot.experiments.stats import holm

if TYPE_CHECKING:
    from robot.params import Params

METRIC = "e_mean_mm"
BEST_LEVEL = "extreme"  # "best learned vs PHY on Extreme"
BASELINE = "PHY"  # the analytical model every learned controller is compared with
BETTER_SIG, BETTER_NS, NOT_BETTER = "better, significant", "better, not significant", "not better"


def crossed_bootstrap(d: np.ndarray, n_boot: int, seed: int, level: float) -> dict[str, float]:
    """Mean of ``d`` (K seeds × T targets, NaN-free) with a two-way bootstrap CI and percentile p."""
    d = np.asarray(d, dtype=np.float64)
    k, t = d.shape
    rng = np.random.default_rng(seed)
    rows = rng.integers(0, k, size=(n_boot, k))
    cols = rng.integers(0, t, size=(n_boot, t))
    grid = np.take_along_axis(d[rows], np.repeat(cols[:, None, :], k, axis=1), axis=2)  # (n_boot, K, T)
    boots = grid.mean(axis=(1, 2))
    a = (1.0 - level) / 2
    lo, hi = np.quantile(boots, [a, 1 - a])
    p = min(1.0, 2.0 * min(float(np.mean(boots <= 0)), float(np.mean(boots >= 0))))
    return {"mean_diff": float(d.mean()), "ci_low": float(lo), "ci_high": float(hi), "p_value": p,
            "n_seeds": int(k), "n_targets": int(t), "test": "two-way bootstrap (seeds × targets)"}


def _by_key(rows: list[dict[str, Any]], level: str, label: str) -> dict[str, float]:
    return {r["key"]: float(r.get(METRIC, math.nan)) for r in rows if r["level"] == level and r["controller"] == label}


def diff_matrix(rows: dict[int, list[dict[str, Any]]], level: str, a: str, b: str) -> np.ndarray:
    """``d[k, t]`` = A − B per seed and target, on the targets every seed has finite for both."""
    per = {s: (_by_key(r, level, a), _by_key(r, level, b)) for s, r in rows.items()}
    keys = sorted(set.intersection(*[set(x) & set(y) for x, y in per.values()]))
    d = np.array([[per[s][0][k] - per[s][1][k] for k in keys] for s in rows]).reshape(len(rows), len(keys))
    return d[:, np.isfinite(d).all(axis=0)]


def cells(rows: dict[int, list[dict[str, Any]]], levels: list[str], learned: list[str],
          fixed: list[str]) -> dict[str, Any]:
    """level → controller → per-seed means of e_mean and their mean / SD / min / max."""
    out: dict[str, Any] = {}
    first = next(iter(rows))
    for lv in levels:
        out[lv] = {}
        for label in [*fixed, *learned]:
            seeds = list(rows) if label in learned else [first]
            means = {s: _finite_mean(_by_key(rows[s], lv, label).values()) for s in seeds}
            vals = np.array([v for v in means.values() if math.isfinite(v)])
            if vals.size == 0:
                continue
            n_t = len(_by_key(rows[first], lv, label))
            out[lv][label] = {
                "seed_dependent": label in learned, "per_seed_mean": {str(s): v for s, v in means.items()},
                "mean": float(vals.mean()), "sd": float(vals.std(ddof=1)) if vals.size > 1 else 0.0,
                "min": float(vals.min()), "max": float(vals.max()), "n_seeds": int(vals.size), "n_targets": n_t,
            }
    return out


def _finite_mean(values: Any) -> float:
    v = np.array([x for x in values if math.isfinite(x)])
    return float(v.mean()) if v.size else math.nan


def comparisons(learned: list[str], fixed: list[str], references: list[str]) -> list[tuple[str, str]]:
    """Every learned controller vs each fixed non-reference one (PHY, MODEL_LESS) and vs each other."""
    base = [f for f in fixed if f not in references]
    return [(a, b) for a in learned for b in base] + [(a, b) for i, a in enumerate(learned) for b in learned[:i]]


def tests(rows: dict[int, list[dict[str, Any]]], levels: list[str], pairs: list[tuple[str, str]], n_boot: int,
          seed: int, level_ci: float) -> dict[str, Any]:
    """level → "<A>_vs_<B>" → the two-way bootstrap of A − B, Holm-adjusted over the level's pairs."""
    out: dict[str, Any] = {}
    for lv in levels:
        res = {}
        for a, b in pairs:
            d = diff_matrix(rows, lv, a, b)
            if d.shape[1] < 2:
                continue
            r = crossed_bootstrap(d, n_boot, seed, level_ci)
            r["per_seed_mean_diff"] = {str(s): float(x) for s, x in zip(rows, d.mean(axis=1))}
            res[f"{a}_vs_{b}"] = r
        for r, ph in zip(res.values(), holm([r["p_value"] for r in res.values()])):
            r["p_holm"] = ph
        out[lv] = res
    return out


def _verdict_of(mean_diff: float, p: float, alpha: float) -> str:
    if not (math.isfinite(mean_diff) and mean_diff < 0):
        return NOT_BETTER
    return BETTER_SIG if math.isfinite(p) and p < alpha else BETTER_NS


def best_learned_vs_phy(per_seed: dict[int, dict[str, Any]], learned: list[str], references: list[str],
                        alpha: float, reference_seed: int) -> dict[str, Any]:
    """Per seed: the learned controller with the lowest Extreme mean e_mean against PHY (that seed's
    paired Wilcoxon, Holm-adjusted as in tracking.json), and whether the verdict is the same at every seed."""
    res: dict[str, Any] = {}
    for s, summ in per_seed.items():
        ext = summ["tracking"].get(BEST_LEVEL) or {}
        cands = {c: ext[c][METRIC]["mean"] for c in learned if c in ext and c not in references}
        if not cands or BASELINE not in ext:
            continue
        best = min(cands, key=lambda c: cands[c])
        test = ((summ["tracking"].get("paired") or {}).get(BEST_LEVEL) or {}).get(f"{best}_vs_{BASELINE}", {})
        t = test.get(METRIC, {})
        md, ph = float(t.get("mean_diff", math.nan)), float(t.get("p_holm", math.nan))
        res[str(s)] = {"controller": best, "mean": cands[best], "phy_mean": ext[BASELINE][METRIC]["mean"],
                       "mean_diff": md, "median_diff": float(t.get("median_diff", math.nan)), "p_holm": ph,
                       "verdict": _verdict_of(md, ph, alpha)}
    return {"level": BEST_LEVEL, "metric": METRIC, "alpha": alpha, "per_seed": res,
            **_holds({s: r["verdict"] for s, r in res.items()}, reference_seed)}


def _holds(verdicts: dict[str, str], reference_seed: int) -> dict[str, Any]:
    """The reference verdict (the default seed's, else the most common) and the seeds that differ."""
    if not verdicts:
        return {"reference_seed": None, "reference": None, "holds_for_every_seed": False, "differs_at": []}
    ref_seed = str(reference_seed) if str(reference_seed) in verdicts else None
    vals = list(verdicts.values())
    ref = verdicts[ref_seed] if ref_seed is not None else max(set(vals), key=vals.count)
    differs = [int(s) for s, v in verdicts.items() if v != ref]
    return {"reference_seed": None if ref_seed is None else int(ref_seed), "reference": ref,
            "holds_for_every_seed": not differs, "differs_at": differs}


def claims_by_seed(per_seed: dict[int, dict[str, Any]], reference_seed: int) -> dict[str, Any]:
    """claim id → its verdict per seed, the default seed's verdict and the seeds where it differs."""
    ids = list(dict.fromkeys(cid for summ in per_seed.values() for cid in summ["claims"]))
    out = {}
    for cid in ids:
        verdicts = {str(s): summ["claims"][cid]["verdict"] for s, summ in per_seed.items() if cid in summ["claims"]}
        statement = next(summ["claims"][cid]["statement"] for summ in per_seed.values() if cid in summ["claims"])
        out[cid] = {"statement": statement, "per_seed": verdicts, **_holds(verdicts, reference_seed)}
    return out


def study_summary(plan: Any, cfg: Any, p: Params, rows: dict[int, list[dict[str, Any]]],
                  per_seed: dict[int, dict[str, Any]], trainings: dict[int, dict[str, Any]]) -> dict[str, Any]:
    """reports/metrics/seeds.json from the per-target rows and per-seed summaries of the study (levels,
    references and α from ``p.evaluate`` and ``p.report.claims``)."""
    levels = list(p.evaluate.tracking.levels)
    refs = [label for label, s in p.evaluate.controllers.items() if s.get("reference")]
    alpha = float(p.report.claims.alpha)
    pairs = comparisons(plan.learned, plan.fixed, refs)
    train = {str(s): {m: {k: t.get(k) for k in ("epochs", "best_epoch", "stop_reason", "train_time_s")}
                      | {"val_node_err_mm": t["val"]["node_err_mm"]} for m, t in per.items()}
             for s, per in trainings.items()}
    compute = {str(s): {m: t.get("compute") for m, t in per.items()} for s, per in trainings.items()}
    return {
        "meta": {"seeds": plan.seeds, "default_seed": plan.default_seed, "modes": plan.modes,
                 "learned": plan.learned, "fixed": plan.fixed, "references": refs, "tasks": plan.tasks,
                 "metric": METRIC, "bootstrap": cfg.bootstrap, "level": cfg.level, "alpha": alpha,
                 "profile": p.profile, "training": train, "compute": compute},
        "cells": cells(rows, levels, plan.learned, plan.fixed),
        "tests": tests(rows, levels, pairs, cfg.bootstrap, cfg.seed, cfg.level),
        "claims": claims_by_seed(per_seed, plan.default_seed),
        "best_learned_vs_phy": best_learned_vs_phy(per_seed, plan.learned, refs, alpha, plan.default_seed),
    }
