"""The curation funnel of a curate run: kept and dropped frames per reason, per session and in total.

Built from the per-session records of :func:`robot.data.curation.curate_session`; written by the
``curate`` stage to ``reports/metrics/curation_funnel.json`` and read by the report.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from robot.io import atomic_path


def funnel_entry(s: dict[str, Any]) -> dict[str, Any]:
    """One session's funnel row from its curation record."""
    return {"total": s["frames"], "kept": s["frames_kept"], "dropped": {r: c for r, c in s["counts"].items() if c},
            "latency_ms": s["latency_ms"], "servo_lag_ms": s.get("servo_lag_ms"), "nodes": s.get("nodes", {}),
            "warnings": s["warnings"]}


def funnel_record(funnel: dict[str, dict[str, Any]], reasons: list[str] | tuple[str, ...], wall_s: float,
                  source: str) -> dict[str, Any]:
    """The funnel JSON: per session, totals per reason, throughput, and the data source it came from."""
    frames = sum(v["total"] for v in funnel.values())
    totals = {r: sum(v["dropped"].get(r, 0) for v in funnel.values()) for r in reasons}
    kept = sum(v["kept"] for v in funnel.values())
    nodes = {k: sum(int(v.get("nodes", {}).get(k, 0)) for v in funnel.values())
             for k in ("arrived", "seen", "inferred", "known_in_kept_frames")}  # the funnel at node level
    return {"sessions": funnel, "totals": {"frames": frames, "kept": kept, "dropped": totals, "nodes": nodes},
            "wall_s": wall_s, "frames_per_s": frames / max(wall_s, 1e-9), "source": source}


def fig_funnel_sessions(funnel: dict[str, Any], reasons: list[str] | tuple[str, ...], path: Path) -> Path:
    """The curate stage's own view (here, not in robot.reports, so a report change does not rerun curation): stacked bars per session, kept and each drop reason (in ``reasons`` order)."""
    import matplotlib  # matplotlib: loaded only when the stage draws its figure

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after the Agg backend is chosen

    sess = list(funnel)
    fig, ax = plt.subplots(figsize=(max(6, 0.6 * len(sess) + 3), 4))
    bottom = np.zeros(len(sess))
    kept = np.array([funnel[s]["kept"] for s in sess], dtype=float)
    ax.bar(sess, kept, bottom=bottom, label="kept", color="tab:green")
    bottom += kept
    cmap = plt.get_cmap("tab10")
    for k, r in enumerate(reasons):
        v = np.array([funnel[s]["dropped"].get(r, 0) for s in sess], dtype=float)
        if v.sum() == 0:
            continue
        ax.bar(sess, v, bottom=bottom, label=r, color=cmap(k % 10))
        bottom += v
    ax.set_ylabel("frames")
    ax.set_title("curation funnel per session")
    ax.tick_params(axis="x", rotation=60)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path
