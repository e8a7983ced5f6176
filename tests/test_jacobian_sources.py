"""Jacobian extraction kinds vs autodiff, the controller's Jacobian sources, MODEL_LESS / PHY-KF on known plants."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from robot.config import robot_config
from robot.control.config import (
    ControlConfig,
    JnetConfig,
    KalmanConfig,
    LatencyConfig,
    ModelLessConfig,
)
from robot.control.controller import ShapeController, StepDiagnostics, controller_for
from robot.control.jnet import NetJacobian
from robot.control.sources import (
    JacobianState,
    ModelLessSource,
    NetSource,
    OracleSource,
    PhyKalmanSource,
    PhySource,
)
from robot.experiments.registry import control_with_actuation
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
from robot.sim.fidelity import oracle_jacobian
from tests.fixtures.params import fixture_params, fixture_root, section

torch.set_num_threads(1)
RC = robot_config(fixture_params())
GEOM = Geometry.from_config(RC)
BOUNDS = RackBounds.from_config(RC)
N = GEOM.n_segments
ROWS = position_rows(N)
SMALL = dataclasses.replace(section(ModelConfig, "model"), expert_hidden=16, expert_blocks=1, gru_hidden=8, head_hidden=16)


def small_net(mode: str, seed: int = 0) -> SpatioCoupledNet:
    torch.manual_seed(seed)
    return SpatioCoupledNet(SMALL, N, mode).double().eval()


def _state(rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    q = sample_feasible(rng, BOUNDS, 1)[0]
    nodes = pcc_forward(q, GEOM)
    return q, rng.normal(0, 0.5, 2 * N), relative_local_poses(nodes), local_jacobians(q, GEOM), nodes[0]


@pytest.mark.parametrize("kind", ["one_step", "steady"])
@pytest.mark.parametrize("scheme", ["forward", "central"])
def test_fd_converges_to_autodiff_as_eps_shrinks(kind: str, scheme: str) -> None:
    """Both kinds: the FD error against exact forward-mode autodiff falls with ε (O(ε) / O(ε²))."""
    net = small_net("hybrid", seed=1)
    st = _state(np.random.default_rng(11))
    cfg = dataclasses.replace(section(JnetConfig, "control.jnet"), kind=kind, scheme=scheme, steady_scheme=scheme, jit=False)
    nj = NetJacobian(net, cfg)
    ref = nj.evaluate(*st, method="autodiff")
    errs = []
    for eps in (2.0, 0.5, 0.125, 0.03125):
        fd = nj.evaluate(*st, method="fd", eps_mm=eps)
        errs.append(max(np.abs(fd.j_net - ref.j_net).max(), np.abs(fd.j_out - ref.j_out).max()))
    scale = np.abs(ref.j_out).max()
    assert all(b < a for a, b in zip(errs, errs[1:])), errs
    order = 1.0 if scheme == "forward" else 2.0
    assert errs[-1] < errs[0] * (0.25**order) * 4, errs  # close to the scheme's order over 3 halvings ×2
    assert errs[-1] < 1e-2 * scale, (errs, scale)


def test_steady_kind_is_cmd_plus_hist_derivative() -> None:
    """steady = ∂/∂Δq_cmd + ∂/∂Δq_hist of the same rack, and differs from one_step for a net that reads Δq_hist."""
    net = small_net("pure_nn", seed=2)
    st = _state(np.random.default_rng(12))
    nj = NetJacobian(net, dataclasses.replace(section(JnetConfig, "control.jnet"), jit=False))
    one = nj.evaluate(*st, method="autodiff", kind="one_step")
    steady = nj.evaluate(*st, method="autodiff", kind="steady")
    # ∂/∂Δq_hist by central FD on the input directly
    q, dqh, xl, jl, base = st
    eps = 1e-5
    j_hist = np.empty_like(one.j_net)
    for k in range(2 * N):
        e = np.zeros(2 * N)
        e[k] = eps
        a = nj.evaluate(q, dqh + e, xl, jl, base, method="autodiff", kind="one_step")
        b = nj.evaluate(q, dqh - e, xl, jl, base, method="autodiff", kind="one_step")
        # the position of the base row is what moves: use FK of ΔX_net at Δq_cmd = 0
        from robot.control.jnet import chain_positions

        pa = chain_positions((xl + a.dx_net)[None], base)[0]
        pb = chain_positions((xl + b.dx_net)[None], base)[0]
        j_hist[:, k] = (pa - pb) / (2 * eps)
    np.testing.assert_allclose(steady.j_net, one.j_net + j_hist, atol=1e-6)
    assert np.abs(steady.j_net - one.j_net).max() > 1e-4


def test_sources_in_the_controller() -> None:
    """PhySource = PHY; NetSource uses its kind/fusion; the oracle on a PCC 'plant' is J_phy."""
    rng = np.random.default_rng(13)
    q, dqh, xl, jl, base = _state(rng)
    nodes = pcc_forward(q, GEOM)
    cfg = dataclasses.replace(section(ControlConfig, "control"), jphy_at="vision", jnet=dataclasses.replace(section(JnetConfig, "control.jnet"), jit=False))
    j_phy = global_jacobian(q, GEOM, nodes)[ROWS]
    st = JacobianState(q, q - dqh, nodes, j_phy, GEOM)
    assert np.array_equal(PhySource().jacobian(st).j, j_phy)
    net = small_net("hybrid", seed=3)
    src = NetSource(net, cfg.jnet, cfg.safety, kind="steady", fusion="output")
    ctrl = ShapeController(RC, cfg, name="HYBRID-SS", source=src)
    ctrl.reset(q, q - dqh)
    j = ctrl.jacobians(nodes, StepDiagnostics())
    ev = NetJacobian(net, cfg.jnet).evaluate(q, dqh, xl, jl, base, kind="steady")
    np.testing.assert_allclose(j, ev.j_out, atol=1e-12)
    assert ctrl.fusion == "output"

    class PccPlant:
        def static_poses(self, qs: np.ndarray) -> np.ndarray:
            return pcc_forward(qs, GEOM)

    j_or = OracleSource(lambda q, step_mm: oracle_jacobian(PccPlant(), q, step_mm), 1e-4).jacobian(st).j
    np.testing.assert_allclose(j_or, global_jacobian(q, GEOM)[ROWS], atol=1e-5)


def _online_cfg(**kw: object) -> ModelLessConfig:
    """control.model_less resolved from the fixture params, for a plant without play or quantisation
    (these linear plants have none: the actuation model must say so), with overrides."""
    ml = control_with_actuation(fixture_root()).model_less
    assert ml.actuation is not None
    ideal = dataclasses.replace(ml.actuation, backlash_mm=0.0, quantum_mm=0.0)
    return dataclasses.replace(ml, actuation=ideal, **kw)


def test_model_less_recovers_a_linear_plant_within_its_trust_region() -> None:
    """On p = A q + b with A = J_phy(q0) + E (E within the trust region), MODEL_LESS starts at
    J_phy and converges to A on isotropic excitation (the whole J, no model in the update)."""
    rng = np.random.default_rng(14)
    m = 2 * N
    q = np.full(m, 70.0)
    j0 = global_jacobian(q, GEOM)[ROWS]
    e = rng.normal(0, 1.0, (m, m))
    e *= 0.3 * np.linalg.norm(j0, axis=0) / np.linalg.norm(e, axis=0)  # each column 30 % off
    a, b = j0 + e, rng.normal(0, 10, m)
    src = ModelLessSource(_online_cfg(forgetting=0.98, trust_radius=1.0), GEOM)
    src.reset(q)
    st = JacobianState(q, q, pcc_forward(q, GEOM), j0, GEOM)
    np.testing.assert_allclose(src.jacobian(st).j, j0)  # initialised from J_phy, no evidence yet
    for _ in range(300):
        qk = q + rng.normal(0, 1.0, m)
        src.observe(a @ qk + b, qk)
        src.jacobian(st)
    err = np.linalg.norm(src.jacobian(st).j - a) / np.linalg.norm(e)
    assert err < 0.1 and src.updates > 250, (err, src.counts)


def test_phy_kf_learns_the_pcc_error() -> None:
    """On p = PCC(q) + B q, PHY-KF's correction D → B (PCC's own part is removed exactly)."""
    rng = np.random.default_rng(15)
    m = 2 * N
    bmat = rng.normal(0, 0.2, (m, m))
    src = PhyKalmanSource(_online_cfg(kalman=KalmanConfig(prior_sd=0.5, memory_mm=1e4, max_step=5.0)), GEOM)
    q = np.full(m, 70.0)
    src.reset(q)
    for _ in range(300):
        q = np.clip(q + rng.normal(0, 1.0, m), 40, 120)
        src.observe(pcc_forward(q, GEOM)[1:, :2].reshape(-1) + bmat @ q, q)
    j_phy = global_jacobian(q, GEOM)[ROWS]
    j = src.jacobian(JacobianState(q, q, pcc_forward(q, GEOM), j_phy, GEOM)).j
    assert np.linalg.norm(j - j_phy - bmat) < 0.05 * np.linalg.norm(bmat), (np.linalg.norm(j - j_phy - bmat), src.counts)


@pytest.mark.parametrize("jacobian", ["model_less", "phy_kf"])
def test_online_controller_converges_where_phy_is_biased(jacobian: str) -> None:
    """Closed loop on a plant p = PCC(q) + B q (no latency): MODEL_LESS and PHY-KF end closer than PHY."""
    rng = np.random.default_rng(16)
    m = 2 * N
    bmat = rng.normal(0, 0.15, (m, m))
    cfg = dataclasses.replace(control_with_actuation(fixture_root()), latency=dataclasses.replace(section(LatencyConfig, "control.latency"), enabled=False, extra_ms=0.0))

    def plant(q: np.ndarray) -> np.ndarray:
        p = pcc_forward(q, GEOM).copy()
        p[1:, :2] += (bmat @ q).reshape(N, 2)
        return p

    q_star = sample_feasible(rng, BOUNDS, 1)[0]
    target = plant(q_star)[1:, :2]
    out = {}
    for name, ctrl in (("PHY", ShapeController(RC, cfg)), ("ML", controller_for(jacobian, "ONLINE", RC, cfg))):
        ctrl.reset(np.full(m, 70.0))
        step = 20_000_000
        for k in range(300):
            ctrl.step(plant(ctrl.q), k * step, k * step, target)
        out[name] = float(np.linalg.norm(plant(ctrl.q)[1:, :2] - target, axis=1).mean())
    assert out["ML"] < out["PHY"], out


def test_controller_for_each_source_and_errors() -> None:
    """Every spec's source builds; the oracle needs the twin's plant; unknown names are errors."""
    cfg = control_with_actuation(fixture_root())

    class Bench:
        class plant:  # noqa: N801 (a stand-in twin: PCC)
            @staticmethod
            def static_poses(qs: np.ndarray) -> np.ndarray:
                return pcc_forward(qs, GEOM)

        def oracle_jacobian(self, q: np.ndarray, step_mm: float) -> np.ndarray:
            return oracle_jacobian(self.plant, q, step_mm)

    net = small_net("hybrid")
    kinds = {"phy": PhySource, "model_less": ModelLessSource, "phy_kf": PhyKalmanSource, "oracle": OracleSource,
             "net": NetSource}
    for jac, cls in kinds.items():
        c = controller_for(jac, jac.upper(), RC, cfg, bench=Bench(), model=net, kind="steady", fusion="output")
        assert isinstance(c.source, cls) and c.name == jac.upper()
    assert c.source.jkind == "steady" and c.fusion == "output" and c.model is net
    with pytest.raises(ValueError, match="twin"):
        controller_for("oracle", "ORACLE", RC, cfg, bench=object())
    with pytest.raises(ValueError, match="unknown Jacobian source"):
        controller_for("magic", "X", RC, cfg)
