"""RESULTS.md's "Training seeds" section from reports/metrics/seeds.json (the seeds recipe's summary).

The interface the report calls (robot.reports may import this module: it imports nothing of the
project, so it sits in the lowest layers):

    from robot.seed_report import feature_tables_md5, seeds_section
    md = seeds_section(root / "reports/metrics/seeds.json", feature_tables_md5(root / "data/features"))
    # markdown lines (a list of str): the section, or a line saying the recipe has not been run;
    # a summary made on other feature tables says so in its first line

:func:`render_seeds_section` renders an already-read summary dict.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Any

RECIPE = "python -m robot.profiles seeds --run"
TITLE = "## Training seeds"


def feature_tables_md5(features_dir: Path) -> str:
    """md5 of the feature tables' bytes (``*.parquet``, by name): what the study trained on. Not DVC's
    folder hash, which also covers stats.json and summary.json, whose run ids change every run."""
    h = hashlib.md5()
    for p in sorted(Path(features_dir).glob("*.parquet")):
        h.update(p.name.encode())
        h.update(hashlib.md5(p.read_bytes()).digest())
    return h.hexdigest()


def _n(x: Any, fmt: str = ".2f") -> str:
    return f"{x:{fmt}}" if isinstance(x, (int, float)) and math.isfinite(x) else "n/a"


def _p(p: Any) -> str:
    return f"{p:.3g}" if isinstance(p, (int, float)) and math.isfinite(p) else "n/a"


def _cell_lines(summary: dict[str, Any]) -> list[str]:
    seeds = [str(s) for s in summary["meta"]["seeds"]]
    lines = ["| level | controller | mean of per-seed means ± SD (mm) | min – max | " + " | ".join(
        f"seed {s}" for s in seeds) + " |", "|---|---|---|---|" + "---|" * len(seeds)]
    for lv, by in summary["cells"].items():
        for label, c in by.items():
            per = c["per_seed_mean"]
            vals = [_n(per.get(s)) for s in seeds] if c["seed_dependent"] else ["(seed-independent)"] + [""] * (
                len(seeds) - 1)
            lines.append(f"| {lv} | {label} | {_n(c['mean'])} ± {_n(c['sd'])} | {_n(c['min'])} – {_n(c['max'])} | "
                         + " | ".join(vals) + " |")
    return lines


def _p_boot(p: Any, n_boot: int) -> str:
    """A bootstrap p of 0 means no resample crossed zero: below the resolution 1 / resamples, not 0."""
    return f"< {1 / n_boot:.2g}" if p == 0 else _p(p)


def _test_lines(summary: dict[str, Any]) -> list[str]:
    n_boot = int(summary["meta"]["bootstrap"])
    lines = ["| level | A vs B | mean A − B (mm) [CI] | p (two-way bootstrap) | p Holm | per-seed mean A − B |",
             "|---|---|---|---|---|---|"]
    for lv, by in summary["tests"].items():
        for name, t in by.items():
            per = ", ".join(f"{s}: {_n(v, '+.2f')}" for s, v in t["per_seed_mean_diff"].items())
            lines.append(f"| {lv} | {name.replace('_vs_', ' vs ')} | {_n(t['mean_diff'], '+.2f')} "
                         f"[{_n(t['ci_low'], '+.2f')}, {_n(t['ci_high'], '+.2f')}] | {_p_boot(t['p_value'], n_boot)} | "
                         f"{_p_boot(t.get('p_holm'), n_boot)} | {per} |")
    return lines


def _holds_text(rec: dict[str, Any]) -> str:
    if rec.get("holds_for_every_seed"):
        return "yes"
    return "no: differs at seed " + ", ".join(str(s) for s in rec.get("differs_at", [])) if rec.get(
        "differs_at") else "n/a"


def _claim_lines(summary: dict[str, Any]) -> list[str]:
    seeds = [str(s) for s in summary["meta"]["seeds"]]
    lines = ["| claim | default seed's verdict | " + " | ".join(f"seed {s}" for s in seeds)
             + " | holds for every seed |", "|---|---|" + "---|" * len(seeds) + "---|"]
    for cid, c in summary["claims"].items():
        lines.append(f"| {cid} | {c.get('reference') or 'n/a'} | "
                     + " | ".join(c["per_seed"].get(s, "n/a") for s in seeds) + f" | {_holds_text(c)} |")
    return lines


def _best_lines(summary: dict[str, Any]) -> list[str]:
    b = summary["best_learned_vs_phy"]
    lines = [f"Best learned controller vs PHY on {b['level'].capitalize()} (per seed: the learned controller "
             f"with the lowest mean e_mean, that seed's paired Wilcoxon, Holm-adjusted, α = {b['alpha']:g}): "
             f"holds for every seed: **{_holds_text(b)}**.", ""]
    for s, r in b["per_seed"].items():
        lines.append(f"- seed {s}: {r['controller']} {_n(r['mean'])} vs PHY {_n(r['phy_mean'])} mm "
                     f"(mean diff {_n(r['mean_diff'], '+.2f')}, median diff {_n(r['median_diff'], '+.2f')}, "
                     f"p_holm {_p(r['p_holm'])}): {r['verdict']}")
    return lines


def _rerun_lines(summary: dict[str, Any]) -> list[str]:
    r = summary.get("default_seed_rerun")
    if not r:
        return []
    off = [f"{x['level']} {x['controller']} {x['first']:.2f} → {x['second']:.2f}" for x in r["rows"] if not x["within"]]
    return ["", f"Rerun of the default seed ({r['seed']}) against the committed `{r['committed']}` (training and "
            f"evaluation again from the same feature tables, `python -m robot.studies.rerun`): {r['n_within']} of "
            f"{r['n_cells']} cells of {r['metric']} within {r['rel']:.0%} or {r['abs_mm']} mm, {r['n_identical']} "
            f"identical, largest difference {_n(r['max_abs_diff_mm'], '.3g')} mm"
            + (f"; outside: {'; '.join(off)}." if off else ".")]


def render_seeds_section(summary: dict[str, Any]) -> list[str]:
    """The section's markdown lines from a seeds.json dict."""
    m = summary["meta"]
    est = (m.get("estimate") or {}).get("seconds")
    head = [f"{TITLE} (K = {len(m['seeds'])}: train.fit.seed ∈ {{{', '.join(str(s) for s in m['seeds'])}}})", "",
            f"Made by `{RECIPE}` (docs/experiments.md, \"Seeds\"): each trained mode ({', '.join(m['modes'])}) "
            f"trained once per seed; {', '.join(m['learned'])} evaluated with each seed's models; "
            f"{', '.join(m['fixed'])} (no trained model) evaluated once. Wall time "
            f"{_n((m.get('wall_s_total') or m.get('wall_s') or math.nan) / 3600, '.1f')} h"
            + (f" (estimated beforehand from the default run's stage times: {est / 3600:.1f} h)" if est else "")
            + f". Metric {m['metric']}; tests: {m['bootstrap']} resamples of a two-way bootstrap over seeds and "
            f"targets ({m['level']:.0%} intervals), Holm-adjusted per level.", ""]
    return [*head, *_cell_lines(summary), "", *_test_lines(summary), "", *_claim_lines(summary), "",
            *_best_lines(summary), *_rerun_lines(summary)]


def seeds_section(path: Path, features_md5: str | None = None) -> list[str]:
    """The section from the summary at ``path``; one line naming the recipe when it has not been run.
    A summary of other feature tables than ``features_md5`` gets a warning line first."""
    path = Path(path)
    if not path.is_file():
        return [TITLE, "", f"Not run: `{RECIPE}` trains and evaluates K training seeds (docs/experiments.md)."]
    summary = json.loads(path.read_text())
    lines = render_seeds_section(summary)
    made_on = summary["meta"].get("features_md5")
    if features_md5 is not None and made_on != features_md5:
        lines[1:1] = ["", f"**Stale:** made on feature tables {made_on}, not today's {features_md5}: rerun "
                      f"`{RECIPE}`."]
    return lines
