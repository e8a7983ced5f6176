"""The twin's camera (E9): geometry matches OpenCV's model and real detectors read the frames."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from robot.config import camera_config, robot_config
from robot.kinematics import Geometry, pcc_forward
from robot.sim.camera import CameraRenderer, aruco_dictionary
from robot.sim.config import sim_config
from tests.fixtures.params import fixture_params

# The renderer places tags to ~0.03 px (black-square centroids); what scatters is cv2.aruco's corner
# estimate on small tags: the default 40 mm tags at 1.7 m are ~3.5 px per cell and their centres
# scatter up to ~0.4 px (p95 ≈ 0.2 px) with contour refinement (docs/twin.md). The strict "every
# tag within 0.5 px" check uses 55 mm tags for margin; the default size is checked too.
TEST_TAG_MM = 55.0


@pytest.fixture(scope="module")
def robot():
    return robot_config(fixture_params())


@pytest.fixture(scope="module")
def camera():
    return camera_config(fixture_params())


@pytest.fixture(scope="module")
def scfg():
    return sim_config(fixture_params()).camera


def clean(cfg):
    return dataclasses.replace(cfg, noise=False, blur=False, brightness=False)


def detect(img: np.ndarray, family: str) -> dict[int, np.ndarray]:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_CONTOUR
    corners, ids, _ = cv2.aruco.ArucoDetector(aruco_dictionary(family), params).detectMarkers(img)
    return {} if ids is None else {int(i): c.reshape(4, 2) for i, c in zip(ids.ravel(), corners)}


def diagonal_centre(c: np.ndarray) -> np.ndarray:
    p1, p2, p3, p4 = c
    a = np.array([p3 - p1, p2 - p4]).T
    s = np.linalg.solve(a, p2 - p1)
    return p1 + s[0] * (p3 - p1)


def projected_centre(r: CameraRenderer, pose: np.ndarray, size_mm: float) -> np.ndarray:
    """Where the detector should put the tag centre: the diagonal intersection of its projected corners
    (under lens distortion this differs slightly from the projected centre point near the corners)."""
    h = 0.5 * size_mm
    c, s = np.cos(pose[2]), np.sin(pose[2])
    local = np.array([[-h, h], [h, h], [h, -h], [-h, -h]])
    world = pose[:2] + local @ np.array([[c, -s], [s, c]])
    return diagonal_centre(r.project(world))


def test_projection_is_opencv_model(robot, camera, scfg):
    r = CameraRenderer(camera, scfg, robot.n_segments, seed=0)
    pts = np.random.default_rng(0).uniform([-700, -50], [700, 750], (200, 2))
    rvec, _ = cv2.Rodrigues(r.R)
    ref, _ = cv2.projectPoints(np.c_[pts, np.zeros(len(pts))], rvec, r.t, r.K, r.dist)
    np.testing.assert_allclose(r.project(pts), ref.reshape(-1, 2), atol=1e-6)
    assert r.K.shape == (3, 3) and r.dist.shape == (5,)
    np.testing.assert_allclose(r.dist, camera.dist)
    # the optical axis passes through look_at: it projects onto the principal point (no distortion there)
    np.testing.assert_allclose(r.project(np.array([camera.look_at_mm])), [r.K[:2, 2]], atol=1e-6)
    # tilt makes the view slightly oblique: equal table steps are unequal in the image
    straight = CameraRenderer(camera, dataclasses.replace(scfg, tilt=False, distortion=False), robot.n_segments, 0)
    p = straight.project(np.array([[0.0, 0.0], [0.0, 700.0]]))
    q = r.project(np.array([[0.0, 0.0], [0.0, 700.0]]))
    assert abs(np.linalg.norm(p[1] - p[0]) - np.linalg.norm(q[1] - q[0])) > 0.5


def _scene(robot, qseed: int) -> np.ndarray:
    rng = np.random.default_rng(qseed)
    n = robot.n_segments
    bend = rng.uniform(-0.35, 0.35, n) * np.asarray(robot.c_mm)
    mean = rng.uniform(110, 150, n)
    q = np.stack([mean + bend / 2, mean - bend / 2], -1).reshape(-1)
    return pcc_forward(q, Geometry.from_config(robot))


@pytest.mark.parametrize("effects", ["clean", "all"])
def test_every_visible_tag_found_at_its_projection(robot, camera, scfg, effects):
    cam = dataclasses.replace(camera, tag_size_mm=TEST_TAG_MM)
    cfg = clean(scfg) if effects == "clean" else scfg
    r = CameraRenderer(cam, cfg, robot.n_segments, seed=1)
    errors = []
    for k in range(6):
        nodes = _scene(robot, k)
        img = r.render(nodes, None, t_ns=k * 33_333_333)
        assert img.shape == (camera.height, camera.width) and img.dtype == np.uint8
        found = detect(img, cam.tag_family)
        proj = r.project(nodes[:, :2])
        for j, tid in enumerate(cam.node_tag_ids):
            d = np.linalg.norm(nodes[:, :2] - nodes[j, :2], axis=1)
            d[j] = np.inf
            if d.min() < 1.5 * TEST_TAG_MM:  # overlapping tags hide each other: not visible
                continue
            assert tid in found, f"node tag {tid} not found (frame {k})"
            errors.append(np.linalg.norm(diagonal_centre(found[tid]) - proj[j]))
        board = detect(img, cam.board_family)
        for tid, xy in cam.board.items():
            assert tid in board, f"board tag {tid} not found"
            expect = projected_centre(r, np.array([xy[0], xy[1], 0.0]), cam.board_tag_size_mm)
            errors.append(np.linalg.norm(diagonal_centre(board[tid]) - expect))
    assert len(errors) >= 30
    assert max(errors) < 0.5, f"worst tag centre error {max(errors):.3f} px"


def test_default_size_tags_found_near_their_projection(robot, camera, scfg):
    r = CameraRenderer(camera, scfg, robot.n_segments, seed=2)
    errors = []
    for k in range(6):
        nodes = _scene(robot, 10 + k)
        found = detect(r.render(nodes, None, t_ns=k * 33_333_333), camera.tag_family)
        proj = r.project(nodes[:, :2])
        for j, tid in enumerate(camera.node_tag_ids):
            d = np.linalg.norm(nodes[:, :2] - nodes[j, :2], axis=1)
            d[j] = np.inf
            if d.min() < 1.5 * camera.tag_size_mm:
                continue
            assert tid in found
            errors.append(np.linalg.norm(diagonal_centre(found[tid]) - proj[j]))
    assert np.percentile(errors, 95) < 0.5 and max(errors) < 1.0


def test_tags_are_oriented_with_the_node_frame(robot, camera, scfg):
    cam = dataclasses.replace(camera, tag_size_mm=TEST_TAG_MM)
    r = CameraRenderer(cam, clean(scfg), robot.n_segments, seed=1)
    nodes = _scene(robot, 3)
    found = detect(r.render(nodes, None, 0), cam.tag_family)
    for j, tid in enumerate(cam.node_tag_ids):
        if tid not in found:
            continue
        c = found[tid]
        top_mid = 0.5 * (c[0] + c[1])  # the tag's top edge (TL→TR) faces along the node tangent
        ahead = r.project(nodes[j, :2] + 20.0 * np.array([np.sin(nodes[j, 2]), np.cos(nodes[j, 2])]))[0]
        centre = r.project(nodes[j : j + 1, :2])[0]
        u, v = top_mid - centre, ahead - centre
        assert np.dot(u, v) / (np.linalg.norm(u) * np.linalg.norm(v)) > 0.99


def test_obstacle_tag_and_occlusion(robot, camera, scfg):
    r = CameraRenderer(camera, clean(scfg), robot.n_segments, seed=1)
    nodes = _scene(robot, 0)
    hidden = nodes[3]
    img = r.render(nodes, (hidden[0], hidden[1], 70.0), 0)
    assert camera.obstacle_tag_id in detect(img, camera.obstacle_family)
    assert camera.node_tag_ids[3] not in detect(img, camera.tag_family)  # under the obstacle
    see_through = CameraRenderer(camera, dataclasses.replace(clean(scfg), occlusion=False), robot.n_segments, 1)
    img2 = see_through.render(nodes, (hidden[0], hidden[1], 70.0), 0)
    assert camera.node_tag_ids[3] in detect(img2, camera.tag_family)


def test_blob_markers_are_bright_at_the_nodes(robot, camera, scfg):
    cam = dataclasses.replace(camera, marker="blob")
    r = CameraRenderer(cam, clean(scfg), robot.n_segments, seed=1)
    nodes = _scene(robot, 2)
    img = r.render(nodes, None, 0)
    mask = (img > (scfg.blob_level + scfg.table_level) // 2).astype(np.uint8)
    n_lab, _, _, centroids = cv2.connectedComponentsWithStats(mask)
    blobs = centroids[1:]
    proj = r.project(nodes[:, :2])
    d = np.linalg.norm(blobs[:, None] - proj[None], axis=-1).min(0)
    assert d.max() < 0.5, d
    assert not detect(img, cam.tag_family)


def test_noise_blur_lighting_and_determinism(robot, camera, scfg):
    nodes = _scene(robot, 1)
    r = CameraRenderer(camera, scfg, robot.n_segments, seed=4)
    a, b = r.render(nodes, None, 10), r.render(nodes, None, 10)
    np.testing.assert_array_equal(a, b)  # deterministic per (seed, capture time)
    c = r.render(nodes, None, 20_000_000_000)  # 20 s later: another noise draw, other lighting
    assert np.abs(a.astype(int) - c.astype(int)).mean() > 0.5
    flat = clean(scfg)
    r0 = CameraRenderer(camera, flat, robot.n_segments, seed=4)
    ideal = r0.render(nodes, None, 10)
    patch = (slice(40, 120), slice(300, 500))  # bare table
    assert ideal[patch].std() < 0.01 and a[patch].std() > 0.5 * scfg.noise_sigma
    sharp = CameraRenderer(camera, dataclasses.replace(flat, blur=False), robot.n_segments, seed=4).render(nodes, None, 0)
    blurred = CameraRenderer(
        camera, dataclasses.replace(flat, blur=True, blur_sigma_px=1.5), robot.n_segments, seed=4
    ).render(nodes, None, 0)
    grad = lambda im: np.abs(np.diff(im.astype(float), axis=1)).sum()  # noqa: E731
    assert grad(blurred) < 0.9 * grad(sharp)
