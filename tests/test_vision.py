"""robot.vision: tag detection, camera-to-table mapping and node poses.

Synthetic frames (cv2.aruco + warpPerspective) test the pieces on their own; frames from the
twin's renderer (robot/sim/camera.py) test the accuracy targets of issue 4 and the heading
convention of robot/kinematics/pcc.py end to end.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from robot.config import camera_config, load_section, robot_config
from robot.kinematics import Geometry, RackBounds, pcc_forward, sample_feasible
from robot.session import camera_matrix
from robot.vision import (
    TableMapping,
    calibrate_from_images,
    detect_tags,
    estimate_node_poses,
    estimate_obstacle,
    fit_mapping,
    nominal_mapping,
    vision_config,
)
from robot.vision.markers import diagonal_centre, dictionary_id
from robot.vision.poses import chain_blobs, heading_from_corners, headings_from_chords, square_corners
from tests.fixtures.params import fixture_params

P = fixture_params()
RC, CC = robot_config(P), camera_config(P)
VC = vision_config(P)


# ----------------------------------------------------------------------------- pieces


def test_diagonal_centre_is_exact_under_perspective():
    sq = np.array([[0.0, 0.0], [40, 0], [40, 40], [0, 40]])
    H = np.array([[1.2, 0.3, 10], [-0.1, 0.9, 5], [0.002, 0.001, 1]])
    q = cv2.perspectiveTransform(sq.reshape(-1, 1, 2), H).reshape(4, 2)
    c = cv2.perspectiveTransform(np.array([[[20.0, 20.0]]]), H).reshape(2)
    np.testing.assert_allclose(diagonal_centre(q), c, atol=1e-9)
    assert np.linalg.norm(q.mean(0) - c) > 1e-3  # the corner mean is biased


def test_heading_convention_of_squares():
    for th in (-2.5, -0.4, 0.0, 0.3, 1.4, 3.0):
        c = square_corners(np.array([5.0, 7.0]), np.array(th), 40.0)
        assert heading_from_corners(c) == pytest.approx(th)
    # θ > 0 turns the tag's up axis toward +x (pcc.py): the TL→TR edge's midpoint moves to +x
    c = square_corners(np.zeros(2), np.array(0.3), 40.0)
    assert (c[0] + c[1]).mean() > 0 and 0.5 * (c[0] + c[1])[0] > 0


def _synthetic(ids_xy: dict[int, tuple[float, float]], H: np.ndarray, size: float, shape=(480, 640)) -> np.ndarray:
    """Tags of 36h11 of ``size`` mm at table points, seen through homography H (mm → px), 4x supersampled."""
    d = cv2.aruco.getPredefinedDictionary(dictionary_id("APRILTAG_36h11"))
    ss = 4
    S = np.array([[ss, 0, (ss - 1) / 2], [0, ss, (ss - 1) / 2], [0, 0, 1.0]])  # pixel centres at integers
    big = np.full((shape[0] * ss, shape[1] * ss), 200, np.uint8)
    for tid, (x, y) in ids_xy.items():
        n = 8 * 16
        tag = cv2.aruco.generateImageMarker(d, tid, n, borderBits=1)
        tag = cv2.copyMakeBorder(tag, 16, 16, 16, 16, cv2.BORDER_CONSTANT, value=255)
        m = tag.shape[0]
        half = size / 2 * m / n
        src = np.array([[-0.5, -0.5], [m - 0.5, -0.5], [m - 0.5, m - 0.5], [-0.5, m - 0.5]], np.float64)
        dst_mm = np.array([[x - half, y + half], [x + half, y + half], [x + half, y - half], [x - half, y - half]])
        dst = cv2.perspectiveTransform(dst_mm.reshape(-1, 1, 2), S @ H).reshape(4, 2)
        M = cv2.getPerspectiveTransform(src.astype(np.float32), dst.astype(np.float32))
        cv2.warpPerspective(tag, M, big.shape[::-1], dst=big, flags=cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_TRANSPARENT)
    img = cv2.GaussianBlur(cv2.resize(big, shape[::-1], interpolation=cv2.INTER_AREA), (0, 0), 0.5)
    noise = np.random.default_rng(0).normal(0, 2, img.shape)
    return np.clip(img + noise, 0, 255).astype(np.uint8)


def test_detect_tags_centres_on_synthetic_frame():
    # table mm → px: 0.8 px/mm, y up, mild perspective
    H = np.array([[0.8, 0.02, 320], [0.01, -0.8, 300], [0.00002, 0.00001, 1.0]])
    tags = {3: (-200.0, 100.0), 7: (0.0, 0.0), 11: (150.0, 200.0), 20: (250.0, -100.0)}
    img = _synthetic(tags, H, 40.0)
    det = detect_tags(img, "APRILTAG_36h11", VC)
    assert set(det) == set(tags)
    for tid, xy in tags.items():
        true = cv2.perspectiveTransform(np.array([[xy]], float), H).reshape(2)
        assert np.linalg.norm(det[tid].centre - true) < 0.15, tid
        assert det[tid].corners.shape == (4, 2)
    # corners in cv2.aruco order: TL is the printed top-left (table −x, +y)
    c = det[7].corners
    assert c[0, 0] < c[1, 0] and c[0, 1] < c[3, 1]  # TL left of TR; TL above BL in the image


def test_detect_tags_empty_and_wrong_family():
    assert detect_tags(np.full((100, 100), 128, np.uint8), "APRILTAG_36h11", VC) == {}
    with pytest.raises(ValueError, match="unknown tag family"):
        detect_tags(np.zeros((10, 10), np.uint8), "NOPE_1x1", VC)


def test_mapping_round_trip_and_persistence(tmp_path):
    m = nominal_mapping(CC)
    pts = np.array([[0.0, 0.0], [-700.0, 800.0], [600.0, -50.0], [123.4, 456.7]])
    for z in (0.0, 25.0):
        px = m.table_to_image(pts, z)
        np.testing.assert_allclose(m.image_to_table(px, z), pts, atol=1e-6)
    H = m.homography  # undistorted pixels → table at z = 0
    und = m.undistort(m.table_to_image(pts))
    u = np.column_stack([und, np.ones(len(und))]) @ m.K.T
    t = u @ H.T
    np.testing.assert_allclose(t[:, :2] / t[:, 2:], pts, atol=1e-6)
    m.save(tmp_path / "camera.json", {"mlflow_run_id": "x"})
    m2 = TableMapping.load(tmp_path / "camera.json")
    np.testing.assert_allclose(m2.table_to_image(pts), m.table_to_image(pts), atol=1e-9)


def test_fit_mapping_recovers_the_pose_from_four_points():
    m = nominal_mapping(CC)
    board = {int(k): v for k, v in CC.board.items()}
    px = {k: m.table_to_image(np.array([v]))[0] for k, v in board.items()}
    fit = fit_mapping(px, board, m.K, m.dist, CC.width, CC.height)
    assert fit.reprojection_error_px < 1e-6
    np.testing.assert_allclose(fit.camera_centre_mm, m.camera_centre_mm, atol=1e-4)
    with pytest.raises(ValueError, match="at least 4"):
        fit_mapping({0: px[0], 1: px[1], 2: px[2]}, board, m.K, m.dist, CC.width, CC.height)


def test_chain_and_chord_headings_on_pcc():
    geom = Geometry.from_config(RC)
    q = np.array([100, 80, 60, 90, 120, 100, 70, 70, 130, 90], float)
    nodes = pcc_forward(q, geom)
    shuffled = nodes[[3, 0, 5, 1, 4, 2], :2]
    xy = chain_blobs(shuffled, 6, 400.0)
    np.testing.assert_allclose(xy, nodes[:, :2])
    np.testing.assert_allclose(headings_from_chords(xy), nodes[:, 2], atol=1e-9)  # exact for PCC arcs


# ----------------------------------------------------------------------------- the twin's camera

sim_camera = pytest.importorskip("robot.sim.camera")
from robot.sim.config import SimCameraConfig  # noqa: E402

SIMCAM = load_section(SimCameraConfig, "sim.camera", P)


def _renderer(camera=CC, simcam=SIMCAM, seed=0):
    return sim_camera.CameraRenderer(camera, simcam, RC.n_segments, seed)


@pytest.fixture(scope="module")
def twin_frames():
    r = _renderer()
    geom, bounds = Geometry.from_config(RC), RackBounds.from_config(RC)
    qs = sample_feasible(np.random.default_rng(5), bounds, 40)
    poses = pcc_forward(qs, geom)
    imgs = [r.render(p, None, k * 33_333_333) for k, p in enumerate(poses)]
    return r, poses, imgs


@pytest.fixture(scope="module")
def twin_mapping(twin_frames):
    _, _, imgs = twin_frames
    return calibrate_from_images(imgs[:8], CC, VC, camera_matrix(CC), np.array(CC.dist))


def test_calibration_matches_the_twin_camera(twin_frames, twin_mapping):
    r, _, _ = twin_frames
    m = twin_mapping
    assert m.reprojection_error_px < 0.3
    grid = np.array([[x, y] for x in np.linspace(-700, 700, 8) for y in np.linspace(-50, 750, 6)])
    err = np.linalg.norm(m.table_to_image(grid) - r.project(grid), axis=1)
    assert err.max() < 0.3  # px over the whole workspace
    assert max(np.hypot(*v) for v in m.board_residuals_mm.values()) < 0.5


def _errors(est: np.ndarray, truth: np.ndarray, found: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    e = np.linalg.norm(est[found, :2] - truth[found, :2], axis=1)
    h = np.abs(np.angle(np.exp(1j * (est[found, 2] - truth[found, 2]))))
    return e, np.degrees(h)


def test_node_poses_meet_the_issue_targets_on_the_twin(twin_frames, twin_mapping):
    _, poses, imgs = twin_frames
    errs, herrs, found_all, sep_ok = [], [], [], []
    for img, truth in zip(imgs, poses):
        est, q = estimate_node_poses(img, twin_mapping, CC, RC.n_segments, VC)
        assert est.shape == (RC.n_segments + 1, 3)
        f = q["found"]
        assert np.all(np.isnan(est[~f]))
        e, h = _errors(est, truth, f)
        errs.append(e)
        herrs.append(h)
        d = np.linalg.norm(truth[:, None, :2] - truth[None, :, :2], axis=2) + np.eye(len(truth)) * 1e9
        sep = d.min(1) > 1.3 * CC.tag_size_mm  # tags that do not overlap a neighbour's
        assert np.all(q["reproj_px"][f & sep] < 0.5)  # a clean tag fits its square
        found_all.append(f[sep])
        sep_ok.append(sep)
    e, h = np.concatenate(errs), np.concatenate(herrs)
    assert np.median(e) <= 1.0 and np.percentile(e, 99) <= 3.0, (np.median(e), np.percentile(e, 99))
    assert np.median(h) <= 1.0, np.median(h)
    assert np.concatenate(found_all).mean() >= 0.99  # separated tags are found


def test_heading_sign_convention_against_the_twin():
    """Left rack longer → θ > 0 → the tip moves to +x (pcc.py), and vision reads the same."""
    r = _renderer()
    geom = Geometry.from_config(RC)
    m = nominal_mapping(CC)
    for sign in (+1, -1):
        q = np.full(2 * RC.n_segments, 80.0)
        q[0::2] += sign * 15.0  # every segment bends the same way
        q[1::2] -= sign * 15.0
        truth = pcc_forward(q, geom)
        assert np.sign(truth[-1, 0]) == sign and np.all(np.sign(truth[1:, 2]) == sign)
        est, qual = estimate_node_poses(r.render(truth, None, 0), m, CC, RC.n_segments, VC)
        assert qual["found"].all()
        assert np.all(np.sign(est[1:, 2]) == sign)
        np.testing.assert_allclose(est[:, 2], truth[:, 2], atol=np.radians(1.5))
        np.testing.assert_allclose(est[:, :2], truth[:, :2], atol=2.0)


def test_obstacle_on_the_twin(twin_mapping):
    r = _renderer()
    geom = Geometry.from_config(RC)
    truth = pcc_forward(np.full(2 * RC.n_segments, 100.0), geom)
    img = r.render(truth, (-250.0, 300.0, 60.0), 0)
    xy = estimate_obstacle(img, twin_mapping, CC, VC)
    assert xy is not None and np.hypot(xy[0] + 250.0, xy[1] - 300.0) < 1.0
    assert estimate_obstacle(r.render(truth, None, 0), twin_mapping, CC, VC) is None


def test_blob_markers_on_the_twin():
    cam = dataclasses.replace(CC, marker="blob")
    r = _renderer(cam)
    geom, bounds = Geometry.from_config(RC), RackBounds.from_config(RC)
    m = nominal_mapping(cam)
    vc = dataclasses.replace(VC, blob_gray_threshold=int((SIMCAM.blob_level + SIMCAM.table_level) / 2))
    errs, herrs = [], []
    for q in sample_feasible(np.random.default_rng(2), bounds, 12):
        truth = pcc_forward(q, geom)
        d = np.linalg.norm(truth[:, None, :2] - truth[None, :, :2], axis=2) + np.eye(len(truth)) * 1e9
        if d.min() < 1.5 * SIMCAM.blob_diameter_mm:
            continue
        est, qual = estimate_node_poses(r.render(truth, None, 0), m, cam, RC.n_segments, vc)
        assert qual["found"].all()
        e, h = _errors(est, truth, qual["found"])
        errs.append(e)
        herrs.append(h)
    e, h = np.concatenate(errs), np.concatenate(herrs)
    assert np.median(e) < 1.0 and e.max() < 3.0, (np.median(e), e.max())
    assert np.median(h) < 2.0, np.median(h)  # chords amplify position noise (θ_k = 2φ_k − θ_{k−1})


def test_refine_intrinsics_repairs_a_wrong_lens_model(twin_frames):
    """k1 off by 0.02 and f by 2 %: the board alone cannot tell; the node tags' known size can."""
    r, poses, imgs = twin_frames
    K = camera_matrix(CC)
    K[0, 0] *= 1.02
    K[1, 1] *= 1.02
    dist = np.array(CC.dist)
    dist[0] += 0.02
    grid = np.array([[x, y] for x in np.linspace(-700, 700, 8) for y in np.linspace(-50, 750, 6)])
    plain = calibrate_from_images(imgs[:20], CC, VC, K, dist)
    refined = calibrate_from_images(imgs[:20], CC, dataclasses.replace(VC, refine_intrinsics=True), K, dist)
    err_plain = np.linalg.norm(plain.table_to_image(grid) - r.project(grid), axis=1).max()
    err_refined = np.linalg.norm(refined.table_to_image(grid) - r.project(grid), axis=1).max()
    assert err_plain > 1.0 and err_refined < 0.5, (err_plain, err_refined)
    assert refined.info["dk1"] == pytest.approx(-0.02, abs=0.005)


def test_yellow_blobs_in_colour_images():
    img = np.full((200, 300, 3), (90, 90, 90), np.uint8)
    centres = [(50.3, 60.7), (150.0, 100.25), (240.6, 150.5)]
    big = cv2.resize(img, None, fx=8, fy=8, interpolation=cv2.INTER_NEAREST)
    for x, y in centres:
        cv2.circle(big, (int(round((x + 0.4375) * 8)), int(round((y + 0.4375) * 8))), 48, (0, 220, 230), -1)
    img = cv2.resize(big, (300, 200), interpolation=cv2.INTER_AREA)
    cv2.circle(img, (20, 180), 6, (250, 250, 250), -1)  # bright but not yellow: ignored in colour mode
    from robot.vision import detect_blobs

    blobs = detect_blobs(img, VC)
    assert len(blobs) == 3
    got = sorted((b.centre[0], b.centre[1]) for b in blobs)
    true = [((round((x + 0.4375) * 8) - 3.5) / 8, (round((y + 0.4375) * 8) - 3.5) / 8) for x, y in centres]
    np.testing.assert_allclose(got, true, atol=0.1)


def test_chain_blobs_on_a_curled_robot_and_with_clutter():
    # a twin plant shape whose tip curls back near node 2: greedy nearest-neighbour picks the tip
    nodes = np.array([[0.0, 0.0], [-5.796, 82.262], [9.76, 186.663], [49.932, 224.625], [103.82, 204.187],
                      [44.496, 196.222]])
    clutter = np.array([[400.0, 300.0], [-300.0, 500.0]])
    pts = np.concatenate([nodes[[4, 1, 5, 0, 3, 2]], clutter])
    np.testing.assert_allclose(chain_blobs(pts, 6, 190.0, max_turn_rad=4.5), nodes)  # the last bend is 3.8 rad
    merged = np.zeros(len(pts), bool)
    merged[4] = True  # node 3's blob holds two nodes: the chain ends where it comes within reach
    out = chain_blobs(pts, 6, 190.0, merged=merged, max_turn_rad=4.5)
    found = np.isfinite(out[:, 0])
    assert found[0] and not found[3:].any()  # never a wrong label
    np.testing.assert_allclose(out[found], nodes[: found.sum()])
