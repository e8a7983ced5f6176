"""SpatioCoupledNet: shapes for several N, gate modes, the PCC prior, batched experts and GRU."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from robot.data import schema
from robot.kinematics import pcc
from robot.model.config import MODES, ModelConfig
from robot.model.data import normalisation_from_frame
from robot.model.spatiocoupled import SegmentGRU, SpatioCoupledNet, nominal_increment
from robot.model.synthetic import default_geometry, synthetic_features
from tests.fixtures.params import section

torch.set_num_threads(1)
SMALL = dataclasses.replace(section(ModelConfig, "model"), expert_hidden=16, expert_blocks=1, gru_hidden=8, head_hidden=16, gate_prior=0.9)


def random_inputs(b: int, n: int, seed: int = 0, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Physically consistent raw features: J_phy and X_loc from PCC at random q."""
    rng = np.random.default_rng(seed)
    geom = default_geometry(n)
    q = rng.uniform(20, 150, (b, 2 * n))
    dq_cmd, dq_hist = rng.uniform(-1.5, 1.5, (2, b, 2 * n))
    s = schema.build_segment_inputs(q, dq_hist, pcc.local_poses(q, geom), dq_cmd, pcc.local_jacobians(q, geom))
    return torch.as_tensor(s, dtype=dtype)


@pytest.mark.parametrize("n", [1, 3, 5, 7])
@pytest.mark.parametrize("mode", MODES)
def test_output_shapes_for_several_n(n: int, mode: str) -> None:
    model = SpatioCoupledNet(SMALL, n, mode)
    out = model(random_inputs(4, n))
    for t in out:
        assert t.shape == (4, n, 3)
        assert torch.isfinite(t).all()
    assert ((out.beta >= 0) & (out.beta <= 1)).all()


def test_default_sizes_match_the_paper() -> None:
    model = SpatioCoupledNet(section(ModelConfig, "model"), 5, "hybrid")
    assert model.z_dim == 390  # z = [h (128), H (256), vec J (6)]
    assert 500_000 < model.n_parameters() < 800_000
    assert SpatioCoupledNet(section(ModelConfig, "model"), 5, "no_gru").z_dim == 134
    assert SpatioCoupledNet(section(ModelConfig, "model"), 5, "uni_gru").z_dim == 390


@pytest.mark.parametrize("mode", ["hybrid", "scalar_gate", "no_gru", "uni_gru", "no_fk_loss"])
def test_gate_at_initialisation_is_the_prior(mode: str) -> None:
    torch.manual_seed(3)
    model = SpatioCoupledNet(SMALL, 5, mode)
    model.set_normalisation(*normalisation_from_frame(synthetic_features(256, 5)))
    out = model(random_inputs(64, 5, seed=1))
    assert torch.allclose(out.beta, torch.full_like(out.beta, 0.9), atol=1e-6)
    # hybrid ≈ prior-weighted PCC at init: the prediction head starts near zero
    assert torch.allclose(out.dx_hybrid, out.dx_nom, atol=0.2 * out.dx_nom.abs().max().item())


def test_phy_mode_reproduces_pcc_exactly() -> None:
    n = 5
    s = random_inputs(32, n, seed=2, dtype=torch.float64)
    model = SpatioCoupledNet(SMALL, n, "phy").double()
    out = model(s)
    # reference: numpy PCC Jacobian times Δq_cmd, computed independently of the features
    q = s[..., 0:2].reshape(32, 2 * n).numpy()
    dq = s[..., 7:9].numpy()
    ref = np.einsum("bnij,bnj->bni", pcc.local_jacobians(q, default_geometry(n)), dq)
    np.testing.assert_allclose(out.dx_hybrid.numpy(), ref, rtol=0, atol=1e-12)
    assert torch.equal(out.dx_hybrid, out.dx_nom)
    assert torch.equal(out.beta, torch.ones_like(out.beta))
    # and J_phy Δq is PCC's first-order increment: close to the exact PCC difference for small Δq
    geom = default_geometry(n)
    exact = pcc.local_poses(q + 1e-4 * s[..., 7:9].reshape(32, -1).numpy(), geom) - pcc.local_poses(q, geom)
    np.testing.assert_allclose(1e-4 * ref, exact, atol=1e-9)


def test_fusion_rules_of_the_modes() -> None:
    s = random_inputs(8, 4, seed=4)
    torch.manual_seed(0)
    for mode in ("pure_nn", "residual", "hybrid", "scalar_gate"):
        model = SpatioCoupledNet(SMALL, 4, mode)
        with torch.no_grad():  # move the gate away from its init so the rules are distinguishable
            model.heads.fc2_weight.normal_(0, 1.0)
        out = model(s)
        if mode == "pure_nn":
            assert torch.equal(out.dx_hybrid, out.dx_net) and (out.beta == 0).all()
        elif mode == "residual":
            assert torch.allclose(out.dx_hybrid, out.dx_nom + out.dx_net)
        else:
            expect = out.beta * out.dx_nom + (1 - out.beta) * out.dx_net
            assert torch.allclose(out.dx_hybrid, expect, atol=1e-6)
            if mode == "scalar_gate":
                assert torch.equal(out.beta[..., 0], out.beta[..., 1])
                assert torch.equal(out.beta[..., 0], out.beta[..., 2])
            else:
                assert not torch.allclose(out.beta[..., 0], out.beta[..., 2])


def test_nominal_increment_is_j_times_dq() -> None:
    s = random_inputs(3, 2, dtype=torch.float64)
    j = s[..., 9:15].reshape(3, 2, 3, 2)
    assert torch.allclose(nominal_increment(s), torch.einsum("bnij,bnj->bni", j, s[..., 7:9]))


def test_experts_are_independent_per_segment() -> None:
    """Without the GRU, changing segment 2's input changes only segment 2's output."""
    torch.manual_seed(0)
    model = SpatioCoupledNet(SMALL, 4, "no_gru")
    with torch.no_grad():
        model.heads.fc2_weight.normal_()
    s = random_inputs(5, 4)
    s2 = s.clone()
    s2[:, 2, :4] += 1.0
    a, b = model(s).dx_hybrid, model(s2).dx_hybrid
    changed = (a - b).abs().amax((0, 2)) > 1e-6
    assert changed.tolist() == [False, False, True, False]
    # and with the Bi-GRU the change reaches both neighbours (coupling in both directions)
    model = SpatioCoupledNet(SMALL, 4, "hybrid")
    with torch.no_grad():
        model.heads.fc2_weight.normal_()
    a, b = model(s).dx_net, model(s2).dx_net
    assert ((a - b).abs().amax((0, 2)) > 1e-7).all()


@pytest.mark.parametrize("bidirectional", [True, False])
def test_segment_gru_matches_torch_gru(bidirectional: bool) -> None:
    torch.manual_seed(1)
    ref = torch.nn.GRU(6, 5, batch_first=True, bidirectional=bidirectional)
    ours = SegmentGRU(6, 5, bidirectional)
    ours.load_from_nn_gru(ref)
    h = torch.randn(3, 7, 6)  # (B, N, E); SegmentGRU runs segment-major (N, B, E)
    torch.testing.assert_close(ours(h.transpose(0, 1)).transpose(0, 1), ref(h)[0], atol=1e-6, rtol=1e-5)


def test_raw_inputs_are_normalised_inside() -> None:
    """The model takes raw values: shifting/scaling inputs and stats together leaves ΔX_net unchanged."""
    torch.manual_seed(0)
    n = 3
    model = SpatioCoupledNet(SMALL, n, "pure_nn")
    mean, std = torch.randn(n, 15), torch.rand(n, 15) + 0.5
    model.set_normalisation(mean, std, torch.full((n, 3), 2.0))
    s = random_inputs(4, n)
    out1 = model(s).dx_net
    model.set_normalisation(torch.zeros(n, 15), torch.ones(n, 15), torch.ones(n, 3))
    out2 = model((s - mean) / std).dx_net
    torch.testing.assert_close(out1, 2.0 * out2)


def test_float64_inputs_are_accepted() -> None:
    model = SpatioCoupledNet(SMALL, 2, "hybrid")
    out = model(random_inputs(2, 2, dtype=torch.float64))
    assert out.dx_hybrid.dtype == torch.float32
    assert math.isfinite(float(out.dx_hybrid.detach().sum()))


def test_uni_gru_runs_base_to_tip() -> None:
    """uni_gru: a change at segment 3 reaches segments 3.. only (causal from the base)."""
    torch.manual_seed(0)
    model = SpatioCoupledNet(SMALL, 5, "uni_gru")
    with torch.no_grad():
        model.heads.fc2_weight.normal_()
    s = random_inputs(4, 5)
    s2 = s.clone()
    s2[:, 2, :4] += 1.0
    changed = (model(s).dx_net - model(s2).dx_net).abs().amax((0, 2)) > 1e-7
    assert changed.tolist() == [False, False, True, True, True]
