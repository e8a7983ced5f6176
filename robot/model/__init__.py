"""SpatioCoupledNet (paper §III-A), its physics-constrained loss (§III-B) and training.

Public API: :class:`SpatioCoupledNet`, :class:`ModelOutput`, :func:`load_model`,
:func:`save_model`, :class:`ModelConfig`, :data:`MODES`.

The torch-backed names load on first use (PEP 562): ``robot.model.config`` alone, which every stage's
params check imports (robot/params.py), must not pull in torch.
"""

from typing import Any

from robot.model.config import MODES, ModelConfig, mode_spec

__all__ = ["MODES", "ModelConfig", "ModelOutput", "SpatioCoupledNet", "load_model", "mode_spec",
           "nominal_increment", "save_model"]
_IO_NAMES = ("load_model", "save_model")
_NET_NAMES = ("ModelOutput", "SpatioCoupledNet", "nominal_increment")


def __getattr__(name: str) -> Any:
    if name in _IO_NAMES:
        from robot.model import io  # torch: loaded on first use of the name (the module doc)

        return getattr(io, name)
    if name in _NET_NAMES:
        from robot.model import spatiocoupled  # torch: loaded on first use of the name (the module doc)

        return getattr(spatiocoupled, name)
    raise AttributeError(f"module 'robot.model' has no attribute {name!r}")
