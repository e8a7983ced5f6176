"""The typed params loader names the key at fault."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import yaml

from robot.config import ParamsError, RobotConfig, camera_config, load_params, load_section, robot_config

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def params():
    return load_params(ROOT / "params.yaml")


def test_defaults_load(params):
    cfg = robot_config(params)
    assert cfg.n_segments == len(cfg.c_mm)
    assert cfg.c_mm == [92.0, 108.0, 123.5, 140.0, 156.0]
    assert camera_config(params).fps > 0


def test_missing_key_names_dotted_path(params):
    p = copy.deepcopy(params)
    del p["robot"]["bounds"]["f_max"]
    with pytest.raises(ParamsError, match=r"robot\.bounds\.f_max: missing key"):
        robot_config(p)


def test_unknown_key_names_dotted_path(params):
    p = copy.deepcopy(params)
    p["robot"]["rack_maxx_mm"] = 3
    with pytest.raises(ParamsError, match=r"robot\.rack_maxx_mm: unknown key"):
        robot_config(p)


def test_ill_typed_key_names_dotted_path(params):
    p = copy.deepcopy(params)
    p["robot"]["c_mm"][2] = "wide"
    with pytest.raises(ParamsError, match=r"robot\.c_mm\[2\]: expected a number"):
        robot_config(p)
    p = copy.deepcopy(params)
    p["robot"]["n_segments"] = 5.5
    with pytest.raises(ParamsError, match=r"robot\.n_segments: expected an integer"):
        robot_config(p)


def test_length_mismatch_with_n_segments(params):
    p = copy.deepcopy(params)
    p["robot"]["n_segments"] = 4
    with pytest.raises(ParamsError, match=r"robot\.c_mm: needs 4 entries"):
        robot_config(p)


def test_missing_section_and_bad_file(tmp_path, params):
    with pytest.raises(ParamsError, match="nosuch: missing section"):
        load_section(RobotConfig, "nosuch", params)
    bad = tmp_path / "params.yaml"
    bad.write_text("robot: [unclosed")
    with pytest.raises(ParamsError, match="not valid YAML"):
        load_params(bad)
    with pytest.raises(ParamsError, match="not found"):
        load_params(tmp_path / "absent.yaml")


def test_every_section_is_a_mapping():
    data = yaml.safe_load((ROOT / "params.yaml").read_text())
    assert isinstance(data.pop("profile"), str)  # the one scalar: which run profile made these params
    assert all(isinstance(v, dict) for v in data.values())
