"""The root params model (robot/params.py): the live params.yaml, every profile and the tests' own
params validate as a whole, and a bad knob in any section fails with its dotted key."""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path
from typing import Any

import pytest
import yaml

from robot.config import ParamsError, deep_merge, load_params
from robot.params import Params, load_checked, load_root
from tests.fixtures.params import FIXTURE_PARAMS, fixture_params

ROOT = Path(__file__).resolve().parents[1]
LIVE = load_params(ROOT / "params.yaml")
PROFILES = sorted((ROOT / "profiles").glob("*.yaml"))


def test_live_params_validate_as_a_whole():
    p = load_root(ROOT / "params.yaml")
    assert isinstance(p, Params) and p.profile == LIVE["profile"]
    assert [f.name for f in dataclasses.fields(Params) if f.name != "raw"] == list(LIVE), \
        "Params follows params.yaml's order"
    assert p.raw == LIVE, "the validated tree is kept as read (MLflow params, with_overrides)"


@pytest.mark.parametrize("profile", PROFILES, ids=lambda p: p.stem)
def test_every_profile_validates_as_a_whole(profile: Path):
    merged = deep_merge(LIVE, {**yaml.safe_load(profile.read_text()), "profile": profile.stem})
    assert load_root(merged).profile == profile.stem


def _keys(d: Any, prefix: str = "") -> set[str]:
    if not isinstance(d, dict):
        return set()
    return {f"{prefix}{k}" for k in d} | {x for k, v in d.items() for x in _keys(v, f"{prefix}{k}.")}


def test_test_params_validate_and_have_the_live_keys():
    """tests/fixtures/params.yaml is the tests' frozen copy: same knobs as params.yaml (values may differ)."""
    load_root(FIXTURE_PARAMS)
    assert _keys(fixture_params()) == _keys(LIVE), "update tests/fixtures/params.yaml with params.yaml's new keys"


def _first_number(node: dict[str, Any], prefix: str) -> str | None:
    for k, v in node.items():
        if isinstance(v, dict):
            found = _first_number(v, f"{prefix}.{k}")
            if found:
                return found
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            return f"{prefix}.{k}"
    return None


def _set(p: dict[str, Any], dotted: str, value: Any) -> dict[str, Any]:
    *path, last = dotted.split(".")
    node = p
    for k in path:
        node = node[int(k) if isinstance(node, list) else k]
    node[last] = value
    return p


NUMBERED = [s for s in LIVE if isinstance(LIVE[s], dict) and _first_number(LIVE[s], s)]


@pytest.mark.parametrize("section", NUMBERED)
def test_an_ill_typed_knob_in_any_section_names_its_key(section: str):
    key = _first_number(LIVE[section], section)
    assert key is not None
    with pytest.raises(ParamsError, match=rf"^{key.replace('.', r'[.]')}"):
        load_root(_set(copy.deepcopy(LIVE), key, "not-a-number"))


@pytest.mark.parametrize("key,value", [
    ("robot.rate_limit_mm", -1.0),
    ("camera.fps", 0.0),
    ("sim.capture.drop_probability", 1.5),
    ("bench.emulator.firmware.faults.drop_rx", 2.0),
    ("evaluate.workers", 0),
    ("report.dpi", 72),
    ("fidelity.n_configs", 0),
])
def test_an_out_of_range_knob_names_its_key(key: str, value: Any):
    with pytest.raises(ParamsError, match=key.replace(".", "[.]")):
        load_root(_set(copy.deepcopy(LIVE), key, value))


def test_babbling_easy_legs_stay_inside_the_easy_level():
    params = _set(copy.deepcopy(LIVE), "collect.babbling.walk.easy_bend_rad",
                  LIVE["difficulty"]["easy_max_bend_rad"] + 0.05)
    with pytest.raises(ParamsError, match=r"^collect[.]babbling[.]walk[.]easy_bend_rad: .* difficulty[.]easy_max_bend_rad"):
        load_root(params)


def test_unknown_and_missing_sections_and_keys_are_errors():
    with pytest.raises(ParamsError, match=r"^trainn: unknown section"):
        load_root({**LIVE, "trainn": {}})
    with pytest.raises(ParamsError, match=r"^monitor: missing section"):
        load_root({k: v for k, v in LIVE.items() if k != "monitor"})
    with pytest.raises(ParamsError, match=r"^control[.]dls[.]dampingg: unknown key"):
        load_root(_set(copy.deepcopy(LIVE), "control.dls.dampingg", 0.1))


def test_a_stage_refuses_a_bad_knob_in_a_section_it_does_not_read(tmp_path: Path):
    """load_checked (what every stage calls) validates the whole tree, not only the stage's sections."""
    bad = _set(copy.deepcopy(LIVE), "report.claims.alpha", "high")
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(bad, sort_keys=False))
    with pytest.raises(ParamsError, match=r"report[.]claims[.]alpha"):
        load_checked(tmp_path / "params.yaml")
    assert load_checked(ROOT / "params.yaml").raw == LIVE


def test_with_overrides_sets_dotted_keys_and_validates_again():
    p = load_root(ROOT / "params.yaml")
    q = p.with_overrides({"evaluate.workers": 1, "tracking.experiment": "other"})
    assert q.evaluate.workers == 1 and q.tracking.experiment == "other"
    assert p.raw == LIVE, "the original is left as it was"
    with pytest.raises(ParamsError, match=r"^evaluate[.]workerz: unknown key"):
        p.with_overrides({"evaluate.workerz": 1})
    with pytest.raises(ParamsError, match=r"^evaluate[.]workers"):
        p.with_overrides({"evaluate.workers": 0})
