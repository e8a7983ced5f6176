"""Typed params of the model (``model:``), training (``train:``) and one-step evaluation (``one_step:``).

Gate modes (``MODES``) are a parameter of the model *and* of the loss; :func:`mode_spec`
is the one table that says what each mode changes. See docs/model.md.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

from robot.config import ParamsError, load_section

PRECISIONS = ("float32", "bf16")  # train.fit.precision (robot.model.precision)
KERNELS = ("portable", "native")  # train.fit.kernels (robot.model.precision.training_kernels)

# The paper's three controllers first, then our ablations.
PAPER_MODES = ("phy", "hybrid", "pure_nn")
ABLATION_MODES = ("residual", "scalar_gate", "no_gru", "uni_gru", "no_fk_loss")
MODES = PAPER_MODES + ABLATION_MODES

GateKind = Literal["learned", "zero", "one", "additive", "scalar"]
GruKind = Literal["bi", "uni", "none"]


@dataclasses.dataclass(frozen=True)
class ModeSpec:
    """What one gate mode changes: the fusion rule, the sequence model, the loss, training."""

    gate: GateKind  # learned β (3/segment) | β≡0 | β≡1 | ΔX_nom + ΔX_net | one learned β per segment
    gru: GruKind  # Bi-GRU (paper) | base→tip GRU | none (local experts only)
    fk_loss: bool  # L_global (the differentiable FK term) in the loss
    trainable: bool  # False for phy: the model is PCC exactly and is written without training


_SPECS: dict[str, ModeSpec] = {
    "hybrid": ModeSpec("learned", "bi", True, True),
    "pure_nn": ModeSpec("zero", "bi", True, True),
    "phy": ModeSpec("one", "bi", True, False),
    "residual": ModeSpec("additive", "bi", True, True),
    "scalar_gate": ModeSpec("scalar", "bi", True, True),
    "no_gru": ModeSpec("learned", "none", True, True),
    "uni_gru": ModeSpec("learned", "uni", True, True),
    "no_fk_loss": ModeSpec("learned", "bi", False, True),
}


def mode_spec(mode: str) -> ModeSpec:
    """The :class:`ModeSpec` of a mode name; ValueError names the known modes."""
    try:
        return _SPECS[mode]
    except KeyError:
        raise ValueError(f"unknown mode {mode!r} (known: {', '.join(MODES)})") from None


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Sizes of SpatioCoupledNet (paper §III-A). Defaults give z ∈ R^390 and ≈ 640k parameters."""

    expert_hidden: int  # h^(i) width
    expert_blocks: int  # residual blocks per expert (Linear-LN-GELU-Linear + skip)
    gru_hidden: int  # per direction: H^(i) = 2 · gru_hidden (= 256)
    head_hidden: int  # hidden width of the prediction head and of the gate head
    gate_prior: float  # β at initialisation (toward the PCC prior), in (0, 1)

    def validate(self, name: str = "model") -> None:
        for k in ("expert_hidden", "gru_hidden", "head_hidden"):
            if getattr(self, k) < 1:
                raise ParamsError(f"{name}.{k}: must be >= 1")
        if self.expert_blocks < 0:
            raise ParamsError(f"{name}.expert_blocks: must be >= 0")
        if not 0.0 < self.gate_prior < 1.0:
            raise ParamsError(f"{name}.gate_prior: must lie in (0, 1), got {self.gate_prior}")


@dataclasses.dataclass(frozen=True)
class LossConfig:
    """L_total = L_global + λ L_local (paper §III-B); Huber δ in raw units (mm and rad alike)."""

    delta: float
    w_x: float
    w_y: float
    w_theta: float  # w_θ ≫ w_x, w_y: 1 mrad ≈ 1 mm at this weight (quadratic regime: √w)
    w_global_xy: float  # global term on node positions
    w_global_theta: float  # global term on node headings (0: headings enter through positions)
    lambda_local: float

    def validate(self, name: str = "train.loss") -> None:
        if self.delta <= 0:
            raise ParamsError(f"{name}.delta: must be positive")
        for k in ("w_x", "w_y", "w_theta", "w_global_xy", "w_global_theta", "lambda_local"):
            if getattr(self, k) < 0:
                raise ParamsError(f"{name}.{k}: must be >= 0")


@dataclasses.dataclass(frozen=True)
class FitConfig:
    """The optimisation loop."""

    seed: int
    batch_size: int
    lr: float
    weight_decay: float
    max_epochs: int
    patience: int  # epochs without a val improvement > min_delta before stopping
    min_delta: float  # relative improvement that counts (e.g. 0.001 = 0.1 %)
    grad_clip: float  # max global grad norm (0: off)
    warn_train_s: float  # wall-clock guard: warns once past it, never stops (the model must not
    # depend on machine speed; epochs and early stopping decide; 0: off)
    threads: int  # torch CPU threads
    precision: str  # float32 | bf16 (autocast of the training forward; an error where bf16 is not native)
    kernels: str  # portable (oneDNN off, MKL's AVX2 branch: the same float32 code on AVX2 CPUs) | native
    device: str  # auto (CUDA when present) | cpu | cuda

    def validate(self, name: str = "train.fit") -> None:
        if self.batch_size < 1 or self.max_epochs < 0 or self.patience < 1 or self.threads < 1:
            raise ParamsError(f"{name}: batch_size, patience, threads must be >= 1, max_epochs >= 0")
        if self.device not in ("auto", "cpu", "cuda"):
            raise ParamsError(f"{name}.device: one of auto, cpu, cuda")
        if self.precision not in PRECISIONS:
            raise ParamsError(f"{name}.precision: one of {', '.join(PRECISIONS)}, got {self.precision!r}")
        if self.kernels not in KERNELS:
            raise ParamsError(f"{name}.kernels: one of {', '.join(KERNELS)}, got {self.kernels!r}")
        if self.precision == "bf16" and self.kernels == "portable":
            raise ParamsError(f"{name}.kernels: bf16 autocast runs on oneDNN's CPU-specific kernels; "
                              "set kernels: native with precision: bf16")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """``train:``: which modes the DVC matrix trains, the loss and the loop."""

    modes: list[str]
    loss: LossConfig
    fit: FitConfig

    def validate(self, name: str = "train") -> None:
        for m in self.modes:
            if m not in MODES:
                raise ParamsError(f"{name}.modes: unknown mode {m!r} (known: {', '.join(MODES)})")


@dataclasses.dataclass(frozen=True)
class OneStepConfig:
    """``one_step:``: the one-step evaluation on the test split."""

    batch_size: int  # levels: every one of robot.kinematics.difficulty.LEVELS (no params key)


def model_config(params: dict[str, Any]) -> ModelConfig:
    return load_section(ModelConfig, "model", params)


def train_config(params: dict[str, Any]) -> TrainConfig:
    return load_section(TrainConfig, "train", params)


def one_step_config(params: dict[str, Any]) -> OneStepConfig:
    return load_section(OneStepConfig, "one_step", params)
