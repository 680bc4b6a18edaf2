"""Tests of filters/so3.py: conversions, exp/log, quaternion algebra, Jacobians."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from filters import so3

FAST = settings(max_examples=80, deadline=None)


def _is_rotation(C, tol=1e-12):
    return (np.abs(C @ np.swapaxes(C, -1, -2) - np.eye(3)).max() < tol
            and np.all(np.abs(np.linalg.det(C) - 1.0) < tol))


@st.composite
def unit_vectors(draw):
    v = np.array([draw(st.floats(-1, 1)) for _ in range(3)])
    if np.linalg.norm(v) < 1e-3:
        v = np.array([0.0, 0.0, 1.0])
    return v / np.linalg.norm(v)


@st.composite
def rotation_vectors(draw, max_angle=np.pi - 1e-6, min_angle=0.0):
    return draw(unit_vectors()) * draw(st.floats(min_angle, max_angle))


@st.composite
def rotations(draw):
    return so3.exp(draw(rotation_vectors()))


@st.composite
def quaternions(draw):
    q = np.array([draw(st.floats(-1, 1)) for _ in range(4)])
    if np.linalg.norm(q) < 1e-3:
        q = np.array([1.0, 0.0, 0.0, 0.0])
    return q / np.linalg.norm(q)


roll_yaw = st.floats(-np.pi + 1e-9, np.pi)
pitch_ok = st.floats(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3)  # away from gimbal lock


# ------------------------------------------------------------------ skew
def test_skew_is_the_cross_product_and_unskew_inverts_it():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(2, 5, 3))
    S = so3.skew(a)
    assert S.shape == (5, 3, 3)
    np.testing.assert_allclose(S @ b[..., None], np.cross(a, b)[..., None], atol=1e-14)
    np.testing.assert_allclose(S, -np.swapaxes(S, -1, -2))
    np.testing.assert_allclose(so3.unskew(S), a)


# ------------------------------------------------------------------ Euler ↔ DCM ↔ quaternion
def test_euler_to_dcm_matches_elementary_rotations():
    r, p, y = 0.3, -0.4, 2.0

    def Rx(a):
        return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])

    def Ry(a):
        return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])

    def Rz(a):
        return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])

    np.testing.assert_allclose(so3.euler_to_dcm(r, p, y), Rz(y) @ Ry(p) @ Rx(r), atol=1e-15)
    # A body's nose (x_b) for yaw 90°, level: points east.
    np.testing.assert_allclose(so3.euler_to_dcm(0, 0, np.pi / 2) @ [1, 0, 0], [0, 1, 0],
                               atol=1e-15)


@FAST
@given(r=roll_yaw, p=pitch_ok, y=roll_yaw)
def test_euler_dcm_round_trip(r, p, y):
    C = so3.euler_to_dcm(r, p, y)
    assert _is_rotation(C)
    np.testing.assert_allclose(so3.dcm_to_euler(C), [r, p, y], atol=1e-9)


@FAST
@given(r=roll_yaw, p=pitch_ok, y=roll_yaw)
def test_euler_quat_round_trip(r, p, y):
    q = so3.euler_to_quat(r, p, y)
    assert q[0] >= 0 and np.isclose(np.linalg.norm(q), 1.0, atol=1e-15)
    np.testing.assert_allclose(so3.quat_to_euler(q), [r, p, y], atol=1e-9)
    np.testing.assert_allclose(so3.quat_to_dcm(q), so3.euler_to_dcm(r, p, y), atol=1e-14)


@FAST
@given(q=quaternions())
def test_quat_dcm_round_trip(q):
    C = so3.quat_to_dcm(q)
    assert _is_rotation(C)
    back = so3.dcm_to_quat(C)
    assert back[0] >= 0
    # q and −q are the same rotation; dcm_to_quat picks the w >= 0 one (either when w = 0).
    assert min(np.abs(back - q).max(), np.abs(back + q).max()) < 1e-12
    if abs(q[0]) > 1e-9:
        np.testing.assert_allclose(back, np.sign(q[0]) * q, atol=1e-12)


@FAST
@given(C=rotations())
def test_dcm_quat_dcm_round_trip_covers_all_shepperd_branches(C):
    np.testing.assert_allclose(so3.quat_to_dcm(so3.dcm_to_quat(C)), C, atol=1e-13)


def test_dcm_to_quat_each_branch_and_half_turns():
    for axis in np.eye(3):
        for angle in (0.0, 0.5, np.pi - 1e-9, np.pi):
            C = so3.exp(axis * angle)
            q = so3.dcm_to_quat(C)
            np.testing.assert_allclose(so3.quat_to_dcm(q), C, atol=1e-14)
            np.testing.assert_allclose(q, [np.cos(angle / 2), *(axis * np.sin(angle / 2))],
                                       atol=1e-12)


def test_quat_to_dcm_normalises_its_input():
    q = np.array([0.9, 0.1, -0.3, 0.2])
    np.testing.assert_allclose(so3.quat_to_dcm(3.7 * q), so3.quat_to_dcm(q / np.linalg.norm(q)))


def test_conversions_are_vectorised():
    rng = np.random.default_rng(1)
    eul = rng.uniform([-3, -1.5, -3], [3, 1.5, 3], size=(4, 6, 3))
    C = so3.euler_to_dcm(eul[..., 0], eul[..., 1], eul[..., 2])
    assert C.shape == (4, 6, 3, 3)
    q = so3.dcm_to_quat(C)
    assert q.shape == (4, 6, 4)
    np.testing.assert_allclose(q[2, 5], so3.dcm_to_quat(C[2, 5]))
    np.testing.assert_allclose(so3.dcm_to_euler(C), eul, atol=1e-12)
    np.testing.assert_allclose(so3.quat_to_dcm(q), C, atol=1e-14)


def test_dcm_to_euler_at_gimbal_lock_still_reproduces_the_dcm():
    C = so3.euler_to_dcm(0.3, np.pi / 2, 1.1)
    eul = so3.dcm_to_euler(C)
    assert eul[1] == pytest.approx(np.pi / 2)
    np.testing.assert_allclose(so3.euler_to_dcm(*eul), C, atol=1e-7)


# ------------------------------------------------------------------ exp / log
@FAST
@given(phi=rotation_vectors())
def test_exp_log_round_trip_up_to_pi(phi):
    C = so3.exp(phi)
    assert _is_rotation(C)
    np.testing.assert_allclose(so3.log(C), phi, atol=1e-8)
    np.testing.assert_allclose(so3.exp(so3.log(C)), C, atol=1e-13)


@FAST
@given(axis=unit_vectors(), log_angle=st.floats(-14.0, -4.0))
def test_exp_log_round_trip_for_tiny_angles(axis, log_angle):
    phi = axis * 10.0**log_angle
    C = so3.exp(phi)
    np.testing.assert_allclose(C, np.eye(3) + so3.skew(phi), atol=1e-15 + np.linalg.norm(phi)**2)
    np.testing.assert_allclose(so3.log(C), phi, rtol=1e-8, atol=1e-20)


def test_exp_matches_rodrigues_and_a_series_near_zero():
    phi = np.array([0.3, -1.2, 0.7])
    th = np.linalg.norm(phi)
    K = so3.skew(phi / th)
    rodrigues = np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K
    np.testing.assert_allclose(so3.exp(phi), rodrigues, atol=1e-15)
    # Across the small-angle switch the map is continuous.
    for th in (0.99e-8, 1.01e-8):
        np.testing.assert_allclose(so3.exp([th, 0, 0]), so3.exp([th * (1 + 1e-9), 0, 0]),
                                   atol=1e-16)
    np.testing.assert_array_equal(so3.exp(np.zeros(3)), np.eye(3))
    np.testing.assert_array_equal(so3.log(np.eye(3)), np.zeros(3))


def test_log_at_exactly_pi_returns_an_angle_of_pi():
    for axis in (np.eye(3)[0], np.array([1.0, 1.0, 0.0]) / np.sqrt(2)):
        phi = so3.log(so3.exp(np.pi * axis))
        assert np.linalg.norm(phi) == pytest.approx(np.pi, abs=1e-12)
        np.testing.assert_allclose(so3.exp(phi), so3.exp(np.pi * axis), atol=1e-14)


def test_exp_log_are_vectorised():
    rng = np.random.default_rng(2)
    phi = rng.normal(size=(3, 4, 3))
    phi *= np.minimum(1.0, 3.0 / np.linalg.norm(phi, axis=-1, keepdims=True))
    C = so3.exp(phi)
    assert C.shape == (3, 4, 3, 3)
    np.testing.assert_allclose(C[1, 2], so3.exp(phi[1, 2]))
    np.testing.assert_allclose(so3.log(C), phi, atol=1e-12)


# ------------------------------------------------------------------ quaternion algebra
@FAST
@given(p=quaternions(), q=quaternions())
def test_quat_multiply_matches_dcm_products(p, q):
    np.testing.assert_allclose(so3.quat_to_dcm(so3.quat_multiply(p, q)),
                               so3.quat_to_dcm(p) @ so3.quat_to_dcm(q), atol=1e-13)
    # The conjugate is the inverse.
    np.testing.assert_allclose(so3.quat_multiply(p, so3.quat_conjugate(p)), [1, 0, 0, 0],
                               atol=1e-15)
    np.testing.assert_allclose(so3.quat_to_dcm(so3.quat_conjugate(q)), so3.quat_to_dcm(q).T,
                               atol=1e-14)


def test_quat_multiply_is_hamilton():
    i, j, k = np.eye(4)[1:]
    np.testing.assert_array_equal(so3.quat_multiply(i, j), k)  # Hamilton: ij = k
    np.testing.assert_array_equal(so3.quat_multiply(j, i), -k)
    # q_nb for yaw 90° rotates x_b to east: a rotation of +90° about down (z_n).
    q = so3.euler_to_quat(0.0, 0.0, np.pi / 2)
    np.testing.assert_allclose(q, [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)], atol=1e-15)


# ------------------------------------------------------------------ right Jacobian
def _right_jacobian_fd(phi, h=1e-6):
    C = so3.exp(phi)
    cols = []
    for i in range(3):
        d = np.zeros(3)
        d[i] = h
        plus = so3.log(C.T @ so3.exp(phi + d))
        minus = so3.log(C.T @ so3.exp(phi - d))
        cols.append((plus - minus) / (2 * h))
    return np.stack(cols, axis=-1)


@FAST
@given(phi=rotation_vectors(max_angle=np.pi - 0.1))
def test_right_jacobian_against_finite_differences(phi):
    np.testing.assert_allclose(so3.right_jacobian(phi), _right_jacobian_fd(phi), atol=1e-7)


@FAST
@given(phi=rotation_vectors(max_angle=np.pi - 0.1))
def test_right_jacobian_inverse(phi):
    np.testing.assert_allclose(so3.right_jacobian_inv(phi) @ so3.right_jacobian(phi), np.eye(3),
                               atol=1e-10)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-6, 0.99e-5, 1.01e-5, 1e-3])
def test_right_jacobian_small_angle_branch(angle):
    phi = np.array([0.6, -0.48, 0.64]) * angle
    np.testing.assert_allclose(so3.right_jacobian(phi), _right_jacobian_fd(phi, 1e-7), atol=1e-8)
    # Just above the 1e-5 switch the closed form loses ~1e-12 to the cancellation in 1 − cos θ.
    np.testing.assert_allclose(so3.right_jacobian_inv(phi) @ so3.right_jacobian(phi), np.eye(3),
                               atol=1e-11)


# ------------------------------------------------------------------ normalize_dcm / angles
@FAST
@given(C=rotations(), seed=st.integers(0, 2**32 - 1), size=st.floats(1e-9, 0.05))
def test_normalize_dcm_returns_the_nearby_rotation(C, seed, size):
    noisy = C + size * np.random.default_rng(seed).normal(size=(3, 3))
    R = so3.normalize_dcm(noisy)
    assert _is_rotation(R)
    assert so3.angle_between(R, C) < 3 * size
    # A rotation is a fixed point.
    np.testing.assert_allclose(so3.normalize_dcm(C), C, atol=1e-14)


def test_normalize_dcm_of_a_reflection_still_has_det_plus_one():
    rng = np.random.default_rng(3)
    R = so3.normalize_dcm(-so3.exp([0.2, 0.4, -0.1]) + 1e-3 * rng.normal(size=(3, 3)))
    assert _is_rotation(R)
    batch = so3.normalize_dcm(rng.normal(size=(5, 3, 3)))
    assert batch.shape == (5, 3, 3)
    assert _is_rotation(batch)


def test_angle_between():
    A = so3.euler_to_dcm(0.1, 0.2, 0.3)
    B = A @ so3.exp(np.array([0.0, 0.0, 0.25]))
    assert so3.angle_between(A, B) == pytest.approx(0.25, abs=1e-12)
    assert so3.angle_between(A, A) == pytest.approx(0.0, abs=1e-12)


# ------------------------------------------------------------------ errors
@pytest.mark.parametrize(
    "q",
    [np.zeros(4), np.array([1e-14, 0, 0, 0]), np.array([np.nan, 0, 0, 1]),
     np.array([np.inf, 0, 0, 0]), np.array([[1.0, 0, 0, 0], [0, 0, 0, 0]])],
)
def test_zero_or_non_finite_quaternions_raise(q):
    with pytest.raises(ValueError, match="q"):
        so3.quat_normalize(q)
    with pytest.raises(ValueError, match="quaternion"):
        so3.quat_to_dcm(q)
    with pytest.raises(ValueError, match="quaternion"):
        so3.quat_to_euler(q)


def test_functions_do_not_modify_inputs():
    phi = np.array([0.1, 0.2, 0.3])
    q = np.array([2.0, 0.0, 0.0, 0.0])
    C = so3.exp(phi) + 1e-3
    keep = phi.copy(), q.copy(), C.copy()
    so3.exp(phi)
    so3.quat_to_dcm(q)
    so3.normalize_dcm(C)
    so3.dcm_to_quat(C)
    np.testing.assert_array_equal(phi, keep[0])
    np.testing.assert_array_equal(q, keep[1])
    np.testing.assert_array_equal(C, keep[2])
