"""Figures: the paper's Fig. 4, 6, 7 regenerated on the twin, and our own diagnostics.

Every function takes the report inputs and config and returns a matplotlib Figure, or
``None`` with a reason when its data is missing (the stage records the reason in
RESULTS.md). Sizes follow an IEEE page: ``column_width_in`` for one column,
``text_width_in`` for a figure* (the paper's Fig. 4 spans both columns). The Agg backend
is forced: the report runs headless.
"""

from __future__ import annotations

import contextlib
import math
import re
import textwrap
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.ticker import NullFormatter  # noqa: E402

from robot.io import atomic_path  # noqa: E402
from robot.reports.config import PAPER_GATED, ReportConfig  # noqa: E402
from robot.reports.inputs import (  # noqa: E402
    ReportInputs,
    chatter_per_step,
    gating_betas,
    gating_run,
    node_xy,
    obstacle_run,
    q_matrix,
    runs,
    target_xy,
)
from robot.reports.tables import stat  # noqa: E402

CONTROLLER_STYLE: dict[str, dict[str, Any]] = {
    "PHY": {"color": "#1f77b4", "ls": "-", "label": "PHY (β=1)"},
    "PURE_NN": {"color": "#ff7f0e", "ls": "--", "label": "PURE_NN (β=0)"},
    "HYBRID": {"color": "#2ca02c", "ls": "-", "label": "HYBRID (learned β)"},
}
_EXTRA_COLORS = ["#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf"]


class FigureUnavailable(Exception):
    """The data a figure needs is missing; the message says which."""


def style(name: str, references: list[str] | tuple[str, ...] = ()) -> dict[str, Any]:
    """Colour, line style and legend label of a controller; a reference (``evaluate.controllers``
    ``reference: true``, e.g. the oracle) is dotted and labelled so."""
    if name in CONTROLLER_STYLE:
        st = dict(CONTROLLER_STYLE[name])
    else:
        k = sum(map(ord, name)) % len(_EXTRA_COLORS)
        st = {"color": _EXTRA_COLORS[k], "ls": "-.", "label": name}
    if name in references:
        st.update(ls=":", label=f"{st['label']} (reference)")
    return st


@contextlib.contextmanager
def paper_style(cfg: ReportConfig) -> Iterator[None]:
    """rcParams for print at the paper's column width."""
    fs = cfg.font_size_pt
    rc = {
        "font.size": fs, "axes.titlesize": fs, "axes.labelsize": fs, "xtick.labelsize": fs - 1,
        "ytick.labelsize": fs - 1, "legend.fontsize": fs - 1, "lines.linewidth": 1.0, "axes.linewidth": 0.6,
        "xtick.major.width": 0.6, "ytick.major.width": 0.6, "savefig.dpi": cfg.dpi, "figure.dpi": 100,
        "legend.frameon": False, "axes.spines.top": False, "axes.spines.right": False,
        "font.family": "DejaVu Sans",
    }
    with plt.rc_context(rc):
        yield


def save(fig: Figure, path: Path, dpi: int) -> Path:
    """PNG at ``dpi``, tight bounding box (nothing clipped), written atomically."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, bbox_inches="tight", pad_inches=0.03, format=path.suffix.lstrip(".") or "png")
    plt.close(fig)
    return path


def placeholder(cfg: ReportConfig, title: str, reason: str) -> Figure:
    """A small figure that says why the real one could not be made (declared outputs always exist)."""
    fig = plt.figure(figsize=(cfg.column_width_in, 0.9))
    fig.text(0.5, 0.62, f"{title}: not generated", ha="center", va="center", fontweight="bold")
    fig.text(0.5, 0.3, "\n".join(textwrap.wrap(reason, 70)), ha="center", va="center", fontsize=cfg.font_size_pt - 1)
    return fig


def _panel_label(ax: Any, text: str) -> None:
    """Prefix the axes title with the panel letter, left-aligned (never overlaps the title)."""
    title = ax.get_title()
    ax.set_title("")
    ax.set_title(f"({text}) {title}".strip(), loc="left")


def _draw_shape(ax: Any, xy: np.ndarray, color: Any, lw: float = 1.2, alpha: float = 1.0, label: str | None = None,
                marker: str = "o", ms: float = 2.5, ls: str = "-") -> None:
    ax.plot(xy[:, 0], xy[:, 1], ls, color=color, lw=lw, alpha=alpha, marker=marker, ms=ms, label=label)


def _log(ax: Any, values: Any = None) -> None:
    """Log y axis when the data (``values``, else the axes' data limits) span a decade or more (minor
    tick labels off: they crowd a column-width panel); a narrower span stays linear, where a log
    axis would show no labelled tick at all."""
    if values is not None:
        v = np.asarray(values, dtype=float)
        v = v[np.isfinite(v)]
        lo, hi = (float(v.min()), float(v.max())) if v.size else (np.nan, np.nan)
    else:
        lo, hi = ax.dataLim.intervaly
    if not (np.isfinite(lo) and np.isfinite(hi)) or lo <= 0 or hi / lo < 10:
        return
    ax.set_yscale("log")
    ax.yaxis.set_minor_formatter(NullFormatter())


_LOSS_LABELS = {"total": "total loss", "loss": "loss", "global": "global loss (FK)", "local": "local loss",
                "node_err_mm": "node error (mm)"}


def _equal(ax: Any) -> None:
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")


def _letters() -> Iterator[str]:
    yield from "abcdefghijklmnopqrstuvwxyz"


# --------------------------------------------------------------------------- Fig. 4


def fig4_tracking(inp: ReportInputs, cfg: ReportConfig) -> Figure:
    """Per config (rows): target shape, e(t) over steps (median and IQR over runs), chattering per step."""
    tr = inp.trajectories
    tr = tr[tr.experiment == "tracking"] if not tr.empty else tr
    levels = [lv for lv in cfg.levels if not tr.empty and (tr.level == lv).any()]
    if not levels:
        raise FigureUnavailable(f"no tracking trajectories under `{inp.paths['eval_dir'].relative_to(inp.root)}`")
    ctrls = [c for c in cfg.controllers if (tr.controller == c).any()]
    w = cfg.text_width_in
    fig, axes = plt.subplots(len(levels), 3, figsize=(w, 1.75 * len(levels) + 0.35), squeeze=False,
                             gridspec_kw={"width_ratios": [1.0, 1.25, 1.25]}, layout="constrained")
    letters = _letters()
    for r, lv in enumerate(levels):
        ax_shape, ax_e, ax_c = axes[r]
        sel = tr[tr.level == lv]
        _fig4_shapes(ax_shape, sel, lv, ctrls, cfg)
        _fig4_errors(ax_e, ax_c, sel, ctrls, cfg)
        for ax in axes[r]:
            _panel_label(ax, next(letters))
    axes[0, 0].legend(loc="best", fontsize=cfg.font_size_pt - 2, handlelength=1.5)
    axes[0, 1].legend(loc="upper right", fontsize=cfg.font_size_pt - 1.5)
    return fig


def _fig4_shapes(ax: Any, sel: pd.DataFrame, lv: str, ctrls: list[str], cfg: ReportConfig) -> None:
    """Fig. 4's left panel of one level: start, target and each controller's final shape for the
    example target (``report.tracking_example_target``)."""
    targets = sorted(sel.target.unique())
    tid = targets[min(cfg.tracking_example_target, len(targets) - 1)]
    drawn_target = False
    for c in ctrls:
        rr = runs(sel, controller=c, target=tid)
        if not rr:
            continue
        df = rr[0][1]
        nodes = node_xy(df)
        tgt = target_xy(df)
        if not drawn_target:
            _draw_shape(ax, nodes[0], "0.6", lw=1.0, ls=":", marker=".", label="start")
            if tgt is not None:
                txy = np.vstack([nodes[0, :1], tgt[-1]])
                _draw_shape(ax, txy, "k", lw=2.2, alpha=0.35, marker="s", ms=3.5, label="target")
            drawn_target = True
        st = style(c, cfg.references)
        _draw_shape(ax, nodes[-1], st["color"], lw=0.9, ls=st["ls"], marker="o", ms=1.8,
                    label=f"{c} final")
    ax.set_title(f"{lv.capitalize()}: target {tid}")
    _equal(ax)


def _fig4_errors(ax_e: Any, ax_c: Any, sel: pd.DataFrame, ctrls: list[str], cfg: ReportConfig) -> None:
    """Fig. 4's middle and right panels of one level: e(t) (median and IQR over the runs) and the
    chattering ‖Δ³q‖ per step (mean over the runs), one curve per controller."""
    e_vals: list[np.ndarray] = []
    for c in ctrls:
        rr = runs(sel, controller=c)
        if not rr:
            continue
        E, CH = _error_and_chatter(rr)
        steps = np.arange(E.shape[1])
        st = style(c, cfg.references)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns (first steps of chatter)
            med, lo, hi = (np.nanpercentile(E, p, axis=0) for p in (50, 25, 75))
            cmean = np.nanmean(CH, axis=0)
        e_vals.append(med)
        ax_e.plot(steps, med, color=st["color"], ls=st["ls"], label=f"{st['label']} (n={len(rr)})")
        ax_e.fill_between(steps, lo, hi, color=st["color"], alpha=0.18, lw=0)
        if np.isfinite(cmean).any():
            ax_c.plot(steps, cmean, color=st["color"], ls=st["ls"], lw=0.7, label=st["label"])
    _log(ax_e, np.concatenate(e_vals) if e_vals else [])
    ax_e.set_xlabel("control step")
    ax_e.set_ylabel("e(t) (mm)")
    ax_e.set_title("mean node error (median, IQR)")
    ax_c.set_xlabel("control step")
    ax_c.set_ylabel(r"$\|\Delta^3 q\|$ (mm)")
    ax_c.set_title("chattering per step (mean)")


def _error_and_chatter(rr: list[tuple[Any, pd.DataFrame]]) -> tuple[np.ndarray, np.ndarray]:
    """(e(t), ‖Δ³q‖) of each run, runs × steps, NaN past a run's end (and where q is not recorded)."""
    n_steps = max(len(d) for _, d in rr)
    E = np.full((len(rr), n_steps), np.nan)
    CH = np.full((len(rr), n_steps), np.nan)
    for j, (_, d) in enumerate(rr):
        E[j, : len(d)] = d["e_mm"].to_numpy(float)
        q = q_matrix(d)
        if q is not None:
            CH[j, : len(d)] = chatter_per_step(q)
    return E, CH


# --------------------------------------------------------------------------- Fig. 6


def fig6_gating(inp: ReportInputs, cfg: ReportConfig) -> Figure:
    """(a) snapshots of the gating trajectory; (b) β_x and β_y heatmaps per segment over steps."""
    betas = gating_betas(inp)
    df = gating_run(inp)
    if betas is None:
        raise FigureUnavailable("no β per segment per step for the gating run")
    bx, by, steps = betas
    n = bx.shape[0]
    w = cfg.column_width_in
    fig = plt.figure(figsize=(w, w * 1.45), layout="constrained")
    gs = fig.add_gridspec(3, 2, height_ratios=[1.5, 0.55, 0.55], width_ratios=[1, 0.04])
    ax_s = fig.add_subplot(gs[0, 0])
    if df is not None and "x_0" in df.columns:
        snaps = [s for s in cfg.gating_snapshots if s <= int(df.step.max())]
        cmap = plt.get_cmap("viridis")
        nodes = node_xy(df)
        step_arr = df.step.to_numpy()
        tgt = target_xy(df)
        for j, s in enumerate(snaps):
            i = int(np.argmin(np.abs(step_arr - s)))
            col = cmap(0.9 * j / max(len(snaps) - 1, 1))
            _draw_shape(ax_s, nodes[i], col, lw=1.3, ms=2.5, label=f"T={s}")
            if tgt is not None:
                _draw_shape(ax_s, np.vstack([nodes[i, :1], tgt[i]]), col, lw=0.7, ms=0, ls="--", marker="")
        if tgt is not None:
            ax_s.plot([], [], "--", color="0.3", lw=0.7, label="target")
        ax_s.plot([0], [0], "ks", ms=4)
        ax_s.legend(loc="best", ncols=min(len(snaps), 3), fontsize=cfg.font_size_pt - 1.5, handlelength=1.2)
        _equal(ax_s)
        ax_s.set_title("snapshots of the gating trajectory")
    else:
        ax_s.text(0.5, 0.5, "no node poses in the gating trajectory", ha="center", va="center",
                  transform=ax_s.transAxes)
        ax_s.set_axis_off()
    _panel_label(ax_s, "a")
    extent = (float(steps[0]) - 0.5, float(steps[-1]) + 0.5, n + 0.5, 0.5)
    im = None
    for r, (b, name) in enumerate(((bx, r"$\beta_x$"), (by, r"$\beta_y$"))):
        ax = fig.add_subplot(gs[1 + r, 0])
        im = ax.imshow(b, aspect="auto", cmap="RdBu", vmin=0, vmax=1, extent=extent, interpolation="nearest")
        ax.set_yticks(range(1, n + 1))
        ax.set_ylabel(f"{name}\nsegment")
        for s in cfg.gating_snapshots:
            if steps[0] <= s <= steps[-1]:
                ax.axvline(s, color="k", lw=0.5, ls=":")
        if r == 0:
            ax.tick_params(labelbottom=False)
            _panel_label(ax, "b")
        else:
            ax.set_xlabel("control step")
    cax = fig.add_subplot(gs[1:, 1])
    cb = fig.colorbar(im, cax=cax)
    cb.set_label(r"$\beta$ (1: PCC prior, 0: network)")
    return fig


# --------------------------------------------------------------------------- Fig. 7


def fig7_obstacle(inp: ReportInputs, cfg: ReportConfig) -> Figure:
    """(a) snapshots with the obstacle, (b) node trajectories with a time gradient, (c) tip error."""
    df = obstacle_run(inp)
    if df is None or "x_0" not in df.columns:
        raise FigureUnavailable("no obstacle trajectory (node poses per step)")
    nodes = node_xy(df)
    steps = df.step.to_numpy()
    T = len(df)
    w = cfg.column_width_in
    fig = plt.figure(figsize=(w, w * 1.25), layout="constrained")
    gs = fig.add_gridspec(2, 2, height_ratios=[1.5, 0.8])
    ax_a, ax_b, ax_c = fig.add_subplot(gs[0, 0]), fig.add_subplot(gs[0, 1]), fig.add_subplot(gs[1, :])
    has_obs = all(c in df.columns for c in ("obs_x", "obs_y", "obs_r"))
    idx = np.linspace(0, T - 1, max(cfg.obstacle_snapshots, 2)).round().astype(int)
    cmap = plt.get_cmap("plasma")
    for j, i in enumerate(idx):
        col = cmap(0.1 + 0.75 * j / max(len(idx) - 1, 1))
        _draw_shape(ax_a, nodes[i], col, lw=1.1, ms=2, label=f"T={steps[i]}")
        if has_obs and np.isfinite(df.obs_x.iloc[i]):
            ax_a.add_patch(plt.Circle((df.obs_x.iloc[i], df.obs_y.iloc[i]), df.obs_r.iloc[i], color=col, alpha=0.25,
                                      lw=0))
    tgt = target_xy(df)
    if tgt is not None:
        ax_a.plot(tgt[:, -1, 0], tgt[:, -1, 1], "-", color="k", lw=0.6)
        ax_a.plot(tgt[:1, -1, 0], tgt[:1, -1, 1], "k+", ms=6, mew=1.2, label="tip target")
    ax_a.legend(loc="best", fontsize=cfg.font_size_pt - 2, handlelength=1.0)
    ax_a.set_title("snapshots")
    _equal(ax_a)
    _panel_label(ax_a, "a")
    _fig7_paths(ax_b, df, nodes, steps, has_obs, cfg)
    _fig7_tip_error(ax_c, df, steps, cfg)
    return fig


def _fig7_paths(ax: Any, df: pd.DataFrame, nodes: np.ndarray, steps: np.ndarray, has_obs: bool,
                cfg: ReportConfig) -> None:
    """Fig. 7(b): every node's path, light to dark with time, and the obstacle centre's."""
    t_norm = plt.Normalize(steps[0], steps[-1])
    lc = None
    for k in range(1, nodes.shape[1]):
        pts = nodes[:, k, :].reshape(-1, 1, 2)
        segs = np.concatenate([pts[:-1], pts[1:]], axis=1)
        lc = LineCollection(segs, cmap="Greys", norm=plt.Normalize(steps[0] - 0.35 * (steps[-1] - steps[0]),
                                                                   steps[-1]), lw=1.2)
        lc.set_array(steps[:-1])
        ax.add_collection(lc)
        ax.annotate(str(k), nodes[-1, k], xytext=(3, 0), textcoords="offset points", fontsize=cfg.font_size_pt - 2)
    if has_obs:
        ax.scatter(df.obs_x, df.obs_y, c=steps, cmap="Reds", norm=t_norm, s=1.5)
    handles = [plt.Line2D([], [], color="0.2", lw=1.2, label="nodes (light→dark: time)")]
    if has_obs:
        handles.append(plt.Line2D([], [], color="#c0392b", marker="o", ls="", ms=3, label="obstacle centre"))
    ax.legend(handles=handles, loc="lower left", fontsize=cfg.font_size_pt - 2)
    ax.autoscale()
    _equal(ax)
    ax.set_title("node paths")
    _panel_label(ax, "b")


def _fig7_tip_error(ax: Any, df: pd.DataFrame, steps: np.ndarray, cfg: ReportConfig) -> None:
    """Fig. 7(c): the tip error over steps, its mean and its peak."""
    e = df["tip_error_mm"].to_numpy(float)
    ctrl = str(df["controller"].iloc[0]) if "controller" in df.columns else ""
    ax.plot(steps, e, color=style(ctrl or PAPER_GATED)["color"], lw=0.9, label="tip error")
    ax.axhline(np.nanmean(e), color="0.4", ls="--", lw=0.7, label=f"mean {np.nanmean(e):.2f} mm")
    ip = int(np.nanargmax(e))
    ax.plot(steps[ip], e[ip], "v", color="k", ms=3.5, label=f"peak {e[ip]:.2f} mm")
    ax.set_title(f"tip error, {ctrl}".rstrip(", "))
    ax.set_xlabel("control step")
    ax.set_ylabel("tip error (mm)")
    ax.legend(loc="upper right", fontsize=cfg.font_size_pt - 1.5, ncols=3)
    ax.set_ylim(bottom=0, top=np.nanmax(e) * 1.35)
    _panel_label(ax, "c")


# --------------------------------------------------------------------------- our own


def fig_twin_fidelity(inp: ReportInputs, cfg: ReportConfig) -> Figure:
    """(a) static PCC-vs-plant node error and Jacobian cosine; (b) closed-loop headroom PHY vs oracle."""
    fid = inp.get("twin_fidelity")
    if not fid:
        raise FigureUnavailable(inp.missing_note("twin_fidelity"))
    levels = [lv for lv in cfg.levels if lv in fid]
    x = np.arange(len(levels))
    fig, (ax_a, ax_b) = plt.subplots(1, 2, figsize=(cfg.column_width_in, 1.9), layout="constrained")
    mean = [stat(fid[lv].get("node_error_mean_mm"))[0] for lv in levels]
    p95 = [stat(fid[lv].get("node_error_p95_mm"))[0] for lv in levels]
    cos = [stat(fid[lv].get("jacobian_cosine_mean"))[0] for lv in levels]
    ax_a.bar(x - 0.18, mean, 0.36, color="#4c72b0", label="mean")
    ax_a.bar(x + 0.18, p95, 0.36, color="#a1c9f4", label="p95")
    for xi, c, top in zip(x, cos, p95):
        if np.isfinite(c):
            ax_a.text(xi, top if np.isfinite(top) else 0, f"cos {c:.2f}", ha="center", va="bottom",
                      fontsize=cfg.font_size_pt - 2)
    ax_a.set_xticks(x, [lv.capitalize() for lv in levels])
    ax_a.set_ylabel("PCC vs plant node error (mm)")
    ax_a.set_title("static fidelity")
    ax_a.legend(loc="upper left")
    ax_a.margins(y=0.18)
    _panel_label(ax_a, "a")
    head = fid.get("headroom") or {}
    hl = [lv for lv in levels if lv in head]
    if hl:
        xh = np.arange(len(hl))
        floor = 1e-3  # mm: below this the loops are both exact; bars stop at the floor
        phy = np.array([stat(head[lv]["phy"].get("e_mean_mm"))[0] for lv in hl])
        orc = np.array([stat(head[lv]["oracle"].get("e_mean_mm"))[0] for lv in hl])
        for off, vals, col, lab, who in ((-0.18, phy, style("PHY")["color"], r"DLS with $J_{phy}$", "phy"),
                                         (0.18, orc, "0.55", r"DLS with oracle $J$", "oracle")):
            ax_b.bar(xh + off, np.maximum(vals, floor), 0.36, color=col, label=lab)
            for xi, lv in zip(xh, hl):
                f = stat((head[lv].get(who) or {}).get("failed"))[0]
                if np.isfinite(f) and f > 0:
                    top = max(vals[list(hl).index(lv)], floor)
                    ax_b.text(xi + off, top * 1.3, f"{f:.0f}✗", ha="center", va="bottom",
                              fontsize=cfg.font_size_pt - 2.5)
        ax_b.set_xticks(xh, [lv.capitalize() for lv in hl])
        _log(ax_b, [floor, *np.maximum(phy, floor), *np.maximum(orc, floor)])
        ax_b.set_ylim(bottom=floor)
        ax_b.set_ylabel(r"closed-loop $e_{mean}$ (mm, floor 0.001)")
        ax_b.set_title("headroom (✗: targets failed)")
        ax_b.legend(loc="upper left", fontsize=cfg.font_size_pt - 1.5)
        ax_b.set_ylim(top=max(np.nanmax(np.maximum(phy, orc)), floor) * 60)
    else:
        ax_b.text(0.5, 0.5, "no headroom data", ha="center", va="center", transform=ax_b.transAxes)
        ax_b.set_axis_off()
    _panel_label(ax_b, "b")
    return fig


def funnel_counts(funnel: Any) -> pd.DataFrame:
    """Per-session kept/dropped-per-reason counts from the curation funnel JSON (flexible layout).

    Accepts {"sessions": {id: {...}}} (the curate stage), {id: {...}} or a list of {"session": id, ...};
    a session record is {"kept": n, "dropped": {reason: n}, ...} (other fields ignored) or flat counts.
    """
    if isinstance(funnel, dict) and isinstance(funnel.get("sessions"), (dict, list)):
        funnel = funnel["sessions"]
    items: list[tuple[str, dict[str, Any]]] = []
    if isinstance(funnel, list):
        items = [(str(r.get("session", r.get("id", i))), r) for i, r in enumerate(funnel) if isinstance(r, dict)]
    elif isinstance(funnel, dict):
        items = [(str(k), v) for k, v in funnel.items() if isinstance(v, dict)]
    rows = []
    skip = {"total", "frames", "n_frames", "total_frames", "session", "id", "kept_fraction"}
    for sid, rec in items:
        row: dict[str, Any] = {"session": sid}
        nested = next((rec[k] for k in ("dropped", "reasons", "dropped_by_reason") if isinstance(rec.get(k), dict)),
                      None)
        if nested is not None:  # {"kept": n, "dropped": {reason: n}, other fields ignored}
            row["kept"] = float(rec.get("kept", rec.get("n_kept", 0)))
            row.update({str(k): float(v) for k, v in nested.items() if isinstance(v, (int, float))})
        else:  # flat: every count but the bookkeeping fields is a reason
            for k, v in rec.items():
                if not isinstance(v, (int, float)) or isinstance(v, bool) or k in skip:
                    continue
                if re.search(r"(_ms|_s|fraction|latency|rate|per_s)$", k):
                    continue
                row["kept" if k in ("kept", "n_kept") else re.sub(r"^n_", "", k)] = float(v)
        rows.append(row)
    df = pd.DataFrame(rows).fillna(0.0)
    return df


def fig_curation_funnel(inp: ReportInputs, cfg: ReportConfig, max_sessions: int = 12) -> Figure:
    """Frames kept and dropped per reason over all sessions, and stacked per session (the worst ones)."""
    funnel = inp.get("funnel")
    if not funnel:
        raise FigureUnavailable(inp.missing_note("funnel"))
    df = funnel_counts(funnel)
    if df.empty or "kept" not in df.columns:
        raise FigureUnavailable("curation funnel JSON has no per-session kept counts")
    reasons = [c for c in df.columns if c not in ("session", "kept")]
    reasons.sort(key=lambda c: -df[c].sum())
    total = df[["kept", *reasons]].to_numpy().sum()
    n_all = len(df)
    per_session = df.assign(_kept=df["kept"] / df[["kept", *reasons]].sum(axis=1).clip(lower=1))
    per_session = per_session.sort_values("_kept").head(max_sessions)  # the sessions that lost most
    h_a, h_b = 0.45 + 0.15 * (len(reasons) + 1), 0.45 + 0.15 * len(per_session)
    fig, (ax_a, ax_b) = plt.subplots(2, 1, figsize=(cfg.column_width_in, h_a + h_b + 0.2), layout="constrained",
                                     gridspec_kw={"height_ratios": [h_a, h_b]})
    sums = [df["kept"].sum()] + [df[r].sum() for r in reasons]
    labels = ["kept"] + reasons
    y = np.arange(len(labels))[::-1]
    colors = ["#2ca02c"] + [plt.get_cmap("Reds")(0.35 + 0.6 * i / max(len(reasons), 1)) for i in range(len(reasons))]
    ax_a.barh(y, sums, color=colors)
    for yi, s in zip(y, sums):
        ax_a.text(s, yi, f" {100 * s / total:.1f}%", va="center", fontsize=cfg.font_size_pt - 2)
    ax_a.set_yticks(y, labels)
    ax_a.set_xscale("log")
    ax_a.set_xlabel("frames (all sessions)")
    ax_a.margins(x=0.35)
    ax_a.set_title("curation funnel")
    _panel_label(ax_a, "a")
    left = np.zeros(len(per_session))
    yy = np.arange(len(per_session))[::-1]
    for lab, col in zip(labels, colors):
        frac = per_session[lab].to_numpy() / per_session[["kept", *reasons]].sum(axis=1).clip(lower=1).to_numpy()
        ax_b.barh(yy, frac * 100, left=left, color=col, label=lab, height=0.8)
        left += frac * 100
    ax_b.set_yticks(yy, per_session.session.tolist(), fontsize=cfg.font_size_pt - 2)
    ax_b.set_xlabel("share of frames (%)")
    lo = float(np.floor(per_session["_kept"].min() * 100 / 5) * 5) - 5  # zoom on the drops (axis says so)
    ax_b.set_xlim(max(0.0, lo), 100)
    ax_b.set_title("per session (colours as in a)" if len(per_session) == n_all
                   else f"the {len(per_session)} of {n_all} sessions that dropped most (colours as in a)")
    _panel_label(ax_b, "b")
    return fig


def _curve_groups(df: pd.DataFrame) -> tuple[str, dict[str, dict[str, str]]]:
    """(x column, {metric base: {"train"|"val"|"": column}}) of a per-epoch curve table."""
    cols = [c for c in df.columns if pd.api.types.is_numeric_dtype(df[c])]
    x = next((c for c in ("epoch", "step", "iteration") if c in cols), cols[0])
    groups: dict[str, dict[str, str]] = {}
    for c in cols:
        if c == x:
            continue
        m = re.match(r"^(train|val|valid|validation|test)[_/\-]?(.*)$", c) or re.match(
            r"^(.*?)[_/\-](train|val|valid|validation|test)$", c)
        if m:
            a, b = m.groups()
            split, base = (a, b) if a in ("train", "val", "valid", "validation", "test") else (b, a)
            groups.setdefault(base or "loss", {})["val" if split.startswith("val") else split] = c
        else:
            groups.setdefault(c, {})[""] = c
    return x, groups


def fig_training_curves(inp: ReportInputs, cfg: ReportConfig, max_panels: int = 4) -> Figure:
    """Per-epoch curves of every trained mode: one panel per loss term, train solid, validation dashed."""
    curves = inp.train_curves
    if not curves:
        raise FigureUnavailable(inp.missing_note("train_curves"))
    bases: list[str] = []
    for df in curves.values():
        for b in _curve_groups(df)[1]:
            if b not in bases and not re.search(r"(^lr$|learning_rate|_s$|time|samples|beta)", b):
                bases.append(b)
    prio = ["total", "loss", "global", "local", "node_err_mm"]
    bases.sort(key=lambda b: (prio.index(b) if b in prio else len(prio), b))
    bases = bases[:max_panels]
    if not bases:
        raise FigureUnavailable("training curves hold no loss columns")
    ncol = min(2, len(bases))
    nrow = math.ceil(len(bases) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(cfg.column_width_in, 1.55 * nrow + 0.45), squeeze=False,
                             layout="constrained")
    for ax, base in zip(axes.flat, bases):
        plotted: list[np.ndarray] = []
        for mode, df in curves.items():
            x, groups = _curve_groups(df)
            st = style(mode.upper())
            for split, col in groups.get(base, {}).items():
                y = df[col].to_numpy(float)
                ok = np.isfinite(y)
                if ok.sum() == 1:
                    ax.plot(df[x][ok], y[ok], marker="o", ms=2.5, color=st["color"], ls="")
                else:
                    ax.plot(df[x][ok], y[ok], color=st["color"], ls="--" if split in ("val", "test") else "-",
                            lw=0.9)
                plotted.append(y[ok])
        vals = np.concatenate(plotted) if plotted else np.array([])
        if vals.size and (vals > 0).all():
            _log(ax, vals)
        ax.set_xlabel(_curve_groups(next(iter(curves.values())))[0])
        ax.set_ylabel(_LOSS_LABELS.get(base, base.replace("_", " ")))
    for ax in list(axes.flat)[len(bases):]:
        ax.set_axis_off()
    handles = [plt.Line2D([], [], color=style(m.upper())["color"], label=m.upper()) for m in curves]
    handles += [plt.Line2D([], [], color="k", ls="-", label="train"), plt.Line2D([], [], color="k", ls="--",
                                                                                label="validation")]
    fig.legend(handles=handles, loc="outside upper center", ncols=min(len(handles), 4),
               fontsize=cfg.font_size_pt - 1.5)
    return fig


def fig_ablation(inp: ReportInputs, cfg: ReportConfig, table: pd.DataFrame) -> Figure:
    """One-step error per mode and level (grouped bars, log scale)."""
    if table.empty or "one_step" in inp.missing:
        raise FigureUnavailable(inp.missing_note("one_step"))
    levels = [lv for lv in cfg.levels if f"one_step_{lv}_mm" in table and table[f"one_step_{lv}_mm"].notna().any()]
    if not levels:
        raise FigureUnavailable("no one-step errors in one_step.json")
    tab = table[table[[f"one_step_{lv}_mm" for lv in levels]].notna().any(axis=1)]
    modes = tab["mode"].tolist()
    fig, ax = plt.subplots(figsize=(cfg.column_width_in, 1.9), layout="constrained")
    x = np.arange(len(levels))
    wdt = 0.8 / max(len(modes), 1)
    for j, (_, r) in enumerate(tab.iterrows()):
        vals = [r[f"one_step_{lv}_mm"] for lv in levels]
        ax.bar(x - 0.4 + wdt * (j + 0.5), vals, wdt, color=style(r["mode"])["color"], label=r["mode"])
    ax.set_xticks(x, [lv.capitalize() for lv in levels])
    _log(ax, tab[[f"one_step_{lv}_mm" for lv in levels]].to_numpy())
    ax.set_ylabel("one-step prediction error (mm)")
    ax.set_title("ablation: one-step error on the test split")
    ax.legend(loc="upper left", ncols=min(len(modes), 3), fontsize=cfg.font_size_pt - 1.5)
    ax.margins(y=0.35)
    return fig


def tracking_curves(inp: ReportInputs, cfg: ReportConfig) -> dict[str, pd.DataFrame]:
    """Median e(t) per controller for every level of ``cfg.levels`` (the report's DVC plots).

    Every file has a column per controller of ``cfg.controllers`` (empty where a controller was not
    evaluated) and exists for every level (header only without data): a DVC plot whose file or
    field is missing renders nothing at all.
    """
    tr = inp.trajectories
    tr = tr[tr.experiment == "tracking"] if not tr.empty else tr
    out: dict[str, pd.DataFrame] = {}
    for lv in cfg.levels:
        cols: dict[str, pd.Series] = {}
        for c in cfg.controllers:
            sel = tr[(tr.level == lv) & (tr.controller == c)] if not tr.empty else tr
            cols[c] = sel.groupby("step")["e_mm"].median() if len(sel) else pd.Series(dtype=float)
        df = pd.DataFrame(cols)
        df.index.name = "step"
        out[lv] = df.reset_index()[["step", *cfg.controllers]]
    return out
