"""The plant sweep: the whole pipeline on K plants drawn around the default twin, one DVC experiment each.

Every figure of Table I comes from one plant, on which the pipeline's choices were made (issue 27).
The sweep draws K plants from the ranges in ``plants.ranges`` (a seeded Latin hypercube, so K = 5
already spreads over every range), runs the pipeline on each as ``dvc exp run --temp`` with the
sizes of a run profile (``plants.profile``, the quick one by default) and the plant as ``-S
sim.plant.<block>.<field>=<value>`` overrides, and summarises the experiments' own outputs:

* reports/metrics/plants.json — per plant the drawn values, the headroom (ORACLE vs PHY in the same
  closed loop, and the twin-fidelity loop), PHY, the best model-less controller and every learned
  one (mean, median, outcome counts, Holm-adjusted p against PHY), whether the learned
  controllers' advantage holds where the headroom exists, and what system_id recovered;
* reports/figures/plants.png — Extreme and Easy e_mean per plant and controller;
* :func:`results_section` — the RESULTS.md section (markdown), for the report to include.

    python -m robot.cli.plants                     # the plan: each plant's -S overrides
    python -m robot.cli.plants --run               # run every plant, then summarise
    python -m robot.cli.plants --queue             # queue them (dvc queue start -j N runs them)
    python -m robot.cli.plants --summarise SWEEP   # summarise a sweep's experiments

docs/plants.md has the ranges, the criteria and the cost.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from robot.config import ParamsError, load_section
from robot.io import atomic_path, write_json_atomic
from robot.profiles import overrides

if TYPE_CHECKING:
    from robot.params import Params

SUMMARY = "reports/metrics/plants.json"
FIGURE = "reports/figures/plants.png"
RESULT_FILES = {  # what the summary reads from each experiment's commit
    "params": "params.yaml",
    "tracking": "reports/metrics/tracking.json",
    "fidelity": "reports/metrics/twin_fidelity.json",
    "system_id": "reports/metrics/system_id.json",
    "jacobian_audit": "reports/metrics/jacobian_audit.json",
    "one_step": "reports/metrics/one_step.json",
}
TRAIN_METRICS = "reports/metrics/train/{mode}.json"
HARD, EASY = "extreme", "easy"
METRIC = "e_mean_mm"


@dataclass(frozen=True)
class PlantsConfig:
    """The ``plants`` section of params.yaml (docs/plants.md)."""

    k: int  # plants drawn
    seed: int  # of the Latin hypercube
    include_default: bool  # also run the default plant (same sizes): the sweep's reference point
    profile: str  # profiles/<name>.yaml: the sizes of every plant's run
    name_prefix: str  # experiment names: <prefix>-<sweep>-p<i>
    ranges: dict[str, list[float]]  # sim.plant "block.field": [low, high], drawn uniformly
    significant_digits: int  # drawn values rounded to this many digits (readable -S overrides)
    fixed_servo_lag: bool  # every session of a plant runs with its drawn servo lag (collect.servo_tau_s: [])
    headroom_ratio: float  # headroom exists: ORACLE's Extreme mean <= this x PHY's (same loop)
    advantage_ratio: float  # learned advantage: best learned Extreme mean <= this x PHY's ...
    alpha: float  # ... with Holm-adjusted p below this ...
    easy_tolerance_mm: float  # ... and its Easy mean within this of PHY's

    def validate(self, name: str = "plants") -> None:
        if self.k < 1:
            raise ParamsError(f"{name}.k: needs at least one plant")
        if self.significant_digits < 2:
            raise ParamsError(f"{name}.significant_digits: needs >= 2")
        for key, rng in self.ranges.items():
            if key.count(".") != 1:
                raise ParamsError(f"{name}.ranges.{key}: must be 'block.field' of sim.plant")
            if len(rng) != 2 or not rng[0] < rng[1]:
                raise ParamsError(f"{name}.ranges.{key}: needs [low, high] with low < high")
        for key in ("headroom_ratio", "advantage_ratio", "alpha"):
            if not 0 < getattr(self, key) <= 1:
                raise ParamsError(f"{name}.{key}: must lie in (0, 1]")
        if self.easy_tolerance_mm < 0:
            raise ParamsError(f"{name}.easy_tolerance_mm: must be >= 0")


def plants_config(params: dict[str, Any]) -> PlantsConfig:
    """``plants`` from params; each range must name a numeric field of ``sim.plant``."""
    cfg = load_section(PlantsConfig, "plants", params)
    plant = params["sim"]["plant"]
    for key in cfg.ranges:
        block, field = key.split(".")
        value = plant.get(block, {}).get(field) if isinstance(plant.get(block), dict) else None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParamsError(f"plants.ranges.{key}: not a numeric field of sim.plant")
    return cfg


# --------------------------------------------------------------------------- the plan


def draw_plants(cfg: PlantsConfig, default: dict[str, Any]) -> list[dict[str, float]]:
    """K plants as {"block.field": value}: a seeded Latin hypercube over ``cfg.ranges`` (sorted keys),
    the default plant first when ``include_default``. ``default`` is params' ``sim.plant`` as read (the raw tree)."""
    from scipy.stats import qmc  # scipy: loaded where the plants are drawn

    keys = sorted(cfg.ranges)
    lo = np.array([cfg.ranges[k][0] for k in keys])
    hi = np.array([cfg.ranges[k][1] for k in keys])
    unit = qmc.LatinHypercube(d=len(keys), seed=cfg.seed).random(cfg.k)
    drawn = [{k: _round(float(v), cfg.significant_digits) for k, v in zip(keys, lo + row * (hi - lo))}
             for row in unit]
    if cfg.include_default:
        drawn.insert(0, {k: float(default[k.split(".")[0]][k.split(".")[1]]) for k in keys})
    return drawn


def _round(v: float, digits: int) -> float:
    return float(f"{v:.{digits}g}")


def plant_overrides(values: dict[str, float], cfg: PlantsConfig, root: Path) -> list[str]:
    """The ``-S`` overrides of one plant's run: the sizes profile, its plant, and the session servo lag."""
    sizes = [o for o in overrides(cfg.profile, root) if not o.startswith("profile=")]
    out = [f"profile=plants-{cfg.profile}", *sizes, *(f"sim.plant.{k}={v!r}" for k, v in values.items())]
    if cfg.fixed_servo_lag:
        out.append("collect.servo_tau_s=[]")
    return out


def sweep_names(cfg: PlantsConfig, sweep: str) -> list[str]:
    n = cfg.k + int(cfg.include_default)
    return [f"{cfg.name_prefix}-{sweep}-p{i}" for i in range(n)]


# --------------------------------------------------------------------------- running


def _dvc(*args: str) -> list[str]:
    """The dvc executable beside this interpreter (a venv's), else the one on PATH."""
    here = Path(sys.executable).parent / "dvc"
    return [str(here) if here.exists() else "dvc", *args]


def run_sweep(root: Path, p: Params, sweep: str, queue: bool = False,
              progress: Any = None) -> list[dict[str, Any]]:
    """Run (or queue) every plant of the plan (``p.plants``) as a DVC experiment; returns one record per
    plant. Each plant is ``-S`` overrides of the raw tree (``p.raw``: what DVC sets). A plant whose
    experiment exists already (a sweep run again under its id after an interruption) is kept, not
    rerun, and its record says ``resumed``."""
    cfg = p.plants
    progress = progress or (lambda msg: print(msg, flush=True))
    records = []
    for name, values in zip(sweep_names(cfg, sweep), draw_plants(cfg, p.raw["sim"]["plant"])):
        done = experiment_commit(root, name)
        if done is not None:
            progress(f"plants: {name} ran already (experiment {done[:10]}): kept, not rerun")
            records.append({"name": name, "values": values, "returncode": 0, "wall_s": None, "queued": False,
                            "resumed": True})
            continue
        ov = plant_overrides(values, cfg, root)
        cmd = _dvc("exp", "run", "--queue" if queue else "--temp", "-n", name, *[a for o in ov for a in ("-S", o)])
        progress(f"plants: {name}: {', '.join(f'{k}={v:g}' for k, v in values.items())}")
        t0 = time.perf_counter()
        res = subprocess.run(cmd, cwd=root)  # DVC's own stage-by-stage output is the progress
        wall = time.perf_counter() - t0
        if res.returncode != 0:
            progress(f"plants: {name} failed (exit {res.returncode}); the summary marks it missing")
        records.append({"name": name, "values": values, "returncode": res.returncode, "wall_s": wall,
                        "queued": queue})
        progress(f"plants: {name} {'queued' if queue else 'done'} in {wall:.0f} s")
    return records


def experiment_commit(root: Path, name: str) -> str | None:
    """The commit of experiment ``name`` (refs/exps/…/<name>), or None when there is none."""
    out = subprocess.run(["git", "for-each-ref", "--format=%(refname) %(objectname)", "refs/exps"],
                         cwd=root, capture_output=True, text=True, check=True).stdout
    hits = [line.split()[1] for line in out.splitlines() if line.split()[0].endswith(f"/{name}")]
    return hits[-1] if hits else None


def read_experiment(root: Path, commit: str) -> dict[str, Any]:
    """The result files of one experiment's commit (None where it has no such file)."""
    out: dict[str, Any] = {key: _show(root, commit, path) for key, path in RESULT_FILES.items()}
    modes = ((out["params"] or {}).get("train") or {}).get("modes") or []
    out["train"] = {m: _show(root, commit, TRAIN_METRICS.format(mode=m)) for m in modes}
    return out


def _show(root: Path, commit: str, path: str) -> Any:
    """One file of a commit, parsed (YAML or JSON), or None where the commit has no such file."""
    res = subprocess.run(["git", "show", f"{commit}:{path}"], cwd=root, capture_output=True, text=True)
    if res.returncode != 0:
        return None
    return yaml.safe_load(res.stdout) if path.endswith(".yaml") else json.loads(res.stdout)


def sweep_experiments(root: Path, sweep: str, prefix: str) -> list[str]:
    """Names of the experiments of ``sweep`` (``<prefix>-<sweep>-p<i>``), in plant order."""
    out = subprocess.run(["git", "for-each-ref", "--format=%(refname:lstrip=-1)", "refs/exps"],
                         cwd=root, capture_output=True, text=True, check=True).stdout.split()
    stem = f"{prefix}-{sweep}-p"
    found = {n for n in out if n.startswith(stem) and n[len(stem):].isdigit()}
    return sorted(found, key=lambda n: int(n[len(stem):]))


# --------------------------------------------------------------------------- the summary


def controller_roles(controllers: dict[str, dict[str, Any]]) -> dict[str, str]:
    """label -> phy | oracle | model_less | learned, from ``evaluate.controllers`` of the experiment."""
    roles = {}
    for label, spec in controllers.items():
        if spec.get("reference"):
            roles[label] = "oracle"
        elif spec.get("model") is not None:
            roles[label] = "learned"
        elif spec.get("jacobian") == "phy":
            roles[label] = "phy"
        else:
            roles[label] = "model_less"
    return roles


def _counts(entry: dict[str, Any]) -> dict[str, int]:
    """Outcome counts of one controller at one level: every {count, n} entry, and the failed runs."""
    out = {k: int(v["count"]) for k, v in entry.items() if isinstance(v, dict) and {"count", "n"} <= set(v)}
    if isinstance(entry.get("failed"), dict) and "n" in entry["failed"]:
        out["failed"] = int(round(entry["failed"]["mean"] * entry["failed"]["n"]))
    return out


def _level_row(tracking: dict[str, Any], level: str, label: str, phy: str | None) -> dict[str, Any] | None:
    entry = tracking.get(level, {}).get(label)
    if not entry or METRIC not in entry:
        return None
    m = entry[METRIC]
    row = {"mean": m["mean"], "median": m["median"], "n": m["n"], "counts": _counts(entry)}
    pair = tracking.get("paired", {}).get(level, {}).get(f"{label}_vs_{phy}", {}).get(METRIC) if phy else None
    if pair:
        row.update(p_holm=pair.get("p_holm"), median_diff_vs_phy=pair.get("median_diff"))
    return row


def _fidelity_headroom(fidelity: dict[str, Any] | None) -> dict[str, Any] | None:
    head = (fidelity or {}).get("headroom")
    if not isinstance(head, dict):
        return None
    return {lv: {j: head[lv][j]["e_mean_mm"] for j in ("phy", "oracle")} for lv in (EASY, HARD) if lv in head}


def diagnostics(results: dict[str, Any]) -> dict[str, Any]:
    """Why a controller wins or loses on this plant, from the pipeline's own tools (issue 27 item 4):
    each controller's Jacobian against the plant's oracle at states of each level (jacobian_audit),
    each model's one-step node error per level, and how each mode's training stopped."""
    audit = results.get("jacobian_audit") or {}
    keys = ("cosine_mean", "cosine_median", "scale_mean", "n_sign_flip", "n_states")
    jac = {lv: {c: {k: row.get(k) for k in keys} for c, row in audit[lv].items() if isinstance(row, dict)}
           for lv in ("easy", "medium", "extreme") if isinstance(audit.get(lv), dict)}
    one_step = results.get("one_step") if isinstance(results.get("one_step"), dict) else None
    train = {m: {k: t.get(k) for k in ("epochs", "best_epoch", "stop_reason")}
             for m, t in (results.get("train") or {}).items() if isinstance(t, dict)}
    return {"jacobian_audit": jac or None, "one_step_node_error_mm": one_step, "train": train or None}


def _system_id_recovery(sysid: dict[str, Any] | None, values: dict[str, float]) -> dict[str, Any] | None:
    """What system_id said about each drawn parameter it fitted: value ± sd against the plant's truth."""
    if not isinstance(sysid, dict) or "fitted" not in sysid:
        return None
    rec: dict[str, Any] = {"verdict": sysid.get("verdict"), "parameters": {}}
    for name, truth in values.items():
        f = sysid["fitted"].get(name)
        if f is None:
            why = (sysid.get("not_identifiable") or {}).get(name, {}).get("reason", "not among system_id.parameters")
            rec["parameters"][name] = {"truth": truth, "fitted": False, "reason": why}
            continue
        err = f["value"] - truth
        rec["parameters"][name] = {"truth": truth, "fitted": True, "value": f["value"], "sd": f["sd"],
                                   "rel_error": err / truth if truth else None,
                                   "covered_2sd": bool(abs(err) <= 2.0 * f["sd"]),
                                   "well_determined": f.get("well_determined")}
    return rec


def summarise_plant(name: str, values: dict[str, float], results: dict[str, Any], cfg: PlantsConfig
                    ) -> dict[str, Any]:
    """One plant's line of the summary, from its experiment's result files (``read_experiment``)."""
    rec: dict[str, Any] = {"name": name, "values": values}
    tracking, params = results.get("tracking"), results.get("params")
    if not tracking or not params:
        return {**rec, "status": "missing", "missing": [k for k in ("tracking", "params") if not results.get(k)]}
    roles = controller_roles(params["evaluate"]["controllers"])
    phy = next((c for c, r in roles.items() if r == "phy"), None)
    rows = {c: {"role": r, **{lv: _level_row(tracking, lv, c, phy if c != phy else None) for lv in (EASY, HARD)}}
            for c, r in roles.items()}
    rows = {c: r for c, r in rows.items() if r[HARD] is not None}
    rec.update(status="ok", controllers=rows, phy=phy,
               fidelity_headroom=_fidelity_headroom(results.get("fidelity")),
               system_id=_system_id_recovery(results.get("system_id"), values),
               diagnostics=diagnostics(results))
    best = {role: _best(rows, role) for role in ("learned", "model_less")}
    rec["best_learned"], rec["best_model_less"] = best["learned"], best["model_less"]
    rec["headroom"] = _loop_headroom(rows, phy, cfg)
    rec["advantage"] = _advantage(rows, phy, best["learned"], cfg)
    rec["verdict"] = _plant_verdict(rec["headroom"], rec["advantage"])
    return rec


def _best(rows: dict[str, Any], role: str) -> str | None:
    cands = [c for c, r in rows.items() if r["role"] == role]
    return min(cands, key=lambda c: rows[c][HARD]["mean"]) if cands else None


def _loop_headroom(rows: dict[str, Any], phy: str | None, cfg: PlantsConfig) -> dict[str, Any]:
    """ORACLE against PHY in the same closed loop on Extreme: the room a learned Jacobian has."""
    oracle = next((c for c, r in rows.items() if r["role"] == "oracle"), None)
    if phy not in rows or oracle is None:
        return {"exists": None, "reason": "no PHY or no ORACLE row"}
    p, o = rows[phy][HARD]["mean"], rows[oracle][HARD]["mean"]
    ratio = o / p if p > 0 else float("inf")
    return {"oracle": oracle, "phy_mean_mm": p, "oracle_mean_mm": o, "ratio": ratio,
            "exists": bool(ratio <= cfg.headroom_ratio)}


def _advantage(rows: dict[str, Any], phy: str | None, best: str | None, cfg: PlantsConfig) -> dict[str, Any]:
    """Issue 27's criterion for the best learned controller: Extreme mean <= advantage_ratio x PHY with
    Holm p < alpha, and Easy mean within easy_tolerance_mm of PHY's. ``failed`` names what did not hold."""
    if best is None or phy not in rows:
        return {"holds": None, "failed": ["no learned controller or no PHY row"]}
    b, p = rows[best], rows[phy]
    ratio = b[HARD]["mean"] / p[HARD]["mean"] if p[HARD]["mean"] > 0 else float("inf")
    p_holm = b[HARD].get("p_holm")
    easy_diff = b[EASY]["mean"] - p[EASY]["mean"] if b[EASY] and p[EASY] else None
    failed = []
    if ratio > cfg.advantage_ratio:
        failed.append(f"Extreme mean {ratio:.2f} x PHY > {cfg.advantage_ratio}")
    if p_holm is None or not p_holm < cfg.alpha:
        failed.append(f"Holm p {p_holm if p_holm is None else f'{p_holm:.3g}'} not < {cfg.alpha}")
    if easy_diff is None or easy_diff > cfg.easy_tolerance_mm:
        failed.append(f"Easy {easy_diff if easy_diff is None else f'{easy_diff:+.2f}'} mm vs PHY "
                      f"(tolerance +{cfg.easy_tolerance_mm})")
    return {"controller": best, "ratio_to_phy": ratio, "p_holm": p_holm, "easy_diff_mm": easy_diff,
            "holds": not failed, "failed": failed}


def _plant_verdict(headroom: dict[str, Any], advantage: dict[str, Any]) -> str:
    if headroom.get("exists") is None or advantage.get("holds") is None:
        return "not evaluated"
    if not headroom["exists"]:
        return "no headroom" + (" (learned advantage anyway)" if advantage["holds"] else "")
    return "advantage holds" if advantage["holds"] else "advantage fails"


def summarise(plants: list[dict[str, Any]], cfg: PlantsConfig, sweep: str) -> dict[str, Any]:
    """The sweep's summary (reports/metrics/plants.json) from the per-plant lines."""
    ok = [p for p in plants if p["status"] == "ok"]
    with_room = [p for p in ok if p["headroom"].get("exists")]
    holds = [p for p in with_room if p["advantage"].get("holds")]
    walls = [p["wall_s"] for p in plants if p.get("wall_s") is not None]
    return {
        "sweep": sweep,
        "profile": cfg.profile,
        "k": cfg.k,
        "include_default": cfg.include_default,
        "seed": cfg.seed,
        "ranges": cfg.ranges,
        "criteria": {"headroom_ratio": cfg.headroom_ratio, "advantage_ratio": cfg.advantage_ratio,
                     "alpha": cfg.alpha, "easy_tolerance_mm": cfg.easy_tolerance_mm, "metric": METRIC},
        "plants": plants,
        "counts": {"plants": len(plants), "evaluated": len(ok), "with_headroom": len(with_room),
                   "advantage_where_headroom": len(holds)},
        "advantage_holds_wherever_headroom": bool(with_room) and len(holds) == len(with_room),
        "not_holding": [p["name"] for p in with_room if not p["advantage"].get("holds")],
        "cost": {"wall_s_per_plant": walls, "wall_s_total": float(sum(walls)) if walls else None},
    }


def collect_sweep(root: Path, cfg: PlantsConfig, sweep: str, records: list[dict[str, Any]] | None = None
                  ) -> dict[str, Any]:
    """Read every experiment of ``sweep`` and summarise it. The plant's values come from the
    experiment's own params.yaml (what really ran), the run records add wall time and exit status."""
    by_name = {r["name"]: r for r in records or []}
    names = sorted(set(sweep_experiments(root, sweep, cfg.name_prefix)) | set(by_name),
                   key=lambda n: int(n.rsplit("-p", 1)[1]))
    plants = []
    for name in names:
        commit = experiment_commit(root, name)
        run = by_name.get(name, {})
        if commit is None:
            plants.append({"name": name, "values": run.get("values"), "status": "missing",
                           "missing": ["experiment"], "returncode": run.get("returncode"), "wall_s": run.get("wall_s")})
            continue
        results = read_experiment(root, commit)
        plant = (results.get("params") or {}).get("sim", {}).get("plant", {})
        values = {k: float(plant[k.split(".")[0]][k.split(".")[1]]) for k in sorted(cfg.ranges)} if plant else {}
        line = summarise_plant(name, values, results, cfg)
        line.update(commit=commit, returncode=run.get("returncode"), wall_s=run.get("wall_s"))
        plants.append(line)
    return summarise(plants, cfg, sweep)


def write_summary(summary: dict[str, Any], root: Path) -> None:
    write_json_atomic(root / SUMMARY, summary)
    plants_figure(summary, root / FIGURE)


def plants_figure(summary: dict[str, Any], path: Path) -> None:
    """Extreme and Easy e_mean per plant: PHY, ORACLE, the best model-less and every learned controller."""
    import matplotlib  # matplotlib: loaded where the figure is drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after the backend is chosen

    ok = [p for p in summary["plants"] if p["status"] == "ok"]
    labels = sorted({c for p in ok for c in p["controllers"]
                     if p["controllers"][c]["role"] in ("phy", "oracle", "learned") or c == p["best_model_less"]},
                    key=lambda c: ({"phy": 0, "oracle": 1, "model_less": 2, "learned": 3}
                                   [next(p["controllers"][c]["role"] for p in ok if c in p["controllers"])], c))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=False)
    width = 0.8 / max(len(labels), 1)
    for ax, level in zip(axes, (HARD, EASY)):
        for j, c in enumerate(labels):
            xs = [i + (j - (len(labels) - 1) / 2) * width for i, p in enumerate(ok) if c in p["controllers"]]
            rows = [p["controllers"][c][level] for p in ok if c in p["controllers"]]
            ax.bar(xs, [r["mean"] if r else np.nan for r in rows], width, label=c)
            ax.plot(xs, [r["median"] if r else np.nan for r in rows], "k.", ms=3)
        ax.set_xticks(range(len(ok)), [p["name"].rsplit("-", 1)[1] + ("*" if p["headroom"].get("exists") else "")
                                       for p in ok])
        ax.set_yscale("log")
        ax.set_title(f"{level}: {METRIC} mean (bar), median (dot); * headroom", fontsize=9)
        ax.set_xlabel("plant")
    axes[0].set_ylabel("e_mean (mm)")
    axes[0].legend(fontsize=7, ncol=2)
    if not ok:
        axes[0].text(0.5, 0.5, "no evaluated plant", ha="center", transform=axes[0].transAxes)
    fig.suptitle(f"Plant sweep {summary['sweep']} (profile {summary['profile']}, {len(ok)} plants)", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=150, format="png")
    plt.close(fig)


# --------------------------------------------------------------------------- RESULTS.md


def _mm(row: dict[str, Any] | None) -> str:
    return "—" if not row else f"{row['mean']:.2f} ({row['median']:.2f})"


def _p(v: float | None) -> str:
    return "—" if v is None else f"{v:.3g}"


def results_section(summary: dict[str, Any], figure: str = "figures/plants.png") -> str:
    """The RESULTS.md section of a plant sweep (markdown, from plants.json alone).

    Per plant: the drawn values, the headroom (ORACLE vs PHY in the same loop), PHY, the best
    model-less and the best learned controller with its Holm-adjusted p, then every learned
    controller with its outcome counts, and the sweep's verdict naming each plant where it fails.
    """
    c = summary["criteria"]
    lines = [f"## Plant sweep `{summary['sweep']}`", "",
             f"{summary['counts']['plants']} plants (profile `{summary['profile']}`, Latin hypercube seed "
             f"{summary['seed']}; ranges: " + "; ".join(f"{k} {lo:g}–{hi:g}" for k, (lo, hi) in summary["ranges"].items())
             + "). Extreme/Easy e_mean in mm as mean (median) over targets × seeds; p: paired Wilcoxon against PHY, "
             f"Holm-adjusted within the plant's level. Headroom: ORACLE ≤ {c['headroom_ratio']} × PHY on Extreme in "
             f"the same loop. Advantage: best learned ≤ {c['advantage_ratio']} × PHY on Extreme with p < {c['alpha']} "
             f"and Easy within +{c['easy_tolerance_mm']} mm of PHY.", "",
             "| plant | drawn | ORACLE / PHY (Extreme) | PHY Extreme | best model-less | best learned Extreme "
             "| × PHY | p (Holm) | Easy Δ vs PHY (mm) | verdict |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for p in summary["plants"]:
        drawn = ", ".join(f"{k.split('.')[-1]}={v:.3g}" for k, v in (p.get("values") or {}).items())
        if p["status"] != "ok":
            lines.append(f"| {p['name']} | {drawn} | — | — | — | — | — | — | — | {p['status']} |")
            continue
        rows, h, a = p["controllers"], p["headroom"], p["advantage"]
        ml, bl = p["best_model_less"], p["best_learned"]
        lines.append(
            f"| {p['name']} | {drawn} | {h.get('ratio', float('nan')):.2f} | {_mm(rows[p['phy']][HARD])} "
            f"| {ml + ' ' + _mm(rows[ml][HARD]) if ml else '—'} | {bl + ' ' + _mm(rows[bl][HARD]) if bl else '—'} "
            f"| {a.get('ratio_to_phy', float('nan')):.2f} | {_p(a.get('p_holm'))} "
            f"| {'—' if a.get('easy_diff_mm') is None else format(a['easy_diff_mm'], '+.2f')} | {p['verdict']} |")
    lines += ["", *_learned_table(summary), "", *_diagnostics_table(summary), "", *_verdict_lines(summary), "",
              f"![Plant sweep]({figure})", ""]
    return "\n".join(lines)


def _learned_table(summary: dict[str, Any]) -> list[str]:
    ok = [p for p in summary["plants"] if p["status"] == "ok"]
    learned = sorted({c for p in ok for c, r in p["controllers"].items() if r["role"] == "learned"})
    if not learned:
        return ["No learned controller was evaluated."]
    out = ["Every learned controller, Extreme: mean (median), Holm p vs PHY, never converged / n.", "",
           "| plant | " + " | ".join(learned) + " |", "|---|" + "---|" * len(learned)]
    for p in ok:
        cells = []
        for c in learned:
            r = p["controllers"].get(c, {}).get(HARD)
            cells.append("—" if not r else f"{_mm(r)}, p {_p(r.get('p_holm'))}, "
                         f"{r['counts'].get('never_converged', '?')}/{r['n']}")
        out.append(f"| {p['name']} | " + " | ".join(cells) + " |")
    return out


def _diagnostics_table(summary: dict[str, Any]) -> list[str]:
    """Per plant, the tools that say why: Jacobian cosine to the oracle on Extreme, one-step error, training."""
    out = ["Why (Extreme): Jacobian column cosine to the plant's oracle (PHY / best learned, jacobian_audit), "
           "one-step node error in mm per trained model, and how training stopped (epochs, reason).", "",
           "| plant | cosine PHY | cosine best learned | one-step error | training |", "|---|---|---|---|---|"]
    for p in summary["plants"]:
        if p["status"] != "ok":
            continue
        d = p.get("diagnostics") or {}
        jac = (d.get("jacobian_audit") or {}).get(HARD, {})

        def cos(c: str | None, jac: dict[str, Any] = jac) -> str:
            v = (jac.get(c) or {}).get("cosine_mean") if c else None
            return "—" if v is None else f"{v:.2f}"

        one = d.get("one_step_node_error_mm") or {}
        steps = ", ".join(f"{m} {v[HARD]:.2f}" for m, v in one.items() if isinstance(v, dict) and HARD in v) or "—"
        train = ", ".join(f"{m} {t['epochs']} ({t['stop_reason']})" for m, t in (d.get("train") or {}).items()) or "—"
        out.append(f"| {p['name']} | {cos(p['phy'])} | {p['best_learned'] or '—'} {cos(p['best_learned'])} "
                   f"| {steps} | {train} |")
    return out


def _verdict_lines(summary: dict[str, Any]) -> list[str]:
    n = summary["counts"]
    out = [f"**Verdict:** headroom on {n['with_headroom']} of {n['evaluated']} evaluated plants; the learned "
           f"advantage holds on {n['advantage_where_headroom']} of them."]
    for p in summary["plants"]:
        if p["status"] == "ok" and p["headroom"].get("exists") and not p["advantage"].get("holds"):
            out.append(f"- {p['name']}: {p['advantage'].get('controller')} — " + "; ".join(p["advantage"]["failed"]))
    return out

