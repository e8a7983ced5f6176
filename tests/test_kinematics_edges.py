"""Edge cases and exact values of robot/kinematics/pcc.py that its main tests left open:
each test here kills mutants that survived them (scripts/mutation.sh; docs/mutation.md).

The references are independent of the code under test: values worked out by hand, the closed forms
written out with ``math``, or the full Taylor series summed in exact rational arithmetic
(:func:`taylor_arc_terms`). Every case has distinct values per segment and per component, so a
swapped index, a dropped sign or a transposed block shows."""

from __future__ import annotations

import dataclasses
import math
from fractions import Fraction

import numpy as np
import pytest

from robot.config import robot_config
from robot.kinematics.pcc import (
    _SERIES_EPS,
    Geometry,
    arc_terms,
    compose_local_poses,
    fk_and_jacobian,
    global_jacobian,
    local_jacobians,
    pcc_forward,
    position_rows,
    relative_local_poses,
    rotation,
    segment_bend_length,
)
from tests.fixtures.params import fixture_params


def taylor_arc_terms(theta: float, terms: int = 10) -> tuple[float, float, float, float]:
    """a = (1 − cos θ)/θ, b = sin θ/θ, a', b' from their full Taylor series in exact fractions, then
    rounded once: correct to the last bit for |θ| ≤ 1e-2 (the first term left out is below 1e-40)."""
    t = Fraction(theta)
    a = b = da = db = Fraction(0)
    for k in range(terms):
        sign = -1 if k % 2 else 1
        a += sign * t ** (2 * k + 1) / math.factorial(2 * k + 2)
        b += sign * t ** (2 * k) / math.factorial(2 * k + 1)
        da += sign * (2 * k + 1) * t ** (2 * k) / math.factorial(2 * k + 2)
        db -= sign * (2 * k + 2) * t ** (2 * k + 1) / math.factorial(2 * k + 3)
    return float(a), float(b), float(da), float(db)


def closed_arc_terms(theta: float) -> tuple[float, float, float, float]:
    c, s = math.cos(theta), math.sin(theta)
    return (1 - c) / theta, s / theta, (theta * s - (1 - c)) / theta**2, (theta * c - s) / theta**2


def rot(phi: float, v: tuple[float, float]) -> tuple[float, float]:
    """R(φ) v of the module's convention: (cos φ vx + sin φ vy, −sin φ vx + cos φ vy)."""
    return math.cos(phi) * v[0] + math.sin(phi) * v[1], -math.sin(phi) * v[0] + math.cos(phi) * v[1]


# --------------------------------------------------------------------------- rotation, position_rows


def test_rotation_matrix_entries_and_batch_layout() -> None:
    """R(θ) = [[cos, sin], [−sin, cos]] with the 2 × 2 block last, for a float, a vector and a (2, 3) grid
    of headings (catches a transposed block, a lost minus, a stack along the wrong axis)."""
    r = rotation(math.pi / 6)
    assert r.shape == (2, 2)
    assert r == pytest.approx(np.array([[math.sqrt(3) / 2, 0.5], [-0.5, math.sqrt(3) / 2]]), abs=1e-15)
    # θ > 0 turns the base tangent +y toward +x: R(θ) (0, 1) = (sin θ, cos θ)
    assert r @ np.array([0.0, 1.0]) == pytest.approx([0.5, math.sqrt(3) / 2], abs=1e-15)
    thetas = np.array([[0.3, -1.1, 2.5], [0.0, 0.7, -2.9]])
    rs = rotation(thetas)
    assert rs.shape == (2, 3, 2, 2)
    for i in range(2):
        for j in range(3):
            c, s = math.cos(thetas[i, j]), math.sin(thetas[i, j])
            assert rs[i, j] == pytest.approx(np.array([[c, s], [-s, c]]), abs=1e-15)
    r1 = rotation(thetas[0])
    assert r1.shape == (3, 2, 2) and r1 == pytest.approx(rs[0], abs=1e-15)


def test_position_rows_pick_x_and_y_of_every_node() -> None:
    """Rows 3k and 3k + 1 of a 3N pose vector, in node order, as one flat integer index (not θ's 3k + 2)."""
    assert position_rows(0).shape == (0,)
    rows = position_rows(1)
    assert rows.dtype.kind == "i" and rows.tolist() == [0, 1]
    rows = position_rows(4)
    assert rows.shape == (8,) and rows.tolist() == [0, 1, 3, 4, 6, 7, 9, 10]
    pose = np.arange(12.0) * 10  # x1 y1 θ1 x2 ...
    assert pose[position_rows(4)].tolist() == [0.0, 10.0, 30.0, 40.0, 60.0, 70.0, 90.0, 100.0]


# --------------------------------------------------------------------------- arc terms and the series branch

SERIES_THETAS = [9.99e-4, -9.7e-4, 8.5e-4, -6.1e-4, 3.3e-4]  # inside the series branch, near its edge


def test_series_branch_is_correct_to_the_last_bits() -> None:
    """Near |θ| = 1e-3 the truncated series in arc_terms are within 2 ulp of the exact values (a wrong
    sign, a coefficient off by one or a `*` for a `/` in a term moves a value by 20 ulp or more)."""
    a, b, da, db = arc_terms(np.array(SERIES_THETAS))
    for i, th in enumerate(SERIES_THETAS):
        for got, want in zip((a[i], b[i], da[i], db[i]), taylor_arc_terms(th), strict=True):
            assert abs(got - want) <= 2 * np.spacing(abs(want)), (th, got, want)


def test_float_path_series_equals_numpy_path_bit_for_bit() -> None:
    """One segment from the origin: fk_and_jacobian evaluates exactly the operations of pcc_forward and
    local_jacobians (the same series in the same order), so over a grid of θ in the series branch the two
    agree to the last bit. Catches either copy of a series drifting, down to a coefficient 720 → 721
    that moves the result by a fraction of an ulp (the grid holds θ where that rounds differently).

    L = 128 and c = 1/32 are powers of two, so L·a, L·b and L·a'/c are exact and keep every bit of
    a, b, a'; with L/c = 4096 the Jacobian's a' and b' terms set its last bits."""
    c, length = 1.0 / 32, 128.0
    geom = Geometry(np.array([c]), length)
    d = np.linspace(0.9e-3, 0.9999e-3, 160)
    d = np.concatenate([d, -d, np.linspace(-8.9e-4, 8.9e-4, 41)])
    q = np.stack([d * c / 2, -d * c / 2], -1)  # θ = d exactly, L = l0 exactly
    theta, lengths = segment_bend_length(q, geom)
    assert np.array_equal(theta[:, 0], d) and np.all(lengths == length)
    poses = pcc_forward(q, geom)[:, 1]
    jl = local_jacobians(q, geom)[:, 0]
    for i in range(q.shape[0]):
        p, J = fk_and_jacobian(q[i], geom)
        assert np.array_equal(p[1], poses[i]) and np.array_equal(J, jl[i]), d[i]


def test_series_threshold_is_strict_in_both_paths() -> None:
    """At |θ| = 1e-3 exactly both paths take the closed form, whose value there is ~1e-11 (relative) off
    the series' (the rounding of cos θ, amplified): a `<=` in either makes that path take the series.

    Each path is held to the closed form written with the cosine it calls itself (numpy's for arc_terms,
    math's for fk_and_jacobian), so a platform whose two cosines differ by an ulp cannot fail it."""
    assert _SERIES_EPS == 1e-3
    c, l0 = 125.0, 1000.0
    theta = np.array([0.125, -0.125]) / c
    assert theta.tolist() == [1e-3, -1e-3]
    cos_t, sin_t = np.cos(theta), np.sin(theta)
    want = [
        (1 - cos_t) / theta,
        sin_t / theta,
        (theta * sin_t - (1 - cos_t)) / theta**2,
        (theta * cos_t - sin_t) / theta**2,
    ]
    for got, w in zip(arc_terms(theta), want, strict=True):
        assert got == pytest.approx(w, rel=1e-15, abs=0)
    geom = Geometry(np.array([c]), l0)
    for q in ([0.125, 0.0], [0.0, 0.125]):
        th, length = (q[0] - q[1]) / c, l0 + 0.5 * (q[0] + q[1])
        a, b, da, db = closed_arc_terms(th)
        assert (a, b, da, db) != pytest.approx(
            taylor_arc_terms(th), rel=1e-12, abs=0
        )  # the branches differ here
        poses, J = fk_and_jacobian(np.array(q), geom)
        assert poses[1] == pytest.approx([length * a, length * b, th], rel=1e-15, abs=0)
        assert J[:2] == pytest.approx(
            np.array(
                [
                    [0.5 * a + length * da / c, 0.5 * a - length * da / c],
                    [0.5 * b + length * db / c, 0.5 * b - length * db / c],
                ]
            ),
            rel=1e-15,
            abs=0,
        )


@pytest.mark.filterwarnings("error")
def test_arc_terms_at_zero_exact_and_without_warnings() -> None:
    """θ = 0 (and −0) gives the limits a = 0, b = 1, a' = 1/2, b' = 0 with no 0/0 ever evaluated (the
    placeholder keeps the closed forms off zero: without it numpy warns "invalid value")."""
    a, b, da, db = arc_terms(np.array([0.0, -0.0, 0.25]))
    assert a.tolist()[:2] == [0.0, 0.0] and b.tolist()[:2] == [1.0, 1.0]
    assert da.tolist()[:2] == [0.5, 0.5] and db.tolist()[:2] == [0.0, 0.0]
    assert (a[2], b[2], da[2], db[2]) == pytest.approx(closed_arc_terms(0.25), rel=1e-13)
    a0, b0, da0, db0 = arc_terms(0.0)
    assert (float(a0), float(b0), float(da0), float(db0)) == (0.0, 1.0, 0.5, 0.0)


def test_arc_terms_compute_in_float64_for_float32_input() -> None:
    """A float32 θ is widened first: float64 results, to float64 accuracy (float32 arithmetic is ~1e-7 off)."""
    th32 = np.array([0.3, -1.2, 5e-4], dtype=np.float32)
    out = arc_terms(th32)
    for k, arr in enumerate(out):
        assert arr.dtype == np.float64
        for i, th in enumerate(th32.tolist()):
            want = closed_arc_terms(th)[k] if abs(th) >= 1e-3 else taylor_arc_terms(th)[k]
            assert arr[i] == pytest.approx(want, rel=1e-14, abs=1e-16)


# --------------------------------------------------------------------------- bend and length, geometry


def test_segment_bend_length_widen_float32_racks_before_the_arithmetic() -> None:
    """θ_i = (q_iL − q_iR)/c_i and L_i = l0 + (q_iL + q_iR)/2 taken in float64 from float32 racks: the
    float32 difference and sum round (checked below), the float64 ones of these values do not."""
    q = np.array([100.1, 0.3, 57.7, 61.9], dtype=np.float32)
    geom = Geometry(np.array([92.0, 108.0]), 8.0)
    qf = q.tolist()  # the float32 values, exactly, as Python floats
    theta, length = segment_bend_length(q, geom)
    assert theta.dtype == np.float64 and length.dtype == np.float64
    assert theta.tolist() == [(qf[0] - qf[1]) / 92.0, (qf[2] - qf[3]) / 108.0]
    assert length.tolist() == [8.0 + 0.5 * (qf[0] + qf[1]), 8.0 + 0.5 * (qf[2] + qf[3])]
    assert float(q[0] - q[1]) != qf[0] - qf[1] and float(q[0] + q[1]) != qf[0] + qf[1]  # the case tells


def test_geometry_from_config_holds_float64_widths() -> None:
    """A RobotConfig made in code may hold integer widths (only the params loader coerces): Geometry stores
    float64 whatever it is given."""
    cfg = dataclasses.replace(
        robot_config(fixture_params()), c_mm=[92, 108, 123, 140, 156], length_offset_mm=8
    )
    geom = Geometry.from_config(cfg)
    assert geom.c_mm.dtype == np.float64 and geom.c_mm.tolist() == [92.0, 108.0, 123.0, 140.0, 156.0]
    assert isinstance(geom.length_offset_mm, float) and geom.n_segments == 5


# --------------------------------------------------------------------------- composition and its inverse

X_LOC = [(1.5, 30.1, 0.3), (-2.2, 40.7, 0.0123), (0.9, 25.3, -0.45)]  # float32 sums of these headings round


def chain(base: tuple[float, float, float], x_loc: list[tuple[float, float, float]]) -> list[list[float]]:
    """Node poses by hand: p_j = p_{j−1} + R(φ_{j−1}) p_loc_j, φ_j = φ_{j−1} + θ_j."""
    nodes = [list(base)]
    for lx, ly, th in x_loc:
        x, y, phi = nodes[-1]
        dx, dy = rot(phi, (lx, ly))
        nodes.append([x + dx, y + dy, phi + th])
    return nodes


def test_compose_local_poses_from_a_given_base() -> None:
    """A base pose moves and turns the whole chain (one base, then a batch of two distinct bases)."""
    base = (12.5, -4.0, 0.7)
    got = compose_local_poses(np.array(X_LOC), np.array(base))
    assert got.shape == (4, 3)
    assert got == pytest.approx(np.array(chain(base, X_LOC)), abs=1e-12)
    bases = np.array([base, (-3.0, 8.25, -1.9)])
    x_locs = np.array([X_LOC, [(0.4, 12.0, 0.1), (3.3, 9.5, 0.6), (-1.7, 14.2, -0.2)]])
    got = compose_local_poses(x_locs, bases)
    assert got.shape == (2, 4, 3)
    for i in range(2):
        assert got[i] == pytest.approx(
            np.array(chain(tuple(bases[i]), [tuple(r) for r in x_locs[i]])), abs=1e-12
        )


def test_compose_local_poses_read_an_object_base_as_floats() -> None:
    """A pose row of a mixed-dtype table comes out of pandas as an object array: it is read as float64
    (left as objects, numpy's cos has no loop for them)."""
    base = np.array([12.5, -4.0, 0.7], dtype=object)
    got = compose_local_poses(np.array(X_LOC), base)
    assert got.dtype == np.float64
    assert got == pytest.approx(np.array(chain((12.5, -4.0, 0.7), X_LOC)), abs=1e-12)


def test_compose_local_poses_widen_float32_input() -> None:
    """float32 local poses are chained in float64 (the float32 running sum of the headings is ~1e-8 off,
    the node positions ~1e-7)."""
    x32 = np.array(X_LOC, dtype=np.float32)
    got = compose_local_poses(x32)
    assert got.dtype == np.float64
    assert got == pytest.approx(np.array(chain((0.0, 0.0, 0.0), [tuple(r) for r in x32.tolist()])), abs=1e-12)


def test_relative_local_poses_widen_float32_nodes() -> None:
    """Local pose j = R(φ_{j−1})ᵀ (p_j − p_{j−1}), θ_j = φ_j − φ_{j−1}, in float64 from float32 nodes."""
    n32 = np.array([[0.0, 0.0, 0.0], [1.5, 30.1, 0.3], [-7.3, 70.2, -0.15]], dtype=np.float32)
    nodes = n32.tolist()
    got = relative_local_poses(n32)
    assert got.dtype == np.float64 and got.shape == (2, 3)
    for j in range(2):
        (x0, y0, p0), (x1, y1, p1) = nodes[j], nodes[j + 1]
        dx, dy = x1 - x0, y1 - y0
        want = [math.cos(p0) * dx - math.sin(p0) * dy, math.sin(p0) * dx + math.cos(p0) * dy, p1 - p0]
        assert got[j] == pytest.approx(want, abs=1e-12)


# --------------------------------------------------------------------------- Jacobians


def test_straight_two_segments_exact_jacobian_any_q_layout() -> None:
    """A straight robot (θ = 0: a = 0, b = 1, a' = 1/2, b' = 0), c = (100, 200), l0 = 5, racks (10, 10, 20, 20):
    node poses and every Jacobian entry by hand. fk_and_jacobian takes q as (2N,) or as (N, 2) pairs."""
    geom = Geometry(np.array([100.0, 200.0]), 5.0)
    want_poses = np.array([[0.0, 0.0, 0.0], [0.0, 15.0, 0.0], [0.0, 40.0, 0.0]])
    # ∂x/∂q_L = L a'/c (+ the lever (p_k − p_j)_y / c of later nodes), ∂y/∂q = b/2, ∂θ/∂q_L = 1/c
    want_j = np.array(
        [
            [0.075, -0.075, 0.0, 0.0],
            [0.5, 0.5, 0.0, 0.0],
            [0.01, -0.01, 0.0, 0.0],
            [0.325, -0.325, 0.0625, -0.0625],
            [0.5, 0.5, 0.5, 0.5],
            [0.01, -0.01, 0.005, -0.005],
        ]
    )
    q = np.array([10.0, 10.0, 20.0, 20.0])
    for layout in (q, q.reshape(2, 2), q.reshape(1, 4)):
        poses, J = fk_and_jacobian(layout, geom)
        assert poses == pytest.approx(want_poses, abs=1e-14) and J == pytest.approx(want_j, abs=1e-14)
    assert global_jacobian(q, geom) == pytest.approx(want_j, abs=1e-14)


def test_fk_and_jacobian_compute_in_float64_for_a_longdouble_q() -> None:
    """q is widened or narrowed to float64 first, as in the numpy path: a long-double q does not make the
    float path compute (and return poses) in extended precision. (Where long double is float64 this
    cannot fail.)"""
    geom = Geometry(np.array([92.0, 108.0, 123.5]), 8.0)
    q = np.array([100.1, 80.3, 57.7, 61.9, 90.2, 71.3], dtype=np.longdouble)
    poses, J = fk_and_jacobian(q, geom)
    assert poses.dtype == np.float64 and J.dtype == np.float64
    assert np.abs(poses - pcc_forward(q, geom)).max() < 1e-10


def test_global_jacobian_about_given_poses_and_local_jacobians() -> None:
    """The controller linearises about the measured node poses: given poses and local Jacobians are used
    as they are (q = 0 here, whose own straight poses and Jacobians would give other numbers).

    ∂p_k/∂q_j = R(φ_{j−1}) ∂p_loc_j/∂q_j + G (p_k − p_j) ∂θ_j/∂q_j with G(v) = (v_y, −v_x), j ≤ k."""
    geom = Geometry(np.array([100.0, 120.0]), 8.0)
    poses = np.array([[3.0, -2.0, 0.4], [5.0, 10.0, 0.9], [4.0, 22.0, 1.3]])
    jl = np.array([[[1.0, 2.0], [3.0, 4.0], [0.011, -0.013]], [[5.0, 6.0], [7.0, 8.0], [0.017, -0.019]]])
    want = np.zeros((6, 4))
    for k in range(2):
        for j in range(k + 1):
            rx, ry = poses[k + 1, 0] - poses[j + 1, 0], poses[k + 1, 1] - poses[j + 1, 1]
            for side in range(2):
                ox, oy = rot(poses[j, 2], (jl[j, 0, side], jl[j, 1, side]))
                dth = jl[j, 2, side]
                want[3 * k : 3 * k + 3, 2 * j + side] = [ox + ry * dth, oy - rx * dth, dth]
    got = global_jacobian(np.zeros(4), geom, poses, jl)
    assert got == pytest.approx(want, abs=1e-12)
    # poses given, local Jacobians from q
    q = np.array([120.0, 80.0, 60.0, 90.0])
    got = global_jacobian(q, geom, poses)
    jq = local_jacobians(q, geom)
    ox, oy = rot(poses[1, 2], (jq[1, 0, 0], jq[1, 1, 0]))
    assert got[3:5, 2] == pytest.approx([ox, oy], abs=1e-12)
    rx, ry = poses[2, 0] - poses[1, 0], poses[2, 1] - poses[1, 1]
    ox, oy = rot(poses[0, 2], (jq[0, 0, 1], jq[0, 1, 1]))
    assert got[3:5, 1] == pytest.approx([ox - ry / 100.0, oy + rx / 100.0], abs=1e-12)
