"""Curation reproduces a reference curated output (floats to 1e-9): a committed small one in CI, the last run's.

``test_curation_reproduces_the_committed_reference`` runs everywhere (CI included): it records the short
twin session of ``tests/fixtures/curation_reference.py`` and compares its curation with the copy
committed beside it (≈ 10 s). Its docstring says how to rewrite the reference after a change meant to
alter curation. The test below it needs a checkout with the pipeline's outs and skips without them.

A behaviour-preserving change of robot/data/curation*.py (a refactor) must leave every table and
number of ``data/curated/<session>`` as the last ``dvc repro`` wrote it. The check curates the
first recorded session of a checkout that holds the DVC outs (``data/raw``, ``data/calibration``,
``data/curated``: the repository's own after ``dvc pull``/``dvc repro``, or the one named by
``ROBOT_REFERENCE_ROOT``) with that checkout's params.yaml into a temporary folder, and compares.
It is skipped where those outs are absent, or where dvc.lock records other params for the curate
stage than params.yaml holds (the outs are stale: ``dvc repro curate`` first). About 30 s (the
video of one session is decoded): marked slow.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
import yaml

from robot.config import ParamsError, load_params, repo_root
from robot.data.curation import Calibration, curate_session
from robot.params import load_root
from tests.fixtures import curation_reference as reference
from tests.fixtures.curation_reference import RUN_KEYS


def test_curation_reproduces_the_committed_reference(tmp_path: Path) -> None:
    """Every table and number of the committed small reference (tests/fixtures/curation_reference/).

    It fails on any change of what curation computes, e.g. a jump threshold read as ≥ instead of >, a
    latency found one grid step off, a reason renamed. A change meant to do that rewrites the reference
    (``python -m tests.fixtures.curation_reference``) and commits its diff."""
    out = reference.curate(reference.record(tmp_path / "sim-ref"), tmp_path / "curated")
    for table in reference.TABLES:
        pd.testing.assert_frame_equal(pd.read_parquet(out / f"{table}.parquet"),
                                      pd.read_parquet(reference.REFERENCE / f"{table}.parquet"),
                                      check_exact=False, rtol=FLOAT_TOL, atol=FLOAT_TOL, obj=table)
    committed = json.loads((reference.REFERENCE / "curation.json").read_text())
    _assert_same(reference.summary(out), committed)


# Floats to 1e-9 (relative or absolute), everything else exact. Not "to the byte": the same code on
# two CPUs of one kind differs in the last bits (1e-13 mm in the node poses, 1e-16 in the latency
# score, measured 2026-12-21), far below any change of what curation computes.
FLOAT_TOL = 1e-9


def _assert_same(got: Any, want: Any, where: str = "curation.json") -> None:
    if isinstance(want, dict) and isinstance(got, dict):
        assert sorted(got) == sorted(want), f"{where}: keys {sorted(got)} != {sorted(want)}"
        for k in want:
            _assert_same(got[k], want[k], f"{where}.{k}")
    elif isinstance(want, list) and isinstance(got, list):
        assert len(got) == len(want), f"{where}: {len(got)} items != {len(want)}"
        for i, (g, w) in enumerate(zip(got, want)):
            _assert_same(g, w, f"{where}[{i}]")
    elif isinstance(want, float) and isinstance(got, (int, float)) and not isinstance(got, bool):
        assert math.isclose(got, want, rel_tol=FLOAT_TOL, abs_tol=FLOAT_TOL), f"{where}: {got} != {want}"
    else:
        assert got == want, f"{where}: {got!r} != {want!r}"


def _dotted(d: dict[str, Any], key: str) -> Any:
    for part in key.split("."):
        d = d[part]
    return d


def _reference() -> tuple[Path, str, dict[str, Any]]:
    root = Path(os.environ.get("ROBOT_REFERENCE_ROOT") or repo_root())
    index = root / "data/curated/curate.json"
    lock = root / "dvc.lock"
    if not (index.is_file() and (root / "data/raw").is_dir() and lock.is_file()):
        pytest.skip(f"no committed curate outs under {root} (data/curated/curate.json, data/raw: dvc pull)")
    sessions = json.loads(index.read_text())["sessions"]
    if not sessions:
        pytest.skip(f"{index}: no sessions")
    params = load_params(root / "params.yaml")
    locked = yaml.safe_load(lock.read_text())["stages"]["curate"]["params"]["params.yaml"]
    stale = [k for k, v in locked.items() if _dotted(params, k) != v]
    if stale:
        pytest.skip(f"{lock}: the curate outs were made with other params ({', '.join(stale)}): dvc repro curate")
    return root, sessions[0], params


@pytest.mark.slow
def test_curation_reproduces_the_committed_output(tmp_path: Path) -> None:
    root, sid, params = _reference()
    try:
        p = load_root(params)
    except ParamsError as e:
        pytest.skip(f"{root / 'params.yaml'} does not load with this code ({e}): rerun the pipeline first")
    cfg = dataclasses.replace(p.curate, workers=1)
    ref = root / "data/curated" / sid
    curate_session(root / "data/raw" / sid, tmp_path, cfg, Calibration.load(root / "data/calibration"),
                   camera=p.camera, vision=p.vision, difficulty=p.difficulty, progress=False)
    for table in ("poses", "samples", "steps"):
        pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / f"{table}.parquet"),
                                      pd.read_parquet(ref / f"{table}.parquet"), check_exact=True, obj=table)
    committed = json.loads((ref / "curation.json").read_text())
    ours = json.loads((tmp_path / "curation.json").read_text())
    assert {k: v for k, v in ours.items() if k not in RUN_KEYS} == \
        {k: v for k, v in committed.items() if k not in RUN_KEYS}
