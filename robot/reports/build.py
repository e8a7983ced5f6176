"""The report: every paper table and figure, our own, RESULTS.md, one MLflow run (``stages/report.py``).

Reads the pipeline's metrics, training curves and per-step trajectories (paths in
``report.inputs``), writes ``reports/tables/``, ``reports/figures/``, ``reports/plots/report/``
(curves for ``dvc plots``), ``reports/RESULTS.md`` and ``reports/metrics/report.json`` (the
MLflow run id and the verdict counts), and logs every table (also as an MLflow table) and
figure to one MLflow run. A missing required input stops with an error naming the file; a
missing optional one (or one its twin-only stage skipped on bench data) is reported in RESULTS.md.
RESULTS.md and the run say which data source, which sessions and which bench made them
(:func:`provenance`).
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import shutil
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
from PIL import Image

from robot.config import git_commit
from robot.io import atomic_path, write_json_atomic
from robot.reports import figures as F
from robot.reports import runs as R
from robot.reports import tables as T
from robot.reports.animation import animate, write_animation
from robot.reports.config import PAPER_CONTROLLERS, ReportConfig
from robot.reports.headline import headline, paper_controllers
from robot.reports.inputs import ReportInputs, load_inputs
from robot.reports.results import Artifact, claims_frame, evaluate_claims, render_results_md, summary
from robot.tracking import code_or_params_dirty, foreign_results, optional_stage_run, run_record

if TYPE_CHECKING:
    from robot.params import Params


def make_tables(inp: ReportInputs, cfg: ReportConfig, out: Path) -> tuple[dict[str, pd.DataFrame],
                                                                          dict[str, tuple[str, str]], list[Path]]:
    """Write every table; returns (numeric frames for MLflow, {key: (title, markdown)}, paths)."""
    frames: dict[str, pd.DataFrame] = {}
    mds: dict[str, tuple[str, str]] = {}
    paths: list[Path] = []
    tr = inp.get("tracking")
    if tr:
        _tracking_tables(inp, tr, cfg, out, frames, mds, paths)
    ab = T.ablation_table(inp.get("one_step"), tr, cfg.levels)
    if not ab.empty:
        md = T.ablation_markdown(ab, cfg.levels)
        paths += T.write_table(ab, md, T.generic_latex(ab, "Ablation: one-step and closed-loop error (twin).",
                                                       "tab:twin_ablation"), out / "ablation")
        frames["ablation"], mds["ablation"] = ab, ("Ablation — one-step (test split) and closed-loop e_mean", md)
    _stage_tables(inp, cfg.levels, out, frames, mds, paths)
    return frames, mds, paths


def _tracking_tables(inp: ReportInputs, tr: dict[str, Any], cfg: ReportConfig, out: Path,
                     frames: dict[str, pd.DataFrame], mds: dict[str, tuple[str, str]], paths: list[Path]) -> None:
    """The tables of the tracking results: Table I and its paired tests, the metrics beyond the paper, the
    runs (:func:`_runs_tables`), and our controllers vs the paper's when any of ours is evaluated."""
    pt = _table1_tables(tr, cfg, out, frames, mds, paths)
    md = T.paired_markdown(pt)
    paths += T.write_table(pt, md, T.paired_latex(pt), out / "table1_paired")
    frames["table1_paired"], mds["table1_paired"] = pt, ("Table I — paired tests (HYBRID vs each baseline)", md)
    ex = T.extra_tracking_metrics(tr, cfg.controllers, cfg.levels, cfg.references)
    if not ex.empty:
        md = T.extra_markdown(ex)
        paths += T.write_table(ex, md, T.generic_latex(ex, "Tracking metrics beyond the paper (twin).",
                                                       "tab:twin_tracking_extra"), out / "tracking_extra")
        frames["tracking_extra"], mds["tracking_extra"] = ex, ("Tracking — beyond the paper (median, time to "
                                                              "1 mm, failures)", md)
    _runs_tables(inp, cfg, out, frames, mds, paths)
    if any(c not in PAPER_CONTROLLERS for c in cfg.controllers):
        vt = T.variants_table(tr, inp.get("jacobian_audit"), cfg.controllers, cfg.levels, PAPER_CONTROLLERS,
                              cfg.references)
        if not vt.empty:
            md = T.generic_markdown(vt)
            paths += T.write_table(vt, md, None, out / "variants")
            frames["variants"], mds["variants"] = vt, (
                "Beyond the paper — our controllers vs the paper's PHY (same trained models; -SS: steady-state "
                "Jacobian with output fusion; MODEL_LESS: online Jacobian, no training; ORACLE: the twin plant's "
                "own Jacobian, a reference)", md)


def _stage_tables(inp: ReportInputs, levels: list[str], out: Path, frames: dict[str, pd.DataFrame],
                  mds: dict[str, tuple[str, str]], paths: list[Path]) -> None:
    """The tables of the other stages' metrics: twin fidelity, curation and its funnel, training."""
    if inp.get("twin_fidelity"):
        tf = T.twin_fidelity_table(inp.get("twin_fidelity"), levels)
        md = T.generic_markdown(tf)
        paths += T.write_table(tf, md, T.generic_latex(tf, "Twin fidelity and headroom.", "tab:twin_fidelity"),
                               out / "twin_fidelity")
        frames["twin_fidelity"], mds["twin_fidelity"] = tf, ("Twin fidelity — PCC vs plant, and headroom", md)
    if inp.get("curation"):
        ct = T.curation_table(inp.get("curation"))
        md = T.generic_markdown(ct)
        paths += T.write_table(ct, md, None, out / "curation")
        frames["curation"], mds["curation"] = ct, ("Curation — accuracy against the twin's truth, splits", md)
    if inp.get("funnel"):
        fc = F.funnel_counts(inp.get("funnel"))
        if not fc.empty:
            md = T.generic_markdown(fc)
            paths += T.write_table(fc, md, None, out / "curation_funnel")
            frames["curation_funnel"], mds["curation_funnel"] = fc, ("Curation funnel — frames per reason", md)
    if inp.train_metrics:
        rows = [{"mode": m, **{k: v for k, v in d.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}}
                for m, d in inp.train_metrics.items()]
        tm = pd.DataFrame(rows)
        md = T.generic_markdown(tm)
        paths += T.write_table(tm, md, None, out / "training")
        frames["training"], mds["training"] = tm, ("Training — final metrics per mode", md)


def _table1_tables(tr: dict[str, Any], cfg: ReportConfig, out: Path, frames: dict[str, pd.DataFrame],
                   mds: dict[str, tuple[str, str]], paths: list[Path]) -> pd.DataFrame:
    """Table I with, under it, the best trained vs best model-less line per level (issue 26: does training
    beat what a lab would do without it?); returns the paired tests' table."""
    pt = T.paired_table(tr.get("paired"), [lv.lower() for lv in cfg.levels], cfg.controllers)
    t1 = T.table1(tr, cfg.controllers, cfg.levels, cfg.references)
    vs = T.trained_vs_model_less(tr, pt, cfg.roles, cfg.levels, cfg.claims.alpha)
    md = T.table1_markdown(t1)
    if not vs.empty:
        md += "\nBest trained vs best model-less controller (e_mean, paired):\n\n" + \
            "\n".join(f"- {line}" for line in vs.line) + "\n"
        paths += T.write_table(vs, T.generic_markdown(vs.drop(columns="line")), None, out / "trained_vs_model_less")
        frames["trained_vs_model_less"] = vs
    paths += T.write_table(t1, md, T.table1_latex(t1), out / "table1")
    frames["table1"], mds["table1"] = t1, ("Table I — tracking (twin vs the paper's real robot)", md)
    return pt


def _runs_tables(inp: ReportInputs, cfg: ReportConfig, out: Path, frames: dict[str, pd.DataFrame],
                 mds: dict[str, tuple[str, str]], paths: list[Path]) -> None:
    """tracking_runs.{csv,md} (one row per run; its means checked against tracking.json) and
    tracking_drivers (what makes each mean); RESULTS.md shows the runs that did not converge."""
    rd = R.runs_frame(inp.get("tracking_runs"))
    if rd.empty:
        return
    R.check_means(rd, inp.get("tracking"), str(inp.paths["tracking_runs"]))
    table = R.runs_table(rd, cfg.references)
    paths += T.write_table(table, R.runs_markdown(table), None, out / "tracking_runs")
    frames["tracking_runs"] = table
    mds["tracking_runs"] = ("Tracking runs that did not converge (worst first)", R.runs_markdown(table, True))
    dv = R.drivers(rd, cfg.levels, cfg.controllers)
    if not dv.empty:
        paths += T.write_table(dv, "\n".join(f"- {line}" for line in dv.line) + "\n", None, out / "tracking_drivers")
        frames["tracking_drivers"] = dv


def finding_sections(frames: dict[str, pd.DataFrame]) -> dict[str, list[str]]:
    """RESULTS.md's lines beside the claims: best trained vs best model-less per level, and what drives
    each controller's mean (one line per controller and level)."""
    out: dict[str, list[str]] = {}
    vs = frames.get("trained_vs_model_less")
    if vs is not None and not vs.empty:
        out["Best trained vs best model-less controller"] = list(vs.line)
    dv = frames.get("tracking_drivers")
    if dv is not None and not dv.empty:
        out["What drives each mean (e_mean, per level)"] = list(dv.line)
    return out


FIGURES: list[tuple[str, str, str]] = [
    # (key/file stem, title, caption)
    ("fig4_tracking", "Fig. 4 — tracking per configuration",
     "Rows: Easy, Medium, Extreme. Left: start, target and each controller's final shape for one target. "
     "Middle: e(t), median and inter-quartile band over all targets × seeds. Right: ‖Δ³q‖ per step, mean over runs."),
    ("fig6_gating", "Fig. 6 — confidence gating",
     "(a) Snapshots of the gating trajectory. (b) β_x and β_y per segment over steps (blue: PCC prior, red: network); "
     "dotted lines mark the snapshot steps."),
    ("fig7_obstacle", "Fig. 7 — null-space obstacle avoidance",
     "(a) Snapshots with the obstacle. (b) Node paths, light to dark with time; obstacle centre in red. "
     "(c) Tip error over steps."),
    ("twin_headroom", "Twin fidelity and headroom",
     "(a) Static PCC-vs-plant node error per level, with the mean Jacobian column cosine. (b) The same DLS loop with "
     "J_phy and with the plant's oracle Jacobian: the gap is the room a learned Jacobian has."),
    ("curation_funnel", "Curation funnel", "(a) Frames kept and dropped per reason over all sessions. (b) Per session."),
    ("training_curves", "Training curves of every mode", "Per-epoch losses; solid: train, dashed: validation."),
    ("ablation", "Ablation — one-step error", "One-step prediction error on the test split per mode and level."),
]


def make_figures(inp: ReportInputs, cfg: ReportConfig, out: Path, ablation: pd.DataFrame | None,
                 p: Params) -> list[Artifact]:
    """Write every figure (the animation from the twin's camera of ``p``); a figure whose data is missing
    becomes an Artifact with the reason."""
    arts: list[Artifact] = []
    fns = {
        "fig4_tracking": F.fig4_tracking, "fig6_gating": F.fig6_gating, "fig7_obstacle": F.fig7_obstacle,
        "twin_headroom": F.fig_twin_fidelity, "curation_funnel": F.fig_curation_funnel,
        "training_curves": F.fig_training_curves,
        "ablation": lambda i, c: F.fig_ablation(i, c, ablation if ablation is not None else pd.DataFrame()),
    }
    with F.paper_style(cfg):
        for key, title, caption in FIGURES:
            try:
                fig = fns[key](inp, cfg)
            except F.FigureUnavailable as e:  # a placeholder keeps the declared output; RESULTS.md says why
                F.save(F.placeholder(cfg, title, str(e)), out / f"{key}.png", cfg.dpi)
                arts.append(Artifact(key, title, None, str(e)))
                continue
            path = F.save(fig, out / f"{key}.png", cfg.dpi)
            arts.append(Artifact(key, title, f"figures/{path.name}", caption=caption))
        title = "Animation — one Extreme tracking run"
        try:
            res = animate(inp, cfg.animation, out, p)
            cap = f"{res.frames} frames of {res.run}, from the {res.source}; target shape in red."
            if res.note:
                cap += f" ({res.note})"
            arts.append(Artifact("animation", title, f"figures/{res.path.name}", caption=cap))
        except LookupError as e:
            frame = F.placeholder(cfg, title, str(e))
            frame.canvas.draw()
            img = Image.fromarray(np.asarray(frame.canvas.buffer_rgba())[..., :3].copy())
            plt_close(frame)
            write_animation([img], out / f"animation.{cfg.animation.format}", cfg.animation.fps)
            arts.append(Artifact("animation", title, None, str(e)))
    for name, title, caption in EXTERNAL_FIGURES:  # made by other stages, shown on the results page
        why = inp.skipped.get(EXTERNAL_INPUT[name])  # its stage skipped on bench data: say so, not the caption
        if why:
            arts.append(Artifact(Path(name).stem, title, None, why))
        elif (out / name).is_file():
            arts.append(Artifact(Path(name).stem, title, f"figures/{name}", caption=caption))
    return arts


# Figures other stages put in reports/figures (never written or removed by this stage).
EXTERNAL_INPUT = {"twin_fidelity.png": "twin_fidelity", "curation_funnel_sessions.png": "funnel",
                  "jacobian_audit.png": "jacobian_audit"}  # its metrics
EXTERNAL_FIGURES: list[tuple[str, str, str]] = [
    ("twin_fidelity.png", "Twin fidelity (twin_fidelity stage)",
     "Made by `stages/twin_fidelity.py`: static PCC-vs-plant error and the closed-loop e(t) with J_phy and the "
     "oracle Jacobian per level."),
    ("curation_funnel_sessions.png", "Curation funnel per session (curate stage)",
     "Made by `stages/curate.py`: frames kept and dropped per reason, per session."),
    ("jacobian_audit.png", "Jacobian audit (jacobian_audit stage)",
     "Made by `stages/jacobian_audit.py`: per level, each controller's Jacobian column cosine against the twin "
     "plant's oracle over the audited states (reports/metrics/jacobian_audit.json has scale and relative error)."),
]


def plt_close(fig: Any) -> None:
    import matplotlib.pyplot as plt  # pyplot: heavy; here robot.reports.figures has chosen its Agg backend

    plt.close(fig)


def own_figures(cfg: ReportConfig) -> list[str]:
    """The file names this stage writes in reports/figures (its declared DVC outs)."""
    return [f"{k}.png" for k, _, _ in FIGURES] + [f"animation.{cfg.animation.format}"]


def _clean(d: Path) -> None:
    if d.exists():
        shutil.rmtree(d)
    d.mkdir(parents=True, exist_ok=True)


def folder_labels(node: Mapping[str, Any] | None) -> dict[str, str]:
    """Eval item folder name → controller label, from ``evaluate.controllers`` (``node``;
    ``p.evaluate.controllers``): ``data/eval/<label>/`` (the registry's layout) and the older
    ``data/eval/<mode>/`` (label → mode mapping)."""
    node = node or {}
    out = {str(label).lower(): str(label) for label in node}
    for label, spec in node.items():
        mode = spec.get("model") if isinstance(spec, dict) else (spec or "phy")
        if mode is not None:
            out.setdefault(str(mode).lower(), str(label))
    return out


def with_present_controllers(cfg: ReportConfig, inp: ReportInputs) -> ReportConfig:
    """Controllers to draw and tabulate: those in params order that ran (in the tracking metrics or the
    trajectories), then any other the metrics hold; all of params' when nothing ran yet."""
    tr = inp.get("tracking") or {}
    ran = {str(c) for lv in cfg.levels if isinstance(tr.get(lv), dict) for c in tr[lv]}
    if not inp.trajectories.empty:
        ran |= set(inp.trajectories["controller"].astype(str))
    ran.discard("")
    if not ran:
        return cfg
    order = [c for c in cfg.controllers if c in ran] + sorted(ran - set(cfg.controllers))
    return dataclasses.replace(cfg, controllers=order)


@dataclasses.dataclass(frozen=True)
class Setting:
    """Where the report's numbers came from: rows for RESULTS.md, MLflow tags, the page's framing."""

    rows: dict[str, str]
    tags: dict[str, str]
    page: dict[str, str]


def provenance(inp: ReportInputs, p: Params) -> Setting:
    """Which data source and sessions trained the models (``p.collect``), and which bench evaluated them
    (``p.evaluate.bench``: today's name, an old ``sim`` read as ``twin`` when the params were loaded)."""
    source = str(p.collect.source)
    bench = str(p.evaluate.bench)
    col = inp.get("collect") or {}
    sessions = [r.get("session", "?") for r in col.get("sessions") or [] if isinstance(r, dict)]
    written = col.get("source", "twin") if col else source  # an index without the key predates bench sources
    if written != source:
        raise ValueError(f"{inp.paths['collect']}: source {written!r} but collect.source is {source!r} "
                         "(rerun `dvc repro`)")
    if sessions:
        on = sorted({str(r.get("recorded_on")) for r in col["sessions"] if r.get("recorded_on")})
        what = (f"{len(sessions)} babbling sessions on the twin" if source == "twin" else
                f"{len(sessions)} bench sessions (`{p.collect.bench_dir}`, recorded "
                f"on {', '.join(on) or '?'})")
        data = f"`collect.source: {source}`: {what}: {', '.join(sessions)}"
    else:
        data = f"`collect.source: {source}` ({inp.missing_note('collect')}: sessions unknown)"
    split = (inp.get("features") or {}).get("split_of_session") or {}
    splits = "; ".join(f"{s}: {', '.join(sorted(k for k, v in split.items() if v == s)) or '—'}"
                       for s in ("train", "val", "test")) if split else inp.missing_note("features")
    meta = (inp.get("tracking") or {}).get("meta") or {}
    ev = f"`evaluate.bench: {bench}`"
    if meta:
        ev += (f" (tracking.json: bench `{meta.get('bench', '?')}`, controllers fed by "
               f"`{meta.get('observation', '?')}` observations)")
    if bench == "twin":
        ev += "; errors are measured on the twin's true node poses"
    rows = {"data source": data, "feature splits (sessions)": splits, "evaluation": ev}
    skipped = meta.get("skipped") or {}
    if skipped:  # items that cannot run on this bench (evaluate.py skip_item): listed, not dropped
        rows["skipped evaluate items"] = "; ".join(f"{k}: {v}" for k, v in skipped.items())
    tags = {"data_source": source, "evaluate_bench": bench, "sessions": ",".join(sessions)[:5000]}
    on_twin = source == "twin" and bench == "twin"
    page = {"title": "Results on the digital twin" if on_twin else
            f"Results: data from the {'twin' if source == 'twin' else 'bench'}, evaluated on `{bench}`",
            "column": "Twin" if on_twin else "This run", "on_twin": str(on_twin).lower()}
    return Setting(rows, tags, page)


@dataclasses.dataclass
class _Written:
    """What the report wrote before RESULTS.md: tables (frames, markdown, paths), figures, claims."""

    frames: dict[str, pd.DataFrame]
    mds: dict[str, tuple[str, str]]
    tab_paths: list[Path]
    arts: list[Artifact]
    claims: list[Any]


def _write_outputs(inp: ReportInputs, cfg: ReportConfig, p: Params, tab_dir: Path, fig_dir: Path,
                   plot_dir: Path) -> _Written:
    """Every table and figure, the tracking curves for ``dvc plots``, and the claims table."""
    frames, mds, tab_paths = make_tables(inp, cfg, tab_dir)
    arts = make_figures(inp, cfg, fig_dir, frames.get("ablation"), p)
    curves = F.tracking_curves(inp, cfg)
    for lv, df in curves.items():
        with atomic_path(plot_dir / f"tracking_e_t_{lv}.csv") as tmp:
            df.to_csv(tmp, index=False)
    claims = evaluate_claims(inp, cfg)
    cf = claims_frame(claims)
    frames["claims"] = cf
    tab_paths += T.write_table(cf, T.generic_markdown(cf[["id", "verdict", "twin", "detail"]]), None,
                               tab_dir / "claims")
    return _Written(frames, mds, tab_paths, arts, claims)


def _provenance_rows(root: Path, p: Params, run: Any, setting: Setting,
                     inp: ReportInputs) -> dict[str, str]:
    """RESULTS.md's provenance table: when, which commit, which MLflow run, profile, data source and bench."""
    sha, dirty = git_commit(root)[0], code_or_params_dirty(root)
    run_id = run.info.run_id if run is not None else "not logged (report.log_mlflow: false)"
    prov = {
        "generated (UTC)": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M:%S"),
        "git commit": f"{sha}{' (dirty)' if dirty else ''}",
        "MLflow report run": run_id,
        "MLflow experiment": p.tracking.experiment,
        "profile": f"`{p.profile}` (params.yaml `profile`; docs/team.md)",
        "paper numbers": T.PAPER_TABLE_I_SOURCE,
        **setting.rows,
    }
    if run is not None:  # results whose MLflow run is not in this store say where they came from
        prov.update({f"from elsewhere: `{k}`": v for k, v in foreign_results(inp.paths.values(), root).items()})
    return prov


def _log_report_run(w: _Written, record: dict[str, Any], rep: Path, plot_dir: Path, setting: Setting) -> None:
    """Every table (also as an MLflow table), figure, curve and RESULTS.md into the open MLflow run."""
    import mlflow  # mlflow: heavy, only when the report logs a run

    for name, df in w.frames.items():
        mlflow.log_table(data=df.astype(object).where(df.notna(), None), artifact_file=f"tables/{name}.json")
    for p in w.tab_paths:
        mlflow.log_artifact(str(p), artifact_path="tables")
    for a in w.arts:
        if a.path:
            mlflow.log_artifact(str(rep / a.path), artifact_path="figures")
    for p in sorted(plot_dir.glob("*.csv")):
        mlflow.log_artifact(str(p), artifact_path="plots")
    mlflow.log_artifact(str(rep / "RESULTS.md"))
    mlflow.log_metrics({k: float(v) for k, v in record.items() if k.startswith("claims_")})
    mlflow.set_tags({f"claim.{c.id}": c.verdict for c in w.claims} | setting.tags)


def build_report(root: Path, p: Params, log_mlflow: bool | None = None,
                 sections: Callable[[], list[str]] | None = None) -> dict[str, Any]:
    """Run the whole report of params ``p`` (``p.report``, its controllers ``p.evaluate.controllers``)
    below ``root``; returns what went into reports/metrics/report.json.
    ``sections``: makes markdown lines for RESULTS.md from above this layer (the studies' sections),
    called once the required inputs are known to be there."""
    root = Path(root)
    cfg = p.report
    log_mlflow = cfg.log_mlflow if log_mlflow is None else log_mlflow
    inp = load_inputs(root, cfg, folder_labels(p.evaluate.controllers))
    cfg = with_present_controllers(cfg, inp)
    rep = root / "reports"
    tab_dir, fig_dir, plot_dir = rep / "tables", rep / "figures", rep / "plots" / "report"
    for d in (tab_dir, plot_dir):  # wholly this stage's
        _clean(d)
    fig_dir.mkdir(parents=True, exist_ok=True)  # shared with other stages: remove only our own files
    for name in own_figures(cfg):
        (fig_dir / name).unlink(missing_ok=True)
    setting = provenance(inp, p)
    inputs = [path.relative_to(root) for path in inp.paths.values() if path.exists() and path.is_relative_to(root)]
    with optional_stage_run(log_mlflow, "report", inputs=inputs, p=p) as run:
        w = _write_outputs(inp, cfg, p, tab_dir, fig_dir, plot_dir)
        prov = _provenance_rows(root, p, run, setting, inp)
        notes = [a.caption for a in w.arts if a.key == "animation" and "unavailable" in a.caption]
        md = render_results_md(w.claims, w.arts, w.mds, {k: str(Path(v).relative_to(root))
                                                         if str(v).startswith(str(root)) else v
                                                         for k, v in inp.missing.items()}, prov, notes,
                               setting=setting.page, findings=finding_sections(w.frames),
                               sections=sections() if sections else None)
        with atomic_path(rep / "RESULTS.md") as tmp:
            tmp.write_text(md)
        counts = summary(w.claims)
        record: dict[str, Any] = {
            "claims": {c.id: c.verdict for c in w.claims},
            "claims_reproduced": counts["reproduced"],
            "claims_partly": counts["partly"],
            "claims_not_reproduced": counts["not reproduced"],
            "claims_not_evaluated": counts["not evaluated"],
            "figures": {a.key: a.path for a in w.arts},
            "missing_inputs": sorted(inp.missing),
            "data_source": setting.tags["data_source"],
            "evaluate_bench": setting.tags["evaluate_bench"],
        }
        if run is not None:
            record.update(run_record(run))
            _log_report_run(w, record, rep, plot_dir, setting)
        else:
            record["mlflow_run_id"] = None
        write_json_atomic(rep / "metrics" / "report.json", record)
        write_json_atomic(rep / "metrics" / "headline.json",
                          headline(inp.get("tracking"), paper_controllers(p.evaluate.controllers), cfg.levels, counts))
        return record
