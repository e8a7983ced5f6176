"""Tables: Table I (tracking) beside the paper's, paired tests, ablation, twin fidelity, curation.

Every table is a pandas DataFrame with numeric columns (what goes to CSV and to
``mlflow.log_table``) plus Markdown and LaTeX renderings with ``mean ± std``.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from robot.io import atomic_path
from robot.reports.config import MODEL_LESS, TRAINED

# The paper's own Table I: results on the authors' REAL 5-segment robot, not on our twin.
# Source: Song et al., "Shape Control of a Planar Hyper-Redundant Robot via Hybrid
# Kinematics-Informed and Learning-based Approach", Table I (label tab:tracking_metrics),
# /work/shared/paper/spatiocoupled-shape-control.tex, Section IV-A. Single values (no spread given).
PAPER_TABLE_I_SOURCE = "Song et al., Table I (tab:tracking_metrics), Sec. IV-A — real robot, single values"
PAPER_TABLE_I_REAL_ROBOT: dict[str, dict[str, dict[str, float]]] = {
    "easy": {
        "PHY": {"e_mean_mm": 2.13, "t95_steps": 23, "chatter_mm": 0.095, "cost_mm": 408.9},
        "PURE_NN": {"e_mean_mm": 1.18, "t95_steps": 47, "chatter_mm": 0.179, "cost_mm": 378.5},
        "HYBRID": {"e_mean_mm": 0.74, "t95_steps": 47, "chatter_mm": 0.154, "cost_mm": 371.6},
    },
    "medium": {
        "PHY": {"e_mean_mm": 7.53, "t95_steps": 106, "chatter_mm": 0.062, "cost_mm": 2078.0},
        "PURE_NN": {"e_mean_mm": 6.32, "t95_steps": 127, "chatter_mm": 0.646, "cost_mm": 1749.0},
        "HYBRID": {"e_mean_mm": 5.84, "t95_steps": 101, "chatter_mm": 0.622, "cost_mm": 1558.6},
    },
    "extreme": {
        "PHY": {"e_mean_mm": 26.76, "t95_steps": 311, "chatter_mm": 0.017, "cost_mm": 3285.1},
        "PURE_NN": {"e_mean_mm": 7.12, "t95_steps": 230, "chatter_mm": 0.564, "cost_mm": 3831.1},
        "HYBRID": {"e_mean_mm": 6.55, "t95_steps": 222, "chatter_mm": 0.557, "cost_mm": 3603.8},
    },
}
# Section IV-C, obstacle demonstration on the real robot (same source).
PAPER_OBSTACLE_REAL_ROBOT = {"tip_error_peak_mm": 40.02, "tip_error_mean_mm": 10.47}

# outcome classes of a tracking run (robot.experiments.metrics.OUTCOMES), as Table I abbreviates them
OUTCOME_LABELS: dict[str, str] = {"converged": "conv.", "stalled_at_limits": "at limits",
                                  "stalled_elsewhere": "stalled", "diverged": "div."}

TABLE_I_METRICS: dict[str, tuple[str, str]] = {
    # key -> (column header, unit)
    "e_mean_mm": ("e_mean", "mm"),
    "t95_steps": ("T95", "steps"),
    "chatter_mm": ("Chatter.", "mm"),
    "cost_mm": ("Cost", "mm"),
}


def _num(x: Any) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return math.nan
    return v


def stat(cell: Any) -> tuple[float, float, float]:
    """(mean, std, n) of a metrics cell: {"mean","std","n"} or a bare number."""
    if isinstance(cell, dict):
        return _num(cell.get("mean")), _num(cell.get("std")), _num(cell.get("n"))
    return _num(cell), math.nan, math.nan


def fmt(mean: float, std: float = math.nan, digits: int = 2) -> str:
    """'m ± s' (or 'm'), '—' for NaN."""
    if not np.isfinite(mean):
        return "—"
    d = 0 if abs(mean) >= 100 and digits <= 2 else digits
    s = f"{mean:.{d}f}"
    if np.isfinite(std):
        s += f" ± {std:.{d}f}"
    return s


def fmt_paper(v: float) -> str:
    """A paper value as printed in the paper (no rounding), '—' when absent."""
    return f"{v:g}" if np.isfinite(v) else "—"


def _digits(metric: str) -> int:
    return 3 if metric.startswith("chatter") else (0 if metric.endswith("_steps") else 2)


def is_level(node: Any) -> bool:
    """A tracking.json level entry: controller -> {metric: cell} with e_mean_mm."""
    return isinstance(node, dict) and any(isinstance(v, dict) and "e_mean_mm" in v for v in node.values())


def tracking_levels(tracking: dict[str, Any], order: list[str]) -> list[str]:
    """Levels present in tracking.json, ``order`` first (skips "paired", "meta", ...)."""
    return [lv for lv in order if is_level(tracking.get(lv))] + sorted(
        k for k in tracking if k not in order and is_level(tracking[k])
    )


# --------------------------------------------------------------------------- Table I


def mark_reference(label: str, references: list[str] | tuple[str, ...]) -> str:
    """A controller's name in a table: references (not deployable, e.g. the oracle) marked."""
    return f"{label} (reference)" if label in references else label


def table1(tracking: dict[str, Any], controllers: list[str], levels: list[str],
           references: list[str] | tuple[str, ...] = ()) -> pd.DataFrame:
    """Long numeric Table I: one row per (level, controller) with twin mean/std/n/median and the paper's
    value, plus the e_mean median and the outcome counts of the runs (NaN where tracking.json has none)."""
    rows = []
    for lv in tracking_levels(tracking, levels):
        ctrls = [c for c in controllers if c in tracking[lv]]
        for c in ctrls:
            row: dict[str, Any] = {"level": lv, "controller": mark_reference(c, references)}
            for m in TABLE_I_METRICS:
                cell = tracking[lv][c].get(m)
                mean, std, n = stat(cell)
                row[f"{m}_mean"], row[f"{m}_std"], row[f"{m}_n"] = mean, std, n
                row[f"{m}_median"] = _num(cell.get("median")) if isinstance(cell, dict) else math.nan
                row[f"paper_{m}"] = PAPER_TABLE_I_REAL_ROBOT.get(lv, {}).get(c, {}).get(m, math.nan)
            oc = tracking[lv][c].get("outcomes") or {}
            for k in (*OUTCOME_LABELS, "n"):
                row[f"outcome_{k}"] = _num(oc.get(k))
            rows.append(row)
    return pd.DataFrame(rows)


def outcome_text(r: Any) -> str:
    """'conv. 14 / at limits 2 / stalled 1 / div. 3' of a Table I row, '—' without outcome counts."""
    vals = [r.get(f"outcome_{k}", math.nan) for k in OUTCOME_LABELS]
    if not all(np.isfinite(v) for v in vals):
        return "—"
    return " / ".join(f"{lab} {int(v)}" for lab, v in zip(OUTCOME_LABELS.values(), vals))


def _flat_cells(cell: dict[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    """(metric, cell) pairs of one controller's entry; nested groups (``vision``) get a prefix and
    count records ({"count", "n"}) become a cell with mean = count."""
    out: list[tuple[str, Any]] = []
    for m, v in cell.items():
        if isinstance(v, dict) and "mean" not in v and "count" in v:
            out.append((prefix + m, {"mean": v["count"], "n": v.get("n")}))
        elif isinstance(v, dict) and "mean" not in v:
            out.extend(_flat_cells(v, f"{prefix}{m}."))
        else:
            out.append((prefix + m, v))
    return out


def extra_tracking_metrics(tracking: dict[str, Any], controllers: list[str], levels: list[str],
                           references: list[str] | tuple[str, ...] = ()) -> pd.DataFrame:
    """Metrics beyond the paper's four (median e_mean, time to 1 mm, failures, ...)."""
    rows = []
    for lv in tracking_levels(tracking, levels):
        for c in [c for c in controllers if c in tracking[lv]] + sorted(
            k for k in tracking[lv] if k not in controllers
        ):
            cell = tracking[lv][c]
            if not isinstance(cell, dict):
                continue
            for m, v in _flat_cells(cell):
                if m.startswith("outcomes."):  # Table I shows them
                    continue
                if m in TABLE_I_METRICS:
                    if isinstance(v, dict) and np.isfinite(_num(v.get("median"))):
                        rows.append({"level": lv, "controller": mark_reference(c, references), "metric": f"{m} median",
                                     "mean": _num(v["median"]), "std": math.nan, "n": _num(v.get("n"))})
                    continue
                mean, std, n = stat(v)
                if np.isfinite(mean):
                    rows.append({"level": lv, "controller": mark_reference(c, references), "metric": m, "mean": mean,
                                 "std": std, "n": n})
    return pd.DataFrame(rows, columns=["level", "controller", "metric", "mean", "std", "n"])


def variants_table(tracking: dict[str, Any], audit: dict[str, Any] | None, controllers: list[str],
                   levels: list[str], paper: tuple[str, ...], references: list[str] | tuple[str, ...] = (),
                   baseline: str = "PHY") -> pd.DataFrame:
    """What our controllers beyond the paper change, per level, against ``baseline`` (the paper's PHY):
    e_mean mean and median, failures, the paired difference and its Holm-adjusted p, and how their
    Jacobian compares with the twin's oracle (the jacobian_audit stage; NaN when it did not run)."""
    rows = []
    for lv in tracking_levels(tracking, levels):
        base = (tracking[lv].get(baseline) or {}).get("e_mean_mm") or {}
        for c in [c for c in controllers if c in tracking[lv] and (c not in paper or c == baseline)]:
            cell = tracking[lv][c]
            e = cell.get("e_mean_mm") or {}
            nc = cell.get("never_converged") or {}
            pair = (((tracking.get("paired") or {}).get(lv) or {}).get(f"{c}_vs_{baseline}") or {}).get("e_mean_mm") or {}
            au = ((audit or {}).get(lv) or {}).get(c) or {}
            mean, b = _num(e.get("mean")), _num(base.get("mean"))
            rows.append({"level": lv, "controller": mark_reference(c, references),
                         "e_mean mean (mm)": mean, "e_mean median (mm)": _num(e.get("median")),
                         "never converged": f"{nc.get('count')}/{nc.get('n')}" if nc else "—",
                         f"Δ vs {baseline} (mm)": _num(pair.get("mean_diff")) if c != baseline else math.nan,
                         f"ratio to {baseline}": mean / b if c != baseline and b > 0 else math.nan,
                         "p (Holm)": _num(pair.get("p_holm")) if c != baseline else math.nan,
                         "J cosine vs oracle": _num(au.get("cosine_mean")),
                         "J scale vs oracle": _num(au.get("scale_mean"))})
    return pd.DataFrame(rows)


def best_of(tracking: dict[str, Any], level: str, labels: list[str], metric: str = "e_mean_mm") -> str | None:
    """The label among ``labels`` with the lowest mean ``metric`` at ``level`` (None if none has one)."""
    vals = {c: stat(((tracking.get(level) or {}).get(c) or {}).get(metric))[0] for c in labels}
    vals = {c: v for c, v in vals.items() if np.isfinite(v)}
    return min(vals, key=lambda c: vals[c]) if vals else None


_VERB = {"beats": "beats", "lower, not significantly": "is lower than (not significantly)",
         "does not beat": "does not beat"}


def trained_vs_model_less(tracking: dict[str, Any], pt: pd.DataFrame, roles: dict[str, str], levels: list[str],
                          alpha: float) -> pd.DataFrame:
    """Per level: does the best trained controller (lowest e_mean mean among those with a model) beat the
    best model-less one (no model, a Jacobian other than J_phy)? Paired on the same targets, with the
    pair's Holm-adjusted p (its family holds every pair of that level, so picking the best of each group
    after the fact stays covered). References are never competitors (robot.reports.config.controller_roles)."""
    rows = []
    for lv in tracking_levels(tracking, levels):
        ran = [c for c in roles if c in tracking[lv]]
        tr_best = best_of(tracking, lv, [c for c in ran if roles[c] == TRAINED])
        ml_best = best_of(tracking, lv, [c for c in ran if roles[c] == MODEL_LESS])
        row: dict[str, Any] = {"level": lv, "trained": tr_best or "", "model_less": ml_best or ""}
        if tr_best is None or ml_best is None:
            row["verdict"] = "not compared"
            row["line"] = f"{lv.capitalize()}: no {'trained' if tr_best is None else 'model-less'} controller ran."
            rows.append(row)
            continue
        cells = {c: tracking[lv][c]["e_mean_mm"] for c in (tr_best, ml_best)}
        rec = paired_record(pt, lv, tr_best, ml_best, "e_mean_mm")
        a, b = stat(cells[tr_best])[0], stat(cells[ml_best])[0]
        p = rec["p_holm"]
        verdict = ("beats" if a < b and np.isfinite(p) and p < alpha else
                   "lower, not significantly" if a < b else "does not beat")
        row.update({"trained_mean": a, "trained_median": _num(cells[tr_best].get("median")), "model_less_mean": b,
                    "model_less_median": _num(cells[ml_best].get("median")), "mean_diff": rec["mean_diff"],
                    "n": rec["n"], "p_holm": p, "verdict": verdict})
        p_txt = f"Holm p = {p:.3g}" if np.isfinite(p) else "no paired test"
        row["line"] = (f"{lv.capitalize()}: the best trained controller, {tr_best} ({a:.2f} mm, median "
                       f"{row['trained_median']:.2f}), {_VERB[verdict]} the best model-less one, {ml_best} ({b:.2f} mm, "
                       f"median {row['model_less_median']:.2f}): paired Δ {rec['mean_diff']:+.2f} mm over "
                       f"{rec['n']:.0f} targets, {p_txt} (α = {alpha:g}).")
        rows.append(row)
    return pd.DataFrame(rows)


def _best(values: dict[str, float]) -> set[str]:
    finite = {k: v for k, v in values.items() if np.isfinite(v)}
    if not finite:
        return set()
    lo = min(finite.values())
    return {k for k, v in finite.items() if v == lo}


def table1_markdown(df: pd.DataFrame) -> str:
    """Twin (mean ± std over targets × seeds) beside the paper's real-robot values; best in bold."""
    if df.empty:
        return "No tracking results in `tracking.json` (no level has a controller with e_mean_mm).\n"
    head = ["Config.", "Controller"]
    for _m, (h, u) in TABLE_I_METRICS.items():
        head += [f"{h} ({u}) twin", f"{h} paper"]
    head += ["e_mean median (mm)", "outcomes of the runs"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for lv, g in df.groupby("level", sort=False):
        best = {m: _best(dict(zip(g.controller, g[f"{m}_mean"]))) for m in TABLE_I_METRICS}
        pbest = {m: _best(dict(zip(g.controller, g[f"paper_{m}"]))) for m in TABLE_I_METRICS}
        for _, r in g.iterrows():
            cells = [str(lv).capitalize(), str(r.controller)]
            for m in TABLE_I_METRICS:
                d = _digits(m)
                t = fmt(r[f"{m}_mean"], r[f"{m}_std"], d)
                p = fmt_paper(r[f"paper_{m}"])
                cells += [f"**{t}**" if r.controller in best[m] else t, f"**{p}**" if r.controller in pbest[m] else p]
            cells += [fmt(r.get("e_mean_mm_median", math.nan)), outcome_text(r)]
            lines.append("| " + " | ".join(cells) + " |")
    n = df[[f"{m}_n" for m in TABLE_I_METRICS]].max(axis=1)
    ns = sorted({int(v) for v in n if np.isfinite(v)})
    lines.append("")
    lines.append(
        f"Twin: mean ± std over targets × seeds (n = {', '.join(map(str, ns)) or '?'} runs per cell). "
        f"Paper: {PAPER_TABLE_I_SOURCE}. Bold: lowest in its configuration, within each source. "
        "Outcomes: runs converged / stalled at rack limits / stalled elsewhere / diverged "
        "(evaluate.tracking.outcome; one row per run in tracking_runs.csv)."
    )
    return "\n".join(lines) + "\n"


def _tex_escape(s: str) -> str:
    return s.replace("_", r"\_").replace("%", r"\%")


def table1_latex(df: pd.DataFrame) -> str:
    """IEEE-style booktabs table: twin mean ± std and the paper's value side by side per metric."""
    if df.empty:
        return "% no tracking results\n"
    cols = "@{}ll" + "cc" * len(TABLE_I_METRICS) + "@{}"
    out = [
        r"\begin{table*}[htbp]",
        r"\centering",
        r"\caption{Tracking performance on the digital twin (mean $\pm$ std over targets and seeds) beside "
        r"the paper's Table~I (real robot). Bold: lowest per configuration within each source.}",
        r"\label{tab:twin_tracking}",
        r"\setlength{\tabcolsep}{4pt}",
        rf"\begin{{tabular}}{{{cols}}}",
        r"\toprule",
        r"\textbf{Config.} & \textbf{Controller} & "
        + " & ".join(rf"\multicolumn{{2}}{{c}}{{\textbf{{{_tex_escape(h)}}} ({u}) $\downarrow$}}"
                     for h, u in TABLE_I_METRICS.values())
        + r" \\",
        r" & & " + " & ".join(["twin & paper"] * len(TABLE_I_METRICS)) + r" \\ \midrule",
    ]
    groups = list(df.groupby("level", sort=False))
    for gi, (lv, g) in enumerate(groups):
        best = {m: _best(dict(zip(g.controller, g[f"{m}_mean"]))) for m in TABLE_I_METRICS}
        pbest = {m: _best(dict(zip(g.controller, g[f"paper_{m}"]))) for m in TABLE_I_METRICS}
        for j, (_, r) in enumerate(g.iterrows()):
            first = rf"\multirow{{{len(g)}}}{{*}}{{\textbf{{{str(lv).capitalize()}}}}}" if j == 0 else ""
            cells = [first, _tex_escape(str(r.controller))]
            for m in TABLE_I_METRICS:
                d = _digits(m)
                t = fmt(r[f"{m}_mean"], r[f"{m}_std"], d).replace("±", r"$\pm$")
                p = fmt_paper(r[f"paper_{m}"])
                cells.append(rf"\textbf{{{t}}}" if r.controller in best[m] else t)
                cells.append(rf"\textbf{{{p}}}" if r.controller in pbest[m] else p)
            out.append(" & ".join(cells) + r" \\")
        out.append(r"\midrule" if gi < len(groups) - 1 else r"\bottomrule")
    out += [r"\end{tabular}", r"\end{table*}"]
    return "\n".join(out) + "\n"


# --------------------------------------------------------------------------- paired tests

_P_KEYS = ("p_value", "p", "pvalue", "p_val")


def split_pair(comparison: str) -> tuple[str, str]:
    """(A, B) of a comparison key ``"<A>_vs_<B>"`` (robot.experiments.tracking writes A − B); ("", "") for
    anything else: a record whose pair is not named is never returned for a pair."""
    parts = str(comparison).split("_vs_")
    return (parts[0], parts[1]) if len(parts) == 2 and all(parts) and "/" not in comparison else ("", "")


def paired_table(paired: Any, levels: list[str], controllers: list[str]) -> pd.DataFrame:
    """Flatten ``tracking["paired"]`` (any nesting) into rows: level, comparison, a, b, metric, stats, p.

    A test record is any dict holding a p-value key; the path to it names the level (one of
    ``levels``), the metric (a Table I / ``*_mm`` / ``*_steps`` key) and the comparison (the rest;
    ``a``/``b`` are its two controllers when it reads ``<A>_vs_<B>``).
    """
    rows: list[dict[str, Any]] = []

    def walk(node: Any, path: list[str]) -> None:
        if not isinstance(node, dict):
            return
        pk = next((k for k in _P_KEYS if k in node and not isinstance(node[k], dict)), None)
        if pk is not None:
            row: dict[str, Any] = {"level": "", "comparison": "", "metric": ""}
            rest = []
            for part in path:
                if part.lower() in levels:
                    row["level"] = part.lower()
                elif part in TABLE_I_METRICS or re.search(r"_(mm|steps|deg)$", part) or part in ("failed",):
                    row["metric"] = part
                else:
                    rest.append(part)
            row["comparison"] = "/".join(rest)
            row["a"], row["b"] = split_pair(row["comparison"])
            row["p_value"] = _num(node[pk])
            for k, v in node.items():
                if k != pk and isinstance(v, (int, float)) and not isinstance(v, bool):
                    row[k] = float(v)
                elif k in ("test", "method") and isinstance(v, str):
                    row["test"] = v
            rows.append(row)
            return
        for k, v in node.items():
            walk(v, [*path, str(k)])

    walk(paired if isinstance(paired, dict) else {}, [])
    df = pd.DataFrame(rows)
    if df.empty:
        return pd.DataFrame(columns=["level", "comparison", "a", "b", "metric", "p_value", "p_holm"])
    if "p_holm" not in df:
        df["p_holm"] = math.nan
    return df


def paired_record(pt: pd.DataFrame, level: str, a: str, b: str, metric: str) -> dict[str, float]:
    """The paired test of ``a`` against ``b`` on ``metric`` at ``level``, whichever way round it was stored,
    oriented as a − b: ``p_holm`` (Holm-adjusted within its family: every pair of that level and metric),
    ``p_value`` (raw), ``mean_diff``, ``median_diff``, ``a_better_frac``, ``n``. NaNs when not tested."""
    out = dict.fromkeys(("p_holm", "p_value", "mean_diff", "median_diff", "a_better_frac", "n"), math.nan)
    if pt.empty:
        return out
    at = pt[(pt.level == level) & (pt.metric == metric)]
    for flip, sel in ((1.0, at[(at.a == a) & (at.b == b)]), (-1.0, at[(at.a == b) & (at.b == a)])):
        if len(sel) > 1:
            raise ValueError(f"paired tests: {len(sel)} records for {a} vs {b}, {metric}, {level}")
        if len(sel):
            r = sel.iloc[0]
            out.update({k: _num(r.get(k, math.nan)) for k in out})
            out["mean_diff"] *= flip
            out["median_diff"] *= flip
            if flip < 0 and np.isfinite(out["a_better_frac"]):  # B's share of wins; ties count for neither
                out["a_better_frac"] = math.nan
            return out
    return out


def paired_lookup(pt: pd.DataFrame, level: str, a: str, b: str, metric: str) -> float:
    """Holm-adjusted p of ``a`` vs ``b`` on ``metric`` at ``level`` (NaN when that pair was not tested)."""
    return paired_record(pt, level, a, b, metric)["p_holm"]


def _paired_rows(pt: pd.DataFrame) -> list[dict[str, str]]:
    out = []
    for _, r in pt.iterrows():
        n = r.get("n")
        md = r.get("mean_diff", math.nan)
        diff = "—" if not np.isfinite(md) else f"{md:+.3g}"
        if np.isfinite(r.get("ci_low", math.nan)) and np.isfinite(r.get("ci_high", math.nan)):
            diff += f" [{r['ci_low']:+.3g}, {r['ci_high']:+.3g}]"
        p, ph = _num(r.get("p_value", math.nan)), _num(r.get("p_holm", math.nan))
        out.append({
            "level": str(r.get("level", "")), "comparison": str(r.get("comparison", "")),
            "metric": str(r.get("metric", "")), "n": "—" if not np.isfinite(_num(n)) else f"{int(n)}",
            "Δ mean (95 % CI)": diff,
            "A better": "—" if not np.isfinite(r.get("a_better_frac", math.nan)) else
            f"{100 * r['a_better_frac']:.0f} %",
            "p": "—" if not np.isfinite(p) else f"{p:.3g}",
            "p (Holm)": "—" if not np.isfinite(ph) else f"{ph:.3g}",
        })
    return out


def paired_markdown(pt: pd.DataFrame) -> str:
    """Paired tests ``A_vs_B``: Δ = A − B per target (negative is better for every metric)."""
    if pt.empty:
        return "No paired tests found in `tracking.json` (`paired`).\n"
    rows = _paired_rows(pt)
    head = list(rows[0])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(r[h] for h in head) + " |" for r in rows]
    test = str(pt["test"].iloc[0]) if "test" in pt else "paired"
    lines.append(f"\nComparison A_vs_B: Δ = A − B on the same targets (negative: A lower); CI: bootstrap; "
                 f"p: two-sided {test} signed-rank test; p (Holm): adjusted within its family, every pair of "
                 "controllers at that level on that metric (the p the claims and verdicts use).")
    return "\n".join(lines) + "\n"


def paired_latex(pt: pd.DataFrame) -> str:
    if pt.empty:
        return "% no paired tests\n"
    rows = _paired_rows(pt)
    head = list(rows[0])
    out = [r"\begin{table}[htbp]", r"\centering",
           r"\caption{Paired tests of every controller pair A\_vs\_B on the twin ($\Delta$ = A $-$ B; p Holm-adjusted over "
           r"the pairs of a level and metric).}",
           r"\label{tab:twin_paired}", rf"\begin{{tabular}}{{@{{}}lll{'r' * (len(head) - 3)}@{{}}}}", r"\toprule",
           " & ".join(_tex_escape(h).replace("Δ", r"$\Delta$") for h in head) + r" \\ \midrule"]
    out += [" & ".join(_tex_escape(r[h]).replace("—", "--") for h in head) + r" \\" for r in rows]
    out += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(out) + "\n"


def extra_markdown(ex: pd.DataFrame) -> str:
    """Beyond-the-paper metrics pivoted: one row per (level, controller), one column per metric."""
    if ex.empty:
        return "No further tracking metrics.\n"
    ex = ex[~ex.metric.str.startswith("vision.")]
    ex = ex.assign(value=[fmt(m, s, 0 if "_steps" in str(k) or str(k) in ("never_converged", "reached_1mm")
                              else 2) for m, s, k in zip(ex["mean"], ex["std"], ex["metric"])])
    metrics = list(dict.fromkeys(ex.metric))
    head = ["Config.", "Controller", *metrics]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for (lv, c), g in ex.groupby(["level", "controller"], sort=False):
        vals = dict(zip(g.metric, g.value))
        lines.append("| " + " | ".join([str(lv).capitalize(), str(c), *[vals.get(m, "—") for m in metrics]]) + " |")
    lines.append("\nmean ± std over targets × seeds; `never_converged`/`reached_1mm`: counts; `… median`: median "
                 "over targets. Metrics from the controller's own vision estimate are in `tracking_extra.csv` "
                 "(`vision.*`).")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- ablation & others


def ablation_table(one_step: dict[str, Any] | None, tracking: dict[str, Any] | None, levels: list[str]) -> pd.DataFrame:
    """One-step error (mm) per mode × level, and closed-loop e_mean where the mode was evaluated."""
    rows = []
    modes = list((one_step or {}).keys())
    for lv_map in (tracking or {}).values():
        if is_level(lv_map):
            modes += [m for m in lv_map if m not in modes and isinstance(lv_map[m], dict)]
    for mode in modes:
        if mode == "paired":
            continue
        row: dict[str, Any] = {"mode": mode}
        for lv in levels:
            v = (one_step or {}).get(mode, {})
            row[f"one_step_{lv}_mm"] = stat(v.get(lv))[0] if isinstance(v, dict) else math.nan
            cell = ((tracking or {}).get(lv) or {}).get(mode)
            mean, std, _ = stat(cell.get("e_mean_mm")) if isinstance(cell, dict) else (math.nan, math.nan, 0)
            row[f"closed_loop_{lv}_e_mean_mm"], row[f"closed_loop_{lv}_e_mean_std"] = mean, std
        rows.append(row)
    return pd.DataFrame(rows)


def ablation_markdown(df: pd.DataFrame, levels: list[str]) -> str:
    if df.empty:
        return "No ablation data.\n"
    head = ["Mode"] + [f"one-step {lv} (mm)" for lv in levels] + [f"closed-loop e_mean {lv} (mm)" for lv in levels]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for _, r in df.iterrows():
        cells = [str(r["mode"])]
        cells += [fmt(r[f"one_step_{lv}_mm"], math.nan, 3) for lv in levels]
        cells += [fmt(r[f"closed_loop_{lv}_e_mean_mm"], r[f"closed_loop_{lv}_e_mean_std"]) for lv in levels]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("\n— : not run (that mode was not trained or not evaluated closed-loop).")
    return "\n".join(lines) + "\n"


def generic_latex(df: pd.DataFrame, caption: str, label: str) -> str:
    if df.empty:
        return f"% {label}: no data\n"
    out = [r"\begin{table}[htbp]", r"\centering", rf"\caption{{{caption}}}", rf"\label{{{label}}}",
           rf"\begin{{tabular}}{{@{{}}l{'r' * (len(df.columns) - 1)}@{{}}}}", r"\toprule",
           " & ".join(_tex_escape(str(c)) for c in df.columns) + r" \\ \midrule"]
    for _, r in df.iterrows():
        out.append(" & ".join(
            ("--" if not np.isfinite(v) else f"{v:.3g}") if isinstance(v, float) else _tex_escape(str(v))
            for v in r) + r" \\")
    out += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(out) + "\n"


def generic_markdown(df: pd.DataFrame) -> str:
    if df.empty:
        return "No data.\n"
    lines = ["| " + " | ".join(map(str, df.columns)) + " |", "|" + "---|" * len(df.columns)]
    for _, r in df.iterrows():
        lines.append("| " + " | ".join(
            ("—" if not np.isfinite(v) else f"{v:.3g}") if isinstance(v, float) else str(v) for v in r) + " |")
    return "\n".join(lines) + "\n"


def twin_fidelity_table(fid: dict[str, Any], levels: list[str]) -> pd.DataFrame:
    """Static PCC-vs-plant error and the closed-loop headroom (PHY vs oracle) per level."""
    rows = []
    head = fid.get("headroom", {}) if isinstance(fid, dict) else {}
    for lv in levels:
        f = fid.get(lv, {}) if isinstance(fid, dict) else {}
        h = head.get(lv, {})
        rows.append({
            "level": lv,
            "node_error_mean_mm": _num(f.get("node_error_mean_mm")),
            "node_error_p95_mm": _num(f.get("node_error_p95_mm")),
            "jacobian_cosine_mean": _num(f.get("jacobian_cosine_mean")),
            "phy_e_mean_mm": _num((h.get("phy") or {}).get("e_mean_mm")),
            "oracle_e_mean_mm": _num((h.get("oracle") or {}).get("e_mean_mm")),
            "phy_failed": _num((h.get("phy") or {}).get("failed")),
            "oracle_failed": _num((h.get("oracle") or {}).get("failed")),
            "negative_eig_fraction": _num(h.get("negative_eig_fraction")),
        })
    return pd.DataFrame(rows)


def curation_table(cur: dict[str, Any]) -> pd.DataFrame:
    """Scalar curation metrics as (metric, value) rows; the per-split transitions flattened."""
    rows = []
    for k, v in (cur or {}).items():
        if isinstance(v, dict):
            for kk, vv in v.items():
                if isinstance(vv, (int, float)) and not isinstance(vv, bool):
                    rows.append({"metric": f"{k}.{kk}", "value": float(vv)})
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            rows.append({"metric": k, "value": float(v)})
    return pd.DataFrame(rows, columns=["metric", "value"])


# --------------------------------------------------------------------------- writing


def write_table(df: pd.DataFrame, md: str, tex: str | None, stem: Path) -> list[Path]:
    """``stem``.csv/.md/.tex, atomically; returns the paths written."""
    written = []
    with atomic_path(stem.with_suffix(".csv")) as tmp:
        df.to_csv(tmp, index=False)
    written.append(stem.with_suffix(".csv"))
    for suffix, text in ((".md", md), (".tex", tex)):
        if text is None:
            continue
        with atomic_path(stem.with_suffix(suffix)) as tmp:
            tmp.write_text(text)
        written.append(stem.with_suffix(suffix))
    return written
