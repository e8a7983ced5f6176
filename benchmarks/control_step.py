"""One control step of the shape controller (one thread, N from params), every controller.

Times ShapeController.step — vision checks, J_phy, the network batch for J_net, the FK layer,
fusion, latency compensation, DLS and the projection — on states drawn from the feasible set,
for PHY, PURE_NN, HYBRID (the paper's one-step J_net, fusion paper) and PURE_NN-SS, HYBRID-SS
(the steady-state J_net: Δq_cmd and Δq_hist of one rack perturbed together, central
differences, 1 + 4N rows, fusion output). The controllers are stepped in turn, BLOCK steps
each (warm caches, as one controller in a loop; over the run they share the machine's load);
wall-clock and thread CPU time are both reported (on the shared machine the scheduler's
preemption dominates the wall-clock tail), with the load average and the niceness.

Also: a breakdown of the PHY, HYBRID and HYBRID-SS steps into their parts (each part timed alone
on the inputs of a real step; ``summary_us``: network, Jacobian extraction, DLS, the live step solver
(``solver``: weights, λ and the QP or DLS of control.solver.kind), projection, FK,
safety), the FD batch through every way of running the network (torch plain vs the one-segment
fast path, eager vs jit; the numpy backends of ``control.jnet.backend``, with their deviation from
torch), the network's arithmetic floor on this machine (``arithmetic_floor``: its recorded matmuls
and transcendentals timed alone, and whether the targets fit above PHY's step), the fd vs autodiff
J_net, and the default evaluation's recorded wall time
(reports/metrics/tracking.json). Models: models/<mode>/model.pt when trained, else an untrained SpatioCoupledNet of the
params.yaml sizes (same cost). Targets (issue 30, ``targets``/``verdict``): the HYBRID-SS network
within 1.5× the floor this run measures, HYBRID-SS p99 ≤ 25 % of the control period. Issue 18's
(median ≤ 1.5 ms, p99 ≤ 4 ms, ≤ 2× PHY; blocked by the hardware) stay as ``hybrid_ss_meets_target``.
One thread for torch and for numpy's BLAS.
"""

from __future__ import annotations

import copy
import json
import os
import time
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from threadpoolctl import threadpool_limits
from torch.utils._python_dispatch import TorchDispatchMode

from robot.config import workdir_root
from robot.control.config import ControlConfig
from robot.control.controller import ShapeController, StepDiagnostics, controller_for
from robot.control.jnet import (
    NetJacobian,
    _SegmentPerturbations,
    chain_positions,
    compare_methods,
    segment_features,
)
from robot.control.safety import fill_poses, jacobian_ok, net_output_ok
from robot.control.solver import StepSolver
from robot.experiments.config import EvaluateConfig
from robot.experiments.registry import control_with_actuation, controller_specs
from robot.kinematics import (
    Geometry,
    RackBounds,
    local_jacobians,
    local_poses,
    pcc_forward,
    project_command,
    relative_local_poses,
    sample_feasible,
)
from robot.model import numpy_fd
from robot.model.config import ModelConfig
from robot.model.io import load_model
from robot.model.numpy_net import NumpySpatioCoupledNet
from robot.model.spatiocoupled import SpatioCoupledNet
from robot.params import Params, load_checked

TARGET_MEDIAN_MS = 1.5  # issue 18
TARGET_P99_MS = 4.0  # issue 18
TARGET_RATIO_TO_PHY = 2.0  # issue 18
STEP_NS = 20_000_000
TARGET_NETWORK_TO_FLOOR = 1.5  # issue 30: the HYBRID-SS network within this many times its floor
TARGET_P99_LOOP_SHARE = 0.25  # issue 30: HYBRID-SS p99 within this share of the control period
STEPS = 2000  # timed steps per controller
WARMUP = 50
BLOCK = 50  # consecutive steps of one controller before the next one's (one controller runs in a loop)

# The controllers timed: every one of evaluate.controllers except the twin-only references
# (ORACLE needs the plant, which a robot's control loop never has).


def _model(mode: str, n: int, mc: ModelConfig) -> tuple[Any, str]:
    """models/<mode>/model.pt when trained, else an untrained SpatioCoupledNet of ``mc``'s sizes."""
    path = workdir_root() / "models" / mode / "model.pt"
    if path.exists():
        return load_model(path), str(path.relative_to(workdir_root()))
    return SpatioCoupledNet(mc, n, mode).eval(), "untrained"


def _controllers(p: Params) -> dict[str, Any]:
    """label → ControllerSpec of the deployable controllers, in params order."""
    return {k: s for k, s in controller_specs(p).items() if not s.reference}


def _controller(spec: Any, rc: Any, cc: ControlConfig, mc: ModelConfig, n: int) -> tuple[ShapeController, Any, dict]:
    """(controller, model, info) of one spec, built as the evaluation builds it (``controller_for``);
    its model of ``mc``'s sizes when untrained."""
    model, src = _model(spec.model, n, mc) if spec.model else (None, "none")
    ctrl = controller_for(spec.jacobian, spec.label, rc, cc, 1e9 / STEP_NS, model=model, kind=spec.kind,
                          fusion=spec.fusion)
    return ctrl, model, {"model": src, "jacobian": spec.jacobian, "kind": spec.kind, "fusion": spec.fusion}


def _net_jacobian(ctrl: ShapeController) -> NetJacobian | None:
    """The controller's NetJacobian (``ctrl.jnet``, or its Jacobian source's after issue 12)."""
    nj = getattr(ctrl, "jnet", None)
    return nj if nj is not None else getattr(getattr(ctrl, "source", None), "jnet", None)


def _stats(t_ns: np.ndarray, cpu_ns: np.ndarray) -> dict[str, float]:
    """Wall-clock figures (the budget) and the thread's CPU time (what the step costs when the
    shared machine's scheduler does not preempt it)."""
    return {"median_ms": float(np.median(t_ns) / 1e6), "p99_ms": float(np.percentile(t_ns, 99) / 1e6),
            "mean_ms": float(t_ns.mean() / 1e6), "cpu_median_ms": float(np.median(cpu_ns) / 1e6),
            "cpu_p99_ms": float(np.percentile(cpu_ns, 99) / 1e6), "calls": int(t_ns.size)}


def _time_parts(parts: dict[str, Callable[[], Any]], repeat: int = 400, block: int = 1) -> dict[str, dict[str, float]]:
    """Median wall and CPU µs of each part, interleaved (same load for all) in runs of ``block``
    calls (block > 1: each part runs warm, as in a loop, instead of after the others evicted it)."""
    for f in parts.values():
        for _ in range(20):
            f()
    t = {k: np.empty((repeat, 2)) for k in parts}
    for r0 in range(0, repeat, block):
        for k, f in parts.items():
            for r in range(r0, min(r0 + block, repeat)):
                t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
                f()
                t[k][r] = time.perf_counter_ns() - t0, time.thread_time_ns() - c0
    return {k: {"wall": float(np.median(v[:, 0]) / 1e3), "cpu": float(np.median(v[:, 1]) / 1e3)} for k, v in t.items()}


def _breakdown(ctrl: ShapeController, geom: Geometry, bounds: RackBounds, rate: float, q: np.ndarray,
               target: np.ndarray, rng: np.random.Generator) -> dict[str, Any]:
    """The parts of one step of ``ctrl`` at command q, each timed alone on a real step's inputs."""
    n = geom.n_segments
    nodes = pcc_forward(q, geom)
    poses = nodes.copy()
    poses[:, :2] += rng.normal(0, 0.3, poses[:, :2].shape)
    dq_hist = rng.normal(0, 0.5, 2 * n)
    filled, _ = fill_poses(poses, local_poses(q, geom))
    x_loc, jloc = relative_local_poses(filled), local_jacobians(q, geom)
    j_phy = ctrl.jphy(q, filled)
    e = (target.reshape(-1) - filled[1:, :2].reshape(-1))
    d = StepDiagnostics()
    w, lam = ctrl.weights_and_damping(j_phy, 2, d)
    qp, dls = StepSolver("qp", bounds, rate), StepSolver("dls", bounds, rate)
    smooth = 0.5 * np.clip(dq_hist, -rate, rate)
    parts: dict[str, Callable[[], Any]] = {
        "vision_fill_us": lambda: fill_poses(poses, local_poses(q, geom)),
        "jphy_us": lambda: ctrl.jphy(q, filled),
        "jacobian_ok_us": lambda: jacobian_ok(j_phy, ctrl.cfg.safety),
        "node_weights_us": lambda: ctrl.node_weights(2),
        "dls_us": lambda: ctrl.dls(j_phy, e, 2, d),
        # the shared step solver (robot/control/solver.py): weights + adaptive λ, then the QP or the DLS
        "weights_damping_us": lambda: ctrl.weights_and_damping(j_phy, 2, d),
        "solver_qp_us": lambda: qp.solve(j_phy, e, w, lam, q, 0.5, smooth),
        "solver_dls_us": lambda: dls.solve(j_phy, e, w, lam, q, 0.5, smooth),
        "projection_us": lambda: project_command(q + rng.normal(0, 1.0, q.shape), q, bounds, rate),
    }
    out: dict[str, Any] = {}
    nj = _net_jacobian(ctrl)
    if nj is not None:
        parts |= _net_parts(ctrl, nj, q, dq_hist, x_loc, jloc, filled, rng, out)
    p = out["parts"] = _time_parts(parts)
    out["summary_us"] = _summary_us(p, ctrl.cfg.solver.kind, nj is not None)
    out["solver_kind"] = ctrl.cfg.solver.kind  # what summary_us["solver"] timed (control.solver.kind)
    return out


def _net_parts(ctrl: ShapeController, nj: NetJacobian, q: np.ndarray, dq_hist: np.ndarray, x_loc: np.ndarray,
               jloc: np.ndarray, filled: np.ndarray, rng: np.random.Generator,
               out: dict[str, Any]) -> dict[str, Callable[[], Any]]:
    """The J_net parts of one step (the network on the FD batch the step really sends, recorded from a
    real evaluation), with the network's facts, variants and arithmetic floor written into ``out``."""
    n = len(q) // 2
    kind = getattr(getattr(ctrl, "source", None), "jkind", None)
    cap: dict[str, Any] = {}
    orig = nj.network

    def record(s: np.ndarray, seg: tuple[int, ...] | None = None) -> tuple[np.ndarray, ...]:
        cap["s"], cap["seg"] = s, seg
        return orig(s, seg)

    nj.network = record  # type: ignore[method-assign]
    ev = nj.evaluate(q, dq_hist, x_loc, jloc, filled[0], kind=kind)
    nj.network = orig  # type: ignore[method-assign]
    s, seg = cap["s"], cap["seg"]
    rows = s.shape[0]
    both = rng.normal(0, 1, (2 * rows, n, 3)) + x_loc[None]
    j_use = ev.j_out if ctrl.fusion == "output" else ev.j_net
    parts: dict[str, Callable[[], Any]] = {
        "jnet_total_us": lambda: nj.evaluate(q, dq_hist, x_loc, jloc, filled[0], kind=kind),
        "features_us": lambda: segment_features(q, dq_hist, x_loc, np.zeros(2 * n), jloc),
        "network_us": lambda: nj.network(s, seg),
        "fk_layer_us": lambda: chain_positions(both, filled[0]),
        "net_output_ok_us": lambda: net_output_ok(ev.dx_net, j_use, ctrl.cfg.safety),
    }
    out["kind"], out["fusion"] = kind, ctrl.fusion
    out["network_rows"] = int(rows)
    out["backend"] = nj.backend
    out["jit"] = bool(nj.backend == "torch" and nj.cfg.jit and nj.jit_error is None)
    out["jit_error"] = nj.jit_error
    out["network_variants_us"] = _network_variants(nj.model, s, seg)
    out["arithmetic_floor"] = _network_floors(nj.model, s, seg)
    return parts


def _summary_us(p: dict[str, dict[str, float]], solver_kind: str, has_net: bool) -> dict[str, float]:
    """The issue's parts: what the step spends on each (µs, wall; each part timed alone)."""
    summary = {"fk_jphy": p["jphy_us"]["wall"], "dls": p["node_weights_us"]["wall"] + p["dls_us"]["wall"],
               # the live control.solver.kind's step (weights, λ and the solve): replaces "dls" in the step
               "solver": p["weights_damping_us"]["wall"] + p[f"solver_{solver_kind}_us"]["wall"],
               "projection": p["projection_us"]["wall"],
               "safety": p["vision_fill_us"]["wall"] + p["jacobian_ok_us"]["wall"]}
    if has_net:
        summary |= {"network": p["network_us"]["wall"],
                    "jacobian_extraction": p["jnet_total_us"]["wall"] - p["network_us"]["wall"]}
        summary["safety"] += p["net_output_ok_us"]["wall"]
    return summary


def _torch_network_call(model: Any, s: np.ndarray, seg: tuple[int, ...] | None) -> Callable[[], Any]:
    """The torch module's eager call on the FD batch s: the one-segment fast path where the rows
    allow it (what ``NetJacobian`` traces), else the plain forward."""
    st = torch.from_numpy(s).to(next(model.parameters()).dtype)
    fn = _SegmentPerturbations(model, seg) if seg is not None and hasattr(model, "forward_one_segment_batch") else model
    return lambda: fn(st)


def _inference(fn: Callable[..., Any], *args: Any) -> Any:
    with torch.inference_mode():  # as in NetJacobian._fd
        return fn(*args)


def _network_variants(model: Any, s: np.ndarray, seg: tuple[int, ...] | None) -> dict[str, Any]:
    """The FD batch s through every way of running the network (µs, interleaved): the torch module's
    plain forward and one-segment fast path, eager and jit; the numpy backends (float32, float64).
    Deviations: numpy vs the torch plain forward at the model's precision, and numpy_float64 vs
    the torch module in float64 (the exactness of the structure)."""
    if seg is None or not isinstance(model, SpatioCoupledNet):
        return {}
    st = torch.from_numpy(s).to(next(model.parameters()).dtype)
    fast = _SegmentPerturbations(model, seg)
    np32 = NumpySpatioCoupledNet.from_torch(model, np.float32)
    np64 = NumpySpatioCoupledNet.from_torch(model, np.float64)
    m64 = copy.deepcopy(model).double().eval()
    with torch.inference_mode(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        plain_jit = torch.jit.trace(model, st, check_trace=False)
        fast_jit = torch.jit.trace(fast, st, check_trace=False)
        ref = [x.double().numpy() for x in model(st)]
        ref64 = [x.numpy() for x in m64(torch.from_numpy(s))]
        t = _time_parts({
            "torch_plain_eager_us": lambda: model(st), "torch_plain_jit_us": lambda: plain_jit(st),
            "torch_fast_eager_us": lambda: fast(st), "torch_fast_jit_us": lambda: fast_jit(st),
            "numpy_float32_fast_us": lambda: np32.forward_one_segment_batch(s, seg),
            "numpy_float64_fast_us": lambda: np64.forward_one_segment_batch(s, seg),
            "torch_one_row_eager_us": lambda: model(st[:1]),
        }, block=BLOCK)

    def dev(out: tuple[np.ndarray, ...], r: list[np.ndarray]) -> float:
        return max(float(np.abs(np.asarray(a, dtype=np.float64) - b).max()) for a, b in zip(out, r, strict=True))

    return t | {"numpy_float32_vs_torch_max_abs_dev": dev(np32.forward_one_segment_batch(s, seg), ref),
                "numpy_float64_vs_torch_max_abs_dev": dev(np64.forward_one_segment_batch(s, seg), ref),
                "numpy_float64_vs_torch_float64_max_abs_dev": dev(np64.forward_one_segment_batch(s, seg), ref64)}


_MATMUL_OPS = ("mm", "addmm", "bmm", "baddbmm", "matmul", "linear")  # inference mode keeps matmul, linear whole
_TRANSCENDENTAL_OPS = ("tanh", "sigmoid", "gelu", "erf")
# The floor times each function's elements in the fastest implementation at hand (the fastest is the floor):
# σ(x) = (1 + tanh(x/2))/2 costs one tanh once the ½ lives in the weights (robot/model/numpy_fd.py), and
# GELU's transcendental part is one erf.
_TRANSCENDENTAL_IMPLS: dict[str, dict[str, Callable[[torch.Tensor], Any]]] = {
    "tanh": {"torch": torch.tanh, "numpy": lambda x: np.tanh(x.numpy())},
    "sigmoid": {"torch": torch.sigmoid, "numpy_tanh": lambda x: np.tanh(x.numpy())},
    "gelu": {"torch": F.gelu, "torch_erf": torch.special.erf},
    "erf": {"torch": torch.special.erf},
}


def _matmul_shape(name: str, args: tuple) -> tuple[int, int, int, int]:
    """(batch, m, k, n) of one matmul-family call: (b·)m×k times (b·)k×n."""
    if name == "linear":  # x (..., k) · W (n, k)ᵀ
        x, w = args[0], args[1]
        return 1, int(np.prod(x.shape[:-1], dtype=np.int64)), int(x.shape[-1]), int(w.shape[0])
    a, w = (args[1], args[2]) if name in ("addmm", "baddbmm") else (args[0], args[1])
    sa = (1,) * max(0, 2 - a.ndim) + tuple(a.shape)  # a vector is one row (torch or numpy operands)
    sw = tuple(w.shape) + (1,) * max(0, 2 - w.ndim)  # a vector is one column
    batch = int(np.prod(torch.broadcast_shapes(sa[:-2], sw[:-2]), dtype=np.int64))
    return batch, int(sa[-2]), int(sa[-1]), int(sw[-1])


class _OpRecorder(TorchDispatchMode):
    """The matmuls (their (batch, m, k, n)) and the transcendental elements a forward runs."""

    def __init__(self) -> None:
        super().__init__()
        self.matmuls: list[tuple[int, int, int, int]] = []
        self.transcendental: dict[str, int] = dict.fromkeys(_TRANSCENDENTAL_OPS, 0)

    def __torch_dispatch__(self, func: Any, types: Any, args: tuple = (), kwargs: dict | None = None) -> Any:
        name = func.overloadpacket.__name__
        if name in _MATMUL_OPS:
            self.matmuls.append(_matmul_shape(name, args))
        elif name in self.transcendental:
            self.transcendental[name] += int(args[0].numel())
        return func(*args, **(kwargs or {}))

    @property
    def flops(self) -> int:
        return int(sum(2 * b * m * k * n for b, m, k, n in self.matmuls))


def record_ops(fn: Callable[[], Any]) -> _OpRecorder:
    """Run ``fn`` once (inference mode) under an :class:`_OpRecorder` and return the recorder; the
    numpy FD program's matmuls (``robot.model.numpy_fd._matmul``, numpy's BLAS) are recorded too."""
    rec = _OpRecorder()
    plain = numpy_fd._matmul

    def recorded(a: np.ndarray, b: np.ndarray, **kw: Any) -> np.ndarray:
        rec.matmuls.append(_matmul_shape("matmul", (a, b)))
        return plain(a, b, **kw)

    numpy_fd._matmul = recorded
    try:
        with torch.inference_mode(), rec:
            fn()
    finally:
        numpy_fd._matmul = plain
    return rec


def _best_matmul_us(shape: tuple[int, int, int, int], repeat: int) -> float:
    """Median µs of one float32 matmul of this shape alone, warm, in the faster of torch and numpy."""
    b, m, k, n = shape
    g = torch.Generator().manual_seed(0)
    x, w = torch.randn(b, m, k, generator=g), torch.randn(b, k, n, generator=g)
    if b == 1:
        x, w = x[0], w[0]
    xn, wn = x.numpy(), w.numpy()
    t = _time_parts({"torch": lambda: torch.matmul(x, w), "numpy": lambda: np.matmul(xn, wn)}, repeat=repeat)
    return min(v["cpu"] for v in t.values())


def arithmetic_floor(fn: Callable[[], Any], transcendentals_of: Callable[[], Any] | None = None,
                     repeat: int = 200) -> dict[str, Any]:
    """What the network call ``fn`` cannot go below on this machine: its matmuls and transcendental
    elements (recorded as it runs; ``transcendentals_of``, a torch call of the same equations, counts
    the latter when ``fn`` computes them outside torch), each distinct matmul shape timed alone (warm,
    the faster of torch and numpy: weights hot in cache, no other operation), the transcendentals as
    one torch call per function over all their elements, and the same FLOPs at this machine's
    large-matrix rate (a 512³ float32 matmul, a rate these small shapes do not reach). CPU µs, one
    thread."""
    rec = record_ops(fn)
    elements = {k: v for k, v in record_ops(transcendentals_of or fn).transcendental.items() if v}
    shapes: dict[tuple[int, int, int, int], int] = {}
    for sh in rec.matmuls:
        shapes[sh] = shapes.get(sh, 0) + 1
    matmul_us = sum(c * _best_matmul_us(sh, repeat) for sh, c in shapes.items())
    big = _best_matmul_us((1, 512, 512, 512), max(10, repeat // 20))
    peak_gflops = 2 * 512**3 / big / 1e3
    tensors = {k: torch.randn(v) for k, v in elements.items()}
    impl = {f"{k}:{name}": (lambda f=f, x=tensors[k]: f(x))
            for k in elements for name, f in _TRANSCENDENTAL_IMPLS[k].items()}
    t = _time_parts(impl, repeat=repeat)
    best = {k: min((name for name in _TRANSCENDENTAL_IMPLS[k]), key=lambda name, k=k: t[f"{k}:{name}"]["cpu"])
            for k in elements}
    trans_us = sum(t[f"{k}:{name}"]["cpu"] for k, name in best.items())
    return {
        "matmul_calls": len(rec.matmuls), "distinct_matmul_shapes": len(shapes), "flops": rec.flops,
        "matmul_alone_us": matmul_us, "large_matrix_gflops": peak_gflops,
        "flops_at_large_matrix_rate_us": rec.flops / peak_gflops / 1e3,
        "transcendental_elements": elements, "transcendental_alone_us": trans_us,
        "transcendental_impl": best,
        "network_floor_us": matmul_us + trans_us,
    }


def _network_floors(model: Any, s: np.ndarray, seg: tuple[int, ...] | None, repeat: int = 200) -> dict[str, Any]:
    """:func:`arithmetic_floor` of the FD batch through the torch fast path and, for a
    SpatioCoupledNet, the numpy one (fewer FLOPs: the heads read each GRU direction only where it
    differs from the base row's); ``lowest`` names the lower."""
    torch_call = _torch_network_call(model, s, seg)
    out = {"torch": arithmetic_floor(torch_call, repeat=repeat)}
    if seg is not None and isinstance(model, SpatioCoupledNet):
        np32 = NumpySpatioCoupledNet.from_torch(model, np.float32)
        out["numpy_float32"] = arithmetic_floor(lambda: np32.forward_one_segment_batch(s, seg),
                                                transcendentals_of=torch_call, repeat=repeat)
    out["lowest"] = min(out, key=lambda k: out[k]["network_floor_us"])
    return out


def floor_verdict(floors: dict[str, Any], phy_median_ms: float) -> dict[str, Any]:
    """The step can be no faster than PHY's whole step plus the network's lowest floor (the rest
    of the J_net extraction and fusion counted as free): its ratio to PHY and whether the targets fit."""
    floor = floors[floors["lowest"]]
    step = phy_median_ms + floor["network_floor_us"] / 1e3
    at_rate = phy_median_ms + floor["flops_at_large_matrix_rate_us"] / 1e3
    return {"of": floors["lowest"], "phy_cpu_median_ms": phy_median_ms, "floor_step_ms": step, "floor_ratio_to_phy": step / phy_median_ms,
            "floor_step_at_large_matrix_rate_ms": at_rate,
            "floor_ratio_at_large_matrix_rate": at_rate / phy_median_ms,
            "median_target_reachable": bool(step <= TARGET_MEDIAN_MS),
            "ratio_target_reachable": bool(step / phy_median_ms <= TARGET_RATIO_TO_PHY)}


def _evaluation_wall() -> dict[str, Any]:
    """The default evaluation's recorded wall time: reports/metrics/tracking.json meta (written by
    the evaluate_summary stage from each item's wall_s), per controller and in total."""
    path = workdir_root() / "reports" / "metrics" / "tracking.json"
    if not path.exists():
        return {"error": f"{path.name} not found: run the evaluation first"}
    meta = json.loads(path.read_text()).get("meta", {})
    walls = meta.get("wall_s") or {}
    per: dict[str, float] = {}
    for item, w in walls.items():
        label = item.split("/")[0]
        per[label] = per.get(label, 0.0) + float(w or 0.0)
    return {"source": "reports/metrics/tracking.json meta.wall_s (the committed evaluation)",
            "total_wall_s": meta.get("total_wall_s"), "per_controller_wall_s": per, "per_item_wall_s": walls}


def _evaluation_steps(ev: EvaluateConfig) -> int:
    """Control steps of one controller in the default evaluation (tracking + gating + obstacle
    episodes, settling steps not counted)."""
    tr = ev.tracking
    return int(len(tr.levels) * tr.targets_per_level * tr.steps + ev.gating.steps + ev.obstacle.steps)


def network_verdict(breakdown: dict[str, Any], stats: dict[str, float]) -> dict[str, Any]:
    """Issue 30's targets for one controller: its network call (CPU µs, as the floor) within
    TARGET_NETWORK_TO_FLOOR × the lowest floor, and its p99 step within TARGET_P99_LOOP_SHARE of the
    control period (wall clock: the budget; thread CPU time beside it, free of preemption)."""
    floors = breakdown["arithmetic_floor"]
    floor = floors[floors["lowest"]]["network_floor_us"]
    net = breakdown["parts"]["network_us"]
    p99_target = TARGET_P99_LOOP_SHARE * STEP_NS / 1e6
    return {"network_cpu_us": net["cpu"], "network_wall_us": net["wall"], "floor_us": floor, "floor_of": floors["lowest"],
            "network_to_floor": net["cpu"] / floor, "target_network_to_floor": TARGET_NETWORK_TO_FLOOR,
            "network_meets_target": bool(net["cpu"] <= TARGET_NETWORK_TO_FLOOR * floor),
            "p99_ms": stats["p99_ms"], "cpu_p99_ms": stats["cpu_p99_ms"], "target_p99_ms": p99_target,
            "p99_meets_target": bool(stats["p99_ms"] <= p99_target),
            "cpu_p99_meets_target": bool(stats["cpu_p99_ms"] <= p99_target)}


def run() -> dict:
    torch.set_num_threads(1)
    threadpool_limits(limits=1, user_api="blas")  # numpy's matmuls on one thread too
    torch.set_flush_denormal(True)  # as in stages/evaluate.py
    p = load_checked()
    rc, cc = p.robot, control_with_actuation(p)
    geom, bounds = Geometry.from_config(rc), RackBounds.from_config(rc)
    n = geom.n_segments
    rng = np.random.default_rng(0)
    states = sample_feasible(rng, bounds, 64)
    targets = pcc_forward(sample_feasible(rng, bounds, 64), geom)[:, 1:, :2]
    out: dict[str, Any] = {
        "n_segments": n, "threads": torch.get_num_threads(), "niceness": os.nice(0),
        "loadavg_before": list(os.getloadavg()),
        "target_median_ms": TARGET_MEDIAN_MS, "target_p99_ms": TARGET_P99_MS,
        "target_ratio_to_phy": TARGET_RATIO_TO_PHY,
        "timing": f"controllers stepped in turn, {BLOCK} steps each; wall clock (perf_counter) and thread CPU time (thread_time)",
    }
    ctrls = {label: _controller(spec, rc, cc, p.model, n) for label, spec in _controllers(p).items()}
    t_ns, cpu_ns = _time_steps(ctrls, geom, states, targets, rng)
    out["loadavg_after_steps"] = list(os.getloadavg())
    _step_figures(out, ctrls, t_ns, cpu_ns)
    q, tgt = states[3], targets[3]
    out["breakdown"] = {label: _breakdown(ctrls[label][0], geom, bounds, float(rc.rate_limit_mm), q, tgt, rng)
                        for label in ("PHY", "HYBRID", "HYBRID-SS")}
    for b in out["breakdown"].values():
        if "arithmetic_floor" in b:  # the network's floor on this machine against this run's PHY step
            b["arithmetic_floor"]["verdict"] = floor_verdict(b["arithmetic_floor"], out["PHY"]["cpu_median_ms"])
    for label in ("PURE_NN", "HYBRID"):
        out[label]["jnet_fd_vs_autodiff"] = _fd_vs_autodiff(ctrls[label][1], cc, states[:8], geom, rng)
    out["evaluation_wall"] = _evaluation_wall()
    steps = _evaluation_steps(p.evaluate)  # the controllers' share of the default evaluation (not its wall time)
    out["evaluation_control_share"] = {"steps_per_controller": steps} | {
        f"{label}_s": steps * out[label]["median_ms"] / 1e3 for label in ctrls} | {
        f"{label}_cpu_s": steps * out[label]["cpu_median_ms"] / 1e3 for label in ctrls}
    out["loadavg_after"] = list(os.getloadavg())
    out["verdict"] = {label: network_verdict(out["breakdown"][label], out[label]) for label in ("HYBRID", "HYBRID-SS")}
    return out | _issue18_targets(out)


def _time_steps(ctrls: dict[str, Any], geom: Geometry, states: np.ndarray, targets: np.ndarray,
                rng: np.random.Generator) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """(wall ns, thread CPU ns) of STEPS steps per controller after WARMUP, in blocks of BLOCK steps per
    controller in turn (warm caches, shared load), on noisy PCC poses of the commanded racks."""
    k = {label: 0 for label in ctrls}

    def step(label: str) -> None:
        ctrl = ctrls[label][0]
        i = k[label] % states.shape[0]
        if i == 0:
            ctrl.reset(states[0])
        poses = pcc_forward(ctrl.q, geom)
        poses[:, :2] += rng.normal(0, 0.3, poses[:, :2].shape)
        t = k[label] * STEP_NS
        ctrl.step(poses, t - 70_000_000, t, targets[i])
        k[label] += 1

    t_ns = {label: np.empty(STEPS) for label in ctrls}
    cpu_ns = {label: np.empty(STEPS) for label in ctrls}
    for label in ctrls:
        for _ in range(WARMUP):
            step(label)
    for r0 in range(0, STEPS, BLOCK):  # blocks of steps per controller, in turn: warm caches, shared load
        for label in ctrls:
            for r in range(r0, min(r0 + BLOCK, STEPS)):
                t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
                step(label)
                t_ns[label][r], cpu_ns[label][r] = time.perf_counter_ns() - t0, time.thread_time_ns() - c0
    return t_ns, cpu_ns


def _step_figures(out: dict[str, Any], ctrls: dict[str, Any], t_ns: dict[str, np.ndarray],
                  cpu_ns: dict[str, np.ndarray]) -> None:
    """Each controller's step figures into ``out[label]``: stats, its network's backend, ratios to PHY."""
    for label, (ctrl, _, info) in ctrls.items():
        out[label] = _stats(t_ns[label], cpu_ns[label]) | info
        nj = _net_jacobian(ctrl)
        if nj is not None:
            out[label]["backend"] = nj.backend
            out[label]["jit_error"] = nj.jit_error
    phy, phy_cpu = out["PHY"]["median_ms"], out["PHY"]["cpu_median_ms"]
    for label in ctrls:
        out[label]["ratio_to_phy"] = out[label]["median_ms"] / phy
        out[label]["cpu_ratio_to_phy"] = out[label]["cpu_median_ms"] / phy_cpu


def _fd_vs_autodiff(model: Any, cc: ControlConfig, states: np.ndarray, geom: Geometry,
                    rng: np.random.Generator) -> dict[str, Any]:
    """The fd vs autodiff J_net of ``model`` on ``states`` (``compare_methods``), or the error that stopped it."""
    n = geom.n_segments
    st = []
    for qq in states:
        nodes = pcc_forward(qq, geom)
        st.append((qq, rng.normal(0, 0.5, 2 * n), relative_local_poses(nodes), local_jacobians(qq, geom),
                   nodes[0]))
    try:
        return compare_methods(model, cc.jnet, st, repeat=5)
    except Exception as e:  # noqa: BLE001 (a model torch.func cannot trace: report it)
        return {"error": f"{type(e).__name__}: {e}"[:300]}


def _issue18_targets(out: dict[str, Any]) -> dict[str, bool]:
    """Issue 18's targets (median, p99, ratio to PHY), wall clock and CPU time (blocked by the hardware)."""
    h = out["HYBRID-SS"]
    return {
        "hybrid_ss_meets_target": bool(h["median_ms"] <= TARGET_MEDIAN_MS and h["p99_ms"] <= TARGET_P99_MS
                                       and h["ratio_to_phy"] <= TARGET_RATIO_TO_PHY),
        "hybrid_ss_meets_target_in_cpu_time": bool(
            h["cpu_median_ms"] <= TARGET_MEDIAN_MS and h["cpu_p99_ms"] <= TARGET_P99_MS
            and h["cpu_ratio_to_phy"] <= TARGET_RATIO_TO_PHY),
        "hybrid_meets_target": bool(out["HYBRID"]["median_ms"] <= TARGET_MEDIAN_MS
                                    and out["HYBRID"]["p99_ms"] <= TARGET_P99_MS),
    }
