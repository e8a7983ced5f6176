"""J_net: the network's Jacobian ∂P(ΔX)/∂Δq_cmd through the FK layer (paper §III-C).

The network predicts local pose increments ΔX^(i) (segment i's node in node i−1's frame)
for a proposed step Δq_cmd. Chaining X_loc + ΔX through SE(2) (the FK layer) gives the
predicted global node positions P(Δq_cmd) ∈ R^{2N}; J_net,P = ∂P/∂Δq_cmd ∈ R^{2N×2N}.

Two extraction methods, chosen by ``control.jnet.method``:

* ``fd`` (the paper's): one batched forward pass of 1 + 2N rows (forward scheme: the base
  row plus one row per rack with Δq_cmd_j += ε) or 4N rows (central scheme); the FK layer
  runs in numpy on the batch.
* ``autodiff``: exact forward-mode derivatives with ``torch.func.jacfwd`` through the
  network and the torch FK layer (:mod:`robot.kinematics.torch_pcc`).

Two kinds (``control.jnet.kind``): ``one_step`` perturbs Δq_cmd only (the paper's
∂P/∂Δq_cmd); ``steady`` perturbs Δq_cmd and Δq_hist of the same rack together, the
displacement per unit command when the robot moves steadily (a lagging servo realises only part
of one step's command, so the one-step derivative is smaller than the robot's Jacobian and
shares its effect with Δq_hist; docs/control.md).

Both return the Jacobian of the prediction head alone (ΔX_net, used by the paper's fusion
J_fused = B_β J_phy,P + (I − B_β) J_net,P) and of the model's fused output ΔX_hybrid (used
by fusion "output", e.g. the residual ablation), plus β, ΔX_net and ΔX_hybrid at the base.
:func:`compare_methods` measures their agreement and cost (benchmarks/control_step.py).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from threadpoolctl import threadpool_limits
from torch.func import jacfwd

from robot.control.config import JnetConfig
from robot.data.schema import build_segment_inputs
from robot.kinematics import torch_pcc
from robot.model.numpy_net import NumpySpatioCoupledNet
from robot.model.spatiocoupled import SpatioCoupledNet

_DQ_HIST = slice(2, 4)  # Δq_hist columns of the 15 per-segment inputs (SPEC §2 order)
_DQ_CMD = slice(7, 9)  # Δq_cmd columns


@dataclass
class NetEval:
    """What one evaluation of the network at the current state gives the controller."""

    j_net: np.ndarray  # (2N, 2N) ∂P(X_loc + ΔX_net)/∂Δq_cmd
    j_out: np.ndarray  # (2N, 2N) ∂P(X_loc + ΔX_hybrid)/∂Δq_cmd
    beta: np.ndarray  # (N, 3) gate at the base row
    dx_net: np.ndarray  # (N, 3) ΔX_net at the base row
    dx_hybrid: np.ndarray  # (N, 3) ΔX_hybrid at the base row


def chain_positions(x_loc: np.ndarray, base: np.ndarray) -> np.ndarray:
    """FK layer in numpy: local poses (B, N, 3), base pose (3,) → node 1..N positions (B, 2N).

    The SE(2) chain of :func:`robot.kinematics.compose_local_poses` (equal to it, tested) in
    complex numbers: segment j's world displacement is (x + iy)_loc,j · e^{−iφ_{j−1}}, the
    positions their running sum, and the complex result viewed as float pairs is the (x, y)
    layout J_net needs; ≈ 10 calls instead of ≈ 20 (speed, #30).
    """
    b, n = x_loc.shape[0], x_loc.shape[1]
    phi = np.cumsum(x_loc[..., 2], -1)
    phi -= x_loc[..., 2]  # φ_{j−1} − φ_0: the headings before each segment
    phi += base[2]
    rot = np.multiply(phi, -1j, out=np.empty((b, n), np.complex128))  # C order: the view below needs it
    np.exp(rot, out=rot)
    rot *= x_loc[..., 0] + 1j * x_loc[..., 1]
    pos = np.cumsum(rot, -1, out=np.empty_like(rot))
    pos += complex(base[0], base[1])
    return pos.view(np.float64).reshape(b, 2 * n)


def segment_features(
    q_t: np.ndarray, dq_hist: np.ndarray, x_loc: np.ndarray, dq_cmd: np.ndarray, jloc: np.ndarray
) -> np.ndarray:
    """The (N, 15) network input of one state through the shared builder (robot.data.schema)."""
    n = x_loc.shape[0]
    return build_segment_inputs(
        q_t.reshape(1, 2 * n), dq_hist.reshape(1, 2 * n), x_loc.reshape(1, n, 3),
        dq_cmd.reshape(1, 2 * n), jloc.reshape(1, n, 3, 2),
    )[0]


# ---- speed (#18): FD batches whose rows each perturb one segment ------------------------------


def _one_segment_rows(s: torch.Tensor) -> tuple[int, ...] | None:
    """The segment each row s[1:] changes w.r.t. s[0], or None if some row changes several."""
    if s.shape[0] < 2:
        return None
    a = s.detach().numpy()
    diff = (a[1:] != a[:1]).any(-1)  # (R, N)
    seg = diff.argmax(-1)  # a row equal to the base counts as segment 0's
    if np.count_nonzero(diff) > np.count_nonzero(diff[np.arange(diff.shape[0]), seg]):
        return None  # some row changes several segments
    return tuple(seg.tolist())


def _frozen(tr: Any) -> Any:
    """The trace with its weights folded in and inference passes run (≈ 5 % faster here), else as is."""
    try:
        return torch.jit.optimize_for_inference(torch.jit.freeze(tr.eval()))
    except Exception:  # noqa: BLE001 (freezing is an optimisation: keep the plain trace)
        return tr


class _SegmentPerturbations(torch.nn.Module):
    """forward(s (1+R, N, 15)) → the model's outputs through its one-segment fast path, for
    batches whose row 1+r differs from row 0 in segment ``seg[r]`` only (traceable)."""

    def __init__(self, model: torch.nn.Module, seg: tuple[int, ...]) -> None:
        super().__init__()
        self.model, self.seg = model, seg

    def forward(self, s: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return tuple(self.model.forward_one_segment_batch(s, self.seg))


# ---- end speed (#18) ------------------------------------------------------------------------


class NetJacobian:
    """Evaluate a model (``forward(s: (B, N, 15)) -> ModelOutput``) and its position Jacobian."""

    def __init__(self, model: Any, cfg: JnetConfig) -> None:
        self.model = model
        self.cfg = cfg
        try:
            p = next(iter(model.parameters()))
            self.dtype = p.dtype
        except (StopIteration, AttributeError):
            self.dtype = torch.float32
        if hasattr(model, "eval"):
            model.eval()
        self._traced: Any | None = None
        self._traced_key: tuple | None = None
        self._fast: _SegmentPerturbations | None = None
        self.jit_error: str | None = None
        self.backend = cfg.backend
        self._np: NumpySpatioCoupledNet | None = None
        if self.backend != "torch":  # the same network in numpy, weights exported once (speed, #18)
            if not isinstance(model, SpatioCoupledNet):
                raise ValueError(f"control.jnet.backend {self.backend!r} runs a SpatioCoupledNet, got "
                                 f"{type(model).__name__}: use backend torch")
            self._np = NumpySpatioCoupledNet.from_torch(model, np.float32 if self.backend == "numpy_float32"
                                                        else np.float64)
            # its matmuls run in numpy's BLAS, whose threads would default to the core count (a
            # 65-row matmul then wakes a second thread): they follow torch's, i.e. control.threads
            threadpool_limits(limits=torch.get_num_threads(), user_api="blas")

    # ---- speed (#18): the network call of the FD batch ------------------------------------
    def _forward(self, s: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """(dx_hybrid, dx_net, dx_nom, beta) of the batch s (B, N, 15); row 0 is the base row.

        When every other row differs from row 0 in one segment only (every FD perturbation
        moves one rack's inputs) and the model has ``forward_one_segment_batch``, that fast
        path computes the same outputs with the unperturbed segments' work shared; otherwise
        the plain batched forward. ``jit``: a torch.jit trace of whichever path (frozen when
        possible), checked against the eager plain forward on this batch (else eager, reason in
        ``jit_error``); retraced when the batch's row count or row pattern changes. torch keeps
        every trace for the life of the process (≈ 3 MB each, issue 30): a process that builds
        thousands of torch-backend controllers should set ``jit: false``.
        """
        seg = _one_segment_rows(s) if hasattr(self.model, "forward_one_segment_batch") else None
        fn = self.model
        if seg is not None:
            if self._fast is None or self._fast.seg != seg:
                self._fast = _SegmentPerturbations(self.model, seg)
            fn = self._fast
        if self.cfg.jit and self.jit_error is None and isinstance(self.model, torch.nn.Module):
            key = (s.shape[0], seg)
            if self._traced_key != key:
                try:
                    with torch.no_grad(), warnings.catch_warnings():
                        warnings.simplefilter("ignore")  # jit.trace is deprecated in torch 2.13 (still works)
                        tr = torch.jit.trace(fn, s, check_trace=False)
                        tr = _frozen(tr)
                        a, b = tuple(self.model(s)), tuple(tr(s))
                    if not all(torch.allclose(x, y, rtol=1e-5, atol=1e-6, equal_nan=True) for x, y in zip(a, b, strict=True)):
                        raise RuntimeError("traced outputs differ from eager")
                    self._traced, self._traced_key = tr, key
                except Exception as e:  # noqa: BLE001 (any tracing failure: stay eager)
                    self.jit_error = f"{type(e).__name__}: {e}"[:300]
            if self._traced is not None and self._traced_key == key:
                return tuple(self._traced(s))
        return tuple(fn(s))

    def network(self, s: np.ndarray, seg: tuple[int, ...] | None = None) -> tuple[np.ndarray, ...]:
        """(dx_hybrid, dx_net, dx_nom, beta) of the batch s (B, N, 15) as float64 arrays.

        ``seg``: the segment each row s[1:] differs from s[0] in (the FD batch's rows each
        perturb one rack), which the numpy backend's one-segment fast path needs; the torch
        backend detects it (:meth:`_forward`). Backend per ``control.jnet.backend``."""
        if self._np is not None:
            out = (self._np.forward(s) if seg is None else self._np.forward_one_segment_batch(s, seg))
            return tuple(np.asarray(x, dtype=np.float64) for x in out)
        with torch.inference_mode():
            out = self._forward(torch.from_numpy(s).to(self.dtype))
        return tuple(x.detach().to(torch.float64).numpy() for x in out)

    # ------------------------------------------------------------------ public

    def evaluate(
        self, q_t: np.ndarray, dq_hist: np.ndarray, x_loc: np.ndarray, jloc: np.ndarray,
        base_pose: np.ndarray, dq_base: np.ndarray | None = None, method: str | None = None,
        kind: str | None = None, eps_mm: float | None = None,
    ) -> NetEval:
        """Network outputs and Jacobians at the state; Δq_cmd linearised at ``dq_base`` (default 0).

        ``kind``/``eps_mm`` override the config's (one_step | steady; the FD step of that kind)."""
        n = x_loc.shape[0]
        dq0 = np.zeros(2 * n) if dq_base is None else np.asarray(dq_base, dtype=np.float64)
        s0 = segment_features(q_t, dq_hist, x_loc, dq0, jloc)
        kind = kind or self.cfg.kind
        if kind not in ("one_step", "steady"):
            raise ValueError(f"control.jnet.kind: {kind!r} is not one_step or steady")
        if (method or self.cfg.method) == "autodiff":
            return self._autodiff(s0, x_loc, base_pose, kind)
        c = self.cfg
        cfg_eps, scheme = (c.steady_eps_mm, c.steady_scheme) if kind == "steady" else (c.eps_mm, c.scheme)
        return self._fd(s0, x_loc, base_pose, kind, cfg_eps if eps_mm is None else eps_mm, scheme)

    # ------------------------------------------------------------------ methods

    def _fd(self, s0: np.ndarray, x_loc: np.ndarray, base: np.ndarray, kind: str, eps: float,
            scheme: str) -> NetEval:
        n = s0.shape[0]
        m = 2 * n
        central = scheme == "central"
        rows = 1 + (2 * m if central else m)
        s = np.repeat(s0[None], rows, 0)
        idx = np.arange(m)
        for cols in ((_DQ_CMD, _DQ_HIST) if kind == "steady" else (_DQ_CMD,)):
            dq = s[:, :, cols].reshape(rows, m)  # a copy
            dq[1 + idx, idx] += eps
            if central:
                dq[1 + m + idx, idx] -= eps
            s[:, :, cols] = dq.reshape(rows, n, 2)
        seg = tuple(int(j) for j in idx // 2) * (2 if central else 1)  # row 1 + r moves rack r mod 2N
        dx_hyb, dx_net, _nom, beta = self.network(s, seg)
        beta = beta[0]
        both = np.concatenate([dx_net, dx_hyb], 0) + x_loc[None]
        with np.errstate(invalid="ignore", over="ignore"):  # a broken network is caught by the caller
            p = chain_positions(both, base)
            p_net, p_hyb = p[:rows], p[rows:]
            if central:
                j_net = (p_net[1 : 1 + m] - p_net[1 + m :]).T / (2 * eps)
                j_out = (p_hyb[1 : 1 + m] - p_hyb[1 + m :]).T / (2 * eps)
            else:
                j_net = (p_net[1:] - p_net[0]).T / eps
                j_out = (p_hyb[1:] - p_hyb[0]).T / eps
        return NetEval(j_net, j_out, beta, dx_net[0], dx_hyb[0])

    def _autodiff(self, s0: np.ndarray, x_loc: np.ndarray, base: np.ndarray, kind: str = "one_step") -> NetEval:
        n = s0.shape[0]
        st = torch.from_numpy(s0).to(self.dtype)
        xl = torch.from_numpy(x_loc).to(self.dtype)
        bt = torch.from_numpy(np.asarray(base, dtype=np.float64)).to(self.dtype)
        steady = kind == "steady"
        u0 = torch.zeros(2 * n, dtype=self.dtype)  # the perturbation: added to Δq_cmd (and Δq_hist)

        def f(u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            du = u.reshape(n, 2)
            hist = st[:, _DQ_HIST] + du if steady else st[:, _DQ_HIST]
            s = torch.cat([st[:, :2], hist, st[:, 4:7], st[:, _DQ_CMD] + du, st[:, 9:]], -1)[None]
            out = self.model(s)
            x = torch.cat([xl[None] + out.dx_net, xl[None] + out.dx_hybrid], 0)
            p = torch_pcc.compose_local_poses(x, bt)[:, 1:, :2].reshape(2, 2 * n)
            return p, (out.dx_net[0], out.dx_hybrid[0], out.beta[0])

        jac, (dxn, dxh, beta) = jacfwd(f, has_aux=True)(u0)
        j = jac.detach().to(torch.float64).numpy()  # (2, 2N, 2N)
        as_np = [t.detach().to(torch.float64).numpy() for t in (dxn, dxh, beta)]
        return NetEval(j[0], j[1], as_np[2], as_np[0], as_np[1])


def compare_methods(
    model: Any, cfg: JnetConfig, states: list[tuple[np.ndarray, ...]], repeat: int = 1,
    kind: str | None = None,
) -> dict[str, float]:
    """Max |J_fd − J_autodiff| and median time of each method over ``states``.

    Each state is (q_t, dq_hist, x_loc, jloc, base_pose). Returns max_abs_dev, rel_dev
    (max deviation over max |J|), fd_median_ms, autodiff_median_ms.
    """
    nj = NetJacobian(model, cfg)
    dev, scale, t_fd, t_ad = 0.0, 0.0, [], []
    for st in states:
        for _ in range(repeat):
            t0 = time.perf_counter()
            a = nj.evaluate(*st, method="fd", kind=kind)
            t1 = time.perf_counter()
            b = nj.evaluate(*st, method="autodiff", kind=kind)
            t2 = time.perf_counter()
            t_fd.append(t1 - t0)
            t_ad.append(t2 - t1)
        dev = max(dev, float(np.max(np.abs(a.j_net - b.j_net))), float(np.max(np.abs(a.j_out - b.j_out))))
        scale = max(scale, float(np.max(np.abs(b.j_out))))
    return {
        "max_abs_dev": dev,
        "rel_dev": dev / max(scale, 1e-12),
        "fd_median_ms": float(np.median(t_fd) * 1e3),
        "autodiff_median_ms": float(np.median(t_ad) * 1e3),
    }
