"""Profiles (robot/profiles.py): profiles/<name>.yaml applied as DVC `-S` overrides."""

from __future__ import annotations

import pytest
import yaml

from robot.config import ParamsError, deep_merge
from robot.profiles import apply_profile, overrides
from tests.conftest import ROOT

PROFILES = sorted(p.stem for p in (ROOT / "profiles").glob("*.yaml"))


@pytest.mark.parametrize("name", PROFILES)
def test_profile_through_dvc_overrides_equals_the_merged_params(name, tmp_path):
    params = tmp_path / "params.yaml"
    params.write_text((ROOT / "params.yaml").read_text())
    apply_profile(params, name, ROOT)  # DVC's apply_overrides: what `dvc exp run -S` does
    want = deep_merge(yaml.safe_load((ROOT / "params.yaml").read_text()),
                      yaml.safe_load((ROOT / "profiles" / f"{name}.yaml").read_text()))
    want["profile"] = name
    assert yaml.safe_load(params.read_text()) == want
    assert overrides(name, ROOT)[0] == f"profile={name}"


def test_profile_errors_name_the_file(tmp_path):
    with pytest.raises(ParamsError, match="no profile 'nope'"):
        overrides("nope", ROOT)
    (tmp_path / "profiles").mkdir()
    (tmp_path / "profiles" / "bad.yaml").write_text("collect: {no_such_key: 1}\n")
    (tmp_path / "params.yaml").write_text("profile: default\ncollect: {n_sessions: 2}\n")
    with pytest.raises(ParamsError, match="profiles/bad.yaml"):  # a typo is an error, not a new key
        apply_profile(tmp_path / "params.yaml", "bad", tmp_path)
