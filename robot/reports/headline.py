"""The pipeline's headline numbers: the one small metrics file DVC shows (SPEC §9).

``reports/metrics/headline.json`` holds numbers only (no ids, no strings), few enough that
``dvc metrics show`` / ``dvc metrics diff`` / ``dvc exp show`` fit a terminal: the closed-loop
tracking error e_mean (mm, mean over targets x seeds) of the report's controllers (the paper's
three) per difficulty level, and the claim verdict counts. Layout ``<level>.<controller>`` and
``claims.<verdict>``; every other number is in the detail JSON beside it (plain DVC outputs).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from robot.reports.config import PAPER_CONTROLLERS

VERDICTS = {"reproduced": "reproduced", "partly": "partly", "not reproduced": "not_reproduced",
            "not evaluated": "not_evaluated"}


def headline(tracking: dict[str, Any] | None, controllers: list[str], levels: list[str],
             claim_counts: dict[str, int]) -> dict[str, Any]:
    """{level: {controller: e_mean mean mm}, "claims": {verdict: count}}; a missing cell is left out."""
    out: dict[str, Any] = {}
    for lv in levels:
        row = {}
        for c in controllers:
            v = (((tracking or {}).get(lv) or {}).get(c) or {}).get("e_mean_mm", {}).get("mean")
            if isinstance(v, (int, float)) and math.isfinite(v):
                row[c] = round(float(v), 4)
        if row:
            out[lv] = row
    out["claims"] = {key: int(claim_counts.get(v, 0)) for v, key in VERDICTS.items()}
    return out


def paper_controllers(node: Mapping[str, Any] | None) -> list[str]:
    """The labels of ``evaluate.controllers`` (``node``; ``p.evaluate.controllers``) with spec ``paper: true``
    (flat label → mode: the paper's three by name), in params order: the headline's columns stay few
    whatever else is evaluated."""
    return [str(k) for k, v in (node or {}).items()
            if (v.get("paper") if isinstance(v, dict) else str(k) in PAPER_CONTROLLERS)] or list(PAPER_CONTROLLERS)
