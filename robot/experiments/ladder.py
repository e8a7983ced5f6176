"""The loop ladder: from the twin's headroom loop to the evaluation loop, one difference at a time.

The headroom probe of ``twin_fidelity`` (:func:`robot.sim.fidelity.dls_run`: the memoryless plant,
true poses, no latency, plain DLS with W = I and a fixed λ) and the evaluation's tracking loop
(:mod:`robot.experiments.runner` + :class:`robot.control.ShapeController` on the full twin, camera
frames through vision) differ in many ways at once, so their results (e.g. the oracle's Extreme
e_mean) cannot be compared to find where the loop loses. The ladder runs the *same targets*
(:func:`robot.experiments.targets.tracking_targets`) with the same controllers:

* rung ``headroom``: :func:`robot.sim.fidelity.dls_run` itself on each target;
* rung ``eval_as_headroom``: the evaluation's own job (:func:`robot.experiments.evaluation._tracking_job`,
  the code the evaluate stage runs) on params set to the headroom's settings (plant dynamics off,
  a frame at every step with no latency, the truth observer, W = I, λ = the headroom's damping, no
  clipping, smoothing or compensation, params bounds, the paper's DLS) — it must match ``headroom``;
* every further rung restores one group of params keys to the live params' values (cumulative),
  so the last rung *is* the evaluation loop with the live params.

Each rung's params are a validated variant of the live typed params (:meth:`robot.params.Params.with_overrides`).

Output (``reports/metrics/loop_ladder.json``): per level, per rung, per controller — e_mean mean,
median, never converged, the worst run, and the runs ending with a rack at a bound, plus how many of
them end with the error rising. docs/control.md ("Where the loop loses") shows the table.
"""

from __future__ import annotations

import dataclasses
import functools
import multiprocessing as mp
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from robot.experiments.evaluation import _tracking_job, sim_bench
from robot.experiments.registry import controller_specs, spec_by_name
from robot.experiments.targets import tracking_targets
from robot.kinematics import Geometry, RackBounds
from robot.sim.fidelity import dls_run

if TYPE_CHECKING:
    from robot.params import Params

# how a rung's params are made: robot.params.with_overrides (the caller's; the root model is above this layer)

# One difference per rung: (name, what it restores to the live params, the dotted keys).
# ``eval_as_headroom`` sets every key below to the headroom's value (:func:`headroom_params`).
GROUPS: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("servo", "servo lag, rate limit, backlash, quantisation (E6)", ("sim.plant.actuators.enabled",)),
    ("plant_dynamics", "friction, near-neutral slip, hidden jam limits (E4, E5, E7)",
     ("sim.plant.friction.enabled", "sim.plant.neutral_slip.enabled", "sim.plant.limits.enabled")),
    ("camera_timing", "30 fps frames, 70 ms latency, jitter, drops (truth at capture, no compensation)",
     ("camera.fps", "camera.latency_ms", "sim.capture.drop_probability", "sim.capture.latency_jitter_ms")),
    ("latency_comp", "latency compensation", ("control.latency.enabled",)),
    ("e_clip", "per-node error clipping", ("control.dls.e_clip_mm",)),
    ("smoothing", "command smoothing", ("control.dls.smoothing",)),
    ("weights_damping", "Gaussian node weights and adaptive λ",
     ("control.dls.weight_floor", "control.dls.lambda_min", "control.dls.lambda_max")),
    ("gain", "gain schedule", ("control.dls.gain", "control.dls.gain_near")),
    ("bounds", "refitted bounds (data/calibration/bounds.json)", ("evaluate.bounds",)),
    ("vision", "camera frames through the vision path (unseen nodes: PCC chain)", ("evaluate.observation",)),
    ("fill", "the live fill of unseen nodes (control.safety.fill)", ("control.safety.fill",)),
    ("solver", "the live step solver (control.solver.kind)", ("control.solver.kind",)),
    ("trust", "the live trust region on the step (control.solver.trust.enabled)", ("control.solver.trust.enabled",)),
)
NO_CLIP_MM = 1.0e9  # "no error clipping": far beyond any node error


def get_key(p: Params, dotted: str) -> Any:
    """The typed value of a dotted params key (``"control.dls.gain"`` → ``p.control.dls.gain``)."""
    return functools.reduce(getattr, dotted.split("."), p)


def headroom_values(p: Params) -> dict[str, Any]:
    """Every ladder key at the headroom loop's setting (dotted key → value), from ``p.fidelity``."""
    h = p.fidelity
    return {
        "sim.plant.actuators.enabled": False, "sim.plant.friction.enabled": False,
        "sim.plant.neutral_slip.enabled": False, "sim.plant.limits.enabled": False,
        "camera.fps": float(p.bench.control_hz), "camera.latency_ms": 0.0,
        "sim.capture.drop_probability": 0.0, "sim.capture.latency_jitter_ms": 0.0,
        "control.latency.enabled": False, "control.dls.e_clip_mm": NO_CLIP_MM, "control.dls.smoothing": 0.0,
        "control.dls.weight_floor": 1.0, "control.dls.lambda_min": float(h.headroom.damping),
        "control.dls.lambda_max": 0.0, "control.dls.gain": 1.0, "control.dls.gain_near": 1.0,
        "evaluate.bounds": "params", "evaluate.observation": "truth", "control.solver.kind": "dls",
        "control.solver.trust.enabled": False,
        "control.safety.fill": "pcc",
        "control.oracle_step_mm": float(h.fd_step_mm), "evaluate.truth_noise_mm": 0.0,
    }


def headroom_params(p: Params) -> Params:
    """``p`` with every ladder key at the headroom loop's setting (:func:`headroom_values`)."""
    return p.with_overrides(headroom_values(p))


def rung_params(p: Params) -> list[tuple[str, str, Params]]:
    """(name, change, params) of every rung after ``headroom``: cumulative, the last = ``p`` in every
    group's keys."""
    values = headroom_values(p)
    out = [("eval_as_headroom", "evaluation loop with the headroom's settings", p.with_overrides(values))]
    for name, change, keys in GROUPS:
        values.update({k: get_key(p, k) for k in keys})
        out.append((name, change, p.with_overrides(values)))
    return out


# --------------------------------------------------------------------------- running


def _job(job: tuple[str, str, str, int, list[int], Params]) -> list[dict[str, Any]]:
    """One (rung, controller, level, seed) → per-target rows with the e(t) curve and final command."""
    rung, label, level, seed, indices, p = job
    if rung == "headroom":
        return _headroom_job(label, level, seed, indices, p)
    spec = spec_by_name(controller_specs(p), label)
    rows, frames, _jacobians = _tracking_job((spec, level, seed, indices, p, None))
    out = []
    for r, f in zip(rows, frames):
        qcols = [c for c in f.columns if c.startswith("q_") and c[-1] in "LR"]
        out.append({"rung": rung, "controller": label, "level": level, "key": r["key"],
                    "e": f["e_mm"].to_numpy(), "q_final": f[qcols].to_numpy()[-1]})
    return out


def _headroom_job(label: str, level: str, seed: int, indices: list[int], p: Params) -> list[dict]:
    """The twin_fidelity headroom loop (robot.sim.fidelity.dls_run) on the evaluation's targets."""
    tc = p.evaluate.tracking
    fc = p.fidelity
    fc = dataclasses.replace(fc, headroom=dataclasses.replace(fc.headroom, steps=tc.steps, start_q_mm=tc.start_q_mm))
    rc = p.robot
    bench = sim_bench(p, seed)
    targets = tracking_targets(level, seed, tc.per_seed()[seed], rc, shape_fn=bench.plant.static_poses,
                               difficulty_cfg=p.difficulty)
    jac = {"PHY": "phy", "ORACLE": "oracle"}[label.upper()]
    geom, bounds = Geometry.from_config(rc), RackBounds.from_config(rc)
    out = []
    for i in indices:
        t = targets[i]
        e, q = dls_run(bench.plant, geom, bounds, rc, t.positions.reshape(-1), jac, fc, return_q=True)
        out.append({"rung": "headroom", "controller": label, "level": level, "key": t.key, "e": e, "q_final": q})
    return out


def ladder_jobs(p: Params, levels: list[str], controllers: list[str], targets_per_level: int
                ) -> tuple[list[tuple], dict[str, str]]:
    """Every (rung, controller, level, seed) job, and the rungs whose params equal the previous
    rung's (e.g. a gain schedule the live params leave off): those are not rerun, they alias it.
    The targets are the evaluation's first ``targets_per_level`` of each level, spread over the
    seeds as the evaluation spreads them."""
    tc = p.evaluate.tracking
    take = _spread(targets_per_level, tc.per_seed())
    rungs = rung_params(p)
    aliases: dict[str, str] = {}
    runs = [("headroom", p)]
    for i, (name, _c, rp) in enumerate(rungs):
        if i > 0 and rp == rungs[i - 1][2]:  # the typed params compare section by section
            aliases[name] = aliases.get(rungs[i - 1][0], rungs[i - 1][0])
        else:
            runs.append((name, rp))
    jobs = [(name, label, lv, seed, list(range(k)), rp) for name, rp in runs for label in controllers
            for lv in levels for seed, k in take.items() if k > 0]
    return jobs, aliases


def _spread(n: int, per_seed: dict[int, int]) -> dict[int, int]:
    """n targets over the seeds in the evaluation's proportions (at most per_seed[s] each)."""
    total = sum(per_seed.values())
    n = min(n, total)
    take = {s: min(k, int(np.floor(n * k / total))) for s, k in per_seed.items()}
    for s in sorted(per_seed, key=lambda s: -per_seed[s]):
        if sum(take.values()) >= n:
            break
        if take[s] < per_seed[s]:
            take[s] += 1
    return take


def run_ladder(p: Params, levels: list[str], controllers: list[str], targets_per_level: int,
               workers: int, progress: Callable[[int, int], None] | None = None) -> list[dict[str, Any]]:
    """Per-target rows of every rung × controller × level (``e``: e(t) (T+1,), ``q_final``)."""
    jobs, aliases = ladder_jobs(p, levels, controllers, targets_per_level)
    rows: list[dict[str, Any]] = []
    if workers > 1:
        with mp.get_context("fork").Pool(workers) as pool:
            for i, res in enumerate(pool.imap(_job, jobs, chunksize=1)):
                rows.extend(res)
                if progress:
                    progress(i + 1, len(jobs))
    else:
        for i, j in enumerate(jobs):
            rows.extend(_job(j))
            if progress:
                progress(i + 1, len(jobs))
    for name, same in aliases.items():
        rows.extend({**r, "rung": name, "same_as": same} for r in rows if r["rung"] == same and "same_as" not in r)
    return rows


# --------------------------------------------------------------------------- summary


def summarise(rows: list[dict[str, Any]], p: Params, limit_tol_mm: float) -> dict[str, Any]:
    """level → rung → controller → e_mean mean / median, never converged, worst, ended at a bound
    (``p.evaluate.tracking``'s windows, ``p.robot``'s bounds)."""
    tc = p.evaluate.tracking
    bounds = RackBounds.from_config(p.robot)
    changes = {"headroom": "the twin_fidelity headroom loop (robot/sim/fidelity.py)",
               "eval_as_headroom": "evaluation loop with the headroom's settings",
               **{n: c for n, c, _k in GROUPS}}
    out: dict[str, Any] = {}
    for r in rows:
        lv = out.setdefault(r["level"], {})
        rung = lv.setdefault(r["rung"], {"change": changes[r["rung"]]})
        if "same_as" in r:
            rung["same_as"] = r["same_as"]  # no difference in params: the rung it equals, not rerun
        rung.setdefault(r["controller"], []).append(r)
    for lv in out.values():
        for rung in lv.values():
            for label in [k for k in rung if k not in ("change", "same_as")]:
                rung[label] = _cell(rung[label], tc, bounds, limit_tol_mm)
    return out


def _cell(rows: list[dict[str, Any]], tc: Any, bounds: Any, tol: float) -> dict[str, Any]:
    e = np.stack([r["e"] for r in rows])
    e_mean = e[:, -tc.steady_window:].mean(1)
    at_limit = np.array([bool((bounds.margins(r["q_final"]) <= tol).any()) for r in rows])
    window = min(100, e.shape[1] - 1)
    rising = e[:, -1] > e[:, -1 - window]
    worst = int(np.argmax(e_mean))
    return {
        "n": int(len(rows)),
        "e_mean_mm": float(e_mean.mean()),
        "e_median_mm": float(np.median(e_mean)),
        "never_converged": int(np.sum(e[:, -1] > tc.fail_mm)),
        "worst_mm": float(e_mean[worst]),
        "worst_key": rows[worst]["key"],
        "ended_at_limit": int(at_limit.sum()),
        "ended_at_limit_rising": int(np.sum(at_limit & rising)),
        "e_mean_per_target": {r["key"]: float(v) for r, v in zip(rows, e_mean)},
    }


def table(summary: dict[str, Any], level: str, controllers: list[str]) -> str:
    """Markdown table of one level: rung, change, then e_mean mean / median / never converged per controller."""
    head = "| rung | adds | " + " | ".join(f"{c} mean / median / never conv. / at bound" for c in controllers) + " |"
    lines = [head, "|" + "---|" * (2 + len(controllers))]
    order = ["headroom", "eval_as_headroom", *[g[0] for g in GROUPS]]
    for name in [r for r in order if r in summary[level]]:
        cell = summary[level][name]
        vals = []
        for c in controllers:
            x = cell[c]
            vals.append(f"{x['e_mean_mm']:.2f} / {x['e_median_mm']:.2f} / {x['never_converged']} / "
                        f"{x['ended_at_limit']}")
        lines.append(f"| {name} | {cell['change']} | " + " | ".join(vals) + " |")
    return "\n".join(lines)
