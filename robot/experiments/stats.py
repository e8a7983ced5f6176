"""Comparisons of controllers: paired on the same targets (Wilcoxon signed-rank + bootstrap CI), and of
one controller across levels (different targets: Mann–Whitney U), with the Holm adjustment."""

from __future__ import annotations

import numpy as np


def paired_test(a: np.ndarray, b: np.ndarray, n_boot: int = 2000, seed: int = 0, level: float = 0.95) -> dict[str, float]:
    """Compare paired samples a (e.g. HYBRID) against b (a baseline) on the same targets.

    Returns n, mean and median of the difference a − b, a percentile bootstrap CI of the
    mean difference, the fraction of pairs where a < b, and the two-sided Wilcoxon
    signed-rank ``p_value`` (NaN when fewer than 2 non-zero differences). Pairs with a NaN on
    either side are dropped.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    ok = np.isfinite(a) & np.isfinite(b)
    d = a[ok] - b[ok]
    n = int(d.size)
    out = {"n": n, "mean_diff": float("nan"), "median_diff": float("nan"), "ci_low": float("nan"),
           "ci_high": float("nan"), "a_better_frac": float("nan"), "p_value": float("nan"), "test": "wilcoxon"}
    if n == 0:
        return out
    out["mean_diff"] = float(d.mean())
    out["median_diff"] = float(np.median(d))
    out["a_better_frac"] = float(np.mean(d < 0))
    rng = np.random.default_rng(seed)
    boots = d[rng.integers(0, n, size=(n_boot, n))].mean(axis=1)
    alpha = (1.0 - level) / 2
    out["ci_low"], out["ci_high"] = (float(v) for v in np.quantile(boots, [alpha, 1 - alpha]))
    if np.count_nonzero(d) >= 2:
        from scipy.stats import wilcoxon  # scipy: loaded where a test is computed

        try:
            out["p_value"] = float(wilcoxon(d[d != 0]).pvalue)
        except ValueError:
            pass
    return out


def unpaired_test(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    """Compare independent samples a and b (one controller's runs at two levels: different targets).

    Returns n_a, n_b, the mean and median difference a − b, the fraction of (a, b) pairs with a > b
    (the common-language effect size) and the two-sided Mann–Whitney U ``p_value`` (NaN with fewer
    than 2 finite values on a side). NaNs are dropped."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    out = {"n_a": int(a.size), "n_b": int(b.size), "mean_diff": float("nan"), "median_diff": float("nan"),
           "a_greater_frac": float("nan"), "p_value": float("nan"), "test": "mannwhitneyu"}
    if a.size == 0 or b.size == 0:
        return out
    out["mean_diff"] = float(a.mean() - b.mean())
    out["median_diff"] = float(np.median(a) - np.median(b))
    out["a_greater_frac"] = float(np.mean(a[:, None] > b[None, :]))
    if a.size >= 2 and b.size >= 2:
        from scipy.stats import mannwhitneyu  # scipy: loaded where a test is computed

        out["p_value"] = float(mannwhitneyu(a, b, alternative="two-sided").pvalue)
    return out


def holm(p_values: list[float]) -> list[float]:
    """Holm–Bonferroni adjusted p-values (same order; NaN stays NaN and is not counted).

    Many controllers give many paired tests per level and metric; the adjusted p keeps the
    family-wise error at the nominal level across them."""
    p = np.asarray(p_values, dtype=np.float64)
    out = np.full(p.shape, np.nan)
    ok = np.flatnonzero(np.isfinite(p))
    m = ok.size
    if m == 0:
        return out.tolist()
    order = ok[np.argsort(p[ok], kind="stable")]
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        out[i] = running
    return out.tolist()
