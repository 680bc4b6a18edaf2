"""Tests of vision/camera.py: projection, its inverse, Jacobians, covariance, OpenCV agreement."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from vision.camera import PinholeCamera

# The paper's camera (752×480, f ≈ 1000 px) and a wide-angle one of the same sensor with
# EuRoC cam0's calibration (strong barrel distortion), to exercise the distortion model.
PAPER_CAM = PinholeCamera(752, 480, 1000.0, 1002.0, 375.3, 241.8, (-0.12, 0.05, 4e-4, -3e-4))
EUROC_CAM = PinholeCamera(
    752, 480, 458.654, 457.296, 367.215, 248.375,
    (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05),
)
CAMERAS = [PAPER_CAM, EUROC_CAM]

FAST = settings(max_examples=60, deadline=None)


@st.composite
def cameras(draw):
    """Cameras with realistic radial-tangential coefficients and a monotonic distortion."""
    f = draw(st.floats(400.0, 1500.0))
    k1 = draw(st.floats(-0.3, 0.1))
    k2 = draw(st.floats(-0.05, 0.1))
    p1 = draw(st.floats(-1e-3, 1e-3))
    p2 = draw(st.floats(-1e-3, 1e-3))
    cam = PinholeCamera(752, 480, f, f * draw(st.floats(0.98, 1.02)),
                        draw(st.floats(360.0, 390.0)), draw(st.floats(230.0, 250.0)),
                        (k1, k2, p1, p2))
    # A calibration is only meaningful where the radial map r -> r(1 + k1 r² + k2 r⁴) is
    # increasing; require that with margin out to 1.2× the image corner (in the undistorted
    # radius, which for barrel distortion exceeds the distorted one).
    r2 = 1.2**2 * ((752 / f) ** 2 + (480 / f) ** 2)
    r2s = np.linspace(0.0, r2, 50)
    assume(np.all(1.0 + 3.0 * k1 * r2s + 5.0 * k2 * r2s**2 > 0.3))
    return cam


def _pixel_in(cam, draw):
    return np.array([draw(st.floats(0.0, cam.width - 1.0)), draw(st.floats(0.0, cam.height - 1.0))])


# ------------------------------------------------------------------ round trips
@FAST
@given(cam=cameras(), data=st.data())
def test_unproject_then_project_returns_the_pixel(cam, data):
    uv = _pixel_in(cam, data.draw)
    los = cam.unproject(uv)
    assert np.isclose(np.linalg.norm(los), 1.0, atol=1e-12)
    assert los[2] > 0
    np.testing.assert_allclose(cam.project(los), uv, atol=1e-7)


@FAST
@given(cam=cameras(), data=st.data())
def test_project_then_unproject_returns_the_direction(cam, data):
    # Directions drawn through the undistorted pixel grid, kept if they land in the image.
    x = (data.draw(st.floats(0.0, cam.width - 1.0)) - cam.cu) / cam.fu
    y = (data.draw(st.floats(0.0, cam.height - 1.0)) - cam.cv) / cam.fv
    depth = data.draw(st.floats(0.5, 500.0))
    p_c = depth * np.array([x, y, 1.0])
    uv = cam.project(p_c)
    assume(bool(cam.in_image(uv)))
    np.testing.assert_allclose(cam.unproject(uv), p_c / np.linalg.norm(p_c), atol=1e-10)


def test_round_trip_is_vectorised_over_leading_axes():
    rng = np.random.default_rng(1)
    uv = rng.uniform([0, 0], [751, 479], size=(4, 5, 2))
    los = EUROC_CAM.unproject(uv)
    assert los.shape == (4, 5, 3)
    np.testing.assert_allclose(EUROC_CAM.project(los), uv, atol=1e-7)
    # Each element equals the single-point answer.
    np.testing.assert_allclose(los[2, 3], EUROC_CAM.unproject(uv[2, 3]), atol=1e-14)


def test_unproject_matches_cv2_undistort_points():
    rng = np.random.default_rng(2)
    uv = rng.uniform([0, 0], [751, 479], size=(200, 2))
    for cam in CAMERAS:
        # Tight criteria so OpenCV's own iteration converges; it is the independent reference.
        xy = cv2.undistortPoints(
            uv.reshape(-1, 1, 2), cam.K, np.array(cam.dist),
            criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 500, 1e-12),
        )[:, 0, :]
        np.testing.assert_allclose(cam.undistort_normalized(uv), xy, atol=1e-8)


# ------------------------------------------------------------------ OpenCV agreement
@pytest.mark.parametrize("cam", CAMERAS)
def test_distorted_projection_matches_cv2_project_points(cam):
    rng = np.random.default_rng(3)
    p_c = np.column_stack([rng.uniform(-0.4, 0.4, 300), rng.uniform(-0.25, 0.25, 300),
                           np.ones(300)]) * rng.uniform(1.0, 200.0, (300, 1))
    ref, _ = cv2.projectPoints(p_c.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K,
                               np.array(cam.dist))
    np.testing.assert_allclose(cam.project(p_c), ref[:, 0, :], atol=1e-9)


# ------------------------------------------------------------------ Jacobians
def _num_jac(f, x, h):
    x = np.asarray(x, float)
    cols = []
    for i in range(x.size):
        dx = np.zeros_like(x)
        dx[i] = h
        cols.append((f(x + dx) - f(x - dx)) / (2 * h))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize("cam", CAMERAS)
def test_distort_jacobian_finite_difference(cam):
    rng = np.random.default_rng(4)
    for xy in rng.uniform([-0.7, -0.5], [0.7, 0.5], size=(20, 2)):
        _, J = cam.distort(xy, jacobian=True)
        np.testing.assert_allclose(J, _num_jac(cam.distort, xy, 1e-6), atol=1e-8)


@pytest.mark.parametrize("cam", CAMERAS)
def test_project_jacobian_finite_difference(cam):
    rng = np.random.default_rng(5)
    for _ in range(20):
        p_c = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3), 1.0]) * rng.uniform(2, 80)
        uv, J = cam.project(p_c, jacobian=True)
        np.testing.assert_allclose(uv, cam.project(p_c))
        J_num = _num_jac(cam.project, p_c, 1e-5)
        np.testing.assert_allclose(J, J_num, rtol=1e-6, atol=1e-6 * np.abs(J).max())
    # Batched Jacobians equal the per-point ones.
    pts = rng.uniform([-1, -1, 2], [1, 1, 5], size=(3, 3))
    _, Jb = cam.project(pts, jacobian=True)
    assert Jb.shape == (3, 2, 3)
    np.testing.assert_allclose(Jb[1], cam.project(pts[1], jacobian=True)[1])


@pytest.mark.parametrize("cam", CAMERAS)
def test_unproject_jacobian_finite_difference(cam):
    rng = np.random.default_rng(6)
    for uv in rng.uniform([5, 5], [746, 474], size=(20, 2)):
        los, J = cam.unproject(uv, jacobian=True)
        np.testing.assert_allclose(los, cam.unproject(uv), atol=1e-15)
        J_num = _num_jac(cam.unproject, uv, 1e-3)
        np.testing.assert_allclose(J, J_num, rtol=1e-6, atol=1e-9)
        # A unit vector's derivative is tangent to the sphere.
        np.testing.assert_allclose(los @ J, 0.0, atol=1e-15)


# ------------------------------------------------------------------ covariance
@pytest.mark.parametrize("cam", CAMERAS)
def test_los_covariance_matches_monte_carlo(cam):
    rng = np.random.default_rng(7)
    uv0 = np.array([600.0, 100.0])  # off-axis, where distortion shapes the covariance
    cov_uv = np.array([[4.0, 1.2], [1.2, 2.25]])
    samples = rng.multivariate_normal(uv0, cov_uv, size=40_000)
    los = cam.unproject(samples)
    cov_mc = np.cov(los.T)
    cov_lin = cam.los_covariance(uv0, cov_uv)
    assert cov_lin.shape == (3, 3)
    np.testing.assert_allclose(cov_lin, cov_lin.T)
    # 40k samples: ~1 % sampling error on the covariance; the linearisation error over 2 px
    # out of ~1000 px of focal length is far smaller.
    assert np.linalg.norm(cov_mc - cov_lin) < 0.03 * np.linalg.norm(cov_lin)
    # Rank 2: no variance along the LOS itself.
    los0 = cam.unproject(uv0)
    assert abs(los0 @ cov_lin @ los0) < 1e-12 * np.trace(cov_lin)
    # Batched form.
    cov_b = cam.los_covariance(np.stack([uv0, uv0]), np.stack([cov_uv, cov_uv]))
    assert cov_b.shape == (2, 3, 3)
    np.testing.assert_allclose(cov_b[1], cov_lin)


# ------------------------------------------------------------------ behind the camera
def test_points_behind_or_on_the_image_plane_give_nan():
    p_c = np.array([[0.1, 0.2, -5.0], [1.0, 0.0, 0.0], [0.0, 0.0, 3.0]])
    uv = PAPER_CAM.project(p_c)
    assert np.all(np.isnan(uv[:2]))
    np.testing.assert_allclose(uv[2], [PAPER_CAM.cu, PAPER_CAM.cv])
    uv_j, J = PAPER_CAM.project(p_c, jacobian=True)
    assert np.all(np.isnan(uv_j[:2])) and np.all(np.isnan(J[:2]))
    assert np.all(np.isfinite(J[2]))
    assert not np.any(PAPER_CAM.in_image(uv[:2]))


def test_in_image_uses_the_pixel_centre_convention():
    cam = PAPER_CAM
    inside = np.array([[-0.5, -0.5], [cam.width - 0.5, cam.height - 0.5], [10.0, 10.0]])
    outside = np.array([[-0.51, 10.0], [10.0, cam.height - 0.49], [np.nan, 3.0]])
    assert np.all(cam.in_image(inside))
    assert not np.any(cam.in_image(outside))
    assert not cam.in_image(np.array([2.0, 2.0]), margin=3.0)
    assert cam.in_image(np.array([2.5, 2.5]), margin=3.0)


# ------------------------------------------------------------------ constructor
GOOD = dict(width=752, height=480, fu=1000.0, fv=1000.0, cu=375.5, cv=239.5,
            dist=(0.0, 0.0, 0.0, 0.0))


@pytest.mark.parametrize(
    "field, value",
    [
        ("width", 0), ("width", -752), ("width", 752.5), ("width", np.inf), ("width", np.nan),
        ("height", 0), ("height", np.nan),
        ("fu", 0.0), ("fu", -1000.0), ("fu", np.nan), ("fu", np.inf),
        ("fv", 0.0), ("fv", np.nan),
        ("cu", np.nan), ("cu", np.inf),
        ("cv", np.nan), ("cv", -np.inf),
        ("dist", (0.1, 0.0, 0.0)), ("dist", (0.1, 0.0, 0.0, 0.0, 0.0)),
        ("dist", (np.nan, 0.0, 0.0, 0.0)), ("dist", (0.0, 0.0, np.inf, 0.0)),
    ],
)
def test_constructor_rejects_bad_parameters(field, value):
    kw = dict(GOOD, **{field: value})
    name = "distortion" if field == "dist" else field
    with pytest.raises(ValueError, match=name):
        PinholeCamera(**kw)


def test_constructor_normalises_types_and_k_is_a_copy():
    cam = PinholeCamera(**dict(GOOD, width=752.0, dist=np.array([0.1, 0.0, 0.0, 0.0])))
    assert isinstance(cam.width, int) and cam.width == 752
    assert cam.dist == (0.1, 0.0, 0.0, 0.0)
    K = cam.K
    K[0, 0] = 1.0
    assert cam.K[0, 0] == 1000.0
    assert cam.size == (752, 480)


# ------------------------------------------------------------------ scaled()
@pytest.mark.parametrize("factor", [2.0, 3.0, 0.5])
@pytest.mark.parametrize("cam", CAMERAS)
def test_scaled_keeps_the_pixel_centre_mapping(cam, factor):
    big = cam.scaled(factor)
    assert big.size == (round(cam.width * factor), round(cam.height * factor))
    rng = np.random.default_rng(8)
    p_c = np.column_stack([rng.uniform(-0.3, 0.3, 50), rng.uniform(-0.2, 0.2, 50),
                           np.ones(50)])
    uv = cam.project(p_c)
    # A point at pixel coordinate u lies (u + 0.5) pixel widths from the image's left edge;
    # in the scaled image that distance is multiplied by factor.
    np.testing.assert_allclose(big.project(p_c), (uv + 0.5) * factor - 0.5, atol=1e-9)
    # Image corners (pixel edges) map to image corners.
    corners = np.array([[-0.5, -0.5], [cam.width - 0.5, cam.height - 0.5]])
    np.testing.assert_allclose(big.project(cam.unproject(corners)),
                               (corners + 0.5) * factor - 0.5, atol=1e-7)
