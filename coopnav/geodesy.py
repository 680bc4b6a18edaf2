"""Geodesy: geodetic ↔ ECEF ↔ local NED at the flight origin, gravity and earth rate.

Frames (DESIGN §3): ``e`` is ECEF (WGS84), ``n`` is the local North-East-Down frame anchored at
the flight's geodetic origin (a *fixed* tangent frame, not a wander frame: it does not move with
the vehicle). Angles at this module's edges are in degrees only where the name says so
(``lat_deg``); everything else is SI.

The conversions are pymap3d's (a field library), wrapped so that shapes are ``(..., 3)`` and
names carry frames; only the rotation ``C_en`` and the normal-gravity formula are written here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymap3d

__all__ = [
    "WGS84_A",
    "WGS84_F",
    "WGS84_E2",
    "OMEGA_IE",
    "GM_EARTH",
    "C_LIGHT",
    "Origin",
    "geodetic_to_ecef",
    "ecef_to_geodetic",
    "ned_to_ecef",
    "ecef_to_ned",
    "ned_to_geodetic",
    "geodetic_to_ned",
    "C_en_at",
    "normal_gravity",
    "gravity_n",
    "earth_rate_n",
]

WGS84_A = 6378137.0  #: semi-major axis, m
WGS84_F = 1.0 / 298.257223563  #: flattening
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)  #: first eccentricity squared
OMEGA_IE = 7.2921151467e-5  #: earth rotation rate (IS-GPS-200), rad/s
GM_EARTH = 3.986005e14  #: earth's gravitational constant (IS-GPS-200), m^3/s^2
C_LIGHT = 299792458.0  #: speed of light, m/s

_ELL = pymap3d.Ellipsoid.from_name("wgs84")


@dataclass(frozen=True)
class Origin:
    """Geodetic origin of a flight's NED frame.

    Parameters
    ----------
    lat_deg, lon_deg : float
        Geodetic latitude and longitude, deg.
    h_m : float
        Ellipsoidal height, m.
    """

    lat_deg: float
    lon_deg: float
    h_m: float

    def __post_init__(self) -> None:
        for name in ("lat_deg", "lon_deg", "h_m"):
            if not np.isfinite(getattr(self, name)):
                raise ValueError(f"origin.{name}: not a finite number")
        if not -90.0 <= self.lat_deg <= 90.0:
            raise ValueError(f"origin.lat_deg: {self.lat_deg} outside [-90, 90] deg")
        if not -180.0 <= self.lon_deg <= 360.0:
            raise ValueError(f"origin.lon_deg: {self.lon_deg} outside [-180, 360] deg")
        if not -1000.0 <= self.h_m <= 20000.0:
            raise ValueError(f"origin.h_m: {self.h_m} m is implausible for a UAV flight")

    @property
    def lat(self) -> float:
        """Latitude, rad."""
        return float(np.radians(self.lat_deg))

    @property
    def lon(self) -> float:
        """Longitude, rad."""
        return float(np.radians(self.lon_deg))

    @property
    def p_e(self) -> np.ndarray:
        """ECEF position of the origin, m, shape (3,)."""
        return geodetic_to_ecef(self.lat_deg, self.lon_deg, self.h_m)

    @property
    def C_en(self) -> np.ndarray:
        """Rotation NED(origin) → ECEF, shape (3, 3)."""
        return C_en_at(self.lat, self.lon)


def geodetic_to_ecef(lat_deg, lon_deg, h_m) -> np.ndarray:
    """Geodetic (deg, deg, m) → ECEF, m.

    Returns
    -------
    ndarray, shape (..., 3)
    """
    x, y, z = pymap3d.geodetic2ecef(lat_deg, lon_deg, h_m, ell=_ELL, deg=True)
    return np.stack(np.broadcast_arrays(x, y, z), axis=-1).astype(float)


def ecef_to_geodetic(p_e: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ECEF (m) → geodetic ``(lat_deg, lon_deg, h_m)``.

    Parameters
    ----------
    p_e : array_like, shape (..., 3)
    """
    p_e = np.asarray(p_e, dtype=float)
    lat, lon, h = pymap3d.ecef2geodetic(p_e[..., 0], p_e[..., 1], p_e[..., 2], ell=_ELL, deg=True)
    return np.asarray(lat, float), np.asarray(lon, float), np.asarray(h, float)


def C_en_at(lat: float | np.ndarray, lon: float | np.ndarray) -> np.ndarray:
    """Rotation from the local NED frame at (lat, lon) to ECEF.

    Parameters
    ----------
    lat, lon : float or array, rad

    Returns
    -------
    ndarray, shape (..., 3, 3)
        Columns are the north, east and down unit vectors in ECEF.
    """
    lat, lon = np.broadcast_arrays(np.asarray(lat, float), np.asarray(lon, float))
    sl, cl = np.sin(lat), np.cos(lat)
    so, co = np.sin(lon), np.cos(lon)
    C = np.empty(lat.shape + (3, 3))
    C[..., 0, 0], C[..., 0, 1], C[..., 0, 2] = -sl * co, -so, -cl * co
    C[..., 1, 0], C[..., 1, 1], C[..., 1, 2] = -sl * so, co, -cl * so
    C[..., 2, 0], C[..., 2, 1], C[..., 2, 2] = cl, 0.0, -sl
    return C


def ned_to_ecef(p_n: np.ndarray, origin: Origin) -> np.ndarray:
    """Local NED at the origin (m) → ECEF (m).

    Parameters
    ----------
    p_n : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3)
    """
    p_n = np.asarray(p_n, dtype=float)
    x, y, z = pymap3d.ned2ecef(
        p_n[..., 0],
        p_n[..., 1],
        p_n[..., 2],
        origin.lat_deg,
        origin.lon_deg,
        origin.h_m,
        ell=_ELL,
        deg=True,
    )
    return np.stack(np.broadcast_arrays(x, y, z), axis=-1).astype(float)


def ecef_to_ned(p_e: np.ndarray, origin: Origin) -> np.ndarray:
    """ECEF (m) → local NED at the origin (m).

    Parameters
    ----------
    p_e : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3)
    """
    p_e = np.asarray(p_e, dtype=float)
    n, e, d = pymap3d.ecef2ned(
        p_e[..., 0],
        p_e[..., 1],
        p_e[..., 2],
        origin.lat_deg,
        origin.lon_deg,
        origin.h_m,
        ell=_ELL,
        deg=True,
    )
    return np.stack(np.broadcast_arrays(n, e, d), axis=-1).astype(float)


def ned_to_geodetic(p_n: np.ndarray, origin: Origin) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Local NED (m) → geodetic ``(lat_deg, lon_deg, h_m)``."""
    p_n = np.asarray(p_n, dtype=float)
    lat, lon, h = pymap3d.ned2geodetic(
        p_n[..., 0],
        p_n[..., 1],
        p_n[..., 2],
        origin.lat_deg,
        origin.lon_deg,
        origin.h_m,
        ell=_ELL,
        deg=True,
    )
    return np.asarray(lat, float), np.asarray(lon, float), np.asarray(h, float)


def geodetic_to_ned(lat_deg, lon_deg, h_m, origin: Origin) -> np.ndarray:
    """Geodetic (deg, deg, m) → local NED at the origin (m), shape (..., 3)."""
    n, e, d = pymap3d.geodetic2ned(
        lat_deg, lon_deg, h_m, origin.lat_deg, origin.lon_deg, origin.h_m, ell=_ELL, deg=True
    )
    return np.stack(np.broadcast_arrays(n, e, d), axis=-1).astype(float)


def normal_gravity(lat: float | np.ndarray, h_m: float | np.ndarray) -> np.ndarray:
    """Magnitude of normal gravity, m/s² (Somigliana with a free-air height correction).

    Parameters
    ----------
    lat : float or array, rad
    h_m : float or array, ellipsoidal height, m
    """
    s2 = np.sin(lat) ** 2
    g0 = 9.7803253359 * (1.0 + 0.00193185265241 * s2) / np.sqrt(1.0 - WGS84_E2 * s2)
    # Free-air correction to second order (Groves, eq. 2.140 simplified).
    return g0 * (1.0 - 2.0 * np.asarray(h_m) / WGS84_A + 3.0 * (np.asarray(h_m) / WGS84_A) ** 2)


def gravity_n(origin: Origin) -> np.ndarray:
    """Gravity vector (plumb-bob, includes centrifugal) in the origin's NED, m/s², shape (3,).

    Over a UAV flight of a few km the variation is far below a low-cost accelerometer's
    noise, so the filters and the simulator use this one constant vector.
    """
    return np.array([0.0, 0.0, float(normal_gravity(origin.lat, origin.h_m))])


def earth_rate_n(origin: Origin) -> np.ndarray:
    """Earth rotation rate expressed in the origin's NED frame, rad/s, shape (3,)."""
    return OMEGA_IE * np.array([np.cos(origin.lat), 0.0, -np.sin(origin.lat)])
