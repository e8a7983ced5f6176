"""The episode loop shared by every experiment, on any :class:`robot.bench.base.Bench`.

The controller sees only what a lab's controller sees: the newest camera frame (through
the vision path: :class:`VisionObserver`, the same detection code as curation) with its
capture timestamp, so the camera's latency is in the loop. The twin's truth
(``bench.truth()`` where the bench has one) is recorded beside it for the metrics, never
fed back — except in the ``truth`` observation mode, a documented fast diagnostic that
serves the truth *at the frame's capture time* (same latency, no detection).

One episode: ramp the bench to the start command through the shared projection, settle,
reset the controller, then ``steps`` control steps of observe → step → send → wait.
Arrays hold T+1 rows (row 0 = the state before the first command).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from robot.bench.base import Bench
from robot.control.controller import ShapeController
from robot.experiments.metrics import node_error
from robot.kinematics import project_command
from robot.types import Event, Frame


@dataclasses.dataclass
class Episode:
    """Per-step record of one episode (T control steps; arrays have T+1 rows)."""

    meta: dict[str, Any]
    t_ns: np.ndarray  # (T+1,)
    q_cmd: np.ndarray  # (T+1, 2N): row 0 = the start command
    truth: np.ndarray  # (T+1, N+1, 3) the bench's true node poses (NaN if it has none)
    vision: np.ndarray  # (T+1, N+1, 3) newest observed poses at that step (NaN where unknown)
    target: np.ndarray  # (T+1, N, 2) target node positions 1..N
    beta: np.ndarray  # (T+1, N, 3) gate (NaN for PHY / holds)
    mode: list[str]  # per step: normal | fallback_phy | hold
    compute_ms: np.ndarray  # (T+1,)
    events: list[Event]
    extra: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)  # task-specific series
    safety_net: np.ndarray | None = None  # (T+1,) bool: project_command changed that step's proposal
    n_at_limit: np.ndarray | None = None  # (T+1,) int: racks of that step's command at a bound
    jacobian: np.ndarray | None = None  # (T+1, 2N, 2N) J used by the step stored at that row (NaN: none, e.g. hold)

    @property
    def steps(self) -> int:
        return self.t_ns.shape[0] - 1

    def to_frame(self) -> Any:
        """Long-format pandas DataFrame, one row per step, in the report's canonical column names
        (robot.reports.inputs.CANONICAL): experiment, controller, level, target, seed, step,
        e_mm / tip_error_mm (truth), e_vision_mm / tip_error_vision_mm, x_k y_k th_k (truth),
        vis_x_k ... (vision), tx_k ty_k, beta_x_i beta_y_i beta_th_i, q_iL q_iR, mode, compute_ms,
        safety_net (bool: the safety net changed the step's command), n_at_limit (int: racks at a bound)."""
        import pandas as pd  # heavy: loaded where an episode becomes a frame

        t1, n1 = self.truth.shape[0], self.truth.shape[1]
        n = n1 - 1
        meta = {"experiment": self.meta.get("task", ""), "level": "", "target": 0, "seed": 0, **self.meta}
        meta.pop("task", None)
        cols: dict[str, Any] = {}
        for k, v in meta.items():
            if isinstance(v, (str, int, float, bool, np.integer, np.floating)):
                cols[k] = [v] * t1
        cols["step"] = np.arange(t1)
        cols["t_ns"] = self.t_ns
        cols["e_mm"] = node_error(self.truth[:, 1:, :2], self.target)
        cols["e_vision_mm"] = node_error(self.vision[:, 1:, :2], self.target)
        cols["tip_error_mm"] = np.linalg.norm(self.truth[:, -1, :2] - self.target[:, -1], axis=1)
        cols["tip_error_vision_mm"] = np.linalg.norm(self.vision[:, -1, :2] - self.target[:, -1], axis=1)
        for k in range(n1):
            for a, ax in enumerate(("x", "y", "th")):
                cols[f"{ax}_{k}"] = self.truth[:, k, a]
        for k in range(n1):
            for a, ax in enumerate(("x", "y", "th")):
                cols[f"vis_{ax}_{k}"] = self.vision[:, k, a]
        for k in range(n):
            cols[f"tx_{k + 1}"] = self.target[:, k, 0]
            cols[f"ty_{k + 1}"] = self.target[:, k, 1]
        for k in range(n):
            for a, ax in enumerate(("x", "y", "th")):
                cols[f"beta_{ax}_{k + 1}"] = self.beta[:, k, a]
        for j in range(self.q_cmd.shape[1]):
            cols[f"q_{j // 2 + 1}{'LR'[j % 2]}"] = self.q_cmd[:, j]
        cols["mode"] = self.mode
        cols["compute_ms"] = self.compute_ms
        cols["safety_net"] = np.zeros(t1, dtype=bool) if self.safety_net is None else self.safety_net.astype(bool)
        cols["n_at_limit"] = np.zeros(t1, dtype=np.int64) if self.n_at_limit is None else self.n_at_limit.astype(np.int64)
        ren = {"obs_x_mm": "obs_x", "obs_y_mm": "obs_y", "obs_r_mm": "obs_r"}
        for k, v in self.extra.items():
            if k in ("tip_error_mm", "tip_error_vision_mm"):
                continue  # same as the columns above (the obstacle task's tip target is the target tip)
            cols[ren.get(k, k)] = v
        return pd.DataFrame(cols)


# --------------------------------------------------------------------------- observers


class VisionObserver:
    """Node poses (and the obstacle) from a camera frame through robot.vision (curation's path).

    One detection pass per frame serves both the node tags and the obstacle tag.
    """

    def __init__(self, mapping: Any, camera_cfg: Any, n_segments: int, vision_cfg: Any | None = None,
                 obstacle: bool = False) -> None:
        self.mapping, self.camera_cfg, self.n = mapping, camera_cfg, n_segments
        self.vision_cfg, self.want_obstacle = vision_cfg, obstacle
        self._tags: dict[str, Any] | None = None

    def poses(self, frame: Frame, bench: Bench) -> np.ndarray:
        from robot.vision.poses import detect_frame, estimate_node_poses  # cv2: loaded where frames are read

        self._tags = detect_frame(frame.image, self.camera_cfg, self.vision_cfg, obstacle=self.want_obstacle)
        node_tags = self._tags.get(self.camera_cfg.tag_family) if self.camera_cfg.marker == "apriltag" else None
        poses, _quality = estimate_node_poses(frame.image, self.mapping, self.camera_cfg, self.n, self.vision_cfg,
                                              tags=node_tags)
        return np.asarray(poses, dtype=np.float64).reshape(self.n + 1, 3)

    def obstacle(self, frame: Frame, bench: Bench) -> tuple[float, float] | None:
        from robot.vision.poses import estimate_obstacle  # cv2: loaded where frames are read

        tags = (self._tags or {}).get(self.camera_cfg.obstacle_family)
        est = estimate_obstacle(frame.image, self.mapping, self.camera_cfg, self.vision_cfg, tags=tags)
        return _xy_of(est)


def _xy_of(est: Any) -> tuple[float, float] | None:
    """(x, y) of whatever estimate_obstacle returns: None, (x, y[, ...]) or an object with x/y."""
    if est is None:
        return None
    if hasattr(est, "x") and hasattr(est, "y"):
        x, y = float(est.x), float(est.y)
    else:
        arr = np.asarray(est, dtype=np.float64).reshape(-1)
        if arr.size < 2:
            return None
        x, y = float(arr[0]), float(arr[1])
    return (x, y) if np.isfinite(x) and np.isfinite(y) else None


class TruthObserver:
    """The bench's truth at the frame's capture time (+ optional noise): a fast diagnostic."""

    def __init__(self, n_segments: int, noise_mm: float = 0.0, seed: int = 0) -> None:
        self.n, self.noise = n_segments, noise_mm
        self.rng = np.random.default_rng(seed)
        self.history: list[tuple[int, np.ndarray]] = []
        self.obstacle_xy: tuple[float, float] | None = None

    def record(self, t_ns: int, truth: np.ndarray) -> None:
        self.history.append((int(t_ns), np.asarray(truth, dtype=np.float64)))
        if len(self.history) > 256:
            del self.history[:128]

    def poses(self, frame: Frame, bench: Bench) -> np.ndarray:
        exact = getattr(bench, "frame_truth", None)
        p = exact(frame.frame_index) if exact is not None else None
        if p is not None:
            p = np.asarray(p, dtype=np.float64).copy()
            if self.noise > 0:
                p[:, :2] += self.rng.normal(0.0, self.noise, p[:, :2].shape)
            return p
        if not self.history:
            return np.full((self.n + 1, 3), np.nan)
        times = np.array([t for t, _ in self.history])
        k = int(np.searchsorted(times, frame.t_capture_ns, side="right")) - 1
        p = self.history[max(k, 0)][1].copy()
        if self.noise > 0:
            p[:, :2] += self.rng.normal(0.0, self.noise, p[:, :2].shape)
        return p

    def obstacle(self, frame: Frame, bench: Bench) -> tuple[float, float] | None:
        return self.obstacle_xy


def bench_truth(bench: Bench, n_segments: int) -> np.ndarray:
    """bench.truth() where the bench has one (the twin), else NaN (N+1, 3)."""
    fn = getattr(bench, "truth", None)
    if fn is None:
        return np.full((n_segments + 1, 3), np.nan)
    return np.asarray(fn(), dtype=np.float64).reshape(n_segments + 1, 3)


# --------------------------------------------------------------------------- the loop


TargetFn = Callable[[int, "EpisodeState"], np.ndarray]
Progress = Callable[[dict[str, Any], int, int], None]  # (episode meta, steps done, steps)


@dataclasses.dataclass
class EpisodeState:
    """What a target function may look at (the obstacle task re-plans from the vision estimate)."""

    step: int
    q_cmd: np.ndarray
    vision: np.ndarray  # newest observed poses (N+1, 3)
    obstacle_xy: tuple[float, float] | None  # newest observed obstacle centre, if any
    frame: Frame | None


def bring_to(bench: Bench, q_from: np.ndarray, q0: np.ndarray, controller: ShapeController, settle_steps: int) -> None:
    """Ramp the bench from command ``q_from`` to ``q0`` within the rate limit, then hold ``settle_steps``."""
    q = np.asarray(q_from, dtype=np.float64).copy()
    for _ in range(10_000):
        if np.max(np.abs(q - q0)) < 1e-9:
            break
        q = project_command(q0, q, controller.bounds, controller.rate)
        bench.send_command(q)
        bench.wait_next_step()
    for _ in range(settle_steps):
        bench.send_command(q)
        bench.wait_next_step()


def _start(bench: Bench, controller: ShapeController, q0: np.ndarray, settle_steps: int,
           q_from: np.ndarray | None) -> None:
    """The episode's start: at rest at ``q0`` (the twin's ``reset``) or ramped there from the measured
    positions (a real bench), held ``settle_steps``; the bench's events so far dropped, the controller reset."""
    if hasattr(bench, "reset"):  # the twin puts the robot at rest at q0 (an experiment start)
        bench.reset(q0)
        bring_to(bench, q0, q0, controller, settle_steps)
    else:  # a real bench ramps there through the shared projection
        if q_from is None:
            meas = bench.measured_positions()
            q_from = q0 if meas is None else np.asarray(meas, dtype=np.float64)
        bring_to(bench, q_from, q0, controller, settle_steps)
    bench.pop_events()
    controller.reset(q0)


class _Recorder:
    """The per-step arrays of one episode while it runs (T+1 rows; row k+1 = what step k sent and saw)."""

    def __init__(self, steps: int, n: int, truth_obs: TruthObserver | None) -> None:
        rows = steps + 1
        self.n, self.rows, self.truth_obs = n, rows, truth_obs
        self.t_ns = np.zeros(rows, dtype=np.int64)
        self.q_cmd = np.empty((rows, 2 * n))
        self.truth = np.full((rows, n + 1, 3), np.nan)
        self.vision = np.full((rows, n + 1, 3), np.nan)
        self.target = np.full((rows, n, 2), np.nan)
        self.beta = np.full((rows, n, 3), np.nan)
        self.compute = np.zeros(rows)
        self.age = np.full(rows, np.nan)
        self.trust = np.full(rows, np.nan)  # the trust region's step bound (mm) and the ρ the step's frame gave
        self.rho = np.full(rows, np.nan)
        self.net = np.zeros(rows, dtype=bool)
        self.at_limit = np.zeros(rows, dtype=np.int64)
        self.mode = ["start"] * rows
        self.jac = np.full((rows, 2 * n, 2 * n), np.nan)  # row k+1: J of the step computed at q_cmd[k]
        self.events: list[Event] = []
        self.extra: dict[str, list[float]] = {}

    def first(self, bench: Bench, controller: ShapeController, q0: np.ndarray) -> None:
        """Row 0: the start command, its racks at a bound, the bench's time and truth."""
        self.q_cmd[0] = q0
        self.at_limit[0] = int(np.count_nonzero(controller.bounds.at_limit(q0, controller.cfg.solver.at_limit_mm)))
        self.t_ns[0] = bench.now_ns()
        self.truth[0] = bench_truth(bench, self.n)
        if self.truth_obs is not None:
            self.truth_obs.record(self.t_ns[0], self.truth[0])

    def add_extra(self, k: int, values: dict[str, float]) -> None:
        """Row k of the task's own series (``on_step``'s values)."""
        for key, v in values.items():
            self.extra.setdefault(key, [np.nan] * self.rows)[k] = v

    def step(self, r: int, t_ns: int, out: Any, bench: Bench) -> None:
        """Row ``r``: the step's command and diagnostics, the bench's time and truth after it, its events."""
        self.t_ns[r] = t_ns
        self.q_cmd[r] = out.q_cmd
        self.truth[r] = bench_truth(bench, self.n)
        if self.truth_obs is not None:
            self.truth_obs.record(self.t_ns[r], self.truth[r])
        d = out.diag
        if d.beta is not None:
            self.beta[r] = d.beta
        if d.jacobian is not None:
            self.jac[r] = d.jacobian
        self.mode[r] = d.mode
        self.compute[r] = d.compute_ms
        self.age[r] = d.frame_age_ms
        self.trust[r], self.rho[r] = d.trust_mm, d.rho
        self.net[r], self.at_limit[r] = d.safety_net, d.n_at_limit
        self.events.extend(d.events)
        self.events.extend(bench.pop_events())

    def episode(self, meta: dict[str, Any]) -> Episode:
        series = {k: np.asarray(v, dtype=np.float64) for k, v in self.extra.items()}
        series["frame_age_ms"] = self.age
        series["trust_mm"], series["rho"] = self.trust, self.rho
        return Episode(
            meta, self.t_ns, self.q_cmd, self.truth, self.vision, self.target, self.beta, self.mode, self.compute,
            self.events, series, safety_net=self.net, n_at_limit=self.at_limit, jacobian=self.jac,
        )


class _Seen:
    """The newest observation: each new frame once through the observer (poses; the obstacle where the
    task moves one), held until the next."""

    def __init__(self, n: int, observer: Any, with_obstacle: bool) -> None:
        self.observer, self.with_obstacle = observer, with_obstacle
        self.last_idx = -1
        self.vision = np.full((n + 1, 3), np.nan)
        self.obstacle: tuple[float, float] | None = None

    def observe(self, frame: Frame | None, bench: Bench) -> tuple[np.ndarray | None, int | None]:
        """(poses, capture time) of ``frame`` if it is new, else (None, None)."""
        if frame is None or frame.frame_index <= self.last_idx:
            return None, None
        self.last_idx = frame.frame_index
        poses, t_cap = self.observer.poses(frame, bench), frame.t_capture_ns
        self.vision = poses
        ob = self.observer.obstacle(frame, bench) if self.with_obstacle else None
        self.obstacle = ob if ob is not None else self.obstacle
        return poses, t_cap


def run_episode(
    bench: Bench,
    controller: ShapeController,
    target_fn: TargetFn,
    steps: int,
    q0: np.ndarray,
    observer: Any,
    settle_steps: int = 0,
    q_from: np.ndarray | None = None,
    meta: dict[str, Any] | None = None,
    on_step: Callable[[int, Bench], dict[str, float]] | None = None,
    progress: Progress | None = None,
) -> Episode:
    """Drive one episode; ``on_step(k, bench)`` runs before step k's command (moves obstacles, ...)
    and returns extra per-step values recorded in ``Episode.extra``; ``progress(meta, k, steps)``
    after each control step (a CLI's progress bar)."""
    q0 = np.asarray(q0, dtype=np.float64)
    _start(bench, controller, q0, settle_steps, q_from)
    rec = _Recorder(steps, controller.n, observer if isinstance(observer, TruthObserver) else None)
    rec.first(bench, controller, q0)
    seen = _Seen(controller.n, observer, on_step is not None)
    for k in range(steps):
        if on_step is not None:
            rec.add_extra(k, on_step(k, bench))
        frame = bench.latest_frame()
        poses, t_cap = seen.observe(frame, bench)
        rec.vision[k] = seen.vision
        rec.target[k] = target_fn(k, EpisodeState(k, controller.q.copy(), seen.vision, seen.obstacle, frame))
        out = controller.step(poses, t_cap, bench.now_ns(), rec.target[k])
        bench.send_command(out.q_cmd)
        rec.step(k + 1, bench.wait_next_step(), out, bench)
        if progress is not None:
            progress(meta or {}, k + 1, steps)
    rec.vision[steps] = seen.vision
    rec.target[steps] = target_fn(steps, EpisodeState(steps, controller.q.copy(), seen.vision, seen.obstacle, None))
    if on_step is not None:
        rec.add_extra(steps, on_step(steps, bench))
    return rec.episode(dict(meta or {}, controller=controller.name))
