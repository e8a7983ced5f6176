"""Figures of system_id (held-out node paths) and the drift monitor (metrics over sessions)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from robot.io import atomic_path
from robot.sysid.fit import FitResult


def holdout_paths_figure(result: FitResult, path: str | Path) -> None:
    """Observed vs replayed (prior twin, fitted twin) node paths on the longest held-out window."""
    import matplotlib  # matplotlib: loaded only when the stage draws its figure

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after the Agg backend is chosen

    prob = result.problems.get("holdout")
    fig, (ax, ax_e) = plt.subplots(1, 2, figsize=(12, 6.5), gridspec_kw={"width_ratios": [1.1, 1]})
    if prob is None or not prob.windows:
        ax.text(0.5, 0.5, "no held-out window", ha="center", va="center", transform=ax.transAxes)
    else:
        i = int(np.argmax([int(w.score.sum()) for w in prob.windows]))
        w = prob.windows[i]
        prior = prob.predict(result.holdout["x_prior"])[i]
        fitted = prob.predict(result.x_holdout)[i]
        obs = prob.series[w.session].obs[w.start : w.stop]
        m = w.score
        n = obs.shape[1] - 1
        colors = matplotlib.colormaps["viridis"](np.linspace(0, 0.9, n))
        for k in range(1, n + 1):
            c = colors[k - 1]
            ax.plot(obs[m, k, 0], obs[m, k, 1], ".", ms=2, color=c, alpha=0.5,
                    label="observed" if k == n else None)
            ax.plot(prior[m, k, 0], prior[m, k, 1], "--", lw=0.8, color="tab:red", alpha=0.7,
                    label="default twin" if k == n else None)
            ax.plot(fitted[m, k, 0], fitted[m, k, 1], "-", lw=0.9, color=c, label="identified twin" if k == n else None)
        h = result.holdout
        title = f"held-out {w.session} steps {w.start}-{w.stop}"
        if "prior" in h:
            title += (f"\nnode error {h['prior']['node_error_mean_mm']:.2f} mm (default) → "
                      f"{h['fitted']['node_error_mean_mm']:.2f} mm (identified); {result.verdict}")
        ax.set_title(title, fontsize=9)
        steps = np.arange(w.start, w.stop)[m]
        for pred, label, style in ((prior, "default twin", "--"), (fitted, "identified twin", "-")):
            err = np.linalg.norm(pred[m, 1:, :2] - obs[m, 1:, :2], axis=-1).mean(-1)
            ax_e.plot(steps, err, style, lw=1.0, label=label)
        if result.noise_floor_mm is not None:
            ax_e.axhline(result.noise_floor_mm, color="0.5", lw=0.8, ls=":", label="noise floor (RMS at rest)")
        ax_e.set_xlabel("control step")
        ax_e.set_ylabel("mean node error (mm)")
        ax_e.set_title("node error along the held-out window", fontsize=9)
        ax_e.legend(fontsize=8)
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def drift_figure(drift: dict[str, Any], path: str | Path) -> None:
    """One panel per metric: value per session (in order), reference band, verdict colours."""
    import matplotlib  # matplotlib: loaded only when the stage draws its figure

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after the Agg backend is chosen

    sessions = list(drift["sessions"])
    names = list(drift["reference"])
    colour = {"ok": "tab:green", "drifting": "tab:orange", "retrain": "tab:red", "unknown": "tab:gray"}
    fig, axes = plt.subplots(len(names), 1, figsize=(max(6, 0.5 * len(sessions) + 3), 1.8 * len(names)),
                             sharex=True, squeeze=False)
    x = np.arange(len(sessions))
    dz, rz = drift["thresholds"]["drifting_z"], drift["thresholds"]["retrain_z"]
    for ax, name in zip(axes[:, 0], names):
        ref = drift["reference"][name]
        vals = [drift["sessions"][s]["metrics"].get(name) for s in sessions]
        y = np.array([np.nan if v is None else v for v in vals], float)
        if ref["median"] is not None:
            med, sp = ref["median"], ref["spread"]
            ax.axhspan(med - dz * sp, med + dz * sp, color="tab:green", alpha=0.12)
            ax.axhline(med, color="tab:green", lw=0.8)
            for sgn in (-1, 1):
                ax.axhline(med + sgn * rz * sp, color="tab:red", lw=0.6, ls=":")
        ax.plot(x, y, "-", color="0.6", lw=0.8)
        ax.scatter(x, y, c=[colour[drift["sessions"][s]["verdict"]] for s in sessions], s=18, zorder=3)
        ref_ids = set(drift["reference_sessions"])
        ax.scatter(x[[s in ref_ids for s in sessions]], y[[s in ref_ids for s in sessions]], facecolors="none",
                   edgecolors="k", s=40, lw=0.6, zorder=4)
        ax.set_ylabel(name, fontsize=7)
    axes[-1, 0].set_xticks(x)
    axes[-1, 0].set_xticklabels(sessions, rotation=60, fontsize=7)
    axes[0, 0].set_title("drift per session (circled: reference = train split; band: drifting threshold)",
                         fontsize=9)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
