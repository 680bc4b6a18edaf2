"""Tests of vision/hints.py: paper eqs. (1), (2), (4), search areas and the target-size hint."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vision.camera import PinholeCamera
from vision.hints import (
    Box,
    RowBounds,
    expected_target_size_px,
    predict_detection,
    predict_tracking,
    stripe_rows,
    window_box,
)

FAST = settings(max_examples=50, deadline=None)

CAM = PinholeCamera(752, 480, 1000.0, 1000.0, 375.5, 239.5)  # no distortion
CAM_D = PinholeCamera(752, 480, 1000.0, 1004.0, 380.2, 236.9, (-0.15, 0.08, 6e-4, -4e-4))

# Forward-looking camera: camera x (right) = body y, camera y (down) = body z,
# camera z (boresight) = body x (forward). Columns are the camera axes in body coordinates.
C_BC_FWD = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


# The hand-built geometry uses its own elementary rotations, not filters.so3, so that these
# tests do not depend on another package's conventions being right.
def Rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def Ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def Rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def C_nb_of(roll, pitch, yaw):
    """Body → NED for 3-2-1 Euler angles (DESIGN §3)."""
    return Rz(yaw) @ Ry(pitch) @ Rx(roll)


def ned(range_m, az, el):
    """NED vector at azimuth az (from north, towards east) and elevation el (up positive)."""
    return range_m * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)])


angles = st.floats(-np.pi, np.pi)
tilts = st.floats(-0.5, 0.5)


# ============================================================== eqs. (1)–(2): detection
@pytest.mark.parametrize("cam", [CAM, CAM_D])
@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5])
def test_target_straight_ahead_projects_to_the_principal_point(cam, yaw):
    hint = predict_detection(ned(60.0, yaw, 0.0), C_nb_of(0.0, 0.0, yaw), C_BC_FWD, cam)
    assert hint.u_pr == pytest.approx(cam.cu, abs=1e-9)
    assert hint.v_pr == pytest.approx(cam.cv, abs=1e-9)
    np.testing.assert_allclose(hint.rho_c, [0.0, 0.0, 60.0], atol=1e-12)
    assert hint.range_m == pytest.approx(60.0)
    assert hint.in_front is True and hint.in_image is True
    np.testing.assert_allclose(hint.uv, [hint.u_pr, hint.v_pr])


def test_target_ten_degrees_right_of_a_level_tracker():
    a = np.radians(10.0)
    hint = predict_detection(ned(80.0, a, 0.0), np.eye(3), C_BC_FWD, CAM)
    assert hint.u_pr == pytest.approx(CAM.cu + CAM.fu * np.tan(a), abs=1e-9)
    assert hint.v_pr == pytest.approx(CAM.cv, abs=1e-9)


def test_target_ten_degrees_right_with_distortion_follows_the_radtan_formula():
    a = np.radians(10.0)
    x = np.tan(a)
    k1, k2, p1, p2 = CAM_D.dist
    xd = x * (1 + k1 * x**2 + k2 * x**4) + 3 * p2 * x**2  # y = 0 in the radtan model
    yd = p1 * x**2
    hint = predict_detection(ned(80.0, a, 0.0), np.eye(3), C_BC_FWD, CAM_D)
    assert hint.u_pr == pytest.approx(CAM_D.cu + CAM_D.fu * xd, abs=1e-9)
    assert hint.v_pr == pytest.approx(CAM_D.cv + CAM_D.fv * yd, abs=1e-9)


def test_elevation_and_tracker_pitch_move_v_the_right_way():
    e = np.radians(4.0)
    above = predict_detection(ned(70.0, 0.0, e), np.eye(3), C_BC_FWD, CAM)
    assert above.v_pr == pytest.approx(CAM.cv - CAM.fv * np.tan(e), abs=1e-9)  # up = smaller v
    # Nose up by θ: a target on the horizon ahead drops by fv·tan θ.
    th = np.radians(6.0)
    nose_up = predict_detection(ned(70.0, 0.0, 0.0), C_nb_of(0.0, th, 0.0), C_BC_FWD, CAM)
    assert nose_up.v_pr == pytest.approx(CAM.cv + CAM.fv * np.tan(th), abs=1e-9)
    assert nose_up.u_pr == pytest.approx(CAM.cu, abs=1e-9)


def test_roll_rotates_the_image_about_the_boresight():
    # Right wing down by φ: the scene rotates by −φ in the image, so a target ahead and to the
    # right (on the horizon) moves *up* the image: (x, y) = (tan a cos φ, −tan a sin φ).
    a, phi = np.radians(8.0), np.radians(25.0)
    hint = predict_detection(ned(90.0, a, 0.0), C_nb_of(phi, 0.0, 0.0), C_BC_FWD, CAM)
    assert hint.u_pr == pytest.approx(CAM.cu + CAM.fu * np.tan(a) * np.cos(phi), abs=1e-9)
    assert hint.v_pr == pytest.approx(CAM.cv - CAM.fv * np.tan(a) * np.sin(phi), abs=1e-9)


def test_tilted_camera_mount():
    # Camera looking 20° down from the nose: body ← camera = (pitch the boresight down).
    tilt = np.radians(20.0)
    C_bc = Ry(-tilt) @ C_BC_FWD
    hint = predict_detection(ned(50.0, 0.0, -tilt), np.eye(3), C_bc, CAM)
    assert (hint.u_pr, hint.v_pr) == pytest.approx((CAM.cu, CAM.cv), abs=1e-9)
    level = predict_detection(ned(50.0, 0.0, 0.0), np.eye(3), C_bc, CAM)
    assert level.v_pr == pytest.approx(CAM.cv - CAM.fv * np.tan(tilt), abs=1e-9)


@FAST
@given(roll=tilts, pitch=tilts, yaw=angles, az=angles, el=tilts, r=st.floats(5.0, 500.0))
def test_detection_equals_the_direct_formula(roll, pitch, yaw, az, el, r):
    C_nb = C_nb_of(roll, pitch, yaw)
    rho_n = ned(r, az, el)
    hint = predict_detection(rho_n, C_nb, C_BC_FWD, CAM_D)
    rho_c = C_BC_FWD.T @ C_nb.T @ rho_n  # paper eq. (1): R_bc R_nb ρ_n
    np.testing.assert_allclose(hint.rho_c, rho_c, atol=1e-9)
    assert hint.in_front == (rho_c[2] > 0)
    if hint.in_front:
        np.testing.assert_allclose(hint.uv, CAM_D.project(rho_c), atol=1e-9)
        assert hint.in_image == bool(CAM_D.in_image(hint.uv))
    else:
        assert np.isnan(hint.u_pr) and np.isnan(hint.v_pr) and hint.in_image is False


@pytest.mark.parametrize("dpsi_deg", [0.1, 0.5, 2.0])
def test_heading_error_moves_u_by_f_times_the_error(dpsi_deg):
    d = np.radians(dpsi_deg)
    rho_n = ned(84.0, 0.3, 0.0)
    true = predict_detection(rho_n, C_nb_of(0.0, 0.0, 0.3), C_BC_FWD, CAM)
    biased = predict_detection(rho_n, C_nb_of(0.0, 0.0, 0.3 + d), C_BC_FWD, CAM)
    du = biased.u_pr - true.u_pr
    # Believing the nose further right puts the target further left; exact: −f·tan Δψ.
    assert du == pytest.approx(-CAM.fu * np.tan(d), abs=1e-9)
    assert du == pytest.approx(-CAM.fu * d, rel=2e-3 * max(dpsi_deg, 0.1))
    assert biased.v_pr == pytest.approx(true.v_pr, abs=1e-9)


def test_target_behind_and_outside_the_field_of_view():
    behind = predict_detection(ned(40.0, np.pi, 0.0), np.eye(3), C_BC_FWD, CAM)
    assert behind.in_front is False and behind.in_image is False
    assert np.isnan(behind.u_pr) and np.isnan(behind.v_pr)
    assert behind.range_m == pytest.approx(40.0)
    wide = predict_detection(ned(40.0, np.radians(60.0), 0.0), np.eye(3), C_BC_FWD, CAM)
    assert wide.in_front is True and wide.in_image is False
    assert wide.u_pr > CAM.width


def test_detection_is_vectorised():
    rng = np.random.default_rng(11)
    n = 7
    C_nb = np.stack([C_nb_of(*rng.uniform(-0.3, 0.3, 2), rng.uniform(-3, 3)) for _ in range(n)])
    rho_n = rng.normal(size=(n, 3)) * 50.0
    batch = predict_detection(rho_n, C_nb, C_BC_FWD, CAM_D)
    assert batch.u_pr.shape == (n,) and batch.rho_c.shape == (n, 3)
    assert batch.in_image.dtype == bool
    for i in range(n):
        one = predict_detection(rho_n[i], C_nb[i], C_BC_FWD, CAM_D)
        np.testing.assert_allclose([batch.u_pr[i], batch.v_pr[i]], [one.u_pr, one.v_pr],
                                   atol=1e-9, equal_nan=True)
        assert batch.in_front[i] == one.in_front and batch.in_image[i] == one.in_image
    with pytest.raises(ValueError, match="read-only"):
        batch.rho_c[0, 0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        batch.u_pr = 0.0


def test_inputs_are_not_modified():
    rho_n = np.array([50.0, 3.0, -2.0])
    C_nb = C_nb_of(0.1, -0.05, 1.0)
    keep = rho_n.copy(), C_nb.copy()
    predict_detection(rho_n, C_nb, C_BC_FWD, CAM)
    predict_tracking(rho_n, C_nb, C_nb, C_BC_FWD, CAM, rho_n_rate=rho_n, dt=1.0, range_m=5.0)
    np.testing.assert_array_equal(rho_n, keep[0])
    np.testing.assert_array_equal(C_nb, keep[1])


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("which", ["rho_n", "C_nb", "C_bc"])
def test_detection_rejects_non_finite_inputs(which, bad):
    args = dict(rho_n=np.array([50.0, 1.0, 0.0]), C_nb=np.eye(3), C_bc=C_BC_FWD.copy())
    args[which] = args[which].astype(float).copy()
    args[which].flat[1] = bad
    with pytest.raises(ValueError, match=which):
        predict_detection(camera=CAM, **args)


def test_detection_rejects_bad_shapes_rotations_and_zero_range():
    with pytest.raises(ValueError, match="rho_n"):
        predict_detection(np.zeros(3), np.eye(3), C_BC_FWD, CAM)
    with pytest.raises(ValueError, match="rho_n"):
        predict_detection([1.0, 2.0], np.eye(3), C_BC_FWD, CAM)
    with pytest.raises(ValueError, match="C_nb"):
        predict_detection([1.0, 2.0, 3.0], np.eye(3) * 1.01, C_BC_FWD, CAM)
    with pytest.raises(ValueError, match="C_nb"):
        predict_detection([1.0, 2.0, 3.0], np.diag([1.0, 1.0, -1.0]), C_BC_FWD, CAM)
    with pytest.raises(ValueError, match="C_bc"):
        predict_detection([1.0, 2.0, 3.0], np.eye(3), np.eye(2), CAM)


# ============================================================== eq. (4): tracking
@FAST
@given(r0=tilts, p0=tilts, y0=angles, r1=tilts, p1=tilts, y1=angles, az=angles,
       el=st.floats(-0.3, 0.3))
def test_tracking_prediction_is_exact_for_a_constant_ned_los(r0, p0, y0, r1, p1, y1, az, el):
    rho_n = ned(75.0, az, el)
    C0, C1 = C_nb_of(r0, p0, y0), C_nb_of(r1, p1, y1)
    los_prev = C_BC_FWD.T @ C0.T @ rho_n / 75.0
    hint = predict_tracking(los_prev, C0, C1, C_BC_FWD, CAM_D)
    truth = predict_detection(rho_n, C1, C_BC_FWD, CAM_D)
    np.testing.assert_allclose(hint.los_c, truth.rho_c / 75.0, atol=1e-12)
    assert np.linalg.norm(hint.los_c) == pytest.approx(1.0, abs=1e-14)
    assert hint.in_front == truth.in_front and hint.in_image == truth.in_image
    np.testing.assert_allclose(hint.uv, truth.uv, atol=1e-8, equal_nan=True)


def test_tracking_formula_in_the_papers_notation():
    rng = np.random.default_rng(12)
    C0, C1 = C_nb_of(0.1, -0.2, 0.4), C_nb_of(0.15, -0.1, 0.55)
    C_bc = Ry(-0.2) @ C_BC_FWD
    los_prev = rng.normal(size=3) + [0, 0, 4]
    R_nb_k, R_bn_km1, R_bc, R_cb = C1.T, C0, C_bc.T, C_bc  # the paper's names
    expected = R_bc @ R_nb_k @ (R_bn_km1 @ R_cb @ los_prev)  # eq. (4)
    hint = predict_tracking(los_prev, C0, C1, C_bc, CAM)
    np.testing.assert_allclose(hint.los_c, expected / np.linalg.norm(expected), atol=1e-14)


def test_a_yaw_change_to_the_right_moves_the_target_left():
    d = np.radians(3.0)
    centre = np.array([0.0, 0.0, 1.0])
    hint = predict_tracking(centre, np.eye(3), C_nb_of(0.0, 0.0, d), C_BC_FWD, CAM)
    assert hint.u_pr == pytest.approx(CAM.cu - CAM.fu * np.tan(d), abs=1e-9)
    assert hint.v_pr == pytest.approx(CAM.cv, abs=1e-9)


def _crossing(t):
    """Tracker at the origin heading north; target 60 m ahead crossing east at 8 m/s."""
    return np.array([60.0, -4.0 + 8.0 * t, -3.0]), np.array([0.0, 8.0, 0.0])


def test_rate_extension_is_exact_for_constant_relative_velocity_in_a_crossing():
    dt = 1.0
    rho0, rate = _crossing(0.0)
    rho1, _ = _crossing(dt)
    C0, C1 = C_nb_of(0.02, 0.05, -0.01), C_nb_of(-0.03, 0.04, 0.06)  # and the tracker yaws
    los_prev = C_BC_FWD.T @ C0.T @ rho0
    truth = predict_detection(rho1, C1, C_BC_FWD, CAM_D)
    plain = predict_tracking(los_prev, C0, C1, C_BC_FWD, CAM_D)
    ext = predict_tracking(los_prev, C0, C1, C_BC_FWD, CAM_D, rho_n_rate=rate, dt=dt,
                           range_m=np.linalg.norm(rho0))
    err_plain = np.linalg.norm(plain.uv - truth.uv)
    err_ext = np.linalg.norm(ext.uv - truth.uv)
    assert err_plain > 100.0  # ~ f · 8 m / 60 m: far outside a 50 px tracking window
    assert err_ext < 1e-8


@pytest.mark.parametrize("dpsi_deg", [6.0, 30.0, -45.0])
def test_rate_extension_aligned_to_the_measured_los_survives_a_heading_error(dpsi_deg):
    """The autopilot's heading is ψ off (its *change* is right, which eq. (4) needs): the
    measured LOS taken to NED with it is turned by ψ, the hinted relative velocity is not.
    Unaligned, the radial part of the velocity leaks across the image; with ``rho_n_prev``
    the velocity is turned with the LOS, and the prediction is that of the true attitude
    to a fraction of a pixel (exact for a purely radial velocity)."""
    dt = 1.0
    rho0 = ned(90.0, 0.3, 0.05)
    for rate, tol in ((0.03 * rho0, 1e-6), (0.03 * rho0 + np.array([-0.4, 1.2, 0.2]), 1.0)):
        # (radial, exact; with a crossing part: the smallest rotation onto the measured LOS
        # is the heading error up to a turn about that LOS, which turns the crossing part)
        C0, C1 = C_nb_of(0.02, 0.05, 0.25), C_nb_of(-0.03, 0.04, 0.31)
        err = Rz(np.deg2rad(dpsi_deg))  # the autopilot's attitude: err @ C
        A0, A1 = err @ C0, err @ C1
        los_prev = C_BC_FWD.T @ C0.T @ rho0  # measured in the camera: the truth
        truth = predict_detection(rho0 + rate * dt, C1, C_BC_FWD, CAM_D)
        kw = dict(rho_n_rate=rate, dt=dt, range_m=np.linalg.norm(rho0))
        plain = predict_tracking(los_prev, A0, A1, C_BC_FWD, CAM_D, **kw)
        aligned = predict_tracking(los_prev, A0, A1, C_BC_FWD, CAM_D, rho_n_prev=rho0, **kw)
        assert np.linalg.norm(aligned.uv - truth.uv) < tol
        # unaligned: off by about f · sin ψ · |v_r| dt / r (|v_r| dt / r = 0.03)
        e_plain = np.linalg.norm(plain.uv - truth.uv)
        assert e_plain > 0.7 * 1000.0 * 0.03 * abs(np.sin(np.deg2rad(dpsi_deg)))
        assert np.linalg.norm(aligned.uv - truth.uv) < 0.1 * e_plain
    # without a heading error the alignment is the identity (to rounding)
    C0, C1 = C_nb_of(0.0, 0.05, 0.2), C_nb_of(0.0, 0.05, 0.22)
    los_prev = C_BC_FWD.T @ C0.T @ rho0
    kw = dict(rho_n_rate=np.array([1.0, -2.0, 0.3]), dt=dt, range_m=np.linalg.norm(rho0))
    a = predict_tracking(los_prev, C0, C1, C_BC_FWD, CAM_D, rho_n_prev=rho0, **kw)
    b = predict_tracking(los_prev, C0, C1, C_BC_FWD, CAM_D, **kw)
    assert np.linalg.norm(a.uv - b.uv) < 1e-9


def test_the_alignment_leaves_the_rate_without_a_unique_rotation():
    """A zero hinted position, or a measured LOS opposite to it: no smallest rotation, the
    velocity is used as hinted; the alignment is for one prediction only."""
    from vision.hints import _aligned_rate

    rate = np.array([1.0, -2.0, 0.5])
    assert np.array_equal(_aligned_rate(rate, np.zeros(3), np.array([1.0, 0.0, 0.0])), rate)
    assert np.array_equal(_aligned_rate(rate, np.array([3.0, 0.0, 0.0]),
                                        np.array([-1.0, 0.0, 0.0])), rate)
    turned = _aligned_rate(rate, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    assert turned == pytest.approx(Rz(np.pi / 2) @ rate)
    los = np.tile(C_BC_FWD.T @ np.array([1.0, 0.0, 0.0]), (2, 1))
    with pytest.raises(ValueError, match="rho_n_prev"):
        predict_tracking(los, np.eye(3), np.eye(3), C_BC_FWD, CAM, rho_n_rate=np.zeros(3),
                         dt=1.0, range_m=50.0, rho_n_prev=np.array([50.0, 0.0, 0.0]))


def test_rate_extension_rejects_a_non_finite_rho_n_prev():
    los_prev = C_BC_FWD.T @ np.array([0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="rho_n_prev"):
        predict_tracking(los_prev, np.eye(3), np.eye(3), C_BC_FWD, CAM, rho_n_rate=np.zeros(3),
                         dt=1.0, range_m=50.0, rho_n_prev=np.array([1.0, np.nan, 0.0]))


def test_rate_extension_improves_the_prediction_for_a_turning_target():
    # Target crossing at 8 m/s on an 80 m radius turn; the extension knows only the velocity
    # at k−1, so the centripetal acceleration (0.8 m/s²) is left as the prediction error.
    rad, speed, dt = 80.0, 8.0, 1.0
    w = speed / rad

    def target(t):
        return np.array([70.0 + rad * (1 - np.cos(w * t)), -5.0 + rad * np.sin(w * t), -5.0])

    def target_v(t):
        return np.array([speed * np.sin(w * t), speed * np.cos(w * t), 0.0])

    tracker_v = np.array([2.0, -1.0, 0.0])  # the tracker moves too, from the origin
    rho0 = target(0.0)
    rho1 = target(dt) - tracker_v * dt
    C0, C1 = C_nb_of(0.0, 0.0, 0.1), C_nb_of(0.02, 0.0, 0.15)
    los_prev = C_BC_FWD.T @ C0.T @ rho0
    truth = predict_detection(rho1, C1, C_BC_FWD, CAM)
    plain = predict_tracking(los_prev, C0, C1, C_BC_FWD, CAM)
    ext = predict_tracking(los_prev, C0, C1, C_BC_FWD, CAM, rho_n_rate=target_v(0.0) - tracker_v,
                           dt=dt, range_m=np.linalg.norm(rho0))
    err_plain = np.linalg.norm(plain.uv - truth.uv)
    err_ext = np.linalg.norm(ext.uv - truth.uv)
    assert err_plain > 50.0  # outside a 50 × 50 tracking window
    assert err_ext < 0.1 * err_plain
    # What is left is the unmodelled acceleration: ½·a·dt² seen at ~70 m.
    assert err_ext < 1.5 * CAM.fu * 0.5 * speed * w * dt**2 / 70.0


def test_rate_extension_with_zero_dt_is_the_plain_prediction():
    los_prev = np.array([0.1, -0.05, 1.0])
    C0, C1 = C_nb_of(0.0, 0.1, 0.2), C_nb_of(0.05, 0.1, 0.25)
    plain = predict_tracking(los_prev, C0, C1, C_BC_FWD, CAM)
    ext = predict_tracking(los_prev, C0, C1, C_BC_FWD, CAM, rho_n_rate=[5.0, 5.0, 1.0], dt=0.0,
                           range_m=30.0)
    np.testing.assert_allclose(ext.los_c, plain.los_c, atol=1e-15)


def test_tracking_normalises_the_previous_los_and_is_vectorised():
    rng = np.random.default_rng(13)
    los = rng.normal(size=(5, 3)) + [0, 0, 3]
    C0 = np.stack([C_nb_of(0.0, 0.0, a) for a in rng.uniform(-1, 1, 5)])
    C1 = np.stack([C_nb_of(0.0, 0.05, a) for a in rng.uniform(-1, 1, 5)])
    batch = predict_tracking(los * 17.0, C0, C1, C_BC_FWD, CAM)
    assert batch.los_c.shape == (5, 3) and batch.u_pr.shape == (5,)
    np.testing.assert_allclose(np.linalg.norm(batch.los_c, axis=-1), 1.0, atol=1e-14)
    for i in range(5):
        one = predict_tracking(los[i], C0[i], C1[i], C_BC_FWD, CAM)
        np.testing.assert_allclose(batch.los_c[i], one.los_c, atol=1e-14)


def test_tracking_prediction_behind_the_camera():
    hint = predict_tracking([0.0, 0.0, 1.0], np.eye(3), C_nb_of(0.0, 0.0, np.pi), C_BC_FWD, CAM)
    assert hint.in_front is False and hint.in_image is False and np.isnan(hint.u_pr)


@pytest.mark.parametrize("which", ["los_c_prev", "C_nb_prev", "C_nb_now", "C_bc", "rho_n_rate"])
def test_tracking_rejects_non_finite_inputs(which):
    args = dict(los_c_prev=np.array([0.0, 0.0, 1.0]), C_nb_prev=np.eye(3), C_nb_now=np.eye(3),
                C_bc=C_BC_FWD.copy(), rho_n_rate=np.zeros(3), dt=1.0, range_m=50.0)
    args[which] = args[which].copy()
    args[which].flat[2] = np.nan
    with pytest.raises(ValueError, match=which):
        predict_tracking(camera=CAM, **args)


@pytest.mark.parametrize(
    "kw, name",
    [
        (dict(dt=np.nan), "dt"),
        (dict(dt=-0.1), "dt"),
        (dict(range_m=0.0), "range_m"),
        (dict(range_m=np.inf), "range_m"),
        (dict(range_m=None), "range_m"),
        (dict(dt=None), "dt"),
        (dict(rho_n_rate=[0.0, 0.0, -50.0], range_m=50.0), "rho_n_rate"),  # lands on tracker
    ],
)
def test_tracking_rejects_bad_extension_arguments(kw, name):
    args = dict(rho_n_rate=[0.0, 0.0, 0.0], dt=1.0, range_m=50.0)
    args.update(kw)
    # The LOS straight ahead in NED is +down for this mount and a level tracker.
    los_prev = C_BC_FWD.T @ np.array([0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match=name):
        predict_tracking(los_prev, np.eye(3), np.eye(3), C_BC_FWD, CAM, **args)


def test_tracking_rejects_a_zero_los():
    with pytest.raises(ValueError, match="los_c_prev"):
        predict_tracking(np.zeros(3), np.eye(3), np.eye(3), C_BC_FWD, CAM)


# ============================================================== search areas
def test_stripe_centred_in_the_image():
    b = stripe_rows(240.0, 100, 480)
    assert (b.v0, b.v1, b.clipped, b.empty) == (190, 290, False, False)
    assert b.rows == slice(190, 290)
    # Rows whose centres lie in [v_pr − W/2, v_pr + W/2).
    assert stripe_rows(240.4, 100, 480).v0 == 191
    assert stripe_rows(239.9, 100, 480).v0 == 190
    assert stripe_rows(240.0, 101, 480).v0 == 190  # odd height: symmetric about row 240


@FAST
@given(v=st.floats(-300.0, 800.0), W=st.integers(1, 300), H=st.integers(1, 1000))
def test_stripe_properties(v, W, H):
    b = stripe_rows(v, W, H)
    assert isinstance(b, RowBounds)
    assert 0 <= b.v0 <= b.v1 <= H
    lo = int(np.ceil(v - W / 2))
    assert b.clipped == (lo < 0 or lo + W > H)
    if not b.clipped:
        assert b.v1 - b.v0 == W
        # The stripe is centred on v_pr to within half a pixel.
        assert abs((b.v0 + b.v1 - 1) / 2 - v) <= 0.5 + 1e-9
    assert b.empty == (b.v1 == b.v0)


def test_stripe_clipping_at_the_borders_and_outside():
    top = stripe_rows(20.0, 100, 480)
    assert (top.v0, top.v1, top.clipped) == (0, 70, True)
    bottom = stripe_rows(470.0, 100, 480)
    assert (bottom.v0, bottom.v1, bottom.clipped) == (420, 480, True)
    above = stripe_rows(-200.0, 100, 480)
    assert above.empty and above.clipped and (above.v0, above.v1) == (0, 0)
    below = stripe_rows(1000.0, 100, 480)
    assert below.empty and below.clipped and (below.v0, below.v1) == (480, 480)
    image = np.zeros((480, 752))
    assert image[top.rows, :].shape == (70, 752)


def test_window_box_inside_at_a_corner_and_outside():
    b = window_box(100.2, 200.7, 50, 50, 752, 480)
    assert isinstance(b, Box)
    assert (b.u0, b.u1, b.v0, b.v1, b.clipped) == (76, 126, 176, 226, False)
    image = np.zeros((480, 752))
    assert image[b.slices].shape == (50, 50)
    corner = window_box(740.0, 5.0, 50, 40, 752, 480)
    assert (corner.u0, corner.u1, corner.v0, corner.v1, corner.clipped) == (715, 752, 0, 25, True)
    assert image[corner.slices].shape == (25, 37)
    only_u = window_box(10.0, 240.0, 50, 50, 752, 480)
    assert only_u.clipped and (only_u.v1 - only_u.v0) == 50
    away = window_box(-100.0, 240.0, 50, 50, 752, 480)
    assert away.empty and away.clipped


@pytest.mark.parametrize(
    "args, name",
    [
        ((np.nan, 100, 480), "v_pr"),
        ((np.inf, 100, 480), "v_pr"),
        ((240.0, 0, 480), "W_v_det"),
        ((240.0, 10.5, 480), "W_v_det"),
        ((240.0, -100, 480), "W_v_det"),
        ((240.0, 100, 0), "height"),
        ((240.0, 100, np.nan), "height"),
    ],
)
def test_stripe_rejects_bad_values(args, name):
    with pytest.raises(ValueError, match=name):
        stripe_rows(*args)


@pytest.mark.parametrize(
    "index, value, name",
    [(0, np.nan, "u_pr"), (1, np.inf, "v_pr"), (2, 0, "W_u"), (3, 2.5, "W_v"),
     (4, -1, "width"), (5, 0, "height")],
)
def test_window_rejects_bad_values(index, value, name):
    args = [300.0, 200.0, 50, 50, 752, 480]
    args[index] = value
    with pytest.raises(ValueError, match=name):
        window_box(*args)


# ============================================================== target size
def test_expected_size_matches_the_papers_numbers():
    # A 0.8 m × ~0.53 m target covers ~15 × 10 px at 53 m with f ≈ 1000 px (paper §5).
    size = expected_target_size_px(53.0, (0.8, 0.53), CAM)
    np.testing.assert_allclose(size, [15.1, 10.0], atol=0.05)
    assert np.all(expected_target_size_px(153.0, 0.8, CAM) < 6.0)  # "a few pixels"


def test_expected_size_equals_the_projected_extent_on_axis():
    r, span = 37.0, (0.8, 0.4)
    cam = PinholeCamera(752, 480, 950.0, 990.0, 375.5, 239.5)
    left, right = cam.project([-span[0] / 2, 0.0, r]), cam.project([span[0] / 2, 0.0, r])
    top, bottom = cam.project([0.0, -span[1] / 2, r]), cam.project([0.0, span[1] / 2, r])
    size = expected_target_size_px(r, span, cam)
    np.testing.assert_allclose(size, [right[0] - left[0], bottom[1] - top[1]], rtol=1e-12)


def test_expected_size_is_vectorised_over_range():
    size = expected_target_size_px(np.array([[20.0, 40.0, 80.0]]), 0.8, CAM)
    assert size.shape == (1, 3, 2)
    np.testing.assert_allclose(size[0, :, 0], [40.0, 20.0, 10.0])


@pytest.mark.parametrize(
    "range_m, span_m, name",
    [(0.0, 0.8, "range_m"), (-3.0, 0.8, "range_m"), (np.nan, 0.8, "range_m"),
     ([10.0, np.inf], 0.8, "range_m"), (10.0, 0.0, "span_m"), (10.0, (0.8, np.nan), "span_m"),
     (10.0, (0.8, 0.5, 0.3), "span_m")],
)
def test_expected_size_rejects_bad_values(range_m, span_m, name):
    with pytest.raises(ValueError, match=name):
        expected_target_size_px(range_m, span_m, CAM)
