"""Plant steps per second, one thread, default params (all effects on) and the ideal plant; SimBench steps
with no frame read (the twin bench of collect and evaluate: faster than real time, issue 32)."""

from __future__ import annotations

import time

import numpy as np

from robot.bench.sim import SimBench
from robot.params import Params, load_checked
from robot.sim.plant import Plant

TARGET_STEPS_PER_S = 2000.0
STEPS = 4000
DT = 0.02


def _rate(plant: Plant, cmds: np.ndarray, clock=time.perf_counter) -> float:
    """Steps per second by ``clock`` (wall, or process CPU time, which a loaded machine inflates less)."""
    for q in cmds[:100]:  # warm-up
        plant.step(q, DT)
    t0 = clock()
    for q in cmds:
        plant.step(q, DT)
    return len(cmds) / (clock() - t0)


def _sim_bench_cpu_rate(p: Params, cmds: np.ndarray) -> float:
    """SimBench steps per CPU-second, frames not read (rendered lazily): the unpaced twin bench of ``p``."""
    bench = SimBench(p.robot, p.camera, p.sim, seed=0)
    bench.reset(cmds[0])
    t0 = time.process_time()
    for q in cmds[:1000]:
        bench.send_command(q)
        bench.wait_next_step()
    return 1000 / (time.process_time() - t0)


def run() -> dict:
    try:
        import torch  # optional here: only its thread count is set

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass
    p = load_checked()
    robot, cfg = p.robot, p.sim.plant
    n = robot.n_segments
    t = np.arange(STEPS) * DT
    phase = np.linspace(0, np.pi, 2 * n)
    cmds = 80.0 + 25.0 * np.sin(2 * np.pi * 0.2 * t[:, None] + phase[None])  # every rack moving
    full = Plant(robot, cfg, seed=0)
    full.reset(cmds[0])
    ideal = Plant(robot, cfg.ideal(), seed=0)
    ideal.reset(cmds[0])
    rates = [_rate(full, cmds) for _ in range(3)]
    cpu_rates = [_rate(full, cmds, time.process_time) for _ in range(3)]
    t0 = time.perf_counter()
    full.static_poses(cmds[:1000])
    batch = 1000 / (time.perf_counter() - t0)
    return {
        "n_segments": n,
        "steps_per_s": float(np.median(rates)),
        "steps_per_s_best": float(max(rates)),
        "steps_per_cpu_s": float(np.median(cpu_rates)),
        "steps_per_s_target": TARGET_STEPS_PER_S,
        "ideal_steps_per_s": _rate(ideal, cmds),
        "static_poses_batched_per_s": batch,
        "realtime_factor_at_50hz": float(np.median(rates)) / 50.0,
        "sim_bench_steps_per_cpu_s": _sim_bench_cpu_rate(p, cmds),
    }
