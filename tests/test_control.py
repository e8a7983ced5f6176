"""The controller: convergence on PCC, J_net extraction, fusion, safety reactions."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from robot.config import robot_config
from robot.control.config import ControlConfig, JnetConfig, LatencyConfig
from robot.control.controller import ShapeController
from robot.control.jnet import NetJacobian, chain_positions, compare_methods
from robot.kinematics import (
    Geometry,
    RackBounds,
    global_jacobian,
    local_jacobians,
    pcc_forward,
    position_rows,
    relative_local_poses,
    sample_feasible,
)
from robot.model.config import ModelConfig
from robot.model.spatiocoupled import SpatioCoupledNet
from tests.fixtures.params import fixture_params, section

torch.set_num_threads(1)
RC = robot_config(fixture_params())
GEOM = Geometry.from_config(RC)
BOUNDS = RackBounds.from_config(RC)
N = GEOM.n_segments
SMALL = dataclasses.replace(section(ModelConfig, "model"), expert_hidden=16, expert_blocks=1, gru_hidden=8, head_hidden=16)
STEP_NS = 20_000_000
# The ideal PCC plant below has no servo lag: no extra latency to compensate.
PCC_CFG = dataclasses.replace(section(ControlConfig, "control"), latency=dataclasses.replace(section(LatencyConfig, "control.latency"), extra_ms=0.0))


def small_net(mode: str = "hybrid", seed: int = 0, scale: float = 1.0) -> SpatioCoupledNet:
    torch.manual_seed(seed)
    net = SpatioCoupledNet(SMALL, N, mode)
    if scale != 1.0:
        with torch.no_grad():
            for p in net.parameters():
                p.mul_(scale)
    return net.eval()


def pcc_loop(ctrl: ShapeController, q0: np.ndarray, target: np.ndarray, steps: int) -> float:
    """Closed loop on an ideal PCC plant observed without latency; returns the final mean node error."""
    ctrl.reset(q0)
    for k in range(steps):
        ctrl.step(pcc_forward(ctrl.q, GEOM), k * STEP_NS, k * STEP_NS, target)
    return float(np.linalg.norm(pcc_forward(ctrl.q, GEOM)[1:, :2] - target, axis=1).mean())


def test_phy_converges_submm_on_pcc() -> None:
    rng = np.random.default_rng(3)
    for q_star in sample_feasible(rng, BOUNDS, 4):
        target = pcc_forward(q_star, GEOM)[1:, :2]
        err = pcc_loop(ShapeController(RC, PCC_CFG), np.full(2 * N, 70.0), target, 400)
        assert err < 1.0, err


def test_phy_model_mode_equals_phy_controller() -> None:
    """A phy-mode network (β ≡ 1) gives exactly the PHY controller's commands."""
    rng = np.random.default_rng(4)
    q_star = sample_feasible(rng, BOUNDS, 1)[0]
    target = pcc_forward(q_star, GEOM)[1:, :2]
    a = ShapeController(RC, section(ControlConfig, "control"))
    b = ShapeController(RC, section(ControlConfig, "control"), small_net("phy"), "PHY-net")
    q0 = np.full(2 * N, 70.0)
    a.reset(q0)
    b.reset(q0)
    for k in range(20):
        oa = a.step(pcc_forward(a.q, GEOM), k * STEP_NS, k * STEP_NS, target)
        ob = b.step(pcc_forward(b.q, GEOM), k * STEP_NS, k * STEP_NS, target)
        np.testing.assert_allclose(oa.q_cmd, ob.q_cmd, atol=1e-12)


def _state(rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    q = sample_feasible(rng, BOUNDS, 1)[0]
    nodes = pcc_forward(q, GEOM)
    return q, rng.normal(0, 0.5, 2 * N), relative_local_poses(nodes), local_jacobians(q, GEOM), nodes[0]


@pytest.mark.parametrize("mode", ["hybrid", "pure_nn", "residual"])
def test_jnet_fd_matches_autodiff(mode: str) -> None:
    """Forward perturbation and exact forward-mode autodiff agree (float64 net, central FD)."""
    net = small_net(mode, seed=1).double()
    rng = np.random.default_rng(5)
    states = [_state(rng) for _ in range(3)]
    cmp = compare_methods(net, dataclasses.replace(section(JnetConfig, "control.jnet"), eps_mm=1e-3, scheme="central"), states)
    assert cmp["rel_dev"] < 1e-5, cmp
    cmp32 = compare_methods(small_net(mode, seed=1), dataclasses.replace(section(JnetConfig, "control.jnet"), eps_mm=0.5), states)
    assert cmp32["rel_dev"] < 0.05, cmp32  # float32, paper's one-sided ε = 0.5 mm: secant ≈ tangent


def test_fusion_rules() -> None:
    """pure_nn (β ≡ 0) uses J_net; residual uses ∂P(X_loc + ΔX_nom + ΔX_net)/∂Δq (fusion "output")."""
    rng = np.random.default_rng(6)
    q, dqh, xl, jl, base = _state(rng)
    nodes = pcc_forward(q, GEOM)
    cfg = dataclasses.replace(section(ControlConfig, "control"), jphy_at="vision", jnet=dataclasses.replace(section(JnetConfig, "control.jnet"), eps_mm=1e-4, scheme="central"))
    for mode in ("pure_nn", "residual"):
        net = small_net(mode, seed=2).double()
        ctrl = ShapeController(RC, cfg, net, mode)
        ctrl.reset(q, q - dqh)
        from robot.control.controller import StepDiagnostics

        j = ctrl.jacobians(nodes, StepDiagnostics())
        ev = NetJacobian(net, cfg.jnet).evaluate(q, dqh, xl, jl, base)
        if mode == "pure_nn":
            np.testing.assert_allclose(j, ev.j_net, atol=1e-9)
        else:
            assert ctrl.fusion == "output"
            np.testing.assert_allclose(j, ev.j_out, atol=1e-9)
            # ΔX_nom enters linearly: the fused output's Jacobian is J_phy + J_net up to where the
            # FK chain is linearised (X_loc + ΔX(0) instead of X_loc)
            jphy = global_jacobian(q, GEOM, nodes)[position_rows(N)]
            assert np.abs(j - (jphy + ev.j_net)).max() < 0.05 * np.abs(jphy).max()


def test_chain_positions_matches_pcc() -> None:
    q = sample_feasible(np.random.default_rng(7), BOUNDS, 3)
    nodes = pcc_forward(q, GEOM)
    got = chain_positions(relative_local_poses(nodes), np.zeros(3))
    np.testing.assert_allclose(got, nodes[:, 1:, :2].reshape(3, -1), atol=1e-9)


class NanNet(torch.nn.Module):
    """Wraps a model and replaces its outputs with NaN / inf / huge values."""

    def __init__(self, inner: torch.nn.Module, value: float) -> None:
        super().__init__()
        self.inner, self.value = inner, value
        self.spec = inner.spec

    def forward(self, s: torch.Tensor):  # noqa: ANN201
        out = self.inner(s)
        bad = torch.full_like(out.dx_net, self.value)
        return type(out)(bad, bad, out.dx_nom, out.beta)


@pytest.mark.parametrize("value", [float("nan"), float("inf"), 1e9])
def test_bad_network_falls_back_to_phy(value: float) -> None:
    rng = np.random.default_rng(8)
    q_star = sample_feasible(rng, BOUNDS, 1)[0]
    target = pcc_forward(q_star, GEOM)[1:, :2]
    ctrl = ShapeController(RC, section(ControlConfig, "control"), NanNet(small_net(), value), "BAD")
    ref = ShapeController(RC, section(ControlConfig, "control"))
    q0 = np.full(2 * N, 70.0)
    ctrl.reset(q0)
    ref.reset(q0)
    out = ctrl.step(pcc_forward(q0, GEOM), 0, 0, target)
    want = ref.step(pcc_forward(q0, GEOM), 0, 0, target)
    assert out.diag.mode == "fallback_phy"
    assert any(e.kind == "net_invalid" for e in out.diag.events)
    np.testing.assert_allclose(out.q_cmd, want.q_cmd, atol=1e-12)


def test_camera_stop_holds_and_logs() -> None:
    cfg = section(ControlConfig, "control")
    ctrl = ShapeController(RC, cfg)
    q0 = np.full(2 * N, 70.0)
    ctrl.reset(q0)
    target = pcc_forward(q0 + 5.0, GEOM)[1:, :2]
    ctrl.step(pcc_forward(q0, GEOM), 0, 0, target)
    q_before = ctrl.q.copy()
    t_stale = int((cfg.safety.stale_ms + 50) * 1e6)
    out = ctrl.step(None, None, t_stale, target)
    assert out.diag.mode == "hold"
    np.testing.assert_array_equal(out.q_cmd, q_before)
    assert [e.kind for e in out.diag.events] == ["camera_stale", "hold"]
    out2 = ctrl.step(None, None, t_stale + STEP_NS, target)
    assert "camera_stale" not in [e.kind for e in out2.diag.events]  # logged once
    out3 = ctrl.step(pcc_forward(ctrl.q, GEOM), t_stale + 2 * STEP_NS, t_stale + 2 * STEP_NS, target)
    assert out3.diag.mode == "normal" and "camera_resumed" in [e.kind for e in out3.diag.events]


def test_no_frame_yet_and_nothing_seen_hold() -> None:
    ctrl = ShapeController(RC, section(ControlConfig, "control"))
    q0 = np.full(2 * N, 70.0)
    ctrl.reset(q0)
    target = pcc_forward(q0, GEOM)[1:, :2]
    assert ctrl.step(None, None, 0, target).diag.mode == "hold"
    blind = np.full((N + 1, 3), np.nan)
    out = ctrl.step(blind, 0, 0, target)
    assert out.diag.mode == "hold"
    np.testing.assert_array_equal(out.q_cmd, q0)


def test_missing_nodes_are_filled_and_loop_still_converges() -> None:
    rng = np.random.default_rng(9)
    q_star = sample_feasible(rng, BOUNDS, 1)[0]
    target = pcc_forward(q_star, GEOM)[1:, :2]
    ctrl = ShapeController(RC, PCC_CFG)
    ctrl.reset(np.full(2 * N, 70.0))
    for k in range(400):
        p = pcc_forward(ctrl.q, GEOM)
        p[1 + k % N] = np.nan  # one node unseen per frame, rotating
        ctrl.step(p, k * STEP_NS, k * STEP_NS, target)
    assert np.linalg.norm(pcc_forward(ctrl.q, GEOM)[1:, :2] - target, axis=1).mean() < 1.0


def test_vision_jump_rejected_then_reaccepted() -> None:
    ctrl = ShapeController(RC, section(ControlConfig, "control"))
    q0 = np.full(2 * N, 70.0)
    ctrl.reset(q0)
    p = pcc_forward(q0, GEOM)
    target = p[1:, :2]
    ctrl.step(p, 0, 0, target)
    far = p.copy()
    far[:, 0] += 500.0
    out = ctrl.step(far, STEP_NS, STEP_NS, target)
    assert "vision_jump" in [e.kind for e in out.diag.events]
    out = ctrl.step(far, 2 * STEP_NS, 2 * STEP_NS, target)  # a second agreeing frame is believed
    assert "vision_jump" not in [e.kind for e in out.diag.events]


def test_latency_compensation_modes() -> None:
    """With a 70 ms camera delay the history compensation converges on PCC; no compensation is worse."""
    rng = np.random.default_rng(10)
    q_star = sample_feasible(rng, BOUNDS, 1)[0]
    target = pcc_forward(q_star, GEOM)[1:, :2]
    delay = 4  # steps (80 ms)
    res = {}
    for name, lat in (("history", dataclasses.replace(section(LatencyConfig, "control.latency"), extra_ms=0.0)), ("off", dataclasses.replace(section(LatencyConfig, "control.latency"), enabled=False))):
        ctrl = ShapeController(RC, dataclasses.replace(section(ControlConfig, "control"), latency=lat))
        ctrl.reset(np.full(2 * N, 70.0))
        hist = [ctrl.q.copy()] * (delay + 1)
        moves = []
        for k in range(300):
            shown = hist[-1 - delay]
            out = ctrl.step(pcc_forward(shown, GEOM), (k - delay) * STEP_NS, k * STEP_NS, target)
            hist.append(out.q_cmd)
            moves.append(out.q_cmd)
        tail = np.array(moves[-50:])
        res[name] = (np.linalg.norm(pcc_forward(ctrl.q, GEOM)[1:, :2] - target, axis=1).mean(),
                     float(np.abs(np.diff(tail, 3, axis=0)).mean()))
    assert res["history"][0] < 1.0, res
    assert res["history"][1] <= res["off"][1] + 1e-9, res
