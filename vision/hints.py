"""Navigation-hint predictions of the target's image position (paper Section 4.1, 4.2.1).

The tracker knows, from the data link and its own autopilot, the relative position of the
target and its own coarse attitude. From them it predicts where the target should appear in the
image, so that template matching searches only a horizontal stripe (detection, eqs. 1–2) or a
small window (tracking, eqs. 2 and 4) instead of the whole frame.

Rotation names (DESIGN §3). ``C_ab`` maps b-coordinates to a: ``v_a = C_ab @ v_b``. The paper
uses the opposite naming:

=====================================  ============================  ======================
paper                                  meaning                       here
=====================================  ============================  ======================
``R_nb``                               NED → body                    ``C_bn = C_nb.T``
``R_bc``                               body → camera                 ``C_cb = C_bc.T``
``R_bn``, ``R_cb``                     body → NED, camera → body     ``C_nb``, ``C_bc``
``ρ_n``                                tracker → target, NED         ``rho_n``
``ρ_c``                                the same in the camera frame  ``rho_c`` / ``los_c``
=====================================  ============================  ======================

Functions take ``C_nb`` (the tracker's attitude, body → NED, as an AHRS reports it) and
``C_bc`` (the camera mount, camera → body, the rotation part of EuRoC's ``T_BS``) and transpose
internally, so callers never have to.

The camera-to-body lever arm (centimetres) is neglected, as in the paper: at the tens of metres
of a formation it moves the prediction by well under a pixel. Callers that care subtract it
from ``rho_n`` first.

This module imports no OpenCV: the camera argument only needs
:class:`~vision.camera.PinholeCamera`'s ``project``, ``in_image``, ``fu`` and ``fv``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover - typing only; keeps cv2 out of this module's imports
    from vision.camera import PinholeCamera

__all__ = [
    "DetectionHint",
    "TrackingHint",
    "RowBounds",
    "Box",
    "predict_detection",
    "predict_tracking",
    "stripe_rows",
    "window_box",
    "expected_target_size_px",
]

# A DCM coming from a quaternion or Euler angles is orthonormal to ~1e-15; 1e-6 only rejects
# matrices that are not rotations at all (wrong array passed, degrees, a transpose of a
# reflection), never an honest round-off.
_ROT_TOL = 1e-6


# ---------------------------------------------------------------------------- validation
def _finite_array(name: str, x, tail: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim < len(tail) or a.shape[a.ndim - len(tail):] != tail:
        want = ", ".join(map(str, tail))
        raise ValueError(f"{name}: expected shape (..., {want}), got {a.shape}")
    if a.ndim == len(tail):
        # One vector or matrix (every frame of a track): math.isfinite on its few floats
        # costs less than the np.isfinite + np.all pair of calls.
        finite = all(map(math.isfinite, a.ravel().tolist()))
    else:
        finite = bool(np.isfinite(a).all())
    if not finite:
        raise ValueError(f"{name}: contains NaN or inf")
    return a


def _rotation(name: str, C) -> np.ndarray:
    C = _finite_array(name, C, (3, 3))
    if C.shape == (3, 3):
        # one matrix (every frame of a track): the same test on Python floats, without the
        # numpy calls, which cost more than the arithmetic (C Cᵀ is symmetric: its six
        # distinct entries; the determinant by cofactors). Only the 1e-6 tolerance decides,
        # so the round-off of a sum order other than BLAS's does not matter.
        a, b, c, d, e, f, g, h, i = C.ravel().tolist()
        err = max(abs(a * a + b * b + c * c - 1.0), abs(d * d + e * e + f * f - 1.0),
                  abs(g * g + h * h + i * i - 1.0), abs(a * d + b * e + c * f),
                  abs(a * g + b * h + c * i), abs(d * g + e * h + f * i))
        det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
        if err > _ROT_TOL or det <= 0.0:
            raise ValueError(f"{name}: not a rotation matrix (orthonormal with det +1)")
        return C
    err = np.abs(C @ np.swapaxes(C, -1, -2) - np.eye(3)).max(axis=(-2, -1))
    if np.any(err > _ROT_TOL) or np.any(np.linalg.det(C) <= 0.0):
        raise ValueError(f"{name}: not a rotation matrix (orthonormal with det +1)")
    return C


def _finite_scalar(name: str, x, positive: bool = False) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: {x!r} is not a number") from None
    if not math.isfinite(v):
        raise ValueError(f"{name}: {v} is not finite")
    if positive and v <= 0.0:
        raise ValueError(f"{name}: {v} must be > 0")
    return v


def _positive_int(name: str, x) -> int:
    if type(x) is int and 0 < x <= 2**53:  # the common case: float(x) would be exact
        return x
    v = _finite_scalar(name, x, positive=True)
    if v != int(v):
        raise ValueError(f"{name}: {x!r} must be a whole number of pixels")
    return int(v)


def _frozen(a: np.ndarray):
    """Scalars for a single prediction, read-only arrays for a batch."""
    a = np.asarray(a)
    if a.ndim == 0:
        return a.item()
    a = a.copy()
    a.setflags(write=False)
    return a


# ---------------------------------------------------------------------------- results
@dataclass(frozen=True)
class DetectionHint:
    """Predicted target position for detection (paper eqs. 1–2).

    Fields are Python scalars for one prediction, read-only arrays of shape ``(...)`` (or
    ``(..., 3)`` for ``rho_c``) for a batch.

    Attributes
    ----------
    u_pr, v_pr : float or ndarray
        Predicted (distorted) pixel, px; NaN when the target is behind the camera.
    rho_c : ndarray, shape (..., 3)
        Relative position tracker → target in the camera frame, m (the paper's ``ρ_c``).
    range_m : float or ndarray
        ``|rho_n|``, m (used to pick the starting template).
    in_front : bool or ndarray
        ``rho_c[2] > 0``: the target is ahead of the image plane.
    in_image : bool or ndarray
        In front and the predicted pixel inside the image.
    """

    u_pr: float | np.ndarray
    v_pr: float | np.ndarray
    rho_c: np.ndarray
    range_m: float | np.ndarray
    in_front: bool | np.ndarray
    in_image: bool | np.ndarray

    @property
    def uv(self) -> np.ndarray:
        """``(u_pr, v_pr)`` stacked, shape (..., 2), px."""
        return np.stack([np.asarray(self.u_pr, float), np.asarray(self.v_pr, float)], axis=-1)


@dataclass(frozen=True)
class TrackingHint:
    """Predicted target position for tracking (paper eqs. 2 and 4).

    Attributes
    ----------
    u_pr, v_pr : float or ndarray
        Predicted (distorted) pixel, px; NaN when the predicted LOS points behind the camera.
    los_c : ndarray, shape (..., 3)
        Predicted unit LOS in the camera frame at frame k.
    in_front, in_image : bool or ndarray
        As in :class:`DetectionHint`.
    """

    u_pr: float | np.ndarray
    v_pr: float | np.ndarray
    los_c: np.ndarray
    in_front: bool | np.ndarray
    in_image: bool | np.ndarray

    @property
    def uv(self) -> np.ndarray:
        """``(u_pr, v_pr)`` stacked, shape (..., 2), px."""
        return np.stack([np.asarray(self.u_pr, float), np.asarray(self.v_pr, float)], axis=-1)


@dataclass(frozen=True)
class RowBounds:
    """A horizontal image stripe: rows ``v0 <= v < v1`` (``image[v0:v1, :]``).

    Attributes
    ----------
    v0, v1 : int
        First row and one past the last row, after clipping to ``[0, height]``.
    clipped : bool
        The requested stripe extended beyond the image and was cut.
    """

    v0: int
    v1: int
    clipped: bool

    @property
    def empty(self) -> bool:
        """No row of the stripe lies inside the image."""
        return self.v1 <= self.v0

    @property
    def rows(self) -> slice:
        """``slice(v0, v1)`` for indexing an image array."""
        return slice(self.v0, self.v1)


@dataclass(frozen=True)
class Box:
    """A rectangular image window: columns ``u0 <= u < u1``, rows ``v0 <= v < v1``.

    Attributes
    ----------
    u0, u1, v0, v1 : int
        Bounds after clipping to ``[0, width] × [0, height]``.
    clipped : bool
        The requested window extended beyond the image and was cut.
    """

    u0: int
    u1: int
    v0: int
    v1: int
    clipped: bool

    @property
    def empty(self) -> bool:
        """No pixel of the window lies inside the image."""
        return self.u1 <= self.u0 or self.v1 <= self.v0

    @property
    def slices(self) -> tuple[slice, slice]:
        """``(rows, cols)`` slices: ``image[box.slices]`` is the window."""
        return slice(self.v0, self.v1), slice(self.u0, self.u1)


# ---------------------------------------------------------------------------- predictions
def _pixel_result(camera: PinholeCamera, vec_c: np.ndarray):
    uv = camera.project(vec_c)  # NaN for z <= 0, so a point behind never looks "in image"
    in_front = vec_c[..., 2] > 0.0
    in_image = in_front & np.asarray(camera.in_image(uv), dtype=bool)
    return uv, in_front, in_image


def predict_detection(rho_n, C_nb, C_bc, camera: PinholeCamera) -> DetectionHint:
    """Predict the target's pixel from the relative position and the coarse attitude.

    Paper eq. (1), ``ρ_c = R_bc R_nb ρ_n``, which in our naming (paper ``R_nb`` = our
    ``C_bn``, paper ``R_bc`` = our ``C_cb``) reads ``rho_c = C_cb @ C_bn @ rho_n``, followed by
    eq. (2), the projection through the calibrated camera including its distortion.

    The heading error of a magnetometer-aided autopilot (several degrees) moves ``u_pr`` by
    about ``fu · Δψ`` (hundreds of px), while roll/pitch errors move ``v_pr`` by tens of px;
    hence detection searches a full-width stripe around ``v_pr`` (:func:`stripe_rows`).

    Parameters
    ----------
    rho_n : array_like, shape (..., 3)
        Relative position tracker → target in NED, m (from the data link / DGPS).
    C_nb : array_like, shape (..., 3, 3)
        Tracker attitude, body → NED (the autopilot's coarse estimate).
    C_bc : array_like, shape (3, 3) or (..., 3, 3)
        Camera mount, camera → body (extrinsic calibration).
    camera : PinholeCamera
        Intrinsics and distortion.

    Returns
    -------
    DetectionHint

    Raises
    ------
    ValueError
        If an input has the wrong shape or contains NaN/inf (the message names it), if a
        rotation is not orthonormal with det +1, or if ``rho_n`` is zero.
    """
    rho_n = _finite_array("rho_n", rho_n, (3,))
    C_nb = _rotation("C_nb", C_nb)
    C_bc = _rotation("C_bc", C_bc)
    range_m = np.linalg.norm(rho_n, axis=-1)
    if np.any(range_m == 0.0):
        raise ValueError("rho_n: zero relative position, the line of sight is undefined")
    C_cn = np.swapaxes(C_bc, -1, -2) @ np.swapaxes(C_nb, -1, -2)  # C_cb @ C_bn
    rho_c = (C_cn @ rho_n[..., None])[..., 0]
    uv, in_front, in_image = _pixel_result(camera, rho_c)
    return DetectionHint(
        u_pr=_frozen(uv[..., 0]),
        v_pr=_frozen(uv[..., 1]),
        rho_c=_frozen(rho_c),
        range_m=_frozen(range_m),
        in_front=_frozen(in_front),
        in_image=_frozen(in_image),
    )


def _aligned_rate(rate: np.ndarray, rho_prev: np.ndarray, los_n: np.ndarray) -> np.ndarray:
    """The relative velocity turned into the frame of the measured LOS (``tr_rel_align``).

    Parameters
    ----------
    rate : ndarray, shape (3,)
        Hinted relative velocity, NED, m/s.
    rho_prev : ndarray, shape (3,)
        Hinted relative position at the previous frame, NED, m (its direction is used).
    los_n : ndarray, shape (3,)
        The measured LOS taken to NED with the autopilot's attitude (unit or not).

    Returns
    -------
    ndarray, shape (3,)
        ``rate`` turned by the smallest rotation taking ``rho_prev``'s direction onto
        ``los_n`` (Rodrigues, ``R = I + [c]× + [c]×² / (1 + d)``, ``c = a × b``, ``d = a · b``),
        m/s; ``rate`` itself for a zero ``rho_prev`` or opposite directions (no unique
        smallest rotation).
    """
    a = rho_prev.tolist()
    na = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    b = np.asarray(los_n, dtype=float).reshape(-1)
    if na == 0.0:
        return rate
    ax, ay, az = a[0] / na, a[1] / na, a[2] / na
    bx, by, bz = b.tolist()
    nb = math.sqrt(bx * bx + by * by + bz * bz)
    bx, by, bz = bx / nb, by / nb, bz / nb
    cx, cy, cz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    d = ax * bx + ay * by + az * bz
    if d <= -1.0 + 1e-9:
        return rate
    vx, vy, vz = rate.tolist()
    # c × v, then c × (c × v)
    wx, wy, wz = cy * vz - cz * vy, cz * vx - cx * vz, cx * vy - cy * vx
    ux, uy, uz = cy * wz - cz * wy, cz * wx - cx * wz, cx * wy - cy * wx
    k = 1.0 / (1.0 + d)
    return np.array([vx + wx + k * ux, vy + wy + k * uy, vz + wz + k * uz])


def predict_tracking(
    los_c_prev,
    C_nb_prev,
    C_nb_now,
    C_bc,
    camera: PinholeCamera,
    rho_n_rate=None,
    dt: float | None = None,
    range_m=None,
    rho_n_prev=None,
) -> TrackingHint:
    """Predict the target's pixel at frame k from its LOS at frame k−1 and the attitude change.

    Paper eq. (4), ``ρ_c^k = R_bc R_nb^k (R_bn^{k−1} R_cb ρ_c^{k−1})``, which in our naming
    (paper ``R_nb`` = our ``C_bn``, ``R_bc`` = our ``C_cb``, ``R_bn`` = our ``C_nb``, ``R_cb``
    = our ``C_bc``) reads ``los_c_k = C_cb @ C_bn_k @ C_nb_prev @ C_bc @ los_c_prev``: the
    previous LOS is taken to NED with the previous attitude and back to the camera with the
    current one. It is exact when the NED direction to the target does not change between the
    frames, and it only needs the *change* of attitude to be accurate, which a gyro-propagated
    autopilot delivers even when its absolute heading is poor.

    Extension for aggressive relative dynamics (suggested after eq. 4): given the relative
    velocity ``rho_n_rate`` (target velocity minus tracker velocity, NED, m/s), the interval
    ``dt`` and the range at frame k−1, the NED relative position is propagated at constant
    velocity, ``rho_n_k = range_m · los_n_prev + rho_n_rate · dt``, and its direction replaces
    the constant-LOS assumption. This is exact for constant relative velocity over ``dt``.

    Parameters
    ----------
    los_c_prev : array_like, shape (..., 3)
        LOS at frame k−1 in the camera frame (the paper's ``ρ_c^{k−1}``); normalised here, so a
        relative position works as well as a unit vector.
    C_nb_prev, C_nb_now : array_like, shape (..., 3, 3)
        Tracker attitude (body → NED) at frames k−1 and k.
    C_bc : array_like, shape (3, 3) or (..., 3, 3)
        Camera mount, camera → body.
    camera : PinholeCamera
    rho_n_rate : array_like, shape (..., 3), optional
        Relative velocity target − tracker in NED, m/s. Needs ``dt`` and ``range_m``.
    dt : float, optional
        Time from frame k−1 to frame k, s (>= 0).
    range_m : float or array_like, shape (...), optional
        Tracker–target range at frame k−1, m (> 0).
    rho_n_prev : array_like, shape (3,), optional
        The hinted relative position at frame k−1, NED, m (beyond the paper; one prediction
        only: ``los_c_prev``, ``rho_n_rate`` of shape (3,)). With the
        extension, ``rho_n_rate`` is first turned by the rotation that takes this direction
        onto the measured one, ``los_n_prev``: the velocity and the measured LOS then share
        one frame. Without it, an autopilot heading error ψ turns the measured LOS but not
        the velocity, and ``sin ψ`` of the radial velocity shows up as apparent motion across
        the image (ft2: 10–15 px a frame at 1 Hz where the target moved 2 px).

    Returns
    -------
    TrackingHint

    Raises
    ------
    ValueError
        Wrong shape, NaN/inf (the message names the parameter), a non-rotation, a zero
        ``los_c_prev``, a negative ``dt``, a non-positive ``range_m``, only some of
        ``rho_n_rate``/``dt``/``range_m`` given, or a propagated relative position of zero.
    """
    los_c_prev = _finite_array("los_c_prev", los_c_prev, (3,))
    C_nb_prev = _rotation("C_nb_prev", C_nb_prev)
    C_nb_now = _rotation("C_nb_now", C_nb_now)
    C_bc = _rotation("C_bc", C_bc)
    # One prediction (every tracked frame): the vector arithmetic on Python floats, where
    # numpy's per-call overhead exceeds it. The matrix products stay numpy's (BLAS rounds
    # them differently from a Python sum), so both paths give the same bits.
    single = los_c_prev.shape == (3,) and C_nb_prev.shape == C_nb_now.shape == C_bc.shape == (3, 3)
    if single:
        x, y, z = los_c_prev.tolist()
        norm = math.sqrt(x * x + y * y + z * z)  # np.linalg.norm's sum, in its order
        if norm == 0.0:
            raise ValueError("los_c_prev: zero vector, the line of sight is undefined")
    else:
        norm = np.linalg.norm(los_c_prev, axis=-1, keepdims=True)
        if np.any(norm == 0.0):
            raise ValueError("los_c_prev: zero vector, the line of sight is undefined")
    los_prev = los_c_prev / norm

    los_n = (C_nb_prev @ C_bc @ los_prev[..., None])[..., 0]  # the paper's bracket in eq. (4)

    extension = (rho_n_rate is not None, dt is not None, range_m is not None)
    if any(extension) and not all(extension):
        raise ValueError(
            "rho_n_rate, dt, range_m: the relative-velocity extension needs all three "
            f"(given: rho_n_rate={extension[0]}, dt={extension[1]}, range_m={extension[2]})"
        )
    if all(extension):
        rate = _finite_array("rho_n_rate", rho_n_rate, (3,))
        if rho_n_prev is not None:
            rho_prev = _finite_array("rho_n_prev", rho_n_prev, (3,))
            if not (single and rho_prev.shape == (3,) and rate.shape == (3,)):
                raise ValueError(
                    f"rho_n_prev: the alignment is for one prediction (a (3,) LOS, rate and "
                    f"rho_n_prev), got rho_n_prev {rho_prev.shape}, rate {rate.shape}")
            rate = _aligned_rate(rate, rho_prev, los_n)
        dt_s = _finite_scalar("dt", dt)
        if dt_s < 0.0:
            raise ValueError(f"dt: {dt_s} s must be >= 0")
        rng = np.asarray(range_m, dtype=float)
        if single and rng.ndim == 0 and rate.shape == (3,):
            r = float(rng)
            if not math.isfinite(r):
                raise ValueError("range_m: contains NaN or inf")
            if r <= 0.0:
                raise ValueError("range_m: must be > 0")
            (na, nb, nc), (qa, qb, qc) = los_n.tolist(), rate.tolist()
            pa, pb, pc = r * na + qa * dt_s, r * nb + qb * dt_s, r * nc + qc * dt_s
            r_now = math.sqrt(pa * pa + pb * pb + pc * pc)
            if r_now == 0.0:
                raise ValueError(
                    "rho_n_rate: propagates the target onto the tracker (zero range)")
            los_n = np.array([pa / r_now, pb / r_now, pc / r_now])
        else:
            if not np.all(np.isfinite(rng)):
                raise ValueError("range_m: contains NaN or inf")
            if np.any(rng <= 0.0):
                raise ValueError("range_m: must be > 0")
            rho_n_now = rng[..., None] * los_n + rate * dt_s
            r_now = np.linalg.norm(rho_n_now, axis=-1, keepdims=True)
            if np.any(r_now == 0.0):
                raise ValueError(
                    "rho_n_rate: propagates the target onto the tracker (zero range)")
            los_n = rho_n_now / r_now

    C_cn_now = np.swapaxes(C_bc, -1, -2) @ np.swapaxes(C_nb_now, -1, -2)  # C_cb @ C_bn_k
    los_c = (C_cn_now @ los_n[..., None])[..., 0]
    if single:
        a, b, c = los_c.tolist()
        norm = math.sqrt(a * a + b * b + c * c)
        los_c = np.array([a / norm, b / norm, c / norm])  # remove round-off drift
        los_c.setflags(write=False)
        uv = np.asarray(camera.project(los_c))
        u_pr, v_pr = uv.tolist() if uv.shape == (2,) else (_frozen(uv[..., 0]),
                                                            _frozen(uv[..., 1]))
        in_front = c / norm > 0.0  # NaN pixels behind the camera never look "in image"
        in_image = in_front and bool(np.asarray(camera.in_image(uv), dtype=bool))
        return TrackingHint(u_pr=u_pr, v_pr=v_pr, los_c=los_c, in_front=in_front,
                            in_image=in_image)
    los_c = los_c / np.linalg.norm(los_c, axis=-1, keepdims=True)  # remove round-off drift
    uv, in_front, in_image = _pixel_result(camera, los_c)
    return TrackingHint(
        u_pr=_frozen(uv[..., 0]),
        v_pr=_frozen(uv[..., 1]),
        los_c=_frozen(los_c),
        in_front=_frozen(in_front),
        in_image=_frozen(in_image),
    )


# ---------------------------------------------------------------------------- search areas
def _span(centre: float, size: int, limit: int) -> tuple[int, int, bool]:
    """The ``size`` whole pixels whose centres lie in ``[centre − size/2, centre + size/2)``.

    A half-open interval of length ``size`` holds exactly ``size`` integers, and their middle
    is within half a pixel of ``centre``. Returns ``(lo, hi, clipped)`` clipped to
    ``[0, limit]``.
    """
    lo = math.ceil(centre - size / 2.0)
    hi = lo + size
    lo_c = min(max(lo, 0), limit)
    hi_c = min(max(hi, 0), limit)
    return lo_c, hi_c, (lo_c != lo) or (hi_c != hi)


def stripe_rows(v_pr: float, W_v_det: int, height: int) -> RowBounds:
    """Rows of the detection stripe ``v_pr ± W_v_det/2`` (paper Section 4.1), clipped.

    The stripe holds exactly ``W_v_det`` rows (before clipping): those whose centres lie in
    ``[v_pr − W_v_det/2, v_pr + W_v_det/2)`` (row ``k``'s centre is at ``v = k``, DESIGN §3),
    so its middle is within half a pixel of ``v_pr``.
    It bounds where the target *centre* may lie; a template matcher that needs the full
    template inside the image pads it by the template's half-height itself.

    Parameters
    ----------
    v_pr : float
        Predicted row, px (from :func:`predict_detection`).
    W_v_det : int
        Stripe height, px (paper default 100).
    height : int
        Image height, px.

    Returns
    -------
    RowBounds
        ``image[b.rows, :]`` is the stripe; ``b.empty`` when it misses the image entirely.

    Raises
    ------
    ValueError
        ``v_pr`` not finite (e.g. a prediction behind the camera), or a size not a positive
        whole number.
    """
    v = _finite_scalar("v_pr", v_pr)
    W = _positive_int("W_v_det", W_v_det)
    H = _positive_int("height", height)
    v0, v1, clipped = _span(v, W, H)
    return RowBounds(v0=v0, v1=v1, clipped=clipped)


def window_box(u_pr: float, v_pr: float, W_u: int, W_v: int, width: int, height: int) -> Box:
    """The ``W_u × W_v`` tracking window centred on the prediction (paper Section 4.2.1), clipped.

    Same pixel convention as :func:`stripe_rows`: exactly ``W_u`` columns and ``W_v`` rows
    before clipping.

    Parameters
    ----------
    u_pr, v_pr : float
        Predicted pixel, px (from :func:`predict_tracking`).
    W_u, W_v : int
        Window width and height, px (paper default 50 × 50).
    width, height : int
        Image size, px.

    Returns
    -------
    Box
        ``image[b.slices]`` is the window; ``b.empty`` when it misses the image entirely.

    Raises
    ------
    ValueError
        A non-finite centre or a size that is not a positive whole number.
    """
    u = _finite_scalar("u_pr", u_pr)
    v = _finite_scalar("v_pr", v_pr)
    Wu = _positive_int("W_u", W_u)
    Wv = _positive_int("W_v", W_v)
    Nu = _positive_int("width", width)
    Nv = _positive_int("height", height)
    u0, u1, cu = _span(u, Wu, Nu)
    v0, v1, cv = _span(v, Wv, Nv)
    return Box(u0=u0, u1=u1, v0=v0, v1=v1, clipped=cu or cv)


# ---------------------------------------------------------------------------- target size
def expected_target_size_px(range_m, span_m, camera: PinholeCamera) -> np.ndarray:
    """Apparent target size from the hinted range: ``span · f / range``.

    Used to pick the starting template from the database and to scale the morphological
    structuring element. It is the small-angle, on-axis size (off-axis foreshortening and lens
    distortion change it by a few per cent at the image corners); callers round it to whole
    pixels as they need.

    Parameters
    ----------
    range_m : float or array_like, shape (...)
        Tracker–target range, m (> 0).
    span_m : float or array_like, shape (2,)
        Target extent, m: one number for both directions, or ``(horizontal, vertical)``.
    camera : PinholeCamera
        Uses ``fu`` for the horizontal and ``fv`` for the vertical size.

    Returns
    -------
    ndarray, shape (..., 2)
        ``(size_u_px, size_v_px)``.

    Raises
    ------
    ValueError
        Non-finite or non-positive range or span, or a span of the wrong shape.
    """
    r = np.asarray(range_m, dtype=float)
    one = r.ndim == 0  # one range (every frame): Python floats, cheaper than numpy calls
    if not (math.isfinite(r.item()) if one else np.all(np.isfinite(r))):
        raise ValueError("range_m: contains NaN or inf")
    if (r.item() <= 0.0) if one else np.any(r <= 0.0):
        raise ValueError("range_m: must be > 0")
    s = np.asarray(span_m, dtype=float)
    if s.ndim == 0:
        s = np.array([s, s])
    if s.shape != (2,):
        raise ValueError(
            f"span_m: expected a number or (horizontal, vertical), got shape {s.shape}"
        )
    su, sv = s.tolist()
    if not (math.isfinite(su) and math.isfinite(sv)) or su <= 0.0 or sv <= 0.0:
        raise ValueError(f"span_m: {s} must be finite and > 0")
    if one:
        # s * f / r elementwise, in the same order: the same bits as the array form
        rv = r.item()
        return np.array([su * float(camera.fu) / rv, sv * float(camera.fv) / rv])
    f = np.array([camera.fu, camera.fv], dtype=float)
    return s * f / r[..., None]
