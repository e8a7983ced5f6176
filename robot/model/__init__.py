"""SpatioCoupledNet (paper §III-A), its physics-constrained loss (§III-B) and training.

Public API: :class:`SpatioCoupledNet`, :class:`ModelOutput`, :func:`load_model`,
:func:`save_model`, :class:`ModelConfig`, :data:`MODES`.
"""

from robot.model.config import MODES, ModelConfig, mode_spec
from robot.model.io import load_model, save_model
from robot.model.spatiocoupled import ModelOutput, SpatioCoupledNet, nominal_increment

__all__ = ["MODES", "ModelConfig", "ModelOutput", "SpatioCoupledNet", "load_model", "mode_spec",
           "nominal_increment", "save_model"]
