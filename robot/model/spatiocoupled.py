"""SpatioCoupledNet (paper §III-A): local experts → Bi-GRU across segments → gated dual head.

One file, nanoGPT style. Shapes: B batch, N segments (from the data, never fixed), F = 15
per-segment inputs (SPEC §2 order, :mod:`robot.data.schema`), E = expert width (128),
G = GRU width per direction (128), Z = E + 2G + 6 (390).

    s (B, N, 15) raw ──normalise (buffers)──► s_n
    s_n ─► experts: N independent MLPs, run as one batched matmul ─► h (B, N, E)
    h   ─► Bi-GRU over the segment axis (base → tip and tip → base) ─► H (B, N, 2G)
    z = [h, H, vec J_phy (normalised)] (B, N, Z)
    z ─► prediction head ─► ΔX_net (B, N, 3)  (scaled back to mm, mm, rad)
    z ─► gate head ─► β = sigmoid(·) (B, N, 3), bias initialised so β ≈ gate_prior
    ΔX_nom = J_phy^(i) Δq_cmd^(i) from the raw inputs
    ΔX_hybrid = β ⊙ ΔX_nom + (1 − β) ⊙ ΔX_net

Every ΔX is the *local* pose increment of segment i (node i in node i−1's frame) from t to
t+1. The model takes raw features: the normalisation statistics live in buffers (set from
the features stage's stats.json by :func:`robot.model.data.normalisation_from_stats`), so the
controller passes values as it measures them.

Gate modes (:mod:`robot.model.config`): hybrid (learned β), pure_nn (β ≡ 0), phy (β ≡ 1,
PCC exactly, the network is not run), residual (ΔX_nom + ΔX_net; ``beta`` reported as 1),
scalar_gate (one β per segment), no_gru (z = [h, vec J]), uni_gru (base→tip GRU of width
2G, so Z is unchanged), no_fk_loss (hybrid's network; the loss drops L_global).
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from robot.data.schema import INPUT_WIDTH
from robot.model.config import ModelConfig, mode_spec

# Column slices of the 15 per-segment inputs (SPEC §2 order).
Q_T = slice(0, 2)
DQ_HIST = slice(2, 4)
X_LOC = slice(4, 7)
DQ_CMD = slice(7, 9)
J_PHY = slice(9, 15)


class ModelOutput(NamedTuple):
    """Per-segment local pose increments t → t+1 and the gate, each (B, N, 3): mm, mm, rad."""

    dx_hybrid: torch.Tensor  # the model's prediction (what the loss and the controller use)
    dx_net: torch.Tensor  # the prediction head alone (zeros in phy mode)
    dx_nom: torch.Tensor  # J_phy^(i) Δq_cmd^(i)
    beta: torch.Tensor  # gate in [0, 1] (0 for pure_nn, 1 for phy and residual)


def nominal_increment(s: torch.Tensor) -> torch.Tensor:
    """ΔX_nom = J_phy^(i) Δq_cmd^(i) from raw features: s (..., N, 15) → (..., N, 3)."""
    jac = s[..., J_PHY].unflatten(-1, (3, 2))  # (..., N, 3, 2), row-major vec
    return (jac * s[..., None, DQ_CMD]).sum(-1)  # (..., N, 3)


class SegmentLinear(nn.Module):
    """N independent Linear(d_in, d_out) layers applied at once: (N, B, d_in) → (N, B, d_out)."""

    def __init__(self, n: int, d_in: int, d_out: int) -> None:
        super().__init__()
        bound = 1.0 / math.sqrt(d_in)  # nn.Linear's default init, per segment
        self.weight = nn.Parameter(torch.empty(n, d_in, d_out).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(n, 1, d_out).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)  # (N, B, d_out)


class SegmentLayerNorm(nn.Module):
    """LayerNorm over features with a separate affine per segment: (N, B, D) → (N, B, D)."""

    def __init__(self, n: int, d: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.ones(n, 1, d))
        self.bias = nn.Parameter(torch.zeros(n, 1, d))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.addcmul(self.bias, F.layer_norm(x, x.shape[-1:]), self.weight)


class ExpertBlock(nn.Module):
    """Residual block of every expert: h + W2 GELU(LN(W1 h)), (N, B, E) → (N, B, E)."""

    def __init__(self, n: int, d: int) -> None:
        super().__init__()
        self.fc1 = SegmentLinear(n, d, d)
        self.ln = SegmentLayerNorm(n, d)
        self.fc2 = SegmentLinear(n, d, d)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return h + self.fc2(F.gelu(self.ln(self.fc1(h))))


class Experts(nn.Module):
    """The local expert stage: one MLP per segment, batched. (N, B, 15) → (N, B, E)."""

    def __init__(self, n: int, cfg: ModelConfig) -> None:
        super().__init__()
        e = cfg.expert_hidden
        self.fc_in = SegmentLinear(n, INPUT_WIDTH, e)
        self.ln_in = SegmentLayerNorm(n, e)
        self.blocks = nn.ModuleList(ExpertBlock(n, e) for _ in range(cfg.expert_blocks))
        self.ln_out = SegmentLayerNorm(n, e)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = F.gelu(self.ln_in(self.fc_in(x)))  # (N, B, E)
        for block in self.blocks:
            h = block(h)
        return self.ln_out(h)


class SegmentGRU(nn.Module):
    """GRU over the segment axis; both directions share one batched matmul per step.

    Same equations and gate order (r, z, n) as ``nn.GRU`` (tested against it). Works in the
    segment-major layout of the experts and avoids slicing big tensors (whose backward would
    zero-fill full-size gradients): ≈ 2× faster than ``nn.GRU`` for small batches on CPU and
    several times faster in training. h (N, B, E) → H (N, B, D·G), D = 2 directions
    (features [base→tip | tip→base]) or 1 (base→tip).
    """

    def __init__(self, d_in: int, d_hidden: int, bidirectional: bool = True) -> None:
        super().__init__()
        d, g = (2 if bidirectional else 1), d_hidden
        self.n_dir, self.hidden = d, g
        bound = 1.0 / math.sqrt(g)  # nn.GRU's default init
        self.w_ih = nn.Parameter(torch.empty(d, d_in, 3 * g).uniform_(-bound, bound))
        self.b_ih = nn.Parameter(torch.empty(d, 1, 3 * g).uniform_(-bound, bound))
        self.w_hh = nn.Parameter(torch.empty(d, g, 3 * g).uniform_(-bound, bound))
        self.b_hh = nn.Parameter(torch.empty(d, 1, 3 * g).uniform_(-bound, bound))

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        n, b, e = h.shape
        d, g = self.n_dir, self.hidden
        # Input projections of every step, both directions, in one batched matmul; direction 1
        # reads the segments tip → base.
        seq = torch.stack([h, h.flip(0)]) if d == 2 else h[None]  # (D, N, B, E)
        gi = torch.baddbmm(self.b_ih, seq.reshape(d, n * b, e), self.w_ih).view(d, n, b, 3 * g)
        state = None  # h_0 = 0
        outs = []
        for x in gi.unbind(1):  # N × (D, B, 3G)
            i_rz, i_n = x.split([2 * g, g], -1)
            if state is None:  # W_hh h_0 = 0: only the bias
                h_rz, h_n = self.b_hh.split([2 * g, g], -1)
            else:
                h_rz, h_n = torch.baddbmm(self.b_hh, state, self.w_hh).split([2 * g, g], -1)
            r, z = torch.sigmoid(i_rz + h_rz).chunk(2, -1)  # reset and update gates (D, B, G)
            cand = torch.tanh(torch.addcmul(i_n, r, h_n))
            # h' = (1 − z) ⊙ n + z ⊙ h
            if state is None:
                state = cand - z * cand
            else:
                if state.dtype != cand.dtype:  # under autocast the first step may differ
                    state = state.to(cand.dtype)
                state = torch.lerp(cand, state, z)
            outs.append(state)
        out = torch.stack(outs, 1)  # (D, N, B, G), step order
        if d == 1:
            return out[0]
        fwd, bwd = out.unbind(0)
        return torch.cat([fwd, bwd.flip(0)], -1)  # (N, B, 2G), segment order

    def forward_perturbed(self, h: torch.Tensor, pick: torch.Tensor | None = None) -> torch.Tensor:
        """The GRU of a base row and P one-segment variants per segment, sharing unchanged states.

        h (N, 1+P, E): column 0 the base row's expert outputs, columns 1..P the P perturbed
        variants of each segment's. The rows are the base and, for every segment j and
        variant p, the base with segment j's expert output replaced by h[j, 1+p]. Such a row's
        base→tip states before j and tip→base states after j are the base row's, so step k of
        a direction runs only on the base row and the rows whose perturbed segment is already
        behind: 1 + (k+1)P rows instead of 1 + NP (N+1 steps per row instead of 2N).
        Returns H (N, 1+NP, D·G), rows [base, (j=0, p=0..P−1), (j=1, ...), ...], equal to
        ``forward`` on those rows; or, with ``pick`` (:func:`_perturbed_gru_pick`), the rows it
        picks (N, B', D·G) in one gather.
        """
        n, c, e = h.shape
        p = c - 1
        d, g = self.n_dir, self.hidden
        rows = 1 + n * p
        step_rows = _perturbed_gru_inputs(n, p)
        seq = torch.stack([h, h.flip(0)]) if d == 2 else h[None]  # (D, N, 1+P, E), step order
        gi = torch.baddbmm(self.b_ih, seq.reshape(d, n * c, e), self.w_ih)  # (D, N(1+P), 3G)
        # Each direction orders its rows by the step that perturbs them (base row first): at step k
        # the base row and the kP rows perturbed earlier see the base input, the next P rows their own.
        gi = gi.index_select(1, step_rows).view(d, n, rows, 3 * g)  # (D, N, 1+NP, 3G)
        # out[:, k]: states after step k; rows not yet perturbed hold the base row's state, which is
        # also where a row's own recurrence starts at its perturbed step.
        out = h.new_empty(d, n, rows, g)
        for k in range(n):
            a = 1 + (k + 1) * p  # active rows
            i_rz, i_n = gi[:, k, :a].split([2 * g, g], -1)
            dst = out[:, k, :a]
            if k == 0:  # W_hh h_0 = 0: only the bias
                h_rz, h_n = self.b_hh.split([2 * g, g], -1)
            else:
                prev = out[:, k - 1, :a]  # (D, a, G)
                h_rz, h_n = torch.baddbmm(self.b_hh, prev, self.w_hh).split([2 * g, g], -1)
            r, z = torch.sigmoid(i_rz + h_rz).chunk(2, -1)  # reset and update gates (D, a, G)
            cand = torch.tanh(torch.addcmul(i_n, r, h_n))
            if k == 0:  # h' = (1 − z) ⊙ n + z ⊙ h
                torch.sub(cand, z * cand, out=dst)
            else:
                torch.lerp(cand, prev, z, out=dst)
            if a < rows:
                out[:, k, a:] = dst[:, :1]
        if pick is None:
            pick = _perturbed_gru_pick(n, p, d, torch.arange(rows))
        # (step, row in step order) of each direction → (segment, row) with [fwd | bwd] features
        return out.view(-1, g).index_select(0, pick).view(n, -1, d * g)

    def load_from_nn_gru(self, gru: nn.GRU) -> None:
        """Copy the weights of a one-layer ``nn.GRU`` (same direction count) into this module."""
        sfx = ["", "_reverse"][: self.n_dir]
        with torch.no_grad():
            self.w_ih.copy_(torch.stack([getattr(gru, f"weight_ih_l0{x}").t() for x in sfx]))
            self.b_ih.copy_(torch.stack([getattr(gru, f"bias_ih_l0{x}")[None] for x in sfx]))
            self.w_hh.copy_(torch.stack([getattr(gru, f"weight_hh_l0{x}").t() for x in sfx]))
            self.b_hh.copy_(torch.stack([getattr(gru, f"bias_hh_l0{x}")[None] for x in sfx]))


class DualHead(nn.Module):
    """The prediction head and the gate head: two independent 2-layer MLPs shared by all
    segments, evaluated together (one matmul for both first layers, one batched matmul for
    both second layers). z (N, B, Z) → (raw ΔX_net head output, gate logits), each (B, N, 3).
    """

    def __init__(self, d_in: int, d_hidden: int) -> None:
        super().__init__()
        self.hidden = d_hidden
        self.fc1 = nn.Linear(d_in, 2 * d_hidden)  # [pred | gate] first layers
        self.ln_weight = nn.Parameter(torch.ones(2, d_hidden))
        self.ln_bias = nn.Parameter(torch.zeros(2, d_hidden))
        bound = 1.0 / math.sqrt(d_hidden)
        self.fc2_weight = nn.Parameter(torch.empty(2, d_hidden, 3).uniform_(-bound, bound))
        self.fc2_bias = nn.Parameter(torch.empty(2, 1, 3).uniform_(-bound, bound))

    def forward(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.from_first_layer(self.fc1(z))

    def from_first_layer(self, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The heads after fc1: pre-activations a (N, B, 2·hh) → (raw ΔX_net, gate logits) (B, N, 3)."""
        n, b, _ = a.shape
        a = a.reshape(n * b, 2, self.hidden)  # (NB, 2, hh)
        a = F.gelu(torch.addcmul(self.ln_bias, F.layer_norm(a, a.shape[-1:]), self.ln_weight))
        pred, gate = torch.baddbmm(self.fc2_bias, a.transpose(0, 1), self.fc2_weight).unbind(0)  # (NB, 3)
        return pred.view(n, b, 3).transpose(0, 1), gate.view(n, b, 3).transpose(0, 1)


@functools.lru_cache(maxsize=64)
def _perturbed_gru_inputs(n: int, p: int) -> torch.Tensor:
    """(N(1+NP),) into the N(1+P) input projections of :meth:`SegmentGRU.forward_perturbed`:
    the input of each row at step k (rows in step order: base, then the P rows perturbed at
    step 0, at step 1, ...)."""
    rows = 1 + n * p
    step_rows = torch.zeros(n, rows, dtype=torch.long)
    for k in range(n):
        step_rows[k] = k * (1 + p)  # the base input of step k ...
        step_rows[k, 1 + k * p : 1 + (k + 1) * p] = k * (1 + p) + 1 + torch.arange(p)  # ... but its own rows
    return step_rows.reshape(-1)


def _perturbed_gru_pick(n: int, p: int, d: int, big: torch.Tensor) -> torch.Tensor:
    """Gather index of :meth:`SegmentGRU.forward_perturbed`'s output rows.

    ``big`` (B',) the big rows wanted (0 the base, 1 + jP + v variant v of segment j). For each
    segment k and wanted row: the base→tip state after step k (row order j) and, when D = 2,
    the tip→base state after step N−1−k (row order N−1−j), adjacent so that the gather's
    (N·B'·D, G) result views as (N, B', D·G).
    """
    rows = 1 + n * p
    blk, var = (big - 1).div(max(p, 1), rounding_mode="floor"), (big - 1).remainder(max(p, 1))
    fwd = torch.arange(n)[:, None] * rows + big[None]  # (N, B')
    if d == 1:
        return fwd.reshape(-1)
    row_bwd = torch.where(big == 0, 0, 1 + (n - 1 - blk) * p + var)  # row (j, v) → 1 + (N−1−j)P + v
    bwd = (n + torch.arange(n - 1, -1, -1)[:, None]) * rows + row_bwd[None]
    return torch.stack([fwd, bwd], -1).reshape(-1)


class _PerturbationPlan(NamedTuple):
    """Where the rows of a one-segment perturbation batch live (R rows, P = most rows of a segment).

    Expert variants: segment j's column 0 is the base row, columns 1..P its perturbed rows
    (padding repeats the base). GRU rows ("big"): 0 the base, 1 + j·P + v variant v of j.
    Everything after the GRU is in the caller's row order (0 the base, 1 + r row r).
    """

    x_idx: torch.Tensor  # (N(1+P),) into [base (N rows); rows (R)]: the experts' inputs
    s_idx: torch.Tensor  # (N(1+P),) into the full batch s (1+R, N, 15) flattened to (·, 15)
    head_idx: torch.Tensor  # (N(1+R),) segment k's expert variant on each output row
    gru_pick: dict[int, torch.Tensor]  # directions → forward_perturbed's pick of the output rows

    @staticmethod
    def build(seg: tuple[int, ...], n: int) -> _PerturbationPlan:
        count = [0] * n
        slot = []  # (segment, variant) of every row
        for j in seg:
            slot.append((j, count[j]))
            count[j] += 1
        p = max(count)
        x_idx = torch.arange(n)[:, None].repeat(1, 1 + p)  # base row j of the stack by default
        s_idx = x_idx.clone()  # row 0, segment j of s
        variant = torch.zeros(n, 1 + len(seg), dtype=torch.long)  # expert variant of segment k on a row
        big = torch.zeros(1 + len(seg), dtype=torch.long)  # GRU row of each output row
        for r, (j, v) in enumerate(slot):
            x_idx[j, 1 + v] = n + r
            s_idx[j, 1 + v] = (1 + r) * n + j
            variant[j, 1 + r] = 1 + v
            big[1 + r] = 1 + j * p + v
        head_idx = (torch.arange(n)[:, None] * (1 + p) + variant).reshape(-1)
        picks = {d: _perturbed_gru_pick(n, p, d, big) for d in (1, 2)}
        return _PerturbationPlan(x_idx.reshape(-1), s_idx.reshape(-1), head_idx, picks)


class SpatioCoupledNet(nn.Module):
    """The paper's network for N segments in one gate mode; ``forward(s) -> ModelOutput``."""

    def __init__(self, cfg: ModelConfig, n_segments: int, mode: str = "hybrid") -> None:
        super().__init__()
        if n_segments < 1:
            raise ValueError(f"n_segments must be >= 1, got {n_segments}")
        self.cfg, self.n_segments, self.mode = cfg, n_segments, mode
        self.spec = mode_spec(mode)
        self._plans: dict[tuple[int, ...], _PerturbationPlan] = {}  # forward_segment_perturbations
        n, e, g = n_segments, cfg.expert_hidden, cfg.gru_hidden

        # Normalisation of raw inputs and scale of ΔX_net (set from stats.json; identity here).
        self.register_buffer("in_mean", torch.zeros(n, INPUT_WIDTH))
        self.register_buffer("in_std", torch.ones(n, INPUT_WIDTH))
        self.register_buffer("out_scale", torch.ones(n, 3))

        self.experts = Experts(n, cfg)
        if self.spec.gru == "bi":
            self.gru: SegmentGRU | None = SegmentGRU(e, g, bidirectional=True)
        elif self.spec.gru == "uni":
            self.gru = SegmentGRU(e, 2 * g, bidirectional=False)  # same width of H as the Bi-GRU
        else:
            self.gru = None
        z = e + (2 * g if self.gru is not None else 0) + 6  # 390 for the defaults
        self.z_dim = z
        self.heads = DualHead(z, cfg.head_hidden)  # prediction head [0] and gate head [1]
        with torch.no_grad():
            # Start at the prior: the gate outputs sigmoid(bias) = gate_prior for any input,
            # and the prediction head outputs ≈ 0 (hybrid ≈ PCC; pure_nn starts near "no motion").
            self.heads.fc2_weight[1].zero_()
            self.heads.fc2_bias[1].fill_(math.log(cfg.gate_prior / (1.0 - cfg.gate_prior)))
            self.heads.fc2_weight[0].mul_(0.01)
            self.heads.fc2_bias[0].zero_()

    # ------------------------------------------------------------------ normalisation

    def set_normalisation(self, in_mean: torch.Tensor, in_std: torch.Tensor, out_scale: torch.Tensor) -> None:
        """Set the buffers: in_mean, in_std (N, 15) of the raw inputs, out_scale (N, 3) of ΔX.

        Standard deviations below 1e-5 (constant columns, e.g. J_phy's θ row ±1/c_i) count as 1,
        so a constant column stays ≈ 0 after normalisation instead of amplifying rounding.
        """
        n = self.n_segments
        for name, val, shape in (("in_mean", in_mean, (n, INPUT_WIDTH)), ("in_std", in_std, (n, INPUT_WIDTH)),
                                 ("out_scale", out_scale, (n, 3))):
            val = torch.as_tensor(val, dtype=self.in_mean.dtype).reshape(shape)
            if name != "in_mean":
                val = torch.where(val.abs() < 1e-5, torch.ones_like(val), val.abs())
            getattr(self, name).copy_(val)

    # ------------------------------------------------------------------ forward

    def forward(self, s: torch.Tensor) -> ModelOutput:
        """s (B, N, 15) raw features → :class:`ModelOutput` of (B, N, 3) tensors."""
        if s.dtype != self.in_mean.dtype:
            s = s.to(self.in_mean.dtype)
        dx_nom = nominal_increment(s)  # (B, N, 3), raw units
        if self.spec.gate == "one":  # phy: PCC exactly; the network is not run
            zeros = torch.zeros_like(dx_nom)
            return ModelOutput(dx_nom, zeros, dx_nom, torch.ones_like(dx_nom))

        # Inside, everything runs segment-major (N, B, ·): the experts' batched matmuls and the
        # GRU's steps then read contiguous per-segment blocks.
        x = ((s - self.in_mean) / self.in_std).transpose(0, 1)  # (N, B, 15)
        h = self.experts(x)  # (N, B, E)
        parts = [h]
        if self.gru is not None:
            parts.append(self.gru(h))  # (N, B, 2G): the segment axis is the sequence
        parts.append(x[..., J_PHY])  # (N, B, 6)
        z = torch.cat(parts, -1)  # (N, B, Z)

        pred, gate_logit = self.heads(z)  # (B, N, 3) each
        return self._fuse(dx_nom, pred, gate_logit)

    def _fuse(self, dx_nom: torch.Tensor, pred: torch.Tensor, gate_logit: torch.Tensor) -> ModelOutput:
        """The gate mode's output from ΔX_nom, the raw prediction and the gate logits, (B, N, 3) each."""
        dx_net = pred * self.out_scale  # (B, N, 3), raw units
        gate = self.spec.gate
        if gate == "zero":  # pure_nn
            return ModelOutput(dx_net, dx_net, dx_nom, torch.zeros_like(dx_net))
        if gate == "additive":  # residual: the approach the paper argues against
            return ModelOutput(dx_nom + dx_net, dx_net, dx_nom, torch.ones_like(dx_net))
        if gate == "scalar":  # one β per segment: the first gate output, shared by x, y, θ
            gate_logit = gate_logit[..., :1].expand_as(dx_net)
        beta = torch.sigmoid(gate_logit)  # (B, N, 3)
        dx_hybrid = dx_net + beta * (dx_nom - dx_net)  # = β ⊙ ΔX_nom + (1 − β) ⊙ ΔX_net
        return ModelOutput(dx_hybrid, dx_net, dx_nom, beta)

    # ------------------------------------------------------------------ perturbation batches

    def forward_segment_perturbations(
        self, base: torch.Tensor, seg_index: torch.Tensor | list[int] | tuple[int, ...], rows: torch.Tensor
    ) -> ModelOutput:
        """``forward`` of [base; R rows that each differ from base in one segment], sharing work.

        base (N, 15) raw features; seg_index (R,) the segment row r changes; rows (R, 15) that
        segment's raw features in row r. Returns the :class:`ModelOutput` of the batch
        s (1+R, N, 15) with s[0] = base and s[1+r] = base except s[1+r, seg_index[r]] = rows[r]
        (the FD batch of J_net: each perturbation moves one rack's inputs). Only the perturbed
        segment's expert runs per row (the others' are the base row's), the GRU reuses the
        unchanged prefix/suffix states (:meth:`SegmentGRU.forward_perturbed`), and the heads'
        first layer adds the expert part once per segment variant. Equal to ``forward`` up to
        float rounding (tests: 1e-10 in float64, 2e-5 in float32).
        """
        if base.dtype != self.in_mean.dtype:
            base, rows = base.to(self.in_mean.dtype), rows.to(self.in_mean.dtype)
        n, r = self.n_segments, rows.shape[0]
        seg = self._check_segments(seg_index, r)
        if base.shape != (n, INPUT_WIDTH) or rows.shape != (r, INPUT_WIDTH):
            raise ValueError(f"base must be ({n}, {INPUT_WIDTH}), rows (R, {INPUT_WIDTH}) with R = len(seg_index)")
        if self.spec.gate == "one" or r == 0:  # phy: no network to share; nothing to perturb
            s = base.expand(1 + r, n, INPUT_WIDTH).clone()  # (1+R, N, 15): the full batch
            s[torch.arange(1, 1 + r), torch.tensor(seg, dtype=torch.long)] = rows
            return self.forward(s)
        plan = self._perturbation_plan(seg)
        s_e = torch.cat([base, rows]).index_select(0, plan.x_idx)  # pads: base row
        return self._perturbed(s_e, plan)

    def forward_one_segment_batch(self, s: torch.Tensor, seg_index: list[int] | tuple[int, ...]) -> ModelOutput:
        """:meth:`forward_segment_perturbations` of a full batch s (1+R, N, 15) whose row 1+r
        differs from row 0 in segment ``seg_index[r]`` only (the caller's promise: other
        columns are read from row 0); one gather instead of splitting the batch."""
        if s.dtype != self.in_mean.dtype:
            s = s.to(self.in_mean.dtype)
        seg = self._check_segments(seg_index, s.shape[0] - 1)
        if self.spec.gate == "one" or not seg:
            return self.forward(s)
        plan = self._perturbation_plan(seg)
        return self._perturbed(s.reshape(-1, INPUT_WIDTH).index_select(0, plan.s_idx), plan)

    def _check_segments(self, seg_index: torch.Tensor | list[int] | tuple[int, ...], r: int) -> tuple[int, ...]:
        seg = tuple(int(v) for v in (seg_index.tolist() if torch.is_tensor(seg_index) else seg_index))
        if len(seg) != r or any(not 0 <= j < self.n_segments for j in seg):
            raise ValueError(f"seg_index must hold {r} segments in [0, {self.n_segments}), got {seg}")
        return seg

    def _perturbed(self, s_e: torch.Tensor, plan: _PerturbationPlan) -> ModelOutput:
        """The shared-work forward: s_e (N(1+P), 15) raw segment variants → outputs (1+R, N, 3)."""
        n = self.n_segments
        s_e = s_e.view(n, -1, INPUT_WIDTH)  # (N, 1+P, 15): segment j's base and its P variants
        b = plan.head_idx.shape[0] // n  # 1 + R output rows
        nom_e = nominal_increment(s_e)  # (N, 1+P, 3) ΔX_nom of every segment variant
        x_e = (s_e - self.in_mean[:, None]) / self.in_std[:, None]
        h_e = self.experts(x_e)  # (N, 1+P, E): the experts on the base and the variants only
        # The heads' first layer is linear in z = [h, H, vec J]: its h and vec J part is computed
        # per segment variant and gathered onto the output rows (N, 1+R, ·), segment-major.
        w, e = self.heads.fc1.weight, h_e.shape[-1]  # w (2hh, Z)
        a_e = torch.addmm(self.heads.fc1.bias, h_e.reshape(-1, e), w[:, :e].t())
        a_e = torch.addmm(a_e, x_e[..., J_PHY].reshape(-1, 6), w[:, -6:].t())  # (N(1+P), 2hh)
        a = a_e.index_select(0, plan.head_idx)  # (N(1+R), 2hh)
        if self.gru is not None:
            hh = self.gru.forward_perturbed(h_e, plan.gru_pick[self.gru.n_dir])  # (N, 1+R, dH)
            a = torch.addmm(a, hh.view(a.shape[0], -1), w[:, e:-6].t())
        pred, gate_logit = self.heads.from_first_layer(a.view(n, b, -1))  # (1+R, N, 3) each
        dx_nom = nom_e.view(-1, 3).index_select(0, plan.head_idx).view(n, b, 3).transpose(0, 1)
        return self._fuse(dx_nom, pred, gate_logit)

    def _perturbation_plan(self, seg: tuple[int, ...]) -> _PerturbationPlan:
        """Index tensors of :meth:`forward_segment_perturbations` for one row pattern (cached)."""
        plan = self._plans.get(seg)
        if plan is None:
            plan = _PerturbationPlan.build(seg, self.n_segments)
            self._plans[seg] = plan
        return plan

    def n_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())
