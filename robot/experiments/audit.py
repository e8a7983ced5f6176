"""Jacobian audit: every controller's Jacobian against the twin plant's oracle (issue 12, SPEC §6–§7).

Why a controller wins or loses on the twin is visible in its Jacobian: the DLS loop only
converges where J points the way the plant moves. Per difficulty level, at ``n_states``
configurations from the level's target sampler, each controller's J (through its own
:class:`~robot.control.sources.JacobianSource`, the same object the controller uses) is compared
with the oracle, the central-difference Jacobian of the plant's memoryless map
(:func:`robot.sim.fidelity.oracle_jacobian`):

* ``cosine_mean``: mean over states and columns (racks) of cos(J_col, J_oracle,col);
* ``rel_error_mean``: mean of ‖J − J_oracle‖_F / ‖J_oracle‖_F;
* ``scale_mean``: mean of ‖J_col‖ / ‖J_oracle,col‖ (1: the right magnitude);
* ``sign_flip_cosine``: ``cosine_mean`` over the states where J_phy points the loop the wrong
  way (J_oracle J_phy⁺ has an eigenvalue with negative real part, as in the twin-fidelity
  report); None where a level has none (``n_sign_flip`` says how many);
* ``per_segment``: cosine and scale per segment (mean of its two racks' columns).

Two sets of states:

* **at rest** (:func:`audit`): fresh targets of each level, vision = the plant's true node poses
  at q, Δq_hist drawn uniformly in ±``hist_mm`` per rack (0: at rest, the converging end of a
  tracking run). An online estimate (MODEL_LESS, PHY-KF) is reset there and has seen no motion:
  it answers with what it holds before any evidence (no separate clean excitation);
* **visited** (:func:`audit_visited`, issue 24): the states along the evaluation's own tracking
  episodes on the twin, with the J each controller's step actually used (after any fallback),
  recorded every ``visited_stride`` steps by the evaluate items (:data:`VISITED_FILE` beside
  episodes.parquet); the oracle is taken at the command that J was computed at, on the twin of
  the episode's seed. This is where an online estimate is measured as it runs.

The twin only: on bench data there is no oracle.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any

import numpy as np

from robot.config import ParamsError, RobotConfig, load_section
from robot.experiments.registry import JACOBIANS, control_with_actuation, controller_specs
from robot.io import atomic_path
from robot.kinematics import Geometry, RackBounds, global_jacobian, position_rows
from robot.kinematics.difficulty import LEVELS, DifficultyConfig, sample_targets
from robot.sim.fidelity import column_cosines, has_negative_eig, oracle_jacobian

if TYPE_CHECKING:  # the sources import torch: loaded where used (robot/params.py imports AuditConfig)
    from robot.control.sources import JacobianSource
    from robot.params import Params


@dataclass(frozen=True)
class AuditConfig:
    """``jacobian_audit`` in params.yaml."""

    seed: int
    n_states: int  # per level (≥ 200 for the numbers)
    hist_mm: float  # Δq_hist uniform in ±hist_mm per rack at each state (0: at rest)
    visited_stride: int  # evaluate items record the J each controller used every this many steps

    def validate(self, name: str = "jacobian_audit") -> None:
        if self.n_states < 1 or self.hist_mm < 0 or self.visited_stride < 1:
            raise ParamsError(f"{name}: n_states >= 1, hist_mm >= 0, visited_stride >= 1")


def audit_config(params: dict[str, Any]) -> AuditConfig:
    return load_section(AuditConfig, "jacobian_audit", params)


def _scales(j: np.ndarray, j_or: np.ndarray) -> np.ndarray:
    return np.linalg.norm(j, axis=0) / np.maximum(np.linalg.norm(j_or, axis=0), 1e-12)


def _summary(cos: np.ndarray, rel: np.ndarray, scale: np.ndarray, flip: np.ndarray) -> dict[str, Any]:
    """cos, scale (S, 2N), rel (S,), flip (S,) bool → the audit block of one controller and level."""
    n = cos.shape[1] // 2
    seg_cos = cos.reshape(cos.shape[0], n, 2).mean(-1).mean(0)
    seg_scale = scale.reshape(scale.shape[0], n, 2).mean(-1).mean(0)
    return {
        "cosine_mean": float(cos.mean()),
        "cosine_median": float(np.median(cos.mean(1))),
        "rel_error_mean": float(rel.mean()),
        "scale_mean": float(scale.mean()),
        "sign_flip_cosine": float(cos[flip].mean()) if flip.any() else None,
        "n_sign_flip": int(flip.sum()),
        "n_states": int(cos.shape[0]),
        "per_segment": {"cosine": [float(v) for v in seg_cos], "scale": [float(v) for v in seg_scale]},
    }


def audit(
    plant: Any, robot: RobotConfig, dcfg: DifficultyConfig, cfg: AuditConfig, oracle_step_mm: float,
    sources: dict[str, JacobianSource],
) -> tuple[dict[str, Any], dict[str, Any]]:
    """({level: {label: block}}, per-state cosines for the figure) for the given sources."""
    from robot.control.sources import JacobianState  # robot.control.sources imports torch: loaded where used

    geom, bounds = Geometry.from_config(robot), RackBounds.from_config(robot)
    rows = position_rows(geom.n_segments)
    rng = np.random.default_rng(cfg.seed)
    report: dict[str, Any] = {}
    extra: dict[str, Any] = {}
    for level in LEVELS:
        qs = sample_targets(rng, level, cfg.n_states, geom, bounds, dcfg)
        acc: dict[str, dict[str, list]] = {k: {"cos": [], "rel": [], "scale": []} for k in sources}
        flips = []
        for q in qs:
            poses = plant.static_poses(q)
            j_or = oracle_jacobian(plant, q, oracle_step_mm)[rows]
            j_phy = global_jacobian(q, geom)[rows]
            flips.append(has_negative_eig(j_or, j_phy))
            dq_hist = rng.uniform(-cfg.hist_mm, cfg.hist_mm, q.shape) if cfg.hist_mm > 0 else np.zeros_like(q)
            st = JacobianState(q, q - dq_hist, poses, j_phy, geom)
            for label, src in sources.items():
                src.reset(q)  # an online estimate has seen no motion here: what it holds at rest
                j = j_phy if src.is_phy else src.jacobian(st).j
                a = acc[label]
                a["cos"].append(column_cosines(j_or, j))
                a["rel"].append(np.linalg.norm(j - j_or) / max(np.linalg.norm(j_or), 1e-12))
                a["scale"].append(_scales(j, j_or))
        flip = np.asarray(flips)
        report[level] = {
            label: _summary(np.asarray(a["cos"]), np.asarray(a["rel"]), np.asarray(a["scale"]), flip)
            for label, a in acc.items()
        }
        extra[level] = {label: np.asarray(a["cos"]).mean(1) for label, a in acc.items()}
    return report, extra


def controller_entries(p: Params) -> dict[str, dict[str, Any]]:
    """``p.evaluate.controllers`` (the registry's specs) as label → {model, jacobian, kind, fusion,
    reference}, in params order."""
    return {k: {"model": s.model, "jacobian": s.jacobian, "kind": s.kind, "fusion": s.fusion,
                "reference": s.reference} for k, s in controller_specs(p).items()}


def audit_sources(p: Params, plant: Any, models_dir: Path) -> dict[str, JacobianSource]:
    """Each controller's Jacobian source, built as the evaluation builds it (``p.control``, the registry's
    kind and fusion; the plant for ORACLE)."""
    import torch  # the sources and the models are torch's: loaded where the audit builds them

    from robot.control.sources import build_source  # torch, as above
    from robot.model.io import load_model

    cc = control_with_actuation(p)
    torch.set_num_threads(cc.threads)  # as in the control loop (a shared machine: no oversubscription)
    geom = Geometry.from_config(p.robot)
    bench = SimpleNamespace(plant=plant, oracle_jacobian=lambda q, step_mm: oracle_jacobian(plant, q, step_mm))
    out: dict[str, JacobianSource] = {}
    models: dict[str, Any] = {}
    for label, e in controller_entries(p).items():
        model = None
        if e["model"] is not None and JACOBIANS[e["jacobian"]].needs_model:
            path = models_dir / e["model"] / "model.pt"
            if not path.exists():
                raise FileNotFoundError(f"{path}: no trained model for controller {label}")
            if e["model"] not in models:
                models[e["model"]] = load_model(path)
            model = models[e["model"]]
        out[label] = build_source(e["jacobian"], cc, geom, model=model, kind=e["kind"], fusion=e["fusion"],
                                  bench=bench)
    return out


def figure(report: dict[str, Any], extra: dict[str, Any], path: str,
           visited_extra: dict[str, Any] | None = None) -> None:
    """Per level: the distribution of each controller's state-mean column cosine (PNG); a second row
    for the states the tracking episodes visited where there are any."""
    import matplotlib  # matplotlib: loaded where the figure is drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after the backend is chosen

    rows = [("at rest", extra, report)]
    if visited_extra and any(visited_extra.values()):
        rows.append(("visited", visited_extra, report.get("visited") or {}))
    levels = [lv for lv in LEVELS if lv in extra]
    ncol = max(1, len(levels))
    fig, axes = plt.subplots(len(rows), ncol, figsize=(4.6 * ncol, 3.8 * len(rows)), squeeze=False)
    for r, (where, ex, rep) in enumerate(rows):
        for ax, lv in zip(axes[r], levels):
            labels = list(ex.get(lv) or {})
            if not labels:
                ax.set_axis_off()
                continue
            ax.boxplot([ex[lv][k] for k in labels], showfliers=False)
            ax.set_xticks(range(1, len(labels) + 1), labels, rotation=35, ha="right", fontsize=8)
            for i, k in enumerate(labels, start=1):
                ax.text(i, 1.02, f"{rep[lv][k]['scale_mean']:.2f}", ha="center", fontsize=7,
                        transform=ax.get_xaxis_transform())
            ax.axhline(1.0, color="grey", lw=0.6)
            ax.set_ylabel("column cosine vs oracle (state mean)")
            ax.set_title(f"{lv}, {where} (numbers: scale vs oracle)", fontsize=9, pad=14)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# --------------------------------------------------------------------------- the states the controllers visit

VISITED_FILE = "jacobians.npz"  # beside an evaluate item's episodes.parquet (tracking)
VISITED_KEYS = ("key", "level", "seed", "target", "step", "q", "j")


def visited_record(episodes: list[Any], stride: int) -> dict[str, np.ndarray]:
    """Every ``stride``-th step's J of each episode (rows where the step had one, i.e. not a hold):
    ``key``/``level`` (str), ``seed``/``target``/``step`` (int), ``q`` (M, 2N) the command J was
    computed at (row r's J comes from the step at q_cmd[r − 1]) and ``j`` (M, 2N, 2N)."""
    cols: dict[str, list[Any]] = {k: [] for k in VISITED_KEYS}
    for ep in episodes:
        jac = getattr(ep, "jacobian", None)
        if jac is None:
            continue
        missing = [k for k in ("key", "level", "seed", "target") if k not in ep.meta]
        if missing:  # a record without them cannot be matched to its target: never a made-up "" or 0
            raise ValueError(f"visited_record: an episode's meta lacks {missing} (tracking episodes carry "
                             f"key, level, seed and target; meta has {sorted(ep.meta)})")
        rows = np.arange(stride, jac.shape[0], stride)
        rows = rows[np.isfinite(jac[rows]).all(axis=(1, 2))]
        for r in rows:
            cols["key"].append(str(ep.meta["key"]))
            cols["level"].append(str(ep.meta["level"]))
            cols["seed"].append(int(ep.meta["seed"]))
            cols["target"].append(int(ep.meta["target"]))
            cols["step"].append(int(r))
            cols["q"].append(ep.q_cmd[r - 1])
            cols["j"].append(jac[r])
    m = episodes[0].q_cmd.shape[1] if episodes else 0
    out = {k: np.asarray(v) for k, v in cols.items() if k not in ("q", "j")}
    out["q"] = np.asarray(cols["q"], dtype=np.float64).reshape(-1, m)
    out["j"] = np.asarray(cols["j"], dtype=np.float64).reshape(-1, m, m)
    out["key"], out["level"] = out["key"].astype(str), out["level"].astype(str)
    return out


def merge_visited(records: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """One record from several (tracking jobs), in order."""
    records = [r for r in records if r and len(r["step"])]
    if not records:
        return {}
    return {k: np.concatenate([r[k] for r in records]) for k in VISITED_KEYS}


def write_visited(path: Path, record: dict[str, np.ndarray]) -> None:
    """``record`` as an uncompressed .npz (no pickled objects), atomically."""
    with atomic_path(Path(path)) as tmp, open(tmp, "wb") as f:
        np.savez(f, **record)


def read_visited(path: Path) -> dict[str, np.ndarray]:
    """A ``jacobians.npz`` written by :func:`write_visited`."""
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in VISITED_KEYS}


def audit_visited(plant_for: Callable[[int], Any], robot: RobotConfig, oracle_step_mm: float,
                  records: dict[str, dict[str, np.ndarray]], levels: list[str]) -> tuple[dict[str, Any], dict[str, Any]]:
    """The audit on the states the controllers visited: per level and controller, each recorded J
    (the one the step used) against the oracle at the command it was computed at, on the plant of
    the episode's seed (``plant_for(seed)``: the twin the evaluation built for that job).
    ``sign_flip_cosine`` uses J_phy at the same state. Returns ({level: {label: block}}, cosines)."""
    geom = Geometry.from_config(robot)
    rows = position_rows(geom.n_segments)
    plants: dict[int, Any] = {}
    report: dict[str, Any] = {lv: {} for lv in levels}
    extra: dict[str, Any] = {lv: {} for lv in levels}
    for label, rec in records.items():
        for lv in levels:
            sel = np.flatnonzero(rec["level"] == lv)
            if sel.size == 0:
                continue
            cos, rel, scale, flip = [], [], [], []
            for i in sel:
                seed = int(rec["seed"][i])
                plant = plants.setdefault(seed, plant_for(seed))
                q, j = rec["q"][i], rec["j"][i]
                j_or = oracle_jacobian(plant, q, oracle_step_mm)[rows]
                cos.append(column_cosines(j_or, j))
                rel.append(np.linalg.norm(j - j_or) / max(np.linalg.norm(j_or), 1e-12))
                scale.append(_scales(j, j_or))
                flip.append(has_negative_eig(j_or, global_jacobian(q, geom)[rows]))
            block = _summary(np.asarray(cos), np.asarray(rel), np.asarray(scale), np.asarray(flip))
            block["n_episodes"] = int(len(set(rec["key"][sel].tolist())))
            report[lv][label] = block
            extra[lv][label] = np.asarray(cos).mean(1)
    return report, extra
