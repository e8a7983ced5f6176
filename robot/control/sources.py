"""Where the controller's Jacobian comes from: PHY, a network, the twin's oracle, or an online estimate.

:class:`robot.control.controller.ShapeController` is one controller; what differs between
PHY, PURE_NN, HYBRID, our steady-state variants, ORACLE and MODEL_LESS is only the position
Jacobian J (2N, 2N) it uses in latency compensation and DLS. Each is a small source object:

* :class:`PhySource` — J_phy,P (the paper's PHY, β ≡ 1);
* :class:`NetSource` — a trained model through :class:`robot.control.jnet.NetJacobian`, with
  the extraction ``kind`` (one_step | steady) and ``fusion`` (paper | output) of SPEC §7;
* :class:`OracleSource` — the twin plant's own central-difference Jacobian of its memoryless
  map, supplied by the twin bench (:meth:`robot.bench.sim.SimBench.oracle_jacobian`): a reference
  no real controller has, twin only (robot.control imports nothing from robot.sim);
* :class:`ModelLessSource` — MODEL_LESS: the whole J estimated online from observed motion,
  started at J_phy and held in a trust region around it (no training);
* :class:`PhyKalmanSource` — PHY-KF: J_phy plus a Kalman-filtered online correction (no training).

The online estimators and the choice of informative frame pairs live in :mod:`robot.control.online`.

A source gets each accepted frame with the command it reflects (:meth:`observe`) and returns
J at a state (:meth:`jacobian`) as a :class:`JacobianResult`; ``fault`` makes the controller
fall back to J_phy for that step. docs/control.md.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from robot.control.config import ControlConfig, JnetConfig, ModelLessConfig, SafetyConfig
from robot.control.jnet import NetJacobian
from robot.control.online import ConfigKalman, DirectionalRls, MotionPairs, Pair
from robot.control.safety import net_output_ok
from robot.kinematics import Geometry, local_jacobians, position_rows, relative_local_poses

SOURCE_KINDS = ("phy", "net", "oracle", "model_less", "phy_kf")


@dataclass
class JacobianState:
    """What a source may look at: the controller's commands, the filled vision poses, J_phy."""

    q: np.ndarray  # (2N,) current command q_t
    q_prev: np.ndarray  # (2N,) previous command q_{t−1}
    poses: np.ndarray  # (N+1, 3) filled vision poses, node 0 = base
    j_phy: np.ndarray  # (2N, 2N) J_phy,P at the state
    geom: Geometry


@dataclass
class JacobianResult:
    j: np.ndarray  # (2N, 2N) the position Jacobian to use
    beta: np.ndarray | None = None  # (N, 3) the gate where a network ran
    fault: bool = False  # network output invalid: the controller uses J_phy (event net_invalid)


class JacobianSource:
    """Base: J = J_phy. Subclasses override :meth:`jacobian` (and :meth:`observe`, :meth:`reset`)."""

    kind = "phy"
    reference = False  # True for sources no real robot has (the oracle)
    is_phy = True  # the controller skips its J_phy fallback for a source that is J_phy already
    fusion = "paper"

    def reset(self, q0: np.ndarray) -> None:
        """A new episode starting at command q0."""

    def observe(self, positions: np.ndarray, q_ref: np.ndarray) -> None:
        """An accepted frame's node positions (2N,) (NaN where unseen) and the command it reflects."""

    def jacobian(self, st: JacobianState) -> JacobianResult:
        return JacobianResult(st.j_phy)


class PhySource(JacobianSource):
    """The paper's PHY: J = J_phy,P."""


class NetSource(JacobianSource):
    """A trained model's Jacobian: ``kind`` one_step | steady, ``fusion`` paper | output | auto."""

    kind = "net"
    is_phy = False

    def __init__(self, model: Any, cfg: JnetConfig, safety: SafetyConfig, kind: str | None = None,
                 fusion: str | None = None) -> None:
        self.model = model
        self.cfg, self.safety = cfg, safety
        self.jkind = kind or cfg.kind
        if self.jkind not in ("one_step", "steady"):
            raise ValueError(f"jacobian kind {self.jkind!r}: expected one_step or steady")
        fusion = fusion or cfg.fusion
        gate = getattr(getattr(model, "spec", None), "gate", None)
        if fusion == "auto":
            fusion = "output" if gate == "additive" else "paper"
        if fusion not in ("paper", "output"):
            raise ValueError(f"fusion {fusion!r}: expected paper, output or auto")
        self.fusion = fusion
        # a phy-mode model is PCC exactly: the network is not run
        self.jnet: NetJacobian | None = None if gate == "one" else NetJacobian(model, cfg)
        self.is_phy = self.jnet is None

    def jacobian(self, st: JacobianState) -> JacobianResult:
        if self.jnet is None:
            return JacobianResult(st.j_phy)
        n = st.poses.shape[0] - 1
        dq_hist = st.q - st.q_prev
        base = dq_hist if self.cfg.base == "last" else None
        ev = self.jnet.evaluate(st.q, dq_hist, relative_local_poses(st.poses),
                                local_jacobians(st.q, st.geom), st.poses[0], base,
                                kind=self.jkind)
        j_use = ev.j_out if self.fusion == "output" else ev.j_net
        beta_ok = bool(np.all(np.isfinite(ev.beta)) and np.all((ev.beta >= 0) & (ev.beta <= 1)))
        if not (beta_ok and net_output_ok(ev.dx_net, j_use, self.safety)):
            return JacobianResult(st.j_phy, ev.beta, fault=True)
        if self.fusion == "output":
            return JacobianResult(j_use, ev.beta)
        b = ev.beta[:, :2].reshape(2 * n, 1)  # diag(B_β) as a column: rows x_1, y_1, ..., x_N, y_N
        return JacobianResult(b * st.j_phy + (1.0 - b) * j_use, ev.beta)


class OracleSource(JacobianSource):
    """The twin plant's central-difference Jacobian of its memoryless map at the command (reference).

    ``oracle(q, step_mm)`` → (3N, 2N) is the twin's (:meth:`robot.bench.sim.SimBench.oracle_jacobian`,
    or :func:`robot.sim.fidelity.oracle_jacobian` bound to a plant): the source only asks for it."""

    kind = "oracle"
    reference = True
    is_phy = False

    def __init__(self, oracle: Callable[[np.ndarray, float], np.ndarray], step_mm: float) -> None:
        if not callable(oracle):
            raise ValueError("the oracle Jacobian is the twin's: pass its oracle_jacobian(q, step_mm)")
        self.oracle, self.step_mm = oracle, float(step_mm)

    def jacobian(self, st: JacobianState) -> JacobianResult:
        n = st.poses.shape[0] - 1
        return JacobianResult(self.oracle(st.q, self.step_mm)[position_rows(n)])


class _OnlineSource(JacobianSource):
    """Shared by the online estimates: informative frame pairs (:class:`robot.control.online.MotionPairs`)."""

    is_phy = False

    def __init__(self, cfg: ModelLessConfig, geom: Geometry) -> None:
        if cfg.actuation is None:
            raise ValueError("control.model_less.actuation is derived from sim.plant: build the control section "
                             "with robot.experiments.registry.control_with_actuation(p)")
        self.cfg, self.geom = cfg, geom
        self.m = 2 * geom.n_segments
        self.pairs = MotionPairs(geom, cfg.actuation, cfg.deadband_z, cfg.max_gap_steps, cfg.max_dp_mm)
        self.reset(np.zeros(self.m))

    def reset(self, q0: np.ndarray) -> None:
        self.pairs.reset(q0)
        self.updates = 0

    @property
    def counts(self) -> dict[str, int]:
        """Frame pairs used and rejected (by reason) since the episode started."""
        return dict(self.pairs.counts)

    def observe(self, positions: np.ndarray, q_ref: np.ndarray) -> None:
        pair = self.pairs.observe(positions, q_ref)
        if pair is not None:
            self.learn(pair)
            self.updates += 1

    def learn(self, pair: Pair) -> None:
        raise NotImplementedError


class ModelLessSource(_OnlineSource):
    """MODEL_LESS: the whole J estimated online (model-less control of continuum robots, after Yip &
    Camarillo), started at J_phy(q0) and kept physically plausible.

    :class:`robot.control.online.DirectionalRls` on the informative pairs; between pairs Ĵ stays
    (no model predicts how it changes). Each step Ĵ is projected into a trust region around PCC at
    the current command: column j may differ from J_phy,j(q) by at most
    ``trust_radius``·E_j/(1 + E_j)·‖J_phy,j(q)‖, E_j the evidence gathered on that column (prior
    units) — no evidence, no departure from a physically plausible Jacobian."""

    kind = "model_less"

    def reset(self, q0: np.ndarray) -> None:
        super().reset(q0)
        self.rls: DirectionalRls | None = None  # started at the first state's J_phy

    def learn(self, pair: Pair) -> None:
        if self.rls is not None:
            self.rls.update(pair.dp, pair.dq, pair.sd)

    def jacobian(self, st: JacobianState) -> JacobianResult:
        self.pairs.tick()
        if self.rls is None:
            self.rls = DirectionalRls(st.j_phy, self.cfg.prior_sd, self.cfg.forgetting)
        ev = self.rls.evidence()
        radius = self.cfg.trust_radius * ev / (1.0 + ev) * np.linalg.norm(st.j_phy, axis=0)
        dev = self.rls.j - st.j_phy
        norm = np.linalg.norm(dev, axis=0)
        scale = np.where(norm > radius, radius / np.maximum(norm, 1e-12), 1.0)
        self.rls.j = st.j_phy + dev * scale
        return JacobianResult(self.rls.j.copy())


class PhyKalmanSource(_OnlineSource):
    """PHY-KF: PCC with an online correction, J = J_phy(q) + D, D by a Kalman filter on the part of
    each informative motion PCC does not predict (the hybrid model-based/model-less idea: a PCC
    model whose Jacobian error is estimated online, after Zhai et al.'s Kalman-filtered compensation).

    :class:`robot.control.online.ConfigKalman`: zero-mean prior that D relaxes to with rack travel
    (``kalman.memory_mm``), bounded update size (``kalman.max_step``)."""

    kind = "phy_kf"

    def reset(self, q0: np.ndarray) -> None:
        super().reset(q0)
        k = self.cfg.kalman
        self.kf = ConfigKalman(self.m, k.prior_sd, k.memory_mm, k.max_step)
        self._q_last: np.ndarray | None = None

    def observe(self, positions: np.ndarray, q_ref: np.ndarray) -> None:
        q = np.asarray(q_ref, dtype=np.float64).reshape(-1)
        if np.all(np.isfinite(q)):
            if self._q_last is not None:
                self.kf.relax(float(np.linalg.norm(q - self._q_last)))
            self._q_last = q.copy()
        super().observe(positions, q_ref)

    def learn(self, pair: Pair) -> None:
        self.kf.update(pair.dp - pair.dp_pcc, pair.dq, pair.sd)

    def jacobian(self, st: JacobianState) -> JacobianResult:
        self.pairs.tick()
        return JacobianResult(st.j_phy + self.kf.d)


def net_source(model: Any, cfg: ControlConfig, kind: str | None = None, fusion: str | None = None) -> NetSource:
    """A model's source with ``control.jnet``'s kind/fusion unless overridden (a registry spec's)."""
    return NetSource(model, cfg.jnet, cfg.safety, kind, fusion)


def build_source(
    jacobian: str, cc: ControlConfig, geom: Geometry, *, model: Any | None = None, kind: str | None = None,
    fusion: str | None = None, bench: Any | None = None,
) -> JacobianSource:
    """The source named by a controller spec's ``jacobian`` (phy | net | oracle | model_less | phy_kf).

    ``net`` needs ``model``; ``oracle`` needs the twin's ``bench`` (its ``oracle_jacobian``)."""
    if jacobian == "phy":
        return PhySource()
    if jacobian == "net":
        if model is None:
            raise ValueError("jacobian 'net' needs a trained model")
        return net_source(model, cc, kind, fusion)
    if jacobian == "oracle":
        oracle = getattr(bench, "oracle_jacobian", None)
        if oracle is None:
            raise ValueError("jacobian 'oracle' is the twin plant's own: it needs the twin bench (evaluate.bench: twin)")
        return OracleSource(oracle, cc.oracle_step_mm)
    if jacobian == "model_less":
        return ModelLessSource(cc.model_less, geom)
    if jacobian == "phy_kf":
        return PhyKalmanSource(cc.model_less, geom)
    raise ValueError(f"unknown Jacobian source {jacobian!r} (known: {', '.join(SOURCE_KINDS)})")
