"""Measurement types of the filters: frozen dataclasses validated on construction.

Each measurement carries its validity time ``t`` (s, the time the quantity refers to, not the
time it reached the filter), its value, its noise and whatever geometry the model needs.
Construction copies and freezes every array and raises ``ValueError`` naming the field on a
bad value: wrong shape, NaN/inf, a covariance that is not symmetric positive definite, a
direction that is not a unit vector, a mount that is not a rotation.

Unit vectors on the sphere (LOS) carry a 2×2 covariance expressed in the tangent basis
:func:`tangent_basis` of the *measured* direction; a 3×3 rank-2 covariance (what
``vision.camera.PinholeCamera.los_covariance`` returns) is accepted and projected onto it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "tangent_basis",
    "GnssPosition",
    "GnssVelocity",
    "MagHeading",
    "LosMeasurement",
    "LosToFather",
    "Pseudorange",
    "BaroAltitude",
]


def tangent_basis(u: np.ndarray) -> np.ndarray:
    """Orthonormal basis ``B = [e1, e2]`` of the plane ⊥ the unit vector ``u``.

    ``e1 = (y × u)/|y × u|`` and ``e2 = u × e1`` with ``y = [0, 1, 0]``: for a camera LOS near
    the boresight ``z`` this gives ``e1 ≈ x`` (image right) and ``e2 ≈ y`` (image down), so a
    2×2 LOS covariance reads like a pixel covariance divided by the focal length squared.
    Falls back to ``x`` instead of ``y`` when ``u`` is within ~25° of ``±y``.

    Parameters
    ----------
    u : array_like, shape (3,)
        Unit vector.

    Returns
    -------
    ndarray, shape (3, 2)
        Columns ``e1, e2``; ``(e1, e2, u)`` is right-handed.
    """
    ux, uy, uz = float(u[0]), float(u[1]), float(u[2])
    if abs(uy) < 0.9:
        a = np.array([uz, 0.0, -ux])  # y × u
    else:
        a = np.array([0.0, -uz, uy])  # x × u
    e1 = a / math.sqrt(a @ a)
    e2 = np.array([uy * e1[2] - uz * e1[1], uz * e1[0] - ux * e1[2], ux * e1[1] - uy * e1[0]])
    return np.column_stack([e1, e2])


# --------------------------------------------------------------------------------- validation


def _set(obj, name: str, value) -> None:
    object.__setattr__(obj, name, value)


def _time(obj) -> None:
    try:
        t = float(obj.t)
    except (TypeError, ValueError):
        raise ValueError(f"{type(obj).__name__}.t: not a number ({obj.t!r})") from None
    if not math.isfinite(t):
        raise ValueError(f"{type(obj).__name__}.t: not finite ({t})")
    _set(obj, "t", t)


def _scalar(obj, name: str, positive: bool = False) -> None:
    value = getattr(obj, name)
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{type(obj).__name__}.{name}: not a number ({value!r})") from None
    if not math.isfinite(x):
        raise ValueError(f"{type(obj).__name__}.{name}: not finite ({x})")
    if positive and not x > 0.0:
        raise ValueError(f"{type(obj).__name__}.{name}: must be > 0, got {x}")
    _set(obj, name, x)


def _array(obj, name: str, shape: tuple) -> np.ndarray:
    value = getattr(obj, name)
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{type(obj).__name__}.{name}: not numeric") from None
    if arr.shape != shape:
        raise ValueError(f"{type(obj).__name__}.{name}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{type(obj).__name__}.{name}: contains NaN or inf")
    arr.setflags(write=False)
    _set(obj, name, arr)
    return arr


def _spd(obj, name: str, n: int) -> np.ndarray:
    arr = np.array(_array(obj, name, (n, n)))
    scale = max(float(np.max(np.abs(arr))), 1e-300)
    if np.max(np.abs(arr - arr.T)) > 1e-9 * scale:
        raise ValueError(f"{type(obj).__name__}.{name}: covariance is not symmetric")
    arr = 0.5 * (arr + arr.T)
    try:
        np.linalg.cholesky(arr)
    except np.linalg.LinAlgError:
        raise ValueError(
            f"{type(obj).__name__}.{name}: covariance is not positive definite") from None
    arr.setflags(write=False)
    _set(obj, name, arr)
    return arr


def _unit(obj, name: str) -> np.ndarray:
    arr = _array(obj, name, (3,))
    n = float(np.linalg.norm(arr))
    if abs(n - 1.0) > 1e-6:
        raise ValueError(f"{type(obj).__name__}.{name}: not a unit vector (norm {n:.9g})")
    arr = arr / n
    arr.setflags(write=False)
    _set(obj, name, arr)
    return arr


def _rotation(obj, name: str) -> None:
    C = _array(obj, name, (3, 3))
    if np.max(np.abs(C @ C.T - np.eye(3))) > 1e-6 or np.linalg.det(C) < 0.0:
        raise ValueError(f"{type(obj).__name__}.{name}: not a rotation matrix")


def _los_cov(obj, name: str, u: np.ndarray) -> None:
    """Accept 2×2 (tangent basis of ``u``) or 3×3 rank-2; store the 2×2."""
    value = np.asarray(getattr(obj, name), dtype=float)
    if value.shape == (3, 3):
        if not np.all(np.isfinite(value)):
            raise ValueError(f"{type(obj).__name__}.{name}: contains NaN or inf")
        scale = max(float(np.max(np.abs(value))), 1e-300)
        if np.max(np.abs(value - value.T)) > 1e-9 * scale:
            raise ValueError(f"{type(obj).__name__}.{name}: covariance is not symmetric")
        if float(np.linalg.norm(value @ u)) > 1e-6 * scale:
            raise ValueError(
                f"{type(obj).__name__}.{name}: a 3x3 LOS covariance must have the LOS in "
                "its null space (rank 2, tangent to the unit sphere)")
        B = tangent_basis(u)
        _set(obj, name, B.T @ value @ B)
    _spd(obj, name, 2)


def _lever(obj, name: str = "lever_arm_b") -> None:
    _array(obj, name, (3,))


# ------------------------------------------------------------------------------- measurements


@dataclass(frozen=True, eq=False)  # arrays: compare fields explicitly
class GnssPosition:
    """GNSS position fix of the antenna, in ``n``.

    Parameters
    ----------
    t : float
        Validity time, s.
    p_n : array_like, shape (3,)
        Antenna position in NED, m.
    R : array_like, shape (3, 3)
        Its covariance, m².
    lever_arm_b : array_like, shape (3,), optional
        Antenna position relative to the IMU (body origin), body axes, m.
    """

    t: float
    p_n: np.ndarray
    R: np.ndarray
    lever_arm_b: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        _time(self)
        _array(self, "p_n", (3,))
        _spd(self, "R", 3)
        _lever(self)


@dataclass(frozen=True, eq=False)  # arrays: compare fields explicitly
class GnssVelocity:
    """GNSS velocity of the antenna relative to the earth, in ``n``.

    Parameters
    ----------
    t : float
        Validity time, s.
    v_n : array_like, shape (3,)
        Antenna velocity, NED, m/s.
    R : array_like, shape (3, 3)
        Its covariance, (m/s)².
    lever_arm_b : array_like, shape (3,), optional
        Antenna position relative to the IMU, body axes, m (adds ``C_nb (w_nb_b × r)``).
    """

    t: float
    v_n: np.ndarray
    R: np.ndarray
    lever_arm_b: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        _time(self)
        _array(self, "v_n", (3,))
        _spd(self, "R", 3)
        _lever(self)


@dataclass(frozen=True, eq=False)  # arrays: compare fields explicitly
class MagHeading:
    """Magnetic heading converted to true heading (yaw of ``C_nb``).

    A heading, not the 3-axis field vector: the tilt compensation, hard/soft-iron calibration
    and declination are done upstream (as an autopilot does), and the filter takes only the
    information the magnetometer really carries about yaw. A vector model would also pull
    roll and pitch toward an imperfect field model (inclination errors, local disturbances),
    which is the opposite of what the LOS aiding is meant to deliver.

    Parameters
    ----------
    t : float
        Validity time, s.
    yaw : float
        True heading, rad (any range; residuals are wrapped to ``(-π, π]``).
    sigma : float
        Standard deviation, rad (> 0): several degrees for a UAV magnetometer.
    """

    t: float
    yaw: float
    sigma: float

    def __post_init__(self) -> None:
        _time(self)
        _scalar(self, "yaw")
        _scalar(self, "sigma", positive=True)
        if self.sigma > math.pi:
            raise ValueError(f"MagHeading.sigma: {self.sigma} rad > π (degrees passed?)")


@dataclass(frozen=True, eq=False)  # arrays: compare fields explicitly
class LosMeasurement:
    """Chief→deputy line of sight from the chief's camera, with the DGPS/CDGPS baseline.

    Parameters
    ----------
    t : float
        Validity time (camera exposure), s.
    los_c : array_like, shape (3,)
        Measured unit LOS in the camera frame (x right, y down, z boresight).
    R_los : array_like, shape (2, 2) or (3, 3)
        LOS covariance, rad²: 2×2 in ``tangent_basis(los_c)``, or 3×3 rank 2 (stored 2×2).
    rho_n : array_like, shape (3,)
        Relative position deputy − chief in NED from differential GNSS, m
        (from the chief's antenna to the deputy's antenna).
    R_rho : array_like, shape (3, 3)
        Its covariance, m².
    C_bc : array_like, shape (3, 3)
        Camera mount, camera→body (``v_b = C_bc @ v_c``; the paper's ``R_bc`` is its transpose).
    source : str, optional
        Deputy name (counters and logs).
    lever_arm_b : array_like, shape (3,), optional
        Camera centre relative to the chief's antenna (the origin of ``rho_n``), body axes, m.
        A 0.2 m offset at an 80 m range is 2.5 mrad (0.14°), comparable with the heading
        accuracy sought, so it is modelled rather than neglected.
    """

    t: float
    los_c: np.ndarray
    R_los: np.ndarray
    rho_n: np.ndarray
    R_rho: np.ndarray
    C_bc: np.ndarray
    source: str = ""
    lever_arm_b: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        _time(self)
        u = _unit(self, "los_c")
        _los_cov(self, "R_los", u)
        rho = _array(self, "rho_n", (3,))
        if float(np.linalg.norm(rho)) < 1.0:
            raise ValueError("LosMeasurement.rho_n: baseline shorter than 1 m")
        _spd(self, "R_rho", 3)
        _rotation(self, "C_bc")
        if not isinstance(self.source, str):
            raise ValueError(f"LosMeasurement.source: expected str, got {type(self.source)}")
        _lever(self)


@dataclass(frozen=True, eq=False)  # arrays: compare fields explicitly
class LosToFather:
    """Son→father line of sight with the father's broadcast position.

    Parameters
    ----------
    t : float
        Validity time, s: the camera exposure, with the father's position referred to it
        (the data link's arrival time is irrelevant here; late arrivals are re-propagated).
    los_c : array_like, shape (3,)
        Measured unit LOS in the son's camera frame.
    R_los : array_like, shape (2, 2) or (3, 3)
        LOS covariance, rad² (see :class:`LosMeasurement`).
    p_father_n : array_like, shape (3,)
        Father's position (its visual centre) in NED, m.
    R_father : array_like, shape (3, 3)
        Covariance of the father's broadcast position, m².
    C_bc : array_like, shape (3, 3)
        Son's camera mount, camera→body.
    source : str, optional
        Father's name.
    lever_arm_b : array_like, shape (3,), optional
        Camera centre relative to the son's IMU, body axes, m.
    """

    t: float
    los_c: np.ndarray
    R_los: np.ndarray
    p_father_n: np.ndarray
    R_father: np.ndarray
    C_bc: np.ndarray
    source: str = "father"
    lever_arm_b: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        _time(self)
        u = _unit(self, "los_c")
        _los_cov(self, "R_los", u)
        _array(self, "p_father_n", (3,))
        _spd(self, "R_father", 3)
        _rotation(self, "C_bc")
        if not isinstance(self.source, str):
            raise ValueError(f"LosToFather.source: expected str, got {type(self.source)}")
        _lever(self)


@dataclass(frozen=True, eq=False)  # arrays: compare fields explicitly
class Pseudorange:
    """One satellite's code pseudorange.

    The model is ``ρ = |p_sv − p_rx| + Sagnac + c·δt_rx − sat_clock_m + iono_m + tropo_m``.

    Parameters
    ----------
    t : float
        Reception time, s.
    sv_id : str
        Satellite id, e.g. ``"G05"``.
    rho_m : float
        Pseudorange, m.
    sat_p_e : array_like, shape (3,)
        Satellite position at transmit time, in the ECEF frame of the transmit time, m.
    sat_clock_m : float
        Satellite clock offset ``c·δt_sv`` (relativistic term and group delay included), m;
        it is subtracted.
    iono_m, tropo_m : float
        Modelled ionospheric and tropospheric delays, m (≥ 0); they are added.
    sigma_m : float
        Standard deviation of the remaining error, m (> 0).
    lever_arm_b : array_like, shape (3,), optional
        Antenna position relative to the IMU, body axes, m.
    """

    t: float
    sv_id: str
    rho_m: float
    sat_p_e: np.ndarray
    sat_clock_m: float
    iono_m: float
    tropo_m: float
    sigma_m: float
    lever_arm_b: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        _time(self)
        if not isinstance(self.sv_id, str) or not self.sv_id:
            raise ValueError(f"Pseudorange.sv_id: expected a non-empty str, got {self.sv_id!r}")
        _scalar(self, "rho_m")
        sat = _array(self, "sat_p_e", (3,))
        if float(np.linalg.norm(sat)) < 6.4e6:
            raise ValueError("Pseudorange.sat_p_e: satellite inside the earth (not ECEF metres?)")
        _scalar(self, "sat_clock_m")
        for name in ("iono_m", "tropo_m"):
            _scalar(self, name)
            if getattr(self, name) < 0.0:
                raise ValueError(f"Pseudorange.{name}: a delay cannot be negative")
        _scalar(self, "sigma_m", positive=True)
        _lever(self)


@dataclass(frozen=True, eq=False)  # arrays: compare fields explicitly
class BaroAltitude:
    """Barometric altitude.

    The model is ``h = -p_d + offset`` (flat tangent plane: the curvature term
    ``(p_N² + p_E²)/2R`` is 0.08 m at 1 km from the origin, well below barometer noise).

    Parameters
    ----------
    t : float
        Validity time, s.
    h : float
        Altitude, m, in the barometer's datum.
    sigma : float
        Standard deviation, m (> 0).
    offset : float, optional
        Height of the origin of ``n`` in that datum, m (0 when ``h`` is relative to the origin).
    """

    t: float
    h: float
    sigma: float
    offset: float = 0.0

    def __post_init__(self) -> None:
        _time(self)
        _scalar(self, "h")
        _scalar(self, "sigma", positive=True)
        _scalar(self, "offset")
