"""Save/load round trip: model.pt loads with torch.load(weights_only=True), outputs identical."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import torch

from robot.model.config import ModelConfig
from robot.model.data import normalisation_from_frame
from robot.model.io import load_model, save_model
from robot.model.spatiocoupled import SpatioCoupledNet
from robot.model.synthetic import synthetic_features
from tests.fixtures.params import section
from tests.test_model import random_inputs

torch.set_num_threads(1)


def test_save_load_round_trip(tmp_path: Path) -> None:
    cfg = dataclasses.replace(section(ModelConfig, "model"), expert_hidden=16, expert_blocks=1, gru_hidden=8, head_hidden=16, gate_prior=0.8)
    torch.manual_seed(0)
    model = SpatioCoupledNet(cfg, 3, "scalar_gate")
    model.set_normalisation(*normalisation_from_frame(synthetic_features(100, 3)))
    with torch.no_grad():
        model.heads.fc2_weight.normal_()
    path = save_model(model, tmp_path / "m")
    assert path.name == "model.pt"
    raw = torch.load(path, weights_only=True)  # plain tensors and values only
    assert raw["mode"] == "scalar_gate" and raw["n_segments"] == 3
    loaded = load_model(tmp_path / "m")
    assert not loaded.training and loaded.mode == "scalar_gate" and loaded.cfg == cfg
    s = random_inputs(6, 3)
    model.eval()
    for a, b in zip(model(s), loaded(s)):
        assert torch.equal(a, b)
    assert torch.equal(loaded.in_std, model.in_std) and not torch.all(loaded.in_std == 1)
