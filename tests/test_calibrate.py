"""Calibrate: bounds refit from jam points (units, the twin's plant), bounds_rms, the stage end to end."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest
from numpy.polynomial import polynomial as P

from robot.config import camera_config, load_section, robot_config
from robot.session.jams import (
    CalibrateConfig,
    bounds_rms,
    classify_points,
    drop_after_snap,
    fit_bounds,
    jam_points_from_events,
    twin_jam_boundary,
)
from tests.fixtures.params import fixture_params, section

PARAMS = fixture_params()
RC = robot_config(PARAMS)
FIT = section(CalibrateConfig, "calibrate")
PRIOR = {"f_min": RC.bounds.f_min, "f_max": RC.bounds.f_max}


def _points(seg: int, qr: np.ndarray, ql: np.ndarray, session: str = "s", kind: str = "jam") -> pd.DataFrame:
    return pd.DataFrame({"session": session, "t_ns": np.arange(len(qr)) * 1000, "kind": kind, "segment": seg,
                         "q_L": ql, "q_R": qr, "source": "test"})


def test_full_refit_recovers_a_shifted_curved_boundary():
    rng = np.random.default_rng(0)
    true = [np.array(c, float) + np.array([2.5, -0.02, 0.0003]) for c in RC.bounds.f_max]
    parts = []
    for i in range(RC.n_segments):  # q_R where the true bound stays below rack_max
        hi = min(q for q in np.linspace(10, 160, 301) if P.polyval(q, true[i]) > RC.rack_max_mm - 5)
        qr = rng.uniform(10, hi, 40)
        parts.append(_points(i + 1, qr, P.polyval(qr, true[i]) + rng.normal(0, 0.1, qr.size)))
    pts = pd.concat(parts, ignore_index=True)
    fit = fit_bounds(pts, PRIOR, RC.rack_min_mm, RC.rack_max_mm, FIT)
    truth = {"f_min": RC.bounds.f_min, "f_max": [c.tolist() for c in true]}
    rng_map = fit.probed_ranges()
    assert set(rng_map) == {(i + 1, "max") for i in range(RC.n_segments)}
    assert bounds_rms(fit, truth, rng_map) < 0.1
    assert bounds_rms(PRIOR, truth, rng_map) > 1.0
    assert all(f["mode"] == "full" and f["residual_rms_mm"] < 0.2 for f in fit.fits if f["side"] == "max")
    assert fit.f_min == [list(map(float, c)) for c in RC.bounds.f_min]  # no points: the prior stays


def test_few_points_fit_an_offset_and_outliers_are_dropped():
    qr = np.array([120.0, 125.0, 130.0, 135.0, 140.0])  # where f_min lies above rack_min
    ql = P.polyval(qr, RC.bounds.f_min[2]) - 1.5
    ql[2] += 8.0  # a wild point
    fit = fit_bounds(_points(3, qr, ql), PRIOR, RC.rack_min_mm, RC.rack_max_mm,
                     dataclasses.replace(section(CalibrateConfig, "calibrate"), bounds_min_points=6))
    rec = next(f for f in fit.fits if f["segment"] == 3 and f["side"] == "min")
    assert rec["mode"] == "offset" and rec["n_outliers"] == 1
    np.testing.assert_allclose(np.array(fit.f_min[2]) - np.array(RC.bounds.f_min[2]), [-1.5, 0, 0], atol=1e-9)


def test_classification_and_rack_limit_points():
    pts = _points(1, np.array([50.0, 120.0, 150.0]),
                  np.array([P.polyval(50.0, RC.bounds.f_max[0]), P.polyval(120.0, RC.bounds.f_min[0]), 159.0]))
    assert classify_points(pts, PRIOR, RC.rack_min_mm, RC.rack_max_mm).tolist() == ["max", "min", "rack"]
    fit = fit_bounds(pts, PRIOR, RC.rack_min_mm, RC.rack_max_mm, FIT)
    assert fit.rack_limit_points == 1


def test_points_after_a_snap_are_dropped():
    pts = pd.DataFrame({"session": ["a"] * 4 + ["b"], "t_ns": [1, 2, 3, 4, 1], "kind": ["jam", "snap", "jam", "jam", "jam"],
                        "segment": 1, "q_L": 0.0, "q_R": 0.0, "source": "t"})
    kept = drop_after_snap(pts)
    assert kept["t_ns"].tolist() == [1, 2, 1] and kept["session"].tolist() == ["a", "a", "b"]


def test_bounds_rms_values():
    shifted = {"f_min": [[c[0] - 2.0, *c[1:]] for c in RC.bounds.f_min], "f_max": RC.bounds.f_max}
    assert bounds_rms(PRIOR, PRIOR, (10.0, 160.0)) == 0.0
    assert bounds_rms(shifted, PRIOR, (10.0, 160.0)) == pytest.approx(np.sqrt(0.5) * 2.0)  # half the bounds moved
    assert bounds_rms(shifted, PRIOR, {(1, "min"): (10.0, 50.0)}) == pytest.approx(2.0)
    assert np.isnan(bounds_rms(shifted, PRIOR, {}))


def test_events_parsing():
    ev = pd.DataFrame({"t_ns": [5, 6, 7, 8], "kind": ["jam", "note", "snap", "jam"],
                       "details": [{"segment": 2, "q_servo_mm": [100.0, 40.0]}, {}, {"segment": 1, "q_L": 1.0, "q_R": 2.0},
                                   {"no": "segment"}]})
    pts = jam_points_from_events(ev, "s1")
    assert pts[["segment", "q_L", "q_R", "kind"]].values.tolist() == [[2, 100.0, 40.0, "jam"], [1, 1.0, 2.0, "snap"]]


# ----------------------------------------------------------------------------- the twin's plant

plant_mod = pytest.importorskip("robot.sim.plant")


def _probe_plant(seed: int, segs_qr: np.ndarray) -> tuple[pd.DataFrame, np.ndarray]:
    """Ramp every left rack past f_max at several q_R (one episode each): events + hidden jam offsets."""
    from robot.sim.config import PlantConfig

    plant = plant_mod.Plant(RC, load_section(PlantConfig, "sim.plant", PARAMS), seed=seed)
    n = RC.n_segments
    rows = []
    for ep, qr in enumerate(segs_qr):
        q = np.empty(2 * n)
        q[1::2] = qr
        q[0::2] = [P.polyval(qr, RC.bounds.f_max[i]) - 4 for i in range(n)]
        plant.reset(q)
        for _ in range(60):
            q[0::2] += 0.3
            plant.step(q.copy(), 0.02)
        rows += [{"t_ns": e.t_ns, "kind": e.kind, "details": e.details, "session": f"ep{ep}"} for e in plant.pop_events()]
    return pd.DataFrame(rows), plant.draw.jam_offset_mm


def test_refit_from_the_twins_jam_events_matches_its_hidden_boundary():
    events, offset = _probe_plant(1, np.linspace(20, 75, 10))
    assert {"jam", "snap"} <= set(events["kind"])
    pts = pd.concat([jam_points_from_events(g, s) for s, g in events.groupby("session")], ignore_index=True)
    fit = fit_bounds(pts, PRIOR, RC.rack_min_mm, RC.rack_max_mm, FIT)
    meta = {"robot": {"bounds": PRIOR}, "sim": {"session_draw": {"jam_offset_mm": list(offset)}}}
    truth = twin_jam_boundary(meta)
    assert truth["f_max"][0][0] == pytest.approx(RC.bounds.f_max[0][0] + offset[0])
    assert truth["f_min"][1][0] == pytest.approx(RC.bounds.f_min[1][0] - offset[2])
    ranges = fit.probed_ranges()
    assert len(ranges) == RC.n_segments
    assert bounds_rms(fit, truth, ranges) < 0.5  # issue 4 target: ≤ 2 mm
    assert bounds_rms(PRIOR, truth, ranges) > 1.0
    # keeping the points after a snap (rack slipped against its servo) is clearly worse
    bad = fit_bounds(pts, PRIOR, RC.rack_min_mm, RC.rack_max_mm, dataclasses.replace(section(CalibrateConfig, "calibrate"), bounds_drop_after_snap=False))
    assert bounds_rms(bad, truth, ranges) > 2 * bounds_rms(fit, truth, ranges)


# ----------------------------------------------------------------------------- the stage


def test_calibrate_stage_end_to_end(tmp_path, monkeypatch):
    sim_camera = pytest.importorskip("robot.sim.camera")
    import sys

    from robot.kinematics import Geometry, pcc_forward
    from robot.session import SessionConfig, SessionWriter, session_meta
    from robot.sim.config import SimCameraConfig
    from robot.types import Event, Frame
    from robot.vision import TableMapping

    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parents[1] / "stages"))
    import calibrate as stage

    cc = camera_config(PARAMS)
    r = sim_camera.CameraRenderer(cc, load_section(SimCameraConfig, "sim.camera", PARAMS), RC.n_segments, 0)
    geom = Geometry.from_config(RC)
    events, _ = _probe_plant(2, np.linspace(25, 70, 6))
    raw = tmp_path / "raw"
    for k in range(2):
        meta = session_meta(RC, cc, "sim", 50.0, "test", sim={"seed": k}, session_id=f"s{k}")
        with SessionWriter(raw / f"s{k}", meta, section(SessionConfig, "session")) as w:
            for j in range(4):
                q = np.full(2 * RC.n_segments, 60.0 + 10 * j)
                w.write_frame(Frame(r.render(pcc_forward(q, geom), None, j * 33_000_000), j * 33_000_000, j))
            for e in events[events["session"] == f"ep{k}"].itertuples():
                w.write_event(Event(int(e.t_ns), e.kind, e.details))
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    out = tmp_path / "cal"
    assert stage.main(["--raw", str(raw), "--out", str(out)]) == 0
    cam = json.loads((out / "camera.json").read_text())
    bounds = json.loads((out / "bounds.json").read_text())
    assert cam["mlflow_run_id"] and bounds["mlflow_run_id"] == cam["mlflow_run_id"]
    m = TableMapping.load(out / "camera.json")
    grid = np.array([[x, y] for x in (-600.0, 0.0, 600.0) for y in (0.0, 400.0, 750.0)])
    assert np.abs(m.table_to_image(grid) - r.project(grid)).max() < 0.3
    assert bounds["jam_points"] > 0 and bounds["f_max"] != RC.bounds.f_max
    assert len(bounds["f_min"]) == RC.n_segments and {"rack_min_mm", "rack_max_mm", "fits"} <= set(bounds)
