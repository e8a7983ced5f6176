"""Record babbling sessions on a bench (the twin by default) with the session writer.

One session = one :class:`robot.data.babbling.Schedule` played at the bench's control rate;
every command, servo reading, camera frame (real video through
:class:`robot.session.SessionWriter`), event and — on the twin — the true node poses are
recorded in ``robot-session/1`` format. :func:`collect` runs the sessions of the ``collect``
params section in parallel worker processes (one session per process, as many as cores)
with a progress bar.

Session k uses seed ``seed + k`` for its schedule and the twin's ``session_index = k`` for E8
drift; sessions listed in ``degraded_sessions`` run with the twin's degradation on, the others
with it off (a healthy robot), so the data holds both.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from tqdm import tqdm

from robot.config import ParamsError
from robot.data.babbling import BabblingConfig, check_schedule, generate_schedule
from robot.data.recording import play_schedule
from robot.data.sources import check_source
from robot.kinematics import Geometry, RackBounds
from robot.session import SessionWriter, session_meta
from robot.types import Event

if TYPE_CHECKING:
    from robot.params import Params
    from robot.sim.config import SimConfig


@dataclass(frozen=True)
class CollectConfig:
    """The ``collect`` section of params.yaml."""

    source: str  # twin (babbling below) | bench (the sessions under bench_dir; robot.data.sources)
    bench_dir: str  # the DVC-tracked folder `robot record` fills
    n_sessions: int
    steps_per_session: int  # control steps (at the bench's control rate, bench.control_hz)
    seed: int
    degraded_sessions: list[int]  # session indices run with E8 drift
    q0_mm: float  # home pose of every rack (projected into the bounds)
    workers: int  # parallel sessions (0: all cores)
    id_prefix: str
    # "host_receipt": frames are stamped with the bench clock when the recorder receives them (what a
    # host-side capture does: capture + latency + polling); "bench": the bench's own Frame.t_capture_ns.
    frame_stamp: str
    # [lo, hi]: the twin's servo lag sim.plant.actuators.tau_s drawn uniformly per session (curation must
    # tell servo lag from camera latency whatever it is); []: every session uses params' value
    servo_tau_s: list[float]
    babbling: BabblingConfig

    def validate(self, name: str = "collect") -> None:
        check_source(self.source, f"{name}.source")
        if self.n_sessions < 1:
            raise ParamsError(f"{name}.n_sessions: needs >= 1, got {self.n_sessions}")
        if self.steps_per_session < 10:
            raise ParamsError(f"{name}.steps_per_session: needs >= 10, got {self.steps_per_session}")
        bad = [k for k in self.degraded_sessions if not 0 <= k < self.n_sessions]
        if bad:
            raise ParamsError(f"{name}.degraded_sessions: {bad} outside 0..{self.n_sessions - 1}")
        if self.servo_tau_s and not (len(self.servo_tau_s) == 2 and 0 <= self.servo_tau_s[0] <= self.servo_tau_s[1]):
            raise ParamsError(f"{name}.servo_tau_s: needs [] or [lo, hi] with 0 <= lo <= hi, got {self.servo_tau_s}")


def session_sim(sim: SimConfig, cfg: CollectConfig, k: int) -> SimConfig:
    """The twin (``sim``) of session k: its servo lag drawn from ``collect.servo_tau_s`` when set, else ``sim``.

    Its own random stream ([seed, k, 1]), so the schedule's draws stay what they were.
    """
    if not cfg.servo_tau_s:
        return sim
    tau = float(np.random.default_rng([cfg.seed, k, 1]).uniform(*cfg.servo_tau_s))
    return dataclasses.replace(sim, plant=sim.plant.with_(actuators={"tau_s": tau}))


def session_id(cfg: CollectConfig, k: int) -> str:
    return f"{cfg.id_prefix}-{k:03d}"


def make_sim_bench(p: Params, session_index: int, seed: int, degraded: bool, control_hz: float, *,
                   sim: SimConfig | None = None) -> Any:
    """The twin's SimBench for one session: E8 drift on for degraded sessions, off otherwise.

    ``sim``: the twin's section (``p.sim`` when None; :func:`collect` passes the session's own,
    :func:`session_sim`).
    """
    from robot.bench.sim import SimBench  # the twin's renderer: loaded only where a session is recorded

    sim = p.sim if sim is None else sim
    if not degraded:
        sim = dataclasses.replace(sim, plant=sim.plant.with_(degradation={"enabled": False}))
    return SimBench(p.robot, p.camera, sim, seed=seed, session_index=session_index, control_hz=control_hz)


def record_session(
    bench: Any,
    folder: str | Path,
    q_schedule: np.ndarray,
    meta: dict[str, Any],
    session_cfg: Any,
    record_truth: bool = True,
    stop_after: int | None = None,
    frame_stamp: str = "host_receipt",
) -> dict[str, Any]:
    """Play ``q_schedule`` (T, 2N) on ``bench`` and record everything into ``folder``.

    ``stop_after`` aborts after that many steps without closing the session (tests of a
    recording killed mid-way). ``frame_stamp`` "host_receipt" records each frame at the bench
    time the recorder received it (strictly increasing), "bench" keeps ``Frame.t_capture_ns``.
    Returns the writer's counts and the wall time.
    """
    t0 = time.perf_counter()
    writer = SessionWriter(folder, meta, session_cfg)
    try:
        writer.write_event(Event(bench.now_ns(), "start", {"steps": int(len(q_schedule))}))
        done = play_schedule(bench, writer, q_schedule, truth=record_truth, frame_stamp=frame_stamp,
                             stop_after=stop_after)
        if done < len(q_schedule):
            writer.abort()
            return {"counts": dict(writer.counts), "wall_s": time.perf_counter() - t0, "aborted": True}
        writer.write_event(Event(bench.now_ns(), "stop", {}))
        writer.close()
    except BaseException:
        writer.abort()
        raise
    return {"counts": dict(writer.counts), "wall_s": time.perf_counter() - t0, "aborted": False}


def _session_job(args: tuple[Params, int, str]) -> dict[str, Any]:
    """Worker: generate the schedule of session k, record it under out_dir/<id>."""
    import cv2  # cv2: its threads pinned to one in the worker that records

    cv2.setNumThreads(1)
    p, k, out_dir = args
    cfg, robot = p.collect, p.robot
    bounds = RackBounds.from_config(robot)
    rng = np.random.default_rng([cfg.seed, k])
    sched = generate_schedule(cfg.babbling, bounds, robot.rate_limit_mm, cfg.steps_per_session,
                              np.full(2 * robot.n_segments, cfg.q0_mm), rng, Geometry.from_config(robot).c_mm)
    check_schedule(sched, bounds, robot.rate_limit_mm)
    degraded = k in cfg.degraded_sessions
    hz = p.bench.control_hz
    bench = make_sim_bench(p, k, cfg.seed + k, degraded, hz, sim=session_sim(p.sim, cfg, k))
    sid = session_id(cfg, k)
    policy = {
        "name": "babbling",
        "module": "robot.data.babbling",
        "seed": [cfg.seed, k],
        "config": dataclasses.asdict(cfg.babbling),
        "degraded": degraded,
        "beyond_bounds_note": "boundary probes command past the controller's f_min/f_max (never past the "
        "rack range); those steps are listed in schedule.beyond_bounds_steps",
        "schedule": sched.summary(),
    }
    sim_meta = bench.session_metadata().get("sim") if hasattr(bench, "session_metadata") else None
    sim_meta = sim_meta or {"seed": cfg.seed + k, "session_index": k}
    meta = session_meta(robot, p.camera, "sim", hz, policy, sim=sim_meta, session_id=sid)
    meta["frame_stamp"] = cfg.frame_stamp
    out = Path(out_dir) / sid
    if out.exists():
        shutil.rmtree(out)
    rec = record_session(bench, out, sched.q, meta, p.session, frame_stamp=cfg.frame_stamp)
    bench.close()
    return {"session": sid, "index": k, "degraded": degraded, "steps": int(sched.q.shape[0]),
            "beyond_bounds_steps": int(sched.beyond_bounds.sum()), "probes": len(sched.probes), **rec}


def collect(p: Params, out_dir: str | Path, progress: bool = True) -> list[dict[str, Any]]:
    """Record every session of ``p.collect`` into ``out_dir`` (in parallel; the twin of ``p.sim``)."""
    cfg = p.collect
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    jobs = [(p, k, str(out_dir)) for k in range(cfg.n_sessions)]
    workers = min(len(jobs), cfg.workers if cfg.workers > 0 else (os.cpu_count() or 1))
    results: list[dict[str, Any]] = []
    bar = tqdm(total=len(jobs), unit="session", desc="collect", disable=not progress)
    try:
        if workers <= 1:
            for j in jobs:
                results.append(_session_job(j))
                bar.update(1)
        else:
            with mp.get_context("spawn").Pool(workers, maxtasksperchild=1) as pool:
                for r in pool.imap_unordered(_session_job, jobs):
                    results.append(r)
                    bar.update(1)
    finally:
        bar.close()
    return sorted(results, key=lambda r: r["index"])
