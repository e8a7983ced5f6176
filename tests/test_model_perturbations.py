"""SpatioCoupledNet.forward_segment_perturbations equals the plain batched forward (issue 18).

Every gate mode, both Jacobian kinds (Δq_cmd only; Δq_cmd + Δq_hist of one rack), forward and
central differences, rows in any order and uneven per segment; and J_net from
robot.control.jnet through the fast path equals J_net through the plain forward.
Tolerances: float64 max |Δ| ≤ 1e-10 (the brief asks ≤ 1e-6); float32 ≤ 2e-5 · max(1, max |out|).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from robot.control.config import JnetConfig
from robot.control.jnet import NetJacobian, _one_segment_rows
from robot.data import schema
from robot.kinematics import pcc
from robot.model.config import MODES, ModelConfig
from robot.model.data import normalisation_from_frame
from robot.model.spatiocoupled import SpatioCoupledNet
from robot.model.synthetic import default_geometry, synthetic_features
from tests.fixtures.params import section

torch.set_num_threads(1)
CFG = dataclasses.replace(section(ModelConfig, "model"), expert_hidden=32, expert_blocks=2, gru_hidden=16, head_hidden=24, gate_prior=0.9)
N = 5
DQ_HIST, DQ_CMD = slice(2, 4), slice(7, 9)


def _net(mode: str, dtype: torch.dtype, n: int = N, seed: int = 0) -> SpatioCoupledNet:
    """A net whose outputs depend visibly on every input: weights scaled up, gate head not zero."""
    torch.manual_seed(seed)
    net = SpatioCoupledNet(CFG, n, mode)
    net.set_normalisation(*normalisation_from_frame(synthetic_features(256, n)))
    with torch.no_grad():
        for name, p in net.named_parameters():
            p.add_(0.3 * torch.randn_like(p)) if "heads.fc2" in name else p.mul_(2.0)
    return net.to(dtype).eval()


def _base(n: int, dtype: torch.dtype, seed: int = 1) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    geom = default_geometry(n)
    q = rng.uniform(20, 150, (1, 2 * n))
    dq_cmd, dq_hist = rng.uniform(-1.5, 1.5, (2, 1, 2 * n))
    s = schema.build_segment_inputs(q, dq_hist, pcc.local_poses(q, geom), dq_cmd, pcc.local_jacobians(q, geom))
    return torch.as_tensor(s[0], dtype=dtype)  # (N, 15)


def _fd_batch(base: torch.Tensor, steady: bool, central: bool, eps: float = 0.5) -> torch.Tensor:
    """The FD rows of J_net: base, +ε per rack (then −ε per rack when central) — SPEC §2 columns."""
    n = base.shape[0]
    m = 2 * n
    rows = 1 + (2 * m if central else m)
    s = base.expand(rows, n, base.shape[1]).clone()
    for col in (DQ_CMD, DQ_HIST) if steady else (DQ_CMD,):
        for k in range(m):
            s[1 + k, k // 2, col.start + k % 2] += eps
            if central:
                s[1 + m + k, k // 2, col.start + k % 2] -= eps
    return s


def _split(s: torch.Tensor) -> tuple[torch.Tensor, list[int], torch.Tensor]:
    seg = _one_segment_rows(s)
    assert seg is not None
    return s[0], list(seg), s[1:][torch.arange(s.shape[0] - 1), torch.tensor(seg)]


def _max_dev(a: tuple[torch.Tensor, ...], b: tuple[torch.Tensor, ...]) -> tuple[float, float]:
    dev = max(float((x - y).abs().max()) for x, y in zip(a, b, strict=True))
    scale = max(float(x.abs().max()) for x in a)
    return dev, scale


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("steady", [False, True], ids=["one_step", "steady"])
@pytest.mark.parametrize("central", [False, True], ids=["forward", "central"])
def test_fast_path_equals_plain_forward_float64(mode: str, steady: bool, central: bool) -> None:
    net = _net(mode, torch.float64)
    s = _fd_batch(_base(N, torch.float64), steady, central)
    with torch.no_grad():
        plain = tuple(net(s))
        fast = tuple(net.forward_segment_perturbations(*_split(s)))
    assert all(f.shape == p.shape for f, p in zip(fast, plain, strict=True))
    dev, scale = _max_dev(plain, fast)
    assert scale > 1e-3  # the outputs are not trivially zero
    assert dev <= 1e-10, (mode, dev)


@pytest.mark.parametrize("mode", ["hybrid", "pure_nn", "residual", "uni_gru", "no_gru"])
@pytest.mark.parametrize("steady", [False, True], ids=["one_step", "steady"])
def test_fast_path_equals_plain_forward_float32(mode: str, steady: bool) -> None:
    net = _net(mode, torch.float32)
    s = _fd_batch(_base(N, torch.float32), steady, central=True)
    with torch.no_grad():
        dev, scale = _max_dev(tuple(net(s)), tuple(net.forward_segment_perturbations(*_split(s))))
    assert dev <= 2e-5 * max(1.0, scale), (mode, dev, scale)


@pytest.mark.parametrize("n", [1, 2, 4])
def test_any_row_order_uneven_counts_and_other_n(n: int) -> None:
    net = _net("hybrid", torch.float64, n=n, seed=2)
    base = _base(n, torch.float64, seed=3)
    rng = np.random.default_rng(n)
    seg = [int(j) for j in rng.integers(0, n, 7)]  # some segments several times, some never
    rows = base[seg] + torch.as_tensor(rng.normal(0, 0.5, (7, base.shape[1])))
    s = base.expand(8, n, base.shape[1]).clone()
    s[torch.arange(1, 8), torch.tensor(seg)] = rows
    with torch.no_grad():
        dev, _ = _max_dev(tuple(net(s)), tuple(net.forward_segment_perturbations(base, seg, rows)))
        none = net.forward_segment_perturbations(base, [], rows[:0])
        alone = net(base[None])
    assert dev <= 1e-10
    assert all(torch.equal(a, b) for a, b in zip(none, alone, strict=True))


def test_bad_arguments_are_errors() -> None:
    net = _net("hybrid", torch.float64)
    base = _base(N, torch.float64)
    with pytest.raises(ValueError, match="seg_index"):
        net.forward_segment_perturbations(base, [N], base[:1])
    with pytest.raises(ValueError, match="base must be"):
        net.forward_segment_perturbations(base[:-1], [0], base[:1])


def test_one_segment_detection() -> None:
    s = _fd_batch(_base(N, torch.float32), steady=True, central=True)
    assert _one_segment_rows(s) == tuple(k // 2 for k in range(2 * N)) * 2
    s[3, 0, 0] += 1.0  # row 3 now changes segments 0 and 1
    assert _one_segment_rows(s) is None


class _PlainOnly(torch.nn.Module):
    """The same network without the fast path: NetJacobian must fall back to the plain forward."""

    def __init__(self, net: SpatioCoupledNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, s: torch.Tensor):  # noqa: ANN201
        return self.net(s)


@pytest.mark.parametrize("mode", ["hybrid", "pure_nn", "residual"])
@pytest.mark.parametrize("jit", [False, True])
@pytest.mark.parametrize("scheme", ["forward", "central"])
def test_jnet_fast_path_equals_plain(mode: str, jit: bool, scheme: str) -> None:
    net = _net(mode, torch.float64)
    cfg = dataclasses.replace(section(JnetConfig, "control.jnet"), jit=jit, scheme=scheme)
    fast, plain = NetJacobian(net, cfg), NetJacobian(_PlainOnly(net), cfg)
    geom = default_geometry(N)
    rng = np.random.default_rng(4)
    q = rng.uniform(20, 150, 2 * N)
    nodes = pcc.pcc_forward(q, geom)
    args = (q, rng.normal(0, 0.5, 2 * N), pcc.relative_local_poses(nodes), pcc.local_jacobians(q, geom), nodes[0])
    a, b = fast.evaluate(*args), plain.evaluate(*args)
    assert fast.jit_error is None
    for f in ("j_net", "j_out", "beta", "dx_net", "dx_hybrid"):
        np.testing.assert_allclose(getattr(a, f), getattr(b, f), rtol=0, atol=1e-9)
    assert np.abs(a.j_out).max() > 1e-3


@pytest.mark.parametrize("mode", ["hybrid", "uni_gru", "no_gru", "phy"])
def test_full_batch_entry_equals_plain_forward(mode: str) -> None:
    net = _net(mode, torch.float64)
    s = _fd_batch(_base(N, torch.float64), steady=True, central=True)
    seg = _one_segment_rows(s)
    with torch.no_grad():
        dev, _ = _max_dev(tuple(net(s)), tuple(net.forward_one_segment_batch(s, seg)))
    assert dev <= 1e-10
