"""Rotation algebra on SO(3): skew, exp/log, Euler 3-2-1, DCM and quaternion conversions.

Conventions (DESIGN §3), stated once for the whole project:

- ``C_ab`` is the direction-cosine matrix that maps coordinates in frame *b* to frame *a*:
  ``v_a = C_ab @ v_b``; hence ``C_ac = C_ab @ C_bc``.
- Quaternions ``q_ab`` are Hamilton, scalar first ``(w, x, y, z)``, and represent the same
  rotation as ``C_ab``; ``q_ac = q_ab ⊗ q_bc``.
- Euler angles are the 3-2-1 sequence ``(roll φ, pitch θ, yaw ψ)`` with
  ``C_nb = Rz(ψ) @ Ry(θ) @ Rx(φ)``; functions take and return them in radians, ordered
  ``(roll, pitch, yaw)``.
- ``exp(phi)`` maps a rotation vector (axis × angle, rad) to the DCM
  ``exp(skew(phi))``; ``log`` is its inverse with angle in ``[0, π]``.

Every function is vectorised over leading axes: a ``(..., 3)`` array of vectors gives a
``(..., 3, 3)`` array of matrices and so on. Inputs are never modified.

This module depends on numpy only, so that ``filters`` stands alone; ``coopnav`` and
``vision``-facing code reuse it from here.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "skew",
    "unskew",
    "exp",
    "log",
    "right_jacobian",
    "right_jacobian_inv",
    "euler_to_dcm",
    "dcm_to_euler",
    "quat_to_dcm",
    "dcm_to_quat",
    "quat_multiply",
    "quat_conjugate",
    "quat_normalize",
    "euler_to_quat",
    "quat_to_euler",
    "normalize_dcm",
    "angle_between",
    "slerp",
    "interpolate_quaternions",
]

_SMALL = 1e-8


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix: ``skew(a) @ b == np.cross(a, b)``.

    Parameters
    ----------
    v : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def unskew(S: np.ndarray) -> np.ndarray:
    """Inverse of :func:`skew` (uses the antisymmetric part).

    Parameters
    ----------
    S : array_like, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (..., 3)
    """
    S = np.asarray(S, dtype=float)
    return 0.5 * np.stack(
        [S[..., 2, 1] - S[..., 1, 2], S[..., 0, 2] - S[..., 2, 0], S[..., 1, 0] - S[..., 0, 1]],
        axis=-1,
    )


def exp(phi: np.ndarray) -> np.ndarray:
    """Exponential map: rotation vector (rad) → DCM (Rodrigues' formula).

    Parameters
    ----------
    phi : array_like, shape (..., 3)
        Rotation vector, rad.

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    phi = np.asarray(phi, dtype=float)
    theta = np.linalg.norm(phi, axis=-1)[..., None, None]
    K = skew(phi)
    small = theta < _SMALL
    # Series expansions keep the small-angle branch accurate to machine precision.
    with np.errstate(invalid="ignore", divide="ignore"):
        a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(theta) / np.where(small, 1.0, theta))
        b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(theta)) / np.where(small, 1.0, theta**2))
    return np.eye(3) + a * K + b * (K @ K)


def log(C: np.ndarray) -> np.ndarray:
    """Logarithm map: DCM → rotation vector (rad), angle in ``[0, π]``.

    Parameters
    ----------
    C : array_like, shape (..., 3, 3)
        Rotation matrices.

    Returns
    -------
    ndarray, shape (..., 3)
    """
    # Going through the quaternion is numerically robust near 0 and near π.
    q = dcm_to_quat(C)
    w = q[..., 0]
    xyz = q[..., 1:]
    s = np.linalg.norm(xyz, axis=-1)
    # q and -q are the same rotation: take w >= 0 so the angle is in [0, π].
    sign = np.where(w < 0, -1.0, 1.0)
    w = w * sign
    xyz = xyz * sign[..., None]
    angle = 2.0 * np.arctan2(s, w)
    with np.errstate(invalid="ignore", divide="ignore"):
        factor = np.where(s < _SMALL, 2.0 / np.where(w == 0, 1.0, w), angle / np.where(s < _SMALL, 1.0, s))
    return xyz * factor[..., None]


def right_jacobian(phi: np.ndarray) -> np.ndarray:
    """Right Jacobian of SO(3): ``exp(phi + d) ≈ exp(phi) exp(J_r(phi) d)``.

    Parameters
    ----------
    phi : array_like, shape (3,)

    Returns
    -------
    ndarray, shape (3, 3)
    """
    phi = np.asarray(phi, dtype=float)
    theta = float(np.linalg.norm(phi))
    K = skew(phi)
    if theta < 1e-5:
        return np.eye(3) - 0.5 * K + K @ K / 6.0
    return np.eye(3) - (1.0 - np.cos(theta)) / theta**2 * K + (theta - np.sin(theta)) / theta**3 * (K @ K)


def right_jacobian_inv(phi: np.ndarray) -> np.ndarray:
    """Inverse of :func:`right_jacobian`.

    Parameters
    ----------
    phi : array_like, shape (3,)

    Returns
    -------
    ndarray, shape (3, 3)
    """
    phi = np.asarray(phi, dtype=float)
    theta = float(np.linalg.norm(phi))
    K = skew(phi)
    if theta < 1e-5:
        return np.eye(3) + 0.5 * K + K @ K / 12.0
    c = 1.0 / theta**2 - (1.0 + np.cos(theta)) / (2.0 * theta * np.sin(theta))
    return np.eye(3) + 0.5 * K + c * (K @ K)


def euler_to_dcm(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """3-2-1 Euler angles (rad) → ``C_nb = Rz(yaw) Ry(pitch) Rx(roll)``.

    Parameters
    ----------
    roll, pitch, yaw : array_like, shape (...)
        rad.

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    roll, pitch, yaw = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (roll, pitch, yaw)))
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    C = np.empty(roll.shape + (3, 3))
    C[..., 0, 0] = cy * cp
    C[..., 0, 1] = cy * sp * sr - sy * cr
    C[..., 0, 2] = cy * sp * cr + sy * sr
    C[..., 1, 0] = sy * cp
    C[..., 1, 1] = sy * sp * sr + cy * cr
    C[..., 1, 2] = sy * sp * cr - cy * sr
    C[..., 2, 0] = -sp
    C[..., 2, 1] = cp * sr
    C[..., 2, 2] = cp * cr
    return C


def dcm_to_euler(C: np.ndarray) -> np.ndarray:
    """DCM ``C_nb`` → 3-2-1 Euler angles ``(roll, pitch, yaw)`` in rad.

    Yaw is in ``(-π, π]``, pitch in ``[-π/2, π/2]``.

    Parameters
    ----------
    C : array_like, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (..., 3)
    """
    C = np.asarray(C, dtype=float)
    roll = np.arctan2(C[..., 2, 1], C[..., 2, 2])
    pitch = -np.arcsin(np.clip(C[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(C[..., 1, 0], C[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


def quat_to_dcm(q: np.ndarray) -> np.ndarray:
    """Hamilton quaternion ``q_ab`` (w, x, y, z) → DCM ``C_ab``. Normalises first.

    Parameters
    ----------
    q : array_like, shape (..., 4)

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    q = quat_normalize(q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    C = np.empty(q.shape[:-1] + (3, 3))
    C[..., 0, 0] = 1 - 2 * (y * y + z * z)
    C[..., 0, 1] = 2 * (x * y - w * z)
    C[..., 0, 2] = 2 * (x * z + w * y)
    C[..., 1, 0] = 2 * (x * y + w * z)
    C[..., 1, 1] = 1 - 2 * (x * x + z * z)
    C[..., 1, 2] = 2 * (y * z - w * x)
    C[..., 2, 0] = 2 * (x * z - w * y)
    C[..., 2, 1] = 2 * (y * z + w * x)
    C[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return C


def dcm_to_quat(C: np.ndarray) -> np.ndarray:
    """DCM ``C_ab`` → Hamilton quaternion ``q_ab`` (w, x, y, z) with ``w >= 0``.

    Shepperd's method: picks the largest of the four squared components for accuracy.

    Parameters
    ----------
    C : array_like, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (..., 4)
    """
    C = np.asarray(C, dtype=float)
    tr = C[..., 0, 0] + C[..., 1, 1] + C[..., 2, 2]
    cand = np.stack([tr, C[..., 0, 0], C[..., 1, 1], C[..., 2, 2]], axis=-1)
    k = np.argmax(cand, axis=-1)
    q = np.empty(C.shape[:-2] + (4,))
    # Branch formulas, evaluated for all and then selected: vectorised and branch-free.
    with np.errstate(invalid="ignore", divide="ignore"):
        s0 = np.sqrt(np.maximum(1.0 + tr, 0.0)) * 2.0
        q0 = np.stack(
            [
                0.25 * s0,
                (C[..., 2, 1] - C[..., 1, 2]) / s0,
                (C[..., 0, 2] - C[..., 2, 0]) / s0,
                (C[..., 1, 0] - C[..., 0, 1]) / s0,
            ],
            axis=-1,
        )
        s1 = np.sqrt(np.maximum(1.0 + C[..., 0, 0] - C[..., 1, 1] - C[..., 2, 2], 0.0)) * 2.0
        q1 = np.stack(
            [
                (C[..., 2, 1] - C[..., 1, 2]) / s1,
                0.25 * s1,
                (C[..., 0, 1] + C[..., 1, 0]) / s1,
                (C[..., 0, 2] + C[..., 2, 0]) / s1,
            ],
            axis=-1,
        )
        s2 = np.sqrt(np.maximum(1.0 + C[..., 1, 1] - C[..., 0, 0] - C[..., 2, 2], 0.0)) * 2.0
        q2 = np.stack(
            [
                (C[..., 0, 2] - C[..., 2, 0]) / s2,
                (C[..., 0, 1] + C[..., 1, 0]) / s2,
                0.25 * s2,
                (C[..., 1, 2] + C[..., 2, 1]) / s2,
            ],
            axis=-1,
        )
        s3 = np.sqrt(np.maximum(1.0 + C[..., 2, 2] - C[..., 0, 0] - C[..., 1, 1], 0.0)) * 2.0
        q3 = np.stack(
            [
                (C[..., 1, 0] - C[..., 0, 1]) / s3,
                (C[..., 0, 2] + C[..., 2, 0]) / s3,
                (C[..., 1, 2] + C[..., 2, 1]) / s3,
                0.25 * s3,
            ],
            axis=-1,
        )
    for i, qi in enumerate((q0, q1, q2, q3)):
        sel = k == i
        q[sel] = qi[sel]
    q = quat_normalize(q)
    return np.where(q[..., :1] < 0, -q, q)


def quat_multiply(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product ``p ⊗ q`` (so that ``C(p ⊗ q) = C(p) @ C(q)``).

    Parameters
    ----------
    p, q : array_like, shape (..., 4)

    Returns
    -------
    ndarray, shape (..., 4)
    """
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    pw, px, py, pz = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qw, qx, qy, qz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """Conjugate (inverse of a unit quaternion): ``q_ba`` from ``q_ab``.

    Parameters
    ----------
    q : array_like, shape (..., 4)

    Returns
    -------
    ndarray, shape (..., 4)
    """
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Scale to unit norm.

    Parameters
    ----------
    q : array_like, shape (..., 4)

    Returns
    -------
    ndarray, shape (..., 4)

    Raises
    ------
    ValueError
        If a quaternion has (near) zero norm or is not finite.
    """
    q = np.asarray(q, dtype=float)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.all(np.isfinite(n)) or np.any(n < 1e-12):
        raise ValueError("q: quaternion with zero or non-finite norm")
    return q / n


def euler_to_quat(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """3-2-1 Euler angles (rad) → ``q_nb`` (w, x, y, z), ``w >= 0``.

    Parameters
    ----------
    roll, pitch, yaw : array_like, shape (...)

    Returns
    -------
    ndarray, shape (..., 4)
    """
    return dcm_to_quat(euler_to_dcm(roll, pitch, yaw))


def quat_to_euler(q: np.ndarray) -> np.ndarray:
    """``q_nb`` → ``(roll, pitch, yaw)`` in rad.

    Parameters
    ----------
    q : array_like, shape (..., 4)

    Returns
    -------
    ndarray, shape (..., 3)
    """
    return dcm_to_euler(quat_to_dcm(q))


def normalize_dcm(C: np.ndarray) -> np.ndarray:
    """Nearest rotation matrix (SVD projection onto SO(3)).

    Parameters
    ----------
    C : array_like, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    U, _, Vt = np.linalg.svd(np.asarray(C, dtype=float))
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.zeros(U.shape[:-2] + (3, 3))
    D[..., 0, 0] = 1.0
    D[..., 1, 1] = 1.0
    D[..., 2, 2] = d
    return U @ D @ Vt


def angle_between(C_a: np.ndarray, C_b: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) of ``C_a.T @ C_b``: the attitude difference.

    Parameters
    ----------
    C_a, C_b : array_like, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (...)
    """
    D = np.swapaxes(np.asarray(C_a, dtype=float), -1, -2) @ np.asarray(C_b, dtype=float)
    return np.linalg.norm(log(D), axis=-1)


def slerp(q0: np.ndarray, q1: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions (shortest arc).

    Parameters
    ----------
    q0, q1 : array_like, shape (..., 4)
    alpha : array_like, shape (...)
        Interpolation parameter, 0 → ``q0``, 1 → ``q1``.

    Returns
    -------
    ndarray, shape (..., 4)
    """
    q0 = quat_normalize(q0)
    q1 = quat_normalize(q1)
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    # q = q0 ⊗ exp(alpha · log(q0* ⊗ q1)), done through the rotation vector.
    d = quat_multiply(quat_conjugate(q0), q1)
    phi = log(quat_to_dcm(d))
    a = np.asarray(alpha, dtype=float)[..., None]
    return quat_multiply(q0, dcm_to_quat(exp(a * phi)))


def interpolate_quaternions(t_src: np.ndarray, q_src: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Attitude at times ``t`` by slerp between the bracketing samples of a time series.

    Times outside ``[t_src[0], t_src[-1]]`` take the end values (no extrapolation).

    Parameters
    ----------
    t_src : array_like, shape (N,), strictly increasing
    q_src : array_like, shape (N, 4)
    t : array_like, shape (M,)

    Returns
    -------
    ndarray, shape (M, 4)
    """
    t_src = np.asarray(t_src, dtype=float)
    t = np.asarray(t, dtype=float)
    q_src = np.asarray(q_src, dtype=float)
    if t_src.size == 1:
        return np.broadcast_to(quat_normalize(q_src[0]), t.shape + (4,)).copy()
    i1 = np.clip(np.searchsorted(t_src, t, side="right"), 1, t_src.size - 1)
    i0 = i1 - 1
    alpha = np.clip((t - t_src[i0]) / (t_src[i1] - t_src[i0]), 0.0, 1.0)
    return slerp(q_src[i0], q_src[i1], alpha)
